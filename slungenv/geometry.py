"""Small geometry helpers: hat/vee, SO(3), S^2, and the quaternion edge (MuJoCo w-first).

All functions accept a single vector/matrix; ``*_batch`` helpers are not provided on purpose:
numpy broadcasting over a leading axis works where documented.
"""

from __future__ import annotations

import math

import numpy as np

E3 = np.array([0.0, 0.0, 1.0])
E3.setflags(write=False)
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two float64 3-vectors in scalar arithmetic (bitwise equal to it).

    ``np.cross`` spends ~10 us in axis handling for a 3-vector; the per-step controllers and
    filters call it dozens of times a step. Other dtypes or shapes go to ``np.cross``.
    """
    if (
        type(a) is np.ndarray
        and type(b) is np.ndarray
        and a.shape == (3,)
        and b.shape == (3,)
        and a.dtype == np.float64
        and b.dtype == np.float64
    ):
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    return np.cross(a, b)


def norm3(v: np.ndarray) -> float:
    """``float(np.linalg.norm(v))`` of a 1-D float vector without its dispatch overhead
    (the same ``sqrt(v.dot(v))``, so bitwise equal); other dtypes go to ``np.linalg.norm``."""
    if type(v) is np.ndarray and v.ndim == 1 and v.dtype == np.float64:
        return math.sqrt(v.dot(v))
    return float(np.linalg.norm(v))


def hat(v: np.ndarray) -> np.ndarray:
    """Skew matrix with hat(v) @ w == cross(v, w). Broadcasts over leading axes."""
    v = np.asarray(v, dtype=float)
    if v.shape == (3,):  # the common case, in one array construction (same values)
        v0, v1, v2 = v.tolist()
        return np.array([[0.0, -v2, v1], [v2, 0.0, -v0], [-v1, v0, 0.0]])
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` (uses the antisymmetric part). Broadcasts over leading axes."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]],
        axis=-1,
    )


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (body to world)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (single matrix)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array(
            [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array(
            [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
        )
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def expm_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp(hat(w)) for a rotation vector w."""
    w = np.asarray(w, dtype=float)
    th = np.float64(norm3(w))  # np.sin/np.cos of a numpy scalar, as before (not math.sin)
    K = hat(w)
    if th < 1e-8:
        return _EYE3 + K + 0.5 * K @ K
    return _EYE3 + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K


def logm_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector w with expm_so3(w) == R (angle in [0, pi])."""
    R = np.asarray(R, dtype=float)
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    if th < 1e-8:
        return vee(R)  # vee uses the antisymmetric part: (R - R^T)/2 ~ hat(w)
    if np.pi - th < 1e-6:
        # Near pi: axis from the symmetric part.
        B = (R + np.eye(3)) / 2
        axis = np.sqrt(np.clip(np.diag(B), 0, None))
        i = int(np.argmax(axis))
        axis = B[:, i] / np.sqrt(B[i, i])
        return th * axis / np.linalg.norm(axis)
    return th / np.sin(th) * vee(R)  # vee(R) = sin(th) * axis


def project_so3(R: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (polar decomposition via SVD)."""
    U, _, Vt = np.linalg.svd(R)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    return U @ D @ Vt


def rot_angle(R1: np.ndarray, R2: np.ndarray) -> float:
    """Geodesic angle between two rotations [rad]."""
    c = (np.trace(R1.T @ R2) - 1) / 2
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def cable_angle(p: np.ndarray) -> np.ndarray:
    """Angle of the cable from the downward vertical [rad]; p points from quadrotor to payload."""
    p = np.asarray(p, dtype=float)
    n = np.linalg.norm(p, axis=-1)
    return np.arccos(np.clip(-p[..., 2] / n, -1.0, 1.0))


def tangent_project(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Component of v orthogonal to the unit vector p (projection onto T_p S^2)."""
    return v - np.sum(p * v, axis=-1, keepdims=True) * p
