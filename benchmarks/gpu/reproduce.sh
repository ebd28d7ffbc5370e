#!/usr/bin/env bash
# One slice of a full reproduction in one time-limited GPU job; repeat the same job on the same
# node until it prints "complete". The run lives in /tmp/al_<task> on the node (it survives
# between consecutive jobs there), resumes from its checkpoint, reuses compiled programs
# (JAX_COMPILATION_CACHE_DIR) and is packed into $OUT/al_<task>.tar.gz after every slice (one
# file: a job returns at most 8), so what a slice finished comes back even when the job
# runs out of time. BACKEND=cpu pours with MuJoCo C on the host's cores (the model side stays on
# the GPU), BACKEND=hybrid with MJX and the host's cores at once (--cpu-share); PHYSICS picks
# the evaluation physics (default: faster); RUN_DIR and PYTHON override the run folder and the
# interpreter.
# Usage: bash benchmarks/gpu/reproduce.sh 2d --eval-at 2,3,4,5,6,8,10,12,15,20,22   (same arguments every job)
source benchmarks/gpu/setup.sh  # the carried MuJoCo/MJX wheels, where there are any
task=${1:?usage: reproduce.sh TASK [active_learning.py arguments]}
shift
run_dir=${RUN_DIR:-/tmp/al_$task}
dest=${OUT:-outputs}
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
resume=()
[ -f "$run_dir/checkpoint.npz" ] && resume=(--resume)
timeout "${SLICE_S:-500}" "${PYTHON:-python}" benchmarks/active_learning.py --task "$task" \
  --backend "${BACKEND:-mjx}" --physics "${PHYSICS:-faster}" --out "$run_dir" --no-progress \
  --stall-timeout 0 "${resume[@]}" "$@"
status=$?
[ -d "$run_dir" ] && mkdir -p "$dest" && tar -czf "$dest/al_$task.tar.gz" -C "$(dirname "$run_dir")" "$(basename "$run_dir")"
case $status in
  0) echo complete ;;
  124) echo "slice ended (time limit); run the same job again" ;;
  *) echo "failed (status $status)"; exit "$status" ;;
esac
