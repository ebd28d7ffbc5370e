"""envs.task: the pouring task the active-learning runner evaluates on (envs.pouring_task).

The factory builds, from a shipped run's recorded options, the task that run recorded (its
metadata, test contexts, the demonstrator's and the unavoidable cost, the database rows of its
initial demonstrations); the hybrid split, the physics options, the reference file's checks, the
offline metrics and the watchdog's allowance are tested on the parts that compute them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import envs
from bpromp_jax import experiment, io, watchdog
from envs import pouring
from envs import task as pt

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "benchmarks" / "results" / "al_1d_blocks" / "block0"


@pytest.mark.skipif(not (SHIPPED / "results.npz").is_file(), reason="the shipped run is absent")
def test_the_factory_builds_the_task_a_shipped_run_recorded(tmp_path, x64):
    """benchmarks/results/al_1d_blocks/block0 (the 1-D decision run's block 0): the factory
    with the options its config.json records builds the task it recorded, so a --resume of such
    a run finds the same configuration."""
    recorded = json.loads((SHIPPED / "config.json").read_text())
    meta, seed = recorded["task"], recorded["experiment"]["seed"]
    reference = tmp_path / pt.REFERENCE  # the run's pours at its test contexts, reused
    shutil.copy(SHIPPED / pt.REFERENCE, reference)
    task = envs.pouring_task(
        meta["task"],
        n_repetitions=recorded["experiment"]["n_repetitions"],
        seed=seed,
        backend=meta["backend"],
        physics=meta["physics"]["preset"],
        test_set=meta["test_set"],
        test_contexts=meta["test_contexts"],
        test_seed=meta["test_seed"],
        reference_demos=meta["reference_demos"],
        reference_path=reference,
    )
    assert json.loads(json.dumps(task.metadata)) == meta
    res = experiment.load_results(SHIPPED / experiment.RESULTS)
    np.testing.assert_array_equal(task.test_contexts, res["test_contexts"])
    np.testing.assert_array_equal(task.reference_cost, res["reference_cost"])
    np.testing.assert_array_equal(task.unavoidable_cost, res["unavoidable_cost"])
    rows = np.concatenate([task.candidates, task.candidate_weights], axis=1)
    initial = res["X"][:, :, : recorded["experiment"]["n_initial"]].reshape(-1, rows.shape[1])
    distance = np.abs(initial[:, None] - rows[None]).max(-1).min(-1)  # to the nearest row
    assert distance.max() < 1e-9
    assert task.task_metric_names == pt.TASK_METRICS
    assert task.strategy_options == {"lookahead": {"basis": (300, pt.N_BASIS, 1)}}


def test_hybrid_backend_pours_whole_repetitions_with_mujoco_c(monkeypatch, x64):
    """backend "hybrid": the evaluation batch (arm, repetition, test context) goes to MuJoCo C
    exactly for the last round(cpu_share * R) repetitions, for every arm and test context, so
    arms compared within a repetition share their physics."""
    np.testing.assert_array_equal(pt.cpu_repetitions("cpu", 4, 0.5), [0, 1, 2, 3])
    assert pt.cpu_repetitions("mjx", 4, 0.5).size == 0
    np.testing.assert_array_equal(pt.cpu_repetitions("hybrid", 20, 0.4), np.arange(12, 20))
    np.testing.assert_array_equal(pt.cpu_repetitions("hybrid", 4, 0.0), [])
    seen = {}

    def fake_rollout(self, contexts, trajectories, on_cpu=None):
        seen["on_cpu"] = on_cpu
        return pouring.RolloutResult(*[np.zeros(len(contexts), int)] * 6, None)

    monkeypatch.setattr(pouring.PouringEnv, "rollout", fake_rollout)
    monkeypatch.setattr(
        pt,
        "demonstrator_reference",
        lambda o, env, demo_env, c: {"contexts": c, "cost": np.zeros((1, *c.shape[:-1]))},
    )
    task = envs.pouring_task(
        "2d", backend="hybrid", n_repetitions=4, cpu_share=0.25, test_set="grid", test_contexts=2
    )
    assert task.metadata["mujoco_c_repetitions"] == [3]
    n_s, n_r, n_m = 3, 4, 4
    contexts = np.tile(task.test_contexts, (n_s * n_r, 1))
    task.evaluate(contexts, np.zeros((len(contexts), pt.N_BASIS)))
    expected = np.zeros((n_s, n_r, n_m), bool)
    expected[:, 3] = True
    np.testing.assert_array_equal(seen["on_cpu"], expected.ravel())


def test_physics_options_are_recorded_only_where_set():
    plain = pt.PouringTaskOptions(physics="faster").physics_record()
    assert plain == {"preset": "faster", "solver": "CG", "iterations": 4, "ls_iterations": 4,
                     "timestep": 0.004}  # fmt: skip
    frozen = pt.PouringTaskOptions(physics="faster", freeze_parked=True).physics_record()
    assert frozen == {**plain, "freeze_parked": True}
    asleep = pt.PouringTaskOptions(physics="faster", one_rollout_per_pour=True, sleep=True)
    expected = {**plain, "one_rollout_per_pour": True, "mujoco_flags": [["sleep", "enable"]]}
    record = asleep.physics_record()
    assert record == expected == json.loads(json.dumps(record))  # as config.json holds it


def test_the_task_pours_with_the_physics_options_it_records(monkeypatch):
    """The evaluation environment gets the preset and every physics option given."""

    class Built(Exception):
        pass

    built = []

    class Recording(pouring.PouringEnv):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            built.append(self.physics)
            raise Built  # the evaluation environment is the first one the factory makes

    monkeypatch.setattr(pouring, "PouringEnv", Recording)
    flags = dict(freeze_parked=True, one_rollout_per_pour=True, sleep=True)
    with pytest.raises(Built):
        envs.pouring_task("1d", physics="faster", **flags)
    (physics,) = built
    assert (physics.solver, physics.timestep) == ("CG", 0.004)
    assert physics.freeze_parked and physics.one_rollout_per_pour
    assert physics.mujoco_flags == (("sleep", "enable"),)


def test_a_reference_poured_with_other_physics_is_refused(tmp_path):
    """reference.npz records the physics its demonstrator cost was poured with; a run with
    other physics, other pour counts or other contexts refuses it before any pour (a file
    without the record is taken as it is)."""
    contexts = np.array([[0.3], [0.7]])
    base = {"contexts": contexts, "trajectories": np.zeros((3, 2, 3, 1)), "cost": np.zeros((3, 2))}
    path = tmp_path / pt.REFERENCE
    options = pt.PouringTaskOptions(physics="faster", reference_path=path)
    default = json.dumps(pt.PouringTaskOptions().physics_record(), sort_keys=True)
    io.save_npz(path, {**base, "physics_json": default})
    with pytest.raises(pt.ReferenceMismatch, match="was poured with the physics"):
        pt.demonstrator_reference(options, None, None, contexts)
    io.save_npz(path, base)  # without the physics record
    ref = pt.demonstrator_reference(options, None, None, contexts)
    np.testing.assert_array_equal(ref["contexts"], contexts)
    same = json.dumps(options.physics_record(), sort_keys=True)
    io.save_npz(path, {**base, "physics_json": same})
    np.testing.assert_array_equal(
        pt.demonstrator_reference(options, None, None, contexts)["cost"], np.zeros((3, 2))
    )
    one = pt.PouringTaskOptions(physics="faster", reference_demos=1, reference_path=path)
    with pytest.raises(pt.ReferenceMismatch, match="this run needs 1 per test context"):
        pt.demonstrator_reference(one, None, None, contexts)
    with pytest.raises(pt.ReferenceMismatch, match="holds other test contexts"):
        pt.demonstrator_reference(options, None, None, contexts + 0.1)


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(backend="gpu"), "backend must be one of"),
        (dict(cpu_share=float("nan"), backend="hybrid"), r"cpu_share must lie in \[0, 1\]"),
        (dict(reference_demos=0), "reference_demos must be an integer >= 1"),
        (dict(test_seed=2**32), r"test_seed must be at most 2\^32 - 1"),
        (dict(seed=-1), "seed must be an integer >= 0, got -1"),
        (dict(backend="mjx", freeze_parked=True), "freeze_parked acts on MuJoCo C pours only"),
        (dict(sleep=True), "sleep needs one_rollout_per_pour"),
        (dict(test_contexts=500), "test_contexts 500: .* do not fit apart"),
        (dict(data_dir="/nonexistent/db"), "not found"),
    ],
)
def test_bad_options_are_named_before_any_pour(options, match):
    with pytest.raises(ValueError, match=match):
        pt.PouringTaskOptions(**options).check()


def test_a_database_too_small_for_the_run_is_named():
    pt.PouringTaskOptions().check(n_max=100)  # the 1-D database holds 100 contexts
    with pytest.raises(ValueError, match="holds 100 contexts, fewer than the 101 demonstrations"):
        pt.PouringTaskOptions().check(n_max=101)


def test_the_watchdog_allows_each_evaluation_its_pours():
    """The default stall timeout is 2 s per pour of one evaluation (at least 900 s), so that a
    large evaluation on 2 cores is never taken for a hang: 2-D, 4 strategies x 2 rules of the
    BGMM ones = 6 arms x 20 repetitions x 16 held-out contexts = 1,920 pours, plus the 3
    demonstrator pours at each of the 20 x 16 contexts that come before the first checkpoint
    = 2,880 -> 5,760 s; 3-D on the 2 x 2 x 2 grid with Random and GP only: (2 + 1) x 5 x 8
    pours + 10 x 2 x 5 demonstrations + 3 x 8 demonstrator pours = 244 -> 900 s."""
    rules = ("mixture_mean", "top_component")
    config = experiment.ExperimentConfig(predictions=rules)
    pours = pt.PouringTaskOptions("2d").pours_per_evaluation(config)
    assert (pours, watchdog.allowance(pours)) == (2880, 5760)
    config = experiment.ExperimentConfig(("random", "gp"), n_repetitions=5, predictions=rules)
    options = pt.PouringTaskOptions("3d", n_repetitions=5, test_set="grid", test_contexts=2)
    pours = options.pours_per_evaluation(config)
    assert (pours, watchdog.allowance(pours)) == (244, 900)


def test_peak_errors_against_the_mean_of_the_demonstrations():
    """The task metrics: |peak tilt - mean demonstrated peak| and |time of the peak - mean
    demonstrated time| (step t ends at (t + 1) dt, so the step index times dt differs by a
    constant that cancels); the 3-D task reads the tilt back from the TCP poses."""
    t = np.linspace(0.0, 1.0, 51)
    executed = (1.5 * np.exp(-((t - 0.5) ** 2) / 0.01))[None, :, None]  # peak 1.5 at step 25
    demos = np.stack([1.6 * np.exp(-((t - c) ** 2) / 0.01) for c in (0.3, 0.8)])[:, None, :, None]
    errors = pt.peak_errors(executed, demos, "1d", dt=0.02)
    np.testing.assert_allclose(errors[0, 0], 0.1, atol=1e-12)
    np.testing.assert_allclose(errors[0, 1], abs(25 - (15 + 40) / 2) * 0.02)  # peak steps
    env = pouring.PouringEnv("3d", "cpu")
    theta = np.linspace(0.0, 2.0, 30)[None]
    poses = env.tilt_to_command(theta, np.array([0.4]))
    np.testing.assert_allclose(pt.tilt_angles(poses, "3d"), theta, atol=2e-3)  # float32 IK maths


def test_the_task_gives_the_lookahead_its_promp_basis():
    """The lookahead measures the epistemic variance through the task's ProMP basis; a task
    without a basis gives no options."""
    meta = {"n_steps": 300, "n_basis": pt.N_BASIS, "control_dim": 1}
    assert pt.strategy_options(meta) == {"lookahead": {"basis": (300, 20, 1)}}
    assert pt.strategy_options({}) == {}
    config = experiment.ExperimentConfig(
        strategies=("lookahead@auto/top_component", "ours"), predictions=("top_component",)
    )
    lookahead, ours = experiment.build_strategies(config, 1, pt.strategy_options(meta))
    assert lookahead.basis == (300, 20, 1) and lookahead.mean_precision_prior == "auto"
    assert ours.mean_precision_prior is None


def test_the_default_test_contexts_follow_the_test_set():
    """Both held-out sets default to the task's held-out count, the grid to its values per
    axis."""
    for task in ("1d", "2d", "3d"):
        defaults = (("heldout", pt.HELDOUT_COUNT), ("heldout-shared", pt.HELDOUT_COUNT))
        for test_set, count in (*defaults, ("grid", pt.GRID_COUNT)):
            assert pt.PouringTaskOptions(task=task, test_set=test_set).n_test == count[task]


def test_the_console_scripts_end_with_status_0():
    """The console scripts' entry points return None (a returned dict or path would be
    printed and end the process with status 1)."""
    import importlib
    import inspect
    import tomllib

    scripts = tomllib.loads(Path("pyproject.toml").read_text())["project"]["scripts"]
    for target in scripts.values():
        module, name = target.split(":")
        entry = getattr(importlib.import_module(module), name)
        assert inspect.signature(entry).return_annotation in (None, "None", int, "int"), target


def test_a_reference_stopped_between_chunks_continues_from_its_last_chunk(tmp_path, monkeypatch):
    """The demonstrator reference pours in chunks of REFERENCE_CHUNK and keeps the pours so far
    in reference.partial.npz: stopped after two chunks and run again, it pours only the rest,
    ends with what an uninterrupted reference gives (the whole batch's variability is drawn at
    once with the run's seed; the fake demonstrator here is row by row, so that is one call
    on the whole batch), and the partial file is gone; a partial file of other contexts is
    refused."""
    from types import SimpleNamespace

    import envs.demonstrator as demonstrator
    from envs.demo_policy import DemoParams

    asked = []

    def fake_demonstrate(env, contexts, seed=0, params=None, **kw):  # no physics
        if params is None:
            params = DemoParams.sample(np.random.default_rng(seed), len(contexts))
        asked.append(len(contexts))
        return SimpleNamespace(trajectories=contexts[:, None, :1] + params.v_fast[:, None, None])

    class FakeEnv:
        def __init__(self, stop_after=None):
            self.calls, self.stop_after = 0, stop_after

        def rollout(self, c, trajectories):
            self.calls += 1
            if self.stop_after is not None and self.calls > self.stop_after:
                raise KeyboardInterrupt
            return SimpleNamespace(cost=10.0 * trajectories[:, -1, 0])

    monkeypatch.setattr(demonstrator, "demonstrate", fake_demonstrate)
    monkeypatch.setattr(pt, "REFERENCE_CHUNK", 4)
    contexts = np.linspace(0.1, 0.9, 5)[:, None]  # 3 demonstrations each: 15 rows, 4 chunks
    path, partial = tmp_path / pt.REFERENCE, tmp_path / "reference.partial.npz"
    options = pt.PouringTaskOptions(physics="faster", reference_path=path)
    with pytest.raises(KeyboardInterrupt):
        pt.demonstrator_reference(options, FakeEnv(stop_after=2), None, contexts)
    assert len(io.load_npz(partial)["cost"]) == 8 and not path.exists()
    asked.clear()
    ref = pt.demonstrator_reference(options, FakeEnv(), None, contexts)
    assert asked == [4, 3] and not partial.exists() and path.exists()
    whole = fake_demonstrate(None, np.tile(contexts, (3, 1)), seed=options.reference_seed())
    np.testing.assert_array_equal(ref["trajectories"].reshape(15, 1, 1), whole.trajectories)
    np.testing.assert_array_equal(ref["cost"], 10.0 * whole.trajectories[:, -1, 0].reshape(3, 5))
    path.unlink()
    with pytest.raises(KeyboardInterrupt):  # a partial of this reference, then of others
        pt.demonstrator_reference(options, FakeEnv(stop_after=1), None, contexts)
    kept = io.load_npz(partial)
    for change in ({"batch": np.zeros((15, 1))}, {"seed": kept["seed"] + 1}, {"cost": np.zeros(5)}):
        io.save_npz(partial, {**kept, **change})
        with pytest.raises(pt.ReferenceMismatch, match="part of a reference"):
            pt.demonstrator_reference(options, FakeEnv(), None, contexts)
