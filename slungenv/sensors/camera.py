"""Omnidirectional camera model (Scaramuzza / OCamCalib) and the downward camera's calibration.

Frames and pixels (one convention for the whole package):

* Camera frame **C** ("computer-vision" frame): origin at the projection centre, ``z`` along the
  optical axis (into the scene), ``x`` along increasing pixel column ``u`` (image right), ``y``
  along increasing pixel row ``v`` (image down). Right-handed.
* MuJoCo's camera frame **M** looks along its own ``-z`` with the image up along its ``+y``, so
  ``C = (x_M, -y_M, -z_M)``: the fixed rotation :data:`R_MC` = diag(1, -1, -1) maps C vectors to
  M vectors (it is its own inverse). With ``params.camera_quat`` (body <- M) the camera-to-body
  rotation is ``R_BC = quat_to_rotmat(camera_quat) @ R_MC`` (:func:`camera_extrinsics`). For the
  default identity quaternion: image right = body forward (x), image down = body right (-y),
  optical axis = body down (-z). ``tests/test_camera.py`` proves this against MuJoCo renders.
* Pixels ``(u, v)``: column and row, with integer values at pixel *centres*, ``(0, 0)`` the
  centre of the top-left pixel; the image covers ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
  (OCamCalib swaps rows and columns; here ``xc`` goes with ``u`` and ``yc`` with ``v``.)

Model (Scaramuzza et al., IROS 2006; the OCamCalib toolbox): an affine map takes the sensor point
``(u', v')`` to the pixel, ``[u, v] = [[c, d], [e, 1]] [u', v'] + [xc, yc]``, and the ray through
it is ``n^C ~ [u', v', f(rho)]`` with ``rho = |(u', v')|`` and ``f(rho) = a0 + a1 rho + ... +
aN rho^N`` (``a1 = 0`` in OCamCalib; any coefficients are accepted). ``a0 > 0`` because the
optical axis looks along ``+z``. Projecting a point needs the inverse: ``rho`` solves
``f(rho) = rho z / r`` with ``r = |(x, y)|``, and the smallest positive real root in the valid
range ``[0, rho_max]`` is kept, where ``rho_max`` is where the ray angle from the axis,
``theta(rho) = atan2(rho, f(rho))``, reaches half the field of view. ``theta`` must increase
strictly on ``[0, rho_max]`` (checked), so that root is unique there.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numba
import numpy as np
from numba.extending import register_jitable
from scipy.optimize import brentq

from slungenv.fma import dot3, fma
from slungenv.geometry import quat_to_rotmat
from slungenv.params import SystemParams

R_MC = np.diag([1.0, -1.0, -1.0])
"""Rotation from the camera frame C (z forward, x right, y down) to MuJoCo's camera frame M."""
R_MC.setflags(write=False)

# Design target of the default lens: equidistant fisheye rho = k * theta with k = 145 px and a
# 185 deg field of view, so the image circle (radius ~234 px) fits the 480 px sensor height.
_DEFAULT_FOCAL_PX = 145.0
_DEFAULT_FOV_DEG = 185.0
_DEFAULT_WIDTH, _DEFAULT_HEIGHT = 752, 480


def _fit_equidistant(focal_px: float, fov_deg: float, degree: int) -> tuple[float, ...]:
    """Least-squares OCamCalib polynomial (a1 = 0) of the equidistant lens rho = focal * theta.

    The ray of an equidistant lens at radius rho has ``f(rho) = rho / tan(rho / focal)``; the fit
    runs over ``[0, rho_max]`` (the radius of the field-of-view edge), weighted to minimise the
    angle error.
    """
    if degree < 2:
        raise ValueError(f"degree must be >= 2, got {degree!r}")
    rho_max = focal_px * math.radians(fov_deg) / 2
    rho = np.linspace(0.0, rho_max, 2001)
    theta = rho / focal_px
    f = np.empty_like(rho)
    f[0] = focal_px
    f[1:] = rho[1:] / np.tan(theta[1:])
    powers = [0, *range(2, degree + 1)]
    A = np.stack([(rho / rho_max) ** k for k in powers], axis=1)  # scaled columns: well conditioned
    # Weight each residual of f by d theta / d f = -rho / (rho^2 + f^2), so the fit minimises the
    # ray-angle (hence pixel) error rather than the error of f itself.
    w = focal_px * rho / (rho**2 + f**2) + 1e-3
    coef, *_ = np.linalg.lstsq(A * w[:, None], f * w, rcond=None)
    poly = np.zeros(degree + 1)
    poly[powers] = coef / rho_max ** np.asarray(powers, dtype=float)
    return tuple(float(a) for a in poly)


_DEFAULT_POLY = _fit_equidistant(_DEFAULT_FOCAL_PX, _DEFAULT_FOV_DEG, 4)


def _finite(name: str, value: Any) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {value!r}") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


_F64 = np.dtype(np.float64)


# ------------------------------------------------------------------ projection kernels (numba)
@register_jitable(cache=True, no_cfunc_wrapper=True)
def _poly_t(B, n, t):
    """Horner ``sum_k B[k] t^k`` from the top, as numpy's ``polyval``."""
    v = B[n]
    for k in range(n - 1, -1, -1):
        v = B[k] + v * t
    return v


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _dpoly_t(B, n, t):
    """Horner of the derivative, coefficients ``k B[k]`` (numpy's ``polyval`` of them)."""
    v = B[n] * n
    for k in range(n - 1, 0, -1):
        v = B[k] * k + v * t
    return v


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _pixel_of(s0, s1, A, center):
    """Pixel ``A s + centre`` of a sensor point: numpy's ``s @ A.T + centre`` on OpenBLAS (one
    rounded product plus a fused multiply-add per entry)."""
    return fma(s0, A[0, 0], s1 * A[0, 1]) + center[0], fma(s0, A[1, 0], s1 * A[1, 1]) + center[1]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _project_rows(X, poly, b, n, rho_max, A, center, width, height, pix, valid):
    """:meth:`CameraCalibration.project` of the points ``X`` (N x 3, camera frame) into ``pix``
    (N x 2, NaN where there is no image point) and ``valid`` (in the field of view and on the
    sensor). False (nothing written) when an entry is not finite.

    Off the optical axis ``rho`` solves ``f(rho) = m rho`` (``m = z / r``): for a linear ``f``
    directly, else :func:`_solve_rho`'s root from the pinhole guess, then three Newton steps on
    the polynomial in ``t = rho / rho_max`` (``b``: its coefficients to degree ``n``, the
    ``t`` term replaced per point) polish it to machine precision; kept if ``t`` is in
    ``[-1e-12, 1 + 1e-12]``. On the axis in front ``rho = 0``; on the axis behind, at the
    origin and outside the field of view no image."""
    N = X.shape[0]
    for i in range(N):
        for j in range(3):
            if not math.isfinite(X[i, j]):
                return False
    a1 = poly[1] if poly.shape[0] > 1 else 0.0
    s = rho_max
    B = b.copy()
    for i in range(N):
        x, y, z = X[i, 0], X[i, 1], X[i, 2]
        valid[i] = False
        pix[i, 0] = math.nan
        pix[i, 1] = math.nan
        nrm = math.sqrt(x * x + y * y + z * z)
        r = math.hypot(x, y)
        if r <= 1e-14 * max(nrm, 1e-300):  # on the optical axis
            if not z > 0:
                continue
            s0, s1 = x * 0.0, y * 0.0
        else:
            m = z / r
            if n <= 1:  # f(rho) = a0 + a1 rho: one linear root
                denom = m - a1
                if not denom > 0:
                    continue
                rho = b[0] / denom
                if not rho <= s * (1 + 1e-12):
                    continue
            else:
                rho = _solve_rho(poly, m, s, poly[0] / m if m > 0 else s)
                if rho < 0.0:
                    continue  # outside the field of view
                t = rho / s
                B[1] = (a1 - m) * s
                for _ in range(3):
                    val = _poly_t(B, n, t)
                    der = _dpoly_t(B, n, t)
                    t = t - (val / der if der != 0 else 0.0)
                if not (t >= -1e-12 and t <= 1 + 1e-12):
                    continue
                rho = (t if t >= 0.0 else 0.0) * s
            scale = rho / r
            s0, s1 = x * scale, y * scale
        u, v = _pixel_of(s0, s1, A, center)
        pix[i, 0], pix[i, 1] = u, v
        valid[i] = u >= -0.5 and u <= width - 0.5 and v >= -0.5 and v <= height - 0.5
    return True


# --------------------------------------------------------- back-projection kernels (numba)
# One pixel at a time, in the order numpy's expressions they replaced took on the machine that
# recorded the trajectory fixtures (OpenBLAS: a vector times a transposed 2 x 2 is one rounded
# product plus a fused multiply-add, a matrix product a chain of fused multiply-adds over k from
# the left, numpy's own reductions plain sums), so the results are the same bits there.
@register_jitable(cache=True, no_cfunc_wrapper=True)
def _horner(c, x):
    """``sum_k c[k] x^k`` from the top, as ``numpy.polynomial.polynomial.polyval``."""
    v = c[c.shape[0] - 1]
    for k in range(c.shape[0] - 2, -1, -1):
        v = c[k] + v * x
    return v


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _sensor_point(u, v, center, Ai):
    """Sensor point ``A^-1 ((u, v) - centre)`` of one pixel."""
    d0, d1 = u - center[0], v - center[1]
    return fma(d0, Ai[0, 0], d1 * Ai[0, 1]), fma(d0, Ai[1, 0], d1 * Ai[1, 1])


@register_jitable(cache=True, no_cfunc_wrapper=True)
def ray_into(n, u, v, center, Ai, poly):
    """``n`` = the unit ray (camera frame C) through the pixel ``(u, v)``: ``[s, f(|s|)]``
    normalised, ``s`` the sensor point (``Ai`` the inverse affine matrix, ``poly`` ``a0..aN``)."""
    s0, s1 = _sensor_point(u, v, center, Ai)
    ss = s0 * s0 + s1 * s1
    f = _horner(poly, math.sqrt(ss))
    nm = math.sqrt(ss + f * f)
    n[0], n[1], n[2] = s0 / nm, s1 / nm, f / nm


@numba.njit(cache=True, no_cfunc_wrapper=True)
def ray_jacobian_into(J, u, v, center, Ai, poly, dpoly):
    """``J`` (3 x 2) = d n / d (u, v) of :func:`ray_into` (``dpoly`` the coefficients of f').

    ``n = m / |m|`` with ``m = [s, f(rho)]``: ``dn/dm = (I - n n^T) / |m|``,
    ``dm/ds = [I; (f'(rho) / rho) s^T]`` (``f'/rho -> 2 a2`` at the axis when ``a1 = 0``) and
    ``ds/d(u, v) = A^-1``.
    """
    s0, s1 = _sensor_point(u, v, center, Ai)
    ss = fma(s1, s1, s0 * s0)
    rho = math.sqrt(ss)
    f = _horner(poly, rho)
    nm = math.sqrt(fma(f, f, ss))
    n0, n1, n2 = s0 / nm, s1 / nm, f / nm
    if rho > 1e-9:
        g = _horner(dpoly, rho) / rho
    else:
        g = 2.0 * poly[2] if poly.shape[0] > 2 else 0.0
        if poly.shape[0] > 1 and poly[1] != 0.0:  # f'/rho diverges at the axis: evaluate near it
            g = _horner(dpoly, 1e-9) / 1e-9
    gs0, gs1 = g * s0, g * s1
    nv = (n0, n1, n2)
    for i in range(3):
        d0 = ((1.0 if i == 0 else 0.0) - nv[i] * n0) / nm
        d1 = ((1.0 if i == 1 else 0.0) - nv[i] * n1) / nm
        d2 = ((1.0 if i == 2 else 0.0) - nv[i] * n2) / nm
        t0 = dot3(d0, d1, d2, 1.0, 0.0, gs0)  # (dn/dm) (dm/ds)
        t1 = dot3(d0, d1, d2, 0.0, 1.0, gs1)
        J[i, 0] = fma(t1, Ai[1, 0], t0 * Ai[0, 0])
        J[i, 1] = fma(t1, Ai[1, 1], t0 * Ai[0, 1])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _diameter_half_angle(u, v, a, b, angle, center, Ai, poly, dpoly):
    """Half the angle between the rays through the ends of the longest *angular* diameter of
    the ellipse centred on the pixel ``(u, v)``, semi-axes ``a``, ``b`` [px], major axis at
    ``angle``: the diameter ``A z`` (``A`` maps the unit circle onto the ellipse's offsets) of
    the largest ``|J A z|``, ``J`` the ray Jacobian at the pixel (the top eigenvector of
    ``A^T J^T J A``, closed form). numpy's order of the formula (its ``@`` in the BLAS orders
    above, ``cross`` plain; the ray dot products as :func:`dot3`)."""
    c, s = math.cos(angle), math.sin(angle)
    A00, A01, A10, A11 = a * c, -b * s, a * s, b * c
    J = np.empty((3, 2))
    ray_jacobian_into(J, u, v, center, Ai, poly, dpoly)
    G00 = fma(J[2, 0], J[2, 0], fma(J[1, 0], J[1, 0], J[0, 0] * J[0, 0]))  # J^T J
    G01 = fma(J[2, 0], J[2, 1], fma(J[1, 0], J[1, 1], J[0, 0] * J[0, 1]))
    G11 = fma(J[2, 1], J[2, 1], fma(J[1, 1], J[1, 1], J[0, 1] * J[0, 1]))
    T00, T01 = fma(A10, G01, A00 * G00), fma(A10, G11, A00 * G01)  # A^T (J^T J)
    T10, T11 = fma(A11, G01, A01 * G00), fma(A11, G11, A01 * G01)
    M00, M01 = fma(T01, A10, T00 * A00), fma(T01, A11, T00 * A01)  # ... A
    M11 = fma(T11, A11, T10 * A01)
    half = 0.5 * math.atan2(2.0 * M01, M00 - M11)
    ch, sh = math.cos(half), math.sin(half)
    w0, w1 = fma(A00, ch, A01 * sh), fma(A10, ch, A11 * sh)  # A (cos, sin)
    n1, n2 = np.empty(3), np.empty(3)
    ray_into(n1, u + w0, v + w1, center, Ai, poly)
    ray_into(n2, u - w0, v - w1, center, Ai, poly)
    c0 = n1[1] * n2[2] - n1[2] * n2[1]
    c1 = n1[2] * n2[0] - n1[0] * n2[2]
    c2 = n1[0] * n2[1] - n1[1] * n2[0]
    sin_ = math.sqrt(dot3(c0, c1, c2, c0, c1, c2))
    return 0.5 * math.atan2(sin_, dot3(n1[0], n1[1], n1[2], n2[0], n2[1], n2[2]))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _back_project_rows(out, pix, center, Ai, poly):
    for i in range(pix.shape[0]):
        ray_into(out[i], pix[i, 0], pix[i, 1], center, Ai, poly)


# The tests of _view_flags, numpy ints: a compiled caller's Python int constant would be typed as
# a literal and compile _view_flags and _pixel_ok once more for it (kernels._NO, ...).
_BOUNDS, _FOV = np.int64(1), np.int64(2)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _pixel_ok(u, v, center, Ai, rho_max, width, height, which):
    """One pixel of :func:`_view_flags`."""
    ok = True
    if which & _BOUNDS:
        ok = u >= -0.5 and u <= width - 0.5 and v >= -0.5 and v <= height - 0.5
    if ok and which & _FOV:
        s0, s1 = _sensor_point(u, v, center, Ai)
        ok = math.sqrt(s0 * s0 + s1 * s1) <= rho_max * (1 + 1e-12)
    return ok


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _view_flags(pix, center, Ai, rho_max, width, height, which, out):
    """Per pixel (N x 2): on the sensor (``which & _BOUNDS``) and inside the field of view
    (``which & _FOV``: the sensor point's radius, :func:`_sensor_point`, at most ``rho_max``);
    False for a NaN pixel."""
    for i in range(pix.shape[0]):
        out[i] = _pixel_ok(pix[i, 0], pix[i, 1], center, Ai, rho_max, width, height, which)


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def project_point(x, y, z, poly, b, n, rho_max, A, center, Ai, width, height, pix):
    """:meth:`CameraCalibration.project` of one camera-frame point into ``pix`` (2,), and why
    it is not imaged (the reason codes of :func:`~slungenv.sensors.measurement.view_tag`):
    0 imaged on the sensor, 1 no image point or one outside the field of view (``"fov"``),
    2 inside the field of view but off the sensor (``"bounds"``); -1 for a non-finite point
    (``pix`` NaN). The constants after the point: :attr:`CameraCalibration.projection_constants`."""
    X = np.empty((1, 3))
    X[0, 0], X[0, 1], X[0, 2] = x, y, z
    P = np.empty((1, 2))
    V = np.empty(1, dtype=np.bool_)
    ok = _project_rows(X, poly, b, n, rho_max, A, center, width, height, P, V)
    pix[0], pix[1] = P[0, 0], P[0, 1]
    if not ok:
        pix[0], pix[1] = math.nan, math.nan
        return -1
    if not (math.isfinite(P[0, 0]) and math.isfinite(P[0, 1])):
        return 1
    if V[0]:
        return 0
    _view_flags(P, center, Ai, rho_max, width, height, _FOV, V)
    return 2 if V[0] else 1


PINHOLE_SIZE_SIGMA = 0.11
"""Default ``size_sigma`` of :meth:`CameraCalibration.pinhole` [px]: the RMS error of the
detector's outer semi-major axis on MuJoCo frames of the downward camera as the image path
renders it (752 x 480, fovy 140 deg, one sample per pixel:
:data:`~slungenv.estimation.loop.IMAGE_RENDER_SAMPLES`; hover range ~0.53 m, a = 6.6 to 30 px,
cable up to 40 deg, vehicle tilts up to 0.3 rad): on 300 frames +0.04 +- 0.09 px (RMS 0.094),
on 300 others +0.04 +- 0.10 px (RMS 0.111), i.e. a per-frame range error of about +- 1 %
(``python docs/results/camera_renders.py --seed 123``, ``--seed 777``). With MuJoCo's default
4 samples per pixel it was -0.09 +- 0.13 px and +1.4 % +- 1.6 %."""

PINHOLE_SIZE_BIAS = 0.0
"""Default ``size_bias`` of :meth:`CameraCalibration.pinhole` [px], which
:func:`~slungenv.sensors.measurement.tag_range` removes from the detector's semi-axes: none. On
the first 300 frames the range is -0.17 % +- 0.05 % (standard error) off uncorrected (on the
others +0.02 % +- 0.06 %), and a bias
of +0.04 px (the semi-major axis's mean error) would make it +0.35 %: the minor axis reads
differently, so the range is best left as it comes. (With 4 samples per pixel the detector read
0.08 px short and the range +1.4 % long: this was -0.08.)"""

# ------------------------------------------------------------ apparent ellipse of a circle
RIM_POINTS = 16
"""Rim points :meth:`CameraCalibration.circle_ellipse` projects (equally spaced in angle)."""


def _spectral_derivative(K: int) -> np.ndarray:
    """Differentiation matrix of the trigonometric interpolant of K equally spaced samples of
    a 2 pi-periodic function (K even; Trefethen, Spectral Methods in MATLAB, ch. 3)."""
    j = np.arange(K)
    diff = (j[:, None] - j[None, :]) % K
    D = np.zeros((K, K))
    off = diff != 0
    D[off] = 0.5 * (-1.0) ** diff[off] / np.tan(diff[off] * math.pi / K)
    D.setflags(write=False)
    return D


_RIM_ANGLES = 2 * np.pi * np.arange(RIM_POINTS) / RIM_POINTS
_RIM_COS = np.cos(_RIM_ANGLES)
_RIM_SIN = np.sin(_RIM_ANGLES)
_RIM_D = _spectral_derivative(RIM_POINTS)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _closed_curve_ellipse(pix, D):
    """Moment ellipse of the region inside the closed curve sampled at ``pix`` (K x 2, equally
    spaced in the curve's periodic parameter): ``(ok, a, b, angle)``.

    Green's theorem turns the area and the first and second moments into integrals over the
    curve; the derivative along it is spectral (``D``) and the integrals the trapezoidal rule,
    which converges geometrically for a smooth periodic curve (16 points: ~1e-6 relative on
    the semi-axes of a projected disk, where the inscribed polygon would be ~1e-2 off). The
    semi-axes are those of the uniform ellipse with the same second moments (``2 sqrt`` of the
    covariance eigenvalues, as the detector's blob ellipse); angle: of the major axis, from
    +u towards +v, in [0, pi).
    """
    K = pix.shape[0]
    mu = 0.0
    mv = 0.0
    for i in range(K):
        mu += pix[i, 0]
        mv += pix[i, 1]
    mu /= K
    mv /= K
    area = 0.0
    su = 0.0
    sv = 0.0
    suu = 0.0
    svv = 0.0
    suv = 0.0
    for i in range(K):
        du = 0.0
        dv = 0.0
        for j in range(K):
            du += D[i, j] * (pix[j, 0] - mu)
            dv += D[i, j] * (pix[j, 1] - mv)
        x = pix[i, 0] - mu
        y = pix[i, 1] - mv
        area += x * dv - y * du
        su += x * x * dv
        sv -= y * y * du
        suu += x * x * x * dv
        svv -= y * y * y * du
        suv += x * x * y * dv
    h = 2.0 * math.pi / K
    area *= 0.5 * h
    if not (math.isfinite(area) and area != 0.0):
        return False, 0.0, 0.0, 0.0
    cu = 0.5 * h * su / area
    cv = 0.5 * h * sv / area
    c00 = h * suu / (3.0 * area) - cu * cu
    c11 = h * svv / (3.0 * area) - cv * cv
    c01 = 0.5 * h * suv / area - cu * cv
    m = 0.5 * (c00 + c11)
    d = 0.5 * (c00 - c11)
    rad = math.sqrt(d * d + c01 * c01)
    ev0 = m - rad
    ev1 = m + rad
    if not ev0 > 0:
        return False, 0.0, 0.0, 0.0
    angle = 0.5 * math.atan2(2.0 * c01, c00 - c11)
    if angle < 0.0:
        angle += math.pi
    if angle >= math.pi:
        angle -= math.pi
    return True, 2.0 * math.sqrt(ev1), 2.0 * math.sqrt(ev0), angle


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _solve_rho(poly, m, rho_max, guess):
    """The root of ``f(rho) = m rho`` in ``[0, rho_max]`` (unique there: theta(rho) increases
    strictly), or -1 when there is none. Newton from ``guess``, safeguarded by bisection on the
    bracket ``g(0) = a0 > 0 >= g(rho_max)``."""
    n = poly.shape[0]
    hi_val = _horner(poly, rho_max) - m * rho_max
    if hi_val > 0.0:
        return -1.0  # outside the field of view
    lo, hi = 0.0, rho_max
    rho = min(max(guess, 0.0), rho_max)
    for _ in range(60):
        g = _horner(poly, rho) - m * rho
        if g > 0.0:
            lo = rho
        else:
            hi = rho
        der = poly[n - 1] * (n - 1)  # f'(rho) by Horner
        for k in range(n - 2, 0, -1):
            der = poly[k] * k + der * rho
        dg = der - m
        step = g / dg if dg != 0.0 else math.inf
        nxt = rho - step
        if not (nxt > lo and nxt < hi):
            nxt = 0.5 * (lo + hi)
        if abs(nxt - rho) <= 1e-14 * rho_max:
            return nxt
        rho = nxt
    return rho


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _disk_pixels(cx, cy, cz, e1, e2, radius, cosk, sink, poly, rho_max, A, center, width, height):
    """Pixels of the rim points ``c + radius (cos t e1 + sin t e2)`` (camera frame C) and
    whether all are imaged (in the field of view, on the sensor, none on the optical axis)."""
    K = cosk.shape[0]
    pix = np.empty((K, 2))
    rho = rho_max * 0.5
    first = True
    for i in range(K):
        x = cx + radius * (cosk[i] * e1[0] + sink[i] * e2[0])
        y = cy + radius * (cosk[i] * e1[1] + sink[i] * e2[1])
        z = cz + radius * (cosk[i] * e1[2] + sink[i] * e2[2])
        r = math.hypot(x, y)
        if not r > 1e-12 * math.sqrt(x * x + y * y + z * z):
            return pix, False
        m = z / r
        if first:  # the pinhole guess for the first point, then the neighbour's root
            rho = poly[0] / m if m > 0 else rho_max
            first = False
        rho = _solve_rho(poly, m, rho_max, rho)
        if rho < 0.0:
            return pix, False
        s0 = x * (rho / r)
        s1 = y * (rho / r)
        u = A[0, 0] * s0 + A[0, 1] * s1 + center[0]
        v = A[1, 0] * s0 + A[1, 1] * s1 + center[1]
        if not (u >= -0.5 and u <= width - 0.5 and v >= -0.5 and v <= height - 0.5):
            return pix, False
        pix[i, 0] = u
        pix[i, 1] = v
    return pix, True


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def disk_ellipse(cx, cy, cz, nx, ny, nz, radius, proj):
    """:meth:`CameraCalibration.circle_ellipse` in one call (also from other kernels):
    ``(ok, a, b, angle)`` of the disk with centre ``c`` and normal ``n`` (camera frame),
    ``proj`` the calibration's :attr:`~CameraCalibration.projection_constants`: the rim in an
    orthonormal basis of the disk's plane, its pixels (:func:`_disk_pixels`), their moment
    ellipse."""
    poly, _, _, rho_max, A, center, _, width, height = proj
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx, ny, nz = nx / nn, ny / nn, nz / nn
    hx, hy = (1.0, 0.0) if abs(nx) < 0.9 else (0.0, 1.0)  # a helper not along n
    e1 = np.empty(3)  # n x helper (helper_z = 0)
    e1[0] = -nz * hy
    e1[1] = nz * hx
    e1[2] = nx * hy - ny * hx
    l1 = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    e1 /= l1
    e2 = np.empty(3)  # n x e1
    e2[0] = ny * e1[2] - nz * e1[1]
    e2[1] = nz * e1[0] - nx * e1[2]
    e2[2] = nx * e1[1] - ny * e1[0]
    pix, ok = _disk_pixels(
        cx, cy, cz, e1, e2, radius, _RIM_COS, _RIM_SIN, poly, rho_max, A, center, width, height
    )
    if not ok:
        return False, 0.0, 0.0, 0.0
    return _closed_curve_ellipse(pix, _RIM_D)


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics (OCamCalib model), timing and measurement-noise model of the downward camera.

    Frozen and validated: any bad value raises ValueError naming it. The default is a realistic
    downward fisheye on a 752 x 480 global-shutter sensor (an MT9V034-class machine-vision camera
    as used on small quadrotors): an equidistant-like lens (design ``rho = 145 px * theta``) with
    a 185 deg field of view, fitted by a 4th-order OCamCalib polynomial (``a1 = 0``; the fit
    deviates from the equidistant design by < 0.15 px, tested), its centre a few pixels off the
    sensor centre and a near-identity stretch as real calibrations give (illustrative values that
    also exercise the affine part of the model).

    Attributes:
        width, height: image size [px].
        center: ``(xc, yc)``, the pixel of the optical axis (column, row) [px].
        stretch: ``(c, d, e)`` of the affine matrix ``[[c, d], [e, 1]]`` (sensor to pixel).
        poly: ``(a0, a1, ..., aN)`` of ``f(rho)`` [px^(1-k) for a_k], ``a0 > 0``.
        fov_deg: full field of view (twice the largest ray angle from the axis) [deg].
        rate_hz: frame rate [Hz].
        exposure_offset_s: time of the first exposure [s] (frames at ``offset + k / rate``).
        latency_s: time from exposure to the detection being available (transfer + processing) [s].
        pixel_sigma: standard deviation of the detected tag centre per axis [px].
        size_sigma: standard deviation of each measured semi-axis of the tag's outer ellipse
            [px] (geometric path; :func:`~slungenv.sensors.measurement.tag_range` turns it into
            a range std). Default 0.15 px: a WhyCon-like detector takes the axes from the second
            moments of the thresholded blob, so per-pixel quantisation averages out over the
            ~2 pi a edge pixels (~0.03 px at a = 11 px) and what remains is the sub-pixel edge
            error of a real lens and sensor (blur, noise, threshold placement), a few tenths of
            a pixel on the radius, i.e. ~1.4 % of the range at hover (a ~ 11 px). The rendered
            pinhole path measures its own (:meth:`pinhole`).
        size_bias: mean error of each measured semi-axis [px], removed by
            :func:`~slungenv.sensors.measurement.tag_range` (a calibration of the detector:
            0 on the geometric path, :data:`PINHOLE_SIZE_BIAS` for rendered frames).
        outlier_prob: probability that a detection is a gross outlier (uniform over the view).
        dropout_prob: probability that the detector misses a frame in which the tag is visible
            (motion blur, glare; independent per frame).
        max_incidence_deg: the tag is only detected when the angle between its normal and the
            line of sight is below this [deg] (a flat tag seen edge-on is not detectable).
    """

    width: int = _DEFAULT_WIDTH
    height: int = _DEFAULT_HEIGHT
    center: tuple[float, float] = (377.8, 237.9)
    stretch: tuple[float, float, float] = (1.0005, 0.0003, -0.0002)
    poly: tuple[float, ...] = _DEFAULT_POLY
    fov_deg: float = _DEFAULT_FOV_DEG
    rate_hz: float = 30.0
    exposure_offset_s: float = 0.0
    latency_s: float = 0.030
    pixel_sigma: float = 0.5
    size_sigma: float = 0.15
    size_bias: float = 0.0
    outlier_prob: float = 0.01
    dropout_prob: float = 0.0
    max_incidence_deg: float = 80.0
    _rho_max: float = field(init=False, repr=False, compare=False)
    _b: Any = field(init=False, repr=False, compare=False)
    _n: int = field(init=False, repr=False, compare=False)
    _A: Any = field(init=False, repr=False, compare=False)
    _A_inv: Any = field(init=False, repr=False, compare=False)
    _center: Any = field(init=False, repr=False, compare=False)
    _poly: Any = field(init=False, repr=False, compare=False)
    _dpoly: Any = field(init=False, repr=False, compare=False)
    _cam: Any = field(init=False, repr=False, compare=False)
    _proj: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        center = _finite("center", self.center).reshape(-1)
        if center.shape != (2,):
            raise ValueError(f"center must be 2 numbers, got {self.center!r}")
        if not (-0.5 <= center[0] <= self.width - 0.5 and -0.5 <= center[1] <= self.height - 0.5):
            raise ValueError(
                f"center {self.center!r} lies outside the {self.width}x{self.height} image"
            )
        object.__setattr__(self, "center", (float(center[0]), float(center[1])))
        stretch = _finite("stretch", self.stretch).reshape(-1)
        if stretch.shape != (3,):
            raise ValueError(f"stretch must be 3 numbers (c, d, e), got {self.stretch!r}")
        c, d, e = stretch
        det = c - d * e
        if not det > 1e-6:
            raise ValueError(
                f"stretch (c, d, e) = {self.stretch!r} gives det(c - d e) = {det!r}; "
                "it must be > 0 (invertible, no mirroring)"
            )
        object.__setattr__(self, "stretch", (float(c), float(d), float(e)))
        poly = _finite("poly", self.poly).reshape(-1)
        if poly.size < 1:
            raise ValueError("poly must have at least a0")
        if not poly[0] > 0:
            raise ValueError(f"poly[0] = a0 must be > 0 (optical axis along +z), got {poly[0]!r}")
        object.__setattr__(self, "poly", tuple(float(a) for a in poly))
        fov = float(_finite("fov_deg", self.fov_deg))
        if not 0 < fov < 360:
            raise ValueError(f"fov_deg must be in (0, 360), got {self.fov_deg!r}")
        object.__setattr__(self, "fov_deg", fov)
        for name in (
            "rate_hz",
            "latency_s",
            "exposure_offset_s",
            "pixel_sigma",
            "size_sigma",
            "size_bias",
            "outlier_prob",
            "dropout_prob",
            "max_incidence_deg",
        ):
            object.__setattr__(self, name, float(_finite(name, getattr(self, name))))
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz!r}")
        if self.latency_s < 0:
            raise ValueError(f"latency_s must be >= 0, got {self.latency_s!r}")
        if self.exposure_offset_s < 0:
            raise ValueError(f"exposure_offset_s must be >= 0, got {self.exposure_offset_s!r}")
        if self.pixel_sigma < 0:
            raise ValueError(f"pixel_sigma must be >= 0, got {self.pixel_sigma!r}")
        if self.size_sigma < 0:
            raise ValueError(f"size_sigma must be >= 0, got {self.size_sigma!r}")
        if not 0 <= self.outlier_prob < 1:
            raise ValueError(f"outlier_prob must be in [0, 1), got {self.outlier_prob!r}")
        if not 0 <= self.dropout_prob < 1:
            raise ValueError(f"dropout_prob must be in [0, 1), got {self.dropout_prob!r}")
        if not 0 < self.max_incidence_deg <= 90:
            raise ValueError(
                f"max_incidence_deg must be in (0, 90], got {self.max_incidence_deg!r}"
            )
        A = np.array([[c, d], [e, 1.0]])
        A_inv = np.linalg.inv(A)
        A.setflags(write=False)
        A_inv.setflags(write=False)
        object.__setattr__(self, "_A", A)
        object.__setattr__(self, "_A_inv", A_inv)
        object.__setattr__(self, "_rho_max", self._find_rho_max())
        center_arr = np.array(self.center)
        center_arr.setflags(write=False)
        object.__setattr__(self, "_center", center_arr)
        # Root-polishing constants of project(): the degree without trailing zeros and the
        # coefficients in t = rho / rho_max (the t term is replaced per point).
        a = np.array(self.poly, dtype=float)
        n = len(a) - 1
        while n >= 2 and a[n] == 0.0:
            n -= 1
        b = a[: n + 1] * self._rho_max ** np.arange(n + 1)
        b.setflags(write=False)
        object.__setattr__(self, "_b", b)
        object.__setattr__(self, "_n", n)
        # Back-projection constants: f's and f''s coefficients (polyder's, exact products).
        dpoly = np.polynomial.polynomial.polyder(a)
        a.setflags(write=False)
        dpoly.setflags(write=False)
        object.__setattr__(self, "_poly", a)
        object.__setattr__(self, "_dpoly", dpoly)
        object.__setattr__(self, "_cam", (center_arr, A_inv, a, dpoly))  # for the cable kernel
        object.__setattr__(
            self, "_proj",
            (a, b, n, self._rho_max, A, center_arr, A_inv, float(self.width), float(self.height)),
        )  # fmt: skip

    @property
    def kernel_constants(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What the compiled back-projection reads (read-only arrays): the image centre, the
        inverse of the affine (stretch) matrix, the lens polynomial and its derivative."""
        return self._cam

    @property
    def projection_constants(self) -> tuple[Any, ...]:
        """What :func:`project_point` reads after the point (read-only arrays and numbers): the
        lens polynomial, its coefficients in ``rho / rho_max`` and their degree, ``rho_max``,
        the affine matrix, the image centre, the affine's inverse, the sensor width and height."""
        return self._proj

    # ----------------------------------------------------------------------------------------
    def _find_rho_max(self) -> float:
        """Radius where theta(rho) reaches fov/2; theta must increase strictly up to it."""
        theta_max = math.radians(self.fov_deg) / 2
        diag = math.hypot(self.width, self.height)
        rho = np.linspace(0.0, 20.0 * diag, 20001)
        theta = np.arctan2(rho, self.f(rho))
        above = np.nonzero(theta >= theta_max)[0]
        if above.size == 0:
            raise ValueError(
                f"fov_deg={self.fov_deg!r}: the polynomial {self.poly!r} never reaches a ray angle "
                f"of {math.degrees(theta_max):.2f} deg (largest {math.degrees(theta.max()):.2f} deg)"
            )
        i = int(above[0])
        if np.any(np.diff(theta[: i + 1]) <= 0):
            raise ValueError(
                f"poly {self.poly!r}: the ray angle must increase strictly with rho "
                f"up to the field-of-view edge ({self.fov_deg!r} deg)"
            )
        return float(
            brentq(
                lambda r: math.atan2(r, float(self.f(r))) - theta_max,
                rho[i - 1],
                rho[i],
                xtol=1e-13,
                rtol=1e-15,
            )
        )

    @property
    def rho_max(self) -> float:
        """Sensor radius of the field-of-view edge [px]."""
        return self._rho_max

    @property
    def affine(self) -> np.ndarray:
        """The stretch matrix ``[[c, d], [e, 1]]`` (read-only)."""
        return self._A

    @property
    def frame_period(self) -> float:
        return 1.0 / self.rate_hz

    def f(self, rho: np.ndarray | float) -> np.ndarray:
        """The imaging polynomial f(rho) (vectorised)."""
        return np.polynomial.polynomial.polyval(np.asarray(rho, dtype=float), self.poly)

    def df(self, rho: np.ndarray | float) -> np.ndarray:
        """d f / d rho (vectorised)."""
        der = np.polynomial.polynomial.polyder(np.asarray(self.poly))
        return np.polynomial.polynomial.polyval(np.asarray(rho, dtype=float), der)

    def replace(self, **changes: Any) -> CameraCalibration:
        """A validated copy with some fields changed."""
        return replace(self, **changes)

    # ----------------------------------------------------------------------------------------
    def pixel_to_sensor(self, pixels: np.ndarray) -> np.ndarray:
        """Pixel ``(u, v)`` -> sensor point ``(u', v')`` (inverse affine map). Shape (..., 2)."""
        pix = np.asarray(pixels, dtype=float)
        return (pix - self._center) @ self._A_inv.T

    def sensor_to_pixel(self, sensor: np.ndarray) -> np.ndarray:
        """Sensor point ``(u', v')`` -> pixel ``(u, v)``. Shape (..., 2)."""
        return np.asarray(sensor, dtype=float) @ self._A.T + self._center

    def back_project(self, pixels: np.ndarray) -> np.ndarray:
        """Unit rays in the camera frame C through the given pixels. Shape (..., 2) -> (..., 3).

        Defined for every pixel (the polynomial extends past the field of view); use
        :meth:`in_view` to know whether the pixel is part of the image. Compiled
        (:func:`ray_into` per pixel); a non-finite pixel gives a NaN ray.
        """
        try:
            pix = np.asarray(pixels, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"pixels must be numeric, got {pixels!r}") from exc
        if pix.ndim < 1 or pix.shape[-1] != 2:
            raise ValueError(f"pixels must have shape (..., 2), got {pix.shape}")
        flat = np.ascontiguousarray(pix.reshape(-1, 2))
        out = np.empty((flat.shape[0], 3))
        _back_project_rows(out, flat, self._center, self._A_inv, self._poly)
        return out.reshape(pix.shape[:-1] + (3,))

    def ray_jacobian(self, pixel: np.ndarray) -> np.ndarray:
        """d n^C / d (u, v) of :meth:`back_project` at one pixel (3 x 2; :func:`ray_jacobian_into`)."""
        try:
            pix = np.asarray(pixel, dtype=float).reshape(2)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"pixel must be 2 numbers, got {pixel!r}") from exc
        J = np.empty((3, 2))
        ray_jacobian_into(
            J, float(pix[0]), float(pix[1]), self._center, self._A_inv, self._poly, self._dpoly
        )
        return J

    def diameter_half_angle(self, u: float, v: float, a: float, b: float, angle: float) -> float:
        """Half the angle [rad] between the rays through the ends of the longest angular
        diameter of the ellipse centred on the pixel ``(u, v)``, semi-axes ``a >= b`` [px],
        major axis at ``angle`` [rad] from +u towards +v (:func:`_diameter_half_angle`;
        :func:`~slungenv.sensors.measurement.tag_range` turns it into a range)."""
        return _diameter_half_angle(
            float(u), float(v), float(a), float(b), float(angle), self._center, self._A_inv,
            self._poly, self._dpoly,
        )  # fmt: skip

    def _flags(self, pixels: np.ndarray, which: int) -> np.ndarray:
        pix = np.asarray(pixels, dtype=float)
        if pix.ndim < 1 or pix.shape[-1] != 2:
            raise ValueError(f"pixels must have shape (..., 2), got {pix.shape}")
        flat = np.ascontiguousarray(pix.reshape(-1, 2))
        out = np.empty(flat.shape[0], dtype=np.bool_)
        _view_flags(
            flat, self._center, self._A_inv, self._rho_max, float(self.width),
            float(self.height), which, out,
        )  # fmt: skip
        return out.reshape(pix.shape[:-1])[()]

    def in_bounds(self, pixels: np.ndarray) -> np.ndarray:
        """Whether pixels lie on the sensor (``[-0.5, W - 0.5] x [-0.5, H - 0.5]``)."""
        return self._flags(pixels, _BOUNDS)

    def in_fov(self, pixels: np.ndarray) -> np.ndarray:
        """Whether pixels lie inside the field of view (``rho <= rho_max``)."""
        return self._flags(pixels, _FOV)

    def in_view(self, pixels: np.ndarray) -> np.ndarray:
        """Whether pixels are imaged: on the sensor and inside the field of view."""
        return self._flags(pixels, _BOUNDS | _FOV)

    def pixel_in_view(self, u: float, v: float) -> bool:
        """:meth:`in_view` of the one pixel ``(u, v)`` (a float each), without arrays."""
        return _pixel_ok(
            u, v, self._center, self._A_inv, self._rho_max, float(self.width),
            float(self.height), _BOUNDS | _FOV,
        )  # fmt: skip

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project points given in the camera frame C to pixels (vectorised).

        Args:
            points: shape (3,) or (N, 3) [m] (any unit: only the direction matters).

        Returns:
            ``(pixels, valid)``: pixels of shape (2,) or (N, 2) (NaN where there is no image) and
            a boolean mask (scalar or (N,)): True where the point is inside the field of view
            and its pixel on the sensor.

        ``rho`` solves ``f(rho) = m rho`` (``m = z / r``) in ``[0, rho_max]``, where the root is
        unique (the ray angle increases strictly with ``rho``, checked on construction): one
        compiled call (:func:`_project_rows`): each root by :func:`_solve_rho`, the package's
        one solver of it (the rim points of :meth:`circle_ellipse` use it too: Newton
        safeguarded by bisection), polished by three Newton steps to machine precision.
        """
        X = points
        if not (type(X) is np.ndarray and X.dtype is _F64 and X.flags.c_contiguous):
            try:
                X = np.ascontiguousarray(points, dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"points must be numeric, got {points!r}") from exc
        single = X.ndim == 1
        if single:
            X = X.reshape(1, -1)
        if X.ndim != 2 or X.shape[-1] != 3:
            raise ValueError(f"points must have shape (3,) or (N, 3), got {np.shape(points)}")
        pix = np.empty((X.shape[0], 2))
        valid = np.empty(X.shape[0], dtype=np.bool_)
        if not _project_rows(
            X, self._poly, self._b, self._n, self._rho_max, self._A, self._center,
            float(self.width), float(self.height), pix, valid,
        ):  # fmt: skip
            raise ValueError("points must be finite")
        if single:
            return pix[0], bool(valid[0])
        return pix, valid

    def circle_ellipse(
        self, center: np.ndarray, normal: np.ndarray, radius: float
    ) -> tuple[float, float, float] | None:
        """Apparent ellipse of a disk: ``(a, b, angle)`` [px, px, rad], or None.

        The disk (``center`` and unit ``normal`` in the camera frame C [m], ``radius`` [m]) is
        imaged through this calibration by projecting :data:`RIM_POINTS` rim points
        (:func:`_disk_pixels`: :meth:`project`'s root, found by a safeguarded Newton from the
        neighbouring point's: ~10 us in all, where a batched :meth:`project` takes ~50); the
        result is the moment ellipse of the imaged region (:func:`_closed_curve_ellipse`),
        what the detector's blob moments measure: for a pinhole the exact image ellipse, for
        the fisheye the ellipse of the same second moments. None when a rim point is not
        imaged (outside the field of view or the sensor).
        """
        c = np.asarray(center, dtype=float).reshape(3)
        n = np.asarray(normal, dtype=float).reshape(3)
        ok, a, b, angle = disk_ellipse(
            float(c[0]), float(c[1]), float(c[2]), float(n[0]), float(n[1]), float(n[2]),
            float(radius), self._proj,
        )  # fmt: skip
        return (a, b, angle) if ok else None

    # ----------------------------------------------------------------------------------------
    @classmethod
    def pinhole(cls, width: int, height: int, fovy_deg: float, **kwargs: Any) -> CameraCalibration:
        """The ideal pinhole camera MuJoCo renders: square pixels, centre at the image centre.

        MuJoCo's ``fovy`` is the full vertical field of view, so the focal length is
        ``(height / 2) / tan(fovy / 2)`` [px] and the model is ``f(rho) = a0`` only. The field of
        view recorded is the one of the image corners (the widest imaged ray). Timing and noise
        fields can be given as keyword arguments; ``size_sigma`` and ``size_bias`` default to
        :data:`PINHOLE_SIZE_SIGMA` and :data:`PINHOLE_SIZE_BIAS`, the detector's semi-axis
        error measured on MuJoCo frames.
        """
        kwargs.setdefault("size_sigma", PINHOLE_SIZE_SIGMA)
        kwargs.setdefault("size_bias", PINHOLE_SIZE_BIAS)
        if not (isinstance(fovy_deg, (int, float)) and 0 < fovy_deg < 180):
            raise ValueError(f"fovy_deg must be in (0, 180), got {fovy_deg!r}")
        if isinstance(width, bool) or not isinstance(width, (int, np.integer)) or width <= 0:
            raise ValueError(f"width must be a positive integer, got {width!r}")
        if isinstance(height, bool) or not isinstance(height, (int, np.integer)) or height <= 0:
            raise ValueError(f"height must be a positive integer, got {height!r}")
        focal = (height / 2) / math.tan(math.radians(fovy_deg) / 2)
        corner = math.hypot(width / 2, height / 2)
        fov = 2 * math.degrees(math.atan2(corner, focal)) * (1 + 1e-9)
        return cls(
            width=int(width),
            height=int(height),
            center=((width - 1) / 2, (height - 1) / 2),
            stretch=(1.0, 0.0, 0.0),
            poly=(focal,),
            fov_deg=min(fov, 179.999999),
            **kwargs,
        )

    @classmethod
    def equidistant(
        cls,
        focal_px: float,
        fov_deg: float,
        width: int,
        height: int,
        center: tuple[float, float] | None = None,
        stretch: tuple[float, float, float] = (1.0, 0.0, 0.0),
        degree: int = 4,
        **kwargs: Any,
    ) -> CameraCalibration:
        """OCamCalib fit (``a1 = 0``, given degree) of an equidistant fisheye ``rho = focal * theta``.

        Args:
            focal_px: equidistant focal length [px/rad].
            fov_deg: full field of view [deg].
            width, height: image size [px]; ``center`` defaults to the image centre.
            stretch: affine ``(c, d, e)`` (default: none).
            degree: polynomial degree (>= 2).
            kwargs: other :class:`CameraCalibration` fields (timing, noise).
        """
        _finite("focal_px", focal_px)
        if not focal_px > 0:
            raise ValueError(f"focal_px must be > 0, got {focal_px!r}")
        if not (isinstance(fov_deg, (int, float)) and 0 < fov_deg < 360):
            raise ValueError(f"fov_deg must be in (0, 360), got {fov_deg!r}")
        if center is None:
            center = ((width - 1) / 2, (height - 1) / 2)
        return cls(
            width=width,
            height=height,
            center=center,
            stretch=stretch,
            poly=_fit_equidistant(float(focal_px), float(fov_deg), int(degree)),
            fov_deg=fov_deg,
            **kwargs,
        )


def camera_extrinsics(params: SystemParams) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre ``x_C^B`` in the body frame and the rotation ``R_BC`` (camera C -> body).

    ``R_BC = quat_to_rotmat(params.camera_quat) @ R_MC``: ``camera_quat`` is MuJoCo's camera
    orientation in the body, and :data:`R_MC` turns the C frame into MuJoCo's camera frame.
    Both arrays are read-only and shared (cached per camera pose: the sensors ask every frame).
    """
    return _extrinsics(tuple(params.camera_pos), tuple(params.camera_quat))


@functools.lru_cache(maxsize=64)
def _extrinsics(pos: tuple[float, ...], quat: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    c_B = np.asarray(pos, dtype=float)
    R_BC = quat_to_rotmat(quat) @ R_MC
    c_B.setflags(write=False)
    R_BC.setflags(write=False)
    return c_B, R_BC


def world_to_camera(
    params: SystemParams, x_Q: np.ndarray, R: np.ndarray, points_world: np.ndarray
) -> np.ndarray:
    """World points -> camera frame C, for the quadrotor at ``x_Q`` with attitude ``R``."""
    c_B, R_BC = camera_extrinsics(params)
    X = np.asarray(points_world, dtype=float)
    p_B = (X - np.asarray(x_Q, dtype=float)) @ np.asarray(R, dtype=float)  # R^T (X - x_Q)
    return (p_B - c_B) @ R_BC  # R_BC^T (p_B - c_B)


DEFAULT_CALIBRATION = CameraCalibration()
"""The default downward fisheye (see :class:`CameraCalibration`)."""

__all__ = [
    "DEFAULT_CALIBRATION",
    "PINHOLE_SIZE_BIAS",
    "PINHOLE_SIZE_SIGMA",
    "RIM_POINTS",
    "R_MC",
    "CameraCalibration",
    "camera_extrinsics",
    "disk_ellipse",
    "project_point",
    "world_to_camera",
]
