"""Scripted closed-loop demonstrator for the pouring task (paper Sec. V-A2), MuJoCo C
(for a ``backend="mjx"`` environment the same policy in JAX over MJX:
``envs/batched_demonstrator.py``).

It plays the human teacher: for each context it tilts the pitcher, watches the particles
and decides online when to stop, and records the commanded tilt trajectory (T,) (1-D /
2-D tasks; the 3-D task gets the equivalent 6-D TCP poses for its grasp height).

Policy (per environment, every control step of ``CONTROL_DT``)
    1. wait ``delay`` s upright;
    2. approach: tilt at ``v_fast`` until the first particle leaves the pitcher;
    3. pour: tilt on at ``v_pour`` while the outflow (particles that left the pitcher in the
       last 0.2 s, per s) is below ``rate`` (at most the number still wanted, per s), hold
       while it is up to twice that, tilt back at v_pour / 2 above; never beyond
       ``theta_max``;
    4. stop when in_mug + particles in flight towards the mug (drag-aware ballistic guess of
       where they cross the rim height) + particles at the spout + outflow * ``lead``
       reaches the desired count:
       tilt back to upright at ``v_back`` and stay there;
    5. if the pitcher is empty first, hold the angle (the paper does not bring the pitcher
       back once it is empty); if it holds too little, the mug stays short, as in the paper.

Variability (seeded): v_fast, v_pour, v_back, rate, lead, delay and theta_max are drawn
per demonstration from the ranges in ``DemoParams.sample``, so two demonstrations of one
context differ in speed and timing.

The demonstrator steps the same ``CpuStepper`` and the same IK as
``PouringEnv.rollout`` and records each command as sent (for the 3-D task the 6-D TCP pose
of ``env.tilt_to_command``); replaying a recorded trajectory reproduces the demonstration
up to float32 round-off in the IK, which XLA:CPU makes depend on the CPU and the batch size:
on the same CPU and batch exactly, otherwise a chaotic (nearly full) pour may end a few
balls apart (``envs/SCENE.md``, "Reproducibility").
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from envs import kinematics, mujoco_c, particles, scene
from envs.pouring import PouringEnv

FLOW_WINDOW = 0.2  # s over which the outflow rate is measured
NOTCH_Z = scene.PITCHER_HEIGHT - scene.SPOUT_NOTCH_DEPTH


@dataclass
class DemoParams:
    """Per-demonstration parameters (arrays (B,)); angles in rad, times in s."""

    v_fast: np.ndarray
    v_pour: np.ndarray
    v_back: np.ndarray
    rate: np.ndarray
    lead: np.ndarray
    delay: np.ndarray
    theta_max: np.ndarray

    @staticmethod
    def sample(rng: np.random.Generator, n: int) -> DemoParams:
        """Draw ``n`` parameter sets (the human-like variability)."""
        d = np.deg2rad
        return DemoParams(
            v_fast=d(rng.uniform(30.0, 45.0, n)),
            v_pour=d(rng.uniform(20.0, 30.0, n)),
            v_back=d(rng.uniform(150.0, 250.0, n)),
            rate=rng.uniform(25.0, 35.0, n),
            lead=rng.uniform(0.08, 0.15, n),
            delay=rng.uniform(0.0, 0.3, n),
            theta_max=d(rng.uniform(125.0, 135.0, n)),
        )


@dataclass
class DemoResult:
    """Demonstrations: trajectories (B, T, D), tilt (B, T), final counts (B,) each."""

    trajectories: np.ndarray
    tilt: np.ndarray
    in_mug: np.ndarray
    in_pitcher: np.ndarray
    spilled: np.ndarray
    desired: np.ndarray
    params: DemoParams
    #: (B, T) per control step: phase (0 wait, 1 approach, 2 pour, 3 back, 4 hold),
    #: predicted final count and particles in the mug, as the demonstrator saw them.
    phase: np.ndarray | None = None
    predicted: np.ndarray | None = None
    mug_count: np.ndarray | None = None
    #: (B, T, nq), (B, T, nv) the states observed before each decision (``record_states``)
    observed_qpos: np.ndarray | None = None
    observed_qvel: np.ndarray | None = None


#: the demonstrator's phases (``DemoResult.phase``)
WAIT, APPROACH, POUR, BACK, HOLD = range(5)


def heading_to_mug(
    pos: np.ndarray | jax.Array, vel: np.ndarray | jax.Array, tau: float
) -> np.ndarray | jax.Array:
    """(..., n) True for particles above the rim whose drag-limited flight lands in the mug.

    pos, vel (..., n, 3), NumPy or JAX arrays; ``tau`` the particles' drag time constant (s).
    """
    xp = jnp if isinstance(pos, jax.Array) else np
    g = 9.81
    dz = pos[..., 2] - scene.MUG_RIM_Z
    vz = vel[..., 2]
    # fall time to the rim height, ignoring drag on the vertical motion (an underestimate)
    t_f = (vz + xp.sqrt(xp.maximum(vz * vz + 2 * g * xp.maximum(dz, 0.0), 0.0))) / g
    reach = tau * (1.0 - xp.exp(-t_f / tau))
    x = pos[..., 0] + vel[..., 0] * reach - scene.MUG_POS[0]
    y = pos[..., 1] + vel[..., 1] * reach - scene.MUG_POS[1]
    inside = x * x + y * y < (scene.MUG_INNER_RADIUS - 0.5 * scene.PARTICLE_RADIUS) ** 2
    return (dz > 0.0) & inside


def drag_time_constant(env: PouringEnv) -> float:
    """m / c (s) of a particle: its mass over the slide joints' damping."""
    mass = 4.0 / 3.0 * np.pi * scene.PARTICLE_RADIUS**3 * scene.PARTICLE_DENSITY
    return mass / max(env.physics.particle_damping, 1e-9)


class DemoStart(NamedTuple):
    """What every demonstrator starts from (batch size B; arrays (B, ...))."""

    batch: int
    params: DemoParams
    n_active: np.ndarray
    desired: np.ndarray
    grasp_height: np.ndarray
    q_init: np.ndarray  # (B, 7) the arm at home
    qpos0: np.ndarray  # (B, nq) at rest, particles in the upright pitcher


def start(env: PouringEnv, contexts: ArrayLike, seed: int, params: DemoParams | None) -> DemoStart:
    """Validate contexts (B, D_c), draw the variability (unless given) and place the scene."""
    c = env.check_contexts(contexts)
    p = params if params is not None else DemoParams.sample(np.random.default_rng(seed), len(c))
    n_active = env.n_active(c)
    h = env.grasp_heights(c)
    q_init = env.home_arm_qpos(h)
    return DemoStart(
        len(c), p, n_active, env.desired(c), h, q_init, env.initial_qpos(n_active, q_init)
    )


def demonstrate(
    env: PouringEnv,
    contexts: ArrayLike,
    seed: int = 0,
    params: DemoParams | None = None,
    *,
    record_states: bool = False,
) -> DemoResult:
    """Run B closed-loop demonstrations: MuJoCo C (threads over the batch), or with
    ``env.backend == "mjx"`` the same policy in JAX over MJX, the whole batch in one jitted
    call (``envs.batched_demonstrator.demonstrate_mjx``).

    Args:
      env: the task's environment; ``"cpu"`` and ``"hybrid"`` demonstrate in MuJoCo C.
      contexts: (B, D_c) inside ``env.context_bounds``.
      seed: seeds the per-demonstration variability (ignored if ``params`` is given).
      record_states: keep the states each decision saw (``observed_qpos`` / ``observed_qvel``).

    Returns:
      DemoResult with trajectories (B, T, env.control_dim).
    """
    if env.backend == "mjx":
        from envs.batched_demonstrator import demonstrate_mjx

        return demonstrate_mjx(env, contexts, seed, params, record_states=record_states)
    b, p, n_active, desired, h, q_init, qpos0 = start(env, contexts, seed, params)
    state = mujoco_c.initial_state(env.spec, qpos0, q_init, h)
    stepper = mujoco_c.CpuStepper(env.spec, h, n_active)
    n = env.n_particles
    active = np.arange(n)[None] < n_active[:, None]
    tau = drag_time_constant(env)
    dt = env.control_dt
    window = max(1, round(FLOW_WINDOW / dt))

    ik = _ik_step_fn(env.ik_iterations)
    phase = np.full(b, WAIT)
    theta = np.zeros(b)
    q_prev = q_init
    left_hist = [np.zeros(b)]
    tilt = np.zeros((b, env.n_steps))
    # the commands as sent (replayed as recorded: the 3-D poses are not recomputed later)
    traj = np.zeros((b, env.n_steps, env.control_dim))
    trace = {k: np.zeros((b, env.n_steps)) for k in ("phase", "predicted", "mug_count")}
    if record_states:
        trace["observed_qpos"] = np.zeros((b, env.n_steps, env.nq))
        trace["observed_qvel"] = np.zeros((b, env.n_steps, env.model.nv))
    try:
        for t in range(env.n_steps):
            # --- observe (pitcher pose from the command: the servos track within mm)
            qpos = stepper.qpos(state)
            qvel = stepper.qvel(state)
            if record_states:
                trace["observed_qpos"][:, t] = qpos
                trace["observed_qvel"][:, t] = qvel
            pos = qpos[:, scene.N_ARM :].reshape(b, n, 3)
            vel = qvel[:, scene.N_ARM :].reshape(b, n, 3)
            ppos, pmat = (np.asarray(a, float) for a in kinematics.pitcher_pose_from_tilt(theta))
            in_p = (
                np.stack([particles.in_pitcher_frame(pos[i], ppos[i], pmat[i]) for i in range(b)])
                & active
            )
            mug = particles.in_mug(pos) & active
            left = active.sum(1) - in_p.sum(1)  # left the pitcher (mug, flight, spilled)
            left_hist.append(left.astype(float))
            rate = (left_hist[-1] - left_hist[max(0, len(left_hist) - 1 - window)]) / (window * dt)
            flying = heading_to_mug(pos, vel, tau) & active & ~in_p & ~mug
            # particles at the spout (above the notch's floor, spout side) are on their way
            local = np.einsum("bnj,bjk->bnk", pos - ppos[:, None], pmat)
            at_spout = in_p & (local[..., 0] > 0.0) & (local[..., 2] > NOTCH_Z + 0.002)
            predicted = mug.sum(1) + flying.sum(1) + at_spout.sum(1) + rate * p.lead
            remaining = desired - mug.sum(1) - flying.sum(1)
            time = t * dt
            # --- decide
            for i in range(b):
                ph = phase[i]
                if ph == WAIT and time >= p.delay[i]:
                    ph = APPROACH
                if ph in (APPROACH, POUR) and predicted[i] >= desired[i]:
                    ph = BACK
                elif ph in (APPROACH, POUR) and in_p[i].sum() == 0:
                    ph = HOLD
                if ph == APPROACH:
                    if left[i] > 0:
                        ph = POUR
                    else:
                        theta[i] = min(theta[i] + p.v_fast[i] * dt, p.theta_max[i])
                if ph == POUR:
                    want = min(p.rate[i], max(3.0, 1.0 * remaining[i]))
                    if rate[i] < want:
                        theta[i] = min(theta[i] + p.v_pour[i] * dt, p.theta_max[i])
                    elif rate[i] > 2.0 * want:  # ease off a gush
                        theta[i] = max(theta[i] - 0.5 * p.v_pour[i] * dt, 0.0)
                elif ph == BACK:
                    theta[i] = max(theta[i] - p.v_back[i] * dt, 0.0)
                phase[i] = ph
            tilt[:, t] = theta
            trace["phase"][:, t] = phase
            trace["predicted"][:, t] = predicted
            trace["mug_count"][:, t] = mug.sum(1)
            # --- act: IK for this step's command (warm start: previous targets)
            cmd = env.tilt_to_command(theta[:, None], h)[:, 0]
            traj[:, t] = cmd
            tpos, tmat = env.target_poses(cmd[:, None], h)
            q_next = np.asarray(ik(tpos[:, 0], tmat[:, 0], jnp.asarray(q_prev, jnp.float32)))
            q_next = q_next.astype(float)
            state = stepper.step(state, mujoco_c.ctrl_schedule(env.spec, q_prev, q_next))
            q_prev = q_next
    finally:
        stepper.close()
    counts = mujoco_c.counts(env.spec, stepper.qpos(state), h, n_active)
    return DemoResult(
        trajectories=traj,
        tilt=tilt,
        in_mug=counts[:, 0],
        in_pitcher=counts[:, 1],
        spilled=counts[:, 2],
        desired=desired,
        params=p,
        **trace,
    )


@functools.cache
def _ik_step_fn(n_iter: int):
    """jit(vmap(ik_solve)) with ``n_iter`` iterations (one per value)."""
    return jax.jit(jax.vmap(functools.partial(kinematics.ik_solve, n_iter=n_iter)))
