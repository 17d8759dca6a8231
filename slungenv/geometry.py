"""Small geometry helpers: hat/vee, SO(3), S^2, and the quaternion edge (MuJoCo w-first).

All functions accept a single vector/matrix; ``*_batch`` helpers are not provided on purpose:
numpy broadcasting over a leading axis works where documented.

The SO(3) exponential runs at the IMU rate inside the sensing loop, so its one implementation is
compiled (numba, in the style of :mod:`slungenv.estimation.kernels`: no fastmath, sums in a
fixed order, not BLAS): :func:`expm_so3` and :func:`propagate_attitude` (``R expm_so3(w h)`` in
one call) validate their input and call the kernels; loops that own their arrays call the
``*_kernel`` functions directly. :func:`logm_so3` stays numpy: numpy's ``arccos`` and ``sin``
(its own SIMD code) differ from libm's in the last bit. :func:`geodesic` (the EKF's attitude
interpolation, at every camera detection) compiles the rest around those two numpy calls.

Their 3-term sums (dot products, 3 x 3 products) are :func:`dot3`: fused multiply-adds, left to
right, the order numpy's ``@`` (OpenBLAS) used for them on the machine that recorded the
trajectory fixtures, so the compiled kernels reproduce the numpy code they replace bit for bit
there and do not depend on the BLAS build anywhere. (The closed loop amplifies last-bit changes:
plain ``a*b + c`` sums moved ``tilt = acos(R[2, 2])`` near zero tilt by 1e-9 in a swing flight.)
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

from slungenv.fma import dot3

E3 = np.array([0.0, 0.0, 1.0])
E3.setflags(write=False)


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


# ------------------------------------------------------------------ SO(3) kernels (numba)
@register_jitable(cache=True, no_cfunc_wrapper=True)
def _expm_into(E, w0, w1, w2):
    """``E = exp(hat(w))`` (Rodrigues): ``I + a K + (b K) K`` with ``K = hat(w)``."""
    th = math.sqrt(dot3(w0, w1, w2, w0, w1, w2))
    if th < 1e-8:  # series: a = 1, b = 1/2 (exact to rounding below 1e-8)
        a, b = 1.0, 0.5
    else:
        a = math.sin(th) / th
        # th * th, correctly rounded (numpy's th**2 was libm pow, 1 ulp off in ~1e-3 of cases;
        # LLVM folds a constant ** 2.0 to the product anyway).
        b = (1.0 - math.cos(th)) / (th * th)
    K = ((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0))
    for i in range(3):
        bK0, bK1, bK2 = b * K[i][0], b * K[i][1], b * K[i][2]
        for j in range(3):
            s = dot3(bK0, bK1, bK2, K[0][j], K[1][j], K[2][j])
            E[i, j] = ((1.0 if i == j else 0.0) + a * K[i][j]) + s


@numba.njit(cache=True, no_cfunc_wrapper=True)
def expm_so3_kernel(w):
    """:func:`expm_so3` of a float64 3-vector, unchecked."""
    E = np.empty((3, 3))
    _expm_into(E, w[0], w[1], w[2])
    return E


@numba.njit(cache=True, no_cfunc_wrapper=True)
def propagate_attitude_kernel(R, w, h):
    """``R @ expm_so3(w * h)`` (float64 ``R`` 3x3, ``w`` 3-vector), unchecked."""
    E = np.empty((3, 3))
    _expm_into(E, w[0] * h, w[1] * h, w[2] * h)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = dot3(R[i, 0], R[i, 1], R[i, 2], E[0, j], E[1, j], E[2, j])
    return out


def _vec3(name: str, v: object) -> np.ndarray:
    a = np.ascontiguousarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got shape {a.shape}")
    return a


def _mat3(name: str, M: object) -> np.ndarray:
    a = np.ascontiguousarray(M, dtype=np.float64)
    if a.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got shape {a.shape}")
    return a


def expm_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp(hat(w)) for a rotation vector w (shape (3,); compiled)."""
    return expm_so3_kernel(_vec3("w", w))


def propagate_attitude(R: np.ndarray, w: np.ndarray, h: float) -> np.ndarray:
    """``R @ expm_so3(w * h)``: the attitude after a body rate ``w`` held for ``h`` (compiled)."""
    return propagate_attitude_kernel(_mat3("R", R), _vec3("w", w), float(h))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _relative_cos_into(M, Ra, Rb):
    """``M = Ra^T Rb`` (numpy's product order, :func:`dot3`); returns :func:`logm_so3`'s cosine
    of its angle, ``clip((trace(M) - 1) / 2, -1, 1)`` (a NaN stays NaN, as with ``np.clip``)."""
    for i in range(3):
        for j in range(3):
            M[i, j] = dot3(Ra[0, i], Ra[1, i], Ra[2, i], Rb[0, j], Rb[1, j], Rb[2, j])
    c = ((M[0, 0] + M[1, 1]) + M[2, 2] - 1.0) / 2.0
    if c < -1.0:
        return -1.0
    if c > 1.0:
        return 1.0
    return c


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _geodesic_into(R, Ra, M, k, s):
    """``R = Ra expm_so3(s w)`` with ``w = k vee(M)`` (``k`` 0: ``w = vee(M)``), as numpy's
    ``Ra @ expm_so3(s * (k * vee(M)))``."""
    w0 = 0.5 * (M[2, 1] - M[1, 2])
    w1 = 0.5 * (M[0, 2] - M[2, 0])
    w2 = 0.5 * (M[1, 0] - M[0, 1])
    if k != 0.0:
        w0, w1, w2 = k * w0, k * w1, k * w2
    E = np.empty((3, 3))
    _expm_into(E, s * w0, s * w1, s * w2)
    for i in range(3):
        for j in range(3):
            R[i, j] = dot3(Ra[i, 0], Ra[i, 1], Ra[i, 2], E[0, j], E[1, j], E[2, j])


def geodesic(Ra: np.ndarray, Rb: np.ndarray, s: float) -> np.ndarray:
    """The rotation a fraction ``s`` of the way from ``Ra`` to ``Rb`` along the geodesic,
    ``Ra @ expm_so3(s * logm_so3(Ra.T @ Rb))`` (float64 3 x 3 inputs, unchecked), with the same
    bits: the products and sums compiled in numpy's order, the angle's ``arccos`` and ``sin``
    numpy's own (see the module docstring); near pi, that formula itself."""
    M = np.empty((3, 3))
    th = np.arccos(_relative_cos_into(M, Ra, Rb))
    if th < 1e-8:
        k = 0.0  # logm_so3's small-angle branch: vee(M)
    elif np.pi - th < 1e-6:
        return Ra @ expm_so3(s * logm_so3(M))
    else:
        k = float(th / np.sin(th))
    R = np.empty((3, 3))
    _geodesic_into(R, Ra, M, k, float(s))
    return R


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
