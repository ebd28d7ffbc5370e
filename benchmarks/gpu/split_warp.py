"""Splits the compressed warp-lang (``pack_warp.sh``) over folders ``.warpA``, ``.warpB``, ...,
each small enough to travel with one offline GPU job beside the working tree.

Usage (from ``pack_warp.sh``)::

    python3 benchmarks/gpu/split_warp.py WORK LIMIT_MB MARGIN_MB

``WORK`` holds ``warp.so``, ``warp.so.xz``, ``warp_rest.tar.xz`` and ``tree`` (the working tree's
file names, NUL-separated). The folders are written in the current directory.
"""

from __future__ import annotations

import hashlib
import os
import string
import sys
from pathlib import Path

#: bytes kept free in every folder for the checksum and the listing
RESERVE = 4096


def split(data: bytes, rest: bytes, room: int, first_extra: int) -> list[tuple[str, dict]]:
    """Folders (name, {file name: bytes}) holding ``data`` cut into parts
    ``warp.so.xz.part<k>`` and ``rest`` whole as ``warp_rest.tar.xz``: each folder at most
    ``room`` bytes, the first at most ``room - first_extra`` (it travels beside ``.whl``)."""
    if room - first_extra < 1 or len(rest) > room:
        raise ValueError(f"no room: {room} bytes per job, {first_extra} taken in the first")
    folders, offset, part = [], 0, 0
    for letter in string.ascii_uppercase:
        budget = room - (first_extra if letter == "A" else 0)
        files = {}
        while offset < len(data) and budget > 0:
            chunk = data[offset : offset + budget]
            files[f"warp.so.xz.part{part}"] = chunk
            offset, part, budget = offset + len(chunk), part + 1, budget - len(chunk)
        if offset >= len(data) and rest and budget >= len(rest):
            files["warp_rest.tar.xz"], rest = rest, b""
        folders.append((f".warp{letter}", files))
        if offset >= len(data) and not rest:
            return folders
    raise ValueError("more than 26 folders: raise the room per job")


def main(argv: list[str]) -> None:
    work, limit_mb, margin_mb = Path(argv[0]), float(argv[1]), float(argv[2])
    names = [n for n in (work / "tree").read_bytes().decode().split("\0") if n]
    tree = sum(os.path.getsize(n) for n in names if os.path.isfile(n))
    whl = sum(f.stat().st_size for f in Path(".whl").glob("*")) if Path(".whl").is_dir() else 0
    room = int((limit_mb - margin_mb) * 2**20) - tree - RESERVE
    try:
        folders = split(
            (work / "warp.so.xz").read_bytes(), (work / "warp_rest.tar.xz").read_bytes(), room, whl
        )
    except ValueError as err:
        sys.exit(f"split_warp.py: the tree takes {tree / 2**20:.1f} MiB: {err}")
    listing = []
    for folder, files in folders:
        Path(folder).mkdir()
        for name, blob in files.items():
            (Path(folder) / name).write_bytes(blob)
            listing.append(f"{folder} {name}")
    digest = hashlib.sha256((work / "warp.so").read_bytes()).hexdigest()
    (Path(".warpA") / "warp_so.sha256").write_text(digest + "\n")
    (Path(".warpA") / "warp_parts").write_text("\n".join(listing) + "\n")
    print(f"tree {tree / 2**20:.1f} MiB, .whl {whl / 2**20:.1f} MiB; one job per folder:")
    for folder, files in folders:
        print(f"  {folder}: {sum(map(len, files.values())) / 2**20:.1f} MiB")


if __name__ == "__main__":
    main(sys.argv[1:])
