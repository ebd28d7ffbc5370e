#!/usr/bin/env bash
# The pouring scene's GPU measurements in one time-limited job (under 9 minutes), one JSON:
#   mjx_jax   MJX's JAX implementation, `faster` physics (CG 4, 4 ms), at two batch sizes, with
#             the MuJoCo C baselines of the host and one hybrid batch (MJX + the host's threads);
#   mjx_warp  the same with MuJoCo Warp (impl="warp"; one part per CUDA graph mode of
#             GRAPH_MODES and broad phase of BROADPHASES, default MJX's and MuJoCo Warp's
#             choices), once warp-lang is installed
#             (benchmarks/gpu/setup_warp.sh: .warpA, .warpB, ... in consecutive jobs; before
#             that the part is recorded as skipped, and everything else is measured);
#   support1  mjx_jax's pours with a frictionless table and floor (--support-condim 1: their
#             contacts join the capped condim-1 group, 507 instead of 1,307 constraint rows);
#   warp_sleep  the mjx_warp pours with MuJoCo's sleeping on (--flag sleep=enable), once
#             warp-lang is installed;
#   profile   where an MJX (JAX) step spends its time (benchmarks/profile_mjx.py);
#   demonstrator  the closed-loop demonstrator over MJX (JAX implementation), the 2-D database's
#             400 contexts in one jitted call, against the MuJoCo C demonstrator on DEMO_COMPARE of
#             them, evenly spread (benchmarks/bench_demonstrator.py).
# Each part runs under its own time limit; a part that fails is recorded with its exit status
# and the end of its log, and the others still run. The parts' reports and the device are
# merged into $OUT/measure.json (written atomically).
# Usage: bash benchmarks/gpu/measure.sh   (BATCHES=1024,4096, DURATION=0.4 simulated s,
# HYBRID=1024, PARTS=mjx_jax,mjx_warp,warp_sleep,support1,profile,demonstrator, GRAPH_MODES,
# DEMO_BATCH=400, DEMO_COMPARE=32, LIMIT_S: every part's limit, TINY=1: the CPU smoke configuration; PYTHON
# names the interpreter, OUT the folder)
source benchmarks/gpu/setup.sh
if compgen -G ".warp[A-Z]" > /dev/null || [ -f "${WARP_STAGE:-/tmp/warp}/site_ok" ]; then
  source benchmarks/gpu/setup_warp.sh
fi
py=${PYTHON:-python}
out=${OUT:-outputs}
mkdir -p "$out"
parts_dir=$(mktemp -d)
faster=(--solver CG --iterations 4 --ls-iterations 4 --timestep 0.004)
sim=(--duration "${DURATION:-0.4}" --repeats 2 --batch-sizes "${BATCHES:-1024,4096}")
profile=(--batch "${PROFILE_BATCH:-1024}" --repeats 5)
hybrid=${HYBRID:-1024}
demo=(--task 2d --batch "${DEMO_BATCH:-400}" --compare "${DEMO_COMPARE:-32}" --repeats 1)
if [ -n "${TINY:-}" ]; then
  sim=(--tiny --batch-sizes 1)
  profile=(--batch 1 --n-particles 6 --repeats 1)
  hybrid=${HYBRID:-2}
  demo=(--tiny)
fi

part() {  # part NAME LIMIT_S COMMAND...: its report in $parts_dir/NAME.json
  local name=$1 limit=$2
  shift 2
  timeout "$limit" "$@" --out "$parts_dir/$name.json" > "$parts_dir/$name.log" 2>&1
  echo $? > "$parts_dir/$name.rc"
}

have_warp() {  # have_warp NAME: true with warp-lang importable, else NAME is recorded as skipped
  "$py" -c "import warp" 2> /dev/null && return 0
  echo "warp-lang is not installed (carry .warpA, .warpB, ... in consecutive jobs: benchmarks/gpu/pack_warp.sh)" \
    > "$parts_dir/$1.skipped"
  return 1
}

parts=${PARTS:-mjx_jax,mjx_warp,warp_sleep,support1,profile,demonstrator}
for n in ${parts//,/ }; do
  case $n in
    mjx_jax) part mjx_jax "${LIMIT_S:-200}" "$py" benchmarks/bench_sim.py "${sim[@]}" "${faster[@]}" \
      --hybrid-batch "$hybrid" ;;
    mjx_warp)
      if have_warp mjx_warp; then
        for mode in ${GRAPH_MODES:-default}; do  # e.g. GRAPH_MODES="WARP WARP_STAGED JAX"
          for bp in ${BROADPHASES:-default}; do  # e.g. BROADPHASES="NXN SAP_TILE"
            opts=()
            [ "$mode" = default ] || opts+=(--graph-mode "$mode")
            [ "$bp" = default ] || opts+=(--broadphase "$bp")
            name=mjx_warp_$mode
            [ "$bp" = default ] || name=${name}_$bp
            part "$name" "${LIMIT_S:-200}" "$py" benchmarks/bench_sim.py --impl warp \
              "${sim[@]}" "${faster[@]}" "${opts[@]}"
          done
        done
      fi ;;
    warp_sleep) have_warp warp_sleep && part warp_sleep "${LIMIT_S:-200}" "$py" \
      benchmarks/bench_sim.py --impl warp "${sim[@]}" "${faster[@]}" --flag sleep=enable ;;
    support1) part support1 "${LIMIT_S:-200}" "$py" benchmarks/bench_sim.py "${sim[@]}" \
      "${faster[@]}" --support-condim 1 ;;
    profile) part profile "${LIMIT_S:-120}" "$py" benchmarks/profile_mjx.py "${profile[@]}" \
      --solver CG --iterations 4 --ls-iterations 4 ;;
    demonstrator) part demonstrator "${LIMIT_S:-240}" "$py" benchmarks/bench_demonstrator.py \
      "${demo[@]}" ;;
    *) echo "measure.sh: unknown part $n" >&2; exit 2 ;;
  esac
done

"$py" - "$parts_dir" "$out/measure.json" << 'EOF'
import json
import sys
from pathlib import Path

from benchmarks import provenance
from bpromp_jax.io import save_json

parts, dest = Path(sys.argv[1]), sys.argv[2]
report = {"device": provenance.device(), "versions": provenance.versions(), "parts": {}}
for rc in sorted(parts.glob("*.rc")):
    name, status = rc.stem, int(rc.read_text())
    entry = {"status": status}
    if status == 0 and (parts / f"{name}.json").exists():
        entry["report"] = json.loads((parts / f"{name}.json").read_text())
    else:
        entry["log_tail"] = (parts / f"{name}.log").read_text()[-3000:]
    report["parts"][name] = entry
for skipped in sorted(parts.glob("*.skipped")):
    report["parts"][skipped.stem] = {"skipped": skipped.read_text().strip()}
save_json(dest, report)
print(json.dumps({k: v.get("status", "skipped") for k, v in report["parts"].items()}))
EOF
