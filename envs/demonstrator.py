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

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from envs import kinematics, mujoco_c, particles, scene
from envs.batched_demonstrator import demonstrate_mjx
from envs.demo_policy import (
    APPROACH,
    BACK,
    FLOW_WINDOW,
    HOLD,
    NOTCH_Z,
    POUR,
    WAIT,
    DemoParams,
    DemoResult,
    drag_time_constant,
    heading_to_mug,
    start,
)
from envs.pouring import PouringEnv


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
      env: the task's environment; ``"cpu"`` and ``"hybrid"`` demonstrate in MuJoCo C,
        ``"ray"`` in MuJoCo C on the workers of a Ray cluster (``envs.ray_pours``).
      contexts: (B, D_c) inside ``env.context_bounds``.
      seed: seeds the per-demonstration variability (ignored if ``params`` is given).
      record_states: keep the states each decision saw (``observed_qpos`` / ``observed_qvel``).

    Returns:
      DemoResult with trajectories (B, T, env.control_dim).
    """
    if env.backend == "mjx":
        return demonstrate_mjx(env, contexts, seed, params, record_states=record_states)
    if env.backend == "ray":  # chunks of the batch on the cluster's workers, MuJoCo C
        from envs import ray_pours

        if params is None:  # drawn here for the whole batch, as a local call draws them
            params = DemoParams.sample(np.random.default_rng(seed), len(np.atleast_2d(contexts)))
        return ray_pours.demonstrate(
            env, contexts, params, record_states=record_states, local=demonstrate
        )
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
            ppos, pmat = (np.asarray(a, float) for a in _pitcher_pose(theta))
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


#: the pitcher's pose (B,) tilts -> (B, 3), (B, 3, 3), one dispatch per control step
_pitcher_pose = jax.jit(kinematics.pitcher_pose_from_tilt)


@functools.cache
def _ik_step_fn(n_iter: int):
    """jit(vmap(ik_solve)) with ``n_iter`` iterations (one per value)."""
    return jax.jit(jax.vmap(functools.partial(kinematics.ik_solve, n_iter=n_iter)))
