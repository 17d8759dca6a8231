"""The expert and the payload-unaware baseline as policies acting through the env's
observation: they reproduce ``fly``'s flights when given the same information."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from baselines import ExpertPolicy, QuadBaselinePolicy
from slungenv.flight import fly

# Metrics compared between a policy flight and fly (the rest are labels or identical by design).
NUMERIC = (
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "final_err_m",
    "max_tilt_deg",
    "min_tension_N",
    "slack_fraction",
)


class ObservedTruth:
    """fly's truth source, cut to what the observation carries: no tension, no motor states
    (the policy rebuilds the state from the observation, which has neither)."""

    name = "observed_truth"

    def reset(self, sim, task, rng) -> None:  # noqa: ANN001
        pass

    def __call__(self, sim, truth, last, t):  # noqa: ANN001, ANN204
        s = truth.copy()
        s.tension, s.motor_thrusts = float("nan"), None
        return s


def _fly_policy(env, policy, seed: int) -> dict:
    obs, _ = env.reset(seed=seed)
    state, start = None, True
    while True:
        a, state = policy.predict(obs, state=state, episode_start=np.array([start]))
        start = False
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            return info["metrics"]


def _close(m: dict, ref: dict, rtol: float, atol: float) -> None:
    for k in NUMERIC:
        assert m[k] == pytest.approx(ref[k], rel=rtol, abs=atol), (k, m[k], ref[k])
    assert m["crashed"] == ref["crashed"] and m["success"] == ref["success"]
    assert m["waypoint_errors_m"] == pytest.approx(ref["waypoint_errors_m"], rel=rtol, abs=atol)


@pytest.mark.parametrize(
    "env_id,controller,policy_cls",
    [
        ("slungenv/Swing-v0", "payload", ExpertPolicy),
        ("slungenv/Hover-v0", "payload", ExpertPolicy),
        ("slungenv/Swing-v0", "quad", QuadBaselinePolicy),
    ],
)
def test_policy_through_the_env_reproduces_fly(env_id: str, controller: str, policy_cls) -> None:
    env = gym.make(env_id, obs_mode="state", action_mode="motors")
    m = _fly_policy(env, policy_cls(env), seed=1)
    ref = fly(env.unwrapped.task, controller, seed=1, state_source=ObservedTruth()).metrics
    # the only difference is the float32 rounding of the observation (~1e-7 relative)
    _close(m, ref, rtol=1e-4, atol=1e-6)


def test_expert_with_the_estimator_reproduces_fly_with_it() -> None:
    env = gym.make("slungenv/Hover-v0", obs_mode="ekf", action_mode="motors")
    m = _fly_policy(env, ExpertPolicy(env), seed=3)
    ref = fly(env.unwrapped.task, "payload", seed=3, state_source="ekf").metrics
    _close(m, ref, rtol=1e-3, atol=1e-5)
    assert ref["success"]


def test_wrench_mode_flies_the_same_commands_as_motors_mode() -> None:
    runs = {}
    for mode in ("motors", "wrench"):
        env = gym.make("slungenv/Swing-v0", obs_mode="state", action_mode=mode)
        runs[mode] = _fly_policy(env, ExpertPolicy(env), seed=0)
    _close(runs["wrench"], runs["motors"], rtol=1e-5, atol=1e-7)


def test_expert_in_ctbr_mode_flies_the_swing_task() -> None:
    env = gym.make("slungenv/Swing-v0", obs_mode="state", action_mode="ctbr")
    m = _fly_policy(env, ExpertPolicy(env), seed=0)
    assert m["success"] and m["payload_rmse_m"] < 0.005 and m["max_swing_deg"] > 60


def test_state_from_observation_is_the_truth_to_float32() -> None:
    env = gym.make("slungenv/Swing-v0", obs_mode="state", action_mode="residual")
    pol = ExpertPolicy(env)
    obs, info = env.reset(seed=0)
    for _ in range(150):
        obs, _, _, _, info = env.step(np.zeros(4))
    s = pol.state_from_observation(obs)
    T = info["truth"]
    for name, tol in (
        ("x_L", 2e-6),
        ("v_L", 4e-6),
        ("p", 1e-6),
        ("p_dot", 4e-6),
        ("R", 1e-6),
        ("Omega", 4e-6),
        ("v_Q", 4e-6),
    ):
        np.testing.assert_allclose(getattr(s, name), T[name], atol=tol, err_msg=name)
    np.testing.assert_allclose(s.R.T @ s.R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(s.x_Q, T["x_Q"], atol=1e-4)  # taut: x_L - l p (stretch < 0.1 mm)


def test_residual_mode_and_interface_errors() -> None:
    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="residual")
    obs, _ = env.reset(seed=0)
    a, state = ExpertPolicy(env).predict(obs, state="s")
    assert np.array_equal(a, np.zeros(4)) and a.dtype == np.float32 and state == "s"
    with pytest.raises(ValueError, match="residual"):
        QuadBaselinePolicy(env)
    with pytest.raises(TypeError, match="slungenv env"):
        ExpertPolicy(gym.make("CartPole-v1"))
    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="motors")
    pol = ExpertPolicy(env)
    obs, _ = env.reset(seed=0)
    a1, _ = pol.predict(obs[None])
    assert a1.shape == (1, 4)
    with pytest.raises(ValueError, match="shape"):
        pol.predict(np.stack([obs, obs]))
    bad = obs.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        pol.predict(bad)


def test_policy_resets_its_controller_at_each_episode() -> None:
    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="motors", task_seed=0)
    pol = ExpertPolicy(env)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=9)
        acts = []
        for _ in range(60):
            a, _ = pol.predict(obs)  # no episode_start given: the env's step count tells
            acts.append(a)
            obs, *_ = env.step(a)
        runs.append(np.array(acts))
    assert np.array_equal(runs[0], runs[1])


def test_oracle_expert_is_the_expert_on_nominal_episodes_and_uses_the_drawn_vehicle() -> None:
    from baselines import OracleExpertPolicy
    from slungenv.evaluate import make_env

    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="motors")
    assert _fly_policy(env, OracleExpertPolicy(env), seed=2) == _fly_policy(
        env, ExpertPolicy(env), seed=2
    )
    with pytest.raises(ValueError, match="residual"):
        OracleExpertPolicy(gym.make("slungenv/Hover-v0", action_mode="residual"))
    # A lighter payload on a longer cable: the nominal expert is off, the told one is not.
    env = make_env(
        "slungenv/Waypoints-v0",
        obs_mode="state",
        action_mode="motors",
        randomization={"payload_mass": [0.7, 0.7], "cable_length": [1.1, 1.1]},
    )
    oracle = OracleExpertPolicy(env)
    m_oracle = _fly_policy(env, oracle, seed=0)
    u = env.unwrapped
    assert oracle.controller.params == u.params != u.nominal_params
    assert u.params.m_L == pytest.approx(0.7 * u.nominal_params.m_L)
    m_nominal = _fly_policy(env, ExpertPolicy(env), seed=0)
    assert not m_oracle["crashed"] and not m_nominal["crashed"]
    assert m_oracle["payload_rmse_m"] < 0.1 * m_nominal["payload_rmse_m"]  # 0.55 vs 12.6 cm
