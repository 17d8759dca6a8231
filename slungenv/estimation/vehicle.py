"""Quadrotor position and velocity filter: accelerometer prediction, motion-capture updates.

The payload controller feeds back the payload velocity ``v_L = v_Q + l p_dot``; the motion
capture's own velocity (its filtered derivative, 1 cm/s white per sample by default) would put
that noise straight into the velocity gain. A linear Kalman filter fusing the accelerometer (at
the IMU rate) with the mocap position and velocity (at the pose rate) gives a far smoother
``v_Q``, as a flight controller's state estimator does.

Model, per world axis::

    x' = v,   v' = a,   a = R f_s - g e3 - Omega x (Omega x r)      (+ white noise, PSD accel_psd)

``f_s`` the accelerometer's specific force (body axes) at the IMU site ``r = params.imu_pos``, ``R``
the sensed attitude; the centripetal term moves the site's acceleration to the centre of mass
(the ``Omega_dot x r`` term needs the angular acceleration and is left to the process noise; it
is zero for the default ``imu_pos = 0``). Measurements: ``x`` and ``v`` of the pose sensor.

The noise is isotropic (accelerometer white noise, mocap noise), so the three axes share one 2 x 2
covariance; the attitude error, which tilts ``R f_s`` horizontally only, is added isotropically
(slightly pessimistic along z). Accelerometer biases are not estimated: with the default IMU
(no initial bias, random walk 3e-3 m/s^3/sqrt(Hz)) the drift is a few mm/s^2 per flight, covered
by ``bias_psd``.

The prediction and update math is compiled (:func:`~slungenv.estimation.kernels.vehicle_predict`,
:func:`~slungenv.estimation.kernels.vehicle_update`, its one implementation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from slungenv.estimation.kernels import vehicle_predict, vehicle_update
from slungenv.sensors.imu import ImuNoise
from slungenv.sensors.pose import PoseNoise


@dataclass(frozen=True)
class VehicleFilterNoise:
    """Noise model of :class:`VehicleFilter`. Frozen and validated (ValueError naming the value).

    Attributes:
        accel_psd: white-acceleration PSD per axis [m^2/s^3] (accelerometer noise, attitude error
            times g, bias drift).
        position_sigma: per-axis noise of the position measurement [m].
        velocity_sigma: per-axis noise of the velocity measurement [m/s]; None ignores it.
    """

    accel_psd: float
    position_sigma: float
    velocity_sigma: float | None = None

    def __post_init__(self) -> None:
        for name in ("accel_psd", "position_sigma", "velocity_sigma"):
            v = getattr(self, name)
            if v is None and name == "velocity_sigma":
                continue
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.floating))
                or not (math.isfinite(v) and v > 0)
            ):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
            object.__setattr__(self, name, float(v))

    @classmethod
    def from_sensors(
        cls,
        imu: ImuNoise,
        pose: PoseNoise,
        g: float = 9.81,
        bias_psd: float = 1e-5,
        use_velocity: bool = True,
    ) -> VehicleFilterNoise:
        """The noise matched to the sensor models.

        ``accel_psd = N_a^2 + (g sigma_att)^2 / pose_rate + bias_psd``: the accelerometer's noise
        density, the acceleration error of an attitude error held for one pose period, and a
        small term for the unmodelled bias drift. Zero sensor noise is floored at 1e-12 / 1e-6.
        """
        q = imu.accel_noise_density**2 + (g * pose.attitude_sigma) ** 2 / pose.rate_hz + bias_psd
        return cls(
            accel_psd=max(q, 1e-12),
            position_sigma=max(pose.position_sigma, 1e-6),
            velocity_sigma=max(pose.velocity_sigma, 1e-6) if use_velocity else None,
        )

    def replace(self, **changes: Any) -> VehicleFilterNoise:
        return replace(self, **changes)


class VehicleFilter:
    """Linear Kalman filter of the quadrotor position and velocity (module docstring).

    Call :meth:`predict` at each IMU sample with the world acceleration over the interval since
    the previous one, and :meth:`update` with each pose sample; it starts at the first update.

    :attr:`x`, :attr:`v` and :attr:`P` are replaced by fresh arrays at each predict and update,
    never written in place: a reference taken at some time keeps that time's value (the sensing
    loop relies on it instead of copying them per IMU sample).
    """

    def __init__(self, noise: VehicleFilterNoise) -> None:
        if not isinstance(noise, VehicleFilterNoise):
            raise TypeError(f"noise must be VehicleFilterNoise, got {type(noise).__name__}")
        self.noise = noise
        self.reset()

    def reset(self) -> None:
        self.t: float | None = None
        self.x = np.zeros(3)
        self.v = np.zeros(3)
        self.P = np.zeros((2, 2))

    @property
    def initialized(self) -> bool:
        return self.t is not None

    def predict(self, t: float, a: np.ndarray) -> None:
        """Propagate to ``t`` with the world acceleration ``a`` held since the last time."""
        t0 = self.t
        if t0 is None:
            return
        t = float(t)
        h = t - t0
        if h <= 0:
            if h < -1e-12:
                raise ValueError(f"predict: time {t!r} precedes the filter time {t0!r}")
            return
        a = np.asarray(a, dtype=float)
        self.x, self.v, self.P = vehicle_predict(self.x, self.v, self.P, a, h, self.noise.accel_psd)
        self.t = t

    def update(self, t: float, x: np.ndarray, v: np.ndarray) -> None:
        """Fuse a pose sample at the filter time (the first one initialises the filter)."""
        nz = self.noise
        x = np.asarray(x, dtype=float)
        v = np.asarray(v, dtype=float)
        sv = nz.velocity_sigma
        if self.t is None:
            self.t = float(t)
            self.x, self.v = x.copy(), v.copy()
            # Without velocity measurements start with a wide velocity (1 m/s).
            self.P = np.diag([nz.position_sigma**2, (sv if sv is not None else 1.0) ** 2])
            return
        if abs(float(t) - self.t) > 1e-9:
            raise ValueError(f"update at {t!r}: predict to it first (filter time {self.t!r})")
        # velocity_var < 0 selects the position-only gain (v is then not read).
        vv, zv = (-1.0, x) if sv is None else (sv**2, v)
        self.x, self.v, self.P = vehicle_update(
            self.x, self.v, self.P, x, zv, nz.position_sigma**2, vv
        )


__all__ = ["VehicleFilter", "VehicleFilterNoise"]
