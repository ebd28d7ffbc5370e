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

Choices and why
---------------
Particles
    radius 0.01 m (``PARTICLE_RADIUS``), density 1000 kg/m^3 (4.19 g each). 1 cm is the
    smallest radius at which ~100 particles fill a pitcher of real size (inner diameter
    11 cm) with a manageable contact count; smaller balls mean more particles per volume
    and more contacts per step. Contacts between particles and with the containers have
    ``condim=1`` (frictionless): the balls then flow and level out like a liquid, and a
    frictionless contact costs one constraint row instead of four. The only frictional
    contacts are particle-table and particle-floor (``condim=3``, friction 1) so that
    spilled particles come to rest instead of sliding forever and parked particles stay
    put.
Collision filtering (contype / conaffinity bits)
    particles 1/1, table, floor, mug and pitcher 0/1, every arm and hand geom 0/0. A pair
    collides if ``contype1 & conaffinity2 or contype2 & conaffinity1``, so the only pairs
    are particle-particle, particle-container (mug, pitcher) and particle-table/floor. The
    arm collides with nothing, the pitcher never touches mug or table.
Containers
    rings of ``N_WALL_SEGMENTS = 16`` box walls (8 mm thick) on a box bottom. Mug: inner
    radius 0.042 m, inner height 0.060 m (rim 0.068 m above the table), at (0.55, -0.08) on
    the table; it holds about 52 particles below its rim (almost full = ~50). Pitcher: inner
    radius 0.055 m, inner height 0.115 m, with a spout on its local +x side: the three wall
    segments facing +x are 2 cm lower (a 6 cm wide notch) and a spout plate with two side
    walls leaves the notch, 2.5 cm beyond the outer wall, rising 15 degrees. The outer end
    of the spout plate is the pouring edge (site ``pour_edge``; the edge line is parallel to
    the pitcher's y axis). 100 particles settle to a fill height of ~8 cm, 1.5 cm below the
    notch ("full" = 100 %). A visual-only handle sits 3 cm behind the local -x wall; the
    hand points down onto it, and ``grasp_height`` moves the grip along the handle.
Home pose
    ``HOME_QPOS`` holds the pitcher upright with its spout towards -y (towards the mug), the
    pouring edge 1.2 cm inside the mug's inner rim and 5.9 cm above it, the pitcher's outer
    bottom 1.5 cm above the table. Tilting about the pouring edge (a rotation about the world
    x axis through ``POUR_EDGE_HOME``) stays inside the joint limits up to at least 135
    degrees (checked with 7-DoF inverse kinematics in 5 degree steps) and pours into the
    mug. Other grasp heights start from the same pitcher pose, solved by the JAX inverse
    kinematics (``kinematics.ik_home_batch``).
Time step and solver
    2 ms (500 Hz; the original PyBullet simulation ran at 240 Hz). A falling particle moves
    at most ~3 mm per step at pouring speeds, far less than wall thickness + radius (18 mm),
    so nothing tunnels, and the contact time constant (default solref 0.02 s) is 10 steps,
    which keeps the frictionless stack stiff enough without ringing (a settled full pitcher
    shows at most 2.4 mm, on average 0.6 mm, of penetration). ``implicitfast``
    integrator (stable with the stiff joint servos and damping, supported by MJX), Newton
    solver (converges in a few iterations even with hundreds of contacts; CG is the
    alternative for large MJX batches), ``iterations=20``, ``ls_iterations=10``,
    ``tolerance=1e-8`` (a resting full pitcher converges in 1-2 iterations). MuJoCo C runs
    the 100-particle scene at ~1100 steps/s on one core of a 2-core Intel Xeon (full
    pitcher at rest, ~390 contacts), ~9700 steps/s with every particle parked. MJX runs a
    fixed shape, so the iteration counts bound its cost.
Arm
    Menagerie gains (kp 4500/3500/2000, kv = kp/10), force limits 87/12 N m, joint
    armature 0.1 and damping 1; ``gravcomp=1`` on the arm links, hand and pitcher (the
    real Panda compensates its own weight), so the servos only carry the particles' load.
Parking
    particles that are not "in play" (n_active < n_particles) rest on the floor in a grid
    behind the robot (x <= -1.0 m, 5 cm apart, out of reach of any spill), identical in
    every environment, so batches keep one shape. With ``ref`` set to the parking place,
    ``qpos`` of a particle equals its world position and ``qpos0`` parks every particle.
MJX
    the optional custom numerics ``max_geom_pairs`` and ``max_contact_points`` bound the
    per-step collision work of MJX (JAX backend): collision functions run only on the
    ``max_geom_pairs`` pairs of each (geom type pair, condim) group whose bounding spheres
    are closest (groups with the floor plane are exempt), and at most
    ``max_contact_points`` contacts of each condim, the most penetrating, are kept. MuJoCo
    C ignores them. ``envs.physics`` holds the caps (``PhysicsConfig.mjx_geom_pairs`` /
    ``mjx_contact_points``), chosen from the contacts MuJoCo C sees during full pours
    (envs/SCENE.md gives the counts).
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
    """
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
      iterations="{iterations}" ls_iterations="{ls_iterations}" tolerance="{tolerance:.3g}"/>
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
      <geom contype="0" conaffinity="1" condim="3" friction="1 0.005 0.0001"/>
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


def particle_positions(qpos) -> np.ndarray:
    """(n_particles, 3) particle world positions from a qpos vector (numpy or jax)."""
    return qpos[N_ARM:].reshape(-1, 3)


# ======================================================================================
# predicates (numpy or jax arrays; positions (..., 3))
# ======================================================================================
def in_mug(positions):
    """True where a particle centre is inside the mug (radially within the inner wall,
    between the mug's floor and its rim)."""
    dx = positions[..., 0] - MUG_POS[0]
    dy = positions[..., 1] - MUG_POS[1]
    z = positions[..., 2]
    return (dx * dx + dy * dy < MUG_INNER_RADIUS**2) & (z > MUG_FLOOR_Z) & (z < MUG_RIM_Z)


def in_pitcher_frame(positions, pitcher_pos, pitcher_mat):
    """True where a particle centre is inside the pitcher whose frame (origin = centre of the
    inner bottom, z = axis) has world position ``pitcher_pos`` and rotation ``pitcher_mat``."""
    local = (positions - pitcher_pos) @ pitcher_mat.reshape(3, 3)
    rho2 = local[..., 0] ** 2 + local[..., 1] ** 2
    z = local[..., 2]
    return (rho2 < PITCHER_INNER_RADIUS**2) & (z > 0.0) & (z < PITCHER_HEIGHT)


def pitcher_pose(data, body_id: int = PITCHER_BODY_ID):
    """(position (3,), rotation (3, 3)) of the pitcher frame from ``data.xpos/xmat``.

    Works with ``mujoco.MjData`` and ``mjx.Data`` (xmat (nbody, 9) or (nbody, 3, 3)).
    """
    return data.xpos[body_id], data.xmat[body_id].reshape(3, 3)


def in_pitcher(positions, data, body_id: int = PITCHER_BODY_ID):
    """True where a particle centre is inside the pitcher; pitcher pose from ``data``."""
    pos, mat = pitcher_pose(data, body_id)
    return in_pitcher_frame(positions, pos, mat)


def count_particles(positions, data, n_active: int, body_id: int = PITCHER_BODY_ID):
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


def spilled(positions, data, n_active: int, body_id: int = PITCHER_BODY_ID):
    """True for active particles neither in the mug nor in the pitcher (False when parked)."""
    n = positions.shape[0]
    active = np.arange(n) < n_active
    return active & ~in_mug(positions) & ~in_pitcher(positions, data, body_id)
