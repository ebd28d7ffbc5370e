"""The scripted demonstrator as a pure JAX policy, stepped inside ``lax.scan`` over MJX.

``observe`` and ``decide`` take the decisions of ``envs.demonstrator.demonstrate`` (its module
docstring states the policy: wait, approach, pour-rate control, stop rule, hold when empty) as
pure functions of one environment's state, so that ``jit(vmap(episode))`` demonstrates a whole
batch of contexts (a 400-context database, a 3-D request batch) in one call: every control
step observes the particles in ``mjx.Data``, decides the tilt, solves the IK of its command
and advances the physics (``mjx_engine.advance``), as the MuJoCo C demonstrator does step by
step on the host.

The policy computes in the MJX dtype (float32 unless x64 is on); the MuJoCo C demonstrator
decides in float64 on the same observations. ``tests/test_batched_demonstrator.py`` compares
the two decision by decision on recorded MuJoCo C states, and the pours of the two within the
chaos floor of the physics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import DTypeLike
from numpy.typing import ArrayLike

from envs import kinematics, mjx_engine, particles, scene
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


class PolicyParams(NamedTuple):
    """One demonstration's variability (``DemoParams`` fields; scalars, or (B,) batched)."""

    v_fast: jax.Array
    v_pour: jax.Array
    v_back: jax.Array
    rate: jax.Array
    lead: jax.Array
    delay: jax.Array
    theta_max: jax.Array

    @classmethod
    def from_demo_params(cls, p: DemoParams, dtype: DTypeLike = jnp.float32) -> PolicyParams:
        """(B,) arrays of ``dtype`` from the NumPy parameter sets."""
        return cls(*(jnp.asarray(getattr(p, f), dtype) for f in cls._fields))


class PolicyState(NamedTuple):
    """What the demonstrator remembers between control steps (one environment)."""

    phase: jax.Array  # () int32: WAIT, APPROACH, POUR, BACK or HOLD
    theta: jax.Array  # () commanded tilt (rad)
    #: (W,) particles outside the pitcher at the last W steps, a ring indexed by step % W
    #: (W = FLOW_WINDOW / control period); zeros before the first W steps
    left_history: jax.Array
    step: jax.Array  # () int32 control steps taken


class Observation(NamedTuple):
    """Particle counts the demonstrator sees before a decision (one environment; floats)."""

    left: jax.Array  # active particles outside the pitcher (mug, flight, spilled)
    in_pitcher: jax.Array
    in_mug: jax.Array
    flying: jax.Array  # in flight on a path that lands in the mug
    at_spout: jax.Array  # in the pitcher above the spout notch's floor, on its way out


def initial_policy_state(window: int, dtype: DTypeLike = jnp.float32) -> PolicyState:
    """Upright, waiting, no outflow seen (``left_history`` (window,) zeros)."""
    return PolicyState(
        phase=jnp.asarray(WAIT, jnp.int32),
        theta=jnp.zeros((), dtype),
        left_history=jnp.zeros((window,), dtype),
        step=jnp.zeros((), jnp.int32),
    )


def observe(
    pos: jax.Array, vel: jax.Array, theta: jax.Array, active: jax.Array, tau: float
) -> Observation:
    """Counts of one environment: particle positions and velocities (n, 3), the commanded tilt
    () (the servos track the pitcher within mm), active (n,) bool, the drag time constant."""
    ppos, pmat = kinematics.pitcher_pose_from_tilt(theta)
    in_p = particles.in_pitcher_frame(pos, ppos, pmat) & active
    mug = particles.in_mug(pos) & active
    flying = heading_to_mug(pos, vel, tau) & active & ~in_p & ~mug
    local = (pos - ppos) @ pmat
    at_spout = in_p & (local[:, 0] > 0.0) & (local[:, 2] > NOTCH_Z + 0.002)
    f = theta.dtype
    n_in_p = in_p.sum().astype(f)
    return Observation(
        left=active.sum().astype(f) - n_in_p,
        in_pitcher=n_in_p,
        in_mug=mug.sum().astype(f),
        flying=flying.sum().astype(f),
        at_spout=at_spout.sum().astype(f),
    )


def decide(
    state: PolicyState, obs: Observation, params: PolicyParams, desired: jax.Array, dt: float
) -> tuple[PolicyState, jax.Array]:
    """One control step of the policy (``envs.demonstrator`` module docstring, steps 1-5).

    Returns the next state (its ``theta`` is this step's command) and the predicted final count
    that the stop rule compared with ``desired``.
    """
    window = state.left_history.shape[0]
    slot = state.step % window
    rate = (obs.left - state.left_history[slot]) / (window * dt)  # outflow over FLOW_WINDOW
    predicted = obs.in_mug + obs.flying + obs.at_spout + rate * params.lead
    remaining = desired - obs.in_mug - obs.flying
    time = state.step.astype(state.theta.dtype) * dt
    phase, theta = state.phase, state.theta

    phase = jnp.where((phase == WAIT) & (time >= params.delay), APPROACH, phase)
    pouring = (phase == APPROACH) | (phase == POUR)
    stop = pouring & (predicted >= desired)
    empty = pouring & ~stop & (obs.in_pitcher == 0)
    phase = jnp.where(stop, BACK, jnp.where(empty, HOLD, phase))

    approach = phase == APPROACH
    first_out = approach & (obs.left > 0)
    theta = jnp.where(
        approach & ~first_out, jnp.minimum(theta + params.v_fast * dt, params.theta_max), theta
    )
    phase = jnp.where(first_out, POUR, phase)

    pour = phase == POUR
    want = jnp.minimum(params.rate, jnp.maximum(3.0, remaining))
    tilt_on = jnp.minimum(theta + params.v_pour * dt, params.theta_max)
    ease_off = jnp.maximum(theta - 0.5 * params.v_pour * dt, 0.0)  # a gush
    theta = jnp.where(pour & (rate < want), tilt_on, theta)
    theta = jnp.where(pour & ~(rate < want) & (rate > 2.0 * want), ease_off, theta)
    theta = jnp.where(phase == BACK, jnp.maximum(theta - params.v_back * dt, 0.0), theta)

    new = PolicyState(
        phase=phase.astype(jnp.int32),
        theta=theta,
        left_history=state.left_history.at[slot].set(obs.left),
        step=state.step + 1,
    )
    return new, predicted


def command(
    task: str, theta: jax.Array, grasp_height: float | jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """This step's command of a tilt () and its TCP target: (command (D,), position (3,),
    rotation (3, 3)); the 3-D task commands the equivalent 6-D TCP pose."""
    if task == "3d":
        cmd = kinematics.tilt_to_pose6(theta, grasp_height)
        return (cmd, *kinematics.tcp_from_pose6(cmd))
    pos, mat = kinematics.pitcher_pose_from_tilt(theta)
    return (theta[None], *kinematics.tcp_from_pitcher(pos, mat, grasp_height))


def _episode_fn(env: PouringEnv, record_states: bool, batch: int):
    """jit(vmap(episode)) of closed-loop demonstrations (cached on ``env.mjx``)."""
    warp = env.impl == "warp"
    key = ("demonstrate", record_states, batch if warp else None)

    def build():
        mx = env.mjx.put_model()
        d_template = env.mjx.data_template(batch)
        n_sub, n_iter, task = env.n_substeps, env.ik_iterations, env.task
        dt, tau = env.control_dt, drag_time_constant(env)
        window = max(1, round(FLOW_WINDOW / dt))

        def episode(body_pos, qpos0, q_init, n_active, desired, grasp_height, params):
            m, d = mjx_engine.episode_start(mx, d_template, body_pos, qpos0, q_init)
            active = jnp.arange(env.n_particles) < n_active
            desired = desired.astype(qpos0.dtype)

            def control_step(carry, _):
                d, q_prev, state = carry
                pos = particles.particle_positions(d.qpos)
                vel = d.qvel[scene.N_ARM :].reshape(-1, 3)
                obs = observe(pos, vel, state.theta, active, tau)
                state, predicted = decide(state, obs, params, desired, dt)
                cmd, tpos, tmat = command(task, state.theta, grasp_height)
                q_next = kinematics.ik_solve(tpos, tmat, q_prev, n_iter=n_iter)
                trace = (cmd, state.theta, state.phase, predicted, obs.in_mug)
                if record_states:
                    trace += (d.qpos, d.qvel)
                d = mjx_engine.advance(m, d, q_prev, q_next, n_sub)
                return (d, q_next, state), trace

            start = (d, q_init, initial_policy_state(window, qpos0.dtype))
            (d, _, _), trace = jax.lax.scan(control_step, start, None, length=env.n_steps)
            counts, overflow = mjx_engine.final_counts(m, d, n_active, warp)
            return counts, overflow, trace

        return jax.jit(jax.vmap(episode))

    return env.mjx.cached(key, build)


def demonstrate_mjx(
    env: PouringEnv,
    contexts: ArrayLike,
    seed: int = 0,
    params: DemoParams | None = None,
    *,
    record_states: bool = False,
) -> DemoResult:
    """B closed-loop demonstrations in MJX, the batch in one jitted call (split across JAX
    devices like ``PouringEnv.rollout``). Same arguments and result as
    ``envs.demonstrator.demonstrate`` (which calls this for ``env.backend == "mjx"``); the
    same ``seed`` draws the same variability.

    Args:
      env: an environment with ``backend="mjx"`` (``impl`` "jax" or "warp").
      contexts: (B, D_c) inside ``env.context_bounds``.

    Returns:
      DemoResult with trajectories (B, T, env.control_dim), the commands as sent.
    """
    if env.backend != "mjx":
        raise ValueError(
            f"demonstrate_mjx needs an environment with backend='mjx', not {env.backend!r}"
        )
    b, p, n_active, desired, h, q_init, qpos0 = start(env, contexts, seed, params)
    f = env.mjx.float_dtype()
    arrays = (
        *env.mjx.start_inputs(h, qpos0, q_init),
        jnp.asarray(n_active, jnp.int32),
        jnp.asarray(desired, jnp.int32),
        jnp.asarray(h, f),
        *PolicyParams.from_demo_params(p, f),
    )
    arrays, pad = env.mjx.shard_batch(arrays)
    fn = _episode_fn(env, record_states, b + pad)
    counts, overflow, trace = fn(*arrays[:6], PolicyParams(*arrays[6:]))
    mjx_engine.check_warp_overflow(np.asarray(overflow)[:b])
    counts = np.asarray(counts, dtype=int)[:b]
    cmd, tilt, phase, predicted, mug = (np.asarray(x, dtype=float)[:b] for x in trace[:5])
    observed = {}
    if record_states:
        observed = {
            "observed_qpos": np.asarray(trace[5], dtype=float)[:b],
            "observed_qvel": np.asarray(trace[6], dtype=float)[:b],
        }
    return DemoResult(
        trajectories=cmd,
        tilt=tilt,
        in_mug=counts[:, 0],
        in_pitcher=counts[:, 1],
        spilled=counts[:, 2],
        desired=desired,
        params=p,
        phase=phase,
        predicted=predicted,
        mug_count=mug,
        **observed,
    )
