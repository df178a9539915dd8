"""The MJCF of the tabletop: a UR5e-like arm with a suction cup, a table, blocks, bowls and bases.

The arm follows the UR5e's published Denavit-Hartenberg parameters, one body per DH frame
(each joint turns about its body's z axis), drawn with capsules and cylinders only. Arm geoms do
not collide, except the suction cup, which touches what it picks. Bowls (a floor and a ring of
rim boxes) and bases are fixed; blocks sit on free joints. Geom rgba values match the colour
names the world speaks. Privileged hints (the hidden colour of each base) are geoms in group 3,
which viewers should hide unless they show the researcher layer.

Copyright (c) 2026 the askloop authors. Original work, MIT licence; no third-party model files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# UR5e DH parameters (metres, radians): d, a, alpha per joint.
UR5E_DH = (
    (0.1625, 0.0, math.pi / 2),
    (0.0, -0.425, 0.0),
    (0.0, -0.3922, 0.0),
    (0.1333, 0.0, math.pi / 2),
    (0.0997, 0.0, -math.pi / 2),
    (0.0996, 0.0, 0.0),
)
LINKS = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link")
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")

# Tableau colours, as Ravens names them (RGB 0-255).
COLORS = {
    "red": (255, 87, 89),
    "green": (89, 169, 79),
    "blue": (78, 121, 167),
    "orange": (242, 142, 43),
    "yellow": (237, 201, 72),
    "purple": (176, 122, 161),
    "pink": (255, 157, 167),
    "cyan": (118, 183, 178),
    "brown": (156, 117, 95),
    "gray": (186, 176, 172),
}
BASE_RGBA = "0.18 0.3 0.55 1"  # the paper's bases are "fixed blue blocks"

BLOCK_HALF = 0.02  # 4 cm cubes, as in Ravens
BASE_HALF = 0.025
BASE_HEIGHT = 0.02
BOWL_RADIUS = 0.06  # outer radius of the rim ring
BOWL_RIM_HEIGHT = 0.03
BOWL_FLOOR = 0.004
BOWL_SEGMENTS = 10
CUP_RADIUS = 0.012
CUP_LENGTH = 0.05  # from the flange to the cup's lip
TIMESTEP = 0.004


@dataclass(frozen=True)
class Block:
    name: str
    color: str
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Bowl:
    name: str
    color: str
    x: float
    y: float


@dataclass(frozen=True)
class Base:
    name: str
    number: int
    x: float
    y: float
    yaw: float
    hint_color: str  # privileged: the colour this base wants


@dataclass(frozen=True)
class Layout:
    blocks: tuple[Block, ...] = ()
    bowls: tuple[Bowl, ...] = ()
    bases: tuple[Base, ...] = ()


def rgba(color: str, alpha: float = 1.0) -> str:
    r, g, b = COLORS[color]
    return f"{r / 255:.3f} {g / 255:.3f} {b / 255:.3f} {alpha:g}"


def _quat_x(angle: float) -> str:
    return f"{math.cos(angle / 2):.9f} {math.sin(angle / 2):.9f} 0 0"


def _quat_z(angle: float) -> str:
    return f"{math.cos(angle / 2):.9f} 0 0 {math.sin(angle / 2):.9f}"


_LINK_GEOMS = (
    # geoms drawn in each link's own frame (z is the joint axis)
    '<geom type="cylinder" fromto="0 0 0 0 0 0.1625" size="0.06"/>',
    '<geom type="cylinder" fromto="0 0 -0.07 0 0 0.07" size="0.06"/>'
    '<geom type="capsule" fromto="0 0 0 -0.425 0 0" size="0.05"/>',
    '<geom type="cylinder" fromto="0 0 -0.06 0 0 0.06" size="0.05"/>'
    '<geom type="capsule" fromto="0 0 0 -0.3922 0 0" size="0.038"/>',
    '<geom type="cylinder" fromto="0 0 -0.045 0 0 0.1333" size="0.04"/>',
    '<geom type="cylinder" fromto="0 0 -0.045 0 0 0.0997" size="0.04"/>',
    '<geom type="cylinder" fromto="0 0 -0.045 0 0 0.0996" size="0.04"/>',
)
_LINK_MASS = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)


def _arm() -> str:
    """Nested link bodies from the DH table, closed by the suction cup."""
    inner = (
        f'<body name="suction" pos="0 0 {UR5E_DH[5][0]}">'
        '<geom class="arm" type="cylinder" fromto="0 0 0 0 0 0.03" size="0.025" rgba="0.2 0.2 0.2 1"/>'
        f'<geom name="cup" type="cylinder" fromto="0 0 0.03 0 0 {CUP_LENGTH}" size="{CUP_RADIUS}" '
        'rgba="0.1 0.1 0.1 1" contype="2" conaffinity="1" mass="0.05"/>'
        f'<site name="cup_tip" pos="0 0 {CUP_LENGTH}"/>'
        "</body>"
    )
    for i in reversed(range(6)):
        d, a, alpha = UR5E_DH[i]
        geoms = _LINK_GEOMS[i].replace("<geom ", '<geom class="arm" ')
        # the child sits at (a, 0, d) turned by alpha about x; the flange (i == 5) carries its own pos
        child = inner if i == 5 else inner.replace("<body ", f'<body pos="{a} 0 {d}" quat="{_quat_x(alpha)}" ', 1)
        inner = (
            f'<body name="{LINKS[i]}" gravcomp="1">'
            f'<inertial pos="0 0 0" mass="{_LINK_MASS[i]}" diaginertia="0.01 0.01 0.01"/>'
            f'<joint name="{JOINTS[i]}"/>{geoms}{child}</body>'
        )
    return (
        '<body name="base_link" pos="0 0 0">'
        '<geom class="arm" type="cylinder" fromto="0 0 0 0 0 0.05" size="0.075"/>'
        f"{inner}</body>"
    )


def _block(b: Block) -> str:
    return (
        f'<body name="{b.name}" pos="{b.x:.6f} {b.y:.6f} {BLOCK_HALF:.6f}" quat="{_quat_z(b.yaw)}">'
        f'<freejoint name="{b.name}_joint"/>'
        f'<geom name="{b.name}_geom" class="block" rgba="{rgba(b.color)}"/></body>'
    )


def _bowl(b: Bowl) -> str:
    seg_half = BOWL_RADIUS * math.sin(math.pi / BOWL_SEGMENTS) + 0.002
    rim = []
    for k in range(BOWL_SEGMENTS):
        angle = 2 * math.pi * k / BOWL_SEGMENTS
        r = BOWL_RADIUS - 0.004
        rim.append(
            f'<geom class="bowl" type="box" size="0.004 {seg_half:.5f} {BOWL_RIM_HEIGHT / 2}" '
            f'pos="{r * math.cos(angle):.5f} {r * math.sin(angle):.5f} {BOWL_RIM_HEIGHT / 2}" '
            f'quat="{_quat_z(angle)}" rgba="{rgba(b.color)}"/>'
        )
    floor = (
        f'<geom class="bowl" type="cylinder" size="{BOWL_RADIUS:.4f} {BOWL_FLOOR / 2}" '
        f'pos="0 0 {BOWL_FLOOR / 2}" rgba="{rgba(b.color)}"/>'
    )
    return f'<body name="{b.name}" pos="{b.x:.6f} {b.y:.6f} 0">{floor}{"".join(rim)}</body>'


def _base(b: Base) -> str:
    hint = (
        f'<body name="hint_{b.name}" pos="{b.x:.6f} {b.y:.6f} 0" quat="{_quat_z(b.yaw)}">'
        f'<geom type="box" size="{BASE_HALF + 0.008} {BASE_HALF + 0.008} 0.001" pos="0 0 0.001" '
        f'group="3" contype="0" conaffinity="0" rgba="{rgba(b.hint_color)}"/></body>'
    )
    return (
        f'<body name="{b.name}" pos="{b.x:.6f} {b.y:.6f} 0" quat="{_quat_z(b.yaw)}">'
        f'<geom type="box" size="{BASE_HALF} {BASE_HALF} {BASE_HEIGHT / 2}" pos="0 0 {BASE_HEIGHT / 2}" '
        f'rgba="{BASE_RGBA}" friction="1 0.01 0.001"/></body>{hint}'
    )


def build_mjcf(layout: Layout) -> str:
    """The whole scene as an MJCF string; one weld per block lets the cup hold it."""
    welds = "".join(
        f'<weld name="suck_{b.name}" body1="suction" body2="{b.name}" active="false" solref="0.01 1"/>'
        for b in layout.blocks
    )
    actuators = "".join(
        f'<position name="{j}_servo" joint="{j}" kp="3000" dampratio="1" ctrlrange="-6.2832 6.2832"/>' for j in JOINTS
    )
    return f"""<mujoco model="askloop_tabletop">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <default>
    <joint damping="2" armature="0.1"/>
    <geom friction="1 0.01 0.001" solref="0.005 1"/>
    <default class="arm"><geom contype="0" conaffinity="0" rgba="0.62 0.66 0.7 1" mass="0"/></default>
    <default class="block"><geom type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" mass="0.05"/></default>
    <default class="bowl"><geom mass="0"/></default>
  </default>
  <worldbody>
    <light pos="0.5 0 1.5" dir="0 0 -1"/>
    <body name="table" pos="0.5 0 0">
      <geom name="table_top" type="box" size="0.45 0.7 0.01" pos="0 0 -0.01" rgba="0.82 0.78 0.72 1"/>
    </body>
    {_arm()}
    {"".join(_block(b) for b in layout.blocks)}
    {"".join(_bowl(b) for b in layout.bowls)}
    {"".join(_base(b) for b in layout.bases)}
  </worldbody>
  <equality>{welds}</equality>
  <actuator>{actuators}</actuator>
</mujoco>"""
