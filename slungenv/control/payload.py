"""Geometric payload controller: payload position PID -> cable direction PD on S^2 -> SO(3).

The cascade of MODEL.md (Sreenath, Lee, Kumar 2013; Tang, Wuest, Kumar 2018), with the gains
normalised as in :mod:`slungenv.control.gains`:

    A0   = (m_Q + m_L)(-k_x e_x - k_v e_v - k_i int e_x + a_L,ref + g e3),   p_c = -A0 / ||A0||
    A    = A0 + m_Q l |p_dot|^2 p
    e_p  = p x (p x p_c),   e_pd = p_dot - w_c x p,   w_c = p_c x p_c_dot,   dw_c = p_c x p_c_ddot
    F    = (A . p) p + m_Q l (k_p e_p + k_pd e_pd) - m_Q l (p . w_c)(p x p_dot) - m_Q l dw_c x p
    f    = F . R e3,   R_c from b3c = F / ||F||,   M from the Lee SO(3) law.

Why it works (each claim is a test on the analytic model, ``tests/test_control.py``): the
payload only feels gravity and tension, (m_Q + m_L)(a_L + g e3) = (p . F - m_Q l |p_dot|^2) p,
so with p = p_c the payload error obeys exactly e'' + k_v e' + k_x e + k_i int e = 0; the cable
obeys m_Q l p_ddot_perp = -F_perp, so the P term pulls p towards p_c, the D term damps the
swing, and the last two terms make p_ddot = p_c_ddot when p = p_c.

Design decisions (measured on MuJoCo, 100 Hz, motor lag on):

- Direction from A0, not A. MODEL.md puts the centripetal term m_Q l |p_dot|^2 p into A before
  normalising; that term is along p, so during a large transient (|p_dot| of several rad/s) it
  swings p_c far from the commanded specific force, in the 60 deg hover recovery even above
  the horizontal. Taking the direction from A0 and the term only in the normal force (A . p) p
  is identical when p = p_c (the equilibrium and the feed-forward are unchanged).
- Rates of the command. p_c depends on the tracking error, so its exact rates need derivatives
  of A. ``pc_correction=False`` (default): w_c, dw_c are the plan's (p_ref x p_ref_dot,
  p_ref x p_ref_ddot) projected onto T_{p_c} S^2, exact at zero error (MODEL.md's choice).
  ``pc_correction=True`` adds the first-order rate of -A0/||A0|| from the error rates; it is
  exact to first order but feeds k_pd k_v back into the cable loop (effective stiffness
  k_p + k_pd k_v), and on the linearised planar model (payload, cable, pitch, motor lag, 100 Hz
  hold) the best reachable decay rate drops from 4.6 to 2.7 1/s, so it is off by default.
- Large errors. The P part of the cable loop is capped so it asks for at most
  ``cable_rate_max`` of swing rate, then the total at ``p_acc_max`` (nested saturation keeps the
  damping); the payload feedback is capped at ``a_fb_max``; the integral runs only within
  ``i_zone`` and freezes while any limit is active.
- Attitude. ``AttitudeGains.yaw_mode="thrust"`` (default) tracks the thrust axis exactly and
  steers yaw slowly (see :func:`~slungenv.control.attitude.attitude_command`): the constant-yaw
  construction of the plan asks for yaw moments beyond the rotors at the feasibility limits,
  with full SO(3) tracking 14 of the 20 seeded waypoint flights failed (4 crashed); ``"track"`` gives
  the exact flatness (f, M) at zero error.
- Motor lag. :class:`~slungenv.control.attitude.MotorLagInverse` drives the 20 ms motors to act
  like 5 ms ones (feedback on the measured or predicted motor state), which is what allows a
  31 rad/s attitude loop at 100 Hz; the feed-forward wrench is further led by ``lag_comp``
  (tau_eff + dt/2) (f_dot from the plan, M_dot by differencing the plan's M over steps).

Singular and degenerate cases, handled explicitly:

- ||A0|| -> 0 (commanded free fall of the payload): the commanded specific force keeps
  a_z + g >= min_lift g; if ||A0|| still vanishes, p_c falls back to the plan's p.
- Slack cable (quadrotor-payload distance < l - slack_margin; without x_Q, the given or the
  taut model's tension <= tension_min): a quadrotor-position loop tracks the plan's x_Q with
  the lumped mass until the cable has been taut for ``taut_hold`` s.
- ||F|| -> 0: the last attitude command is held. Thrust, tilt and rotor limits: the wrench is
  allocated with :func:`slungenv.control.allocation.allocate` (yaw gives first).
"""

from __future__ import annotations

import math

import numpy as np

from slungenv.control.allocation import allocation_inverse
from slungenv.control.attitude import (
    ControlOutput,
    MotorLagInverse,
    attitude_command,
    check_state,
    limit_tilt,
    so3_moment,
)
from slungenv.control.gains import PayloadGains, position_feedback
from slungenv.control.quadrotor import QuadrotorPositionLoop, allocate_checked, check_dt
from slungenv.control.reference import ReferencePoint
from slungenv.geometry import E3, cross3, norm3
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState


def _perp(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v - float(p @ v) * p


class PayloadController:
    """The geometric payload cascade (module docstring). One instance per flight; not thread-safe.

    Args:
        params: the vehicle (masses, cable length, inertia, motor limits and lag).
        gains: :class:`PayloadGains`; defaults tuned for the default vehicle.

    ``compute(state, ref, dt)`` reads from ``state`` only ``x_L, v_L, p, p_dot, R, Omega`` and,
    when present, ``x_Q, v_Q, tension, taut, motor_thrusts``: a state estimate works as well as
    the truth.
    """

    name = "payload"

    def __init__(
        self, params: SystemParams = DEFAULT_PARAMS, gains: PayloadGains | None = None
    ) -> None:
        if not isinstance(params, SystemParams):
            raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
        self.params = params
        self.gains = PayloadGains() if gains is None else gains
        if not isinstance(self.gains, PayloadGains):
            raise TypeError(f"gains must be PayloadGains, got {type(self.gains).__name__}")
        self._Ainv = allocation_inverse(params)
        self._max_tilt = math.radians(self.gains.max_tilt_deg)
        self.fallback = QuadrotorPositionLoop(params, self.gains.fallback, params.m_total)
        self.motors = MotorLagInverse(params, self.gains.attitude.motor_tau_eff)
        self.reset()

    def reset(self) -> None:
        """Clear the integral, the saturation and slack memory and the lead filter."""
        self.integral = np.zeros(3)
        self._saturated = False
        self._slack = False
        self._taut_time = 0.0
        self._last_f: float | None = None
        self._prev_ref: tuple[float, np.ndarray] | None = None
        self._R_c_prev: np.ndarray | None = None
        self.fallback.reset()
        self.motors.reset()

    def applied(self, thrusts: np.ndarray) -> None:
        """Report the rotor commands actually sent after :meth:`compute` (when they differ from
        ``ControlOutput.thrusts``, e.g. a residual policy on top); only needed when the state
        carries no ``motor_thrusts``, for the motor-lag model."""
        self.motors.applied(thrusts)

    # ------------------------------------------------------------------ cable state
    def _thrust_estimate(self, state: SlungState, ref: ReferencePoint) -> float:
        u = getattr(state, "motor_thrusts", None)
        if u is not None and np.all(np.isfinite(u)):
            return float(np.sum(u))
        return ref.f if self._last_f is None else self._last_f

    def _is_slack(self, state: SlungState, f_est: float) -> bool:
        """Slack when the quadrotor-payload distance is short of l (geometry is authoritative: a
        zero tension reading at full length is a cable just going taut); without x_Q, when the
        tension (given, or the taut model's at the current thrust) is <= tension_min."""
        p, g = self.params, self.gains
        if state.x_Q is not None:
            return norm3(state.x_L - state.x_Q) < p.l - g.slack_margin
        T = float(getattr(state, "tension", float("nan")))
        if not math.isfinite(T):
            F = f_est * state.R[:, 2]
            T = (
                p.m_L
                / p.m_total
                * (p.m_Q * p.l * float(state.p_dot @ state.p_dot) - float(state.p @ F))
            )
        return T <= g.tension_min

    # ------------------------------------------------------------------ main law
    def compute(self, state: SlungState, ref: ReferencePoint, dt: float) -> ControlOutput:
        """Motor commands for ``state`` (true or estimated) tracking ``ref``; ``dt`` is the
        control period [s] (integral, hysteresis, lead filter)."""
        check_dt(dt)
        check_state(state)
        f_est = self._thrust_estimate(state, ref)
        if self._is_slack(state, f_est):
            self._slack, self._taut_time = True, 0.0
        elif self._slack:
            self._taut_time += dt
            if self._taut_time >= self.gains.taut_hold:
                self._slack = False
        if self._slack:
            out = self.fallback.compute(state, ref, dt, mode="quad")
            self._last_f = out.f
            self._prev_ref = (ref.t, ref.M.copy())
        else:
            out = self._payload_law(state, ref, dt, f_est)
        out.thrusts, _ = self.motors.command(out.thrusts, dt, getattr(state, "motor_thrusts", None))
        return out

    def _payload_law(
        self, state: SlungState, ref: ReferencePoint, dt: float, f_est: float
    ) -> ControlOutput:
        P, g = self.params, self.gains
        mQ, mT, l, grav = P.m_Q, P.m_total, P.l, P.g
        mQl = mQ * l
        x_L, v_L, p, pd, R, Om = state.x_L, state.v_L, state.p, state.p_dot, state.R, state.Omega
        pd = _perp(p, pd)
        pd2 = float(pd @ pd)

        # Payload position PID -> A.
        e_x = x_L - ref.x_L
        e_v = v_L - ref.v_L
        a_fb, sat = position_feedback(
            np.asarray(g.k_x),
            np.asarray(g.k_v),
            np.asarray(g.k_i),
            g.i_limit,
            g.i_zone,
            g.a_fb_max,
            e_x,
            e_v,
            self.integral,
            dt,
            self._saturated,
        )
        a_c = a_fb + ref.a_L
        lift_min = (g.min_lift - 1.0) * grav
        if a_c[2] < lift_min:  # keep pulling up on the cable
            a_c[2] = lift_min
            sat = True
        # Direction from the commanded specific force alone; the cable-rate (centripetal) term
        # is along p and only enters the normal force (identical to MODEL.md when p = p_c).
        A0 = mT * (a_c + grav * E3)
        A = A0 + mQl * pd2 * p
        nA = norm3(A0)

        # Cable command and its rates.
        w_ref = cross3(ref.p, ref.p_dot)
        dw_ref = cross3(ref.p, ref.p_ddot)
        if nA < 1e-6 * mT * grav:
            p_c = ref.p.copy()
            w_c, dw_c = w_ref, dw_ref
            sat = True
        else:
            p_c = -A0 / nA
            if g.pc_correction and not sat:
                # First-order rate of p_c = -A0/|A0|: A0_dot from the payload error rates and the
                # reference jerk, with the payload acceleration the taut model gives for the
                # *commanded* normal force (A . p) p (feeding the measured attitude back here
                # would close a fast positive loop around the attitude controller).
                a_L_est = float(A0 @ p) * p / mT - grav * E3
                e_a = a_L_est - ref.a_L
                A0_dot = mT * (
                    -np.asarray(g.k_x) * e_v
                    - np.asarray(g.k_v) * e_a
                    - np.asarray(g.k_i) * e_x
                    + ref.j_L
                )
                pc_dot = -_perp(p_c, A0_dot) / nA
                w_c = cross3(p_c, pc_dot)
            else:
                w_c = _perp(p_c, w_ref)
            dw_c = _perp(p_c, dw_ref)

        e_p = cross3(p, cross3(p, p_c))
        e_pd = pd - cross3(w_c, p)
        # Nested saturation: the P part is capped so it never asks the cable to swing faster
        # than cable_rate_max (a saturated PD sum would lose its damping), then the total.
        u_p = g.k_p * e_p
        n_p = norm3(u_p)
        if n_p > g.k_pd * g.cable_rate_max:
            u_p *= g.k_pd * g.cable_rate_max / n_p
            sat = True
        pd_acc = u_p + g.k_pd * e_pd
        n_pd = norm3(pd_acc)
        if n_pd > g.p_acc_max:  # large cable errors: bounded swing-back effort
            pd_acc *= g.p_acc_max / n_pd
            sat = True
        F = (
            float(A @ p) * p
            + mQl * pd_acc
            - mQl * float(p @ w_c) * cross3(p, pd)
            - mQl * cross3(dw_c, p)
        )

        # Attitude command.
        nF = norm3(F)
        if nF < 1e-6:  # no thrust direction: hold the last attitude command
            R_c = R.copy() if self._R_c_prev is None else self._R_c_prev
            Om_c, Omd_c = np.zeros(3), np.zeros(3)
            sat = True
        else:
            b3c, tilted = limit_tilt(F / nF, self._max_tilt)
            sat |= tilted
            R_c, Om_c, Omd_c = attitude_command(
                b3c, R, ref.R, ref.Omega, ref.Omega_dot, ref.yaw, g.attitude
            )
        self._R_c_prev = R_c
        f_des = float(F @ R[:, 2])
        M_des, e_R, _ = so3_moment(P.J, g.attitude, R, Om, R_c, Om_c, Omd_c)

        # Lead the feed-forward by the motor lag.
        if g.lag_comp > 0:
            lead = g.lag_comp * (self.motors.effective_tau + 0.5 * dt)
            nFr = norm3(ref.F)
            f_dot_ff = float(ref.F @ ref.F_dot) / nFr if nFr > 0 else 0.0
            M_dot_ff = np.zeros(3)
            if self._prev_ref is not None:
                t0, M0 = self._prev_ref
                h = ref.t - t0
                if 0 < h <= 3 * dt + 1e-12:
                    M_dot_ff = (ref.M - M0) / h
            f_des += lead * f_dot_ff
            M_des = M_des + lead * M_dot_ff
        self._prev_ref = (ref.t, ref.M.copy())

        f_out, M_out, msat, u = allocate_checked(P, self._Ainv, f_des, M_des)
        self._saturated = sat or msat
        self._last_f = f_out
        return ControlOutput(
            f=f_out,
            M=M_out,
            thrusts=u,
            f_des=f_des,
            M_des=M_des,
            F=F,
            R_c=R_c,
            Omega_c=Om_c,
            Omega_c_dot=Omd_c,
            e_x=e_x,
            e_R=e_R,
            saturated=self._saturated,
            mode="payload",
            p_c=p_c,
            e_p=e_p,
            extra={"norm_A": nA},
        )


__all__ = ["PayloadController"]
