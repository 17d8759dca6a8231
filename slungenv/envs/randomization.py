"""Domain randomisation of the slungenv environments.

With ``randomize=True`` every ``reset`` draws, from the env's ``np_random`` and in a fixed order,
a multiplicative factor per quantity, uniform in the range below (nominal value times factor):

=======================  ==============  ============================================================
quantity                 factor range    applied to
=======================  ==============  ============================================================
payload mass             [0.7, 1.3]      ``SystemParams.m_L``
cable length             [0.85, 1.15]    ``SystemParams.cable_length``
vehicle mass             [0.9, 1.1]      ``SystemParams.m_Q``
vehicle inertia          [0.85, 1.15]    ``SystemParams.inertia``, all axes together, times an
                         x [0.95, 1.05]  independent factor per axis (keeps the triangle inequality)
motor thrust constant    [0.9, 1.1]      ``thrust_max`` (and ``thrust_min``): the thrust per command
motor torque constant    [0.8, 1.2]      ``yaw_torque_coeff``
motor time constant      [0.5, 1.5]      ``motor_tau``
sensor noise             [0.5, 2.0]      every noise standard deviation of the IMU, the pose
                                         sensor and the camera, one factor for all
camera latency           [0.5, 1.5]      the camera's detection latency
=======================  ==============  ============================================================

The physics gets the drawn vehicle: ``SystemParams.replace(...)`` (validated) and a new
:class:`~slungenv.sim.Simulator` built from it, so the MuJoCo model, its hover keyframe and the
motor dynamics stay consistent (about 7 ms per reset; with ``obs_mode="image"`` the new model
also needs new renderers, about 0.5 s per reset on software OpenGL). The controllers, the estimator, the
planner and the action scaling keep the *nominal* vehicle: that is the model error the
randomisation is for. The same seed gives the same draws (they use only ``np_random``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from slungenv.params import SystemParams


@dataclass(frozen=True)
class RandomizationRanges:
    """Factor ranges (low, high) of the module docstring; (1, 1) disables one."""

    payload_mass: tuple[float, float] = (0.7, 1.3)
    cable_length: tuple[float, float] = (0.85, 1.15)
    vehicle_mass: tuple[float, float] = (0.9, 1.1)
    inertia: tuple[float, float] = (0.85, 1.15)
    inertia_axis: tuple[float, float] = (0.95, 1.05)
    thrust_constant: tuple[float, float] = (0.9, 1.1)
    torque_constant: tuple[float, float] = (0.8, 1.2)
    motor_tau: tuple[float, float] = (0.5, 1.5)
    sensor_noise: tuple[float, float] = (0.5, 2.0)
    camera_latency: tuple[float, float] = (0.5, 1.5)

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = (float(v) for v in getattr(self, f.name))
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(
                    f"randomization range {f.name} must satisfy 0 < low <= high, "
                    f"got {getattr(self, f.name)!r}"
                )
            object.__setattr__(self, f.name, (lo, hi))


@dataclass(frozen=True)
class Draw:
    """One episode's randomisation: the vehicle and the sensor factors."""

    params: SystemParams
    factors: dict[str, float]

    @property
    def noise_scale(self) -> float:
        return self.factors.get("sensor_noise", 1.0)

    @property
    def latency_scale(self) -> float:
        return self.factors.get("camera_latency", 1.0)


def sample(
    nominal: SystemParams,
    rng: np.random.Generator,
    ranges: RandomizationRanges = RandomizationRanges(),
) -> Draw:
    """Draw one episode's factors (fixed order, one uniform each) and the randomised vehicle."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
    fac: dict[str, float] = {}
    for f in fields(ranges):
        lo, hi = getattr(ranges, f.name)
        if f.name == "inertia_axis":
            axes = rng.uniform(lo, hi, size=3)
            for i, v in enumerate(axes):
                fac[f"inertia_axis{i}"] = float(v)
        else:
            fac[f.name] = float(rng.uniform(lo, hi))
    inertia = np.asarray(nominal.inertia, dtype=float)
    if inertia.size == 3:
        axis = np.array([fac["inertia_axis0"], fac["inertia_axis1"], fac["inertia_axis2"]])
        new_inertia = tuple(float(v) for v in inertia * fac["inertia"] * axis)
    else:  # full matrix: scale it as a whole (a per-axis factor would not keep it physical)
        new_inertia = tuple(float(v) for v in inertia * fac["inertia"])
    k = fac["thrust_constant"]
    params = nominal.replace(
        m_L=nominal.m_L * fac["payload_mass"],
        cable_length=nominal.cable_length * fac["cable_length"],
        m_Q=nominal.m_Q * fac["vehicle_mass"],
        inertia=new_inertia,
        thrust_max=nominal.thrust_max * k,
        thrust_min=nominal.thrust_min * k,
        yaw_torque_coeff=nominal.yaw_torque_coeff * fac["torque_constant"],
        motor_tau=nominal.motor_tau * fac["motor_tau"],
    )
    return Draw(params=params, factors=fac)


__all__ = ["Draw", "RandomizationRanges", "sample"]
