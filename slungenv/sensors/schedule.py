"""Fixed-rate sample schedules of the IMU, the pose sensor and the camera, in one function.

A schedule is a float64 array ``[next, dt]``: the next sample time and the period [s]. A sensor
samples at the first physics step at or after each sample time; :func:`schedule_due` is its
``due(t)``, called by the sensors (:meth:`slungenv.sensors.Imu.due`,
:meth:`slungenv.sensors.PoseSensor.due`, the camera's
:meth:`~slungenv.sensors.CameraSensor.exposure_due`) and by the sensing loop's compiled
recorder.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from slungenv.fma import fma


@numba.njit(cache=True, no_cfunc_wrapper=True)
def schedule_due(sched, t):
    """True (once) when a sample falls at or before ``t`` (1 ns slack); then ``sched[0]`` moves
    to the first sample time after ``t``: missed samples are skipped. False, with no side
    effect, while ``t + 1e-9`` is below ``sched[0]``."""
    if t + 1e-9 < sched[0]:
        return False
    dt = sched[1]
    sched[0] += dt * (math.floor((t + 1e-9 - sched[0]) / dt) + 1)
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def ns_time(t):
    """``t`` [s] on the nanosecond grid: Python's ``round(t, 9)``, bit for bit (the double
    nearest the decimal rounding, half to even, of ``t``'s exact value), for ``|t| < 9e6``.

    The sensors' schedules and dropout windows are exact decimal times, while the simulator's
    clock accumulates rounding (``k * dt`` summed); both are compared on this grid."""
    a = abs(t)  # round is odd in t: the magnitude, then t's sign (-0.0 included)
    p = a * 1e9
    e = fma(a, 1e9, -p)  # a * 1e9 - p, exactly: decides a product that rounded onto a tie
    n = np.floor(p)
    d = p - n  # exact below 2**52
    if d > 0.5 or (d == 0.5 and (e > 0.0 or (e == 0.0 and n % 2.0 == 1.0))):
        n += 1.0
    return math.copysign(n / 1e9, t)


__all__ = ["ns_time", "schedule_due"]
