"""Cable constraint: from the camera ray to the payload position relative to the quadrotor.

Under the taut-cable assumption the payload centre lies on the sphere of radius ``l`` around the
cable attachment ``a`` (the body origin by default). The camera at ``c`` (body frame) sees the
*tag*, which sits on top of the payload sphere: tag centre ``= payload centre + o`` with
``o = r R^T n_tag`` (``r`` the payload radius, ``n_tag`` the tag normal in the world, ``e3`` for
the simulator's non-rotating payload, so ``o`` needs the attitude ``R`` at the exposure). The tag
centre is ``c + d n`` for the unit ray ``n`` (body frame), so the payload centre relative to the
attachment is ``y = w + d n`` with ``w = c - a - o``, and ``|y| = l`` gives

    d^2 + 2 (w . n) d + |w|^2 - l^2 = 0.

Root choice: the load is in front of the camera (``d > 0``). With the camera inside the cable
sphere (``|w| < l``, always the case on a real vehicle) exactly one root is positive. With the
camera outside the sphere both roots can be positive (the ray crosses the sphere twice): the one
that puts the load lowest in the body frame (smallest ``y_z``, "below the vehicle") is kept. No
positive root, or a ray that misses the sphere: no solution (None).

Then ``l p^B = y`` is the EKF's measurement ``x_L^B`` (relative to the attachment; the payload
centre relative to the body origin is ``a + y``) and ``p^B = y / l``.

Linearisation for the measurement covariance: differentiating ``|w + d n| = l`` gives
``dy = d (I - n y^T / (y . n)) dn`` (singular only for a ray grazing the sphere, ``y . n -> 0``).

The intersection and the whole pixel -> ``(z, cov)`` chain are numba kernels
(:func:`solve_into`, :func:`measure_into`, composing the camera's :func:`ray_into` and
:func:`ray_jacobian_into`): their one implementation, which :func:`solve_cable` and
:func:`pixel_to_cable` wrap. Their sums are fused multiply-adds in the order numpy's ``@``
(OpenBLAS) took for the expressions they replaced on the machine that recorded the trajectory
fixtures (:mod:`slungenv.sensors.camera`), so they give the same bits there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from slungenv.fma import dot3, fma
from slungenv.geometry import E3
from slungenv.params import SystemParams
from slungenv.sensors.camera import (
    CameraCalibration,
    camera_extrinsics,
    ray_into,
    ray_jacobian_into,
)

# Outcomes of the kernels.
SOLVED, NO_SOLUTION, BAD_RAY, NOT_FINITE = 1, 0, -1, -2


@numba.njit(cache=True, no_cfunc_wrapper=True)
def solve_into(y, dz, n, w0, w1, w2, length):
    """Intersect the unit ray ``n`` from ``w`` (camera minus attachment minus tag offset) with the
    sphere ``|y| = length``: ``y = w + d n`` into ``y``, ``dz = d (I - n y^T / (y . n))`` into
    ``dz``. Returns ``(SOLVED, d)`` or ``(NO_SOLUTION, nan)`` (module docstring for the roots).
    """
    n0, n1, n2 = n[0], n[1], n[2]
    b = dot3(w0, w1, w2, n0, n1, n2)
    disc = b * b - dot3(w0, w1, w2, w0, w1, w2) + length * length
    if disc < 0:
        return NO_SOLUTION, math.nan
    sq = math.sqrt(disc)
    d = math.nan
    for r in (-b + sq, -b - sq):  # the positive root with the lowest load, the first on ties
        if r > 0 and (d != d or w2 + r * n2 < w2 + d * n2):
            d = r
    if d != d:
        return NO_SOLUTION, math.nan
    y[0], y[1], y[2] = w0 + d * n0, w1 + d * n1, w2 + d * n2
    yn = dot3(y[0], y[1], y[2], n0, n1, n2)
    if abs(yn) < 1e-9 * length:
        return NO_SOLUTION, math.nan  # grazing ray: the range is not determined to first order
    for i in range(3):
        for j in range(3):
            dz[i, j] = d * ((1.0 if i == j else 0.0) - n[i] * y[j] / yn)
    return SOLVED, d


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _unit_ray(n, r0, r1, r2):
    """``n = r / |r|``; False for a non-finite or zero ``r``."""
    nn = math.sqrt(dot3(r0, r1, r2, r0, r1, r2))
    if not (math.isfinite(r0) and math.isfinite(r1) and math.isfinite(r2) and nn > 0):
        return False
    n[0], n[1], n[2] = r0 / nn, r1 / nn, r2 / nn
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def measure_into(z, cov, dz, u, v, R, n_tag, h, c_B, R_BC, a, length, sigma2, cam):
    """Pixel ``(u, v)`` -> ``z = x_L^B`` (into ``z``), ``cov = sigma2 J J^T`` with ``J`` =
    d z / d pixel, and ``dz`` = d z / d n (see :func:`pixel_to_cable`).

    ``cam``: ``(center, A_inv, poly, dpoly)`` of the calibration; ``R`` the attitude at the
    exposure (the tag offset ``h R^T n_tag``). Returns ``(code, d)``: ``SOLVED``,
    ``NO_SOLUTION``, ``BAD_RAY`` (a non-finite pixel) or ``NOT_FINITE`` (an overflow).
    """
    center, Ai, poly, dpoly = cam
    nC = np.empty(3)
    ray_into(nC, u, v, center, Ai, poly)
    r = np.empty(3)
    for i in range(3):  # R_BC n^C, the order of OpenBLAS's 3 x 3 gemv
        r[i] = fma(R_BC[i, 2], nC[2], fma(R_BC[i, 0], nC[0], R_BC[i, 1] * nC[1]))
    n = np.empty(3)
    if not _unit_ray(n, r[0], r[1], r[2]):
        return BAD_RAY, math.nan
    w = np.empty(3)
    for i in range(3):
        o = h * dot3(R[0, i], R[1, i], R[2, i], n_tag[0], n_tag[1], n_tag[2])  # h R^T n_tag
        w[i] = c_B[i] - a[i] - o
    code, d = solve_into(z, dz, n, w[0], w[1], w[2], length)
    if code != SOLVED:
        return code, d
    Jc = np.empty((3, 2))
    ray_jacobian_into(Jc, u, v, center, Ai, poly, dpoly)
    M = np.empty((3, 3))
    for i in range(3):  # (dz R_BC) Jc
        for j in range(3):
            M[i, j] = dot3(dz[i, 0], dz[i, 1], dz[i, 2], R_BC[0, j], R_BC[1, j], R_BC[2, j])
    J = np.empty((3, 2))
    for i in range(3):
        for j in range(2):
            J[i, j] = dot3(M[i, 0], M[i, 1], M[i, 2], Jc[0, j], Jc[1, j], Jc[2, j])
    ok = True
    for i in range(3):
        ok = ok and math.isfinite(z[i])
        for j in range(3):
            cov[i, j] = sigma2 * fma(J[i, 1], J[j, 1], J[i, 0] * J[j, 0])
            ok = ok and math.isfinite(cov[i, j])
    return (SOLVED if ok else NOT_FINITE), d


@dataclass(frozen=True)
class CableSolution:
    """Payload position from one camera ray.

    Attributes:
        z: ``l p^B``, payload centre relative to the attachment in the body frame [m].
        p_B: unit cable direction in the body frame (attachment to payload).
        x_L_B: payload centre relative to the body origin, body frame [m].
        d: distance from the camera to the tag along the ray [m].
        dz_dn: Jacobian of ``z`` with respect to the unit ray ``n`` (3 x 3).
    """

    z: np.ndarray
    p_B: np.ndarray
    x_L_B: np.ndarray
    d: float
    dz_dn: np.ndarray


def solve_cable(
    ray_B: np.ndarray,
    camera_pos_B: np.ndarray,
    length: float,
    *,
    attach_B: np.ndarray | None = None,
    tag_offset_B: np.ndarray | None = None,
) -> CableSolution | None:
    """Intersect the camera ray with the cable sphere (see the module docstring).

    Args:
        ray_B: ray direction in the body frame (normalised here).
        camera_pos_B: camera centre in the body frame [m].
        length: cable length ``l`` [m].
        attach_B: cable attachment in the body frame [m] (default: the origin).
        tag_offset_B: tag centre minus payload centre, body frame [m] (default: none).

    Returns:
        The solution, or None when no root puts the load in front of the camera.
    """
    r = np.asarray(ray_B, dtype=float).reshape(3)
    n = np.empty(3)
    if not _unit_ray(n, float(r[0]), float(r[1]), float(r[2])):
        raise ValueError(f"ray_B must be a finite nonzero vector, got {ray_B!r}")
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"length must be > 0, got {length!r}")
    a = np.zeros(3) if attach_B is None else np.asarray(attach_B, dtype=float).reshape(3)
    o = np.zeros(3) if tag_offset_B is None else np.asarray(tag_offset_B, dtype=float).reshape(3)
    w = np.asarray(camera_pos_B, dtype=float).reshape(3) - a - o
    y, dz_dn = np.empty(3), np.empty((3, 3))
    code, d = solve_into(y, dz_dn, n, float(w[0]), float(w[1]), float(w[2]), float(length))
    if code != SOLVED:
        return None
    return CableSolution(z=y, p_B=y / length, x_L_B=a + y, d=float(d), dz_dn=dz_dn)


@dataclass(frozen=True)
class CableMeasurement:
    """The EKF's position measurement from one pixel.

    Attributes:
        z: ``x_L^B = l p^B`` relative to the attachment, body frame [m].
        cov: its covariance from the pixel noise (3 x 3, rank 2: the cable fixes the range).
        solution: the underlying :class:`CableSolution`.
    """

    z: np.ndarray
    cov: np.ndarray
    solution: CableSolution


def pixel_to_cable(
    params: SystemParams,
    calib: CameraCalibration,
    pixel: np.ndarray,
    R: np.ndarray,
    *,
    pixel_sigma: float | None = None,
    tag_height: float | None = None,
    n_tag: np.ndarray = E3,
) -> CableMeasurement | None:
    """Pixel of the tag centre -> ``x_L^B`` and its covariance (None when there is no solution).

    Args:
        params: camera pose, cable length, attachment, payload radius.
        calib: camera calibration (back-projection and its Jacobian).
        pixel: tag centre ``(u, v)`` [px].
        R: body attitude at the exposure (for the tag offset, which is vertical in the world).
        pixel_sigma: per-axis pixel noise [px] (default ``calib.pixel_sigma``).
        tag_height: distance from the payload centre to the tag centre along ``n_tag`` [m]
            (default ``params.payload_radius``: the tag on top of the sphere).
        n_tag: tag normal in the world frame.
    """
    sigma = calib.pixel_sigma if pixel_sigma is None else float(pixel_sigma)
    h = params.payload_radius if tag_height is None else float(tag_height)
    res = measure(params, calib, pixel, R, sigma**2, h, n_tag)
    if res is None:
        return None
    z, cov, dz_dn, d = res
    a = np.asarray(params.attach_offset, dtype=float)
    sol = CableSolution(z=z, p_B=z / params.l, x_L_B=a + z, d=d, dz_dn=dz_dn)
    return CableMeasurement(z=z, cov=cov, solution=sol)


def measure(
    params: SystemParams,
    calib: CameraCalibration,
    pixel: np.ndarray,
    R: np.ndarray,
    sigma2: float,
    tag_height: float,
    n_tag: np.ndarray = E3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """:func:`pixel_to_cable` as arrays ``(z, cov, dz_dn, d)`` (None without a solution): one
    call into :func:`measure_into`, for the estimator's per-detection path. ``sigma2`` is the
    pixel variance [px^2]. The arrays returned are finite (else ValueError)."""
    pix = np.asarray(pixel, dtype=float).reshape(2)
    u, v = float(pix[0]), float(pix[1])
    if not (math.isfinite(u) and math.isfinite(v)):
        raise ValueError(f"pixel must be finite, got {pixel!r}")
    Rm = np.ascontiguousarray(R, dtype=float)
    nt = np.ascontiguousarray(n_tag, dtype=float)
    if Rm.shape != (3, 3) or nt.shape != (3,):
        raise ValueError(f"R must be 3x3 and n_tag (3,), got {Rm.shape}, {nt.shape}")
    c_B, R_BC = camera_extrinsics(params)
    z, cov, dz = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    code, d = measure_into(
        z, cov, dz, u, v, Rm, nt, float(tag_height), c_B, R_BC,
        np.asarray(params.attach_offset, dtype=float),
        float(params.l), float(sigma2), calib.kernel_constants,
    )  # fmt: skip
    if code == BAD_RAY:
        raise ValueError(f"pixel {pixel!r} gives no finite ray")
    if code == NOT_FINITE:
        raise ValueError(f"pixel {pixel!r} gives a non-finite measurement or covariance")
    if code != SOLVED:
        return None
    return z, cov, dz, float(d)


@dataclass(frozen=True)
class CableVelocity:
    """Backward-difference velocity of ``x_L^B``.

    Attributes:
        zdot: ``(z_k - z_{k-1}) / dt`` [m/s].
        cov: its covariance ``(S_k + S_{k-1}) / dt^2``.
        cross: covariance between ``z_k`` and ``zdot``, ``S_k / dt`` (the shared noise).
        dt: time between the two measurements [s].
    """

    zdot: np.ndarray
    cov: np.ndarray
    cross: np.ndarray
    dt: float


class CableDifferentiator:
    """Numerical derivative of successive ``x_L^B`` measurements (the paper's ``x_L^B dot``).

    A first-order backward difference of the last two accepted measurements: exact for motion at
    constant ``z_dot``; otherwise it estimates the derivative at the midpoint ``t_k - dt/2`` (a
    lag of half a frame, error ``dt/2 * z_ddot`` at ``t_k``). Its noise is correlated with the
    two position measurements it uses, which :class:`CableVelocity` reports (``cross``) but a
    filter fusing successive differences as independent still double counts: that is why the
    EKF treats the velocity measurement as optional. A gap longer than ``max_gap`` (a dropout)
    restarts the difference.
    """

    def __init__(self, max_gap: float) -> None:
        if not (np.isfinite(max_gap) and max_gap > 0):
            raise ValueError(f"max_gap must be > 0, got {max_gap!r}")
        self.max_gap = float(max_gap)
        self.reset()

    def reset(self) -> None:
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def estimate(self, t: float, z: np.ndarray, cov: np.ndarray) -> CableVelocity | None:
        """The velocity a measurement at ``t`` would give (no state change); None without a
        predecessor within ``max_gap``."""
        last = self._last
        if last is None:
            return None
        dt = float(t) - last[0]
        if not 0 < dt <= self.max_gap:
            return None
        z = np.asarray(z, dtype=float)
        cov = np.asarray(cov, dtype=float)
        return CableVelocity(
            zdot=(z - last[1]) / dt, cov=(cov + last[2]) / dt**2, cross=cov / dt, dt=dt
        )

    def push(self, t: float, z: np.ndarray, cov: np.ndarray) -> None:
        """Make the measurement at ``t`` the predecessor of the next one (e.g. once accepted)."""
        self._last = (
            float(t),
            np.asarray(z, dtype=float).copy(),
            np.asarray(cov, dtype=float).copy(),
        )

    def update(self, t: float, z: np.ndarray, cov: np.ndarray) -> CableVelocity | None:
        """:meth:`estimate` then :meth:`push`."""
        v = self.estimate(t, z, cov)
        self.push(t, z, cov)
        return v


__all__ = [
    "CableDifferentiator",
    "CableMeasurement",
    "CableSolution",
    "CableVelocity",
    "measure",
    "pixel_to_cable",
    "solve_cable",
]
