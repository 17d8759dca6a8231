"""SO(3) pieces shared by both controllers: commanded attitude from a thrust vector, its flatness
derivatives, the Lee (2010) attitude law, and the controller output record.

Lee, Leok, McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)", CDC 2010:

    e_R = 1/2 vee(R_c^T R - R^T R_c),   e_Omega = Omega - R^T R_c Omega_c
    M   = -k_R e_R - k_Omega e_Omega + Omega x J Omega - J (hat(Omega) R^T R_c Omega_c - R^T R_c Omega_c_dot)

with the gains normalised by J here (``M = J(-k_R e_R - k_Omega e_Omega) + ...``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from slungenv.control.gains import AttitudeGains
from slungenv.geometry import E3, cross3, hat, norm3, vee
from slungenv.params import SystemParams

_EPS_F = 1e-6  # N: a thrust vector this small has no direction


def heading(yaw: float) -> np.ndarray:
    """c1 = [cos yaw, sin yaw, 0]."""
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


def limit_tilt(b3: np.ndarray, max_tilt: float) -> tuple[np.ndarray, bool]:
    """Rotate the unit vector b3 towards e3 so its angle from e3 is at most ``max_tilt`` [rad]."""
    c = float(b3[2])
    if c >= math.cos(max_tilt):
        return b3, False
    h = b3[:2]
    nh = norm3(h)
    d = np.array([1.0, 0.0]) if nh < 1e-12 else h / nh
    return np.array(
        [math.sin(max_tilt) * d[0], math.sin(max_tilt) * d[1], math.cos(max_tilt)]
    ), True


def rotation_from_b3(b3: np.ndarray, yaw: float) -> np.ndarray:
    """R_c = [b1c b2c b3c] with b2c = b3c x c1 / ||.||, b1c = b2c x b3c (MODEL.md, Lee 2010).

    When b3 is parallel to the heading c1 (a 90 deg tilt along it) the heading is undefined; the
    construction then uses the heading turned by 90 deg, which keeps R_c continuous enough for a
    case that the tilt limit excludes in normal operation.
    """
    c1 = heading(yaw)
    b2 = cross3(b3, c1)
    n = norm3(b2)
    if n < 1e-9:
        b2 = cross3(b3, heading(yaw + math.pi / 2))
        n = norm3(b2)
    b2 = b2 / n
    b1 = cross3(b2, b3)
    return np.column_stack([b1, b2, b3])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def heading_of(R: np.ndarray) -> float:
    """Heading psi of an attitude in the sense of the c1 construction (c1 parallel to b2 x e3)."""
    b2 = R[:, 1]
    return math.atan2(-float(b2[0]), float(b2[1]))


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
    if gains.yaw_mode == "track":
        R_c = rotation_from_b3(b3c, yaw_r)
        Rrel = R_c.T @ R_r
        return R_c, Rrel @ Omega_r, Rrel @ Omega_dot_r
    psi = heading_of(R)
    d = _wrap(yaw_r - psi)
    lim = math.radians(gains.yaw_error_max_deg)
    R_c = rotation_from_b3(b3c, psi + max(-lim, min(lim, d)))
    b3r = R_r[:, 2]
    w = R_r @ Omega_r
    w_perp = w - float(w @ b3r) * b3r
    b3dd = R_r @ (cross3(Omega_r, cross3(Omega_r, E3)) + cross3(Omega_dot_r, E3))
    return R_c, R_c.T @ w_perp, R_c.T @ cross3(b3r, b3dd)


def attitude_from_thrust(
    F: np.ndarray, F_dot: np.ndarray, F_ddot: np.ndarray, yaw: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R, Omega, Omega_dot) of the attitude that points b3 along F(t) at constant yaw.

    The flatness step from a thrust-vector trajectory to the attitude: b3 = F/||F|| and its two
    derivatives, b2 = b3 x c1 normalised, b1 = b2 x b3, then hat(Omega) = R^T R_dot and
    hat(Omega_dot) = R^T R_ddot - hat(Omega)^2. Needs ||F|| > 0 and F not parallel to c1.
    """
    F, Fd, Fdd = (np.asarray(v, dtype=float) for v in (F, F_dot, F_ddot))
    n = norm3(F)
    if not n > _EPS_F:
        raise ValueError(f"thrust vector has no direction: ||F|| = {n:.3g} N")
    b3 = F / n
    nd = float(b3 @ Fd)
    b3d = (Fd - nd * b3) / n
    ndd = float(b3d @ Fd + b3 @ Fdd)
    b3dd = (Fdd - ndd * b3 - 2 * nd * b3d) / n
    c1 = heading(yaw)
    w, wd, wdd = cross3(b3, c1), cross3(b3d, c1), cross3(b3dd, c1)
    m = norm3(w)
    if not m > 1e-9:
        raise ValueError("thrust vector parallel to the heading: yaw undefined")
    b2 = w / m
    md = float(b2 @ wd)
    b2d = (wd - md * b2) / m
    mdd = float(b2d @ wd + b2 @ wdd)
    b2dd = (wdd - mdd * b2 - 2 * md * b2d) / m
    b1 = cross3(b2, b3)
    b1d = cross3(b2d, b3) + cross3(b2, b3d)
    b1dd = cross3(b2dd, b3) + 2 * cross3(b2d, b3d) + cross3(b2, b3dd)
    R = np.column_stack([b1, b2, b3])
    Rd = np.column_stack([b1d, b2d, b3d])
    Rdd = np.column_stack([b1dd, b2dd, b3dd])
    Om = vee(R.T @ Rd)
    Omd = vee(R.T @ Rdd - hat(Om) @ hat(Om))
    return R, Om, Omd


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
    k_R = np.asarray(gains.k_R)
    k_W = np.asarray(gains.k_Omega)
    RtRc = R.T @ R_c
    e_R = 0.5 * vee(R_c.T @ R - R.T @ R_c)
    w_c = RtRc @ Omega_c
    e_W = Omega - w_c
    M = (
        J @ (-k_R * e_R - k_W * e_W)
        + cross3(Omega, J @ Omega)
        - J @ (cross3(Omega, w_c) - RtRc @ Omega_c_dot)
    )
    return M, e_R, e_W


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
    """

    def __init__(self, params: SystemParams, tau_eff: float) -> None:
        self.params = params
        self.tau, self.tau_eff = float(params.motor_tau), float(tau_eff)
        self._A = params.allocation_matrix
        self._Ainv = np.linalg.inv(self._A)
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
        self._T: np.ndarray | None = None
        self._T_now: np.ndarray | None = None
        self._a = 0.0

    def command(
        self, u_target: np.ndarray, dt: float, measured: np.ndarray | None
    ) -> tuple[np.ndarray, bool]:
        """Rotor commands that bring the thrusts towards ``u_target`` (feasible rotor thrusts)
        with time constant tau_eff; and whether the lead was cut by the rotor limits."""
        from slungenv.control.allocation import allocate

        u_target = np.asarray(u_target, dtype=float)
        if not self.active:
            self._T = u_target.copy()
            return u_target.copy(), False
        a = math.exp(-dt / self.tau)
        T = measured if measured is not None else self._T
        T = u_target if T is None else np.asarray(T, dtype=float)  # first call: assume on target
        kappa = (
            (1.0 - math.exp(-dt / self.tau_eff)) / (1.0 - a)
            if self.tau_eff > 0
            else 1.0 / (1.0 - a)
        )
        W_T = self._A @ T
        W = W_T + kappa * (self._A @ u_target - W_T)
        u = allocate(self.params, float(W[0]), W[1:], self._Ainv)
        cut = bool(np.abs(self._A @ u - W).max() > 1e-6)
        self._T_now, self._a = T, a
        self._T = a * T + (1.0 - a) * u  # the motor state at the next control step
        return u, cut

    def applied(self, u: np.ndarray) -> None:
        """Tell the motor model that ``u`` was sent instead of the last command (e.g. the expert
        plus an RL residual), so its prediction of the next motor state stays right."""
        if self.active and getattr(self, "_T_now", None) is not None:
            self._T = self._a * self._T_now + (1.0 - self._a) * np.asarray(u, dtype=float)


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
    "attitude_from_thrust",
    "check_state",
    "heading",
    "limit_tilt",
    "rotation_from_b3",
    "so3_moment",
    "tilt_angle",
    "E3",
]
