"""Payload-unaware baseline: the standard quadrotor SE(3) geometric controller (Lee 2010).

It tracks the quadrotor path the plan implies (``x_Q`` and its derivatives from the flatness map),
as a user who does not model the cable would: the vehicle is a single rigid body whose mass is the
whole take-off weight ``m_Q + m_L`` (what a hover-thrust calibration with the payload attached
measures), the payload's swing is an unmodelled disturbance, and the attitude feed-forward comes
from the point-mass flatness of the quadrotor path (``F = m (a_Q + g e3)``, ``F_dot = m j_Q``,
``F_ddot = m s_Q``). That is a fair, strong baseline: along the plan its thrust differs from the
exact one only by the payload's share ``m_L (a_L - a_Q)``, which is what the swing costs it.

The same position loop, with the same lumped mass, is the payload cascade's fallback while the
cable is slack. The math is compiled (:mod:`slungenv.control.kernels`); the classes hold the
packed gains and parameters and the controller memory.
"""

from __future__ import annotations

import math

import numpy as np

from slungenv.control import kernels as K
from slungenv.control.attitude import (
    ControlOutput,
    MotorLagInverse,
    output_record,
    pack_state,
    raise_status,
)
from slungenv.control.gains import QuadrotorGains, loop_gains_array
from slungenv.control.reference import ReferencePoint, reference_data
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState


class QuadrotorPositionLoop:
    """Lee (2010) position + attitude loop for one point mass ``mass`` at the quadrotor.

    Holds the integral state (in ``mem``, layout ``kernels.M_INT`` ...: a view of its
    controller's memory when given); used by :class:`QuadrotorController` and by the payload
    cascade's slack-cable fallback. The loop is :func:`slungenv.control.kernels.quad_loop`.
    """

    def __init__(
        self,
        params: SystemParams,
        gains: QuadrotorGains,
        mass: float,
        mem: np.ndarray | None = None,
    ) -> None:
        if not (math.isfinite(mass) and mass > 0):
            raise ValueError(f"mass must be > 0, got {mass!r}")
        self.params = params
        self.gains = gains
        self.mass = float(mass)
        self._P = K.pack_params(params)
        self._G = loop_gains_array(gains)
        self.mem = np.zeros(K.M_LOOP_SIZE) if mem is None else mem
        self.reset()

    @property
    def integral(self) -> np.ndarray:
        """The position error integral [m s] (a view of the loop's memory)."""
        return self.mem[K.M_INT : K.M_INT + 3]

    def reset(self) -> None:
        """Clear the integral and the saturation memory."""
        self.mem[:] = 0.0

    def compute(
        self, state: SlungState, ref: ReferencePoint, dt: float, *, mode: str = "quad"
    ) -> ControlOutput:
        out = np.empty(K.O_SIZE)
        S = pack_state(state)
        status = K.quad_loop(
            S, reference_data(ref), self._P, self._G, self.mem, self.mass, float(dt), out
        )
        if status:
            raise_status(status, state, out)
        return output_record(out, mode)


def allocate_checked(
    params: SystemParams, Ainv: np.ndarray, f: float, M: np.ndarray
) -> tuple[float, np.ndarray, bool, np.ndarray]:
    """Motor thrusts for (f, M) and the wrench they give; flag when saturation changed it.

    Raises ValueError for a non-finite wrench. ``Ainv`` must be the inverse of
    ``params.allocation_matrix`` (the compiled check reads the packed parameters).
    """
    P = K.pack_params(params)
    P[K.P_AI : K.P_AI + 16] = np.asarray(Ainv, dtype=float).reshape(16)
    out = np.empty(K.O_SIZE)
    M3 = tuple(np.asarray(M, dtype=float).reshape(3).tolist())
    status, sat = K.allocate_checked(P, float(f), M3, out)
    if status:
        raise ValueError(f"allocate needs finite f and M of shape (3,), got f={f!r}, M={M!r}")
    return float(out[K.O_F]), out[K.O_M : K.O_M + 3].copy(), bool(sat), out[K.O_U : K.O_U + 4]


class QuadrotorController:
    """Payload-unaware SE(3) controller tracking the plan's quadrotor path (module docstring).

    Args:
        params: the vehicle.
        gains: position and attitude gains.
        mass: the rigid-body mass the user believes in; default ``m_Q + m_L`` (lumped take-off
            weight).

    One compiled step (:func:`slungenv.control.kernels.quad_compute`) per call; the state
    (integral, saturation flag, last attitude command, motor model) is ``mem``
    (``kernels.M_QUAD_SIZE``: the loop's, then the motor model's).
    """

    name = "quad"

    def __init__(
        self,
        params: SystemParams = DEFAULT_PARAMS,
        gains: QuadrotorGains | None = None,
        mass: float | None = None,
    ) -> None:
        if not isinstance(params, SystemParams):
            raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
        self.params = params
        self.gains = QuadrotorGains() if gains is None else gains
        if not isinstance(self.gains, QuadrotorGains):
            raise TypeError(f"gains must be QuadrotorGains, got {type(self.gains).__name__}")
        self.mem = np.zeros(K.M_QUAD_SIZE)
        self.loop = QuadrotorPositionLoop(
            params,
            self.gains,
            params.m_total if mass is None else mass,
            self.mem[: K.M_LOOP_SIZE],
        )
        self.motors = MotorLagInverse(
            params, self.gains.attitude.motor_tau_eff, self.mem[K.M_LOOP_SIZE :]
        )
        self._P = K.pack_params(params)
        self._G = loop_gains_array(self.gains)

    def reset(self) -> None:
        """Clear the integral state and the motor model."""
        self.mem[:] = 0.0

    def applied(self, thrusts: np.ndarray) -> None:
        """Report the rotor commands actually sent after :meth:`compute` (when they differ from
        ``ControlOutput.thrusts``, e.g. a residual policy on top); only needed when the state
        carries no ``motor_thrusts``, for the motor-lag model."""
        self.motors.applied(thrusts)

    def compute(self, state: SlungState, ref: ReferencePoint, dt: float) -> ControlOutput:
        """Motor commands for the (true or estimated) ``state`` tracking ``ref``; ``dt`` is the
        control period [s] (integral)."""
        check_dt(dt)
        out = np.empty(K.O_SIZE)
        S = pack_state(state)
        status = K.quad_compute(
            S, reference_data(ref), self._P, self._G, self.mem, self.loop.mass, float(dt), out
        )
        if status:
            raise_status(status, state, out)
        return output_record(out, "quad")


def check_dt(dt: float) -> None:
    """ValueError unless ``dt`` is a finite control period > 0 [s]."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive control period, got {dt!r}")


__all__ = ["QuadrotorController", "QuadrotorPositionLoop", "allocate_checked", "check_dt"]
