"""The twin's MuJoCo model, built in code: a UR10e with a Hand-E-like gripper, a table, five cubes, three boxes,
distractor objects (:data:`~vlacell.contracts.scenario.MAX_DISTRACTORS` of each kind) and three cameras. No
network and no files are needed (a local MuJoCo Menagerie checkout is optional).

Frames: the world frame *is* the robot base frame of the UR controller (x forward, z up; the arm's root body
is turned by pi about z, as in Menagerie, so the zero pose stretches the arm along -x). The table top is z = 0.

Arm (built in): the UR10e's published DH parameters laid out like Menagerie's ``ur10e.xml`` (same body, joint,
actuator and site names), capsule geometry, masses 7.4 / 12.7 / 4.3 / 2.0 / 2.0 / 0.4 kg, joint ranges +-2 pi
(elbow +-pi), Menagerie's position servos (kp 5000, kv 500; torque limits 330 / 150 / 56 N m), joint damping
10 / 5 / 2 N m s and armature 0.1 kg m^2. ``TwinModelConfig.menagerie_path`` swaps in Menagerie's meshes.

Gripper: two slide fingers, 0-25 mm of opening each (the joint position *is* the opening of that finger),
two position servos driven with the same target (kp 1000 N/m, force limit 40 N, so a 4 cm cube is squeezed
with ~20 N); finger pads with priority 1, condim 4, friction 1, solref 0.004 (twice the timestep, as stiff as
stays stable). The TCP site sits between the pads, 15 mm above the fingertips.

Collision groups: table, floor, cubes, boxes and distractors collide with everything (contype 1, conaffinity 3); arm and
gripper geoms (contype 2, conaffinity 0) collide with those but never with each other. Unused cubes, boxes and
distractors are parked by :mod:`vlacell.robot.twin.sim` below the floor, far away, with collisions off.

Build once per process or per sim; the returned ``MjModel`` is not thread-safe (MuJoCo's rule).
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from typing import Any, Literal

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
from pydantic import BaseModel, ConfigDict, Field

from vlacell.contracts.scenario import (
    BOX_GEOMETRY,
    BOX_SHAPES,
    CUBE_COLORS,
    CUBE_SIZE_M,
    DISTRACTOR_GEOMETRY,
    DISTRACTOR_KINDS,
    MAX_DISTRACTORS,
    TABLE_X_M,
    TABLE_Y_M,
    BoxShape,
    DistractorKind,
)
from vlacell.contracts.ur10e import JOINT_RANGES_RAD

log = logging.getLogger(__name__)

#: name prefixes of the attached arm and gripper elements ("arm/elbow_joint", "hand/tcp")
ARM_PREFIX = "arm/"
HAND_PREFIX = "hand/"
CameraName = Literal["top", "side", "wrist"]
CAMERAS: tuple[CameraName, ...] = ("top", "side", "wrist")
#: the cameras' vertical fields of view (degrees) unless configured
DEFAULT_FOVY_DEG: dict[CameraName, float] = {"top": 45.0, "side": 55.0, "wrist": 75.0}
#: MuJoCo names of the cameras
CAMERA_IDS: dict[CameraName, str] = {"top": "top", "side": "side", "wrist": HAND_PREFIX + "wrist"}
_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
ARM_JOINTS = tuple(f"{ARM_PREFIX}{j}_joint" for j in _JOINTS)
ARM_ACTUATORS = tuple(ARM_PREFIX + j for j in _JOINTS)
FINGER_JOINTS = (HAND_PREFIX + "finger_left_joint", HAND_PREFIX + "finger_right_joint")
FINGER_ACTUATORS = (HAND_PREFIX + "finger_left", HAND_PREFIX + "finger_right")
PADS = (HAND_PREFIX + "pad_left", HAND_PREFIX + "pad_right")
TCP_SITE = HAND_PREFIX + "tcp"
#: finger opening range per finger (m)
FINGER_RANGE_M = (0.0, 0.025)
#: RGBA of each cube colour and box colour
CUBE_RGBA = {
    "green": (0.10, 0.65, 0.20, 1.0),
    "yellow": (0.95, 0.80, 0.10, 1.0),
    "blue": (0.10, 0.30, 0.85, 1.0),
    "gray": (0.45, 0.45, 0.47, 1.0),
    "orange": (1.00, 0.45, 0.05, 1.0),
}
BOX_RGBA = {
    "blue": (0.15, 0.35, 0.80, 1.0),
    "black": (0.06, 0.06, 0.07, 1.0),
    "orange": (0.95, 0.50, 0.10, 1.0),
}
#: RGBA of each distractor colour
DISTRACTOR_RGBA = {
    "red": (0.80, 0.08, 0.08, 1.0),
    "white": (0.93, 0.93, 0.92, 1.0),
    "purple": (0.48, 0.18, 0.62, 1.0),
}


def distractor_body(kind: DistractorKind, slot: int) -> str:
    """The MuJoCo body (and geom, and ``<name>_joint`` free joint) name of distractor ``slot`` of a kind."""
    return f"distractor_{kind}_{slot}"


class TwinModelConfig(BaseModel):
    """What the model is built from.

    - ``camera_sizes``: (width, height) in pixels per camera name; the offscreen buffer fits the largest.
    - ``menagerie_path``: a MuJoCo Menagerie checkout; used when it holds ``universal_robots_ur10e/ur10e.xml``,
      otherwise the built-in capsule arm is used (and a warning logged).
    - ``timestep_s``: the physics step (2 ms: grasps slip at 4-5 ms).
    - ``camera_fovy_deg``: vertical field of view per camera (degrees).
    - ``top_turned``: the top camera is mounted a quarter turn round, as the reference cell's: its picture needs
      a 90 degree clockwise turn to be upright (the camera service's ``rotation: cw90``); ``top_position_m``
      where it hangs. :meth:`reference_cell` is the reference's camera set (16:9 sensors).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    camera_sizes: dict[CameraName, tuple[int, int]] = Field(
        default_factory=lambda: dict.fromkeys(CAMERAS, (256, 256))
    )
    menagerie_path: Path | None = None
    timestep_s: float = Field(default=0.002, gt=0.0, le=0.01)
    camera_fovy_deg: dict[CameraName, float] = Field(default_factory=lambda: dict(DEFAULT_FOVY_DEG))
    top_turned: bool = False
    top_position_m: tuple[float, float, float] = (0.62, 0.0, 1.2)

    @classmethod
    def reference_cell(cls) -> TwinModelConfig:
        """The reference cell's cameras: two 1280 x 720 (16:9) Azure Kinect colour sensors (59 deg vertical field
        of view), the top one turned a quarter round so that, turned upright and cropped to its bottom 720 x 720
        square (the camera service's ``examples/twin_reference.yaml``), it shows the workspace; and a 720p
        webcam on the wrist (43 deg vertical). The top camera hangs further out (x 1.145 m) so that the kept
        square is centred on the workspace."""
        return cls(
            camera_sizes={"top": (1280, 720), "side": (1280, 720), "wrist": (1280, 720)},
            camera_fovy_deg={"top": 59.0, "side": 59.0, "wrist": 43.0},
            top_turned=True,
            top_position_m=(1.145, 0.0, 1.2),
        )

    def fovy(self, camera: CameraName) -> float:
        """Vertical field of view of ``camera`` (degrees)."""
        return self.camera_fovy_deg.get(camera, DEFAULT_FOVY_DEG[camera])

    def size(self, camera: CameraName) -> tuple[int, int]:
        """(width, height) of ``camera`` (256 x 256 unless configured)."""
        return self.camera_sizes.get(camera, (256, 256))


def _f(values: Any) -> str:
    return " ".join(f"{v:.6g}" for v in values)


_WRIST_TILT = math.radians(25.0)

_GRIPPER_XML = f"""
<mujoco model="hande_like">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="hand">
      <geom contype="2" conaffinity="0" group="1" rgba="0.12 0.12 0.13 1" friction="1 0.005 0.0001"/>
      <joint type="slide" range="{_f(FINGER_RANGE_M)}" damping="20" armature="0.01"/>
      <position kp="1000" ctrlrange="{_f(FINGER_RANGE_M)}" forcerange="-40 40"/>
      <site group="4"/>
      <default class="pad">
        <geom priority="1" condim="4" solref="0.004 1" solimp="0.95 0.99 0.001" rgba="0.35 0.35 0.38 1"/>
      </default>
    </default>
  </default>
  <worldbody>
    <body name="hand" childclass="hand" gravcomp="1">
      <inertial pos="0 0 0.055" mass="0.9" diaginertia="0.0012 0.0012 0.0008"/>
      <geom name="coupling" type="cylinder" size="0.04 0.008" pos="0 0 0.008"/>
      <geom name="housing" type="box" size="0.045 0.035 0.045" pos="0 0 0.061"/>
      <camera name="wrist" pos="-0.06 0 0.07" fovy="75"
              xyaxes="0 1 0 {math.cos(_WRIST_TILT):.6f} 0 {-math.sin(_WRIST_TILT):.6f}"/>
      <site name="tcp" pos="0 0 0.145" size="0.005"/>
      <body name="finger_left" pos="0 0 0.106" gravcomp="1">
        <inertial pos="0 0.009 0.027" mass="0.05" diaginertia="1.5e-5 1.5e-5 5e-6"/>
        <joint name="finger_left_joint" axis="0 1 0"/>
        <geom name="finger_left_body" type="box" size="0.011 0.005 0.027" pos="0 0.009 0.027"/>
        <geom name="pad_left" class="pad" type="box" size="0.011 0.002 0.018" pos="0 0.002 0.036"/>
      </body>
      <body name="finger_right" pos="0 0 0.106" gravcomp="1">
        <inertial pos="0 -0.009 0.027" mass="0.05" diaginertia="1.5e-5 1.5e-5 5e-6"/>
        <joint name="finger_right_joint" axis="0 -1 0"/>
        <geom name="finger_right_body" type="box" size="0.011 0.005 0.027" pos="0 -0.009 0.027"/>
        <geom name="pad_right" class="pad" type="box" size="0.011 0.002 0.018" pos="0 -0.002 0.036"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="finger_left" joint="finger_left_joint" class="hand"/>
    <position name="finger_right" joint="finger_right_joint" class="hand"/>
  </actuator>
</mujoco>
"""

# UR10e DH: d1 0.1807, a2 -0.6127, a3 -0.57155, d4 0.17415, d5 0.11985, d6 0.11655 (m). Menagerie's layout
# puts d4 into three offsets along the joint axes (0.176 - 0.137 + 0.13515 = 0.17415).
_ARM_XML = f"""
<mujoco model="ur10e_capsules">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="ur10e">
      <joint axis="0 1 0" range="{_f(JOINT_RANGES_RAD[0])}" armature="0.1"/>
      <general biastype="affine" ctrlrange="{_f(JOINT_RANGES_RAD[0])}" gainprm="5000" biasprm="0 -5000 -500"/>
      <geom type="capsule" contype="2" conaffinity="0" group="1" rgba="0.82 0.82 0.82 1"/>
      <site group="4"/>
      <default class="joint_housing"><geom rgba="0.49 0.678 0.8 1"/></default>
      <default class="size4"><joint damping="10"/><general forcerange="-330 330"/></default>
      <default class="size3">
        <joint damping="5" range="{_f(JOINT_RANGES_RAD[2])}"/>
        <general forcerange="-150 150" ctrlrange="{_f(JOINT_RANGES_RAD[2])}"/>
      </default>
      <default class="size2"><joint damping="2"/><general forcerange="-56 56"/></default>
    </default>
  </default>
  <worldbody>
    <body name="base" quat="0 0 0 -1" childclass="ur10e">
      <geom name="base_geom" type="cylinder" size="0.09 0.045" pos="0 0 0.045" rgba="0.1 0.1 0.1 1"/>
      <body name="shoulder_link" pos="0 0 0.1807" gravcomp="1">
        <inertial pos="0 0 0" mass="7.4" diaginertia="0.030 0.030 0.021"/>
        <joint name="shoulder_pan_joint" class="size4" axis="0 0 1"/>
        <geom class="joint_housing" size="0.078" fromto="0 0 -0.07 0 0 0.03"/>
        <body name="upper_arm_link" pos="0 0.176 0" quat="1 0 1 0" gravcomp="1">
          <inertial pos="0 0 0.3065" mass="12.7" diaginertia="0.415 0.415 0.036"/>
          <joint name="shoulder_lift_joint" class="size4"/>
          <geom class="joint_housing" size="0.078" fromto="0 -0.12 0 0 0.02 0"/>
          <geom size="0.06" fromto="0 0 0.08 0 0 0.56"/>
          <body name="forearm_link" pos="0 -0.137 0.6127" gravcomp="1">
            <inertial pos="0 0 0.2855" mass="4.3" diaginertia="0.123 0.123 0.012"/>
            <joint name="elbow_joint" class="size3"/>
            <geom class="joint_housing" size="0.058" fromto="0 0.02 0 0 0.14 0"/>
            <geom size="0.043" fromto="0 0 0.06 0 0 0.53"/>
            <body name="wrist_1_link" pos="0 0 0.57155" quat="1 0 1 0" gravcomp="1">
              <inertial pos="0 0.135 0" mass="2.0" diaginertia="0.0056 0.0052 0.0052"/>
              <joint name="wrist_1_joint" class="size2"/>
              <geom class="joint_housing" size="0.05" fromto="0 -0.01 0 0 0.11 0"/>
              <body name="wrist_2_link" pos="0 0.13515 0" gravcomp="1">
                <inertial pos="0 0 0.12" mass="2.0" diaginertia="0.0056 0.0052 0.0052"/>
                <joint name="wrist_2_joint" class="size2" axis="0 0 1"/>
                <geom class="joint_housing" size="0.046" fromto="0 0 -0.01 0 0 0.09"/>
                <body name="wrist_3_link" pos="0 0 0.11985" gravcomp="1">
                  <inertial pos="0 0.092 0" mass="0.4" diaginertia="0.0004 0.0003 0.0003"/>
                  <joint name="wrist_3_joint" class="size2"/>
                  <geom class="joint_housing" size="0.046" fromto="0 -0.03 0 0 0.06 0"/>
                  <geom type="cylinder" size="0.04 0.012" pos="0 0.1 0" quat="1 1 0 0" rgba="0.3 0.3 0.3 1"/>
                  <site name="attachment_site" pos="0 0.11655 0" quat="-1 1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <general class="size4" name="shoulder_pan" joint="shoulder_pan_joint"/>
    <general class="size4" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <general class="size3" name="elbow" joint="elbow_joint"/>
    <general class="size2" name="wrist_1" joint="wrist_1_joint"/>
    <general class="size2" name="wrist_2" joint="wrist_2_joint"/>
    <general class="size2" name="wrist_3" joint="wrist_3_joint"/>
  </actuator>
</mujoco>
"""


def _cube_bodies() -> str:
    half = CUBE_SIZE_M / 2
    return "\n".join(
        f"""<body name="cube_{color}" pos="{-3.0} {3.0 + 0.2 * i} -2">
      <freejoint name="cube_{color}_joint"/>
      <geom name="cube_{color}" class="object" type="box" size="{half} {half} {half}" mass="0.05" condim="4"
            rgba="{_f(CUBE_RGBA[color])}"/>
    </body>"""
        for i, color in enumerate(CUBE_COLORS)
    )


def _distractor_bodies() -> str:
    bodies = []
    for k, kind in enumerate(DISTRACTOR_KINDS):
        g = DISTRACTOR_GEOMETRY[kind]
        size = (
            f"{g.radius_m} {g.height_m / 2}" if g.cylinder else f"{g.radius_m} {g.half_y_m} {g.height_m / 2}"
        )
        shape = "cylinder" if g.cylinder else "box"
        for slot in range(MAX_DISTRACTORS):
            name = distractor_body(kind, slot)
            bodies.append(f"""<body name="{name}" pos="-3.5 {3.0 + 0.3 * (k * MAX_DISTRACTORS + slot)} -2">
      <freejoint name="{name}_joint"/>
      <geom name="{name}" class="object" type="{shape}" size="{size}" mass="{g.mass_kg}" rgba="0.8 0.8 0.8 1"/>
    </body>""")
    return "\n".join(bodies)


def _box_walls(shape: BoxShape) -> list[str]:
    """Geoms of one box relative to its body (origin at the table top under the box centre)."""
    g = BOX_GEOMETRY[shape]
    hx, hy = g.half_outer_m
    t, hz = g.wall_m / 2, g.height_m / 2
    mat = ' material="cardboard"' if shape == "cardboard" else ""
    # the floor plate floats 1 mm above the table so the static box never touches the static table
    floor = f'type="cylinder" size="{hx} 0.003"' if g.round else f'type="box" size="{hx} {hy} 0.003"'
    geoms = [f'<geom {floor} pos="0 0 0.004"{mat}/>']
    if g.round:
        n = 16
        half_len = hx * math.tan(math.pi / n) + 0.001
        for k in range(n):
            a = 2 * math.pi * k / n
            r = hx - t
            geoms.append(
                f'<geom type="box" size="{t} {half_len:.5f} {hz}" pos="{r * math.cos(a):.5f} {r * math.sin(a):.5f}'
                f' {hz + 0.001}" euler="0 0 {a:.5f}"/>'
            )
    else:
        geoms += [
            f'<geom type="box" size="{t} {hy} {hz}" pos="{s * (hx - t)} 0 {hz + 0.001}"{mat}/>'
            for s in (1, -1)
        ]
        geoms += [
            f'<geom type="box" size="{hx - 2 * t} {t} {hz}" pos="0 {s * (hy - t)} {hz + 0.001}"{mat}/>'
            for s in (1, -1)
        ]
    return geoms


def _box_bodies() -> str:
    return "\n".join(
        f'<body name="box_{shape}" mocap="true" pos="-3 {-3.0 - 0.5 * i} -2">\n      '
        + "\n      ".join(_box_walls(shape))
        + "\n    </body>"
        for i, shape in enumerate(BOX_SHAPES)
    )


def _look_at(pos: tuple[float, float, float], target: tuple[float, float, float]) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` with the image's up towards +z."""
    fx, fy, fz = (t - p for t, p in zip(target, pos, strict=True))
    n = math.sqrt(fx * fx + fy * fy + fz * fz)
    fx, fy, fz = fx / n, fy / n, fz / n
    xx, xy = fy, -fx  # right = forward x up, in the horizontal plane
    m = math.hypot(xx, xy)
    xx, xy = xx / m, xy / m
    ux, uy, uz = xy * fz, -xx * fz, xx * fy - xy * fx  # up = right x forward
    return _f((xx, xy, 0.0, ux, uy, uz))


def _scene_xml(config: TwinModelConfig) -> str:
    width = max(w for w, _ in (config.size(c) for c in CAMERAS))
    height = max(h for _, h in (config.size(c) for c in CAMERAS))
    (x0, x1), (y0, y1) = TABLE_X_M, TABLE_Y_M
    # upright: image right = -y, image up = +x; turned a quarter (the picture needs a clockwise turn to be upright):
    # image right = -x, image up = -y
    top_axes = "-1 0 0 0 -1 0" if config.top_turned else "0 -1 0 1 0 0"
    return f"""
<mujoco model="vlacell_twin">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{config.timestep_s}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality offsamples="0" numslices="16" numstacks="8"/>
    <global offwidth="{width}" offheight="{height}"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.3 0.3 0.3" specular="0.05 0.05 0.05"/>
  </visual>
  <default>
    <default class="object"><geom contype="1" conaffinity="3" friction="1 0.005 0.0001"/></default>
  </default>
  <asset>
    <texture name="cardboard" type="cube" builtin="flat" rgb1="0.62 0.46 0.30" rgb2="0.55 0.40 0.25"
             mark="random" markrgb="0.48 0.34 0.20" random="0.25" width="64" height="64"/>
    <material name="cardboard" texture="cardboard" specular="0.05" shininess="0.05"/>
  </asset>
  <worldbody>
    <light name="ceiling" pos="0.5 0 2.5" dir="0 0 -1" diffuse="0.45 0.45 0.45" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" pos="0 0 -0.76" rgba="0.28 0.30 0.33 1" class="object"/>
    <geom name="table" type="box" class="object" rgba="0.78 0.77 0.74 1"
          size="{(x1 - x0) / 2} {(y1 - y0) / 2} 0.02" pos="{(x1 + x0) / 2} {(y1 + y0) / 2} -0.02"/>
    <camera name="top" pos="{_f(config.top_position_m)}" xyaxes="{top_axes}" fovy="{config.fovy("top")}"/>
    <camera name="side" pos="0.75 -0.95 0.6" xyaxes="{_look_at((0.75, -0.95, 0.6), (0.6, 0.05, 0.0))}"
            fovy="{config.fovy("side")}"/>
    <frame name="arm_mount"/>
    {_cube_bodies()}
    {_distractor_bodies()}
    {_box_bodies()}
  </worldbody>
</mujoco>
"""


def _arm_spec(config: TwinModelConfig) -> Any:
    """The arm's spec: Menagerie's UR10e if configured and present, else the built-in capsule arm."""
    if config.menagerie_path is not None:
        path = config.menagerie_path / "universal_robots_ur10e" / "ur10e.xml"
        if path.is_file():
            spec = mujoco.MjSpec.from_file(str(path))
            for body in spec.bodies:  # gravity compensation, as on the built-in arm
                body.gravcomp = 1.0
            for geom in spec.geoms:
                if geom.contype or geom.conaffinity:
                    geom.contype, geom.conaffinity = 2, 0
            for light in spec.lights:
                light.castshadow = False
            return spec
        log.warning("no %s: using the built-in capsule UR10e", path)
    return mujoco.MjSpec.from_string(_ARM_XML)


def build_spec(config: TwinModelConfig | None = None) -> Any:
    """The whole cell as a ``mujoco.MjSpec`` (before compiling). Raises ``ValueError`` for a bad model."""
    config = config or TwinModelConfig()
    scene = mujoco.MjSpec.from_string(_scene_xml(config))
    scene.attach(_arm_spec(config), frame=scene.frame("arm_mount"), prefix=ARM_PREFIX)
    hand = mujoco.MjSpec.from_string(_GRIPPER_XML)
    scene.attach(hand, site=scene.site(ARM_PREFIX + "attachment_site"), prefix=HAND_PREFIX)
    scene.camera(HAND_PREFIX + "wrist").fovy = config.fovy("wrist")
    return scene


def build_model(config: TwinModelConfig | None = None) -> Any:
    """Compile the cell into a ``mujoco.MjModel`` (see the module docstring). Raises ``ValueError``."""
    try:
        return build_spec(config).compile()
    except Exception as exc:
        raise ValueError(f"the twin model does not compile: {exc}") from exc
