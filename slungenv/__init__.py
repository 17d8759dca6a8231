"""slungenv: aggressive quadrotor flight with a cable-suspended payload.

Data flow (one subpackage per role):
    params -> model -> sim -> sensors -> estimation -> envs (observation)
    tasks -> planning -> control -> sim (actuators)
"""

from __future__ import annotations

from typing import Any

from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState

__version__ = "0.1.0"

__all__ = ["DEFAULT_PARAMS", "Simulator", "SlungState", "SystemParams", "__version__"]

# Gymnasium ids slungenv/Hover-v0 etc.: registration records entry points only (cheap).
from slungenv.envs import register_envs as _register_envs  # noqa: E402

_register_envs()


def __getattr__(name: str) -> Any:
    # Lazy: importing slungenv stays cheap (no MuJoCo model compiled on import).
    if name == "Simulator":
        from slungenv.sim import Simulator

        return Simulator
    raise AttributeError(f"module 'slungenv' has no attribute {name!r}")
