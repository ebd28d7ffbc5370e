#!/usr/bin/env bash
# Installs the carried MuJoCo/MJX wheels (.whl/: the pinned mujoco, mujoco-core and mujoco-mjx
# and their pure-Python needs glfw, PyOpenGL, trimesh, fetched by benchmarks/gpu/fetch_wheels.sh
# for the GPU host's Python) into /tmp/site on a GPU host that has JAX, once per machine, and
# puts them and the repository on PYTHONPATH.
# Usage: source benchmarks/gpu/setup.sh   (a failed install warns and leaves the shell as it was;
# MUJOCO_SITE overrides /tmp/site)
mujoco_site=${MUJOCO_SITE:-/tmp/site}
if [ ! -d "$mujoco_site/mujoco" ] && [ -d .whl ]; then
  python -m pip install -q --no-index --no-deps --target "$mujoco_site" .whl/*.whl \
    || echo "setup.sh: could not install .whl/*.whl; using the installed packages" >&2
fi
if [ -d "$mujoco_site/mujoco" ]; then
  export PYTHONPATH=$mujoco_site:$PWD${PYTHONPATH:+:$PYTHONPATH}
fi
