"""Homogeneous transforms and the frame-naming convention.

A transform named ``a2b`` is the pose of frame ``b`` expressed in frame ``a``:
a 4×4 matrix ``[[R, p], [0, 1]]`` that maps coordinates in ``b`` to coordinates
in ``a``, so ``a2c = a2b @ b2c``. This is the convention of Timor's
``Joints.py`` and of Giusti & Althoff's ``A_i^{i-1}`` (= ``frame_{i-1}2frame_i``).

The elementary transforms ``rot_x``, ``rot_z``, ``trans_x``, ``trans_z`` are the
paper's R_x, R_z, T_x, T_z (Sec. III-A). Angles in rad, lengths in m.
"""

from __future__ import annotations

import math

import numpy as np


def rot_x(angle: float) -> np.ndarray:
    """R_x(angle): rotation about x, 4×4."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]])


def rot_z(angle: float) -> np.ndarray:
    """R_z(angle): rotation about z, 4×4."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def trans_x(d: float) -> np.ndarray:
    """T_x(d): translation along x, 4×4."""
    t = np.eye(4)
    t[0, 3] = d
    return t


def trans_z(d: float) -> np.ndarray:
    """T_z(d): translation along z, 4×4."""
    t = np.eye(4)
    t[2, 3] = d
    return t


def inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``inverse(a2b) == b2a``."""
    r = t[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def skew(u: np.ndarray) -> np.ndarray:
    """S(u), the skew matrix with ``S(u) @ v == cross(u, v)`` (paper, Sec. III-B)."""
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) → rotation matrix ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_to_matrix`, pitch in [-π/2, π/2].

    Pitch comes from atan2 (well conditioned near ±π/2). At gimbal lock
    (cos(pitch) < 1e-10, e.g. the exact right angles of real modules) only
    roll ∓ yaw is defined; yaw is set to 0 and everything goes into roll.
    """
    cp = math.hypot(float(r[0, 0]), float(r[1, 0]))
    pitch = math.atan2(-float(r[2, 0]), cp)
    if cp < 1e-10:
        sign = 1.0 if pitch > 0 else -1.0
        return math.atan2(sign * float(r[0, 1]), float(r[1, 1])), pitch, 0.0
    return (math.atan2(float(r[2, 1]), float(r[2, 2])), pitch,
            math.atan2(float(r[1, 0]), float(r[0, 0])))
