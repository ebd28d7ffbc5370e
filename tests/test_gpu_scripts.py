"""benchmarks/gpu/reproduce.sh: the slice protocol of a long run on a time-limited device,
run here with the MuJoCo C backend at its smallest."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["1d", "--strategies", "random", "--repetitions", "1", "--iterations", "1"]
ARGS += ["--test-contexts", "1"]


def slice_(tmp_path, slice_s: int):
    env = dict(
        os.environ,
        BACKEND="cpu",
        RUN_DIR=str(tmp_path / "run"),
        OUT=str(tmp_path / "out"),
        PYTHON=sys.executable,
        SLICE_S=str(slice_s),
        JAX_PLATFORMS="cpu",
    )
    return subprocess.run(
        ["bash", "benchmarks/gpu/reproduce.sh", *ARGS],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=480,
    )


def packed(tmp_path) -> set[str]:
    with tarfile.open(tmp_path / "out" / "al_1d.tar.gz") as tar:
        return {Path(n).name for n in tar.getnames()}


@pytest.mark.slow
def test_slices_run_to_completion_and_pack_one_file(tmp_path):
    # a slice far too short for the compile: the time limit is reported as such, status 0
    first = slice_(tmp_path, 2)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "slice ended (time limit); call again" in first.stdout
    done = slice_(tmp_path, 400)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().endswith("complete")
    assert {"config.json", "results.npz", "checkpoint.npz", "curves.png"} <= packed(tmp_path)
    with np.load(tmp_path / "run" / "results.npz") as z:
        assert int(z["completed"]) == 2 and np.all(np.isfinite(z["cost"]))
    # a completed run called again resumes and stays complete (the protocol's last call)
    again = slice_(tmp_path, 400)
    assert again.returncode == 0 and again.stdout.strip().endswith("complete"), again.stderr


def test_a_failing_run_is_reported_as_a_failure(tmp_path):
    env = dict(os.environ, RUN_DIR=str(tmp_path / "run"), OUT=str(tmp_path / "out"))
    env["PYTHON"] = sys.executable
    proc = subprocess.run(
        ["bash", "benchmarks/gpu/reproduce.sh", "1d", "--strategies", "bogus"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert "failed (status" in proc.stdout and "unknown strategy" in proc.stderr


def _fake_warp_parts(root: Path, payload: bytes) -> None:
    """What pack_warp.sh writes, for a tiny fake warp: .warpA (checksum + first part),
    .warpB (the rest of warp.so.xz + the tar of the other files)."""
    import hashlib
    import lzma

    a, b = root / ".warpA", root / ".warpB"
    a.mkdir()
    b.mkdir()
    (a / "warp_so.sha256").write_text(hashlib.sha256(payload).hexdigest() + "\n")
    xz = lzma.compress(payload)
    (a / "warp.so.xz.part0").write_bytes(xz[: len(xz) // 2])
    (b / "warp.so.xz.part1").write_bytes(xz[len(xz) // 2 :])
    pkg = root / "pkg"
    (pkg / "warp" / "bin").mkdir(parents=True)
    (pkg / "warp" / "__init__.py").write_text("")
    with tarfile.open(b / "warp_rest.tar.xz", "w:xz") as tar:
        tar.add(pkg / "warp", arcname="warp")


def _source_setup_warp(cwd: Path, stage: Path, site: Path):
    script = ROOT / "benchmarks" / "gpu" / "setup_warp.sh"
    cmd = f'source "{script}"; echo "PYTHONPATH=$PYTHONPATH"'
    env = dict(os.environ, WARP_STAGE=str(stage), WARP_SITE=str(site), PYTHONPATH="")
    return subprocess.run(
        ["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=60
    )


def test_warp_parts_assemble_over_two_calls_and_are_checked(tmp_path):
    payload = np.random.default_rng(0).bytes(200_000)
    src = tmp_path / "src"
    src.mkdir()
    _fake_warp_parts(src, payload)
    stage, site = tmp_path / "stage", tmp_path / "site"
    call1, call2 = tmp_path / "call1", tmp_path / "call2"  # each call carries one folder
    call1.mkdir()
    call2.mkdir()
    (src / ".warpA").rename(call1 / ".warpA")
    (src / ".warpB").rename(call2 / ".warpB")
    first = _source_setup_warp(call1, stage, site)
    assert "carry .warpB in the next call" in first.stderr
    assert str(site) not in first.stdout
    second = _source_setup_warp(call2, stage, site)
    assert "warp installed" in second.stdout, second.stderr
    assert f"PYTHONPATH={site}" in second.stdout
    assert (site / "warp" / "bin" / "warp.so").read_bytes() == payload
    assert (site / "warp" / "__init__.py").exists()
    # a damaged part is refused, not installed (both folders in one call also work)
    stage2, site2 = tmp_path / "stage2", tmp_path / "site2"
    bad = tmp_path / "bad"
    bad.mkdir()
    _fake_warp_parts(bad, payload)
    part = bad / ".warpB" / "warp.so.xz.part1"
    data = bytearray(part.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte inside the compressed payload
    part.write_bytes(bytes(data))
    damaged = _source_setup_warp(bad, stage2, site2)
    assert "checksum mismatch" in damaged.stderr
    assert str(site2) not in damaged.stdout


def test_measure_records_every_part_when_one_times_out_and_one_is_skipped(tmp_path):
    """benchmarks/gpu/measure.sh: a part past its limit is recorded with its status and log,
    the Warp part without warp-lang as skipped with the way to carry it, and the device is
    named; the one JSON is written either way."""
    import json

    fake = tmp_path / "nowarp" / "warp"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('no warp-lang here')\n")
    env = dict(
        os.environ,
        TINY="1",
        LIMIT_S="1",
        PARTS="mjx_jax,mjx_warp,warp_sleep,support1",
        OUT=str(tmp_path / "out"),
        PYTHON=sys.executable,
        JAX_PLATFORMS="cpu",
        PYTHONPATH=f"{tmp_path / 'nowarp'}{os.pathsep}{ROOT}",
    )
    proc = subprocess.run(
        ["bash", "benchmarks/gpu/measure.sh"],
        cwd=ROOT,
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
