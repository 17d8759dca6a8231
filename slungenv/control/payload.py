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

The law runs as one compiled step, :func:`slungenv.control.kernels.payload_compute`, on the
packed state, reference, parameters, gains and controller memory.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slungenv.control import kernels as K
from slungenv.control.attitude import (
    ControlOutput,
    MotorLagInverse,
    output_record,
    pack_state,
    raise_status,
)
from slungenv.control.gains import PayloadGains, payload_gains_array
from slungenv.control.quadrotor import QuadrotorPositionLoop, check_dt
from slungenv.control.reference import ReferencePoint, reference_data, reference_for_model
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState


class PayloadController:
    """The geometric payload cascade (module docstring). One instance per flight; not thread-safe.

    Args:
        params: the vehicle (masses, cable length, inertia, motor limits and lag).
        gains: :class:`PayloadGains`; defaults tuned for the default vehicle.

    ``compute(state, ref, dt)`` reads from ``state`` only ``x_L, v_L, p, p_dot, R, Omega`` and,
    when present, ``x_Q, v_Q, tension, taut, motor_thrusts``: a state estimate works as well as
    the truth.

    One compiled step (:func:`slungenv.control.kernels.payload_compute`) per call. Its state
    is ``mem`` (``kernels.M_PAYLOAD_SIZE``): the cascade's integral, saturation flag and last
    attitude command, the fallback loop's, the motor model, the slack hysteresis, the last
    collective thrust and the last plan moment (for the feed-forward lead).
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
        self._P = K.pack_params(params)
        self._G = payload_gains_array(self.gains)
        self.mem = np.zeros(K.M_PAYLOAD_SIZE)
        self.fallback = QuadrotorPositionLoop(
            params, self.gains.fallback, params.m_total, self.mem[K.M_FB : K.M_MOT]
        )
        self.motors = MotorLagInverse(
            params,
            self.gains.attitude.motor_tau_eff,
            self.mem[K.M_MOT : K.M_MOT + K.M_MOTOR_SIZE],
        )
        self.reset()

    @property
    def integral(self) -> np.ndarray:
        """The payload position error integral [m s] (a view of the controller's memory)."""
        return self.mem[K.M_INT : K.M_INT + 3]

    def reset(self) -> None:
        """Clear the integral, the saturation and slack memory and the lead filter."""
        self.mem[:] = 0.0

    def kernel_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The arrays :func:`~slungenv.control.kernels.payload_compute` runs on: the packed
        model, the gains and the controller's memory (updated in place by each call), for a
        compiled loop that calls the kernel itself (:mod:`slungenv.world.expert`)."""
        return self._P, self._G, self.mem

    def applied(self, thrusts: np.ndarray) -> None:
        """Report the rotor commands actually sent after :meth:`compute` (when they differ from
        ``ControlOutput.thrusts``, e.g. a residual policy on top); only needed when the state
        carries no ``motor_thrusts``, for the motor-lag model."""
        self.motors.applied(thrusts)

    def compute(self, state: SlungState, ref: ReferencePoint, dt: float) -> ControlOutput:
        """Motor commands for ``state`` (true or estimated) tracking ``ref``; ``dt`` is the
        control period [s] (integral, hysteresis, lead filter)."""
        check_dt(dt)
        out = np.empty(K.O_SIZE)
        S = pack_state(state)
        status = K.payload_compute(
            S, reference_data(ref), self._P, self._G, self.mem, float(dt), out
        )
        if status:
            raise_status(status, state, out)
        return output_record(out, "payload" if out[K.O_MODE] else "quad")


class AdaptivePayloadController(PayloadController):
    """The payload cascade on the identified payload mass and cable length: the adaptive expert.

    Before each step it reads ``identifier.m_L`` and ``identifier.l`` (a
    :class:`~slungenv.estimation.identification.PayloadIdentifier`, fed by the flight's state
    source) and flies the cascade with them: the lumped mass ``m_Q + m_L`` of the payload loop
    and of the slack fallback, ``m_Q l`` of the cable loop, and the plan's force-level
    feed-forward (``F`` and its two derivatives, the collective, ``x_Q`` and its derivatives)
    recomputed for that model (:func:`~slungenv.control.reference.reference_for_model`). At the
    nominal values it is the :class:`PayloadController` exactly (same kernel, same arrays).

    The plan's attitude-level feed-forward (``R``, ``Omega``, ``Omega_dot`` and the moment
    ``M`` whose rate the motor lead adds) is kept: the plan is time-scaled for the *nominal*
    vehicle, and the identified model's moment lead drives a rotor to its limit at that plan's
    feasibility edge (16 mismatch draws on ground truth, ``waypoints`` seeds 500-515: full
    feed-forward 15 of 16 successes, mean RMSE 1.82 cm; force level 16 of 16, 0.24 cm; the
    cascade's masses alone 16 of 16, 0.24 cm; the nominal expert 2 of 16, 9.95 cm).

    Args:
        params: the nominal vehicle (what the vehicle is told; ``m_Q``, inertia and motors are
            taken as known).
        gains: :class:`PayloadGains`.
        identifier: the estimates to fly on (anything with ``m_L`` and ``l`` attributes);
            ``None``: a new identifier of ``params``, which the flight's source must then feed.
    """

    name = "adaptive"

    def __init__(
        self,
        params: SystemParams = DEFAULT_PARAMS,
        gains: PayloadGains | None = None,
        identifier: Any = None,
    ) -> None:
        super().__init__(params, gains)
        if identifier is None:
            from slungenv.estimation.identification import PayloadIdentifier

            identifier = PayloadIdentifier(params)
        for attr in ("m_L", "l"):
            if not hasattr(identifier, attr):
                raise TypeError(f"identifier must have an {attr!r} attribute, got {identifier!r}")
        self.identifier = identifier
        self._P_nominal = self._P

    def compute(self, state: SlungState, ref: ReferencePoint, dt: float) -> ControlOutput:
        nom = self.params
        m_L, l = float(self.identifier.m_L), float(self.identifier.l)
        if m_L == nom.m_L and l == nom.l:
            self._P = self._P_nominal
        else:
            P = self._P_nominal.copy()
            P[K.P_ML], P[K.P_MT], P[K.P_L] = m_L, nom.m_Q + m_L, l
            self._P = P
            ref = reference_for_model(ref, nom, m_L, l, attitude=False)
        return super().compute(state, ref, dt)


__all__ = ["AdaptivePayloadController", "PayloadController"]
