"""``slungenv/Hover-v0``: recover a swinging payload and hold it at a hover point."""

from __future__ import annotations

from slungenv.envs.base import COMMON_DOC, SlungEnv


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
    """
        + COMMON_DOC
    )

    env_id = "slungenv/Hover-v0"
    task_name = "hover"


__all__ = ["HoverEnv"]
