#!/usr/bin/env bash
# Packs warp-lang (MJX's Warp implementation) for an offline GPU node whose jobs carry at most
# 64 MiB (the working tree, tracked and untracked-not-ignored files, plus the carried folders): the
# ~150 MB wheel without its CPU compiler (warp-clang.so), examples and tests, warp.so
# xz-compressed (~81 MB), split over folders .warpA, .warpB, ... that travel with consecutive
# jobs on one node. Each folder is sized to fit beside the tree at packing time (less
# MARGIN_MB, default 4, for results written meanwhile); .warpA also beside .whl (the MuJoCo
# wheels of the first job). .warpA/warp_parts lists every folder's files. On the node,
# `source benchmarks/gpu/setup_warp.sh` in each job; the job that completes the set installs it.
# Usage: bash benchmarks/gpu/pack_warp.sh [VERSION]   (default: the warp-lang that the installed
# mujoco-mjx[warp] pins; PYTHON names the interpreter that has it, default .venv/bin/python;
# LIMIT_MB a job's upload limit in MiB, default 64)
set -euo pipefail
version=${1:-$("${PYTHON:-.venv/bin/python}" -c "
from importlib.metadata import requires
print(next(r.split('==')[1].split(';')[0].strip() for r in requires('mujoco-mjx') if r.startswith('warp-lang==')))")}
echo "warp-lang $version"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
  --implementation cp --platform manylinux_2_28_x86_64 -d "$work" "warp-lang==$version"
mkdir "$work/x"
(cd "$work/x" && unzip -q ../warp_lang-*.whl \
  && rm -rf warp/bin/warp-clang.so warp/examples warp/tests \
  && mv warp/bin/warp.so ../warp.so && tar -cJf ../warp_rest.tar.xz .)
xz -T0 -6 -c "$work/warp.so" > "$work/warp.so.xz"
rm -rf .warp[A-Z] && { git ls-files -z; git ls-files -z --others --exclude-standard; } > "$work/tree"
python3 benchmarks/gpu/split_warp.py "$work" "${LIMIT_MB:-64}" "${MARGIN_MB:-4}"
