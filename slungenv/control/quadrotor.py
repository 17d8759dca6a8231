"""Payload-unaware baseline: the standard quadrotor SE(3) geometric controller (Lee 2010).

It tracks the quadrotor path the plan implies (``x_Q`` and its derivatives from the flatness map),
as a user who does not model the cable would: the vehicle is a single rigid body whose mass is the
whole take-off weight ``m_Q + m_L`` (what a hover-thrust calibration with the payload attached
measures), the payload's swing is an unmodelled disturbance, and the attitude feed-forward comes
from the point-mass flatness of the quadrotor path (``F = m (a_Q + g e3)``, ``F_dot = m j_Q``,
``F_ddot = m s_Q``). That is a fair, strong baseline: along the plan its thrust differs from the
exact one only by the payload's share ``m_L (a_L - a_Q)``, which is what the swing costs it.

The same position loop, with the same lumped mass, is the payload cascade's fallback while the
cable is slack.
"""

from __future__ import annotations

import math

import numpy as np

from slungenv.control.allocation import allocate, allocation_inverse, wrench_from_thrusts
from slungenv.control.attitude import (
    ControlOutput,
    MotorLagInverse,
    attitude_command,
    attitude_from_thrust,
    check_state,
    limit_tilt,
    rotation_from_b3,
    so3_moment,
)
from slungenv.control.gains import QuadrotorGains, position_feedback
from slungenv.control.reference import ReferencePoint
from slungenv.geometry import E3
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState


class QuadrotorPositionLoop:
    """Lee (2010) position + attitude loop for one point mass ``mass`` at the quadrotor.

    Holds the integral state; used by :class:`QuadrotorController` and by the payload cascade's
    slack-cable fallback.
    """

    def __init__(self, params: SystemParams, gains: QuadrotorGains, mass: float) -> None:
        if not (math.isfinite(mass) and mass > 0):
            raise ValueError(f"mass must be > 0, got {mass!r}")
        self.params = params
        self.gains = gains
        self.mass = float(mass)
        self._Ainv = allocation_inverse(params)
        self._max_tilt = math.radians(gains.max_tilt_deg)
        self.reset()

    def reset(self) -> None:
        """Clear the integral and the saturation memory."""
        self.integral = np.zeros(3)
        self._saturated = False
        self._R_c_prev: np.ndarray | None = None

    def compute(
        self, state: SlungState, ref: ReferencePoint, dt: float, *, mode: str = "quad"
    ) -> ControlOutput:
        g, p = self.gains, self.params
        x_Q = state.x_Q if state.x_Q is not None else state.x_L - p.l * state.p
        v_Q = state.v_Q if state.v_Q is not None else state.v_L - p.l * state.p_dot
        e = x_Q - ref.x_Q
        e_v = v_Q - ref.v_Q
        a_fb, sat = position_feedback(
            np.asarray(g.k_x),
            np.asarray(g.k_v),
            np.asarray(g.k_i),
            g.i_limit,
            g.i_zone,
            g.a_fb_max,
            e,
            e_v,
            self.integral,
            dt,
            self._saturated,
        )
        m = self.mass
        F = m * (a_fb + ref.a_Q + p.g * E3)
        R_c, Om_c, Omd_c, tilted = self._attitude_command(F, ref, state.R, m)
        sat |= tilted
        b3 = state.R[:, 2]
        f_des = float(F @ b3)
        M_des, e_R, _ = so3_moment(p.J, g.attitude, state.R, state.Omega, R_c, Om_c, Omd_c)
        out = allocate_checked(p, self._Ainv, f_des, M_des)
        self._saturated = sat or out[2]
        return ControlOutput(
            f=out[0],
            M=out[1],
            thrusts=out[3],
            f_des=f_des,
            M_des=M_des,
            F=F,
            R_c=R_c,
            Omega_c=Om_c,
            Omega_c_dot=Omd_c,
            e_x=e,
            e_R=e_R,
            saturated=self._saturated,
            mode=mode,
        )

    def _attitude_command(
        self, F: np.ndarray, ref: ReferencePoint, R: np.ndarray, m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        nF = float(np.linalg.norm(F))
        if nF < 1e-6:  # commanded free fall: keep the last attitude command
            R_c = R.copy() if self._R_c_prev is None else self._R_c_prev
            return R_c, np.zeros(3), np.zeros(3), True
        b3, tilted = limit_tilt(F / nF, self._max_tilt)
        # Point-mass flatness of the quadrotor path (the payload-unaware feed-forward).
        F_ref = m * (ref.a_Q + self.params.g * E3)
        try:
            R_r, Om_r, Omd_r = attitude_from_thrust(F_ref, m * ref.j_Q, m * ref.s_Q, ref.yaw)
        except ValueError:
            R_r, Om_r, Omd_r = rotation_from_b3(b3, ref.yaw), np.zeros(3), np.zeros(3)
        R_c, Om_c, Omd_c = attitude_command(b3, R, R_r, Om_r, Omd_r, ref.yaw, self.gains.attitude)
        self._R_c_prev = R_c
        return R_c, Om_c, Omd_c, tilted


def allocate_checked(
    params: SystemParams, Ainv: np.ndarray, f: float, M: np.ndarray
) -> tuple[float, np.ndarray, bool, np.ndarray]:
    """Motor thrusts for (f, M) and the wrench they give; flag when saturation changed it."""
    u = allocate(params, f, M, Ainv)
    w = wrench_from_thrusts(params, u)
    sat = bool(abs(w[0] - f) > 1e-6 * max(1.0, abs(f)) or (np.abs(w[1:] - M) > 1e-7).any())
    return float(w[0]), w[1:].copy(), sat, u


class QuadrotorController:
    """Payload-unaware SE(3) controller tracking the plan's quadrotor path (module docstring).

    Args:
        params: the vehicle.
        gains: position and attitude gains.
        mass: the rigid-body mass the user believes in; default ``m_Q + m_L`` (lumped take-off
            weight).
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
        self.loop = QuadrotorPositionLoop(
            params, self.gains, params.m_total if mass is None else mass
        )
        self.motors = MotorLagInverse(params, self.gains.attitude.motor_tau_eff)

    def reset(self) -> None:
        """Clear the integral state and the motor model."""
        self.loop.reset()
        self.motors.reset()

    def applied(self, thrusts: np.ndarray) -> None:
        """Report the rotor commands actually sent after :meth:`compute` (when they differ from
        ``ControlOutput.thrusts``, e.g. a residual policy on top); only needed when the state
        carries no ``motor_thrusts``, for the motor-lag model."""
        self.motors.applied(thrusts)

    def compute(self, state: SlungState, ref: ReferencePoint, dt: float) -> ControlOutput:
        """Motor commands for the (true or estimated) ``state`` tracking ``ref``; ``dt`` is the
        control period [s] (integral)."""
        check_dt(dt)
        check_state(state)
        out = self.loop.compute(state, ref, dt, mode="quad")
        out.thrusts, _ = self.motors.command(out.thrusts, dt, getattr(state, "motor_thrusts", None))
        return out


def check_dt(dt: float) -> None:
    """ValueError unless ``dt`` is a finite control period > 0 [s]."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive control period, got {dt!r}")


__all__ = ["QuadrotorController", "QuadrotorPositionLoop", "allocate_checked", "check_dt"]
