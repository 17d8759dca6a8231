"""IMU: gyroscope and accelerometer with white noise and bias random walk.

Discrete-time model at the IMU rate ``1/dt`` (the standard continuous model as used by Kalibr and
the EuRoC datasets): per sample, ``y = truth + b + sigma_d * w`` with ``sigma_d = N / sqrt(dt)``
(``N`` the noise density) and ``b_{k+1} = b_k + B sqrt(dt) w'`` (``B`` the bias random-walk
density); ``w, w'`` standard normal.

Per sample the four normal draws (gyro noise, accelerometer noise, gyro bias step, accelerometer
bias step, three each) are one ``rng.standard_normal`` fill of 12 numbers (the same numbers, in
the same order, as four draws of 3) that a compiled kernel (:func:`imu_sample_kernel`) turns
into the reading (one fresh array of 6, whose halves the sample holds) and the bias step with
the elementwise arithmetic written above. :meth:`Imu.reading` is that sample as a bare array
(for the sensing loop, which consumes it at once); :meth:`Imu.measure` checks its inputs and
wraps the same reading in an :class:`ImuSample`.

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

import numba
import numpy as np

from slungenv.dynamics import accelerations
from slungenv.geometry import E3
from slungenv.params import SystemParams, finite_number
from slungenv.sensors.schedule import schedule_due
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


# Layout of Imu._st: biases (gyro 0:3, accel 3:6), per-sample constants (6:10: gyro sigma,
# accel sigma, gyro and accel bias step scales), then the 12 normal draws of the sample (10:22).
_ST_SIZE = 22
IMU_DRAWS = (10, 22)
"""Where a sample's normal draws go in the IMU's state vector (:attr:`Imu.state`): start, end."""


@numba.njit(cache=True, no_cfunc_wrapper=True)
def imu_sample_kernel(gyro_true, accel_true, st, out):
    """One corrupted reading ``out = (gyro, accel)`` from ``st`` (see ``_ST_SIZE``); advances the
    biases in ``st``.

    ``y = (truth + b) + sigma w`` and ``b += (B sqrt(dt)) w'`` per axis: the association of the
    numpy expressions it replaced, so the numbers are bitwise the same.
    """
    if gyro_true.shape[0] != 3 or accel_true.shape[0] != 3:
        raise ValueError("gyro_true and accel_true must have 3 entries")
    for i in range(3):
        out[i] = (gyro_true[i] + st[i]) + st[6] * st[10 + i]
        out[3 + i] = (accel_true[i] + st[3 + i]) + st[7] * st[13 + i]
    for i in range(3):
        st[i] = st[i] + st[8] * st[16 + i]
        st[3 + i] = st[3 + i] + st[9] * st[19 + i]


_F64 = np.dtype(np.float64)


def _vec3(name: str, v: object) -> np.ndarray:
    """``v`` as a float64 3-vector (ValueError naming it otherwise); no copy when it is one."""
    if type(v) is np.ndarray and v.dtype is _F64 and v.ndim == 1:
        return v
    try:
        arr = np.ascontiguousarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be 3 numbers, got {v!r}") from exc
    if arr.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers, got {v!r}")
    return arr


class Imu:
    """Noisy IMU sampling at its own rate.

    Args:
        noise: rate and densities.
        rng: numpy Generator (required: no hidden randomness).

    The biases live in one state vector with the per-sample constants and the draw buffer, so a
    sample is one fill of the Generator and one kernel call; :attr:`gyro_bias` and
    :attr:`accel_bias` read copies of them.
    """

    def __init__(self, noise: ImuNoise = ImuNoise(), *, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
        self.rng = rng
        self._sched = np.zeros(2)  # [next sample time, period] (schedule_due)
        self._st = np.zeros(_ST_SIZE)
        self._w = self._st[IMU_DRAWS[0] : IMU_DRAWS[1]]  # the draws, filled by each sample
        self.noise = noise
        self.reset()

    @property
    def noise(self) -> ImuNoise:
        return self._noise

    @noise.setter
    def noise(self, noise: ImuNoise) -> None:
        if not isinstance(noise, ImuNoise):
            raise TypeError(f"noise must be ImuNoise, got {type(noise).__name__}")
        self._noise = noise
        self._sched[1] = noise.dt
        sq = math.sqrt(noise.dt)
        # The scalar products the per-sample expressions formed first (same values).
        self._st[6:10] = (
            noise.gyro_sigma,
            noise.accel_sigma,
            noise.gyro_bias_random_walk * sq,
            noise.accel_bias_random_walk * sq,
        )

    @property
    def state(self) -> np.ndarray:
        """The sample state vector (layout ``_ST_SIZE``): a compiled caller puts a sample's
        draws of :attr:`rng` into ``IMU_DRAWS`` of it and calls :func:`imu_sample_kernel`,
        which advances the biases in place."""
        return self._st

    @property
    def gyro_bias(self) -> np.ndarray:
        """Current gyro bias [rad/s] (a copy)."""
        return self._st[0:3].copy()

    @property
    def accel_bias(self) -> np.ndarray:
        """Current accelerometer bias [m/s^2] (a copy)."""
        return self._st[3:6].copy()

    def reset(self, t: float = 0.0) -> None:
        """Draw new initial biases; the next sample is due at ``t``."""
        n = self._noise
        self._st[0:3] = n.gyro_bias_init * self.rng.standard_normal(3)
        self._st[3:6] = n.accel_bias_init * self.rng.standard_normal(3)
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

    def reading(self, gyro_true: np.ndarray, accel_true: np.ndarray) -> np.ndarray:
        """Corrupt one ideal reading, unchecked: ``gyro_true`` and ``accel_true`` must be float64
        3-vectors (:meth:`measure` checks them; the kernel still rejects other lengths). Returns
        a fresh array ``(gyro, accel)`` of 6 and advances the biases by one sample period.

        The sample itself (one fill of the Generator, one kernel call) without the
        :class:`ImuSample` a caller that consumes the reading at once does not need."""
        self.rng.standard_normal(out=self._w)
        out = np.empty(6)  # a fresh array per sample: callers keep the readings
        imu_sample_kernel(gyro_true, accel_true, self._st, out)
        return out

    def measure(self, t: float, gyro_true: np.ndarray, accel_true: np.ndarray) -> ImuSample:
        """Corrupt one ideal reading (then advance the biases by one sample period)."""
        out = self.reading(_vec3("gyro_true", gyro_true), _vec3("accel_true", accel_true))
        return ImuSample(float(t), out[0:3], out[3:6])


__all__ = ["IMU_DRAWS", "Imu", "ImuNoise", "ImuSample", "imu_truth"]
