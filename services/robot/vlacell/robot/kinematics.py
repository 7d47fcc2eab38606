"""UR10e forward kinematics and geometric Jacobian from the published DH parameters.

Used by the real-robot backend (RTDE gives poses but no cheap Jacobian) and to cross-check the twin.
Standard DH: ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; the TCP is ``tcp_offset_m`` along the flange's
z axis. Lengths in metres, angles in radians, base frame as the UR controller's. Pure functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

Array = np.ndarray[Any, np.dtype[np.float64]]

UR10E_D: tuple[float, ...] = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)
UR10E_A: tuple[float, ...] = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)
UR10E_ALPHA: tuple[float, ...] = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)


def _dh(theta: float, d: float, a: float, alpha: float) -> Array:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def frames(joints_rad: Array, tcp_offset_m: Array | None = None) -> list[Array]:
    """Homogeneous transforms (4x4) of the base, each joint frame 1..6, and the TCP (8 in all)."""
    out = [np.eye(4)]
    transform = np.eye(4)
    for theta, d, a, alpha in zip(joints_rad, UR10E_D, UR10E_A, UR10E_ALPHA, strict=True):
        transform = transform @ _dh(float(theta), d, a, alpha)
        out.append(transform)
    tool = np.eye(4)
    if tcp_offset_m is not None:
        tool[:3, 3] = tcp_offset_m
    out.append(transform @ tool)
    return out


def forward(joints_rad: Array, tcp_offset_m: Array | None = None) -> Array:
    """TCP pose as a 4x4 transform in the base frame."""
    return frames(joints_rad, tcp_offset_m)[-1]


def jacobian(joints_rad: Array, tcp_offset_m: Array | None = None) -> Array:
    """Geometric Jacobian (6x6): rows linear xyz then angular xyz of the TCP, base frame."""
    fs = frames(joints_rad, tcp_offset_m)
    tcp = fs[-1][:3, 3]
    jac = np.zeros((6, 6))
    for i in range(6):
        z = fs[i][:3, 2]
        p = fs[i][:3, 3]
        jac[:3, i] = np.cross(z, tcp - p)
        jac[3:, i] = z
    return jac


def matrix_to_quat_xyzw(rotation: Array) -> Array:
    """Unit quaternion (x, y, z, w), canonical w >= 0, of a 3x3 rotation matrix."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    return canonical_quat(q)


def canonical_quat(q: Array) -> Array:
    """``q`` normalised, with w > 0; for w == 0 (a half turn) the first non-zero of x, y, z positive, so every
    rotation has exactly one representation."""
    q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    if abs(q[3]) > 1e-12:
        return -q if q[3] < 0 else q
    q = np.array([q[0], q[1], q[2], 0.0])
    lead = next((c for c in q[:3] if abs(c) > 1e-12), 1.0)
    return -q if lead < 0 else q


def rotvec_to_quat_xyzw(rotvec: Array) -> Array:
    """Quaternion (canonical) of an axis-angle rotation vector (UR's ``rx, ry, rz``)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = np.asarray(rotvec) / angle
    return canonical_quat(np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]]))
