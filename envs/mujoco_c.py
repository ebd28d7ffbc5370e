"""MuJoCo C engine of the pouring environment: ``mujoco.rollout`` threads over a batch.

One ``rollout`` call per control step (the servo targets interpolated over its substeps), the
solver warm start reset to zero at each call, so a pour is deterministic for any thread count
(``CpuStepper``). The demonstrator steps the same ``CpuStepper``. With
``PhysicsConfig.one_rollout_per_pour`` an open-loop pour is one call over all its physics steps
instead (``CpuStepper.pour``; deterministic for any thread count too). Every function takes
the environment's ``PourSpec`` (``PouringEnv.spec``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs import particles
from envs.pour_spec import PourSpec


class CpuStepper:
    """Advances B MuJoCo C full-physics states by one control period with ``mujoco.rollout``
    (threads over the batch). Shared by ``PouringEnv`` and the demonstrator, so that a
    recorded demonstration replays exactly."""

    def __init__(
        self, spec: PourSpec, grasp_height: np.ndarray, n_active: np.ndarray | None = None
    ) -> None:
        """``spec`` (``PouringEnv.spec``), ``grasp_height`` (B,) and, for
        ``physics.freeze_parked``, ``n_active`` (B,)."""

        self.spec = spec
        h = np.asarray(grasp_height, dtype=float).reshape(-1)
        active = [None] * len(h) if n_active is None else np.asarray(n_active).reshape(-1)
        # one model per environment: its grasp height and, with physics.freeze_parked, its
        # active particles (the models share their sizes, so rollout takes them as a list)
        self.models = [spec.model_for(x, k) for x, k in zip(h, active, strict=True)]
        n = len(self.models)
        self.nthread = max(1, min(spec.nthread, n))
        self.datas = [mujoco.MjData(self.models[0]) for _ in range(self.nthread)]
        self.nstate = mujoco.mj_stateSize(spec.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._roll = None  # the per-period stepping's thread pool and buffers, made by step
        self._buf = self._warm = None
        self._closed = False

    def step(self, state: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """state (B, nstate), ctrl (B, n_sub, 7) -> state after n_sub physics steps.

        Raises ValueError for a model with MuJoCo's sleeping on: stepped this way a tree
        stays asleep only where an ``MjData`` keeps one environment from call to call (a batch
        no larger than ``nthread``), so a pour's counts would depend on the batch size and the
        thread count; ``PhysicsConfig.one_rollout_per_pour`` (``pour``) is the way to sleep."""
        from mujoco import rollout

        if self._closed:
            raise RuntimeError("the stepper is closed")
        if self._buf is None:
            if self.models[0].opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP:
                raise ValueError(
                    "MuJoCo's sleeping (the sleep flag) needs PhysicsConfig.one_rollout_per_pour"
                    ": stepped one control period per mujoco.rollout call, a pour's counts "
                    "would depend on the batch size and the thread count (envs/SCENE.md)"
                )
            n = len(self.models)
            self._buf = np.empty((n, self.spec.n_substeps, self.nstate))
            self._warm = np.zeros((n, self.spec.model.nv))
            if self.nthread > 1:
                self._roll = rollout.Rollout(nthread=self.nthread)
        kw = dict(
            nstep=self.spec.n_substeps,
            state=self._buf,
            initial_warmstart=self._warm,
            skip_checks=False,
        )
        if self._roll is not None:
            out, _ = self._roll.rollout(self.models, self.datas, state, ctrl, **kw)
        else:
            out, _ = rollout.rollout(self.models, self.datas, state, ctrl, **kw)
        return out[:, -1].copy()

    def pour(
        self, state: np.ndarray, ctrl: np.ndarray, record_at: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """state (B, nstate), ctrl (B, N, 7): each environment's N physics steps in one
        ``rollout`` call (warm start zero at the start only) -> the final states (B, nstate)
        and, for the step indices ``record_at`` (R,), qpos (B, R, nq) after those steps.

        Thread ``w`` of ``nthread`` steps environments ``w, w + nthread, ...`` one after another
        on its own ``MjData``, reset before each: a pour never inherits another's sleep state
        (``rollout``'s own thread pool would carry it from one environment into the next)."""
        from concurrent.futures import ThreadPoolExecutor

        from mujoco import rollout

        n, nstep = ctrl.shape[:2]
        final = np.empty((n, self.nstate))
        rec = None if record_at is None else np.empty((n, len(record_at), self.spec.nq))

        def worker(w: int) -> None:
            d = self.datas[w]
            for b in range(w, n, self.nthread):
                m = self.models[b]
                mujoco.mj_resetData(m, d)
                out, _ = rollout.rollout(  # releases the GIL while it steps
                    m,
                    d,
                    state[b : b + 1],
                    ctrl[b : b + 1],
                    nstep=nstep,
                    initial_warmstart=np.zeros((1, m.nv)),
                    skip_checks=False,
                )
                final[b] = out[0, -1]
                if rec is not None:
                    rec[b] = out[0, record_at, 1 : 1 + self.spec.nq]

        with ThreadPoolExecutor(self.nthread) as pool:
            list(pool.map(worker, range(self.nthread)))  # re-raises a worker's error
        return final, rec

    def qpos(self, state: np.ndarray) -> np.ndarray:
        """(B, nq) from full-physics states (time, qpos, qvel, ...)."""
        return state[:, 1 : 1 + self.spec.nq].copy()

    def qvel(self, state: np.ndarray) -> np.ndarray:
        """(B, nv)."""
        nq, nv = self.spec.nq, self.spec.model.nv
        return state[:, 1 + nq : 1 + nq + nv].copy()

    def close(self) -> None:
        """Stop the rollout threads (the stepper cannot step afterwards)."""
        self._closed = True
        if self._roll is not None:
            self._roll.close()
            self._roll = None


def counts(
    spec: PourSpec, qpos: np.ndarray, grasp_height: np.ndarray, n_active: np.ndarray
) -> np.ndarray:
    """(B, 3) [in_mug, in_pitcher, spilled] of states qpos (B, nq) (MuJoCo C FK)."""
    out = np.empty((len(qpos), 3), dtype=int)
    # one MjData (each has a 32 MB arena); models of all grasp heights share its sizes
    d = mujoco.MjData(spec.model)
    for b in range(len(qpos)):
        m = spec.model_for(grasp_height[b], None)
        d.qpos[:] = qpos[b]
        mujoco.mj_kinematics(m, d)
        pos, mat = particles.pitcher_pose(d)
        out[b] = particles.count_masked(
            particles.particle_positions(qpos[b]), pos, mat, n_active[b]
        )
    return out


def ctrl_schedule(spec: PourSpec, q_prev: np.ndarray, q_next: np.ndarray) -> np.ndarray:
    """(B, n_sub, 7) servo targets over one control period, linear from q_prev to q_next."""
    w = (np.arange(1, spec.n_substeps + 1) / spec.n_substeps)[None, :, None]
    return q_prev[:, None] + w * (q_next - q_prev)[:, None]


def initial_state(
    spec: PourSpec, qpos0: np.ndarray, q_init: np.ndarray, grasp_height: np.ndarray
) -> np.ndarray:
    """(B, nstate) MuJoCo full-physics states at rest: qpos0 (B, nq), servo targets q_init
    (B, 7), grasp heights (B,)."""
    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    n = mujoco.mj_stateSize(spec.model, kind)
    out = np.empty((len(qpos0), n))
    d = mujoco.MjData(spec.model)
    for b in range(len(qpos0)):
        m = spec.model_for(grasp_height[b], None)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos0[b]
        d.ctrl[:] = q_init[b]
        mujoco.mj_getState(m, d, out[b], kind)
    return out


def rollout(
    spec: PourSpec,
    n_active: np.ndarray,
    h: np.ndarray,
    q_init: np.ndarray,
    targets: np.ndarray,
    qpos0: np.ndarray,
    record_every: int | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """MuJoCo C pours of prepared inputs (``PouringEnv.prepare``): counts (B, 3) and the
    recorded qpos (B, R, nq) or None (qpos0, then every ``record_every`` control steps)."""
    stepper = CpuStepper(spec, h, n_active)
    state = initial_state(spec, qpos0, q_init, h)
    rec = [qpos0.copy()] if record_every else None
    try:
        if spec.physics.one_rollout_per_pour:
            state, recorded = stepper.pour(
                state, *pour_schedule(spec, q_init, targets, record_every)
            )
            if rec is not None:
                rec.extend(np.moveaxis(recorded, 1, 0))
        else:
            q_prev = q_init
            for t in range(spec.n_steps):
                state = stepper.step(state, ctrl_schedule(spec, q_prev, targets[:, t]))
                q_prev = targets[:, t]
                if record_every and (t + 1) % record_every == 0:
                    rec.append(stepper.qpos(state))
    finally:
        stepper.close()
    final = counts(spec, stepper.qpos(state), h, n_active)
    return final, (np.stack(rec, axis=1) if rec is not None else None)


def pour_schedule(
    spec: PourSpec, q_init: np.ndarray, targets: np.ndarray, record_every: int | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The servo schedule of a whole pour, (B, n_steps * n_sub, 7) (every control period's
    ``ctrl_schedule``, concatenated), and the physics steps (R,) after which the per-period
    loop records qpos (the ends of every ``record_every``-th control period), or None."""
    prev = np.concatenate([q_init[:, None], targets[:, :-1]], axis=1)
    ctrl = np.concatenate(
        [ctrl_schedule(spec, prev[:, t], targets[:, t]) for t in range(spec.n_steps)], axis=1
    )
    if not record_every:
        return ctrl, None
    ends = np.arange(record_every, spec.n_steps + 1, record_every)  # control periods done
    return ctrl, ends * spec.n_substeps - 1
