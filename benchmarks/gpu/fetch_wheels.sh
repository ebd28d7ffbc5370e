#!/usr/bin/env bash
# Fetches the MuJoCo / MJX wheels that a GPU host without network installs from .whl/
# (benchmarks/gpu/setup.sh): mujoco, mujoco-core and mujoco-mjx at the versions this checkout
# pins (pyproject.toml), and their pure-Python needs glfw, PyOpenGL and trimesh, for the host's
# Python (PY_VERSION, default 3.12) on x86-64 Linux. mujoco-studio, which `import mujoco` does
# not need, is left out: the wheels must fit an offline GPU job's upload limit beside the tree (~21 MB).
# Usage: bash benchmarks/gpu/fetch_wheels.sh   (DEST, default .whl; DRY_RUN=1 prints the pip
# command instead of running it)
set -euo pipefail
pin() {  # pin NAME: the version pyproject.toml pins NAME to (NAME==VERSION)
  sed -n "s/^ *\"$1==\([^\";]*\)\".*/\1/p" pyproject.toml | head -n 1
}
mujoco=$(pin mujoco)
mjx=$(pin mujoco-mjx)
if [ -z "$mujoco" ] || [ -z "$mjx" ]; then
  echo "fetch_wheels.sh: no mujoco / mujoco-mjx pin in pyproject.toml" >&2
  exit 2
fi
cmd=(python3 -m pip download -q --no-deps --only-binary=:all: --python-version "${PY_VERSION:-3.12}"
  --implementation cp --platform manylinux_2_28_x86_64 -d "${DEST:-.whl}"
  "mujoco==$mujoco" "mujoco-core==$mujoco" "mujoco-mjx==$mjx" glfw PyOpenGL trimesh)
if [ -n "${DRY_RUN:-}" ]; then
  echo "${cmd[@]}"
else
  "${cmd[@]}"
  ls "${DEST:-.whl}"
fi
