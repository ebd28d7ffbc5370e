#!/usr/bin/env bash
# MJX throughput sweep on a GPU: writes $OUT/sim_<name>.json per configuration.
source benchmarks/gpu/setup.sh
OUT=${OUT:-benchmarks/results}
B=${BATCHES:-1024,4096,16384}
D=${DURATION:-0.4}
run() { name=$1; shift; timeout ${TMO:-170} python benchmarks/bench_sim.py --duration $D --repeats 2 --batch-sizes $B --out $OUT/sim_$name.json "$@" 2>&1 | grep -E "mjx batch|Error|error" ; }
for cfg in ${CONFIGS:-fast}; do
  case $cfg in
    default) run default ;;
    fast) run fast --solver CG --iterations 4 --ls-iterations 4 ;;
    faster) run faster --solver CG --iterations 4 --ls-iterations 4 --timestep 0.004 ;;
    newton2) run newton2 --solver Newton --iterations 2 --ls-iterations 4 ;;
    fast_half) run fast_half --fill 0.5 --solver CG --iterations 4 --ls-iterations 4 ;;
    warp) run warp --impl warp --solver CG --iterations 4 --ls-iterations 4 ;;
  esac
done
