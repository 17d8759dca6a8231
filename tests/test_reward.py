"""Reward terms against their formulas, written out here from the table in the docstring of
:mod:`slungenv.envs.reward` (and the env docstrings' "Rewards" section), on hand-made states."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from slungenv.envs.reward import (
    REWARD_TERMS,
    RewardWeights,
    reward_terms,
    reward_terms_batch,
    total_reward,
)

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


# ------------------------------------------------------------------ kernel vs numpy reference
def _numpy_reward_terms(w, dt, e_x, p, p_ref, thrust_dev, action, prev_action, slack, wp, crashed):
    """The numpy implementation the kernel replaced (verbatim), the independent reference."""
    dist2 = np.sum(e_x * e_x, axis=-1)
    cosang = np.minimum(np.maximum(np.sum(p * p_ref, axis=-1), -1.0), 1.0)
    excess = np.maximum(np.arccos(cosang) - w.swing_tolerance, 0.0)
    da = action - prev_action
    return {
        "tracking": w.tracking * np.exp(-dist2 / w.tracking_scale**2) * dt,
        "proximity": w.proximity
        * (1.0 - np.minimum(np.sqrt(dist2), w.proximity_cap) / w.proximity_cap)
        * dt,
        "waypoint": w.waypoint * np.asarray(wp, dtype=float),
        "effort": -w.effort
        * np.sum(thrust_dev * thrust_dev, axis=-1)
        * (dt / thrust_dev.shape[-1]),
        "smoothness": -w.smoothness * np.sum(da * da, axis=-1) * (0.25 * dt / da.shape[-1]),
        "swing": -w.swing * excess * dt,
        "slack": -w.slack * np.asarray(slack, dtype=float) * dt,
        "crash": -w.crash * np.asarray(crashed, dtype=float),
    }


# exp and arccos come from libm in the kernel and from numpy's own SIMD code in the reference:
# those two terms may differ in the last bits; every other term keeps numpy's operation order
# and must be bitwise equal.
_LIBM_TERMS = ("tracking", "swing")


def _random_case(rng: np.random.Generator, n_act: int = 4) -> tuple:
    scale = 10.0 ** rng.uniform(-3, 1)
    p = rng.normal(size=3)
    pr = rng.normal(size=3)
    return (
        rng.normal(size=3) * scale,
        p / np.linalg.norm(p),
        pr / np.linalg.norm(pr),
        rng.uniform(-0.6, 0.6, 4),
        rng.uniform(-1, 1, n_act),
        rng.uniform(-1, 1, n_act),
        bool(rng.integers(2)),
        int(rng.integers(3)),
        bool(rng.integers(2)),
    )


def _random_weights(rng: np.random.Generator) -> RewardWeights:
    names = [f.name for f in dataclasses.fields(RewardWeights)]
    return RewardWeights(**{n: float(rng.uniform(0.05, 3.0)) for n in names})


def test_kernel_equals_the_numpy_reference_on_random_states() -> None:
    rng = np.random.default_rng(7)
    n_libm_diff = 0
    for k in range(600):
        w = W if k % 3 else _random_weights(rng)
        c = _random_case(rng, n_act=int(rng.integers(1, 7)))
        dt = float(rng.uniform(0.001, 0.05))
        got = reward_terms(w, dt, *c)
        want = _numpy_reward_terms(w, dt, *c)
        assert list(got) == list(REWARD_TERMS)
        for name in REWARD_TERMS:
            g, r = got[name], float(want[name])
            assert type(g) is float, name
            if name == "tracking":  # w exp(.) dt: an ulp of exp, two roundings after it
                assert abs(g - r) <= 2 * np.spacing(abs(r)), (g, r)
            elif name == "swing":  # acos(.) - tol cancels: an ulp of acos, in absolute terms
                assert abs(g - r) <= 4 * np.spacing(w.swing * math.pi * dt), (g, r)
            else:
                assert g == r, (name, g, r)  # bitwise (0.0 == -0.0 too)
            n_libm_diff += name in _LIBM_TERMS and g != r
    assert n_libm_diff < 600  # mostly the same bits even there


def test_kernel_propagates_non_finite_inputs_like_numpy() -> None:
    """np.minimum / np.maximum propagate NaN (Python's min/max would not)."""
    c = list(_random_case(np.random.default_rng(3)))
    for idx, bad in [(0, np.nan), (1, np.nan), (0, np.inf), (3, np.inf), (4, np.nan)]:
        arg = list(c)
        arg[idx] = np.array(arg[idx], dtype=float)
        arg[idx][0] = bad
        got = reward_terms(W, DT, *arg)
        want = _numpy_reward_terms(W, DT, *arg)
        for name in REWARD_TERMS:
            np.testing.assert_array_equal(got[name], want[name], err_msg=f"{name} {idx} {bad}")


def test_weight_indices_follow_the_field_names() -> None:
    """The kernel reads the weights by index: each index must be its field's position, and each
    weight must move only its own term (tracking_scale, proximity_cap and swing_tolerance
    shape theirs; waypoint_radius is the env's, not the reward's)."""
    from slungenv.envs import reward as rmod

    names = [f.name for f in dataclasses.fields(RewardWeights)]
    for attr in dir(rmod):
        if attr.startswith("_W_"):
            field = attr[3:].lower().replace("swing_tol", "swing_tolerance")
            assert names[getattr(rmod, attr)] == field, attr
    assert list(W.as_array()) == [getattr(W, n) for n in names]
    assert not W.as_array().flags.writeable
    c = (
        np.array([0.1, 0.2, 0.0]),
        _tilted(40),
        _tilted(5),
        np.full(4, 0.3),
        np.ones(4),
        np.zeros(4),
        True,
        1,
        True,
    )
    base = reward_terms(W, DT, *c)
    owner = {
        "tracking": "tracking",
        "tracking_scale": "tracking",
        "proximity": "proximity",
        "proximity_cap": "proximity",
        "waypoint": "waypoint",
        "waypoint_radius": None,
        "effort": "effort",
        "smoothness": "smoothness",
        "swing": "swing",
        "swing_tolerance": "swing",
        "slack": "slack",
        "crash": "crash",
    }
    for name in names:
        t = reward_terms(dataclasses.replace(W, **{name: getattr(W, name) * 1.5}), DT, *c)
        moved = [k for k in REWARD_TERMS if t[k] != base[k]]
        assert moved == ([owner[name]] if owner[name] else []), name


def test_batch_rows_equal_the_single_calls_bitwise() -> None:
    rng = np.random.default_rng(11)
    for n_act, n in [(4, 37), (2, 5), (6, 1)]:
        cases = [_random_case(rng, n_act) for _ in range(n)]
        cols = [np.array([c[j] for c in cases]) for j in range(9)]
        out = reward_terms_batch(W, DT, *cols)
        assert out.shape == (n, len(REWARD_TERMS)) and out.dtype == np.float64
        tot = total_reward(out)
        for i, c in enumerate(cases):
            single = reward_terms(W, DT, *c)
            np.testing.assert_array_equal(out[i], [single[k] for k in REWARD_TERMS])
            assert tot[i] == total_reward(single)  # same order, same bits
        # into a preallocated buffer, weights as their array; the generic batched path agrees
        buf = np.full((n, len(REWARD_TERMS)), np.nan)
        assert reward_terms_batch(W.as_array(), DT, *cols, out=buf) is buf
        np.testing.assert_array_equal(buf, out)
        d = reward_terms(W, DT, *cols)
        for j, k in enumerate(REWARD_TERMS):
            np.testing.assert_array_equal(d[k], out[:, j])


def test_leading_batch_shape_and_broadcasting() -> None:
    rng = np.random.default_rng(5)
    e = rng.normal(size=(2, 3, 3)) * 0.2
    u = rng.uniform(-0.5, 0.5, (2, 3, 4))
    a = rng.uniform(-1, 1, (2, 3, 4))
    got = reward_terms(W, DT, e, DOWN, _tilted(20), u, a, np.zeros(4), True, 1, False)
    for name in REWARD_TERMS:
        assert np.shape(got[name]) == (2, 3), name
    for i in range(2):
        for j in range(3):
            one = reward_terms(
                W, DT, e[i, j], DOWN, _tilted(20), u[i, j], a[i, j], np.zeros(4), True, 1, False
            )
            for name in REWARD_TERMS:
                assert got[name][i, j] == one[name], name


def test_other_dtypes_and_layouts_give_the_same_terms() -> None:
    """Integer and non-contiguous inputs: the same values as float64 contiguous ones."""
    c = _random_case(np.random.default_rng(2))
    want = reward_terms(W, DT, *c)
    strided = [np.repeat(np.asarray(v, dtype=float), 2)[::2] for v in c[:6]]
    assert not strided[0].flags.c_contiguous
    assert reward_terms(W, DT, *strided, *c[6:]) == want
    ints = reward_terms(W, DT, np.array([1, 0, 0]), DOWN, DOWN, np.zeros(4, int), *c[4:])
    flt = reward_terms(W, DT, np.array([1.0, 0, 0]), DOWN, DOWN, np.zeros(4), *c[4:])
    assert ints == flt
    assert total_reward(want) == math.fsum([0.0]) + sum(want[k] for k in REWARD_TERMS)


@pytest.mark.parametrize(
    "idx, bad, match",
    [
        (0, np.zeros(2), "e_x"),
        (1, np.zeros(4), "p and p_ref"),
        (3, np.zeros(0), "thrust_dev"),
        (5, np.zeros(3), "action and prev_action"),
        (1, np.zeros((2, 2)), "p and p_ref"),
    ],
)
def test_bad_shapes_raise_naming_the_input(idx: int, bad: np.ndarray, match: str) -> None:
    c = list(_random_case(np.random.default_rng(0)))
    c[idx] = bad
    with pytest.raises(ValueError, match=match):
        reward_terms(W, DT, *c)


def test_batch_entry_point_checks_its_arguments() -> None:
    rng = np.random.default_rng(1)
    cols = [np.array([c[j] for c in (_random_case(rng), _random_case(rng))]) for j in range(9)]
    with pytest.raises(ValueError, match="reward weights"):
        reward_terms_batch(np.ones(5), DT, *cols)
    with pytest.raises(ValueError, match="out must be"):
        reward_terms_batch(W, DT, *cols, out=np.zeros((2, 8), np.float32))
    with pytest.raises(ValueError, match="out must be"):
        reward_terms_batch(W, DT, *cols, out=np.zeros((3, 8)))
    short = list(cols)
    short[8] = short[8][:1]
    with pytest.raises(ValueError, match="one entry per world"):
        reward_terms_batch(W, DT, *short)
    flat = list(cols)
    flat[0] = flat[0][0]
    with pytest.raises(ValueError, match="e_x must have shape"):
        reward_terms_batch(W, DT, *flat)
    with pytest.raises(ValueError, match="last axis"):
        total_reward(np.zeros((2, 7)))


def _step_reference(
    w, dt, x_L, x_ref, p, p_ref, u, u_hover, span, a, prev, slack, pts, nxt, crashed, finite
):
    """The env's per-step reward written out with numpy: waypoints passed in order within the
    radius, the numpy terms (_numpy_reward_terms), the state's terms zeroed after a non-finite
    step, their sum from the first."""
    passed = 0
    while finite and nxt < len(pts):
        d = x_L - pts[nxt]
        if float(d @ d) > w.waypoint_radius**2:
            break
        nxt += 1
        passed += 1
    terms = {
        k: float(v)
        for k, v in _numpy_reward_terms(
            w, dt, x_L - x_ref, p, p_ref, (u - u_hover) / span, a, prev,
            slack and finite, passed, crashed,
        ).items()
    }  # fmt: skip
    if not finite:
        for name in ("tracking", "proximity", "swing", "slack"):
            terms[name] = 0.0
    return terms, float(sum(terms[k] for k in REWARD_TERMS)), nxt


def test_env_step_reward_equals_the_terms_and_the_waypoint_rule() -> None:
    """step_reward (the env's one call per step) against the numpy terms and a numpy waypoint
    loop: the same bits (exp and arccos, libm's in the kernel, to their ulps), waypoints passed
    in order (two in one step, none out of order)."""
    from slungenv.envs.reward import step_reward

    rng = np.random.default_rng(5)
    pts = np.array([[0.0, 0.0, 1.0], [0.05, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 0.0, 1.02]])
    seen_passed = set()
    for k in range(400):
        w = W if k % 2 else _random_weights(rng)
        nxt = int(rng.integers(0, len(pts) + 1))
        x_L = pts[min(nxt, len(pts) - 1)] + rng.normal(0, 0.12, 3)
        c = (
            x_L, rng.normal(0, 0.3, 3) + x_L, _tilted(rng.uniform(0, 60)), _tilted(rng.uniform(0, 30)),
            rng.uniform(0.0, 6.0, 4), 1.9, 5.8, rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 4),
            bool(rng.integers(2)), pts, nxt, bool(rng.integers(2)), bool(k % 7),
        )  # fmt: skip
        want, total, want_next = _step_reference(w, DT, *c)
        out = np.empty(len(REWARD_TERMS))
        got_total, got_next = step_reward(out, w.as_array(), DT, *c)
        assert got_next == want_next
        seen_passed.add(want_next - nxt)
        for j, name in enumerate(REWARD_TERMS):
            g, r = out[j], want[name]
            if name == "tracking":  # w exp(.) dt: an ulp of exp, two roundings after it
                assert abs(g - r) <= 2 * np.spacing(abs(r)), (k, g, r)
            elif name == "swing":  # acos(.) - tol cancels: an ulp of acos, absolute
                assert abs(g - r) <= 4 * np.spacing(w.swing * math.pi * DT), (k, g, r)
            else:
                assert g == r, (k, name, g, r)
        assert abs(got_total - total) <= 1e-12 * (1.0 + abs(total))
        assert got_total == sum(out.tolist())  # the kernel's terms summed from the first
    assert {0, 1, 2} <= seen_passed  # none, one and two waypoints in a step all happened
    # a crash step: the crash price is in the total
    out = np.empty(len(REWARD_TERMS))
    calm = step_reward(out, W.as_array(), DT, *(_CALM_STEP[:-2] + (False, True)))[0]
    crash = step_reward(out, W.as_array(), DT, *(_CALM_STEP[:-2] + (True, True)))[0]
    assert crash == pytest.approx(calm - 37.0) and out[-1] == -37.0
    # no waypoints at all: nothing is passed
    none = _CALM_STEP[:10] + (np.empty((0, 3)), 0) + _CALM_STEP[12:]
    assert step_reward(out, W.as_array(), DT, *none)[1] == 0


_CALM_STEP = (
    np.array([0.0, 0.0, 1.0]), np.array([0.05, 0.0, 1.0]), DOWN, DOWN, np.full(4, 1.9), 1.9, 5.8,
    np.zeros(4), np.zeros(4), False, np.array([[3.0, 0.0, 1.0]]), 0, False, True,
)  # fmt: skip


def test_step_tail_is_the_command_record_the_log_row_and_step_reward() -> None:
    """The env step's compiled tail (slungenv.envs.tick.step_tail) against its parts: the
    record holds the rotor commands and their wrench A u (numpy's matrix product on the
    allocation matrix, to an ulp: a different summation order), row k of the log's command
    columns the same, and the reward is step_reward's (bitwise, the same kernel); the other
    rows stay as they were."""
    from slungenv.control import kernels as K
    from slungenv.control.attitude import output_record
    from slungenv.envs.reward import step_reward
    from slungenv.envs.tick import step_tail
    from slungenv.params import DEFAULT_PARAMS

    A = np.asarray(DEFAULT_PARAMS.allocation_matrix, dtype=float)
    rng = np.random.default_rng(11)
    n = 6
    log = (np.full((n, 4), 7.0), np.full(n, 7.0), np.full((n, 3), 7.0), np.zeros(n, bool),
           np.zeros(n, np.int8))  # fmt: skip
    for k, (sat, mode) in enumerate([(False, 1), (True, 0), (True, 1)]):
        u = rng.uniform(0.2, 5.0, 4)
        out = np.full(K.O_SIZE, np.nan)
        terms, want_terms = np.empty(len(REWARD_TERMS)), np.empty(len(REWARD_TERMS))
        c = _CALM_STEP[:4] + _CALM_STEP[5:]  # step_reward's arguments but the commands u
        got = step_tail(A.reshape(16), u, sat, mode, out, *log, 2 * k, terms, W.as_array(), DT, *c)
        want = step_reward(want_terms, W.as_array(), DT, *c[:4], u, *c[4:])
        assert got == want and np.array_equal(terms, want_terms)
        w = A @ u
        wk = np.empty(4)
        K.wrench_into(A.reshape(16), u, wk)  # the controllers' own wrench: bit for bit
        assert np.array_equal(out[[K.O_F, K.O_M, K.O_M + 1, K.O_M + 2]], wk)
        np.testing.assert_allclose(out[[K.O_F, K.O_FDES]], w[0], rtol=1e-15)
        np.testing.assert_allclose(out[K.O_M : K.O_M + 3], w[1:], rtol=1e-14, atol=1e-16)
        assert np.array_equal(out[K.O_M : K.O_M + 3], out[K.O_MDES : K.O_MDES + 3])
        assert np.array_equal(out[K.O_U : K.O_U + 4], u)
        assert np.array_equal(out[K.O_RC : K.O_RC + 9].reshape(3, 3), np.eye(3))
        assert out[K.O_SAT] == sat and out[K.O_MODE] == mode
        rest = np.ones(K.O_SIZE, bool)
        for lo, size in ((K.O_F, 1), (K.O_FDES, 1), (K.O_M, 3), (K.O_MDES, 3), (K.O_U, 4),
                         (K.O_RC, 9), (K.O_SAT, 1), (K.O_MODE, 1)):  # fmt: skip
            rest[lo : lo + size] = False
        assert not out[rest].any()  # F, Omega_c, e_x, ... are 0
        rec = output_record(out, "payload" if mode else "quad", cascade=False)
        assert rec.f == out[K.O_F] and np.array_equal(rec.thrusts, u) and rec.saturated == sat
        assert rec.p_c is None and rec.e_p is None and rec.extra == {}
        assert np.array_equal(log[0][2 * k], u) and log[1][2 * k] == out[K.O_F]
        assert np.array_equal(log[2][2 * k], out[K.O_M : K.O_M + 3])
        assert log[3][2 * k] == sat and log[4][2 * k] == mode
        assert (log[0][2 * k + 1] == 7.0).all() and log[1][2 * k + 1] == 7.0  # untouched
