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
(Cox & Higham, BIT 38, 1998): each segment's rows are perturbed relative to their own size.
Segments couple only through their shared breaks, so the QR runs as one sweep over the breaks
(:func:`_chain_lse`) and all data are sparse: time and memory are linear in the number of
segments (1000 waypoints: ~4 s and 250 MB for the whole plan, was 76 s and 6 GB dense).
Measured against a 60-digit solve (20 segments, 0.3-10 s): 3e-13 relative error in every
derivative (the dense QR had 2e-10 on OSQP's scaled variables). Durations enter in a normalised
time unit (:func:`_time_unit`), so the numbers do not depend on the absolute time scale.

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

import math
import time
from dataclasses import dataclass, field, replace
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


def _segment_columns(m: int) -> np.ndarray:
    """(m, 12) per-axis variable indices of each segment's end derivatives."""
    return NCONT * np.arange(m)[:, None] + np.arange(2 * NCONT)[None, :]


def _time_unit(durations: np.ndarray) -> float:
    """The power of 4 nearest the durations' geometric mean: the QP is solved in this unit.

    A segment's cost scales as T^-11, so in seconds a 1e-5 s plan has bounds of 1e32 (beyond
    OSQP's infinity, 1e30) and a 1e5 s one has a cost Hessian of 1e-55. In units where the
    durations are ~1 the numbers are the same at any time scale. A power of 4 makes the change
    of unit exact: T / 4^k, x^(d) 4^(kd) and the cost factor's T^-5.5 (2^(-11k)) are powers of 2.
    """
    k = round(float(np.mean(np.log(durations))) / math.log(4.0))
    return 4.0**k


def _in_time_unit(
    cons: QPConstraints, durations: np.ndarray
) -> tuple[QPConstraints, np.ndarray, np.ndarray]:
    """The problem in :func:`_time_unit` (constraints, durations) and the derivative scales
    ``tu^d`` that map its solution back (``z = z_unit / tu^d``)."""
    tu = _time_unit(durations)
    s = tu ** np.arange(NCONT, dtype=float)
    if tu == 1.0:
        return cons, durations, s
    return replace(cons, values=cons.values * s[None, :, None]), durations / tu, s


def _coefficients(z: np.ndarray, durations: np.ndarray) -> np.ndarray:
    return np.stack([poly.coefficients(z[j], z[j + 1], float(T)) for j, T in enumerate(durations)])


def trajectory_cost(coeffs: np.ndarray, durations: np.ndarray) -> float:
    """``int |x^(6)|^2 dt`` from tau-monomial coefficients: sum_j T_j^-11 tr(c_j^T Q6 c_j)."""
    c = np.asarray(coeffs, dtype=float)
    T = np.asarray(durations, dtype=float)
    per = np.einsum("jna,nm,jma->j", c, poly.COST_TAU, c)
    return float(np.sum(per * T ** (-2.0 * poly.COST_ORDER + 1)))


_DEGENERATE = "trajectory QP is degenerate: the cost does not determine every free variable"


def _chain_lse(
    n: list[int],
    A: list[np.ndarray],
    b: list[np.ndarray],
    C: list[np.ndarray] | None = None,
    d: list[np.ndarray] | None = None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """min sum_j |A_j [x_j; x_{j+1}] - b_j|^2 s.t. C_j [x_j; x_{j+1}] = d_j, j = 0..m-1.

    The QP's structure: variable blocks x_0..x_m (the free derivatives at the breaks, sizes
    ``n``), cost and constraint rows of segment j touching blocks j and j+1 only. Solved in one
    sweep over the blocks, O(m) time and memory: the constraint rows on block j (QR with column
    pivoting) eliminate as many of its variables as their rank, then Householder QR with rows
    sorted by norm and column pivoting (as in the dense method, row-wise stable when row norms
    span many orders: Cox & Higham, BIT 38, 1998) eliminates the rest; the rows left over act on
    block j+1 only and go on with it. Dependent constraint rows get multiplier 0 (the caller
    checks feasibility). Returns the blocks x_j and, per segment, the multipliers nu of
    ``A^T (A x - b) + C^T nu = 0``. ValueError if the cost leaves a free variable undetermined.
    """
    m = len(A)
    C = C if C is not None else [np.zeros((0, n[j] + n[j + 1])) for j in range(m)]
    d = d if d is not None else [np.zeros(0) for _ in range(m)]
    Ac, bc = np.zeros((0, n[0])), np.zeros(0)
    Cc, dc = np.zeros((0, n[0])), np.zeros(0)
    steps: list[dict[str, Any]] = []
    any_c = False
    for j in range(m + 1):
        nj, nn = n[j], (n[j + 1] if j < m else 0)
        if j < m:
            SA = np.vstack([np.hstack([Ac, np.zeros((Ac.shape[0], nn))]), A[j]])
            sb = np.concatenate([bc, b[j]])
            SC = np.vstack([np.hstack([Cc, np.zeros((Cc.shape[0], nn))]), C[j]])
            sd = np.concatenate([dc, d[j]])
        else:
            SA, sb, SC, sd = Ac, bc, Cc, dc
        st: dict[str, Any] = {"nj": nj, "nn": nn, "kc": Cc.shape[0], "k": SC.shape[0], "r": 0}
        any_c = any_c or SC.shape[0] > 0
        p1, p2 = np.zeros(0, dtype=int), np.arange(nj)
        # 1. Constraint rows: eliminate x_j[p1] = M_d - M_2 x_j[p2] - M_n x_{j+1}.
        carried = np.column_stack([SC[:, nj:], sd])
        if SC.shape[0] and nj:
            Q, R, piv = sla.qr(SC[:, :nj], mode="full", pivoting=True)
            rd = np.abs(np.diag(R))
            r = int(np.sum(rd > 1e-12 * rd[0])) if rd[0] > 0 else 0
            if r:
                rot = Q.T @ carried
                p1, p2 = piv[:r], piv[r:]
                M = sla.solve_triangular(R[:r, :r], np.column_stack([R[:r, r:nj], rot[:r]]))
                Ap1 = SA[:, p1]
                SA = np.column_stack([SA[:, p2], SA[:, nj:]]) - Ap1 @ M[:, :-1]
                sb = sb - Ap1 @ M[:, -1]
                st.update(r=r, Q=Q, R11=R[:r, :r], M=M, S1=rot[:r, :nn])
                carried = rot[r:]
        keep = np.flatnonzero(np.abs(carried[:, :nn]).max(axis=1, initial=0.0) > 1e-14)
        Cc, dc = carried[keep, :nn], carried[keep, nn]
        st.update(p1=p1, p2=p2, keep=keep)
        # 2. Cost rows: QR on x_j[p2]; the rows beyond act on x_{j+1} alone.
        np2 = p2.size
        rest = np.column_stack([SA, sb])
        if np2:
            if SA.shape[0] < np2:
                raise ValueError(_DEGENERATE)
            order = np.argsort(-np.linalg.norm(SA, axis=1), kind="stable")
            Q2, R2, piv2 = sla.qr(SA[order, :np2], mode="full", pivoting=True)
            # Each pivot against its own column's norm: independent of the columns' scales
            # (the constraint elimination can scale a column by 1e15 without degeneracy).
            cn = np.linalg.norm(SA[:, :np2], axis=0)[piv2]
            if not np.all(np.abs(np.diag(R2)) > 1e-14 * cn):
                raise ValueError(_DEGENERATE)
            rest = Q2.T @ rest[order, np2:]
            st.update(R2=R2[:np2], piv2=piv2, R2b=rest[:np2, :nn], rhs2=rest[:np2, nn])
            rest = rest[np2:]
        else:
            rest = rest[:, np2:]
        if rest.shape[0] > nn:  # keep an nn-row triangle (the other rows are residual only)
            order = np.argsort(-np.linalg.norm(rest[:, :nn], axis=1), kind="stable")
            rest = sla.qr(rest[order], mode="r")[0][:nn]
        Ac, bc = rest[:, :nn], rest[:, nn]
        steps.append(st)

    x: list[np.ndarray] = [np.zeros(0)] * (m + 1)
    xn = np.zeros(0)
    for j in range(m, -1, -1):
        st = steps[j]
        xj = np.empty(st["nj"])
        u = np.empty(st["p2"].size)
        if u.size:
            u[st["piv2"]] = sla.solve_triangular(st["R2"], st["rhs2"] - st["R2b"] @ xn)
        xj[st["p2"]] = u
        if st["r"]:
            M = st["M"]
            xj[st["p1"]] = M[:, -1] - M[:, : u.size] @ u - M[:, u.size : -1] @ xn
        x[j] = xn = xj

    nu = [np.zeros(c.shape[0]) for c in C]
    if not any_c:
        return x, nu
    # Multipliers: stationarity on the eliminated variables, block by block forwards (rows
    # used on block j-1 reach block j through S1), then mapped back to the original rows.
    g = [np.zeros(k) for k in n]
    for j in range(m):
        res = A[j] @ np.concatenate([x[j], x[j + 1]]) - b[j]
        gl = A[j].T @ res
        g[j] += gl[: n[j]]
        g[j + 1] += gl[n[j] :]
    mu1: list[np.ndarray] = []
    for j, st in enumerate(steps):
        gj = g[j] if j == 0 or not steps[j - 1]["r"] else g[j] + steps[j - 1]["S1"].T @ mu1[-1]
        mu1.append(
            sla.solve_triangular(st["R11"], -gj[st["p1"]], trans="T") if st["r"] else np.zeros(0)
        )
    out = np.zeros(0)  # multipliers of the rows carried out of block j
    for j in range(m, -1, -1):
        st = steps[j]
        rot = np.zeros(st["k"])
        rot[: st["r"]] = mu1[j]
        rot[st["r"] + st["keep"]] = out
        stack = st["Q"] @ rot if st["r"] else rot
        if j < m:
            nu[j] = stack[st["kc"] :]
        out = stack[: st["kc"]]
    return x, nu


class _Layout:
    """Per-axis structure of the QP: segment columns, Jacobi scaling d1 (OSQP's variables are
    y = z / d, d = d1 per axis: unit diagonal of the cost Hessian), cost factors ``L[j]``
    (6 x 12 per segment, in z) and the fixed variables."""

    def __init__(self, cons: QPConstraints, T: np.ndarray, scaled: bool = False) -> None:
        m = T.size
        self.m, self.nz = m, NCONT * (m + 1)
        self.cols = _segment_columns(m)
        self.K = np.stack([poly.segment_cost_matrix(float(Tj)) for Tj in T])
        diag = np.zeros(self.nz)
        np.add.at(diag, self.cols, np.diagonal(self.K, axis1=1, axis2=2))
        self.d1 = 1.0 / np.sqrt(diag)
        self.d = np.tile(self.d1, 3)
        # The chains' variables v: z unscaled (equality-only solves: 2e-13 against a 60-digit
        # solve on 0.3-10 s durations, 2e-11 in y), or y when constraint rows enter (in z their
        # columns span ~1e10 and nearly dependent sample rows then defeat the elimination).
        self.L = np.stack([poly.segment_cost_factor(float(Tj)) for Tj in T])
        if scaled:
            self.L = self.L * self.d1[self.cols][:, None, :]
        self.to_y = np.ones(3 * self.nz) if scaled else 1.0 / self.d  # y = v * to_y
        # Fixed variables, axis-major like y: index a * nz + (6 j + k).
        fixed = np.concatenate([cons.fixed[:, :, a].ravel() for a in range(3)])
        self.fixed_cols = np.flatnonzero(fixed)
        vals = np.concatenate([cons.values[:, :, a].ravel() for a in range(3)])
        self.y_fixed = vals[self.fixed_cols] / self.d[self.fixed_cols]
        self.v_fixed = self.y_fixed if scaled else vals[self.fixed_cols]
        self.free = ~fixed

    def groups(self, joint: bool) -> list[tuple[int, ...]]:
        return [(0, 1, 2)] if joint else [(0,), (1,), (2,)]

    def cost_chain(
        self, axes: tuple[int, ...]
    ) -> tuple[list[np.ndarray], list[int], list[np.ndarray], list[np.ndarray]]:
        """Blocks (global free indices per break), sizes, and cost rows per segment over
        ``axes`` for :func:`_chain_lse` (fixed variables moved to the right-hand side)."""
        nz, m = self.nz, self.m
        zfix = np.zeros(3 * nz)
        zfix[self.fixed_cols] = self.v_fixed
        brk = np.arange(NCONT)
        blocks = []
        for j in range(m + 1):
            g = np.concatenate([a * nz + NCONT * j + brk for a in axes])
            blocks.append(g[self.free[g]])
        n = [blk.size for blk in blocks]
        A, b = [], []
        for j in range(m):
            Aj = np.zeros((NCONT * len(axes), n[j] + n[j + 1]))
            bj = np.zeros(NCONT * len(axes))
            col = 0
            for half in (j, j + 1):  # local columns: block j's free variables, then j+1's
                for a in axes:
                    g = a * nz + NCONT * half + brk
                    f = self.free[g]
                    k = int(f.sum())
                    row = NCONT * axes.index(a)
                    h = slice(0, NCONT) if half == j else slice(NCONT, 2 * NCONT)
                    Lh = self.L[j][:, h]
                    Aj[row : row + NCONT, col : col + k] = Lh[:, f]
                    bj[row : row + NCONT] -= Lh[:, ~f] @ zfix[g[~f]]
                    col += k
            A.append(Aj)
            b.append(bj)
        return blocks, n, A, b


def solve_direct(cons: QPConstraints, durations: np.ndarray) -> QPSolution:
    """Equality-only optimum: fixed variables eliminated, least squares by :func:`_chain_lse`
    per axis (stable QR, linear in the number of segments).

    Used inside the time allocation, where the problem is re-solved many times; inequality rows
    are not supported here (raises ValueError).
    """
    if cons.has_inequalities:
        raise ValueError("solve_direct handles equality constraints only (no box or corridor)")
    T = np.asarray(durations, dtype=float)
    t0 = time.perf_counter()
    cons_u, T_u, s = _in_time_unit(cons, T)
    lay = _Layout(cons_u, T_u)
    y = _solve_chains(lay, [], None, None, joint=False)[0]
    z = _z_from_y(lay, y) / s[None, :, None]
    coeffs = _coefficients(z, T)
    info = {"solver": "direct", "solve_time": time.perf_counter() - t0}
    return QPSolution(z=z, coeffs=coeffs, cost=trajectory_cost(coeffs, T), info=info)


def _z_from_y(lay: _Layout, y: np.ndarray) -> np.ndarray:
    z_flat = y * np.tile(lay.d1, 3)
    nz = lay.nz
    return np.stack([z_flat[a * nz : (a + 1) * nz].reshape(-1, NCONT) for a in range(3)], axis=-1)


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
    """Scaled OSQP data. Variables y = z / d (axis-major), rows normalised to unit max-norm.

    Everything is built sparse (COO -> CSC) from per-segment blocks: nnz and memory are linear
    in the number of segments.
    """
    lay = _Layout(cons, T, scaled=True)
    m, nz, d1, cols = lay.m, lay.nz, lay.d1, lay.cols
    # Cost: sum the overlapping 12x12 blocks, then scale (the order the dense sum used).
    r_idx = np.broadcast_to(cols[:, :, None], lay.K.shape).ravel()
    c_idx = np.broadcast_to(cols[:, None, :], lay.K.shape).ravel()
    P1 = sp.coo_matrix((lay.K.ravel(), (r_idx, c_idx)), shape=(nz, nz)).tocsc()
    P1.sum_duplicates()
    P1.sort_indices()
    ccol = np.repeat(np.arange(nz), np.diff(P1.indptr))
    P1.data = P1.data * d1[P1.indices] * d1[ccol]
    P1.eliminate_zeros()
    P = sp.block_diag([P1] * 3, format="csc")

    # Equality rows: the fixed variables (waypoints, hover ends, given velocities/accelerations).
    n_eq = lay.fixed_cols.size
    rows = [np.arange(n_eq)]
    colz = [lay.fixed_cols]
    vals = [np.ones(n_eq)]
    lo = [lay.y_fixed]
    hi = [lay.y_fixed]
    kind = [np.zeros(n_eq, dtype=int)]
    seg = [np.full(n_eq, -1)]
    r = n_eq
    ns = cons.samples
    tau = (np.arange(ns) + 1.0) / (ns + 1.0)
    if cons.has_inequalities:
        TB = poly.tau_basis(tau, 0) @ poly.HERMITE_INV
        B = TB[None, :, :] * poly.end_scaling(T)[:, None, :]  # (m, ns, 12): poly.end_basis
        specs0: list[tuple[np.ndarray, float, float, int]] = []  # (axis weights, lo, hi, kind)
        if cons.box is not None:
            blo, bhi = cons.box
            for a in range(3):
                if np.isfinite(blo[a]) or np.isfinite(bhi[a]):
                    specs0.append((np.eye(3)[a], float(blo[a]), float(bhi[a]), 1))
        for j in range(m):
            local = cols[j]
            specs = list(specs0)
            if cons.corridor is not None and np.isfinite(cons.corridor[j]):
                w0 = cons.waypoints[j]
                for nvec in _corridor_normals(cons.waypoints[j + 1] - w0):
                    c0 = float(nvec @ w0)
                    rj = float(cons.corridor[j])
                    specs.append((nvec, c0 - rj, c0 + rj, 2))
            for wax, blo_, bhi_, k in specs:
                axes = [a for a in range(3) if wax[a] != 0.0]
                V = np.concatenate([wax[a] * B[j] * d1[local] for a in axes], axis=1)
                cc = np.concatenate([a * nz + local for a in axes])
                nrm = np.abs(V).max(axis=1)
                rows.append(np.repeat(np.arange(r, r + ns), cc.size))
                colz.append(np.tile(cc, ns))
                vals.append((V / nrm[:, None]).ravel())
                lo.append(blo_ / nrm)
                hi.append(bhi_ / nrm)
                kind.append(np.full(ns, k))
                seg.append(np.full(ns, j))
                r += ns
    A = sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(colz))), shape=(r, 3 * nz)
    )
    l_all, u_all = np.concatenate(lo), np.concatenate(hi)
    bounds = np.abs(np.concatenate([l_all, u_all]))
    worst = float(bounds[np.isfinite(bounds)].max(initial=0.0))
    if worst >= 1e25:  # OSQP takes >= 1e30 for infinity and fails, with an error on stderr
        raise ValueError(
            f"trajectory QP out of the solver's range (scaled bound {worst:.3g}): waypoints "
            "too far from the origin or segment durations too uneven"
        )
    return {
        "P": P,
        "A": A,
        "l": l_all,
        "u": u_all,
        "d": np.tile(d1, 3),
        "n_eq": n_eq,
        "kind": np.concatenate(kind),
        "seg": np.concatenate(seg),
        "nz": nz,
        "layout": lay,
        "fixed_cols": lay.fixed_cols,
        "y_fixed": lay.y_fixed,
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


def _solve_chains(
    lay: _Layout,
    W: list[int] | np.ndarray,
    G: sp.csr_matrix | None,
    h: np.ndarray | None,
    joint: bool,
    seg: np.ndarray | None = None,
    row_axis: np.ndarray | None = None,
    chains: dict[tuple[int, ...], Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """min J over the layout's free variables v (fixed ones at ``lay.v_fixed``) s.t. rows ``W``
    of ``G`` (on y, their free columns; right-hand sides ``h``) hold with equality: per axis
    unless ``joint`` (a row couples axes). Returns y and the rows' multipliers (0 for
    dependent rows)."""
    nz = lay.nz
    z = np.zeros(3 * nz)
    z[lay.fixed_cols] = lay.v_fixed
    W = np.asarray(W, dtype=int)
    nu = np.zeros(W.size)
    for axes in lay.groups(joint):
        if chains is not None and axes in chains:
            blocks, n, A, b = chains[axes]
        else:
            blocks, n, A, b = lay.cost_chain(axes)
            if chains is not None:
                chains[axes] = (blocks, n, A, b)
        C = [np.zeros((0, n[j] + n[j + 1])) for j in range(lay.m)]
        dd = [np.zeros(0) for _ in range(lay.m)]
        mine = np.arange(W.size)
        if W.size and not joint:
            mine = np.flatnonzero(row_axis[W] == axes[0])
        if mine.size:
            where = np.full(3 * nz, -1)
            by_seg: dict[int, list[int]] = {}
            for i in mine:
                by_seg.setdefault(int(seg[W[i]]), []).append(int(i))
            for j, idx in by_seg.items():
                lc = np.concatenate([blocks[j], blocks[j + 1]])
                where[lc] = np.arange(lc.size)
                Cj = np.zeros((len(idx), lc.size))
                for q, i in enumerate(idx):
                    row = W[i]
                    gc = G.indices[G.indptr[row] : G.indptr[row + 1]]
                    gv = G.data[G.indptr[row] : G.indptr[row + 1]]
                    pos = where[gc]
                    on = pos >= 0
                    Cj[q, pos[on]] = gv[on] * lay.to_y[gc[on]]  # the row on v
                where[lc] = -1
                C[j] = Cj
                dd[j] = h[idx]
        x, nus = _chain_lse(n, A, b, C, dd)
        for j in range(lay.m + 1):
            z[blocks[j]] = x[j]
        for j, idx in by_seg.items() if mine.size else ():
            nu[idx] = nus[j]
    return z * lay.to_y, nu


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
    if it did not settle within ``max_iter``. Each iteration is one :func:`_chain_lse` sweep
    per axis (jointly when an active row couples axes): sparse, linear in the segments.
    """
    A, l, u, n_eq = data["A"], data["l"], data["u"], data["n_eq"]
    lay: _Layout = data["layout"]
    Gi = sp.csr_matrix(A[n_eq:])
    yfix = np.zeros(A.shape[1])
    yfix[lay.fixed_cols] = lay.y_fixed
    shift = Gi @ yfix
    # Rows' axes among their free columns (a box row has one; a corridor row may have several).
    Gf = Gi.tocoo()
    on_free = lay.free[Gf.col] & (Gf.data != 0)
    axes_of = np.zeros((Gi.shape[0], 3), dtype=bool)
    axes_of[Gf.row[on_free], Gf.col[on_free] // lay.nz] = True
    row_axis = np.where(axes_of.sum(axis=1) == 1, np.argmax(axes_of, axis=1), -1)
    multi = axes_of.sum(axis=1) > 1
    seg = data["seg"][n_eq:]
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
    seen: set[bytes] = set()
    single = lam0 is None
    chains: dict[tuple[int, ...], Any] = {}
    for it in range(1, max_iter + 1):
        W = np.flatnonzero(side)
        h = np.where(side[W] > 0, ui[W], li[W]) - shift[W]
        y, nu = _solve_chains(
            lay, W, Gi, h, bool(multi[W].any()), seg=seg, row_axis=row_axis, chains=chains
        )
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
            return y, lam_all, it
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
    cons_u, T_u, s = _in_time_unit(cons, T)
    data = _assemble(cons_u, T_u)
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
    z = _z_from_y(data["layout"], y) / s[None, :, None]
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
