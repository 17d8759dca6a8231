"""The closed loop's shared parts: what :func:`slungenv.flight.fly` and the envs both run on.

* :mod:`.sources`: state sources (truth, EKF, image) and their registry, :data:`STATE_SOURCES`.
* :mod:`.metrics`: crash reasons, the flight metrics and the estimate log with its metrics
  (the crash geometry itself is :mod:`slungenv.crash`, tested inside each compiled period).
* :mod:`.core`: :class:`~slungenv.world.core.World`, the one control-period loop, the flight
  log and the reference grid.
* :mod:`.batch`: many worlds' control periods in one compiled call over threads (the vector
  env's physics).
* :mod:`.expert`: the expert on ground truth in compiled chunks of ticks (``fly``'s loop when
  every piece of it is compiled; the same flight bit for bit).
"""

from __future__ import annotations

from slungenv.world.metrics import (
    ARENA_HALF_SIZE,
    EST_LOG_KEYS,
    NEES_BURN_IN_S,
    NEES_DOF,
    SLACK_TOLERANCE,
    completion_time,
    crash_reason,
    estimate_arrays,
    estimation_metrics,
    flight_metrics,
    log_estimate,
    nees_band,
    segment_hits_box,
)
from slungenv.world.sources import (
    STATE_SOURCES,
    StateSource,
    TruthSource,
    register_state_source,
)

__all__ = [
    "ARENA_HALF_SIZE",
    "EST_LOG_KEYS",
    "NEES_BURN_IN_S",
    "NEES_DOF",
    "SLACK_TOLERANCE",
    "STATE_SOURCES",
    "StateSource",
    "TruthSource",
    "completion_time",
    "crash_reason",
    "estimate_arrays",
    "estimation_metrics",
    "flight_metrics",
    "log_estimate",
    "nees_band",
    "register_state_source",
    "segment_hits_box",
]
