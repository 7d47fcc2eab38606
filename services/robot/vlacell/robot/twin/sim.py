"""The twin's simulation: physics, twist control through differential IK, task checks and camera frames.

:class:`TwinSim` is single-threaded: build it, reset it and call every method from one thread (MuJoCo's
``MjData`` and each OpenGL context belong to one thread). Frames: robot base frame (= MuJoCo world), metres,
radians, seconds.

Control, once per control period (default 8 ms = 4 physics steps of 2 ms, 125 Hz): the commanded TCP twist
is mapped to joint velocities by damped least squares on the TCP site Jacobian, ``qd = J^T (J J^T + l^2 I)^-1
v``, scaled down as a whole if a joint would exceed the UR10e's speed limits, and integrated into the targets
of the arm's position servos. The targets never lead the measured joints by more than ``max_lead_rad``, so a
blocked arm does not wind up. The finger targets move towards the commanded opening at ``gripper_speed_mps``.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import sys
import time
from typing import Any, Self

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from vlacell.contracts.scenario import (
    BOX_GEOMETRY,
    BOX_SHAPES,
    CUBE_COLORS,
    CUBE_SIZE_M,
    DISTRACTOR_KINDS,
    MAX_DISTRACTORS,
    CubeColor,
    DistractorKind,
    Scenario,
)
from vlacell.robot.backends.base import BackendError, BackendState, Vector
from vlacell.robot.twin import model as tm

#: UR10e joint speed limits (rad/s): 120 deg/s for base and shoulder, 180 deg/s for the others
JOINT_SPEED_LIMITS_RADPS = np.radians([120.0, 120.0, 180.0, 180.0, 180.0, 180.0])
_PARK_CUBE = (-3.0, 3.0, -2.0)
_PARK_BOX = (-3.0, -3.0, -2.0)
_PARK_DISTRACTOR = (-3.5, 3.0, -2.0)
_HALF = CUBE_SIZE_M / 2
#: an injected slip starts once a held cube's bottom is this far above the table (m) ...
SLIP_HEIGHT_M = 0.05
#: ... and the finger pads have (almost) no friction for this long (s of simulated time)
SLIP_DURATION_S = 0.4
_SLIP_FRICTION = 0.01

log = logging.getLogger(__name__)


#: fraction of the kv / kp velocity feed-forward per arm joint (shoulder pan, lift, elbow, wrists 1-3). Wrist 1
#: carries the arm's pitch through every vertical move: without a lead (a little more than its own lag, for the
#: coupling with the elbow) it lags, the TCP tilts, and the measured TCP speed overshoots the command by up to
#: 65 % (a 0.25 m/s descent); with this lead, by at most 8 % over the moves of the twin's speed test. Wrists 2
#: and 3 carry no load worth leading.
SERVO_LEAD_FRACTION = np.array([1.0, 1.0, 1.0, 1.2, 0.0, 0.0])


class TwinError(BackendError):
    """The twin cannot do what was asked (no OpenGL context, a diverged simulation, an unknown object)."""


class TwinConfig(BaseModel):
    """How the twin runs.

    - ``model``: what the MuJoCo model is built from (cameras, Menagerie path, physics timestep).
    - ``control_period_s``: one :meth:`TwinSim.step`; a whole multiple of the physics timestep.
    - ``ik_damping``: the damped-least-squares damping (m, rad mixed; 0.02 changes the smallest singular
      value of the UR10e's Jacobian in its usual workspace by < 1 %).
    - ``max_lead_rad``: how far a joint target may lead the measured joint.
    - ``gripper_speed_mps``: finger speed (each finger; the Hand-E does 20-150 mm/s).
    - ``settle_s``: simulated time run at reset so objects come to rest before time starts at 0.
    - ``stamp_epoch_ns``: added to the simulated time for ``BackendState.stamp_ns``; None = the Unix time at
      reset (but never before the last stamp of the previous episode), so stamps look like real measurement
      stamps, advance with simulated time and never go backwards across resets.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    model: tm.TwinModelConfig = Field(default_factory=tm.TwinModelConfig)
    control_period_s: float = Field(default=0.008, gt=0.0, le=0.1)
    ik_damping: float = Field(default=0.02, ge=0.0, le=1.0)
    max_lead_rad: float = Field(default=0.25, gt=0.0)
    gripper_speed_mps: float = Field(default=0.1, gt=0.0, le=1.0)
    settle_s: float = Field(default=0.3, ge=0.0, le=10.0)
    stamp_epoch_ns: int | None = Field(default=None, ge=0)

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return round(self.control_period_s / self.model.timestep_s)

    @model_validator(mode="after")
    def _check_period(self) -> Self:
        ratio = self.control_period_s / self.model.timestep_s
        if ratio < 0.999 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"control_period_s ({self.control_period_s}) must be a whole multiple of the physics timestep "
                f"({self.model.timestep_s})"
            )
        return self


def _offscreen_platform() -> None:
    """Make ``mujoco.Renderer`` use the platform ``MUJOCO_GL`` names (egl, osmesa) even if ``mujoco`` was
    imported before the variable was set and so picked GLFW, which needs a display."""
    wanted = os.environ.get("MUJOCO_GL", "").strip().lower()
    gl_context: Any = getattr(sys.modules.get(mujoco.Renderer.__module__), "gl_context", None)
    current = getattr(gl_context, "GLContext", None)
    if (
        wanted not in ("egl", "osmesa")
        or current is None
        or current.__module__.startswith(f"mujoco.{wanted}")
    ):
        return
    gl_context.GLContext = importlib.import_module(f"mujoco.{wanted}").GLContext
    log.warning(
        "mujoco was imported before MUJOCO_GL=%s was set; switched its renderer from %s", wanted, current
    )


def _xyzw(wxyz: Any) -> Vector:
    """(w, x, y, z) -> (x, y, z, w) with w >= 0."""
    q = np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]], dtype=np.float64)
    return -q if q[3] < 0 else q


class TwinSim:
    """The MuJoCo twin of the cell. Single-threaded (see the module docstring). Call :meth:`reset` first."""

    def __init__(self, config: TwinConfig | None = None) -> None:
        """Build the model (raises :class:`TwinError` if it does not compile). No OpenGL until :meth:`render`."""
        self.config = config or TwinConfig()
        try:
            self.model = tm.build_model(self.config.model)
        except ValueError as exc:
            raise TwinError(str(exc)) from exc
        self.data = mujoco.MjData(self.model)
        m = self.model
        joints = [m.joint(name) for name in tm.ARM_JOINTS]
        self._qadr = np.array([m.jnt_qposadr[j.id] for j in joints])
        self._dadr = np.array([m.jnt_dofadr[j.id] for j in joints])
        self._act = np.array([m.actuator(name).id for name in tm.ARM_ACTUATORS])
        self._qrange = np.array([m.jnt_range[j.id] for j in joints])
        fingers = [m.joint(name) for name in tm.FINGER_JOINTS]
        self._fadr = np.array([m.jnt_qposadr[j.id] for j in fingers])
        self._fact = np.array([m.actuator(name).id for name in tm.FINGER_ACTUATORS])
        self._tcp = m.site(tm.TCP_SITE).id
        # seconds of lead per rad/s: kv / kp of each arm servo (force = kp (ctrl - q) - kv qd), on the three
        # heavy joints only: the light wrist servos ring with it (measured), so they keep their ~0.1 s lag
        self._servo_lead_s = (
            -m.actuator_biasprm[self._act, 2] / m.actuator_gainprm[self._act, 0] * SERVO_LEAD_FRACTION
        )
        self._pads = tuple(m.geom(name).id for name in tm.PADS)
        self._table = m.geom("table").id
        self._cube_body = {c: m.body(f"cube_{c}").id for c in CUBE_COLORS}
        self._cube_geom = {c: m.geom(f"cube_{c}").id for c in CUBE_COLORS}
        self._cube_qadr = {c: m.jnt_qposadr[m.joint(f"cube_{c}_joint").id] for c in CUBE_COLORS}
        self._cube_dadr = {c: m.jnt_dofadr[m.joint(f"cube_{c}_joint").id] for c in CUBE_COLORS}
        self._box_mocap = {s: m.body_mocapid[m.body(f"box_{s}").id] for s in BOX_SHAPES}
        self._box_geoms = {s: np.flatnonzero(m.geom_bodyid == m.body(f"box_{s}").id) for s in BOX_SHAPES}
        # per kind, per slot: (body id, geom id, qpos address)
        self._distractor_slots: dict[DistractorKind, list[tuple[int, int, int]]] = {
            kind: [
                (
                    m.body(tm.distractor_body(kind, slot)).id,
                    m.geom(tm.distractor_body(kind, slot)).id,
                    int(m.jnt_qposadr[m.joint(tm.distractor_body(kind, slot) + "_joint").id]),
                )
                for slot in range(MAX_DISTRACTORS)
            ]
            for kind in DISTRACTOR_KINDS
        }
        self._distractor_bodies: list[int] = []
        self._contype = m.geom_contype.copy()
        self._pad_friction = m.geom_friction[list(self._pads), 0].copy()
        self._light = m.light("ceiling").id
        self._light_diffuse = m.light_diffuse[self._light].copy()
        self._table_rgba = m.geom_rgba[self._table].copy()
        self._static_cams = {name: m.camera(name).id for name in ("top", "side")}
        self._cam_pos = {name: m.cam_pos[cid].copy() for name, cid in self._static_cams.items()}
        self._slips_left = 0
        self._slip_until_s: float | None = None
        self._conaffinity = m.geom_conaffinity.copy()
        self._jp = np.zeros((3, m.nv))
        self._jr = np.zeros((3, m.nv))
        self._vel = np.zeros(6)
        self._quat = np.zeros(4)
        self._renderers: dict[tuple[int, int], Any] = {}
        self._scenario: Scenario | None = None
        self._q_target: Vector = np.zeros(6)
        self._grip_target = tm.FINGER_RANGE_M[1]
        self._grip_setpoint = tm.FINGER_RANGE_M[1]
        self._epoch_ns = 0
        self._stamp_end_ns = 0

    # -- scenario ------------------------------------------------------------------------------------------

    @property
    def scenario(self) -> Scenario:
        """The scenario of the last reset. Raises :class:`TwinError` before the first reset."""
        if self._scenario is None:
            raise TwinError("the twin has not been reset yet: call reset(scenario) first")
        return self._scenario

    def reset(self, scenario: Scenario) -> None:
        """Place the scenario's cubes, box and distractors, park the others, set the arm's joints, open the
        gripper, run ``settle_s`` of physics, then start the clock at 0. Warning counters start from zero."""
        m, d = self.model, self.data
        self._stamp_end_ns = self._epoch_ns + round(d.time * 1e9)
        mujoco.mj_resetData(m, d)
        active = {c.color: c for c in scenario.cubes}
        for i, color in enumerate(CUBE_COLORS):
            adr, geom, body = self._cube_qadr[color], self._cube_geom[color], self._cube_body[color]
            spec = active.get(color)
            if spec is None:
                d.qpos[adr : adr + 3] = (_PARK_CUBE[0], _PARK_CUBE[1] + 0.2 * i, _PARK_CUBE[2])
                d.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
                m.geom_contype[geom] = m.geom_conaffinity[geom] = 0
                m.body_gravcomp[body] = 1.0  # parked cubes float, touching nothing
            else:
                yaw = spec.yaw_rad / 2
                d.qpos[adr : adr + 3] = (*spec.position_m, _HALF)
                d.qpos[adr + 3 : adr + 7] = (math.cos(yaw), 0.0, 0.0, math.sin(yaw))
                m.geom_contype[geom], m.geom_conaffinity[geom] = self._contype[geom], self._conaffinity[geom]
                m.body_gravcomp[body] = 0.0
        for i, shape in enumerate(BOX_SHAPES):
            geoms = self._box_geoms[shape]
            if shape == scenario.box.shape:
                d.mocap_pos[self._box_mocap[shape]] = (*scenario.box.position_m, 0.0)
                half_yaw = scenario.box.yaw_rad / 2
                d.mocap_quat[self._box_mocap[shape]] = (math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw))
                m.geom_contype[geoms], m.geom_conaffinity[geoms] = (
                    self._contype[geoms],
                    self._conaffinity[geoms],
                )
                if shape != "cardboard":
                    m.geom_rgba[geoms] = tm.BOX_RGBA[scenario.box.color]
            else:
                d.mocap_pos[self._box_mocap[shape]] = (_PARK_BOX[0], _PARK_BOX[1] - 0.5 * i, _PARK_BOX[2])
                m.geom_contype[geoms] = m.geom_conaffinity[geoms] = 0
        self._place_distractors(scenario)
        self._apply_appearance(scenario)
        self._end_slip()
        self._slips_left = scenario.grasp_slips
        self._q_target = np.array(scenario.start_joints_rad, dtype=np.float64)
        d.qpos[self._qadr] = self._q_target
        d.ctrl[self._act] = self._q_target
        self._grip_target = self._grip_setpoint = tm.FINGER_RANGE_M[1]
        d.qpos[self._fadr] = self._grip_setpoint
        d.ctrl[self._fact] = self._grip_setpoint
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=round(self.config.settle_s / m.opt.timestep))
        d.time = 0.0
        self._refresh()
        epoch = self.config.stamp_epoch_ns
        # None: Unix time, but never before the end of the previous episode (stamps only move forwards)
        self._epoch_ns = max(time.time_ns(), self._stamp_end_ns) if epoch is None else epoch
        self._scenario = scenario

    def _place_distractors(self, scenario: Scenario) -> None:
        """Stand the scenario's distractors on the table (the n-th of a kind in that kind's n-th slot) and park
        every other slot, collisions off."""
        m, d = self.model, self.data
        wanted: dict[DistractorKind, list[int]] = {kind: [] for kind in DISTRACTOR_KINDS}
        for i, spec in enumerate(scenario.distractors):
            wanted[spec.kind].append(i)
        self._distractor_bodies = [0] * len(scenario.distractors)
        n = 0
        for kind, slots in self._distractor_slots.items():
            for slot, (body, geom, adr) in enumerate(slots):
                if slot < len(wanted[kind]):
                    spec = scenario.distractors[wanted[kind][slot]]
                    half_yaw = spec.yaw_rad / 2
                    d.qpos[adr : adr + 3] = (*spec.position_m, spec.geometry.height_m / 2)
                    d.qpos[adr + 3 : adr + 7] = (math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw))
                    m.geom_contype[geom], m.geom_conaffinity[geom] = (
                        self._contype[geom],
                        self._conaffinity[geom],
                    )
                    m.geom_rgba[geom] = tm.DISTRACTOR_RGBA[spec.color]
                    m.body_gravcomp[body] = 0.0
                    self._distractor_bodies[wanted[kind][slot]] = body
                else:
                    d.qpos[adr : adr + 3] = (
                        _PARK_DISTRACTOR[0],
                        _PARK_DISTRACTOR[1] + 0.3 * n,
                        _PARK_DISTRACTOR[2],
                    )
                    d.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
                    m.geom_contype[geom] = m.geom_conaffinity[geom] = 0
                    m.body_gravcomp[body] = 1.0
                n += 1

    def _apply_appearance(self, scenario: Scenario) -> None:
        """Light, table colour and static camera positions for this scenario (the defaults when unset)."""
        m, look = self.model, scenario.appearance
        m.light_diffuse[self._light] = self._light_diffuse * look.light_scale
        m.geom_rgba[self._table] = (*look.table_rgb, 1.0) if look.table_rgb is not None else self._table_rgba
        for name, cid in self._static_cams.items():
            m.cam_pos[cid] = self._cam_pos[name] + np.asarray(look.camera_shift_m)

    def _end_slip(self) -> None:
        self.model.geom_friction[list(self._pads), 0] = self._pad_friction
        self._slip_until_s = None

    def _inject_slip(self) -> None:
        """After a physics step: start an injected slip when one is due and a cube is held high enough; end a
        slip whose time is up."""
        d = self.data
        if self._slip_until_s is not None:
            if d.time >= self._slip_until_s:
                self._end_slip()
            return
        if self._slips_left <= 0 or self._scenario is None:
            return
        for cube in self._scenario.cubes:
            if d.xpos[self._cube_body[cube.color]][2] - _HALF < SLIP_HEIGHT_M:
                continue
            if self.task_status(cube.color)[0]:
                self.model.geom_friction[list(self._pads), 0] = _SLIP_FRICTION
                self._slip_until_s = d.time + SLIP_DURATION_S
                self._slips_left -= 1
                log.info("injected grasp slip: the %s cube slips out (%d left)", cube.color, self._slips_left)
                return

    # -- control -------------------------------------------------------------------------------------------

    def step(self, linear_mps: Any, angular_radps: Any, gripper_position_m: float | None = None) -> None:
        """Run one control period tracking this TCP twist (base frame, m/s and rad/s) with the gripper moving
        towards ``gripper_position_m`` of opening per finger (clipped to 0..0.025 m; None = keep the last).

        Raises ``ValueError`` for a non-finite or wrongly shaped twist, :class:`TwinError` before a reset."""
        twist = np.concatenate([np.asarray(linear_mps, np.float64), np.asarray(angular_radps, np.float64)])
        if twist.shape != (6,) or not np.all(np.isfinite(twist)):
            raise ValueError(f"the twist must be 3 + 3 finite floats, got {linear_mps!r}, {angular_radps!r}")
        if self._scenario is None:
            raise TwinError("the twin has not been reset yet: call reset(scenario) first")
        m, d, dt = self.model, self.data, self.config.control_period_s
        jac = self._jacobian()
        lam2 = self.config.ik_damping**2
        qd = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), twist)
        over = float(np.max(np.abs(qd) / JOINT_SPEED_LIMITS_RADPS))
        if over > 1.0:
            qd /= over
        q = d.qpos[self._qadr]
        lead = self.config.max_lead_rad
        target = np.clip(self._q_target + qd * dt, q - lead, q + lead)
        target = np.clip(target, self._qrange[:, 0], self._qrange[:, 1])
        # Velocity feed-forward: a position servo with damping kv lags a moving target by (kv / kp) * qd; adding
        # that lead makes the joints track without lag, so a commanded stop is a stop (not a 0.1 s coast).
        qd_target = (target - self._q_target) / dt
        self._q_target = target
        d.ctrl[self._act] = target + self._servo_lead_s * qd_target
        if gripper_position_m is not None:
            if not math.isfinite(gripper_position_m):
                raise ValueError(f"gripper_position_m must be finite, got {gripper_position_m}")
            self._grip_target = min(max(gripper_position_m, tm.FINGER_RANGE_M[0]), tm.FINGER_RANGE_M[1])
        delta = self._grip_target - self._grip_setpoint
        self._grip_setpoint += math.copysign(min(abs(delta), self.config.gripper_speed_mps * dt), delta)
        d.ctrl[self._fact] = self._grip_setpoint
        mujoco.mj_step(m, d, nstep=self.config.substeps)
        self._refresh()
        self._inject_slip()

    def hold(self) -> None:
        """Stop the arm where it is now: the joint targets become the measured joints (the servos brake)."""
        self._q_target = self.data.qpos[self._qadr].copy()
        self.data.ctrl[self._act] = self._q_target

    def _refresh(self) -> None:
        """Bring positions, cameras and velocities up to date with qpos/qvel after the last physics step."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        mujoco.mj_comVel(m, d)

    def _jacobian(self) -> Vector:
        mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, self._tcp)
        return np.vstack([self._jp[:, self._dadr], self._jr[:, self._dadr]])

    # -- measurement ---------------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated seconds since the end of the last reset."""
        return float(self.data.time)

    def state(self) -> BackendState:
        """The measured state now (fresh arrays). ``gripper_position_m`` is the mean opening of the two fingers;
        ``protective_stop`` is set once MuJoCo had to reset a diverged simulation (until the next reset)."""
        m, d = self.model, self.data
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[self._tcp])
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, self._tcp, self._vel, 0)
        diverged = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0 or not np.all(np.isfinite(d.qpos))
        return BackendState(
            stamp_ns=self._epoch_ns + round(d.time * 1e9),
            joint_positions_rad=d.qpos[self._qadr].copy(),
            joint_velocities_radps=d.qvel[self._dadr].copy(),
            tcp_position_m=d.site_xpos[self._tcp].copy(),
            tcp_orientation_xyzw=_xyzw(self._quat),
            tcp_linear_mps=self._vel[3:].copy(),
            tcp_angular_radps=self._vel[:3].copy(),
            gripper_position_m=float(np.mean(d.qpos[self._fadr])),
            jacobian=self._jacobian(),
            protective_stop=bool(diverged),
        )

    def object_poses(self) -> dict[str, tuple[Vector, Vector]]:
        """Pose of each scenario cube (``cube_<color>``), of the ``box`` and of each distractor
        (``distractor_<i>``, i its index in the scenario): (position xyz m, quaternion xyzw)."""
        d = self.data
        poses = {
            f"cube_{c.color}": (
                d.xpos[self._cube_body[c.color]].copy(),
                _xyzw(d.xquat[self._cube_body[c.color]]),
            )
            for c in self.scenario.cubes
        }
        mocap = self._box_mocap[self.scenario.box.shape]
        poses["box"] = (d.mocap_pos[mocap].copy(), _xyzw(d.mocap_quat[mocap]))
        for i, body in enumerate(self._distractor_bodies):
            poses[f"distractor_{i}"] = (d.xpos[body].copy(), _xyzw(d.xquat[body]))
        return poses

    def task_status(self, cube_color: CubeColor) -> tuple[bool, bool]:
        """``(grasped, in_box)`` for the cube of that colour.

        - grasped: the cube touches both finger pads, does not touch the table and its bottom is >= 5 mm above
          the table top.
        - in_box: the cube's centre is inside the box's walls (1 cm clear of them, in the box's own frame, so a
          turned box counts as turned) and below their top, and it moves < 5 cm/s.

        Raises ``KeyError`` if the scenario has no such cube."""
        self.scenario.cube(cube_color)
        d = self.data
        geom = self._cube_geom[cube_color]
        pairs = d.contact.geom[: d.ncon]
        partners = set(pairs[pairs[:, 0] == geom, 1].tolist()) | set(pairs[pairs[:, 1] == geom, 0].tolist())
        pos = d.xpos[self._cube_body[cube_color]]
        lifted = pos[2] - _HALF >= 0.005 and self._table not in partners
        grasped = lifted and all(pad in partners for pad in self._pads)
        box = self.scenario.box
        dadr = self._cube_dadr[cube_color]
        speed = float(np.linalg.norm(d.qvel[dadr : dadr + 3]))
        inside = box.holds(float(pos[0]), float(pos[1]), 0.01)
        in_box = inside and pos[2] < BOX_GEOMETRY[box.shape].height_m and speed < 0.05
        return bool(grasped), bool(in_box)

    def warnings(self) -> dict[str, int]:
        """MuJoCo's non-zero warning counters since the last reset, by name (``mjWARN_CONTACTFULL``, ...)."""
        return {
            w.name: int(self.data.warning[int(w)].number)
            for w in mujoco.mjtWarning.__members__.values()
            if w.name != "mjNWARNING" and self.data.warning[int(w)].number > 0
        }

    # -- cameras -------------------------------------------------------------------------------------------

    def render(self, camera: tm.CameraName) -> np.ndarray[Any, np.dtype[np.uint8]]:
        """An RGB frame (height, width, 3) uint8 from ``top``, ``side`` or ``wrist`` at the configured size.

        One renderer (one OpenGL context, ``MUJOCO_GL`` = ``egl`` by default, or ``osmesa``) per frame size,
        created on first use and reused. Raises ``ValueError`` for an unknown camera, :class:`TwinError` if no
        OpenGL context can be made."""
        if camera not in tm.CAMERA_IDS:
            raise ValueError(f"unknown camera {camera!r} (known: {', '.join(tm.CAMERAS)})")
        size = self.config.model.size(camera)
        renderer = self._renderers.get(size)
        if renderer is None:
            try:
                _offscreen_platform()
                renderer = mujoco.Renderer(self.model, height=size[1], width=size[0])
            except Exception as exc:
                raise TwinError(
                    f"cannot create an offscreen OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}; it must be"
                    f" set before mujoco is first imported): {exc}"
                ) from exc
            self._renderers[size] = renderer
        renderer.update_scene(self.data, camera=tm.CAMERA_IDS[camera])
        frame: np.ndarray[Any, np.dtype[np.uint8]] = renderer.render()
        return frame

    def close(self) -> None:
        """Release the OpenGL contexts (idempotent). The sim still steps afterwards; render makes new ones."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
