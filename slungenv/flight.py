"""Closed-loop flights in the MuJoCo simulator: the loop, metrics, plots, video, and the CLI.

``fly(task, controller)`` runs a :class:`~slungenv.tasks.Task` with the payload cascade
(``"payload"``) or the payload-unaware baseline (``"quad"``) at ``control_freq`` (physics at the
simulator's 1 ms step in between, motor lag on), and returns a :class:`FlightResult` with the
metrics and the time series. ``save_results`` writes ``metrics.json``, ``trajectory.npz``,
``flight.png`` and optionally ``flight.mp4``.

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

Metrics (``FlightResult.metrics``; lengths in m, angles in deg, times in s):

========================  ===========================================================
payload_rmse_m            RMS of |x_L - x_L,ref| over the control samples of the flight
payload_max_err_m         its maximum
max_swing_deg             largest flown cable angle from the vertical
plan_max_swing_deg        largest cable angle of the reference
waypoint_errors_m         |x_L - w_j| at each waypoint's scheduled time, interpolated
                          between samples (hover: the target at the last sample)
completion_time_s         time from which the payload stays within 5 cm of the goal
                          (null: never)
crashed, crash_reason,    contact (floor, obstacle, vehicle-payload), cable through an
crash_time_s              obstacle, simulator failure, or leaving the arena
slack_fraction            fraction of samples with the cable shorter than l - 1 mm
max_tilt_deg              largest tilt of the thrust axis
saturation_fraction       fraction of control steps with a limit active
fallback_fraction         fraction of control steps in the slack-cable fallback
min_tension_N             smallest cable tension
time_scale_alpha          the planner's time scale (1 for hover)
success, failures         the task's criterion and why it failed
========================  ===========================================================

With an estimator (samples from the filter's first detection on; ``p`` the cable direction):

========================  ===========================================================
est_angle_rmse_deg        RMS angle between the estimated and the true ``p``
est_angle_max_deg         its maximum
est_pos_rmse_m            RMS error of the payload position relative to the quadrotor,
                          ``x_L - x_Q`` (what the camera measures)
est_vel_rmse_mps          RMS error of ``v_L - v_Q``
est_abs_pos_rmse_m,       RMS error of ``x_L`` and ``v_L`` themselves (what the controller
est_abs_vel_rmse_mps      sees: the relative estimate plus the vehicle filter's error)
est_nees_mean             mean NEES of ``[p, p_dot]`` on the 4-D tangent space of TS^2,
                          from ``NEES_BURN_IN_S`` after the first detection
est_nees_band95           the two-sided 95 % chi-square band of one 4-dof NEES sample
est_nees_in_band          fraction of those samples inside that band
est_initialized_s         time of the filter's first detection
est_updates, ...          the source's counters (accepted and rejected detections,
camera_dropouts           exposures, detections, outliers, dropped frames by reason)
========================  ===========================================================
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from slungenv.control import ControlOutput, make_controller
from slungenv.control.reference import ReferencePoint
from slungenv.estimation.estimator import PayloadEstimate
from slungenv.files import atomic_write, check_out_dir
from slungenv.geometry import rotmat_to_quat
from slungenv.model import DEFAULT_TIMESTEP, Box
from slungenv.provenance import provenance
from slungenv.state import SlungState
from slungenv.tasks import GOAL_TOLERANCE, TASK_NAMES, Task, load_waypoints, make_task

SLACK_TOLERANCE = 1e-3
"""A cable shorter than l by more than this counts as slack [m] (taut stretch is < 0.1 mm)."""

ARENA_HALF_SIZE = 20.0
"""Leaving this cube around the origin (or going non-finite) ends the flight as a crash [m]."""


# ---------------------------------------------------------------------------- state sources
class StateSource(Protocol):
    """What the controller is told the state is (truth, or an estimator's output)."""

    name: str

    def reset(self, sim: Any, task: Task, rng: np.random.Generator) -> None: ...

    def __call__(
        self, sim: Any, truth: SlungState, last: ControlOutput | None, t: float
    ) -> SlungState: ...


class TruthSource:
    """The simulator's exact state (including the actual motor thrusts)."""

    name = "truth"

    def reset(self, sim: Any, task: Task, rng: np.random.Generator) -> None:
        pass

    def __call__(
        self, sim: Any, truth: SlungState, last: ControlOutput | None, t: float
    ) -> SlungState:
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


# ---------------------------------------------------------------------------- geometry checks
def segment_hits_box(a: np.ndarray, b: np.ndarray, box: Box) -> bool:
    """True if the segment a-b meets the axis-aligned box (slab method)."""
    c, h = np.asarray(box.pos), np.asarray(box.half_size)
    lo, hi = c - h, c + h
    d = b - a
    t0, t1 = 0.0, 1.0
    for i in range(3):
        if abs(d[i]) < 1e-15:
            if a[i] < lo[i] or a[i] > hi[i]:
                return False
            continue
        u0, u1 = (lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]
        if u0 > u1:
            u0, u1 = u1, u0
        t0, t1 = max(t0, u0), min(t1, u1)
        if t0 > t1:
            return False
    return True


def crash_reason(
    sim: Any, truth: SlungState | None = None, obstacles: tuple[Box, ...] = ()
) -> str | None:
    """Why the flight is over at this instant, or None: any MuJoCo contact (floor, obstacles,
    vehicle-payload); with ``truth``: a non-finite state, leaving the arena, or the cable (the
    segment quadrotor-payload, which has no collision geometry) crossing an obstacle. The
    environments use the same test."""
    if sim.data.ncon:
        return _contact_name(sim)
    if truth is not None:
        if not np.all(np.isfinite(truth.x_L)) or np.abs(truth.x_L).max() > ARENA_HALF_SIZE:
            return "left the arena"
        for box in obstacles:
            if truth.x_Q is not None and segment_hits_box(truth.x_Q, truth.x_L, box):
                return f"cable through {box.name}"
    return None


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


def _completion_time(t: np.ndarray, err_goal: np.ndarray) -> float | None:
    """First time from which err_goal stays <= GOAL_TOLERANCE to the end (None if it ends out)."""
    out = np.flatnonzero(err_goal > GOAL_TOLERANCE)
    if out.size == 0:
        return round(float(t[0]), 9)
    if out[-1] == len(t) - 1:
        return None
    return round(float(t[out[-1] + 1]), 9)


def _metrics(
    task: Task,
    log: dict[str, np.ndarray],
    crash: tuple[str, float] | None,
    controller: str,
    seed: int,
    control_freq: float,
    physics_dt: float,
    source: str,
) -> dict[str, Any]:
    t = log["t"]
    err = np.linalg.norm(log["x_L"] - log["x_L_ref"], axis=1)
    wt, wp = task.waypoint_schedule
    w_err = []
    for tj, pj in zip(wt, wp, strict=True):
        if crash is None and t.size and tj > t[-1]:
            tj = min(tj, t[-1])  # the end of the flight (e.g. a hover target)
        if t.size and t[0] <= tj <= t[-1]:  # linear interpolation between samples
            x = np.array([np.interp(tj, t, log["x_L"][:, i]) for i in range(3)])
            w_err.append(float(np.linalg.norm(x - pj)))
    goal_err = np.linalg.norm(log["x_L"] - task.goal, axis=1)
    traj = task.trajectory
    m: dict[str, Any] = {
        "task": task.name,
        "controller": controller,
        "seed": int(seed),
        "state_source": source,
        "control_freq": float(control_freq),
        "physics_dt": float(physics_dt),
        "duration_s": float(task.duration),
        "flown_s": float(t[-1] + 1.0 / control_freq) if t.size else 0.0,
        "payload_rmse_m": float(np.sqrt(np.mean(err**2))),
        "payload_max_err_m": float(err.max()),
        "max_swing_deg": float(np.degrees(log["cable_angle"].max())),
        "plan_max_swing_deg": float(np.degrees(log["cable_angle_ref"].max())),
        "waypoint_errors_m": w_err,
        "completion_time_s": None if crash else _completion_time(t, goal_err),
        "final_err_m": float(goal_err[-1]),
        "crashed": crash is not None,
        "crash_reason": None if crash is None else crash[0],
        "crash_time_s": None if crash is None else float(crash[1]),
        "slack_fraction": float(np.mean(log["slack"])),
        "max_tilt_deg": float(np.degrees(log["tilt"].max())),
        "saturation_fraction": float(np.mean(log["saturated"])),
        "fallback_fraction": float(np.mean(log["mode"] == 0)),
        "min_tension_N": float(log["tension"].min()),
        "time_scale_alpha": task.time_scale_alpha,
        "binding_constraint": None if traj is None else traj.binding_constraint,
    }
    failures = task.criterion.failures(m)
    m["success"] = not failures
    m["failures"] = failures
    return m


# ---------------------------------------------------------------------------- estimation
EST_LOG_KEYS = (
    "t_est",
    "est_initialized",
    "p_est",
    "p_dot_est",
    "v_L_est",
    "x_Q_est",
    "v_Q_est",
    "R_est",
    "est_P",
    "est_nees",
    "est_update_age",
    "p_dot",
    "v_Q",
)
"""Time series logged when the source exposes a :class:`PayloadEstimate` (``p_dot`` and ``v_Q``
are the truth, for the errors; ``est_P`` the 6 x 6 covariance of ``[p, p_dot]``)."""

NEES_DOF = 4
"""Degrees of freedom of the payload NEES (the tangent space of TS^2)."""

NEES_BURN_IN_S = 0.5
"""The NEES metrics skip this long after the filter's first detection [s]: the start-up prior
(``p_dot`` unknown to 1 rad/s, the payload at rest) is deliberately wide."""


def _log_estimate(rows: dict[str, list[Any]], pe: Any, truth: SlungState, t: float) -> None:
    rows["t_est"].append(t)
    rows["est_initialized"].append(pe.initialized)
    rows["p_est"].append(pe.p)
    rows["p_dot_est"].append(pe.p_dot)
    rows["v_L_est"].append(pe.v_L)
    rows["x_Q_est"].append(pe.x_Q)
    rows["v_Q_est"].append(pe.v_Q)
    rows["R_est"].append(pe.R)
    rows["est_P"].append(pe.P)
    # Logging only: keep the operands and compute the NEES in estimate_arrays (~0.2 ms a step).
    rows["est_nees"].append((pe, truth.p, truth.p_dot) if pe.initialized else math.nan)
    rows["est_update_age"].append(math.nan if pe.last_update is None else t - pe.last_update)
    rows["p_dot"].append(truth.p_dot)
    rows["v_Q"].append(truth.v_Q)


def estimate_arrays(rows: dict[str, list[Any]]) -> dict[str, np.ndarray]:
    """The estimate series logged by :func:`_log_estimate` as arrays (NEES evaluated here)."""
    nees = [v if isinstance(v, float) else v[0].nees(v[1], v[2]) for v in rows["est_nees"]]
    out = {k: np.asarray(nees if k == "est_nees" else v, dtype=float) for k, v in rows.items()}
    out["est_initialized"] = out["est_initialized"].astype(bool)
    return out


def nees_band(dof: int, runs: int = 1, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the mean of ``runs`` independent NEES samples of ``dof`` degrees of
    freedom: ``chi2.ppf((1 -/+ probability) / 2, runs * dof) / runs``."""
    from scipy.stats import chi2

    if runs < 1 or dof < 1:
        raise ValueError(f"dof and runs must be >= 1, got {dof!r}, {runs!r}")
    a = (1.0 - probability) / 2.0
    lo, hi = chi2.ppf([a, 1.0 - a], runs * dof) / runs
    return float(lo), float(hi)


def estimation_metrics(log: dict[str, np.ndarray], est: dict[str, np.ndarray]) -> dict[str, Any]:
    """The ``est_*`` metrics (module docstring) from a flight log and its estimate series."""
    ok = est["est_initialized"]
    out: dict[str, Any] = {"est_initialized_s": None}
    keys = (
        "est_angle_rmse_deg",
        "est_angle_max_deg",
        "est_pos_rmse_m",
        "est_vel_rmse_mps",
        "est_abs_pos_rmse_m",
        "est_abs_vel_rmse_mps",
        "est_nees_mean",
        "est_nees_in_band",
    )
    out.update({k: None for k in keys})
    lo, hi = nees_band(NEES_DOF)
    out["est_nees_band95"] = [lo, hi]
    if not ok.any():
        return out
    out["est_initialized_s"] = float(est["t_est"][np.argmax(ok)])

    def rms(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum(e[ok] ** 2, axis=1))))

    cosang = np.clip(np.sum(est["p_est"] * log["p"], axis=1), -1.0, 1.0)
    ang = np.degrees(np.arccos(cosang))[ok]
    settled = ok & (est["t_est"] >= out["est_initialized_s"] + NEES_BURN_IN_S)
    nees = est["est_nees"][settled] if settled.any() else np.array([np.nan])
    out.update(
        est_angle_rmse_deg=float(np.sqrt(np.mean(ang**2))),
        est_angle_max_deg=float(ang.max()),
        est_pos_rmse_m=rms((log["x_L_est"] - est["x_Q_est"]) - (log["x_L"] - log["x_Q"])),
        est_vel_rmse_mps=rms((est["v_L_est"] - est["v_Q_est"]) - (log["v_L"] - est["v_Q"])),
        est_abs_pos_rmse_m=rms(log["x_L_est"] - log["x_L"]),
        est_abs_vel_rmse_mps=rms(est["v_L_est"] - log["v_L"]),
        est_nees_mean=float(np.mean(nees)),
        est_nees_in_band=float(np.mean((nees >= lo) & (nees <= hi))),
    )
    return out


# ---------------------------------------------------------------------------- the loop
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
) -> FlightResult:
    """Fly ``task`` closed loop in MuJoCo and score it.

    Args:
        task: a :class:`Task` or a task name (built with ``make_task(name, seed)``).
        controller: ``"payload"`` (geometric payload cascade) or ``"quad"`` (payload-unaware).
        control_freq: controller rate [Hz]; the control period must be a whole number of
            physics steps.
        seed: seeds the state source (and the task when given by name).
        record: keep the full time series in ``log`` (the metrics need only a few of them;
            False drops the rest to save memory).
        video: render the ``track`` camera at ``video_fps`` (offscreen; MUJOCO_GL=egl).
        gains: controller gains (:class:`~slungenv.control.PayloadGains` /
            :class:`~slungenv.control.QuadrotorGains`), default tuned ones if None.
        state_source: ``"truth"`` or a registered name or a :class:`StateSource` instance.
        physics_dt: simulator timestep [s].
        progress: show a progress bar (default: when stderr is a terminal).
        latency_compensation: for an estimator source (one with a ``latency_compensation``
            attribute): replay late camera detections at their exposure time; False applies them
            on arrival as if current. ValueError for False with a source without it.
    """
    from slungenv.sim import SimulationError, Simulator

    if isinstance(task, str):
        task = make_task(task, seed=seed)
    if not isinstance(task, Task):
        raise TypeError(f"task must be a Task or a task name, got {type(task).__name__}")
    if not (
        isinstance(control_freq, (int, float)) and math.isfinite(control_freq) and control_freq > 0
    ):
        raise ValueError(f"control_freq must be a positive number, got {control_freq!r}")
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
    sense = getattr(source, "sense", None)  # optional per-physics-step sensing hook
    dt = 1.0 / control_freq
    sim = Simulator(task.params, timestep=physics_dt, obstacles=task.obstacles)
    n_sub = int(round(dt / sim.dt))
    if n_sub < 1 or abs(n_sub * sim.dt - dt) > 1e-9:
        raise ValueError(
            f"the control period 1/{control_freq} s must be a whole number of physics "
            f"steps of {sim.dt} s"
        )
    rng = np.random.default_rng(seed)
    truth = sim.reset(task.start)
    source.reset(sim, task, rng)
    n = int(math.ceil(task.duration * control_freq - 1e-9))
    ts = np.arange(n) * dt
    flat = task.flat(ts)
    l = task.params.l
    frame_every = max(1, int(round(control_freq / video_fps))) if video else 0
    frames: list[np.ndarray] = []
    keys = (
        "t",
        "x_L",
        "x_L_ref",
        "v_L",
        "x_Q",
        "x_Q_ref",
        "p",
        "p_ref",
        "quat",
        "Omega",
        "cable_angle",
        "cable_angle_ref",
        "tilt",
        "tension",
        "thrust_cmd",
        "thrust_actual",
        "f_cmd",
        "M_cmd",
        "mode",
        "saturated",
        "slack",
        "x_L_est",
    )
    rows: dict[str, list[Any]] = {k: [] for k in keys}
    est_rows: dict[str, list[Any]] = {k: [] for k in EST_LOG_KEYS}
    crash: tuple[str, float] | None = None
    last: ControlOutput | None = None
    bar = _progress(n, f"{task.name}/{controller}", progress)
    try:
        for k in range(n):
            t = float(ts[k])
            ref = ReferencePoint.from_flat(flat, k, t=t, yaw=task.yaw)
            est = source(sim, truth, last, t)
            out = ctrl.compute(est, ref, dt)
            last = out
            # Log the sample at time t (state before the command is applied).
            length = sim.cable_length_now
            rows["t"].append(t)
            rows["x_L"].append(truth.x_L)
            rows["x_L_ref"].append(ref.x_L)
            rows["v_L"].append(truth.v_L)
            rows["x_Q"].append(truth.x_Q)
            rows["x_Q_ref"].append(ref.x_Q)
            rows["p"].append(truth.p)
            rows["p_ref"].append(ref.p)
            rows["quat"].append(rotmat_to_quat(truth.R))
            rows["Omega"].append(truth.Omega)
            rows["cable_angle"].append(truth.cable_angle)
            rows["cable_angle_ref"].append(math.acos(max(-1.0, min(1.0, -ref.p[2]))))
            rows["tilt"].append(math.acos(max(-1.0, min(1.0, truth.R[2, 2]))))
            rows["tension"].append(truth.tension)
            rows["thrust_cmd"].append(out.thrusts)
            rows["thrust_actual"].append(truth.motor_thrusts)
            rows["f_cmd"].append(out.f)
            rows["M_cmd"].append(out.M)
            rows["mode"].append(1 if out.mode == "payload" else 0)
            rows["saturated"].append(out.saturated)
            rows["slack"].append(length < l - SLACK_TOLERANCE)
            rows["x_L_est"].append(est.x_L)
            pe = getattr(source, "estimate", None)
            if isinstance(pe, PayloadEstimate):
                _log_estimate(est_rows, pe, truth, t)
            if frame_every and k % frame_every == 0:
                frames.append(_render(sim, video_size))
            try:
                for _ in range(n_sub):
                    sim.step_motors(out.thrusts)
                    reason = crash_reason(sim)
                    if reason:
                        crash = (reason, sim.time)
                        break
                    if sense is not None:
                        sense(sim)
            except SimulationError as exc:
                crash = (f"simulation error: {exc}", sim.time)
            if crash is None:
                truth = sim.state
                reason = crash_reason(sim, truth, task.obstacles)
                if reason:
                    crash = (reason, sim.time)
            if bar is not None:
                bar.update(1)
            if crash is not None:
                break
    finally:
        if bar is not None:
            bar.close()
        sim.close()
    log = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    log["mode"] = log["mode"].astype(np.int8)
    log["saturated"] = log["saturated"].astype(bool)
    log["slack"] = log["slack"].astype(bool)
    metrics = _metrics(
        task,
        log,
        crash,
        controller,
        seed,
        control_freq,
        sim.dt,
        getattr(source, "name", type(source).__name__),
    )
    if est_rows["t_est"]:
        est_log = estimate_arrays(est_rows)
        metrics.update(estimation_metrics(log, est_log))
        log.update(est_log)
    diag = getattr(source, "diagnostics", None)
    if callable(diag):
        metrics.update(diag())
    if not record:
        keep = ("t", "x_L", "x_L_ref", "cable_angle")
        log = {k: log[k] for k in keep}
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


def _contact_name(sim: Any) -> str:
    import mujoco

    c = sim.data.contact[0]
    names = [
        mujoco.mj_id2name(sim.model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{int(g)}"
        for g in (c.geom1, c.geom2)
    ]
    bodies = [
        mujoco.mj_id2name(sim.model, mujoco.mjtObj.mjOBJ_BODY, int(sim.model.geom_bodyid[g]))
        for g in (c.geom1, c.geom2)
    ]
    return "contact " + " / ".join(
        f"{b or 'world'}:{n}" for n, b in zip(names, bodies, strict=True)
    )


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


# ---------------------------------------------------------------------------- output
def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def save_results(result: FlightResult, out_dir: str | Path, video: bool = False) -> dict[str, Path]:
    """Write metrics.json, trajectory.npz, flight.png (and flight.mp4 with ``video`` and frames)
    into ``out_dir`` (created); each file is written atomically. Returns the paths by kind."""
    out = check_out_dir(out_dir)
    paths = {
        "metrics": out / "metrics.json",
        "trajectory": out / "trajectory.npz",
        "plot": out / "flight.png",
    }
    doc = {
        **_jsonable(result.metrics),
        "task_info": _jsonable(result.task.info),
        "task_description": result.task.description,
        "provenance": provenance(),
    }
    if result.task.trajectory is not None:
        doc["plan"] = _jsonable(
            {
                "waypoints": result.task.trajectory.waypoints,
                "durations": result.task.trajectory.durations,
            }
        )
    atomic_write(paths["metrics"], lambda fh: json.dump(doc, fh, indent=2, allow_nan=False))
    atomic_write(paths["trajectory"], lambda fh: np.savez_compressed(fh, **result.log), mode="wb")
    plot_flight(result, paths["plot"])
    if video:
        if not result.frames:
            raise ValueError("no video frames: fly(..., video=True) records them")
        paths["video"] = out / "flight.mp4"
        write_video(result.frames, paths["video"], result.video_fps)
    return paths


def write_video(frames: list[np.ndarray], path: str | Path, fps: float) -> None:
    """MP4 (H.264 via imageio-ffmpeg), written atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def plot_flight(result: FlightResult, path: str | Path) -> None:
    """flight.png: 3D path vs reference, cable angle, tracking error, motor thrusts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, m, task = result.log, result.metrics, result.task
    t = log["t"]
    with_est = "p_est" in log
    rows = 3 if with_est else 2
    fig = plt.figure(figsize=(13, 13 if with_est else 9))
    grid = fig.add_gridspec(rows, 6)
    ax = fig.add_subplot(grid[0, :3], projection="3d")
    ax.plot(*log["x_L_ref"].T, "k--", lw=1, label="payload plan")
    ax.plot(*log["x_L"].T, "C0", lw=1.5, label="payload")
    if with_est:
        ax.plot(*log["x_L_est"].T, "C2", lw=0.8, alpha=0.8, label="payload estimate")
    if "x_Q" in log:
        ax.plot(*log["x_Q"].T, "C1", lw=1, alpha=0.7, label="quadrotor")
    for box in task.obstacles:
        _draw_box(ax, box)
    if m["crash_time_s"] is not None:
        ax.scatter(*log["x_L"][-1], color="r", s=40, label="crash")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    src = m.get("state_source", "truth")
    ax.set_title(
        f"{task.name} / {result.controller} @ {result.control_freq:g} Hz"
        + ("" if src == "truth" else f", obs {src}")
    )
    pts = np.vstack([log["x_L"], log["x_L_ref"]] + ([log["x_Q"]] if "x_Q" in log else []))
    c, r = pts.mean(axis=0), max(0.5, float(np.ptp(pts, axis=0).max()) / 2)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))

    ax = fig.add_subplot(grid[0, 3:])
    ax.plot(t, np.degrees(log["cable_angle_ref"]), "k--", lw=1, label="plan")
    ax.plot(t, np.degrees(log["cable_angle"]), "C0", label="flown")
    if "slack" in log and log["slack"].any():
        ax.fill_between(
            t,
            0,
            1,
            where=log["slack"],
            transform=ax.get_xaxis_transform(),
            color="r",
            alpha=0.15,
            label="slack",
        )
    ax.set_ylabel("cable angle [deg]")
    ax.set_title(f"max {m['max_swing_deg']:.1f} deg (plan {m['plan_max_swing_deg']:.1f})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[1, :3])
    e = log["x_L"] - log["x_L_ref"]
    for i, a in enumerate("xyz"):
        ax.plot(t, 100 * e[:, i], lw=1, label=f"e_{a}")
    ax.plot(t, 100 * np.linalg.norm(e, axis=1), "k", lw=1.5, label="|e|")
    ax.set_ylabel("payload error [cm]")
    ax.set_xlabel("t [s]")
    ax.set_title(
        f"RMSE {100 * m['payload_rmse_m']:.2f} cm, max {100 * m['payload_max_err_m']:.2f} cm"
    )
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[1, 3:])
    if "thrust_cmd" in log:
        for i in range(4):
            ax.plot(t, log["thrust_actual"][:, i], f"C{i}", lw=1.2, label=f"rotor {i}")
            ax.plot(t, log["thrust_cmd"][:, i], f"C{i}", lw=0.6, alpha=0.4)
        p = task.params
        ax.axhline(p.thrust_max, color="k", lw=0.8, ls=":")
        ax.axhline(p.thrust_min, color="k", lw=0.8, ls=":")
    ax.set_ylabel("rotor thrust [N] (thin: command)")
    ax.set_xlabel("t [s]")
    ok = "success" if m["success"] else "FAILED: " + "; ".join(m["failures"])
    ax.set_title(ok, fontsize=9, color="g" if m["success"] else "r")
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    if with_est:
        _plot_estimate(fig, grid, log, m)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def _plot_estimate(fig: Any, grid: Any, log: dict[str, np.ndarray], m: dict[str, Any]) -> None:
    """Third row of flight.png: cable angle, relative position error and NEES vs time."""
    t = log["t_est"]
    ok = log["est_initialized"]
    if m.get("est_angle_rmse_deg") is None:
        ax = fig.add_subplot(grid[2, :])
        ax.text(0.5, 0.5, "the estimator never received a detection", ha="center", va="center")
        ax.set_axis_off()
        return
    stale = ok & (np.nan_to_num(log["est_update_age"], nan=np.inf) > 0.1)  # no detection

    def shade(ax: Any) -> None:
        if stale.any():
            ax.fill_between(
                t,
                0,
                1,
                where=stale,
                transform=ax.get_xaxis_transform(),
                color="0.6",
                alpha=0.25,
                lw=0,
                label="no update > 0.1 s",
            )

    ax = fig.add_subplot(grid[2, :2])
    ax.plot(log["t"], np.degrees(log["cable_angle"]), "C0", lw=1.2, label="truth")
    est_ang = np.degrees(np.arccos(np.clip(-log["p_est"][:, 2], -1.0, 1.0)))
    ax.plot(t, np.where(ok, est_ang, np.nan), "C2", lw=1, label="estimate")
    shade(ax)
    ax.set_ylabel("cable angle [deg]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"direction RMSE {m['est_angle_rmse_deg']:.2f} deg", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(grid[2, 2:4])
    rel_err = (log["x_L_est"] - log["x_Q_est"]) - (log["x_L"] - log["x_Q"])
    err = np.where(ok, 100 * np.linalg.norm(rel_err, axis=1), np.nan)
    l = float(np.median(np.linalg.norm(log["x_L"] - log["x_Q"], axis=1)))
    sig = 100 * l * np.sqrt(np.maximum(np.trace(log["est_P"][:, :3, :3], axis1=1, axis2=2), 0.0))
    ax.plot(t, err, "C3", lw=1, label="|error|")
    ax.plot(t, np.where(ok, 2 * sig, np.nan), "k", lw=0.8, alpha=0.6, label="2 sigma")
    shade(ax)
    ax.set_yscale("log")
    ax.set_ylabel("relative position error [cm]")
    ax.set_xlabel("t [s]")
    ax.set_title(f"RMSE {100 * m['est_pos_rmse_m']:.2f} cm (x_L - x_Q)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")

    ax = fig.add_subplot(grid[2, 4:])
    lo, hi = m["est_nees_band95"]
    ax.semilogy(t, np.where(ok, log["est_nees"], np.nan), "C4", lw=0.7, label="NEES")
    ax.axhspan(lo, hi, color="g", alpha=0.12, label=f"95 % chi2({NEES_DOF})")
    ax.axhline(NEES_DOF, color="g", lw=0.8)
    if m["est_nees_mean"] is not None:
        ax.axhline(m["est_nees_mean"], color="C4", lw=1, ls="--", label="mean")
    shade(ax)
    ax.set_xlabel("t [s]")
    ax.set_title(
        f"NEES mean {m['est_nees_mean']:.2f}, {100 * m['est_nees_in_band']:.0f} % in band",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, which="both")


def _draw_box(ax: Any, box: Box) -> None:
    c, h = np.asarray(box.pos), np.asarray(box.half_size)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    for i in range(8):
        for j in range(i + 1, 8):
            if np.sum(np.abs(np.array(corners[i]) - corners[j]) > 1e-12) == 1:
                ax.plot(*np.array([corners[i], corners[j]]).T, color="0.5", lw=0.6)


# ---------------------------------------------------------------------------- CLI
SUMMARY_KEYS = (
    "success",
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "completion_time_s",
    "crashed",
    "slack_fraction",
    "max_tilt_deg",
    "time_scale_alpha",
)

EST_SUMMARY_KEYS = (
    "est_angle_rmse_deg",
    "est_pos_rmse_m",
    "est_vel_rmse_mps",
    "est_abs_pos_rmse_m",
    "est_nees_mean",
    "est_updates",
    "est_rejected",
    "camera_dropouts_total",
    "latency_compensation",
)
"""Summary rows added for an estimator flight (those present in the metrics)."""


def print_summary(result: FlightResult, paths: dict[str, Path] | None = None) -> None:
    """A short rich table of the headline metrics (and where the files are)."""
    from rich.console import Console
    from rich.table import Table

    m = result.metrics
    tab = Table(
        title=f"{m['task']} / {m['controller']} @ {m['control_freq']:g} Hz, seed {m['seed']}, "
        f"obs {m['state_source']}"
    )
    tab.add_column("metric")
    tab.add_column("value", justify="right")
    keys = SUMMARY_KEYS + tuple(k for k in EST_SUMMARY_KEYS if k in m)
    for k in keys:
        v = m[k]
        tab.add_row(k, "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)))
    if m["failures"]:
        tab.add_row("failures", "; ".join(m["failures"]))
    con = Console()
    con.print(tab)
    if paths:
        for kind, p in paths.items():
            con.print(f"  {kind:10s} {p}")


def _cmd_fly(args: argparse.Namespace) -> int:
    wp, dur = (None, None) if args.waypoints is None else load_waypoints(args.waypoints)
    if wp is not None and args.task != "waypoints":
        raise ValueError("--waypoints applies to --task waypoints")
    task = make_task(args.task, seed=args.seed, waypoints=wp, durations=dur)
    if args.state_source not in STATE_SOURCES:
        raise ValueError(
            f"unknown --obs {args.state_source!r}; valid: {', '.join(sorted(STATE_SOURCES))}"
        )
    source: str | StateSource = args.state_source
    if args.camera_dropout:
        src = STATE_SOURCES[args.state_source]()
        if not hasattr(src, "dropouts"):
            raise ValueError(
                f"--camera-dropout needs a camera-based --obs, not {args.state_source!r}"
            )
        from slungenv.sensors.measurement import check_windows

        src.dropouts = check_windows(args.camera_dropout, "--camera-dropout")
        source = src
    name = f"{args.task}_{args.controller}_s{args.seed}"
    if args.state_source != "truth":
        name += f"_{args.state_source}"
    out = check_out_dir(args.out or Path("results") / "fly" / name)  # before the flight
    res = fly(
        task,
        args.controller,
        control_freq=args.control_freq,
        seed=args.seed,
        video=args.video,
        state_source=source,
        latency_compensation=not args.no_latency_compensation,
    )
    paths = save_results(res, out, video=args.video)
    print_summary(res, paths)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    check_out_dir(args.out)
    try:
        res = fly("swing", "payload", control_freq=100.0, video=not args.no_video)
    except VideoError as exc:
        print(f"slungenv demo: {exc}; writing the results without the video", file=sys.stderr)
        res = fly("swing", "payload", control_freq=100.0)
    video = bool(res.frames)
    paths = save_results(res, args.out, video=video)
    print_summary(res, paths)
    print(f"demo results in {Path(args.out).resolve()}")
    return 0


def _window_arg(text: str) -> tuple[float, float]:
    try:
        t0, t1 = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}") from None
    if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
        raise argparse.ArgumentTypeError(f"need finite T0 < T1, got {text!r}")
    return t0, t1


def add_cli(subparsers: Any) -> None:
    """Register ``fly`` and ``demo`` (picked up by :mod:`slungenv.cli`)."""
    p = subparsers.add_parser("fly", help="fly a task closed loop and write metrics, plots, video")
    p.add_argument("--task", required=True, choices=TASK_NAMES)
    p.add_argument(
        "--waypoints",
        type=Path,
        default=None,
        help='JSON file {"waypoints": [[x,y,z],...], "durations": [...]} (waypoints task)',
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", choices=("payload", "quad"), default="payload")
    p.add_argument("--control-freq", type=float, default=100.0, help="controller rate [Hz]")
    p.add_argument(
        "--obs",
        "--state-source",
        dest="state_source",
        default="truth",
        help="what the controller sees: truth (the simulator's state), ekf (sensors + "
        "geometric fisheye camera + payload EKF), image (rendered camera + tag detector + EKF), "
        "or another registered state source",
    )
    p.add_argument(
        "--no-latency-compensation",
        action="store_true",
        help="apply late camera detections on arrival, as if current (estimator sources)",
    )
    p.add_argument(
        "--camera-dropout",
        type=_window_arg,
        action="append",
        default=[],
        metavar="T0:T1",
        help="force a camera dropout over [T0, T1) seconds (repeatable)",
    )
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument("--video", action="store_true", help="also write flight.mp4 (track camera)")
    p.set_defaults(func=_cmd_fly)
    d = subparsers.add_parser("demo", help="fly the expert on the swing task and write the results")
    d.add_argument("--out", type=Path, default=Path("results") / "demo")
    d.add_argument("--no-video", action="store_true", help="skip the MP4")
    d.set_defaults(func=_cmd_demo)


__all__ = [
    "EST_LOG_KEYS",
    "NEES_BURN_IN_S",
    "NEES_DOF",
    "STATE_SOURCES",
    "FlightResult",
    "StateSource",
    "TruthSource",
    "VideoError",
    "add_cli",
    "crash_reason",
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
