"""Control-mode laws: every mode becomes a base-frame TCP twist, so one safety layer checks them all.

- pose target: proportional law on the position error and on the orientation error (rotation vector),
  each capped at its maximum speed;
- joint target: proportional joint velocities, capped per joint, mapped through the Jacobian (v = J qd).

Pure functions on float64 numpy arrays; quaternions are (x, y, z, w).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vlacell.robot.kinematics import canonical_quat as canonical

Array = np.ndarray[Any, np.dtype[np.float64]]


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a * b`` of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    product: Array = np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )
    return product


def quat_conjugate(q: Array) -> Array:
    """The inverse rotation of a unit quaternion."""
    inverse: Array = np.array([-q[0], -q[1], -q[2], q[3]])
    return inverse


def rotation_vector(q: Array) -> Array:
    """Axis * angle (rad) of a unit quaternion, angle in [0, pi]."""
    q = canonical(q)
    sin_half = float(np.linalg.norm(q[:3]))
    if sin_half < 1e-12:
        return np.zeros(3)
    angle = 2.0 * float(np.arctan2(sin_half, q[3]))
    rotvec: Array = q[:3] * (angle / sin_half)
    return rotvec


def _cap(vector: Array, limit: float) -> Array:
    norm = float(np.linalg.norm(vector))
    return vector * (limit / norm) if norm > limit else vector


def pose_twist(
    position_m: Array,
    orientation_xyzw: Array,
    target_position_m: Array,
    target_orientation_xyzw: Array,
    *,
    gain_per_s: float,
    max_linear_mps: float,
    max_angular_radps: float,
) -> tuple[Array, Array]:
    """Twist (m/s, rad/s, base frame) that drives the TCP toward the target pose."""
    linear = _cap(gain_per_s * (np.asarray(target_position_m) - np.asarray(position_m)), max_linear_mps)
    error = quat_multiply(canonical(target_orientation_xyzw), quat_conjugate(canonical(orientation_xyzw)))
    angular = _cap(gain_per_s * rotation_vector(error), max_angular_radps)
    return linear, angular


def pose_error(
    position_m: Array, orientation_xyzw: Array, target_position_m: Array, target_orientation_xyzw: Array
) -> tuple[float, float]:
    """(distance in m, angle in rad) between two poses."""
    distance = float(np.linalg.norm(np.asarray(target_position_m) - np.asarray(position_m)))
    error = quat_multiply(canonical(target_orientation_xyzw), quat_conjugate(canonical(orientation_xyzw)))
    return distance, float(np.linalg.norm(rotation_vector(error)))


def joint_twist(
    jacobian: Array, joints_rad: Array, target_rad: Array, *, gain_per_s: float, max_joint_speed_radps: float
) -> tuple[Array, Array]:
    """Twist that moves the joints toward ``target_rad`` with capped proportional joint velocities."""
    qd = np.clip(gain_per_s * (np.asarray(target_rad) - np.asarray(joints_rad)), -max_joint_speed_radps,
                 max_joint_speed_radps)  # fmt: skip
    twist = np.asarray(jacobian) @ qd
    return twist[:3], twist[3:]
