"""Minimum-6th-derivative planner: constraints, optimality against an independent KKT solve,
optimality conditions, inequality constraints, evaluation, JSON, bad input, and the round trip
through the analytic model with the flatness inputs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from slungenv.dynamics import rk4_step
from slungenv.params import DEFAULT_PARAMS
from slungenv.planning import PayloadTrajectory, check_feasibility, plan_trajectory

P = DEFAULT_PARAMS
LOOP = np.array([[0, 0, 1], [2, 0, 1.5], [2, 2, 1], [0, 2, 1.2], [0, 0, 1]], dtype=float)


# --- Independent reference: MODEL.md's formulation, solved from its KKT system ---------------------
def kkt_reference(
    W: np.ndarray, T: np.ndarray, velocity: dict[int, np.ndarray] | None = None
) -> tuple[np.ndarray, float]:
    """Per-segment monomial coefficients in tau = (t - t_j)/T_j (12 per segment and axis),
    continuity of derivatives 0-5 as explicit rows, cost Hessian by Gauss-Legendre quadrature of
    the 6th derivative; KKT solved with numpy. Returns coefficients (m, 12, 3) and the cost."""
    m = len(T)
    n = 12 * m
    xg, wg = np.polynomial.legendre.leggauss(12)  # exact for degree <= 23 on [0, 1] after mapping
    tq, wq = 0.5 * (xg + 1), 0.5 * wg
    D6 = np.zeros((tq.size, 12))
    for i in range(6, 12):
        D6[:, i] = np.prod(np.arange(i - 5, i + 1)) * tq ** (i - 6)
    H1 = (D6 * wq[:, None]).T @ D6  # int_0^1 (d^6/dtau^6)^2 dtau
    H = np.zeros((n, n))
    for j in range(m):
        H[12 * j : 12 * j + 12, 12 * j : 12 * j + 12] = H1 / T[j] ** 11

    def drow(tau: float, k: int) -> np.ndarray:
        r = np.zeros(12)
        for i in range(k, 12):
            r[i] = np.prod(np.arange(i - k + 1, i + 1)) * tau ** (i - k)
        return r

    coeffs = np.zeros((m, 12, 3))
    cost = 0.0
    for a in range(3):
        rows, rhs = [], []
        for j in range(m):  # waypoints at both ends of every segment
            for tau, wi in ((0.0, j), (1.0, j + 1)):
                r = np.zeros(n)
                r[12 * j : 12 * j + 12] = drow(tau, 0)
                rows.append(r)
                rhs.append(W[wi, a])
        for j in range(m - 1):  # continuity of derivatives 1..5 (0 is implied by the waypoints)
            s = min(T[j], T[j + 1])
            for k in range(1, 6):
                r = np.zeros(n)
                r[12 * j : 12 * j + 12] = drow(1.0, k) * (s / T[j]) ** k
                r[12 * (j + 1) : 12 * (j + 1) + 12] = -drow(0.0, k) * (s / T[j + 1]) ** k
                rows.append(r)
                rhs.append(0.0)
        for k in range(1, 6):  # hover ends
            r = np.zeros(n)
            r[:12] = drow(0.0, k)
            rows.append(r)
            rhs.append(0.0)
            r = np.zeros(n)
            r[n - 12 :] = drow(1.0, k)
            rows.append(r)
            rhs.append(0.0)
        for wi, v in (velocity or {}).items():
            r = np.zeros(n)
            r[12 * wi : 12 * wi + 12] = drow(0.0, 1) / T[wi]
            rows.append(r)
            rhs.append(v[a])
        A = np.array(rows)
        Hs = H / np.abs(H).max()  # same minimiser, balanced against the O(1) constraint rows
        K = np.block([[Hs, A.T], [A, np.zeros((A.shape[0], A.shape[0]))]])
        sol = np.linalg.solve(K, np.concatenate([np.zeros(n), rhs]))
        c = sol[:n]
        coeffs[:, :, a] = c.reshape(m, 12)
        cost += float(c @ H @ c)
    return coeffs, cost


def _jumps(tr: PayloadTrajectory, k: int) -> np.ndarray:
    """|x^(k)(t_j^-) - x^(k)(t_j^+)| at the interior breaks."""
    m = tr.n_segments
    left = np.array([tr.eval_segment(j, 1.0, k) for j in range(m - 1)])
    right = np.array([tr.eval_segment(j + 1, 0.0, k) for j in range(m - 1)])
    return np.abs(left - right)


def _peak(tr: PayloadTrajectory, k: int) -> float:
    return float(
        np.abs(tr.eval(np.linspace(0, tr.duration, 4000 * tr.n_segments // 10 + 2000), k)).max()
    )


CASES = {
    "5 segments, 0.5-3 s": (5, 0.5, 3.0, 11),
    "24 segments, 0.3-10 s mixed": (24, 0.3, 10.0, 12),
    "20 segments of 0.3 s": (20, 0.3, 0.3, 13),
    "20 segments of 10 s": (20, 10.0, 10.0, 14),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request: pytest.FixtureRequest) -> tuple[np.ndarray, np.ndarray, PayloadTrajectory]:
    m, lo, hi, seed = CASES[request.param]
    rng = np.random.default_rng(seed)
    W = rng.uniform(-3, 3, (m + 1, 3))
    T = rng.uniform(lo, hi, m)
    return W, T, plan_trajectory(W, T, time_scaling=False)


def test_constraints_hold(case: tuple[np.ndarray, np.ndarray, PayloadTrajectory]) -> None:
    """Waypoints, continuity of 0-5, hover ends: all to 1e-8 relative (measured <= 2.7e-9)."""
    W, T, tr = case
    np.testing.assert_array_equal(tr.durations, T)
    np.testing.assert_allclose(tr.eval(tr.breaks), W, rtol=0, atol=1e-9 * np.abs(W).max())
    for k in range(6):
        assert _jumps(tr, k).max() <= 1e-8 * _peak(tr, k), f"derivative {k} jumps"
    for k in range(1, 6):
        ends = np.vstack(
            [
                tr.eval_segment(0, 0.0, k),
                tr.eval_segment(tr.n_segments - 1, 1.0, k),
            ]
        )
        assert np.abs(ends).max() <= 1e-8 * _peak(tr, k), f"derivative {k} at the ends"
    assert tr.info["qp"]["refined"]
    assert tr.info["qp"]["residual"]["equality"] < 1e-12


def test_cost_matches_independent_kkt(
    case: tuple[np.ndarray, np.ndarray, PayloadTrajectory],
) -> None:
    W, T, tr = case
    _, cost_ref = kkt_reference(W, T)
    assert tr.cost == pytest.approx(cost_ref, rel=1e-6)
    # The cost of the planner's own polynomials, recomputed by quadrature (not by its formula).
    xg, wg = np.polynomial.legendre.leggauss(12)
    tq = 0.5 * (xg + 1)
    J = 0.0
    for j in range(tr.n_segments):
        d6 = tr.eval_segment(j, tq, 6)
        J += float(np.sum(0.5 * wg[:, None] * d6**2)) * T[j]
    assert J == pytest.approx(cost_ref, rel=1e-6)


def test_higher_derivatives_continuous_at_optimum(
    case: tuple[np.ndarray, np.ndarray, PayloadTrajectory],
) -> None:
    """Optimality (Euler-Lagrange): derivatives 6-10 are continuous at interior breaks.

    Tolerance 1e-5 of each derivative's peak (measured: 6.4e-7 with 0.3-10 s segments mixed,
    <= 1e-10 otherwise). Derivative 11 must jump (the waypoints are active constraints).
    """
    _, _, tr = case
    for k in range(6, 11):
        assert _jumps(tr, k).max() <= 1e-5 * _peak(tr, k), f"derivative {k} jumps"
    assert _jumps(tr, 11).max() > 1e-3 * _peak(tr, 11)


def test_solution_matches_kkt_on_moderate_problem() -> None:
    rng = np.random.default_rng(5)
    W = rng.uniform(-2, 2, (6, 3))
    T = rng.uniform(0.6, 2.5, 5)
    tr = plan_trajectory(W, T, time_scaling=False)
    c_ref, _ = kkt_reference(W, T)
    ref = PayloadTrajectory(T, c_ref)
    t = np.linspace(0, tr.duration, 777)
    for k in (0, 2, 4, 6):
        np.testing.assert_allclose(tr.eval(t, k), ref.eval(t, k), rtol=0, atol=1e-7 * _peak(ref, k))


def test_osqp_and_direct_agree() -> None:
    rng = np.random.default_rng(6)
    W = rng.uniform(-2, 2, (11, 3))
    T = rng.uniform(0.5, 3.0, 10)
    a = plan_trajectory(W, T, time_scaling=False, solver="osqp")
    b = plan_trajectory(W, T, time_scaling=False, solver="direct")
    assert a.info["qp"]["solver"] == "osqp" and b.info["qp"]["solver"] == "direct"
    t = np.linspace(0, a.duration, 500)
    np.testing.assert_allclose(a.eval(t), b.eval(t), atol=1e-9)


# --- Optional constraints ---------------------------------------------------------------------------
def test_velocity_constraints() -> None:
    T = np.array([1.5, 1.5, 1.5, 1.5])
    v = {2: np.array([-1.0, 0.5, 0.0])}
    tr = plan_trajectory(LOOP, T, velocity_constraints=v, time_scaling=False)
    np.testing.assert_allclose(tr.eval(tr.breaks[2], 1), v[2], atol=1e-9)
    _, cost_ref = kkt_reference(LOOP, T, velocity=v)
    assert tr.cost == pytest.approx(cost_ref, rel=1e-6)
    free = plan_trajectory(
        LOOP, T, velocity_constraints={2: [np.nan, 0.5, np.nan]}, time_scaling=False
    )
    assert free.eval(free.breaks[2], 1)[1] == pytest.approx(0.5, abs=1e-9)
    assert free.cost <= tr.cost


def test_box_constraint_is_met_and_optimal() -> None:
    """A floor the unconstrained plan dips below: the constrained plan touches it at sample points.

    Reference: the KKT conditions of the same QP written independently (monomial basis, sample
    rows for the floor), checked at the planner's solution.
    """
    W = np.array([[0, 0, 0.5], [1.0, 0, 0.05], [2.0, 0, 1.5]])
    T = np.array([1.0, 1.0])
    free = plan_trajectory(W, T, time_scaling=False)
    z_free = free.eval(np.linspace(0, 2, 2001))[:, 2]
    assert z_free.min() < 0.0  # the overshoot below the floor that the box must remove
    ns = 16
    tr = plan_trajectory(W, T, time_scaling=False, floor=0.0, constraint_samples=ns)
    tau = (np.arange(ns) + 1.0) / (ns + 1.0)
    ts = np.concatenate([j * 1.0 + tau for j in range(2)])
    zs = tr.eval(ts)[:, 2]
    assert zs.min() >= -1e-9
    assert zs.min() <= 1e-7  # active
    assert tr.cost > free.cost
    # z axis only: 24 monomial coefficients (tau basis, T = 1 so tau = t - t_j).
    c0, _ = kkt_reference(W, T)
    H = np.zeros((24, 24))
    xg, wg = np.polynomial.legendre.leggauss(12)
    tq = 0.5 * (xg + 1)
    D6 = np.array(
        [
            [np.prod(np.arange(i - 5, i + 1)) * t ** (i - 6) if i >= 6 else 0.0 for i in range(12)]
            for t in tq
        ]
    )
    H1 = (D6 * 0.5 * wg[:, None]).T @ D6
    H[:12, :12] = H1
    H[12:, 12:] = H1

    def row(tau_: float, k: int) -> np.ndarray:
        return np.array(
            [
                np.prod(np.arange(i - k + 1, i + 1)) * tau_ ** (i - k) if i >= k else 0.0
                for i in range(12)
            ]
        )

    Aeq, beq = [], []
    for j, (wa, wb) in enumerate(((0, 1), (1, 2))):
        for tau_, wi in ((0.0, wa), (1.0, wb)):
            r = np.zeros(24)
            r[12 * j : 12 * j + 12] = row(tau_, 0)
            Aeq.append(r)
            beq.append(W[wi, 2])
    for k in range(1, 6):
        r = np.zeros(24)
        r[:12], r[12:] = row(1.0, k), -row(0.0, k)
        Aeq.append(r)
        beq.append(0.0)
        r = np.zeros(24)
        r[:12] = row(0.0, k)
        Aeq.append(r)
        beq.append(0.0)
        r = np.zeros(24)
        r[12:] = row(1.0, k)
        Aeq.append(r)
        beq.append(0.0)
    Ain = np.array(
        [np.concatenate([row(t, 0), np.zeros(12)]) for t in tau]
        + [np.concatenate([np.zeros(12), row(t, 0)]) for t in tau]
    )
    Aeq, beq = np.array(Aeq), np.array(beq)
    # KKT certificate in this independent formulation (necessary and sufficient for a convex
    # QP): feasibility, stationarity 2 H x = Aeq^T mu + Ain_act^T lam with lam >= 0.
    x = np.concatenate([tr.coeffs[0, :, 2], tr.coeffs[1, :, 2]])
    assert np.all(np.abs(Aeq @ x - beq) <= 1e-12 * (np.abs(Aeq) @ np.abs(x)))
    g_in = Ain @ x
    assert g_in.min() >= -1e-10
    act = g_in < 1e-8
    assert act.any()
    M = np.hstack([Aeq.T, Ain[act].T])
    grad = 2 * H @ x
    mult, *_ = np.linalg.lstsq(M, grad, rcond=None)
    assert np.linalg.norm(M @ mult - grad) <= 1e-6 * np.linalg.norm(grad)
    assert mult[len(beq) :].min() >= -1e-6 * np.abs(mult).max()
    # x and y are unconstrained by the floor: their cost is the free plan's.
    x0 = np.concatenate([c0[0, :, 2], c0[1, :, 2]])
    assert tr.cost == pytest.approx(free.cost - float(x0 @ H @ x0) + float(x @ H @ x), rel=1e-9)


def test_corridor_constraint() -> None:
    W = np.array([[0, 0, 1.0], [2.0, 0, 1.0], [2.0, 2.0, 1.0], [0.0, 2.0, 1.0]])
    T = np.array([1.2, 1.2, 1.2])
    ns = 20
    free = plan_trajectory(W, T, time_scaling=False)
    tr = plan_trajectory(W, T, time_scaling=False, corridor=0.05, constraint_samples=ns)
    tau = (np.arange(ns) + 1.0) / (ns + 1.0)
    worst_free, worst = 0.0, 0.0
    for j in range(3):
        u = (W[j + 1] - W[j]) / np.linalg.norm(W[j + 1] - W[j])
        ts = tr.breaks[j] + tau * T[j]
        for traj, name in ((free, "free"), (tr, "tube")):
            d = traj.eval(ts) - W[j]
            off = d - (d @ u)[:, None] * u  # distance from the segment's line, per axis
            worst_ax = np.abs(off).max()
            if name == "free":
                worst_free = max(worst_free, worst_ax)
            else:
                worst = max(worst, worst_ax)
    assert worst_free > 0.05
    assert worst <= 0.05 + 1e-9
    assert tr.info["qp"]["refined"] and tr.cost > free.cost


def test_infeasible_constraints_raise() -> None:
    with pytest.raises(ValueError, match="waypoint 1 z = -0.1 is below the floor 0"):
        plan_trajectory([[0, 0, 1], [1, 0, -0.1], [2, 0, 1]], floor=0.0)
    with pytest.raises(ValueError, match="above the box upper bound"):
        plan_trajectory([[0, 0, 1], [1, 0, 3]], box=([-5, -5, 0], [5, 5, 2]))


# --- Evaluation and serialisation -------------------------------------------------------------------
def test_eval_shapes_and_hover_outside() -> None:
    tr = plan_trajectory(LOOP, [1, 1, 1, 1], time_scaling=False)
    assert tr.eval(0.3).shape == (3,)
    assert tr.eval([0.3, 0.4]).shape == (2, 3)
    assert tr.derivatives(0.3).shape == (7, 3)
    assert tr.derivatives(np.linspace(0, 4, 9), max_order=10).shape == (11, 9, 3)
    np.testing.assert_array_equal(tr.eval(-1.0), tr.eval(0.0))
    np.testing.assert_allclose(tr.eval(10.0), LOOP[-1], atol=1e-12)
    for k in range(1, 11):
        np.testing.assert_array_equal(tr.eval([-0.5, 5.0], k), 0.0)
    assert tr.duration == pytest.approx(4.0) and tr.breaks.shape == (5,)
    np.testing.assert_array_equal(tr.waypoints, LOOP)
    d = tr.derivatives(np.array([0.7, 2.2]), max_order=8)
    for k in range(9):
        np.testing.assert_array_equal(d[k], tr.eval(np.array([0.7, 2.2]), k))
    # Derivatives against finite differences of lower orders (5-point stencil, h = 1e-4).
    t = np.linspace(0.1, 3.9, 17)
    h = 1e-4
    for k in range(1, 10):
        fd = (
            -tr.eval(t + 2 * h, k - 1)
            + 8 * tr.eval(t + h, k - 1)
            - 8 * tr.eval(t - h, k - 1)
            + tr.eval(t - 2 * h, k - 1)
        ) / (12 * h)
        np.testing.assert_allclose(fd, tr.eval(t, k), atol=1e-6 * _peak(tr, k))


def test_time_scaled_divides_derivatives() -> None:
    tr = plan_trajectory(LOOP, [1, 1, 1, 1], time_scaling=False)
    a = 1.7
    sc = tr.time_scaled(a)
    assert sc.duration == pytest.approx(a * tr.duration) and sc.alpha == pytest.approx(a)
    t = np.linspace(0, tr.duration, 50)
    for k in range(8):
        np.testing.assert_allclose(sc.eval(a * t, k), tr.eval(t, k) / a**k, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="alpha"):
        tr.time_scaled(0.0)


def test_json_round_trip(tmp_path) -> None:
    tr = plan_trajectory(LOOP, yaw=0.3)
    t = np.linspace(-0.5, tr.duration + 0.5, 301)
    back = PayloadTrajectory.from_json(tr.to_json())
    path = tmp_path / "plan.json"
    tr.save(path)
    loaded = PayloadTrajectory.load(path)
    for other in (back, loaded):
        for k in range(11):
            np.testing.assert_array_equal(other.eval(t, k), tr.eval(t, k))
        np.testing.assert_array_equal(other.durations, tr.durations)
        assert other.alpha == tr.alpha and other.binding_constraint == tr.binding_constraint
        assert other.yaw == tr.yaw
        np.testing.assert_array_equal(other.flat(t, P).M, tr.flat(t, P).M)
    with pytest.raises(ValueError, match="format"):
        PayloadTrajectory.from_json('{"format": "something else"}')
    with pytest.raises(ValueError, match="invalid trajectory JSON"):
        PayloadTrajectory.from_json("{not json")


# --- Bad input ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"waypoints": [[0, 0, 1]]}, "at least 2 waypoints"),
        ({"waypoints": [[0, 0, 1], [1, np.nan, 1]]}, "finite: waypoint 1"),
        ({"waypoints": [[0, 0], [1, 1]]}, r"\(N, 3\)"),
        ({"waypoints": [0, 0, 1]}, r"\(N, 3\)"),
        ({"waypoints": LOOP, "durations": [1, 1, 0, 1]}, r"durations\[2\] = 0"),
        ({"waypoints": LOOP, "durations": [1, 1, -2, 1]}, "positive"),
        ({"waypoints": LOOP, "durations": [1, 1, 1]}, "N-1 = 4"),
        ({"waypoints": LOOP, "durations": [1, 1, np.inf, 1]}, "finite"),
        ({"waypoints": LOOP, "nominal_speed": 0.0}, "nominal_speed"),
        ({"waypoints": LOOP, "aggressiveness": 1.5}, "aggressiveness"),
        ({"waypoints": LOOP, "aggressiveness": 0.5, "total_time": 3.0}, "not both"),
        ({"waypoints": LOOP, "total_time": -1.0}, "total_time"),
        ({"waypoints": LOOP, "durations": [1, 1e-7, 1, 1]}, r"durations\[1\] = 1e-07 s is outside"),
        ({"waypoints": LOOP, "durations": [1, 1, 1, 2e6]}, r"durations\[3\] = 2000000.0 s"),
        ({"waypoints": LOOP, "total_time": 1e-7}, "total_time = 1e-07 s is outside"),
        ({"waypoints": LOOP, "nominal_speed": 1e-9}, "nominal_speed"),
        ({"waypoints": LOOP, "velocity_constraints": {0: [1, 0, 0]}}, "not interior"),
        ({"waypoints": LOOP, "velocity_constraints": {2: [1, 0]}}, "3 finite numbers"),
        ({"waypoints": LOOP, "corridor": -0.1}, "corridor"),
        ({"waypoints": LOOP, "solver": "gurobi"}, "solver"),
        ({"waypoints": LOOP, "yaw": np.nan}, "yaw"),
    ],
)
def test_bad_input(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        plan_trajectory(**kwargs)


def test_bad_eval_input() -> None:
    tr = plan_trajectory(LOOP, [1, 1, 1, 1], time_scaling=False)
    with pytest.raises(ValueError, match="finite"):
        tr.eval(np.nan)
    with pytest.raises(ValueError, match="order"):
        tr.eval(0.5, order=-1)
    with pytest.raises(ValueError, match="durations"):
        PayloadTrajectory([1.0, 0.0], np.zeros((2, 12, 3)))
    with pytest.raises(ValueError, match="coeffs"):
        PayloadTrajectory([1.0], np.zeros((1, 11, 3)))


# --- Tiny durations, stderr, large plans -------------------------------------------------------------
SMOOTHSTEP = np.array([0, 0, 0, 0, 0, 0, 462, -1980, 3465, -3080, 1386, -252], dtype=float)
"""The only order-11 polynomial from 0 to 1 with derivatives 1-5 zero at both ends."""


@pytest.mark.parametrize("kwargs", [{"durations": [1e-5]}, {"total_time": 1e-6}, {}])
def test_tiny_durations_plan_the_closed_form(kwargs: dict) -> None:
    """1e-5 s made OSQP fail (bounds past its infinity); in a normalised time unit the QP is
    the same at any time scale: the rest-to-rest segment is the closed-form smoothstep."""
    tr = plan_trajectory([[0, 0, 1], [1, 0, 1]], **kwargs)
    np.testing.assert_allclose(tr.coeffs[0, :, 0], SMOOTHSTEP, rtol=0, atol=1e-9 * 3465)
    np.testing.assert_allclose(tr.coeffs[0, 1:, 1:], 0.0, atol=1e-9)
    assert tr.alpha > 1 and tr.info["qp"]["residual"]["equality"] < 1e-12
    unscaled = plan_trajectory([[0, 0, 1], [1, 0, 1]], time_scaling=False, **kwargs)
    np.testing.assert_allclose(unscaled.coeffs[0, :, 0], SMOOTHSTEP, atol=1e-9 * 3465)


def test_osqp_writes_nothing_to_stderr(capfd: pytest.CaptureFixture[str]) -> None:
    """OSQP's C library prints its errors on fd 2; normal use (and tiny durations) prints none."""
    plan_trajectory(LOOP)
    plan_trajectory(LOOP, box=([-0.1, -0.1, 0.9], [2.1, 2.1, 1.52]), time_scaling=False)
    plan_trajectory([[0, 0, 1], [1, 0, 1]], [1e-5])
    plan_trajectory(LOOP, np.full(4, 1e6), time_scaling=False)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def _walk(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.cumsum(rng.uniform(-1, 1, (n, 3)) * [1.0, 1.0, 0.3], axis=0) + [0, 0, 2]


def test_large_plan_is_sparse_and_linear_in_the_waypoints() -> None:
    """The QP's matrices are sparse with the closed-form nnz of its banded structure (linear in
    N, no N^2 block), and the 300-waypoint plan meets the optimality conditions."""
    from slungenv.planning import qp
    from slungenv.planning.planner import build_constraints

    ns = 16
    nnz = {}
    for n in (30, 300):
        W = _walk(n)
        box = (W.min(axis=0) - 1.0, W.max(axis=0) + 1.0)
        cons = build_constraints(W, box=box, samples=ns)
        m = n - 1
        # Unequal neighbours: with equal ones half the shared entries cancel to exact zeros.
        data = qp._assemble(cons, 1.0 + 0.5 * np.sin(np.arange(m)))
        P, A = data["P"], data["A"]
        assert sp.issparse(P) and sp.issparse(A)
        # Per axis, m 12x12 blocks overlapping in m-1 6x6 ones (no zero entry in a block).
        assert P.nnz == 3 * (144 * m - 36 * (m - 1))
        n_eq = 3 * (n + 2 * 5)  # waypoints, hover ends (derivatives 1-5)
        assert data["n_eq"] == n_eq
        assert A.shape[0] == n_eq + 3 * ns * m
        assert A.nnz == n_eq + 3 * ns * m * 12
        nnz[n] = (P.nnz + A.nnz) / n
        for v in data.values():  # nothing of size N^2 on the side
            assert not isinstance(v, np.ndarray) or v.size < 100 * n
    assert nnz[300] == pytest.approx(nnz[30], rel=0.05)

    W = _walk(300)
    tr = plan_trajectory(W, np.ones(299), time_scaling=False)
    np.testing.assert_allclose(tr.eval(tr.breaks), W, rtol=0, atol=1e-9 * np.abs(W).max())
    for k in range(1, 11):  # 1-5 by construction, 6-10 by optimality (Euler-Lagrange)
        assert _jumps(tr, k).max() <= 1e-6 * _peak(tr, k), f"derivative {k} jumps"


def test_chain_solver_matches_dense_kkt() -> None:
    """The banded constrained least squares against numpy's dense KKT solve, multipliers too."""
    from slungenv.planning.qp import _chain_lse

    rng = np.random.default_rng(2)
    n = [2, 5, 0, 4, 6, 3]
    m = len(n) - 1
    A = [rng.normal(size=(7, n[j] + n[j + 1])) * 10.0 ** rng.uniform(-3, 3) for j in range(m)]
    b = [rng.normal(size=7) for _ in range(m)]
    k = [1, 3, 0, 2, 2]
    C = [rng.normal(size=(k[j], n[j] + n[j + 1])) for j in range(m)]
    d = [rng.normal(size=k[j]) for j in range(m)]
    off = np.concatenate([[0], np.cumsum(n)])
    N = off[-1]
    Ad = np.zeros((0, N))
    Cd = np.zeros((0, N))
    for j in range(m):
        for rows, dense in ((A[j], "A"), (C[j], "C")):
            full = np.zeros((rows.shape[0], N))
            full[:, off[j] : off[j + 2]] = rows
            if dense == "A":
                Ad = np.vstack([Ad, full])
            else:
                Cd = np.vstack([Cd, full])
    bd, dd = np.concatenate(b), np.concatenate(d)
    K = np.block([[Ad.T @ Ad, Cd.T], [Cd, np.zeros((Cd.shape[0],) * 2)]])
    sol = np.linalg.solve(K, np.concatenate([Ad.T @ bd, dd]))
    x, nu = _chain_lse(n, A, b, C, d)
    np.testing.assert_allclose(np.concatenate(x), sol[:N], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.concatenate(nu), sol[N:], rtol=1e-7, atol=1e-9)


# --- Round trip through the physics -------------------------------------------------------------------
def test_flatness_inputs_fly_the_plan_open_loop() -> None:
    """Integrate the analytic model (dynamics.rk4_step) with the flatness inputs (f, M) held at
    each step's midpoint value, from the flatness state at t = 0, along a whole aggressive plan
    (cable angle > 45 deg). The payload follows the plan to <= 1 mm at dt = 1 ms (measured
    0.77 mm over 4.5 s, open loop), and the error falls ~4x per halving of dt (the midpoint
    input hold is 2nd order), i.e. it is integration error, not a flatness error.
    """
    tr = plan_trajectory(LOOP, aggressiveness=1.0)
    assert np.degrees(check_feasibility(tr, P).max_cable_angle) > 45.0
    errs = []
    for dt in (2e-3, 1e-3):
        n = int(np.ceil(tr.duration / dt))
        fo = tr.flat((np.arange(n) + 0.5) * dt, P)
        s = tr.flat(0.0, P).state(P)
        ref = tr.eval(np.arange(1, n + 1) * dt)
        err = 0.0
        for k in range(n):
            s = rk4_step(P, s, float(fo.f[k]), fo.M[k], dt)
            err = max(err, float(np.linalg.norm(s.x_L - ref[k])))
        errs.append(err)
    assert errs[1] <= 1e-3
    assert 3.0 < errs[0] / errs[1] < 5.0


@pytest.mark.parametrize("t0", [0.0, 0.37, 1.0, 2.0 - 1e-7, 2.9])
def test_from_time_is_the_same_path_from_t0(t0: float) -> None:
    """``from_time(t0)`` at ``t`` is the plan at ``t0 + t`` for every derivative up to the
    6th, including the hold after the end; a cut within 1 us of a break starts there; the
    waypoints are x_L(t0) and those after it. Against the original's own evaluation."""
    tr = plan_trajectory(LOOP, [1, 1, 1, 1], time_scaling=False)
    j = tr.from_time(t0)
    start = 0.0 if j is tr else j.info["from_time"]
    assert start == pytest.approx(t0, abs=1e-6)
    assert j.duration == pytest.approx(tr.duration - start, abs=1e-12)
    t = np.linspace(0.0, j.duration + 0.3, 301)
    a, b = tr.derivatives(start + t, 6), j.derivatives(t, 6)
    for k in range(7):
        np.testing.assert_allclose(b[k], a[k], rtol=1e-11, atol=1e-11 * np.abs(a[k]).max())
    later = tr.breaks > start + 1e-9
    np.testing.assert_allclose(j.breaks[1:], tr.breaks[later] - start, atol=1e-12)
    np.testing.assert_allclose(j.waypoints[0], tr.eval(start), atol=1e-12)
    np.testing.assert_array_equal(j.waypoints[1:], tr.waypoints[later])
    assert j.alpha == tr.alpha and j.yaw == tr.yaw


def test_from_time_refuses_times_outside_the_plan() -> None:
    tr = plan_trajectory(LOOP, [1, 1, 1, 1], time_scaling=False)
    for bad in (-0.1, tr.duration, tr.duration - 1e-8, float("nan")):
        with pytest.raises(ValueError, match="t0 must lie in"):
            tr.from_time(bad)
    assert tr.from_time(0.0) is tr
