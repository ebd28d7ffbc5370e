"""benchmarks/gpu/: the slice protocol of a long run in time-limited jobs on an offline GPU node
(reproduce.sh, run here with the MuJoCo C backend at its smallest) and warp-lang sent over
consecutive jobs (pack_warp.sh, split_warp.py, setup_warp.sh)."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["1d", "--strategies", "random", "--repetitions", "1", "--iterations", "1"]
ARGS += ["--test-contexts", "1", "--reference-demos", "1"]


def node_tree(tmp_path) -> Path:
    """A working tree for the GPU node's scripts: the code (linked), none of the folders a job
    carries (.whl, .warpA, ...) that this checkout may hold."""
    tree = tmp_path / "tree"
    if not tree.exists():  # one tree per test, also for a test's later jobs
        tree.mkdir()
        for name in ("benchmarks", "bpromp_jax", "envs", "pyproject.toml"):
            (tree / name).symlink_to(ROOT / name)
    return tree


def node_env(tmp_path, **extra) -> dict[str, str]:
    """This environment with the scripts' node-wide folders (/tmp/site, /tmp/warp,
    /tmp/site_warp) moved under ``tmp_path``, the repository importable."""
    return dict(
        os.environ,
        MUJOCO_SITE=str(tmp_path / "site"),
        WARP_STAGE=str(tmp_path / "warp_stage"),
        WARP_SITE=str(tmp_path / "warp_site"),
        PYTHONPATH=str(ROOT),
        PYTHON=sys.executable,
        **extra,
    )


def slice_(tmp_path, slice_s: int):
    env = node_env(
        tmp_path,
        BACKEND="cpu",
        RUN_DIR=str(tmp_path / "run"),
        OUT=str(tmp_path / "out"),
        SLICE_S=str(slice_s),
        JAX_PLATFORMS="cpu",
    )
    return subprocess.run(
        ["bash", "benchmarks/gpu/reproduce.sh", *ARGS],
        cwd=node_tree(tmp_path),
        env=env,
        capture_output=True,
        text=True,
        timeout=480,
    )


def packed(tmp_path) -> set[str]:
    with tarfile.open(tmp_path / "out" / "al_1d.tar.gz") as tar:
        return {Path(n).name for n in tar.getnames()}


@pytest.mark.slow
@pytest.mark.accelerator
def test_slices_run_to_completion_and_pack_one_file(tmp_path):
    # a slice far too short for the compile: the time limit is reported as such, status 0
    first = slice_(tmp_path, 2)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "slice ended (time limit); run the same job again" in first.stdout
    done = slice_(tmp_path, 400)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().endswith("complete")
    assert {"config.json", "results.npz", "checkpoint.npz", "curves.png"} <= packed(tmp_path)
    with np.load(tmp_path / "run" / "results.npz") as z:
        assert int(z["completed"]) == 2 and np.all(np.isfinite(z["cost"]))
    # a completed run's job run again resumes and stays complete (the protocol's last job)
    again = slice_(tmp_path, 400)
    assert again.returncode == 0 and again.stdout.strip().endswith("complete"), again.stderr


def test_a_failing_run_is_reported_as_a_failure(tmp_path):
    env = node_env(tmp_path, RUN_DIR=str(tmp_path / "run"), OUT=str(tmp_path / "out"))
    proc = subprocess.run(
        ["bash", "benchmarks/gpu/reproduce.sh", "1d", "--strategies", "bogus"],
        cwd=node_tree(tmp_path),
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "failed (status" in proc.stdout and "unknown strategy" in proc.stderr


def _fake_warp_parts(root: Path, payload: bytes) -> None:
    """What pack_warp.sh writes, for a tiny fake warp, over three folders: .warpA (checksum,
    listing, first part), .warpB (second and third parts), .warpC (last part + the tar of the
    other files)."""
    import hashlib
    import lzma

    folders = {name: root / name for name in (".warpA", ".warpB", ".warpC")}
    for f in folders.values():
        f.mkdir()
    (folders[".warpA"] / "warp_so.sha256").write_text(hashlib.sha256(payload).hexdigest() + "\n")
    xz = lzma.compress(payload)
    cuts = np.linspace(0, len(xz), 5).astype(int)
    where = [".warpA", ".warpB", ".warpB", ".warpC"]
    listing = []
    for k, folder in enumerate(where):
        (folders[folder] / f"warp.so.xz.part{k}").write_bytes(xz[cuts[k] : cuts[k + 1]])
        listing.append(f"{folder} warp.so.xz.part{k}")
    pkg = root / "pkg"
    (pkg / "warp" / "bin").mkdir(parents=True)
    (pkg / "warp" / "__init__.py").write_text("")
    with tarfile.open(folders[".warpC"] / "warp_rest.tar.xz", "w:xz") as tar:
        tar.add(pkg / "warp", arcname="warp")
    listing.append(".warpC warp_rest.tar.xz")
    (folders[".warpA"] / "warp_parts").write_text("\n".join(listing) + "\n")


def _split_warp():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "split_warp", ROOT / "benchmarks" / "gpu" / "split_warp.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@settings(max_examples=200, deadline=None)
@given(
    n_data=st.integers(1, 5000),
    n_rest=st.integers(1, 300),
    room=st.integers(300, 2000),
    first_extra=st.integers(0, 299),
)
def test_split_warp_fits_every_job_and_keeps_every_byte(n_data, n_rest, room, first_extra):
    data = bytes(np.random.default_rng(n_data).integers(0, 256, n_data, dtype=np.uint8))
    rest = b"r" * n_rest
    folders = _split_warp().split(data, rest, room, first_extra)
    names = [name for name, _ in folders]
    assert names == [f".warp{chr(ord('A') + i)}" for i in range(len(folders))]
    for i, (_, files) in enumerate(folders):
        assert sum(map(len, files.values())) <= room - (first_extra if i == 0 else 0)
    parts = {k: v for _, files in folders for k, v in files.items()}
    assert b"".join(parts[f"warp.so.xz.part{k}"] for k in range(len(parts) - 1)) == data
    assert parts["warp_rest.tar.xz"] == rest
    # no job more than needed: every folder but the last is too full to take the rest
    for i, (_, files) in enumerate(folders[:-1]):
        budget = room - (first_extra if i == 0 else 0)
        assert budget - sum(map(len, files.values())) < n_rest


def test_split_warp_refuses_a_tree_that_leaves_no_room():
    with pytest.raises(ValueError, match="no room"):
        _split_warp().split(b"x" * 10, b"r", room=100, first_extra=100)
    with pytest.raises(ValueError, match="more than 26"):
        _split_warp().split(b"x" * 10_000, b"r", room=100, first_extra=0)


def _source_setup_warp(cwd: Path, stage: Path, site: Path):
    script = ROOT / "benchmarks" / "gpu" / "setup_warp.sh"
    cmd = f'source "{script}"; echo "PYTHONPATH=$PYTHONPATH"'
    env = dict(os.environ, WARP_STAGE=str(stage), WARP_SITE=str(site), PYTHONPATH="")
    return subprocess.run(
        ["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=60
    )


def test_warp_parts_assemble_over_consecutive_jobs_and_are_checked(tmp_path):
    payload = np.random.default_rng(0).bytes(200_000)
    src = tmp_path / "src"
    src.mkdir()
    _fake_warp_parts(src, payload)
    stage, site = tmp_path / "stage", tmp_path / "site"
    stage.mkdir()
    (stage / "warp.so.xz.part9").write_bytes(b"left by an earlier pack")  # not listed: ignored
    jobs = []
    for folder in (".warpA", ".warpB", ".warpC"):  # each job carries one folder
        job = tmp_path / f"job{folder}"
        job.mkdir()
        (src / folder).rename(job / folder)
        jobs.append(job)
    first = _source_setup_warp(jobs[0], stage, site)
    assert "carry .warpB in the next job" in first.stderr
    assert str(site) not in first.stdout
    second = _source_setup_warp(jobs[1], stage, site)
    assert "carry .warpC in the next job" in second.stderr
    assert str(site) not in second.stdout
    third = _source_setup_warp(jobs[2], stage, site)
    assert "warp installed" in third.stdout, third.stderr
    assert f"PYTHONPATH={site}" in third.stdout
    assert (site / "warp" / "bin" / "warp.so").read_bytes() == payload
    assert (site / "warp" / "__init__.py").exists()
    # a damaged part is refused, not installed
    stage2, site2 = tmp_path / "stage2", tmp_path / "site2"
    bad = tmp_path / "bad"
    bad.mkdir()
    _fake_warp_parts(bad, payload)
    part = bad / ".warpB" / "warp.so.xz.part1"  # all folders in one job
    data = bytearray(part.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside the compressed payload
    part.write_bytes(bytes(data))
    damaged = _source_setup_warp(bad, stage2, site2)
    assert "checksum mismatch" in damaged.stderr
    assert str(site2) not in damaged.stdout


def test_fetch_wheels_asks_for_the_pinned_mujoco_and_mjx(tmp_path):
    """benchmarks/gpu/fetch_wheels.sh (dry run): the MuJoCo, MuJoCo core and MJX wheels at the
    versions installed here from pyproject.toml's pins, for CPython 3.12 on x86-64 Linux,
    into DEST."""
    from importlib.metadata import version

    env = dict(os.environ, DRY_RUN="1", DEST=str(tmp_path / "w"))
    proc = subprocess.run(
        ["bash", "benchmarks/gpu/fetch_wheels.sh"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    words = proc.stdout.split()
    assert words[:4] == ["python3", "-m", "pip", "download"] and "--no-deps" in words
    assert words[words.index("--python-version") + 1] == "3.12"
    assert words[words.index("-d") + 1] == str(tmp_path / "w")
    mujoco, mjx = version("mujoco"), version("mujoco-mjx")
    wanted = {f"mujoco=={mujoco}", f"mujoco-core=={mujoco}", f"mujoco-mjx=={mjx}"}
    assert wanted <= set(words) and not any("studio" in w for w in words)


def test_measure_records_every_part_when_one_times_out_and_one_is_skipped(tmp_path):
    """benchmarks/gpu/measure.sh: a part past its limit is recorded with its status and log,
    the Warp part without warp-lang as skipped with the way to carry it, and the device is
    named; the one JSON is written either way."""
    import json

    fake = tmp_path / "nowarp" / "warp"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('no warp-lang here')\n")
    env = node_env(
        tmp_path,
        TINY="1",
        LIMIT_S="1",
        PARTS="mjx_jax,mjx_warp,warp_sleep,support1",
        OUT=str(tmp_path / "out"),
        JAX_PLATFORMS="cpu",
    )
    env["PYTHONPATH"] = f"{tmp_path / 'nowarp'}{os.pathsep}{ROOT}"
    proc = subprocess.run(
        ["bash", "benchmarks/gpu/measure.sh"],
        cwd=node_tree(tmp_path),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((tmp_path / "out" / "measure.json").read_text())
    assert report["parts"]["mjx_jax"]["status"] == 124  # killed at its 1 s limit
    assert "log_tail" in report["parts"]["mjx_jax"]
    assert "pack_warp.sh" in report["parts"]["mjx_warp"]["skipped"]
    assert "pack_warp.sh" in report["parts"]["warp_sleep"]["skipped"]
    assert report["parts"]["support1"]["status"] == 124
    assert report["device"]["platform"] == "cpu"
