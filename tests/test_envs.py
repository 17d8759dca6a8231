"""The Gymnasium environments: registration, episode ends, determinism, reward bookkeeping,
observation bounds and content, action maps, the fly-identical loop, vectorisation."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import fields

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import slungenv
from slungenv.control.allocation import allocation_inverse
from slungenv.envs import ENV_IDS, register_envs
from slungenv.envs.actions import ACTION_MODES, CTBR_MAX_RATE, moment_limits
from slungenv.envs.base import OBS_MODES
from slungenv.envs.episode import EPISODE_SECONDS, EPISODE_STEPS, MIN_HOLD_S
from slungenv.envs.observation import ObsLayout, build_observation
from slungenv.envs.randomization import RandomizationRanges
from slungenv.envs.reward import REWARD_TERMS, RewardWeights
from slungenv.flight import ARENA_HALF_SIZE, fly
from slungenv.model import PAYLOAD_BODY, QUAD_BODY
from slungenv.params import DEFAULT_PARAMS
from slungenv.sim import Simulator
from slungenv.state import SlungState
from slungenv.tasks import make_task

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(code: str) -> str:
    """Run ``code`` in a fresh interpreter (nothing imported yet) and return its stdout."""
    env = {**os.environ, "PYTHONPATH": ROOT, "MUJOCO_GL": "egl"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=True,
    )
    return out.stdout


def _make(env_id: str = "slungenv/Hover-v0", **kw):
    kw.setdefault("obs_mode", "state")
    return gym.make(env_id, **kw)


def _rollout(env, actions, seed: int):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return out, rewards


# ------------------------------------------------------------------------------ registration
def test_registered_on_import_without_building_models() -> None:
    res = json.loads(
        _run(
            "import sys, json, gymnasium as gym, slungenv\n"
            "ids = sorted(k for k in gym.registry if k.startswith('slungenv/'))\n"
            "steps = {k: gym.registry[k].max_episode_steps for k in ids}\n"
            "print(json.dumps({'ids': ids, 'steps': steps, 'mujoco': 'mujoco' in sys.modules}))"
        )
    )
    assert res["ids"] == sorted(ENV_IDS)
    assert res["steps"] == EPISODE_STEPS
    assert not res["mujoco"], "import slungenv must stay cheap (no MuJoCo, no model)"


def test_ids_need_slungenv_import_or_module_prefix() -> None:
    """Gymnasium 1.x has no entry-point plugin loading (removed in 1.0), so the ids exist only
    after importing slungenv, or via ``"slungenv:<id>"`` (which imports it)."""
    res = json.loads(
        _run(
            "import json, gymnasium as gym\n"
            "before = [k for k in gym.registry if k.startswith('slungenv/')]\n"
            "env = gym.make('slungenv:slungenv/Hover-v0', obs_mode='state')\n"
            "obs, _ = env.reset(seed=0)\n"
            "print(json.dumps({'before': before, 'n': int(obs.shape[0])}))"
        )
    )
    assert res["before"] == []
    assert res["n"] == ObsLayout(5, 4).size


def test_register_envs_is_idempotent(recwarn: pytest.WarningsRecorder) -> None:
    register_envs()
    register_envs()
    assert not [w for w in recwarn if "Overriding" in str(w.message)]
    for env_id, entry in ENV_IDS.items():
        assert gym.registry[env_id].entry_point == entry


def test_episode_lengths_fit_the_tasks() -> None:
    for env_id, seconds in EPISODE_SECONDS.items():
        assert EPISODE_STEPS[env_id] == round(100 * seconds)
    for name, env_id in (("swing", "slungenv/Swing-v0"), ("window", "slungenv/Window-v0")):
        plan = make_task(name).trajectory.duration
        assert plan + MIN_HOLD_S <= EPISODE_SECONDS[env_id]
    assert make_task("hover").duration <= EPISODE_SECONDS["slungenv/Hover-v0"]


# ------------------------------------------------------------------------------ episode ends
def test_time_limit_truncates_with_metrics() -> None:
    env = _make(action_mode="residual")
    env.reset(seed=0)
    n = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4))
        n += 1
        if term or trunc:
            break
    assert (n, term, trunc) == (EPISODE_STEPS["slungenv/Hover-v0"], False, True)
    m = info["metrics"]
    assert m["crashed"] is False and m["success"] is True
    assert math.isclose(m["flown_s"], EPISODE_SECONDS["slungenv/Hover-v0"], abs_tol=1e-9)


def test_other_control_rate_truncates_itself_at_the_same_time() -> None:
    env = _make(action_mode="residual", control_freq=50.0, max_episode_steps=-1)
    env.reset(seed=0)
    n = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4))
        n += 1
        if term or trunc:
            break
    assert (n, trunc) == (250, True)
    assert info["metrics"]["control_freq"] == 50.0


def test_crash_terminates_with_reason_and_penalty() -> None:
    env = _make(action_mode="motors")
    env.reset(seed=0)
    low = -np.ones(4)  # every rotor at thrust_min: it falls
    for _ in range(200):
        _, r, term, trunc, info = env.step(low)
        if term or trunc:
            break
    assert term and not trunc
    assert info["crash_reason"].startswith("contact") and "floor" in info["crash_reason"]
    assert info["reward_crash"] == -RewardWeights().crash
    assert info["metrics"]["crashed"] and info["metrics"]["crash_reason"] == info["crash_reason"]
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(low)


# ------------------------------------------------------------------------------ determinism
@pytest.mark.parametrize("obs_mode,randomize", [("state", False), ("ekf", False), ("ekf", True)])
def test_same_seed_same_actions_bitwise_equal(obs_mode: str, randomize: bool) -> None:
    rng = np.random.default_rng(7)
    actions = rng.uniform(-0.3, 0.3, size=(150, 4)).astype(np.float32)
    kw = dict(obs_mode=obs_mode, action_mode="residual", randomize=randomize)
    a, ra = _rollout(_make(**kw), actions, seed=11)
    b, rb = _rollout(_make(**kw), actions, seed=11)
    assert len(a) == len(b) > 50
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)
    assert ra == rb
    env = _make(**kw)  # the same env re-seeded reproduces itself too
    c, rc = _rollout(env, actions, seed=11)
    _rollout(env, actions[:20], seed=3)
    d, rd = _rollout(env, actions, seed=11)
    assert rc == rd == ra
    assert all(np.array_equal(x, y) for x, y in zip(c, d, strict=True))


def test_different_seeds_give_different_episodes() -> None:
    env = _make()
    o1, i1 = env.reset(seed=1)
    o2, i2 = env.reset(seed=2)
    assert i1["task_seed"] != i2["task_seed"]  # task_seed=None: drawn from np_random
    assert not np.array_equal(o1, o2)  # another swing direction
    env = _make(task_seed=5)
    _, i3 = env.reset(seed=1)
    _, i4 = env.reset(seed=2)
    assert i3["task_seed"] == i4["task_seed"] == 5


def test_construction_does_not_depend_on_a_seed() -> None:
    a, b = _make().unwrapped, _make().unwrapped
    assert a.observation_space == b.observation_space and a.action_space == b.action_space
    assert a.task is None  # nothing random happens before reset(seed=...)


# ------------------------------------------------------------------------------ reward
def test_reward_is_the_sum_of_its_terms() -> None:
    env = _make("slungenv/Swing-v0", action_mode="residual")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    seen = {name: 0.0 for name in REWARD_TERMS}
    for _ in range(300):
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 4))
        terms = [info[f"reward_{name}"] for name in REWARD_TERMS]
        total = 0.0
        for v in terms:
            total += v
        assert r == total
        assert math.isclose(r, math.fsum(terms), rel_tol=0, abs_tol=1e-12)
        assert info["reward_tracking"] >= 0 and info["reward_waypoint"] >= 0
        assert info["reward_proximity"] >= 0
        for name in ("effort", "smoothness", "swing", "slack", "crash"):
            assert info[f"reward_{name}"] <= 0
        for name in REWARD_TERMS:
            seen[name] = max(seen[name], abs(info[f"reward_{name}"]))
        if term or trunc:
            env.reset()
    assert seen["tracking"] > 0 and seen["effort"] > 0 and seen["smoothness"] > 0


def test_waypoint_bonus_once_per_waypoint_in_order() -> None:
    env = _make("slungenv/Swing-v0", action_mode="residual")
    env.reset(seed=0)
    bonus, n_wp = 0.0, len(env.unwrapped.task.trajectory.waypoints) - 1
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4))
        bonus += info["reward_waypoint"]
        if term or trunc:
            break
    assert bonus == pytest.approx(n_wp * RewardWeights().waypoint)  # the expert passes them all


def test_reward_weights_validation() -> None:
    with pytest.raises(ValueError, match="unknown reward weights.*valid"):
        _make(reward_weights={"trackng": 1.0})
    with pytest.raises(ValueError, match="tracking_scale"):
        RewardWeights(tracking_scale=0.0)
    env = _make(reward_weights={"effort": 0.0, "smoothness": 0.0}, action_mode="motors")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(4))
    assert info["reward_effort"] == 0.0 and info["reward_smoothness"] == 0.0


def test_proximity_term_is_linear_in_the_true_payload_error_and_reaches_zero_at_the_cap() -> None:
    env = _make("slungenv/Hover-v0", obs_mode="state", reward_weights={"proximity": 2.0})
    u = env.unwrapped
    env.reset(seed=0)
    for _ in range(30):
        _, _, _, _, info = env.step(np.zeros(4))
        err = float(np.linalg.norm(u.sim.state.x_L - u.task.flat(np.array([u.time])).x_L[0]))
        want = 2.0 * (1.0 - err / ARENA_HALF_SIZE) * u.control_dt  # default cap: the arena
        assert info["reward_proximity"] == pytest.approx(want, rel=1e-9)
    from slungenv.envs.reward import reward_terms

    def proximity(dist: float) -> float:
        w = RewardWeights(proximity=1.0, proximity_cap=0.5)
        e = np.array([0.6, 0.8, 0.0]) * dist
        z = -np.eye(3)[2]
        t = reward_terms(w, 0.01, e, z, z, np.zeros(4), np.zeros(4), np.zeros(4), False, 0, False)
        return float(t["proximity"])

    assert proximity(0.0) == pytest.approx(0.01)
    assert proximity(0.25) == pytest.approx(0.005)
    assert proximity(5.0) == 0.0  # beyond the cap: zero, never negative
    with pytest.raises(ValueError, match="proximity_cap"):
        RewardWeights(proximity_cap=0.0)


# ------------------------------------------------------------------------------ observation
@pytest.mark.parametrize("action_mode", ACTION_MODES)
def test_observations_stay_in_the_space_over_random_rollouts(action_mode: str) -> None:
    env = _make("slungenv/Swing-v0", action_mode=action_mode)
    space = env.observation_space
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=0)
    episodes = 0
    for _ in range(1500):
        a = rng.uniform(-1.2, 1.2, 4)  # beyond the bounds: clipped
        obs, _, term, trunc, _ = env.step(a)
        assert obs.dtype == np.float32 and space.contains(obs), obs
        if term or trunc:
            episodes += 1
            obs, _ = env.reset()
            assert space.contains(obs)
    assert episodes >= 2 or action_mode == "residual"


def test_observation_builder_clips_to_the_declared_bounds() -> None:
    L = ObsLayout(3, 4)
    big = np.full(3, 1e6)
    R = np.full((3, 3), 5.0)
    obs = build_observation(
        L,
        big,
        -big,
        big,
        R,
        big,
        big,
        big,
        np.zeros(3),
        np.zeros(3),
        -big,
        np.zeros((3, 3)),
        np.full(4, 7.0),
    )
    assert np.all(obs <= L.high) and np.all(obs >= L.low)
    assert np.all(np.abs(obs) == L.high)  # every entry was out of bounds and now sits on one
    # batched call gives the row-wise result
    B = build_observation(
        L,
        np.stack([big, big]),
        np.stack([-big, -big]),
        np.stack([big, big]),
        np.stack([R] * 2),
        np.stack([big] * 2),
        np.stack([big] * 2),
        np.stack([big] * 2),
        np.zeros((2, 3)),
        np.zeros((2, 3)),
        np.stack([-big] * 2),
        np.zeros((2, 3, 3)),
        np.full((2, 4), 7.0),
    )
    assert np.array_equal(B[0], obs) and np.array_equal(B[1], obs)


def test_state_observation_is_the_truth_in_the_documented_layout() -> None:
    env = _make("slungenv/Swing-v0", action_mode="residual", ref_samples=3, ref_spacing=0.05)
    u = env.unwrapped
    L = u.obs_layout
    env.reset(seed=0)
    prev = np.zeros(4)
    for k in range(120):
        a = np.full(4, 0.01 * (k % 5))
        obs, _, _, _, info = env.step(a)
        T, ref = info["truth"], info["reference"]
        k1 = u.elapsed_steps
        ahead = np.array(
            [u.task.flat(min((k1 + j * 5) * u.control_dt, u.task.duration)).x_L for j in (1, 2, 3)]
        )
        expect = {
            "payload_pos_error": T["x_L"] - ref["x_L"],
            "payload_vel_error": T["v_L"] - ref["v_L"],
            "ref_acc": ref["a_L"],
            "quad_vel": T["v_Q"],
            "rot_col1": T["R"][:, 0],
            "rot_col2": T["R"][:, 1],
            "body_rate": T["Omega"],
            "cable_dir": T["p"],
            "cable_rate": T["p_dot"],
            "ref_ahead": (ahead - T["x_L"]).reshape(-1),
            "prev_action": a,
        }
        for name, v in expect.items():
            np.testing.assert_allclose(obs[L[name].slice], v, rtol=1e-6, atol=2e-6, err_msg=name)
        assert np.allclose(ref["x_L"], u.task.flat(k1 * u.control_dt).x_L, atol=1e-12)
        prev = a
    del prev


def test_documented_table_matches_the_layout() -> None:
    doc = type(_make().unwrapped).__doc__
    L = ObsLayout(5, 4)
    for f in L.fields:
        assert f.name in doc
    start = {f.name: f.start for f in L.fields}
    assert start["payload_pos_error"] == 0 and start["ref_ahead"] == 27
    assert start["prev_action"] == 27 + 15 and L.size == 31 + 3 * 5
    for section in (
        "## Action Space",
        "## Observation Space",
        "## Rewards",
        "## Starting State",
        "## Episode End",
        "## Arguments",
        "## Version History",
    ):
        assert section in doc


# ------------------------------------------------------------------------------ actions
@pytest.mark.parametrize(
    "bad", [[np.nan, 0, 0, 0], [0, np.inf, 0, 0], [0, 0, 0], np.zeros((2, 4)), "x"]
)
def test_bad_actions_raise(bad: object) -> None:
    env = _make().unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_motor_and_wrench_maps() -> None:
    P = DEFAULT_PARAMS
    env = _make(action_mode="motors").unwrapped
    env.reset(seed=0)
    env.step(np.array([-1.0, 1.0, 0.0, 1.5]))
    np.testing.assert_allclose(
        env.sim.data.ctrl,
        [P.thrust_min, P.thrust_max, 0.5 * (P.thrust_min + P.thrust_max), P.thrust_max],
        atol=1e-12,
    )
    env = _make(action_mode="wrench").unwrapped
    env.reset(seed=0)
    M_max = moment_limits(P)
    # independent check of M_max: the best rotor pattern for +Mx is left rotors full, right off
    u = np.array([P.thrust_max, P.thrust_max, P.thrust_min, P.thrust_min])
    assert M_max[0] == pytest.approx((P.allocation_matrix @ u)[1])
    a = np.array([0.0, 0.05, -0.04, 0.1])
    env.step(a)
    f = P.f_min + 0.5 * (a[0] + 1) * (P.f_max - P.f_min)
    w = P.allocation_matrix @ env.sim.data.ctrl
    np.testing.assert_allclose(w, [f, *(a[1:] * M_max)], atol=1e-9)


def test_rate_loop_moment_is_the_documented_law_for_a_full_inertia() -> None:
    from dataclasses import replace

    from slungenv.control.gains import AttitudeGains
    from slungenv.envs.actions import RateLoop

    J = np.array([[3e-3, 2e-4, -1e-4], [2e-4, 2.5e-3, 3e-4], [-1e-4, 3e-4, 4e-3]])
    params = replace(DEFAULT_PARAMS, inertia=tuple(J.ravel()), motor_tau=0.0)
    loop = RateLoop(params, 1e-3)
    k = np.asarray(AttitudeGains().k_Omega, dtype=float)
    rng = np.random.default_rng(3)
    for _ in range(20):
        Om, Om_c = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        f = params.hover_thrust * rng.uniform(0.9, 1.1)
        u, sat = loop.thrusts(f, Om_c, Om)
        M = params.J @ (k * (Om_c - Om)) + np.cross(Om, params.J @ Om)
        want = allocation_inverse(params) @ np.r_[f, M]
        assert sat == bool(want.min() < params.thrust_min or want.max() > params.thrust_max)
        if not sat:
            np.testing.assert_allclose(u, want, rtol=0, atol=1e-12)


def test_ctbr_rate_loop_tracks_the_commanded_rate() -> None:
    env = _make(action_mode="ctbr").unwrapped
    env.reset(seed=0)
    sc = env.action_scaling
    cmd = np.array([0.8, -0.6, 0.5])
    a = sc.from_rates(DEFAULT_PARAMS.hover_thrust, cmd)
    np.testing.assert_allclose(a[1:] * np.asarray(CTBR_MAX_RATE), cmd)
    err = []
    for _ in range(40):
        _, _, term, _, info = env.step(a)
        assert not term
        err.append(np.abs(info["truth"]["Omega"] - cmd))
    err = np.array(err)
    # Rate loops of bandwidth k_Omega (30, 30, 20) 1/s behind the motors: roll and pitch settle
    # within 150 ms, yaw (less control authority per unit moment) within 400 ms; no overshoot.
    assert np.all(err[14, :2] < 0.01) and np.all(err[-1] < 0.01)
    assert np.all(np.diff(err[:, 2]) <= 1e-6)


def test_residual_zero_flies_the_expert_exactly_as_fly() -> None:
    env = _make("slungenv/Swing-v0", action_mode="residual")
    env.reset(seed=4)
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        if term or trunc:
            break
    ref = fly(env.unwrapped.task, "payload", seed=4).metrics
    m = info["metrics"]
    assert m.keys() == ref.keys()
    diff = {k: (m[k], ref[k]) for k in m if k != "controller" and m[k] != ref[k]}
    assert not diff
    assert ref["success"]


def test_residual_zero_with_the_estimator_equals_fly_with_it() -> None:
    env = _make("slungenv/Hover-v0", obs_mode="ekf", action_mode="residual")
    env.reset(seed=2)
    while True:
        _, _, term, trunc, info = env.step(np.zeros(4))
        if term or trunc:
            break
    ref = fly(env.unwrapped.task, "payload", seed=2, state_source="ekf").metrics
    m = info["metrics"]
    assert {k: m[k] for k in m if k != "controller"} == {
        k: ref[k] for k in ref if k != "controller"
    }
    assert m["state_source"] == "ekf"


def test_residual_correction_is_the_scaled_wrench() -> None:
    P = DEFAULT_PARAMS
    env = _make(action_mode="residual", residual_scale=0.1).unwrapped
    env.reset(seed=0)
    u_exp = env.expert_output.thrusts.copy()
    a = np.array([0.2, 0.1, -0.1, 0.05])
    env.step(a)
    dw = P.allocation_matrix @ (env.sim.data.ctrl - u_exp)
    scale = 0.1 * np.concatenate([[0.5 * (P.f_max - P.f_min)], moment_limits(P)])
    np.testing.assert_allclose(dw, scale * a, atol=1e-9)
    np.testing.assert_allclose(
        env.action_scaling.residual_matrix, allocation_inverse(P) * scale[None, :]
    )


def test_residual_scale_per_channel() -> None:
    # Four scales (collective, then the body moments): each wrench channel scaled by its own
    # (checked on the scaling itself: the env's first expert command is rotor-saturated).
    P = DEFAULT_PARAMS
    s = (0.1, 0.02, 0.03, 0.01)
    sc = _make(action_mode="residual", residual_scale=list(s)).unwrapped.action_scaling
    assert sc.residual_scale == s
    u0 = np.full(4, P.hover_thrust / 4)
    a = np.array([0.5, -0.4, 0.3, 0.9])
    dw = P.allocation_matrix @ (sc.residual(u0, a) - u0)
    W = np.concatenate([[0.5 * (P.f_max - P.f_min)], moment_limits(P)])
    np.testing.assert_allclose(dw, np.array(s) * W * a, atol=1e-12)
    # One number equals four equal ones, bit for bit.
    one = _make(action_mode="residual", residual_scale=0.1).unwrapped.action_scaling
    four = _make(action_mode="residual", residual_scale=[0.1] * 4).unwrapped.action_scaling
    assert np.array_equal(one.residual_matrix, four.residual_matrix)


@pytest.mark.parametrize(
    "bad",
    [
        0.0,
        -0.1,
        float("nan"),
        [0.1, 0.1, 0.1],
        [0.1, 0.0, 0.1, 0.1],
        [0.1, float("inf"), 0.1, 0.1],
        "0.1",
        True,
    ],
)
def test_bad_residual_scale_is_named(bad: object) -> None:
    with pytest.raises(ValueError, match="residual_scale"):
        gym.make("slungenv/Hover-v0", action_mode="residual", residual_scale=bad)


def test_ctbr_max_rate_is_the_rate_command_of_a_full_action() -> None:
    # A ctbr action a commands Omega_c = a * ctbr_max_rate: with the roll/pitch range 25 rad/s
    # the actions +-0.25 fly the same flight, bit for bit, as +-0.625 with the default 10 rad/s
    # (both 6.25 rad/s; the yaw range is 5 in both). One number is three equal ones.
    wide = _make(obs_mode="state", action_mode="ctbr", ctbr_max_rate=(25.0, 25.0, 5.0))
    base = _make(obs_mode="state", action_mode="ctbr")
    sc = wide.unwrapped.action_scaling
    assert sc.ctbr_max_rate == (25.0, 25.0, 5.0)
    np.testing.assert_array_equal(sc.rate_max, [25.0, 25.0, 5.0])
    np.testing.assert_array_equal(base.unwrapped.action_scaling.rate_max, CTBR_MAX_RATE)
    f, rates = sc.rates(np.array([0.1, 0.25, -0.5, 1.0]))
    np.testing.assert_array_equal(rates, [6.25, -12.5, 5.0])
    np.testing.assert_allclose(sc.from_rates(f, rates), [0.1, 0.25, -0.5, 1.0], atol=1e-15)
    c = float(sc.from_rates(DEFAULT_PARAMS.hover_thrust, np.zeros(3))[0])
    wide.reset(seed=3)
    base.reset(seed=3)
    for k in range(6):
        s = 1.0 if k % 2 == 0 else -1.0
        a_wide = np.array([c, 0.25 * s, -0.25 * s, 0.5], dtype=np.float32)
        a_base = np.array([c, 0.625 * s, -0.625 * s, 0.5], dtype=np.float32)
        o_w, r_w, *_ = wide.step(a_wide)
        o_b, r_b, *_ = base.step(a_base)
        # the observations' previous action differs (it is the action as sent); the rest not
        n = len(o_w) - 4
        np.testing.assert_array_equal(o_w[:n], o_b[:n])
    np.testing.assert_array_equal(wide.unwrapped.sim.data.qvel, base.unwrapped.sim.data.qvel)
    assert abs(wide.unwrapped.sim.data.qvel[4]) > 0.5  # the commands moved the body rate
    one = _make(obs_mode="state", action_mode="ctbr", ctbr_max_rate=8.0).unwrapped
    np.testing.assert_array_equal(one.action_scaling.rate_max, [8.0, 8.0, 8.0])


@pytest.mark.parametrize(
    "bad", [0.0, -1.0, float("nan"), float("inf"), [10.0, 10.0], [10.0, 0.0, 5.0], "10", True]
)
def test_bad_ctbr_max_rate_is_named(bad: object) -> None:
    with pytest.raises(ValueError, match="ctbr_max_rate"):
        gym.make("slungenv/Hover-v0", action_mode="ctbr", ctbr_max_rate=bad)


# ------------------------------------------------------------------------------ arguments
@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes:UserWarning")
@pytest.mark.parametrize(
    "kw,valid",
    [
        ({"obs_mode": "pixels"}, OBS_MODES),
        ({"action_mode": "thrust"}, ACTION_MODES),
        ({"render_mode": "video"}, ("human", "rgb_array")),
    ],
)
def test_unknown_modes_list_the_valid_ones(kw: dict, valid: tuple) -> None:
    with pytest.raises(ValueError) as exc:
        gym.make("slungenv/Hover-v0", **kw)
    msg = str(exc.value)
    assert repr(next(iter(kw.values()))) in msg
    assert all(v in msg for v in valid)


@pytest.mark.parametrize(
    "kw",
    [
        {"control_freq": 300.0},
        {"control_freq": -1},
        {"image_size": 2},
        {"ref_samples": 0},
        {"ref_spacing": 0.015},
        {"residual_scale": 0.0},
        {"task_seed": -1},
        {"render_size": "big"},
    ],
)
def test_bad_arguments_raise(kw: dict) -> None:
    with pytest.raises(ValueError):
        gym.make("slungenv/Hover-v0", **kw)


def test_reset_options() -> None:
    env = _make().unwrapped
    _, info = env.reset(seed=0, options={"task_seed": 3})
    assert info["task_seed"] == 3
    with pytest.raises(ValueError, match="unknown reset options.*task_seed"):
        env.reset(options={"start": 1})


def test_world_builder_wraps_the_default_and_none_restores_it() -> None:
    env = _make().unwrapped
    assert env.world_builder == env.build_world
    seen = []
    build = env.world_builder

    def world(task, params):
        seen.append((task.name, params is env.params))
        return build(task, params)

    env.world_builder = world
    env.reset(seed=0)
    assert seen == [("hover", True)] and env.sim is not None
    env.world_builder = None
    env.reset(seed=0)
    assert len(seen) == 1 and env.world_builder == env.build_world
    with pytest.raises(TypeError, match="world_builder"):
        env.world_builder = 3


def test_hover_release_angle_range_is_drawn_per_reset_and_flown() -> None:
    """A (lo, hi) release angle is drawn per reset from np_random (same seed, same angle) and
    is the angle of the simulated cable from the vertical; a fixed 60 is the default task."""
    env = _make(release_angle_deg=(10.0, 40.0)).unwrapped
    angles = []
    for seed in range(8):
        _, info = env.reset(seed=seed)
        a = info["release_angle_deg"]
        assert 10.0 <= a <= 40.0
        p = env.sim.state.p  # the simulated cable direction, not the task's record
        assert math.degrees(math.acos(-p[2])) == pytest.approx(a, abs=1e-9)
        angles.append(a)
    assert len(set(angles)) == len(angles)  # a new angle every reset
    assert env.reset(seed=3)[1]["release_angle_deg"] == angles[3]
    fixed = _make(release_angle_deg=25.0).unwrapped
    for seed in range(2):
        assert fixed.reset(seed=seed)[1]["release_angle_deg"] == 25.0
    # the default draws nothing extra: the same first observation as an explicit 60
    o1, i1 = _make().reset(seed=4)
    o2, i2 = _make(release_angle_deg=60).reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    assert i1["release_angle_deg"] == 60.0 and i1["task_seed"] == i2["task_seed"]
    start = make_task("hover", seed=i1["task_seed"]).start
    np.testing.assert_allclose(i1["truth"]["x_L"], start.x_L, atol=1e-12)


@pytest.mark.parametrize("bad", [(40.0, 10.0), 95.0, -1.0, (0.0, 90.0), "60", (1.0,), float("nan")])
def test_hover_release_angle_validation_names_the_value(bad: object) -> None:
    with pytest.raises(ValueError, match="release_angle_deg"):
        _make(release_angle_deg=bad)


def test_waypoints_aggressiveness_range_is_drawn_per_reset_and_planned() -> None:
    """A (lo, hi) aggressiveness is drawn per reset from np_random (same seed, same value) and
    the episode's reference is the course planned at it: T_min / aggressiveness long, where
    T_min is the default (aggressiveness 1) plan of the same course."""
    env = _make("slungenv/Waypoints-v0", aggressiveness=(0.75, 0.95)).unwrapped
    seen = []
    for seed in range(3):
        _, info = env.reset(seed=seed)
        a = info["aggressiveness"]
        assert 0.75 <= a <= 0.95
        fast = make_task("waypoints", seed=info["task_seed"]).trajectory.duration
        assert env.task.trajectory.duration == pytest.approx(fast / a, rel=2e-3)
        np.testing.assert_allclose(env.task.trajectory.waypoints, make_task(
            "waypoints", seed=info["task_seed"]).trajectory.waypoints)  # fmt: skip
        seen.append(a)
    assert len(set(seen)) == len(seen)
    assert env.reset(seed=1)[1]["aggressiveness"] == seen[1]
    # the default draws nothing extra: the same first observation as an explicit 1
    o1, i1 = _make("slungenv/Waypoints-v0").reset(seed=4)
    o2, i2 = _make("slungenv/Waypoints-v0", aggressiveness=1).reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    assert i1["aggressiveness"] == 1.0 and i1["task_seed"] == i2["task_seed"]


def test_waypoints_start_phase_joins_the_plan_part_way() -> None:
    """A (lo, hi) start_phase is drawn per reset from np_random after the aggressiveness (same
    seed, same value); the episode is the reset's task joined at that fraction of its plan
    (Task.from_time): the start state and the reference are the plan's from there, the
    waypoints those still ahead; a fixed phase draws nothing (the default's streams); the
    Gymnasium and stable-baselines3 checkers pass."""
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = _make("slungenv/Waypoints-v0", control_freq=50, start_phase=(0.2, 0.8)).unwrapped
    seen = []
    for seed in range(3):
        _, info = env.reset(seed=seed)
        phase, t0 = info["start_phase"], info["start_time"]
        base = make_task("waypoints", seed=info["task_seed"])
        assert 0.2 <= phase <= 0.8 and t0 == pytest.approx(phase * base.trajectory.duration)
        ref = base.flat(t0 + np.arange(3) * env.control_dt)
        np.testing.assert_allclose(env.reference_point(0).x_L, ref.x_L[0], atol=1e-9)
        np.testing.assert_allclose(env.reference_point(2).v_L, ref.v_L[2], atol=1e-9)
        np.testing.assert_allclose(info["truth"]["x_L"], ref.x_L[0], atol=1e-6)
        np.testing.assert_allclose(info["truth"]["v_L"], ref.v_L[0], atol=1e-6)
        ahead = base.trajectory.breaks[1:] > t0
        np.testing.assert_array_equal(env._wp_points, base.trajectory.waypoints[1:][ahead])
        seen.append(phase)
    assert len(set(seen)) == 3 and env.reset(seed=1)[1]["start_phase"] == seen[1]
    o1, i1 = _make("slungenv/Waypoints-v0").reset(seed=4)
    o2, i2 = _make("slungenv/Waypoints-v0", start_phase=0.0).reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    assert i1["start_time"] == 0.0 and i1["task_seed"] == i2["task_seed"]
    fixed = _make("slungenv/Waypoints-v0", start_phase=0.5)
    _, i3 = fixed.reset(seed=4)
    assert i3["task_seed"] == i1["task_seed"] and i3["start_phase"] == 0.5
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)
    found = [str(w.message) for w in caught if not issubclass(w.category, ResourceWarning)]
    assert not found, found


@pytest.mark.parametrize("bad", [(0.8, 0.2), 1.0, -0.1, (0.5, 1.0), "0.5", (0.1,), float("nan")])
def test_waypoints_start_phase_validation_names_the_value(bad: object) -> None:
    with pytest.raises(ValueError, match="start_phase"):
        _make("slungenv/Waypoints-v0", start_phase=bad)


@pytest.mark.parametrize("bad", [(0.9, 0.8), 0.0, 1.5, (0.5, 1.2), "1", (1.0,), float("nan")])
def test_waypoints_aggressiveness_validation_names_the_value(bad: object) -> None:
    with pytest.raises(ValueError, match="aggressiveness"):
        _make("slungenv/Waypoints-v0", aggressiveness=bad)


def test_task_pool_draws_fixed_tasks_each_planned_once(monkeypatch) -> None:
    """task_pool=K: every reset flies one of K fixed tasks, entry k's seed and options from
    default_rng([task_pool_seed, k]), each planned once per process (also after the 32-task
    cache dropped it, for a second env of the pool, and when another env planned it first);
    the episode's course is the one planned on its own from that task seed and options (and
    the info's aggressiveness); the same seeds give the same tasks, another pool seed other
    ones."""
    from slungenv.envs.base import SlungEnv

    built = []
    orig = SlungEnv._build_task

    def counting(self, seed, options=None):
        built.append((id(self), seed))
        return orig(self, seed, options)

    monkeypatch.setattr(SlungEnv, "_build_task", counting)
    kw = dict(aggressiveness=(0.75, 1.0), task_pool=3, task_pool_seed=901)
    env = _make("slungenv/Waypoints-v0", control_freq=50, **kw).unwrapped
    entries = [env.task_pool_entry(k) for k in range(3)]
    assert entries == [env.task_pool_entry(k) for k in range(3)]  # a pure function of k
    assert len({seed for seed, _ in entries}) == 3
    for seed in range(10):
        _, info = env.reset(seed=seed)
        k = [e[0] for e in entries].index(info["task_seed"])
        opts = entries[k][1]
        assert info["aggressiveness"] == opts.get("aggressiveness", 1.0)
        # the course planned on its own from that seed and aggressiveness
        indep = make_task("waypoints", seed=info["task_seed"], **opts)
        t = np.linspace(0.0, env.task.duration, 23)
        a, b = env.task.flat(t), indep.flat(t)
        assert a.x_L.tobytes() == b.x_L.tobytes() and a.p.tobytes() == b.p.tobytes()
        assert env.reference_point(0).x_L.tobytes() == indep.flat(np.zeros(1)).x_L[0].tobytes()
    mine = [seed for who, seed in built if who == id(env)]
    assert len(mine) == len(set(mine)) <= 3  # each entry planned at most once
    same = _make("slungenv/Waypoints-v0", **kw).unwrapped
    assert [same.task_pool_entry(k) for k in range(3)] == entries
    other = _make("slungenv/Waypoints-v0", task_pool=3, task_pool_seed=902).unwrapped
    assert {s for s, _ in (other.task_pool_entry(k) for k in range(3))}.isdisjoint(
        {s for s, _ in entries}
    )
    # more tasks than the process-wide cache holds: still one plan each (Hover: cheap tasks)
    built.clear()
    hover = _make(release_angle_deg=(10.0, 40.0), task_pool=40, task_pool_seed=903).unwrapped
    seeds = set()
    for seed in range(150):
        seeds.add(hover.reset(seed=seed)[1]["task_seed"])
    assert len(seeds) == 40  # every entry drawn in 150 resets ...
    assert len([1 for who, _ in built if who == id(hover)]) == 40  # ... each planned once
    # a second env of the same pool (a vector env's next world) plans none of them again
    twin = _make(release_angle_deg=(10.0, 40.0), task_pool=40, task_pool_seed=903).unwrapped
    for seed in range(150, 200):
        twin.reset(seed=seed)
    assert not [1 for who, _ in built if who == id(twin)]
    # an entry another env planned first (found in the 32-task cache) is kept by the pool too
    solo = _make(task_pool=1, task_pool_seed=904).unwrapped
    first = _make(task_seed=solo.task_pool_entry(0)[0]).unwrapped
    first.reset(seed=0)
    solo.reset(seed=0)
    for s in range(40):  # other tasks push it out of the 32-task cache
        _make(task_seed=10_000 + s).reset(seed=0)
    built.clear()
    solo.reset(seed=1)
    assert not [1 for who, _ in built if who == id(solo)]


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"task_pool": 0}, "task_pool"),
        ({"task_pool": 2.5}, "task_pool"),
        ({"task_pool": True}, "task_pool"),
        ({"task_pool": 3, "task_pool_seed": -1}, "task_pool_seed"),
        ({"task_pool": 3, "task_seed": 7}, "task_seed=7 fixes the task"),
    ],
)
def test_task_pool_validation_names_the_value(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _make(**kw)


def test_task_pool_entry_checks_its_index_and_the_pool() -> None:
    env = _make(task_pool=4).unwrapped
    with pytest.raises(ValueError, match="below task_pool=4"):
        env.task_pool_entry(4)
    with pytest.raises(ValueError, match="k must be an integer"):
        env.task_pool_entry(-1)
    with pytest.raises(ValueError, match="needs an env made with task_pool"):
        _make().unwrapped.task_pool_entry(0)
    from gymnasium.utils.env_checker import check_env

    check_env(_make(task_pool=4).unwrapped, skip_render_check=True)


# ------------------------------------------------------------------------------ randomisation
def test_randomization_draws_a_consistent_vehicle() -> None:
    env = _make(randomize=True, action_mode="residual").unwrapped
    ranges = RandomizationRanges()
    _, i1 = env.reset(seed=5)
    f1, p1 = dict(i1["randomization"]), env.params
    for f in fields(ranges):
        lo, hi = getattr(ranges, f.name)
        keys = [k for k in f1 if k.startswith(f.name)] if f.name == "inertia_axis" else [f.name]
        for k in keys:
            assert lo <= f1[k] <= hi
    nom = DEFAULT_PARAMS
    assert p1.m_L == pytest.approx(nom.m_L * f1["payload_mass"])
    assert p1.cable_length == pytest.approx(nom.cable_length * f1["cable_length"])
    assert p1.motor_tau == pytest.approx(nom.motor_tau * f1["motor_tau"])
    # the physics uses the drawn vehicle, the controllers the nominal one
    m = env.sim.model
    load = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
    quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, QUAD_BODY)
    assert m.body_mass[load] == pytest.approx(p1.m_L) and m.body_mass[quad] == pytest.approx(p1.m_Q)
    assert m.tendon_range[0, 1] == pytest.approx(p1.cable_length)
    assert env.expert.params is nom and env.nominal_params is nom
    assert env.sim.cable_length_now == pytest.approx(p1.cable_length, abs=1e-4)  # taut start
    np.testing.assert_allclose(env.sim.state.x_L, env.task.start.x_L, atol=1e-12)
    _, i2 = env.reset(seed=6)
    assert i2["randomization"] != f1
    _, i3 = env.reset(seed=5)
    assert i3["randomization"] == f1 and env.params == p1


def test_randomization_off_keeps_the_nominal_vehicle() -> None:
    env = _make().unwrapped
    _, info = env.reset(seed=0)
    assert env.params is DEFAULT_PARAMS and "randomization" not in info and env.draw is None


# ------------------------------------------------------------------------------ simulator
def test_step_motors_stop_on_contact_equals_single_steps() -> None:
    P = DEFAULT_PARAMS
    start = SlungState.from_payload(P, x_L=[0.0, 0.0, 0.06])  # payload 3 cm above the floor
    a, b = Simulator(P), Simulator(P)
    a.reset(start)
    b.reset(start)
    u = np.full(4, P.thrust_min)
    n_a = 0
    for _ in range(200):
        a.step_motors(u)
        n_a += 1
        if a.data.ncon:
            break
    n_b = b.step_motors(u, 200, stop_on_contact=True)
    assert 1 < n_b == n_a < 200
    assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)
    assert b.step_motors(u, 5) == 5  # without the flag it never stops early


# ------------------------------------------------------------------------------ vectorisation
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode: str) -> None:
    venv = gym.make_vec(
        "slungenv/Hover-v0",
        num_envs=2,
        vectorization_mode=mode,
        obs_mode="state",
        action_mode="motors",
    )
    try:
        obs, info = venv.reset(seed=0)
        assert obs.shape == (2, ObsLayout(5, 4).size) and obs.dtype == np.float32
        ended = np.zeros(2, bool)
        for _ in range(150):
            obs, r, term, trunc, info = venv.step(-np.ones((2, 4), np.float32))
            assert r.shape == (2,) and np.all(np.isfinite(r))
            assert venv.single_observation_space.contains(obs[0])
            ended |= term
            if ended.all():
                break
        assert ended.all()  # both fell and crashed
        assert "reward_tracking" in info
    finally:
        venv.close()


# ------------------------------------------------------------------------------ rendering
def test_render_rgb_array_and_human_without_display() -> None:
    env = _make(render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 5
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        pytest.skip("a display exists: the human viewer would open")
    env = _make(render_mode="human")
    with pytest.raises(RuntimeError, match="display|rgb_array"):
        env.reset(seed=0)


def test_image_observation() -> None:
    env = _make("slungenv/Hover-v0", obs_mode="image", image_size=40, action_mode="residual")
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"state", "image"} and obs["image"].shape == (40, 40, 3)
    assert env.observation_space.contains(obs)
    frames = [obs["image"]]
    for _ in range(12):
        obs, *_ = env.step(np.zeros(4))
        assert env.observation_space.contains(obs)
        frames.append(obs["image"])
    # a new frame every 1/30 s: ticks 0-3 share one (t = 0..0.03 s), tick 4 (0.04 s) has the next
    assert all(np.array_equal(frames[0], f) for f in frames[1:4])
    assert not np.array_equal(frames[3], frames[4])
    stats = env.unwrapped.state_source.estimator.stats
    assert stats.accepted >= 2  # the rendered images went through the detector into the EKF


def test_info_detail_off_keeps_the_minimal_keys_and_the_same_episode() -> None:
    full, lean = (_make("slungenv/Hover-v0", obs_mode="ekf").unwrapped for _ in range(2))
    lean.info_detail = False
    for env in (full, lean):
        env.reset(seed=5)
    for _ in range(30):
        o1, r1, _, _, i1 = full.step(np.zeros(4))
        o2, r2, _, _, i2 = lean.step(np.zeros(4))
        assert np.array_equal(o1, o2) and r1 == r2
        assert set(i2) == set(i1) - {"truth", "estimate", "reference"}
        assert all(i2[k] == i1[k] for k in i2)


def test_image_mode_renders_once_per_camera_frame() -> None:
    """The detector's frame is the observation's: one render per exposure, none per tick."""
    from slungenv.envs.observation import image_observation

    env = _make("slungenv/Hover-v0", obs_mode="image", action_mode="residual").unwrapped
    env.reset(seed=1)
    sim, src = env.sim, env.state_source
    sizes: list[tuple[int, int]] = []
    render = sim.render

    def counting(camera, width=None, height=None, **kw):  # noqa: ANN001, ANN202
        sizes.append((width, height))
        return render(camera, width=width, height=height, **kw)

    sim.render = counting
    before = src.diagnostics()["camera_exposures"]
    for _ in range(20):
        obs, *_ = env.step(np.zeros(4))
    exposures = src.diagnostics()["camera_exposures"] - before
    assert exposures >= 6 and len(sizes) == exposures
    assert set(sizes) == {src.image_size}
    assert np.array_equal(obs["image"], image_observation(src.frame, env.image_size))
    with pytest.raises(ValueError, match="image_size"):
        _make("slungenv/Hover-v0", obs_mode="image", image_size=481)


def test_slungenv_import_is_cheap_and_lazy() -> None:
    assert slungenv.__version__
    assert "slungenv.envs.base" not in json.loads(
        _run("import sys, json, slungenv; print(json.dumps(sorted(sys.modules)))")
    )


def test_crash_step_reward_includes_the_crash_penalty_and_terms_follow_their_formulas() -> None:
    """Env-level check of the reward table (slungenv.envs.reward docstring) from the truth and
    reference in info: tracking exp(-(d / scale)^2), swing beyond the tolerance, and on the
    crashing step the returned reward includes -w_crash."""
    w = {"crash": 23.0, "tracking_scale": 0.5, "tracking": 1.5, "swing": 0.7}
    env = _make(action_mode="motors", reward_weights=w)
    env.reset(seed=0)
    dt = env.unwrapped.control_dt
    tol = RewardWeights().swing_tolerance
    n_tracking = 0
    for _ in range(300):
        _, r, term, trunc, info = env.step(-np.ones(4))  # rotors at thrust_min: it falls
        terms = {name: info[f"reward_{name}"] for name in REWARD_TERMS}
        assert r == pytest.approx(math.fsum(terms.values()), rel=0, abs=1e-12)
        if term or trunc:
            break  # the crash step: checked below
        d = np.linalg.norm(info["truth"]["x_L"] - info["reference"]["x_L"])
        want = 1.5 * math.exp(-((d / 0.5) ** 2)) * dt
        assert terms["tracking"] == pytest.approx(want, rel=1e-9)
        n_tracking += want > 0.1 * 1.5 * dt  # the scale is exercised, not only the flat tail
        cos = np.clip(info["truth"]["p"] @ info["reference"]["p"], -1, 1)
        assert terms["swing"] == pytest.approx(
            -0.7 * max(0.0, math.acos(cos) - tol) * dt, abs=1e-15
        )
    assert term and not trunc and info["crash_reason"]
    assert n_tracking > 5
    assert info["reward_crash"] == -23.0
    assert r < -23.0 + (1.5 + RewardWeights().waypoint) * dt  # nothing else can pay for it


def test_action_clip_and_thrust_limits_equal_numpy() -> None:
    """check_action's compiled clip and limit_thrusts against np.clip and the numpy tests they
    replaced (values at, inside and beyond the bounds, signed zeros, NaN), bit for bit."""
    from slungenv.envs.actions import check_action, limit_thrusts

    rng = np.random.default_rng(2)
    edge = [-1.0, 1.0, -0.0, 0.0, np.nextafter(1.0, 2.0), np.nextafter(-1.0, -2.0)]
    for k in range(3000):
        a = rng.uniform(-1.5, 1.5, 4)
        a[rng.integers(4)] = edge[k % len(edge)]
        for arr in (a, a.astype(np.float32), a.tolist()):
            c, changed = check_action(arr, 4, clipped=True)
            want = np.asarray(arr, dtype=float).clip(-1.0, 1.0)
            assert c.dtype == np.float64 and c.tobytes() == want.tobytes()
            assert changed is bool((want != np.asarray(arr, dtype=float)).any())
        lo, hi = 0.2, 5.5
        u = rng.uniform(0.0, 6.0, 4)
        u[rng.integers(4)] = [lo, hi, lo - 1e-12, hi + 2e-12, np.nan, lo - 5e-12][k % 6]
        out = np.empty(4)
        beyond = limit_thrusts(u, lo, hi, out)
        assert out.tobytes() == np.clip(u, lo, hi).tobytes()
        assert beyond == bool((u < lo - 1e-12).any() or (u > hi + 1e-12).any())
    for bad in ([0.0, np.nan, 0.0, 0.0], [np.inf, 0, 0, 0]):
        with pytest.raises(ValueError, match="action must be finite"):
            check_action(bad, 4)


def test_motor_action_scaling_equals_the_numpy_formula_and_inverts() -> None:
    """ActionScaling.thrusts (a compiled loop) against its numpy formula ``u_lo + 0.5 (a + 1)
    (u_hi - u_lo)`` bit for bit, on single actions, batches and edges; from_thrusts inverts
    it."""
    from slungenv.envs.actions import ActionScaling
    from slungenv.params import DEFAULT_PARAMS

    sc = ActionScaling(DEFAULT_PARAMS, 0.2)
    lo, hi = DEFAULT_PARAMS.thrust_min, DEFAULT_PARAMS.thrust_max
    rng = np.random.default_rng(5)
    cases = [rng.uniform(-1.0, 1.0, 4) for _ in range(2000)]
    cases += [np.array([-1.0, 1.0, -0.0, 0.0]), rng.uniform(-1, 1, (7, 4)), np.float64(0.3)]
    for a in cases:
        got = sc.thrusts(a)
        want = lo + 0.5 * (np.asarray(a) + 1.0) * (hi - lo)
        assert got.shape == np.shape(a) and got.tobytes() == np.asarray(want).tobytes()
    assert sc.thrusts(np.array([-1.0, 1.0, 0.0, 0.0]))[:2].tolist() == [lo, hi]
    a = rng.uniform(-1, 1, 4)
    np.testing.assert_allclose(sc.from_thrusts(sc.thrusts(a)), a, rtol=0, atol=1e-12)


@pytest.mark.parametrize("obs_mode", ["state", "ekf"])
@pytest.mark.parametrize("action_mode", ["motors", "ctbr"])
def test_a_simulator_failure_ends_the_episode_with_finite_numbers(
    obs_mode: str, action_mode: str, tmp_path, monkeypatch
) -> None:
    """A MuJoCo warning in the period (a blown-up velocity) terminates the step with a
    "simulation error" crash, the crash price and finite observation, reward and info, in the
    held and the rate-loop modes (the rate loop's last command is the step's record)."""
    monkeypatch.chdir(tmp_path)  # MuJoCo appends the warning to ./MUJOCO_LOG.TXT
    env = gym.make("slungenv/Hover-v0", obs_mode=obs_mode, action_mode=action_mode).unwrapped
    env.reset(seed=0)
    a = env.action_scaling
    hover = (
        a.from_thrusts(np.full(4, a.params.hover_thrust / 4))
        if action_mode == "motors"
        else a.from_rates(a.params.hover_thrust, np.zeros(3))
    )
    env.step(hover)
    env.world.sim.data.qvel[:] = 1e11  # MuJoCo's BADQVEL at the next step
    obs, r, term, trunc, info = env.step(hover)
    assert term and not trunc
    assert info["crash_reason"].startswith("simulation error") and "BADQVEL" in info["crash_reason"]
    assert np.isfinite(obs).all() and math.isfinite(r) and r < -9.0  # the crash price, 10
    assert all(math.isfinite(info[f"reward_{k}"]) for k in REWARD_TERMS)
    m = info["metrics"]
    assert m["crashed"] and math.isfinite(m["payload_rmse_m"])
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(hover)
