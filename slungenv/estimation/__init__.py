"""Payload estimation: cable constraint, EKF with latency replay, flight-loop estimator, vehicle
filter and the sensing loop of a flight (:class:`EstimatorSource`)."""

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
from slungenv.estimation.loop import EstimatorSource
from slungenv.estimation.vehicle import VehicleFilter, VehicleFilterNoise

__all__ = [
    "CableDifferentiator",
    "CableMeasurement",
    "CableSolution",
    "CableVelocity",
    "EkfNoise",
    "EstimatorSource",
    "PayloadEKF",
    "PayloadEstimate",
    "PayloadEstimator",
    "UpdateResult",
    "VehicleFilter",
    "VehicleFilterNoise",
    "pixel_to_cable",
    "solve_cable",
]
