"""Scoring a flight: crash reasons, the flight metrics and the estimate log.

:func:`crash_reason` ends a flight (the same test in :func:`slungenv.flight.fly` and the
envs); :func:`flight_metrics` scores a flight log against its task; :func:`log_estimate`,
:func:`estimate_arrays` and :func:`estimation_metrics` log and score a payload estimate.

Metrics (:func:`flight_metrics`: ``FlightResult.metrics``, the envs' ``info["metrics"]``; lengths
in m, angles in deg, times in s):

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

With online identification (``controller="adaptive"``; the truth is the simulated vehicle):

===============================  ====================================================
est_payload_mass_kg              the identified payload mass at the end of the flight
est_cable_length_m               the identified cable length at the end
est_payload_mass_err_kg, _pct    its error (estimate - truth), also in % of the truth
est_cable_length_err_m           its error
est_mass_converged_s             time from which the mass stays within 5 % (null: never)
est_length_converged_s           time from which the length stays within 1 cm (null: never)
est_mass_nees, est_length_nees   error squared over the stated variance at the end
plant                            the simulated vehicle's fields that differ (``fly(plant=)``)
===============================  ====================================================
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from slungenv.crash import (
    ARENA_HALF_SIZE,
    END_CONTACT,
    END_NONE,
    box_corners,
    geometry_crash,
    segment_hits,
)
from slungenv.estimation.ekf import nees_batch
from slungenv.tasks import GOAL_TOLERANCE

if TYPE_CHECKING:
    from slungenv.model import Box
    from slungenv.state import SlungState
    from slungenv.tasks import Task

SLACK_TOLERANCE = 1e-3
"""A cable shorter than l by more than this counts as slack [m] (taut stretch is < 0.1 mm)."""


MASS_CONVERGED_REL = 0.05
"""The identified mass counts as converged within this fraction of the truth."""

LENGTH_CONVERGED_M = 0.01
"""The identified cable length counts as converged within this distance [m]."""

ID_LOG_KEYS = ("m_L_est", "l_est", "m_L_sigma", "l_sigma")
"""Per-tick series of the identification (``FlightResult.log``)."""


class IdentificationLog:
    """The identifier's estimates at each tick (preallocated for ``n`` ticks)."""

    def __init__(self, n: int) -> None:
        self.rows = np.full((int(n), 4), np.nan)

    def record(self, k: int, identifier: Any) -> None:
        r = identifier.record()
        self.rows[k] = (r["m_L"], r["l"], r["m_L_sigma"], r["l_sigma"])

    def arrays(self, n: int) -> dict[str, np.ndarray]:
        return {key: self.rows[:n, i].copy() for i, key in enumerate(ID_LOG_KEYS)}


def _converged_since(t: np.ndarray, ok: np.ndarray) -> float | None:
    """First time from which ``ok`` holds to the end (None: not at the end)."""
    if not len(ok) or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(t[0] if not len(bad) else t[min(bad[-1] + 1, len(t) - 1)])


def identification_metrics(t: np.ndarray, log: dict[str, np.ndarray], plant: Any) -> dict[str, Any]:
    """The ``est_payload_mass_*`` / ``est_cable_length_*`` metrics (module docstring) of the
    identification series ``log`` (:data:`ID_LOG_KEYS`) against the simulated vehicle."""
    m, l = log["m_L_est"], log["l_est"]
    if not len(m):
        return {}
    m_true, l_true = float(plant.m_L), float(plant.l)
    m_err, l_err = m - m_true, l - l_true
    return {
        "est_payload_mass_kg": float(m[-1]),
        "est_cable_length_m": float(l[-1]),
        "est_payload_mass_err_kg": float(m_err[-1]),
        "est_payload_mass_err_pct": float(100.0 * m_err[-1] / m_true),
        "est_cable_length_err_m": float(l_err[-1]),
        "est_mass_converged_s": _converged_since(t, np.abs(m_err) <= MASS_CONVERGED_REL * m_true),
        "est_length_converged_s": _converged_since(t, np.abs(l_err) <= LENGTH_CONVERGED_M),
        "est_mass_nees": float(m_err[-1] ** 2 / log["m_L_sigma"][-1] ** 2),
        "est_length_nees": float(l_err[-1] ** 2 / log["l_sigma"][-1] ** 2),
    }


# ---------------------------------------------------------------------------- crash reasons
# (the geometry is slungenv.crash's, also tested inside each compiled period)
_NO_BOXES = (None, None)  # (geometry_crash without its box test)
_CORNERS: dict[tuple[Box, ...], tuple[np.ndarray | None, np.ndarray | None]] = {}


def obstacle_corners(obstacles: tuple[Box, ...]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The boxes' lower and upper corners as (n, 3) arrays (:func:`~slungenv.crash.box_corners`,
    kept per obstacle tuple); None without boxes."""
    got = _CORNERS.get(obstacles)
    if got is None:
        if len(_CORNERS) > 256:
            _CORNERS.clear()
        got = box_corners(obstacles) if obstacles else _NO_BOXES
        _CORNERS[obstacles] = got
    return got


def segment_hits_box(a: np.ndarray, b: np.ndarray, box: Box) -> bool:
    """True if the segment a-b meets the axis-aligned box (slab method)."""
    lo, hi = box_corners((box,))
    return bool(segment_hits(np.asarray(a, dtype=float), np.asarray(b, dtype=float), lo[0], hi[0]))


def crash_reason(
    sim: Any, truth: SlungState | None = None, obstacles: tuple[Box, ...] = ()
) -> str | None:
    """Why the flight is over at this instant, or None: any MuJoCo contact (floor, obstacles,
    vehicle-payload); with ``truth``: a non-finite state, leaving the arena, or the cable (the
    segment quadrotor-payload, which has no collision geometry) crossing an obstacle. The
    environments use the same test (:func:`slungenv.sim.period_kernel` at the end of each
    control period, named by :func:`end_reason`)."""
    if sim.n_contacts:
        return _contact_name(sim)
    if truth is None:
        return None
    obstacles = tuple(obstacles)
    lo, hi = obstacle_corners(obstacles) if truth.x_Q is not None else _NO_BOXES
    x_L = np.asarray(truth.x_L, dtype=float)
    x_Q = x_L if truth.x_Q is None else np.asarray(truth.x_Q, dtype=float)
    return end_reason(sim, geometry_crash(x_L, x_Q, lo, hi, ARENA_HALF_SIZE), obstacles)


def end_reason(sim: Any, code: int, obstacles: tuple[Box, ...]) -> str | None:
    """The crash reason of an end-state code (:mod:`slungenv.crash`: ``END_*`` or the index of
    the obstacle the cable crosses), or None for ``END_NONE``."""
    if code == END_NONE:
        return None
    if code == END_CONTACT:
        return _contact_name(sim)
    if code >= 0:
        return f"cable through {obstacles[code].name}"
    return "left the arena"


def _contact_name(sim: Any) -> str:
    """``contact body:geom / body:geom`` for the first contact (:meth:`Simulator.contacts`)."""
    c = sim.contacts()[0]
    return f"contact {c.body1}:{c.geom1} / {c.body2}:{c.geom2}"


# ---------------------------------------------------------------------------- metrics
def completion_time(t: np.ndarray, err_goal: np.ndarray) -> float | None:
    """First time from which err_goal stays <= GOAL_TOLERANCE to the end (None if it ends out)."""
    out = np.flatnonzero(err_goal > GOAL_TOLERANCE)
    if out.size == 0:
        return round(float(t[0]), 9)
    if out[-1] == len(t) - 1:
        return None
    return round(float(t[out[-1] + 1]), 9)


def flight_metrics(
    task: Task,
    log: dict[str, np.ndarray],
    crash: tuple[str, float] | None,
    controller: str,
    seed: int,
    control_freq: float,
    physics_dt: float,
    source: str,
) -> dict[str, Any]:
    """The task metrics (module docstring) of a flight log: ``log`` holds the control samples
    (``t``, ``x_L``, ``x_L_ref``, ``cable_angle``, ``cable_angle_ref``, ``slack``, ``tilt``,
    ``saturated``, ``mode``, ``tension``), ``crash`` is (reason, time) or None; the rest are
    labels. :func:`slungenv.flight.fly` and the envs score with it."""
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
        "completion_time_s": None if crash else completion_time(t, goal_err),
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


# ---------------------------------------------------------------------------- estimate log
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
"""Time series logged when the source exposes a :class:`~slungenv.estimation.PayloadEstimate` (``p_dot`` and ``v_Q``
are the truth, for the errors; ``est_P`` the 6 x 6 covariance of ``[p, p_dot]``)."""

NEES_DOF = 4
"""Degrees of freedom of the payload NEES (the tangent space of TS^2)."""

NEES_BURN_IN_S = 0.5
"""The NEES metrics skip this long after the filter's first detection [s]: the start-up prior
(``p_dot`` unknown to 1 rad/s, the payload at rest) is deliberately wide."""


def log_estimate(
    rows: list[tuple[float, Any, SlungState]], pe: Any, truth: SlungState, t: float
) -> None:
    """Append one sample of the estimate ``pe`` (a :class:`~slungenv.estimation.PayloadEstimate`)
    and the truth it is scored against to ``rows``. The estimate and the truth are fresh objects
    that nothing changes later, so the tick keeps them; :func:`estimate_arrays` makes the series
    (one append per tick instead of one per series)."""
    rows.append((t, pe, truth))


def estimate_arrays(rows: list[tuple[float, Any, SlungState]]) -> dict[str, np.ndarray]:
    """The estimate series (keys :data:`EST_LOG_KEYS`) of the ticks logged by
    :func:`log_estimate`, as arrays (the NEES evaluated here, in one stacked call)."""
    pes = [r[1] for r in rows]
    truths = [r[2] for r in rows]
    nees = np.full(len(rows), math.nan)
    idx = [i for i, pe in enumerate(pes) if pe.initialized]
    if idx:
        sel = [(pes[i], truths[i]) for i in idx]
        nees[idx] = nees_batch(
            np.hstack([np.array([e.p for e, _ in sel]), np.array([e.p_dot for e, _ in sel])]),
            np.array([e.P for e, _ in sel]),
            np.hstack([np.array([x.p for _, x in sel]), np.array([x.p_dot for _, x in sel])]),
        )
    f = float
    return {
        "t_est": np.asarray([r[0] for r in rows], dtype=f),
        "est_initialized": np.asarray([pe.initialized for pe in pes], dtype=bool),
        "p_est": np.asarray([pe.p for pe in pes], dtype=f),
        "p_dot_est": np.asarray([pe.p_dot for pe in pes], dtype=f),
        "v_L_est": np.asarray([pe.v_L for pe in pes], dtype=f),
        "x_Q_est": np.asarray([pe.x_Q for pe in pes], dtype=f),
        "v_Q_est": np.asarray([pe.v_Q for pe in pes], dtype=f),
        "R_est": np.asarray([pe.R for pe in pes], dtype=f),
        "est_P": np.asarray([pe.P for pe in pes], dtype=f),
        "est_nees": nees,
        "est_update_age": np.asarray(
            [math.nan if pe.last_update is None else t - pe.last_update for t, pe, _ in rows],
            dtype=f,
        ),
        "p_dot": np.asarray([x.p_dot for x in truths], dtype=f),
        "v_Q": np.asarray([x.v_Q for x in truths], dtype=f),
    }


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


__all__ = [
    "ARENA_HALF_SIZE",
    "EST_LOG_KEYS",
    "NEES_BURN_IN_S",
    "NEES_DOF",
    "SLACK_TOLERANCE",
    "completion_time",
    "crash_reason",
    "end_reason",
    "estimate_arrays",
    "estimation_metrics",
    "flight_metrics",
    "log_estimate",
    "nees_band",
    "segment_hits_box",
]
