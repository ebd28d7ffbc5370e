"""Particles of the pouring scene: where they start and where they end up.

* initial states: the packed lattice in the upright pitcher (``pitcher_lattice``), the full
  ``qpos`` of a pour's start (``initial_qpos``, ``reset``); parked particles sit where
  ``scene.park_positions`` puts them.
* counting: ``in_mug``, ``in_pitcher`` / ``in_pitcher_frame``, ``count_particles`` and
  ``spilled`` -- the rules of the task cost (``envs/pouring.py``): in the mug takes precedence,
  then in the pitcher, everything else active is spilled.

NumPy and JAX arrays alike where noted (``xp``); the MJCF itself is ``envs/scene.py``.
"""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from envs.scene import (
    HOME_QPOS,
    MUG_FLOOR_Z,
    MUG_INNER_RADIUS,
    MUG_POS,
    MUG_RIM_Z,
    N_ARM,
    PARTICLE_RADIUS,
    PITCHER_BODY_ID,
    PITCHER_HEIGHT,
    PITCHER_INNER_RADIUS,
    SPOUT_NOTCH_DEPTH,
    park_positions,
)

if TYPE_CHECKING:
    import jax
    from mujoco import mjx


# ======================================================================================
# initial states
# ======================================================================================
def cylinder_lattice(
    inner_radius: float, z_max: float, max_points: int | None = None
) -> np.ndarray:
    """Packed (HCP-like) lattice of particle centres in an upright cylinder whose inner
    bottom is at z = 0: hexagonal layers 1 % wider than touching, every centre at least
    1 mm from the wall, layer by layer from the bottom (inner points of a layer first) up to
    centres at z <= z_max."""
    r = PARTICLE_RADIUS
    s = 2.0 * r * 1.01
    dz = s * math.sqrt(2.0 / 3.0)
    rc = inner_radius - r - 0.001
    pts = []
    layer = 0
    while (z := r + 0.0005 + layer * dz) <= z_max:
        shift = (0.0, 0.0) if layer % 2 == 0 else (s / 2, s / (2 * math.sqrt(3.0)))
        layer_pts = []
        n = int(inner_radius / s) + 2
        for j in range(-n, n + 1):
            for i in range(-2 * n, 2 * n + 1):
                x = (i + 0.5 * j) * s + shift[0]
                y = j * s * math.sqrt(3.0) / 2 + shift[1]
                if x * x + y * y <= rc * rc:
                    layer_pts.append((x, y, z))
        layer_pts.sort(key=lambda p: (round(p[0] ** 2 + p[1] ** 2, 9), p[1], p[0]))
        pts += layer_pts
        layer += 1
    out = np.asarray(pts).reshape(-1, 3)
    return out if max_points is None else out[:max_points]


def pitcher_lattice(max_points: int | None = None) -> np.ndarray:
    """Lattice inside the upright pitcher (pitcher frame), centres below the spout notch."""
    return cylinder_lattice(PITCHER_INNER_RADIUS, PITCHER_HEIGHT - SPOUT_NOTCH_DEPTH, max_points)


def _arm_kinematics(model: mujoco.MjModel, arm_qpos) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:N_ARM] = HOME_QPOS if arm_qpos is None else arm_qpos
    mujoco.mj_kinematics(model, data)
    return data


def initial_particle_positions(
    n_active: int, model: mujoco.MjModel, arm_qpos: np.ndarray | None = None
) -> np.ndarray:
    """(n_particles, 3) world positions: the first ``n_active`` in a packed lattice inside
    the pitcher (arm at ``arm_qpos``, default HOME_QPOS), the rest parked on the floor.

    These are also the particles' qpos values (qpos of a particle = its world position).
    """
    n_particles = (model.nq - N_ARM) // 3
    if not 0 <= n_active <= n_particles:
        raise ValueError(f"n_active must lie in [0, {n_particles}], got {n_active}")
    lattice = pitcher_lattice()
    if n_active > len(lattice):
        raise ValueError(f"the pitcher lattice holds {len(lattice)} particles, got {n_active}")
    data = _arm_kinematics(model, arm_qpos)
    pos = data.xpos[PITCHER_BODY_ID]
    mat = data.xmat[PITCHER_BODY_ID].reshape(3, 3)
    out = park_positions(n_particles)
    out[:n_active] = lattice[:n_active] @ mat.T + pos
    return out


def initial_qpos(
    n_active: int, model: mujoco.MjModel, arm_qpos: np.ndarray | None = None
) -> np.ndarray:
    """Full qpos: arm at ``arm_qpos`` (default HOME_QPOS) and particles as above."""
    arm = HOME_QPOS if arm_qpos is None else np.asarray(arm_qpos)
    parts = initial_particle_positions(n_active, model, arm)
    return np.concatenate([arm, parts.ravel()])


def reset(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    n_active: int,
    arm_qpos: np.ndarray | None = None,
) -> None:
    """Reset ``data``: arm at rest at ``arm_qpos`` with ctrl = arm_qpos, particles placed."""
    mujoco.mj_resetData(model, data)
    arm = HOME_QPOS if arm_qpos is None else np.asarray(arm_qpos)
    data.qpos[:] = initial_qpos(n_active, model, arm)
    data.ctrl[:N_ARM] = arm
    mujoco.mj_forward(model, data)


def particle_positions(qpos: np.ndarray | jax.Array) -> np.ndarray | jax.Array:
    """(n_particles, 3) particle world positions from a qpos vector (numpy or jax)."""
    return qpos[N_ARM:].reshape(-1, 3)


# ======================================================================================
# predicates (numpy or jax arrays; positions (..., 3))
# ======================================================================================
def in_mug(positions: np.ndarray | jax.Array) -> np.ndarray | jax.Array:
    """(...,) True where a particle centre (..., 3) is inside the mug (radially within the
    inner wall, between the mug's floor and its rim)."""
    dx = positions[..., 0] - MUG_POS[0]
    dy = positions[..., 1] - MUG_POS[1]
    z = positions[..., 2]
    return (dx * dx + dy * dy < MUG_INNER_RADIUS**2) & (z > MUG_FLOOR_Z) & (z < MUG_RIM_Z)


def in_pitcher_frame(
    positions: np.ndarray | jax.Array,
    pitcher_pos: np.ndarray | jax.Array,
    pitcher_mat: np.ndarray | jax.Array,
) -> np.ndarray | jax.Array:
    """True where a particle centre is inside the pitcher whose frame (origin = centre of the
    inner bottom, z = axis) has world position ``pitcher_pos`` and rotation ``pitcher_mat``.

    positions (..., 3), pitcher_pos (3,), pitcher_mat (3, 3) or (9,) -> (...,) bool.
    """
    local = (positions - pitcher_pos) @ pitcher_mat.reshape(3, 3)
    rho2 = local[..., 0] ** 2 + local[..., 1] ** 2
    z = local[..., 2]
    return (rho2 < PITCHER_INNER_RADIUS**2) & (z > 0.0) & (z < PITCHER_HEIGHT)


def pitcher_pose(
    data: mujoco.MjData | mjx.Data, body_id: int = PITCHER_BODY_ID
) -> tuple[np.ndarray | jax.Array, np.ndarray | jax.Array]:
    """(position (3,), rotation (3, 3)) of the pitcher frame from ``data.xpos/xmat``.

    Works with ``mujoco.MjData`` and ``mjx.Data`` (xmat (nbody, 9) or (nbody, 3, 3)).
    """
    return data.xpos[body_id], data.xmat[body_id].reshape(3, 3)


def in_pitcher(
    positions: np.ndarray | jax.Array,
    data: mujoco.MjData | mjx.Data,
    body_id: int = PITCHER_BODY_ID,
) -> np.ndarray | jax.Array:
    """(...,) True where a particle centre (..., 3) is inside the pitcher; pitcher pose from
    ``data``."""
    pos, mat = pitcher_pose(data, body_id)
    return in_pitcher_frame(positions, pos, mat)


def count_particles(
    positions: np.ndarray | jax.Array,
    data: mujoco.MjData | mjx.Data,
    n_active: int,
    body_id: int = PITCHER_BODY_ID,
) -> tuple[np.integer | jax.Array, np.integer | jax.Array, np.integer | jax.Array]:
    """(n_mug, n_pitcher, n_spilled) among the first ``n_active`` particles.

    A particle counts in the mug if ``in_mug``, else in the pitcher if ``in_pitcher``, else
    as spilled (including particles in flight), so the three always add to ``n_active``.
    """
    active = positions[:n_active]
    mug = in_mug(active)
    pitcher = in_pitcher(active, data, body_id) & ~mug
    n_mug = mug.sum()
    n_pitcher = pitcher.sum()
    return n_mug, n_pitcher, n_active - n_mug - n_pitcher


def spilled(
    positions: np.ndarray | jax.Array,
    data: mujoco.MjData | mjx.Data,
    n_active: int,
    body_id: int = PITCHER_BODY_ID,
) -> np.ndarray | jax.Array:
    """(n,) True for active particles (positions (n, 3)) neither in the mug nor in the pitcher
    (False when parked)."""
    n = positions.shape[0]
    active = np.arange(n) < n_active
    return active & ~in_mug(positions) & ~in_pitcher(positions, data, body_id)


def _array_module(a) -> object:
    """``jax.numpy`` for a JAX array (or tracer), else NumPy; JAX is not imported for NumPy
    input (MuJoCo C pours, e.g. on a Ray worker, run without it)."""
    jax = sys.modules.get("jax")
    if jax is not None and isinstance(a, jax.Array):
        import jax.numpy as jnp

        return jnp
    return np


def count_masked(
    positions: np.ndarray | jax.Array,
    pitcher_pos: np.ndarray | jax.Array,
    pitcher_mat: np.ndarray | jax.Array,
    n_active: int | np.ndarray | jax.Array,
) -> tuple[np.integer | jax.Array, np.integer | jax.Array, np.integer | jax.Array]:
    """(n_mug, n_pitcher, n_spilled) of the first ``n_active`` particles (traceable in JAX).

    positions (n, 3); pitcher pose (3,), (3, 3). Same rules as ``count_particles``.
    """
    xp = _array_module(positions)
    active = xp.arange(positions.shape[0]) < n_active
    mug = in_mug(positions) & active
    pit = in_pitcher_frame(positions, pitcher_pos, pitcher_mat) & active & ~mug
    n_mug = mug.sum()
    n_pit = pit.sum()
    return n_mug, n_pit, n_active - n_mug - n_pit
