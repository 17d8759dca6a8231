"""Gymnasium environments: one per task, registered under the ``slungenv/`` namespace.

======================  ====================================  =======================================
id                      class                                 task
======================  ====================================  =======================================
``slungenv/Hover-v0``      :class:`~.hover_v0.HoverEnv`          hold the payload still, recover a swing
``slungenv/Waypoints-v0``  :class:`~.waypoints_v0.WaypointsEnv`  fly the payload through waypoints
``slungenv/Swing-v0``      :class:`~.swing_v0.SwingEnv`          large planned cable angles
``slungenv/Window-v0``     :class:`~.window_v0.WindowEnv`        pass the payload through a window
======================  ====================================  =======================================

Registration happens on ``import slungenv`` (it only records entry-point strings: no model is
built and this module imports nothing heavy). Two other ways work without importing slungenv
first: ``gym.make("slungenv:slungenv/Hover-v0")`` (Gymnasium imports the module before the
``:``), or calling :func:`register_envs` yourself.

Gymnasium >= 1.0 removed the ``gymnasium.envs`` entry-point plugin loading of gym 0.2x, so the
``[project.entry-points."gymnasium.envs"]`` table in ``pyproject.toml`` is not read by Gymnasium
1.4; it names :func:`register_envs` for tools that still scan that group.
"""

from __future__ import annotations

ENV_IDS: dict[str, str] = {
    "slungenv/Hover-v0": "slungenv.envs.hover_v0:HoverEnv",
    "slungenv/Waypoints-v0": "slungenv.envs.waypoints_v0:WaypointsEnv",
    "slungenv/Swing-v0": "slungenv.envs.swing_v0:SwingEnv",
    "slungenv/Window-v0": "slungenv.envs.window_v0:WindowEnv",
}
"""Entry point of every registered id."""

VECTOR_ENTRY_POINTS: dict[str, str] = {
    "slungenv/Hover-v0": "slungenv.envs.vector:HoverVectorEnv",
    "slungenv/Waypoints-v0": "slungenv.envs.vector:WaypointsVectorEnv",
    "slungenv/Swing-v0": "slungenv.envs.vector:SwingVectorEnv",
    "slungenv/Window-v0": "slungenv.envs.vector:WindowVectorEnv",
}
"""Native vector env of every id (:mod:`slungenv.envs.vector`), for
``gymnasium.make_vec(id, num_envs, vectorization_mode="vector_entry_point")``."""


def register_envs() -> None:
    """Register every slungenv id with Gymnasium (idempotent; builds nothing).

    ``max_episode_steps`` is each task's episode duration at the default control rate
    (:data:`slungenv.envs.episode.EPISODE_STEPS`); the envs also truncate themselves at that
    duration at any control rate (see :class:`slungenv.envs.base.SlungEnv`).
    """
    from gymnasium.envs.registration import register, registry

    from slungenv.envs.episode import EPISODE_STEPS

    for env_id, entry_point in ENV_IDS.items():
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point=entry_point,
            max_episode_steps=EPISODE_STEPS[env_id],
            vector_entry_point=VECTOR_ENTRY_POINTS[env_id],
        )


__all__ = ["ENV_IDS", "VECTOR_ENTRY_POINTS", "register_envs"]
