"""Motion-capture-like pose sensing of the quadrotor (position, velocity, attitude, yaw).

What the payload EKF is given for the attitude (kept simple and honest): the paper used the
onboard attitude filter (IMU) with the Vicon yaw. Here the attitude comes straight from this
sensor: the true ``R`` perturbed by a small random rotation, ``R exp(hat(w))`` with
``w ~ N(0, attitude_sigma^2 I)`` independent per sample. It stands in for an attitude estimator
whose error is small and uncorrelated in time; the EKF takes ``attitude_sigma`` into its
measurement noise. The angular velocity comes from the gyro (:mod:`slungenv.sensors.imu`).
The yaw reported is the one of the noisy attitude, so the two never disagree.

Per sample the three normal draws (position, velocity, attitude, three each) are one
``rng.standard_normal`` fill of 9 numbers (the same numbers, in the same order, as three draws of
3), which :func:`pose_noise_kernel` scales and adds; the rotation goes through
:func:`slungenv.geometry.expm_so3` (its unchecked kernel) and is applied to ``R`` with
numpy's ``@`` as before. :meth:`PoseSensor.reading` is that sample as bare arrays (for the sensing
loop); :meth:`PoseSensor.measure` wraps the same reading in a :class:`PoseMeasurement`.

Default noise: millimetre position and 0.2 deg attitude, the order of a calibrated Vicon/OptiTrack
set-up on a small quadrotor; the velocity is the mocap's filtered derivative (1 cm/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numba
import numpy as np
from numba.extending import register_jitable

from slungenv.geometry import propagate_attitude_kernel
from slungenv.params import finite_number, float_array
from slungenv.sensors.schedule import schedule_due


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


# Layout of PoseSensor._st: the sigmas (0:3: position, velocity, attitude), then the 9 normal
# draws of the sample (3:12).
_ST_SIZE = 12
POSE_DRAWS = (3, 12)
"""Where a sample's normal draws go in the pose sensor's state vector: start, end."""


@register_jitable(cache=True, no_cfunc_wrapper=True)
def pose_noise_kernel(x_Q, v_Q, st, out):
    """``out = (x_Q + sp w0, v_Q + sv w1, sa w2)`` from ``st`` (see ``_ST_SIZE``): the noisy
    position and velocity and the attitude's rotation vector, elementwise as the numpy
    expressions were (bitwise the same numbers)."""
    if x_Q.shape[0] != 3 or v_Q.shape[0] != 3:
        raise ValueError("x_Q and v_Q must have 3 entries")
    for i in range(3):
        out[i] = x_Q[i] + st[0] * st[3 + i]
        out[3 + i] = v_Q[i] + st[1] * st[6 + i]
        out[6 + i] = st[2] * st[9 + i]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def pose_sample_kernel(x_Q, v_Q, R, st, out, R_out):
    """One sample from the draws in ``st``: :func:`pose_noise_kernel` into ``out`` (noisy
    ``x_Q``, ``v_Q``, then the attitude error's rotation vector) and the noisy attitude
    ``R expm(w)`` into ``R_out``."""
    pose_noise_kernel(x_Q, v_Q, st, out)
    Rm = propagate_attitude_kernel(R, out[6:9], 1.0)  # R @ expm(w): w * 1.0 is w
    for i in range(3):  # loops, not a slice assignment: far less to compile
        for j in range(3):
            R_out[i, j] = Rm[i, j]


class PoseSensor:
    """Noisy motion-capture pose at its own rate.

    Args:
        noise: rate and noise.
        rng: numpy Generator (required: no hidden randomness).
    """

    def __init__(self, noise: PoseNoise = PoseNoise(), *, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self.rng = rng
        self._sched = np.zeros(2)  # [next sample time, period] (schedule_due)
        self._st = np.zeros(_ST_SIZE)
        self.noise = noise

    @property
    def noise(self) -> PoseNoise:
        return self._noise

    @noise.setter
    def noise(self, noise: PoseNoise) -> None:
        if not isinstance(noise, PoseNoise):
            raise TypeError(f"noise must be PoseNoise, got {type(noise).__name__}")
        self._noise = noise
        self._sched[1] = 1.0 / noise.rate_hz
        self._st[0:3] = (noise.position_sigma, noise.velocity_sigma, noise.attitude_sigma)

    @property
    def state(self) -> np.ndarray:
        """The sample state vector (layout ``_ST_SIZE``): a compiled caller puts a sample's
        draws of :attr:`rng` into ``POSE_DRAWS`` of it and calls :func:`pose_sample_kernel`."""
        return self._st

    def reset(self, t: float = 0.0) -> None:
        self._sched[0] = float(t)

    @property
    def next_sample(self) -> float:
        """Time of the next sample [s]: :meth:`due` is False, with no side effect, for every
        ``t`` with ``t + 1e-9`` below it."""
        return float(self._sched[0])

    @property
    def schedule(self) -> np.ndarray:
        """The sample schedule ``[next, dt]`` (:mod:`slungenv.sensors.schedule`), advanced in
        place by :meth:`due` (and by a compiled caller's ``schedule_due``)."""
        return self._sched

    def due(self, t: float) -> bool:
        """True (once) when a sample falls at or before ``t``; missed samples are skipped
        (:func:`~slungenv.sensors.schedule.schedule_due` on :attr:`schedule`)."""
        return schedule_due(self._sched, float(t))

    def reading(
        self, x_Q: np.ndarray, v_Q: np.ndarray, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Corrupt the true pose: the noisy ``(x_Q, v_Q, R)`` as fresh arrays (``x_Q`` and
        ``v_Q`` views of one), without the :class:`PoseMeasurement` (time, yaw) a caller that
        consumes the sample at once does not need. Inputs are checked as in :meth:`measure`."""
        x_Q = float_array("x_Q", x_Q, (3,))
        v_Q = float_array("v_Q", v_Q, (3,))
        R = float_array("R", R, (3, 3))
        self.rng.standard_normal(out=self._st[POSE_DRAWS[0] : POSE_DRAWS[1]])
        out = np.empty(9)  # fresh per sample: x_Q and v_Q are views of it
        R_m = np.empty((3, 3))
        pose_sample_kernel(x_Q, v_Q, R, self._st, out, R_m)
        return out[0:3], out[3:6], R_m

    def measure(self, t: float, x_Q: np.ndarray, v_Q: np.ndarray, R: np.ndarray) -> PoseMeasurement:
        """Corrupt the true pose."""
        x, v, Rm = self.reading(x_Q, v_Q, R)
        return PoseMeasurement(float(t), x, v, Rm, math.atan2(Rm[1, 0], Rm[0, 0]))


__all__ = ["POSE_DRAWS", "PoseMeasurement", "PoseNoise", "PoseSensor", "yaw_of"]
