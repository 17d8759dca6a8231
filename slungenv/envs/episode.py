"""Episode lengths of the registered environments (plain constants: importing this is free).

Every episode of an id lasts the same time, so ``max_episode_steps`` (Gymnasium's TimeLimit) is
exact at the default control rate. The task's reference holds its goal after the plan ends; a
plan must end at least :data:`MIN_HOLD_S` before the episode does (checked when the task is
built).
"""

from __future__ import annotations

DEFAULT_CONTROL_FREQ = 100.0
"""Default control rate [Hz]; ``max_episode_steps`` is counted at this rate."""

MIN_HOLD_S = 0.5
"""Shortest hold at the goal after the plan [s] (a longer plan is rejected)."""

EPISODE_SECONDS: dict[str, float] = {
    "slungenv/Hover-v0": 5.0,
    "slungenv/Waypoints-v0": 10.0,
    "slungenv/Swing-v0": 6.0,
    "slungenv/Window-v0": 6.0,
}
"""Episode duration per id [s]."""

EPISODE_STEPS: dict[str, int] = {
    k: int(round(v * DEFAULT_CONTROL_FREQ)) for k, v in EPISODE_SECONDS.items()
}
"""``max_episode_steps`` per id (the duration at :data:`DEFAULT_CONTROL_FREQ`)."""

__all__ = ["DEFAULT_CONTROL_FREQ", "EPISODE_SECONDS", "EPISODE_STEPS", "MIN_HOLD_S"]
