"""Policies for the slungenv environments, all behind one SB3-style ``predict`` interface.

* :class:`~baselines.policies.ExpertPolicy`: the geometric payload cascade (the expert);
* :class:`~baselines.policies.OracleExpertPolicy`: the expert told each episode's true vehicle
  (a privileged upper bound for mismatch evaluations);
* :class:`~baselines.policies.AdaptiveExpertPolicy`: the expert on the payload mass and cable
  length it identifies in flight;
* :class:`~baselines.policies.QuadBaselinePolicy`: the payload-unaware SE(3) controller;
* :class:`~baselines.sb3.SB3Policy`: a trained stable-baselines3 checkpoint (imported lazily:
  it needs the ``rl`` extra).
"""

from __future__ import annotations

from typing import Any

from baselines.policies import (
    AdaptiveExpertPolicy,
    ExpertPolicy,
    OracleExpertPolicy,
    QuadBaselinePolicy,
)

__all__ = [
    "AdaptiveExpertPolicy",
    "ExpertPolicy",
    "OracleExpertPolicy",
    "QuadBaselinePolicy",
    "SB3Policy",
]


def __getattr__(name: str) -> Any:
    if name == "SB3Policy":
        from baselines.sb3 import SB3Policy

        return SB3Policy
    raise AttributeError(f"module 'baselines' has no attribute {name!r}")
