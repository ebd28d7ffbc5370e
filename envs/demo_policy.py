"""What both demonstrators share (``envs.demonstrator``: MuJoCo C;
``envs.batched_demonstrator``: JAX over MJX): the per-demonstration variability, the phases,
the observation rules, the start of a batch and the result. The policy itself is stated in
``envs.demonstrator``'s module docstring."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from envs import scene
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
