"""Tests of envs/pouring.py and envs/kinematics.py (CPU, few particles, short pours)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import datasets, kinematics, mujoco_c, particles, physics, scene
from envs.particles import count_masked
from envs.pouring import PHYSICS_PRESETS, PouringEnv


def _ramp(env: PouringEnv, deg: float, ramp_s: float) -> np.ndarray:
    """(T,) tilt rising linearly to ``deg`` degrees in ``ramp_s`` seconds, then held."""
    t = (np.arange(env.n_steps) + 1) * env.control_dt
    return np.deg2rad(deg) * np.clip(t / ramp_s, 0.0, 1.0)


@pytest.fixture(scope="module")
def env20():
    return PouringEnv("1d", "cpu", n_particles=20, duration=3.0)


def test_interface():
    for task, dc, d in (("1d", 1, 1), ("2d", 2, 1), ("3d", 3, 6)):
        env = PouringEnv(task, "cpu", n_particles=4, duration=0.1)
        assert env.context_bounds.shape == (dc, 2)
        assert env.control_dim == d
        assert env.n_steps == 5
    env = PouringEnv("2d")
    assert env.n_steps == 300 and env.n_substeps == 10 and env.control_dt == 0.02
    np.testing.assert_allclose(env.context_bounds, [[0.05, 1.0], [0.05, 1.0]])
    c = np.array([[0.05, 0.05], [1.0, 1.0], [0.333, 0.5]])
    np.testing.assert_array_equal(env.n_active(c), [5, 100, 33])
    np.testing.assert_array_equal(env.desired(c), [2, 50, 25])
    np.testing.assert_array_equal(PouringEnv("1d").desired(c[:, :1]), [50, 50, 50])


def test_no_tilt_pours_nothing(env20):
    c = np.array([[1.0], [0.3]])
    res = env20.rollout(c, np.zeros((2, env20.n_steps, 1)))
    np.testing.assert_array_equal(res.in_pitcher, [20, 6])
    np.testing.assert_array_equal(res.in_mug, [0, 0])
    np.testing.assert_array_equal(res.spilled, [0, 0])


def test_full_tilt_empties_pitcher_and_counts_are_conserved(env20):
    # 135 deg (the pitcher's axis 45 deg below horizontal): the frictionless balls roll
    # out; no residue is allowed. The 90 deg pour leaves some (7 of 20) in the pitcher.
    c = np.array([[1.0], [0.5], [1.0]])
    x = np.stack([_ramp(env20, 135, 1.5), _ramp(env20, 135, 1.5), _ramp(env20, 90, 1.0)])
    res = env20.rollout(c, x[..., None], record_every=50)
    total = res.in_mug + res.in_pitcher + res.spilled
    np.testing.assert_array_equal(total, res.n_poured)
    np.testing.assert_array_equal(res.n_poured, [20, 10, 20])
    np.testing.assert_array_equal(res.in_pitcher[:2], [0, 0])
    assert 0 < res.in_pitcher[2] < 20
    assert res.qpos.shape == (3, 1 + env20.n_steps // 50, env20.nq)
    # every recorded state conserves particles; parked ones stay parked
    park = scene.park_positions(20)
    for b in (1,):  # the half-full pitcher: particles 10..19 are parked
        n = res.n_poured[b]
        for q in res.qpos[b]:
            pos = particles.particle_positions(q)
            assert np.abs(pos[n:] - park[n:]).max() < 2e-3


def test_count_masked_rules():
    pos = scene.park_positions(5)
    pos[0] = [scene.MUG_POS[0], scene.MUG_POS[1], scene.MUG_FLOOR_Z + 0.02]  # in the mug
    pos[1] = np.asarray(scene.PITCHER_HOME_POS) + np.array([0.0, 0.0, 0.02])  # in the pitcher
    pos[2] = [0.3, 0.3, 0.5]  # in flight
    c = count_masked(pos, np.asarray(scene.PITCHER_HOME_POS), scene.PITCHER_HOME_MAT, 3)
    assert tuple(int(v) for v in c) == (1, 1, 1)
    c = count_masked(
        jnp.asarray(pos), jnp.asarray(scene.PITCHER_HOME_POS), scene.PITCHER_HOME_MAT, 2
    )
    assert tuple(int(v) for v in c) == (1, 1, 0)


def _pose_errors(model, q, pos, mat, body=scene.PITCHER_BODY_ID):
    """Position (mm) and angle (deg) errors of ``body`` vs. (pos, mat), MuJoCo C FK."""
    d = mujoco.MjData(model)
    d.qpos[: scene.N_ARM] = q
    mujoco.mj_kinematics(model, d)
    dp = 1e3 * np.linalg.norm(d.xpos[body] - pos)
    r = d.xmat[body].reshape(3, 3).T @ np.asarray(mat, dtype=float)
    # angle from the skew part (accurate for small angles, unlike arccos of the trace)
    w = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return dp, np.degrees(np.arcsin(min(1.0, np.linalg.norm(w))))


@pytest.mark.parametrize("grasp_height", [0.0, 0.5, 1.0])
def test_ik_tracks_tilt_within_tolerance(grasp_height):
    """IK of the tilt path 0..140 deg: pitcher pose within 0.5 mm and 0.05 deg."""
    env = PouringEnv("3d", "cpu", n_particles=1, duration=2.0)
    model = env.model_for(grasp_height)
    th = np.linspace(0.0, np.deg2rad(140.0), env.n_steps)
    q0 = env.home_arm_qpos([grasp_height])
    pos, mat = kinematics.pitcher_pose_from_tilt(jnp.asarray(th, jnp.float32))
    tp, tm = kinematics.tcp_from_pitcher(pos, mat, grasp_height)
    q = env.joint_targets(env.tilt_to_command(th[None], [grasp_height]), [grasp_height], q0)[0]
    # ... the same as IK of the TCP poses directly, and the home pose is exact
    assert (
        np.abs(
            q - np.asarray(kinematics.ik_trajectory(tp, tm, jnp.asarray(q0[0], jnp.float32)))
        ).max()
        < 1e-3
    )
    assert max(_pose_errors(model, q0[0], scene.PITCHER_HOME_POS, scene.PITCHER_HOME_MAT)) < 0.05
    errs = np.array([_pose_errors(model, q[t], pos[t], mat[t]) for t in range(0, env.n_steps, 5)])
    assert errs[:, 0].max() < 0.5 and errs[:, 1].max() < 0.05, errs.max(axis=0)
    assert np.all(q >= kinematics.JOINT_LOWER) and np.all(q <= kinematics.JOINT_UPPER)
    assert np.abs(np.diff(q, axis=0)).max() < 0.05  # smooth: no branch switches


def test_fk_matches_mujoco():
    model = scene.load_model(n_particles=0)
    d = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(kinematics.JOINT_LOWER, kinematics.JOINT_UPPER)
        d.qpos[:7] = q
        mujoco.mj_kinematics(model, d)
        p, r = kinematics.fk_tcp(jnp.asarray(q, jnp.float32))
        assert np.abs(np.asarray(p) - d.site("tcp").xpos).max() < 1e-5
        assert np.abs(np.asarray(r) - d.site("tcp").xmat.reshape(3, 3)).max() < 1e-5
    e = np.array([0.3, -0.2, 1.1])
    np.testing.assert_allclose(
        kinematics.mat_to_euler(kinematics.euler_to_mat(jnp.asarray(e))), e, atol=1e-5
    )


def test_3d_arm_follows_commanded_pose():
    """The servos track a 6-D command: after a 40 deg tilt and a 3 cm lift (1 s, then 0.5 s
    hold) the simulated pitcher is within 3 mm / 1 deg of the commanded pose."""
    env = PouringEnv("3d", "cpu", n_particles=4, duration=1.5)
    c = np.array([[0.05, 0.5, 0.0], [0.05, 0.5, 1.0]])
    th = _ramp(env, 40, 1.0)
    x = env.tilt_to_command(np.stack([th, th]), c[:, 2])
    lift = np.clip((np.arange(env.n_steps) + 1) * env.control_dt, 0, 1.0) * 0.03
    x[:, :, 2] += lift
    res = env.rollout(c, x, record_every=env.n_steps)
    for b in range(2):
        m = env.model_for(c[b, 2])
        pos, mat = kinematics.pitcher_pose_from_tilt(jnp.asarray(th[-1]))
        pos = np.asarray(pos) + np.array([0.0, 0.0, 0.03])
        dp, da = _pose_errors(m, res.qpos[b, -1, :7], pos, mat)
        assert dp < 3.0 and da < 1.0, (dp, da)
    np.testing.assert_array_equal(res.in_mug + res.in_pitcher + res.spilled, res.n_poured)


@pytest.mark.parametrize(
    "contexts, match",
    [
        (np.array([[0.01]]), "outside"),
        (np.array([[1.2]]), "outside"),
        (np.array([[np.nan]]), "NaN"),
        (np.array([0.5]), "shape"),
        (np.array([[0.5, 0.5]]), "shape"),
    ],
)
def test_bad_contexts_raise(env20, contexts, match):
    with pytest.raises(ValueError, match=match):
        env20.rollout(contexts, np.zeros((len(contexts), env20.n_steps, 1)))


def test_bad_trajectories_raise(env20):
    c = np.array([[0.5]])
    t = env20.n_steps
    for x, match in (
        (np.zeros((1, t - 1, 1)), "shape"),
        (np.zeros((2, t, 1)), "shape"),
        (np.zeros((1, t)), "shape"),
        (np.full((1, t, 1), np.nan), "NaN"),
        (np.full((1, t, 1), 1e30), r"commands 1e\+30 in dimension 0 at step 0, beyond \+-6.28"),
        (np.full((1, t, 1), -7.0), "beyond"),
    ):
        with pytest.raises(ValueError, match=match):
            env20.rollout(c, x)
    env3 = PouringEnv("3d", n_particles=2, duration=0.1)
    far = np.zeros((1, env3.n_steps, 6))
    far[0, 3, 1] = 3.0  # 3 m from the base
    with pytest.raises(ValueError, match="dimension 1 at step 3"):
        env3.rollout(np.array([[0.5, 0.5, 0.5]]), far)
    with pytest.raises(ValueError, match="grasp_height"):
        env3.rollout(np.array([[0.5, 0.5, 1.5]]), np.zeros((1, env3.n_steps, 6)))
    with pytest.raises(ValueError, match="shape"):
        env3.rollout(np.array([[0.5, 0.5, 0.5]]), np.zeros((1, env3.n_steps, 1)))
    with pytest.raises(ValueError, match="task"):
        PouringEnv("4d")
    with pytest.raises(ValueError, match="backend"):
        PouringEnv("1d", backend="gpu")


# --- MJX contact caps vs MuJoCo C ------------------------------------------------------
#: contacts whose MJX (float32) and MuJoCo C (float64) depths differ by more than this
#: (m) do not match; observed differences are ~2e-7 m.
DIST_TOL = 1e-5


@pytest.fixture(scope="module")
def full_pour_states():
    """(8, nq) MuJoCo C states of two pours (100 particles in the scene): a full pitcher and
    a 60 % one (40 particles parked on the floor), tilted to 135 deg in 1.5 s and held, at
    0.4 s (the tilted pile at rest: the most contacts), 1.0 s (stream; the worst-ranked
    pair of MJX's bounding-sphere pre-selection), 1.6 s and 3.0 s (mug full, spill on the
    table)."""
    env = PouringEnv("1d", "cpu", duration=3.0)
    t = (np.arange(env.n_steps) + 1) * env.control_dt
    th = np.deg2rad(np.interp(t, [0.0, 1.5, 3.0], [0.0, 135.0, 135.0]))
    res = env.rollout(np.array([[1.0], [0.6]]), np.stack([th, th])[..., None], record_every=5)
    idx = [round(s / (5 * env.control_dt)) for s in (0.4, 1.0, 1.6, 3.0)]
    assert res.spilled[0] > 0 and res.in_mug[0] >= 45  # overflowing mug, table spill
    return env.model, res.qpos[:, idx].reshape(-1, env.nq)


def _mjx_contacts(m: mujoco.MjModel, qpos: np.ndarray):
    """MJX collision detection only (kinematics + collision, JAX impl, float32) of states
    (S, nq): contact dist (S, ncon), geom pairs (S, ncon, 2), condim (ncon,)."""
    import jax
    from mujoco import mjx

    mx = mjx.put_model(m)
    d0 = mjx.make_data(mx)

    def one(q):
        d = mjx.collision(mx, mjx.kinematics(mx, d0.replace(qpos=q)))
        return d._impl.contact.dist, d._impl.contact.geom

    dist, geom = jax.jit(jax.vmap(one))(jnp.asarray(qpos, jnp.float32))
    return np.asarray(dist, float), np.asarray(geom), np.asarray(d0._impl.contact.dim)


def _compare_contacts(m: mujoco.MjModel, qpos: np.ndarray) -> tuple[list, list, int]:
    """MuJoCo C's penetrating contacts (dist < 0) of each state vs MJX's with ``m``'s caps.

    Returns (missing: C contacts without an MJX contact of the same geom pair within
    DIST_TOL, phantom: MJX contacts deeper than DIST_TOL that C lacks, number of C
    contacts checked).
    """
    dist, geom, _ = _mjx_contacts(m, qpos)
    d = mujoco.MjData(m)
    missing, phantom, n_checked = [], [], 0
    for s, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_fwdPosition(m, d)  # MuJoCo C ignores the MJX numerics
        con = d.contact[: d.ncon]
        ref = {tuple(sorted(g)): x for g, x in zip(con.geom[:, :2], con.dist, strict=True)}
        mjx_c = {tuple(sorted(g)): x for g, x in zip(geom[s], dist[s], strict=True)}
        for pair, x in ref.items():
            if x < 0.0:
                n_checked += 1
                if pair not in mjx_c or abs(mjx_c[pair] - x) > DIST_TOL:
                    missing.append((s, pair, x))
        phantom += [(s, p, x) for p, x in mjx_c.items() if x < -DIST_TOL and p not in ref]
    return missing, phantom, n_checked


def _numerics(model: mujoco.MjModel) -> dict[str, float]:
    """{name: value} of the model's custom numerics."""
    obj = mujoco.mjtObj.mjOBJ_NUMERIC
    names = [mujoco.mj_id2name(model, obj, i) for i in range(model.nnumeric)]
    return dict(zip(names, model.numeric_data, strict=True))


MJX_CAPS = {"max_geom_pairs": 1000, "max_contact_points": 500}


def test_mjx_caps_defaults_and_overrides():
    """MJX backend: caps from ``physics.default_config`` (scaled above 100 particles), keyword
    overrides win (None drops a cap); the MuJoCo C backend's scene has none."""
    for n, pairs, points in ((8, 1000, 500), (100, 1000, 500), (111, 1110, 555)):
        config = physics.default_config("default", n_particles=n)
        assert (config.mjx_geom_pairs, config.mjx_contact_points) == (pairs, points)
    kw = dict(n_particles=2, duration=0.1)
    assert _numerics(PouringEnv("1d", "mjx", **kw).model) == MJX_CAPS
    env = PouringEnv("1d", "mjx", max_geom_pairs=77, max_contact_points=None, **kw)
    assert _numerics(env.model) == {"max_geom_pairs": 77}
    assert PouringEnv("1d", "cpu", **kw).model.nnumeric == 0


@pytest.mark.slow
@pytest.mark.accelerator
def test_mjx_contact_caps_drop_no_penetrating_contact(full_pour_states):
    """The default MJX caps (``MJX_CAPS``) of ``PouringEnv(backend="mjx")`` keep
    every contact MuJoCo C finds on full-pour states (same geom pair, depth within 1e-5 m)
    and invent none, with the table and floor's contacts apart (condim 3) or in the particles'
    group (``support_condim=1``); caps that are too small (300 pairs, 300 contacts) are
    caught."""
    model_c, qpos = full_pour_states
    env = PouringEnv("1d", "mjx")
    assert _numerics(env.model) == MJX_CAPS
    assert model_c.nnumeric == 0  # the MuJoCo C backend's scene is uncapped
    missing, phantom, n = _compare_contacts(env.model, qpos)
    assert n > 2000, n  # ~300-390 penetrating contacts per state
    assert not missing, missing[:5]
    assert not phantom, phantom[:5]
    # the same check fails for caps below the observed needs (condim-1 contacts ~390,
    # pre-selection rank of container pairs up to ~700)
    small = scene.load_model(
        n_particles=100,
        particle_damping=env.physics.particle_damping,
        max_geom_pairs=300,
        max_contact_points=300,
    )
    missing, _, _ = _compare_contacts(small, qpos)
    assert len(missing) > 50, len(missing)
    # a frictionless table and floor put their contacts in the same capped condim-1 group:
    # the default caps still keep every contact (<= ~440 per state) in 500 slots, not 700
    from mujoco import mjx

    merged = PouringEnv("1d", "mjx", support_condim=1)
    merged_data = mjx.make_data(mjx.put_model(merged.model))._impl
    assert np.asarray(merged_data.contact.dim).tolist() == [1] * MJX_CAPS["max_contact_points"]
    # constraint rows per step (envs/SCENE.md): 500 condim-1 + 4 x 200 pyramidal condim-3 rows
    # + 7 arm joint limits, against 500 + 7 with the support in the condim-1 group
    rows = mjx.make_data(mjx.put_model(env.model))._impl.efc_J.shape[0]
    assert (rows, merged_data.efc_J.shape[0]) == (1307, 507)
    missing, phantom, n = _compare_contacts(merged.model, qpos)
    assert n > 2000 and not missing and not phantom, (n, missing[:5], phantom[:5])


# --- MJX Warp implementation -----------------------------------------------------------
def test_warp_impl_without_warp_lang_fails_clearly_at_construction(monkeypatch):
    """``impl="warp"`` where warp-lang (or MJX's bindings to it) is missing raises
    RuntimeError in the constructor, naming what is missing and what works instead."""
    from mujoco.mjx import warp as mjxw

    kw = dict(n_particles=2, duration=0.1)
    monkeypatch.setattr(mjxw, "WARP_INSTALLED", False)
    with pytest.raises(RuntimeError, match=r"impl='warp'.*missing: warp-lang.*impl='jax'"):
        PouringEnv("1d", "mjx", impl="warp", **kw)
    monkeypatch.setattr(mjxw, "WARP_INSTALLED", True)
    monkeypatch.setattr(mjxw, "mujoco_warp", None)
    with pytest.raises(RuntimeError, match="missing: MJX's MuJoCo Warp bindings"):
        PouringEnv("1d", "hybrid", impl="warp", **kw)
    PouringEnv("1d", "cpu", impl="warp", **kw)  # MuJoCo C ignores impl
    with pytest.raises(ValueError, match="impl must be one of"):
        PouringEnv("1d", "mjx", impl="cuda", **kw)


def _short_pour(env):
    """4 contexts; tilt to 100 deg in 0.4 s, on to 130 deg by 0.8 s, hold."""
    c = np.array([[0.3], [1.0], [0.5], [0.75]])
    t = (np.arange(env.n_steps) + 1) * env.control_dt
    th = np.deg2rad(np.interp(t, [0.0, 0.4, 0.8], [0.0, 100.0, 130.0]))
    return c, np.stack([th] * len(c))[..., None]


@pytest.mark.slow
@pytest.mark.accelerator
def test_warp_impl_matches_mujoco_c_on_a_short_pour():
    """MJX's Warp implementation (``impl="warp"``; on the CPU here, warp-lang's CPU kernels)
    pours the 6-particle short pour as MuJoCo C does: every count within 1 ball, every ball
    accounted for, and the arm's recorded joint angles within 1e-4 rad (float32 Warp against
    float64 C; measured 5e-7)."""
    kw = dict(n_particles=6, duration=1.2)
    env = PouringEnv("1d", "mjx", impl="warp", **kw)
    c, x = _short_pour(env)
    got = env.rollout(c, x, record_every=30)
    ref = PouringEnv("1d", "cpu", **kw).rollout(c, x, record_every=30)
    for name in ("in_mug", "in_pitcher", "spilled"):
        assert np.abs(getattr(got, name) - getattr(ref, name)).max() <= 1, name
    np.testing.assert_array_equal(got.in_mug + got.in_pitcher + got.spilled, got.n_poured)
    assert ref.in_mug.sum() > 0  # something was poured
    np.testing.assert_array_equal(got.record_times, ref.record_times)
    np.testing.assert_allclose(got.qpos[..., :7], ref.qpos[..., :7], atol=1e-4)  # the arm
    # sweep and prune instead of all pairs: the setting reaches MuJoCo Warp, and over the
    # pour's first 0.6 s it moves every body as all pairs do (the broad phase only filters the
    # candidate pairs; measured 1e-6, while chaos parts them by 3e-3 at 1.2 s)
    sap = PouringEnv(
        "1d", "mjx", impl="warp", warp_broadphase="SAP_TILE", **{**kw, "duration": 0.6}
    )
    assert int(sap.mjx.put_model().opt._impl.broadphase) == 1  # BroadphaseType.SAP_TILE
    assert int(env.mjx.put_model().opt._impl.broadphase) == 0  # NXN, MuJoCo Warp's choice
    swept = sap.rollout(*_short_pour(sap), record_every=30)
    np.testing.assert_array_equal(swept.record_times, got.record_times[:2])
    np.testing.assert_allclose(swept.qpos, got.qpos[:, :2], atol=1e-4)
    # a contact buffer too small for the pour is reported, never silently short of contacts
    # (it overflows in every environment within the pour's first 0.1 s)
    small = PouringEnv(
        "1d", "mjx", impl="warp", warp_contacts_per_world=2, **{**kw, "duration": 0.1}
    )
    with pytest.raises(RuntimeError, match=r"environments \[0, 1, 2, 3\].*warp_contacts_per"):
        small.rollout(*_short_pour(small))


def test_warp_overflow_flags_name_the_buffer_and_the_environments():
    """Only buffer overflows stop a rollout (the solver's iteration-limit flags, 1 << 9 and
    1 << 10, are set by every CG-4 step); the message names the buffer and the worlds."""
    from envs.mjx_engine import check_warp_overflow

    check_warp_overflow(np.array([0, 1 << 9, (1 << 9) | (1 << 10)]))
    with pytest.raises(RuntimeError, match=r"environments \[2\].*raise warp_contacts_per_world"):
        check_warp_overflow(np.array([[0], [1 << 9], [(1 << 3) | (1 << 9)]]))
    with pytest.raises(RuntimeError, match=r"\[0, 1\].*njmax.*warp_rows_per_world"):
        check_warp_overflow(np.array([1, 1 << 0]))


def test_physics_config_presets_fields_and_errors():
    """One config object per physics setup: the presets reach the MJCF, a field can be
    overridden by keyword, and bad settings are named."""
    faster = physics.default_config("faster")
    assert (faster.solver, faster.iterations, faster.ls_iterations) == ("CG", 4, 4)
    assert faster.timestep == 0.004 and faster.particle_damping == 0.05
    env = PouringEnv("1d", "cpu", n_particles=2, duration=0.1, physics="faster")
    assert env.model.opt.timestep == 0.004
    assert env.model.opt.solver == mujoco.mjtSolver.mjSOL_CG and env.model.opt.iterations == 4
    assert env.n_substeps == 5  # 20 ms control period / 4 ms
    env = PouringEnv("1d", "cpu", n_particles=2, duration=0.1, physics=faster, iterations=7)
    assert env.model.opt.iterations == 7 and env.physics.solver == "CG"
    # Warp buffers: the measured peak (398 per world) with a 25 % margin, scaled with the batch
    assert physics.default_config().warp_sizes(3) == {"naconmax": 3 * 498, "njmax": 498}
    with pytest.raises(ValueError, match="unknown physics preset 'fastest'"):
        physics.default_config("fastest")
    with pytest.raises(ValueError, match=r"unknown physics settings \['solvr'\]"):
        PouringEnv("1d", "cpu", n_particles=2, duration=0.1, solvr="CG")
    with pytest.raises(ValueError, match="solver must be 'Newton' or 'CG'"):
        physics.PhysicsConfig(solver="PGS")
    with pytest.raises(ValueError, match="warp_broadphase must be one of"):
        physics.PhysicsConfig(warp_broadphase="SAP")
    # MuJoCo <flag> settings reach the model's disable / enable bits, and nothing else changes
    flags = [("island", "disable"), ("sleep", "enable")]
    env = PouringEnv("1d", "cpu", n_particles=2, duration=0.1, mujoco_flags=flags)
    assert env.model.opt.disableflags == mujoco.mjtDisableBit.mjDSBL_ISLAND
    assert env.model.opt.enableflags == mujoco.mjtEnableBit.mjENBL_SLEEP
    assert env.physics.mujoco_flags == tuple(flags)  # stored hashable
    assert PouringEnv("1d", "cpu", n_particles=2, duration=0.1).model.opt.disableflags == 0
    with pytest.raises(ValueError, match=r"mujoco_flags.*\['islnd'\]"):
        physics.PhysicsConfig(mujoco_flags=[("islnd", "disable")])
    with pytest.raises(ValueError, match=r"mujoco_flags.*\['island'\]"):
        physics.PhysicsConfig(mujoco_flags=[("island", "off")])
    # the sleep tolerance reaches the model; the default scene's MJCF has no such attribute
    env = PouringEnv("1d", "cpu", n_particles=2, duration=0.1, sleep_tolerance=0.02)
    assert env.model.opt.sleep_tolerance == pytest.approx(0.02)
    assert "sleep_tolerance" not in PouringEnv("1d", "cpu", n_particles=2, duration=0.1).xml
    for bad in (0.0, -1e-3, float("nan")):
        with pytest.raises(ValueError, match="sleep_tolerance must be > 0 or None"):
            physics.PhysicsConfig(sleep_tolerance=bad)
    # the table and the floor: condim 3 by default, 1 on request, nothing else
    env = PouringEnv("1d", "cpu", n_particles=2, duration=0.1, support_condim=1)
    table, floor = (
        mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ("table", "floor")
    )
    assert env.model.geom_condim[[table, floor]].tolist() == [1, 1]
    assert PouringEnv("1d", "cpu", n_particles=2, duration=0.1).model.geom_condim[table] == 3
    with pytest.raises(ValueError, match="support_condim must be 1 or 3"):
        physics.PhysicsConfig(support_condim=2)


@pytest.mark.slow
@pytest.mark.accelerator
def test_mjx_matches_mujoco_c_and_hybrid_pours_its_cpu_part_as_mujoco_c_alone():
    """The short pour (``_short_pour``; 6 particles, 1.2 s, ``faster`` physics) with
    ``backend="hybrid"``: one environment poured by MuJoCo C, three by MJX (JAX impl,
    float32, default caps). The MuJoCo C part equals MuJoCo C alone exactly, and MJX agrees
    with MuJoCo C on every count of its environments within 1 ball (the chaos floor of
    ``benchmarks/physics_variants.py``); every ball is accounted for."""
    kw = dict(n_particles=6, duration=1.2, **PHYSICS_PRESETS["faster"])
    env = PouringEnv("1d", "hybrid", **kw)
    c, x = _short_pour(env)
    on_cpu = np.array([True, False, False, False])
    got = env.rollout(c, x, on_cpu=on_cpu, record_every=30)
    ref = PouringEnv("1d", "cpu", **kw).rollout(c, x, record_every=30)
    counts = np.stack([got.in_mug, got.in_pitcher, got.spilled], axis=1)
    ref_counts = np.stack([ref.in_mug, ref.in_pitcher, ref.spilled], axis=1)
    np.testing.assert_array_equal(counts[on_cpu], ref_counts[on_cpu])
    np.testing.assert_array_equal(got.qpos[on_cpu], ref.qpos[on_cpu])
    assert np.abs(counts - ref_counts).max() <= 1, (counts, ref_counts)
    np.testing.assert_array_equal(counts.sum(axis=1), got.n_poured)
    assert ref.in_mug.sum() > 0 and ref.in_pitcher.max() < 6  # something was poured


SHARD_BATCH = """
import numpy as np, jax, jax.numpy as jnp
from envs.pouring import PouringEnv
assert len(jax.devices()) == 2
env = PouringEnv("1d", "mjx", n_particles=2, duration=0.1)
a, b = jnp.arange(3.0)[:, None] * jnp.ones((3, 4)), jnp.arange(3)
(sa, sb), pad = env.mjx.shard_batch((a, b))
assert pad == 1 and sa.shape == (4, 4) and sb.shape == (4,)
np.testing.assert_array_equal(sa[3], a[2])  # padded with the last environment
assert len(sa.sharding.device_set) == 2 and sa.sharding.shard_shape(sa.shape) == (2, 4)
f = jax.jit(jax.vmap(lambda x, i: x.sum() * (i + 1)))
np.testing.assert_array_equal(f(sa, sb)[:3], f(a, b))  # data-parallel, same per environment
assert env.mjx.shard_batch((a[:2], b[:2]))[1] == 0
print("OK")
"""


def test_mjx_batches_split_across_devices_padded_with_the_last_environment():
    """``MjxEngine.shard_batch`` on 2 forced host devices: a batch of 3 is padded with a copy of
    its last environment to 4, placed 2 per device, and a vmapped program over it gives each
    environment what it gives unsharded (the MJX episode is such a program)."""
    import os
    import subprocess
    import sys

    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip())  # the suite's XLA flags too (conftest.py)
    root = str(Path(__file__).resolve().parents[1])
    proc = subprocess.run(
        [sys.executable, "-c", SHARD_BATCH],
        env=env,
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stderr[-3000:]


def test_hybrid_assembles_each_environment_from_its_backend(monkeypatch):
    """The hybrid rollout dispatches the MJX part first and writes every environment's counts
    and records back in its place, whatever the mask (MJX faked by MuJoCo C on the same inputs,
    offset so that a misplaced row shows)."""
    env = PouringEnv("1d", "hybrid", n_particles=4, duration=0.2)
    calls = []

    def fake_mjx(*arrays):
        calls.append(len(arrays[-2]))
        counts, rec = mujoco_c.rollout(env.spec, *arrays)
        return lambda: (counts + 100, rec + 100.0)

    monkeypatch.setattr(env.mjx, "start", fake_mjx)
    c = np.array([[0.3], [1.0], [0.5], [0.75], [0.9]])
    x = np.deg2rad(np.linspace(0.0, 120.0, env.n_steps))[None, :, None].repeat(len(c), 0)
    _, *inputs = env.prepare(c, x)
    alone_counts, alone_rec = mujoco_c.rollout(env.spec, *inputs, 2)
    for on_cpu in ([True, False, True, False, False], [False] * 5, [True] * 5):
        on_cpu = np.array(on_cpu)
        calls.clear()
        got = env.rollout(c, x, on_cpu=on_cpu, record_every=2)
        counts = np.stack([got.in_mug, got.in_pitcher, got.spilled], axis=1)
        offset = np.where(on_cpu, 0, 100)
        np.testing.assert_array_equal(counts, alone_counts + offset[:, None])
        np.testing.assert_array_equal(got.qpos, alone_rec + offset[:, None, None])
        assert calls == ([] if on_cpu.all() else [int((~on_cpu).sum())])


def test_a_hybrid_rollout_whose_parts_both_fail_reports_both(monkeypatch):
    """MuJoCo C's error is raised once the MJX part has ended, with the MJX part's own error
    in a note; an MJX part that fails alone raises its own error (both faked)."""
    env = PouringEnv("1d", "hybrid", n_particles=4, duration=0.2)
    c = np.array([[0.3], [1.0]])
    x = np.deg2rad(np.linspace(0.0, 120.0, env.n_steps))[None, :, None].repeat(len(c), 0)
    ended = []

    def failing_mjx(*arrays):
        def wait():
            time.sleep(0.3)
            ended.append(True)
            raise FloatingPointError("MJX diverged")

        return wait

    def failing_c(*arrays):
        raise MemoryError("MuJoCo C out of memory")

    monkeypatch.setattr(env.mjx, "start", failing_mjx)
    monkeypatch.setattr(mujoco_c, "rollout", failing_c)
    on_cpu = np.array([True, False])
    with pytest.raises(MemoryError, match="MuJoCo C out of memory") as err:
        env.rollout(c, x, on_cpu=on_cpu)
    assert ended == [True]  # the MJX part ran to its end first
    assert err.value.__notes__ == ["the MJX part failed too: FloatingPointError: MJX diverged"]
    monkeypatch.undo()
    monkeypatch.setattr(env.mjx, "start", failing_mjx)
    with pytest.raises(FloatingPointError, match="MJX diverged"):
        env.rollout(c, x, on_cpu=on_cpu)


def test_physics_presets_replay_database_pours_near_the_default(tmp_path):
    """benchmarks/physics_variants.py on database entries 0 (fill 0.05) and 99 (fill 1.0): the
    default physics replays the nearly empty pitcher's count exactly and the full one's within
    the chaos floor; the ``faster`` preset (CG 4, 4 ms) halves the steps and moves the counts by
    a few balls at most; every ball is accounted for; a second replay pours the same counts;
    the report is written as JSON.

    Why not exactly for both: a full pitcher's pour is chaotic, and the float32 round-off of
    the JAX IK (~5e-7 rad) depends on the CPU and on the batch size under XLA:CPU. Replaying
    the 1-D database on an AMD EPYC (AVX2) in its recording batches moved 44 of its 100 counts,
    by 0.74 balls on average and 4 at most (5 poured as one batch); on the CPU that recorded it,
    24 of 24 replayed pours matched exactly. The bound of 5 balls below is that regression bound
    with a margin. Entry 0's five balls all reach the mug even with
    1e-4 rad of noise on the commands, so its exact replay holds on any CPU (envs/SCENE.md,
    "Reproducibility")."""
    import json

    from benchmarks import physics_variants

    assert PHYSICS_PRESETS["faster"]["timestep"] == 0.004
    out = tmp_path / "variants.json"
    report = physics_variants.main(
        [
            *("--task", "1d", "--contexts", "2", "--variants", "faster,default", "--repeats", "2"),
            *("--out", str(out)),
        ]
    )
    assert json.loads(out.read_text()) == json.loads(json.dumps(report))
    assert [r["variant"] for r in report["variants"]] == ["default", "faster"]  # reference first
    rows = {r["variant"]: r for r in report["variants"]}
    assert report["database_indices"] == [0, 99]
    database = datasets.load_file(datasets.path_for("1d"))["in_mug"][[0, 99]]
    replayed = rows["default"]["in_mug"]
    assert replayed[0] == database[0]  # not chaotic: exact on every CPU
    assert abs(replayed[1] - database[1]) <= 5  # chaotic: within the floor measured above
    assert rows["default"]["mean_abs_d_in_mug_vs_database"] == abs(replayed[1] - database[1]) / 2
    assert rows["default"]["steps_per_pour"] == 3000 and rows["faster"]["steps_per_pour"] == 1500
    assert rows["faster"]["max_abs_d_in_mug"] <= 8
    assert all(r["balls_conserved"] for r in rows.values())
    assert [r["midphase"] for r in rows.values()] == [False, False]  # PouringEnv's MuJoCo C
    for r in rows.values():  # two interleaved replays: the same counts, the faster one reported
        assert r["replays_identical"] and r["wall_s"] == min(r["wall_s_all"])
        assert len(r["wall_s_all"]) == 2
    with pytest.raises(SystemExit):
        physics_variants.main(["--variants", "fast,nope"])
    with pytest.raises(SystemExit):
        physics_variants.main(["--repeats", "0"])


def test_bench_sim_tiny_cpu_report_follows_the_time_step(tmp_path):
    """benchmarks/bench_sim.py --tiny (MuJoCo C only): a well-formed report whose pour length
    follows --timestep (a 6 s pour is 3000 steps of 2 ms, 1500 of 4 ms)."""
    import json

    from benchmarks import bench_sim

    for dt, pour_steps in ((0.002, 3000), (0.004, 1500)):
        out = tmp_path / f"sim_{dt}.json"
        report = bench_sim.main(["--tiny", "--skip-mjx", "--timestep", str(dt), "--out", str(out)])
        assert json.loads(out.read_text())["physics"] == report["physics"]
        assert report["versions"]["mujoco"] == mujoco.__version__  # benchmarks/provenance.py
        assert report["physics"]["pour_physics_steps"] == pour_steps
        assert report["physics"]["substeps_per_control"] == round(0.02 / dt)
        for name in ("mujoco_c_single_thread", "mujoco_rollout_threads"):
            entry = report[name]
            assert entry["steps_per_s"] > 0
            np.testing.assert_allclose(entry["pours_per_s"], entry["steps_per_s"] / pour_steps)
    # the physics options reach the environment it times
    args = bench_sim._args(["--tiny", "--flag", "island=disable", "--support-condim", "1"])
    model = bench_sim._env(args, "cpu").model
    assert model.opt.disableflags == mujoco.mjtDisableBit.mjDSBL_ISLAND
    assert model.geom_condim[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")] == 1
    with pytest.raises(SystemExit):
        bench_sim._args(["--flag", "sleep"])


def test_sleeping_is_refused_where_pours_are_stepped_per_control_period():
    """With MuJoCo's sleeping on, the per-period engine (which the demonstrator steps too)
    refuses before its first step; one call per pour takes it."""
    flags = (("sleep", "enable"),)
    env = PouringEnv("1d", "cpu", n_particles=2, duration=0.1, mujoco_flags=flags)
    trajectory = _ramp(env, 30, 0.1)[None, :, None]
    with pytest.raises(ValueError, match=r"sleep flag\).*needs PhysicsConfig\.one_rollout"):
        env.rollout([[0.5]], trajectory)
    _, n_active, h, q_init, _, qpos0 = env.prepare([[0.5]], trajectory)
    stepper = mujoco_c.CpuStepper(env.spec, h, n_active)
    with pytest.raises(ValueError, match=r"needs PhysicsConfig\.one_rollout_per_pour"):
        stepper.step(mujoco_c.initial_state(env.spec, qpos0, q_init, h), np.zeros((1, 5, 7)))
    kw = dict(n_particles=2, duration=0.1, mujoco_flags=flags, one_rollout_per_pour=True)
    assert PouringEnv("1d", "cpu", **kw).rollout([[0.5]], trajectory).n_poured[0] == 1


@pytest.mark.parametrize("nthread, sleep", [(2, False), (1, True)])
def test_one_rollout_per_pour_is_mujocos_own_step_loop_over_the_whole_pour(nthread, sleep):
    """PhysicsConfig.one_rollout_per_pour: each pour of a batch equals MuJoCo C's plain mj_step
    loop over the same servo schedule from the same rest state on a fresh MjData (warm start
    zero at the start only), also with sleeping on, where a pour stepped after another on the
    same thread must not inherit its sleeping trees; the recording is that loop's qpos at the
    ends of every record_every-th control period, at the per-period engine's record_times."""
    flags = (("sleep", "enable"),) if sleep else ()
    kw = dict(physics="faster", nthread=nthread, mujoco_flags=flags)
    env = PouringEnv("1d", "cpu", one_rollout_per_pour=True, **kw)
    # two database pours (fills 0.62, 0.81): on one thread, the second inherits the first's
    # sleeping trees unless the MjData is reset between pours
    data = datasets.load_file(datasets.path_for("1d"))
    _, contexts, trajectories = datasets.evenly_spaced_entries(data, 6)
    contexts, trajectories = contexts[3:5], trajectories[3:5]
    res = env.rollout(contexts, trajectories, record_every=10)
    kw["mujoco_flags"] = ()  # the per-period engine refuses sleeping
    per_period = PouringEnv("1d", "cpu", **kw).rollout(contexts, trajectories, record_every=10)
    np.testing.assert_array_equal(res.record_times, per_period.record_times)

    _, n_active, h, q_init, targets, qpos0 = env.prepare(contexts, trajectories)
    stepper = mujoco_c.CpuStepper(env.spec, h, n_active)
    schedule, _ = mujoco_c.pour_schedule(env.spec, q_init, targets, None)
    final_states, _ = stepper.pour(mujoco_c.initial_state(env.spec, qpos0, q_init, h), schedule)
    stepper.close()
    for b in range(len(contexts)):
        m = env.model_for(h[b], n_active[b])
        d = mujoco.MjData(m)
        d.qpos[:], d.ctrl[:] = qpos0[b], q_init[b]
        recorded, q_prev = [qpos0[b].copy()], q_init[b : b + 1]
        for t in range(env.n_steps):
            for ctrl in mujoco_c.ctrl_schedule(env.spec, q_prev, targets[b : b + 1, t])[0]:
                d.ctrl[:] = ctrl
                mujoco.mj_step(m, d)
            q_prev = targets[b : b + 1, t]
            if (t + 1) % 10 == 0:
                recorded.append(d.qpos.copy())
        if b == 0:  # with sleeping on, the parked particles fall asleep
            assert (d.ntree_awake < m.ntree) == sleep
        np.testing.assert_array_equal(res.qpos[b], np.stack(recorded))
        np.testing.assert_array_equal(stepper.qpos(final_states)[b], d.qpos)
        final = mujoco_c.counts(env.spec, d.qpos[None].copy(), h[b : b + 1], n_active[b : b + 1])
        assert [res.in_mug[b], res.in_pitcher[b], res.spilled[b]] == final[0].tolist()


_SLEEP = (("sleep", "enable"),)


@pytest.mark.parametrize(
    "physics, options",
    [
        ("faster", {}),
        ("default", {}),
        ("faster", {"freeze_parked": True}),
        ("faster", {"one_rollout_per_pour": True, "mujoco_flags": _SLEEP}),
    ],
    ids=["faster", "default", "frozen-parked", "one-rollout-sleep"],
)
def test_midphase_off_pours_exactly_as_with_it(physics, options):
    """MuJoCo's midphase (the bounding-volume trees between broad and narrow phase) only skips
    geom pairs that cannot touch: with it off (PouringEnv's MuJoCo C models, unless
    ``mujoco_flags`` sets it) two database pours that tilt the pitcher's walls through the pile
    (fills 0.62, 0.81) follow MuJoCo's stepping with it on, state for state, also with the
    parked particles frozen and with whole pours stepped by one call with sleeping on."""
    data = datasets.load_file(datasets.path_for("1d"))
    _, contexts, trajectories = datasets.evenly_spaced_entries(data, 6)
    contexts, trajectories = contexts[3:5], trajectories[3:5]
    flags = options.get("mujoco_flags", ())
    kw = {k: v for k, v in options.items() if k != "mujoco_flags"}
    envs = [
        PouringEnv("1d", "cpu", physics=physics, nthread=1, mujoco_flags=f, **kw)
        for f in (flags, (*flags, ("midphase", "enable")))
    ]
    midphase = mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    n_active = 62 if options.get("freeze_parked") else None  # a frozen model, too
    stepped = [e.model_for(0.5, n_active).opt.disableflags & midphase for e in envs]
    assert stepped == [midphase, 0]
    # MJX's model (MuJoCo Warp refuses the flag) has MuJoCo's default, also when told "disable"
    told = PouringEnv("1d", "cpu", n_particles=2, mujoco_flags=(("midphase", "disable"),))
    assert told.model_for(0.5, None).opt.disableflags & midphase
    assert not (envs[0].model.opt.disableflags | told.model.opt.disableflags) & midphase
    assert "midphase" not in told.xml
    without, with_midphase = (e.rollout(contexts, trajectories, record_every=5) for e in envs)
    assert np.all(with_midphase.in_mug > 0)  # the pours do pour
    np.testing.assert_array_equal(without.qpos, with_midphase.qpos)


def test_bench_sim_freeze_parked_times_the_frozen_model(monkeypatch):
    """--freeze-parked: the MuJoCo C baseline steps the model whose parked particles collide
    with nothing (a 0.5 fill of 6 particles parks 3); refused beside MJX or the hybrid."""
    from benchmarks import bench_sim

    stepped = []
    real_step = mujoco.mj_step
    monkeypatch.setattr(mujoco, "mj_step", lambda m, d: (stepped.append(m), real_step(m, d)))
    for frozen in (False, True):
        stepped.clear()
        argv = ["--tiny", "--skip-mjx", "--fill", "0.5", *(["--freeze-parked"] * frozen)]
        bench_sim.bench_cpu(bench_sim._args(argv))
        m = stepped[-1]
        particles = [
            g
            for g in range(m.ngeom)
            if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("particle")
        ]
        assert len(particles) == 6
        np.testing.assert_array_equal(m.geom_contype[particles], [1, 1, 1] + [1 - frozen] * 3)
    for extra in ([], ["--skip-mjx", "--hybrid-batch", "2"]):
        with pytest.raises(SystemExit):
            bench_sim._args(["--freeze-parked", *extra])


def test_hybrid_split_defaults_and_bad_masks():
    """The default split sends the last round(cpu_share * B) environments to MuJoCo C; a mask
    of the wrong shape, a mask for another backend and a share outside [0, 1] are refused."""
    kw = dict(n_particles=6, duration=0.1)
    hybrid = PouringEnv("1d", "hybrid", **kw)
    np.testing.assert_array_equal(hybrid.cpu_mask(4), [False, False, True, True])
    np.testing.assert_array_equal(hybrid.cpu_mask(6), [False] * 3 + [True] * 3)
    np.testing.assert_array_equal(
        PouringEnv("1d", "hybrid", cpu_share=0.0, **kw).cpu_mask(3), [False] * 3
    )
    c = np.array([[1.0], [0.5]])
    x = np.zeros((2, hybrid.n_steps, 1))
    with pytest.raises(ValueError, match="on_cpu must be a bool array of shape"):
        hybrid.rollout(c, x, on_cpu=np.array([True]))
    with pytest.raises(ValueError, match="on_cpu must be a bool array of shape"):
        hybrid.rollout(c, x, on_cpu=np.array([1, 0]))
    with pytest.raises(ValueError, match="on_cpu needs backend='hybrid'"):
        PouringEnv("1d", "cpu", **kw).rollout(c, x, on_cpu=np.array([True, False]))
    with pytest.raises(ValueError, match=r"cpu_share must lie in \[0, 1\]"):
        PouringEnv("1d", "hybrid", cpu_share=1.5, **kw)


def test_warp_graph_mode_is_a_checked_physics_setting():
    """The CUDA graph mode of MuJoCo Warp travels in the physics config (checked names)."""
    assert physics.default_config().warp_graph_mode is None  # MJX's default
    assert physics.default_config().replace(warp_graph_mode="WARP_STAGED").warp_graph_mode
    with pytest.raises(ValueError, match="warp_graph_mode must be one of"):
        physics.PhysicsConfig(warp_graph_mode="staged")


def test_frozen_parked_particles_stay_parked_touch_nothing_and_leave_the_pour():
    """``freeze_parked``: a pour's parked particles keep their parking places exactly and
    make no contact, while without it they rest on the floor (sinking into it by the contact's
    softness); the active particles still pour and every ball is counted."""
    kw = dict(n_particles=20, duration=1.5, physics="faster")
    c = np.array([[1.0], [0.25]])  # 20 active; 5 active and 15 parked
    runs = {}
    for freeze in (False, True):
        env = PouringEnv("1d", "cpu", freeze_parked=freeze, **kw)
        x = np.stack([_ramp(env, 135, 1.0)] * 2)[..., None]
        runs[freeze] = (env, env.rollout(c, x, record_every=25))
    env, res = runs[True]
    parked = res.qpos[1, :, 7 + 3 * 5 :]
    np.testing.assert_array_equal(parked, np.broadcast_to(parked[0], parked.shape))
    sunk = runs[False][1].qpos[1, -1, 7 + 3 * 5 :] - parked[0]
    assert np.abs(sunk).max() > 1e-5  # resting on the floor, the same balls move
    for freeze, (_, r) in runs.items():
        np.testing.assert_array_equal(r.in_mug + r.in_pitcher + r.spilled, [20, 5], err_msg=freeze)
        assert r.in_pitcher[1] == 0 and r.in_mug[1] + r.spilled[1] == 5
    # the frozen model: parked geoms collide with nothing, the state sizes are unchanged
    m = env.model_for(0.5, 5)
    assert m is env.model_for(0.5, 5) and m is not env.model_for(0.5, 20)
    assert mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS) == mujoco.mj_stateSize(
        env.model, mujoco.mjtState.mjSTATE_FULLPHYSICS
    )
    q = res.qpos[1, -1].copy()  # the poured balls rest in the mug or on the table
    q[7 + 3 * 5 + 2 :: 3] -= 0.002  # every parked ball 2 mm into the floor
    parked_geoms = set(np.flatnonzero(np.isin(m.geom_bodyid, env._particle_bodies[5:])))
    touching = {}
    for label, model in (("frozen", m), ("base", env.model)):
        d = mujoco.MjData(model)
        d.qpos[:] = q
        mujoco.mj_forward(model, d)
        touching[label] = {int(g) for k in range(d.ncon) for g in d.contact[k].geom}
    assert touching["frozen"] and not touching["frozen"] & parked_geoms
    assert touching["base"] & parked_geoms == parked_geoms


def test_joint_targets_are_the_kinematics_functions_composed():
    """``joint_targets`` (one jitted program from commands to targets) gives, bit for bit, the
    composition of the public kinematics functions at the same batch size (the targets' float32
    round-off follows the batch size: envs/SCENE.md), and the targets reach the commanded
    pitcher pose (MuJoCo C forward kinematics)."""
    import jax

    env = PouringEnv("1d", "cpu", n_particles=1, duration=0.6)
    t = np.arange(env.n_steps) * env.control_dt
    tilt = np.deg2rad(np.interp(t, [0.0, 0.6], [0.0, 1.0]))[None] * np.linspace(40, 130, 5)[:, None]
    h = np.full(5, 0.5)
    q0 = env.home_arm_qpos(h)
    got = env.joint_targets(tilt[..., None], h, q0)
    th = jnp.asarray(tilt, jnp.float32)
    pos, mat = kinematics.pitcher_pose_from_tilt(th)
    tp, tm = jax.vmap(kinematics.tcp_from_pitcher)(pos, mat, jnp.asarray(h, jnp.float32))
    ik = jax.jit(jax.vmap(lambda p, m, q: kinematics.ik_trajectory(p, m, q, env.ik_iterations)))
    np.testing.assert_array_equal(got, np.asarray(ik(tp, tm, jnp.asarray(q0, jnp.float32))))
    errs = np.array([_pose_errors(env.model, got[4, k], pos[4, k], mat[4, k]) for k in range(30)])
    assert errs[:, 0].max() < 0.5 and errs[:, 1].max() < 0.05, errs.max(axis=0)


WORKER_POUR = """
import sys, numpy as np
from envs import ray_pours
with np.load(sys.argv[2]) as z:
    arrays = tuple(z[k] for k in ("n_active", "h", "q_init", "targets", "qpos0"))
counts, _ = ray_pours._pour_chunk(open(sys.argv[1], "rb").read(), arrays, None)
heavy = sorted({m.split(".")[0] for m in sys.modules} & {"jax", "jaxlib", "sklearn", "scipy"})
assert not heavy, heavy
np.save(sys.argv[3], counts)
"""


def test_a_mujoco_c_environment_is_built_from_its_recipe_and_pours_without_jax(tmp_path):
    """What a Ray worker does (``envs.ray_pours._pour_chunk``), in a fresh process: build the
    environment from its recipe and pour prepared inputs with MuJoCo C, never importing JAX,
    scikit-learn or SciPy; the counts are those of the same pours here."""
    import pickle
    import subprocess
    import sys

    env = PouringEnv("1d", "cpu", physics="faster", duration=1.0)
    c = np.array([[1.0], [0.6]])
    t = (np.arange(env.n_steps) + 1) * env.control_dt
    tilt = np.deg2rad(np.interp(t, [0.0, 0.6, 1.0], [0.0, 120.0, 120.0]))
    x = np.stack([tilt, tilt])[..., None]
    _, n_active, h, q_init, targets, qpos0 = env.prepare(c, x)
    expected = env.rollout(c, x)
    recipe, inputs = tmp_path / "recipe.pkl", tmp_path / "inputs.npz"
    recipe.write_bytes(pickle.dumps((PouringEnv, env.recipe)))
    np.savez(inputs, n_active=n_active, h=h, q_init=q_init, targets=targets, qpos0=qpos0)
    out = tmp_path / "counts.npy"
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-c", WORKER_POUR, str(recipe), str(inputs), str(out)],
        env={**os.environ, "PYTHONPATH": str(root)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    counts = np.load(out)
    np.testing.assert_array_equal(counts[:, 0], expected.in_mug)
    np.testing.assert_array_equal(counts[:, 1], expected.in_pitcher)
    assert expected.in_mug.sum() > 0  # something was poured
