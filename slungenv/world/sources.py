"""State sources: what the controller (or a policy) is told the state is.

The controller sees the state through a *state source*: ``"truth"`` (the simulator's exact
state), ``"ekf"`` (IMU, motion-capture pose and the fisheye camera's projected tag centre with
noise, outliers, dropouts and latency -> cable constraint -> payload EKF) or ``"image"`` (the
same with MuJoCo renders of the downward camera through the tag detector); the last two are
:class:`slungenv.estimation.loop.EstimatorSource` (its docstring gives the sensor schedule).
Others plug in with :func:`register_state_source` (a factory returning an object with
``reset(sim, task, rng)`` and ``__call__(sim, truth, last, t) -> SlungState``, ``last`` being the
previous :class:`~slungenv.control.ControlOutput` or None). Optional hooks of a source:
``sense(sim)``, called after every physics step (sensors at their own rates); ``estimate``, a
:class:`~slungenv.estimation.PayloadEstimate` after each call (then the estimate is logged and
scored against the truth); ``diagnostics()``, counters merged into the metrics; a
``latency_compensation`` attribute (``fly(latency_compensation=False)``). The task metrics always
score the true state.

:data:`STATE_SOURCES` is the one registry: :func:`slungenv.flight.fly` and the envs' observation
modes (:data:`slungenv.envs.base.STATE_SOURCE_OF_MODE`) look sources up in it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from slungenv.control import ControlOutput
    from slungenv.state import SlungState
    from slungenv.tasks import Task


class StateSource(Protocol):
    """What the controller is told the state is (truth, or an estimator's output)."""

    name: str

    def reset(self, sim: Any, task: Task, rng: np.random.Generator) -> None: ...

    def __call__(
        self, sim: Any, truth: SlungState, last: ControlOutput | None, t: float
    ) -> SlungState: ...


class TruthSource:
    """The simulator's exact state (including the actual motor thrusts).

    With an ``identifier`` (:class:`~slungenv.estimation.identification.PayloadIdentifier`, set
    by the adaptive expert) each tick also feeds it the pair of successive true states."""

    name = "truth"

    def __init__(self) -> None:
        self.identifier: Any = None
        self._prev: SlungState | None = None

    def reset(self, sim: Any, task: Task, rng: np.random.Generator) -> None:
        self._prev = None
        if self.identifier is not None:
            self.identifier.reset()

    def __call__(
        self, sim: Any, truth: SlungState, last: ControlOutput | None, t: float
    ) -> SlungState:
        if self.identifier is not None:
            if self._prev is not None:
                self.identifier.add_state_pair(self._prev, truth)
            self._prev = truth
        return truth


def _ekf_source() -> StateSource:
    from slungenv.estimation.loop import EstimatorSource

    return EstimatorSource("geometry")


def _image_source() -> StateSource:
    from slungenv.estimation.loop import EstimatorSource

    return EstimatorSource("image")


STATE_SOURCES: dict[str, Callable[[], StateSource]] = {
    "truth": TruthSource,
    "ekf": _ekf_source,
    "image": _image_source,
}
"""State-source factories by name (``fly(state_source=name)``)."""


def register_state_source(name: str, factory: Callable[[], StateSource]) -> None:
    """Make ``fly(state_source=name)`` (and ``slungenv fly --state-source name``) use ``factory()``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"state source name must be a non-empty string, got {name!r}")
    STATE_SOURCES[name] = factory


__all__ = ["STATE_SOURCES", "StateSource", "TruthSource", "register_state_source"]
