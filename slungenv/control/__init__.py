"""Controllers: payload cascade, payload-unaware quadrotor SO(3) baseline, motor allocation.

``PayloadController(params, gains).compute(state, ref, dt)`` and
``QuadrotorController(params, gains).compute(state, ref, dt)`` share one interface: a (true or
estimated) :class:`~slungenv.state.SlungState`, a :class:`ReferencePoint` (the plan's flat
outputs at one time) and the control period, returning a :class:`ControlOutput`.

Each control step is one compiled kernel (:mod:`slungenv.control.kernels`, numba) on flat
arrays: the packed state, the reference (``ReferencePoint.data``), the vehicle, the gains and
the controller's memory (``ctrl.mem``: integrals, flags, last attitude command, motor model).
"""

from slungenv.control.allocation import allocate, allocation_inverse, wrench_from_thrusts
from slungenv.control.attitude import (
    ControlOutput,
    attitude_from_thrust,
    rotation_from_b3,
    so3_moment,
)
from slungenv.control.gains import AttitudeGains, PayloadGains, QuadrotorGains
from slungenv.control.payload import AdaptivePayloadController, PayloadController
from slungenv.control.quadrotor import QuadrotorController
from slungenv.control.reference import ReferencePoint, reference_at, yaw_from_rotation
from slungenv.params import DEFAULT_PARAMS, SystemParams

CONTROLLERS = {
    "payload": PayloadController,
    "adaptive": AdaptivePayloadController,
    "quad": QuadrotorController,
}
"""Controller classes by the name the CLI and the envs use."""


def make_controller(
    name: str,
    params: SystemParams | None = None,
    gains: PayloadGains | QuadrotorGains | None = None,
) -> PayloadController | QuadrotorController:
    """``PayloadController`` for ``"payload"``, ``AdaptivePayloadController`` for ``"adaptive"``
    (with a fresh identifier of ``params``, for the flight's source to feed),
    ``QuadrotorController`` for ``"quad"`` (default tuned gains when ``gains`` is None)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; valid: {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](DEFAULT_PARAMS if params is None else params, gains)


__all__ = [
    "CONTROLLERS",
    "AdaptivePayloadController",
    "AttitudeGains",
    "ControlOutput",
    "PayloadController",
    "PayloadGains",
    "QuadrotorController",
    "QuadrotorGains",
    "ReferencePoint",
    "allocate",
    "allocation_inverse",
    "attitude_from_thrust",
    "make_controller",
    "reference_at",
    "rotation_from_b3",
    "so3_moment",
    "wrench_from_thrusts",
    "yaw_from_rotation",
]
