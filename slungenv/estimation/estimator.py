"""Payload estimator for a flight loop: camera pixels + sensed pose -> payload state.

Ties together the camera model (:mod:`slungenv.sensors.camera`), the cable constraint
(:mod:`slungenv.estimation.cable`) and the EKF (:mod:`slungenv.estimation.ekf`). Call
:meth:`PayloadEstimator.step` once per control (or IMU) tick with

* ``t``: the tick time [s];
* ``f_cmd``: the collective thrust commanded to the motors since the previous call [N] (the
  last command sent, after allocation/saturation when known). With ``thrust_tau > 0`` (default
  ``params.motor_tau``) the estimator runs the same first-order motor lag on it to get the thrust
  actually produced over the interval;
* the sensed ``R``, ``Omega`` (attitude sensor and gyro), ``x_Q``, ``v_Q`` (motion capture), and
  optionally the mocap ``yaw`` (it then replaces the yaw of ``R``: the paper's "IMU attitude +
  Vicon yaw");
* the camera measurements that have *arrived* by ``t``
  (:meth:`slungenv.sensors.measurement.CameraSensor.arrived`).

A detection runs through compiled kernels end to end (pixel -> cable direction:
:func:`~slungenv.estimation.cable.measure_into`; gating and update:
:func:`~slungenv.estimation.kernels.ekf_update`); only the attitude interpolation to the exposure
time (once per detection) stays numpy.

It returns a :class:`PayloadEstimate` (``x_L, v_L, p, p_dot``, covariance) whose
:meth:`~PayloadEstimate.as_state` is a :class:`~slungenv.state.SlungState` for the controller.

Start-up: without a prior the filter waits for the first detection and starts from it
(``p`` from the cable constraint, ``p_dot = 0`` with ``init_pdot_sigma``); until then the estimate
is the hanging-at-rest guess ``p = -e3`` with ``initialized = False``. After ``reinit_after``
consecutive gated rejections (a filter that lost track, e.g. after a long dropout), it restarts
from the newest detection.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from slungenv.estimation import kernels
from slungenv.estimation.cable import CableDifferentiator, measure
from slungenv.estimation.ekf import (
    DEFAULT_EKF_NOISE,
    EkfNoise,
    PayloadEKF,
    nees,
)
from slungenv.estimation.identification import LENGTH_SYSTEMATIC_REL, PayloadIdentifier
from slungenv.geometry import rot_z
from slungenv.params import SystemParams
from slungenv.sensors.camera import DEFAULT_CALIBRATION, CameraCalibration, camera_extrinsics
from slungenv.sensors.measurement import CameraMeasurement
from slungenv.sensors.pose import yaw_of
from slungenv.state import SlungState


def with_yaw(R: np.ndarray, yaw: float) -> np.ndarray:
    """``R`` with its (ZYX) yaw replaced by ``yaw``: ``rot_z(yaw - yaw(R)) @ R``."""
    return rot_z(float(yaw) - yaw_of(R)) @ np.asarray(R, dtype=float)


@dataclass(frozen=True)
class PayloadEstimate:
    """The estimator's output at one tick.

    Attributes:
        t: time [s].
        initialized: False until the first detection (the estimate is then a guess).
        p, p_dot: cable direction and its rate (inertial frame).
        P: covariance of ``[p, p_dot]`` (6 x 6, rank 4: tangent to ``TS^2``).
        x_L, v_L: payload position and velocity, ``x_Q + R a + l p`` and
            ``v_Q + R (Omega x a) + l p_dot`` (``a`` the attachment offset).
        x_Q, v_Q, R, Omega: the sensed quadrotor state the estimate was built on.
        cable_length: ``l`` [m].
        last_update: exposure time of the newest accepted detection [s] (None if none).
    """

    t: float
    initialized: bool
    p: np.ndarray
    p_dot: np.ndarray
    P: np.ndarray
    x_L: np.ndarray
    v_L: np.ndarray
    x_Q: np.ndarray
    v_Q: np.ndarray
    R: np.ndarray
    Omega: np.ndarray
    cable_length: float
    last_update: float | None = None

    @property
    def cov_x_L(self) -> np.ndarray:
        """Covariance of ``x_L`` from the cable direction alone (``l^2 P_pp``) [m^2]."""
        return self.cable_length**2 * self.P[:3, :3]

    @property
    def cov_v_L(self) -> np.ndarray:
        """Covariance of ``v_L`` from the cable rate alone (``l^2 P_vv``) [m^2/s^2]."""
        return self.cable_length**2 * self.P[3:, 3:]

    def nees(self, p_true: np.ndarray, p_dot_true: np.ndarray) -> float:
        """NEES of ``[p, p_dot]`` against the truth (4 degrees of freedom)."""
        return nees(
            np.concatenate([self.p, self.p_dot]),
            self.P,
            np.concatenate([np.asarray(p_true, dtype=float), np.asarray(p_dot_true, dtype=float)]),
        )

    def as_state(self) -> SlungState:
        """A :class:`SlungState` (taut) for the controller."""
        # The fields are valid by construction (p unit, R a rotation, float arrays): skip
        # SlungState's re-validation, which costs more than the estimate itself (as Simulator.state).
        s = object.__new__(SlungState)
        s.__dict__.update(
            x_L=self.x_L,
            v_L=self.v_L,
            p=self.p,
            p_dot=self.p_dot,
            R=self.R,
            Omega=self.Omega,
            x_Q=self.x_Q,
            v_Q=self.v_Q,
            tension=float("nan"),
            taut=True,
            t=float(self.t),
            motor_thrusts=None,
        )
        return s


@dataclass
class EstimatorStats:
    """Counters of the measurement chain (diagnostics)."""

    received: int = 0
    accepted: int = 0
    rejected: int = 0
    too_old: int = 0
    no_solution: int = 0
    initializations: int = 0
    by_status: dict[str, int] = field(default_factory=dict)


CONFIRMED_TRACK = 5
"""Consecutive accepted detections (1/6 s at 30 Hz) before the filter's cable state feeds the
mass identification."""


class PayloadEstimator:
    """Camera + EKF payload estimator (see the module docstring).

    Args:
        params: system parameters (m_Q, l, camera pose, attachment, payload radius, motor lag).
        calib: calibration of the camera that produced the pixels (the pinhole of
            :meth:`CameraCalibration.pinhole` for MuJoCo renders).
        noise: EKF noise model.
        latency_compensation: replay late detections at their exposure time.
        use_velocity: also fuse the backward-difference ``x_L^B dot`` (the paper's 6-D
            measurement); off by default: it re-uses the position measurements, so the filter
            double counts them (see :class:`~slungenv.estimation.cable.CableDifferentiator`).
        thrust_tau: motor time constant for the thrust lag [s]; default ``params.motor_tau``;
            0 uses ``f_cmd`` as the thrust.
        tag_height: payload centre to tag centre [m]; default ``params.payload_radius``.
        reinit_after: consecutive rejections that restart the filter from a detection.
        prior: optional ``(p, p_dot, P)`` to start from at the first call instead of waiting.
    """

    def __init__(
        self,
        params: SystemParams,
        calib: CameraCalibration = DEFAULT_CALIBRATION,
        noise: EkfNoise = DEFAULT_EKF_NOISE,
        *,
        latency_compensation: bool = True,
        use_velocity: bool = False,
        thrust_tau: float | None = None,
        tag_height: float | None = None,
        reinit_after: int = 10,
        prior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        if not isinstance(calib, CameraCalibration):
            raise TypeError(f"calib must be CameraCalibration, got {type(calib).__name__}")
        self.params = params
        self.calib = calib
        self.ekf = PayloadEKF(params, noise, latency_compensation=latency_compensation)
        self.use_velocity = bool(use_velocity)
        tau = params.motor_tau if thrust_tau is None else float(thrust_tau)
        if not (math.isfinite(tau) and tau >= 0):
            raise ValueError(f"thrust_tau must be >= 0, got {thrust_tau!r}")
        self.thrust_tau = tau
        h = params.payload_radius if tag_height is None else float(tag_height)
        if not (math.isfinite(h) and 0 <= h < params.l):
            raise ValueError(f"tag_height must be in [0, l), got {tag_height!r}")
        self.tag_height = h
        if isinstance(reinit_after, bool) or not isinstance(reinit_after, int) or reinit_after < 1:
            raise ValueError(f"reinit_after must be an integer >= 1, got {reinit_after!r}")
        self.reinit_after = reinit_after
        self.prior = prior
        self._attach = np.array(params.attach_offset, dtype=float)
        self._pixel_var = calib.pixel_sigma**2
        self.identifier: PayloadIdentifier | None = None  # set by an adaptive loop
        self.reset()

    def set_cable_length(self, l: float) -> None:
        """Use the cable length ``l`` [m] (an identified one) in the cable solution, the EKF
        and the estimates from now on."""
        if l != self.params.l:
            self.params = self.params.with_cable_length(float(l))
            self.ekf.set_cable_length(self.params.l)

    def reset(self) -> None:
        """Forget everything (state, buffers, counters)."""
        self.ekf.reset()
        self.diff = CableDifferentiator(max_gap=2.5 * self.calib.frame_period)
        self.stats = EstimatorStats()
        # The motor-lag state [f_act, t_prev] (nan: none yet), advanced in place by
        # kernels.thrust_lag (here and in the sensing loop's compiled replay).
        self.thrust_state = np.full(2, math.nan)
        self._rejections = 0
        self._confirmed = 0  # consecutive accepted detections since the last (re)start
        self._last_update: float | None = None

    @property
    def noise(self) -> EkfNoise:
        return self.ekf.noise

    def _thrust(self, t: float, f_cmd: float) -> float:
        """Mean motor thrust over ``[t_prev, t]`` for the command held since ``t_prev``
        (:func:`~slungenv.estimation.kernels.thrust_lag`)."""
        return kernels.thrust_lag(self.thrust_state, t, f_cmd, self.thrust_tau)

    def step(
        self,
        t: float,
        f_cmd: float,
        R: np.ndarray,
        Omega: np.ndarray,
        x_Q: np.ndarray,
        v_Q: np.ndarray,
        measurements: Iterable[CameraMeasurement] = (),
        yaw: float | None = None,
        *,
        want_estimate: bool = True,
        specific_force: np.ndarray | None = None,
    ) -> PayloadEstimate | None:
        """Advance to ``t`` with the inputs, fuse the arrived detections, return the estimate
        (None with ``want_estimate=False``: a loop that reads only the last of several steps
        builds it once, with :meth:`estimate`). With an :attr:`identifier`, the world-frame
        specific force at the centre of mass ``specific_force`` [m/s^2] (the IMU's) gives it a
        mass sample, and each accepted detection with an apparent size a length sample."""
        t = float(t)
        if yaw is not None:
            R = with_yaw(R, yaw)
        f = self._thrust(t, float(f_cmd))
        self.ekf.predict(t, f, R, Omega)
        self.after_predict(t, f, R, measurements, specific_force)
        return self.estimate(x_Q, v_Q) if want_estimate else None

    @property
    def track_confirmed(self) -> bool:
        """Whether the filter's track is confirmed (``CONFIRMED_TRACK`` consecutive accepted
        detections since its last start): the identifier's mass samples wait for it."""
        return self._confirmed >= CONFIRMED_TRACK

    def after_predict(
        self,
        t: float,
        f: float,
        R: np.ndarray,
        measurements: Iterable[CameraMeasurement] = (),
        specific_force: np.ndarray | None = None,
    ) -> None:
        """The rest of :meth:`step` once the EKF has predicted to ``t`` with the mean thrust
        ``f`` and attitude ``R``: the identifier's mass sample (with ``specific_force``), the
        prior, the arrived detections. The sensing loop's compiled replay predicts, gives the
        identifier its IMU samples itself and calls this without ``specific_force``."""
        idf = self.identifier
        # mass samples need the filter's track confirmed: a start from a false detection
        # is garbage until the gate has rejected it and the filter started over
        if idf is not None and specific_force is not None and self.track_confirmed:
            newest = self.ekf.newest()
            if newest is not None:
                x, P = newest
                idf.add_imu_sample(t, f, R, specific_force, x[:3], x[3:], P)
        if self.prior is not None and not self.ekf.initialized:
            p0, v0, P0 = self.prior
            self.ekf.initialize(t, p0, v0, P0)
            self.stats.initializations += 1
        if measurements:  # usually empty: no sort, no loop
            for m in sorted(measurements, key=lambda q: q.t_exposure):
                if m.t_arrival > t + 1e-9:
                    raise ValueError(f"measurement arrives at {m.t_arrival!r}, after t = {t!r}")
                self._fuse(m)

    def _count(self, status: str) -> None:
        self.stats.by_status[status] = self.stats.by_status.get(status, 0) + 1

    def _fuse(self, m: CameraMeasurement) -> None:
        self.stats.received += 1
        t_e = m.t_exposure
        R_e, Om_e = self.ekf.attitude_at(t_e)
        # pixel -> (z, cov) in one compiled call (pixel_to_cable's arrays, no dataclasses)
        cm = measure(self.params, self.calib, m.pixel, R_e, self._pixel_var, self.tag_height)
        if cm is None:
            self.stats.no_solution += 1
            self._count("no_solution")
            return
        z0, cov0 = cm[0], cm[1]
        if self.identifier is not None and m.axes is not None:
            # every detection with a solution, not only those the EKF accepts: with a wrong
            # length the EKF rejects good detections (the identifier gates its own samples)
            self._length_sample(m, R_e)
        if not self.ekf.initialized:
            self._initialize_from(t_e, z0, cov0, R_e)
            return
        z, S = z0, cov0
        if self.use_velocity:
            v = self.diff.estimate(t_e, z, S)
            if v is not None:
                z = np.concatenate([z, v.zdot])
                S = np.block([[S, v.cross], [v.cross.T, v.cov]])
                if not (np.all(np.isfinite(z)) and np.all(np.isfinite(S))):
                    raise ValueError("update: z and S must be finite")
        if not math.isfinite(t_e):
            raise ValueError(f"measurement exposure time must be finite, got {t_e!r}")
        # z, S finite by construction (measure checks them): skip update()'s checks
        res = self.ekf.update_at(float(t_e), z, S, R_e, Om_e)
        self._count(res.status)
        if res.status == "accepted":
            self.stats.accepted += 1
            self._rejections = 0
            self._confirmed += 1
            self.diff.push(t_e, z0, cov0)
            self._last_update = max(self._last_update or -math.inf, t_e)
        elif res.status == "rejected":
            self.stats.rejected += 1
            self._rejections += 1
            self._confirmed = 0
            if self._rejections >= self.reinit_after:
                self._initialize_from(t_e, z0, cov0, R_e)
        elif res.status == "too_old":
            self.stats.too_old += 1

    def _length_sample(self, m: CameraMeasurement, R_e: np.ndarray) -> None:
        """A cable-length sample from the detection's range (apparent size) and bearing: the
        tag in the body frame without using ``l``, the payload centre ``tag_height`` below it
        (the payload does not rotate), its distance from the attachment point."""
        from slungenv.sensors import tag_range

        idf = self.identifier
        assert idf is not None
        d, sd = tag_range(self.calib, m, self.params.tag_radius)
        c_B, R_BC = camera_extrinsics(self.params)
        n_B = R_BC @ self.calib.back_project(np.asarray(m.pixel, dtype=float).reshape(1, 2))[0]
        r = c_B + d * n_B - self.tag_height * R_e[2] - self._attach  # R_e^T e3 = R_e's 3rd row
        l_meas = float(np.linalg.norm(r))
        if not l_meas > 0:
            return
        dl = float(n_B @ r) / l_meas
        sys_rel = LENGTH_SYSTEMATIC_REL[m.source]
        if idf.add_length_sample(m.t_exposure, l_meas, (sd * dl) ** 2 + 1e-12, sys_rel):
            self.set_cable_length(idf.l)

    def _initialize_from(self, t_e: float, z: np.ndarray, cov: np.ndarray, R_e: np.ndarray) -> None:
        """Start the filter from one position measurement (p_dot = 0, wide)."""
        nz = self.noise
        l = self.params.l
        p = R_e @ z / l
        S = self.ekf.measurement_cov(np.concatenate([p, np.zeros(3)]), cov, R_e, np.zeros(3))
        P = np.zeros((6, 6))
        P[:3, :3] = R_e @ S @ R_e.T / l**2
        P[3:, 3:] = nz.init_pdot_sigma**2 * np.eye(3)
        self.ekf.initialize(t_e, p, np.zeros(3), P)
        self.diff.reset()
        self.diff.push(t_e, z, cov)
        self._rejections = 0
        self._confirmed = 0
        self._last_update = t_e
        self.stats.initializations += 1
        self._count("initialized")

    def estimate(self, x_Q: np.ndarray, v_Q: np.ndarray) -> PayloadEstimate:
        """The current estimate built on the sensed quadrotor position and velocity."""
        x_Q = np.ascontiguousarray(x_Q, dtype=float)
        v_Q = np.ascontiguousarray(v_Q, dtype=float)
        if x_Q.shape != (3,) or v_Q.shape != (3,):
            raise ValueError(f"x_Q and v_Q must have shape (3,), got {x_Q.shape}, {v_Q.shape}")
        # One fresh vector per estimate, filled by one kernel call; the fields are disjoint views
        # of it, so an estimate a caller keeps never changes.
        out = np.empty(kernels.EST_SIZE)
        init = self.ekf.estimate_into(out, x_Q, v_Q, self._attach, self.params.l)
        if init < 0:
            raise RuntimeError("call step() first")
        # Valid by construction: skip the frozen dataclass's per-field __setattr__ (as as_state).
        est = object.__new__(PayloadEstimate)
        est.__dict__.update(
            t=float(out[kernels.EST_T]),
            initialized=init == 1,
            p=out[0:3],
            p_dot=out[3:6],
            P=out[6:42].reshape(6, 6),
            x_L=out[42:45],
            v_L=out[45:48],
            x_Q=out[48:51],
            v_Q=out[51:54],
            R=out[54:63].reshape(3, 3),
            Omega=out[63:66],
            cable_length=self.params.l,
            last_update=self._last_update,
        )
        return est


__all__ = ["EstimatorStats", "PayloadEstimate", "PayloadEstimator", "with_yaw"]
