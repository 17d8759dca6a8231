"""Feasibility limits, the time scale that meets them, and time allocation over segments.

Scaling every break time by alpha keeps the path and divides the k-th derivative by alpha^k.
The planner picks the smallest alpha for which the plan, mapped through the exact flatness map,
keeps every limit in :class:`FeasibilityLimits` at every check point (MODEL.md asks for the
cable to stay taut; thrust, tilt and tension limits go beyond the paper so the controller keeps
authority). The check is dense (``samples_per_segment`` per segment) and each constraint's worst
local minima are refined on a 16x finer grid, so the sampled minimum is within ~1e-4 (relative)
of the true one and alpha within the bisection tolerance (0.2 %) of the smallest feasible one.

Time allocation (beyond the paper): with the total time fixed, the segment durations that
minimise the QP cost J solve ``min_theta log J(T_tot softmax(theta))`` (L-BFGS, with the
envelope-theorem gradient ``dJ*/dT_j`` of the equality-constrained QP re-solved inside). Because
J scales as ``T_tot^-11``, this is the same as minimising ``J + k_T T_tot`` for any k_T > 0: k_T
only sets the total, which the time scaling then sets from the limits instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.optimize as so

from slungenv.control.allocation import allocation_inverse
from slungenv.params import SystemParams
from slungenv.planning import polynomial as poly
from slungenv.planning import qp
from slungenv.planning.flatness import flat_outputs
from slungenv.planning.trajectory import PayloadTrajectory

MAX_ALPHA = 1e9
"""Largest time scale searched (and 1 / MAX_ALPHA the smallest). Scale-invariant plans are
re-timed, not re-solved, so the reach costs only ~30 checks; with durations of at least
1e-6 s (the planner's range) it reaches ~1000 s, and from 1e6 s down to ~1 ms."""

CONSTRAINTS = ("taut", "tension", "thrust_max", "thrust_min", "tilt", "cable_angle", "rotor")
"""Names of the limits, as reported in ``binding_constraint``."""


@dataclass(frozen=True)
class FeasibilityLimits:
    """Limits a planned trajectory must keep, all evaluated through the flatness map.

    Defaults, for the default vehicle (loaded thrust-to-weight 2.82):

    Attributes:
        taut_margin: MODEL.md's sufficient tautness condition with a margin,
            ``a_L . e3 >= -(1 - taut_margin) g``: the payload never accelerates downwards faster
            than 0.9 g (default 0.1), so it never approaches free fall.
        tension_min_ratio: cable tension ``>= ratio m_L g`` (default 0.2): the physical taut
            condition, with a fifth of the hover tension kept against gusts and model error.
        thrust_max_ratio: collective thrust ``f <= ratio f_max`` (default 0.8): 20 % of the
            motors' range (3.6 N, 0.56 g of the loaded vehicle) is left to the feedback.
        thrust_min_ratio: ``f >= f_min + ratio (f_max - f_min)`` (default 0.1): rotors keep some
            thrust, without which there is no differential thrust and so no attitude authority.
        tilt_max: angle of the thrust axis from the vertical [rad] (default 70 deg): beyond it
            the vertical thrust at the thrust limit, 0.8 f_max cos 70 = 4.9 N, no longer holds
            the loaded vehicle's weight (6.4 N) and the downward camera loses the payload.
        cable_angle_max: optional limit on the cable angle from the vertical [rad] (None: off).
        rotor_margin: per-rotor limit: the feed-forward collective thrust and roll/pitch moments
            ``(f, M_x, M_y)`` allocated to the four rotors keep each within
            ``[thrust_min + margin D, thrust_max - margin D]``, D = thrust_max - thrust_min
            (default 0.1; None: off), so the feedback keeps 10 % of every rotor's range. The yaw
            moment is left out on purpose: the payload and cable dynamics depend on the thrust
            vector only (yaw does not enter them), the allocation gives up yaw first when it
            saturates, and with constant yaw the c1 construction of R demands large yaw rates
            when the thrust axis tilts far towards +-c1 (measured: 44 rad/s, M_z = 8 N m at the
            70 deg tilt limit), which no rotor reaction torque (~0.1 N m here) can provide.
        samples_per_segment: check points per segment (uniform in normalised time, both ends
            included), refined near each constraint's worst points.
    """

    taut_margin: float = 0.1
    tension_min_ratio: float = 0.2
    thrust_max_ratio: float = 0.8
    thrust_min_ratio: float = 0.1
    tilt_max: float = math.radians(70.0)
    cable_angle_max: float | None = None
    rotor_margin: float | None = 0.1
    samples_per_segment: int = 64

    def __post_init__(self) -> None:
        def unit(name: str, lo_open: bool = False) -> None:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
            if not ((0 < v if lo_open else 0 <= v) and v <= 1):
                raise ValueError(f"{name} must be in {'(0' if lo_open else '[0'}, 1], got {v!r}")

        unit("taut_margin")
        unit("tension_min_ratio")
        unit("thrust_max_ratio", lo_open=True)
        unit("thrust_min_ratio")
        if self.thrust_min_ratio >= self.thrust_max_ratio:
            raise ValueError(
                f"thrust_min_ratio ({self.thrust_min_ratio}) must be below "
                f"thrust_max_ratio ({self.thrust_max_ratio})"
            )
        for name in ("tilt_max", "cable_angle_max"):
            v = getattr(self, name)
            if v is None and name == "cable_angle_max":
                continue
            if not isinstance(v, (int, float)) or not (0 < v < math.pi / 2):
                raise ValueError(f"{name} must be in (0, pi/2) rad, got {v!r}")
        if self.rotor_margin is not None:
            unit("rotor_margin")
            if not self.rotor_margin < 0.5:
                raise ValueError(f"rotor_margin must be below 0.5, got {self.rotor_margin!r}")
        if (
            isinstance(self.samples_per_segment, bool)
            or not isinstance(self.samples_per_segment, int)
            or self.samples_per_segment < 8
        ):
            raise ValueError(
                f"samples_per_segment must be an int >= 8, got {self.samples_per_segment!r}"
            )

    def check_hover(self, params: SystemParams) -> None:
        """ValueError naming the limit if even hovering violates it (then no alpha can help)."""
        W, g = params.hover_thrust, params.g
        f_hi = self.thrust_max_ratio * params.f_max
        f_lo = params.f_min + self.thrust_min_ratio * (params.f_max - params.f_min)
        if not f_hi > W:
            raise ValueError(
                f"limits infeasible at hover: thrust_max_ratio x f_max = {f_hi:.3f} N "
                f"does not exceed the hover thrust {W:.3f} N"
            )
        if not f_lo < W:
            raise ValueError(
                f"limits infeasible at hover: the thrust floor {f_lo:.3f} N "
                f"(thrust_min_ratio) is not below the hover thrust {W:.3f} N"
            )
        if not self.tension_min_ratio < 1.0 or not self.taut_margin < 1.0:
            raise ValueError(
                "limits infeasible at hover: tension_min_ratio and taut_margin must be < 1 "
                f"(hover tension is m_L g = {params.m_L * g:.3f} N)"
            )
        if self.rotor_margin is not None:
            D = params.thrust_max - params.thrust_min
            t_lo, t_hi = (
                params.thrust_min + self.rotor_margin * D,
                params.thrust_max - self.rotor_margin * D,
            )
            if not t_lo < W / 4 < t_hi:
                raise ValueError(
                    f"limits infeasible at hover: the hover rotor thrust {W / 4:.3f} N is "
                    f"outside the rotor range [{t_lo:.3f}, {t_hi:.3f}] N (rotor_margin)"
                )


@dataclass
class FeasibilityReport:
    """Worst case of every limit along a trajectory.

    ``slack[name]`` is the normalised distance to the limit at the worst check point (>= 0:
    kept): thrust and rotor slacks are in units of f_max and thrust_max, tension of m_L g,
    tautness of g, angles in rad. ``worst[name]`` is (value in natural units, time [s]);
    ``max_cable_angle`` the largest cable angle from the vertical on the check grid [rad].
    """

    slack: dict[str, float]
    worst: dict[str, tuple[float, float]]
    max_cable_angle: float = float("nan")

    @property
    def feasible(self) -> bool:
        return all(s >= 0.0 for s in self.slack.values())

    @property
    def worst_constraint(self) -> str:
        return min(self.slack, key=self.slack.__getitem__)


class _Checker:
    """Evaluates the limits of one trajectory at any time scale from its unscaled derivatives."""

    def __init__(
        self, traj: PayloadTrajectory, params: SystemParams, limits: FeasibilityLimits, yaw: float
    ) -> None:
        self.traj, self.params, self.limits, self.yaw = traj, params, limits, yaw
        S = limits.samples_per_segment
        m = traj.n_segments
        self.seg = np.repeat(np.arange(m), S + 1)
        self.tau = np.tile(np.linspace(0.0, 1.0, S + 1), m)
        self.base = self._derivs(self.seg, self.tau)
        self.h = 1.0 / S
        if limits.rotor_margin is not None:
            self.Ainv = allocation_inverse(params)

    def _derivs(self, seg: np.ndarray, tau: np.ndarray) -> np.ndarray:
        c, T = self.traj.coeffs[seg], self.traj.durations[seg]
        return np.stack([poly.evaluate(c, tau, k) / T[:, None] ** k for k in range(7)])

    def slacks(self, derivs: np.ndarray, alpha: float) -> dict[str, np.ndarray]:
        """Normalised slack of every active limit at each sample (>= 0 where kept)."""
        p, lim = self.params, self.limits
        d = derivs / (alpha ** np.arange(7))[:, None, None]
        g = p.g
        out: dict[str, np.ndarray] = {}
        u = d[2] + np.array([0.0, 0.0, g])
        out["taut"] = u[:, 2] / g - lim.taut_margin
        out["tension"] = np.linalg.norm(u, axis=1) / g - lim.tension_min_ratio
        try:
            fo = flat_outputs(p, d, self.yaw)
        except ValueError:
            # Singular map (free fall or zero thrust): infeasible by the tautness limits above.
            # Every active limit gets a value, so all reports have the same keys.
            bad = np.minimum(out["taut"], -1.0)
            names = ["thrust_max", "thrust_min", "tilt"]
            names += ["cable_angle"] * (lim.cable_angle_max is not None)
            names += ["rotor"] * (lim.rotor_margin is not None)
            for name in names:
                out[name] = bad
            return out
        f_hi = lim.thrust_max_ratio * p.f_max
        f_lo = p.f_min + lim.thrust_min_ratio * (p.f_max - p.f_min)
        out["thrust_max"] = (f_hi - fo.f) / p.f_max
        out["thrust_min"] = (fo.f - f_lo) / p.f_max
        out["tilt"] = lim.tilt_max - np.arccos(np.clip(fo.R[:, 2, 2], -1.0, 1.0))
        if lim.cable_angle_max is not None:
            out["cable_angle"] = lim.cable_angle_max - fo.cable_angle()
        if lim.rotor_margin is not None:
            wrench = np.concatenate([fo.f[:, None], fo.M[:, :2], np.zeros((fo.f.size, 1))], axis=1)
            rotors = wrench @ self.Ainv.T
            D = p.thrust_max - p.thrust_min
            t_lo, t_hi = p.thrust_min + lim.rotor_margin * D, p.thrust_max - lim.rotor_margin * D
            out["rotor"] = np.minimum(t_hi - rotors, rotors - t_lo).min(axis=1) / p.thrust_max
        return out

    def report(self, alpha: float, refine: bool = True) -> FeasibilityReport:
        sl = self.slacks(self.base, alpha)
        best = {k: (float(v.min()), int(np.argmin(v)), None) for k, v in sl.items()}
        if refine:
            # Refine around the 3 lowest local minima of each constraint on a 16x finer grid.
            seg_r, tau_r = [], []
            fine = np.linspace(-1.0, 1.0, 33) * self.h
            for v in sl.values():
                left = np.concatenate([[np.inf], v[:-1]])
                right = np.concatenate([v[1:], [np.inf]])
                cand = np.flatnonzero((v <= left) & (v <= right))
                cand = cand[np.argsort(v[cand])[:3]]
                for i in cand:
                    tt = np.clip(self.tau[i] + fine, 0.0, 1.0)
                    seg_r.append(np.full(tt.size, self.seg[i]))
                    tau_r.append(tt)
            if seg_r:
                sg, tu = np.concatenate(seg_r), np.concatenate(tau_r)
                slr = self.slacks(self._derivs(sg, tu), alpha)
                for k, v in slr.items():
                    i = int(np.argmin(v))
                    if v[i] < best[k][0]:
                        best[k] = (float(v[i]), i, (sg, tu))
        slack, worst = {}, {}
        for k, (val, i, where) in best.items():
            sg, tu = (self.seg, self.tau) if where is None else where
            t = float(self.traj.breaks[sg[i]] + tu[i] * self.traj.durations[sg[i]]) * alpha
            slack[k] = val
            worst[k] = (self._natural(k, val), t)
        u = self.base[2] / alpha**2 + np.array([0.0, 0.0, self.params.g])
        cable = np.arccos(np.clip(u[:, 2] / np.linalg.norm(u, axis=1), -1.0, 1.0))
        return FeasibilityReport(slack=slack, worst=worst, max_cable_angle=float(cable.max()))

    def _natural(self, name: str, slack: float) -> float:
        """Slack back to the constrained quantity in natural units."""
        p, lim = self.params, self.limits
        if name == "taut":
            return (slack + lim.taut_margin) * p.g - p.g  # a_L . e3 [m/s^2]
        if name == "tension":
            return (slack + lim.tension_min_ratio) * p.m_L * p.g  # [N]
        if name == "thrust_max":
            return lim.thrust_max_ratio * p.f_max - slack * p.f_max  # f [N]
        if name == "thrust_min":
            return p.f_min + lim.thrust_min_ratio * (p.f_max - p.f_min) + slack * p.f_max
        if name == "tilt":
            return lim.tilt_max - slack  # [rad]
        if name == "cable_angle":
            return float(lim.cable_angle_max) - slack
        return slack * p.thrust_max  # rotor: distance to the nearer rotor limit [N]


def check_feasibility(
    traj: PayloadTrajectory,
    params: SystemParams,
    limits: FeasibilityLimits | None = None,
    yaw: float | None = None,
) -> FeasibilityReport:
    """Worst case of every limit along ``traj`` (dense check with local refinement)."""
    limits = FeasibilityLimits() if limits is None else limits
    return _Checker(traj, params, limits, traj.yaw if yaw is None else float(yaw)).report(1.0)


@dataclass
class ScaleResult:
    alpha: float
    binding: str | None
    report: FeasibilityReport
    evaluations: int


def find_time_scale(
    make: Callable[[float], tuple[PayloadTrajectory, float]],
    params: SystemParams,
    limits: FeasibilityLimits,
    yaw: float,
    *,
    allow_speedup: bool = False,
    rtol: float = 2e-3,
    max_alpha: float = MAX_ALPHA,
    min_alpha: float = 1.0 / MAX_ALPHA,
) -> ScaleResult:
    """Smallest alpha (to ``rtol``, by bisection on log alpha) for which every limit holds.

    The bracket is found by doubling (halving) alpha, capped at ``max_alpha`` (``min_alpha``);
    the ValueError when even ``max_alpha`` violates a limit reports that limit's (negative)
    slack there.

    ``make(alpha)`` returns (trajectory, extra scale s): the limits are checked on ``traj``'s
    derivatives divided by ``s^k``. For problems that are invariant under time scaling, make
    returns the unscaled plan and s = alpha (no re-solve); otherwise it re-solves the QP at
    alpha and returns s = 1. Without ``allow_speedup``, a plan feasible at alpha = 1 keeps it.
    Feasibility is assumed monotone in alpha above the result (it is for scale-invariant plans:
    every limit tends to hover as alpha grows), and checked at the returned value.
    """
    limits.check_hover(params)
    cache: dict[float, FeasibilityReport] = {}
    checkers: dict[int, _Checker] = {}

    def rep(alpha: float) -> FeasibilityReport:
        if alpha not in cache:
            traj, s = make(alpha)
            key = id(traj)
            if key not in checkers:
                checkers.clear()
                checkers[key] = _Checker(traj, params, limits, yaw)
            cache[alpha] = checkers[key].report(s)
        return cache[alpha]

    r1 = rep(1.0)
    if r1.feasible and not allow_speedup:
        return ScaleResult(1.0, None, r1, len(cache))
    if r1.feasible:
        hi, lo = 1.0, max(0.5, min_alpha)
        while rep(lo).feasible:
            if lo <= min_alpha:
                raise ValueError(f"time scale {min_alpha:g} still feasible: the plan does not move")
            hi, lo = lo, max(lo / 2, min_alpha)
    else:
        # Capped at max_alpha and reporting the report *at* the cap: doubling past the cap and
        # reporting there named a limit that was in fact kept (positive slack).
        lo, hi = 1.0, min(2.0, max_alpha)
        while not rep(hi).feasible:
            if hi >= max_alpha:
                r = rep(hi)
                worst = r.worst_constraint
                raise ValueError(
                    f"no time scale up to {max_alpha:g} meets the limits: at alpha = "
                    f"{hi:g}, '{worst}' is still violated (slack {r.slack[worst]:.3g}; "
                    "negative = violated)"
                )
            lo, hi = hi, min(hi * 2, max_alpha)
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        if rep(mid).feasible:
            hi = mid
        else:
            lo = mid
    r_lo = rep(lo)
    binding = r_lo.worst_constraint
    return ScaleResult(hi, binding, rep(hi), len(cache))


def allocate_durations(
    cons: qp.QPConstraints, durations: np.ndarray, total_time: float, max_iter: int = 100
) -> tuple[np.ndarray, dict[str, float]]:
    """Segment durations summing to ``total_time`` that minimise the QP cost J (equality rows).

    Box / corridor rows are left out of the allocation (they are path constraints; the final
    solve includes them).
    """
    T0 = np.asarray(durations, dtype=float)
    cons_eq = qp.QPConstraints(cons.waypoints, cons.fixed, cons.values, samples=cons.samples)
    m = T0.size
    if m == 1:
        return np.array([float(total_time)]), {"iterations": 0, "cost_ratio": 1.0}
    theta0 = np.log(T0 / T0.sum())

    def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
        w = np.exp(theta - theta.max())
        T = total_time * w / w.sum()
        try:
            sol = qp.solve_direct(cons_eq, T)
        except ValueError:
            # Numerically degenerate split: report a poor, finite value that points back to the
            # start so the line search backs off instead of failing.
            d = theta - theta0
            return J0_log + 50.0 + float(d @ d), 2.0 * d
        J = max(sol.cost, 1e-300)
        g = qp.cost_gradient(sol, T)
        # d log J / d theta = (1/J) (diag(T) - T T^T / T_tot) g
        grad = (T * g - T * float(T @ g) / total_time) / J
        return math.log(J), grad

    J0_log = math.inf
    J0_log = fun(theta0)[0]
    J0 = math.exp(J0_log)
    # Bound each segment's log-share to within a factor e^2 of its initial value
    # (about 7x): unbounded steps can shrink a short segment until the QP is numerically degenerate.
    bounds = [(th - 2.0, th + 2.0) for th in theta0]
    res = so.minimize(
        fun,
        theta0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"maxiter": max_iter, "gtol": 1e-7},
    )
    w = np.exp(res.x - res.x.max())
    T = total_time * w / w.sum()
    return T, {"iterations": int(res.nit), "cost_ratio": float(math.exp(res.fun) / J0)}


__all__ = [
    "CONSTRAINTS",
    "MAX_ALPHA",
    "FeasibilityLimits",
    "FeasibilityReport",
    "ScaleResult",
    "allocate_durations",
    "check_feasibility",
    "find_time_scale",
]
