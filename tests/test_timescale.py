"""Time scaling to the feasibility limits and time allocation.

The limits are re-evaluated here independently of the planner's checker: on a much denser grid,
from the flatness outputs (verified on their own in test_flatness.py) and the vehicle's
allocation matrix, in natural units.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from slungenv.params import DEFAULT_PARAMS
from slungenv.planning import (
    FeasibilityLimits,
    check_feasibility,
    find_time_scale,
    plan_trajectory,
)
from slungenv.planning.trajectory import PayloadTrajectory

P = DEFAULT_PARAMS
LOOP = np.array([[0, 0, 1], [2, 0, 1.5], [2, 2, 1], [0, 2, 1.2], [0, 0, 1]], dtype=float)
LINE = np.array([[0, 0, 1], [1.5, 0.5, 1.2], [3.0, 0, 1], [4.5, -0.5, 1.4]], dtype=float)
# Slack below which a limit counts as violated in the dense check, in the units of
# FeasibilityReport (fractions of f_max, thrust_max, g, m_L g; rad). The planner checks 64
# points per segment refined 16x near the worst ones; this grid has 2000 per segment.
TOL = 1e-4


def violations(
    tr: PayloadTrajectory, limits: FeasibilityLimits, per_segment: int = 2000
) -> dict[str, float]:
    """Worst normalised slack of each limit on a dense grid (negative = violated)."""
    t = np.concatenate(
        [
            tr.breaks[j] + np.linspace(0, 1, per_segment) * tr.durations[j]
            for j in range(tr.n_segments)
        ]
    )
    fo = tr.flat(t, P)
    g, fmax = P.g, P.f_max
    out = {
        "taut": float((fo.a_L[:, 2] + (1 - limits.taut_margin) * g).min() / g),
        "tension": float((fo.tension - limits.tension_min_ratio * P.m_L * g).min() / (P.m_L * g)),
        "thrust_max": float((limits.thrust_max_ratio * fmax - fo.f).min() / fmax),
        "thrust_min": float(
            (fo.f - P.f_min - limits.thrust_min_ratio * (fmax - P.f_min)).min() / fmax
        ),
        "tilt": float(
            limits.tilt_max
            - np.degrees(np.arccos(np.clip(fo.R[:, 2, 2], -1, 1))).max() * math.pi / 180
        ),
    }
    if limits.rotor_margin is not None:
        wrench = np.column_stack([fo.f, fo.M[:, 0], fo.M[:, 1], np.zeros_like(fo.f)])
        rotors = np.linalg.solve(P.allocation_matrix, wrench.T).T
        D = P.thrust_max - P.thrust_min
        lo, hi = P.thrust_min + limits.rotor_margin * D, P.thrust_max - limits.rotor_margin * D
        out["rotor"] = float(np.minimum(hi - rotors, rotors - lo).min() / P.thrust_max)
    if limits.cable_angle_max is not None:
        ang = np.arccos(np.clip(-fo.p[:, 2], -1, 1))
        out["cable_angle"] = float(limits.cable_angle_max - ang.max())
    return out


LIMITS = {
    "default": FeasibilityLimits(),
    "no rotor check": FeasibilityLimits(rotor_margin=None),
    "tight tilt": FeasibilityLimits(rotor_margin=None, tilt_max=math.radians(25)),
    "cable angle": FeasibilityLimits(rotor_margin=None, cable_angle_max=math.radians(30)),
    "hard thrust cap": FeasibilityLimits(
        rotor_margin=None, thrust_max_ratio=0.45, thrust_min_ratio=0.2
    ),
}


@pytest.mark.parametrize("name", list(LIMITS))
def test_scaled_plan_is_feasible_and_tight(name: str) -> None:
    limits = LIMITS[name]
    T = np.full(len(LOOP) - 1, 0.7)  # too fast for every limit set here
    tr = plan_trajectory(LOOP, T, limits=limits)
    assert tr.alpha > 1.0
    np.testing.assert_allclose(tr.durations, tr.alpha * T, rtol=1e-14)
    v = violations(tr, limits)
    assert min(v.values()) >= -TOL, v
    slower = tr.time_scaled(0.99)
    v99 = violations(slower, limits)
    violated = {k for k, s in v99.items() if s < 0}
    assert violated, f"alpha x 0.99 still feasible: {v99}"
    assert tr.binding_constraint in violated
    rep = check_feasibility(tr, P, limits)
    assert rep.feasible and rep.worst_constraint == tr.binding_constraint


def test_binding_constraint_follows_the_limits() -> None:
    T = np.full(len(LOOP) - 1, 0.7)
    assert plan_trajectory(LOOP, T, limits=LIMITS["tight tilt"]).binding_constraint == "tilt"
    assert (
        plan_trajectory(LOOP, T, limits=LIMITS["cable angle"]).binding_constraint == "cable_angle"
    )
    assert plan_trajectory(LOOP, T, limits=LIMITS["hard thrust cap"]).binding_constraint in (
        "thrust_max",
        "thrust_min",
    )


def test_feasible_durations_are_kept() -> None:
    T = np.array([3.0, 3.0, 3.0, 3.0])
    tr = plan_trajectory(LOOP, T)
    assert tr.alpha == 1.0 and tr.binding_constraint is None
    np.testing.assert_array_equal(tr.durations, T)
    assert min(violations(tr, FeasibilityLimits()).values()) > 0


def test_unreachable_limits_raise() -> None:
    with pytest.raises(ValueError, match="hover thrust"):
        plan_trajectory(LOOP, limits=FeasibilityLimits(thrust_max_ratio=0.3))
    with pytest.raises(ValueError, match="thrust floor"):
        plan_trajectory(LOOP, limits=FeasibilityLimits(thrust_min_ratio=0.5, thrust_max_ratio=0.9))
    with pytest.raises(ValueError, match="rotor"):
        plan_trajectory(LOOP, limits=FeasibilityLimits(rotor_margin=0.45))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"taut_margin": -0.1}, "taut_margin"),
        ({"thrust_max_ratio": 0.0}, "thrust_max_ratio"),
        ({"thrust_min_ratio": 0.9}, "thrust_min_ratio"),
        ({"tilt_max": 2.0}, "tilt_max"),
        ({"cable_angle_max": -1.0}, "cable_angle_max"),
        ({"rotor_margin": 0.6}, "rotor_margin"),
        ({"samples_per_segment": 3}, "samples_per_segment"),
        ({"tension_min_ratio": float("nan")}, "tension_min_ratio"),
    ],
)
def test_limits_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        FeasibilityLimits(**kwargs)


def test_nominal_durations_are_scaled_only_when_needed() -> None:
    slow = plan_trajectory(LINE, nominal_speed=0.3)
    assert slow.alpha == 1.0
    fast = plan_trajectory(LINE, nominal_speed=6.0)
    assert fast.alpha > 1.0 and min(violations(fast, FeasibilityLimits()).values()) >= -TOL


def test_velocity_constrained_plan_is_resolved_at_each_scale() -> None:
    """Nonzero waypoint velocities do not scale with time: the QP is re-solved per alpha."""
    v = {2: np.array([0.0, -1.5, 0.0])}
    tr = plan_trajectory(LOOP, np.full(4, 0.6), velocity_constraints=v)
    assert tr.alpha > 1.0
    np.testing.assert_allclose(tr.eval(tr.breaks[2], 1), v[2], atol=1e-9)
    assert min(violations(tr, FeasibilityLimits()).values()) >= -TOL
    fresh = plan_trajectory(LOOP, tr.durations, velocity_constraints=v, time_scaling=False)
    t = np.linspace(0, tr.duration, 400)
    np.testing.assert_allclose(tr.eval(t), fresh.eval(t), atol=1e-9)


# --- Time allocation ---------------------------------------------------------------------------------
def _cost(W: np.ndarray, T: np.ndarray) -> float:
    return plan_trajectory(W, T, time_scaling=False).cost


def test_total_time_allocation_minimises_the_cost() -> None:
    total = 8.0
    tr = plan_trajectory(LOOP, total_time=total)
    assert tr.duration == pytest.approx(total, rel=1e-12) and tr.alpha == 1.0
    J = tr.cost
    assert J < _cost(LOOP, np.full(4, total / 4))
    rng = np.random.default_rng(0)
    for _ in range(10):  # random perturbations at the same total time cost more
        w = tr.durations * np.exp(0.05 * rng.normal(size=4))
        assert _cost(LOOP, w * total / w.sum()) >= J * (1 - 1e-9)


def test_aggressiveness_flies_at_the_limits() -> None:
    limits = FeasibilityLimits()
    nominal = plan_trajectory(LOOP, limits=limits)
    fast = plan_trajectory(LOOP, aggressiveness=1.0, limits=limits)
    assert fast.duration < nominal.duration
    assert min(violations(fast, limits).values()) >= -TOL
    assert min(violations(fast.time_scaled(0.99), limits).values()) < 0
    half = plan_trajectory(LOOP, aggressiveness=0.5, limits=limits)
    assert half.duration == pytest.approx(2 * fast.duration, rel=1e-9)
    np.testing.assert_allclose(
        half.durations / half.duration, fast.durations / fast.duration, rtol=1e-9
    )


def test_twenty_segments_plan_and_scale() -> None:
    rng = np.random.default_rng(3)
    W = np.cumsum(rng.uniform(-1, 1, (21, 3)) * [1.0, 1.0, 0.3], axis=0) + [0, 0, 2]
    tr = plan_trajectory(W, aggressiveness=1.0)
    assert tr.n_segments == 20
    assert min(violations(tr, FeasibilityLimits(), per_segment=500).values()) >= -TOL


def test_plan_that_stays_put() -> None:
    W = np.array([[1.0, 2.0, 1.5]] * 3)
    for kwargs in ({}, {"aggressiveness": 1.0}):
        tr = plan_trajectory(W, **kwargs)
        assert tr.alpha == 1.0 and tr.binding_constraint is None
        np.testing.assert_allclose(
            tr.eval(np.linspace(0, tr.duration, 50)), np.broadcast_to(W[0], (50, 3)), atol=1e-12
        )


def test_allocation_with_closely_spaced_waypoints_stays_well_posed() -> None:
    # Regression: unbounded allocation steps shrank the short middle segment until the QP was
    # degenerate (ZeroDivisionError / "QP is degenerate").
    W = [[-2.5, 0, 1.8], [-0.2745, 0, 2.1655], [-0.1282, 0, 2.1888], [2.5, 0, 1.8]]
    traj = plan_trajectory(W, floor=0.4, aggressiveness=1.0)
    assert np.all(traj.durations > 0)
    np.testing.assert_allclose(traj.eval(traj.breaks), np.asarray(W), atol=1e-9)
    assert check_feasibility(traj, DEFAULT_PARAMS).feasible


# --- Millisecond durations and the search's cap ------------------------------------------------------
STEP = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]


def test_millisecond_durations_all_scale_to_the_same_plan() -> None:
    """2, 3 and 5 ms (and 1e-5 s): the plan is scale invariant, so each is re-timed to the same
    shortest feasible duration, within the bisection's tolerance (2e-3). Before, 2 and 3 ms
    failed with a "violated" limit of positive slack."""
    durs = []
    for T0 in (2e-3, 3e-3, 5e-3, 1e-5):
        tr = plan_trajectory(STEP, [T0])
        assert tr.alpha > 100
        v = violations(tr, FeasibilityLimits())
        assert min(v.values()) >= -TOL, (T0, v)
        assert min(violations(tr.time_scaled(0.99), FeasibilityLimits()).values()) < 0
        durs.append(tr.duration)
    assert max(durs) / min(durs) - 1 <= 2.1e-3, durs


def test_time_scale_cap_reports_a_violated_limit() -> None:
    """The search stops at max_alpha and reports the limit violated there (negative slack, as
    the dense check confirms); an alpha below the cap is found (2 ms needs ~794 < 1000)."""
    base = plan_trajectory(STEP, [2e-3], time_scaling=False)

    def make(alpha: float) -> tuple[PayloadTrajectory, float]:
        return base, alpha

    res = find_time_scale(make, P, FeasibilityLimits(), 0.0, max_alpha=1000.0)
    assert 700 < res.alpha < 1000 and res.report.feasible
    with pytest.raises(ValueError, match="no time scale up to 700") as exc:
        find_time_scale(make, P, FeasibilityLimits(), 0.0, max_alpha=700.0)
    m = re.search(r"'(\w+)' is still violated \(slack (\S+);", str(exc.value))
    assert m, str(exc.value)
    name, slack = m.group(1), float(m.group(2))
    assert slack < 0
    assert violations(base.time_scaled(700.0), FeasibilityLimits())[name] < 0


def test_unreachable_fixed_acceleration_names_a_negative_slack() -> None:
    """A fixed 3 g climb at a waypoint violates the thrust limit at every time scale."""
    with pytest.raises(ValueError, match=r"is still violated \(slack -") as exc:
        plan_trajectory(LOOP, acceleration_constraints={2: [0.0, 0.0, 30.0]})
    assert "up to 1e+09" in str(exc.value)
