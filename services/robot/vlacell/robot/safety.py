"""The safety layer: pure functions, always the last step before the robot backend.

Each tick the control loop calls :func:`step` with the latest request, the measured snapshot and the previous
:class:`SafetyState`; it returns what to apply and the next state. Order: latched e-stop, protective stop,
non-finite snapshot, watchdog, non-finite request (each a stop: ramp to zero at the ``stop_*`` decelerations,
gripper left as it is); otherwise speed clamp, workspace, joint-limit guard, singularity scaling and the
acceleration limit. The hard limits (speed, workspace, joint limits, singularity stop) are applied once more
to the final, acceleration-limited twist, so smoothing can never carry the arm through them.

Watchdog: pass the *latest* request received every tick (repeat it until a newer one arrives); it is stale once
``|now_ns - stamp_ns|`` exceeds the timeout. ``None`` means there is nothing to follow: ramp to zero at once.
Twists are base-frame TCP velocities; vectors are float64 numpy arrays; times are ns on one clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from vlacell.contracts.ur10e import JOINT_UPPER_RAD

Vector = np.ndarray[Any, np.dtype[np.float64]]
Clamped = tuple["Twist", list[str]]

#: damping (lambda) of the damped-least-squares solve for predicted joint velocities
JOINT_DLS_DAMPING = 0.05
#: joint speeds toward a limit at or below this (rad/s) are numerical noise, not motion
JOINT_SPEED_EPS_RADPS = 1e-9
#: the acceleration limiter reports a clamp only above this excess (m/s or rad/s per tick)
ACCEL_REASON_EPS = 1e-9
#: UR10e joint limits (base, shoulder, elbow, wrist 1-3): +-2 pi on all but the elbow (+-pi)
UR10E_JOINT_UPPER_RAD: tuple[float, ...] = JOINT_UPPER_RAD
UR10E_JOINT_LOWER_RAD: tuple[float, ...] = tuple(-q for q in UR10E_JOINT_UPPER_RAD)
_RATE_UNITS = ("_mps", "_radps", "_mps2", "_radps2", "_ms")  # SafetyLimits fields that must be positive


def _vector(value: Any, shape: tuple[int, ...], name: str) -> Vector:
    """A read-only float64 copy of ``value``. Raises ``ValueError`` for the wrong shape."""
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


def _check_pairs(what: str, lower: tuple[float, ...], upper: tuple[float, ...], n: int) -> None:
    """Raises ``ValueError`` unless both have ``n`` finite entries and ``lower[i] < upper[i]``."""
    if len(lower) != n or len(upper) != n:
        raise ValueError(f"SafetyLimits: {what} bounds need {n} entries each, got {len(lower)}, {len(upper)}")
    for i, (lo, hi) in enumerate(zip(lower, upper, strict=True)):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"SafetyLimits: {what} bound {i}: need finite lower {lo} < upper {hi}")


def _check_dt(dt_s: float) -> None:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be positive and finite, got {dt_s}")


@dataclass(frozen=True)
class SafetyLimits:
    """Limits of the cell (SI units as named). The constructor raises ``ValueError`` for inconsistent values."""

    workspace_min_m: tuple[float, float, float] = (-1.0, -1.0, 0.0)  # TCP box in the base frame
    workspace_max_m: tuple[float, float, float] = (1.0, 1.0, 1.2)
    max_linear_speed_mps: float = 0.25
    max_angular_speed_radps: float = 1.0
    max_linear_accel_mps2: float = 2.0
    max_angular_accel_radps2: float = 8.0
    stop_linear_decel_mps2: float = 10.0  # watchdog / e-stop / protective stops: stop fast
    stop_angular_decel_radps2: float = 40.0
    joint_lower_rad: tuple[float, ...] = UR10E_JOINT_LOWER_RAD
    joint_upper_rad: tuple[float, ...] = UR10E_JOINT_UPPER_RAD
    joint_margin_rad: float = 0.1
    singularity_slowdown_condition: float = 17.0  # Jacobian condition number where slow-down starts
    singularity_stop_condition: float = 30.0  # ... and where all motion stops
    watchdog_timeout_ms: float = 100.0  # deadman: no fresh command for this long -> ramp to zero
    gripper_min_m: float = 0.0
    gripper_max_m: float = 0.025

    def __post_init__(self) -> None:
        for name in ("workspace_min_m", "workspace_max_m", "joint_lower_rad", "joint_upper_rad"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        _check_pairs("workspace", self.workspace_min_m, self.workspace_max_m, 3)
        _check_pairs("joint", self.joint_lower_rad, self.joint_upper_rad, 6)
        _check_pairs("gripper", (self.gripper_min_m,), (self.gripper_max_m,), 1)
        for name in (f.name for f in fields(self) if f.name.endswith(_RATE_UNITS)):
            if not (math.isfinite(value := getattr(self, name)) and value > 0.0):
                raise ValueError(f"SafetyLimits.{name} must be positive and finite, got {value}")
        half_span = min(u - lo for lo, u in zip(self.joint_lower_rad, self.joint_upper_rad, strict=True)) / 2
        if not 0.0 <= self.joint_margin_rad < half_span:
            raise ValueError(f"SafetyLimits.joint_margin_rad {self.joint_margin_rad} not in [0, {half_span})")
        slow, stop = self.singularity_slowdown_condition, self.singularity_stop_condition
        if not 1.0 <= slow < stop < math.inf:
            raise ValueError(f"SafetyLimits: need 1 <= singularity slow-down {slow} < stop {stop}")


@dataclass(frozen=True, eq=False)
class Twist:
    """TCP velocity in the base frame: linear (m/s) and angular (rad/s), (3,) read-only float64 each.

    May hold NaN/inf (a raw request); the constructor raises ``ValueError`` only for a wrong shape.
    """

    linear_mps: Vector
    angular_radps: Vector

    def __post_init__(self) -> None:
        object.__setattr__(self, "linear_mps", _vector(self.linear_mps, (3,), "linear_mps"))
        object.__setattr__(self, "angular_radps", _vector(self.angular_radps, (3,), "angular_radps"))

    @staticmethod
    def zero() -> Twist:
        """The zero twist."""
        return Twist(np.zeros(3), np.zeros(3))

    def as_vector(self) -> Vector:
        """``[linear; angular]``, (6,)."""
        return np.concatenate([self.linear_mps, self.angular_radps])

    def is_finite(self) -> bool:
        """Whether every component is finite."""
        return bool(np.isfinite(self.as_vector()).all())

    def scaled(self, factor: float) -> Twist:
        """Both parts multiplied by ``factor``."""
        return Twist(self.linear_mps * factor, self.angular_radps * factor)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Twist) and np.array_equal(self.as_vector(), other.as_vector())

    def __hash__(self) -> int:
        return hash(self.as_vector().tobytes())


@dataclass(frozen=True)
class Request:
    """What the executor / teleop asks for this tick. ``gripper_position_m`` None leaves the gripper as it is;
    ``stamp_ns``: when it was issued, on the same clock as ``now_ns``."""

    twist: Twist
    gripper_position_m: float | None
    stamp_ns: int


@dataclass(frozen=True, eq=False)
class RobotSnapshot:
    """Measured state this tick: TCP position (3,) m, joints (6,) rad, Jacobian (6, 6) (rows linear xyz then
    angular xyz, base frame; columns joints). Raises ``ValueError`` for wrong shapes (values are not checked)."""

    tcp_position_m: Vector
    joint_positions_rad: Vector
    jacobian: Vector
    protective_stop: bool = False  # the controller itself stopped (real UR)

    def __post_init__(self) -> None:
        for name, shape in (("tcp_position_m", (3,)), ("joint_positions_rad", (6,)), ("jacobian", (6, 6))):
            object.__setattr__(self, name, _vector(getattr(self, name), shape, name))

    def is_finite(self) -> bool:
        """Whether every measured value is finite."""
        arrays = (self.tcp_position_m, self.joint_positions_rad, self.jacobian)
        return all(bool(np.isfinite(a).all()) for a in arrays)


@dataclass(frozen=True)
class SafetyState:
    """Carried from tick to tick: last applied twist, stamp (ns) of the last accepted fresh request, latched
    e-stop reason (None when clear). Immutable: each :func:`step` returns the next one."""

    applied: Twist = field(default_factory=Twist.zero)
    last_request_ns: int | None = None
    estop_reason: str | None = None

    @staticmethod
    def initial() -> SafetyState:
        """At rest, no request seen, e-stop clear."""
        return SafetyState()


@dataclass(frozen=True)
class SafetyResult:
    """What to apply this tick and why it differs from the request (empty if unchanged). ``stopped``: a stop
    path (e-stop, protective stop, bad snapshot, watchdog, rejected request) or the singularity stop."""

    twist: Twist
    gripper_position_m: float | None
    reasons: tuple[str, ...]
    stopped: bool
    state: SafetyState


def _require_finite(twist: Twist, where: str) -> None:
    if not twist.is_finite():
        raise ValueError(f"{where}: twist must be finite (step() rejects non-finite requests first)")


def reject_non_finite(request: Request) -> str | None:
    """A reason naming every NaN/inf field of the request (twist components, gripper target), else None."""
    bad = [f"linear_mps[{i}]" for i in np.flatnonzero(~np.isfinite(request.twist.linear_mps))]
    bad += [f"angular_radps[{i}]" for i in np.flatnonzero(~np.isfinite(request.twist.angular_radps))]
    if request.gripper_position_m is not None and not math.isfinite(request.gripper_position_m):
        bad.append("gripper_position_m")
    return f"rejected non-finite request: {', '.join(bad)}" if bad else None


def clamp_speed(twist: Twist, limits: SafetyLimits) -> Clamped:
    """Scale linear (m/s) and angular (rad/s) velocity separately down to their norm limits, direction kept.
    Raises ``ValueError`` for a non-finite twist."""
    _require_finite(twist, "clamp_speed")
    parts, reasons = [], []
    for v, limit, what in (
        (twist.linear_mps, limits.max_linear_speed_mps, "linear speed clamped to {} m/s"),
        (twist.angular_radps, limits.max_angular_speed_radps, "angular speed clamped to {} rad/s"),
    ):
        norm = float(np.linalg.norm(v))
        parts.append(v * (limit / norm) if norm > limit else v)
        reasons += [what.format(limit)] if norm > limit else []
    return (Twist(*parts) if reasons else twist), reasons


def clamp_workspace(twist: Twist, tcp_position_m: Vector, dt_s: float, limits: SafetyLimits) -> Clamped:
    """Keep the TCP (m, base frame) in the workspace box over the next ``dt_s`` s, per axis: at/outside a face
    the outward velocity is zeroed; about to cross a face it is reduced to land on the face. Motion inward is
    always allowed. Raises ``ValueError`` for a non-finite twist or position, or ``dt_s <= 0``."""
    _require_finite(twist, "clamp_workspace")
    _check_dt(dt_s)
    p = np.asarray(tcp_position_m, dtype=np.float64)
    if p.shape != (3,) or not np.isfinite(p).all():
        raise ValueError(f"clamp_workspace: tcp_position_m must be 3 finite values, got {p}")
    v, reasons = twist.linear_mps.copy(), list[str]()
    for i, (lo, hi) in enumerate(zip(limits.workspace_min_m, limits.workspace_max_m, strict=True)):
        face, bound = ("+", hi) if v[i] > 0.0 else ("-", lo)
        if v[i] == 0.0 or ((p[i] - bound) * v[i] < 0.0 and (p[i] + v[i] * dt_s - bound) * v[i] <= 0.0):
            continue  # still, or moving toward the face without reaching it this tick
        name = f"{face}{'xyz'[i]} face ({bound:+.3f} m)"
        if (p[i] - bound) * v[i] >= 0.0:
            v[i] = 0.0
            reasons.append(f"workspace: TCP at/outside the {name}, outward velocity zeroed")
        else:
            v[i] = (bound - p[i]) / dt_s
            reasons.append(f"workspace: TCP would cross the {name} this tick, velocity reduced to land on it")
    return (Twist(v, twist.angular_radps) if reasons else twist), reasons


def pose_target_problem(position_m: Any, limits: SafetyLimits) -> str | None:
    """Why a Cartesian pose target must be refused (not clamped into motion): its position (base frame, m) lies
    outside the workspace box, where the arm would only be stopped at the wall. None when it is inside."""
    p = _vector(position_m, (3,), "position_m")
    if not np.all(np.isfinite(p)):
        return "pose target refused: non-finite position"
    low, high = np.array(limits.workspace_min_m), np.array(limits.workspace_max_m)
    outside = [f"{axis} {p[i]:+.3f} m not in [{low[i]:+.3f}, {high[i]:+.3f}]"
               for i, axis in enumerate("xyz") if not low[i] <= p[i] <= high[i]]  # fmt: skip
    return f"pose target refused: outside the workspace ({'; '.join(outside)})" if outside else None


def joint_target_problem(positions_rad: Any, limits: SafetyLimits) -> str | None:
    """Why a joint target must be refused: a joint (rad) outside its range less ``joint_margin_rad``, where the
    guard would only stop it at the margin. None when every joint is inside."""
    q = _vector(positions_rad, (6,), "positions_rad")
    if not np.all(np.isfinite(q)):
        return "joint target refused: non-finite position"
    margin = limits.joint_margin_rad
    outside = [f"joint {i} {q[i]:+.3f} rad not in [{lo + margin:+.3f}, {hi - margin:+.3f}]"
               for i, (lo, hi) in enumerate(zip(limits.joint_lower_rad, limits.joint_upper_rad, strict=True))
               if not lo + margin <= q[i] <= hi - margin]  # fmt: skip
    return f"joint target refused: outside the joint limits ({'; '.join(outside)})" if outside else None


def predicted_joint_velocities(twist: Twist, jacobian: Vector) -> Vector:
    """Joint velocities (rad/s) for ``twist``: damped least squares ``J^T (J J^T + lambda^2 I)^-1 [v; w]``."""
    j = np.asarray(jacobian, dtype=np.float64)
    solved = np.linalg.solve(j @ j.T + JOINT_DLS_DAMPING**2 * np.eye(6), twist.as_vector())
    return np.asarray(j.T @ solved, dtype=np.float64)


def joint_limit_guard(twist: Twist, snapshot: RobotSnapshot, dt_s: float, limits: SafetyLimits) -> Clamped:
    """Scale the whole twist so no joint moves into the ``joint_margin_rad`` band at its limits: a joint already
    in the band whose predicted velocity points toward its limit zeroes the twist; one that would enter the
    band this tick scales the twist so it stops at the band's edge. Motion away from a limit is always free.
    Raises ``ValueError`` for a non-finite twist or ``dt_s <= 0``."""
    _require_finite(twist, "joint_limit_guard")
    _check_dt(dt_s)
    qd = map(float, predicted_joint_velocities(twist, snapshot.jacobian))
    q = map(float, snapshot.joint_positions_rad)
    scale, reasons, m = 1.0, list[str](), limits.joint_margin_rad
    for i, (qi, qdi, lo, hi) in enumerate(
        zip(q, qd, limits.joint_lower_rad, limits.joint_upper_rad, strict=True)
    ):
        if abs(qdi) <= JOINT_SPEED_EPS_RADPS:
            continue
        side, limit, room = ("upper", hi, hi - m - qi) if qdi > 0 else ("lower", lo, qi - (lo + m))
        if room > 0.0 and abs(qdi) * dt_s <= room:
            continue
        scale = 0.0 if room <= 0.0 else min(scale, room / (abs(qdi) * dt_s))
        what = "is inside the margin, twist zeroed" if room <= 0.0 else "would enter the margin, twist scaled"
        reasons.append(
            f"joint limit: joint {i + 1} ({qi:+.3f} rad) toward its {side} limit {limit:+.3f} rad "
            f"(margin {m} rad) {what}"
        )
    return (twist.scaled(scale) if reasons else twist), reasons


def singularity_factor(jacobian: Vector, limits: SafetyLimits) -> tuple[float, float]:
    """(speed factor in [0, 1], condition number of J; inf when singular). Raises ``ValueError`` for a
    non-finite Jacobian."""
    j = np.asarray(jacobian, dtype=np.float64)
    if not np.isfinite(j).all():
        raise ValueError("singularity_factor: the Jacobian must be finite")
    c = float(np.linalg.cond(j))
    slow, stop = limits.singularity_slowdown_condition, limits.singularity_stop_condition
    return (1.0 if c <= slow else 0.0 if c >= stop else (stop - c) / (stop - slow)), c


def singularity_scale(twist: Twist, jacobian: Vector, limits: SafetyLimits) -> Clamped:
    """Slow down near singularities by the Jacobian condition number c (``np.linalg.cond``, rows in m and rad
    mixed): unchanged up to the slow-down condition, scaled linearly from 1 there to 0 at the stop condition,
    zero beyond.

    A conservative simplification of MoveIt Servo, which slows/stops only motion *toward* worse conditioning:
    here every direction is slowed, so at c >= stop the arm cannot leave by Cartesian motion (jog its joints).
    Raises ``ValueError`` for a non-finite twist or Jacobian.
    """
    _require_finite(twist, "singularity_scale")
    return _singularity_scaled(twist, *singularity_factor(jacobian, limits), limits)


def _singularity_scaled(twist: Twist, factor: float, c: float, limits: SafetyLimits) -> Clamped:
    """Apply a :func:`singularity_factor` result (computed once per tick)."""
    if factor == 1.0 or twist == Twist.zero():
        return twist, []
    if factor == 0.0:
        return Twist.zero(), [
            f"singularity: condition {c:.1f} >= {limits.singularity_stop_condition}, stopped"
        ]
    return twist.scaled(factor), [
        f"singularity: condition {c:.1f} > {limits.singularity_slowdown_condition}, slowed"
    ]


def limit_acceleration(
    target: Twist, previous: Twist, dt_s: float, max_linear_mps2: float, max_angular_radps2: float
) -> Clamped:
    """Move from ``previous`` toward ``target`` by at most ``max * dt_s`` per tick (norm of the change vector,
    linear and angular separately); ``target`` exactly once within one step. A reason only for a clamp by more
    than ``ACCEL_REASON_EPS``. Raises ``ValueError`` for non-finite twists or ``dt_s <= 0``."""
    _require_finite(target, "limit_acceleration")
    _require_finite(previous, "limit_acceleration")
    _check_dt(dt_s)
    parts, reasons = [], []
    for tgt, prev, max_accel, what in (
        (target.linear_mps, previous.linear_mps, max_linear_mps2, "linear accel limited to {} m/s^2"),
        (
            target.angular_radps,
            previous.angular_radps,
            max_angular_radps2,
            "angular accel limited to {} rad/s^2",
        ),
    ):
        delta = tgt - prev
        norm, step_limit = float(np.linalg.norm(delta)), max_accel * dt_s
        parts.append(tgt if norm <= step_limit else prev + delta * (step_limit / norm))
        reasons += [what.format(max_accel)] if norm - step_limit > ACCEL_REASON_EPS else []
    return Twist(*parts), reasons


def ramp_to_zero(twist: Twist, dt_s: float, limits: SafetyLimits) -> Twist:
    """One tick of a stop at the ``stop_*`` decelerations; exactly zero once within one tick's step.
    Raises ``ValueError`` for a non-finite twist or ``dt_s <= 0``."""
    lin, ang = limits.stop_linear_decel_mps2, limits.stop_angular_decel_radps2
    return limit_acceleration(Twist.zero(), twist, dt_s, lin, ang)[0]


def clamp_gripper(position_m: float | None, limits: SafetyLimits) -> tuple[float | None, list[str]]:
    """Clip a gripper target (m) to ``[gripper_min_m, gripper_max_m]``; None stays None. A non-finite target
    becomes None (gripper left as it is) with a reason. Never raises."""
    if position_m is None:
        return None, []
    if not math.isfinite(position_m):
        return None, [f"gripper target {position_m} is not finite, gripper left as it is"]
    clipped = min(max(position_m, limits.gripper_min_m), limits.gripper_max_m)
    if clipped == position_m:
        return position_m, []
    return clipped, [
        f"gripper target {position_m} m clamped to [{limits.gripper_min_m}, {limits.gripper_max_m}] m"
    ]


def is_stale(stamp_ns: int, now_ns: int, limits: SafetyLimits) -> bool:
    """Whether a stamp is more than the watchdog timeout away from ``now_ns``, in the past or the future."""
    return abs(now_ns - stamp_ns) / 1e6 > limits.watchdog_timeout_ms


def watchdog_expired(state: SafetyState, now_ns: int, limits: SafetyLimits) -> bool:
    """Whether no fresh request was accepted within the watchdog timeout (or none ever was)."""
    return state.last_request_ns is None or is_stale(state.last_request_ns, now_ns, limits)


def trigger_estop(state: SafetyState, reason: str) -> SafetyState:
    """Latch the e-stop; an already latched one keeps its first reason. Raises ``ValueError`` for an empty
    reason."""
    if not reason:
        raise ValueError("an e-stop needs a reason")
    return state if state.estop_reason is not None else replace(state, estop_reason=reason)


def reset_estop(state: SafetyState) -> SafetyState:
    """Clear a latched e-stop (the only way to). The next fresh request resumes motion, acceleration-limited
    from the applied twist (zero once the e-stop ramp has finished)."""
    return replace(state, estop_reason=None)


def _hard_limits(
    twist: Twist,
    snapshot: RobotSnapshot,
    singular: tuple[float, float] | None,
    dt_s: float,
    limits: SafetyLimits,
) -> Clamped:
    """Speed, workspace, joint limits and the singularity stop, each of which only shrinks the twist. With a
    non-finite snapshot (``singular`` None: no singularity factor) only the speed clamp."""
    twist, reasons = clamp_speed(twist, limits)
    if singular is None:
        return twist, reasons
    twist, more = clamp_workspace(twist, snapshot.tcp_position_m, dt_s, limits)
    reasons += more
    twist, more = joint_limit_guard(twist, snapshot, dt_s, limits)
    reasons += more
    if singular[0] == 0.0:
        twist, more = _singularity_scaled(twist, *singular, limits)
        reasons += more
    return twist, reasons


def _stop_reason(
    request: Request | None, snapshot: RobotSnapshot, state: SafetyState, limits: SafetyLimits, now_ns: int
) -> str | None:
    if state.estop_reason is not None:
        return f"e-stop latched: {state.estop_reason}"
    if snapshot.protective_stop:
        return "protective stop"
    if not snapshot.is_finite():
        return "non-finite robot snapshot"
    if request is None or is_stale(request.stamp_ns, now_ns, limits):
        last = state.last_request_ns if request is None else request.stamp_ns
        if last is None:
            return "watchdog: no command received"
        if last > now_ns:
            return f"watchdog: command stamped {(last - now_ns) / 1e6:.0f} ms in the future (clocks disagree)"
        return f"watchdog: no command for {(now_ns - last) / 1e6:.0f} ms"
    return reject_non_finite(request)


def step(
    request: Request | None,
    snapshot: RobotSnapshot,
    state: SafetyState,
    limits: SafetyLimits,
    now_ns: int,
    dt_s: float,
) -> SafetyResult:
    """One control tick (see the module docstring for the order and the watchdog).

    ``request``: the latest request (repeat it every tick) or None; ``now_ns``: same clock as its stamp;
    ``dt_s``: the control period, s. Raises ``ValueError`` for ``dt_s <= 0`` or a non-finite
    ``state.applied`` (which step never produces).
    """
    _check_dt(dt_s)
    stop_reason = _stop_reason(request, snapshot, state, limits, now_ns)
    singular = singularity_factor(snapshot.jacobian, limits) if snapshot.is_finite() else None
    singular_stop = singular is not None and singular[0] == 0.0
    if stop_reason is not None or request is None or singular is None:
        twist, reasons = _hard_limits(
            ramp_to_zero(state.applied, dt_s, limits), snapshot, singular, dt_s, limits
        )
        reasons = list(dict.fromkeys([stop_reason or "watchdog: no command", *reasons]))
        return SafetyResult(twist, None, tuple(reasons), True, replace(state, applied=twist))
    target, reasons = _hard_limits(request.twist, snapshot, singular, dt_s, limits)
    target, more = _singularity_scaled(target, *singular, limits)
    lin, ang = limits.max_linear_accel_mps2, limits.max_angular_accel_radps2
    smoothed, smoothing = limit_acceleration(target, state.applied, dt_s, lin, ang)
    twist, final = _hard_limits(smoothed, snapshot, singular, dt_s, limits)
    gripper, gripping = clamp_gripper(request.gripper_position_m, limits)
    last = request.stamp_ns if state.last_request_ns is None else max(state.last_request_ns, request.stamp_ns)
    reasons = list(dict.fromkeys([*reasons, *more, *smoothing, *final, *gripping]))
    next_state = replace(state, applied=twist, last_request_ns=last)
    return SafetyResult(twist, gripper, tuple(reasons), singular_stop, next_state)
