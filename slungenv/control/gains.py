"""Controller gains: frozen, validated dataclasses with defaults tuned for the default vehicle.

Every gain is *normalised* by the inertia it acts on, so it reads as a frequency squared (or a
frequency) and transfers across vehicles to first order:

- payload position:  A = (m_Q + m_L)(-k_x e_x - k_v e_v - k_i int e_x + a_des + g e3) + ...
  (the form of MODEL.md: k_x [1/s^2], k_v [1/s], k_i [1/s^3]);
- cable direction:   F_perp = m_Q l (k_p e_p + k_pd e_pdot) + ...  (MODEL.md's k_p = m_Q l k_p here);
- attitude:          M = J (-k_R e_R - k_Omega e_Omega) + ...       (Lee 2010's k_R = J k_R here).

So with the loop closed each level behaves like ``e'' + k_d e' + k e = 0``: natural frequency
``sqrt(k)``, damping ratio ``k_d / (2 sqrt(k))``. Defaults (default vehicle, 100 Hz control,
20 ms motor lag driven to act as 5 ms): attitude 31 rad/s (zeta 0.7), cable 8.9 rad/s
(zeta 0.64), payload 2 rad/s horizontally (through the cable swing, zeta 0.8) and 4 rad/s
vertically (through the thrust directly). They were placed by maximising the slowest decay rate
of the linearised planar closed loop (payload, cable angle, pitch, motor state, zero-order hold;
damping ratio >= 0.45 on every mode: 4.6 1/s), then checked on the MuJoCo flights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np


def _check(obj: Any, positive: tuple[str, ...], nonneg: tuple[str, ...] = ()) -> None:
    """ValueError naming the first gain that is NaN/inf, non-positive (or negative where allowed)."""
    for name in positive + nonneg:
        v = np.asarray(getattr(obj, name), dtype=float)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"gain {name} must be finite, got {getattr(obj, name)!r}")
        if name in positive and not np.all(v > 0):
            raise ValueError(f"gain {name} must be > 0, got {getattr(obj, name)!r}")
        if name in nonneg and not np.all(v >= 0):
            raise ValueError(f"gain {name} must be >= 0, got {getattr(obj, name)!r}")


def _vec3(obj: Any, name: str) -> None:
    v = getattr(obj, name)
    try:
        a = np.broadcast_to(np.asarray(v, dtype=float), (3,))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"gain {name} must be a number or 3 numbers, got {v!r}") from exc
    object.__setattr__(obj, name, tuple(float(x) for x in a))


@dataclass(frozen=True)
class AttitudeGains:
    """SO(3) attitude loop (Lee, Leok, McClamroch 2010), normalised by the inertia J.

    Attributes:
        k_R: attitude stiffness per body axis [1/s^2] (a number applies to all three).
        k_Omega: angular-rate damping per body axis [1/s].
        motor_tau_eff: time constant the motors are driven to behave with [s]
            (:class:`~slungenv.control.attitude.MotorLagInverse`); a value >= the vehicle's
            ``motor_tau`` switches the compensation off, 0 is dead-beat.
        yaw_mode: ``"thrust"`` (default: track the thrust axis exactly, steer the heading to
            the plan's yaw with at most ``yaw_error_max_deg`` of error) or ``"track"`` (full
            SO(3) tracking of the plan's attitude); see
            :func:`~slungenv.control.attitude.attitude_command`.
        yaw_error_max_deg: largest heading error the ``"thrust"`` mode commands [deg].
    """

    k_R: Any = (950.0, 950.0, 100.0)
    k_Omega: Any = (43.0, 43.0, 14.0)
    motor_tau_eff: float = 0.005
    yaw_mode: str = "thrust"
    yaw_error_max_deg: float = 3.0

    def __post_init__(self) -> None:
        _vec3(self, "k_R")
        _vec3(self, "k_Omega")
        _check(self, ("k_R", "k_Omega", "yaw_error_max_deg"), ("motor_tau_eff",))
        if self.yaw_mode not in ("thrust", "track"):
            raise ValueError(f"yaw_mode must be 'thrust' or 'track', got {self.yaw_mode!r}")


@dataclass(frozen=True)
class QuadrotorGains:
    """Quadrotor position loop of the payload-unaware baseline (and the slack-cable fallback).

    Attributes:
        k_x, k_v, k_i: position stiffness [1/s^2], damping [1/s], integral [1/s^3] per world
            axis (x, y, z; a number applies to all; k_i = 0 disables the integral); the force is
            m (-k_x e - k_v e_v - k_i int e + a + g e3).
        i_limit: largest integral acceleration k_i |int e| per axis [m/s^2] (anti-windup clamp).
        i_zone: the integral only runs while the position error is below this [m] (no windup
            during large transients).
        a_fb_max: largest feedback acceleration norm [m/s^2], so a far target does not command
            a flip.
        max_tilt_deg: largest commanded tilt of the thrust axis from vertical [deg].
        attitude: the inner SO(3) loop.
    """

    k_x: Any = 9.0
    k_v: Any = 5.0
    k_i: Any = 2.0
    i_limit: float = 1.5
    i_zone: float = 0.2
    a_fb_max: float = 12.0
    max_tilt_deg: float = 70.0
    attitude: AttitudeGains = AttitudeGains()

    def __post_init__(self) -> None:
        for name in ("k_x", "k_v", "k_i"):
            _vec3(self, name)
        _check(self, ("k_x", "k_v", "i_limit", "i_zone", "a_fb_max", "max_tilt_deg"), ("k_i",))
        if not self.max_tilt_deg < 90:
            raise ValueError(f"gain max_tilt_deg must be < 90, got {self.max_tilt_deg!r}")
        if not isinstance(self.attitude, AttitudeGains):
            raise TypeError(f"attitude must be AttitudeGains, got {type(self.attitude).__name__}")


@dataclass(frozen=True)
class PayloadGains:
    """Gains of the payload cascade (MODEL.md, Controller), normalised as in the module docstring.

    Attributes:
        k_x, k_v, k_i: payload position stiffness [1/s^2], damping [1/s], integral [1/s^3] per
            world axis (x, y, z; a number applies to all; k_i = 0 disables the integral). The
            vertical axis acts through the thrust directly, the horizontal ones through the
            cable swing, so the vertical gains can be higher.
        i_limit: largest integral acceleration k_i |int e_x| per axis [m/s^2] (anti-windup clamp;
            the integral also freezes while the thrust or a motor saturates).
        i_zone: the integral only runs while the position error is below this [m].
        a_fb_max: largest norm of the payload feedback acceleration [m/s^2].
        min_lift: the commanded payload specific force keeps a_z + g >= min_lift g, so A keeps
            pulling up on the cable and ||A|| stays away from 0.
        k_p, k_pd: cable-direction stiffness [1/s^2] and damping [1/s].
        p_acc_max: largest cable angular acceleration the PD part may ask for [rad/s^2]
            (m_Q l p_acc_max is the largest PD force): large cable errors get a bounded effort.
        cable_rate_max: largest cable swing rate the P part may ask for [rad/s] (nested
            saturation: the P term is capped at k_pd cable_rate_max before the damping is added,
            so a large cable error is closed at a bounded rate instead of overshooting).
        max_tilt_deg: largest commanded tilt of the thrust axis [deg]; only large errors reach it.
        pc_correction: True: the cable command rate p_c_dot adds the first-order effect of the
            payload feedback on p_c = -A0/||A0||; False (default): the plan's rate projected on
            T_{p_c} S^2 (MODEL.md form). Both are exact at zero tracking error; see
            :mod:`slungenv.control.payload` for why False is the default.
        lag_comp: the feed-forward thrust and moment lead by lag_comp (tau_eff + dt/2), the
            delay left by the motors (after :class:`MotorLagInverse`) and the zero-order hold;
            0 disables it.
        slack_margin: a cable shorter than l - slack_margin counts as slack [m].
        tension_min: without x_Q in the state, a tension (given, or the taut model's at the
            current thrust) at or below this counts as slack [N].
        taut_hold: time the cable must stay taut before the payload loop takes over again [s].
        attitude: the SO(3) loop.
        fallback: quadrotor-position loop used while the cable is slack.
    """

    k_x: Any = (4.0, 4.0, 16.0)
    k_v: Any = (3.2, 3.2, 7.0)
    k_i: Any = (0.5, 0.5, 1.0)
    i_limit: float = 1.5
    i_zone: float = 0.2
    a_fb_max: float = 10.0
    min_lift: float = 0.1
    k_p: float = 80.0
    k_pd: float = 11.5
    p_acc_max: float = 30.0
    cable_rate_max: float = 3.0
    max_tilt_deg: float = 80.0
    pc_correction: bool = False
    lag_comp: float = 1.0
    slack_margin: float = 0.01
    tension_min: float = 0.0
    taut_hold: float = 0.05
    attitude: AttitudeGains = AttitudeGains()
    fallback: QuadrotorGains = QuadrotorGains()

    def __post_init__(self) -> None:
        for name in ("k_x", "k_v", "k_i"):
            _vec3(self, name)
        _check(
            self,
            (
                "k_x",
                "k_v",
                "i_limit",
                "i_zone",
                "a_fb_max",
                "min_lift",
                "k_p",
                "k_pd",
                "p_acc_max",
                "cable_rate_max",
                "max_tilt_deg",
                "slack_margin",
            ),
            ("k_i", "lag_comp", "taut_hold", "tension_min"),
        )
        if not self.min_lift < 1:
            raise ValueError(f"gain min_lift must be < 1, got {self.min_lift!r}")
        if not self.max_tilt_deg < 90:
            raise ValueError(f"gain max_tilt_deg must be < 90, got {self.max_tilt_deg!r}")
        if not isinstance(self.attitude, AttitudeGains):
            raise TypeError(f"attitude must be AttitudeGains, got {type(self.attitude).__name__}")
        if not isinstance(self.fallback, QuadrotorGains):
            raise TypeError(f"fallback must be QuadrotorGains, got {type(self.fallback).__name__}")
        if not isinstance(self.pc_correction, bool):
            raise TypeError(f"pc_correction must be bool, got {self.pc_correction!r}")

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = (
                {g.name: getattr(v, g.name) for g in fields(v)}
                if hasattr(v, "__dataclass_fields__")
                else v
            )
        return out


def position_feedback(
    k_x: np.ndarray,
    k_v: np.ndarray,
    k_i: np.ndarray,
    i_limit: float,
    i_zone: float,
    a_max: float,
    e: np.ndarray,
    e_v: np.ndarray,
    integral: np.ndarray,
    dt: float,
    frozen: bool,
) -> tuple[np.ndarray, bool]:
    """PID acceleration ``-k_x e - k_v e_v - k_i int e`` with anti-windup; updates ``integral``.

    The integral runs only while ``frozen`` is False (no limit was active at the last step) and
    ``|e| < i_zone``, and is clamped so ``|k_i int e| <= i_limit`` per axis. The result is
    scaled to norm ``a_max`` if larger; the flag says so. (The controllers run the compiled
    :func:`slungenv.control.kernels.position_feedback` on their packed gains; this is its
    array entry point.)
    """
    from slungenv.control import kernels as K

    G = np.zeros(K.G_POS_SIZE)
    G[K.G_KX : K.G_KX + 3] = np.broadcast_to(np.asarray(k_x, dtype=float), (3,))
    G[K.G_KV : K.G_KV + 3] = np.broadcast_to(np.asarray(k_v, dtype=float), (3,))
    G[K.G_KI : K.G_KI + 3] = np.broadcast_to(np.asarray(k_i, dtype=float), (3,))
    G[K.G_ILIM], G[K.G_IZONE], G[K.G_AMAX] = i_limit, i_zone, a_max
    mem = np.array(integral, dtype=float).reshape(3)
    e3 = tuple(np.asarray(e, dtype=float).reshape(3).tolist())
    ev3 = tuple(np.asarray(e_v, dtype=float).reshape(3).tolist())
    a, capped = K.position_feedback(G, e3, ev3, mem, float(dt), bool(frozen))
    integral[...] = mem
    return np.array(a), bool(capped)


def loop_gains_array(gains: QuadrotorGains | PayloadGains) -> np.ndarray:
    """A position loop's block of the kernels' gains (``kernels.G_KX`` ...), then its attitude
    block (``kernels.G_KR`` ...)."""
    from slungenv.control import kernels as K

    g = np.empty(K.G_LOOP_SIZE)
    g[K.G_KX : K.G_KX + 3] = gains.k_x
    g[K.G_KV : K.G_KV + 3] = gains.k_v
    g[K.G_KI : K.G_KI + 3] = gains.k_i
    g[K.G_ILIM], g[K.G_IZONE], g[K.G_AMAX] = gains.i_limit, gains.i_zone, gains.a_fb_max
    g[K.G_TILT] = math.radians(gains.max_tilt_deg)
    g[K.G_POS_SIZE :] = attitude_gains_array(gains.attitude)
    return g


def attitude_gains_array(gains: AttitudeGains) -> np.ndarray:
    """The attitude block of the kernels' gains (``kernels.G_KR`` ... ``G_YAW_LIM``)."""
    from slungenv.control import kernels as K

    g = np.empty(K.G_ATT_SIZE)
    g[K.G_KR : K.G_KR + 3] = gains.k_R
    g[K.G_KW : K.G_KW + 3] = gains.k_Omega
    g[K.G_TAU_EFF] = gains.motor_tau_eff
    g[K.G_TRACK] = 1.0 if gains.yaw_mode == "track" else 0.0
    g[K.G_YAW_LIM] = math.radians(gains.yaw_error_max_deg)
    return g


def payload_gains_array(gains: PayloadGains) -> np.ndarray:
    """The payload cascade's gains for the kernels (layout ``kernels.G_*``)."""
    from slungenv.control import kernels as K

    g = np.empty(K.G_PAYLOAD_SIZE)
    g[: K.G_LOOP_SIZE] = loop_gains_array(gains)
    g[K.G_MIN_LIFT], g[K.G_KP], g[K.G_KPD] = gains.min_lift, gains.k_p, gains.k_pd
    g[K.G_PACC], g[K.G_CRATE] = gains.p_acc_max, gains.cable_rate_max
    g[K.G_PCCORR] = 1.0 if gains.pc_correction else 0.0
    g[K.G_LAG], g[K.G_SLACK] = gains.lag_comp, gains.slack_margin
    g[K.G_TMIN], g[K.G_HOLD] = gains.tension_min, gains.taut_hold
    g[K.G_FALLBACK :] = loop_gains_array(gains.fallback)
    return g


def loop_frequencies(k: float, k_d: float) -> tuple[float, float]:
    """(natural frequency [rad/s], damping ratio) of e'' + k_d e' + k e = 0."""
    w = math.sqrt(k)
    return w, k_d / (2 * w)


__all__ = [
    "AttitudeGains",
    "PayloadGains",
    "attitude_gains_array",
    "QuadrotorGains",
    "loop_frequencies",
    "loop_gains_array",
    "payload_gains_array",
    "position_feedback",
]
