"""IMU: gyroscope and accelerometer with white noise and bias random walk.

Discrete-time model at the IMU rate ``1/dt`` (the standard continuous model as used by Kalibr and
the EuRoC datasets): per sample, ``y = truth + b + sigma_d * w`` with ``sigma_d = N / sqrt(dt)``
(``N`` the noise density) and ``b_{k+1} = b_k + B sqrt(dt) w'`` (``B`` the bias random-walk
density); ``w, w'`` standard normal.

Default densities: the ADIS16448 MEMS IMU of the EuRoC MAV datasets (Burri et al., IJRR 2016,
``imu0/sensor.yaml``), a typical tactical-grade MEMS unit on research quadrotors.

Truth conventions: the gyro measures the body angular velocity ``Omega``; the accelerometer the
specific force ``R^T (a_imu + g e3)`` in body axes (``+g e3`` at rest), where ``a_imu`` is the
acceleration of the IMU site, ``a_Q + R (Omega_dot x r + Omega x (Omega x r))`` for the site at
``r = imu_pos`` from the centre of mass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from slungenv.dynamics import accelerations
from slungenv.geometry import E3
from slungenv.params import SystemParams, finite_number
from slungenv.state import SlungState


@dataclass(frozen=True)
class ImuNoise:
    """IMU rate and noise densities. Frozen and validated (ValueError naming the bad value).

    Attributes:
        rate_hz: sample rate [Hz].
        gyro_noise_density: [rad/s/sqrt(Hz)].
        gyro_bias_random_walk: [rad/s^2/sqrt(Hz)].
        accel_noise_density: [m/s^2/sqrt(Hz)].
        accel_bias_random_walk: [m/s^3/sqrt(Hz)].
        gyro_bias_init: standard deviation of the initial gyro bias [rad/s] (0: calibrated).
        accel_bias_init: standard deviation of the initial accelerometer bias [m/s^2].
    """

    rate_hz: float = 500.0
    gyro_noise_density: float = 1.6968e-4
    gyro_bias_random_walk: float = 1.9393e-5
    accel_noise_density: float = 2.0e-3
    accel_bias_random_walk: float = 3.0e-3
    gyro_bias_init: float = 0.0
    accel_bias_init: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "rate_hz",
            "gyro_noise_density",
            "gyro_bias_random_walk",
            "accel_noise_density",
            "accel_bias_random_walk",
            "gyro_bias_init",
            "accel_bias_init",
        ):
            v = finite_number(name, getattr(self, name))
            if v < 0 or (name == "rate_hz" and v == 0):
                raise ValueError(
                    f"{name} must be {'> 0' if name == 'rate_hz' else '>= 0'}, got {v!r}"
                )
            object.__setattr__(self, name, float(v))

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def gyro_sigma(self) -> float:
        """Per-sample gyro white-noise standard deviation [rad/s]."""
        return self.gyro_noise_density * math.sqrt(self.rate_hz)

    @property
    def accel_sigma(self) -> float:
        """Per-sample accelerometer white-noise standard deviation [m/s^2]."""
        return self.accel_noise_density * math.sqrt(self.rate_hz)

    def replace(self, **changes: Any) -> ImuNoise:
        return replace(self, **changes)


@dataclass(frozen=True)
class ImuSample:
    """One IMU reading: time [s], gyro [rad/s] and accelerometer [m/s^2] in body axes."""

    t: float
    gyro: np.ndarray
    accel: np.ndarray


def imu_truth(
    params: SystemParams, state: SlungState, f: float, M: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ideal (gyro, accelerometer) of the analytic taut model at ``state`` under ``(f, M)``.

    ``a_Q = a_L - l p_ddot`` from :func:`slungenv.dynamics.accelerations`, plus the lever arm of
    the IMU site. An oracle for tests and for flights on the analytic model; with MuJoCo use
    :meth:`slungenv.sim.Simulator.imu`.
    """
    d = accelerations(
        params, state.p, state.p_dot, state.R, state.Omega, f, np.asarray(M, dtype=float)
    )
    a_Q = d.a_L - params.l * d.p_ddot
    r = np.asarray(params.imu_pos)
    W = state.Omega
    a_imu = a_Q + state.R @ (np.cross(d.Omega_dot, r) + np.cross(W, np.cross(W, r)))
    return state.Omega.copy(), state.R.T @ (a_imu + params.g * E3)


class Imu:
    """Noisy IMU sampling at its own rate.

    Args:
        noise: rate and densities.
        rng: numpy Generator (required: no hidden randomness).
    """

    def __init__(self, noise: ImuNoise = ImuNoise(), *, rng: np.random.Generator) -> None:
        if not isinstance(noise, ImuNoise):
            raise TypeError(f"noise must be ImuNoise, got {type(noise).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self.noise = noise
        self.rng = rng
        self.reset()

    def reset(self, t: float = 0.0) -> None:
        """Draw new initial biases; the next sample is due at ``t``."""
        n = self.noise
        self.gyro_bias = n.gyro_bias_init * self.rng.standard_normal(3)
        self.accel_bias = n.accel_bias_init * self.rng.standard_normal(3)
        self._next = float(t)

    def due(self, t: float) -> bool:
        """True (once) when a sample falls at or before ``t``; missed samples are skipped."""
        if t + 1e-9 < self._next:
            return False
        dt = self.noise.dt
        self._next += dt * (math.floor((t + 1e-9 - self._next) / dt) + 1)
        return True

    def measure(self, t: float, gyro_true: np.ndarray, accel_true: np.ndarray) -> ImuSample:
        """Corrupt one ideal reading (then advance the biases by one sample period)."""
        n = self.noise
        g = (
            np.asarray(gyro_true, dtype=float)
            + self.gyro_bias
            + n.gyro_sigma * self.rng.standard_normal(3)
        )
        a = (
            np.asarray(accel_true, dtype=float)
            + self.accel_bias
            + n.accel_sigma * self.rng.standard_normal(3)
        )
        sq = math.sqrt(n.dt)
        self.gyro_bias = self.gyro_bias + n.gyro_bias_random_walk * sq * self.rng.standard_normal(3)
        self.accel_bias = (
            self.accel_bias + n.accel_bias_random_walk * sq * self.rng.standard_normal(3)
        )
        return ImuSample(float(t), g, a)


__all__ = ["Imu", "ImuNoise", "ImuSample", "imu_truth"]
