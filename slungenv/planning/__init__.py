"""Payload trajectory planning: minimum-6th-derivative QP (OSQP), time scaling and allocation,
and the exact differential-flatness map."""

from slungenv.planning.flatness import FlatOutputs, flat_outputs
from slungenv.planning.jet import Jet

__all__ = ["FlatOutputs", "Jet", "flat_outputs"]
