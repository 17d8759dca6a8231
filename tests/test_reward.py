"""Reward terms against their formulas, written out here from the table in the docstring of
:mod:`slungenv.envs.reward` (and the env docstrings' "Rewards" section), on hand-made states."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slungenv.envs.reward import REWARD_TERMS, RewardWeights, reward_terms, total_reward

# Weights unlike the defaults and unlike 1, so a swapped weight or a wrong power shows.
W = RewardWeights(
    tracking=1.7,
    tracking_scale=0.3,
    proximity=0.9,
    proximity_cap=2.5,
    waypoint=0.35,
    waypoint_radius=0.15,
    effort=0.6,
    smoothness=0.45,
    swing=1.3,
    swing_tolerance=math.radians(10.0),
    slack=2.2,
    crash=37.0,
)
DT = 0.01
DOWN = np.array([0.0, 0.0, -1.0])


def _tilted(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([math.sin(a), 0.0, -math.cos(a)])


def _terms(w: RewardWeights = W, **kw: object) -> dict[str, np.ndarray]:
    args = dict(
        e_x=np.zeros(3),
        p=DOWN,
        p_ref=DOWN,
        thrust_dev=np.zeros(4),
        action=np.zeros(4),
        prev_action=np.zeros(4),
        slack=False,
        waypoints_passed=0,
        crashed=False,
    )
    args.update(kw)
    return reward_terms(w, DT, **args)


def _expected(
    w: RewardWeights,
    dt: float,
    e_x: np.ndarray,
    p: np.ndarray,
    p_ref: np.ndarray,
    u_dev: np.ndarray,
    a: np.ndarray,
    a_prev: np.ndarray,
    slack: bool,
    n_wp: int,
    crashed: bool,
) -> dict[str, float]:
    """The docstring's table, term by term, on plain floats."""
    d = math.sqrt(sum(float(c) ** 2 for c in e_x))
    ang = math.acos(
        max(-1.0, min(1.0, sum(float(x) * float(y) for x, y in zip(p, p_ref, strict=True))))
    )
    return {
        "tracking": w.tracking * math.exp(-((d / w.tracking_scale) ** 2)) * dt,
        "proximity": w.proximity * (1 - min(d, w.proximity_cap) / w.proximity_cap) * dt,
        "waypoint": w.waypoint * n_wp,
        "effort": -w.effort * sum(float(u) ** 2 for u in u_dev) / len(u_dev) * dt,
        "smoothness": -w.smoothness
        * sum((float(x) - float(y)) ** 2 / 4 for x, y in zip(a, a_prev, strict=True))
        / len(a)
        * dt,
        "swing": -w.swing * max(0.0, ang - w.swing_tolerance) * dt,
        "slack": -w.slack * dt if slack else 0.0,
        "crash": -w.crash if crashed else 0.0,
    }


@pytest.mark.parametrize("scale", [0.2, 0.3, 0.5])
def test_tracking_term_has_the_documented_scale(scale: float) -> None:
    """exp(-(d / scale)^2): 1 at d = 0, 1/e at d = scale, e^-4 at 2 scale, e^-1/4 at scale/2.
    Scales != 1, so exp(-d^2 / scale) or / scale^4 differ."""
    w = RewardWeights(tracking=2.0, tracking_scale=scale)
    u = np.array([0.6, -0.8, 0.0])  # unit direction: the term depends on |e_x| only
    for ratio, want in [
        (0.0, 1.0),
        (0.5, math.exp(-0.25)),
        (1.0, math.exp(-1.0)),
        (2.0, math.exp(-4.0)),
    ]:
        got = float(_terms(w, e_x=ratio * scale * u)["tracking"])
        assert got == pytest.approx(2.0 * want * DT, rel=1e-12), (scale, ratio)
    # Monotone in the distance, independent of the direction.
    d = np.linspace(0.0, 3.0 * scale, 7)
    vals = [float(_terms(w, e_x=np.array([0.0, 0.0, x]))["tracking"]) for x in d]
    assert all(a > b for a, b in zip(vals, vals[1:], strict=False))


def test_every_term_matches_its_formula_on_hand_made_states() -> None:
    rng = np.random.default_rng(0)
    cases = [
        # e_x, p, p_ref, u_dev, a, a_prev, slack, n_wp, crashed
        (np.zeros(3), DOWN, DOWN, np.zeros(4), np.zeros(4), np.zeros(4), False, 0, False),
        (
            np.array([0.1, -0.2, 0.05]),
            _tilted(25),
            _tilted(5),
            np.array([0.1, -0.2, 0.3, 0.0]),
            np.array([0.5, -0.5, 1.0, 0.0]),
            np.array([-0.5, 0.5, 1.0, 1.0]),
            True,
            1,
            False,
        ),
        (
            np.array([3.0, 0.0, 0.0]),
            _tilted(60),
            _tilted(55),
            np.full(4, 0.5),
            -np.ones(4),
            np.ones(4),
            False,
            2,
            True,
        ),  # beyond the proximity cap, swing in tolerance
    ]
    for _ in range(5):
        cases.append(
            (
                rng.normal(size=3) * 0.4,
                _tilted(rng.uniform(0, 80)),
                _tilted(rng.uniform(0, 80)),
                rng.uniform(-0.5, 0.5, 4),
                rng.uniform(-1, 1, 4),
                rng.uniform(-1, 1, 4),
                bool(rng.integers(2)),
                int(rng.integers(3)),
                bool(rng.integers(2)),
            )
        )
    for c in cases:
        got = reward_terms(W, DT, *c)
        want = _expected(W, DT, *c)
        assert set(got) == set(REWARD_TERMS)
        for name in REWARD_TERMS:
            assert float(got[name]) == pytest.approx(want[name], rel=1e-12, abs=1e-15), name
        assert float(total_reward(got)) == pytest.approx(math.fsum(want.values()), rel=1e-12)


def test_named_values() -> None:
    """A few values worked by hand."""
    t = _terms(e_x=np.array([0.3, 0.0, 0.0]))  # d = tracking_scale: 1/e; proximity 1 - 0.3/2.5
    assert float(t["tracking"]) == pytest.approx(1.7 * math.exp(-1) * DT)
    assert float(t["proximity"]) == pytest.approx(0.9 * 0.88 * DT)
    t = _terms(thrust_dev=np.array([0.5, 0.0, 0.0, 0.0]))  # mean of squares: 0.0625
    assert float(t["effort"]) == pytest.approx(-0.6 * 0.0625 * DT)
    t = _terms(action=np.ones(4), prev_action=-np.ones(4))  # full reversal: (2^2)/4 = 1 each
    assert float(t["smoothness"]) == pytest.approx(-0.45 * DT)
    t = _terms(p=_tilted(30), p_ref=_tilted(5))  # 25 deg off the plan, 10 deg free
    assert float(t["swing"]) == pytest.approx(-1.3 * math.radians(15) * DT)
    assert float(_terms(p=_tilted(14), p_ref=_tilted(5))["swing"]) == 0.0
    assert float(_terms(slack=True)["slack"]) == pytest.approx(-2.2 * DT)
    assert float(_terms(waypoints_passed=2)["waypoint"]) == pytest.approx(0.7)
    assert float(_terms(crashed=True)["crash"]) == -37.0
    # Rate terms scale with dt, the events (waypoint, crash) do not.
    t2 = reward_terms(
        W,
        2 * DT,
        np.array([0.1, 0, 0]),
        _tilted(40),
        DOWN,
        np.full(4, 0.2),
        np.ones(4),
        np.zeros(4),
        True,
        1,
        True,
    )
    t1 = reward_terms(
        W,
        DT,
        np.array([0.1, 0, 0]),
        _tilted(40),
        DOWN,
        np.full(4, 0.2),
        np.ones(4),
        np.zeros(4),
        True,
        1,
        True,
    )
    for name in REWARD_TERMS:
        k = 1.0 if name in ("waypoint", "crash") else 2.0
        assert float(t2[name]) == pytest.approx(k * float(t1[name])), name


def test_crash_step_total_includes_the_crash_penalty() -> None:
    """On the crashing step the reward is every term's sum, the crash price included."""
    e = np.array([0.05, 0.0, 0.0])
    calm = _terms(e_x=e)
    crash = _terms(e_x=e, crashed=True)
    assert float(total_reward(crash)) == pytest.approx(float(total_reward(calm)) - 37.0)
    want = 1.7 * math.exp(-((0.05 / 0.3) ** 2)) * DT + 0.9 * (1 - 0.05 / 2.5) * DT - 37.0
    assert float(total_reward(crash)) == pytest.approx(want, rel=1e-12)
    assert float(total_reward(crash)) < 0  # crashing costs more than a step of tracking pays


def test_batched_terms_equal_the_single_ones() -> None:
    rng = np.random.default_rng(1)
    n = 6
    e = rng.normal(size=(n, 3)) * 0.3
    p = np.array([_tilted(a) for a in rng.uniform(0, 70, n)])
    pr = np.array([_tilted(a) for a in rng.uniform(0, 70, n)])
    u, a, ap = (
        rng.uniform(-0.5, 0.5, (n, 4)),
        rng.uniform(-1, 1, (n, 4)),
        rng.uniform(-1, 1, (n, 4)),
    )
    slack, wp, cr = (
        rng.integers(2, size=n).astype(bool),
        rng.integers(3, size=n),
        rng.integers(2, size=n).astype(bool),
    )
    got = reward_terms(W, DT, e, p, pr, u, a, ap, slack, wp, cr)
    tot = total_reward(got)
    for i in range(n):
        want = _expected(W, DT, e[i], p[i], pr[i], u[i], a[i], ap[i], slack[i], int(wp[i]), cr[i])
        for name in REWARD_TERMS:
            assert got[name][i] == pytest.approx(want[name], rel=1e-12, abs=1e-15)
        assert tot[i] == pytest.approx(math.fsum(want.values()), rel=1e-12)
