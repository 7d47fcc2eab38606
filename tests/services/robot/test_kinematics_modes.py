"""UR10e kinematics and the pose / joint target laws."""

from __future__ import annotations

import numpy as np
import pytest

from vlacell.robot import kinematics, modes

Q = np.array([0.3, -1.2, 1.4, -1.8, -1.57, 0.2])
TCP = np.array([0.0, 0.0, 0.15])


def test_zero_pose_matches_the_published_geometry() -> None:
    t = kinematics.forward(np.zeros(6))
    # all joints at zero: the arm lies along -x, flange at the sum of the link lengths
    np.testing.assert_allclose(t[:3, 3], [-0.6127 - 0.57155, -0.17415 - 0.11655, 0.1807 - 0.11985], atol=1e-9)


def test_jacobian_matches_finite_differences() -> None:
    jac = kinematics.jacobian(Q, TCP)
    t0 = kinematics.forward(Q, TCP)
    for i in range(6):
        dq = Q.copy()
        dq[i] += 1e-7
        t1 = kinematics.forward(dq, TCP)
        np.testing.assert_allclose((t1[:3, 3] - t0[:3, 3]) / 1e-7, jac[:3, i], atol=1e-5)
        rot = t1[:3, :3] @ t0[:3, :3].T
        omega = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]]) / 2 / 1e-7
        np.testing.assert_allclose(omega, jac[3:, i], atol=1e-5)


@pytest.mark.parametrize("angle", [0.0, 0.5, np.pi - 1e-3, np.pi])
def test_quaternion_conversions_round_trip(angle: float) -> None:
    axis = np.array([1.0, 2.0, 3.0]) / np.linalg.norm([1.0, 2.0, 3.0])
    q = kinematics.rotvec_to_quat_xyzw(axis * angle)
    assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
    c, s = np.cos(angle), np.sin(angle)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + s * k + (1 - c) * k @ k
    np.testing.assert_allclose(kinematics.matrix_to_quat_xyzw(rot), q, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(modes.rotation_vector(q)), angle, atol=1e-6)


def test_pose_law_points_at_the_target_and_caps_speed() -> None:
    ident = np.array([0.0, 0.0, 0.0, 1.0])
    yaw = np.array([0.0, 0.0, np.sin(0.5), np.cos(0.5)])
    lin, ang = modes.pose_twist(np.zeros(3), ident, np.array([1.0, 0, 0]), yaw, gain_per_s=2.0,
                                max_linear_mps=0.1, max_angular_radps=0.2)  # fmt: skip
    np.testing.assert_allclose(lin, [0.1, 0, 0])
    np.testing.assert_allclose(ang, [0, 0, 0.2])
    dist, angle = modes.pose_error(np.zeros(3), ident, np.array([0.3, 0.4, 0]), yaw)
    assert dist == pytest.approx(0.5) and angle == pytest.approx(1.0)


def test_joint_law_maps_capped_joint_speeds_through_the_jacobian() -> None:
    jac = kinematics.jacobian(Q, TCP)
    target = Q + np.array([1.0, 0, 0, 0, 0, 0])
    lin, ang = modes.joint_twist(jac, Q, target, gain_per_s=2.0, max_joint_speed_radps=0.3)
    np.testing.assert_allclose(np.concatenate([lin, ang]), jac[:, 0] * 0.3)
