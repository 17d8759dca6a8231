"""``slungenv/Swing-v0``: an out-and-back plan whose cable angle peaks above 60 deg."""

from __future__ import annotations

from slungenv.envs.base import COMMON_DOC, SlungEnv


class SwingEnv(SlungEnv):
    __doc__ = (
        """Track an aggressive out-and-back payload plan with a cable angle above 60 deg.

    ## Description

    Out 2 m and back with a 0.3 m dip at each pass (:data:`slungenv.tasks.SWING_WAYPOINTS`),
    planned at the limits, so the planned cable angle peaks above 60 deg. The task has no
    random part (``task_seed`` is ignored). Episode: 6 s. Task success: no crash, flown cable
    angle >= 55 deg, payload RMSE <= 2 cm, cable taut throughout.
    """
        + COMMON_DOC
    )

    env_id = "slungenv/Swing-v0"
    task_name = "swing"
    seeded_task = False


__all__ = ["SwingEnv"]
