"""The demonstrator's policy in JAX (envs/batched_demonstrator.py) against the MuJoCo C
demonstrator (envs/demonstrator.py): the same decisions on the states MuJoCo C recorded, and
closed-loop MJX demonstrations that pour as the MuJoCo C ones do."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import batched_demonstrator as bd
from envs import scene
from envs.demonstrator import FLOW_WINDOW, DemoParams, demonstrate, drag_time_constant
from envs.pouring import PouringEnv

#: 1-D, `faster` physics: a nearly empty pitcher (pours all it has, then holds), a half-full
#: and a full one (stop rule, tilt back); 2-D adds a mug to fill to 30 %
CASES = {
    "1d": np.array([[0.12], [0.55], [1.0]]),
    "2d": np.array([[0.8, 0.3], [0.45, 0.9]]),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def recorded(request):
    env = PouringEnv(request.param, "cpu", physics="faster")
    return env, CASES[request.param], demonstrate(env, CASES[request.param], record_states=True)


def _replay_policy(env, contexts, demo):
    """Run ``observe`` + ``decide`` (jit, vmap over the batch, scan over steps) on the states
    the MuJoCo C demonstrator observed; the JAX policy keeps its own tilt and memory."""
    b, n = len(contexts), env.n_particles
    pos = jnp.asarray(demo.observed_qpos[..., scene.N_ARM :].reshape(b, env.n_steps, n, 3))
    vel = jnp.asarray(demo.observed_qvel[..., scene.N_ARM :].reshape(b, env.n_steps, n, 3))
    active = jnp.arange(n)[None] < jnp.asarray(env.n_active(contexts))[:, None]
    params = bd.PolicyParams.from_demo_params(demo.params)
    desired = jnp.asarray(demo.desired, jnp.float32)
    tau, dt = drag_time_constant(env), env.control_dt
    window = max(1, round(FLOW_WINDOW / dt))

    def one(pos, vel, active, params, desired):
        def step(state, x):
            obs = bd.observe(*x, state.theta, active, tau)
            state, predicted = bd.decide(state, obs, params, desired, dt)
            return state, (state.phase, state.theta, predicted, obs.in_mug)

        return jax.lax.scan(step, bd.initial_policy_state(window), (pos, vel))[1]

    return [np.asarray(x) for x in jax.jit(jax.vmap(one))(pos, vel, active, params, desired)]


def test_jax_policy_takes_the_mujoco_c_demonstrators_decisions_on_its_states(recorded):
    """Fed the states MuJoCo C's demonstrator saw, the float32 JAX policy passes through the
    same phases at every control step, counts the same particles in the mug, predicts the
    same final count (float32 round-off) and commands the same tilt (accumulated round-off
    over 300 steps < 1e-4 rad); every case ran through pour and stop or hold."""
    env, contexts, demo = recorded
    phase, theta, predicted, mug = _replay_policy(env, contexts, demo)
    np.testing.assert_array_equal(phase, demo.phase)
    np.testing.assert_array_equal(mug, demo.mug_count)
    np.testing.assert_allclose(predicted, demo.predicted, atol=1e-3)
    np.testing.assert_allclose(theta, demo.tilt, atol=1e-4)
    reached = {int(p) for p in np.unique(demo.phase)}
    assert {bd.APPROACH, bd.POUR} <= reached and (bd.BACK in reached or bd.HOLD in reached)


def test_decide_follows_the_written_rules():
    """Single decisions against the rules of envs/demonstrator.py's docstring: wait until the
    delay; approach at v_fast; pour on at v_pour below the wanted rate, hold up to twice it,
    ease off above; stop (tilt back at v_back) once the prediction reaches the target; hold
    when the pitcher is empty; never beyond theta_max."""
    p = bd.PolicyParams(*(jnp.float32(v) for v in (0.6, 0.4, 3.0, 30.0, 0.1, 0.1, 2.2)))
    dt = 0.02
    s0 = bd.initial_policy_state(10)

    def obs(left=0.0, in_pitcher=50.0, in_mug=0.0, flying=0.0, at_spout=0.0):
        return bd.Observation(
            *(jnp.float32(v) for v in (left, in_pitcher, in_mug, flying, at_spout))
        )

    s, _ = bd.decide(s0, obs(), p, 40.0, dt)  # t = 0 < delay: wait upright
    assert int(s.phase) == bd.WAIT and float(s.theta) == 0.0
    s = s._replace(step=jnp.int32(10))  # t = 0.2 s >= delay: approach
    s, _ = bd.decide(s, obs(), p, 40.0, dt)
    assert int(s.phase) == bd.APPROACH
    np.testing.assert_allclose(float(s.theta), 0.6 * dt, rtol=1e-6)
    # the first particle out: pour, and the outflow (1 in 0.2 s = 5/s) is below the rate
    s, _ = bd.decide(s, obs(left=1.0, in_pitcher=49.0), p, 40.0, dt)
    assert int(s.phase) == bd.POUR
    np.testing.assert_allclose(float(s.theta), (0.6 + 0.4) * dt, rtol=1e-6)
    gush = s._replace(left_history=jnp.zeros(10))  # 20 out in 0.2 s = 100/s > 2 x 30
    g, _ = bd.decide(gush, obs(left=20.0, in_pitcher=30.0), p, 40.0, dt)
    np.testing.assert_allclose(float(g.theta), float(s.theta) - 0.5 * 0.4 * dt, rtol=1e-6)
    held, _ = bd.decide(gush, obs(left=8.0, in_pitcher=42.0), p, 40.0, dt)  # 40/s: hold
    assert float(held.theta) == float(s.theta)
    stop, predicted = bd.decide(
        s, obs(left=40.0, in_pitcher=10.0, in_mug=38.0, flying=2.0), p, 40.0, dt
    )
    assert int(stop.phase) == bd.BACK and float(predicted) >= 40.0
    assert float(stop.theta) == 0.0  # 3 rad/s x 20 ms > the tilt: back upright
    empty, _ = bd.decide(s, obs(left=50.0, in_pitcher=0.0, in_mug=10.0), p, 40.0, dt)
    assert int(empty.phase) == bd.HOLD and float(empty.theta) == float(s.theta)
    top = s._replace(theta=jnp.float32(2.199), phase=jnp.int32(bd.APPROACH))
    t, _ = bd.decide(top, obs(), p, 40.0, dt)
    np.testing.assert_allclose(float(t.theta), 2.2, rtol=1e-6)  # clipped at theta_max


@pytest.mark.accelerator
def test_mjx_environment_demonstrates_through_the_batched_policy():
    """``demonstrate`` on a ``backend="mjx"`` environment runs the JAX policy over MJX in one
    call: a short, small pour (6 particles, 0.3 s) gives the MuJoCo C demonstrator's result for
    the same seed (same variability and, nothing having left the pitcher yet, the same phases
    and tilts)."""
    kw = dict(physics="faster", n_particles=6, mug_capacity=3, duration=0.3)
    c = np.array([[1.0], [0.5]])
    got = demonstrate(PouringEnv("1d", "mjx", **kw), c, seed=3)
    ref = demonstrate(PouringEnv("1d", "cpu", **kw), c, seed=3)
    np.testing.assert_array_equal(
        got.params.v_fast, DemoParams.sample(np.random.default_rng(3), 2).v_fast
    )
    assert got.trajectories.shape == ref.trajectories.shape == (2, 15, 1)
    np.testing.assert_array_equal(got.phase, ref.phase)
    np.testing.assert_allclose(got.tilt, ref.tilt, atol=1e-5)
    np.testing.assert_array_equal(got.in_mug + got.in_pitcher + got.spilled, [6, 3])


def test_the_mjx_demonstrator_refuses_an_environment_of_another_backend():
    env = PouringEnv("1d", "cpu", physics="faster", n_particles=6, duration=0.3)
    with pytest.raises(ValueError, match="backend='mjx'"):
        bd.demonstrate_mjx(env, np.array([[1.0], [0.5]]))
