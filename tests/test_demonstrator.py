"""Tests of the scripted demonstrator (envs/demonstrator.py), MuJoCo C, 100 particles
(2-D task; 3-D task with 6-D TCP pose commands at grasp heights 0, 0.5, 1)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from envs import scene
from envs.demonstrator import DemoParams, demonstrate
from envs.pouring import PouringEnv

#: contexts where the pitcher holds enough; the demonstrator gets within TOLERANCE (12 % of
#: a full mug) of the desired count there. Elsewhere it is less exact: medium targets
#: overshoot by up to ~6 (the sliding pile keeps flowing while it tilts back) and nearly
#: empty pitchers pour all at once.
CONTEXTS = np.array([[0.3, 0.5], [1.0, 0.3], [0.65, 1.0]])
TOLERANCE = 6


@pytest.fixture(scope="module")
def demos(computed_once):
    env = PouringEnv("2d", "cpu")
    runs = computed_once(
        "demonstrator-2d",
        lambda: (demonstrate(env, CONTEXTS, seed=0), demonstrate(env, CONTEXTS, seed=1)),
    )
    return env, *runs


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


#: 3-D contexts [pitcher_fill, mug_fill, grasp_height]: the hand holds the pitcher at the
#: bottom, at the rim and in the middle of its handle.
CONTEXTS_3D = np.array([[0.5, 0.6, 0.0], [1.0, 0.4, 1.0], [0.7, 1.0, 0.5]])


@pytest.fixture(scope="module")
def demos_3d():
    env = PouringEnv("3d", "cpu")
    return env, demonstrate(env, CONTEXTS_3D, seed=0)


def test_3d_demonstrations_reach_desired_count_and_replay(demos_3d):
    """3-D task: 6-D TCP pose commands that start and end at the home pose of each grasp
    height (MuJoCo C forward kinematics of the home arm configuration), reach the desired
    count within TOLERANCE, and replay in ``PouringEnv("3d", "cpu").rollout`` to the same
    counts."""
    env, r = demos_3d
    np.testing.assert_array_equal(r.desired, [30, 20, 50])
    assert r.trajectories.shape == (3, env.n_steps, 6)
    assert np.abs(r.in_mug - r.desired).max() <= TOLERANCE, (r.in_mug, r.desired)
    np.testing.assert_array_equal(r.in_mug + r.in_pitcher + r.spilled, [50, 100, 70])
    assert np.all(r.tilt[:, -1] < np.deg2rad(1.0))  # tilted back: target reached
    # a tilt theta is the Euler command (theta, 0, 0) relative to home
    np.testing.assert_allclose(r.trajectories[..., 3], r.tilt, atol=1e-5)
    assert np.abs(r.trajectories[..., 4:]).max() < 1e-5
    d = mujoco.MjData(env.model)
    for b, h in enumerate(CONTEXTS_3D[:, 2]):
        m = env.model_for(h)
        d.qpos[: scene.N_ARM] = env.home_arm_qpos([h])[0]
        mujoco.mj_kinematics(m, d)
        tcp = d.site("tcp").xpos
        assert np.abs(r.trajectories[b, -1, :3] - tcp).max() < 1e-3  # back home
        assert np.abs(r.trajectories[b, r.tilt[b] == 0.0, :3] - tcp).max() < 1e-3
    # the grasp height moves the TCP along the upright handle: 0 -> 1 is the pitcher height
    dz = r.trajectories[1, -1, 2] - r.trajectories[0, -1, 2]
    assert dz == pytest.approx(scene.PITCHER_HEIGHT, abs=1e-3)
    res = env.rollout(CONTEXTS_3D, r.trajectories)
    np.testing.assert_array_equal(res.in_mug, r.in_mug)
    np.testing.assert_array_equal(res.in_pitcher, r.in_pitcher)
