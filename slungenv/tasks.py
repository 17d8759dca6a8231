"""Flight tasks, defined once for the CLI, the tests and the Gymnasium environments.

A :class:`Task` is a start state, a payload reference (a planned :class:`PayloadTrajectory`, or
a hover point), static obstacles, a flight duration and a documented success criterion. Build
one with :func:`make_task`:

==========  ===============================================================================
hover       Recover from a swung start: the quadrotor hovers above the target, the payload
            is released at rest ``cable_angle_deg`` (default 60) from the vertical, in a
            seeded direction. Success: the payload is back within 5 cm of the target by 3 s
            and stays there; no crash.
waypoints   A seeded random sequence of 4-6 payload waypoints (``np.random.default_rng(seed)``)
            in a 3 x 3 x 1 m box, 0.6-2.0 m apart, planned at the feasibility limits
            (``aggressiveness=1``); or the user's waypoints (and durations, kept when
            feasible), each inside :func:`flight_bounds` (above the floor, inside the arena),
            which the plan also keeps between them. Success: no crash, payload RMSE <= 3 cm,
            every waypoint passed within 10 cm at its scheduled time, goal reached.
swing       Out 2 m and back with a 0.3 m dip, planned at the limits: the plan's cable angle
            peaks above 60 deg. Success: no crash, flown cable angle >= 55 deg, payload
            RMSE <= 2 cm, cable taut throughout.
window      Pass a wall through a window whose opening is lower than the cable length, so a
            hanging payload (vertical extent l + payload radius + frame height) cannot fit:
            the plan swings the payload to cross the wall; the opening is the plan's swept
            height plus a margin. Success: no contact (vehicle, payload, floor, wall), the
            cable never crosses the wall, goal reached.
==========  ===============================================================================

Waypoint files (``load_waypoints``): ``{"waypoints": [[x, y, z], ...], "durations": [...]}``
with ``durations`` optional (one per segment, seconds).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from slungenv.control.allocation import allocate
from slungenv.control.reference import ReferencePoint
from slungenv.files import read_text
from slungenv.geometry import E3
from slungenv.model import Box
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.planning import FlatOutputs, PayloadTrajectory, flat_outputs, plan_trajectory
from slungenv.state import SlungState

TASK_NAMES = ("hover", "waypoints", "swing", "window")
"""Valid task names, in the order the CLI lists them."""

GOAL_TOLERANCE = 0.05
"""Distance from the final payload target that counts as arrived [m]."""


@dataclass(frozen=True)
class SuccessCriterion:
    """Thresholds on the flight metrics (:func:`slungenv.world.metrics.flight_metrics` computes them); None: not checked.

    A flight succeeds when it did not crash and every given threshold holds:

    Attributes:
        max_rmse_m: payload_rmse_m <= this.
        min_swing_deg: max_swing_deg >= this (the flown cable angle).
        max_completion_s: completion_time_s (the time from which the payload stays within
            ``GOAL_TOLERANCE`` of the final target) <= this; it must exist whenever any
            criterion is given, i.e. the goal must be reached.
        max_waypoint_err_m: every entry of waypoint_errors_m <= this.
        require_taut: slack_fraction == 0.

    "Crashed" covers any contact (floor, obstacles, vehicle-payload), the cable crossing an
    obstacle, a simulator failure and leaving the arena.
    """

    max_rmse_m: float | None = None
    min_swing_deg: float | None = None
    max_completion_s: float | None = None
    max_waypoint_err_m: float | None = None
    require_taut: bool = False

    def failures(self, metrics: dict[str, Any]) -> list[str]:
        """Why a flight with these metrics failed (empty: success)."""
        out = []
        if metrics.get("crashed", True):
            out.append(f"crashed ({metrics.get('crash_reason', 'unknown')})")
        ct = metrics.get("completion_time_s")
        if ct is None:
            out.append("goal not reached")
        elif self.max_completion_s is not None and ct > self.max_completion_s:
            out.append(f"completion {ct:.2f} s > {self.max_completion_s} s")
        if self.max_rmse_m is not None and not metrics["payload_rmse_m"] <= self.max_rmse_m:
            out.append(f"payload RMSE {metrics['payload_rmse_m']:.4f} m > {self.max_rmse_m} m")
        if self.min_swing_deg is not None and not metrics["max_swing_deg"] >= self.min_swing_deg:
            out.append(f"max swing {metrics['max_swing_deg']:.1f} deg < {self.min_swing_deg} deg")
        if self.max_waypoint_err_m is not None:
            errs = metrics.get("waypoint_errors_m") or []
            worst = max(errs) if errs else float("inf")
            if not worst <= self.max_waypoint_err_m:
                out.append(f"waypoint error {worst:.3f} m > {self.max_waypoint_err_m} m")
        if self.require_taut and not metrics.get("slack_fraction", 1.0) == 0.0:
            out.append(f"cable slack {100 * metrics.get('slack_fraction', 1.0):.1f} % of the time")
        return out


@dataclass(frozen=True)
class Window:
    """A rectangular opening in a wall normal to x: the wall occupies |x - x| <= half_thickness.

    Attributes:
        x: wall centre plane [m]. half_thickness: half the wall thickness [m].
        z_lo, z_hi: bottom and top of the opening [m]. y_half: half width of the opening [m].
    """

    x: float
    half_thickness: float
    z_lo: float
    z_hi: float
    y_half: float

    @property
    def height(self) -> float:
        return self.z_hi - self.z_lo


@dataclass(frozen=True, eq=False)
class Task:
    """One flight task (module docstring). Immutable; build with :func:`make_task`.

    Attributes:
        name, seed, params: what built it.
        start: initial state (taut unless stated).
        duration: flight time [s] (the plan plus a hold at the goal).
        trajectory: the planned payload path, or None for a hover task.
        hover_target: the payload hover point of a hover task (None otherwise).
        obstacles: static boxes for the simulator.
        criterion: the success criterion.
        description: one line for humans.
        yaw: constant yaw of the plan [rad].
        window: the opening of the ``window`` task (None otherwise).
        info: task diagnostics (e.g. the window's swept height, the hanging extent).
    """

    name: str
    seed: int
    params: SystemParams
    start: SlungState
    duration: float
    trajectory: PayloadTrajectory | None
    hover_target: np.ndarray | None
    obstacles: tuple[Box, ...]
    criterion: SuccessCriterion
    description: str
    yaw: float = 0.0
    window: Window | None = None
    info: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ reference
    def flat(self, t: float | np.ndarray) -> FlatOutputs:
        """Flat outputs of the reference at time(s) ``t``. Outside the plan the payload hovers
        at its end points with every derivative zero (not the polynomial's end values: its 6th
        derivative, hence Omega_dot and M, does not vanish at the last break); a hover task is a
        constant path."""
        ta = np.asarray(t, dtype=float)
        if self.trajectory is not None:
            return self.trajectory.flat(ta, self.params, self.yaw)
        n = ta.size if ta.ndim else None
        d = np.zeros((7, 3) if n is None else (7, n, 3))
        d[0] = self.hover_target
        return flat_outputs(self.params, d, self.yaw)

    def reference(self, t: float) -> ReferencePoint:
        """The controller's reference at time ``t`` [s]."""
        return ReferencePoint.from_flat(self.flat(float(t)), t=float(t), yaw=self.yaw)

    @property
    def goal(self) -> np.ndarray:
        """Final payload target [m]."""
        if self.trajectory is None:
            return np.array(self.hover_target, dtype=float)
        return np.array(self.trajectory.waypoints[-1], dtype=float)

    @property
    def waypoint_schedule(self) -> tuple[np.ndarray, np.ndarray]:
        """(times (K,), payload positions (K, 3)) the flight is scored against: the plan's
        waypoints at its break times, or the hover target at the end."""
        if self.trajectory is None:
            return np.array([self.duration]), np.array([self.hover_target], dtype=float)
        return np.array(self.trajectory.breaks), np.array(self.trajectory.waypoints)

    @property
    def time_scale_alpha(self) -> float:
        return 1.0 if self.trajectory is None else float(self.trajectory.alpha)

    def is_success(self, metrics: dict[str, Any]) -> bool:
        return not self.criterion.failures(metrics)

    def from_time(self, t0: float) -> Task:
        """The task joined at time ``t0`` of its plan (reference state initialisation, Peng et
        al. 2018): the plan from ``t0`` on (:meth:`PayloadTrajectory.from_time`), started on
        the plan's state there (payload, cable, attitude, body rate, and the rotor thrusts of
        the plan's collective and moment, within the limits), ``t0`` less flight time, the
        waypoints not yet reached. ``t0 = 0`` is this task; ValueError for a hover task or
        ``t0`` outside ``[0, plan duration)``."""
        if self.trajectory is None:
            raise ValueError(f"task {self.name!r} has no plan to join at a time")
        traj = self.trajectory.from_time(t0)
        if traj is self.trajectory:
            return self
        t0 = float(traj.info["from_time"])
        s = self.trajectory.flat(t0, self.params, self.yaw)
        start = SlungState.from_payload(self.params, s.x_L, s.v_L, s.p, s.p_dot, s.R, s.Omega)
        start.motor_thrusts = allocate(self.params, float(s.f), s.M)
        return replace(
            self,
            start=start,
            duration=self.duration - t0,
            trajectory=traj,
            info={**self.info, "from_time": t0},
        )


# ---------------------------------------------------------------------------- waypoint files
def _check_waypoints(w: Any, where: str) -> np.ndarray:
    try:
        arr = np.array(w, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: waypoints must be a list of [x, y, z] numbers ({exc})") from exc
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(
            f"{where}: waypoints must be a list of [x, y, z] triples, got shape {arr.shape}"
        )
    if arr.shape[0] < 2:
        raise ValueError(f"{where}: need at least 2 waypoints, got {arr.shape[0]}")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        raise ValueError(
            f"{where}: waypoint {int(bad[0, 0])} is not finite: {arr[bad[0, 0]].tolist()}"
        )
    return arr


def _check_durations(d: Any, n_seg: int, where: str) -> np.ndarray:
    try:
        arr = np.array(d, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: durations must be a list of numbers ({exc})") from exc
    if arr.size != n_seg:
        raise ValueError(f"{where}: need one duration per segment ({n_seg}), got {arr.size}")
    bad = np.flatnonzero(~(np.isfinite(arr) & (arr > 0)))
    if bad.size:
        raise ValueError(
            f"{where}: durations[{int(bad[0])}] = {arr[bad[0]]!r} must be a positive number"
        )
    return arr


def load_waypoints(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read ``{"waypoints": [[x, y, z], ...], "durations": [...]}`` (durations optional).

    Raises ValueError naming the file and the problem: missing, a folder, unreadable, not UTF-8,
    or anything malformed. The task's bounds are checked later, by :func:`make_task`.
    """
    path = Path(path)
    text = read_text(path, "--waypoints")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict):
        raise ValueError(
            f"{path}: expected an object with a 'waypoints' field, got {type(doc).__name__}"
        )
    unknown = set(doc) - {"waypoints", "durations"}
    if unknown:
        raise ValueError(
            f"{path}: unknown fields {sorted(unknown)} (allowed: waypoints, durations)"
        )
    if "waypoints" not in doc:
        raise ValueError(f"{path}: missing the 'waypoints' field")
    w = _check_waypoints(doc["waypoints"], str(path))
    d = doc.get("durations")
    return w, (None if d is None else _check_durations(d, w.shape[0] - 1, str(path)))


# ---------------------------------------------------------------------------- bounds
WAYPOINT_MARGIN = 0.10
"""Clearance of a plan from the floor and the arena's walls [m]: the ``waypoints`` criterion's
waypoint tolerance, so a payload that passes within it still clears them."""


def flight_bounds(params: SystemParams) -> tuple[np.ndarray, np.ndarray]:
    """(lower (3,), upper (3,)) bounds on the payload centre of a ``waypoints`` plan [m].

    Below: the floor (z = 0) plus the payload sphere's radius (it is the lowest part: the
    vehicle hangs above it on the taut cable) plus :data:`WAYPOINT_MARGIN`. Elsewhere: the
    arena that ends a flight (``slungenv.world.metrics.ARENA_HALF_SIZE`` about the origin, on the
    payload centre) less the margin. Waypoints are checked against them and the planner keeps
    the path between waypoints inside them.
    """
    from slungenv.world.metrics import ARENA_HALF_SIZE  # world.metrics imports this module

    a = ARENA_HALF_SIZE - WAYPOINT_MARGIN
    lo = np.array([-a, -a, params.payload_radius + WAYPOINT_MARGIN])
    return lo, np.array([a, a, a])


def _check_bounds(w: np.ndarray, params: SystemParams, where: str) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = flight_bounds(params)
    for i, p in enumerate(w):
        for k, axis in enumerate("xyz"):
            if p[k] < lo[k] or p[k] > hi[k]:
                what = (
                    f"below the floor bound z >= {lo[2]:.3g} m (floor 0 + payload radius "
                    f"{params.payload_radius:g} m + margin {WAYPOINT_MARGIN:g} m)"
                    if k == 2 and p[k] < lo[k]
                    else f"outside the arena bound |{axis}| <= {hi[k]:.3g} m"
                )
                raise ValueError(
                    f"{where}: waypoint {i} {p.tolist()}: {axis} = {p[k]:g} m is {what}"
                )
    return lo, hi


# ---------------------------------------------------------------------------- builders
def _plan_task(
    name: str,
    seed: int,
    params: SystemParams,
    w: np.ndarray,
    d: np.ndarray | None,
    criterion: SuccessCriterion,
    description: str,
    hold: float = 1.0,
    **plan_kw: Any,
) -> Task:
    traj = plan_trajectory(w, d, params=params, **plan_kw)
    start = SlungState.from_payload(params, traj.waypoints[0])
    return Task(
        name=name,
        seed=seed,
        params=params,
        start=start,
        duration=traj.duration + hold,
        trajectory=traj,
        hover_target=None,
        obstacles=(),
        criterion=criterion,
        description=description,
        yaw=traj.yaw,
    )


def _hover(
    seed: int,
    params: SystemParams,
    cable_angle_deg: float = 60.0,
    azimuth_deg: float | None = None,
    target: Any = (0.0, 0.0, 1.5),
    duration: float = 5.0,
) -> Task:
    th = float(cable_angle_deg)
    if not (math.isfinite(th) and 0 <= th < 90):
        raise ValueError(f"cable_angle_deg must be in [0, 90), got {cable_angle_deg!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0, got {duration!r}")
    az = (
        np.random.default_rng(seed).uniform(0, 2 * math.pi)
        if azimuth_deg is None
        else math.radians(float(azimuth_deg))
    )
    target = np.asarray(target, dtype=float)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise ValueError(f"target must be 3 finite numbers, got {target!r}")
    if target[2] < params.l + 0.3:
        raise ValueError(f"target z = {target[2]} m leaves no room under the swung payload")
    t = math.radians(th)
    p = np.array([math.sin(t) * math.cos(az), math.sin(t) * math.sin(az), -math.cos(t)])
    x_Q = target + params.l * E3  # the quadrotor where it hovers over the target
    start = SlungState.from_payload(params, x_Q + params.l * p, p=p)
    crit = SuccessCriterion(max_completion_s=3.0)
    return Task(
        name="hover",
        seed=seed,
        params=params,
        start=start,
        duration=float(duration),
        trajectory=None,
        hover_target=target,
        obstacles=(),
        criterion=crit,
        description=f"recover from a {th:.0f} deg swing to hover at {target.tolist()}",
        info={"cable_angle_deg": th, "azimuth_deg": math.degrees(az)},
    )


def random_waypoints(seed: int, n: int | None = None) -> np.ndarray:
    """The seeded waypoint sequence of the ``waypoints`` task: n (default 4-6) points in
    x, y in [-1.5, 1.5], z in [1.2, 2.2] m, consecutive ones 0.6-2.0 m apart."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 7)) if n is None else int(n)
    if n < 2:
        raise ValueError(f"n_waypoints must be >= 2, got {n}")
    lo, hi = np.array([-1.5, -1.5, 1.2]), np.array([1.5, 1.5, 2.2])
    w = [rng.uniform(lo, hi)]
    while len(w) < n:
        for _ in range(1000):
            c = rng.uniform(lo, hi)
            if 0.6 <= np.linalg.norm(c - w[-1]) <= 2.0:
                break
        w.append(c)
    return np.array(w)


def _waypoints(
    seed: int,
    params: SystemParams,
    waypoints: Any,
    durations: Any,
    n_waypoints: int | None = None,
    aggressiveness: float = 1.0,
) -> Task:
    crit = SuccessCriterion(max_rmse_m=0.03, max_waypoint_err_m=0.10)
    if waypoints is None:
        w = random_waypoints(seed, n_waypoints)
        return _plan_task(
            "waypoints",
            seed,
            params,
            w,
            None,
            crit,
            f"{len(w)} random waypoints (seed {seed}) at the limits",
            aggressiveness=aggressiveness,
            floor=max(0.3, float(flight_bounds(params)[0][2])),
        )
    w = _check_waypoints(waypoints, "waypoints")
    d = None if durations is None else _check_durations(durations, w.shape[0] - 1, "durations")
    box = _check_bounds(w, params, "waypoints")
    # The planner keeps the box at sample points; 64 per segment leave a dip of about 1 mm
    # between them on a dive to the floor bound (16: 17 mm), well inside WAYPOINT_MARGIN.
    return _plan_task(
        "waypoints",
        seed,
        params,
        w,
        d,
        crit,
        f"{len(w)} given waypoints",
        box=box,
        constraint_samples=64,
    )


SWING_WAYPOINTS = (
    (0.0, 0.0, 2.0),
    (1.0, 0.0, 1.7),
    (2.0, 0.0, 2.0),
    (1.0, 0.0, 1.7),
    (0.0, 0.0, 2.0),
)
"""Out 2 m and back with a 0.3 m dip at each pass: planned at the limits, the cable angle peaks
above 60 deg (the dips turn the payload's path so its acceleration tilts the cable further)."""


def _swing(seed: int, params: SystemParams) -> Task:
    crit = SuccessCriterion(max_rmse_m=0.02, min_swing_deg=55.0, require_taut=True)
    task = _plan_task(
        "swing",
        seed,
        params,
        np.array(SWING_WAYPOINTS),
        None,
        crit,
        "out 2 m and back with dips, at the limits",
        aggressiveness=1.0,
    )
    fo = task.flat(np.linspace(0, task.trajectory.duration, 2000))
    task.info["plan_max_swing_deg"] = float(np.degrees(fo.cable_angle().max()))
    return task


# Window task: the plan and the opening, found by minimising the swept height of the system
# through the wall plane over the interior waypoints and durations (a one-off design search).
WINDOW_WAYPOINTS = ((-2.5, 0.0, 1.8), (-0.614, 0.0, 1.303), (0.692, 0.0, 2.249), (2.5, 0.0, 1.8))
WINDOW_DURATIONS = (1.309, 1.282, 1.493)
WINDOW_X = 0.528
WINDOW_MARGIN = 0.04  # clearance above and below the swept band [m]


def swept_band(
    params: SystemParams, flat: FlatOutputs, x_wall: float, half_thickness: float
) -> tuple[float, float, float]:
    """(z_lo, z_hi, |y|_max) swept by payload sphere, cable and frame box inside the wall slab
    |x - x_wall| <= half_thickness, over the samples of ``flat`` (taut, attachment at x_Q)."""
    r, fr, fh = params.payload_radius, params.frame_radius, params.frame_height
    corners = np.array(
        [[sx * fr, sy * fr, sz * fh] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    )
    xL, xQ, R = flat.x_L, flat.x_Q, flat.R
    lo, hi, ys = [], [], [0.0]
    m = np.abs(xL[:, 0] - x_wall) <= half_thickness + r
    lo.append(xL[m, 2] - r)
    hi.append(xL[m, 2] + r)
    ys.extend(np.abs(xL[m, 1]) + r)
    dx = xL[:, 0] - xQ[:, 0]
    dx = np.where(np.abs(dx) < 1e-12, 1e-12, dx)
    s0 = (x_wall - half_thickness - xQ[:, 0]) / dx
    s1 = (x_wall + half_thickness - xQ[:, 0]) / dx
    s0, s1 = np.maximum(np.minimum(s0, s1), 0.0), np.minimum(np.maximum(s0, s1), 1.0)
    m = s0 <= s1
    z0 = xQ[:, 2] + s0 * (xL[:, 2] - xQ[:, 2])
    z1 = xQ[:, 2] + s1 * (xL[:, 2] - xQ[:, 2])
    lo.append(np.minimum(z0, z1)[m])
    hi.append(np.maximum(z0, z1)[m])
    c = xQ[:, None, :] + np.einsum("ij,nkj->nik", corners, R)
    m = (c[:, :, 0].min(axis=1) <= x_wall + half_thickness) & (
        c[:, :, 0].max(axis=1) >= x_wall - half_thickness
    )
    lo.append(c[m, :, 2].min(axis=1))
    hi.append(c[m, :, 2].max(axis=1))
    ys.extend(np.abs(c[m, :, 1]).max(axis=1))
    lo_all, hi_all = np.concatenate(lo), np.concatenate(hi)
    if lo_all.size == 0:
        raise ValueError(f"the plan never crosses the wall plane x = {x_wall}")
    return float(lo_all.min()), float(hi_all.max()), float(max(ys))


def _window(seed: int, params: SystemParams) -> Task:
    half_t = 0.03
    w, d = np.array(WINDOW_WAYPOINTS), np.array(WINDOW_DURATIONS)
    crit = SuccessCriterion()
    task = _plan_task("window", seed, params, w, d, crit, "", floor=0.4)
    fo = task.flat(np.linspace(0, task.trajectory.duration, 4000))
    z_lo, z_hi, y_max = swept_band(params, fo, WINDOW_X, half_t)
    win = Window(
        x=WINDOW_X,
        half_thickness=half_t,
        z_lo=z_lo - WINDOW_MARGIN,
        z_hi=z_hi + WINDOW_MARGIN,
        y_half=max(0.4, y_max + WINDOW_MARGIN),
    )
    hanging = params.l + params.payload_radius + params.frame_height
    if not win.height < min(params.l, hanging):
        raise ValueError(
            f"window opening {win.height:.3f} m is not below the cable length "
            f"{params.l} m for these parameters: the swing would not be needed"
        )
    top, half_w = win.z_hi + 1.5, win.y_half + 2.0
    x, ht = win.x, half_t
    boxes = (
        Box("wall_below", (x, 0.0, win.z_lo / 2), (ht, half_w, win.z_lo / 2)),
        Box("wall_above", (x, 0.0, (win.z_hi + top) / 2), (ht, half_w, (top - win.z_hi) / 2)),
        Box(
            "wall_left",
            (x, (win.y_half + half_w) / 2, (win.z_lo + win.z_hi) / 2),
            ((ht, (half_w - win.y_half) / 2, win.height / 2)),
        ),
        Box(
            "wall_right",
            (x, -(win.y_half + half_w) / 2, (win.z_lo + win.z_hi) / 2),
            ((ht, (half_w - win.y_half) / 2, win.height / 2)),
        ),
    )
    desc = (
        f"swing through a {win.height:.2f} m high window (cable {params.l} m; a hanging "
        f"payload needs {hanging:.2f} m)"
    )
    info = {
        "window_height_m": win.height,
        "hanging_extent_m": hanging,
        "swept_band_m": [z_lo, z_hi],
        "plan_max_swing_deg": float(np.degrees(fo.cable_angle().max())),
    }
    return Task(
        name="window",
        seed=seed,
        params=params,
        start=task.start,
        duration=task.duration,
        trajectory=task.trajectory,
        hover_target=None,
        obstacles=boxes,
        criterion=crit,
        description=desc,
        yaw=task.yaw,
        window=win,
        info=info,
    )


def make_task(
    name: str,
    seed: int = 0,
    params: SystemParams = DEFAULT_PARAMS,
    waypoints: Any = None,
    durations: Any = None,
    **options: Any,
) -> Task:
    """Build a task by name (module docstring).

    Args:
        name: one of :data:`TASK_NAMES`.
        seed: seeds the hover direction and the random waypoints.
        params: the vehicle.
        waypoints, durations: user waypoints (N, 3) and optional segment durations for the
            ``waypoints`` task (durations are kept when feasible, else scaled to the limits).
        options: task-specific keywords: hover: ``cable_angle_deg``, ``azimuth_deg``, ``target``,
            ``duration``; waypoints: ``n_waypoints``, ``aggressiveness``.

    Raises:
        ValueError: unknown task (listing the valid names), bad options or waypoints.
    """
    if name not in TASK_NAMES:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_NAMES)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an int, got {seed!r}")
    if not isinstance(params, SystemParams):
        raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
    if (waypoints is not None or durations is not None) and name != "waypoints":
        raise ValueError(f"waypoints/durations apply to the 'waypoints' task only, not {name!r}")
    allowed = {
        "hover": {"cable_angle_deg", "azimuth_deg", "target", "duration"},
        "waypoints": {"n_waypoints", "aggressiveness"},
    }.get(name, set())
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(
            f"task {name!r} has no options {sorted(unknown)}; allowed: {sorted(allowed)}"
        )
    seed = int(seed)
    if name == "hover":
        return _hover(seed, params, **options)
    if name == "waypoints":
        return _waypoints(seed, params, waypoints, durations, **options)
    if name == "swing":
        return _swing(seed, params)
    return _window(seed, params)


__all__ = [
    "GOAL_TOLERANCE",
    "SWING_WAYPOINTS",
    "TASK_NAMES",
    "WAYPOINT_MARGIN",
    "SuccessCriterion",
    "Task",
    "Window",
    "flight_bounds",
    "load_waypoints",
    "make_task",
    "random_waypoints",
    "swept_band",
]
