"""The suite's hang policy (pyproject.toml addopts): a hung test reruns, a failing one does not.

A safety net for hangs like the XLA:CPU deadlock (bpromp_jax/runtime.py): the project's pytest
options kill a test that runs past its timeout and run it again on a fresh worker; an ordinary
failure must still fail at once. This runs pytest with the project's own options (timeout
shortened) on a scratch file holding a test that hangs on its first run only and a test that
fails.
"""

import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRATCH = """
import pathlib, time
MARK = pathlib.Path(__file__).with_name("hung-once")

def test_hangs_on_first_run():
    if not MARK.exists():
        MARK.write_text("x")
        time.sleep(600)  # stands in for the XLA deadlock: nothing Python-level interrupts it

def test_fails():
    assert False, "an ordinary failure"
"""


def project_addopts() -> list[str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return shlex.split(config["tool"]["pytest"]["ini_options"]["addopts"])


def test_a_hung_test_reruns_and_a_failing_test_does_not(tmp_path):
    opts = project_addopts()
    assert "--timeout" in opts and "--reruns" in opts, opts
    opts[opts.index("--timeout") + 1] = "5"
    (tmp_path / "test_scratch.py").write_text(SCRATCH)
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-o", "addopts=", *opts],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=240,
    )
    tail = proc.stdout[-3000:]
    assert (tmp_path / "hung-once").exists(), tail
    assert "1 failed, 1 passed, 1 rerun" in tail, tail
    assert "FAILED test_scratch.py::test_fails" in tail, tail


def test_native_stacks_of_a_hung_test_are_written(tmp_path, monkeypatch):
    """The conftest's pre-timeout dump names the test and holds gdb's per-thread backtraces
    (of a small sleeping process here: attaching to a worker that has jaxlib loaded takes
    gdb a minute or more)."""
    import shutil

    import pytest

    from tests import conftest

    if shutil.which("gdb") is None:
        pytest.skip("gdb is not installed")
    monkeypatch.setattr(conftest, "HANG_DIR", tmp_path / "hangs")
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        dump = conftest._dump_native_stacks("tests/test_x.py::test_y", pid=sleeper.pid)
    finally:
        sleeper.kill()
        sleeper.wait()
    text = dump.read_text()
    assert text.startswith("tests/test_x.py::test_y still running")
    assert "Thread 1 " in text and "#0 " in text and "sleep" in text, text[-2000:]
