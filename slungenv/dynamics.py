"""Analytic taut-cable model of the quadrotor + payload (Sreenath, Lee, Kumar 2013).

The independent oracle for the MuJoCo model, the planner's round-trip check and the EKF's
process model (``../shared/reference/MODEL.md``, section Dynamics):

    (m_Q + m_L)(a_L + g e3) = (p . f R e3 - m_Q l |p_dot|^2) p
    m_Q l (p_ddot + |p_dot|^2 p) = p x (p x f R e3)
    R_dot = R hat(Omega),   J Omega_dot = M - Omega x J Omega

Valid while the tension is positive; it has no slack mode (the simulator does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slungenv.geometry import E3, hat, project_so3
from slungenv.params import SystemParams
from slungenv.state import SlungState


@dataclass
class Derivatives:
    a_L: np.ndarray  # payload acceleration
    p_ddot: np.ndarray
    Omega_dot: np.ndarray
    tension: float


def accelerations(
    params: SystemParams,
    p: np.ndarray,
    p_dot: np.ndarray,
    R: np.ndarray,
    Omega: np.ndarray,
    f: float,
    M: np.ndarray,
) -> Derivatives:
    """Right-hand side of the taut model."""
    mQ, mL, l, g = params.m_Q, params.m_L, params.cable_length, params.g
    F = f * R[:, 2]
    pd2 = float(p_dot @ p_dot)
    a_L = (float(p @ F) - mQ * l * pd2) * p / (mQ + mL) - g * E3
    p_ddot = np.cross(p, np.cross(p, F)) / (mQ * l) - pd2 * p
    J = params.J
    Omega_dot = np.linalg.solve(J, M - np.cross(Omega, J @ Omega))
    tension = -mL * float(p @ (a_L + g * E3))
    return Derivatives(a_L, p_ddot, Omega_dot, tension)


def tension(params: SystemParams, state: SlungState, f: float) -> float:
    """Cable tension of the taut model for collective thrust f [N]."""
    return accelerations(params, state.p, state.p_dot, state.R, state.Omega, f, np.zeros(3)).tension


def _pack(s: SlungState) -> tuple[np.ndarray, ...]:
    return s.x_L, s.v_L, s.p, s.p_dot, s.R, s.Omega


def rk4_step(
    params: SystemParams, state: SlungState, f: float, M: np.ndarray, dt: float
) -> SlungState:
    """One classical RK4 step of the taut model with (f, M) held constant.

    R is integrated as 9 numbers (R_dot = R hat(Omega)) with the rest of the state, then
    projected back onto SO(3); p is renormalised and p_dot made tangent. The projections are
    O(dt^5) corrections, so the step stays 4th order (tested).
    """
    M = np.asarray(M, dtype=float)

    def rhs(y: np.ndarray) -> np.ndarray:
        v_L, p, pd, R, Om = y[3:6], y[6:9], y[9:12], y[12:21].reshape(3, 3), y[21:24]
        d = accelerations(params, p, pd, R, Om, f, M)
        return np.concatenate([v_L, d.a_L, pd, d.p_ddot, (R @ hat(Om)).ravel(), d.Omega_dot])

    y0 = np.concatenate([state.x_L, state.v_L, state.p, state.p_dot, state.R.ravel(), state.Omega])
    k1 = rhs(y0)
    k2 = rhs(y0 + 0.5 * dt * k1)
    k3 = rhs(y0 + 0.5 * dt * k2)
    k4 = rhs(y0 + dt * k3)
    y = y0 + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    R = project_so3(y[12:21].reshape(3, 3))
    p = y[6:9] / np.linalg.norm(y[6:9])
    pd = y[9:12] - (y[9:12] @ p) * p
    out = SlungState.from_payload(params, y[0:3], y[3:6], p, pd, R, y[21:24], state.t + dt)
    out.tension = accelerations(params, p, pd, R, out.Omega, f, M).tension
    out.taut = out.tension > 0
    return out


def simulate(
    params: SystemParams,
    state: SlungState,
    f_seq: np.ndarray,
    M_seq: np.ndarray,
    dt: float,
    substeps: int = 1,
) -> list[SlungState]:
    """Integrate a sequence of held inputs; returns the states after each input (len = len(f_seq))."""
    out = []
    s = state.with_quadrotor(params)
    h = dt / substeps
    for f, M in zip(np.asarray(f_seq, dtype=float), np.asarray(M_seq, dtype=float), strict=True):
        for _ in range(substeps):
            s = rk4_step(params, s, float(f), M, h)
        out.append(s)
    return out


def energy(params: SystemParams, state: SlungState) -> float:
    """Total mechanical energy (kinetic + potential) of the taut system [J]."""
    s = state.with_quadrotor(params)
    ke = 0.5 * params.m_L * s.v_L @ s.v_L + 0.5 * params.m_Q * s.v_Q @ s.v_Q
    ke += 0.5 * s.Omega @ params.J @ s.Omega
    pe = params.g * (params.m_L * s.x_L[2] + params.m_Q * s.x_Q[2])
    return float(ke + pe)


__all__ = ["Derivatives", "accelerations", "energy", "rk4_step", "simulate", "tension"]
