"""Tests of the MuJoCo pouring scene (envs/panda.xml, envs/scene.py). CPU, MuJoCo C."""

from __future__ import annotations

import itertools

import mujoco
import numpy as np
import pytest

from envs import particles, scene

# --- Franka datasheet (Craig / modified DH) ---------------------------------------------
DH_A = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088]
DH_D = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0]
DH_ALPHA = [0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2]
FLANGE_D = 0.107
JOINT_RANGES = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
    ]
)


def dh_flange(q) -> np.ndarray:
    """4x4 flange pose from the modified-DH table, computed independently of MuJoCo."""
    t = np.eye(4)
    params = [(DH_A[i], DH_D[i], DH_ALPHA[i], q[i]) for i in range(7)] + [(0, FLANGE_D, 0, 0)]
    for a, d, alpha, theta in params:
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        t = t @ np.array(
            [
                [ct, -st, 0, a],
                [st * ca, ct * ca, -sa, -sa * d],
                [st * sa, ct * sa, ca, ca * d],
                [0, 0, 0, 1],
            ]
        )
    return t


@pytest.fixture(scope="module")
def model100():
    return scene.load_model(n_particles=100)


def _body_of_geom(model, g):
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g])


def _category(model, g) -> str:
    body = _body_of_geom(model, g)
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
    if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
        return "visual"  # arm, hand, table legs, pitcher handle
    if body.startswith("particle"):
        return "particle"
    if body in ("pitcher", "mug"):
        return "container"
    if name in ("table", "floor"):
        return "support"
    return "other"


def test_model_compiles_and_sizes():
    for n in (0, 8, 100):
        m = scene.load_model(n_particles=n)
        assert m.nq == 7 + 3 * n
        assert m.nv == 7 + 3 * n
        assert m.nu == 7
        assert m.njnt == 7 + 3 * n
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pitcher") == scene.PITCHER_BODY_ID
        # the particles' qpos is their world position and qpos0 parks them
        assert np.allclose(m.qpos0[7:].reshape(-1, 3), scene.park_positions(n))
    # no meshes anywhere
    assert scene.load_model(n_particles=4).nmesh == 0
    assert mujoco.MjModel.from_xml_path(str(scene.PANDA_XML)).nmesh == 0


def test_mjcf_options_and_numerics():
    m = scene.load_model(n_particles=4, max_contact_points=77, max_geom_pairs=55)
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_NUMERIC, i) for i in range(m.nnumeric)]
    vals = dict(zip(names, m.numeric_data, strict=True))
    assert vals == {"max_contact_points": 77, "max_geom_pairs": 55}
    assert scene.load_model(n_particles=4).nnumeric == 0
    with pytest.raises(ValueError):
        scene.build_scene_xml(n_particles=4, grasp_height=1.5)


@pytest.mark.parametrize(
    "q",
    [np.zeros(7), np.array([0.3, -0.5, 0.7, -2.0, 0.4, 1.9, -0.8]), scene.HOME_QPOS],
)
def test_forward_kinematics_matches_dh(q):
    m = scene.load_model(n_particles=0)
    d = mujoco.MjData(m)
    d.qpos[:7] = q
    mujoco.mj_kinematics(m, d)
    t = dh_flange(q)
    site = d.site("flange")
    assert np.abs(site.xpos - t[:3, 3]).max() < 1e-6
    assert np.abs(site.xmat.reshape(3, 3) - t[:3, :3]).max() < 1e-6
    # the link7 body frame is DH frame 7 (the flange minus 0.107 m along its z axis)
    link7 = d.body("link7")
    assert np.abs(link7.xpos - (t[:3, 3] - FLANGE_D * t[:3, 2])).max() < 1e-6
    assert np.abs(link7.xmat.reshape(3, 3) - t[:3, :3]).max() < 1e-6


def test_forward_kinematics_known_values():
    # q = 0: the arm stands straight up, flange at (a7, 0, d1 + d3 + d5 - d_flange)
    t = dh_flange(np.zeros(7))
    assert np.allclose(t[:3, 3], [0.088, 0.0, 0.926], atol=1e-12)


def test_joint_ranges_and_actuators(model100):
    m = model100
    for i, name in enumerate(scene.ARM_JOINTS):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert j == i
        assert m.jnt_limited[j]
        assert np.allclose(m.jnt_range[j], JOINT_RANGES[i], atol=1e-12)
        assert m.actuator_trnid[i, 0] == j
        kp = m.actuator_gainprm[i, 0]
        assert kp >= 2000
        assert m.actuator_biasprm[i, 1] == -kp and m.actuator_biasprm[i, 2] < 0  # damping
    assert np.all((scene.HOME_QPOS > JOINT_RANGES[:, 0]) & (scene.HOME_QPOS < JOINT_RANGES[:, 1]))


def test_collision_filtering(model100):
    m = model100
    cats = [_category(m, g) for g in range(m.ngeom)]
    pairs = set()
    for g1, g2 in itertools.combinations(range(m.ngeom), 2):
        compatible = (m.geom_contype[g1] & m.geom_conaffinity[g2]) or (
            m.geom_contype[g2] & m.geom_conaffinity[g1]
        )
        if not compatible:
            continue
        if m.body_weldid[m.geom_bodyid[g1]] == m.body_weldid[m.geom_bodyid[g2]]:
            continue  # same (welded) body: MuJoCo never collides these
        pairs.add(tuple(sorted((cats[g1], cats[g2]))))
    assert pairs == {
        ("particle", "particle"),
        ("container", "particle"),
        ("particle", "support"),
    }
    # in particular no arm / hand geom can touch anything
    arm_bodies = {f"link{i}" for i in range(8)} | {"hand"}
    for g in range(m.ngeom):
        if _body_of_geom(m, g) in arm_bodies:
            assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
    # particles: frictionless, each with exactly three slide joints
    pg = [g for g in range(m.ngeom) if cats[g] == "particle"]
    assert len(pg) == 100 and all(m.geom_condim[g] == 1 for g in pg)
    assert all(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE for g in pg)
    assert all(m.geom_condim[g] == 1 for g in range(m.ngeom) if cats[g] == "container")
    jt = m.jnt_type[7:]
    assert np.all(jt == mujoco.mjtJoint.mjJNT_SLIDE)


def test_home_places_pitcher_upright_next_to_mug(model100):
    d = mujoco.MjData(model100)
    d.qpos[:7] = scene.HOME_QPOS
    mujoco.mj_kinematics(model100, d)
    pos, mat = particles.pitcher_pose(d)
    assert np.abs(pos - scene.PITCHER_HOME_POS).max() < 1e-6
    assert np.abs(mat - scene.PITCHER_HOME_MAT).max() < 1e-6
    assert mat[2, 2] > 0.999999  # upright
    edge = d.site("pour_edge").xpos
    assert np.allclose(edge, scene.POUR_EDGE_HOME, atol=1e-6)
    # the pouring edge is above the mug's opening, above its rim
    assert particles.in_mug(np.array([[edge[0], edge[1], scene.MUG_RIM_Z - 1e-3]]))[0]
    assert edge[2] > scene.MUG_RIM_Z
    # the pitcher's body stays outside the mug's footprint and above the table
    wall = pos[:2] - mat[:2, 0] * (scene.PITCHER_INNER_RADIUS + scene.WALL_THICKNESS)
    assert (
        np.linalg.norm(wall - np.asarray(scene.MUG_POS))
        > scene.MUG_INNER_RADIUS + scene.WALL_THICKNESS
    )
    assert pos[2] - scene.WALL_THICKNESS > scene.TABLE_TOP_Z


def test_predicates_and_counts(model100):
    d = mujoco.MjData(model100)
    particles.reset(model100, d, 30)
    pos = particles.particle_positions(d.qpos)
    assert pos.shape == (100, 3)
    assert particles.in_pitcher(pos[:30], d).all() and not particles.in_mug(pos[:30]).any()
    assert not particles.in_pitcher(pos[30:], d).any() and not particles.in_mug(pos[30:]).any()
    assert tuple(int(c) for c in particles.count_particles(pos, d, 30)) == (0, 30, 0)
    assert not particles.spilled(pos, d, 30).any()
    moved = pos.copy()
    moved[0] = [scene.MUG_POS[0], scene.MUG_POS[1], scene.MUG_FLOOR_Z + 0.02]
    moved[1] = [2.0, 2.0, scene.FLOOR_Z + 0.01]
    n = tuple(int(c) for c in particles.count_particles(moved, d, 30))
    assert n == (1, 28, 1) and sum(n) == 30
    assert particles.spilled(moved, d, 30).sum() == 1
    with pytest.raises(ValueError):
        particles.initial_particle_positions(101, model100)


def test_particles_rest_in_upright_pitcher_for_one_second(model100):
    m = model100
    d = mujoco.MjData(m)
    particles.reset(m, d, 100)
    start = particles.particle_positions(d.qpos).copy()
    assert (
        np.linalg.norm(start[:100, None] - start[None, :100], axis=-1)[
            ~np.eye(100, dtype=bool)
        ].min()
        >= 2 * scene.PARTICLE_RADIUS
    )
    for _ in range(int(1.0 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    pos = particles.particle_positions(d.qpos)
    assert np.isfinite(d.qpos).all()
    assert tuple(int(c) for c in particles.count_particles(pos, d, 100)) == (0, 100, 0)
    assert np.abs(d.qvel[7:]).max() < 0.5  # settled, no explosion
    assert np.abs(d.qpos[:7] - scene.HOME_QPOS).max() < 5e-3  # the arm holds the pitcher
    # parked particles (none here) / the pitcher frame did not drift
    assert np.abs(d.xpos[scene.PITCHER_BODY_ID] - scene.PITCHER_HOME_POS).max() < 5e-3


def test_parked_particles_are_inert():
    m = scene.load_model(n_particles=12)
    d = mujoco.MjData(m)
    particles.reset(m, d, 2)
    park = scene.park_positions(12)
    for _ in range(150):
        mujoco.mj_step(m, d)
    pos = particles.particle_positions(d.qpos)
    assert np.abs(pos[2:] - park[2:]).max() < 2e-3
    assert tuple(int(c) for c in particles.count_particles(pos, d, 2)) == (0, 2, 0)


def _drop_into_mug(n: int, seconds: float):
    m = scene.load_model(n_particles=n)
    d = mujoco.MjData(m)
    particles.reset(m, d, 0)
    lattice = particles.cylinder_lattice(scene.MUG_INNER_RADIUS, 1.0, n)
    assert len(lattice) == n
    lattice += [scene.MUG_POS[0], scene.MUG_POS[1], scene.MUG_RIM_Z + 0.01]  # column above the rim
    d.qpos[7:] = lattice.ravel()
    mujoco.mj_forward(m, d)
    assert not particles.in_mug(particles.particle_positions(d.qpos)).any()
    for _ in range(int(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert np.isfinite(d.qpos).all()
    return m, d


def test_particle_dropped_above_mug_lands_in_it():
    _, d = _drop_into_mug(1, 0.4)
    pos = particles.particle_positions(d.qpos)
    assert particles.in_mug(pos)[0]
    assert pos[0, 2] == pytest.approx(scene.MUG_FLOOR_Z + scene.PARTICLE_RADIUS, abs=2e-3)


def test_mug_holds_about_fifty():
    _, d = _drop_into_mug(55, 0.8)
    pos = particles.particle_positions(d.qpos)
    inside = int(particles.in_mug(pos).sum())
    assert 45 <= inside <= 55, inside  # ~52 fit below the rim, the rest overflow
    assert np.abs(d.qvel[7:]).max() < 0.5


def test_mjx_put_model_small_scene():
    from mujoco import mjx

    m = scene.load_model(n_particles=8, max_contact_points=64, max_geom_pairs=64)
    mx = mjx.put_model(m)
    assert mx.nq == 7 + 24 and mx.nv == 7 + 24
