#!/usr/bin/env bash
# Packs warp-lang (MJX's Warp implementation) for a device whose calls carry at most 64 MiB:
# the ~150 MB wheel without its CPU compiler (warp-clang.so), examples and tests, warp.so
# xz-compressed (~81 MB), in two folders that travel with two consecutive calls of a warm
# machine: .warpA (28 MB, beside the ~29 MB of .whl and the ~4 MB tree) and .warpB. On the device,
# `source benchmarks/gpu/setup_warp.sh` in each call; the second one installs it.
# Usage: bash benchmarks/gpu/pack_warp.sh [VERSION]   (default: the warp-lang that the installed
# mujoco-mjx[warp] pins; PYTHON names the interpreter that has it, default .venv/bin/python)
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
rm -rf .warpA .warpB && mkdir .warpA .warpB
sha256sum "$work/warp.so" | cut -d' ' -f1 > .warpA/warp_so.sha256
xz -T0 -6 -c "$work/warp.so" | split -b 28000000 -d -a 1 - "$work/warp.so.xz.part"
mv "$work/warp.so.xz.part0" .warpA/
mv "$work"/warp.so.xz.part[1-9] "$work/warp_rest.tar.xz" .warpB/
du -sh .warpA .warpB
