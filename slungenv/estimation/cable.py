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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slungenv.geometry import E3
from slungenv.params import SystemParams
from slungenv.sensors.camera import CameraCalibration, camera_extrinsics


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
    n = np.asarray(ray_B, dtype=float).reshape(3)
    nn = float(np.linalg.norm(n))
    if not (np.all(np.isfinite(n)) and nn > 0):
        raise ValueError(f"ray_B must be a finite nonzero vector, got {ray_B!r}")
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"length must be > 0, got {length!r}")
    n = n / nn
    a = np.zeros(3) if attach_B is None else np.asarray(attach_B, dtype=float).reshape(3)
    o = np.zeros(3) if tag_offset_B is None else np.asarray(tag_offset_B, dtype=float).reshape(3)
    w = np.asarray(camera_pos_B, dtype=float).reshape(3) - a - o
    b = float(w @ n)
    disc = b * b - float(w @ w) + length * length
    if disc < 0:
        return None
    sq = float(np.sqrt(disc))
    roots = [r for r in (-b + sq, -b - sq) if r > 0]
    if not roots:
        return None
    d = min(roots, key=lambda r: float((w + r * n)[2]))  # the lowest load
    y = w + d * n
    yn = float(y @ n)
    if abs(yn) < 1e-9 * length:
        return None  # grazing ray: the range is not determined to first order
    dz_dn = d * (np.eye(3) - np.outer(n, y) / yn)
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
    c_B, R_BC = camera_extrinsics(params)
    pix = np.asarray(pixel, dtype=float).reshape(2)
    n_B = R_BC @ calib.back_project(pix)
    o_B = h * (np.asarray(R, dtype=float).T @ np.asarray(n_tag, dtype=float))
    sol = solve_cable(
        n_B, c_B, params.l, attach_B=np.asarray(params.attach_offset), tag_offset_B=o_B
    )
    if sol is None:
        return None
    J = sol.dz_dn @ R_BC @ calib.ray_jacobian(pix)  # d z / d pixel, 3 x 2
    return CableMeasurement(z=sol.z, cov=sigma**2 * (J @ J.T), solution=sol)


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
    "pixel_to_cable",
    "solve_cable",
]
