"""The active-learning runner: completes, resumes exactly, is reproducible, shards, and
rejects bad configurations before any work.

A synthetic database task keeps these fast: 1-D contexts, 3 "weights" that are a smooth
function of the context plus noise, and a cost that is the distance of the predicted weights to
the noiseless function (no simulator). One test runs the real command line on the pouring
task with the smallest sizes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bpromp_jax import acquisition, experiment

ROOT = Path(__file__).resolve().parents[1]
CONFIG = experiment.ExperimentConfig(
    strategies=("ours", "random", "gp", "conkey19"),
    n_repetitions=2,
    n_iterations=3,
    seed=3,
    predictions=("mixture_mean", "top_component"),
)
TEST_CONTEXTS = np.array([[0.1], [0.5], [0.9]])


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

    def trajectory_error(rep, index, w):
        tests = np.asarray(task.test_contexts)
        c = tests[rep, index] if tests.ndim == 3 else tests[index]
        return np.sqrt(np.mean((w - truth(c)) ** 2, axis=1))

    task = experiment.Task(
        bounds=np.array([[0.0, 1.0]]),
        covariance_prior=np.diag([0.1**2] + [1.0] * 3),
        entropy_grid=contexts,
        test_contexts=TEST_CONTEXTS,
        evaluate=evaluate,
        candidates=contexts,
        candidate_weights=weights,
        reference_cost=np.zeros(3),
        unavoidable_cost=np.array([0.0, 0.0, 1.0]),
        trajectory_error=trajectory_error,
        metadata={"task": "synthetic"},
    )
    task.calls = calls
    return task


def run(tmp_path, name, config=CONFIG, **kw):
    return experiment.run(config, synthetic_task(), tmp_path / name, progress=False, **kw)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, computed_once):
    """CONFIG's run on the synthetic task (float64) and its folder (read only)."""

    def compute():
        tmp = tmp_path_factory.mktemp("ref")
        return run(tmp, "a"), tmp / "a"

    with jax.enable_x64(True):  # computed in float64
        return computed_once("experiment-reference", compute)


def test_run_completes_and_writes_well_formed_results(reference):
    state, out = reference
    n_s, n_r, n_e = 4, 2, CONFIG.n_iterations + 1
    assert state.completed == n_e
    res = experiment.load_results(out / experiment.RESULTS)
    assert res["config"]["experiment"]["strategies"] == list(CONFIG.strategies)
    assert json.loads((out / experiment.CONFIG).read_text())["task"] == {"task": "synthetic"}
    assert res["mean_entropy"].shape == (n_s, n_r, n_e)
    assert res["cost"].shape == res["trajectory_error"].shape == (n_s, n_r, n_e, 2, 3)
    assert np.all(np.isfinite(res["mean_entropy"])) and np.all(np.isfinite(res["cost"]))
    assert np.all(np.isfinite(res["trajectory_error"]))
    assert list(res["predictions"]) == ["mixture_mean", "top_component"]
    np.testing.assert_array_equal(res["eval_at"], [2, 3, 4, 5])
    np.testing.assert_array_equal(res["unavoidable_cost"], [[0, 0, 1]] * n_r)  # per repetition
    np.testing.assert_array_equal(res["test_contexts"], [TEST_CONTEXTS] * n_r)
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


def test_every_rule_is_evaluated_on_the_same_demonstrations(reference):
    """One fit per (strategy, repetition) serves both rules: the BGMM strategies get a cost per
    rule (equal while K = 1, at 2 demonstrations; apart later), GP and Conkey19 are poured once
    and share their cost across the rules; the cost is the simulator's on the predicted weights
    and the trajectory error the task's metric on the same weights."""
    state, _ = reference
    for s in (0, 1):  # ours, random
        np.testing.assert_array_equal(state.cost[s, :, 0, 0], state.cost[s, :, 0, 1])
        assert not np.array_equal(
            state.trajectory_error[s, :, 1:, 0], state.trajectory_error[s, :, 1:, 1]
        )
    for s in (2, 3):  # gp, conkey19
        np.testing.assert_array_equal(state.cost[s, :, :, 0], state.cost[s, :, :, 1])
    # the synthetic cost is the distance to the truth: sqrt(D_w) times the RMS metric
    np.testing.assert_allclose(state.cost, np.sqrt(3) * state.trajectory_error, rtol=1e-12)


def test_pours_each_arm_once_and_only_at_eval_at(tmp_path, reference, x64):
    """--eval-at: the simulator is called at the listed stages only, with one batch of
    (2 BGMM strategies x 2 rules + GP + Conkey19) x repetitions x test contexts; the entropy and
    the trajectory error are measured at every stage and equal the full run's; a split run
    resumes to the same results."""
    full, _ = reference
    config = experiment.ExperimentConfig(**{**CONFIG.to_dict(), "eval_at": (2, 4)})
    task = synthetic_task()
    part = experiment.run(config, task, tmp_path / "e", progress=False, stop_after=2)
    assert task.calls == [6 * 2 * 3]
    task = synthetic_task()
    state = experiment.run(config, task, tmp_path / "e", progress=False, resume=True)
    assert part.completed == 2 and task.calls == [6 * 2 * 3]
    assert np.all(np.isnan(state.cost[:, :, [1, 3]]))
    np.testing.assert_array_equal(state.cost[:, :, [0, 2]], full.cost[:, :, [0, 2]])
    for k in ("trajectory_error", "mean_entropy", "X", "next_index"):
        np.testing.assert_array_equal(getattr(state, k), getattr(full, k), err_msg=k)
    res = experiment.load_results(tmp_path / "e" / experiment.RESULTS)
    np.testing.assert_array_equal(res["eval_at"], [2, 4])
    again = experiment.run(config, synthetic_task(), tmp_path / "f", progress=False)
    for k, v in state.arrays().items():
        if k not in experiment.TIMING_FIELDS:
            np.testing.assert_array_equal(getattr(again, k), v, err_msg=k)


def test_results_of_a_single_rule_release_load_with_a_rule_axis(reference, tmp_path):
    """Results files written before the rule axis (cost (S, R, I, M), no trajectory error)
    load as one rule, "mixture_mean"."""
    _, out = reference
    arrays = experiment.io.load_npz(out / experiment.RESULTS)
    arrays["cost"] = arrays["cost"][:, :, :, 0]
    for k in ("trajectory_error", "predictions", "eval_at"):
        del arrays[k]
    experiment.io.save_npz(tmp_path / "old.npz", arrays)
    res = experiment.load_results(tmp_path / "old.npz")
    assert res["cost"].shape == (4, 2, 4, 1, 3) and list(res["predictions"]) == ["mixture_mean"]
    assert np.isnan(res["trajectory_error"]).all() and res["trajectory_error"].shape == (
        4,
        2,
        4,
        1,
        3,
    )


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
    """Results without the per-evaluation timings (the shipped
    ``benchmarks/results/al_1d_cpu_faster``) load with NaN timings."""
    _, out = reference
    arrays = experiment.io.load_npz(out / experiment.CHECKPOINT)
    del arrays["seconds"], arrays["config_json"]
    state = experiment.RunState.from_arrays(arrays)
    assert state.seconds.shape == (CONFIG.n_iterations + 1, 2) and np.isnan(state.seconds).all()
    np.testing.assert_array_equal(state.cost, arrays["cost"])


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"predictions": ("median",)}, "unknown prediction 'median'"),
        ({"predictions": ()}, "at least one prediction"),
        ({"predictions": ("top_component",) * 2}, "predictions repeat"),
        ({"eval_at": (2, 30)}, r"\[30\] lie outside \[2, 5\]"),
        ({"eval_at": (1, 3)}, r"\[1\] lie outside"),
        ({"eval_at": (4, 3)}, "strictly increasing"),
        ({"eval_at": (3, 3)}, "strictly increasing"),
        ({"eval_at": ()}, "empty"),
        ({"mean_precision_prior": 0.0}, "mean_precision_prior"),
    ],
)
def test_bad_rule_stage_or_prior_raises(kw, match):
    with pytest.raises(ValueError, match=match):
        experiment.ExperimentConfig(**{**CONFIG.to_dict(), **kw})


def test_heldout_contexts_are_reproducible_interior_and_off_the_grid():
    from envs import datasets

    for task, n in (("1d", 10), ("2d", 16)):
        db = datasets.database_contexts(task)
        dc = db.shape[1]
        bounds = np.array([[0.05, 1.0]] * dc)
        axes = [np.unique(db[:, j]) for j in range(dc)]
        a = experiment.heldout_contexts(bounds, n, seed=0, margin=0.1, grid_axes=axes)
        b = experiment.heldout_contexts(bounds, n, seed=0, margin=0.1, grid_axes=axes)
        other = experiment.heldout_contexts(bounds, n, seed=1, margin=0.1, grid_axes=axes)
        np.testing.assert_array_equal(a, b)
        assert a.shape == (n, dc) and not np.array_equal(a, other)
        assert len(np.unique(a, axis=0)) == n
        inner = (a >= 0.05 + 0.095 - 1e-12) & (a <= 1.0 - 0.095 + 1e-12)
        assert inner.all()  # off the border: 10 % of the range on each side
        step = np.array([np.diff(ax).min() for ax in axes])
        for j in range(dc):  # half a grid step from every database value on every axis
            gap = np.abs(a[:, j, None] - axes[j][None]).min(axis=1)
            np.testing.assert_allclose(gap, step[j] / 2, rtol=1e-6)
        # so no test context is a database context
        assert not (np.abs(a[:, None] - db[None]).max(-1) < 1e-9).any()
    box = np.array([[0.05, 1.0], [0.05, 1.0], [0.0, 1.0]])
    c = experiment.heldout_contexts(box, 27, seed=0)
    lo, hi = box[:, 0] + 0.1 * np.ptp(box, 1), box[:, 1] - 0.1 * np.ptp(box, 1)
    assert c.shape == (27, 3) and np.all((c >= lo) & (c <= hi))
    # space-filling: every axis' thirds of the interior box hold 9 +- 2 of the 27
    thirds = np.floor(3 * (c - lo) / (hi - lo)).clip(0, 2)
    for j in range(3):
        assert np.all(np.abs(np.bincount(thirds[:, j].astype(int), minlength=3) - 9) <= 2)
    with pytest.raises(ValueError, match="do not fit apart"):
        experiment.heldout_contexts([[0.0, 1.0]], 5, grid_axes=[np.linspace(0, 1, 4)])


def test_heldout_contexts_that_snap_together_take_the_next_points_of_the_sequence():
    """On the 2-D database's grid, 16 Halton points of seed (0, 1, 2) snap two onto one grid
    midpoint: the set still holds 16 distinct contexts; a draw without such a coincidence is
    the sequence's first 16 points snapped (computed here with SciPy directly)."""
    from scipy.stats import qmc

    from envs import datasets

    db = datasets.database_contexts("2d")
    axes = [np.unique(db[:, j]) for j in range(2)]
    bounds = np.array([[0.05, 1.0]] * 2)
    lo, hi = 0.05 + 0.095, 1.0 - 0.095
    mids = [0.5 * (a[1:] + a[:-1]) for a in axes]
    mids = [m[(m >= lo) & (m <= hi)] for m in mids]

    def plain(seed):
        u = qmc.Halton(2, scramble=True, seed=np.random.default_rng(seed)).random(16)
        c = lo + u * (hi - lo)
        return np.stack([m[np.abs(c[:, j, None] - m).argmin(1)] for j, m in enumerate(mids)], 1)

    collided = plain([0, 1, 2])
    assert len(np.unique(collided, axis=0)) < 16  # the case under test
    got = experiment.heldout_contexts(bounds, 16, seed=[0, 1, 2], margin=0.1, grid_axes=axes)
    assert got.shape == (16, 2) and len(np.unique(got, axis=0)) == 16
    kept = [i for i in range(16) if not (collided[i] == collided[:i]).all(1).any()]
    np.testing.assert_array_equal(got[: len(kept)], collided[kept])  # in sequence order
    for r in range(5):
        if len(np.unique(plain([0, 0, r]), axis=0)) == 16:
            np.testing.assert_array_equal(
                experiment.heldout_contexts(bounds, 16, seed=[0, 0, r], margin=0.1, grid_axes=axes),
                plain([0, 0, r]),
            )
    with pytest.raises(ValueError, match=">= 1"):
        experiment.heldout_contexts([[0.0, 1.0]], 0)


def test_bad_configurations_raise():
    with pytest.raises(ValueError, match="n_repetitions"):
        experiment.ExperimentConfig(n_repetitions=0)
    with pytest.raises(ValueError, match="n_initial"):
        experiment.ExperimentConfig(n_initial=1)
    with pytest.raises(ValueError, match="dtype"):
        experiment.ExperimentConfig(dtype="float16")
    with pytest.raises(ValueError, match="seed must be at most 2\\^32 - 1"):
        experiment.ExperimentConfig(seed=2**32)
    with pytest.raises(ValueError, match="density_weight must be a finite number >= 0"):
        experiment.ExperimentConfig(density_weight=-1.0)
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
    with pytest.raises(ValueError, match="bogus"):
        config = experiment.ExperimentConfig(strategies=("ours", "bogus"))
        experiment.run(config, task, tmp_path / "x", progress=False)
    assert not (tmp_path / "x").exists() and task.calls == []


SHARDED = """
import sys, numpy as np, jax
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
from test_experiment import CONFIG, synthetic_task
from bpromp_jax import acquisition, experiment
assert len(jax.devices()) == 2, jax.devices()
with jax.enable_x64(True):
    a = experiment.run(CONFIG, synthetic_task(), {out!r} + "/sharded", progress=False)
np.savez({out!r} + "/sharded_state.npz", **a.arrays())
print("OK")
"""


@pytest.mark.slow
@pytest.mark.accelerator
def test_sharded_over_two_host_devices_equals_single_device(tmp_path, reference):
    """The repetitions split over 2 forced host devices give the one-device run's results."""
    code = SHARDED.format(root=str(ROOT), tests=str(ROOT / "tests"), out=str(tmp_path))
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip())  # the suite's XLA flags too (conftest.py)
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=480
    )
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stderr[-3000:]
    single, _ = reference  # the same configuration on this process's one device
    with np.load(tmp_path / "sharded_state.npz") as sharded:
        for k, v in single.arrays().items():
            if k not in experiment.TIMING_FIELDS:
                np.testing.assert_allclose(sharded[k], v, rtol=1e-9, atol=1e-12, err_msg=k)


# ------------------------------------------------------------------ the command line
def cli(*args):
    from benchmarks import active_learning

    watchdog = [] if "--stall-timeout" in args else ["--stall-timeout", "0"]  # 0: in-process
    return active_learning.main([*args, "--no-progress", *watchdog])


@pytest.mark.parametrize(
    "args, match",
    [
        (["--strategies", "ours,bogus"], "unknown strategy"),
        (["--repetitions", "0"], "n_repetitions must be >= 1"),
        (["--initial", "1"], "n_initial must be >= 2"),
        (["--data-dir", "/nonexistent/db"], "not found"),
        (["--backend", "hybrid", "--cpu-share", "1.5"], r"cpu_share must lie in \[0, 1\]"),
        (["--prediction", "mixture_mean,median"], "unknown prediction 'median'"),
        (["--prediction", "top_component,top_component"], "predictions repeat"),
        (["--eval-at", "2,x"], "entry 'x' is not an integer"),
        (["--eval-at", "2,23"], r"eval_at stages \[23\] lie outside \[2, 22\]"),
        (["--eval-at", "5,3"], "strictly increasing"),
        (["--eval-at", "3,3"], "strictly increasing"),
        (["--mean-precision-prior", "-1"], "mean_precision_prior must be a number > 0"),
        (["--strategies", "gp@0.1"], "no BGMM"),
        (["--strategies", "ours@0"], "number > 0"),
        (
            ["--strategies", "ours@0.1/top_component", "--prediction", "mixture_mean"],
            "poured with 'top_component', which is not among the run's predictions",
        ),
        (["--strategies", "ours,ours/top_component"], "fit one strategy at one prior twice"),
        (["--strategies", "ours,ours@1"], "fit one strategy at one prior twice"),
        (["--mean-precision-prior", "inf"], "mean_precision_prior must be a number > 0"),
        (["--blocks", "0"], "--blocks must be >= 1"),
        (["--seed", "-1"], "seed must be an integer >= 0, got -1"),
        (["--seed", str(2**64)], "seed must be at most 2\\^32 - 1"),
        (["--test-seed", "-1"], "test_seed must be an integer >= 0"),
        (["--test-contexts", "500"], "test_contexts 500: .* do not fit apart"),
        (["--backend", "hybrid", "--cpu-share", "nan"], "cpu_share must lie in"),
        (["--reference-demos", "0"], "reference_demos must be an integer >= 1"),
        (["--strategies", "ours,ours"], r"strategies repeat: \('ours', 'ours'\)"),
        (["--initial", "200"], "database holds 100 contexts, fewer than the 220"),
        (["--stop-after", "-1"], "--stop-after must be an integer >= 1"),
        (["--density-weight", "-1"], "density_weight must be a finite number >= 0"),
        (["--density-weight", "inf"], "density_weight must be a finite number >= 0"),
        (["--batch", "0"], "batch must be an integer >= 1"),
        (["--backend", "mjx", "--freeze-parked"], "freeze_parked acts on MuJoCo C pours only"),
        (
            ["--backend", "mjx", "--one-rollout-per-pour"],
            "one_rollout_per_pour acts on MuJoCo C pours only",
        ),
        (["--sleep"], "sleep needs one_rollout_per_pour"),
        (
            ["--backend", "hybrid", "--cpu-share", "0", "--freeze-parked"],
            "freeze_parked acts on MuJoCo C pours only; backend 'hybrid' at this cpu_share",
        ),
        (["--stall-timeout", "-5"], "stall_timeout must be a finite number >= 0"),
        (["--stall-timeout", "nan"], "stall_timeout must be a finite number >= 0"),
    ],
)
def test_cli_rejects_bad_configuration_before_any_work(tmp_path, capsys, args, match):
    """One line on stderr naming the problem (ExperimentConfig's, the task's, the folder's or
    a command-line option's), exit status 2, nothing run."""
    with pytest.raises(SystemExit, match=match) as stop:
        cli("--out", str(tmp_path / "o"), *args)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and err[0] == str(stop.value)
    assert not (tmp_path / "o" / "checkpoint.npz").exists()


@pytest.mark.parametrize("watchdog", [["--stall-timeout", "0"], []])
def test_the_script_ends_a_bad_configuration_in_one_line(tmp_path, watchdog):
    """docs/experiments.md's promise, as typed: ``--quick --mean-precision-prior inf`` (in
    process or under the watchdog) ends before any work with one line on stderr, status 2."""
    out = tmp_path / "o"
    argv = ["--quick", "--mean-precision-prior", "inf", *watchdog, "--out", str(out)]
    script = ROOT / "benchmarks" / "active_learning.py"
    done = subprocess.run(
        [sys.executable, str(script), *argv], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "error: mean_precision_prior must be a number > 0, None or 'auto', got inf"
    ]
    assert done.stdout == "" and not out.exists()


def test_cli_never_overwrites_or_misreads_a_run(tmp_path):
    """A folder with another run's results is refused without --resume (checkpoint or not),
    and a damaged checkpoint is named, before any work."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "results.npz").write_bytes(b"results of another run")
    with pytest.raises(SystemExit, match="holds a run"):
        cli("--out", str(out))
    with pytest.raises(SystemExit, match="holds results but no checkpoint"):
        cli("--out", str(out), "--resume")
    (out / "results.npz").unlink()
    (out / "checkpoint.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(SystemExit, match=r"checkpoint.npz cannot be read .*damaged"):
        cli("--out", str(out), "--resume")
    assert (out / "checkpoint.npz").read_bytes() == b"PK\x03\x04 truncated"
    with pytest.raises(ValueError, match=r"cannot be read .*damaged"):
        experiment.run(CONFIG, synthetic_task(), out, resume=True, progress=False)


def test_cli_rejects_an_output_folder_that_cannot_be_written(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(SystemExit, match="cannot be written"):
        cli("--out", str(blocker / "sub"))


def test_cli_tiny_pouring_run_writes_results_and_figures(tmp_path):
    """The real thing at its smallest: 1-D pouring, MuJoCo C, 2 strategies, both prediction
    rules, 1 repetition, 2 requests poured at 2 and 4 demonstrations, one test context (the
    grid's: a 5 % pitcher, 5 balls, so the cost is >= 45, that of its one demonstration too)."""
    out = tmp_path / "run"
    base = ["--task", "1d", "--strategies", "ours,gp", "--repetitions", "1", "--iterations", "2"]
    base += ["--test-set", "grid", "--test-contexts", "1", "--reference-demos", "1"]
    base += ["--eval-at", "2,4"]
    info = cli(*base, "--out", str(out))
    for name in ("config.json", "results.npz", "summary.json", "curves.png", "reference.npz"):
        assert (out / name).stat().st_size > 0, name
    res = experiment.load_results(out / "results.npz")
    assert res["cost"].shape == (2, 1, 3, 2, 1)
    poured = res["cost"][:, :, [0, 2]]
    assert np.all(poured >= 45) and np.all(poured <= 50) and np.isnan(res["cost"][:, :, 1]).all()
    assert np.all(res["reference_cost"] >= 45) and res["unavoidable_cost"].tolist() == [[45.0]]
    assert np.all(np.isfinite(res["trajectory_error"])) and np.all(res["trajectory_error"] > 0)
    assert set(info) >= {"ours/mixture_mean", "ours/top_component", "gp"}
    assert info["ours/mixture_mean"]["cost_mean"][1] is None  # not poured at 3
    import mujoco

    run = json.loads((out / "summary.json").read_text())["_run"]
    versions = run["versions"]
    assert versions["mujoco"] == mujoco.__version__ and versions["jax"] == jax.__version__
    assert run["host_cpu"]["model"]  # the CPU, which chaotic pours depend on (envs/SCENE.md)
    typed = " ".join(["python benchmarks/active_learning.py", *base, "--out", str(out)])
    assert run["command"].startswith(typed)  # then cli's own --no-progress --stall-timeout 0
    with pytest.raises(SystemExit, match="--resume"):
        cli(*base, "--test-contexts", "1", "--out", str(out))
    # as the watchdog's child: the command handed down is recorded, not the child's arguments
    cli(*base, "--out", str(out), "--resume", "--recorded-command", "python typed")
    assert json.loads((out / "summary.json").read_text())["_run"]["command"] == "python typed"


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


def test_the_script_hands_run_the_stall_timeout_and_a_picklable_task(monkeypatch, tmp_path):
    """main() gives experiment.run the stall timeout (--stall-timeout, else 2 s per pour of one
    evaluation, at least 900 s) and the task as picklable options that keep the demonstrator's
    pours in --out, which the watchdog's child rebuilds."""
    import pickle

    from benchmarks import active_learning as al
    from envs.task import PouringTaskOptions

    seen = []

    class Stop(Exception):
        pass

    def fake_run(config, task, out, **kw):
        seen.append((config, task, kw))
        raise Stop

    monkeypatch.setattr(experiment, "run", fake_run)
    out = tmp_path / "my runs"
    # the paper's protocol (ExperimentConfig's defaults) with both prediction rules
    paper = experiment.ExperimentConfig(predictions=("mixture_mean", "top_component"))
    for argv, name, stall in (
        (["--stall-timeout", "30"], "1d", 30.0),
        (["--task", "2d"], "2d", 5760.0),
    ):
        with pytest.raises(Stop):
            al.main([*argv, "--out", str(out), "--no-progress"])
        config, task, kw = seen[-1]
        assert kw["stall_timeout"] == stall and kw["progress"] is False
        assert isinstance(task, PouringTaskOptions) and pickle.loads(pickle.dumps(task)) == task
        assert task == PouringTaskOptions(name, reference_path=str(out / "reference.npz"))
        assert config == paper
    assert al.command_line(["--out", str(out)]) == (
        f"python benchmarks/active_learning.py --out '{out}'"
    )


def test_the_density_weight_is_recorded_only_where_it_is_set():
    """``density_weight`` is part of a run's recorded configuration (so a resume with another
    lambda is refused) and absent from the records of runs without it."""
    plain = experiment.ExperimentConfig().to_dict()
    assert "density_weight" not in plain
    with_density = experiment.ExperimentConfig(
        strategies=("ours", "ours_density"), density_weight=0.3
    ).to_dict()
    assert with_density["density_weight"] == 0.3
    assert with_density["strategies"] == ["ours", "ours_density"]


def test_the_runner_passes_the_density_weight_to_ours_density(tmp_path, x64):
    """Ours-density at lambda = 0, first in its run, asks what Ours asks first in its run (the
    same keys); a heavy lambda changes the requests. So the runner's lambda reaches the
    strategy."""
    base = {**CONFIG.to_dict(), "predictions": ("mixture_mean",)}

    def requests(name, strategies, **kw):
        config = experiment.ExperimentConfig(**{**base, "strategies": strategies, **kw})
        return run(tmp_path, name, config).next_index[0]

    ours = requests("ours", ("ours",))
    np.testing.assert_array_equal(requests("zero", ("ours_density",), density_weight=0.0), ours)
    assert not np.array_equal(requests("heavy", ("ours_density",), density_weight=50.0), ours)


def test_batch_rounds_request_the_believers_picks(tmp_path):
    """batch = 2: each round's two requests are ``select_batch``'s picks on the demonstrations
    at the round's start (with the per-repetition key the runner folds in), distinct and never
    demonstrated before; batch = 1 records no plan."""
    config = experiment.ExperimentConfig(
        strategies=("ours", "random"), n_repetitions=2, n_iterations=4, seed=5, batch=2
    )
    with jax.enable_x64(True):
        state = run(tmp_path, "b", config)
        task = synthetic_task()
        strategies = [experiment.make_strategy(n, 1) for n in config.strategies]
        key = jax.random.key(config.seed)
        for e in (0, 2):  # the round starts
            n = config.n_initial + e
            for s, strategy in enumerate(strategies):
                for r in range(config.n_repetitions):
                    x = state.X[s, r].copy()
                    x[n:] = 0.0  # what the round's start saw: later rows are padding
                    demonstrated = np.isin(task.candidates[:, 0], x[:n, 0])
                    k = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, e), s), r)
                    picks = strategy.select_batch(
                        k,
                        jnp.asarray(x),
                        n,
                        jnp.asarray(task.covariance_prior),
                        jnp.asarray(task.candidates),
                        jnp.asarray(demonstrated),
                        2,
                    )
                    np.testing.assert_array_equal(state.next_index[s, r, e : e + 2], picks)
    requested = state.next_index[:, :, :4]
    for s in range(2):
        for r in range(2):
            assert len(set(requested[s, r].tolist())) == 4
    assert "batch" in experiment.ExperimentConfig(batch=2).to_dict()
    assert "batch" not in experiment.ExperimentConfig().to_dict()
    with pytest.raises(ValueError, match="batch must be an integer"):
        experiment.ExperimentConfig(batch=0)


def test_box_rounds_demonstrate_the_believers_contexts(tmp_path, x64):
    """A box task (the 3-D case) with batch = 2: each round's two requests are
    ``select_batch_in_box``'s contexts on the demonstrations at the round's start (the runner's
    per-repetition key), and the demonstrator is asked for exactly those contexts."""
    asked = []

    def demonstrate(c, seed):
        asked.append(c.copy())
        return truth(c)

    task = synthetic_task()
    task.candidates = task.candidate_weights = None
    task.demonstrate = demonstrate
    config = experiment.ExperimentConfig(
        strategies=("ours", "random"), n_repetitions=2, n_iterations=4, seed=2, batch=2
    )
    state = experiment.run(config, task, tmp_path / "box", progress=False)
    assert np.all(state.next_index == -1)
    requested = state.next_context[:, :, :4]  # (S, R, 4, 1)
    np.testing.assert_allclose(state.X[:, :, 2:, :1], requested)
    # one demonstrator call per iteration with every (strategy, repetition)'s request
    per_call = requested.transpose(2, 0, 1, 3).reshape(-1, 1)  # (iteration, strategy, rep)
    np.testing.assert_allclose(np.concatenate(asked[1:]), per_call)
    key = jax.random.key(config.seed)
    for e in (0, 2):  # the round starts
        n = config.n_initial + e
        for s, name in enumerate(config.strategies):
            strategy = experiment.make_strategy(name, 1)
            for r in range(config.n_repetitions):
                x = state.X[s, r].copy()
                x[n:] = 0.0  # what the round's start saw: later rows are padding
                k = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, e), s), r)
                picks = strategy.select_batch_in_box(
                    k, jnp.asarray(x), n, jnp.asarray(task.covariance_prior), task.bounds, 2
                )
                np.testing.assert_allclose(requested[s, r, e : e + 2], picks, rtol=1e-9)


@pytest.mark.parametrize(
    "spec, parsed",
    [
        ("ours", ("ours", None, None)),
        ("ours@0.01", ("ours", 0.01, None)),
        ("random@auto/top_component", ("random", "auto", "top_component")),
        ("ours/mixture_mean", ("ours", None, "mixture_mean")),
    ],
)
def test_strategy_specs_parse(spec, parsed):
    assert tuple(experiment.parse_strategy(spec)) == parsed


@pytest.mark.parametrize(
    "spec, match",
    [
        ("bogus@0.1", "unknown strategy"),
        ("ours@-1", "number > 0"),
        ("ours@nan", "number > 0"),
        ("ours@x", "number > 0"),
        ("ours/median", "prediction"),
        ("gp@0.01", "no BGMM"),
        ("conkey19/top_component", "no BGMM"),
    ],
)
def test_bad_strategy_specs_are_refused(spec, match):
    with pytest.raises(ValueError, match=match):
        experiment.parse_strategy(spec)


def test_an_arm_fits_at_its_prior_and_pours_only_its_rule(tmp_path, x64):
    """``ours@0.01/top_component`` beside ``ours``: the same initial demonstrations, its own
    prior (its requests differ from Ours' at beta_0 = 1), poured under its one rule only (NaN
    cost and metric under the other); a spec that fits one strategy at one prior twice, or
    names a rule the run does not predict with, is refused."""
    arms = ("ours", "ours@0.01/top_component", "gp", "random", "random@0.01/top_component")
    config = dataclasses.replace(CONFIG, strategies=arms)
    task = synthetic_task()
    state = experiment.run(config, task, tmp_path / "arms", progress=False)
    np.testing.assert_array_equal(state.X[0, :, :2], state.X[1, :, :2])
    assert not np.array_equal(state.next_index[0], state.next_index[1])
    assert np.isnan(state.cost[1, :, :, 0]).all() and np.isfinite(state.cost[1, :, :, 1]).all()
    assert np.isnan(state.trajectory_error[1, :, :, 0]).all()
    assert np.isfinite(state.cost[0]).all() and np.isfinite(state.cost[2]).all()
    # 2 arms of ours + 1 of ours@0.01 + 1 of gp + 2 of random + 1 of random@0.01, x 2
    # repetitions x 3 test contexts per pour
    assert set(task.calls) == {7 * 2 * 3}
    strategies = experiment.build_strategies(config, 1)
    assert strategies[1].mean_precision_prior == 0.01 and strategies[0].mean_precision_prior is None
    # arms of one strategy share their draws (common random numbers): Random at another prior
    # asks exactly what Random asks, so the two differ by the prior alone
    np.testing.assert_array_equal(state.next_index[3], state.next_index[4])
    assert not np.allclose(state.trajectory_error[3, :, 1:, 1], state.trajectory_error[4, :, 1:, 1])
    for bad, match in (
        (("ours", "ours/top_component"), "twice"),
        (("ours@0.5/top_component",), "not among"),
    ):
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(CONFIG, strategies=bad, predictions=("mixture_mean",))


def test_per_repetition_test_contexts_are_poured_where_each_repetition_has_them(tmp_path, x64):
    """Test contexts (R, M, D_c): every pour of repetition r is at r's contexts, the offline
    metric sees (repetition, index) pairs of them, results keep them per repetition, and a set
    for another number of repetitions is refused before any work."""
    task = synthetic_task()
    per_rep = np.array([[[0.1], [0.5], [0.9]], [[0.3], [0.6], [0.7]]])
    task.test_contexts = per_rep
    task.unavoidable_cost = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    task.reference_cost = np.zeros((2, 3))
    poured = []
    evaluate = task.evaluate

    def recording(c, w):
        poured.append(np.array(c))
        return evaluate(c, w)

    task.evaluate = recording
    state = experiment.run(CONFIG, task, tmp_path / "per_rep", progress=False)
    # batch order (arm, repetition, test context); 6 arms
    np.testing.assert_array_equal(poured[0][:, 0], np.tile(per_rep[:, :, 0].ravel(), 6))
    # the synthetic cost is sqrt(3) x the RMS metric at the same contexts
    np.testing.assert_allclose(state.cost, np.sqrt(3) * state.trajectory_error, rtol=1e-12)
    # GP's fit has no random draw: refitted on a repetition's final demonstrations it predicts,
    # at that repetition's own contexts, the weights whose cost the run recorded
    gp = experiment.build_strategies(CONFIG, 1)[2]
    for r in range(2):
        model = gp.fit(jax.random.key(0), state.X[2, r], CONFIG.n_max, task.covariance_prior)
        w = np.asarray(gp.predict(model, per_rep[r]))
        cost = np.linalg.norm(w - truth(per_rep[r]), axis=1)
        np.testing.assert_allclose(state.cost[2, r, -1, 0], cost, rtol=1e-9)
    res = experiment.load_results(tmp_path / "per_rep" / experiment.RESULTS)
    np.testing.assert_array_equal(res["test_contexts"], per_rep)
    np.testing.assert_array_equal(res["unavoidable_cost"], task.unavoidable_cost)
    task.test_contexts = per_rep[:1]
    with pytest.raises(ValueError, match="1 repetitions, the run has 2"):
        experiment.run(CONFIG, task, tmp_path / "bad", progress=False)


def test_at_border_is_the_outer_tenth_of_each_axis():
    bounds = np.array([[0.0, 1.0], [0.0, 2.0]])
    c = np.array([[0.5, 1.0], [0.05, 1.0], [0.5, 1.85], [0.11, 0.21], [0.95, 0.5]])
    np.testing.assert_array_equal(
        acquisition.at_border(c, bounds), [False, True, True, False, True]
    )
    # the held-out contexts lie in the interior, the complement
    inside = experiment.heldout_contexts(bounds, 64, seed=[3, 1, 4])
    assert not acquisition.at_border(inside, bounds).any()


def test_cli_per_repetition_test_sets_and_demonstrator_pours(tmp_path):
    """The pouring task with its own held-out test context per repetition (distinct, in the
    interior), K = 2 demonstrator pours per test context (the floor is their mean) and the task
    metrics (GP alone at 2 demonstrations: the arms' priors and rules are tested on the
    synthetic task)."""
    from bpromp_jax import io

    out = tmp_path / "run"
    args = ["--task", "1d", "--strategies", "gp", "--prediction", "top_component"]
    args += ["--repetitions", "2", "--iterations", "0", "--test-contexts", "1"]
    args += ["--reference-demos", "2", "--eval-at", "2", "--physics", "faster", "--out", str(out)]
    cli(*args)
    res = experiment.load_results(out / "results.npz")
    assert res["test_contexts"].shape == (2, 1, 1) and res["cost"].shape == (1, 2, 1, 1, 1)
    ref = io.load_npz(out / "reference.npz")  # (K, R, M, ...)
    assert ref["cost"].shape == (2, 2, 1) and ref["trajectories"].shape[:3] == (2, 2, 1)
    np.testing.assert_allclose(res["reference_cost"], ref["cost"].mean(0))
    assert list(res["task_metric_names"]) == ["peak_tilt_error", "peak_time_error"]
    metrics = res["task_metrics"][0, :, 0, 0]  # gp: (R, M, Q)
    assert np.all(np.isfinite(metrics)) and np.all(metrics >= 0)
    assert np.isfinite(res["cost"]).all()
    tests = res["test_contexts"].reshape(-1)
    assert len(np.unique(tests)) == len(tests) and np.all((tests > 0.14) & (tests < 0.91))


def test_blocks_run_one_after_another_with_their_own_seeds_and_folders(monkeypatch, tmp_path):
    """--blocks 3: block b is the typed command with seed --seed + b in --out/block<b>, every
    block's configuration checked before the first runs, blocks.json lists them; --resume keeps
    a complete block and continues the first incomplete one; a block that stops early (e.g.
    --stop-after) ends the loop."""
    from benchmarks import active_learning as al

    out = tmp_path / "blocks"
    calls = []

    def fake_main(argv):
        a = al.parse_args(argv)
        calls.append((a.seed, a.out, a.blocks, a.recorded_command))
        if not (a.stop_after and a.seed == 11):
            Path(a.out).mkdir(parents=True, exist_ok=True)
            (Path(a.out) / "summary.json").write_text(json.dumps({"seed": a.seed}))
        return {}

    typed = ["--seed", "10", "--blocks", "3", "--out", str(out), "--strategies", "gp"]
    monkeypatch.setattr(al, "main", fake_main)
    info = al.run_blocks(al.parse_args(typed), typed)
    assert [(c[0], Path(c[1]).name, c[2]) for c in calls] == [
        (10, "block0", 1), (11, "block1", 1), (12, "block2", 1),
    ]  # fmt: skip
    assert calls[0][3] == al.command_line(typed)  # each block records the typed command
    assert [v["seed"] for v in info.values()] == [10, 11, 12]
    listing = json.loads((out / "blocks.json").read_text())
    assert [b["seed"] for b in listing["blocks"]] == [10, 11, 12]
    # resume: block 0 complete and kept, block 1 stops early, block 2 is not started
    calls.clear()
    (out / "block1" / "summary.json").unlink()
    (out / "block2" / "summary.json").unlink()
    again = [*typed, "--resume", "--stop-after", "1"]
    al.run_blocks(al.parse_args(again), again)
    assert [c[0] for c in calls] == [11]


def test_quick_refuses_the_options_it_sets(capsys):
    """--quick sets the task, repetitions, iterations, test contexts and physics itself: given
    with any of them it stops in one line naming them, before any work."""
    from benchmarks import active_learning

    with pytest.raises(SystemExit):
        active_learning.parse_args(["--quick", "--task", "2d", "--repetitions=5"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--quick sets --repetitions, --task itself" in err
    assert active_learning.parse_args(["--quick", "--seed", "3"]).repetitions == 2


def test_a_resume_with_another_configuration_names_what_differs(tmp_path, x64):
    run(tmp_path, "a", CONFIG, stop_after=1)
    other = dataclasses.replace(CONFIG, seed=4)
    with pytest.raises(
        ValueError, match=r"another configuration \(experiment.seed: 3 there, 4 here\)$"
    ):
        run(tmp_path, "a", other, resume=True)


def test_the_runner_refuses_a_resume_of_another_configuration_in_one_line(monkeypatch, tmp_path):
    """--resume of a folder another configuration checkpointed: one line naming what differs
    (a SystemExit, no traceback)."""
    from benchmarks import active_learning

    out = tmp_path / "run"
    base = ["--strategies", ",".join(CONFIG.strategies), "--repetitions", "2", "--iterations", "3"]
    base += [
        "--prediction",
        ",".join(CONFIG.predictions),
        "--out",
        str(out),
        "--stall-timeout",
        "0",
    ]
    from envs.task import PouringTaskOptions

    monkeypatch.setattr(PouringTaskOptions, "__call__", lambda self: synthetic_task())
    with jax.enable_x64(True):
        config = active_learning.experiment_config(active_learning.parse_args(base))
        experiment.run(config, synthetic_task(), out, stop_after=1, progress=False)
    with pytest.raises(SystemExit, match=r"^error: .*\(experiment.seed: 0 there, 5 here\)$"):
        active_learning.main([*base, "--seed", "5", "--resume", "--no-progress"])


def test_the_runner_builds_strategies_with_the_tasks_options_under_its_own(monkeypatch, tmp_path):
    """run() builds the strategies with ``Task.strategy_options`` (e.g. the lookahead's ProMP
    basis), its own ``strategy_options`` taking precedence key by key."""
    seen = []

    class Stop(Exception):
        pass

    def spy(config, n_context, options=None):
        seen.append(options)
        raise Stop

    monkeypatch.setattr(experiment, "build_strategies", spy)
    task = synthetic_task()
    task.strategy_options = {"lookahead": {"basis": (300, 20, 1), "n_subset": 8}}
    with pytest.raises(Stop):
        experiment.run(CONFIG, task, tmp_path / "a", progress=False)
    assert seen[-1] == {"lookahead": {"basis": (300, 20, 1), "n_subset": 8}}
    own = {"lookahead": {"n_subset": 4}, "gp": {"noise": 0.1}}
    with pytest.raises(Stop):
        experiment.run(CONFIG, task, tmp_path / "b", progress=False, strategy_options=own)
    assert seen[-1] == {"lookahead": {"basis": (300, 20, 1), "n_subset": 4}, "gp": {"noise": 0.1}}


def test_a_folder_another_process_runs_in_is_refused(tmp_path, x64):
    """While another process holds a run folder (its lock), a second run there stops at once
    with io.FolderInUse and writes nothing; once that process is killed the run goes ahead."""
    from bpromp_jax import io

    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c",
         f"import sys, time; sys.path.insert(0, {str(ROOT)!r}); from bpromp_jax import io\n"
         f"with io.folder_lock({str(out)!r}):\n    print('held', flush=True); time.sleep(120)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert holder.stdout.readline().strip() == "held"
    task = synthetic_task()
    with pytest.raises(io.FolderInUse, match="in use by another process"):
        experiment.run(CONFIG, task, out, progress=False, stop_after=1)
    assert sorted(p.name for p in out.iterdir()) == [".lock"] and task.calls == []
    holder.kill()
    holder.wait()
    experiment.run(CONFIG, task, out, progress=False, stop_after=1)
    assert (out / experiment.CHECKPOINT).exists()
