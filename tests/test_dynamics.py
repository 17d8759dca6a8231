"""The analytic taut-cable model checked against physics it must obey, not against itself.

References: RK4 convergence order by step halving, the work-energy theorem (the inputs' power
integrates to the change of the mechanical energy, written out here), Newton's law on each body
separately (the model is written for the coupled system), the cable constraint's second
derivative, conservation of angular momentum, and the hover equilibrium.
"""

from __future__ import annotations

import numpy as np
import pytest

from slungenv.dynamics import accelerations, simulate
from slungenv.geometry import E3, expm_so3, rot_angle
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState

P = DEFAULT_PARAMS


def random_taut_state(
    rng: np.random.Generator, params: SystemParams = P, max_angle_deg: float = 50.0
) -> SlungState:
    th = np.deg2rad(rng.uniform(5.0, max_angle_deg))
    az = rng.uniform(0.0, 2 * np.pi)
    p = np.array([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), -np.cos(th)])
    p_dot = rng.normal(size=3)
    p_dot -= (p_dot @ p) * p
    return SlungState.from_payload(
        params,
        x_L=rng.normal(size=3),
        v_L=rng.normal(size=3),
        p=p,
        p_dot=p_dot,
        R=expm_so3(0.3 * rng.normal(size=3)),
        Omega=rng.normal(size=3),
    )


def mechanical_energy(params: SystemParams, s: SlungState) -> float:
    """Kinetic + potential energy of the two bodies, written out independently of dynamics.energy."""
    x_Q = s.x_L - params.l * s.p
    v_Q = s.v_L - params.l * s.p_dot
    ke = 0.5 * params.m_L * s.v_L @ s.v_L + 0.5 * params.m_Q * v_Q @ v_Q
    ke += 0.5 * s.Omega @ params.J @ s.Omega
    return float(ke + params.g * (params.m_L * s.x_L[2] + params.m_Q * x_Q[2]))


def flat(s: SlungState) -> np.ndarray:
    return np.concatenate([s.x_L, s.v_L, s.p, s.p_dot, s.R.ravel(), s.Omega])


def test_rk4_is_fourth_order() -> None:
    rng = np.random.default_rng(0)
    s0 = random_taut_state(rng)
    f, M = 1.2 * P.hover_thrust, np.array([2e-3, -1e-3, 5e-4])
    T = 0.4
    ends = [flat(simulate(P, s0, [f], [M], T, substeps=n)[-1]) for n in (10, 20, 40, 80)]
    diffs = [np.linalg.norm(a - b) for a, b in zip(ends[:-1], ends[1:], strict=True)]
    orders = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
    assert np.all((orders > 3.7) & (orders < 4.4)), orders


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_work_energy_balance(seed: int) -> None:
    """E(T) - E(0) = integral of f (R e3).v_Q + M.Omega over a random taut trajectory."""
    rng = np.random.default_rng(seed)
    s = random_taut_state(rng)
    h, n_hold, n_ctl = 1e-3, 20, 25  # inputs held 20 ms, 0.5 s in all
    f_seq = P.hover_thrust * rng.uniform(0.8, 1.5, n_ctl)
    M_seq = 5e-3 * rng.normal(size=(n_ctl, 3))
    E0 = mechanical_energy(P, s)
    work = 0.0
    for f, M in zip(f_seq, M_seq, strict=True):
        traj = [s, *simulate(P, s, [f] * n_hold, [M] * n_hold, h)]
        power = np.array([f * (x.R[:, 2] @ (x.v_L - P.l * x.p_dot)) + M @ x.Omega for x in traj])
        work += h / 3 * (power[0] + 4 * power[1:-1:2].sum() + 2 * power[2:-1:2].sum() + power[-1])
        s = traj[-1]
        assert s.tension > 0, "the trajectory must stay taut for the model to apply"
    dE = mechanical_energy(P, s) - E0
    assert abs(work) > 0.1  # the inputs did real work, so the balance is not trivially 0 = 0
    assert dE == pytest.approx(work, rel=1e-8, abs=1e-9)


def test_energy_conserved_without_inputs() -> None:
    """Zero thrust and moment do no work; a spinning cable stays taut in free fall."""
    rng = np.random.default_rng(4)
    s0 = random_taut_state(rng)
    out = simulate(P, s0, [0.0] * 50, [np.zeros(3)] * 50, 0.01, substeps=2)
    assert min(s.tension for s in out) > 0
    E = np.array([mechanical_energy(P, s) for s in out])
    assert np.ptp(E) < 1e-8 * abs(E[0]) + 1e-9


def test_newton_on_each_body_and_tension() -> None:
    """The coupled equations must give Newton's law for each body with the same tension."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        s = random_taut_state(rng)
        f = P.hover_thrust * rng.uniform(0.2, 2.0)
        M = 1e-2 * rng.normal(size=3)
        d = accelerations(P, s.p, s.p_dot, s.R, s.Omega, f, M)
        a_Q = d.a_L - P.l * d.p_ddot
        F = f * s.R[:, 2]
        # Tension from the quadrotor's equation: m_Q (a_Q + g e3) = F + T p.
        T_quad = float(s.p @ (P.m_Q * (a_Q + P.g * E3) - F))
        assert d.tension == pytest.approx(T_quad, rel=1e-10, abs=1e-12)
        # Full vector equations, not just projections.
        np.testing.assert_allclose(P.m_L * (d.a_L + P.g * E3), -d.tension * s.p, atol=1e-10)
        np.testing.assert_allclose(P.m_Q * (a_Q + P.g * E3), F + d.tension * s.p, atol=1e-10)
        # Constant length: d^2/dt^2 |p|^2 = 0 -> p.p_ddot = -|p_dot|^2.
        assert s.p @ d.p_ddot == pytest.approx(-(s.p_dot @ s.p_dot), rel=1e-10, abs=1e-12)
        # Euler's equations, residual form.
        J = P.J
        np.testing.assert_allclose(J @ d.Omega_dot + np.cross(s.Omega, J @ s.Omega), M, atol=1e-14)


def test_angular_momentum_conserved_torque_free() -> None:
    s0 = SlungState.from_payload(
        P, x_L=[0.0, 0.0, 0.0], R=expm_so3([0.2, -0.4, 0.1]), Omega=[3.0, -2.0, 5.0]
    )
    P_full = P.replace(inertia=(2.5e-3, 2e-4, 1e-4, 2e-4, 2.2e-3, 0.0, 1e-4, 0.0, 4e-3))
    out = simulate(P_full, s0, [P.hover_thrust] * 100, [np.zeros(3)] * 100, 0.01, substeps=5)
    L0 = s0.R @ P_full.J @ s0.Omega
    for s in out:
        np.testing.assert_allclose(s.R @ P_full.J @ s.Omega, L0, atol=1e-8)
    # It really tumbled, and the body rate precessed (so Omega x J Omega mattered).
    assert max(rot_angle(s.R, s0.R) for s in out) > 2.0
    assert np.linalg.norm(out[-1].Omega - s0.Omega) > 0.5


def test_hover_equilibrium() -> None:
    s0 = SlungState.from_payload(P, x_L=[0.3, -0.2, 1.0])
    d = accelerations(P, s0.p, s0.p_dot, s0.R, s0.Omega, P.hover_thrust, np.zeros(3))
    np.testing.assert_allclose(d.a_L, 0.0, atol=1e-14)
    np.testing.assert_allclose(d.p_ddot, 0.0, atol=1e-14)
    np.testing.assert_allclose(d.Omega_dot, 0.0, atol=1e-14)
    assert d.tension == pytest.approx(P.m_L * P.g, rel=1e-12)
    end = simulate(P, s0, [P.hover_thrust] * 10, [np.zeros(3)] * 10, 0.1)[-1]
    np.testing.assert_allclose(end.x_L, s0.x_L, atol=1e-12)
    np.testing.assert_allclose(end.x_Q, s0.x_L + P.l * E3, atol=1e-12)
