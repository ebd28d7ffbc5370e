"""What the engines (``envs.mujoco_c``, ``envs.mjx_engine``) need of a pouring environment:
its models, physics settings and timing, not the environment itself, which builds them
(``PouringEnv.spec``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import mujoco

from envs.physics import PhysicsConfig


class PourSpec(NamedTuple):
    """The pours of one environment, as its engines see them."""

    #: the scene as compiled (MJX gets it); every ``model_for`` model shares its sizes
    model: mujoco.MjModel
    #: (grasp height, n_active or None) -> the MuJoCo C model of one environment (cached)
    model_for: Callable[[float, int | None], mujoco.MjModel]
    physics: PhysicsConfig
    impl: str | None  # MJX implementation (None, "jax", "warp")
    n_substeps: int  # physics steps per control period
    n_steps: int  # control steps of a pour, T
    nthread: int  # MuJoCo C threads

    @property
    def nq(self) -> int:
        """The length of ``qpos``."""
        return int(self.model.nq)
