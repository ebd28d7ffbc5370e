"""The active-learning runner: completes, resumes exactly, is reproducible, shards, and
rejects bad configurations before any work.

A synthetic database task keeps these fast: 1-D contexts, 3 "weights" that are a smooth
function of the context plus noise, and a cost that is the distance of the predicted weights to
the noiseless function (no simulator). One test runs the real command line on the pouring
task with the smallest sizes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from bpromp_jax import experiment

ROOT = Path(__file__).resolve().parents[1]
CONFIG = experiment.ExperimentConfig(
    strategies=("ours", "random", "gp", "conkey19"), n_repetitions=2, n_iterations=3, seed=3
)


def truth(c):
    c = c[:, 0]
    return np.stack([np.sin(3 * c), c**2, 1.0 - c], axis=1)


def synthetic_task(n_candidates: int = 25) -> experiment.Task:
    rng = np.random.default_rng(0)
    contexts = np.linspace(0.0, 1.0, n_candidates)[:, None]
    weights = truth(contexts) + 0.01 * rng.standard_normal((n_candidates, 3))
    calls = []

    def evaluate(c, w):
        calls.append(len(c))
        return np.linalg.norm(w - truth(c), axis=1)

    task = experiment.Task(
        bounds=np.array([[0.0, 1.0]]),
        covariance_prior=np.diag([0.1**2] + [1.0] * 3),
        entropy_grid=contexts,
        test_contexts=np.array([[0.1], [0.5], [0.9]]),
        evaluate=evaluate,
        candidates=contexts,
        candidate_weights=weights,
        metadata={"task": "synthetic"},
    )
    task.calls = calls
    return task


def run(tmp_path, name, config=CONFIG, **kw):
    return experiment.run(config, synthetic_task(), tmp_path / name, progress=False, **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ref")
    with jax.enable_x64(True):
        return run(tmp, "a"), tmp / "a"


def test_run_completes_and_writes_well_formed_results(reference):
    state, out = reference
    n_s, n_r, n_e = 4, 2, CONFIG.n_iterations + 1
    assert state.completed == n_e
    res = experiment.load_results(out / experiment.RESULTS)
    assert res["config"]["experiment"]["strategies"] == list(CONFIG.strategies)
    assert json.loads((out / experiment.CONFIG).read_text())["task"] == {"task": "synthetic"}
    assert res["mean_entropy"].shape == (n_s, n_r, n_e)
    assert res["cost"].shape == (n_s, n_r, n_e, 3)
    assert np.all(np.isfinite(res["mean_entropy"])) and np.all(np.isfinite(res["cost"]))
    np.testing.assert_array_equal(res["n_demos"], [2, 3, 4, 5])
    # every strategy requested new, distinct database contexts; X holds them
    idx = res["next_index"][:, :, :-1]
    assert np.all(idx >= 0)
    task = synthetic_task()
    for s in range(n_s):
        for r in range(n_r):
            rows = res["X"][s, r]
            assert len(np.unique(rows[:, 0])) == CONFIG.n_max  # no context twice
            np.testing.assert_allclose(rows[2:, 0], task.candidates[idx[s, r], 0])
            np.testing.assert_allclose(rows[2:, 1:], task.candidate_weights[idx[s, r]])
            assert res["exclude"][s, r].sum() == CONFIG.n_max
    # the initial demonstrations are shared by all strategies of a repetition
    np.testing.assert_array_equal(
        res["X"][:, :, :2], np.broadcast_to(res["X"][:1, :, :2], (4, 2, 2, 4))
    )
    # every evaluation timed its model step and its simulator work, within the run's time
    assert res["seconds"].shape == (n_e, 2) and np.all(res["seconds"] > 0)
    assert res["seconds"].sum() <= res["elapsed"] + 1e-6
    # the entropy map of repetition 0 averages to the recorded mean
    np.testing.assert_allclose(res["entropy_map"].mean(-1), res["mean_entropy"][:, 0], rtol=1e-10)


def test_more_demonstrations_lower_the_cost_and_the_entropy(reference):
    """Learning happens: with 5 demonstrations every BGMM-based strategy predicts the smooth
    function better than with 2, and the epistemic entropy falls."""
    state, _ = reference
    for s in (0, 1):
        assert state.cost[s, :, -1].mean() < state.cost[s, :, 0].mean()
        assert state.mean_entropy[s, :, -1].mean() < state.mean_entropy[s, :, 0].mean()


def test_ours_requests_the_argmax_of_the_entropy_map(reference):
    state, _ = reference
    task = synthetic_task()
    for e in range(CONFIG.n_iterations):
        values = state.entropy_map[0, e].copy()
        used = state.X[0, 0, : 2 + e, 0]
        values[np.isin(task.candidates[:, 0], used)] = -np.inf
        assert state.next_index[0, 0, e] == np.argmax(values)


def test_same_seed_same_results_other_seed_differs(tmp_path, reference, x64):
    state, _ = reference
    again = run(tmp_path, "b")
    for k, v in state.arrays().items():
        if k not in experiment.TIMING_FIELDS:
            np.testing.assert_array_equal(getattr(again, k), v, err_msg=k)
    other = run(tmp_path, "c", experiment.ExperimentConfig(**{**CONFIG.to_dict(), "seed": 4}))
    assert not np.array_equal(other.X, state.X)


def test_resume_after_interruption_equals_uninterrupted(tmp_path, reference, x64):
    state, _ = reference
    part = run(tmp_path, "d", stop_after=2)
    assert part.completed == 2 and not (tmp_path / "d" / experiment.RESULTS).exists()
    with pytest.raises(FileExistsError, match="resume"):
        run(tmp_path, "d")
    other = experiment.ExperimentConfig(**{**CONFIG.to_dict(), "n_iterations": 4})
    with pytest.raises(ValueError, match="another configuration"):
        run(tmp_path, "d", other, resume=True)
    resumed = run(tmp_path, "d", resume=True)
    for k, v in state.arrays().items():
        if k not in experiment.TIMING_FIELDS:
            np.testing.assert_array_equal(getattr(resumed, k), v, err_msg=k)


def test_checkpoint_without_timings_still_loads(reference):
    """Checkpoints written before the per-evaluation timings resume with NaN timings."""
    _, out = reference
    arrays = experiment.io.load_npz(out / experiment.CHECKPOINT)
    del arrays["seconds"], arrays["config_json"]
    state = experiment.RunState.from_arrays(arrays)
    assert state.seconds.shape == (CONFIG.n_iterations + 1, 2) and np.isnan(state.seconds).all()
    np.testing.assert_array_equal(state.cost, arrays["cost"])


def test_bad_configurations_raise():
    with pytest.raises(ValueError, match="n_repetitions"):
        experiment.ExperimentConfig(n_repetitions=0)
    with pytest.raises(ValueError, match="n_initial"):
        experiment.ExperimentConfig(n_initial=1)
    with pytest.raises(ValueError, match="dtype"):
        experiment.ExperimentConfig(dtype="float16")
    with pytest.raises(ValueError, match="repeat"):
        experiment.ExperimentConfig(strategies=("ours", "ours"))
    task = synthetic_task(n_candidates=4)
    with pytest.raises(ValueError, match="fewer than"):
        task.validate(CONFIG)
    task = synthetic_task()
    task.test_contexts = np.array([[0.1, 0.2]])
    with pytest.raises(ValueError, match="test_contexts"):
        task.validate(CONFIG)


def test_unknown_strategy_stops_before_any_work(tmp_path):
    task = synthetic_task()
    config = experiment.ExperimentConfig(strategies=("ours", "bogus"))
    with pytest.raises(ValueError, match="bogus"):
        experiment.run(config, task, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists() and task.calls == []


SHARDED = """
import sys, numpy as np, jax
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
from test_experiment import CONFIG, synthetic_task
from bpromp_jax import experiment
assert len(jax.devices()) == 2, jax.devices()
with jax.enable_x64(True):
    a = experiment.run(CONFIG, synthetic_task(), {out!r} + "/sharded", progress=False)
    b = experiment.run(CONFIG, synthetic_task(), {out!r} + "/single", progress=False,
                       devices=jax.devices()[:1])
for k, v in a.arrays().items():
    if k not in experiment.TIMING_FIELDS:
        np.testing.assert_allclose(getattr(b, k), v, rtol=1e-9, atol=1e-12, err_msg=k)
print("OK")
"""


@pytest.mark.slow
def test_sharded_over_two_host_devices_equals_single_device(tmp_path):
    code = SHARDED.format(root=str(ROOT), tests=str(ROOT / "tests"), out=str(tmp_path))
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=480
    )
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stderr[-3000:]


# ------------------------------------------------------------------ the command line
def cli(*args):
    from benchmarks import active_learning

    return active_learning.main([*args, "--no-progress", "--stall-timeout", "0"])


@pytest.mark.parametrize(
    "args, match",
    [
        (["--strategies", "ours,bogus"], "unknown strategy"),
        (["--repetitions", "0"], "--repetitions must be >= 1"),
        (["--initial", "1"], "--initial must be >= 2"),
        (["--data-dir", "/nonexistent/db"], "not found"),
        (["--backend", "hybrid", "--cpu-share", "1.5"], r"--cpu-share must lie in \[0, 1\]"),
    ],
)
def test_cli_rejects_bad_configuration_before_any_work(tmp_path, args, match):
    with pytest.raises(SystemExit, match=match):
        cli("--out", str(tmp_path / "o"), *args)
    assert not (tmp_path / "o" / "checkpoint.npz").exists()


def test_cli_rejects_an_output_folder_that_cannot_be_written(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(SystemExit, match="cannot be written"):
        cli("--out", str(blocker / "sub"))


def test_cli_tiny_pouring_run_writes_results_and_figures(tmp_path):
    """The real thing at its smallest: 1-D pouring, MuJoCo C, 2 strategies, 1 repetition,
    1 request, one test context (a 5 % pitcher: 5 balls, so the cost is >= 45)."""
    out = tmp_path / "run"
    base = ["--task", "1d", "--strategies", "ours,gp", "--repetitions", "1", "--iterations", "1"]
    info = cli(*base, "--test-contexts", "1", "--out", str(out))
    for name in ("config.json", "results.npz", "summary.json", "curves.png", "curves.pdf"):
        assert (out / name).stat().st_size > 0, name
    res = experiment.load_results(out / "results.npz")
    assert res["cost"].shape == (2, 1, 2, 1)
    assert np.all(res["cost"] >= 45) and np.all(res["cost"] <= 50)
    assert set(info) >= {"ours", "gp"}
    import mujoco

    run = json.loads((out / "summary.json").read_text())["_run"]
    versions = run["versions"]
    assert versions["mujoco"] == mujoco.__version__ and versions["jax"] == jax.__version__
    assert run["host_cpu"]["model"]  # the CPU, which chaotic pours depend on (envs/SCENE.md)
    with pytest.raises(SystemExit, match="--resume"):
        cli(*base, "--test-contexts", "1", "--out", str(out))


def test_hybrid_backend_pours_whole_repetitions_with_mujoco_c(monkeypatch, x64):
    """--backend hybrid: the evaluation batch (strategy, repetition, test context) goes to
    MuJoCo C exactly for the last round(cpu_share * R) repetitions, for every strategy and test
    context, so strategies compared within a repetition share their physics."""
    from benchmarks import active_learning as al
    from envs import pouring

    np.testing.assert_array_equal(al.cpu_repetitions("cpu", 4, 0.5), [0, 1, 2, 3])
    assert al.cpu_repetitions("mjx", 4, 0.5).size == 0
    np.testing.assert_array_equal(al.cpu_repetitions("hybrid", 20, 0.4), np.arange(12, 20))
    np.testing.assert_array_equal(al.cpu_repetitions("hybrid", 4, 0.0), [])
    seen = {}

    def fake_rollout(self, contexts, trajectories, on_cpu=None):
        seen["on_cpu"] = on_cpu
        return pouring.RolloutResult(*[np.zeros(len(contexts), int)] * 6, None)

    monkeypatch.setattr(pouring.PouringEnv, "rollout", fake_rollout)
    a = al.parse_args(["--task", "2d", "--backend", "hybrid", "--repetitions", "4"])
    a.cpu_share, a.test_contexts = 0.25, 2
    task = al.build_task(a)
    assert task.metadata["mujoco_c_repetitions"] == [3]
    n_s, n_r, n_m = 3, 4, 4
    contexts = np.tile(task.test_contexts, (n_s * n_r, 1))
    task.evaluate(contexts, np.zeros((len(contexts), al.N_BASIS)))
    expected = np.zeros((n_s, n_r, n_m), bool)
    expected[:, 3] = True
    np.testing.assert_array_equal(seen["on_cpu"], expected.ravel())


def test_box_task_searches_the_box_and_asks_the_demonstrator(tmp_path, x64):
    """A task without a database (the 3-D case): every strategy returns a context inside the
    box, and the demonstrator's answer for exactly that context is appended."""
    asked = []

    def demonstrate(c, seed):
        asked.append((c.copy(), seed))
        return truth(c)

    task = synthetic_task()
    task.candidates = task.candidate_weights = None
    task.demonstrate = demonstrate
    config = experiment.ExperimentConfig(
        strategies=("ours", "gp"), n_repetitions=2, n_iterations=2, seed=5
    )
    state = experiment.run(config, task, tmp_path / "box", progress=False)
    assert state.exclude.shape == (2, 2, 0) and np.all(state.next_index == -1)
    nxt = state.next_context[:, :, :-1, 0]
    assert np.all((nxt >= 0.0) & (nxt <= 1.0))
    # the initial call (both repetitions' 2 demos) and one call per request, seeded apart
    assert [len(c) for c, _ in asked] == [4, 4, 4] and len({s for _, s in asked}) == 3
    np.testing.assert_allclose(state.X[:, :, 2:, 0], nxt)
    np.testing.assert_allclose(state.X[:, :, 2:, 1:], truth(nxt.reshape(-1, 1)).reshape(2, 2, 2, 3))
    # Ours asks where its entropy is high: never at an existing demonstration
    first = state.X[0, :, :2, 0]
    assert np.all(np.abs(nxt[0, :, 0][:, None] - first).min(axis=1) > 0.05)


def test_supervisor_restarts_a_hung_run_from_its_checkpoint(tmp_path):
    """A worker that hangs on its first start (no checkpoint progress) is killed after the
    stall timeout and started again; the second start finishes."""
    from benchmarks.active_learning import supervise

    ckpt, marker = tmp_path / "checkpoint.npz", tmp_path / "started"
    code = (
        "import pathlib, sys, time\n"
        f"m = pathlib.Path({str(marker)!r})\n"
        "if not m.exists():\n"
        "    m.write_text('1'); time.sleep(60)\n"
        f"pathlib.Path({str(ckpt)!r}).write_text('done')\n"
    )
    t0 = __import__("time").monotonic()
    status = supervise([sys.executable, "-c", code], ckpt, stall_s=1.0, poll_s=0.1)
    assert status == 0 and ckpt.read_text() == "done"
    assert __import__("time").monotonic() - t0 < 30  # the hung first start was killed
    assert (
        supervise(
            [sys.executable, "-c", "import time; time.sleep(60)"],
            ckpt,
            0.5,
            max_restarts=1,
            poll_s=0.1,
        )
        == 1
    )
