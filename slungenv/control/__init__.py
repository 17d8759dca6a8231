"""Controllers: payload cascade, quadrotor SO(3) controller, motor allocation."""

from slungenv.control.allocation import allocate, allocation_inverse, wrench_from_thrusts

__all__ = ["allocate", "allocation_inverse", "wrench_from_thrusts"]
