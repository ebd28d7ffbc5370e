"""Forward and inverse kinematics of the scene's Panda in JAX (jit-able, vmappable).

Forward kinematics follows Franka's modified-DH table, which is exactly the body chain of
``envs/panda.xml`` (``tests/test_pouring.py`` checks it against MuJoCo C), plus the flange,
the hand (-pi/4 about z) and the TCP. The pitcher hangs rigidly in the TCP frame at an
offset that depends on the grasp height (``pitcher_in_tcp``).

Inverse kinematics is damped least squares on the 6-D TCP pose error with a null-space pull
towards a reference configuration (7 joints, 6 constraints), clipped to the joint ranges.
``ik_trajectory`` solves a whole pose sequence with ``lax.scan``, each step warm-started
from the previous solution, so consecutive joint targets stay on one branch.

Pose conventions
----------------
* The tilt angle theta (1-D / 2-D tasks) rotates the pitcher about the world x axis through
  its pouring edge at home (``scene.POUR_EDGE_HOME``); theta > 0 tips the spout down towards
  the mug (-y). ``pitcher_pose_from_tilt``.
* The 6-D end-effector command (3-D task) is the TCP position (world, m) and Euler angles
  (a, b, c) (rad) of the TCP rotation relative to its home orientation, in world axes:
  ``R_tcp = Rx(a) Ry(b) Rz(c) @ TCP_HOME_MAT``. Home is (0, 0, 0); a tilt theta about the
  pouring edge is (theta, 0, 0), away from the Euler singularity at b = +-pi/2.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from envs import scene
from envs.scene import pitcher_body_pos as pitcher_body_pos  # JAX-free (Ray workers)

DH_A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
DH_D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
DH_ALPHA = (0.0, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2)
FLANGE_D = 0.107
HAND_YAW = -math.pi / 4
JOINT_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
JOINT_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
#: IK keeps this far (rad) inside the joint ranges.
JOINT_MARGIN = 0.01

#: pitcher frame rotation in the TCP frame (pi about x: the hand points down at the handle).
PITCHER_MAT_IN_TCP = np.diag([1.0, -1.0, -1.0])
#: TCP orientation when the pitcher stands upright at home (the same for every grasp height).
TCP_HOME_MAT = scene.PITCHER_HOME_MAT @ PITCHER_MAT_IN_TCP.T


def _rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])])


def _rot_y(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, z, s]), jnp.stack([z, o, z]), jnp.stack([-s, z, c])])


def _rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    z, o = jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def euler_to_mat(euler: jax.Array) -> jax.Array:
    """(..., 3) Euler angles (a, b, c) -> (..., 3, 3) rotation Rx(a) Ry(b) Rz(c)."""
    f = lambda e: _rot_x(e[0]) @ _rot_y(e[1]) @ _rot_z(e[2])  # noqa: E731
    e = jnp.asarray(euler)
    flat = e.reshape(-1, 3)
    return jax.vmap(f)(flat).reshape(*e.shape[:-1], 3, 3)


def mat_to_euler(mat: jax.Array) -> jax.Array:
    """(..., 3, 3) rotation -> (..., 3) Euler angles with R = Rx(a) Ry(b) Rz(c), |b| < pi/2."""
    r = jnp.asarray(mat)
    b = jnp.arcsin(jnp.clip(r[..., 0, 2], -1.0, 1.0))
    a = jnp.arctan2(-r[..., 1, 2], r[..., 2, 2])
    c = jnp.arctan2(-r[..., 0, 1], r[..., 0, 0])
    return jnp.stack([a, b, c], axis=-1)


def fk_tcp(q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """TCP pose of arm configuration ``q`` (7,): (position (3,), rotation (3, 3)), world."""
    rot = jnp.eye(3, dtype=q.dtype)
    pos = jnp.zeros(3, dtype=q.dtype)
    for i in range(7):
        # modified DH: RotX(alpha) TransX(a) RotZ(theta) TransZ(d)
        ra = _rot_x(jnp.asarray(DH_ALPHA[i], q.dtype))
        pos = pos + rot @ jnp.array([DH_A[i], 0.0, 0.0], q.dtype)
        rot = rot @ ra @ _rot_z(q[i])
        pos = pos + rot[:, 2] * DH_D[i]
    pos = pos + rot[:, 2] * (FLANGE_D + scene.TCP_OFFSET)
    rot = rot @ _rot_z(jnp.asarray(HAND_YAW, q.dtype))
    return pos, rot


def pitcher_in_tcp(grasp_height: float | jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pitcher frame in the TCP frame for a grasp height in [0, 1]: (offset (3,), rot (3, 3)).

    The TCP holds the handle (``scene.HANDLE_OFFSET`` behind the outer wall) at height
    ``grasp_height * PITCHER_HEIGHT`` above the pitcher's inner bottom.
    """
    x = scene.PITCHER_INNER_RADIUS + scene.WALL_THICKNESS + scene.HANDLE_OFFSET
    z = grasp_height * scene.PITCHER_HEIGHT
    off = jnp.stack(
        [jnp.full_like(jnp.asarray(z, float), x), jnp.zeros_like(jnp.asarray(z, float)), z]
    )
    return off, jnp.asarray(PITCHER_MAT_IN_TCP)


def pitcher_pose_from_tilt(theta: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pitcher frame for tilt angles ``theta`` (...,) rad: (pos (..., 3), mat (..., 3, 3)).

    Rotation by theta about the world x axis through ``scene.POUR_EDGE_HOME``.
    """
    th = jnp.asarray(theta)
    flat = th.reshape(-1)
    rx = jax.vmap(_rot_x)(flat)
    edge = jnp.asarray(scene.POUR_EDGE_HOME, flat.dtype)
    home = jnp.asarray(scene.PITCHER_HOME_POS, flat.dtype)
    pos = edge + jnp.einsum("nij,j->ni", rx, home - edge)
    mat = jnp.einsum("nij,jk->nik", rx, jnp.asarray(scene.PITCHER_HOME_MAT, flat.dtype))
    return pos.reshape(*th.shape, 3), mat.reshape(*th.shape, 3, 3)


def tcp_from_pitcher(
    pos: jax.Array, mat: jax.Array, grasp_height: float | jax.Array
) -> tuple[jax.Array, jax.Array]:
    """TCP pose (position (..., 3), rotation (..., 3, 3)) that puts the pitcher frame at
    (pos (..., 3), mat (..., 3, 3)) for a scalar grasp height."""
    off, r_pt = pitcher_in_tcp(grasp_height)
    r_tcp = mat @ r_pt.T
    p_tcp = pos - jnp.einsum("...ij,j->...i", r_tcp, off)
    return p_tcp, r_tcp


def pose6_from_tcp(pos: jax.Array, mat: jax.Array) -> jax.Array:
    """(..., 3), (..., 3, 3) TCP pose -> (..., 6) command [position, Euler vs. home]."""
    delta = mat @ jnp.asarray(TCP_HOME_MAT).T
    return jnp.concatenate([pos, mat_to_euler(delta)], axis=-1)


def tcp_from_pose6(pose6: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """(..., 6) command -> TCP (position (..., 3), rotation (..., 3, 3))."""
    p = jnp.asarray(pose6)
    return p[..., :3], euler_to_mat(p[..., 3:]) @ jnp.asarray(TCP_HOME_MAT, p.dtype)


def tilt_to_pose6(theta: ArrayLike, grasp_height: float | jax.Array) -> jax.Array:
    """Tilt angles (...,) -> the equivalent 6-D TCP commands (..., 6) for a grasp height."""
    pos, mat = pitcher_pose_from_tilt(theta)
    return pose6_from_tcp(*tcp_from_pitcher(pos, mat, grasp_height))


def _pose_error(q, target_pos, target_mat):
    pos, rot = fk_tcp(q)
    # rotation error: 0.5 sum_i r_i x r*_i (-> axis * sin(angle) for small errors)
    rot_err = 0.5 * jnp.sum(jnp.cross(rot.T, target_mat.T), axis=0)
    return jnp.concatenate([target_pos - pos, rot_err])


def ik_solve(
    target_pos: jax.Array,
    target_mat: jax.Array,
    q_init: jax.Array,
    q_ref: jax.Array | None = None,
    n_iter: int = 20,
    damping: float = 1e-3,
    null_gain: float = 0.1,
) -> jax.Array:
    """Damped least squares IK for one TCP pose (3,), (3, 3) from ``q_init`` (7,) -> q (7,).

    ``q_ref`` (default ``q_init``) is the null-space attractor that fixes the redundant DoF.
    """
    q_ref = q_init if q_ref is None else q_ref
    lo = jnp.asarray(JOINT_LOWER + JOINT_MARGIN, q_init.dtype)
    hi = jnp.asarray(JOINT_UPPER - JOINT_MARGIN, q_init.dtype)
    eye6 = jnp.eye(6, dtype=q_init.dtype)
    eye7 = jnp.eye(7, dtype=q_init.dtype)

    def body(q, _):
        err = _pose_error(q, target_pos, target_mat)
        # d(err)/dq = -J (J: TCP twist Jacobian), so the Gauss-Newton step is +J^+ err
        jac = -jax.jacfwd(_pose_error)(q, target_pos, target_mat)
        jj = jac @ jac.T + (damping**2) * eye6
        jpinv = jac.T @ jnp.linalg.solve(jj, eye6)
        dq = jpinv @ err + (eye7 - jpinv @ jac) @ (null_gain * (q_ref - q))
        return jnp.clip(q + dq, lo, hi), None

    q, _ = jax.lax.scan(body, jnp.clip(q_init, lo, hi), None, length=n_iter)
    return q


def ik_trajectory(
    target_pos: jax.Array, target_mat: jax.Array, q_init: jax.Array, n_iter: int = 8
) -> jax.Array:
    """IK along a pose sequence (T, 3), (T, 3, 3) -> joint targets (T, 7).

    Step t starts from the solution of step t-1 (``q_init`` for t = 0) and is pulled towards
    it in the null space, so the redundant joint moves smoothly.
    """

    def step(q_prev, target):
        q = ik_solve(target[0], target[1], q_prev, n_iter=n_iter)
        return q, q

    _, qs = jax.lax.scan(step, q_init, (target_pos, target_mat))
    return qs


@jax.jit
def ik_home_batch(grasp_height: jax.Array) -> jax.Array:
    """Arm configurations (B, 7) holding the pitcher upright at home for grasp heights (B,).

    Starts from ``scene.HOME_QPOS`` (the solution for grasp height 0.5).
    """
    h = jnp.asarray(grasp_height)
    q0 = jnp.asarray(scene.HOME_QPOS, h.dtype)
    p_home = jnp.asarray(scene.PITCHER_HOME_POS, h.dtype)
    r_home = jnp.asarray(scene.PITCHER_HOME_MAT, h.dtype)

    def one(hi):
        p, r = tcp_from_pitcher(p_home, r_home, hi)
        return ik_solve(p, r, q0, n_iter=60)

    return jax.vmap(one)(h)
