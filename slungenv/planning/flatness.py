"""Exact differential-flatness map of the quadrotor + cable-suspended payload.

Flat outputs: the payload position ``x_L(t)`` and the yaw ``psi`` (held constant, yaw rate 0).
From ``x_L`` and its derivatives up to the 6th (MODEL.md, section Differential flatness):

    u   = a_L + g e3,          p = -u / |u|,            tension = m_L |u|
    x_Q = x_L - l p,           F = m_Q (a_Q + g e3) + m_L u,   f = |F|,   b3 = F / |F|
    c1  = [cos psi, sin psi, 0],   b2 = b3 x c1 / |b3 x c1|,   b1 = b2 x b3,   R = [b1 b2 b3]
    hat(Omega) = R^T R_dot,    M = J Omega_dot + Omega x J Omega

``p`` needs ``a_L`` to order 4 (``x_L^(6)``) for ``p^(4)``, which ``F_ddot``, ``Omega_dot`` and ``M``
need. Every derivative is propagated exactly with truncated Taylor jets (:mod:`.jet`), vectorised
over time; nothing is differenced numerically.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from slungenv.geometry import E3
from slungenv.params import SystemParams
from slungenv.planning.jet import Jet
from slungenv.state import SlungState

# Relative size under which |a_L + g e3|, |F| or |b3 x c1| count as zero: the map is singular there.
_SINGULAR = 1e-9


@dataclass(frozen=True)
class FlatOutputs:
    """States and inputs along a payload trajectory, from the flatness map.

    Every array has a leading time axis of length N (or none, for a single time: see :meth:`at`).
    Vectors are in the inertial frame except ``Omega``, ``Omega_dot``, ``M`` (body frame).

    Attributes:
        x_L, v_L, a_L, j_L, s_L: payload position and its derivatives 1-4 [m, m/s, ...] (N, 3).
        p, p_dot, p_ddot, p_d3, p_d4: unit cable direction (quadrotor to payload) and its
            derivatives 1-4 (N, 3).
        x_Q, v_Q, a_Q, j_Q, s_Q: quadrotor position and its derivatives 1-4 (N, 3).
        tension: cable tension [N] (N,).
        F, F_dot, F_ddot: thrust vector f R e3 [N] and its derivatives 1-2 (N, 3).
        f, f_dot: collective thrust |F| [N] and its rate [N/s] (N,).
        R: body-to-world rotation (N, 3, 3).
        Omega, Omega_dot: body angular velocity [rad/s] and acceleration [rad/s^2] (N, 3).
        M: body moment [N m] (N, 3).
        yaw: the constant yaw psi [rad] used to build R.
    """

    x_L: np.ndarray
    v_L: np.ndarray
    a_L: np.ndarray
    j_L: np.ndarray
    s_L: np.ndarray
    p: np.ndarray
    p_dot: np.ndarray
    p_ddot: np.ndarray
    p_d3: np.ndarray
    p_d4: np.ndarray
    x_Q: np.ndarray
    v_Q: np.ndarray
    a_Q: np.ndarray
    j_Q: np.ndarray
    s_Q: np.ndarray
    tension: np.ndarray
    F: np.ndarray
    F_dot: np.ndarray
    F_ddot: np.ndarray
    f: np.ndarray
    f_dot: np.ndarray
    R: np.ndarray
    Omega: np.ndarray
    Omega_dot: np.ndarray
    M: np.ndarray
    yaw: float = 0.0

    @property
    def batched(self) -> bool:
        """True when the arrays carry a leading time axis."""
        return self.x_L.ndim == 2

    def __len__(self) -> int:
        if not self.batched:
            raise TypeError("a single-time FlatOutputs has no length")
        return self.x_L.shape[0]

    def __getitem__(self, index: Any) -> FlatOutputs:
        """Index every array along the time axis (an int gives a single-time view)."""
        if not self.batched:
            raise TypeError("a single-time FlatOutputs cannot be indexed")
        return FlatOutputs(
            **{fl.name: getattr(self, fl.name)[index] for fl in fields(self) if fl.name != "yaw"},
            yaw=self.yaw,
        )

    def at(self, i: int) -> FlatOutputs:
        """Single-time view (vectors (3,), R (3, 3), scalars 0-d) at sample ``i``."""
        return self[int(i)]

    def cable_angle(self) -> np.ndarray:
        """Angle of the cable from the downward vertical [rad]."""
        return np.arccos(np.clip(-self.p[..., 2], -1.0, 1.0))

    def tilt(self) -> np.ndarray:
        """Angle of the thrust axis b3 from the vertical [rad]."""
        return np.arccos(np.clip(self.R[..., 2, 2], -1.0, 1.0))

    def state(self, params: SystemParams, i: int | None = None, t: float = 0.0) -> SlungState:
        """The taut :class:`SlungState` at sample ``i`` (omit ``i`` for a single-time view)."""
        fo = self if i is None else self.at(i)
        if fo.batched:
            raise ValueError("state() needs a sample index i for batched flat outputs")
        s = SlungState.from_payload(params, fo.x_L, fo.v_L, fo.p, fo.p_dot, fo.R, fo.Omega, t=t)
        s.tension = float(fo.tension)
        return s


def _norm(x: Jet, name: str, scale: float, what: str) -> Jet:
    """Jet of |x|, after checking that |x| is not (relatively) zero anywhere in the batch."""
    sq = x.dot(x)
    norm = np.sqrt(sq.value[..., 0])
    bad = np.flatnonzero(~(norm > _SINGULAR * scale))
    if bad.size:
        raise ValueError(
            f"flatness map singular: {name} = {float(norm[bad[0]]):.3g} at sample {int(bad[0])} "
            f"({bad.size} samples): {what}"
        )
    return sq.sqrt()


def flat_outputs(params: SystemParams, derivs: np.ndarray, yaw: float = 0.0) -> FlatOutputs:
    """States and inputs from the payload trajectory's derivatives (exact flatness map).

    Args:
        params: system parameters (masses, cable length, inertia, g).
        derivs: ``derivs[k] = x_L^(k)`` for k = 0..6, shape (7, N, 3) for N times, or (7, 3) for a
            single time (the result then has no time axis). More than 7 rows are ignored.
        yaw: constant yaw psi [rad]; the yaw rate is zero.

    Raises:
        ValueError: on a bad shape or non-finite values, or where the map is singular: payload
            in free fall (``a_L = -g e3``, slack cable), zero thrust, or thrust axis along the
            heading ``c1`` (90 deg tilt towards the yaw direction).
    """
    if not isinstance(params, SystemParams):
        raise TypeError(f"params must be a SystemParams, got {type(params).__name__}")
    d = np.asarray(derivs, dtype=float)
    single = d.ndim == 2
    if single:
        d = d[:, None, :]
    if d.ndim != 3 or d.shape[0] < 7 or d.shape[2] != 3:
        raise ValueError(
            f"derivs must have shape (7, N, 3) or (7, 3) (x_L and derivatives 1-6), got "
            f"{np.shape(derivs)}"
        )
    d = d[:7]
    if not np.all(np.isfinite(d)):
        raise ValueError("derivs must be finite (found NaN or inf)")
    yaw_f = float(yaw)
    if not np.isfinite(yaw_f):
        raise ValueError(f"yaw must be finite, got {yaw!r}")
    mQ, mL, l, g = params.m_Q, params.m_L, params.cable_length, params.g
    J = params.J

    xL = Jet.from_derivatives(d)  # order 6
    u = xL.diff().diff() + g * E3  # a_L + g e3, order 4
    nu = _norm(u, "|a_L + g e3|", g, "payload in free fall, the cable is slack")
    p = -(u * nu.reciprocal())  # order 4
    xQ = xL.truncate(4) - l * p  # order 4
    aQ = xQ.diff().diff()  # order 2
    F = mQ * (aQ + g * E3) + mL * u.truncate(2)  # order 2
    nF = _norm(F, "|F|", params.m_total * g, "zero thrust")
    b3 = F * nF.reciprocal()
    c1 = np.array([np.cos(yaw_f), np.sin(yaw_f), 0.0])
    b2u = b3.cross(c1)
    nb2 = _norm(b2u, "|b3 x c1|", 1.0, "thrust axis along the heading (yaw undefined)")
    b2 = b2u * nb2.reciprocal()
    b1 = b2.cross(b3)
    # hat(Omega) = R^T R_dot: Omega_1 = b3.b2', Omega_2 = b1.b3', Omega_3 = b2.b1'.
    Om = Jet(
        np.concatenate([b3.dot(b2.diff()).c, b1.dot(b3.diff()).c, b2.dot(b1.diff()).c], axis=-1)
    )
    Omd = Om.derivatives()  # Omega, Omega_dot

    xLd = xL.derivatives()
    pd = p.derivatives()
    xQd = xQ.derivatives()
    Fd = F.derivatives()
    fd = nF.derivatives()[..., 0]
    Omega, Omega_dot = Omd[0], Omd[1]
    JOm = Omega @ J.T
    M = Omega_dot @ J.T + np.cross(Omega, JOm)
    R = np.stack([b1.value, b2.value, b3.value], axis=-1)
    out = FlatOutputs(
        x_L=xLd[0],
        v_L=xLd[1],
        a_L=xLd[2],
        j_L=xLd[3],
        s_L=xLd[4],
        p=pd[0],
        p_dot=pd[1],
        p_ddot=pd[2],
        p_d3=pd[3],
        p_d4=pd[4],
        x_Q=xQd[0],
        v_Q=xQd[1],
        a_Q=xQd[2],
        j_Q=xQd[3],
        s_Q=xQd[4],
        tension=mL * nu.value[..., 0],
        F=Fd[0],
        F_dot=Fd[1],
        F_ddot=Fd[2],
        f=fd[0],
        f_dot=fd[1],
        R=R,
        Omega=Omega,
        Omega_dot=Omega_dot,
        M=M,
        yaw=yaw_f,
    )
    return out.at(0) if single else out


__all__ = ["FlatOutputs", "flat_outputs"]
