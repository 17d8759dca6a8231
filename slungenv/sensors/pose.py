"""Motion-capture-like pose sensing of the quadrotor (position, velocity, attitude, yaw).

What the payload EKF is given for the attitude (kept simple and honest): the paper used the
onboard attitude filter (IMU) with the Vicon yaw. Here the attitude comes straight from this
sensor: the true ``R`` perturbed by a small random rotation, ``R exp(hat(w))`` with
``w ~ N(0, attitude_sigma^2 I)`` independent per sample. It stands in for an attitude estimator
whose error is small and uncorrelated in time; the EKF takes ``attitude_sigma`` into its
measurement noise. The angular velocity comes from the gyro (:mod:`slungenv.sensors.imu`).
The yaw reported is the one of the noisy attitude, so the two never disagree.

Default noise: millimetre position and 0.2 deg attitude, the order of a calibrated Vicon/OptiTrack
set-up on a small quadrotor; the velocity is the mocap's filtered derivative (1 cm/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from slungenv.geometry import expm_so3
from slungenv.params import finite_number


@dataclass(frozen=True)
class PoseNoise:
    """Rate and noise of the pose sensor. Frozen and validated (ValueError naming the bad value).

    Attributes:
        rate_hz: sample rate [Hz].
        position_sigma: per-axis position noise [m].
        velocity_sigma: per-axis velocity noise [m/s].
        attitude_sigma: per-axis rotation-vector noise of the attitude [rad].
    """

    rate_hz: float = 200.0
    position_sigma: float = 1.0e-3
    velocity_sigma: float = 0.01
    attitude_sigma: float = math.radians(0.2)

    def __post_init__(self) -> None:
        for name in ("rate_hz", "position_sigma", "velocity_sigma", "attitude_sigma"):
            v = finite_number(name, getattr(self, name))
            if v < 0 or (name == "rate_hz" and v == 0):
                raise ValueError(
                    f"{name} must be {'> 0' if name == 'rate_hz' else '>= 0'}, got {v!r}"
                )
            object.__setattr__(self, name, float(v))
        if self.attitude_sigma > 0.5:
            raise ValueError(
                f"attitude_sigma must be a small angle (<= 0.5 rad), got {self.attitude_sigma!r}"
            )

    def replace(self, **changes: Any) -> PoseNoise:
        return replace(self, **changes)


@dataclass(frozen=True)
class PoseMeasurement:
    """One pose sample: time [s], x_Q [m], v_Q [m/s], R (body to world), yaw [rad]."""

    t: float
    x_Q: np.ndarray
    v_Q: np.ndarray
    R: np.ndarray
    yaw: float


def yaw_of(R: np.ndarray) -> float:
    """Yaw of a rotation (ZYX convention): the heading of the body x axis in the world xy plane."""
    R = np.asarray(R, dtype=float)
    return float(math.atan2(R[1, 0], R[0, 0]))


class PoseSensor:
    """Noisy motion-capture pose at its own rate.

    Args:
        noise: rate and noise.
        rng: numpy Generator (required: no hidden randomness).
    """

    def __init__(self, noise: PoseNoise = PoseNoise(), *, rng: np.random.Generator) -> None:
        if not isinstance(noise, PoseNoise):
            raise TypeError(f"noise must be PoseNoise, got {type(noise).__name__}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self.noise = noise
        self.rng = rng
        self._next = 0.0

    def reset(self, t: float = 0.0) -> None:
        self._next = float(t)

    def due(self, t: float) -> bool:
        """True (once) when a sample falls at or before ``t``; missed samples are skipped."""
        if t + 1e-9 < self._next:
            return False
        dt = 1.0 / self.noise.rate_hz
        self._next += dt * (math.floor((t + 1e-9 - self._next) / dt) + 1)
        return True

    def measure(self, t: float, x_Q: np.ndarray, v_Q: np.ndarray, R: np.ndarray) -> PoseMeasurement:
        """Corrupt the true pose."""
        n = self.noise
        x = np.asarray(x_Q, dtype=float) + n.position_sigma * self.rng.standard_normal(3)
        v = np.asarray(v_Q, dtype=float) + n.velocity_sigma * self.rng.standard_normal(3)
        Rm = np.asarray(R, dtype=float) @ expm_so3(n.attitude_sigma * self.rng.standard_normal(3))
        return PoseMeasurement(float(t), x, v, Rm, yaw_of(Rm))


__all__ = ["PoseMeasurement", "PoseNoise", "PoseSensor", "yaw_of"]
