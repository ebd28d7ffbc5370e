"""The stall watchdog: bpromp_jax.watchdog restarts a hung command and its child dies with it;
experiment.run(..., stall_timeout=...) runs the experiment in such a child and ends as the
in-process run does (the same results, the same errors)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from bpromp_jax import experiment, watchdog
from tests.test_experiment import synthetic_task

ROOT = Path(__file__).resolve().parents[1]
SMALL = experiment.ExperimentConfig(
    strategies=("random", "gp"), n_repetitions=2, n_iterations=2, seed=1
)


def test_supervisor_restarts_a_hung_run_from_its_checkpoint(tmp_path):
    """A worker that hangs on its first start (no checkpoint progress) is killed after the
    stall timeout and started again; the second start finishes."""
    ckpt, marker = tmp_path / "checkpoint.npz", tmp_path / "started"
    code = (
        "import pathlib, sys, time\n"
        f"m = pathlib.Path({str(marker)!r})\n"
        "if not m.exists():\n"
        "    m.write_text('1'); time.sleep(60)\n"
        f"pathlib.Path({str(ckpt)!r}).write_text('done')\n"
    )
    t0 = time.monotonic()
    status = watchdog.supervise([sys.executable, "-c", code], ckpt, stall_s=1.0, poll_s=0.1)
    assert status == 0 and ckpt.read_text() == "done"
    assert time.monotonic() - t0 < 30  # the hung first start was killed
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    assert watchdog.supervise(sleeper, ckpt, 0.5, max_restarts=1, poll_s=0.1) == 1


def _gone(pid: int) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie nobody has reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_the_watchdogs_child_dies_with_it(tmp_path):
    """kill -9 of the watchdog's own process ends its working child too, so no orphan keeps
    writing the run's folder."""
    script = (
        "import sys; sys.path.insert(0, {root!r}); from bpromp_jax import watchdog;"
        "watchdog.supervise([sys.executable, '-c', 'import time; time.sleep(120)'], "
        "__import__('pathlib').Path({ckpt!r}), stall_s=1000)"
    ).format(root=str(ROOT), ckpt=str(tmp_path / "checkpoint.npz"))
    parent = subprocess.Popen([sys.executable, "-c", script])
    child = None
    for _ in range(300):  # the sleeping child (not a short-lived helper of an import)
        found = subprocess.run(["pgrep", "-P", str(parent.pid)], capture_output=True, text=True)
        for pid in map(int, found.stdout.split()):
            with contextlib.suppress(FileNotFoundError):
                if b"time.sleep(120)" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    child = pid
        if child is not None:
            break
        time.sleep(0.1)
    assert child is not None, "the watchdog started no child"
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    for _ in range(50):
        if _gone(child):
            break
        time.sleep(0.1)
    assert _gone(child)


@pytest.mark.parametrize(
    "value, ok",
    [(None, None), (0, 0.0), (30, 30.0), (-5, False), (float("nan"), False), (True, False),
     ("x", False), (float("inf"), False)],
)  # fmt: skip
def test_stall_timeouts_are_checked(value, ok):
    if ok is False:
        with pytest.raises(ValueError, match="stall_timeout must be a finite number >= 0"):
            watchdog.check_stall_timeout(value)
    else:
        assert watchdog.check_stall_timeout(value) == ok


def test_the_default_allowance_is_2_s_per_pour_and_at_least_900_s():
    assert watchdog.allowance(100) == 900.0 and watchdog.allowance(2880) == 5760.0


#: the hang test's stall timeout (s): over twice what a start of the child takes to its first
#: checkpoint on 2 loaded cores (about 6 s: Python, JAX, the strategies' programs from the
#: compilation cache); a start slower than that is killed and started again, costing only time
HANG_STALL_S = 15
#: how long the hung evaluation sleeps (s): many stall timeouts, so that under a watchdog that
#: never kills it wakes up, and the test fails on that instead of running into pytest's timeout
HANG_S = 150


def hanging_task(folder: str) -> experiment.Task:
    """The synthetic task; in the first process to reach a second evaluation, that evaluation's
    pours sleep HANG_S without progress, as in the XLA:CPU hang. Every process that builds the
    task leaves ``built-<pid>`` in ``folder``; the hung one leaves ``hung``, and ``woke`` should
    its sleep end."""
    folder = Path(folder)
    (folder / f"built-{os.getpid()}").touch()
    task = synthetic_task()
    evaluate, calls = task.evaluate, []

    def evaluate_or_hang(c, w):
        calls.append(1)
        if len(calls) == 2 and not (folder / "hung").exists():
            (folder / "hung").touch()
            time.sleep(HANG_S)
            (folder / "woke").touch()
        return evaluate(c, w)

    task.evaluate = evaluate_or_hang
    return task


@pytest.mark.slow
def test_a_supervised_run_restarted_after_a_hang_equals_the_in_process_run(tmp_path, capfd):
    """run(..., stall_timeout) in a child process that hangs after its first checkpoint: the
    watchdog kills it (it never wakes up) and starts another, which resumes; the results equal
    those of the same run in this process, and the returned state is the checkpoint's."""
    folder = tmp_path / "task"
    folder.mkdir()
    with jax.enable_x64(True):
        here = experiment.run(SMALL, synthetic_task(), tmp_path / "here", progress=False)
        factory = functools.partial(hanging_task, str(folder))
        there = experiment.run(
            SMALL, factory, tmp_path / "there", progress=False, stall_timeout=HANG_STALL_S
        )
    assert (folder / "hung").exists(), "no process hung"
    assert not (folder / "woke").exists(), "the hung process was not killed"
    assert len(list(folder.glob("built-*"))) >= 2  # a restarted process finished the run
    assert "no evaluation finished in" in capfd.readouterr().err
    res_here = experiment.load_results(tmp_path / "here" / experiment.RESULTS)
    res_there = experiment.load_results(tmp_path / "there" / experiment.RESULTS)
    for key, value in res_here.items():
        if key not in ("config", *experiment.TIMING_FIELDS):
            np.testing.assert_array_equal(res_there[key], value, err_msg=key)
    assert there.completed == here.completed == SMALL.n_iterations + 1


def test_a_supervised_run_raises_the_childs_error_in_one_line(tmp_path, x64):
    """The child's ConfigurationMismatch (a resume of another configuration) is raised in the
    parent with its class and message; the child's traceback is its cause. A Task of closures
    cannot be handed to a child: refused before any work."""
    out = tmp_path / "run"
    experiment.run(SMALL, synthetic_task(), out, stop_after=1, progress=False)
    other = dataclasses.replace(SMALL, seed=2)
    with pytest.raises(experiment.ConfigurationMismatch, match=r"seed: 1 there, 2 here\)$") as e:
        experiment.run(other, synthetic_task, out, resume=True, progress=False, stall_timeout=600)
    assert isinstance(e.value.__cause__, watchdog.ChildError)
    assert "Traceback" in str(e.value.__cause__)
    with pytest.raises(ValueError, match="picklable"):
        experiment.run(SMALL, synthetic_task(), tmp_path / "b", progress=False, stall_timeout=60)
    with pytest.raises(FileExistsError, match="holds a run"):  # checked before a child starts
        experiment.run(SMALL, synthetic_task, out, progress=False, stall_timeout=60)
