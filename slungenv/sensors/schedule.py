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


@numba.njit(cache=True)
def schedule_due(sched, t):
    """True (once) when a sample falls at or before ``t`` (1 ns slack); then ``sched[0]`` moves
    to the first sample time after ``t``: missed samples are skipped. False, with no side
    effect, while ``t + 1e-9`` is below ``sched[0]``."""
    if t + 1e-9 < sched[0]:
        return False
    dt = sched[1]
    sched[0] += dt * (math.floor((t + 1e-9 - sched[0]) / dt) + 1)
    return True


__all__ = ["schedule_due"]
