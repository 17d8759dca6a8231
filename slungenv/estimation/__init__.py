"""Payload estimation: cable constraint, EKF with latency replay, flight-loop estimator."""

from slungenv.estimation.cable import (
    CableDifferentiator,
    CableMeasurement,
    CableSolution,
    CableVelocity,
    pixel_to_cable,
    solve_cable,
)
from slungenv.estimation.ekf import EkfNoise, PayloadEKF, UpdateResult
from slungenv.estimation.estimator import PayloadEstimate, PayloadEstimator

__all__ = ["CableDifferentiator", "CableMeasurement", "CableSolution", "CableVelocity",
           "EkfNoise", "PayloadEKF", "PayloadEstimate", "PayloadEstimator", "UpdateResult",
           "pixel_to_cable", "solve_cable"]
