"""MuJoCo / MJX scene for the simulated pouring task (Kulak et al., RA-L 2021, Sec. V-A).

The scene is one MJCF string (``build_scene_xml``), so ``mujoco.MjModel.from_xml_string``
needs no files and no asset directory. It holds

* a Franka Emika Panda (``envs/panda.xml``, primitive geoms, real kinematic chain) whose
  hand rigidly holds a pitcher (body ``pitcher``, a child of ``hand``);
* a table (top at z = 0, the robot base stands on it at the world origin), a floor plane
  0.75 m below it, and a mug fixed on the table;
* ``n_particles`` spherical "liquid" particles, each its own body with three slide joints
  (x, y, z; no rotation), so ``nq = nv = 7 + 3 * n_particles``.

World frame: x points away from the robot, z up. The pitcher pours towards -y into the mug.

The choices behind every size, solver setting and collision rule, and what they were checked
against, are in envs/SCENE.md ("Choices and why"); the particles' start and counting rules are
in ``envs/particles.py``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

ENVS_DIR = Path(__file__).resolve().parent
PANDA_XML = ENVS_DIR / "panda.xml"

N_ARM = 7
ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
PITCHER_BODY = "pitcher"
#: body id of the pitcher (world, link0..link7, hand, pitcher); checked by the tests.
PITCHER_BODY_ID = 10

# --- particles -------------------------------------------------------------------------
PARTICLE_RADIUS = 0.01
PARTICLE_DENSITY = 1000.0

# --- table and floor -------------------------------------------------------------------
TABLE_TOP_Z = 0.0
TABLE_CENTER = (0.35, 0.0)
TABLE_HALF_SIZE = (0.65, 0.6, 0.025)
FLOOR_Z = -0.75

# --- containers ------------------------------------------------------------------------
WALL_THICKNESS = 0.008
N_WALL_SEGMENTS = 16

MUG_POS = (0.55, -0.08)  # (x, y) of the mug axis on the table
MUG_INNER_RADIUS = 0.042
MUG_BOTTOM_THICKNESS = 0.008
MUG_INNER_HEIGHT = 0.060
MUG_FLOOR_Z = TABLE_TOP_Z + MUG_BOTTOM_THICKNESS  # top of the mug's bottom plate
MUG_RIM_Z = MUG_FLOOR_Z + MUG_INNER_HEIGHT

PITCHER_INNER_RADIUS = 0.055
PITCHER_HEIGHT = 0.115  # rim above the inner bottom (pitcher frame origin)
SPOUT_NOTCH_DEPTH = 0.02
SPOUT_LENGTH = 0.025
SPOUT_TILT = math.radians(15.0)
SPOUT_SIDE_HEIGHT = 0.015
SPOUT_LEDGE = 0.002  # how far the spout plate reaches inside the pitcher's inner wall
HANDLE_OFFSET = 0.03  # handle bar behind the pitcher's outer wall (on its -x side)
HANDLE_HALF_THICKNESS = 0.006
#: pitcher frame -> hand frame (pi about the hand's x axis): pitcher x (spout) = hand x,
#: pitcher y = -hand y, pitcher z (up) = -hand z. The hand points down onto the handle.
PITCHER_QUAT_IN_HAND = (0.0, 1.0, 0.0, 0.0)
TCP_OFFSET = 0.1034  # hand origin -> point between the fingertips, along hand z

# --- parking ---------------------------------------------------------------------------
PARK_ORIGIN = (-1.0, -0.225)
PARK_SPACING = 0.05
PARK_COLUMNS = 10


def _notch_segments() -> tuple[int, ...]:
    """Indices of the wall segments facing the spout (+x, angle 0)."""
    return (N_WALL_SEGMENTS - 1, 0, 1)


def _spout_half_width() -> float:
    """Half width (along x) of the notch opening at the inner wall radius."""
    seg = 2.0 * math.pi / N_WALL_SEGMENTS
    edge = 1.5 * seg  # angle of the first full-height segment's edge
    return PITCHER_INNER_RADIUS * math.sin(edge)


def _spout_geometry() -> dict[str, float]:
    """Spout plate in the pitcher frame (spout along +x): start x, length, lip position."""
    notch_z = PITCHER_HEIGHT - SPOUT_NOTCH_DEPTH
    # The plate starts SPOUT_LEDGE inside the central notch segment's inner face. A deeper
    # start (e.g. at the notch corners, 9 mm in) leaves a ledge that traps a ball rolling
    # along the spout-side wall once tilted past ~90 deg (a ledge h holds a ball of radius r
    # at 135 deg when h > 0.29 r); the 2 mm ledge does not, and the gaps it leaves at the
    # notch's corner segments (< 9 mm) are far narrower than a ball.
    x0 = PITCHER_INNER_RADIUS - SPOUT_LEDGE
    length = (PITCHER_INNER_RADIUS + WALL_THICKNESS - x0) + SPOUT_LENGTH
    c, s = math.cos(SPOUT_TILT), math.sin(SPOUT_TILT)
    return {
        "notch_z": notch_z,
        "x0": x0,
        "length": length,
        "lip_x": x0 + length * c,
        "lip_z": notch_z + length * s,
    }


#: the pouring edge (outer end of the spout plate, top surface) in the pitcher frame.
POUR_EDGE_IN_PITCHER = (_spout_geometry()["lip_x"], 0.0, _spout_geometry()["lip_z"])

# --- home pose -------------------------------------------------------------------------
#: yaw of the upright pitcher at HOME: its spout (local +x) points along world -y, towards
#: the mug; tilting about the pouring edge (a line parallel to world x) pours into the mug.
PITCHER_HOME_YAW = -math.pi / 2
PITCHER_HOME_MAT = np.array(
    [
        [math.cos(PITCHER_HOME_YAW), -math.sin(PITCHER_HOME_YAW), 0.0],
        [math.sin(PITCHER_HOME_YAW), math.cos(PITCHER_HOME_YAW), 0.0],
        [0.0, 0.0, 1.0],
    ]
).round(15)
#: where the pouring edge is at HOME: 1.2 cm inside the mug's inner rim (on the pitcher's
#: side), at the height that leaves 1.5 cm between the upright pitcher's outer bottom and
#: the table (the edge is then 5.9 cm above the mug's rim).
PITCHER_HOME_CLEARANCE = 0.015
POUR_EDGE_INSET = 0.012
_spout_world = PITCHER_HOME_MAT[:, 0]
POUR_EDGE_HOME = (
    MUG_POS[0] - (MUG_INNER_RADIUS - POUR_EDGE_INSET) * _spout_world[0],
    MUG_POS[1] - (MUG_INNER_RADIUS - POUR_EDGE_INSET) * _spout_world[1],
    TABLE_TOP_Z + PITCHER_HOME_CLEARANCE + WALL_THICKNESS + POUR_EDGE_IN_PITCHER[2],
)
PITCHER_HOME_POS = tuple(
    float(v) for v in np.asarray(POUR_EDGE_HOME) - PITCHER_HOME_MAT @ POUR_EDGE_IN_PITCHER
)
#: joint configuration placing the pitcher at PITCHER_HOME_POS / PITCHER_HOME_MAT for the default
#: grasp_height 0.5 (other grasp heights: ``kinematics.ik_home_batch``).
HOME_QPOS = np.array(
    [
        0.23177216573860518,
        0.4527499640738879,
        0.0,
        -2.160963479851702,
        0.0,
        2.6137134439255902,
        2.5879666210111227,
    ]
)


# ======================================================================================
# MJCF assembly
# ======================================================================================
def _f(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


def _ring_walls(
    prefix: str,
    inner_radius: float,
    z0: float,
    height: float,
    cls: str,
    notch: tuple[int, ...] = (),
    notch_depth: float = 0.0,
) -> list[str]:
    """Box wall segments of an open cylinder, axis = local z, walls from z0 to z0+height."""
    t = WALL_THICKNESS
    half_tan = (inner_radius + t) * math.tan(math.pi / N_WALL_SEGMENTS)
    geoms = []
    for k in range(N_WALL_SEGMENTS):
        phi = 2.0 * math.pi * k / N_WALL_SEGMENTS
        h = height - (notch_depth if k in notch else 0.0)
        rc = inner_radius + t / 2
        geoms.append(
            f'<geom name="{prefix}_wall{k}" class="{cls}" type="box" '
            f'size="{_f(t / 2, half_tan, h / 2)}" '
            f'pos="{_f(rc * math.cos(phi), rc * math.sin(phi), z0 + h / 2)}" '
            f'euler="0 0 {phi:.9g}"/>'
        )
    return geoms


def _mug_xml() -> str:
    t = WALL_THICKNESS
    r_out = MUG_INNER_RADIUS + t
    geoms = [
        f'<geom name="mug_bottom" class="container" type="box" '
        f'size="{_f(r_out, r_out, MUG_BOTTOM_THICKNESS / 2)}" '
        f'pos="0 0 {MUG_BOTTOM_THICKNESS / 2:.6g}"/>'
    ]
    geoms += _ring_walls(
        "mug", MUG_INNER_RADIUS, MUG_BOTTOM_THICKNESS, MUG_INNER_HEIGHT, "container"
    )
    body = "\n      ".join(geoms)
    return (
        f'<body name="mug" pos="{_f(MUG_POS[0], MUG_POS[1], TABLE_TOP_Z)}">\n      {body}\n'
        f'      <site name="mug_center" pos="0 0 {MUG_BOTTOM_THICKNESS:.6g}" size="0.005" '
        f'group="3"/>\n    </body>'
    )


def _pitcher_xml(grasp_height: float) -> str:
    t = WALL_THICKNESS
    r_out = PITCHER_INNER_RADIUS + t
    sp = _spout_geometry()
    w = _spout_half_width()
    c, s = math.cos(SPOUT_TILT), math.sin(SPOUT_TILT)
    # mid-point of the spout plate's top surface; plate normal n in the (x, z) plane
    mid_x = sp["x0"] + 0.5 * sp["length"] * c
    mid_z = sp["notch_z"] + 0.5 * sp["length"] * s
    n = (-s, c)
    plate_c = (mid_x - n[0] * t / 2, mid_z - n[1] * t / 2)
    side_c = (mid_x + n[0] * SPOUT_SIDE_HEIGHT / 2, mid_z + n[1] * SPOUT_SIDE_HEIGHT / 2)
    tilt = f"0 {-SPOUT_TILT:.9g} 0"  # the plate rises towards +x
    half_len = sp["length"] / 2
    x_handle = -(r_out + HANDLE_OFFSET)
    geoms = [
        f'<geom name="pitcher_bottom" class="container" type="box" '
        f'size="{_f(r_out, r_out, t / 2)}" pos="0 0 {-t / 2:.6g}"/>'
    ]
    geoms += _ring_walls(
        "pitcher",
        PITCHER_INNER_RADIUS,
        0.0,
        PITCHER_HEIGHT,
        "container",
        notch=_notch_segments(),
        notch_depth=SPOUT_NOTCH_DEPTH,
    )
    geoms += [
        f'<geom name="spout_plate" class="container" type="box" '
        f'size="{_f(half_len, w + t, t / 2)}" pos="{_f(plate_c[0], 0, plate_c[1])}" '
        f'euler="{tilt}"/>',
        f'<geom name="spout_side_left" class="container" type="box" '
        f'size="{_f(half_len, t / 2, SPOUT_SIDE_HEIGHT / 2)}" '
        f'pos="{_f(side_c[0], w + t / 2, side_c[1])}" euler="{tilt}"/>',
        f'<geom name="spout_side_right" class="container" type="box" '
        f'size="{_f(half_len, t / 2, SPOUT_SIDE_HEIGHT / 2)}" '
        f'pos="{_f(side_c[0], -(w + t / 2), side_c[1])}" euler="{tilt}"/>',
        # handle (visual only, collides with nothing)
        f'<geom name="pitcher_handle" type="box" contype="0" conaffinity="0" density="0" '
        f'rgba="0.3 0.3 0.35 1" size="{_f(HANDLE_HALF_THICKNESS, 0.012, PITCHER_HEIGHT / 2)}" '
        f'pos="{_f(x_handle, 0, PITCHER_HEIGHT / 2)}"/>',
    ]
    for k, zc in enumerate((0.015, PITCHER_HEIGHT - 0.015)):
        geoms.append(
            f'<geom name="pitcher_handle_arm{k}" type="box" contype="0" conaffinity="0" '
            f'density="0" rgba="0.3 0.3 0.35 1" size="{_f(HANDLE_OFFSET / 2, 0.01, 0.006)}" '
            f'pos="{_f(-(r_out + HANDLE_OFFSET / 2), 0, zc)}"/>'
        )
    # The TCP holds the handle at height grasp_height * PITCHER_HEIGHT: the grasp point
    # (x_handle, 0, h) of the pitcher frame lies at the TCP (0, 0, TCP_OFFSET) of the hand.
    h = grasp_height * PITCHER_HEIGHT
    pos = (-x_handle, 0.0, TCP_OFFSET + h)
    body = "\n          ".join(geoms)
    return (
        f'<body name="{PITCHER_BODY}" pos="{_f(*pos)}" quat="{_f(*PITCHER_QUAT_IN_HAND)}" '
        f'gravcomp="GRAVCOMP">\n          {body}\n'
        f'          <site name="pour_edge" pos="{_f(*POUR_EDGE_IN_PITCHER)}" size="0.004" '
        f'group="3"/>\n'
        f'          <site name="pitcher_frame" pos="0 0 0" size="0.004" group="3"/>\n'
        f"        </body>"
    )


def pitcher_body_pos(grasp_height: float) -> np.ndarray:
    """``model.body_pos`` of the pitcher (in the hand frame) for a grasp height (3,)."""
    x = PITCHER_INNER_RADIUS + WALL_THICKNESS + HANDLE_OFFSET
    return np.array([x, 0.0, TCP_OFFSET + grasp_height * PITCHER_HEIGHT])


def park_positions(n_particles: int) -> np.ndarray:
    """(n_particles, 3) parking places: a grid on the floor behind the robot."""
    i = np.arange(n_particles)
    x = PARK_ORIGIN[0] - PARK_SPACING * (i // PARK_COLUMNS)
    y = PARK_ORIGIN[1] + PARK_SPACING * (i % PARK_COLUMNS)
    z = np.full(n_particles, FLOOR_Z + PARTICLE_RADIUS)
    return np.stack([x, y, z], axis=1)


def _particles_xml(n_particles: int) -> str:
    park = park_positions(n_particles)
    out = []
    for i, p in enumerate(park):
        out.append(
            f'<body name="particle{i}" pos="{_f(*p)}">'
            f'<joint name="particle{i}_x" class="particle" axis="1 0 0" ref="{p[0]:.6g}"/>'
            f'<joint name="particle{i}_y" class="particle" axis="0 1 0" ref="{p[1]:.6g}"/>'
            f'<joint name="particle{i}_z" class="particle" axis="0 0 1" ref="{p[2]:.6g}"/>'
            f'<geom name="particle{i}" class="particle"/></body>'
        )
    return "\n    ".join(out)


def build_scene_xml(
    n_particles: int = 100,
    grasp_height: float = 0.5,
    *,
    timestep: float = 0.002,
    solver: str = "Newton",
    iterations: int = 20,
    ls_iterations: int = 10,
    tolerance: float = 1e-8,
    integrator: str = "implicitfast",
    gravcomp: bool = True,
    max_contact_points: int | None = None,
    max_geom_pairs: int | None = None,
    memory: str = "32M",
    particle_damping: float = 0.0,
    flags: dict[str, str] | None = None,
    support_condim: int = 3,
    sleep_tolerance: float | None = None,
) -> str:
    """MJCF string of the pouring scene.

    Args:
      n_particles: number of particle bodies (active + parked); fixes nq = nv = 7 + 3 n.
      grasp_height: in [0, 1], where along its height the hand holds the pitcher (0: at the
        inner bottom, 1: at the rim). Context variable of the 3-D task.
      timestep, solver, iterations, ls_iterations, tolerance, integrator: ``<option>``.
      gravcomp: compensate the weight of the arm, hand and pitcher (not the particles).
      max_contact_points, max_geom_pairs: MJX custom numerics (see module docstring);
        None leaves the numeric out (MJX then checks every pair).
      memory: ``<size memory>`` of MuJoCo C's arena (contacts, constraints).
      particle_damping: viscous damping (N s/m) on the particles' slide joints, a crude
        drag that slows the outflow; 0 by default.
      flags: ``<option><flag>`` attributes, e.g. ``{"island": "disable"}``.
      sleep_tolerance: ``<option sleep_tolerance>`` (the velocity below which a tree may fall
        asleep, with the ``sleep`` flag on); None leaves MuJoCo's default.
      support_condim: contact dimensionality of the table and the floor: 3 (with friction) or
        1 (frictionless, like the containers: where a spilled ball comes to rest on the table
        does not change a count).
    """
    if support_condim not in (1, 3):
        raise ValueError(f"support_condim must be 1 or 3, got {support_condim}")
    if not 0.0 <= grasp_height <= 1.0:
        raise ValueError(f"grasp_height must lie in [0, 1], got {grasp_height}")
    if n_particles < 0:
        raise ValueError("n_particles must be >= 0")

    panda = ET.parse(PANDA_XML).getroot()
    g = "1" if gravcomp else "0"
    for body in panda.iter("body"):
        body.set("gravcomp", g)
    hand = next(b for b in panda.iter("body") if b.get("name") == "hand")
    pitcher = ET.fromstring(_pitcher_xml(grasp_height).replace("GRAVCOMP", g))
    hand.append(pitcher)
    panda_default = ET.tostring(panda.find("default"), encoding="unicode")
    panda_body = ET.tostring(panda.find("worldbody").find("body"), encoding="unicode")
    panda_actuator = ET.tostring(panda.find("actuator"), encoding="unicode")

    numerics = []
    if max_contact_points is not None:
        numerics.append(f'<numeric name="max_contact_points" data="{int(max_contact_points)}"/>')
    if max_geom_pairs is not None:
        numerics.append(f'<numeric name="max_geom_pairs" data="{int(max_geom_pairs)}"/>')
    custom = f"<custom>{''.join(numerics)}</custom>" if numerics else ""

    flag = "".join(f' {k}="{v}"' for k, v in (flags or {}).items())
    # a <flag> child only where flags are set: the default scene's MJCF (and so its hash, which
    # the shipped databases record) stays as it was
    flag = f">\n    <flag{flag}/>\n  </option>" if flag else "/>"
    # the attribute only where set, for the same reason
    sleep = "" if sleep_tolerance is None else f' sleep_tolerance="{float(sleep_tolerance):.6g}"'
    flag = sleep + flag

    tx, ty = TABLE_CENTER
    hx, hy, hz = TABLE_HALF_SIZE
    legs = []
    leg_h = (TABLE_TOP_Z - 2 * hz - FLOOR_Z) / 2
    for sx in (-1, 1):
        for sy in (-1, 1):
            legs.append(
                f'<geom name="table_leg_{"pm"[sx > 0]}{"pm"[sy > 0]}" type="box" '
                f'contype="0" conaffinity="0" rgba="0.45 0.3 0.2 1" size="0.03 0.03 {leg_h:.6g}" '
                f'pos="{_f(tx + sx * (hx - 0.05), ty + sy * (hy - 0.05), FLOOR_Z + leg_h)}"/>'
            )

    home_qpos = np.concatenate([HOME_QPOS, park_positions(n_particles).ravel()])
    keyframe = (
        f'<keyframe><key name="home" qpos="{_f(*home_qpos)}" ctrl="{_f(*HOME_QPOS)}"/></keyframe>'
    )

    return f"""<mujoco model="panda_pouring">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{timestep:.9g}" integrator="{integrator}" solver="{solver}"
      iterations="{iterations}" ls_iterations="{ls_iterations}" tolerance="{tolerance:.3g}"{flag}
  <size memory="{memory}"/>
  {custom}
  <visual><global offwidth="1280" offheight="960"/></visual>
  <statistic center="0.4 0 0.2" extent="1.0"/>
  {panda_default}
  <default>
    <default class="particle">
      <joint type="slide" damping="{particle_damping:.6g}" armature="0" limited="false"/>
      <geom type="sphere" size="{PARTICLE_RADIUS:.6g}" density="{PARTICLE_DENSITY:.6g}"
          contype="1" conaffinity="1" condim="1" rgba="0.2 0.45 0.95 1"/>
    </default>
    <default class="container">
      <geom contype="0" conaffinity="1" condim="1" density="1200" rgba="0.85 0.85 0.9 0.5"/>
    </default>
    <default class="support">
      <geom contype="0" conaffinity="1" condim="{support_condim}" friction="1 0.005 0.0001"/>
    </default>
  </default>
  <worldbody>
    <light name="top" pos="0.4 0 2" dir="0 0 -1" directional="true"/>
    <geom name="floor" class="support" type="plane" size="3 3 0.1" pos="0 0 {FLOOR_Z:.6g}"
        rgba="0.5 0.55 0.6 1"/>
    <geom name="table" class="support" type="box" size="{_f(hx, hy, hz)}"
        pos="{_f(tx, ty, TABLE_TOP_Z - hz)}" rgba="0.6 0.45 0.3 1"/>
    {"".join(legs)}
    {panda_body}
    {_mug_xml()}
    {_particles_xml(n_particles)}
  </worldbody>
  {panda_actuator}
  {keyframe}
</mujoco>
"""


def load_model(**kwargs) -> mujoco.MjModel:
    """``mujoco.MjModel`` of ``build_scene_xml(**kwargs)``."""
    return mujoco.MjModel.from_xml_string(build_scene_xml(**kwargs))
