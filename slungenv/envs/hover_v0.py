"""``slungenv/Hover-v0``: recover a swinging payload and hold it at a hover point."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from slungenv.envs.base import COMMON_DOC, SlungEnv, number_or_range


class HoverEnv(SlungEnv):
    __doc__ = (
        """Hold the payload still at a hover point after releasing it from a swing.

    ## Description

    The quadrotor hovers above the target (0, 0, 1.5) m with the payload released at rest
    60 deg from the vertical in a direction set by the task seed
    (:func:`slungenv.tasks.make_task` ``"hover"``). The reference is the constant hover point;
    the policy has to damp the swing and settle the payload there. Episode: 5 s. Task success
    (``info["metrics"]["success"]``): payload within 5 cm of the target by 3 s and staying
    there, no crash.

    Hover-only argument: ``release_angle_deg`` (default 60): the release angle from the
    vertical [deg], or a ``(lo, hi)`` range drawn uniformly at every reset from the reset's
    ``np_random`` stream (a training curriculum; the published evaluations use the default).
    ``info["release_angle_deg"]`` is the episode's angle.
    """
        + COMMON_DOC
    )

    env_id = "slungenv/Hover-v0"
    task_name = "hover"

    def __init__(self, *, release_angle_deg: float | Sequence[float] = 60.0, **kwargs: Any):
        self.release_angle_range = number_or_range(
            "release_angle_deg",
            release_angle_deg,
            lambda lo, hi: 0 <= lo <= hi < 90,
            "0 <= lo <= hi < 90 (degrees)",
        )
        super().__init__(**kwargs)

    def _draw_task_options(self, draws: np.random.Generator) -> dict[str, Any]:
        lo, hi = self.release_angle_range
        # A fixed angle draws nothing, so the default env's streams are those of v0.
        angle = lo if lo == hi else float(draws.uniform(lo, hi))
        return {"cable_angle_deg": angle}

    def _info(self, reward_terms_: Any) -> dict[str, Any]:
        info = super()._info(reward_terms_)
        info["release_angle_deg"] = self.task.info["cable_angle_deg"]
        return info


__all__ = ["HoverEnv"]
