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

The prediction and update math is compiled, its one implementation, on the filter's state
vector (:func:`~slungenv.estimation.kernels.vehicle_predict_state` and ``vehicle_update_state``):
the same kernels the sensing loop's compiled replay calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from slungenv.estimation.kernels import (
    VEHICLE_STATE_SIZE,
    vehicle_predict_state,
    vehicle_update_state,
)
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

    The filter is its state vector :attr:`state` (layout
    :data:`~slungenv.estimation.kernels.VEHICLE_STATE_SIZE`: time, x, v, P), advanced in place
    by the compiled kernels, here and in the sensing loop's compiled replay. :attr:`x`,
    :attr:`v` and :attr:`P` read copies of it.
    """

    def __init__(self, noise: VehicleFilterNoise) -> None:
        self.noise = noise
        self.state = np.zeros(VEHICLE_STATE_SIZE)
        self.reset()

    @property
    def noise(self) -> VehicleFilterNoise:
        return self._noise

    @noise.setter
    def noise(self, noise: VehicleFilterNoise) -> None:
        if not isinstance(noise, VehicleFilterNoise):
            raise TypeError(f"noise must be VehicleFilterNoise, got {type(noise).__name__}")
        self._noise = noise
        sv = noise.velocity_sigma
        # The kernels' variances (velocity < 0: position only); without velocity measurements
        # the filter starts with a wide velocity (1 m/s).
        self.position_var = noise.position_sigma**2
        self.velocity_var = -1.0 if sv is None else sv**2
        self.init_velocity_var = (sv if sv is not None else 1.0) ** 2

    def reset(self) -> None:
        self.state[:] = 0.0
        self.state[0] = math.nan

    @property
    def t(self) -> float | None:
        """Filter time [s]; None before the first update."""
        t = float(self.state[0])
        return None if math.isnan(t) else t

    @property
    def x(self) -> np.ndarray:
        return self.state[1:4].copy()

    @property
    def v(self) -> np.ndarray:
        return self.state[4:7].copy()

    @property
    def P(self) -> np.ndarray:
        return self.state[7:11].reshape(2, 2).copy()

    @property
    def initialized(self) -> bool:
        return not math.isnan(self.state[0])

    def predict(self, t: float, a: np.ndarray) -> None:
        """Propagate to ``t`` with the world acceleration ``a`` held since the last time."""
        a = np.ascontiguousarray(a, dtype=float)
        if a.shape != (3,):
            raise ValueError(f"predict: a must have shape (3,), got {a.shape}")
        if not math.isfinite(t):
            raise ValueError(f"predict: time must be finite, got {t!r}")
        if vehicle_predict_state(self.state, float(t), a, self.noise.accel_psd) < 0:
            raise ValueError(f"predict: time {t!r} precedes the filter time {self.t!r}")

    def update(self, t: float, x: np.ndarray, v: np.ndarray) -> None:
        """Fuse a pose sample at the filter time (the first one initialises the filter)."""
        x = np.ascontiguousarray(x, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        if x.shape != (3,) or v.shape != (3,):
            raise ValueError(f"update: x and v must have shape (3,), got {x.shape}, {v.shape}")
        if not math.isfinite(t):
            raise ValueError(f"update: time must be finite, got {t!r}")
        code = vehicle_update_state(
            self.state, float(t), x, v, self.position_var, self.velocity_var,
            self.init_velocity_var,
        )  # fmt: skip
        if code < 0:
            raise ValueError(f"update at {t!r}: predict to it first (filter time {self.t!r})")


__all__ = ["VehicleFilter", "VehicleFilterNoise"]
