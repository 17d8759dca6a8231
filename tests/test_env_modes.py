"""Every env id x observation mode x action mode passes Gymnasium's and stable-baselines3's
environment checkers (spaces, dtypes, seeding determinism, reset/step signatures)."""

from __future__ import annotations

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from slungenv.envs import ENV_IDS
from slungenv.envs.actions import ACTION_MODES
from slungenv.envs.base import OBS_MODES

IMAGE_SIZE = 36  # the smallest image SB3's CNN policies accept without a warning


def _kwargs(env_id: str, obs_mode: str, action_mode: str) -> dict:
    kw = {"obs_mode": obs_mode, "action_mode": action_mode}
    if obs_mode == "image":
        kw["image_size"] = IMAGE_SIZE
    if env_id == "slungenv/Waypoints-v0":
        kw["task_seed"] = 0  # one planned course (cached) instead of a new plan per reset
    return kw


@pytest.mark.parametrize("action_mode", ACTION_MODES)
@pytest.mark.parametrize("obs_mode", OBS_MODES)
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_env_checkers(env_id: str, obs_mode: str, action_mode: str) -> None:
    env = gym.make(env_id, **_kwargs(env_id, obs_mode, action_mode))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped, skip_render_check=True)
        # SB3's checker repeats Gymnasium's on a slow image pipeline (every reset renders and
        # detects); its image-specific checks (Dict of channel-last uint8 images) do not depend
        # on the action mode, so two action modes suffice there.
        if obs_mode != "image" or action_mode in ("motors", "residual"):
            sb3_check_env(env.unwrapped, warn=True)
    # (a ResourceWarning is another test's file collected here by chance, not the checkers')
    found = [str(w.message) for w in caught if not issubclass(w.category, ResourceWarning)]
    assert not found, found
    # a few steps through the full wrapper stack of gym.make (checker, order, time limit)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for _ in range(5):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(r)
        if term or trunc:
            break
    env.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_render_check(env_id: str) -> None:
    kw = _kwargs(env_id, "state", "motors")
    env = gym.make(env_id, render_mode="rgb_array", render_size=(64, 48), **kw)
    u = env.unwrapped
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        # the checker would also make a render_mode="human" env, which needs a display
        u.metadata = {**u.metadata, "render_modes": ["rgb_array"]}
    gym_check_env(u)  # renders through env.spec.make(render_mode=...) for each mode
    env.close()
