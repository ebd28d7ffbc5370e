"""The pouring task of the active-learning experiments as a :class:`bpromp_jax.experiment.Task`.

:func:`pouring_task` builds what ``benchmarks/active_learning.py`` runs: the 1-D / 2-D tasks
draw their demonstrations from the shipped databases (``envs/data``), the 3-D task asks the
scripted demonstrator (MuJoCo C) for each requested context; predicted ProMP weights (20 RBFs
per control dimension) are executed, saturated at the scene's command limits, and poured at
the test contexts with the evaluation physics; the demonstrator's own pours there give the
floor (``reference_cost``) and the offline metrics (RMS trajectory error, peak-tilt and
peak-time errors). Options are the fields of :class:`PouringTaskOptions`; ``check`` names
every bad one before any pour.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from bpromp_jax import progress
from bpromp_jax.experiment import ExperimentConfig, Task
from bpromp_jax.results import arms
from bpromp_jax.validation import check_int, check_seed
from envs.pouring import BACKENDS, COMMAND_LIMITS, PHYSICS_PRESETS, TASKS, context_bounds

#: RBFs per control dimension of the ProMP the strategies predict (the paper's)
N_BASIS = 20
#: held-out test contexts per task (scrambled Halton points in the interior of the box)
HELDOUT_COUNT = {"1d": 10, "2d": 16, "3d": 27}
HELDOUT_MARGIN = 0.1
#: evenly spaced grid values per axis (test set "grid")
GRID_COUNT = {"1d": 5, "2d": 3, "3d": 2}
TEST_SETS = ("heldout", "heldout-shared", "grid")
#: the pouring task's offline metrics beside the RMS trajectory error (docs/method.md Sec. 10)
TASK_METRICS = ("peak_tilt_error", "peak_time_error")
#: pours the scripted demonstrator makes per requested demonstration of the 3-D task (its
#: search over tilt profiles)
DEMO_POURS = 10
#: the file of the demonstrator's pours at the test contexts in a run's folder
REFERENCE = "reference.npz"


class ReferenceMismatch(ValueError):
    """A reference file poured for other physics, pour counts or test contexts."""


def cpu_repetitions(backend: str, n_repetitions: int, cpu_share: float) -> np.ndarray:
    """The repetitions whose evaluation pours MuJoCo C runs: all (cpu backend), none (mjx) or
    the last round(cpu_share * n_repetitions) (hybrid; MJX pours the others)."""
    n_cpu = {"cpu": n_repetitions, "ray": n_repetitions, "mjx": 0}.get(
        backend, round(cpu_share * n_repetitions)
    )
    return np.arange(n_repetitions - n_cpu, n_repetitions)


@dataclasses.dataclass(frozen=True)
class PouringTaskOptions:
    """How :func:`pouring_task` builds the task (picklable: a run's watchdog rebuilds it in
    its child process).

    Attributes:
        task: "1d", "2d" or "3d".
        n_repetitions: R, the run's repetitions (test sets per repetition, hybrid split).
        seed: the run's seed (with ``test_seed`` and the repetition it seeds each repetition's
            held-out set and the demonstrator's draws there).
        backend: simulator of the evaluation pours, "cpu" (MuJoCo C), "mjx", "hybrid" (the
            last ``cpu_share`` of the repetitions with MuJoCo C, the others with MJX) or "ray"
            (MuJoCo C on the workers of a Ray cluster: the numbers of "cpu", which a run
            records, so a run resumes on either).
        ray_address: "ray": the cluster (None: a local Ray with the host's cores; "auto": the
            cluster this host belongs to; "host:6379").
        cpu_share: hybrid backend: fraction of the repetitions poured with MuJoCo C.
        physics: preset of the evaluation pours (``envs.pouring.PHYSICS_PRESETS``).
        freeze_parked, one_rollout_per_pour, sleep: MuJoCo C evaluation pours: parked particles
            out of the simulation; each pour in one ``mujoco.rollout`` call; MuJoCo's sleeping
            (needs ``one_rollout_per_pour``); recorded with the physics.
        test_set: "heldout" (scrambled Halton contexts in the interior, off the database grid,
            drawn per repetition), "heldout-shared" (one such set for every repetition) or
            "grid" (evenly spaced values per axis, corners included).
        test_contexts: held-out: how many; grid: values per axis; None: the task's default
            (:data:`HELDOUT_COUNT` for either held-out set, :data:`GRID_COUNT` for "grid").
        test_seed: seed of the held-out sets and of the demonstrator's pours there.
        reference_demos: K, the demonstrator's demonstrations at each test context.
        reference_path: where the demonstrator's pours are kept and reused (a run's
            ``reference.npz``); None: poured afresh, kept nowhere.
        data_dir: folder of the ``pouring_<task>.npz`` databases (None: ``envs/data``).
    """

    task: str = "1d"
    n_repetitions: int = 20
    seed: int = 0
    backend: str = "cpu"
    ray_address: str | None = None
    cpu_share: float = 0.5
    physics: str = "default"
    freeze_parked: bool = False
    one_rollout_per_pour: bool = False
    sleep: bool = False
    test_set: str = "heldout"
    test_contexts: int | None = None
    test_seed: int = 0
    reference_demos: int = 3
    reference_path: str | Path | None = None
    data_dir: str | Path | None = None

    @property
    def n_test(self) -> int:
        """``test_contexts`` resolved (held-out: the count; grid: values per axis)."""
        if self.test_contexts is not None:
            return self.test_contexts
        return (GRID_COUNT if self.test_set == "grid" else HELDOUT_COUNT)[self.task]

    def check(self, n_max: int | None = None) -> None:
        """ValueError naming the first bad option (nothing is poured): also a missing database,
        one with fewer than ``n_max`` contexts (a repetition's demonstrations, each context
        demonstrated once) and held-out sets that do not fit apart on the database's grid."""
        for name, value, allowed in (
            ("task", self.task, TASKS),
            ("backend", self.backend, BACKENDS),
            ("physics", self.physics, tuple(PHYSICS_PRESETS)),
            ("test_set", self.test_set, TEST_SETS),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {value!r}")
        if self.backend == "ray":
            from envs.ray_pours import INSTALL, require_ray

            try:
                require_ray()
            except RuntimeError:
                raise ValueError(f"backend 'ray': {INSTALL}") from None
        elif self.ray_address is not None:
            raise ValueError(f"ray_address needs backend 'ray', not {self.backend!r}")
        for name in ("n_repetitions", "reference_demos", "test_contexts"):
            check_int(name, getattr(self, name), 1, allow_none=name == "test_contexts")
        for name in ("seed", "test_seed"):
            check_seed(getattr(self, name), name)
        if not (math.isfinite(self.cpu_share) and 0.0 <= self.cpu_share <= 1.0):
            raise ValueError(f"cpu_share must lie in [0, 1], got {self.cpu_share}")
        no_c_pours = not len(cpu_repetitions(self.backend, self.n_repetitions, self.cpu_share))
        for name in ("freeze_parked", "one_rollout_per_pour", "sleep"):
            if getattr(self, name) and no_c_pours:
                share = " at this cpu_share" * (self.backend == "hybrid")
                raise ValueError(
                    f"{name} acts on MuJoCo C pours only; backend {self.backend!r}{share} has none"
                )
        if self.sleep and not self.one_rollout_per_pour:
            raise ValueError(
                "sleep needs one_rollout_per_pour (with one mujoco.rollout call per control "
                "period a pour's counts would depend on the batch size and the thread count; "
                "envs/SCENE.md)"
            )
        if self.task != "3d":
            import envs.datasets as datasets

            path = datasets.path_for(self.task, self.data_dir)
            if not path.is_file():
                raise ValueError(
                    f"database {path} not found (regenerate: python -m envs.datasets {self.task})"
                )
            size = len(datasets.database_contexts(self.task))
            if n_max is not None and n_max > size:
                raise ValueError(
                    f"the {self.task} database holds {size} contexts, fewer than the {n_max} "
                    "demonstrations a repetition needs (a context is demonstrated once)"
                )
        if self.test_set != "grid":  # the held-out sets fit apart on the database's grid
            try:
                dataclasses.replace(self, n_repetitions=1).contexts(context_bounds(self.task))
            except ValueError as e:
                raise ValueError(f"test_contexts {self.n_test}: {e}") from None

    def contexts(self, bounds: np.ndarray) -> np.ndarray:
        """The test contexts in the box ``bounds`` (D_c, 2): held-out interior contexts (off
        the database grid of the 1-D / 2-D tasks), a set per repetition (R, M, D_c) seeded by
        (test_seed, seed, repetition) or one shared set (M, D_c) seeded by test_seed; or the
        evenly spaced grid (M, D_c)."""
        from bpromp_jax.acquisition import box_grid
        from bpromp_jax.experiment import heldout_contexts

        if self.test_set == "grid":
            return box_grid(bounds, self.n_test)
        grid_axes = None
        if self.task != "3d":
            import envs.datasets as datasets

            db = datasets.database_contexts(self.task)
            grid_axes = [np.unique(db[:, j]) for j in range(db.shape[1])]

        def draw(seed):
            return heldout_contexts(
                bounds, self.n_test, seed=seed, margin=HELDOUT_MARGIN, grid_axes=grid_axes
            )

        if self.test_set == "heldout-shared":
            return draw(self.test_seed)
        return np.stack([draw([self.test_seed, self.seed, r]) for r in range(self.n_repetitions)])

    def reference_seed(self) -> int:
        """The demonstrator's seed at the test contexts: apart from the databases' seeds, and
        from another block's (``seed``) or test set's (``test_seed``)."""
        if self.test_set == "heldout-shared" or self.test_set == "grid":
            return 1_000_003 * self.test_seed + 7
        state = np.random.SeedSequence([self.test_seed, self.seed, 1_000_003]).generate_state(1)
        return int(state[0])

    def physics_options(self) -> dict:
        """The ``PouringEnv`` physics settings beyond the preset that the evaluation pours use:
        only those set, so that runs without them keep their records."""
        options = {}
        if self.freeze_parked:
            options["freeze_parked"] = True
        if self.one_rollout_per_pour:
            options["one_rollout_per_pour"] = True
        if self.sleep:
            options["mujoco_flags"] = (("sleep", "enable"),)
        return options

    def physics_record(self) -> dict:
        """The evaluation physics as a run's configuration records it (a resume must match
        it): the preset's settings and :meth:`physics_options`."""
        options = {k: [list(f) for f in v] if k == "mujoco_flags" else v
                   for k, v in self.physics_options().items()}  # fmt: skip
        return {"preset": self.physics, **PHYSICS_PRESETS[self.physics], **options}

    def pours_per_evaluation(self, config: ExperimentConfig) -> int:
        """Pours of one poured evaluation of a run of ``config``: arms x repetitions x test
        contexts, plus the 3-D task's requested demonstrations and the demonstrator's pours at
        the test contexts (which come before the first checkpoint)."""
        n_arms = len(arms(config.labels, config.predictions))
        n_test = self.n_test if self.test_set != "grid" else self.n_test ** int(self.task[0])
        demos = DEMO_POURS * len(config.strategies) * self.n_repetitions if self.task == "3d" else 0
        per_rep = self.test_set == "heldout"
        reference = self.reference_demos * n_test * (self.n_repetitions if per_rep else 1)
        return n_arms * self.n_repetitions * n_test + demos + reference

    @classmethod
    def from_args(cls, args: argparse.Namespace, **fields: Any) -> PouringTaskOptions:
        """The options of parsed flags (:func:`add_arguments`; ``task``, ``repetitions``,
        ``seed``), ``fields`` over them (e.g. ``reference_path``)."""
        names = ("backend", "ray_address", "cpu_share", "physics", "freeze_parked",
                 "one_rollout_per_pour", "sleep", "test_set", "test_contexts", "test_seed",
                 "reference_demos", "data_dir")  # fmt: skip
        given = {name: getattr(args, name) for name in names}
        return cls(
            task=args.task, n_repetitions=args.repetitions, seed=args.seed, **given, **fields
        )

    def __call__(self) -> Task:
        """:func:`pouring_task` with these options."""
        return pouring_task(**dataclasses.asdict(self))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of :class:`PouringTaskOptions` as command-line flags, in a group of their
    own (``--test-set``, ``--backend``, ``--physics``, ...; the task, seed and repetitions are the
    caller's): :meth:`PouringTaskOptions.from_args` reads them back."""
    ap = parser.add_argument_group("pouring task")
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
        "--backend",
        choices=BACKENDS,
        default="cpu",
        help="simulator of the evaluation pours: MuJoCo C threads, MJX, both at once "
        "(hybrid: the last --cpu-share of the repetitions pour with MuJoCo C, the others with "
        "MJX, so that every strategy of a repetition gets the same physics), or MuJoCo C on "
        "a Ray cluster (ray: the numbers of cpu; pip install -e '.[ray]')",
    )
    ap.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDRESS",
        help="--backend ray: the Ray cluster (default: a local Ray started with this host's "
        "cores; auto: the cluster this host belongs to, after `ray start`; host:6379)",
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
        "contacts, gravity compensated; speed and counts: envs/SCENE.md); recorded with the "
        "physics",
    )
    ap.add_argument(
        "--one-rollout-per-pour",
        action="store_true",
        help="MuJoCo C evaluation pours: each pour in one mujoco.rollout call instead of one "
        "per control period (PhysicsConfig.one_rollout_per_pour; --sleep needs it; speed: "
        "envs/SCENE.md); recorded with the physics",
    )
    ap.add_argument(
        "--sleep",
        action="store_true",
        help="with --one-rollout-per-pour: MuJoCo's sleeping, bodies at rest skipped (speed "
        "and counts: envs/SCENE.md); recorded with the physics",
    )
    ap.add_argument("--data-dir", default=None, help="folder of the pouring_<task>.npz files")


def demonstrator_reference(
    options: PouringTaskOptions, env: Any, demo_env: Any, contexts: np.ndarray
) -> dict[str, np.ndarray]:
    """The demonstrator at the test contexts (M, D_c) or (R, M, D_c), once per run: K =
    ``options.reference_demos`` demonstrations at each (one batch, each with its own draw of the
    demonstrator's variability), their trajectories (K, ..., T, D) and the costs (K, ...) of
    pouring them with ``env``'s physics. Kept at ``options.reference_path`` and reused, so that
    a resumed run compares with the same demonstrations; :class:`ReferenceMismatch` for a
    kept file of other physics, pour counts or contexts."""
    import jax

    from bpromp_jax import io
    from envs.demo_policy import DemoParams
    from envs.demonstrator import demonstrate

    path = None if options.reference_path is None else Path(options.reference_path)
    physics = json.dumps(options.physics_record(), sort_keys=True)
    k = options.reference_demos
    if path is not None and path.exists():
        ref = io.load_npz(path)
        if "physics_json" in ref and str(ref["physics_json"]) != physics:
            raise ReferenceMismatch(
                f"{path} was poured with the physics {ref['physics_json']}, this run pours "
                f"with {physics}; use another output folder"
            )
        if ref["cost"].shape != (k, *contexts.shape[:-1]):
            raise ReferenceMismatch(
                f"{path} holds {ref['cost'].shape} demonstrator pours, this run needs {k} per "
                f"test context {contexts.shape[:-1]}; use another output folder"
            )
        if ref["contexts"].shape == contexts.shape and np.array_equal(ref["contexts"], contexts):
            return ref
        raise ReferenceMismatch(f"{path} holds other test contexts; use another output folder")
    flat = contexts.reshape(-1, contexts.shape[-1])
    batch = np.tile(flat, (k, 1))  # (K * B, D_c): demonstration k of every context
    # the whole batch's variability drawn at once, as one call with the seed draws it, so
    # that a stopped and resumed reference equals an uninterrupted one (both cut the batch at
    # the same chunks). It is not what one call on the whole batch would give: the float32 IK
    # of the demonstrator and of the pours rounds by batch size, and the closed loop and the
    # pours are chaotic (measured: 34 of 300 demonstrations moved, chunks of 256 against one
    # batch; envs/SCENE.md, "Reproducibility across CPUs and batch sizes")
    seed = options.reference_seed()
    params = DemoParams.sample(np.random.default_rng(seed), len(batch))
    partial = None if path is None else path.with_name(path.stem + ".partial.npz")
    trajectories, cost = _reference_so_far(partial, batch, physics, seed)
    # "hybrid": each row on the engine it would pour on in one batch
    on_cpu = env.cpu_mask(len(batch)) if getattr(env, "backend", None) == "hybrid" else None
    with jax.enable_x64(False):  # the environment's IK and MJX run in float32
        for start in range(len(cost), len(batch), REFERENCE_CHUNK):
            rows = slice(start, start + REFERENCE_CHUNK)
            chunk = demonstrate(demo_env, batch[rows], params=_rows(params, rows)).trajectories
            split = {} if on_cpu is None else {"on_cpu": on_cpu[rows]}
            poured = env.rollout(batch[rows], chunk, **split).cost
            chunk = np.asarray(chunk, float)
            trajectories = chunk if trajectories is None else np.concatenate([trajectories, chunk])
            cost = np.concatenate([cost, np.asarray(poured, float)])
            if partial is not None and len(cost) < len(batch):  # kept across a restart
                io.save_npz(
                    partial,
                    {"batch": batch, "physics_json": physics, "seed": seed,
                     "trajectories": trajectories, "cost": cost},
                )  # fmt: skip
    shape = (k, *contexts.shape[:-1])
    ref = {
        "contexts": contexts,
        "trajectories": trajectories.reshape(*shape, *trajectories.shape[1:]),
        "cost": cost.reshape(shape),
    }
    if path is not None:  # with the cost's physics, checked on reuse
        io.save_npz(path, {**ref, "physics_json": physics})
        if partial.exists():
            partial.unlink()
    return ref


#: Demonstrations per chunk of a run's demonstrator reference: after each chunk the pours so
#: far are kept in ``reference.partial.npz``, so a run stopped while it pours its reference
#: continues from its last chunk.
REFERENCE_CHUNK = 256


def _rows(params: Any, rows: slice) -> Any:
    """The demonstrator's parameters (``DemoParams``) of the demonstrations ``rows``."""
    return dataclasses.replace(
        params, **{f.name: getattr(params, f.name)[rows] for f in dataclasses.fields(params)}
    )


def _reference_so_far(
    partial: Path | None, batch: np.ndarray, physics: str, seed: int
) -> tuple[np.ndarray | None, np.ndarray]:
    """The demonstrations (n, T, D) and their costs (n,) a stopped reference kept in
    ``partial``; (None, no costs) when there is none. One of another batch, physics or seed,
    or an inconsistent one, is refused."""
    from bpromp_jax import io

    if partial is None or not partial.exists():
        return None, np.zeros(0)
    kept = io.load_npz(partial)
    same = (
        str(kept["physics_json"]) == physics
        and np.array_equal(kept["batch"], batch)
        and "seed" in kept
        and int(kept["seed"]) == seed
        and kept["trajectories"].ndim == 3
        and len(kept["trajectories"]) == len(kept["cost"]) <= len(batch)
    )
    if not same:
        raise ReferenceMismatch(
            f"{partial} holds part of a reference of other physics, test contexts or seed; "
            "use another output folder"
        )
    return kept["trajectories"], kept["cost"]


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


def peak_errors(executed: np.ndarray, demonstrated: np.ndarray, task: str, dt: float) -> np.ndarray:
    """|peak tilt| and |time of the peak| errors of executed trajectories (B, T, D) against
    the mean peak and peak time of K demonstrations each (K, B, T, D); (B, 2), rad and s."""
    tilt = tilt_angles(executed, task)
    demo = tilt_angles(demonstrated.reshape(-1, *demonstrated.shape[-2:]), task)
    demo = demo.reshape(*demonstrated.shape[:2], -1)  # (K, B, T)
    peak = np.abs(tilt.max(-1) - demo.max(-1).mean(0))
    when = np.abs(tilt.argmax(-1) - demo.argmax(-1).mean(0)) * dt  # step t ends at (t + 1) dt
    return np.stack([peak, when], axis=-1)


def strategy_options(metadata: dict) -> dict:
    """Options a task gives its strategies: the lookahead measures the epistemic variance in
    trajectory space, through the task's ProMP basis (n_steps, n_basis, control_dim); a task
    without one (no ``n_basis`` in its metadata) gives none."""
    if "n_basis" not in metadata:
        return {}
    basis = (metadata["n_steps"], metadata["n_basis"], metadata["control_dim"])
    return {"lookahead": {"basis": basis}}


def pouring_task(task: str = "1d", **options: Any) -> Task:
    """The pouring task ``task`` ("1d", "2d", "3d") as an experiment :class:`Task`.

    Args:
        task: the task.
        options: the other fields of :class:`PouringTaskOptions` (``n_repetitions``, ``seed``,
            ``backend``, ``physics``, ``test_set``, ``reference_path``, ...), checked first.
    Returns:
        the Task: its database (1-D / 2-D: contexts (G, D_c), least-squares ProMP weights
        (G, N_BASIS * control_dim)) or demonstrator (3-D), test contexts, the demonstrator's
        mean cost (``reference_cost``) and the unavoidable cost there, the offline metrics,
        the lookahead's basis (``strategy_options``) and the metadata a run records.
    """
    import jax

    import envs.datasets as datasets
    import envs.pouring as pouring
    from bpromp_jax import promp
    from bpromp_jax.acquisition import box_grid
    from bpromp_jax.bayesian_promp import paper_covariance_prior

    o = PouringTaskOptions(task, **options)
    o.check()
    physics = o.physics_options()
    ray = {"ray_address": o.ray_address} if o.backend == "ray" else {}
    env = pouring.PouringEnv(
        task, o.backend, cpu_share=o.cpu_share, physics=o.physics, **physics, **ray
    )
    if o.backend == "ray":  # join now: a cluster that cannot be joined stops before any pour
        from envs.ray_pours import connect

        connect(o.ray_address)
    test_contexts = o.contexts(env.context_bounds)
    cpu_reps = cpu_repetitions(o.backend, o.n_repetitions, o.cpu_share)
    basis = promp.rbf_basis(env.n_steps, N_BASIS, env.control_dim, dtype=np.float64)
    n_weights = N_BASIS * env.control_dim
    same = o.backend in ("cpu", "ray") and o.physics == "default" and not physics
    demo_env = env if same else pouring.PouringEnv(task, "cpu")  # MuJoCo C, default physics
    reference = demonstrator_reference(o, env, demo_env, test_contexts)

    def to_weights(trajectories):
        return np.asarray(promp.fit_weights(basis, np.asarray(trajectories, float)), float)

    limits = np.asarray(COMMAND_LIMITS["3d" if task == "3d" else "tilt"], float)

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
        if o.backend == "hybrid":  # batch order (arm, repetition, test context)
            m = test_contexts.shape[-2]
            rep = np.arange(len(contexts)) // m % o.n_repetitions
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
        return peak_errors(executed(weights), demonstrations(rep, test_index), task, env.control_dt)

    flat_tests = test_contexts.reshape(-1, env.context_dim)
    unavoidable = np.maximum(env.desired(flat_tests) - env.n_active(flat_tests), 0)
    unavoidable = unavoidable.reshape(test_contexts.shape[:-1])
    meta = {
        "task": task,
        # Ray pours MuJoCo C as "cpu" does, the same numbers: a run resumes on either
        "backend": "cpu" if o.backend == "ray" else o.backend,
        "mujoco_c_repetitions": cpu_reps.tolist(),
        "physics": o.physics_record(),
        "n_basis": N_BASIS,
        "n_steps": env.n_steps,
        "control_dim": env.control_dim,
        "test_set": o.test_set,
        "test_contexts": o.n_test,
        "test_seed": o.test_seed,
        "heldout_margin": HELDOUT_MARGIN if o.test_set != "grid" else None,
        "reference_demos": o.reference_demos,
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
        strategy_options=strategy_options(meta),
        metadata=meta,
    )
    if task == "3d":
        from envs.demonstrator import demonstrate

        def demo(contexts, seed):
            with jax.enable_x64(False):
                trajectories = demonstrate(demo_env, contexts, seed=seed).trajectories
            progress.report(DEMO_POURS * len(contexts))
            return to_weights(trajectories)

        return Task(
            entropy_grid=box_grid(env.context_bounds, 10),
            demonstrate=demo,
            demonstration_pours=DEMO_POURS,
            **kw,
        )
    data = datasets.load_file(datasets.path_for(task, o.data_dir))
    meta["database"] = data["metadata"]
    contexts = data["contexts"]
    return Task(
        entropy_grid=contexts,
        candidates=contexts,
        candidate_weights=to_weights(data["trajectories"]),
        **kw,
    )
