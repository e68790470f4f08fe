"""MJCF model of a KUKA LBR iiwa 7 R800 with a pusher, a table, a box and the task obstacles.

Everything is written here as MJCF text built from primitives (capsules,
cylinders, boxes); nothing is loaded from disk or downloaded.

Frames and units: metres, radians. The world ``z`` axis points up and the
table top is the plane ``z = 0``. The robot base is mounted on a pedestal
``BASE_HEIGHT`` (0.25 m) below the table top, at the middle of one long side
of the table, facing ``+y``; the world origin is on the table plane right
above the base. The table's long
axis is world ``x`` and its width is world ``y`` (the thesis' ``x`` and ``z``
axes, section 4.2).

Kinematics (the arm's published dimensions, standard Denavit-Hartenberg):

=====  ======  =====  =======  ===============
joint  d [m]   a [m]  alpha    limit [deg]
=====  ======  =====  =======  ===============
A1     0.340   0      -pi/2    +-170
A2     0       0      +pi/2    +-120
A3     0.400   0      +pi/2    +-170
A4     0       0      -pi/2    +-120
A5     0.400   0      -pi/2    +-170
A6     0       0      +pi/2    +-120
A7     0.126   0      0        +-175
=====  ======  =====  =======  ===============

With all joints at zero the arm points straight up and the flange is
1.266 m above the base. In the MJCF the joint axes are ``z, y, z, -y, z, y, z``
(the same rotations as the DH table), and the revolute joints sit where the
real arm's do along the links (which does not change the kinematics: A1, A3,
A5 and A7 rotate about the same vertical line at zero).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# --- The arm --------------------------------------------------------------------------------

#: DH parameters (d, a, alpha) of the iiwa 7 R800, base to flange.
DH_PARAMS: tuple[tuple[float, float, float], ...] = (
    (0.340, 0.0, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.400, 0.0, math.pi / 2),
    (0.0, 0.0, -math.pi / 2),
    (0.400, 0.0, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.126, 0.0, 0.0),
)
JOINT_NAMES: tuple[str, ...] = tuple(f"a{i}" for i in range(1, 8))
#: Joint limits [rad] (A1, A3, A5: +-170 deg; A2, A4, A6: +-120 deg; A7: +-175 deg).
JOINT_LIMITS: np.ndarray = np.deg2rad(np.array([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0]))

# Height above the base of each joint (where the real arm has its motors) and of the flange.
_JOINT_HEIGHTS = (0.1575, 0.340, 0.5445, 0.740, 0.9245, 1.140, 1.221)
FLANGE_HEIGHT = 1.266
# Approximate link masses [kg] (the arm is about 22 kg with its base).
_LINK_MASSES = (3.5, 3.5, 3.0, 2.7, 1.7, 1.8, 0.4)
_LINK_RADIUS = (0.075, 0.070, 0.070, 0.065, 0.065, 0.060, 0.045)
_JOINT_AXES = ("0 0 1", "0 1 0", "0 0 1", "0 -1 0", "0 0 1", "0 1 0", "0 0 1")
# Servo stiffness [N m / rad]: the proximal joints carry more inertia.
_KP = (2500.0, 2500.0, 1200.0, 1200.0, 400.0, 400.0, 150.0)

#: Pusher tool: a capsule along the flange's z axis, its tip is the controlled point.
PUSHER_LENGTH = 0.20
PUSHER_RADIUS = 0.015

# --- The scene --------------------------------------------------------------------------------

#: Height of the robot base relative to the table top [m]. Mounting the arm below the table and
#: using a 0.2 m pusher keeps the wrist well above the shoulder, so the folded arm (A4 stops at
#: 120 deg) still reaches 0.3 m from the base axis while staying 0.05 m short of full stretch at
#: 0.72 m.
BASE_HEIGHT = -0.25
#: Pusher-tip height above the table (the box's mid-height): fixed by the controller.
PUSH_HEIGHT = 0.05
#: Table top extent (x_min, x_max, y_min, y_max).
TABLE_EXTENT = (-0.60, 0.60, 0.15, 0.95)
#: The box: half-size of its square footprint, half-height [m], mass [kg], friction.
BOX_HALF = 0.06
BOX_HALF_HEIGHT = 0.05
BOX_MASS = 0.6
BOX_FRICTION = 0.4


@dataclass(frozen=True)
class Obstacle:
    """A fixed box on the table: name, centre (x, y), half-sizes (x, y), RGBA colour."""

    name: str
    center: tuple[float, float]
    half: tuple[float, float]
    rgba: str


#: kuka-park-box: two brown boxes form the parking slot (its walls), open towards -x at x = 0.14;
#: the pink box stands to the left of where phase 1 ends, so the pusher reaches the box's -x side
#: through the lane between the two, around the pink box's corner.
PARK_SLOT_Y = 0.66
PARK_OBSTACLES: tuple[Obstacle, ...] = (
    Obstacle("wall_low", (0.22, PARK_SLOT_Y - 0.11), (0.08, 0.03), "0.55 0.35 0.2 1"),
    Obstacle("wall_high", (0.22, PARK_SLOT_Y + 0.11), (0.08, 0.03), "0.55 0.35 0.2 1"),
    Obstacle("pink_box", (-0.23, 0.70), (0.07, 0.10), "0.95 0.45 0.7 1"),
)
OBSTACLE_HALF_HEIGHT = 0.05

TASKS = ("kuka-push-box", "kuka-park-box")


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _arm_xml() -> str:
    """The seven links as nested bodies (each body's frame is its joint)."""
    open_tags, close_tags = [], []
    prev_h = 0.0
    for i in range(7):
        h = _JOINT_HEIGHTS[i]
        next_h = _JOINT_HEIGHTS[i + 1] if i < 6 else FLANGE_HEIGHT
        length = next_h - h
        r = _LINK_RADIUS[i]
        lo, hi = -JOINT_LIMITS[i], JOINT_LIMITS[i]
        # The link's shell: a capsule from this joint to the next one, plus a short cylinder
        # (the motor housing) around the joint axis.
        housing = ""
        if i in (1, 3, 5):  # pitch joints: the housing lies across the link
            housing = (
                f'<geom class="link" type="cylinder" size="{r * 1.02:.4f} {r * 0.9:.4f}" '
                f'euler="1.5708 0 0" mass="0"/>'
            )
        open_tags.append(
            f'<body name="link{i + 1}" pos="0 0 {h - prev_h + (BASE_HEIGHT if i == 0 else 0):.6g}" '
            f'gravcomp="1">'
            f'<joint name="{JOINT_NAMES[i]}" axis="{_JOINT_AXES[i]}" range="{lo:.6f} {hi:.6f}"/>'
            f'<geom class="link" type="capsule" fromto="0 0 0 0 0 {length:.6g}" '
            f'size="{r:.4f}" mass="{_LINK_MASSES[i]}"/>'
            f"{housing}"
        )
        close_tags.append("</body>")
        prev_h = h
    flange = FLANGE_HEIGHT - _JOINT_HEIGHTS[6]
    tip = flange + PUSHER_LENGTH
    tool = (
        f'<site name="flange" pos="0 0 {flange:.6g}" size="0.01"/>'
        f'<geom name="flange_disc" class="link" type="cylinder" pos="0 0 {flange - 0.01:.6g}" '
        f'size="0.04 0.01" mass="0"/>'
        f'<geom name="pusher" type="capsule" fromto="0 0 {flange:.6g} 0 0 {tip:.6g}" '
        f'size="{PUSHER_RADIUS}" mass="0.2" rgba="0.2 0.2 0.2 1" friction="{BOX_FRICTION} '
        f'0.005 0.0001"/>'
        f'<site name="pusher_tip" pos="0 0 {tip:.6g}" size="0.005"/>'
    )
    return "".join(open_tags) + tool + "".join(reversed(close_tags))


def _cross_xml(name: str, xy: tuple[float, float], rgba: str) -> str:
    """A flat cross marker on the table (the thesis' green cross), purely visual."""
    x, y = xy
    arm = 'type="box" size="0.03 0.005 0.001" contype="0" conaffinity="0" group="2"'
    return (
        f'<geom name="{name}_a" {arm} pos="{x} {y} 0.001" euler="0 0 0.7854" rgba="{rgba}"/>'
        f'<geom name="{name}_b" {arm} pos="{x} {y} 0.001" euler="0 0 -0.7854" rgba="{rgba}"/>'
    )


def build_mjcf(task: str, goal: tuple[float, float]) -> str:
    """The full scene of ``task`` as an MJCF string (``goal``: the cross marker's position)."""
    if task not in TASKS:
        raise ValueError(f"unknown KUKA task {task!r}; choose one of {list(TASKS)}.")
    x0, x1, y0, y1 = TABLE_EXTENT
    table_c = ((x0 + x1) / 2, (y0 + y1) / 2)
    table_h = ((x1 - x0) / 2, (y1 - y0) / 2)
    obstacles = ""
    if task == "kuka-park-box":
        for ob in PARK_OBSTACLES:
            obstacles += (
                f'<geom name="{ob.name}" type="box" pos="{ob.center[0]} {ob.center[1]} '
                f'{OBSTACLE_HALF_HEIGHT}" size="{ob.half[0]} {ob.half[1]} {OBSTACLE_HALF_HEIGHT}" '
                f'rgba="{ob.rgba}"/>'
            )
    kp_actuators = "".join(
        f'<position name="{j}_servo" joint="{j}" kp="{kp}" dampratio="1" '
        f'ctrlrange="{-lim:.6f} {lim:.6f}"/>'
        for j, kp, lim in zip(JOINT_NAMES, _KP, JOINT_LIMITS)
    )
    return f"""
<mujoco model="iiwa7_{task}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="pyramidal"/>
  <visual><global offwidth="640" offheight="480"/><quality shadowsize="1024"/></visual>
  <default>
    <joint armature="0.1" damping="0.5"/>
    <geom friction="{BOX_FRICTION} 0.005 0.0001"/>
    <default class="link">
      <!-- The links only look like the arm: they never touch the table-height objects,
           so collisions are checked for the pusher alone (cheaper and no spurious contacts). -->
      <geom contype="0" conaffinity="0" group="1" rgba="0.92 0.48 0.1 1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75"
             width="64" height="64"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light pos="0 0.5 2.5" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <camera name="overview" pos="0 1.65 1.15" xyaxes="-1 0 0 0 -1.1 1.2"/>
    <camera name="top" pos="0 0.5 1.6" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" material="floor"
          contype="0" conaffinity="0"/>
    <!-- The table top is the collision plane z = 0 (group 3: not drawn, the slab is). -->
    <geom name="table_top" type="plane" pos="0 0 0" size="{table_h[0]} {table_h[1]} 0.01"
          group="3" rgba="0.8 0.75 0.65 1"/>
    <geom name="table_slab" type="box" pos="{table_c[0]} {table_c[1]} -0.02"
          size="{table_h[0]} {table_h[1]} 0.02" contype="0" conaffinity="0"
          rgba="0.8 0.75 0.65 1"/>
    <geom name="robot_pedestal" type="cylinder" pos="0 0 {(BASE_HEIGHT - 0.75) / 2}"
          size="0.12 {(BASE_HEIGHT + 0.75) / 2}"
          contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
    {_cross_xml("goal", goal, "0.1 0.8 0.1 1")}
    {obstacles}
    {_arm_xml()}
    <body name="box" pos="0 0.5 {BOX_HALF_HEIGHT}">
      <freejoint name="box_joint"/>
      <geom name="box" type="box" size="{BOX_HALF} {BOX_HALF} {BOX_HALF_HEIGHT}"
            mass="{BOX_MASS}" rgba="0.2 0.4 0.85 1"/>
    </body>
  </worldbody>
  <actuator>{kp_actuators}</actuator>
</mujoco>
"""


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Flange pose (4x4, in the robot base frame) from the DH table: the reference model."""
    t = np.eye(4)
    for qi, (d, a, alpha) in zip(np.asarray(q, dtype=float), DH_PARAMS):
        ct, st, ca, sa = math.cos(qi), math.sin(qi), math.cos(alpha), math.sin(alpha)
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t


__all__ = [
    "BASE_HEIGHT",
    "BOX_FRICTION",
    "BOX_HALF",
    "BOX_HALF_HEIGHT",
    "BOX_MASS",
    "DH_PARAMS",
    "FLANGE_HEIGHT",
    "JOINT_LIMITS",
    "JOINT_NAMES",
    "PARK_OBSTACLES",
    "PARK_SLOT_Y",
    "PUSHER_LENGTH",
    "PUSHER_RADIUS",
    "PUSH_HEIGHT",
    "TABLE_EXTENT",
    "TASKS",
    "Obstacle",
    "build_mjcf",
    "dh_forward_kinematics",
]
