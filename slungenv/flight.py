"""Closed-loop flights of the expert in the MuJoCo simulator: :func:`fly` and its result.

``fly(task, controller)`` runs a :class:`~slungenv.tasks.Task` with the payload cascade
(``"payload"``) or the payload-unaware baseline (``"quad"``) at ``control_freq`` (physics at the
simulator's 1 ms step in between, motor lag on), and returns a :class:`FlightResult` with the
metrics and the time series.

Where the rest lives (all still importable from here):

* :mod:`slungenv.world.sources`: the state sources (``fly(state_source=...)``: ``"truth"``,
  ``"ekf"``, ``"image"`` or one added with :func:`register_state_source`) and their hooks.
* :mod:`slungenv.world.metrics`: crash reasons (:func:`crash_reason`), the metrics (its
  docstring has the table of keys) and the estimate log.
* :mod:`slungenv.world.expert`: the loop below in compiled chunks for the payload cascade on
  ground truth (no video), the same flight bit for bit.
* :mod:`slungenv.flight_io`: ``save_results`` (``metrics.json``, ``trajectory.npz``,
  ``flight.png``, optionally ``flight.mp4``), ``plot_flight``, ``write_video``,
  ``print_summary`` and the ``fly`` / ``demo`` CLI.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from slungenv.control import ControlOutput, make_controller
from slungenv.model import DEFAULT_TIMESTEP
from slungenv.state import SlungState
from slungenv.tasks import Task, make_task
from slungenv.world.core import World, reference_grid
from slungenv.world.expert import ExpertFlight
from slungenv.world.metrics import (
    ARENA_HALF_SIZE,
    EST_LOG_KEYS,
    NEES_BURN_IN_S,
    NEES_DOF,
    SLACK_TOLERANCE,
    crash_reason,
    estimate_arrays,
    estimation_metrics,
    nees_band,
    segment_hits_box,
)
from slungenv.world.sources import (
    STATE_SOURCES,
    StateSource,
    TruthSource,
    register_state_source,
)

if TYPE_CHECKING:
    from slungenv.flight_io import add_cli, plot_flight, print_summary, save_results, write_video

_IO_NAMES = ("add_cli", "plot_flight", "print_summary", "save_results", "write_video")


def __getattr__(name: str) -> Any:
    # Lazy re-export: slungenv.flight_io imports this module.
    if name in _IO_NAMES:
        from slungenv import flight_io

        return getattr(flight_io, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_IO_NAMES))


# ---------------------------------------------------------------------------- result
@dataclass
class FlightResult:
    """A flown task: metrics, time series (``log``, arrays with a leading time axis) and the
    video frames (empty unless ``video=True``)."""

    task: Task
    controller: str
    seed: int
    control_freq: float
    metrics: dict[str, Any]
    log: dict[str, np.ndarray]
    frames: list[np.ndarray] = field(default_factory=list)
    video_fps: float = 30.0

    @property
    def success(self) -> bool:
        return bool(self.metrics["success"])


# ---------------------------------------------------------------------------- the loop
UNRECORDED_KEYS = ("t", "x_L", "x_L_ref", "cable_angle")
"""The series :func:`fly` returns in ``log`` with ``record=False``."""


def fly(
    task: Task | str,
    controller: str = "payload",
    *,
    control_freq: float = 100.0,
    seed: int = 0,
    record: bool = True,
    video: bool = False,
    gains: Any = None,
    state_source: str | StateSource = "truth",
    physics_dt: float = DEFAULT_TIMESTEP,
    progress: bool | None = None,
    video_size: tuple[int, int] = (640, 480),
    video_fps: float = 30.0,
    latency_compensation: bool = True,
    plant: Mapping[str, Any] | None = None,
) -> FlightResult:
    """Fly ``task`` closed loop in MuJoCo and score it.

    Args:
        task: a :class:`Task` or a task name (built with ``make_task(name, seed)``).
        controller: ``"payload"`` (geometric payload cascade), ``"adaptive"`` (the cascade on
            the payload mass and cable length identified in flight, :mod:`slungenv.estimation.
            identification`; the state source feeds the identifier) or ``"quad"``
            (payload-unaware).
        control_freq: controller rate [Hz]; the control period must be a whole number of
            physics steps.
        seed: seeds the state source (and the task when given by name).
        record: return every series in ``log``; False: only :data:`UNRECORDED_KEYS` (the
            others are never built: the metrics read their own few).
        video: render the ``track`` camera at ``video_fps`` (offscreen; MUJOCO_GL=egl).
        gains: controller gains (:class:`~slungenv.control.PayloadGains` /
            :class:`~slungenv.control.QuadrotorGains`), default tuned ones if None.
        state_source: ``"truth"`` or a registered name or a :class:`StateSource` instance.
        physics_dt: simulator timestep [s].
        progress: show a progress bar (default: when stderr is a terminal).
        latency_compensation: for an estimator source (one with a ``latency_compensation``
            attribute): replay late camera detections at their exposure time; False applies them
            on arrival as if current. ValueError for False with a source without it.
        plant: fields of :class:`~slungenv.params.SystemParams` in which the simulated vehicle
            differs from ``task.params``, the nominal model the controller, the estimator and
            the plan are told (e.g. ``{"m_L": 0.2, "cable_length": 0.54}``): model error for one
            flight. The start keeps the task's payload state and cable direction (the vehicle
            moved to keep a different cable taut). A bad key or value is a ValueError/TypeError
            naming it.
    """
    from slungenv.sim import Simulator

    if isinstance(task, str):
        task = make_task(task, seed=seed)
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task or a task name, got {type(task).__name__}")
    if not (
        isinstance(control_freq, (int, float)) and math.isfinite(control_freq) and control_freq > 0
    ):
        raise ValueError(f"control_freq must be a positive number, got {control_freq!r}")
    plant_params = task.params if plant is None else task.params.changed(plant, "plant")
    ctrl = make_controller(controller, task.params, gains)
    if isinstance(state_source, str):
        if state_source not in STATE_SOURCES:
            raise ValueError(
                f"unknown state source {state_source!r}; valid: {sorted(STATE_SOURCES)}"
            )
        source = STATE_SOURCES[state_source]()
    else:
        source = state_source
    if not isinstance(latency_compensation, (bool, np.bool_)):
        raise TypeError(f"latency_compensation must be a bool, got {latency_compensation!r}")
    if hasattr(source, "latency_compensation"):
        source.latency_compensation = bool(latency_compensation)
    elif not latency_compensation:
        raise ValueError(
            f"latency_compensation=False needs an estimator state source; "
            f"{getattr(source, 'name', type(source).__name__)!r} has none"
        )
    identifier = getattr(ctrl, "identifier", None)
    if identifier is not None:
        if not hasattr(source, "identifier"):
            raise ValueError(
                f"controller {controller!r} needs a state source that feeds an identifier; "
                f"{getattr(source, 'name', type(source).__name__)!r} has none"
            )
        source.identifier = identifier
    dt = 1.0 / control_freq
    sim = Simulator(plant_params, timestep=physics_dt, obstacles=task.obstacles)
    n = int(math.ceil(task.duration * control_freq - 1e-9))
    try:
        world = World(sim, task, source, dt, n, reference_grid(task, dt, n))
    except ValueError:
        sim.close()
        raise
    start = task.start
    if plant_params is not task.params:
        start = SlungState.from_payload(
            plant_params, start.x_L, start.v_L, start.p, start.p_dot, start.R, start.Omega,
            t=start.t,
        )  # fmt: skip
    world.reset(start, np.random.default_rng(seed))
    log_rows = world.log
    frame_every = max(1, int(round(control_freq / video_fps))) if video else 0
    frames: list[np.ndarray] = []
    bar = _progress(n, f"{task.name}/{controller}", progress)
    compiled = None if frame_every else ExpertFlight.of(world, ctrl, dt)
    try:
        if compiled is not None:  # every piece of the loop compiled: the same flight, faster
            compiled.run(n, bar)
        else:
            _python_loop(world, ctrl, n, dt, sim, frame_every, frames, video_size, bar)
    finally:
        if bar is not None:
            bar.close()
        sim.close()
    metrics = world.metrics(controller, seed, control_freq)
    if record:
        log = log_rows.arrays()
        log.update(log_rows.estimate_arrays())
        if world.id_log is not None:
            log.update(world.id_log.arrays(log_rows.n))
    else:  # only the series kept (the others are not computed)
        log = log_rows.arrays(UNRECORDED_KEYS)
    if plant is not None:
        metrics["plant"] = {k: plant_params.to_dict()[k] for k in plant}
    return FlightResult(
        task=task,
        controller=controller,
        seed=int(seed),
        control_freq=float(control_freq),
        metrics=metrics,
        log=log,
        frames=frames,
        video_fps=float(video_fps),
    )


def _python_loop(
    world: World, ctrl: Any, n: int, dt: float, sim: Any, frame_every: int,
    frames: list[np.ndarray], video_size: tuple[int, int], bar: Any,
) -> None:  # fmt: skip
    """fly's loop, tick by tick: the state source, the controller, the log, the period."""
    ref_grid, log_rows = world.ref, world.log
    last: ControlOutput | None = None
    for k in range(n):
        est = world.estimate(last)
        out = ctrl.compute(est, ref_grid.point(k), dt)
        last = out
        log_rows.command(
            k, out.thrusts, out.f, out.M, out.saturated, 1 if out.mode == "payload" else 0
        )
        if frame_every and k % frame_every == 0:
            frames.append(_render(sim, video_size))
        world.hold(out.thrusts)
        if bar is not None:
            bar.update(1)
        if world.crash is not None:
            break


class VideoError(RuntimeError):
    """Offscreen rendering failed (no OpenGL context: set MUJOCO_GL=egl or osmesa)."""


def _render(sim: Any, size: tuple[int, int]) -> np.ndarray:
    try:
        return sim.render("track", width=int(size[0]), height=int(size[1]))
    except ValueError:
        raise
    except Exception as exc:  # GL context creation errors come in several types
        raise VideoError(f"rendering the track camera failed: {exc}") from exc


class _Bar:
    def __init__(self, progress: Any, task_id: Any) -> None:
        self._p, self._id = progress, task_id

    def update(self, k: int) -> None:
        self._p.update(self._id, advance=k)

    def close(self) -> None:
        self._p.stop()


def _progress(total: int, label: str, show: bool | None) -> _Bar | None:
    if show is None:
        show = sys.stderr.isatty() and total >= 200
    if not show:
        return None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    p = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        transient=True,
    )
    p.start()
    return _Bar(p, p.add_task(label, total=total))


__all__ = [
    "ARENA_HALF_SIZE",
    "EST_LOG_KEYS",
    "NEES_BURN_IN_S",
    "NEES_DOF",
    "SLACK_TOLERANCE",
    "STATE_SOURCES",
    "UNRECORDED_KEYS",
    "FlightResult",
    "StateSource",
    "TruthSource",
    "VideoError",
    "add_cli",
    "crash_reason",
    "estimate_arrays",
    "estimation_metrics",
    "fly",
    "nees_band",
    "plot_flight",
    "print_summary",
    "register_state_source",
    "save_results",
    "segment_hits_box",
    "write_video",
]
