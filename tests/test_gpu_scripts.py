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
