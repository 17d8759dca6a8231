"""Sensor-based state sources for the flight loop: pose sensor + IMU + camera + payload EKF.

:class:`EstimatorSource` implements :class:`slungenv.flight.StateSource`, so ``fly`` and the
envs share it. Importing this module registers two sources with :mod:`slungenv.flight`:

* ``"ekf"``: the camera path from geometry: the tag centre projected through the default
  fisheye calibration with pixel noise, outliers, dropouts and latency
  (:meth:`~slungenv.sensors.CameraSensor.capture_geometry`);
* ``"image"``: the camera path from pixels: the downward camera rendered by MuJoCo
  (752 x 480 px, the model's pinhole field of view) and the real tag detector
  (:meth:`~slungenv.sensors.CameraSensor.capture_image`).

At each control tick ``t`` (call order of :func:`slungenv.flight.fly`): the IMU and the pose sensor
are read when a sample of theirs is due (at their own rates, :class:`~slungenv.sensors.ImuNoise`
500 Hz, :class:`~slungenv.sensors.PoseNoise` 200 Hz, so every tick at 100 Hz; the last sample is
held otherwise), the camera exposes when a frame is due (30 Hz) and its detections arrive after
the latency (30 ms); then :meth:`~slungenv.estimation.PayloadEstimator.step` runs with the
collective thrust of the rotor commands last sent (``sum(last.thrusts)``, the hover thrust
before the first command), the
sensed attitude, gyro rate, position and velocity, and the arrived detections. The controller
gets :meth:`~slungenv.estimation.PayloadEstimate.as_state` (taut, tension unknown, motor states
unknown).

Randomness: every sensor draws from the one generator ``reset`` receives, in a fixed order, so
a seed fixes the noise. :meth:`EstimatorSource.set_randomization` scales every noise standard
deviation and the camera latency of the *sensors* (the estimator keeps its nominal noise model:
that mismatch is what domain randomisation is for).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import mujoco
import numpy as np

from slungenv.estimation import PayloadEstimator
from slungenv.estimation.ekf import EkfNoise
from slungenv.model import DOWNWARD_CAMERA
from slungenv.sensors import (
    DEFAULT_CALIBRATION,
    CameraCalibration,
    CameraSensor,
    Imu,
    ImuNoise,
    PoseNoise,
    PoseSensor,
)
from slungenv.state import SlungState

CAMERA_PATHS = ("geometry", "image")
"""Valid ``camera`` values of :class:`EstimatorSource`."""

IMAGE_SIZE = (752, 480)
"""Rendered image size of the ``"image"`` path [px] (the default sensor's size)."""


class EstimatorSource:
    """Sensors and the payload estimator as a :class:`slungenv.flight.StateSource`.

    Args:
        camera: ``"geometry"`` (projected tag centre, default fisheye calibration) or ``"image"``
            (rendered images and the tag detector, pinhole calibration of the MuJoCo camera).
        imu_noise, pose_noise: sensor models (default: the sensors' defaults).
        ekf_noise: the estimator's noise model (default :class:`EkfNoise`).
        image_size: rendered image size of the ``"image"`` path [px].
    """

    def __init__(self, camera: str = "geometry", *, imu_noise: ImuNoise | None = None,
                 pose_noise: PoseNoise | None = None, ekf_noise: EkfNoise | None = None,
                 image_size: tuple[int, int] = IMAGE_SIZE) -> None:
        if camera not in CAMERA_PATHS:
            raise ValueError(f"unknown camera path {camera!r}; valid: {', '.join(CAMERA_PATHS)}")
        self.camera = camera
        self.name = "ekf" if camera == "geometry" else "image"
        self.imu_noise = ImuNoise() if imu_noise is None else imu_noise
        self.pose_noise = PoseNoise() if pose_noise is None else pose_noise
        self.ekf_noise = EkfNoise() if ekf_noise is None else ekf_noise
        w, h = (int(v) for v in image_size)
        self.image_size = (w, h)
        self.noise_scale = 1.0
        self.latency_scale = 1.0
        self.estimator: PayloadEstimator | None = None
        self.estimate: Any = None

    def set_randomization(self, noise_scale: float = 1.0, latency_scale: float = 1.0) -> None:
        """Scale the sensors' noise standard deviations and the camera latency (next reset)."""
        for name, v in (("noise_scale", noise_scale), ("latency_scale", latency_scale)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self.noise_scale, self.latency_scale = float(noise_scale), float(latency_scale)

    def _calibration(self, sim: Any) -> CameraCalibration:
        if self.camera == "geometry":
            return DEFAULT_CALIBRATION
        cam = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, DOWNWARD_CAMERA)
        fovy = float(sim.model.cam_fovy[cam])
        return CameraCalibration.pinhole(self.image_size[0], self.image_size[1], fovy)

    def reset(self, sim: Any, task: Any, rng: np.random.Generator) -> None:
        """New sensors (drawing from ``rng``) and a fresh estimator on the task's vehicle."""
        params = task.params
        calib = self._calibration(sim)
        s = self.noise_scale
        sensor_calib = calib if s == 1.0 and self.latency_scale == 1.0 else replace(
            calib, pixel_sigma=calib.pixel_sigma * s, latency_s=calib.latency_s * self.latency_scale)
        imu_noise = self.imu_noise if s == 1.0 else self.imu_noise.replace(
            gyro_noise_density=self.imu_noise.gyro_noise_density * s,
            gyro_bias_random_walk=self.imu_noise.gyro_bias_random_walk * s,
            accel_noise_density=self.imu_noise.accel_noise_density * s,
            accel_bias_random_walk=self.imu_noise.accel_bias_random_walk * s,
            gyro_bias_init=self.imu_noise.gyro_bias_init * s,
            accel_bias_init=self.imu_noise.accel_bias_init * s)
        pose_noise = self.pose_noise if s == 1.0 else self.pose_noise.replace(
            position_sigma=self.pose_noise.position_sigma * s,
            velocity_sigma=self.pose_noise.velocity_sigma * s,
            attitude_sigma=min(0.5, self.pose_noise.attitude_sigma * s))
        self.cam = CameraSensor(params, sensor_calib, rng=rng)
        self.imu = Imu(imu_noise, rng=rng)
        self.pose = PoseSensor(pose_noise, rng=rng)
        t0 = float(sim.time)
        self.cam.reset(t0)
        self.imu.reset(t0)
        self.pose.reset(t0)
        self.estimator = PayloadEstimator(params, calib, self.ekf_noise)
        self.hover_thrust = params.hover_thrust
        self._gyro: np.ndarray | None = None
        self._pose: Any = None
        self.estimate = None

    def __call__(self, sim: Any, truth: SlungState, last: Any, t: float) -> SlungState:
        """Sense at tick ``t`` and return the estimated state (module docstring)."""
        if self.estimator is None:
            raise RuntimeError("call reset() first")
        if self._gyro is None or self.imu.due(t):
            gyro_true, acc_true = sim.imu()
            self._gyro = self.imu.measure(t, gyro_true, acc_true).gyro
        if self._pose is None or self.pose.due(t):
            self._pose = self.pose.measure(t, truth.x_Q, truth.v_Q, truth.R)
        if self.cam.exposure_due(t):
            if self.camera == "geometry":
                self.cam.capture_geometry(t, truth.x_Q, truth.R, truth.x_L)
            else:
                w, h = self.image_size
                image = sim.render(DOWNWARD_CAMERA, width=w, height=h, shadows=False)
                self.cam.capture_image(t, image)
        # The collective of the rotor commands actually sent (after the controller's motor-lag
        # lead): the estimator runs the motor lag on it to get the thrust produced.
        f_cmd = self.hover_thrust if last is None else float(np.sum(last.thrusts))
        pm = self._pose
        self.estimate = self.estimator.step(t, f_cmd, pm.R, self._gyro, pm.x_Q, pm.v_Q,
                                            self.cam.arrived(t))
        return self.estimate.as_state()


def _register() -> None:
    from slungenv.flight import STATE_SOURCES, register_state_source

    for name, camera in (("ekf", "geometry"), ("image", "image")):
        if name not in STATE_SOURCES:
            register_state_source(name, lambda camera=camera: EstimatorSource(camera))


_register()


__all__ = ["CAMERA_PATHS", "IMAGE_SIZE", "EstimatorSource"]
