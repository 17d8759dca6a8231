"""The sensing loop of a flight: sensors at their own rates -> filters -> the controller's state.

:class:`EstimatorSource` is a :class:`slungenv.world.sources.StateSource` (``fly(state_source="ekf")``
or ``"image"``): IMU, motion-capture pose and the downward camera, a
:class:`~slungenv.estimation.vehicle.VehicleFilter` for the quadrotor's position and velocity and
the :class:`~slungenv.estimation.PayloadEstimator` (cable constraint + EKF) for the payload. The
controller gets :meth:`~slungenv.estimation.PayloadEstimate.as_state`; the flight's metrics
always score the true state.

Camera paths:

* ``"geometry"`` (``ekf``): the true tag centre projected through the default fisheye calibration,
  with pixel noise, outliers, random and forced dropouts and latency
  (:meth:`~slungenv.sensors.CameraSensor.capture_geometry`);
* ``"image"``: MuJoCo renders of the ``downward`` camera (752 x 480 px by default) through the
  real :class:`~slungenv.sensors.TagDetector`, and the pinhole calibration of that camera built
  from the simulator's own field of view (:meth:`Simulator.camera_fovy
  <slungenv.sim.Simulator.camera_fovy>`, i.e. the ``camera_fovy`` the
  :class:`~slungenv.sim.Simulator` was created with), so the two always agree.

Schedule (defaults: physics 1 kHz, IMU 500 Hz, pose 200 Hz, camera 30 Hz + 30 ms, control 100 Hz).
:func:`slungenv.flight.fly` calls :meth:`EstimatorSource.sense` after every physics step; a
sensor samples at the first physics step at or after each of its sample times (IMU every 2 ms,
pose every 5 ms, camera exposures at k/30 s rounded up to the 1 ms step, stamped with that step's
time, the time of the state imaged). Samples are buffered; at each control tick ``t`` the source
replays them in time order:

1. IMU sample at ``t_i``: the attitude is the latest pose attitude propagated with the gyro
   (trapezoidal rate) to ``t_i``; the vehicle filter predicts with the accelerometer (trapezoidal
   world acceleration);
2. pose sample at ``t_i``: vehicle-filter update with its position and velocity; the attitude
   is reset to the measured one (or moved towards it, with ``attitude_gain < 1``);
3. at each IMU sample the payload estimator is stepped: the EKF predicts to ``t_i`` (so it
   predicts at the IMU rate) with the collective of the rotor commands sent at the previous tick
   (through the motor-lag model), the attitude and gyro rate above, and fuses the camera
   detections that have *arrived* by ``t_i`` (latency compensation replays them at their
   exposure time; without it they are applied at ``t_i`` as if current).

Cost: :meth:`~EstimatorSource.sense` compares the step's time with the earliest next sample time
of the three sensors and returns at once below it (half the physics steps by default); an IMU
sample's attitude propagation, world acceleration and filter input are one compiled call
(``_imu_kernel``, on :func:`slungenv.geometry.propagate_attitude_kernel`).

A loop that does not call :meth:`~EstimatorSource.sense` (the Gymnasium envs step the physics of
a control period in one call) gets every sensor sampled at the control ticks only, so at most at
the control rate: same filters, coarser inputs.

What is simplified, honestly: the attitude comes from the pose sensor (its noise is white per
sample, :mod:`slungenv.sensors.pose`; an optional complementary filter with the gyro,
``attitude_gain``, is off by default, see :data:`ATTITUDE_GAIN`); the thrust the EKF sees is the
commanded collective through a first-order lag model (not measured rotor speeds); the camera's
exposure is instantaneous (no rolling shutter or motion blur) and the rendered image sees a tag
without shadows by default (``shadows=False``, 5x cheaper on software OpenGL); the detector runs
inside the loop (its computing time does not delay anything beyond the fixed ``latency_s``).

Randomness: ``reset`` receives the flight's Generator and spawns one child stream per sensor
(camera, IMU, pose), so the noise each sensor draws is independent of the others' schedules and
of the estimator's settings (e.g. latency compensation on and off see the same noise streams).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numba
import numpy as np

from slungenv.estimation.ekf import EkfNoise
from slungenv.estimation.estimator import PayloadEstimate, PayloadEstimator
from slungenv.estimation.identification import PayloadIdentifier
from slungenv.estimation.vehicle import VehicleFilter, VehicleFilterNoise
from slungenv.fma import dot3
from slungenv.geometry import logm_so3, propagate_attitude_kernel
from slungenv.sensors.camera import DEFAULT_CALIBRATION, CameraCalibration
from slungenv.sensors.imu import Imu, ImuNoise
from slungenv.sensors.measurement import CameraSensor, check_windows
from slungenv.sensors.pose import PoseNoise, PoseSensor
from slungenv.state import SlungState

ATTITUDE_GAIN = 1.0
"""Default complementary-filter gain per pose sample: 1, the mocap attitude as it comes.

Filtering it with the gyro (gain 0.1 ... 0.02, time constants 50-250 ms) makes the *estimate*
better (cable-direction error 0.150 -> 0.114-0.123 deg, relative position 1.57 -> 1.20-1.29 mm,
mean of 4 swing seeds) but the *closed loop* worse (payload error 1.46 -> 1.63-2.09 mm): the
filter turns the white attitude error into a slow one, which the payload loop follows instead of
averaging it out; the low-frequency error is what the tracking error is made of."""

CAMERA_PATHS = ("geometry", "image")
"""Valid ``camera`` values of :class:`EstimatorSource`."""

IMAGE_SIZE = (752, 480)
"""Rendered image size of the ``"image"`` path [px] (the default sensor's size)."""

FLIGHT_EKF_NOISE = EkfNoise(accel_psd=3e-5, position_floor=1e-4)
"""The payload EKF's noise model in flights with the default sensors. The process model is
nearly exact here (same taut-cable dynamics, thrust through the known motor lag, attitude at the
IMU rate), so the white-acceleration PSD only has to cover the attitude noise entering the thrust
direction and closed-loop effects: 3e-5 1/s^3 gives a mean NEES of 3.5 over 20 seeded swing
flights (95 % band of the 20-run mean [2.86, 5.33]); 1e-5 gives 5.3, 1e-4 2.8 and 0.5 (the
EKF's default, tuned on open-loop flights with tick-rate inputs) about 1.1, with the closed-loop
payload error insensitive to it (1.66-1.71 mm mean over 20 seeds for 1e-5 ... 1e-4, 14 mm at
0.5 on seed 0). ``position_floor`` 0.1 mm: the geometric camera path has no detector bias."""

IMAGE_EKF_NOISE = EkfNoise(accel_psd=3e-5, position_floor=1e-3)
"""The same for the image path, with a 1 mm floor for the detector's sub-pixel error."""

ROBUST_EKF_NOISE = EkfNoise(accel_psd=0.1, position_floor=1e-3)
"""For a vehicle that differs from the estimator's model (domain randomisation, real hardware).
The small PSD above trusts the model: with the EKF's ``m_Q`` 10 % off, the swing on seed 0 loses
track (payload error 24-48 cm) at 1e-3 and below; at 0.1 it flies with 11 mm (2.1 mm with the
exact model, NEES 1.4: pessimistic there)."""


@numba.njit(cache=True)
def _imu_kernel(
    R, reading, gyro_prev, mean_gyro, h, r, lever, g, acc_prev, mean_acc, R_out, a_out, u_out
):
    """One IMU sample (``_process``) for the reading ``(gyro, acc)`` (6 numbers, as
    :meth:`~slungenv.sensors.Imu.reading` returns it): the attitude ``R expm(w h)`` with ``w``
    the gyro rate (trapezoidal, ``(gyro + gyro_prev) / 2``, with ``mean_gyro``; ``R`` unchanged
    for ``h <= 0``), the world acceleration ``a = R (acc - gyro x (gyro x r)) - g e3`` of the
    centre of mass at that attitude (the lever-arm term only with ``lever``) and the vehicle
    filter's input over the interval, ``(a + acc_prev) / 2`` with ``mean_acc``, else ``a``.

    Writes ``R'``, ``a`` and the input into ``R_out``, ``a_out`` and ``u_out`` (no arrays to box
    on return); ``R_out`` may be ``R`` and ``a_out`` may be ``acc_prev``: every input is read
    before the outputs are written."""
    if h > 0.0:
        w = np.empty(3)
        for i in range(3):
            w[i] = 0.5 * (reading[i] + gyro_prev[i]) if mean_gyro else reading[i]
        Rn = propagate_attitude_kernel(R, w, h)
    else:
        Rn = R.copy()
    f0, f1, f2 = reading[3], reading[4], reading[5]
    if lever:
        w0, w1, w2 = reading[0], reading[1], reading[2]
        c0 = w1 * r[2] - w2 * r[1]  # gyro x r
        c1 = w2 * r[0] - w0 * r[2]
        c2 = w0 * r[1] - w1 * r[0]
        f0 -= w1 * c2 - w2 * c1
        f1 -= w2 * c0 - w0 * c2
        f2 -= w0 * c1 - w1 * c0
    a = np.empty(3)
    for i in range(3):  # R f in the order of the numpy (OpenBLAS gemv) product it replaces
        a[i] = dot3(Rn[i, 1], Rn[i, 0], Rn[i, 2], f1, f0, f2)
    a[2] -= g
    u = np.empty(3)
    for i in range(3):
        u[i] = 0.5 * (a[i] + acc_prev[i]) if mean_acc else a[i]
    for i in range(3):
        for j in range(3):
            R_out[i, j] = Rn[i, j]
        a_out[i] = a[i]
        u_out[i] = u[i]


class EstimatorSource:
    """Sensors, vehicle filter and payload estimator as a flight state source (module docstring).

    Args:
        camera: ``"geometry"`` (projected tag centre, fisheye) or ``"image"`` (renders + detector).
        calibration: camera calibration (timing, noise); default the fisheye
            :data:`~slungenv.sensors.DEFAULT_CALIBRATION`, or for ``"image"`` the pinhole of the
            simulator's downward camera at ``image_size`` (an explicit one must describe that
            camera).
        imu_noise, pose_noise: sensor models (defaults: the sensors' defaults).
        ekf_noise: the payload EKF's noise model (default :data:`FLIGHT_EKF_NOISE`, or
            :data:`IMAGE_EKF_NOISE` for ``"image"``; :data:`ROBUST_EKF_NOISE` after
            :meth:`set_randomization`).
        vehicle_noise: the vehicle filter's noise (default matched to the sensors); ignored
            without ``vehicle_filter``.
        latency_compensation: replay late camera detections at their exposure time.
        vehicle_filter: filter x_Q, v_Q with the accelerometer (else the raw pose sample).
        image_size: rendered image size of the ``"image"`` path [px].
        dropouts: forced camera dropout windows ``[(t0, t1), ...]`` [s].
        shadows: render shadows on the ``"image"`` path.
        attitude_gain: complementary-filter gain per pose sample, in (0, 1]: the attitude is the
            gyro-propagated one moved this fraction of the way to each mocap attitude (1: the raw
            mocap attitude). Unless ``ekf_noise`` is given, the EKF's ``attitude_sigma`` is set
            to the filter's steady-state error (:meth:`attitude_sigma`).
    """

    def __init__(
        self,
        camera: str = "geometry",
        *,
        calibration: CameraCalibration | None = None,
        imu_noise: ImuNoise | None = None,
        pose_noise: PoseNoise | None = None,
        ekf_noise: EkfNoise | None = None,
        vehicle_noise: VehicleFilterNoise | None = None,
        latency_compensation: bool = True,
        vehicle_filter: bool = True,
        image_size: tuple[int, int] = IMAGE_SIZE,
        dropouts: Sequence[tuple[float, float]] = (),
        shadows: bool = False,
        attitude_gain: float = ATTITUDE_GAIN,
    ) -> None:
        if camera not in CAMERA_PATHS:
            raise ValueError(f"unknown camera path {camera!r}; valid: {', '.join(CAMERA_PATHS)}")
        if calibration is not None and not isinstance(calibration, CameraCalibration):
            raise TypeError(
                f"calibration must be CameraCalibration, got {type(calibration).__name__}"
            )
        self.camera = camera
        self.name = "ekf" if camera == "geometry" else "image"
        self.calibration = calibration
        self.imu_noise = ImuNoise() if imu_noise is None else imu_noise
        self.pose_noise = PoseNoise() if pose_noise is None else pose_noise
        default_ekf = FLIGHT_EKF_NOISE if camera == "geometry" else IMAGE_EKF_NOISE
        self._ekf_given = ekf_noise is not None
        self._ekf_default = default_ekf
        self.ekf_noise = default_ekf if ekf_noise is None else ekf_noise
        for name, v, cls in (
            ("imu_noise", self.imu_noise, ImuNoise),
            ("pose_noise", self.pose_noise, PoseNoise),
            ("ekf_noise", self.ekf_noise, EkfNoise),
        ):
            if not isinstance(v, cls):
                raise TypeError(f"{name} must be {cls.__name__}, got {type(v).__name__}")
        self.vehicle_noise = vehicle_noise
        self.latency_compensation = bool(latency_compensation)
        self.vehicle_filter = bool(vehicle_filter)
        try:
            w, h = (int(v) for v in image_size)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"image_size must be (width, height), got {image_size!r}") from exc
        if w <= 0 or h <= 0:
            raise ValueError(f"image_size must be positive, got {image_size!r}")
        self.image_size = (w, h)
        self.dropouts = check_windows(dropouts, "dropouts")
        self.shadows = bool(shadows)
        if isinstance(attitude_gain, bool) or not (
            isinstance(attitude_gain, (int, float)) and 0 < attitude_gain <= 1
        ):
            raise ValueError(f"attitude_gain must be in (0, 1], got {attitude_gain!r}")
        self.attitude_gain = float(attitude_gain)
        self.noise_scale = 1.0
        self.latency_scale = 1.0
        self.estimator: PayloadEstimator | None = None
        self.estimate: PayloadEstimate | None = None
        self.frame: np.ndarray | None = None  # the image path's latest rendered frame
        # Online m_L / l identification (the adaptive expert sets one): fed by the estimator,
        # whose cable constraint then uses the identified length.
        self.identifier: PayloadIdentifier | None = None
        self._due = -math.inf  # earliest next sample time of the three sensors (sense's gate)

    # ------------------------------------------------------------------ configuration
    def set_randomization(
        self, noise_scale: float = 1.0, latency_scale: float = 1.0, model_error: bool = True
    ) -> None:
        """Scale the sensors' noise standard deviations and the camera latency from the next
        reset; the filters keep their nominal models (the mismatch domain randomisation is for).

        A randomised vehicle differs from the nominal model the estimator is built on, so unless
        an ``ekf_noise`` was given the EKF switches to :data:`ROBUST_EKF_NOISE`;
        ``model_error=False`` says the estimator's model is right after all (the draw changed
        only what the :attr:`identifier` identifies: payload mass and cable length), and the
        EKF keeps its default noise (the robust one would throw away the identified model:
        on 6 mismatch episodes of Waypoints-v0 the adaptive expert's payload RMSE was 12-67 cm
        with it, 0.2-39 cm without).
        """
        for name, v in (("noise_scale", noise_scale), ("latency_scale", latency_scale)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self.noise_scale, self.latency_scale = float(noise_scale), float(latency_scale)
        if not self._ekf_given:
            self.ekf_noise = ROBUST_EKF_NOISE if model_error else self._ekf_default

    def _calibration(self, sim: Any) -> CameraCalibration:
        if self.calibration is not None:
            return self.calibration
        if self.camera == "geometry":
            return DEFAULT_CALIBRATION
        from slungenv.model import DOWNWARD_CAMERA

        fovy = sim.camera_fovy(DOWNWARD_CAMERA)
        return CameraCalibration.pinhole(self.image_size[0], self.image_size[1], fovy)

    def attitude_sigma(self, imu: ImuNoise | None = None, pose: PoseNoise | None = None) -> float:
        """Steady-state per-axis error of the attitude given to the EKF and the controller [rad].

        Per pose sample the error obeys ``e' = (1 - k) (e + g) + k w`` with ``w`` the mocap
        noise (``sigma_a``) and ``g`` the gyro's integrated noise over a pose period
        (``sigma_g dt sqrt(m)``, ``m`` IMU samples per pose sample), hence
        ``var = (k^2 sigma_a^2 + (1 - k)^2 m (sigma_g dt)^2) / (1 - (1 - k)^2)``.
        Gyro bias is not modelled (the default IMU starts unbiased and drifts ~1e-4 rad/s).
        """
        imu = self.imu_noise if imu is None else imu
        pose = self.pose_noise if pose is None else pose
        k = self.attitude_gain
        if k >= 1.0:
            return pose.attitude_sigma
        m = imu.rate_hz / pose.rate_hz
        g2 = m * (imu.gyro_sigma * imu.dt) ** 2
        var = (k * k * pose.attitude_sigma**2 + (1 - k) ** 2 * g2) / (1 - (1 - k) ** 2)
        return float(math.sqrt(var))

    @staticmethod
    def _tag_height(sim: Any) -> float:
        """Height of the rendered tag's white top face above the payload centre [m]: the model
        stacks two thin disks on the sphere, 2 mm above ``payload_radius`` (the geometric path's
        tag centre, which :func:`~slungenv.sensors.measurement.tag_center_world` uses)."""
        return sim.tag_height

    def _scaled_sensors(
        self, calib: CameraCalibration
    ) -> tuple[CameraCalibration, ImuNoise, PoseNoise]:
        s, ls = self.noise_scale, self.latency_scale
        if s == 1.0 and ls == 1.0:
            return calib, self.imu_noise, self.pose_noise
        n, pn = self.imu_noise, self.pose_noise
        cal = replace(calib, pixel_sigma=calib.pixel_sigma * s, latency_s=calib.latency_s * ls)
        imu = n.replace(
            gyro_noise_density=n.gyro_noise_density * s,
            gyro_bias_random_walk=n.gyro_bias_random_walk * s,
            accel_noise_density=n.accel_noise_density * s,
            accel_bias_random_walk=n.accel_bias_random_walk * s,
            gyro_bias_init=n.gyro_bias_init * s,
            accel_bias_init=n.accel_bias_init * s,
        )
        pose = pn.replace(
            position_sigma=pn.position_sigma * s,
            velocity_sigma=pn.velocity_sigma * s,
            attitude_sigma=min(0.5, pn.attitude_sigma * s),
        )
        return cal, imu, pose

    # ------------------------------------------------------------------ StateSource
    def reset(self, sim: Any, task: Any, rng: np.random.Generator) -> None:
        """New sensors (child streams of ``rng``), fresh filters, on the task's vehicle."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        params = task.params
        self.params = params
        calib = self._calibration(sim)
        cam_cal, imu_noise, pose_noise = self._scaled_sensors(calib)
        cam_rng, imu_rng, pose_rng = rng.spawn(3)
        self.cam = CameraSensor(params, cam_cal, rng=cam_rng, dropouts=self.dropouts)
        self.imu = Imu(imu_noise, rng=imu_rng)
        self.pose = PoseSensor(pose_noise, rng=pose_rng)
        t0 = float(sim.time)
        self.cam.reset(t0)
        self.imu.reset(t0)
        self.pose.reset(t0)
        ekf_noise = self.ekf_noise
        if not self._ekf_given:
            ekf_noise = ekf_noise.replace(attitude_sigma=self.attitude_sigma(imu_noise, pose_noise))
        self.estimator = PayloadEstimator(
            params,
            calib,
            ekf_noise,
            latency_compensation=self.latency_compensation,
            tag_height=self._tag_height(sim) if self.camera == "image" else None,
        )
        if self.identifier is not None:
            self.identifier.reset()
            self.estimator.identifier = self.identifier
            self.estimator.set_cable_length(self.identifier.l)
        vn = self.vehicle_noise or VehicleFilterNoise.from_sensors(
            self.imu_noise, self.pose_noise, g=params.g
        )
        self.vehicle = VehicleFilter(vn)
        self._imu_r = np.array(params.imu_pos, dtype=float)
        self._lever = bool(self._imu_r.any())
        self._zero3 = np.zeros(3)  # placeholder input of _imu_kernel where none is used
        self._g = params.g
        self._hover = params.hover_thrust
        # Samples taken since the last tick, one entry per physics step that sampled anything:
        # (t, IMU reading (gyro, accel) or None, pose (x_Q, v_Q, R) or None).
        self._pending: list[tuple[float, np.ndarray | None, tuple | None]] = []
        self._R: np.ndarray | None = None  # attitude estimate (owned by the loop) and its time
        self._t_att = t0
        self._gyro: np.ndarray | None = None
        self._acc_w = np.zeros(3)  # world acceleration at the last IMU sample (in place) ...
        self._has_acc = False  # ... once there is one
        self._a_in = np.zeros(3)  # the vehicle filter's input of the current IMU sample
        self._pose_xv: tuple[np.ndarray, np.ndarray] | None = None  # the last pose's x_Q, v_Q
        self._t_est: float | None = None
        self.estimate = None
        self.frame = None
        self._update_due()

    def _update_due(self) -> None:
        # Each sensor's due(t) is False, with no side effect, exactly while t + 1e-9 is below
        # its next sample time, so below the earliest of them sense() can skip all three.
        self._due = min(self.imu.next_sample, self.pose.next_sample, self.cam.next_exposure)

    @property
    def pending_samples(self) -> list[tuple[float, str]]:
        """``(t, "imu" | "pose")`` of the samples buffered for the next tick, in time order."""
        out = []
        for t, imu, pose in self._pending:
            out += [(t, "imu")] if imu is not None else []
            out += [(t, "pose")] if pose is not None else []
        return out

    def sense(self, sim: Any) -> None:
        """Sample the sensors due at the simulator's current time (call after each physics step)."""
        # Nanosecond grid: sim.time accumulates rounding (k * dt summed), while the sensor
        # schedules and dropout windows are exact decimal times.
        t = round(float(sim.time), 9)
        if t + 1e-9 < self._due:  # no sensor due: the common case, nearly free
            return
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        self._sample(sim, t, None)

    def _sample(self, sim: Any, t: float, truth: SlungState | None) -> None:
        if t + 1e-9 < self._due:  # nothing due (see _update_due): e.g. a tick after sense()
            return
        imu, pose, cam = self.imu, self.pose, self.cam
        imu_due = imu.due(t)
        pose_due = pose.due(t)
        cam_due = cam.exposure_due(t)
        self._due = min(imu.next_sample, pose.next_sample, cam.next_exposure)  # _update_due
        reading = pm = None
        if imu_due:
            # sim.imu() returns fresh float64 3-vectors: the inputs Imu.reading wants (unchecked)
            gyro, acc = sim.imu()
            reading = imu.reading(gyro, acc)
        if pose_due or cam_due:
            if truth is None:
                truth = sim.state
            if pose_due:
                pm = pose.reading(truth.x_Q, truth.v_Q, truth.R)
            if cam_due:
                self._capture(sim, t, truth)
        if reading is None and pm is None:
            return
        pend = self._pending
        if pend and t - pend[-1][0] < 1e-9:  # the same physics step as the last entry: one group
            t0, r0, p0 = pend[-1]  # (the first sample of each sensor in a group counts)
            pend[-1] = (t0, reading if r0 is None else r0, pm if p0 is None else p0)
        else:
            pend.append((t, reading, pm))

    def _capture(self, sim: Any, t: float, truth: SlungState) -> None:
        """The camera exposure at ``t``."""
        if self.camera == "geometry":
            self.cam.capture_geometry(t, truth.x_Q, truth.R, truth.x_L)
            return
        image = None
        if not self.cam.forced_dropout(t):  # nothing to render in a forced window
            w, h = self.image_size
            try:
                image = sim.render("downward", width=w, height=h, shadows=self.shadows)
            except ValueError:
                raise
            except Exception as exc:  # GL context errors come in several types
                raise RuntimeError(
                    f"rendering the downward camera failed ({exc}); offscreen rendering "
                    "needs MUJOCO_GL=egl (or osmesa) set before mujoco is imported"
                ) from exc
            self.frame = image
        self.cam.capture_image(t, image)

    def __call__(self, sim: Any, truth: SlungState, last: Any, t: float) -> SlungState:
        """Replay the samples since the last tick and return the estimate at ``t``."""
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        t = float(t)
        self._sample(sim, t, truth)  # what is due at the tick itself (loops without sense())
        # The collective of the rotor commands sent at the previous tick, held since then.
        f_cmd = self._hover if last is None else float(np.sum(last.thrusts))
        pend, self._pending = self._pending, []
        process = self._process
        for t0, reading, pm in pend:  # one group per physics step, in time order
            process(t if abs(t0 - t) < 1e-9 else min(t0, t), reading, pm, f_cmd)
        if self._t_est is None or self._t_est < t - 1e-9:
            self._advance(t)
            self._step(t, f_cmd)
        self.estimate = self.estimator.estimate(*self._est_at)
        return self.estimate.as_state()

    # ------------------------------------------------------------------ internals
    def _advance(self, t: float) -> None:
        """Attitude (gyro) and vehicle filter (last acceleration) forward to ``t``."""
        if self._R is not None and self._gyro is not None and t > self._t_att:
            self._R = propagate_attitude_kernel(self._R, self._gyro, t - self._t_att)
            self._t_att = t
        if self._has_acc:
            self.vehicle.predict(t, self._acc_w)

    def _process(
        self, t: float, reading: np.ndarray | None, pose: tuple | None, f_cmd: float
    ) -> None:
        """One group: the IMU ``reading`` (gyro, accel) and the ``pose`` (x_Q, v_Q, R) sampled
        at one physics step (either may be None), processed at ``t``."""
        R = self._R
        if reading is not None:
            gyro = reading[0:3]
            if R is not None:
                # Attitude (trapezoidal rate) to t, world acceleration there, the filter's input
                # (trapezoidal acceleration): one compiled call, into the loop's own arrays (R is
                # the loop's: a pose reading's, a kernel's result, or this buffer).
                gp, acc, u = self._gyro, self._acc_w, self._a_in
                t_att = self._t_att
                _imu_kernel(
                    R,
                    reading,
                    self._zero3 if gp is None else gp,
                    gp is not None,
                    t - t_att,
                    self._imu_r,
                    self._lever,
                    self._g,
                    acc,
                    self._has_acc,
                    R,
                    acc,
                    u,
                )
                if t > t_att:
                    self._t_att = t
                self._has_acc = True
                self.vehicle.predict(t, u)
            self._gyro = gyro
        if pose is not None:
            self._advance(t)
            x_Q, v_Q, R_m = pose
            self._pose_xv = (x_Q, v_Q)
            k = self.attitude_gain
            if self._R is None or k >= 1.0:
                self._R = R_m
            else:  # complementary filter: gyro-propagated attitude pulled towards the mocap's
                self._R = propagate_attitude_kernel(self._R, logm_so3(self._R.T @ R_m), k)
            self._t_att = t
            if self.vehicle_filter:
                self.vehicle.update(t, x_Q, v_Q)
            if not self._has_acc and self._gyro is not None and reading is not None:
                self._world_accel(reading, self._R)
        if reading is not None and self._R is not None:
            self._step(t, f_cmd)

    def _world_accel(self, reading: np.ndarray, R: np.ndarray) -> None:
        """Centre-of-mass acceleration from the reading's specific force at the IMU site (at
        ``R``), into the loop's acceleration."""
        z = self._zero3
        _imu_kernel(
            R, reading, z, False, 0.0, self._imu_r, self._lever, self._g, z, False,
            np.empty((3, 3)), self._acc_w, self._a_in,
        )  # fmt: skip
        self._has_acc = True

    def _step(self, t: float, f_cmd: float) -> None:
        if self._R is None or self._gyro is None or self._pose_xv is None:
            # Before the first pose and IMU samples (only if their rates are below the control
            # rate and the first tick is off their schedules): the pose sensor reads now.
            raise RuntimeError("the sensing loop has no pose or IMU sample yet")
        vehicle = self.vehicle
        if self.vehicle_filter and vehicle.initialized:
            x_Q, v_Q = vehicle.x, vehicle.v
        else:
            x_Q, v_Q = self._pose_xv
        cam = self.cam
        # arrived(t) is empty, with no side effect, while t + 1e-9 is below the first arrival
        arrived = () if t + 1e-9 < cam.first_arrival else cam.arrived(t)
        # The estimate itself is built once per tick, in __call__, from the last step's inputs.
        s_w = None
        if self.identifier is not None and self._has_acc:
            s_w = self._acc_w.copy()  # specific force = world acceleration + g e3
            s_w[2] += self._g
        self.estimator.step(
            t, f_cmd, self._R, self._gyro, x_Q, v_Q, arrived, want_estimate=False,
            specific_force=s_w,
        )  # fmt: skip
        # References, not copies: the vehicle filter replaces its x, v (never writes them in
        # place) and a pose reading is the loop's own, so they keep their values until used.
        self._est_at = (x_Q, v_Q)
        self._t_est = t

    # ------------------------------------------------------------------ diagnostics
    def diagnostics(self) -> dict[str, Any]:
        """Counters of the flight so far: estimator updates, rejections, camera dropouts."""
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        es, cs = self.estimator.stats, self.cam.stats
        return {
            "est_updates": es.accepted,
            "est_rejected": es.rejected,
            "est_no_solution": es.no_solution,
            "est_too_old": es.too_old,
            "est_initializations": es.initializations,
            "camera_exposures": cs.exposures,
            "camera_detections": cs.detections,
            "camera_outliers": cs.outliers,
            "camera_dropouts": dict(sorted(cs.dropped.items())),
            "camera_dropouts_total": int(sum(cs.dropped.values())),
            "latency_compensation": self.latency_compensation,
        }


__all__ = [
    "CAMERA_PATHS",
    "FLIGHT_EKF_NOISE",
    "IMAGE_EKF_NOISE",
    "IMAGE_SIZE",
    "ROBUST_EKF_NOISE",
    "EstimatorSource",
]
