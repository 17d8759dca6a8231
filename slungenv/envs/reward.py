"""Reward of the slungenv environments: named terms that sum to the reward.

Per control step of length ``dt`` (so an episode's return does not depend on the control rate):

===============  ===========================================================================
term             value
===============  ===========================================================================
``tracking``     ``+w_tracking exp(-(|x_L - x_L,ref| / tracking_scale)^2) dt``
``proximity``    ``+w_proximity (1 - min(|x_L - x_L,ref|, proximity_cap) / proximity_cap) dt``:
                 a linear pull towards the reference that keeps its slope metres away, where
                 the tracking term is flat (off by default; the from-scratch RL baselines turn
                 it on). Positive and bounded like ``tracking``, so surviving far away is still
                 worth more than crashing: a negative distance penalty teaches a policy that
                 has drifted off to end the episode early
``waypoint``     ``+w_waypoint`` for each waypoint the payload passes this step (within
                 ``waypoint_radius`` of it, in order; the start point does not count)
``effort``       ``-w_effort mean_i(((u_i - u_hover) / (u_max - u_min))^2) dt``, u = commanded
                 rotor thrusts
``smoothness``   ``-w_smoothness mean_j((a_j - a_prev,j)^2 / 4) dt``, a = normalised action
``swing``        ``-w_swing max(0, angle(p, p_ref) - swing_tolerance) dt``: swing beyond the
                 plan's own cable angle (the swing task plans large angles on purpose)
``slack``        ``-w_slack dt`` when the cable is slack at the end of the step
``crash``        ``-w_crash`` on the step that ends the episode by a crash
===============  ===========================================================================

The tracking term is positive and bounded, so surviving is worth more than crashing early; the
crash penalty adds a fixed price. All terms use the ground truth (the reward is the task's
measure, not something the vehicle senses). :func:`reward_terms` is pure numpy and works on
arrays with a leading batch shape.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

import numpy as np

from slungenv.world.metrics import ARENA_HALF_SIZE

REWARD_TERMS = (
    "tracking",
    "proximity",
    "waypoint",
    "effort",
    "smoothness",
    "swing",
    "slack",
    "crash",
)
"""Names of the terms, in summation order (``info["reward_<name>"]``)."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights and scales of the reward terms (module docstring). All finite, >= 0.

    Attributes:
        tracking: weight of the tracking term [1/s].
        tracking_scale: distance at which the tracking term has fallen to 1/e [m] (> 0).
        proximity: weight of the linear proximity term [1/s].
        proximity_cap: distance at which the proximity term reaches 0 [m] (> 0); default the
            arena's half size (:data:`slungenv.world.metrics.ARENA_HALF_SIZE`), so the term has its
            slope wherever a payload can be before the episode ends.
        waypoint: bonus per waypoint passed.
        waypoint_radius: distance that counts as passing a waypoint [m] (> 0).
        effort: weight of the thrust-effort penalty [1/s].
        smoothness: weight of the action-change penalty [1/s].
        swing: weight of the excess-swing penalty [1/(rad s)].
        swing_tolerance: cable-angle deviation from the plan that is free [rad].
        slack: weight of the slack-cable penalty [1/s].
        crash: penalty for a crash.
    """

    tracking: float = 1.0
    tracking_scale: float = 0.2
    proximity: float = 0.0
    proximity_cap: float = ARENA_HALF_SIZE
    waypoint: float = 0.5
    waypoint_radius: float = 0.15
    effort: float = 0.5
    smoothness: float = 0.5
    swing: float = 1.0
    swing_tolerance: float = math.radians(15.0)
    slack: float = 1.0
    crash: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError(f"reward weight {f.name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {f.name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, f.name, v)
        for name in ("tracking_scale", "proximity_cap", "waypoint_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"reward weight {name} must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_overrides(cls, overrides: Mapping[str, float] | RewardWeights | None) -> RewardWeights:
        """Defaults with some entries replaced (unknown names -> ValueError listing valid ones)."""
        if overrides is None:
            return cls()
        if isinstance(overrides, RewardWeights):
            return overrides
        if not isinstance(overrides, Mapping):
            raise TypeError(
                f"reward_weights must be a mapping or RewardWeights, got {type(overrides).__name__}"
            )
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(overrides) - set(valid))
        if unknown:
            raise ValueError(f"unknown reward weights {unknown}; valid: {valid}")
        return replace(cls(), **dict(overrides))


def reward_terms(
    w: RewardWeights,
    dt: float,
    e_x: np.ndarray,
    p: np.ndarray,
    p_ref: np.ndarray,
    thrust_dev: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    slack: np.ndarray | bool,
    waypoints_passed: np.ndarray | int,
    crashed: np.ndarray | bool,
) -> dict[str, np.ndarray]:
    """Every term of the module docstring (batched over leading axes).

    Args:
        w: weights.
        dt: control period [s].
        e_x: payload position error to the reference [m], ``B + (3,)``.
        p, p_ref: true and planned cable directions, ``B + (3,)``.
        thrust_dev: ``(u - u_hover) / (u_max - u_min)`` of the rotor commands, ``B + (4,)``.
        action, prev_action: normalised actions, ``B + (A,)``.
        slack: cable slack at the end of the step, ``B``.
        waypoints_passed: number of waypoints passed this step, ``B``.
        crashed: the step ended in a crash, ``B``.
    """
    # sum(...) * (1 / n) instead of mean and minimum/maximum instead of clip: same values, a
    # fraction of numpy's per-call overhead on the tiny arrays of a single env.
    dist2 = np.sum(e_x * e_x, axis=-1)
    cosang = np.minimum(np.maximum(np.sum(p * p_ref, axis=-1), -1.0), 1.0)
    excess = np.maximum(np.arccos(cosang) - w.swing_tolerance, 0.0)
    da = action - prev_action
    return {
        "tracking": w.tracking * np.exp(-dist2 / w.tracking_scale**2) * dt,
        "proximity": w.proximity
        * (1.0 - np.minimum(np.sqrt(dist2), w.proximity_cap) / w.proximity_cap)
        * dt,
        "waypoint": w.waypoint * np.asarray(waypoints_passed, dtype=float),
        "effort": -w.effort
        * np.sum(thrust_dev * thrust_dev, axis=-1)
        * (dt / thrust_dev.shape[-1]),
        "smoothness": -w.smoothness * np.sum(da * da, axis=-1) * (0.25 * dt / da.shape[-1]),
        "swing": -w.swing * excess * dt,
        "slack": -w.slack * np.asarray(slack, dtype=float) * dt,
        "crash": -w.crash * np.asarray(crashed, dtype=float),
    }


def total_reward(terms: Mapping[str, np.ndarray]) -> np.ndarray:
    """Sum of the terms in :data:`REWARD_TERMS` order (the order ``info`` lists them in)."""
    total = np.zeros_like(np.asarray(terms[REWARD_TERMS[0]], dtype=float))
    for name in REWARD_TERMS:
        total = total + terms[name]
    return total


__all__ = ["REWARD_TERMS", "RewardWeights", "reward_terms", "total_reward"]
