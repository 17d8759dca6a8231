"""Payload trajectory planning (MODEL.md, Planning and Differential flatness).

* :func:`plan_trajectory`: waypoints -> minimum-6th-derivative :class:`PayloadTrajectory`
  (order-11 segments, OSQP), scaled in time to :class:`FeasibilityLimits`, optionally with
  re-allocated segment durations.
* :func:`flat_outputs`: the exact differential-flatness map x_L^(0..6) -> states and inputs
  (:class:`FlatOutputs`), the controller's feed-forward.
"""

from slungenv.planning.flatness import FlatOutputs, flat_outputs
from slungenv.planning.jet import Jet
from slungenv.planning.planner import nominal_durations, plan_trajectory
from slungenv.planning.timescale import (
    CONSTRAINTS,
    FeasibilityLimits,
    FeasibilityReport,
    allocate_durations,
    check_feasibility,
    find_time_scale,
)
from slungenv.planning.trajectory import PayloadTrajectory

__all__ = [
    "CONSTRAINTS",
    "FeasibilityLimits",
    "FeasibilityReport",
    "FlatOutputs",
    "Jet",
    "PayloadTrajectory",
    "allocate_durations",
    "check_feasibility",
    "find_time_scale",
    "flat_outputs",
    "nominal_durations",
    "plan_trajectory",
]
