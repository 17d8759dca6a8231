"""Action modes of the slungenv environments: normalised actions in [-1, 1] to rotor commands.

==============  ====  ========================================================================
mode            dim   meaning of ``a`` (every entry in [-1, 1]; outside values are clipped)
==============  ====  ========================================================================
``motors``      4     rotor thrust commands, ``u_i = u_min + (a_i + 1)/2 (u_max - u_min)``,
                      rotor order front-left, back-left, back-right, front-right
``ctbr``        4     collective thrust ``f = f_min + (a_0 + 1)/2 (f_max - f_min)`` and body
                      rates ``Omega_c = a_1..3 * rate_max`` (the env's ``ctbr_max_rate``,
                      default :data:`CTBR_MAX_RATE`), tracked by a rate loop at the physics
                      rate (:class:`RateLoop`)
``wrench``      4     collective thrust (as ``ctbr``) and body moments ``M = a_1..3 * M_max``,
                      ``M_max`` the largest moment the rotors can make about each axis
                      (:func:`moment_limits`); allocated with the package's saturation policy
``residual``    4     a correction to the expert's command: ``u = u_expert + A^-1 s W a`` with
                      ``W = diag((f_max - f_min)/2, M_max)``, ``s = residual_scale`` (a number,
                      or 4: collective, then the body moments) and ``A`` the allocation
                      matrix, i.e. the wrench ``s W a`` added in rotor space; zero action
                      sends the expert's rotor commands unchanged
==============  ====  ========================================================================

Every mode ends in rotor commands, which the simulator clips to the rotor limits (the motor lag
then filters them). The scales come from :class:`~slungenv.params.SystemParams` of the policy's
*nominal* vehicle, not of a randomised one, so an action means the same on every episode.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from slungenv.control import kernels as K
from slungenv.control.allocation import allocation_inverse
from slungenv.control.gains import AttitudeGains
from slungenv.params import SystemParams

ACTION_MODES = ("motors", "ctbr", "wrench", "residual")
"""Valid ``action_mode`` values."""

CTBR_MAX_RATE = (10.0, 10.0, 5.0)
"""Body rates [rad/s] that a ctbr action of +-1 commands (roll, pitch, yaw)."""


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _clip_unit(a, out):
    """``out = np.clip(a, -1, 1)``; -1 if an entry is not finite (``out`` then partly
    written), else whether the clip changed an entry (1) or not (0)."""
    changed = 0
    for i in range(a.shape[0]):
        v = a[i]
        if not math.isfinite(v):
            return -1
        if v < -1.0:
            out[i], changed = -1.0, 1
        elif v > 1.0:
            out[i], changed = 1.0, 1
        else:
            out[i] = v
    return changed


def check_action(action: object, dim: int, *, clipped: bool = False) -> Any:
    """The action as a float64 array of shape (dim,), clipped to [-1, 1] (with ``clipped``:
    and whether clipping changed it, as a pair).

    Raises ValueError naming the problem for a wrong shape or a NaN/inf entry.
    """
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action must be {dim} numbers, got {action!r}") from exc
    if a.shape != (dim,):
        raise ValueError(f"action must have shape ({dim},), got shape {a.shape}: {action!r}")
    c = np.empty(dim)
    changed = _clip_unit(a, c)
    if changed < 0:
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return (c, bool(changed)) if clipped else c


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _unit_to_range(a, lo, hi, out):
    """``out = lo + 0.5 * (a + 1) * (hi - lo)``, numpy's operations in numpy's order."""
    span = hi - lo
    for i in range(a.shape[0]):
        out[i] = lo + 0.5 * (a[i] + 1.0) * span


@numba.njit(cache=True, no_cfunc_wrapper=True)
def limit_thrusts(u, lo, hi, out):
    """``out = np.clip(u, lo, hi)`` (NaN stays NaN); returns whether an entry of ``u`` is
    outside the limits by more than 1e-12 N (a command the rotors cannot make)."""
    out_of = False
    for i in range(u.shape[0]):
        v = u[i]
        if v < lo - 1e-12 or v > hi + 1e-12:
            out_of = True
        if v < lo:
            v = lo
        if v > hi:
            v = hi
        out[i] = v
    return out_of


def moment_limits(params: SystemParams) -> np.ndarray:
    """Largest |M_x|, |M_y|, |M_z| [N m] the rotors can make (others free), from the allocation.

    Each moment row of the allocation matrix is linear in the rotor thrusts, so its largest
    magnitude over the box [u_min, u_max]^4 is half the sum of |row| times the thrust range.
    """
    A = params.allocation_matrix
    return 0.5 * np.abs(A[1:]).sum(axis=1) * (params.thrust_max - params.thrust_min)


def _positive(name: str, value: Any, n: int) -> tuple[float | tuple[float, ...], np.ndarray]:
    """``value`` checked as a finite number > 0 or ``n`` of them (ValueError naming ``name``):
    the value as given (float or tuple) and the ``n`` numbers, a read-only copy."""
    bad = ValueError(f"{name} must be a finite number > 0 or {n} of them, got {value!r}")
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise bad
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise bad from exc
    if arr.shape not in ((), (n,)) or not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
        raise bad
    out = np.full(n, float(arr)) if arr.shape == () else np.array(arr)  # not the caller's array
    out.setflags(write=False)
    return (float(arr) if arr.shape == () else tuple(float(x) for x in arr)), out


def residual_scales(value: Any) -> tuple[float | tuple[float, ...], np.ndarray]:
    """``residual_scale`` checked: a number (every channel) or 4 numbers (collective thrust,
    then the moment about each body axis), each finite and > 0. Returns the value as given
    (float or tuple) and the 4 per-channel scales. Per-channel scales let a correction reach
    the collective thrust without also reaching the moments, which the expert's fast attitude
    loop fights (a residual moment mostly shifts the attitude it holds)."""
    return _positive("residual_scale", value, 4)


def max_rates(value: Any) -> tuple[float | tuple[float, ...], np.ndarray]:
    """``ctbr_max_rate`` checked: a number (every body axis) or 3 numbers (roll, pitch, yaw)
    [rad/s], each finite and > 0. Returns the value as given (float or tuple) and the 3
    per-axis rates that a ctbr action of +-1 commands."""
    return _positive("ctbr_max_rate", value, 3)


class ActionScaling:
    """Normalised <-> physical maps of the action modes, for one (nominal) vehicle."""

    def __init__(
        self,
        params: SystemParams,
        residual_scale: float | Sequence[float],
        ctbr_max_rate: float | Sequence[float] = CTBR_MAX_RATE,
    ) -> None:
        self.residual_scale, scales = residual_scales(residual_scale)
        self.ctbr_max_rate, self.rate_max = max_rates(ctbr_max_rate)
        self.params = params
        self.u_lo, self.u_hi = params.thrust_min, params.thrust_max
        self.f_lo, self.f_hi = params.f_min, params.f_max
        self.M_max = moment_limits(params)
        self.Ainv = allocation_inverse(params)
        self.wrench_scale = np.concatenate([[0.5 * (self.f_hi - self.f_lo)], self.M_max])
        # Rotor-space correction per unit residual action: A^-1 s W.
        self.residual_matrix = self.Ainv * (scales * self.wrench_scale)[None, :]

    # normalised -> physical
    def thrusts(self, a: np.ndarray) -> np.ndarray:
        """Rotor thrusts [N] of motors actions in [-1, 1] (any shape, float64)."""
        a = np.asarray(a, dtype=float)
        u = np.empty(a.shape)
        _unit_to_range(a.reshape(-1), self.u_lo, self.u_hi, u.reshape(-1))
        return u

    def collective(self, a0: float) -> float:
        return self.f_lo + 0.5 * (a0 + 1.0) * (self.f_hi - self.f_lo)

    def wrench(self, a: np.ndarray) -> tuple[float, np.ndarray]:
        return self.collective(float(a[0])), a[1:] * self.M_max

    def rates(self, a: np.ndarray) -> tuple[float, np.ndarray]:
        return self.collective(float(a[0])), a[1:] * self.rate_max

    def residual(self, u_expert: np.ndarray, a: np.ndarray) -> np.ndarray:
        return u_expert + self.residual_matrix @ a

    # physical -> normalised (clipped): what a policy that thinks in physical units sends
    def from_thrusts(self, u: np.ndarray) -> np.ndarray:
        return np.clip(2.0 * (np.asarray(u) - self.u_lo) / (self.u_hi - self.u_lo) - 1.0, -1, 1)

    def _from_collective(self, f: float) -> float:
        return 2.0 * (f - self.f_lo) / (self.f_hi - self.f_lo) - 1.0

    def from_wrench(self, f: float, M: np.ndarray) -> np.ndarray:
        a = np.concatenate([[self._from_collective(f)], np.asarray(M) / self.M_max])
        return np.clip(a, -1.0, 1.0)

    def from_rates(self, f: float, Omega_c: np.ndarray) -> np.ndarray:
        a = np.concatenate([[self._from_collective(f)], np.asarray(Omega_c) / self.rate_max])
        return np.clip(a, -1.0, 1.0)


class RateLoop:
    """Body-rate loop of the ``ctbr`` mode, run at every physics step.

    ``M = J k_Omega (Omega_c - Omega) + Omega x J Omega``: the damping part of the expert's
    SO(3) law (:class:`~slungenv.control.gains.AttitudeGains` ``k_Omega``, normalised by J) with
    the gyroscopic term cancelled, so the rate error decays at ``k_Omega`` per axis. The wrench
    is allocated with :func:`~slungenv.control.allocation.allocate` and led through the motor
    lag as the expert's :class:`~slungenv.control.attitude.MotorLagInverse` does (time constant
    ``motor_tau_eff``, on its own prediction of the motor states): ``u = T + kappa (u_target -
    T)`` in rotor space when that fits the rotor limits (it equals the wrench-space lead then,
    all rotors sharing one lag), else the led wrench re-allocated. The loop reads the true body
    rate (an onboard rate loop uses the gyro at a kHz rate; its noise is negligible at this
    bandwidth). One compiled step (:func:`slungenv.control.kernels.rate_loop`) on ``state``, one
    array with the vehicle, the gains and the predicted motor states.

    Args:
        params: the nominal vehicle. dt: the physics step [s]. gains: attitude gains.
    """

    def __init__(self, params: SystemParams, dt: float, gains: AttitudeGains | None = None) -> None:
        self.params = params
        g = AttitudeGains() if gains is None else gains
        self.k = np.asarray(g.k_Omega, dtype=float)
        self.J = params.J
        self.A = params.allocation_matrix
        self.Ainv = allocation_inverse(params)
        self.dt = float(dt)
        self.lo, self.hi = params.thrust_min, params.thrust_max
        tau, tau_eff = params.motor_tau, g.motor_tau_eff
        self.active = tau > 0 and tau_eff < tau
        self.a = self.kappa = 0.0
        if self.active:
            self.a = math.exp(-self.dt / tau)
            self.kappa = (
                (1.0 - math.exp(-self.dt / tau_eff)) / (1.0 - self.a)
                if tau_eff > 0
                else 1.0 / (1.0 - self.a)
            )
        # The vehicle, gains, lead and predicted motor states in one array (kernels.C_*).
        self.state = np.zeros(K.C_SIZE)
        self.state[: K.P_SIZE] = K.pack_params(params)
        self.state[K.C_K : K.C_K + 3] = self.k
        self.state[K.C_KAPPA], self.state[K.C_A] = self.kappa, self.a
        self.state[K.C_ACTIVE] = 1.0 if self.active else 0.0

    def reset(self) -> None:
        """Forget the predicted motor states (the first call assumes they are on target)."""
        self.state[K.C_HAS_T :] = 0.0

    def thrusts(self, f: float, Omega_c: np.ndarray, Omega: np.ndarray) -> tuple[np.ndarray, bool]:
        """Rotor commands for the collective ``f`` and rate command; True when a limit cut in.
        (The env's control period runs the same kernel on :attr:`state` inside
        :meth:`slungenv.sim.Simulator.step_period`.)"""
        r = K.rate_loop(
            self.state,
            float(f),
            float(Omega_c[0]),
            float(Omega_c[1]),
            float(Omega_c[2]),
            float(Omega[0]),
            float(Omega[1]),
            float(Omega[2]),
        )
        return np.array(r[:4]), r[4]


__all__ = [
    "ACTION_MODES",
    "CTBR_MAX_RATE",
    "ActionScaling",
    "RateLoop",
    "check_action",
    "limit_thrusts",
    "max_rates",
    "moment_limits",
    "residual_scales",
]
