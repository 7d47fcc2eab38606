"""The safety layer: every pure function table-driven, the composed step on fake time, random properties."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from vlacell.robot.safety import (
    ACCEL_REASON_EPS,
    JOINT_DLS_DAMPING,
    Request,
    RobotSnapshot,
    SafetyLimits,
    SafetyResult,
    SafetyState,
    Twist,
    clamp_gripper,
    clamp_speed,
    clamp_workspace,
    is_stale,
    joint_limit_guard,
    joint_target_problem,
    limit_acceleration,
    pose_target_problem,
    predicted_joint_velocities,
    ramp_to_zero,
    reject_non_finite,
    reset_estop,
    singularity_factor,
    singularity_scale,
    step,
    trigger_estop,
    watchdog_expired,
)

LIMITS = SafetyLimits()
NAN, INF = math.nan, math.inf
MS = 1_000_000  # ns
T0 = 1_700_000_000_000_000_000  # ns, wall clock-like origin
UPPER, LOWER = np.array(LIMITS.joint_upper_rad), np.array(LIMITS.joint_lower_rad)


def tw(lin: Any = (0.0, 0.0, 0.0), ang: Any = (0.0, 0.0, 0.0)) -> Twist:
    return Twist(np.asarray(lin, dtype=np.float64), np.asarray(ang, dtype=np.float64))


def snap(
    tcp: Any = (0.0, 0.0, 0.6), q: Any = (0.0,) * 6, jac: Any = None, protective_stop: bool = False
) -> RobotSnapshot:
    jacobian = np.eye(6) if jac is None else jac
    return RobotSnapshot(
        np.asarray(tcp, float), np.asarray(q, float), np.asarray(jacobian, float), protective_stop
    )


def cond_jacobian(c: float) -> np.ndarray[Any, np.dtype[np.float64]]:
    """A diagonal Jacobian with condition number ``c`` (inf: singular)."""
    return np.diag([1.0, 1.0, 1.0, 1.0, 1.0, 0.0 if math.isinf(c) else 1.0 / c])


def req(
    lin: Any = (0.1, 0.0, 0.0), ang: Any = (0.0, 0.0, 0.0), gripper: float | None = None, stamp: int = T0
) -> Request:
    return Request(tw(lin, ang), gripper, stamp)


def norm(v: Any) -> float:
    return float(np.linalg.norm(v))


# --- limits and value types -------------------------------------------------------------------------------


def test_default_limits_are_the_ur10e_joint_ranges() -> None:
    assert LIMITS.joint_upper_rad == (
        2 * math.pi,
        2 * math.pi,
        math.pi,
        2 * math.pi,
        2 * math.pi,
        2 * math.pi,
    )
    assert LIMITS.joint_lower_rad == tuple(-q for q in LIMITS.joint_upper_rad)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"workspace_min_m": (1.0, -1.0, 0.0)}, "workspace bound 0"),
        ({"workspace_max_m": (1.0, 1.0, NAN)}, "workspace bound 2"),
        ({"workspace_min_m": (0.0, 0.0)}, "workspace bounds need 3"),
        ({"max_linear_speed_mps": 0.0}, "max_linear_speed_mps"),
        ({"max_angular_speed_radps": -1.0}, "max_angular_speed_radps"),
        ({"max_linear_accel_mps2": INF}, "max_linear_accel_mps2"),
        ({"stop_angular_decel_radps2": NAN}, "stop_angular_decel_radps2"),
        ({"watchdog_timeout_ms": 0.0}, "watchdog_timeout_ms"),
        ({"joint_lower_rad": (-1.0,) * 5}, "joint bounds need 6"),
        (
            {"joint_upper_rad": (1.0, 1.0, -2.0, 1.0, 1.0, 1.0), "joint_lower_rad": (-1.0,) * 6},
            "joint bound 2",
        ),
        ({"joint_margin_rad": -0.1}, "joint_margin_rad"),
        ({"joint_margin_rad": 4.0}, "joint_margin_rad"),
        ({"singularity_slowdown_condition": 30.0}, "singularity"),
        ({"singularity_slowdown_condition": 0.5}, "singularity"),
        ({"singularity_stop_condition": INF}, "singularity"),
        ({"gripper_min_m": 0.03}, "gripper bound 0"),
    ],
    ids=[
        "workspace-min-not-below-max",
        "workspace-nan",
        "workspace-two-axes",
        "zero-speed",
        "negative-angular-speed",
        "infinite-accel",
        "nan-stop-decel",
        "zero-watchdog",
        "five-joints",
        "joint-lower-above-upper",
        "negative-margin",
        "margin-wider-than-range",
        "slowdown-equals-stop",
        "slowdown-below-one",
        "infinite-stop",
        "gripper-min-above-max",
    ],
)
def test_limits_reject_inconsistent_values(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SafetyLimits(**kwargs)


def test_twist_is_a_read_only_float64_copy_and_compares_by_value() -> None:
    source = np.array([1, 2, 3])
    t = Twist(source, np.zeros(3))
    source[0] = 9
    assert t.linear_mps.dtype == np.float64 and t.linear_mps[0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        t.linear_mps[0] = 5.0
    assert t == tw((1, 2, 3)) and t != tw((1, 2, 4)) and hash(t) == hash(tw((1, 2, 3)))
    assert Twist.zero() == tw()


@pytest.mark.parametrize(
    "build",
    [
        lambda: Twist(np.zeros(2), np.zeros(3)),
        lambda: Twist(np.zeros(3), np.zeros((3, 1))),
        lambda: RobotSnapshot(np.zeros(3), np.zeros(5), np.eye(6)),
        lambda: RobotSnapshot(np.zeros(3), np.zeros(6), np.eye(3)),
    ],
    ids=["twist-linear-2", "twist-angular-3x1", "snapshot-5-joints", "snapshot-3x3-jacobian"],
)
def test_value_types_reject_wrong_shapes(build: Any) -> None:
    with pytest.raises(ValueError, match="shape"):
        build()


# --- reject_non_finite --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("request_", "field"),
    [
        (req(lin=(NAN, 0, 0)), "linear_mps[0]"),
        (req(lin=(0, INF, 0)), "linear_mps[1]"),
        (req(lin=(0, 0, -INF)), "linear_mps[2]"),
        (req(ang=(NAN, 0, 0)), "angular_radps[0]"),
        (req(ang=(0, -INF, 0)), "angular_radps[1]"),
        (req(ang=(0, 0, INF)), "angular_radps[2]"),
        (req(gripper=NAN), "gripper_position_m"),
        (req(gripper=INF), "gripper_position_m"),
    ],
    ids=[
        "lin-x-nan",
        "lin-y-inf",
        "lin-z-neg-inf",
        "ang-x-nan",
        "ang-y-neg-inf",
        "ang-z-inf",
        "grip-nan",
        "grip-inf",
    ],
)
def test_reject_non_finite_names_the_bad_field(request_: Request, field: str) -> None:
    reason = reject_non_finite(request_)
    assert reason is not None and field in reason


@pytest.mark.parametrize(
    "request_",
    [req(), req(gripper=0.01), req(lin=(1e3, -1e3, 0))],
    ids=["plain", "gripper", "huge-but-finite"],
)
def test_reject_non_finite_accepts_finite_requests(request_: Request) -> None:
    assert reject_non_finite(request_) is None


# --- clamp_speed --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("twist", "linear_norm", "angular_norm", "n_reasons"),
    [
        (tw((0.1, 0.1, 0)), math.hypot(0.1, 0.1), 0.0, 0),
        (tw((0.25, 0, 0)), 0.25, 0.0, 0),
        (tw((1.0, -2.0, 2.0)), 0.25, 0.0, 1),
        (tw(ang=(0, 3.0, -4.0)), 0.0, 1.0, 1),
        (tw((0, 0, -5.0), (2.0, 0, 0)), 0.25, 1.0, 2),
    ],
    ids=["under-limit", "exactly-at-limit", "linear-over", "angular-over", "both-over"],
)
def test_clamp_speed_scales_to_the_norm_limit_keeping_direction(
    twist: Twist, linear_norm: float, angular_norm: float, n_reasons: int
) -> None:
    out, reasons = clamp_speed(twist, LIMITS)
    assert norm(out.linear_mps) == pytest.approx(linear_norm, abs=1e-15)
    assert norm(out.angular_radps) == pytest.approx(angular_norm, abs=1e-15)
    for got, asked in ((out.linear_mps, twist.linear_mps), (out.angular_radps, twist.angular_radps)):
        if norm(asked) > 0:  # same direction: parallel and not reversed
            assert np.allclose(got / norm(got), asked / norm(asked))
    assert len(reasons) == n_reasons
    if n_reasons == 0:
        assert out is twist


def test_clamps_refuse_non_finite_twists() -> None:
    bad = tw((NAN, 0, 0))
    with pytest.raises(ValueError, match="finite"):
        clamp_speed(bad, LIMITS)
    with pytest.raises(ValueError, match="finite"):
        clamp_workspace(bad, np.zeros(3), 0.002, LIMITS)
    with pytest.raises(ValueError, match="finite"):
        joint_limit_guard(bad, snap(), 0.002, LIMITS)
    with pytest.raises(ValueError, match="finite"):
        singularity_scale(bad, np.eye(6), LIMITS)
    with pytest.raises(ValueError, match="finite"):
        limit_acceleration(tw(), bad, 0.002, 1.0, 1.0)
    with pytest.raises(ValueError, match="Jacobian"):
        singularity_factor(np.full((6, 6), NAN), LIMITS)


# --- clamp_workspace ----------------------------------------------------------------------------------------

DT = 0.002


@pytest.mark.parametrize(
    ("tcp", "v", "expected", "reason"),
    [
        ((0.0, 0.0, 0.6), (0.2, -0.2, 0.1), (0.2, -0.2, 0.1), None),
        ((1.0, 0.0, 0.6), (0.2, 0.1, 0.0), (0.0, 0.1, 0.0), "at/outside the +x face"),
        ((0.0, -1.0, 0.6), (0.0, -0.2, 0.0), (0.0, 0.0, 0.0), "at/outside the -y face"),
        ((0.0, 0.0, 0.0), (0.0, 0.0, -0.1), (0.0, 0.0, 0.0), "at/outside the -z face"),
        ((1.0, 0.0, 0.6), (0.0, 0.2, 0.0), (0.0, 0.2, 0.0), None),
        ((0.0, 1.3, 0.6), (0.0, -0.2, 0.0), (0.0, -0.2, 0.0), None),
        ((0.0, 1.3, 0.6), (0.0, 0.2, 0.0), (0.0, 0.0, 0.0), "at/outside the +y face"),
        ((0.0, 0.0, -0.5), (0.1, 0.0, 0.2), (0.1, 0.0, 0.2), None),
        ((0.999, 0.0, 0.6), (1.0, 0.0, 0.0), (0.5, 0.0, 0.0), "would cross the +x face"),
        ((0.0, 0.0, 1.1996), (0.0, 0.0, 0.25), (0.0, 0.0, 0.2), "would cross the +z face"),
        ((0.0, 0.0, 0.0002), (0.0, 0.0, -0.25), (0.0, 0.0, -0.1), "would cross the -z face"),
    ],
    ids=[
        "inside",
        "at-face-moving-out",
        "at-min-y-moving-out",
        "on-table-moving-down",
        "at-face-moving-along-it",
        "outside-moving-in",
        "outside-moving-further-out",
        "below-table-moving-up",
        "crossing-max-x-in-dt",
        "crossing-max-z-in-dt",
        "crossing-table-in-dt",
    ],
)
def test_clamp_workspace(tcp: Any, v: Any, expected: Any, reason: str | None) -> None:
    twist = tw(v, (0.3, 0.0, 0.0))
    out, reasons = clamp_workspace(twist, np.asarray(tcp, float), DT, LIMITS)
    assert np.allclose(out.linear_mps, expected, atol=1e-12)
    assert np.array_equal(out.angular_radps, twist.angular_radps)
    if reason is None:
        assert reasons == [] and out is twist
    else:
        assert len(reasons) == 1 and reason in reasons[0]


def test_clamp_workspace_lands_exactly_on_the_face() -> None:
    p = np.array([0.9997, 0.0, 0.6])
    out, _ = clamp_workspace(tw((0.25, 0, 0)), p, DT, LIMITS)
    assert p[0] + out.linear_mps[0] * DT == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("dt", [0.0, -0.002, NAN], ids=["zero", "negative", "nan"])
def test_clamp_workspace_rejects_bad_periods(dt: float) -> None:
    with pytest.raises(ValueError, match="dt_s"):
        clamp_workspace(tw(), np.zeros(3), dt, LIMITS)


# --- joint_limit_guard --------------------------------------------------------------------------------------


def joints(**at: float) -> tuple[float, ...]:
    """Joint positions: all 0 except ``j<n>=value`` (1-based)."""
    q = [0.0] * 6
    for name, value in at.items():
        q[int(name[1:]) - 1] = value
    return tuple(q)


@pytest.mark.parametrize(
    ("q", "v", "zeroed", "reason"),
    [
        (joints(), (0.2, 0.0, 0.0), False, None),
        (joints(j1=UPPER[0] - 0.05), (0.2, 0.0, 0.0), True, "joint 1"),
        (joints(j1=UPPER[0] - 0.05), (-0.2, 0.0, 0.0), False, None),
        (joints(j3=LOWER[2] + 0.05), (0.0, 0.0, -0.2), True, "joint 3"),
        (joints(j3=LOWER[2] + 0.05), (0.0, 0.0, 0.2), False, None),
        (joints(j6=UPPER[5] - 0.01), (0.2, 0.0, 0.0), False, None),
        (joints(j2=LOWER[1] - 0.3), (0.0, -0.1, 0.0), True, "joint 2"),
        (joints(j2=LOWER[1] - 0.3), (0.0, 0.1, 0.0), False, None),
    ],
    ids=[
        "far-from-limits",
        "in-upper-margin-toward",
        "in-upper-margin-away",
        "elbow-in-lower-margin-toward",
        "elbow-in-lower-margin-away",
        "other-joint-in-margin-not-moving",
        "beyond-limit-further-out",
        "beyond-limit-back-in",
    ],
)
def test_joint_limit_guard(q: tuple[float, ...], v: Any, zeroed: bool, reason: str | None) -> None:
    twist = tw(v)
    out, reasons = joint_limit_guard(twist, snap(q=q), DT, LIMITS)
    if zeroed:
        assert out == Twist.zero()
        assert len(reasons) == 1 and reason is not None and reason in reasons[0]
        assert "margin 0.1 rad" in reasons[0]
    else:
        assert out is twist and reasons == []


def test_joint_limit_guard_scales_a_joint_about_to_enter_the_margin_to_stop_at_its_edge() -> None:
    edge = UPPER[1] - LIMITS.joint_margin_rad
    q = joints(j2=edge - 0.001)
    out, reasons = joint_limit_guard(tw((0.0, 1.0, 0.0)), snap(q=q), DT, LIMITS)
    qd = predicted_joint_velocities(out, np.eye(6))
    assert q[1] + qd[1] * DT == pytest.approx(edge, abs=1e-12)
    assert 0.0 < out.linear_mps[1] < 1.0 and "joint 2" in reasons[0] and "would enter" in reasons[0]


def test_predicted_joint_velocities_use_damped_least_squares() -> None:
    qd = predicted_joint_velocities(tw((1.0, 0, 0)), np.eye(6))
    assert qd[0] == pytest.approx(1.0 / (1.0 + JOINT_DLS_DAMPING**2))
    assert np.all(np.isfinite(predicted_joint_velocities(tw((1.0, 0, 0)), np.zeros((6, 6)))))


# --- singularity_scale --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("condition", "factor", "reason"),
    [
        (1.0, 1.0, None),
        (10.0, 1.0, None),
        (17.0, 1.0, None),
        (20.25, 0.75, "slowed"),
        (23.5, 0.5, "slowed"),
        (29.0, 1.0 / 13.0, "slowed"),
        (30.0, 0.0, "stopped"),
        (1e4, 0.0, "stopped"),
        (INF, 0.0, "stopped"),
    ],
    ids=[
        "identity",
        "well-conditioned",
        "at-slowdown",
        "quarter-in",
        "halfway",
        "near-stop",
        "at-stop",
        "far",
        "singular",
    ],
)
def test_singularity_scale(condition: float, factor: float, reason: str | None) -> None:
    jac = cond_jacobian(condition)
    assert np.linalg.cond(jac) == pytest.approx(condition)
    twist = tw((0.2, 0.0, -0.1), (0.0, 0.5, 0.0))
    out, reasons = singularity_scale(twist, jac, LIMITS)
    assert np.allclose(out.as_vector(), twist.as_vector() * factor, atol=1e-12)
    if reason is None:
        assert reasons == [] and out is twist
    else:
        assert len(reasons) == 1 and reason in reasons[0]


def test_singularity_scale_leaves_a_zero_twist_unreported() -> None:
    assert singularity_scale(Twist.zero(), cond_jacobian(100.0), LIMITS) == (Twist.zero(), [])


# --- limit_acceleration and ramp_to_zero --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("target", "previous", "expected", "n_reasons"),
    [
        (tw((0.003, 0, 0)), tw(), tw((0.003, 0, 0)), 0),
        (tw((0.004, 0, 0)), tw(), tw((0.004, 0, 0)), 0),
        (tw((0.25, 0, 0)), tw(), tw((0.004, 0, 0)), 1),
        (tw((0.0, 0.0, 0.0)), tw((0.0, 0.2, 0.0)), tw((0.0, 0.196, 0.0)), 1),
        (tw((0.3, 0.4, 0)), tw(), tw((0.0024, 0.0032, 0)), 1),
        (tw(ang=(0, 0, 1.0)), tw(), tw(ang=(0, 0, 0.016)), 1),
        (tw((0.1, 0, 0), (1.0, 0, 0)), tw(), tw((0.004, 0, 0), (0.016, 0, 0)), 2),
        (tw((0.004 + ACCEL_REASON_EPS / 2, 0, 0)), tw(), tw((0.004, 0, 0)), 0),
    ],
    ids=[
        "within-one-step",
        "exactly-one-step",
        "linear-clamped",
        "decelerating",
        "direction-of-change-kept",
        "angular-clamped",
        "both-separately",
        "excess-below-epsilon-unreported",
    ],
)
def test_limit_acceleration(target: Twist, previous: Twist, expected: Twist, n_reasons: int) -> None:
    out, reasons = limit_acceleration(target, previous, DT, 2.0, 8.0)
    assert np.allclose(out.as_vector(), expected.as_vector(), atol=1e-15)
    assert norm(out.linear_mps - previous.linear_mps) <= 2.0 * DT + 1e-15
    assert norm(out.angular_radps - previous.angular_radps) <= 8.0 * DT + 1e-15
    assert len(reasons) == n_reasons
    if norm(target.as_vector() - previous.as_vector()) <= 0.004:
        assert out == target  # reaches the target exactly, not asymptotically


@pytest.mark.parametrize(
    ("applied", "expected"),
    [
        (tw((0.25, 0, 0)), tw((0.23, 0, 0))),
        (tw((0.015, 0, 0)), tw()),
        (tw((0.02, 0, 0), (0.0, 0.0, -0.05)), tw()),
        (tw((0, 0.1, 0), (0.0, 0.0, -1.0)), tw((0, 0.08, 0), (0.0, 0.0, -0.92))),
    ],
    ids=["one-step-down", "below-one-step-snaps-to-zero", "exactly-one-step", "linear-and-angular"],
)
def test_ramp_to_zero_uses_the_stop_decelerations(applied: Twist, expected: Twist) -> None:
    out = ramp_to_zero(applied, DT, LIMITS)
    assert np.allclose(out.as_vector(), expected.as_vector(), atol=1e-15)
    if expected == Twist.zero():
        assert out == Twist.zero()


# --- clamp_gripper ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("position", "expected", "n_reasons"),
    [
        (None, None, 0),
        (0.01, 0.01, 0),
        (0.0, 0.0, 0),
        (0.025, 0.025, 0),
        (-0.01, 0.0, 1),
        (0.1, 0.025, 1),
        (NAN, None, 1),
    ],
    ids=["none-leaves-gripper", "inside", "at-min", "at-max", "below-min", "above-max", "nan-leaves-gripper"],
)
def test_clamp_gripper(position: float | None, expected: float | None, n_reasons: int) -> None:
    out, reasons = clamp_gripper(position, LIMITS)
    assert out == expected and len(reasons) == n_reasons


# --- watchdog and e-stop helpers ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("last", "now", "expired"),
    [
        (None, T0, True),
        (T0, T0, False),
        (T0, T0 + 100 * MS, False),
        (T0, T0 + 100 * MS + 1, True),
        (T0 + 100 * MS + 1, T0, True),
    ],
    ids=["never-commanded", "fresh", "exactly-at-timeout", "just-past-timeout", "stamped-in-the-future"],
)
def test_watchdog_expired(last: int | None, now: int, expired: bool) -> None:
    assert watchdog_expired(replace(SafetyState.initial(), last_request_ns=last), now, LIMITS) is expired
    if last is not None:
        assert is_stale(last, now, LIMITS) is expired


def test_trigger_estop_latches_the_first_reason_and_only_reset_clears_it() -> None:
    state = trigger_estop(SafetyState.initial(), "operator")
    assert trigger_estop(state, "second").estop_reason == "operator"
    assert reset_estop(state).estop_reason is None
    with pytest.raises(ValueError, match="reason"):
        trigger_estop(state, "")


# --- step ---------------------------------------------------------------------------------------------------


def run(
    request: Request | None,
    state: SafetyState,
    now: int,
    dt: float = DT,
    snapshot: RobotSnapshot | None = None,
) -> SafetyResult:
    return step(request, snapshot or snap(), state, LIMITS, now, dt)


def test_step_passes_a_safe_request_unchanged() -> None:
    state = replace(SafetyState.initial(), applied=tw((0.1, 0, 0)))
    result = run(req(lin=(0.1, 0, 0), gripper=0.02), state, T0)
    assert result.twist == tw((0.1, 0, 0)) and result.gripper_position_m == 0.02
    assert result.reasons == () and not result.stopped
    assert result.state.last_request_ns == T0 and result.state.applied == result.twist


def at_speed(dt: float) -> tuple[SafetyState, int]:
    """Accelerate to 0.25 m/s along x with fresh requests; returns the state and the last stamp."""
    state, now, dt_ns = SafetyState.initial(), T0, round(dt * 1e9)
    while state.applied != tw((0.25, 0, 0)):
        now += dt_ns
        state = run(req(lin=(0.25, 0, 0), stamp=now), state, now, dt).state
        assert now - T0 < 1_000 * MS
    return state, now


@pytest.mark.parametrize("dt", [0.002, 0.008], ids=["500Hz", "125Hz"])
def test_watchdog_when_commands_cease_reaches_zero_within_timeout_plus_one_period(dt: float) -> None:
    state, last = at_speed(dt)
    now, dt_ns, previous = last, round(dt * 1e9), 0.25
    while state.applied != Twist.zero():
        now += dt_ns
        result = run(None, state, now, dt)
        assert result.stopped and result.gripper_position_m is None
        assert result.reasons[0].startswith("watchdog: no command for")
        assert previous - norm(result.twist.linear_mps) <= LIMITS.stop_linear_decel_mps2 * dt + 1e-12
        previous, state = norm(result.twist.linear_mps), result.state
    assert now - last <= LIMITS.watchdog_timeout_ms * MS + dt_ns


@pytest.mark.parametrize("dt", [0.002, 0.008], ids=["500Hz", "125Hz"])
def test_watchdog_stops_a_repeated_stale_request_after_the_timeout(dt: float) -> None:
    state, last = at_speed(dt)
    request, now, dt_ns = req(lin=(0.25, 0, 0), stamp=last), last, round(dt * 1e9)
    while not (result := run(request, state, now + dt_ns, dt)).stopped:
        now += dt_ns
        assert result.twist == tw((0.25, 0, 0))  # still fresh: followed
        state = result.state
    assert now + dt_ns - last > LIMITS.watchdog_timeout_ms * MS >= now - last
    while state.applied != Twist.zero():
        now += dt_ns
        result = run(request, state, now, dt)
        assert result.stopped and result.reasons[0].startswith("watchdog: no command for")
        state = result.state
    stop_time_ns = 0.25 / LIMITS.stop_linear_decel_mps2 * 1e9
    assert now - last <= LIMITS.watchdog_timeout_ms * MS + stop_time_ns + dt_ns


def test_watchdog_reasons_for_no_command_yet_and_a_stamp_from_the_future() -> None:
    assert run(None, SafetyState.initial(), T0).reasons == ("watchdog: no command received",)
    result = run(req(stamp=T0 + 500 * MS), SafetyState.initial(), T0)
    assert result.stopped and "future" in result.reasons[0]


def test_a_fresh_request_after_the_watchdog_resumes_with_the_acceleration_limit() -> None:
    result = run(req(lin=(0.25, 0, 0), stamp=T0), SafetyState.initial(), T0)
    assert not result.stopped and result.twist == tw((0.004, 0, 0))


def test_estop_latches_through_fresh_requests_and_clears_only_on_reset() -> None:
    state, now = at_speed(DT)
    state = trigger_estop(state, "operator")
    for _ in range(50):
        now += 2 * MS
        result = run(req(lin=(0.25, 0, 0), gripper=0.0, stamp=now), state, now)
        assert result.stopped and result.reasons[0] == "e-stop latched: operator"
        assert result.gripper_position_m is None and result.state.estop_reason == "operator"
        state = result.state
    assert state.applied == Twist.zero()
    now += 2 * MS
    result = run(req(lin=(0.25, 0, 0), stamp=now), reset_estop(state), now)
    assert not result.stopped and result.twist == tw((0.004, 0, 0))


def test_protective_stop_stops_without_latching() -> None:
    state, now = at_speed(DT)
    result = run(req(lin=(0.25, 0, 0), stamp=now), state, now, snapshot=snap(protective_stop=True))
    assert result.stopped and result.reasons == ("protective stop",)
    assert result.twist == tw((0.23, 0, 0)) and result.state.estop_reason is None
    assert not run(req(lin=(0.25, 0, 0), stamp=now), result.state, now).stopped


@pytest.mark.parametrize(
    "request_",
    [req(lin=(NAN, 0, 0)), req(ang=(0, 0, INF)), req(gripper=NAN)],
    ids=["nan-linear", "inf-angular", "nan-gripper"],
)
def test_step_stops_on_a_non_finite_request_and_leaves_the_gripper(request_: Request) -> None:
    state = replace(SafetyState.initial(), applied=tw((0.1, 0, 0)), last_request_ns=T0 - MS)
    result = run(request_, state, T0)
    assert result.stopped and result.reasons[0].startswith("rejected non-finite request")
    assert result.gripper_position_m is None and result.twist.is_finite()
    assert result.state.last_request_ns == T0 - MS


def test_step_stops_on_a_non_finite_snapshot() -> None:
    state = replace(SafetyState.initial(), applied=tw((0.1, 0, 0)))
    result = run(req(), state, T0, snapshot=snap(tcp=(NAN, 0, 0)))
    assert (
        result.stopped
        and result.reasons == ("non-finite robot snapshot",)
        and result.twist == tw((0.08, 0, 0))
    )


@pytest.mark.parametrize(
    ("condition", "stopped"), [(10.0, False), (23.5, False), (30.0, True)], ids=["clear", "slowdown", "stop"]
)
def test_step_singularity(condition: float, stopped: bool) -> None:
    state = replace(SafetyState.initial(), applied=tw((0.1, 0, 0)))
    result = run(req(lin=(0.1, 0, 0)), state, T0, snapshot=snap(jac=cond_jacobian(condition)))
    assert result.stopped is stopped
    assert (result.twist == Twist.zero()) is stopped


def test_acceleration_smoothing_never_carries_the_tcp_through_a_face() -> None:
    state = replace(SafetyState.initial(), applied=tw((0.25, 0, 0)))
    result = run(req(lin=(0.25, 0, 0)), state, T0, snapshot=snap(tcp=(1.0, 0, 0.6)))
    assert result.twist.linear_mps[0] == 0.0 and not result.stopped
    assert any("+x face" in r for r in result.reasons)


def test_step_clamps_the_gripper_and_speed_together() -> None:
    result = run(
        req(lin=(2.0, 0, 0), gripper=0.5), replace(SafetyState.initial(), applied=tw((0.25, 0, 0))), T0
    )
    assert result.twist == tw((0.25, 0, 0)) and result.gripper_position_m == 0.025
    assert len(result.reasons) == 2


def test_step_rejects_a_bad_period() -> None:
    with pytest.raises(ValueError, match="dt_s"):
        run(req(), SafetyState.initial(), T0, dt=0.0)


# --- properties over random inputs --------------------------------------------------------------------------


def random_jacobian(rng: np.random.Generator) -> np.ndarray[Any, np.dtype[np.float64]]:
    u, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    v, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    return np.asarray(u @ np.diag(np.geomspace(1.0, 1.0 / rng.uniform(1.0, 45.0), 6)) @ v.T)


def random_request(rng: np.random.Generator, now: int) -> Request | None:
    kind = rng.uniform()
    if kind < 0.05:
        return None
    lin, ang = rng.normal(size=3) * rng.uniform(0, 0.6), rng.normal(size=3) * rng.uniform(0, 2.0)
    if kind < 0.1:
        lin[rng.integers(3)] = rng.choice([NAN, INF, -INF])
    stamp = now - (150 * MS if kind < 0.15 else int(rng.integers(0, 50 * MS)))
    return Request(tw(lin, ang), float(rng.uniform(-0.01, 0.04)), stamp)


@pytest.mark.parametrize("seed", [0, 1, 2, 3], ids=lambda s: f"seed-{s}")
def test_random_ticks_stay_finite_under_the_limits_and_never_leave_the_box(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lo, hi = np.array(LIMITS.workspace_min_m), np.array(LIMITS.workspace_max_m)
    state, now = SafetyState.initial(), T0
    for _ in range(100):
        dt = float(rng.choice([0.002, 0.008]))
        now += round(dt * 1e9)
        p = rng.uniform(lo - 0.3, hi + 0.3)
        q = rng.uniform(LOWER - 0.2, UPPER + 0.2)
        snapshot = snap(p, q, random_jacobian(rng), protective_stop=bool(rng.uniform() < 0.03))
        if rng.uniform() < 0.03:
            state = trigger_estop(state, "random")
        elif rng.uniform() < 0.1:
            state = reset_estop(state)
        previous = state.applied
        result = step(random_request(rng, now), snapshot, state, LIMITS, now, dt)
        v, w = result.twist.linear_mps, result.twist.angular_radps
        assert result.twist.is_finite()
        assert norm(v) <= LIMITS.max_linear_speed_mps * (1 + 1e-12)
        assert norm(w) <= LIMITS.max_angular_speed_radps * (1 + 1e-12)
        inside = (p >= lo) & (p <= hi)
        landed = p + v * dt
        assert np.all(~inside | ((landed >= lo - 1e-12) & (landed <= hi + 1e-12)))
        assert np.all(~(p > hi) | (v <= 0.0)) and np.all(~(p < lo) | (v >= 0.0))
        qd = predicted_joint_velocities(result.twist, snapshot.jacobian)
        m = LIMITS.joint_margin_rad
        assert np.all(q + qd * dt <= np.maximum(q, UPPER - m) + 1e-9)
        assert np.all(q + qd * dt >= np.minimum(q, LOWER + m) - 1e-9)
        if result.stopped and result.reasons[0] != "non-finite robot snapshot":
            assert norm(v) <= norm(previous.linear_mps) + 1e-12  # a stop never speeds up
        state = result.state


@pytest.mark.parametrize(
    ("position_m", "problem"),
    [
        ((0.5, 0.0, 0.3), None),
        ((1.0, -1.0, 0.0), None),  # on the faces: inside
        ((1.2, 0.0, 0.3), "x +1.200 m not in [-1.000, +1.000]"),
        ((0.5, 0.0, -0.05), "z -0.050 m not in [+0.000, +1.200]"),
        ((1.5, 1.5, 0.3), "x +1.500 m not in [-1.000, +1.000]; y +1.500 m not in [-1.000, +1.000]"),
        ((NAN, 0.0, 0.3), "non-finite position"),
    ],
    ids=["inside", "on-faces", "beyond-x", "below-table", "two-axes", "nan"],
)
def test_pose_targets_outside_the_workspace_are_refused_with_the_axis(
    position_m: tuple[float, float, float], problem: str | None
) -> None:
    got = pose_target_problem(position_m, LIMITS)
    assert (got is None) if problem is None else (got is not None and problem in got)


@pytest.mark.parametrize(
    ("q", "problem"),
    [
        ((0.0, -1.5, 1.5, -1.5, -1.5, 0.0), None),
        (
            (0.0, -1.5, math.pi, -1.5, -1.5, 0.0),
            "joint 2 +3.142 rad not in [-3.042, +3.042]",
        ),  # in range, in margin
        ((7.0, -1.5, 1.5, -1.5, -1.5, 0.0), "joint 0 +7.000 rad"),
        ((0.0, -1.5, 1.5, -1.5, -1.5, INF), "non-finite position"),
    ],
    ids=["inside", "within-the-margin", "beyond-range", "inf"],
)
def test_joint_targets_outside_the_limits_less_the_margin_are_refused(
    q: tuple[float, ...], problem: str | None
) -> None:
    got = joint_target_problem(q, LIMITS)
    assert (got is None) if problem is None else (got is not None and problem in got)
