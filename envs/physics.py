"""One physics configuration of the pouring scene, as MuJoCo Playground's ``default_config()``.

A :class:`PhysicsConfig` holds everything that decides how a pour is simulated: the MuJoCo
``<option>`` solver settings and ``<flag>`` settings, the particles' drag, the MJX (JAX
implementation) collision caps and the MuJoCo Warp buffer sizes. ``default_config(preset)``
gives the shipped presets; ``config.replace(...)`` changes single fields.
``PouringEnv(..., physics=config)`` uses it.

Presets (``PRESETS``; ``benchmarks/physics_variants.py`` measures their counts against the
default physics, envs/SCENE.md "Cheaper physics"):
    * ``"default"``: Newton, 20 iterations, 10 line-search steps, 2 ms -- the physics the
      shipped databases were recorded with.
    * ``"fast"``: CG, 4 / 4 iterations, 2 ms.
    * ``"faster"``: CG, 4 / 4 iterations, 4 ms steps.

Contact buffers. MuJoCo C grows its contact list as needed; MJX and MuJoCo Warp need fixed
sizes. Over the 24 evenly spaced database pours of each task (``benchmarks/profile_pours.py``,
``benchmarks/results/profile_{1d,2d}_cpu.json``) MuJoCo C saw at most 398 contacts and 398
constraint rows per world with 100 particles (nearly all condim-1 particle contacts, one row
each). MuJoCo Warp's buffers are sized from that peak with a 25 % margin and scaled with the
particle count above 100; an overflow is never silent: ``PouringEnv.rollout`` raises
RuntimeError naming the buffer (MuJoCo Warp's overflow flags, read after every episode).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco

#: MJX (JAX implementation) caps for 100 particles. From MuJoCo C pours of a full pitcher
#: (2107 states, envs/SCENE.md "MJX contact caps"): at most 395 penetrating condim-1 contacts
#: (309 particle-particle + 112 particle-container) and 45 condim-3 ones (table; <= 1 per
#: particle), and at most 831 particle-container pairs whose bounding spheres overlap (the
#: worst-ranked penetrating pair of MJX's bounding-sphere pre-selection was number 705).
#: Caps: every overlapping pair is checked (1000 > 831), and 500 > 395 contacts are kept.
#: Without caps MJX would evaluate 8850 pairs and carry ~9450 constraint rows per step.
MJX_GEOM_PAIRS = 1000
MJX_CONTACT_POINTS = 500
#: peak contacts and constraint rows per world over the database pours (MuJoCo C, 100
#: particles; benchmarks/results/profile_{1d,2d}_cpu.json: ncon 390 / 396, nefc 398 / 396)
PEAK_CONTACTS = 398
PEAK_ROWS = 398
BUFFER_MARGIN = 1.25
REFERENCE_PARTICLES = 100  # the scene size the caps and peaks were measured for

#: MuJoCo Warp's CUDA graph modes (warp.JaxCallableGraphMode), None for MJX's default
WARP_GRAPH_MODES = (None, "NONE", "JAX", "WARP", "WARP_STAGED", "WARP_STAGED_EX")
#: MuJoCo Warp's broad phases (its BroadphaseType), None for its own choice (all pairs, NXN,
#: below 250,000 candidate pairs; this scene has 8,850 among its 164 geoms)
WARP_BROADPHASES = (None, "NXN", "SAP_TILE", "SAP_SEGMENTED")

#: MuJoCo's ``<option><flag>`` attributes, each "enable" or "disable": the lower-case names of
#: mjtDisableBit and mjtEnableBit
MUJOCO_FLAGS = tuple(
    name[len(prefix) :].lower()
    for enum, prefix in ((mujoco.mjtDisableBit, "mjDSBL_"), (mujoco.mjtEnableBit, "mjENBL_"))
    for name in enum.__members__
    if name.startswith(prefix)
)

PRESETS: dict[str, dict] = {
    "default": {},  # Newton, 20 iterations, 10 line search, 2 ms
    "fast": {"solver": "CG", "iterations": 4, "ls_iterations": 4},
    "faster": {"solver": "CG", "iterations": 4, "ls_iterations": 4, "timestep": 0.004},
}


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """How the pouring scene is simulated (frozen; ``replace`` returns a changed copy).

    Attributes:
        solver, iterations, ls_iterations, timestep, tolerance: MuJoCo ``<option>`` values.
        particle_damping: viscous drag (N s/m) on the particles' slide joints.
        mjx_geom_pairs, mjx_contact_points: MJX custom numerics ``max_geom_pairs`` /
            ``max_contact_points`` (None: no cap); MuJoCo C and MuJoCo Warp ignore them.
        warp_contacts_per_world, warp_rows_per_world: MuJoCo Warp's ``naconmax`` (times the
            batch) and ``njmax``.
        warp_graph_mode: MuJoCo Warp's CUDA graph capture (``mjx.put_model(graph_mode=...)``:
            ``"NONE"``, ``"JAX"``, ``"WARP"``, ``"WARP_STAGED"``, ``"WARP_STAGED_EX"``; None:
            MJX's default, WARP on a GPU and JAX on the CPU).
        warp_broadphase: MuJoCo Warp's broad phase (``"NXN"``: all pairs, ``"SAP_TILE"``,
            ``"SAP_SEGMENTED"``: sweep and prune; None: MuJoCo Warp's choice).
        support_condim: contact dimensionality of the table and the floor (3: with friction;
            1: frictionless, which puts their contacts in MJX's capped condim-1 group).
        mujoco_flags: MuJoCo ``<flag>`` settings as ``(name, "enable" | "disable")`` pairs,
            e.g. ``(("island", "disable"),)``; names from ``MUJOCO_FLAGS``. MuJoCo C applies
            them all; MJX and MuJoCo Warp read the ones they implement. The midphase is the
            exception: it reaches only the MuJoCo C models ``PouringEnv`` steps, where it is
            off unless ``("midphase", "enable")`` is given (the same pours, cheaper:
            envs/SCENE.md, "Midphase off").
        freeze_parked: MuJoCo C only: the particles a pour leaves parked (beyond its
            ``n_active``) collide with nothing and have their gravity compensated, so they stay
            at their parking places exactly and cost no contacts (each parked ball otherwise
            rests on the floor with a frictional contact of 4 rows). A model per particle
            count; MJX and MuJoCo Warp, one model for the whole batch, ignore it.
        one_rollout_per_pour: MuJoCo C only: an open-loop pour is stepped by one
            ``mujoco.rollout`` call over all its physics steps (its servo schedule is known in
            advance) instead of one call per control period. The solver's warm start then
            carries over from one control period to the next, and MuJoCo's sleeping (the
            ``sleep`` flag), which needs an ``MjData`` to step one environment without a
            break, can engage (each pour on an ``MjData`` reset before it, so that it never
            inherits another pour's sleeping trees). The demonstrator's closed loop always
            steps per period.
        sleep_tolerance: MuJoCo's ``<option sleep_tolerance>`` with the ``sleep`` flag on (the
            velocity below which a tree may fall asleep); None: MuJoCo's default (1e-3).
    """

    solver: str = "Newton"
    iterations: int = 20
    ls_iterations: int = 10
    timestep: float = 0.002
    tolerance: float = 1e-8
    #: time constant m / c = 84 ms, terminal speed 0.82 m/s: without it the frictionless
    #: balls slide down the tilted wall, leave the pitcher's edge at ~1 m/s and overshoot the
    #: mug (8.4 cm across, 5.9 cm below the edge); with it they drop in like a viscous liquid
    particle_damping: float = 0.05
    mjx_geom_pairs: int | None = MJX_GEOM_PAIRS
    mjx_contact_points: int | None = MJX_CONTACT_POINTS
    warp_contacts_per_world: int = math.ceil(PEAK_CONTACTS * BUFFER_MARGIN)
    warp_rows_per_world: int = math.ceil(PEAK_ROWS * BUFFER_MARGIN)
    warp_graph_mode: str | None = None
    warp_broadphase: str | None = None
    support_condim: int = 3
    mujoco_flags: tuple[tuple[str, str], ...] = ()
    freeze_parked: bool = False
    one_rollout_per_pour: bool = False
    sleep_tolerance: float | None = None

    def __post_init__(self):
        if self.support_condim not in (1, 3):
            raise ValueError(f"support_condim must be 1 or 3, got {self.support_condim}")
        flags = tuple((str(k), str(v)) for k, v in self.mujoco_flags)
        object.__setattr__(self, "mujoco_flags", flags)  # hashable, whatever was passed
        bad = [k for k, v in flags if k not in MUJOCO_FLAGS or v not in ("enable", "disable")]
        if bad or len({k for k, _ in flags}) < len(flags):
            raise ValueError(
                f"mujoco_flags must be distinct (name, 'enable' | 'disable') pairs with names "
                f"from {MUJOCO_FLAGS}; bad or repeated: {bad or [k for k, _ in flags]}"
            )
        if self.sleep_tolerance is not None and not self.sleep_tolerance > 0:
            raise ValueError(f"sleep_tolerance must be > 0 or None, got {self.sleep_tolerance}")
        if self.solver not in ("Newton", "CG"):
            raise ValueError(f"solver must be 'Newton' or 'CG', got {self.solver!r}")
        for name in ("iterations", "ls_iterations", "warp_contacts_per_world"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if int(self.warp_rows_per_world) < 1:
            raise ValueError(f"warp_rows_per_world must be >= 1, got {self.warp_rows_per_world}")
        if self.warp_graph_mode not in WARP_GRAPH_MODES:
            raise ValueError(
                f"warp_graph_mode must be one of {WARP_GRAPH_MODES}, got {self.warp_graph_mode!r}"
            )
        if self.warp_broadphase not in WARP_BROADPHASES:
            raise ValueError(
                f"warp_broadphase must be one of {WARP_BROADPHASES}, got {self.warp_broadphase!r}"
            )
        if not (self.timestep > 0 and self.tolerance >= 0 and self.particle_damping >= 0):
            raise ValueError("timestep must be > 0, tolerance and particle_damping >= 0")

    @property
    def midphase(self) -> bool:
        """Whether MuJoCo C steps with its midphase: only where ``mujoco_flags`` has
        ``("midphase", "enable")`` (envs/SCENE.md, "Midphase off")."""
        return dict(self.mujoco_flags).get("midphase") == "enable"

    def replace(self, **changes) -> PhysicsConfig:
        """A copy with ``changes`` (field names; unknown ones raise TypeError)."""
        return dataclasses.replace(self, **changes)

    def scene_options(self, mjx_caps: bool) -> dict:
        """``scene.build_scene_xml`` keywords; the MJX caps only where ``mjx_caps``."""
        out = {
            "solver": self.solver,
            "iterations": int(self.iterations),
            "ls_iterations": int(self.ls_iterations),
            "timestep": float(self.timestep),
            "tolerance": float(self.tolerance),
            "particle_damping": float(self.particle_damping),
            # the midphase only on the MuJoCo C models (PouringEnv.model_for): MuJoCo Warp
            # refuses the flag, MJX has no midphase, and the MJCF stays the databases'
            "flags": {k: v for k, v in self.mujoco_flags if k != "midphase"},
            "support_condim": int(self.support_condim),
            "sleep_tolerance": self.sleep_tolerance,
        }
        if mjx_caps:
            out["max_geom_pairs"] = self.mjx_geom_pairs
            out["max_contact_points"] = self.mjx_contact_points
        return out

    def warp_sizes(self, batch: int) -> dict[str, int]:
        """``mjx.make_data`` sizes for MuJoCo Warp and ``batch`` worlds: ``naconmax`` (one
        contact buffer shared by the worlds) and ``njmax`` (rows per world)."""
        return {
            "naconmax": int(batch) * int(self.warp_contacts_per_world),
            "njmax": int(self.warp_rows_per_world),
        }


def default_config(
    preset: str = "default", n_particles: int = REFERENCE_PARTICLES
) -> PhysicsConfig:
    """The physics of ``preset`` (one of ``PRESETS``) for a scene of ``n_particles``: the
    collision caps and buffers scale in proportion above 100 particles (pairs and contacts grow
    about linearly with the particle count; smaller scenes keep them)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown physics preset {preset!r}; known: {sorted(PRESETS)}")
    scale = max(1.0, n_particles / REFERENCE_PARTICLES)
    return PhysicsConfig(
        **PRESETS[preset],
        mjx_geom_pairs=math.ceil(MJX_GEOM_PAIRS * scale),
        mjx_contact_points=math.ceil(MJX_CONTACT_POINTS * scale),
        warp_contacts_per_world=math.ceil(PEAK_CONTACTS * BUFFER_MARGIN * scale),
        warp_rows_per_world=math.ceil(PEAK_ROWS * BUFFER_MARGIN * scale),
    )
