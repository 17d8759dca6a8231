"""Motor allocation: exact where feasible, limits always, roll/pitch before yaw (checked by an LP)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from slungenv.control.allocation import allocate, allocation_inverse, wrench_from_thrusts
from slungenv.params import DEFAULT_PARAMS, SystemParams

P = DEFAULT_PARAMS


def test_inverse_matches_matrix() -> None:
    np.testing.assert_allclose(allocation_inverse(P) @ P.allocation_matrix, np.eye(4), atol=1e-12)


def test_exact_when_feasible() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        u = rng.uniform(P.thrust_min, P.thrust_max, 4)
        w = P.allocation_matrix @ u  # a wrench that some in-limit thrusts produce
        out = allocate(P, w[0], w[1:])
        np.testing.assert_allclose(out, u, atol=1e-12)
        np.testing.assert_allclose(wrench_from_thrusts(P, out), w, atol=1e-12)


@pytest.mark.parametrize("params", [P, P.replace(thrust_min=0.5, yaw_torque_coeff=0.03)])
def test_limits_always_respected(params: SystemParams) -> None:
    rng = np.random.default_rng(1)
    for _ in range(500):
        f = rng.uniform(-5.0, 3.0 * params.f_max)
        M = rng.normal(size=3) * np.array([1.0, 1.0, 0.3]) * rng.choice([0.01, 0.3, 3.0])
        u = allocate(params, f, M)
        assert u.shape == (4,) and np.all(np.isfinite(u))
        assert np.all(u >= params.thrust_min) and np.all(u <= params.thrust_max), (f, M, u)


def max_yaw_scale(params: SystemParams, f: float, M: np.ndarray) -> float:
    """Largest s in [0, 1] such that [c, Mx, My, s Mz] is producible for some collective c (LP)."""
    Ainv = allocation_inverse(params)
    base = Ainv[:, 1:3] @ M[:2]
    uy = Ainv[:, 3] * M[2]
    # variables (c, s): lo <= c + base + s uy <= hi, maximise s
    A_ub = np.vstack([np.column_stack([np.ones(4), uy]), -np.column_stack([np.ones(4), uy])])
    b_ub = np.concatenate([params.thrust_max - base, base - params.thrust_min])
    res = linprog([0.0, -1.0], A_ub=A_ub, b_ub=b_ub, bounds=[(None, None), (0.0, 1.0)])
    assert res.status == 0
    return float(res.x[1])


def test_yaw_given_up_before_roll_pitch() -> None:
    rng = np.random.default_rng(2)
    n_checked = 0
    for _ in range(100):
        f = P.hover_thrust * rng.uniform(0.8, 1.5)
        M = np.r_[rng.uniform(-0.15, 0.15, 2), rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.3)]
        if np.ptp(allocation_inverse(P)[:, 1:3] @ M[:2]) > P.thrust_max - P.thrust_min:
            continue  # roll/pitch alone infeasible: a different case
        u = allocate(P, f, M)
        w = wrench_from_thrusts(P, u)
        exact = allocation_inverse(P) @ np.r_[f, M]
        if np.all((exact >= P.thrust_min) & (exact <= P.thrust_max)):
            continue
        n_checked += 1
        np.testing.assert_allclose(w[1:3], M[:2], atol=1e-12)  # roll/pitch kept exactly
        assert 0 <= w[3] / M[2] <= 1 + 1e-12  # yaw same sign, reduced
        assert w[3] / M[2] == pytest.approx(max_yaw_scale(P, f, M), abs=1e-9)  # as much as fits
    assert n_checked > 20


def test_roll_pitch_scaled_keeping_direction() -> None:
    M = np.array([2.0, -1.0, 0.1])  # far beyond what the rotors can do
    u = allocate(P, P.hover_thrust, M)
    w = wrench_from_thrusts(P, u)
    assert np.all(u >= P.thrust_min - 1e-12) and np.all(u <= P.thrust_max + 1e-12)
    np.testing.assert_allclose(
        w[1:3] / np.linalg.norm(w[1:3]), M[:2] / np.linalg.norm(M[:2]), atol=1e-12
    )
    # Rotor thrusts span the whole range: the largest roll/pitch moment in that direction.
    assert np.ptp(u) == pytest.approx(P.thrust_max - P.thrust_min)


@pytest.mark.parametrize(
    ("f", "M"),
    [
        (float("nan"), np.zeros(3)),
        (1.0, np.array([0.0, np.nan, 0.0])),
        (np.inf, np.zeros(3)),
        (1.0, np.zeros(2)),
    ],
)
def test_rejects_bad_input(f: float, M: np.ndarray) -> None:
    with pytest.raises(ValueError, match="allocate"):
        allocate(P, f, M)
