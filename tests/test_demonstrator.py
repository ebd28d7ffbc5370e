"""Tests of the scripted demonstrator (envs/demonstrator.py), MuJoCo C, 100 particles."""

from __future__ import annotations

import numpy as np
import pytest

from envs.demonstrator import DemoParams, demonstrate
from envs.pouring import PouringEnv

#: contexts where the pitcher holds enough; the demonstrator gets within TOLERANCE (12 % of
#: a full mug) of the desired count there. Elsewhere it is less exact: medium targets
#: overshoot by up to ~6 (the sliding pile keeps flowing while it tilts back) and nearly
#: empty pitchers pour all at once.
CONTEXTS = np.array([[0.3, 0.5], [1.0, 0.3], [0.65, 1.0]])
TOLERANCE = 6


@pytest.fixture(scope="module")
def demos():
    env = PouringEnv("2d", "cpu")
    return env, demonstrate(env, CONTEXTS, seed=0), demonstrate(env, CONTEXTS, seed=1)


def test_reaches_desired_count(demos):
    _, a, b = demos
    for r in (a, b):
        np.testing.assert_array_equal(r.desired, [25, 15, 50])
        assert np.abs(r.in_mug - r.desired).max() <= TOLERANCE, (r.in_mug, r.desired)
        assert r.spilled.max() <= 5  # a full mug may overflow a little
        np.testing.assert_array_equal(r.in_mug + r.in_pitcher + r.spilled, [30, 100, 65])


def test_seeds_differ_and_trajectories_are_sane(demos):
    env, a, b = demos
    assert a.trajectories.shape == (3, env.n_steps, 1)
    assert np.abs(a.tilt - b.tilt).max() > np.deg2rad(5.0)
    for r in (a, b):
        assert np.all(r.tilt >= 0.0) and np.all(r.tilt <= np.deg2rad(135.0))
        assert np.all(r.tilt[:, 0] < np.deg2rad(2.0))  # starts upright
        assert np.all(r.tilt[:, -1] < np.deg2rad(1.0))  # tilted back (target reached)
    pa = DemoParams.sample(np.random.default_rng(0), 3)
    pb = DemoParams.sample(np.random.default_rng(0), 3)
    np.testing.assert_array_equal(pa.v_pour, pb.v_pour)


def test_replay_reproduces_the_demonstration(demos):
    env, a, _ = demos
    res = env.rollout(CONTEXTS, a.trajectories)
    np.testing.assert_array_equal(res.in_mug, a.in_mug)
    np.testing.assert_array_equal(res.in_pitcher, a.in_pitcher)
