"""``slungenv/Waypoints-v0``: fly the payload through a seeded random waypoint course."""

from __future__ import annotations

from slungenv.envs.base import COMMON_DOC, SlungEnv


class WaypointsEnv(SlungEnv):
    __doc__ = (
        """Fly the payload through 4-6 random waypoints along a plan at the vehicle's limits.

    ## Description

    The course (:func:`slungenv.tasks.random_waypoints`, seeded by ``task_seed``) has 4-6
    payload waypoints in a 3 x 3 x 1 m box, 0.6-2.0 m apart; the reference is the
    minimum-6th-derivative plan through them, time-scaled to the feasibility limits, then a
    hold at the last waypoint. Episode: 10 s. Task success: no crash, payload RMSE <= 3 cm,
    every waypoint passed within 10 cm at its scheduled time, goal reached.
    ``task_seed=None`` plans a new course at every reset (0.1-0.3 s; the last 32 are cached per process).
    """
        + COMMON_DOC
    )

    env_id = "slungenv/Waypoints-v0"
    task_name = "waypoints"


__all__ = ["WaypointsEnv"]
