#!/usr/bin/env bash
# Installs the carried MuJoCo/MJX (+ scikit-learn) wheels on a GPU host that has JAX.
# Usage: source benchmarks/gpu/setup.sh   (wheels in .whl/, see benchmarks/RESULTS.md)
set -e
if [ ! -d /tmp/site/mujoco ]; then
  pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl >/dev/null 2>&1 || \
  python -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
fi
export PYTHONPATH=/tmp/site:$PWD${PYTHONPATH:+:$PYTHONPATH}
set +e
