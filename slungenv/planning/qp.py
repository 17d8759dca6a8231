"""The minimum-6th-derivative QP: assembly, OSQP solve, active-set refinement, direct solve.

Decision variables: the physical derivatives ``x^(d)(t_j)``, d = 0..5, at every break j and axis
(see :mod:`.polynomial`). With these, continuity of derivatives 0..5 at interior breaks holds by
construction, and MODEL.md's remaining constraints are equality rows of the QP:

* waypoints ``x(t_j) = w_j`` (all j),
* hover ends ``x^(k)(t_0) = x^(k)(t_m) = 0``, k = 1..5,
* optional per-waypoint velocity / acceleration values (interior breaks),

plus optional inequality rows at sample points of every segment (axis-aligned box, square
corridor around the straight line between consecutive waypoints).

Conditioning: normalised time per segment keeps each polynomial well conditioned, the
variables are Jacobi-scaled (unit diagonal of the cost Hessian) and every constraint row is
normalised. That is not enough when short and long segments meet: a segment's cost scales as
``T^-11``, so next to a 0.3 s segment a 10 s one contributes 1e-16 of the Hessian entries it
shares, and forming the Hessian (normal equations) rounds its information away (measured: 0.5 m
position errors on a 20-segment problem with durations 0.3-10 s). The exact solves here therefore
work on the square-root form ``J = sum_j |L_j z_j|^2`` (:func:`.polynomial.segment_cost_factor`)
with Householder QR, rows sorted by norm and column pivoting, which is row-wise backward stable
(Cox & Higham, BIT 38, 1998): each segment's rows are perturbed relative to their own size, and
the same problem solves to ~1e-11 m.

Accuracy: OSQP (1.x, with polishing) is the solver; a first-order method gets to ~1e-6 at best on
these problems, and an equality-only problem gives it no active set to find. Its answer goes
through an active-set refinement: the equality rows plus the inequality rows OSQP reports active
(by its dual variables) define an equality-constrained least-squares problem, solved by the
null-space method with the stable QR above; violated rows are added and rows with wrong-signed
multipliers dropped until the KKT conditions hold. That is OSQP's polishing step done without
regularisation and without normal equations; ``info`` reports it (``refined``, residuals before
and after). When OSQP stops far from the solution (durations spread over ~30x with box or
corridor rows), the refinement restarts from the equality-only optimum and adds one row at a time;
that always settled in the cases tried but can take hundreds of QR solves (measured: 30 s for 20
segments of 0.3-10 s in a 0.3 m corridor, 1 ms-1 s for durations within a factor of 6), and a
RuntimeError reports it if it does not settle. Inequalities hold at the sample points only;
between them a box can be crossed by a little (measured: ~1-3 mm with 16 samples per segment).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from slungenv.planning import polynomial as poly

NCONT = poly.NCONT


@dataclass(frozen=True)
class QPConstraints:
    """Everything about the QP that does not depend on the segment durations.

    Attributes:
        waypoints: (m + 1, 3) positions at the breaks.
        fixed: (m + 1, 6, 3) mask of fixed physical derivatives ``x^(d)(t_j)`` per axis.
        values: (m + 1, 6, 3) their values (ignored where not fixed).
        box: (lower (3,), upper (3,)) bounds on x_L at the sample points, or None.
        corridor: (m,) half-widths of square corridors around each straight segment (inf: none),
            or None.
        samples: inequality sample points per segment (interior, uniformly spaced in tau).
    """

    waypoints: np.ndarray
    fixed: np.ndarray
    values: np.ndarray
    box: tuple[np.ndarray, np.ndarray] | None = None
    corridor: np.ndarray | None = None
    samples: int = 16

    @property
    def n_segments(self) -> int:
        return self.waypoints.shape[0] - 1

    @property
    def has_inequalities(self) -> bool:
        return self.box is not None or self.corridor is not None

    @property
    def scale_invariant(self) -> bool:
        """True when scaling every duration by alpha maps the optimum to the scaled optimum.

        That holds when all fixed derivatives of order >= 1 are zero (the cost is homogeneous in
        the durations and position constraints do not involve time).
        """
        return not np.any(self.values[:, 1:, :][self.fixed[:, 1:, :]])


@dataclass
class QPSolution:
    """Optimal break derivatives and segment coefficients for given durations."""

    z: np.ndarray  # (m + 1, 6, 3) physical derivatives at the breaks
    coeffs: np.ndarray  # (m, 12, 3) tau-monomial coefficients
    cost: float  # int |x^(6)|^2 dt summed over axes
    info: dict[str, Any] = field(default_factory=dict)


def _cost_blocks(durations: np.ndarray) -> np.ndarray:
    """Per-axis cost Hessian (dense, (6(m+1))^2) in the physical break derivatives."""
    m = durations.size
    nz = NCONT * (m + 1)
    P = np.zeros((nz, nz))
    for j, T in enumerate(durations):
        s = slice(NCONT * j, NCONT * j + 2 * NCONT)
        P[s, s] += poly.segment_cost_matrix(float(T))
    return P


def _coefficients(z: np.ndarray, durations: np.ndarray) -> np.ndarray:
    return np.stack([poly.coefficients(z[j], z[j + 1], float(T)) for j, T in enumerate(durations)])


def trajectory_cost(coeffs: np.ndarray, durations: np.ndarray) -> float:
    """``int |x^(6)|^2 dt`` from tau-monomial coefficients: sum_j T_j^-11 tr(c_j^T Q6 c_j)."""
    c = np.asarray(coeffs, dtype=float)
    T = np.asarray(durations, dtype=float)
    per = np.einsum("jna,nm,jma->j", c, poly.COST_TAU, c)
    return float(np.sum(per * T ** (-2.0 * poly.COST_ORDER + 1)))


def _factor_blocks(durations: np.ndarray) -> np.ndarray:
    """Per-axis square-root cost matrix F (6m x 6(m+1)): J_axis = |F z_axis|^2."""
    m = durations.size
    F = np.zeros((NCONT * m, NCONT * (m + 1)))
    for j, T in enumerate(durations):
        F[NCONT * j : NCONT * (j + 1), NCONT * j : NCONT * j + 2 * NCONT] = (
            poly.segment_cost_factor(float(T))
        )
    return F


def _qr_lstsq(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """argmin |A x - b| by Householder QR with rows sorted by norm and column pivoting.

    Row-wise backward stable, which matters here because row norms span many orders of magnitude.
    Raises ValueError if A is (numerically) rank deficient.
    """
    order = np.argsort(-np.linalg.norm(A, axis=1), kind="stable")
    Q, R, piv = sla.qr(A[order], mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    if diag.size and not diag[-1] > 1e-14 * diag[0]:
        raise ValueError(
            "trajectory QP is degenerate: the cost does not determine every free variable"
        )
    x = np.empty(A.shape[1])
    x[piv] = sla.solve_triangular(R, Q.T @ b[order])
    return x


def _constrained_lstsq(
    A: np.ndarray, c: np.ndarray, G: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """min 1/2 |A x + c|^2 s.t. G x = h (null-space method), with the multipliers nu of
    ``A^T (A x + c) + G^T nu = 0``. Linearly dependent rows of G get nu = 0 (they must be
    consistent with the others; the caller checks feasibility)."""
    if G.shape[0] == 0:
        return _qr_lstsq(A, -c), np.zeros(0)
    Q, R, piv = sla.qr(G.T, mode="full", pivoting=True)
    rd = np.abs(np.diag(R))
    k = int(np.sum(rd > 1e-12 * rd[0])) if rd.size else 0
    R1 = R[:k, :k]
    rows = piv[:k]
    Q1, Q2 = Q[:, :k], Q[:, k:]
    xp = Q1 @ sla.solve_triangular(R1, h[rows], trans="T")
    x = xp + Q2 @ _qr_lstsq(A @ Q2, -(A @ xp + c)) if Q2.shape[1] else xp
    nu = np.zeros(G.shape[0])
    nu[rows] = -sla.solve_triangular(R1, Q1.T @ (A.T @ (A @ x + c)))
    return x, nu


def solve_direct(cons: QPConstraints, durations: np.ndarray) -> QPSolution:
    """Equality-only optimum: fixed variables eliminated, least squares by stable QR per axis.

    Used inside the time allocation, where the problem is re-solved many times; inequality rows
    are not supported here (raises ValueError).
    """
    if cons.has_inequalities:
        raise ValueError("solve_direct handles equality constraints only (no box or corridor)")
    T = np.asarray(durations, dtype=float)
    t0 = time.perf_counter()
    F = _factor_blocks(T)
    z = cons.values.copy()
    z[~cons.fixed] = 0.0
    for a in range(3):
        fx = cons.fixed[:, :, a].ravel()
        free = ~fx
        if not free.any():
            continue
        za = z[:, :, a].ravel()
        za[free] = _qr_lstsq(F[:, free], -F[:, fx] @ za[fx])
        z[:, :, a] = za.reshape(-1, NCONT)
    coeffs = _coefficients(z, T)
    info = {"solver": "direct", "solve_time": time.perf_counter() - t0}
    return QPSolution(z=z, coeffs=coeffs, cost=trajectory_cost(coeffs, T), info=info)


def cost_gradient(sol: QPSolution, durations: np.ndarray) -> np.ndarray:
    """dJ*/dT_j of the equality-constrained optimum (envelope theorem).

    The constraints do not depend on the durations in the physical variables, so the derivative
    of the optimal cost is the partial derivative of each segment's cost at fixed z.
    """
    T = np.asarray(durations, dtype=float)
    g = np.empty(T.size)
    for j, Tj in enumerate(T):
        zz = np.concatenate([sol.z[j], sol.z[j + 1]], axis=0)  # (12, 3)
        g[j] = float(np.einsum("ia,ij,ja->", zz, poly.segment_cost_gradient(float(Tj)), zz))
    return g


def _corridor_normals(direction: np.ndarray) -> np.ndarray:
    """Two unit normals of a segment direction (or the 3 axes for a zero-length segment)."""
    n = np.linalg.norm(direction)
    if n < 1e-12:
        return np.eye(3)
    u = direction / n
    # Complete with the axis least aligned with u, for a well-conditioned basis.
    e = np.eye(3)[int(np.argmin(np.abs(u)))]
    n1 = np.cross(u, e)
    n1 /= np.linalg.norm(n1)
    return np.stack([n1, np.cross(u, n1)])


def _assemble(cons: QPConstraints, T: np.ndarray) -> dict[str, Any]:
    """Scaled OSQP data. Variables y = z / d (axis-major), rows normalised to unit max-norm."""
    m = T.size
    nz = NCONT * (m + 1)
    P1 = _cost_blocks(T)
    d1 = 1.0 / np.sqrt(np.diag(P1))
    Ps1 = P1 * d1[:, None] * d1[None, :]
    d = np.tile(d1, 3)
    P = sp.block_diag([sp.csc_matrix(Ps1)] * 3, format="csc")

    rows, cols, vals, lo, hi, kind = [], [], [], [], [], []
    fixed_cols: list[int] = []
    r = 0
    # Equality rows: the fixed variables (waypoints, hover ends, given velocities/accelerations).
    for a in range(3):
        idx = np.flatnonzero(cons.fixed[:, :, a].ravel())
        v = cons.values[:, :, a].ravel()[idx]
        for i, val in zip(idx, v, strict=True):
            rows.append(r)
            cols.append(a * nz + i)
            fixed_cols.append(a * nz + i)
            vals.append(1.0)
            lo.append(val / d1[i])
            hi.append(val / d1[i])
            kind.append(0)
            r += 1
    n_eq = r
    ns = cons.samples
    tau = (np.arange(ns) + 1.0) / (ns + 1.0)
    if cons.has_inequalities:
        for j, Tj in enumerate(T):
            B = poly.end_basis(tau, float(Tj), 0)  # (ns, 12) weights on this segment's 12 vars
            local = NCONT * j + np.arange(2 * NCONT)
            specs: list[tuple[np.ndarray, float, float, int]] = []  # (axis weights, lo, hi, kind)
            if cons.box is not None:
                blo, bhi = cons.box
                for a in range(3):
                    if np.isfinite(blo[a]) or np.isfinite(bhi[a]):
                        specs.append((np.eye(3)[a], float(blo[a]), float(bhi[a]), 1))
            if cons.corridor is not None and np.isfinite(cons.corridor[j]):
                w0 = cons.waypoints[j]
                for nvec in _corridor_normals(cons.waypoints[j + 1] - w0):
                    c0 = float(nvec @ w0)
                    rj = float(cons.corridor[j])
                    specs.append((nvec, c0 - rj, c0 + rj, 2))
            for wax, blo_, bhi_, k in specs:
                for s in range(ns):
                    rc, rv = [], []
                    for a in range(3):
                        if wax[a] != 0.0:
                            rc.append(a * nz + local)
                            rv.append(wax[a] * B[s] * d1[local])
                    cc = np.concatenate(rc)
                    vv = np.concatenate(rv)
                    nrm = np.abs(vv).max()
                    rows.extend([r] * cc.size)
                    cols.extend(cc.tolist())
                    vals.extend((vv / nrm).tolist())
                    lo.append(blo_ / nrm)
                    hi.append(bhi_ / nrm)
                    kind.append(k)
                    r += 1
    A = sp.csc_matrix((vals, (rows, cols)), shape=(r, 3 * nz))
    F1 = _factor_blocks(T) * d1[None, :]
    fixed_arr = np.array(fixed_cols, dtype=int)
    free_mask = np.ones(3 * nz, dtype=bool)
    free_mask[fixed_arr] = False
    return {
        "P": P,
        "A": A,
        "l": np.array(lo),
        "u": np.array(hi),
        "d": d,
        "n_eq": n_eq,
        "kind": np.array(kind, dtype=int),
        "nz": nz,
        "F": sla.block_diag(F1, F1, F1),
        "fixed_cols": fixed_arr,
        "y_fixed": np.array(lo[:n_eq]),
        "axis_free": (np.arange(3 * nz) // nz)[free_mask],
    }


OSQP_SETTINGS: dict[str, Any] = {
    "verbose": False,
    "eps_abs": 1e-7,
    "eps_rel": 1e-7,
    "max_iter": 4_000,
    "polishing": True,
    "polish_refine_iter": 10,
    "scaling": 10,
    "adaptive_rho": True,
}
"""OSQP 1.x settings: tight tolerances and polishing. On problems mixing very short and very long
segments OSQP stops at ``max_iter`` short of them; the refinement below then does the rest (it
needs OSQP's answer only for the active set, and verifies the KKT conditions itself)."""


def _blockwise_lstsq(
    A: np.ndarray, c: np.ndarray, G: np.ndarray, h: np.ndarray, axis: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_constrained_lstsq` per axis when no constraint row couples axes (A is block
    diagonal by axis: the cost never couples them), else jointly."""
    row_axes = [np.unique(axis[np.abs(G[i]) > 0]) for i in range(G.shape[0])]
    if any(ra.size > 1 for ra in row_axes):
        return _constrained_lstsq(A, c, G, h)
    x = np.empty(A.shape[1])
    nu = np.empty(G.shape[0])
    row_axis = np.array([int(ra[0]) if ra.size else -1 for ra in row_axes], dtype=int)
    for a in range(3):
        cols = axis == a
        if not cols.any():
            continue
        rows = np.flatnonzero(np.abs(A[:, cols]).sum(axis=1) > 0)
        g = row_axis == a
        xa, nua = _constrained_lstsq(A[np.ix_(rows, cols)], c[rows], G[np.ix_(g, cols)], h[g])
        x[cols] = xa
        nu[g] = nua
    return x, nu


def _refine(
    data: dict[str, Any], lam0: np.ndarray | None, max_iter: int = 25
) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Active-set iterations on the least-squares KKT system.

    From OSQP's active set (``lam0``: the rows its duals mark active), primal-dual active-set
    updates: add every violated row, drop every row whose multiplier has the wrong sign; they
    settle in one or a few iterations when OSQP's guess is close. With ``lam0 = None`` it
    starts from no active row (the equality-only optimum) and changes one row per iteration
    (drop the worst wrong-signed multiplier, else add the most violated row), the slow but
    robust way for when OSQP stopped far from the solution. Either switches to one change per
    iteration if the set repeats. Returns (y, multipliers of all rows, iterations), or None
    if it did not settle within ``max_iter``.
    """
    A, l, u, n_eq = data["A"], data["l"], data["u"], data["n_eq"]
    fixed_cols, y_fixed = data["fixed_cols"], data["y_fixed"]
    n = A.shape[1]
    free = np.ones(n, dtype=bool)
    free[fixed_cols] = False
    F = data["F"]
    Ff, c = F[:, free], F[:, fixed_cols] @ y_fixed
    Gi = A[n_eq:].toarray()
    Gf, shift = Gi[:, free], Gi[:, fixed_cols] @ y_fixed
    li, ui = l[n_eq:], u[n_eq:]
    ni = Gi.shape[0]
    side = np.zeros(ni, dtype=int)  # 0 inactive, -1 lower bound active, +1 upper bound active
    if ni and lam0 is not None:
        lam = lam0[n_eq:]
        act = np.abs(lam) > 1e-7 * max(1.0, float(np.abs(lam).max()))
        side[act] = np.sign(lam[act]).astype(int)
    bscale = (
        1.0
        + np.where(np.isfinite(li), np.abs(li), 0.0)
        + np.where(np.isfinite(ui), np.abs(ui), 0.0)
    )
    tol = 1e-10
    y = np.empty(n)
    y[fixed_cols] = y_fixed
    seen: set[bytes] = set()
    single = lam0 is None
    for it in range(1, max_iter + 1):
        W = np.flatnonzero(side)
        h = np.where(side[W] > 0, ui[W], li[W]) - shift[W]
        x, nu = _blockwise_lstsq(Ff, c, Gf[W], h, data["axis_free"])
        y[free] = x
        g = Gi @ y
        viol = np.maximum(li - g, g - ui) / bscale
        viol[W] = -np.inf
        wrong = np.full(ni, -np.inf)
        wrong[W] = -nu * side[W]  # upper-active needs nu >= 0, lower-active nu <= 0
        nu_scale = 1.0 + (float(np.abs(nu).max()) if nu.size else 0.0)
        bad_v = viol > tol
        bad_w = wrong > tol * nu_scale
        if not bad_v.any() and not bad_w.any():
            lam_all = np.zeros(A.shape[0])
            lam_all[n_eq:][W] = nu
            return y.copy(), lam_all, it
        key = side.tobytes()
        if key in seen:
            single = True
        seen.add(key)
        if single:
            if bad_w.any():
                side[int(np.argmax(wrong))] = 0
            else:
                i = int(np.argmax(viol))
                side[i] = -1 if g[i] < li[i] else 1
        else:
            side[bad_w] = 0
            side[bad_v] = np.where(g[bad_v] < li[bad_v], -1, 1)
    return None


def solve_osqp(cons: QPConstraints, durations: np.ndarray, refine: bool = True) -> QPSolution:
    """Solve the QP with OSQP (1.x API), then refine on its active set (see module docstring)."""
    import osqp

    T = np.asarray(durations, dtype=float)
    data = _assemble(cons, T)
    t0 = time.perf_counter()
    solver = osqp.OSQP()
    solver.setup(
        data["P"], np.zeros(data["P"].shape[0]), data["A"], data["l"], data["u"], **OSQP_SETTINGS
    )
    res = solver.solve(raise_error=False)
    t_osqp = time.perf_counter() - t0
    status = str(res.info.status)
    if res.x is None or not np.all(np.isfinite(res.x)):
        raise ValueError(
            f"OSQP failed on the trajectory QP: status {status!r} (infeasible constraints?)"
        )
    y = np.asarray(res.x, dtype=float)
    lam = np.asarray(res.y, dtype=float)
    info: dict[str, Any] = {
        "solver": "osqp",
        "status": status,
        "status_polish": int(res.info.status_polish),
        "iterations": int(res.info.iter),
        "osqp_time": t_osqp,
        "osqp_setup_time": float(res.info.setup_time),
        "osqp_solve_time": float(res.info.solve_time),
        "osqp_polish_time": float(res.info.polish_time),
        "n_variables": int(data["P"].shape[0]),
        "n_constraints": int(data["A"].shape[0]),
    }
    if "infeasible" in status.lower():
        raise ValueError(
            f"trajectory constraints are infeasible (OSQP status {status!r}): "
            "check box/corridor against the waypoints"
        )
    info["residual_osqp"] = _residuals(data, y)
    info["refined"] = False
    if refine:
        t1 = time.perf_counter()
        out = _refine(data, lam)
        if out is None and data["A"].shape[0] > data["n_eq"]:
            out = _refine(data, None, max_iter=500)  # OSQP's set was too far off: start afresh
            info["refine_restarted"] = True
        info["refine_time"] = time.perf_counter() - t1
        if out is None:
            raise RuntimeError(
                f"trajectory QP not solved: OSQP stopped with status {status!r} and the "
                "active-set refinement did not settle (very uneven durations with box/corridor "
                "constraints?); residuals " + str(info["residual_osqp"])
            )
        y, lam, info["refine_iterations"] = out
        info["refined"] = True
    info["residual"] = _residuals(data, y)
    z_flat = y * data["d"]
    nz = data["nz"]
    z = np.stack([z_flat[a * nz : (a + 1) * nz].reshape(-1, NCONT) for a in range(3)], axis=-1)
    coeffs = _coefficients(z, T)
    return QPSolution(z=z, coeffs=coeffs, cost=trajectory_cost(coeffs, T), info=info)


def _residuals(data: dict[str, Any], y: np.ndarray) -> dict[str, float]:
    """Largest relative equality residual and inequality violation (in the normalised rows)."""
    A, l, u, n_eq = data["A"], data["l"], data["u"], data["n_eq"]
    Ay = A @ y
    eq = Ay[:n_eq] - l[:n_eq]
    eq_scale = 1.0 + np.abs(l[:n_eq])
    out = {"equality": float(np.max(np.abs(eq) / eq_scale)) if n_eq else 0.0, "inequality": 0.0}
    if A.shape[0] > n_eq:
        lo, hi, v = l[n_eq:], u[n_eq:], Ay[n_eq:]
        scale = (
            1.0
            + np.where(np.isfinite(lo), np.abs(lo), 0.0)
            + np.where(np.isfinite(hi), np.abs(hi), 0.0)
        )
        out["inequality"] = float(np.max(np.maximum(np.maximum(lo - v, v - hi), 0.0) / scale))
    return out


def solve(cons: QPConstraints, durations: np.ndarray, solver: str = "osqp") -> QPSolution:
    """Dispatch: ``"osqp"`` (default, any constraints) or ``"direct"`` (equality-only)."""
    if solver == "osqp":
        return solve_osqp(cons, durations)
    if solver == "direct":
        return solve_direct(cons, durations)
    raise ValueError(f"solver must be 'osqp' or 'direct', got {solver!r}")


__all__ = [
    "OSQP_SETTINGS",
    "QPConstraints",
    "QPSolution",
    "cost_gradient",
    "solve",
    "solve_direct",
    "solve_osqp",
    "trajectory_cost",
]
