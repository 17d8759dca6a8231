"""Motor allocation: exact where feasible, limits always, roll/pitch before yaw (checked by an LP);
the compiled policy against the numpy/Python-float implementation it replaced
(:func:`reference_allocate`, kept here as the independent reference)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from slungenv.control import kernels as K
from slungenv.control.allocation import (
    allocate,
    allocation_inverse,
    wrench_from_thrusts,
)
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.sim import Simulator

P = DEFAULT_PARAMS


def reference_allocate(rows, lo: float, hi: float, f: float, m0: float, m1: float, m2: float):
    """The saturation policy on Python floats, as it was before the kernel (the reference)."""
    rows = np.asarray(rows, dtype=float).tolist()
    u_rp = [r[1] * m0 + r[2] * m1 for r in rows]
    u_y = [r[3] * m2 for r in rows]
    u = [r[0] * f + b + y for r, b, y in zip(rows, u_rp, u_y, strict=True)]
    if min(u) >= lo - 1e-12 and max(u) <= hi + 1e-12:
        return [min(max(ui, lo), hi) for ui in u]
    c = f / 4.0
    b4, y4 = u_rp, u_y
    span = hi - lo
    s = 1.0
    d = [b + y for b, y in zip(b4, y4, strict=True)]
    if max(d) - min(d) > span:
        if max(b4) - min(b4) > span:
            s = 0.0
        else:
            for i in range(4):
                for j in range(4):
                    dy = y4[i] - y4[j]
                    if dy > 0.0:
                        s = min(s, (span - (b4[i] - b4[j])) / dy)
            s = max(s, 0.0)
        d = [b + s * y for b, y in zip(b4, y4, strict=True)]
    if max(d) - min(d) > span + 1e-12:
        k = span / (max(b4) - min(b4))
        d = [k * b for b in b4]
        c = lo - min(d)
    else:
        c = min(max(c, lo - min(d)), hi - max(d))
    return [min(max(c + di, lo), hi) for di in d]


@pytest.mark.parametrize("params", [P, P.replace(thrust_min=0.5, yaw_torque_coeff=0.03)])
def test_kernel_equals_the_reference_policy(params: SystemParams) -> None:
    """Every branch (exact, collective shifted, yaw scaled, roll/pitch scaled) against the
    Python-float reference on random wrenches, to 1e-12; and the kernel's limit flag."""
    rng = np.random.default_rng(7)
    Ai = allocation_inverse(params)
    lo, hi = params.thrust_min, params.thrust_max
    branches = set()
    for _ in range(3000):
        f = rng.uniform(-2.0, 1.5 * params.f_max)
        M = rng.normal(size=3) * np.array([1.0, 1.0, 0.3]) * rng.choice([0.001, 0.05, 0.3, 3.0])
        want = np.array(reference_allocate(Ai, lo, hi, f, *M))
        u = allocate(params, f, M, Ai)
        np.testing.assert_allclose(u, want, rtol=1e-12, atol=1e-12 * hi)
        v = np.empty(4)
        cut = K.allocate_into(Ai.reshape(16), lo, hi, f, *M, v)
        np.testing.assert_array_equal(v, u)
        exact = Ai @ np.r_[f, M]
        assert cut == bool(exact.min() < lo or exact.max() > hi) or np.allclose(
            exact.clip(lo, hi), exact, rtol=0, atol=1e-12
        )
        w = wrench_from_thrusts(params, u)
        if not cut:
            branches.add("exact")
        elif abs(w[3] - M[2]) < 1e-9:
            branches.add("shift")
        elif np.allclose(w[1:3], M[:2], atol=1e-9):
            branches.add("yaw")
        else:
            branches.add("roll/pitch")
    assert branches == {"exact", "shift", "yaw", "roll/pitch"}, branches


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


# ---------------------------------------------- Newton-Euler on the rotor geometry (issue 15)
# References built here from the documented layout, not from allocation_matrix: rotors in X at
# 45 deg, order front-left, back-left, back-right, front-right (SystemParams.rotor_positions),
# body x forward, y left, z up; each rotor pushes u_i e3 at r_i and a reaction torque
# -c s_i u_i e3 (s_i = +1 counter-clockwise seen from above; SystemParams.rotor_spin).
def _doc_positions(params: SystemParams) -> np.ndarray:
    a = params.arm_length / np.sqrt(2.0)
    return np.array([[a, a, 0.0], [-a, a, 0.0], [-a, -a, 0.0], [a, -a, 0.0]])  # FL BL BR FR


def _newton_euler(params: SystemParams, u: np.ndarray) -> np.ndarray:
    """[f, Mx, My, Mz] = [sum u_i, sum r_i x (u_i e3) - c s_i u_i e3]."""
    e3 = np.array([0.0, 0.0, 1.0])
    r = _doc_positions(params)
    M = sum(
        np.cross(r[i], u[i] * e3) - params.yaw_torque_coeff * params.rotor_spin[i] * u[i] * e3
        for i in range(4)
    )
    return np.r_[np.sum(u), M]


OTHER = P.replace(arm_length=0.25, yaw_torque_coeff=0.03, thrust_min=0.3)


@pytest.mark.parametrize("params", [P, OTHER])
def test_rotor_layout_is_the_documented_x(params: SystemParams) -> None:
    np.testing.assert_allclose(params.rotor_positions, _doc_positions(params), atol=1e-15)
    s = params.rotor_spin
    assert set(s) == {1.0, -1.0} and s[0] == s[2] and s[1] == s[3] and s[0] != s[1]  # diagonals


@pytest.mark.parametrize("params", [P, OTHER])
def test_wrench_is_newton_euler_of_the_rotor_thrusts(params: SystemParams) -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        u = rng.uniform(params.thrust_min, params.thrust_max, 4)
        np.testing.assert_allclose(
            wrench_from_thrusts(params, u), _newton_euler(params, u), atol=1e-12
        )
    U = rng.uniform(params.thrust_min, params.thrust_max, (4, 5))  # commands as columns
    W = wrench_from_thrusts(params, U)
    assert W.shape == (4, 5)
    for j in range(5):
        assert W[:, j].tobytes() == wrench_from_thrusts(params, U[:, j]).tobytes()
    with pytest.raises(ValueError, match="thrusts must have shape"):
        wrench_from_thrusts(params, np.ones(3))
    # One rotor alone, worked by hand: front-left (a, a) gives Mx = a u, My = -a u.
    a = params.arm_length / np.sqrt(2.0)
    w = wrench_from_thrusts(params, np.array([1.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(w[:3], [1.0, a, -a], atol=1e-15)


@pytest.mark.parametrize("params", [P, OTHER])
def test_allocate_round_trips_through_newton_euler(params: SystemParams) -> None:
    """Thrusts from allocate (with the module's inverse, and with one built from the geometry)
    reproduce the wrench under Newton-Euler: exact when feasible; with yaw saturated,
    roll/pitch exact and yaw reduced with its sign."""
    rng = np.random.default_rng(4)
    NE = np.column_stack([_newton_euler(params, e) for e in np.eye(4)])
    NEinv = np.linalg.inv(NE)  # an inverse built from the geometry, not the module's
    lo, hi = params.thrust_min, params.thrust_max
    for _ in range(100):
        w = _newton_euler(params, rng.uniform(lo, hi, 4))
        u = allocate(params, w[0], w[1:])
        np.testing.assert_allclose(_newton_euler(params, u), w, atol=1e-12)
        uf = allocate(params, float(w[0]), w[1:], NEinv)
        np.testing.assert_allclose(_newton_euler(params, uf), w, atol=1e-12)
    n_sat = 0
    for _ in range(100):
        f = 4 * rng.uniform(lo + 0.3 * (hi - lo), hi - 0.3 * (hi - lo))
        M = np.r_[rng.uniform(-0.05, 0.05, 2), rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.5)]
        for u in (allocate(params, f, M), allocate(params, f, M, NEinv)):
            w = _newton_euler(params, u)
            assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
            np.testing.assert_allclose(w[1:3], M[:2], atol=1e-12)
            assert 0 <= w[3] / M[2] <= 1 + 1e-12
            n_sat += w[3] / M[2] < 1 - 1e-6
    assert n_sat > 50  # the saturated path ran


def _omega_after(sim: Simulator, u: np.ndarray, n: int) -> np.ndarray:
    sim.reset()
    sim.step_motors(u, n)
    return sim.state.Omega


@pytest.mark.parametrize("rotor", range(4))
def test_simulator_turns_the_way_the_geometry_says_when_one_rotor_is_raised(rotor: int) -> None:
    """MuJoCo, hover plus 0.2 N on one rotor for 20 ms (no motor lag): body rate = J^-1 M t with
    M from the documented layout. Front-left up: roll right (Mx > 0, left side rises), nose up
    (My < 0), yaw clockwise (a counter-clockwise rotor's reaction, Mz < 0)."""
    params = P.replace(motor_tau=0.0)
    sim = Simulator(params)
    du, t = 0.2, 0.02
    u = np.full(4, params.hover_thrust / 4)
    u[rotor] += du
    Om = _omega_after(sim, u, int(round(t / sim.dt)))
    a, c = params.arm_length / np.sqrt(2.0), params.yaw_torque_coeff
    # (x, y) of FL, BL, BR, FR and their spin (+1 CCW): FL/BR counter-clockwise.
    x, y, s = [(a, a, 1), (-a, a, -1), (-a, -a, 1), (a, -a, -1)][rotor]
    assert s == params.rotor_spin[rotor]
    M = du * np.array([y, -x, -c * s])  # r x (du e3) - c s du e3
    want = np.linalg.solve(params.J, M) * t  # from rest: the gyroscopic term is O(t^2)
    assert np.all(np.sign(Om) == np.sign(want)), (Om, want)
    np.testing.assert_allclose(Om, want, rtol=1e-3)  # measured 7e-5
    # Through allocate: a commanded wrench gives that body acceleration too.
    sim.reset()
    sim.step_wrench(params.hover_thrust, M, int(round(t / sim.dt)))
    np.testing.assert_allclose(sim.state.Omega, want, rtol=1e-3)
