"""``slungenv/Waypoints-v0``: fly the payload through a seeded random waypoint course."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from slungenv.envs.base import COMMON_DOC, SlungEnv, number_or_range
from slungenv.tasks import Task
from slungenv.world.core import ReferenceGrid, reference_grid


class WaypointsEnv(SlungEnv):
    __doc__ = (
        """Fly the payload through 4-6 random waypoints along a plan at the vehicle's limits.

    ## Description

    The course (:func:`slungenv.tasks.random_waypoints`, seeded by ``task_seed``) has 4-6
    payload waypoints in a 3 x 3 x 1 m box, 0.6-2.0 m apart; the reference is the
    minimum-6th-derivative plan through them, time-scaled to the feasibility limits, then a
    hold at the last waypoint. Episode: 10 s. Task success: no crash, payload RMSE <= 3 cm,
    every waypoint passed within 10 cm at its scheduled time, goal reached.
    ``task_seed=None`` plans a new course at every reset (0.1-0.3 s; the last 32 are cached per
    process); ``task_pool=K`` draws one of K fixed courses instead, each planned once per process
    (for training: a pooled reset costs milliseconds, not a plan;
    ``docs/results/bench/reset_cost.py``).

    Waypoints-only argument: ``aggressiveness`` (default 1: at the limits): the plan flies in
    ``T_min / aggressiveness`` (:func:`slungenv.planning.plan_trajectory`), or a ``(lo, hi)``
    range drawn uniformly at every reset from the reset's ``np_random`` stream (a training
    curriculum; the published evaluations use the default). The slowest course at 1 lasts
    about 6.2 s, so values below about 0.7 can make a plan longer than the episode (a
    ValueError at that reset naming the seed). ``info["aggressiveness"]`` is the episode's.

    ``start_phase`` (default 0: the start of the plan): the episode joins the plan at this
    fraction of its duration, on the plan's own state there (payload and cable state,
    attitude, body rate and rotor thrusts: :meth:`slungenv.tasks.Task.from_time`), or a
    ``(lo, hi)`` range in ``[0, 1)`` drawn uniformly at every reset from the reset's stream
    after the aggressiveness: reference state initialisation (Peng et al. 2018, DeepMimic), a
    training curriculum that shows a policy every part of the plan at speed, not only the
    first seconds it survives; the published evaluations start at 0. The episode keeps its
    length (it ends after a longer hold at the goal); its waypoints are those still ahead.
    ``info["start_phase"]`` and ``info["start_time"]`` (seconds into the plan) are the
    episode's.
    """
        + COMMON_DOC
    )

    env_id = "slungenv/Waypoints-v0"
    task_name = "waypoints"

    def __init__(
        self,
        *,
        aggressiveness: float | Sequence[float] = 1.0,
        start_phase: float | Sequence[float] = 0.0,
        **kwargs: Any,
    ):
        self.aggressiveness_range = number_or_range(
            "aggressiveness", aggressiveness, lambda lo, hi: 0 < lo <= hi <= 1, "0 < lo <= hi <= 1"
        )
        self.start_phase_range = number_or_range(
            "start_phase", start_phase, lambda lo, hi: 0 <= lo <= hi < 1, "0 <= lo <= hi < 1"
        )
        self._start_phase = 0.0
        self._start_time = 0.0
        super().__init__(**kwargs)

    def _draw_task_options(self, draws: np.random.Generator) -> dict[str, Any]:
        lo, hi = self.aggressiveness_range
        # A fixed value draws nothing, so the default env's streams are those of v0.
        value = lo if lo == hi else float(draws.uniform(lo, hi))
        if value == 1.0:  # the default task (and its cache key)
            return {}
        return {"aggressiveness": value}

    def _join_task(
        self, task: Task, ref: ReferenceGrid, draws: np.random.Generator
    ) -> tuple[Task, ReferenceGrid]:
        lo, hi = self.start_phase_range
        # A fixed phase draws nothing, so the default env's streams are those without it.
        phase = lo if lo == hi else float(draws.uniform(lo, hi))
        self._start_phase, self._start_time = phase, 0.0
        if phase == 0.0:
            return task, ref
        joined = task.from_time(phase * task.trajectory.duration)
        self._start_time = float(joined.info.get("from_time", 0.0))
        return joined, reference_grid(joined, self.control_dt, len(ref))

    @property
    def episode_aggressiveness(self) -> float:
        """The aggressiveness of the current episode's plan (the range's low end before the
        first reset)."""
        if self.task_options_drawn is None:
            return self.aggressiveness_range[0]
        return float(self.task_options_drawn.get("aggressiveness", 1.0))

    def _info(self, reward_terms_: Any) -> dict[str, Any]:
        info = super()._info(reward_terms_)
        info["aggressiveness"] = self.episode_aggressiveness
        info["start_phase"] = self._start_phase
        info["start_time"] = self._start_time
        return info


__all__ = ["WaypointsEnv"]
