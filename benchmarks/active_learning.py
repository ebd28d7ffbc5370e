"""Active learning on the pouring task: the paper's Figs. 4-7 with all four strategies.

Protocol (paper Sec. V-A): ``--initial`` (2) demonstrations at random contexts, then
``--iterations`` (20) requested ones, ``--repetitions`` (20) repetitions with different initial
demonstrations, strategies Ours / Random / GP / Conkey19. The 1-D and 2-D tasks draw their
demonstrations from the shipped databases (``envs/data``; one demonstration per context, a
context is requested at most once); the 3-D task generates them on request with the scripted
demonstrator (MuJoCo C) and every strategy searches the context box continuously.

Measured after every new demonstration (``n_demos`` = 2 .. 22):

* the mean epistemic entropy H_lower over the context space: the database contexts (1-D: 100,
  2-D: 20 x 20) or a 10^3 grid (3-D), of the BGMM fitted to each strategy's demonstrations;
* the task cost |in_mug - desired| of each strategy's predicted trajectory, executed in the
  simulator at ``--test-contexts`` evenly spaced contexts per axis of the box (a tensor grid
  including the corners, where extrapolation is hardest), all (strategy, repetition, test
  context) pours of one evaluation in one simulator batch.

Outputs in ``--out``: ``config.json`` (the resolved configuration), ``checkpoint.npz`` (after
every evaluation; ``--resume`` continues it), ``results.npz`` (the raw per-evaluation results)
and figures ``curves.{png,pdf}`` (Figs. 4-6) and ``context_map.{png,pdf}`` (Fig. 7).

Examples::

    python benchmarks/active_learning.py --quick                      # CPU, a few minutes
    python benchmarks/active_learning.py --task 2d --backend mjx      # the full 2-D run (GPU)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bpromp_jax.acquisition import box_grid
from envs.pouring import COMMAND_LIMITS, PHYSICS_PRESETS, context_bounds

#: the paper's strategies, run by default (``--strategies`` also takes "ours_density")
STRATEGIES = ("ours", "random", "gp", "conkey19")
PREDICTIONS = ("mixture_mean", "top_component")
N_BASIS = 20
#: held-out test contexts per task (scrambled Halton points in the interior of the box)
HELDOUT_COUNT = {"1d": 10, "2d": 16, "3d": 27}
HELDOUT_MARGIN = 0.1
#: evenly spaced grid values per axis (--test-set grid)
GRID_COUNT = {"1d": 5, "2d": 3, "3d": 2}
TEST_SETS = ("heldout", "heldout-shared", "grid")
QUICK = dict(task="1d", repetitions=2, iterations=4, test_contexts=4, physics="faster")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=("1d", "2d", "3d"), default="1d")
    ap.add_argument(
        "--strategies",
        default=",".join(STRATEGIES),
        help="comma-separated arms name[@beta_0][/rule], e.g. ours,ours@0.01/top_component,"
        "random@auto/top_component (a BGMM strategy's own prior, a number or auto, and the one "
        "rule it is poured with; default: the run's prior and every --prediction rule)",
    )
    ap.add_argument("--repetitions", type=int, default=20)
    ap.add_argument("--initial", type=int, default=2, help="random initial demonstrations")
    ap.add_argument("--iterations", type=int, default=20, help="requested demonstrations")
    ap.add_argument(
        "--test-set",
        choices=TEST_SETS,
        default="heldout",
        help="heldout: scrambled Halton contexts in the interior of the box, off the database "
        "grid, drawn afresh for every repetition (seeded by --test-seed, --seed and the "
        "repetition; shared by its strategies); heldout-shared: one such set for every "
        "repetition; grid: evenly spaced values per axis, corners included",
    )
    ap.add_argument(
        "--test-contexts",
        type=int,
        default=None,
        help="heldout: how many (default 10 / 16 / 27 for 1d / 2d / 3d); grid: values per axis "
        "(default 5 / 3 / 2)",
    )
    ap.add_argument(
        "--test-seed", type=int, default=0, help="seed of the held-out sets and their demos"
    )
    ap.add_argument(
        "--reference-demos",
        type=int,
        default=3,
        help="demonstrations of the scripted demonstrator at each test context: its floor is "
        "the mean cost of their pours, the offline metrics the mean distance to them",
    )
    ap.add_argument(
        "--blocks",
        type=int,
        default=1,
        help="run the repetitions this many times with distinct seeds (--seed + b), block b in "
        "--out/block<b>; benchmarks/claims.py reports each block's verdict and the pooled one",
    )
    ap.add_argument(
        "--prediction",
        default=",".join(PREDICTIONS),
        help="comma-separated prediction rules of the BGMM strategies, each evaluated on the "
        "same demonstrations: mixture_mean (sum_k pi_k(c) mu_k(c)) and/or top_component (mu_k(c) "
        "of the most likely component)",
    )
    ap.add_argument(
        "--eval-at",
        default=None,
        help="comma-separated numbers of demonstrations at which the test contexts are poured "
        "(default: every one; the entropy and the trajectory error are measured at every one)",
    )
    ap.add_argument(
        "--mean-precision-prior",
        type=_prior,
        default=None,
        help="beta_0 of the run's BGMMs, a number > 0 or auto (chosen per fit from a fixed grid "
        "by the variational lower bound, docs/method.md Sec. 13); arms may set their own "
        "(--strategies); default: scikit-learn's 1, the paper's setting",
    )
    ap.add_argument(
        "--batch",
        type=int,
        default=1,
        help="requests per round, planned by the kriging-believer rule (beyond the paper; "
        "on the grid or in the 3-D box; default 1: one at a time)",
    )
    ap.add_argument(
        "--density-weight",
        type=float,
        default=None,
        help="lambda of the information-density strategy ours_density (beyond the paper; "
        "default 1)",
    )
    ap.add_argument(
        "--backend",
        choices=("cpu", "mjx", "hybrid"),
        default="cpu",
        help="simulator of the evaluation pours: MuJoCo C threads, MJX, or both at once "
        "(hybrid: the last --cpu-share of the repetitions pour with MuJoCo C, the others with "
        "MJX, so that every strategy of a repetition gets the same physics)",
    )
    ap.add_argument(
        "--cpu-share",
        type=float,
        default=0.5,
        help="hybrid backend: fraction of the repetitions poured with MuJoCo C",
    )
    ap.add_argument(
        "--physics",
        choices=tuple(PHYSICS_PRESETS),
        default="default",
        help="physics of the evaluation pours: default (Newton, 20 iterations, 2 ms, as the "
        "databases were recorded), fast (CG, 4 iterations) or faster (CG 4, 4 ms steps); "
        "envs/SCENE.md, 'Cheaper physics', gives their speeds and count differences",
    )
    ap.add_argument(
        "--freeze-parked",
        action="store_true",
        help="MuJoCo C evaluation pours: take the parked particles out of the simulation (no "
        "contacts, gravity compensated; ~1.2x cheaper with faster, envs/SCENE.md); recorded "
        "with the physics",
    )
    ap.add_argument(
        "--one-rollout-per-pour",
        action="store_true",
        help="MuJoCo C evaluation pours: each pour in one mujoco.rollout call instead of one "
        "per control period (~1.05x alone, 1.2-1.3x with --sleep, which needs it; "
        "PhysicsConfig.one_rollout_per_pour); recorded with the physics",
    )
    ap.add_argument(
        "--sleep",
        action="store_true",
        help="with --one-rollout-per-pour: MuJoCo's sleeping, bodies at rest skipped (speed "
        "and counts: envs/SCENE.md); recorded with the physics",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--precision", choices=("float32", "float64"), default="float64")
    ap.add_argument("--out", default=None, help="output folder (default outputs/al_<task>)")
    ap.add_argument("--data-dir", default=None, help="folder of the pouring_<task>.npz files")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out")
    ap.add_argument("--stop-after", type=int, default=None, help="evaluations in this call")
    ap.add_argument(
        "--quick",
        action="store_true",
        help="the short CPU run: 1-D, 2 repetitions, 4 requests, 4 test contexts",
    )
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument(
        "--stall-timeout",
        type=float,
        default=None,
        help="run in a child process and restart it from the checkpoint when no evaluation "
        "finishes for this many seconds (a known XLA CPU hang, see README); default: "
        f"{STALL_S_PER_POUR:g} s per pour of an evaluation, at least {STALL_MIN_S:g} s; "
        "0: in-process",
    )
    # the watchdog hands its child the command the user typed, which summary.json records
    ap.add_argument("--recorded-command", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.quick:
        typed = sys.argv[1:] if argv is None else list(argv)
        given = sorted(
            f"--{k.replace('_', '-')}"
            for k in QUICK
            if any(t == f"--{k.replace('_', '-')}" or t.startswith(f"--{k.replace('_', '-')}=")
                   for t in typed)
        )  # fmt: skip
        if given:
            ap.error(f"--quick sets {', '.join(given)} itself; leave them out or drop --quick")
        for k, v in QUICK.items():
            setattr(a, k, v)
    a.strategies = _names(a.strategies)
    a.prediction = _names(a.prediction)
    if a.test_contexts is None:
        a.test_contexts = (HELDOUT_COUNT if a.test_set == "heldout" else GRID_COUNT)[a.task]
    a.out = a.out or f"outputs/al_{a.task}"
    return a


def _prior(text: str) -> float | str:
    """--mean-precision-prior: "auto" or a number (checked in check_args)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0 or auto, got {text!r}") from None


def _names(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(",") if s.strip())


def _eval_at(a: argparse.Namespace) -> tuple[int, ...] | None:
    """--eval-at as a tuple of ints (None: every stage); SystemExit naming a bad entry."""
    if a.eval_at is None:
        return None
    stages = []
    for item in _names(a.eval_at):
        try:
            stages.append(int(item))
        except ValueError:
            raise SystemExit(f"error: --eval-at entry {item!r} is not an integer") from None
    return tuple(stages)


def experiment_config(a: argparse.Namespace):
    """The :class:`bpromp_jax.experiment.ExperimentConfig` of the command line (ValueError
    naming what is wrong)."""
    from bpromp_jax.experiment import ExperimentConfig

    return ExperimentConfig(
        strategies=a.strategies,
        n_repetitions=a.repetitions,
        n_initial=a.initial,
        n_iterations=a.iterations,
        seed=a.seed,
        dtype=a.precision,
        predictions=a.prediction,
        eval_at=_eval_at(a),
        mean_precision_prior=a.mean_precision_prior,
        density_weight=a.density_weight,
        batch=a.batch,
    )


#: seeds lie in [0, 2^32): JAX keys and NumPy seed sequences take them alike
SEED_LIMIT = 2**32


def check_args(a: argparse.Namespace) -> None:
    """Every configuration error, before any work."""
    if not a.strategies:
        raise SystemExit("error: --strategies is empty")
    for name in ("blocks", "reference_demos"):
        if getattr(a, name) < 1:
            raise SystemExit(f"error: --{name.replace('_', '-')} must be >= 1")
    for name, top in (("seed", SEED_LIMIT - a.blocks), ("test_seed", SEED_LIMIT)):
        if not 0 <= getattr(a, name) < top:
            raise SystemExit(f"error: --{name.replace('_', '-')} must lie in [0, {top})")
    if a.stop_after is not None and a.stop_after < 1:
        raise SystemExit(f"error: --stop-after must be >= 1, got {a.stop_after}")
    unknown = [s for s in a.prediction if s not in PREDICTIONS]
    if unknown or not a.prediction:
        raise SystemExit(
            f"error: unknown --prediction {unknown or a.prediction}; choose from {PREDICTIONS}"
        )
    if len(set(a.prediction)) != len(a.prediction):
        raise SystemExit(f"error: --prediction repeats a rule: {','.join(a.prediction)}")
    stages = _eval_at(a)
    if stages is not None:
        from bpromp_jax.experiment import check_eval_at

        try:
            check_eval_at(stages, a.initial, a.initial + a.iterations)
        except ValueError as e:
            raise SystemExit(f"error: --eval-at: {e}") from None
    if a.density_weight is not None and not 0 <= a.density_weight < math.inf:
        raise SystemExit("error: --density-weight must be a finite number >= 0")
    if a.batch < 1:
        raise SystemExit(f"error: --batch must be >= 1, got {a.batch}")
    if not (math.isfinite(a.cpu_share) and 0.0 <= a.cpu_share <= 1.0):
        raise SystemExit("error: --cpu-share must lie in [0, 1]")
    no_c_pours = not len(cpu_repetitions(a.backend, a.repetitions, a.cpu_share))
    for flag, on in (
        ("--freeze-parked", a.freeze_parked),
        ("--one-rollout-per-pour", a.one_rollout_per_pour),
        ("--sleep", a.sleep),
    ):
        if on and no_c_pours:
            where = f"--backend {a.backend}" + (" at this --cpu-share" * (a.backend == "hybrid"))
            raise SystemExit(f"error: {flag} acts on MuJoCo C pours only; {where} has none")
    if a.sleep and not a.one_rollout_per_pour:
        raise SystemExit(
            "error: --sleep needs --one-rollout-per-pour (with one mujoco.rollout call per "
            "control period a pour's counts would depend on the batch size and the thread "
            "count; envs/SCENE.md)"
        )
    if a.stall_timeout is not None and not (
        math.isfinite(a.stall_timeout) and a.stall_timeout >= 0
    ):
        raise SystemExit(
            f"error: --stall-timeout must be >= 0 (0: in-process), got {a.stall_timeout}"
        )
    for name in ("repetitions", "test_contexts"):
        if getattr(a, name) < 1:
            raise SystemExit(f"error: --{name.replace('_', '-')} must be >= 1")
    if a.initial < 2:
        raise SystemExit("error: --initial must be >= 2")
    if a.iterations < 0:
        raise SystemExit("error: --iterations must be >= 0")
    try:  # the arms (name[@beta_0][/rule]), the priors and the rest, as the library checks them
        experiment_config(a)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    if a.task != "3d":
        from envs import datasets

        path = datasets.path_for(a.task, a.data_dir)
        if not path.is_file():
            raise SystemExit(
                f"error: database {path} not found (regenerate: python -m envs.datasets {a.task})"
            )
        size = len(datasets.database_contexts(a.task))
        if a.initial + a.iterations > size:
            raise SystemExit(
                f"error: the {a.task} database holds {size} contexts, fewer than --initial + "
                f"--iterations = {a.initial + a.iterations} (a context is demonstrated once)"
            )
    if a.test_set != "grid":  # the held-out sets fit apart on the database's grid
        try:
            box = SimpleNamespace(context_bounds=context_bounds(a.task))
            test_contexts_for(argparse.Namespace(**{**vars(a), "repetitions": 1}), box)
        except ValueError as e:
            raise SystemExit(f"error: --test-contexts {a.test_contexts}: {e}") from None
    out = Path(a.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out):
            pass
    except OSError as e:
        raise SystemExit(f"error: output folder {out} cannot be written: {e}") from None
    checkpoint, results = out / "checkpoint.npz", out / "results.npz"
    if (checkpoint.exists() or results.exists()) and not a.resume:
        raise SystemExit(f"error: {out} holds a run; pass --resume or choose another --out")
    if a.resume and results.exists() and not checkpoint.exists():
        raise SystemExit(f"error: {out} holds results but no checkpoint; choose another --out")
    if a.resume and checkpoint.exists():
        from bpromp_jax import io

        try:
            io.load_npz(checkpoint)
        except Exception as e:  # a zip, pickle or shape error: the file is not a checkpoint
            raise SystemExit(
                f"error: {checkpoint} cannot be read ({type(e).__name__}: {e}); it is damaged: "
                "move it away and run again without --resume to start over"
            ) from None


def cpu_repetitions(backend: str, n_repetitions: int, cpu_share: float) -> np.ndarray:
    """The repetitions whose evaluation pours MuJoCo C runs: all (cpu backend), none (mjx) or
    the last round(cpu_share * n_repetitions) (hybrid; MJX pours the others)."""
    n_cpu = {"cpu": n_repetitions, "mjx": 0}.get(backend, round(cpu_share * n_repetitions))
    return np.arange(n_repetitions - n_cpu, n_repetitions)


def test_contexts_for(a: argparse.Namespace, env) -> np.ndarray:
    """The test contexts of ``a.test_set``: held-out interior contexts (off the database grid
    of the 1-D / 2-D tasks), a set per repetition (R, M, D_c) seeded by (--test-seed, --seed,
    repetition) or one shared set (M, D_c) seeded by --test-seed; or the evenly spaced grid."""
    if a.test_set == "grid":
        return box_grid(env.context_bounds, a.test_contexts)
    from bpromp_jax.experiment import heldout_contexts

    grid_axes = None
    if a.task != "3d":
        from envs import datasets

        db = datasets.database_contexts(a.task)
        grid_axes = [np.unique(db[:, j]) for j in range(db.shape[1])]

    def draw(seed):
        return heldout_contexts(
            env.context_bounds, a.test_contexts, seed=seed, margin=HELDOUT_MARGIN,
            grid_axes=grid_axes,
        )  # fmt: skip

    if a.test_set == "heldout-shared":
        return draw(a.test_seed)
    return np.stack([draw([a.test_seed, a.seed, r]) for r in range(a.repetitions)])


REFERENCE = "reference.npz"


def reference_seed(a: argparse.Namespace) -> int:
    """The demonstrator's seed at the test contexts: apart from the databases' seeds, and from
    another block's (--seed) or test set's (--test-seed)."""
    if a.test_set == "heldout-shared" or a.test_set == "grid":
        return 1_000_003 * a.test_seed + 7
    return int(np.random.SeedSequence([a.test_seed, a.seed, 1_000_003]).generate_state(1)[0])


def demonstrator_reference(a: argparse.Namespace, env, demo_env, contexts: np.ndarray) -> dict:
    """The demonstrator at the test contexts (M, D_c) or (R, M, D_c), once per run:
    ``--reference-demos`` K demonstrations at each (one batch, each with its own draw of the
    demonstrator's variability), their trajectories (K, ..., T, D) and the costs (K, ...) of
    pouring them with the evaluation physics. Kept in ``--out``/reference.npz, so that a resumed
    run compares with the same demonstrations."""
    import jax

    from bpromp_jax import io
    from envs.demonstrator import demonstrate

    path = Path(a.out) / REFERENCE
    physics = json.dumps(physics_record(a), sort_keys=True)
    k = a.reference_demos
    if path.exists():
        ref = io.load_npz(path)
        if "physics_json" in ref and str(ref["physics_json"]) != physics:
            raise SystemExit(
                f"error: {path} was poured with the physics {ref['physics_json']}, this run "
                f"pours with {physics}; use another --out"
            )
        if ref["cost"].shape != (k, *contexts.shape[:-1]):
            raise SystemExit(
                f"error: {path} holds {ref['cost'].shape} demonstrator pours, this run needs "
                f"{k} per test context {contexts.shape[:-1]}; use another --out"
            )
        if ref["contexts"].shape == contexts.shape and np.array_equal(ref["contexts"], contexts):
            return ref
        raise SystemExit(f"error: {path} holds other test contexts; use another --out")
    flat = contexts.reshape(-1, contexts.shape[-1])
    batch = np.tile(flat, (k, 1))  # (K * B, D_c): demonstration k of every context
    with jax.enable_x64(False):  # the environment's IK and MJX run in float32
        trajectories = demonstrate(demo_env, batch, seed=reference_seed(a)).trajectories
        cost = env.rollout(batch, trajectories).cost
    shape = (k, *contexts.shape[:-1])
    trajectories = np.asarray(trajectories, float)
    ref = {
        "contexts": contexts,
        "trajectories": trajectories.reshape(*shape, *trajectories.shape[1:]),
        "cost": np.asarray(cost, float).reshape(shape),
    }
    io.save_npz(path, {**ref, "physics_json": physics})  # the cost's physics, checked on reuse
    return ref


def tilt_angles(trajectories: np.ndarray, task: str) -> np.ndarray:
    """The pitcher's tilt (rad) at every step of trajectories (B, T, D); (B, T). 1-D / 2-D:
    the command itself; 3-D: the rotation angle of the commanded TCP orientation from home
    (the command's Euler angles, ``envs.kinematics.tcp_from_pose6``)."""
    x = np.asarray(trajectories, float)
    if task != "3d":
        return x[..., 0]
    import jax.numpy as jnp

    from envs.kinematics import euler_to_mat

    rot = np.asarray(euler_to_mat(jnp.asarray(x[..., 3:])), float)  # (B, T, 3, 3) from home
    cos = (np.trace(rot, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


#: the pouring task's offline metrics beside the RMS trajectory error (docs/method.md Sec. 10)
TASK_METRICS = ("peak_tilt_error", "peak_time_error")


def peak_errors(executed: np.ndarray, demonstrated: np.ndarray, task: str, dt: float):
    """|peak tilt| and |time of the peak| errors of executed trajectories (B, T, D) against
    the mean peak and peak time of K demonstrations each (K, B, T, D); (B, 2), rad and s."""
    tilt = tilt_angles(executed, task)
    demo = tilt_angles(demonstrated.reshape(-1, *demonstrated.shape[-2:]), task)
    demo = demo.reshape(*demonstrated.shape[:2], -1)  # (K, B, T)
    peak = np.abs(tilt.max(-1) - demo.max(-1).mean(0))
    when = np.abs(tilt.argmax(-1) - demo.argmax(-1).mean(0)) * dt  # step t ends at (t + 1) dt
    return np.stack([peak, when], axis=-1)


def physics_options(a: argparse.Namespace) -> dict:
    """The ``PouringEnv`` physics settings beyond the preset that the evaluation pours use:
    only those set, so that runs without them keep their records."""
    options = {}
    if a.freeze_parked:
        options["freeze_parked"] = True
    if a.one_rollout_per_pour:
        options["one_rollout_per_pour"] = True
    if a.sleep:
        options["mujoco_flags"] = (("sleep", "enable"),)
    return options


def physics_record(a: argparse.Namespace) -> dict:
    """The evaluation physics as recorded in a run's configuration (a resume must match it):
    the preset's settings and ``physics_options``."""
    options = {k: [list(f) for f in v] if k == "mujoco_flags" else v
               for k, v in physics_options(a).items()}  # fmt: skip
    return {"preset": a.physics, **PHYSICS_PRESETS[a.physics], **options}


def build_task(a: argparse.Namespace):
    """The :class:`bpromp_jax.experiment.Task` of ``a.task`` on the pouring environment."""
    import jax

    from bpromp_jax import promp
    from bpromp_jax.bayesian_promp import paper_covariance_prior
    from bpromp_jax.experiment import Task
    from envs import datasets
    from envs.pouring import PouringEnv

    options = physics_options(a)
    env = PouringEnv(a.task, a.backend, cpu_share=a.cpu_share, physics=a.physics, **options)
    test_contexts = test_contexts_for(a, env)
    cpu_reps = cpu_repetitions(a.backend, a.repetitions, a.cpu_share)
    basis = promp.rbf_basis(env.n_steps, N_BASIS, env.control_dim, dtype=np.float64)
    n_weights = N_BASIS * env.control_dim
    same = a.backend == "cpu" and a.physics == "default" and not options
    demo_env = env if same else PouringEnv(a.task, "cpu")  # demos: MuJoCo C, default physics
    reference = demonstrator_reference(a, env, demo_env, test_contexts)

    def to_weights(trajectories):
        return np.asarray(promp.fit_weights(basis, np.asarray(trajectories, float)), float)

    limits = np.asarray(COMMAND_LIMITS["3d" if a.task == "3d" else "tilt"], float)

    def executed(weights, say=False):
        """The trajectories (B, T, D) a robot executes for predicted weights: Phi w, saturated
        at the scene's command limits (``say``: print how many were)."""
        trajectories = np.asarray(promp.reconstruct(basis, weights), float)
        beyond = np.any(np.abs(trajectories) > limits, axis=(1, 2))
        if say and beyond.any():
            print(
                f"{int(beyond.sum())} of {len(beyond)} predicted trajectories command beyond "
                "the scene's limits: saturated at them",
                file=sys.stderr,
            )
        return np.clip(trajectories, -limits, limits)

    def evaluate(contexts, weights):
        trajectories = executed(weights, say=True)
        kw = {}
        if a.backend == "hybrid":  # batch order (arm, repetition, test context)
            m = test_contexts.shape[-2]
            rep = np.arange(len(contexts)) // m % a.repetitions
            kw["on_cpu"] = np.isin(rep, cpu_reps)
        with jax.enable_x64(False):  # the environment's IK and MJX run in float32
            return env.rollout(contexts, trajectories, **kw).cost

    per_rep = reference["contexts"].ndim == 3  # (K, R, M, T, D) or (K, M, T, D)

    def demonstrations(rep, test_index):
        """(K, B, T, D) the demonstrator's trajectories at the pours' test contexts."""
        trajectories = reference["trajectories"]
        return trajectories[:, rep, test_index] if per_rep else trajectories[:, test_index]

    def trajectory_error(rep, test_index, weights):
        """Mean over the K demonstrations of the RMS (over steps and dimensions) of executed
        minus demonstrated commands; (B,)."""
        diff = executed(weights)[None] - demonstrations(rep, test_index)
        return np.mean(np.sqrt(np.mean(diff**2, axis=(2, 3))), axis=0)

    def task_metrics(rep, test_index, weights):
        return peak_errors(
            executed(weights), demonstrations(rep, test_index), a.task, env.control_dt
        )

    flat_tests = test_contexts.reshape(-1, env.context_dim)
    unavoidable = np.maximum(env.desired(flat_tests) - env.n_active(flat_tests), 0)
    unavoidable = unavoidable.reshape(test_contexts.shape[:-1])
    meta = {
        "task": a.task,
        "backend": a.backend,
        "mujoco_c_repetitions": cpu_reps.tolist(),
        "physics": physics_record(a),
        "n_basis": N_BASIS,
        "n_steps": env.n_steps,
        "control_dim": env.control_dim,
        "test_set": a.test_set,
        "test_contexts": a.test_contexts,
        "test_seed": a.test_seed,
        "heldout_margin": HELDOUT_MARGIN if a.test_set != "grid" else None,
        "reference_demos": a.reference_demos,
        "scene_sha256": datasets.scene_hash(env),
    }
    kw = dict(
        bounds=env.context_bounds,
        covariance_prior=paper_covariance_prior(env.context_dim, n_weights),
        test_contexts=test_contexts,
        evaluate=evaluate,
        reference_cost=np.mean(reference["cost"], axis=0),
        unavoidable_cost=unavoidable.astype(float),
        trajectory_error=trajectory_error,
        task_metrics=task_metrics,
        task_metric_names=TASK_METRICS,
        metadata=meta,
    )
    if a.task == "3d":
        from envs.demonstrator import demonstrate

        def demo(contexts, seed):
            with jax.enable_x64(False):
                trajectories = demonstrate(demo_env, contexts, seed=seed).trajectories
            return to_weights(trajectories)

        return Task(entropy_grid=box_grid(env.context_bounds, 10), demonstrate=demo, **kw)
    data = datasets.load_file(datasets.path_for(a.task, a.data_dir))
    meta["database"] = data["metadata"]
    contexts = data["contexts"]
    return Task(
        entropy_grid=contexts,
        candidates=contexts,
        candidate_weights=to_weights(data["trajectories"]),
        **kw,
    )


def make_figures(results: dict, out: Path, n_panels: int = 3) -> list[Path]:
    """``curves`` (Figs. 4-6) and ``context_map`` (Fig. 7, Ours, repetition 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bpromp_jax import plotting

    strategies = [str(s) for s in results["strategies"]]
    task = results["config"]["task"]["task"]
    fig = plotting.plot_learning_curves(
        results["n_demos"],
        results["mean_entropy"],
        results["cost"],
        strategies,
        title=f"{task} pouring",
        predictions=[str(p) for p in results["predictions"]],
        trajectory_error=results["trajectory_error"],
        reference_cost=results.get("reference_cost"),
    )
    paths = plotting.save_figure(fig, out / "curves")
    plt.close(fig)
    s = strategies.index("ours") if "ours" in strategies else 0
    n_init = int(results["n_demos"][0])
    grid, dc = results["entropy_grid"], results["entropy_grid"].shape[1]
    n_panels = min(n_panels, results["mean_entropy"].shape[-1])
    if dc <= 2:
        fig, axes = plt.subplots(1, n_panels, figsize=(4.2 * n_panels, 3.6), squeeze=False)
        for i, ax in enumerate(axes[0]):
            n = n_init + i
            demos = results["X"][s, 0, :n, :dc]
            query = results["next_context"][s, 0, i]
            if dc == 2:
                im = plotting.draw_entropy_map(
                    ax,
                    grid,
                    results["entropy_map"][s, i],
                    demos,
                    query,
                    results["marginal_weights"][s, i],
                    results["marginal_means"][s, i],
                    results["marginal_scales"][s, i],
                    labels=("pitcher fill", "mug fill"),
                )
                fig.colorbar(im, ax=ax, label="H_lower")
            else:
                plotting.draw_entropy_curve(
                    ax, grid, results["entropy_map"][s, i], demos, query, "pitcher fill"
                )
            ax.set_title(f"iteration {i + 1}: {n} demonstrations")
        fig.tight_layout()
        paths += plotting.save_figure(fig, out / "context_map")
        plt.close(fig)
    return paths


def arm_labels(spec: str, rules: list[str]) -> list[tuple[str, int]]:
    """(label, rule index) of a strategy spec's arms among the run's ``rules``: one per rule
    it is poured with for the BGMM strategies ("ours/top_component", "ours@0.01/top_component"),
    one for the others ("gp", rule index 0)."""
    from bpromp_jax.experiment import parse_strategy, uses_predictions
    from bpromp_jax.strategies import make_strategy

    parsed = parse_strategy(spec)
    if not uses_predictions(make_strategy(parsed.name, 1)):
        return [(spec, 0)]
    if parsed.rule is not None:
        return [(spec, rules.index(parsed.rule))]
    return [(f"{spec}/{rule}", p) for p, rule in enumerate(rules)]


def arms(results: dict) -> list[tuple[str, int, int]]:
    """(label, strategy index, rule index) of every evaluated (strategy, prediction) pair."""
    rules = [str(p) for p in results["predictions"]]
    return [
        (label, s, p)
        for s, spec in enumerate(str(n) for n in results["strategies"])
        for label, p in arm_labels(spec, rules)
    ]


def _curve(values: np.ndarray, digits: int = 3) -> list:
    """Mean over repetitions (axis 0) per stage, None where nothing was measured."""
    done = np.any(np.isfinite(values), axis=0)
    mean = np.full(values.shape[1], np.nan)
    mean[done] = np.nanmean(values[:, done], axis=0)
    return [None if not np.isfinite(v) else round(float(v), digits) for v in mean]


def feasible_mean(values: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """Mean over the last axis (test contexts, M) of ``values`` (R, ..., M) where ``feasible``
    (R, M) holds (each repetition its own set); NaN for a repetition without any."""
    mask = np.asarray(feasible, bool).reshape(len(feasible), *[1] * (values.ndim - 2), -1)
    count = mask.sum(-1)
    total = np.where(mask, values, 0.0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def summary(results: dict) -> dict:
    """Per (strategy, prediction rule) and n_demos, means over repetitions of: the entropy, the
    task cost (over all test contexts; minus the demonstrator's; over the feasible and the
    infeasible ones apart), its standard deviation, the trajectory error and the task metrics."""
    ref = results.get("reference_cost")  # (R, M)
    unavoidable = results.get("unavoidable_cost", np.zeros(results["cost"].shape[1::3]))
    feasible = unavoidable == 0  # (R, M)
    tests = np.asarray(results["test_contexts"])
    out = {
        "n_demos": results["n_demos"].tolist(),
        "eval_at": np.asarray(results["eval_at"]).tolist(),
        "test_contexts": tests.round(4).tolist(),
        "feasible": feasible.tolist(),
        "feasible_share": round(float(np.mean(feasible)), 3),
    }
    if ref is not None:
        out["demonstrator_cost"] = {
            "all": round(float(np.mean(ref)), 3),
            "feasible": round(float(np.mean(ref[feasible])), 3) if feasible.any() else None,
            "infeasible": round(float(np.mean(ref[~feasible])), 3) if (~feasible).any() else None,
        }
    names = [str(n) for n in results.get("task_metric_names", [])]
    for label, s, p in arms(results):
        cost = results["cost"][s, :, :, p]  # (R, I, M)
        per_rep = np.mean(cost, axis=-1)  # NaN at stages without pours
        entry = {
            "mean_entropy": _curve(results["mean_entropy"][s], 4),
            "cost_mean": _curve(per_rep),
            "cost_std": [None if v is None else round(float(v), 3) for v in _curve_std(per_rep)],
            "trajectory_error": _curve(np.mean(results["trajectory_error"][s, :, :, p], -1), 5),
        }
        for q, name in enumerate(names):
            entry[name] = _curve(np.mean(results["task_metrics"][s, :, :, p, :, q], -1), 4)
        if ref is not None:
            entry["cost_minus_demonstrator"] = _curve(np.mean(cost - ref[:, None], axis=-1))
        if feasible.any() and not feasible.all():
            entry["cost_feasible"] = _curve(feasible_mean(cost, feasible))
            entry["cost_infeasible"] = _curve(feasible_mean(cost, ~feasible))
        out[label] = entry
    return out


def _curve_std(values: np.ndarray) -> list:
    done = np.any(np.isfinite(values), axis=0)
    std = np.full(values.shape[1], np.nan)
    std[done] = np.nanstd(values[:, done], axis=0)
    return [None if not np.isfinite(v) else float(v) for v in std]


def format_table(info: dict, max_columns: int = 8) -> str:
    """The summary as a text table: (strategy, rule) x n_demos, 'task cost / mean entropy'."""
    stages = [n for n in info["eval_at"]]
    if len(stages) > max_columns:  # keep the first, the last and evenly spaced ones
        keep = np.unique(np.linspace(0, len(stages) - 1, max_columns).round().astype(int))
        stages = [stages[i] for i in keep]
    index = [info["n_demos"].index(n) for n in stages]
    rows = [k for k in info if isinstance(info[k], dict) and "cost_mean" in info[k]]
    width = max(len(r) for r in rows) + 2
    lines = ["task cost (balls) / mean epistemic entropy, by number of demonstrations"]
    lines.append(" " * width + "".join(f"{n:>14d}" for n in stages))
    for r in rows:
        e = info[r]
        cells = [
            f"{e['cost_mean'][i]:.2f} / {e['mean_entropy'][i]:.1f}".rjust(14)
            if e["cost_mean"][i] is not None
            else "-".rjust(14)
            for i in index
        ]
        lines.append(r.ljust(width) + "".join(cells))
    if "demonstrator_cost" in info:
        lines.append(f"demonstrator: {info['demonstrator_cost']['all']:.2f} balls")
    return "\n".join(lines)


def _mtime(path: Path) -> float | None:
    try:
        return path.stat().st_mtime_ns
    except FileNotFoundError:
        return None


#: the watchdog's allowance per pour of one evaluation: 4x the ~2 pours/s that 2 MuJoCo C
#: threads pour (benchmarks/RESULTS.md), so that only a hang, never a large evaluation, trips it
STALL_S_PER_POUR = 2.0
STALL_MIN_S = 900.0
#: pours the scripted demonstrator makes per requested demonstration of the 3-D task (its
#: search over tilt profiles), counted into the allowance
DEMO_POURS = 10


def pours_per_evaluation(a: argparse.Namespace) -> int:
    """Pours of one poured evaluation: arms x repetitions x test contexts, plus the 3-D
    task's requested demonstrations."""
    n_arms = sum(len(arm_labels(spec, list(a.prediction))) for spec in a.strategies)
    n_test = a.test_contexts if a.test_set != "grid" else a.test_contexts ** int(a.task[0])
    demos = DEMO_POURS * len(a.strategies) * a.repetitions if a.task == "3d" else 0
    # the demonstrator's pours at the test contexts come before the first checkpoint
    per_rep = a.test_set == "heldout"
    reference = a.reference_demos * n_test * (a.repetitions if per_rep else 1)
    return n_arms * a.repetitions * n_test + demos + reference


def stall_seconds(a: argparse.Namespace) -> float:
    """The watchdog's timeout: ``--stall-timeout``, or the allowance for one evaluation."""
    if a.stall_timeout is not None:
        return float(a.stall_timeout)
    return max(STALL_MIN_S, STALL_S_PER_POUR * pours_per_evaluation(a))


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed (``argv``, default this process's), quoted for a shell."""
    args = sys.argv[1:] if argv is None else list(argv)
    return shlex.join(["python", "benchmarks/active_learning.py", *args])


def _die_with_parent() -> None:
    """In the watchdog's child, before it runs: have Linux kill it when its parent dies (a
    kill -9 of the command the user started must not leave its child writing the folder).
    Elsewhere the folder lock of ``experiment.run`` keeps a second run out."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux
        pass


def supervise(
    cmd: list[str],
    checkpoint: Path,
    stall_s: float,
    max_restarts: int = 5,
    poll_s: float = 2.0,
) -> int:
    """Run ``cmd``; when ``checkpoint`` has not changed for ``stall_s`` seconds, kill it and
    run it again (the command resumes from the checkpoint, so the results are those of an
    uninterrupted run). Returns the command's exit status (1 after ``max_restarts``)."""
    import subprocess

    for attempt in range(max_restarts + 1):
        proc = subprocess.Popen(cmd, preexec_fn=_die_with_parent)
        stamp, last = _mtime(checkpoint), time.monotonic()
        while proc.poll() is None:
            time.sleep(poll_s)
            now = _mtime(checkpoint)
            if now != stamp:
                stamp, last = now, time.monotonic()
            elif time.monotonic() - last > stall_s:
                proc.kill()
                proc.wait()
                break
        else:
            return proc.returncode
        print(
            f"no evaluation finished in {stall_s:.0f} s (the XLA CPU hang of the README): "
            f"restarting from the checkpoint ({attempt + 1}/{max_restarts})",
            file=sys.stderr,
        )
    return 1


@contextlib.contextmanager
def _one_line(*errors: type[BaseException]):
    """``errors`` raised inside end the command in one line (no traceback)."""
    try:
        yield
    except errors as e:
        raise SystemExit(f"error: {e}") from None


def strategy_options(meta: dict) -> dict:
    """Options the task gives its strategies: the lookahead measures the epistemic variance in
    trajectory space, through the runner's ProMP basis (n_steps, N_BASIS, control_dim); a task
    without one (no ``n_basis`` in its metadata) gives none."""
    if "n_basis" not in meta:
        return {}
    return {"lookahead": {"basis": (meta["n_steps"], meta["n_basis"], meta["control_dim"])}}


BLOCKS = "blocks.json"


def block_argv(args: list[str], a: argparse.Namespace, b: int) -> list[str]:
    """The command line of block ``b``: the typed one with seed ``--seed + b`` and output
    folder ``--out``/block<b> (argparse keeps the last occurrence of an option)."""
    return [*args, "--blocks", "1", "--seed", str(a.seed + b), "--out", f"{a.out}/block{b}"]


def run_blocks(a: argparse.Namespace, args: list[str]) -> dict:
    """``--blocks`` B > 1: every block's configuration checked first, then the blocks one
    after the other (a complete block is kept on ``--resume``); ``--out``/blocks.json lists
    them. Returns {block folder: summary} of the complete blocks."""
    from bpromp_jax import io

    typed = a.recorded_command or command_line(args)
    plans = []
    for b in range(a.blocks):
        argv_b = block_argv(args, a, b)
        a_b = parse_args(argv_b)
        done = (Path(a_b.out) / "summary.json").exists()
        if not (done and a.resume):
            check_args(a_b)
        plans.append((argv_b, a_b, done))
    record = {
        "command": typed,
        "blocks": [{"out": a_b.out, "seed": a_b.seed} for _, a_b, _ in plans],
    }
    io.save_json(Path(a.out) / BLOCKS, record)
    summaries = {}
    for argv_b, a_b, done in plans:
        summary_path = Path(a_b.out) / "summary.json"
        if not (done and a.resume):
            print(f"block {a_b.out} (seed {a_b.seed})", file=sys.stderr)
            main([*argv_b, "--recorded-command", typed])
        if not summary_path.exists():  # stopped early (--stop-after)
            print(f"stopped in {a_b.out}; continue with the same command and --resume")
            break
        summaries[a_b.out] = json.loads(summary_path.read_text())
    return summaries


def main(argv=None) -> dict:
    """Run (or resume) the experiment and write results and figures; returns the summary
    (``--blocks`` > 1: {block folder: summary})."""
    a = parse_args(argv)
    check_args(a)
    if argv is None:  # the script itself (tests call main in-process, already configured)
        from bpromp_jax.runtime import configure_cpu_runtime

        configure_cpu_runtime()  # the batched-LAPACK deadlock (bpromp_jax/runtime.py)
    if a.blocks > 1:
        return run_blocks(a, list(sys.argv[1:] if argv is None else argv))
    stall_s = stall_seconds(a)
    if stall_s > 0:  # the work runs in a child process, restarted if it hangs
        args = list(sys.argv[1:] if argv is None else argv)
        child = [*args, "--stall-timeout", "0", "--resume"]
        child += ["--recorded-command", a.recorded_command or command_line(argv)]
        cmd = [sys.executable, str(Path(__file__).resolve()), *child]
        status = supervise(cmd, Path(a.out) / "checkpoint.npz", stall_s)
        summary_path = Path(a.out) / "summary.json"
        if status != 0:
            raise SystemExit(status)
        return json.loads(summary_path.read_text()) if summary_path.exists() else {}
    import jax

    from benchmarks import provenance
    from bpromp_jax import experiment, io

    config = experiment_config(a)
    out = Path(a.out)
    t0 = time.perf_counter()
    one_line = _one_line(experiment.ConfigurationMismatch, io.FolderInUse)
    with jax.enable_x64(a.precision == "float64"), one_line:
        task = build_task(a)
        state = experiment.run(
            config,
            task,
            out,
            resume=a.resume,
            stop_after=a.stop_after,
            progress=not a.no_progress,
            strategy_options=strategy_options(task.metadata),
        )
    if state.completed < config.n_iterations + 1:
        print(f"stopped after {state.completed} evaluations; continue with --resume --out {out}")
        return {}
    results = experiment.load_results(out / experiment.RESULTS)
    paths = make_figures(results, out)
    info = summary(results)
    info["_run"] = {
        "wall_s_this_call": round(time.perf_counter() - t0, 1),
        "wall_s_evaluations": round(float(state.elapsed), 1),
        "wall_s_model": round(float(np.nansum(state.seconds[:, 0])), 1),
        "wall_s_simulator": round(float(np.nansum(state.seconds[:, 1])), 1),
        "devices": [str(d) for d in jax.devices()],
        "command": a.recorded_command or command_line(argv),
        "host_cpu": provenance.cpu(),
        "cpu_count": os.cpu_count(),
        "versions": provenance.versions(),
    }
    io.save_json(out / "summary.json", info)
    print(format_table(info))
    print(f"results and figures in {out.resolve()}: {', '.join(p.name for p in paths)}")
    return info


if __name__ == "__main__":
    main()
