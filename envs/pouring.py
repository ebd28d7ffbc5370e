"""The pouring task: contexts, control, rollouts and the task cost (MuJoCo C or MJX).

``PouringEnv(task, backend)`` runs batches of pours of the scene in ``envs/scene.py``.

Contexts (rows of ``contexts``, shape (B, D_c), inside ``env.context_bounds``)
    * ``"1d"``: [pitcher_fill] in [0.05, 1]; the mug should end up full (50 particles).
    * ``"2d"``: [pitcher_fill, mug_fill] in [0.05, 1]^2; desired count round(mug_fill * 50).
    * ``"3d"``: [pitcher_fill, mug_fill, grasp_height] in [0.05, 1]^2 x [0, 1].
    ``pitcher_fill`` puts max(1, round(pitcher_fill * n_particles)) particles into the pitcher
    (n_particles = 100 by default, so 5..100); the others stay parked, identically in every
    environment.

Control (``trajectories``, shape (B, T, D), T = ``env.n_steps``, one row per control step)
    * 1-D / 2-D tasks, D = 1: the tilt angle theta (rad) of the pitcher about its pouring edge
      (world x axis through ``scene.POUR_EDGE_HOME``; 0 = upright, > 0 pours towards the mug).
    * 3-D task, D = 6: the TCP pose [x, y, z, a, b, c]: world position (m) and Euler angles
      (rad) of the TCP rotation relative to its home orientation (``envs.kinematics``).
    The commanded pose of step t is converted to joint targets by JAX inverse kinematics
    (damped least squares, warm-started along the trajectory, vmapped over the batch); the
    position servos follow targets interpolated linearly over the control period.

Timing
    Physics step 2 ms, control period ``CONTROL_DT`` = 20 ms (``N_SUBSTEPS`` = 10 physics
    steps), duration ``DURATION`` = 6 s, so T = 300 control steps (3000 physics steps). The
    pour and the settling of the last particles fit into 6 s for the scripted demonstrator.
    Step t's target is reached at time (t + 1) * CONTROL_DT; the arm starts at rest at the
    home pose (t = -1) with the particles in a lattice in the upright pitcher.

Cost
    ``task_cost`` = |final in_mug - desired| (the paper's l2 error on the particle count of a
    single pour). Counts at the end (``particles.count_particles`` rules): in the mug takes
    precedence, then in the pitcher, everything else (including particles still in flight)
    is spilled, so in_mug + in_pitcher + spilled = particles poured into the pitcher.

Backends
    ``"cpu"``: MuJoCo C through ``mujoco.rollout`` (threads over the batch), one call per
    control step, the solver warm start reset to zero at each call (deterministic;
    ``envs/mujoco_c.py``).
    ``"mjx"``: ``jax.jit(jax.vmap(episode))`` (``envs/mjx_engine.py``) with ``lax.scan`` over
    control steps and substeps (state in, state out); ``impl`` is passed to ``mjx.put_model``
    (``"jax"``, ``"warp"``). The grasp height (3-D task) changes only ``model.body_pos`` of the
    pitcher, so the MJX model is vmapped over that one field and MuJoCo C gets a model per
    height. The MJX backend caps the collision work by default (``envs/physics.py``:
    ``max_geom_pairs`` 1000, ``max_contact_points`` 500 for 100 particles, chosen from the
    contacts MuJoCo C sees in full pours; pass either as a keyword to override, None to drop the
    cap). ``impl="warp"`` needs warp-lang (``mujoco-mjx[warp]``) and runs on a CUDA GPU, else on
    the CPU; the constructor says what is missing. Its buffers come from the physics config, and
    an overflow raises RuntimeError.
    ``"hybrid"``: both at once. A batch is split (``cpu_share``, or the caller's ``on_cpu``
    mask): the MJX part is dispatched first (JAX dispatch is asynchronous) and MuJoCo C
    pours the rest on the host's threads meanwhile, so a GPU host can pour at up to the sum
    of the two rates (the measured rates: ``benchmarks/RESULTS.md``). Each environment's
    counts are exactly those of its backend (MJX float32 with caps, or MuJoCo C); the caps are
    custom numerics, which MuJoCo C ignores. An error of the MuJoCo C part is raised once the
    MJX part has ended (an episode under way cannot be stopped), with the MJX part's error, if
    it failed too, in a note.
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import functools
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from bpromp_jax import progress
from envs import mujoco_c, particles, scene
from envs import physics as physics_config
from envs.pour_spec import PourSpec

if TYPE_CHECKING:
    import jax

    from envs.mjx_engine import MjxEngine

# JAX (the IK, MJX) is imported where it is used: a MuJoCo C environment, e.g. on a Ray
# worker, is built and pours without it

TASKS = ("1d", "2d", "3d")
BACKENDS = ("cpu", "mjx", "hybrid", "ray")
MJX_IMPLS = (None, "jax", "warp")
#: pours per thread of a MuJoCo C chunk while a run's progress bar listens
PROGRESS_CHUNK = 4
CONTROL_DT = 0.02
DURATION = 6.0
# Physics presets of the evaluation pours (envs/physics.py). "default" is the physics the
# databases were recorded with; the others trade fidelity for speed (envs/SCENE.md, "Cheaper
# physics": their counts and speeds, measured by benchmarks/physics_variants.py).
PHYSICS_PRESETS = physics_config.PRESETS
#: PouringEnv keywords that name a PhysicsConfig field under the scene's MJCF name
_CAP_KEYWORDS = {"max_geom_pairs": "mjx_geom_pairs", "max_contact_points": "mjx_contact_points"}
PITCHER_CAPACITY = 100
MUG_CAPACITY = 50
DEFAULT_GRASP_HEIGHT = 0.5
FILL_BOUNDS = (0.05, 1.0)
#: the largest |command| a pour accepts: a tilt (1-D / 2-D tasks) within a full turn; the 3-D
#: task's TCP position within 2 m of the base (the Panda reaches 0.86 m) and Euler angles
#: within a full turn
COMMAND_LIMITS = {"tilt": (2 * np.pi,), "3d": (2.0, 2.0, 2.0, 2 * np.pi, 2 * np.pi, 2 * np.pi)}
GRASP_BOUNDS = (0.0, 1.0)
CONTEXT_NAMES = {
    "1d": ("pitcher_fill",),
    "2d": ("pitcher_fill", "mug_fill"),
    "3d": ("pitcher_fill", "mug_fill", "grasp_height"),
}


def context_bounds(task: str) -> np.ndarray:
    """The context box (D_c, 2) of a task: the pitcher fill (1-D), and the mug fill (2-D), and
    the grasp height (3-D)."""
    bounds = [FILL_BOUNDS] + ([FILL_BOUNDS] if task != "1d" else [])
    bounds += [GRASP_BOUNDS] if task == "3d" else []
    return np.array(bounds, dtype=float)


@dataclass
class RolloutResult:
    """Outcome of a batch of pours (all arrays have the batch size B first).

    Attributes:
      in_mug, in_pitcher, spilled: (B,) int final particle counts (sum = ``n_poured``).
      n_poured: (B,) int particles put into the pitcher.
      desired: (B,) int desired number in the mug.
      qpos: (B, R, nq) recorded ``qpos`` (arm joints then particle positions) at
        ``record_times`` or None.
      record_times: (R,) seconds of the recorded states, or None.
      grasp_height: (B,) grasp heights used.
      joint_targets: (B, T, 7) servo targets from IK.
    """

    in_mug: np.ndarray
    in_pitcher: np.ndarray
    spilled: np.ndarray
    n_poured: np.ndarray
    desired: np.ndarray
    grasp_height: np.ndarray
    joint_targets: np.ndarray
    qpos: np.ndarray | None = None
    record_times: np.ndarray | None = None

    @property
    def cost(self) -> np.ndarray:
        """(B,) |in_mug - desired|."""
        return np.abs(self.in_mug - self.desired).astype(float)


class PouringEnv:
    """Batched pouring environment (see the module docstring for contexts, control, cost).

    Args:
      task: ``"1d"``, ``"2d"`` or ``"3d"``.
      backend: ``"cpu"`` (MuJoCo C, ``mujoco.rollout`` threads), ``"mjx"``,
        ``"hybrid"`` (part of each batch on each, at the same time) or ``"ray"`` (MuJoCo C on
        the workers of a Ray cluster, ``envs/ray_pours.py``: the same pours as ``"cpu"``).
      n_particles: particle bodies in the scene (capacity of a full pitcher).
      mug_capacity: desired count of a full mug (1-D task; 2-D/3-D scale it by mug_fill).
      duration, control_dt: episode length and control period (s); T = duration / control_dt.
      nthread: MuJoCo C threads (default: all cores).
      impl: MJX implementation for ``mjx.put_model`` (None: default, "jax", "warp"); only
        the ``"mjx"`` and ``"hybrid"`` backends use it. "warp" (a CUDA GPU, else the CPU)
        raises RuntimeError here if warp-lang is missing.
      cpu_share: ``"hybrid"``: the fraction of a batch MuJoCo C pours (the last
        round(cpu_share * B) environments, unless ``rollout`` gets ``on_cpu``).
      ik_iterations: damped-least-squares iterations per control step.
      ray_address: ``"ray"``: the cluster (None: a local Ray with the host's cores; ``"auto"``:
        the cluster this host belongs to; ``"host:6379"``).
      ray_chunk: ``"ray"``: pours per Ray task.
      physics: an ``envs.physics.PhysicsConfig`` or a preset name (``"default"``, ``"fast"``,
        ``"faster"``: ``physics.default_config(name, n_particles)``).
      **overrides: single fields of the physics config (``solver``, ``iterations``,
        ``ls_iterations``, ``timestep``, ``tolerance``, ``particle_damping``, ...), with the MJX
        caps also under their MJCF names ``max_geom_pairs`` / ``max_contact_points`` (None
        drops a cap; only the ``"mjx"`` and ``"hybrid"`` backends put them in the MJCF).
    """

    def __init__(
        self,
        task: str = "1d",
        backend: str = "cpu",
        *,
        n_particles: int = PITCHER_CAPACITY,
        mug_capacity: int = MUG_CAPACITY,
        duration: float = DURATION,
        control_dt: float = CONTROL_DT,
        nthread: int | None = None,
        impl: str | None = None,
        ik_iterations: int = 8,
        cpu_share: float = 0.5,
        physics: physics_config.PhysicsConfig | str = "default",
        ray_address: str | None = None,
        ray_chunk: int = 4,
        **overrides,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if not 1 <= n_particles <= len(particles.pitcher_lattice()):
            raise ValueError(f"n_particles must lie in [1, {len(particles.pitcher_lattice())}]")
        if impl not in MJX_IMPLS:
            raise ValueError(f"impl must be one of {MJX_IMPLS}, got {impl!r}")
        if not 0.0 <= cpu_share <= 1.0:
            raise ValueError(f"cpu_share must lie in [0, 1], got {cpu_share}")
        if backend in ("mjx", "hybrid") and impl == "warp":
            from envs.mjx_engine import check_warp_available

            check_warp_available()  # fail here, not at the first rollout inside jit
        if backend == "ray":
            from envs.ray_pours import require_ray

            require_ray()  # the install line before any work
        if int(ray_chunk) < 1:
            raise ValueError(f"ray_chunk must be >= 1, got {ray_chunk}")
        self.task = task
        self.backend = backend
        self.n_particles = int(n_particles)
        self.mug_capacity = int(mug_capacity)
        config = (
            physics_config.default_config(physics, self.n_particles)
            if isinstance(physics, str)
            else physics
        )
        fields = {f.name for f in dataclasses.fields(physics_config.PhysicsConfig)}
        changes = {_CAP_KEYWORDS.get(k, k): v for k, v in overrides.items()}
        unknown = sorted(set(changes) - fields)
        if unknown:
            raise ValueError(f"unknown physics settings {unknown}; known: {sorted(fields)}")
        self.physics = config.replace(**changes)
        # the caps only matter to MJX; MuJoCo C's MJCF stays unchanged
        options = self.physics.scene_options(mjx_caps=backend in ("mjx", "hybrid"))
        self.xml = scene.build_scene_xml(
            n_particles=self.n_particles, grasp_height=DEFAULT_GRASP_HEIGHT, **options
        )
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        ts = float(self.model.opt.timestep)
        self.n_substeps = round(control_dt / ts)
        if self.n_substeps < 1 or abs(self.n_substeps * ts - control_dt) > 1e-9:
            raise ValueError(f"control_dt must be a multiple of the time step {ts}")
        self.control_dt = float(control_dt)
        self.n_steps = round(duration / control_dt)
        if self.n_steps < 1:
            raise ValueError("duration must be at least one control period")
        self.duration = self.n_steps * self.control_dt
        self.control_dim = 6 if task == "3d" else 1
        self.context_bounds = context_bounds(task)
        self.context_names = CONTEXT_NAMES[task]
        self.nthread = nthread or os.cpu_count() or 1
        self.impl = impl
        self.cpu_share = float(cpu_share)
        self.ik_iterations = int(ik_iterations)
        self.ray_address = ray_address
        self.ray_chunk = int(ray_chunk)
        #: what builds this environment's MuJoCo C twin on a Ray worker (one thread per pour)
        self.recipe = dict(
            task=task,
            backend="cpu",
            n_particles=self.n_particles,
            mug_capacity=self.mug_capacity,
            duration=duration,
            control_dt=control_dt,
            nthread=1,
            ik_iterations=self.ik_iterations,
            physics=self.physics,
        )
        self._models: dict[tuple[float, int | None], mujoco.MjModel] = {}
        #: body ids of particle0, particle1, ... (particle i is active when i < n_active)
        self._particle_bodies = np.array(
            [
                mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"particle{i}")
                for i in range(self.n_particles)
            ]
        )
        self._mjx: MjxEngine | None = None

    # ---------------------------------------------------------------- contexts / inputs
    @property
    def context_dim(self) -> int:
        """D_c."""
        return len(self.context_bounds)

    @property
    def nq(self) -> int:
        """nq, the length of ``qpos`` (7 arm joints, then 3 slide joints per particle)."""
        return int(self.model.nq)

    def check_contexts(self, contexts: ArrayLike) -> np.ndarray:
        """Validated (B, D_c) float64 copy of ``contexts``; ValueError if malformed."""
        c = np.asarray(contexts, dtype=float)
        if c.ndim != 2 or c.shape[1] != self.context_dim or c.shape[0] < 1:
            raise ValueError(
                f"contexts must have shape (B, {self.context_dim}) for task {self.task!r}, "
                f"got {c.shape}"
            )
        if not np.isfinite(c).all():
            raise ValueError("contexts contain NaN or inf")
        lo, hi = self.context_bounds[:, 0], self.context_bounds[:, 1]
        bad = (c < lo - 1e-9) | (c > hi + 1e-9)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(
                f"context {i}, {self.context_names[j]} = {c[i, j]} is outside [{lo[j]}, {hi[j]}]"
            )
        return np.clip(c, lo, hi)

    def check_trajectories(self, trajectories: ArrayLike, batch: int) -> np.ndarray:
        """Validated (B, T, D) float64 copy; ValueError on a wrong shape, NaN/inf, or a
        command beyond ``COMMAND_LIMITS`` (not a pose of this scene)."""
        x = np.asarray(trajectories, dtype=float)
        want = (batch, self.n_steps, self.control_dim)
        if x.shape != want:
            raise ValueError(f"trajectories must have shape {want}, got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("trajectories contain NaN or inf")
        limits = np.asarray(COMMAND_LIMITS["3d" if self.task == "3d" else "tilt"])
        bad = np.abs(x) > limits
        if bad.any():
            b, t, j = np.argwhere(bad)[0]
            raise ValueError(
                f"trajectory {b} commands {x[b, t, j]:g} in dimension {j} at step {t}, beyond "
                f"+-{limits[j]:g} (a tilt in rad, or a TCP position in m / Euler angle in rad)"
            )
        return x

    def n_active(self, contexts: ArrayLike) -> np.ndarray:
        """(B,) particles in the pitcher: max(1, round(pitcher_fill * n_particles))."""
        c = np.asarray(contexts, dtype=float)
        return np.clip(np.rint(c[:, 0] * self.n_particles), 1, self.n_particles).astype(int)

    def desired(self, contexts: ArrayLike) -> np.ndarray:
        """(B,) desired particle count in the mug."""
        c = np.asarray(contexts, dtype=float)
        if self.task == "1d":
            return np.full(len(c), self.mug_capacity, dtype=int)
        return np.rint(c[:, 1] * self.mug_capacity).astype(int)

    def grasp_heights(self, contexts: ArrayLike) -> np.ndarray:
        """(B,) grasp heights (0.5 for the 1-D / 2-D tasks)."""
        c = np.asarray(contexts, dtype=float)
        if self.task == "3d":
            return c[:, 2].copy()
        return np.full(len(c), DEFAULT_GRASP_HEIGHT)

    # ---------------------------------------------------------------- kinematics
    def home_arm_qpos(self, grasp_height: ArrayLike) -> np.ndarray:
        """(B, 7) arm configurations holding the pitcher upright at home."""
        h = np.asarray(grasp_height, dtype=float).reshape(-1)
        out = np.tile(scene.HOME_QPOS, (len(h), 1))
        other = np.abs(h - DEFAULT_GRASP_HEIGHT) > 1e-12
        if other.any():
            import jax.numpy as jnp

            from envs import kinematics

            out[other] = np.asarray(kinematics.ik_home_batch(jnp.asarray(h[other], jnp.float32)))
        return out

    def tilt_to_command(self, theta: ArrayLike, grasp_height: ArrayLike) -> np.ndarray:
        """Tilt angles (B, T) -> trajectories (B, T, D) of this task (3-D: TCP poses)."""
        th = np.asarray(theta, dtype=float)
        if self.task != "3d":
            return th[..., None]
        h = np.asarray(grasp_height, dtype=float).reshape(-1)
        out = _tilt_to_pose6_batch()(th.astype(np.float32), h.astype(np.float32))
        return np.asarray(out, dtype=float)

    def target_poses(
        self, trajectories: ArrayLike, grasp_height: ArrayLike
    ) -> tuple[jax.Array, jax.Array]:
        """TCP targets (B, T, 3), (B, T, 3, 3) of validated trajectories (B, T, D)."""
        x = np.asarray(trajectories, np.float32)
        h = np.asarray(grasp_height, np.float32)
        return _target_poses_fn(self.task == "3d")(x, h)

    def joint_targets(
        self, trajectories: ArrayLike, grasp_height: ArrayLike, q_init: ArrayLike
    ) -> np.ndarray:
        """IK joint targets (B, T, 7) of validated trajectories (B, T, D): one jitted program
        from the commands to the targets (compiled once per batch size, whose float32
        round-off it follows: envs/SCENE.md, "Reproducibility across CPUs and batch sizes")."""
        fn = _joint_targets_fn(self.task == "3d", self.ik_iterations)
        x = np.asarray(trajectories, np.float32)
        h = np.asarray(grasp_height, np.float32).reshape(-1)
        return np.asarray(fn(x, h, np.asarray(q_init, np.float32)), dtype=float)

    # ---------------------------------------------------------------- initial state
    def initial_qpos(self, n_active: ArrayLike, q_init: ArrayLike) -> np.ndarray:
        """(B, nq): arm at ``q_init`` (B, 7), particles in the upright pitcher's lattice
        (first n_active) or parked (the same places in every environment)."""
        n_active = np.asarray(n_active).reshape(-1)
        lattice = particles.pitcher_lattice()[: self.n_particles]
        inside = lattice @ scene.PITCHER_HOME_MAT.T + np.asarray(scene.PITCHER_HOME_POS)
        park = scene.park_positions(self.n_particles)
        out = np.empty((len(n_active), self.nq))
        out[:, : scene.N_ARM] = q_init
        for b, n in enumerate(n_active):
            p = park.copy()
            p[:n] = inside[:n]
            out[b, scene.N_ARM :] = p.ravel()
        return out

    def model_for(self, grasp_height: float, n_active: int | None = None) -> mujoco.MjModel:
        """MuJoCo C model with the pitcher held at ``grasp_height`` (cached). With
        ``physics.freeze_parked`` and ``n_active`` given, the particles from ``n_active`` on
        collide with nothing and float where they are parked (gravity compensated); the
        model's sizes, and so its states, are those of ``self.model`` either way. MuJoCo's
        midphase is off unless ``physics.mujoco_flags`` has ``("midphase", "enable")``: it
        only skips geom pairs that cannot touch, so the pours are the same without it, and on
        this scene it does not pay for itself (envs/SCENE.md, "Midphase off", has the
        measurements). ``self.model``, which MJX is given, has it as MuJoCo's default (MJX has
        no midphase; MuJoCo Warp refuses the flag)."""
        frozen = (
            int(n_active)
            if self.physics.freeze_parked and n_active is not None and n_active < self.n_particles
            else None
        )
        key = (float(grasp_height), frozen)
        if key not in self._models:
            m = copy.deepcopy(self.model)
            if key != (DEFAULT_GRASP_HEIGHT, None):  # that one as compiled, to the last bit
                m.body_pos[scene.PITCHER_BODY_ID] = scene.pitcher_body_pos(key[0])
            if not self.physics.midphase:
                m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
            if frozen is not None:
                if self.model.ngravcomp == 0:  # MuJoCo skips gravcomp in such a model
                    raise ValueError("freeze_parked needs a scene with gravity compensation")
                parked = self._particle_bodies[frozen:]
                m.body_gravcomp[parked] = 1.0
                geoms = np.isin(m.geom_bodyid, parked)
                m.geom_contype[geoms] = 0
                m.geom_conaffinity[geoms] = 0
            self._models[key] = m
        return self._models[key]

    def prepare(
        self, contexts: ArrayLike, trajectories: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Validate and derive everything a rollout needs.

        Returns (contexts (B, D_c), n_active (B,), grasp_height (B,), q_init (B, 7),
        joint targets (B, T, 7), qpos0 (B, nq)).
        """
        c = self.check_contexts(contexts)
        x = self.check_trajectories(trajectories, len(c))
        n_active = self.n_active(c)
        h = self.grasp_heights(c)
        q_init = self.home_arm_qpos(h)
        targets = self.joint_targets(x, h, q_init)
        return c, n_active, h, q_init, targets, self.initial_qpos(n_active, q_init)

    # ---------------------------------------------------------------- rollouts
    def rollout(
        self,
        contexts: ArrayLike,
        trajectories: ArrayLike,
        *,
        record_every: int | None = None,
        on_cpu: ArrayLike | None = None,
    ) -> RolloutResult:
        """Run B pours.

        Args:
          contexts: (B, D_c) inside ``context_bounds``.
          trajectories: (B, T, D) commands (see the module docstring).
          record_every: record ``qpos`` every this many control steps (and at t = 0).
          on_cpu: ``"hybrid"`` backend only: (B,) bool, True where MuJoCo C pours (default:
            the last round(cpu_share * B) environments).

        Returns:
          RolloutResult with final counts (B,) and optionally recorded states.
        """
        if record_every is not None and int(record_every) < 1:
            raise ValueError("record_every must be >= 1")
        if on_cpu is not None and self.backend != "hybrid":
            raise ValueError(f"on_cpu needs backend='hybrid', not {self.backend!r}")
        c, n_active, h, q_init, targets, qpos0 = self.prepare(contexts, trajectories)
        inputs = (n_active, h, q_init, targets, qpos0, record_every)
        if self.backend == "cpu":
            counts, rec = self._rollout_cpu(*inputs)
        elif self.backend == "ray":
            from envs import ray_pours

            counts, rec = ray_pours.rollout(
                (type(self), self.recipe),
                *inputs,
                address=self.ray_address,
                chunk=self.ray_chunk,
                on_chunk=progress.report,
            )
        elif self.backend == "mjx":
            counts, rec = self.mjx.start(*inputs)()
            progress.report(len(counts))
        else:
            counts, rec = self._rollout_hybrid(*inputs, self.cpu_mask(len(c), on_cpu))
        times = None
        if rec is not None:
            times = np.arange(rec.shape[1]) * record_every * self.control_dt
        return RolloutResult(
            in_mug=counts[:, 0],
            in_pitcher=counts[:, 1],
            spilled=counts[:, 2],
            n_poured=n_active,
            desired=self.desired(c),
            grasp_height=h,
            joint_targets=targets,
            qpos=rec,
            record_times=times,
        )

    def task_cost(self, contexts: ArrayLike, trajectories: ArrayLike) -> np.ndarray:
        """(B,) |final particles in the mug - desired| of rolling out ``trajectories``."""
        return self.rollout(contexts, trajectories).cost

    # ---------------------------------------------------------------- engines
    @property
    def spec(self) -> PourSpec:
        """What the engines (``envs.mujoco_c``, ``envs.mjx_engine``) need of this environment."""
        return PourSpec(
            model=self.model,
            model_for=self.model_for,
            physics=self.physics,
            impl=self.impl,
            n_substeps=self.n_substeps,
            n_steps=self.n_steps,
            nthread=self.nthread,
        )

    @property
    def mjx(self) -> MjxEngine:
        """The MJX engine of this environment (``envs.mjx_engine``; built on first use)."""
        if self._mjx is None:
            from envs.mjx_engine import MjxEngine

            self._mjx = MjxEngine(self.spec)
        return self._mjx

    def cpu_mask(self, batch: int, on_cpu: ArrayLike | None = None) -> np.ndarray:
        """(batch,) bool: the environments MuJoCo C pours in a ``"hybrid"`` rollout."""
        if on_cpu is None:
            n_cpu = round(self.cpu_share * batch)
            return np.arange(batch) >= batch - n_cpu
        mask = np.asarray(on_cpu)
        if mask.shape != (batch,) or mask.dtype != bool:
            raise ValueError(
                f"on_cpu must be a bool array of shape ({batch},), got {mask.dtype} {mask.shape}"
            )
        return mask

    def _rollout_cpu(self, n_active, h, q_init, targets, qpos0, record_every):
        """MuJoCo C pours on this host's threads; while a progress sink listens
        (``bpromp_jax.progress``), in chunks of :data:`PROGRESS_CHUNK` pours per thread, each
        reported as it finishes (a pour does not depend on its batch: the same numbers)."""
        arrays = (n_active, h, q_init, targets, qpos0)
        n = len(qpos0)
        size = PROGRESS_CHUNK * self.nthread if progress.active() else n
        parts = []
        for s in range(0, n, size):
            chunk = tuple(a[s : s + size] for a in arrays)
            parts.append(mujoco_c.rollout(self.spec, *chunk, record_every))
            progress.report(min(size, n - s))
        counts = np.concatenate([p[0] for p in parts])
        rec = None if parts[0][1] is None else np.concatenate([p[1] for p in parts])
        return counts, rec

    def _rollout_hybrid(self, n_active, h, q_init, targets, qpos0, record_every, on_cpu):
        arrays = (n_active, h, q_init, targets, qpos0)
        on_mjx = ~on_cpu
        parts = []
        # MJX on a thread of its own: on a GPU the call of an episode (a loop of kernels)
        # returns only when it is done, so dispatching it here would pour the parts in turn;
        # the thread waits in XLA without the GIL while MuJoCo C pours below. JAX's settings
        # are thread-local: the caller's precision goes along (its other contexts, e.g. a
        # default device, do not; the MJX part runs on JAX's default device)
        import jax

        x64 = bool(jax.config.jax_enable_x64)

        def pour_on_mjx():
            with jax.enable_x64(x64):
                return self.mjx.start(*(a[on_mjx] for a in arrays), record_every)()

        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            mjx_part = pool.submit(pour_on_mjx) if on_mjx.any() else None
            try:
                if on_cpu.any():
                    cpu_arrays = (a[on_cpu] for a in arrays)
                    parts.append((on_cpu, mujoco_c.rollout(self.spec, *cpu_arrays, record_every)))
                    progress.report(int(on_cpu.sum()))
            except BaseException as cpu_error:
                # an episode under way cannot be stopped: the error is raised once the MJX part
                # has ended, and names that part's own error, which would be lost otherwise
                mjx_error = None if mjx_part is None else mjx_part.exception()
                if mjx_error is not None:
                    cpu_error.add_note(
                        f"the MJX part failed too: {type(mjx_error).__name__}: {mjx_error}"
                    )
                raise
            if mjx_part is not None:
                parts.append((on_mjx, mjx_part.result()))
                progress.report(int(on_mjx.sum()))
        counts = np.empty((len(qpos0), 3), dtype=int)
        rec = None
        for mask, (part_counts, part_rec) in parts:
            counts[mask] = part_counts
            if part_rec is not None:
                rec = np.empty((len(qpos0), *part_rec.shape[1:])) if rec is None else rec
                rec[mask] = part_rec
        return counts, rec


@functools.cache
def _tilt_to_pose6_batch():
    """(B, T) tilts, (B,) grasp heights -> (B, T, 6) commands, jitted (the demonstrator calls
    it every control step, where op-by-op dispatch of the vmapped kinematics would dominate)."""
    import jax

    from envs import kinematics

    return jax.jit(jax.vmap(kinematics.tilt_to_pose6))


def _target_poses(three_d: bool, x: jax.Array, h: jax.Array) -> tuple[jax.Array, jax.Array]:
    import jax

    from envs import kinematics

    if three_d:
        return kinematics.tcp_from_pose6(x)
    pos, mat = kinematics.pitcher_pose_from_tilt(x[..., 0])
    return jax.vmap(kinematics.tcp_from_pitcher)(pos, mat, h)


@functools.cache
def _target_poses_fn(three_d: bool):
    """jit of the commands' TCP targets (one program per task family)."""
    import jax

    return jax.jit(functools.partial(_target_poses, three_d))


@functools.cache
def _joint_targets_fn(three_d: bool, n_iter: int):
    """jit(commands -> TCP targets -> vmap(ik_trajectory)) with ``n_iter`` iterations."""
    import jax

    from envs import kinematics

    ik = jax.vmap(functools.partial(kinematics.ik_trajectory, n_iter=n_iter))

    def targets(x, h, q_init):
        return ik(*_target_poses(three_d, x, h), q_init)

    return jax.jit(targets)
