"""SO(3) pieces shared by both controllers: commanded attitude from a thrust vector, its flatness
derivatives, the Lee (2010) attitude law, the motor-lag lead and the controller output record.

Lee, Leok, McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)", CDC 2010:

    e_R = 1/2 vee(R_c^T R - R^T R_c),   e_Omega = Omega - R^T R_c Omega_c
    M   = -k_R e_R - k_Omega e_Omega + Omega x J Omega - J (hat(Omega) R^T R_c Omega_c - R^T R_c Omega_c_dot)

with the gains normalised by J here (``M = J(-k_R e_R - k_Omega e_Omega) + ...``). The math is
compiled once in :mod:`slungenv.control.kernels`; the functions here are its array entry points
(numpy in, numpy out) for tests and callers outside the controllers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from slungenv.control import kernels as K
from slungenv.control.gains import AttitudeGains
from slungenv.geometry import E3
from slungenv.params import SystemParams


def _t3(v: np.ndarray) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _t9(R: np.ndarray) -> tuple[float, ...]:
    return tuple(np.asarray(R, dtype=float).reshape(9).tolist())


def _m(t: tuple[float, ...]) -> np.ndarray:
    return np.array(t).reshape(3, 3)


def heading(yaw: float) -> np.ndarray:
    """c1 = [cos yaw, sin yaw, 0]."""
    return np.array(K.heading(float(yaw)))


def heading_of(R: np.ndarray) -> float:
    """Heading psi of an attitude in the sense of the c1 construction (c1 parallel to b2 x e3)."""
    b2 = R[:, 1]
    return math.atan2(-float(b2[0]), float(b2[1]))


def limit_tilt(b3: np.ndarray, max_tilt: float) -> tuple[np.ndarray, bool]:
    """Rotate the unit vector b3 towards e3 so its angle from e3 is at most ``max_tilt`` [rad]."""
    v, tilted = K.limit_tilt(_t3(b3), float(max_tilt))
    return np.array(v), bool(tilted)


def rotation_from_b3(b3: np.ndarray, yaw: float) -> np.ndarray:
    """R_c = [b1c b2c b3c] with b2c = b3c x c1 / ||.||, b1c = b2c x b3c (MODEL.md, Lee 2010).

    When b3 is parallel to the heading c1 (a 90 deg tilt along it) the heading is undefined; the
    construction then uses the heading turned by 90 deg, which keeps R_c continuous enough for a
    case that the tilt limit excludes in normal operation.
    """
    return _m(K.rotation_from_b3(_t3(b3), float(yaw)))


def attitude_command(
    b3c: np.ndarray,
    R: np.ndarray,
    R_r: np.ndarray,
    Omega_r: np.ndarray,
    Omega_dot_r: np.ndarray,
    yaw_r: float,
    gains: AttitudeGains,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_c, Omega_c, Omega_c_dot) for the commanded thrust axis ``b3c``.

    ``R_r, Omega_r, Omega_dot_r, yaw_r`` are the reference's attitude, body rates and yaw (the
    flatness map's, built with the c1 construction at constant yaw).

    ``yaw_mode="track"``: R_c from b3c and the reference yaw; Omega_c, Omega_c_dot are the
    reference's world rates in the commanded frame (exact along the plan: pure feed-forward).

    ``yaw_mode="thrust"`` (default): the c1 construction at constant yaw makes the body spin
    about b3 whenever the thrust axis swings (Omega_z != 0), and with yaw authority ~7x below
    roll/pitch (reaction torque coefficient vs arm) the plan's yaw moment alone can exceed the
    rotor range. Here R_c turns the current attitude to b3c with its heading moved towards the
    plan's yaw by at most ``yaw_error_max_deg``, and the feed-forward is the reference's
    thrust-axis motion without twist: omega_c = b3 x b3_dot, omega_c_dot = b3 x b3_ddot (zero
    component along b3, so no yaw moment for J_x = J_y). The thrust direction, all that the
    payload and cable feel, is tracked exactly as in ``track``; yaw follows slowly.
    """
    Rc, w, wd = K.attitude_command(
        _t3(b3c),
        _t9(R),
        _t9(R_r),
        _t3(Omega_r),
        _t3(Omega_dot_r),
        float(yaw_r),
        gains.yaw_mode == "track",
        math.radians(gains.yaw_error_max_deg),
    )
    return _m(Rc), np.array(w), np.array(wd)


def attitude_from_thrust(
    F: np.ndarray, F_dot: np.ndarray, F_ddot: np.ndarray, yaw: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, Omega, Omega_dot) of the attitude that points b3 along F(t) at constant yaw.

    The flatness step from a thrust-vector trajectory to the attitude: b3 = F/||F|| and its two
    derivatives, b2 = b3 x c1 normalised, b1 = b2 x b3, then hat(Omega) = R^T R_dot and
    hat(Omega_dot) = R^T R_ddot - hat(Omega)^2. Needs ||F|| > 0 and F not parallel to c1.
    """
    status, R, Om, Omd, n = K.attitude_from_thrust(_t3(F), _t3(F_dot), _t3(F_ddot), float(yaw))
    if status == 1:
        raise ValueError(f"thrust vector has no direction: ||F|| = {n:.3g} N")
    if status == 2:
        raise ValueError("thrust vector parallel to the heading: yaw undefined")
    return _m(R), np.array(Om), np.array(Omd)


def so3_moment(
    J: np.ndarray,
    gains: AttitudeGains,
    R: np.ndarray,
    Omega: np.ndarray,
    R_c: np.ndarray,
    Omega_c: np.ndarray,
    Omega_c_dot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lee (2010) attitude tracking law; returns (M, e_R, e_Omega)."""
    M, e_R, e_W = K.so3_moment(
        _t9(J),
        _t3(gains.k_R),
        _t3(gains.k_Omega),
        _t9(R),
        _t3(Omega),
        _t9(R_c),
        _t3(Omega_c),
        _t3(Omega_c_dot),
    )
    return np.array(M), np.array(e_R), np.array(e_W)


class MotorLagInverse:
    """Speeds up first-order motors by commanding past the target (feedback on the motor state).

    A rotor thrust T follows its command u through T' = (u - T)/tau; held for one control period
    dt it moves T -> a T + (1 - a) u with a = exp(-dt/tau). Commanding
    ``u = T + kappa (u_target - T)`` with ``kappa = (1 - a_eff)/(1 - a)``,
    ``a_eff = exp(-dt/tau_eff)`` makes the motor behave like a lag of time constant
    ``tau_eff < tau`` (``tau_eff = 0`` is dead-beat: T reaches the target at the end of the
    period). All rotors share tau, so the lead is applied to the wrench [f, M] (linear in the
    thrusts) and the result allocated again with :func:`~slungenv.control.allocation.allocate`:
    when the lead does not fit the rotor limits, the allocation's priorities (yaw first, roll and
    pitch last) decide what gives, instead of a per-rotor clip. The motor state T is read from
    ``state.motor_thrusts`` when given (sensed or simulated), else predicted from the commands
    this object sent.

    The motor model lives in ``mem`` (``kernels.M_HAS_T`` ... ``M_A``); a controller passes a
    view of its own memory so its compiled step updates it in place.
    """

    def __init__(self, params: SystemParams, tau_eff: float, mem: np.ndarray | None = None) -> None:
        self.params = params
        self.tau, self.tau_eff = float(params.motor_tau), float(tau_eff)
        self._P = K.pack_params(params)
        self.mem = np.zeros(K.M_MOTOR_SIZE) if mem is None else mem
        self.reset()

    @property
    def active(self) -> bool:
        return self.tau > 0 and self.tau_eff < self.tau

    @property
    def effective_tau(self) -> float:
        """Time constant the motors respond with (tau_eff when active, else tau) [s]."""
        return self.tau_eff if self.active else self.tau

    def reset(self) -> None:
        """Forget the predicted motor state."""
        self.mem[:] = 0.0

    def command(
        self, u_target: np.ndarray, dt: float, measured: np.ndarray | None
    ) -> tuple[np.ndarray, bool]:
        """Rotor commands that bring the thrusts towards ``u_target`` (feasible rotor thrusts)
        with time constant tau_eff; and whether the lead was cut by the rotor limits."""
        ut = np.array(u_target, dtype=float).reshape(4)
        meas = ut if measured is None else np.array(measured, dtype=float).reshape(4)
        u = np.empty(4)
        status, cut = K.motor_lead(
            self._P, self.tau_eff, self.mem, ut, float(dt), measured is not None, meas, u
        )
        if status:
            raise ValueError(
                f"allocate needs finite f and M of shape (3,), got f={u[0]!r}, M={u[1:]!r}"
            )
        return u, bool(cut)

    def applied(self, u: np.ndarray) -> None:
        """Tell the motor model that ``u`` was sent instead of the last command (e.g. the expert
        plus an RL residual), so its prediction of the next motor state stays right."""
        m = self.mem
        if self.active and m[K.M_HAS_TNOW] != 0.0:
            a, u = m[K.M_A], np.asarray(u, dtype=float)
            m[K.M_T : K.M_T + 4] = a * m[K.M_TNOW : K.M_TNOW + 4] + (1.0 - a) * u
            m[K.M_HAS_T] = 1.0


def tilt_angle(R: np.ndarray) -> float:
    """Angle of the body z axis from vertical [rad]."""
    return float(math.acos(max(-1.0, min(1.0, float(R[2, 2])))))


@dataclass
class ControlOutput:
    """What a controller commands at one step, and why (diagnostics for logs and plots).

    Attributes:
        f, M: collective thrust [N] and body moment [N m] the motors are asked for (the
            allocated, saturated wrench).
        thrusts: the 4 motor thrust commands [N] (front-left, back-left, back-right, front-right).
        f_des, M_des: the wrench the control law asked for before motor saturation.
        F: desired thrust vector [N] (inertial).
        R_c, Omega_c, Omega_c_dot: commanded attitude, body rate and acceleration.
        e_x: position error of the tracked point (payload, or quadrotor in ``quad`` mode) [m].
        e_R: attitude error vector.
        p_c: commanded cable direction (``payload`` mode; None otherwise). e_p: cable error.
        saturated: True when the thrust, tilt, feedback or a motor limit was active.
        mode: ``"payload"`` (cable cascade), ``"quad"`` (quadrotor position loop: baseline or
            slack-cable fallback).
    """

    f: float
    M: np.ndarray
    thrusts: np.ndarray
    f_des: float
    M_des: np.ndarray
    F: np.ndarray
    R_c: np.ndarray
    Omega_c: np.ndarray
    Omega_c_dot: np.ndarray
    e_x: np.ndarray
    e_R: np.ndarray
    saturated: bool
    mode: str
    p_c: np.ndarray | None = None
    e_p: np.ndarray | None = None
    extra: dict[str, float] = field(default_factory=dict)

    def __getattr__(self, name: str) -> Any:
        # A record on a kernel's output array (output_record) makes its array fields on first
        # read: a control step reads two or three of the nine.
        d = self.__dict__
        sl = _OUT_VIEWS.get(name)
        if sl is None or "_out" not in d:
            raise AttributeError(name)
        v = d["_out"][sl[0] : sl[1]]
        d[name] = v.reshape(3, 3) if name == "R_c" else v
        return d[name]


_OUT_VIEWS = {
    "M": (K.O_M, K.O_M + 3),
    "thrusts": (K.O_U, K.O_U + 4),
    "M_des": (K.O_MDES, K.O_MDES + 3),
    "F": (K.O_FV, K.O_FV + 3),
    "R_c": (K.O_RC, K.O_RC + 9),
    "Omega_c": (K.O_OMC, K.O_OMC + 3),
    "Omega_c_dot": (K.O_OMDC, K.O_OMDC + 3),
    "e_x": (K.O_EX, K.O_EX + 3),
    "e_R": (K.O_ER, K.O_ER + 3),
}


def pack_state(state: Any) -> np.ndarray:
    """The kernels' state array (``kernels.S_*``) of a (true or estimated) state: ``x_L, v_L,
    p, p_dot, R, Omega`` and, when present, ``x_Q, v_Q, tension, motor_thrusts``."""
    x_L, v_L, p, p_dot, R, Om = state.x_L, state.v_L, state.p, state.p_dot, state.R, state.Omega
    x_Q = getattr(state, "x_Q", None)
    v_Q = getattr(state, "v_Q", None)
    u = getattr(state, "motor_thrusts", None)
    T = float(getattr(state, "tension", math.nan))
    S = np.empty(K.S_SIZE)
    # The compiled copy takes arrays (1-D, R 2-D); anything else goes through numpy below.
    if (
        type(x_L) is type(v_L) is type(p) is type(p_dot) is type(R) is type(Om) is np.ndarray
        and (x_Q is None or type(x_Q) is np.ndarray)
        and (v_Q is None or type(v_Q) is np.ndarray)
        and (u is None or type(u) is np.ndarray)
    ):
        try:
            if K.pack_state_into(S, x_L, v_L, p, p_dot, R, Om, x_Q, v_Q, T, u):
                return S
        except numba.core.errors.TypingError:  # another ndim
            pass
    # Any other array-likes (lists, other dtypes): converted, shapes checked by numpy.
    return np.concatenate(
        (
            np.reshape(np.asarray(x_L, dtype=float), 3),
            np.reshape(np.asarray(v_L, dtype=float), 3),
            np.reshape(np.asarray(p, dtype=float), 3),
            np.reshape(np.asarray(p_dot, dtype=float), 3),
            np.reshape(np.asarray(R, dtype=float), 9),
            np.reshape(np.asarray(Om, dtype=float), 3),
            _NAN3 if x_Q is None else np.reshape(np.asarray(x_Q, dtype=float), 3),
            _NAN3 if v_Q is None else np.reshape(np.asarray(v_Q, dtype=float), 3),
            (T,),
            _NAN4 if u is None else np.reshape(np.asarray(u, dtype=float), 4),
            (x_Q is not None, v_Q is not None, u is not None),
        ),
        dtype=float,
    )


_NAN3 = np.full(3, math.nan)
_NAN4 = np.full(4, math.nan)


def output_record(out: np.ndarray, mode: str, cascade: bool = True) -> ControlOutput:
    """ControlOutput on the kernels' output array (``kernels.O_*``); its array fields are views
    of ``out``, made when first read. ``cascade`` False: a command that did not come from the
    payload cascade (a policy's), without its ``p_c``, ``e_p`` and ``extra`` in either mode."""
    rec = object.__new__(ControlOutput)
    payload = cascade and mode == "payload"
    rec.__dict__.update(
        _out=out,
        f=float(out[K.O_F]),
        f_des=float(out[K.O_FDES]),
        saturated=bool(out[K.O_SAT]),
        mode=mode,
        p_c=out[K.O_PC : K.O_PC + 3] if payload else None,
        e_p=out[K.O_EP : K.O_EP + 3] if payload else None,
        extra={"norm_A": float(out[K.O_NA])} if payload else {},
    )
    return rec


def raise_status(status: int, state: object, out: np.ndarray) -> None:
    """The ValueError of a kernel's non-zero status."""
    if status == K.BAD_STATE:
        check_state(state)  # names the field
        raise ValueError("state is not finite")
    f, M = float(out[K.O_FDES]), out[K.O_MDES : K.O_MDES + 3].copy()
    raise ValueError(f"allocate needs finite f and M of shape (3,), got f={f!r}, M={M!r}")


def check_state(state: object) -> None:
    """ValueError naming the first non-finite field of a (possibly estimated) state."""
    for name in ("x_L", "v_L", "p", "p_dot", "R", "Omega", "x_Q", "v_Q"):
        v = getattr(state, name, None)
        if v is None:
            continue
        a = np.asarray(v, dtype=float)
        if not np.isfinite(a).all():  # the method: np.all's dispatch costs more than the test
            raise ValueError(f"state {name} is not finite: {a.tolist()}")


__all__ = [
    "ControlOutput",
    "MotorLagInverse",
    "attitude_command",
    "attitude_from_thrust",
    "check_state",
    "heading",
    "limit_tilt",
    "rotation_from_b3",
    "so3_moment",
    "tilt_angle",
    "E3",
]
