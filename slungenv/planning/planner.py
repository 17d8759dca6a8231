"""plan_trajectory: waypoints -> minimum-6th-derivative payload trajectory within the limits."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.planning import qp
from slungenv.planning.timescale import (
    FeasibilityLimits,
    allocate_durations,
    find_time_scale,
)
from slungenv.planning.trajectory import PayloadTrajectory

ArrayLike = Any

DURATION_RANGE = (1e-6, 1e6)
"""Accepted segment durations and total_time [s]. The QP is solved in a normalised time unit,
so it is equally well scaled anywhere in this range (before that, 1e-5 s gave OSQP bounds of
3e32, past its 1e30 infinity); with the time-scale search reaching alpha in [1e-9, 1e9]
(:data:`~slungenv.planning.timescale.MAX_ALPHA`) any plan in it can be re-timed to flyable
durations, and every intermediate (cost ~T^-11 <= 1e66) stays far from float limits."""


def _waypoints(waypoints: ArrayLike) -> np.ndarray:
    try:
        w = np.array(waypoints, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"waypoints must be an (N, 3) array of numbers: {exc}") from exc
    if w.ndim != 2 or w.shape[1] != 3:
        raise ValueError(f"waypoints must be an (N, 3) array, got shape {w.shape}")
    if w.shape[0] < 2:
        raise ValueError(f"need at least 2 waypoints, got {w.shape[0]}")
    bad = np.argwhere(~np.isfinite(w))
    if bad.size:
        raise ValueError(
            f"waypoints must be finite: waypoint {int(bad[0, 0])} is {w[bad[0, 0]].tolist()}"
        )
    return w


def _in_duration_range(name: str, x: float) -> None:
    lo, hi = DURATION_RANGE
    if not lo <= x <= hi:
        raise ValueError(f"{name} = {x!r} s is outside the accepted range [{lo:g}, {hi:g}] s")


def _positive_scalar(name: str, v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {v!r}") from exc
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be positive and finite, got {v!r}")
    return x


def nominal_durations(
    waypoints: np.ndarray, nominal_speed: float, params: SystemParams
) -> np.ndarray:
    """Distance / speed per segment, at least a quarter of the payload's swing period.

    The floor keeps repeated or nearby waypoints from getting segments far shorter than the time
    scale on which the suspended payload can respond; time scaling adjusts the total afterwards.
    """
    d = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    floor = 0.25 * 2.0 * math.pi / params.swing_frequency
    return np.maximum(d / nominal_speed, floor)


def _derivative_constraints(
    name: str, spec: Mapping[int, ArrayLike] | None, n_wp: int
) -> dict[int, np.ndarray]:
    if spec is None:
        return {}
    if not isinstance(spec, Mapping):
        raise ValueError(
            f"{name} must be a mapping {{waypoint index: (3,) values, NaN = free}}, "
            f"got {type(spec).__name__}"
        )
    out = {}
    for k, v in spec.items():
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            raise ValueError(f"{name}: waypoint index must be an int, got {k!r}")
        if not 1 <= int(k) <= n_wp - 2:
            raise ValueError(
                f"{name}: waypoint index {k} is not interior (1..{n_wp - 2}); the ends "
                "are hover points with zero derivatives"
            )
        a = np.array(v, dtype=float).reshape(-1)
        if a.shape != (3,) or np.any(np.isinf(a)):
            raise ValueError(f"{name}[{k}] must be 3 finite numbers (NaN = free), got {v!r}")
        out[int(k)] = a
    return out


def _box(
    box: tuple[ArrayLike, ArrayLike] | None, floor: float | None, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    if box is None and floor is None:
        return None
    lo, hi = np.full(3, -np.inf), np.full(3, np.inf)
    if box is not None:
        try:
            lo = np.array(box[0], dtype=float).reshape(3)
            hi = np.array(box[1], dtype=float).reshape(3)
        except (TypeError, ValueError, IndexError) as exc:
            raise ValueError(f"box must be (lower (3,), upper (3,)), got {box!r}") from exc
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or not np.all(lo < hi):
            raise ValueError(f"box needs lower < upper on every axis (inf allowed), got {box!r}")
    if floor is not None:
        f = float(floor)
        if not math.isfinite(f):
            raise ValueError(f"floor must be finite, got {floor!r}")
        lo[2] = max(lo[2], f)
        if not lo[2] < hi[2]:
            raise ValueError(f"floor {f} is not below the box top {hi[2]}")
    for i, p in enumerate(w):
        for a, axis in enumerate("xyz"):
            if p[a] < lo[a]:
                what = (
                    "floor"
                    if (a == 2 and floor is not None and lo[2] == float(floor))
                    else "box lower bound"
                )
                raise ValueError(
                    f"waypoint {i} {axis} = {p[a]:.6g} is below the {what} {lo[a]:.6g}"
                )
            if p[a] > hi[a]:
                raise ValueError(
                    f"waypoint {i} {axis} = {p[a]:.6g} is above the box upper bound {hi[a]:.6g}"
                )
    return lo, hi


def _corridor(corridor: float | ArrayLike | None, m: int) -> np.ndarray | None:
    if corridor is None:
        return None
    c = np.array(corridor, dtype=float).reshape(-1)
    if c.size == 1:
        c = np.full(m, c[0])
    if c.shape != (m,) or np.any(np.isnan(c)) or not np.all(c > 0):
        raise ValueError(
            f"corridor must be one positive half-width or {m} of them (inf = none), "
            f"got {corridor!r}"
        )
    return c


def build_constraints(
    waypoints: np.ndarray,
    *,
    velocity: dict[int, np.ndarray] | None = None,
    acceleration: dict[int, np.ndarray] | None = None,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    corridor: np.ndarray | None = None,
    samples: int = 16,
) -> qp.QPConstraints:
    """QP constraints of MODEL.md (waypoints, hover ends) plus the optional ones."""
    n = waypoints.shape[0]
    fixed = np.zeros((n, qp.NCONT, 3), dtype=bool)
    values = np.zeros((n, qp.NCONT, 3))
    fixed[:, 0, :] = True
    values[:, 0, :] = waypoints
    fixed[0, 1:, :] = True
    fixed[-1, 1:, :] = True
    for d, spec in ((1, velocity or {}), (2, acceleration or {})):
        for k, v in spec.items():
            given = ~np.isnan(v)
            fixed[k, d, given] = True
            values[k, d, given] = v[given]
    return qp.QPConstraints(waypoints, fixed, values, box=box, corridor=corridor, samples=samples)


def plan_trajectory(
    waypoints: ArrayLike,
    durations: ArrayLike | None = None,
    *,
    params: SystemParams = DEFAULT_PARAMS,
    nominal_speed: float = 1.5,
    limits: FeasibilityLimits | None = None,
    time_scaling: bool = True,
    aggressiveness: float | None = None,
    total_time: float | None = None,
    velocity_constraints: Mapping[int, ArrayLike] | None = None,
    acceleration_constraints: Mapping[int, ArrayLike] | None = None,
    box: tuple[ArrayLike, ArrayLike] | None = None,
    floor: float | None = None,
    corridor: float | ArrayLike | None = None,
    constraint_samples: int = 16,
    yaw: float = 0.0,
    solver: str = "osqp",
) -> PayloadTrajectory:
    """Minimum-6th-derivative payload trajectory through ``waypoints``, hovering at both ends.

    Solves ``min int |x_L^(6)|^2 dt`` over order-11 segments (waypoints at the breaks,
    derivatives 0-5 continuous, derivatives 1-5 zero at both ends; MODEL.md, Planning) with
    OSQP, then scales time so the plan keeps ``limits`` through the exact flatness map.

    Args:
        waypoints: (N, 3) payload positions, N >= 2 [m].
        durations: N-1 segment durations [s], each in :data:`DURATION_RANGE`; None:
            distance / ``nominal_speed`` (see :func:`nominal_durations`).
        params: the vehicle (limits are checked through its flatness map).
        nominal_speed: speed for the default durations [m/s].
        limits: :class:`FeasibilityLimits` (default limits if None).
        time_scaling: scale time to the limits: the smallest alpha >= 1 that keeps them (given
            feasible durations are kept, alpha = 1). False: no check, alpha = 1.
        aggressiveness: in (0, 1]: re-allocate the segment durations (minimum cost at fixed
            total time) and fly in ``T_min / aggressiveness``, where T_min is the shortest
            total time that keeps the limits (1 = at the limits; scaling may then speed up).
        total_time: re-allocate the durations to this total [s] (minimum cost), then scale only
            if the limits need it (in :data:`DURATION_RANGE`). Exclusive with
            ``aggressiveness``.
        velocity_constraints, acceleration_constraints: {interior waypoint index: (3,) value}
            fixing the payload velocity / acceleration there (NaN components are free).
        box: (lower (3,), upper (3,)) bounds on x_L at ``constraint_samples`` points per
            segment (inf = unbounded). floor: lower bound on x_L's z (merged into the box).
        corridor: half-width(s) of square corridors around the straight line of each segment,
            enforced at the same sample points [m].
        yaw: constant yaw psi for the flatness check and :meth:`PayloadTrajectory.flat` [rad].
        solver: "osqp" (default) or "direct" (equality-only problems: stable QR, no OSQP).

    Returns:
        The trajectory, with ``alpha``, ``binding_constraint`` and diagnostics in ``info``.

    Raises:
        ValueError: bad inputs (naming the value), a waypoint outside the box or below the
            floor, infeasible constraints, or limits that no time scale can meet.
    """
    t_start = time.perf_counter()
    if not isinstance(params, SystemParams):
        raise TypeError(f"params must be a SystemParams, got {type(params).__name__}")
    w = _waypoints(waypoints)
    m = w.shape[0] - 1
    limits = FeasibilityLimits() if limits is None else limits
    if not isinstance(limits, FeasibilityLimits):
        raise TypeError(f"limits must be a FeasibilityLimits, got {type(limits).__name__}")
    yaw = float(yaw)
    if not math.isfinite(yaw):
        raise ValueError(f"yaw must be finite, got {yaw!r}")
    if solver not in ("osqp", "direct"):
        raise ValueError(f"solver must be 'osqp' or 'direct', got {solver!r}")
    if (
        isinstance(constraint_samples, bool)
        or not isinstance(constraint_samples, int)
        or constraint_samples < 1
    ):
        raise ValueError(f"constraint_samples must be a positive int, got {constraint_samples!r}")
    if aggressiveness is not None and total_time is not None:
        raise ValueError("give either aggressiveness or total_time, not both")
    if aggressiveness is not None:
        aggressiveness = _positive_scalar("aggressiveness", aggressiveness)
        if aggressiveness > 1:
            raise ValueError(f"aggressiveness must be in (0, 1], got {aggressiveness!r}")
        if not time_scaling:
            raise ValueError("aggressiveness needs time_scaling=True (it is defined by the limits)")
    if total_time is not None:
        total_time = _positive_scalar("total_time", total_time)
        _in_duration_range("total_time", total_time)

    if durations is None:
        T = nominal_durations(w, _positive_scalar("nominal_speed", nominal_speed), params)
        if T.max() > DURATION_RANGE[1]:
            _in_duration_range(f"distance / nominal_speed ({nominal_speed!r} m/s)", float(T.max()))
    else:
        try:
            T = np.array(durations, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"durations must be {m} numbers, got {durations!r}") from exc
        if T.size != m:
            raise ValueError(f"durations must have one entry per segment (N-1 = {m}), got {T.size}")
        bad = np.flatnonzero(~(np.isfinite(T) & (T > 0)))
        if bad.size:
            raise ValueError(
                f"durations must be positive and finite: durations[{int(bad[0])}] = {float(T[bad[0]])!r}"
            )
        out = np.flatnonzero((T < DURATION_RANGE[0]) | (T > DURATION_RANGE[1]))
        if out.size:
            _in_duration_range(f"durations[{int(out[0])}]", float(T[out[0]]))

    vel = _derivative_constraints("velocity_constraints", velocity_constraints, m + 1)
    acc = _derivative_constraints("acceleration_constraints", acceleration_constraints, m + 1)
    cons = build_constraints(
        w,
        velocity=vel,
        acceleration=acc,
        box=_box(box, floor, w),
        corridor=_corridor(corridor, m),
        samples=constraint_samples,
    )
    if solver == "direct" and cons.has_inequalities:
        raise ValueError(
            "solver='direct' handles equality constraints only; use 'osqp' with box/corridor"
        )

    info: dict[str, Any] = {}
    if aggressiveness is not None or total_time is not None:
        t0 = time.perf_counter()
        total = float(T.sum()) if total_time is None else total_time
        if np.ptp(w, axis=0).max() > 0:
            T, ainfo = allocate_durations(cons, T, total)
        else:
            T, ainfo = T * (total / T.sum()), {"iterations": 0, "cost_ratio": 1.0}
        info["allocation"] = {**ainfo, "time": time.perf_counter() - t0}

    def solve_at(durs: np.ndarray) -> qp.QPSolution:
        return qp.solve(cons, durs, solver=solver)

    sol = solve_at(T)
    info["qp"] = sol.info
    base = PayloadTrajectory(T, sol.coeffs, waypoints=w, yaw=yaw)
    moves = bool(np.ptp(w, axis=0).max() > 0) or not cons.scale_invariant
    if not time_scaling or not moves:  # a plan that stays put has nothing to scale
        info["time"] = time.perf_counter() - t_start
        return PayloadTrajectory(T, sol.coeffs, waypoints=w, yaw=yaw, info=info)

    if cons.scale_invariant:

        def make(alpha: float) -> tuple[PayloadTrajectory, float]:
            return base, alpha
    else:
        solved: dict[float, PayloadTrajectory] = {1.0: base}

        def make(alpha: float) -> tuple[PayloadTrajectory, float]:
            if alpha not in solved:
                solved[alpha] = PayloadTrajectory(
                    T * alpha, solve_at(T * alpha).coeffs, waypoints=w, yaw=yaw
                )
            return solved[alpha], 1.0

    t0 = time.perf_counter()
    res = find_time_scale(make, params, limits, yaw, allow_speedup=aggressiveness is not None)
    alpha, binding = res.alpha, res.binding
    if aggressiveness is not None and aggressiveness < 1:
        alpha = alpha / aggressiveness
    info["time_scale"] = {
        "alpha_min": res.alpha,
        "evaluations": res.evaluations,
        "time": time.perf_counter() - t0,
        "slack": res.report.slack,
        "max_cable_angle": res.report.max_cable_angle,
    }
    if alpha == 1.0:
        coeffs = sol.coeffs
    elif cons.scale_invariant:
        coeffs = sol.coeffs
    else:
        coeffs = solve_at(T * alpha).coeffs
    info["time"] = time.perf_counter() - t_start
    return PayloadTrajectory(
        T * alpha, coeffs, waypoints=w, alpha=alpha, binding_constraint=binding, yaw=yaw, info=info
    )


__all__ = ["DURATION_RANGE", "build_constraints", "nominal_durations", "plan_trajectory"]
