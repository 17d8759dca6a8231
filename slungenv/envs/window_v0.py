"""``slungenv/Window-v0``: swing the payload through a window lower than the cable length."""

from __future__ import annotations

from slungenv.envs.base import COMMON_DOC, SlungEnv


class WindowEnv(SlungEnv):
    __doc__ = (
        """Pass a wall through a window whose opening is lower than the cable length.

    ## Description

    A wall at x = 0.53 m with a rectangular opening lower than the cable (a hanging payload
    cannot fit); the plan swings the payload to cross it (:func:`slungenv.tasks.make_task`
    ``"window"``). Any contact with the wall (vehicle or payload) or the cable crossing it ends
    the episode. No random part (``task_seed`` is ignored). Episode: 6 s. Task success: no
    contact, goal reached.
    """
        + COMMON_DOC
    )

    env_id = "slungenv/Window-v0"
    task_name = "window"
    seeded_task = False


__all__ = ["WindowEnv"]
