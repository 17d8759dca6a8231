"""Camera measurement pipeline: timestamped tag pixels from geometry or from rendered images.

Both paths produce the same :class:`CameraMeasurement` (exposure time, arrival time = exposure +
latency, pixel centre, source), so the estimator cannot tell them apart:

* ``"geometry"``: the true tag centre is projected through the calibration
  (:func:`view_tag`), dropped when it is not visible (behind the camera, outside the field of
  view or the sensor, occluded by the quadrotor frame, tag facing away or seen too obliquely),
  corrupted with Gaussian pixel noise and, rarely, replaced by a gross outlier (a uniformly random
  pixel of the view: a false detection).
* ``"image"``: a rendered image goes through the real :class:`~slungenv.sensors.detector.TagDetector`;
  the calibration must then describe the rendering camera
  (:meth:`~slungenv.sensors.camera.CameraCalibration.pinhole` for MuJoCo); no noise is added: the
  detector's own error is the noise.

Both paths also report the tag's apparent size, the semi-axes ``a >= b`` [px] and major-axis
direction of its outer ellipse (``CameraMeasurement.axes``, ``axis_angle``), from which
:func:`tag_range` gets the camera-to-tag distance (the payload estimator identifies the cable
length from it). On the geometric path the size is the true moment ellipse of the projected
rim (:meth:`~slungenv.sensors.camera.CameraCalibration.circle_ellipse`) plus Gaussian noise of
``calib.size_sigma`` on each semi-axis (the semi-major one stays unbiased: ``b`` is clipped to
``a`` rather than the two sorted, which would bias a near-circular tag's ``a`` up by
``0.56 sigma``; the orientation is exact); an outlier gets a random size. These draws come from their own stream, spawned from the camera's Generator at
construction (spawning does not advance it), so the pixel noise, outliers and dropouts are the
same numbers as without the size. On the image path they are the detector's outer-ellipse axes
and orientation; ``CameraCalibration.pinhole``'s ``size_sigma`` is the error measured there.

Tag model: the tag lies on top of the payload sphere, its centre at ``x_L + payload_radius * n``
with ``n = R_L e3`` the payload's up axis. In the simulator the cable and gravity act through the
payload's centre, so the payload never rotates (``R_L = I``, ``n = e3``) unless it hits something.

Dropouts on both paths: a frame is lost inside a forced window (``dropouts``, e.g. to test
recovery; reason ``"forced"``) or, with ``calib.dropout_prob``, at random (reason ``"missed"``:
one draw per frame with the tag in view on the geometry path, per frame reaching the detector on
the image path; ``dropout_prob = 0`` draws nothing, so the noise streams are unchanged).

Exposures happen at ``exposure_offset_s + k / rate_hz``; a loop running at a finite rate takes the
exposure at its first tick at or after that time and stamps it with the tick time (the time of the
state it images), skipping frames it missed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from slungenv.fma import dot3
from slungenv.geometry import E3
from slungenv.params import SystemParams
from slungenv.sensors.camera import (
    DEFAULT_CALIBRATION,
    CameraCalibration,
    camera_extrinsics,
    disk_ellipse,
    project_point,
)
from slungenv.sensors.detector import TagDetector
from slungenv.sensors.schedule import schedule_due

SOURCES = ("geometry", "image")


@dataclass(frozen=True)
class CameraMeasurement:
    """One detection of the tag, as the estimator receives it.

    Attributes:
        t_exposure: time the image was exposed [s] (the state the pixel belongs to).
        t_arrival: time the detection is available, ``t_exposure + latency`` [s].
        pixel: tag centre ``(u, v)`` [px].
        source: ``"geometry"`` or ``"image"``.
        quality: detector quality in (0, 1] (1 for the geometric path).
        axes: semi-axes ``(a, b)``, ``a >= b > 0``, of the tag's outer ellipse [px] (its
            apparent size, for :func:`tag_range`), or None when not measured.
        axis_angle: direction of the major axis [rad], from +u towards +v, in ``[0, pi)``;
            given with ``axes`` (and only with them).
    """

    t_exposure: float
    t_arrival: float
    pixel: np.ndarray
    source: str
    quality: float = 1.0
    axes: tuple[float, float] | None = None
    axis_angle: float | None = None

    def __post_init__(self) -> None:
        pix = np.array(self.pixel, dtype=float).reshape(-1)  # a private copy
        if pix.shape != (2,) or not (math.isfinite(pix[0]) and math.isfinite(pix[1])):
            raise ValueError(f"pixel must be 2 finite numbers, got {self.pixel!r}")
        pix.setflags(write=False)
        object.__setattr__(self, "pixel", pix)
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if not (math.isfinite(self.t_exposure) and math.isfinite(self.t_arrival)):
            raise ValueError("t_exposure and t_arrival must be finite")
        if self.t_arrival < self.t_exposure:
            raise ValueError(
                f"t_arrival {self.t_arrival!r} precedes t_exposure {self.t_exposure!r}"
            )
        if (self.axes is None) != (self.axis_angle is None):
            raise ValueError(
                f"axes and axis_angle come together, got axes={self.axes!r} and "
                f"axis_angle={self.axis_angle!r}"
            )
        if self.axes is not None:
            try:
                ax = np.array(self.axes, dtype=float).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"axes must be 2 numbers (a, b), got {self.axes!r}") from exc
            if ax.shape != (2,) or not (math.isfinite(ax[0]) and math.isfinite(ax[1])):
                raise ValueError(f"axes must be 2 finite numbers (a, b), got {self.axes!r}")
            if not ax[0] >= ax[1] > 0:
                raise ValueError(f"axes (a, b) must have a >= b > 0 [px], got {self.axes!r}")
            object.__setattr__(self, "axes", (float(ax[0]), float(ax[1])))
            ang = self.axis_angle
            if isinstance(ang, bool) or not isinstance(ang, (int, float, np.floating)):
                raise ValueError(f"axis_angle must be a number, got {ang!r}")
            if not (math.isfinite(ang) and 0.0 <= ang < math.pi):
                raise ValueError(f"axis_angle must be finite and in [0, pi), got {ang!r}")
            object.__setattr__(self, "axis_angle", float(ang))


def _measurement(
    t: float,
    t_arrival: float,
    pixel: np.ndarray,
    source: str,
    quality: float,
    size: tuple[float, float, float] | None,
) -> CameraMeasurement:
    """A sensor's :class:`CameraMeasurement`: the dataclass's fields as its ``__post_init__``
    leaves them, built directly when the values already are what it checks (a finite float64
    pixel pair, finite times in order, a size with ``a >= b > 0`` and an angle in ``[0, pi)``),
    else through the checking constructor (which names the bad value)."""
    ok = (
        type(pixel) is np.ndarray
        and pixel.dtype == np.float64
        and pixel.shape == (2,)
        and math.isfinite(pixel[0])
        and math.isfinite(pixel[1])
        and math.isfinite(t)
        and math.isfinite(t_arrival)
        and t_arrival >= t
        and source in SOURCES
    )
    axes = angle = None
    if ok and size is not None:
        a, b, ang = size
        ok = (
            isinstance(a, float)  # numpy's float64 too
            and isinstance(b, float)
            and isinstance(ang, float)
            and math.isfinite(a)
            and a >= b > 0
            and 0.0 <= ang < math.pi
        )
        axes, angle = (float(a), float(b)), float(ang)
    if not ok:
        return CameraMeasurement(
            t_exposure=t,
            t_arrival=t_arrival,
            pixel=pixel,
            source=source,
            quality=quality,
            axes=None if size is None else (size[0], size[1]),
            axis_angle=None if size is None else size[2],
        )
    pix = pixel.copy()  # a private, read-only copy, as __post_init__ makes
    pix.setflags(write=False)
    m = object.__new__(CameraMeasurement)  # frozen: the fields go in through __dict__
    m.__dict__.update(
        t_exposure=t,
        t_arrival=t_arrival,
        pixel=pix,
        source=source,
        quality=quality,
        axes=axes,
        axis_angle=angle,
    )
    return m


def tag_center_world(
    params: SystemParams, x_L: np.ndarray, R_L: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Tag centre and normal in the world frame: ``x_L + r n`` and ``n = R_L e3``."""
    r = float(params.payload_radius)
    if R_L is None:  # n = e3: the same IEEE sums as the vector expression, as plain floats
        x0, x1, x2 = float(x_L[0]), float(x_L[1]), float(x_L[2])
        return np.array([x0 + r * 0.0, x1 + r * 0.0, x2 + r * 1.0]), E3.copy()
    n = np.asarray(R_L, dtype=float)[:, 2]
    return np.asarray(x_L, dtype=float) + r * n, n


def frame_occludes(params: SystemParams, start_B: np.ndarray, end_B: np.ndarray) -> bool:
    """Whether the quadrotor frame box hides ``end_B`` from ``start_B`` (both in the body frame).

    The frame is the box of half extents ``(frame_radius, frame_radius, frame_height)`` centred on
    the body origin (the model's collision box). A camera inside the box looks out through its
    bottom face: only segments leaving through a side or the top are occluded.
    """
    a0, a1, a2 = (float(v) for v in np.asarray(start_B, dtype=float).reshape(3))
    b0, b1, b2 = (float(v) for v in np.asarray(end_B, dtype=float).reshape(3))
    r, h = float(params.frame_radius), float(params.frame_height)
    return bool(_frame_occludes((a0, a1, a2), (b0, b1, b2), (r, r, h)))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _frame_occludes(a, b, half):
    """:func:`frame_occludes` on 3-tuples: the slab test, one axis at a time."""
    enter, leave, leave_axis = -math.inf, math.inf, 0
    for axis in range(3):
        d = b[axis] - a[axis]
        if d == 0:
            if abs(a[axis]) > half[axis]:  # the segment does not move along it: inside or never
                return False
            continue
        t1, t2 = (-half[axis] - a[axis]) / d, (half[axis] - a[axis]) / d
        enter = max(enter, min(t1, t2))
        hi = max(t1, t2)
        if hi < leave:  # the first axis of the minimum, as argmin
            leave, leave_axis = hi, axis
    if enter > leave or leave <= 0.0 or enter >= 1.0:
        return False
    if enter < 0.0:  # the camera is inside the box
        through_bottom = leave_axis == 2 and b[2] - a[2] < 0
        return not through_bottom and leave < 1.0
    return True


@dataclass(frozen=True)
class TagView:
    """Where the tag appears, or why it does not.

    Attributes:
        pixel: ``(u, v)`` [px], NaN where there is no image point.
        visible: True when the detector could see the tag.
        reason: ``"visible"``, ``"fov"`` (outside the field of view, e.g. behind the camera),
            ``"bounds"`` (inside the field of view but off the sensor), ``"facing_away"``, ``"incidence"`` or ``"occluded"``.
        point: the tag centre in the camera frame C [m] (what was projected).
        normal: the tag's normal in the camera frame C.
    """

    pixel: np.ndarray
    visible: bool
    reason: str
    point: np.ndarray | None = None  # the tag centre in the camera frame C [m]
    normal: np.ndarray | None = None  # the tag normal in the camera frame C


VIEW_REASONS = ("visible", "fov", "bounds", "facing_away", "incidence", "occluded")
""":attr:`TagView.reason` by the code of :func:`_view_kernel`."""


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _view_kernel(x_Q, R, x_tag, n_tag, c_B, R_BC, cos_max, half, proj, pix, out):
    """:func:`view_tag` in one call: the pixel into ``pix``, the tag centre and normal in the
    camera frame into ``out[:3]``, ``out[3:]``; returns the index of the reason in
    :data:`VIEW_REASONS` (-1: a non-finite point). ``proj``:
    :attr:`~slungenv.sensors.camera.CameraCalibration.projection_constants`; ``half`` the
    frame box's half extents. The products keep numpy's order on OpenBLAS (``R.T @ v`` and a
    dot product: fused from the first pair on; ``R @ v``: pairs (1, 0, 2)), so the pixel is
    the numpy formulas' to the bit."""
    d0, d1, d2 = x_tag[0] - x_Q[0], x_tag[1] - x_Q[1], x_tag[2] - x_Q[2]
    # tag_B = R.T @ (x_tag - x_Q), X_C = R_BC.T @ (tag_B - c_B), normal_C = R_BC.T @ (R.T @ n)
    tB = np.empty(3)
    nB = np.empty(3)
    for r in range(3):
        tB[r] = dot3(R[0, r], R[1, r], R[2, r], d0, d1, d2)
        nB[r] = dot3(R[0, r], R[1, r], R[2, r], n_tag[0], n_tag[1], n_tag[2])
    e0, e1, e2 = tB[0] - c_B[0], tB[1] - c_B[1], tB[2] - c_B[2]
    for r in range(3):
        out[r] = dot3(R_BC[0, r], R_BC[1, r], R_BC[2, r], e0, e1, e2)
        out[3 + r] = dot3(R_BC[0, r], R_BC[1, r], R_BC[2, r], nB[0], nB[1], nB[2])
    poly, b, n, rho_max, A, center, Ai, width, height = proj
    code = project_point(
        out[0], out[1], out[2], poly, b, n, rho_max, A, center, Ai, width, height, pix
    )
    if code != 0:
        return code
    # to_cam = (x_Q + R @ c_B) - x_tag; cos_inc = n . to_cam / |to_cam|
    t = np.empty(3)
    for r in range(3):
        t[r] = (x_Q[r] + dot3(R[r, 1], R[r, 0], R[r, 2], c_B[1], c_B[0], c_B[2])) - x_tag[r]
    norm = math.sqrt(dot3(t[0], t[1], t[2], t[0], t[1], t[2]))
    cos_inc = dot3(n_tag[0], n_tag[1], n_tag[2], t[0], t[1], t[2]) / norm
    if cos_inc <= 0:
        return 3
    if cos_inc < cos_max:
        return 4
    if _frame_occludes((c_B[0], c_B[1], c_B[2]), (tB[0], tB[1], tB[2]), half):
        return 5
    return 0


def _view_constants(params: SystemParams, calib: CameraCalibration) -> tuple[Any, ...]:
    """What :func:`_view_kernel` reads after the poses: the camera extrinsics, the cosine of the
    largest incidence, the frame box's half extents, the projection constants."""
    c_B, R_BC = camera_extrinsics(params)
    r, h = float(params.frame_radius), float(params.frame_height)
    cos_max = math.cos(math.radians(calib.max_incidence_deg))
    return c_B, R_BC, cos_max, (r, r, h), calib.projection_constants


def view_tag(
    params: SystemParams,
    calib: CameraCalibration,
    x_Q: np.ndarray,
    R: np.ndarray,
    x_tag: np.ndarray,
    n_tag: np.ndarray = E3,
) -> TagView:
    """Geometric visibility and pixel of the tag centre for the quadrotor at ``(x_Q, R)``
    (one compiled call, :func:`_view_kernel`)."""
    pix = np.empty(2)
    out = np.empty(6)
    code = _view_kernel(
        np.asarray(x_Q, dtype=float), np.asarray(R, dtype=float), np.asarray(x_tag, dtype=float),
        np.asarray(n_tag, dtype=float), *_view_constants(params, calib), pix, out,
    )  # fmt: skip
    if code < 0:
        raise ValueError("points must be finite")
    return TagView(pix, code == 0, VIEW_REASONS[code], out[:3], out[3:])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _exposure_kernel(x_Q, R, x_tag, n_tag, c_B, R_BC, cos_max, half, proj, tag_radius, pix, ell):
    """The geometry of a geometric-camera exposure in one call: :func:`_view_kernel` of the tag
    (its code returned, the pixel into ``pix``) and, when it is visible, its rim's true ellipse
    into ``ell`` (``a, b, angle``, then 1 if the rim is imaged, else 0). No draws: numba could
    draw from the sensor's Generators, but handing one to a kernel costs ~7 us, more than the
    few draws an exposure makes."""
    cam = np.empty(6)
    code = _view_kernel(x_Q, R, x_tag, n_tag, c_B, R_BC, cos_max, half, proj, pix, cam)
    ell[3] = 0.0
    if code == 0:
        ok, a, b, ang = disk_ellipse(
            cam[0], cam[1], cam[2], cam[3], cam[4], cam[5], tag_radius, proj
        )
        ell[0], ell[1], ell[2], ell[3] = a, b, ang, 1.0 if ok else 0.0
    return code


def check_windows(
    windows: Sequence[tuple[float, float]], name: str
) -> tuple[tuple[float, float], ...]:
    """Validated time windows ``((t0, t1), ...)`` with finite ``t0 < t1`` (ValueError otherwise)."""
    out = []
    for w in windows:
        try:
            t0, t1 = (float(v) for v in w)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}: each window must be (t0, t1), got {w!r}") from exc
        if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
            raise ValueError(f"{name}: window {w!r} must have finite t0 < t1")
        out.append((t0, t1))
    return tuple(out)


@dataclass
class CameraStats:
    """Counters of a :class:`CameraSensor` (diagnostics; the estimator never sees them)."""

    exposures: int = 0
    detections: int = 0
    outliers: int = 0
    dropped: dict[str, int] = field(default_factory=dict)


class CameraSensor:
    """The downward camera as a sensor: exposure schedule, detection, noise, latency queue.

    Args:
        params: system parameters (camera pose, tag geometry, frame box).
        calib: calibration, timing and noise model.
        rng: the numpy Generator for pixel noise, outliers and random dropouts (required: no
            hidden randomness); the tag-size noise uses a stream spawned from it here.
        detector: tag detector for the image path (default: one for ``params``' tag).
        dropouts: forced dropout windows ``[(t0, t1), ...]``: no detection from exposures with
            ``t0 <= t < t1`` [s].
    """

    def __init__(
        self,
        params: SystemParams,
        calib: CameraCalibration = DEFAULT_CALIBRATION,
        *,
        rng: np.random.Generator,
        detector: TagDetector | None = None,
        dropouts: Sequence[tuple[float, float]] = (),
    ) -> None:
        if not isinstance(params, SystemParams):
            raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
        if not isinstance(calib, CameraCalibration):
            raise TypeError(f"calib must be CameraCalibration, got {type(calib).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self.params = params
        self.calib = calib
        self.rng = rng
        # The size draws' own stream: spawn() leaves rng's bit generator where it was, so the
        # pixel noise, outliers and dropouts are the numbers they were before sizes existed.
        self._size_rng = rng.spawn(1)[0]
        self.detector = detector if detector is not None else TagDetector.from_params(params)
        self.dropouts = check_windows(dropouts, "dropouts")
        self.stats = CameraStats()
        self._sched = np.array([calib.exposure_offset_s, calib.frame_period])  # [next, period]
        self._queue: list[CameraMeasurement] = []
        self._first_arrival = math.inf  # earliest t_arrival in the queue (inf when empty)
        self._consts: tuple[Any, ...] = (None, None, ())  # capture_geometry's, per params/calib

    def reset(self, t: float = 0.0) -> None:
        """Clear the queue and the counters; the next exposure is the first one at or after t."""
        self._queue.clear()
        self._first_arrival = math.inf
        self.stats = CameraStats()
        T = self.calib.frame_period
        k = max(0, math.ceil((t - self.calib.exposure_offset_s) / T - 1e-9))
        self._sched = np.array([self.calib.exposure_offset_s + k * T, T])  # schedule_due's

    @property
    def next_exposure(self) -> float:
        return float(self._sched[0])

    def exposure_due(self, t: float) -> bool:
        """True (once) when an exposure falls at or before ``t``; frames missed are skipped
        (:func:`~slungenv.sensors.schedule.schedule_due`)."""
        if not schedule_due(self._sched, float(t)):
            return False
        self.stats.exposures += 1
        return True

    def forced_dropout(self, t: float) -> bool:
        """Whether ``t`` falls in a forced dropout window (the loop may skip rendering)."""
        return any(t0 <= t < t1 for t0, t1 in self.dropouts)

    def _lost(self, t: float) -> bool:
        """Forced window or random miss (counted); the random draw only with dropout_prob > 0."""
        if self.forced_dropout(t):
            self._drop("forced")
            return True
        p = self.calib.dropout_prob
        if p > 0 and self.rng.random() < p:
            self._drop("missed")
            return True
        return False

    def _drop(self, reason: str) -> None:
        self.stats.dropped[reason] = self.stats.dropped.get(reason, 0) + 1

    def _emit(
        self,
        t: float,
        pixel: np.ndarray,
        source: str,
        quality: float,
        size: tuple[float, float, float] | None = None,
    ) -> CameraMeasurement:
        t = float(t)
        m = _measurement(t, t + self.calib.latency_s, pixel, source, quality, size)
        self._queue.append(m)
        self._first_arrival = min(self._first_arrival, m.t_arrival)
        self.stats.detections += 1
        return m

    def capture_geometry(
        self,
        t: float,
        x_Q: np.ndarray,
        R: np.ndarray,
        x_L: np.ndarray,
        R_L: np.ndarray | None = None,
    ) -> CameraMeasurement | None:
        """Expose at ``t`` from the true poses; returns (and queues) the measurement or None.

        The tag must be in view (:func:`view_tag`; with the rim's true ellipse, one compiled
        call, :func:`_exposure_kernel`); a forced window or a random miss (``dropout_prob``)
        drops it; with ``outlier_prob`` the detection is a gross outlier, uniform over the
        view, of a random size (:meth:`_outlier_size`); else the pixel gets N(0,
        ``pixel_sigma^2``) per axis and must still be in view, and the size its noise
        (:meth:`_noisy`; none when the rim leaves the view)."""
        cal, params = self.calib, self.params
        consts = self._consts
        if consts[0] is not params or consts[1] is not cal:  # read once per params and calib
            consts = self._consts = (
                params, cal, (*_view_constants(params, cal), float(params.tag_radius))
            )  # fmt: skip
        x_tag, n_tag = tag_center_world(params, x_L, R_L)
        pix, ell = np.empty(2), np.empty(4)
        code = _exposure_kernel(
            np.asarray(x_Q, dtype=float), np.asarray(R, dtype=float), x_tag, n_tag, *consts[2],
            pix, ell,
        )  # fmt: skip
        if code != 0:
            if code < 0:
                raise ValueError("points must be finite")
            self._drop(VIEW_REASONS[code])
            return None
        if self._lost(t):
            return None
        true = (float(ell[0]), float(ell[1]), float(ell[2])) if ell[3] else None
        if cal.outlier_prob > 0 and self.rng.random() < cal.outlier_prob:
            self.stats.outliers += 1
            pix = self._random_view_pixel()
            return self._emit(t, pix, "geometry", 1.0, self._outlier_size(true))
        pix = pix + cal.pixel_sigma * self.rng.standard_normal(2)
        if not cal.pixel_in_view(float(pix[0]), float(pix[1])):
            self._drop("bounds")
            return None
        return self._emit(t, pix, "geometry", 1.0, None if true is None else self._noisy(true))

    def _noisy(self, true: tuple[float, float, float]) -> tuple[float, float, float]:
        """Size noise: N(0, size_sigma^2) on each semi-axis, ``b`` then clipped to ``a`` (which
        stays unbiased; sorting would bias a near circle's ``a`` up by 0.56 sigma). The
        orientation is kept: a rotation error would bias :func:`tag_range` on a near-circular
        ellipse (the longest angular diameter of a misoriented ellipse is a maximum of noisy
        lengths), and the range is stationary in the orientation where the ellipse has one."""
        a, b, ang = true
        sigma = self.calib.size_sigma
        n1, n2 = self._size_rng.standard_normal(2)
        floor = 1e-3 * a  # a, b > 0 even for an absurd sigma
        a_m = max(a + sigma * n1, floor)
        b_m = min(max(b + sigma * n2, floor), a_m)
        return a_m, b_m, ang

    def _outlier_size(
        self, true: tuple[float, float, float] | None
    ) -> tuple[float, float, float] | None:
        """A false detection's size: semi-major axis log-uniform in [1/2, 2] times the tag's,
        axis ratio uniform in [0.2, 1] (the detector's least), any orientation."""
        if true is None:
            return None
        u1, u2, u3 = self._size_rng.random(3)
        a = true[0] * 2.0 ** (2.0 * u1 - 1.0)
        return a, a * (0.2 + 0.8 * u2), math.pi * u3

    def _random_view_pixel(self) -> np.ndarray:
        cal = self.calib
        while True:  # rejection sampling over the sensor, keeping pixels inside the view
            pix = self.rng.uniform([-0.5, -0.5], [cal.width - 0.5, cal.height - 0.5])
            if cal.in_view(pix):
                return pix

    def capture_image(self, t: float, image: np.ndarray | None) -> CameraMeasurement | None:
        """Expose at ``t`` with a rendered image: run the detector; returns (and queues) or None.

        A forced or random dropout discards the frame before the detector (which is not run);
        inside a forced window (:meth:`forced_dropout`) ``image`` may be None (not rendered).
        """
        if image is None and not self.forced_dropout(t):
            raise ValueError(f"capture_image at t = {t!r}: image is None outside a forced dropout")
        if self._lost(t):
            return None
        det = self.detector.detect(image)
        if det is None:
            self._drop("not_detected")
            return None
        if not self.calib.in_view(det.center):
            self._drop("bounds")
            return None
        a, b = det.outer_axes
        size = None if det.outer_angle is None else (a, b, det.outer_angle)
        return self._emit(t, det.center, "image", det.quality, size)

    def arrived(self, t: float) -> list[CameraMeasurement]:
        """Pop the measurements whose arrival time is at or before ``t`` (oldest first)."""
        if t + 1e-9 < self._first_arrival:  # the common case: nothing has arrived
            return []
        ready = [m for m in self._queue if m.t_arrival <= t + 1e-9]
        self._queue = [m for m in self._queue if m.t_arrival > t + 1e-9]
        self._first_arrival = min((m.t_arrival for m in self._queue), default=math.inf)
        return ready

    @property
    def first_arrival(self) -> float:
        """Earliest arrival time of the queued measurements [s] (inf when none): :meth:`arrived`
        returns nothing, with no side effect, for every ``t`` with ``t + 1e-9`` below it."""
        return self._first_arrival

    @property
    def pending(self) -> int:
        """Measurements exposed but not yet arrived."""
        return len(self._queue)


def _range_of(
    calib: CameraCalibration,
    pixel: np.ndarray,
    a: float,
    b: float,
    angle: float,
    tag_radius: float,
) -> float:
    """Camera-to-tag distance of one ellipse (see :func:`tag_range`)."""
    alpha = calib.diameter_half_angle(pixel[0], pixel[1], a, b, angle)
    if not 0 < alpha < math.pi / 2:
        raise ValueError(f"the ellipse (a, b) = ({a!r}, {b!r}) px spans no usable angle")
    return tag_radius / math.tan(alpha)


def tag_range(
    calib: CameraCalibration, measurement: CameraMeasurement, tag_radius: float
) -> tuple[float, float]:
    """Distance [m] from the camera centre to the tag centre, and its standard deviation [m].

    The rim diameter perpendicular to the line of sight subtends ``2 atan(tag_radius / d)``
    whatever the tag's tilt, and it is the rim's longest *angular* diameter: so ``d =
    tag_radius / tan(alpha)`` with ``alpha`` the half angle between the back-projected rays
    through the two ends of that diameter, laid through the measured centre pixel. Where the
    camera's angular scale is isotropic (a pinhole near its axis) that diameter is the image's
    major axis, ``pixel +- a (cos axis_angle, sin axis_angle)``; elsewhere (fisheye or pinhole
    off axis, where the pixel major axis would be off by up to 1 % and 10 %) it is the ellipse
    diameter of longest angular length under the local ray Jacobian, which reduces to the
    major axis there. Noise-free, the result is the true distance to ~0.2 % up to 60 deg
    incidence at the hover range (the centre pixel is the projected tag centre, not the
    ellipse's; the error grows like ``(tag_radius / d)^2 sin^2(incidence) / 2``).

    The axes are first corrected by the calibrated mean error ``calib.size_bias``. The standard
    deviation propagates ``calib.size_sigma`` on each semi-axis to first order
    (differences in ``a`` and ``b`` within ``a >= b``); the centre pixel's noise is negligible.
    Where the *angular* ellipse is near-circular but the camera's angular scale is not
    isotropic (off axis), the longest diameter is a maximum over noisy lengths: the range is
    then biased low by up to ~0.3 sigma (~0.3 % at the hover range, tested).

    Raises:
        ValueError: the measurement has no size (``axes`` None), a non-positive radius.
    """
    if measurement.axes is None or measurement.axis_angle is None:
        raise ValueError(
            f"measurement at t = {measurement.t_exposure!r} has no tag size (axes is None): "
            "no range"
        )
    r = float(tag_radius)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"tag_radius must be finite and > 0 [m], got {tag_radius!r}")
    a, b = measurement.axes
    bias = calib.size_bias  # the detector's calibrated mean semi-axis error
    if bias:
        a, b = a - bias, b - bias
        if not b > 0:
            raise ValueError(
                f"tag axes {measurement.axes!r} less the size bias {bias!r} px are not positive"
            )
    ang = measurement.axis_angle
    pix = measurement.pixel
    d = _range_of(calib, pix, a, b, ang, r)
    sigma = calib.size_sigma
    if sigma == 0:
        return d, 0.0
    # Partial derivatives by differences inside the domain a >= b (one-sided at a = b, where
    # the longest diameter switches axes and the two-sided ones would be meaningless).
    h = 1e-4 * b
    a_lo, b_hi = max(a - h, b), min(b + h, a)
    dd_da = (_range_of(calib, pix, a + h, b, ang, r) - _range_of(calib, pix, a_lo, b, ang, r)) / (
        a + h - a_lo
    )
    dd_db = (_range_of(calib, pix, a, b_hi, ang, r) - _range_of(calib, pix, a, b - h, ang, r)) / (
        b_hi - b + h
    )
    return d, sigma * math.hypot(dd_da, dd_db)


__all__ = [
    "SOURCES",
    "CameraMeasurement",
    "CameraSensor",
    "CameraStats",
    "TagView",
    "check_windows",
    "frame_occludes",
    "tag_center_world",
    "tag_range",
    "view_tag",
]
