"""Order-11 polynomial segments in normalised time, parameterised by end derivatives.

A segment of duration T is ``x(t_j + tau T) = sum_n c[n] tau^n`` with ``tau`` in [0, 1] and
n = 0..11 (the Euler-Lagrange equation of the min-6th-derivative cost gives ``x^(12) = 0``).
Twelve coefficients are fixed by the derivatives 0..5 at both ends (a Hermite basis), so writing
a trajectory in terms of the physical derivatives ``x^(d)(t_j)`` at the break times makes the
continuity of derivatives 0..5 hold by construction and keeps the variables in physical units.

In the normalised variable the d-th tau-derivative is ``T^d x^(d)``, so with
``b = [T^d x^(d)(t_j)]_{d<6} ++ [T^d x^(d)(t_{j+1})]_{d<6}`` the coefficients are
``c = HERMITE_INV @ b`` and the segment cost is
``int_0^T |x^(6)|^2 dt = T^-11 c^T Q6 c = T^-11 b^T COST_HERMITE b``.
The constant matrices are computed once in exact rational arithmetic (the square-root factor
``COST_FACTOR``, ``COST_FACTOR^T COST_FACTOR = COST_HERMITE``, up to one rounding per entry).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

ORDER = 11
NCOEF = ORDER + 1
NCONT = 6  # derivatives 0..5 fixed at each end of a segment
COST_ORDER = 6  # minimise the integral of |x^(6)|^2

# Derivative order of each local end variable (0..5 at the start, 0..5 at the end).
LOCAL_ORDER = np.tile(np.arange(NCONT), 2)


def _falling(n: int, k: int) -> int:
    """n (n-1) ... (n-k+1) = d^k/dtau^k tau^n / tau^(n-k)."""
    return math.perm(n, k) if n >= k else 0


def _exact_inverse(A: list[list[Fraction]]) -> list[list[Fraction]]:
    """Gauss-Jordan inverse in rational arithmetic (tiny matrices only)."""
    n = len(A)
    M = [row[:] + [Fraction(int(i == j)) for j in range(n)] for i, row in enumerate(A)]
    for col in range(n):
        piv = next(r for r in range(col, n) if M[r][col] != 0)
        M[col], M[piv] = M[piv], M[col]
        inv = 1 / M[col][col]
        M[col] = [v * inv for v in M[col]]
        for r in range(n):
            if r != col and M[r][col] != 0:
                fac = M[r][col]
                M[r] = [a - fac * b for a, b in zip(M[r], M[col], strict=True)]
    return [row[n:] for row in M]


def _shifted_legendre(k: int) -> list[Fraction]:
    """Monomial coefficients of P_k(2 tau - 1), orthogonal on [0, 1] with norm^2 1/(2k+1)."""
    return [Fraction((-1) ** (k + i) * math.comb(k, i) * math.comb(k + i, i)) for i in range(k + 1)]


def _build() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    # Hermite interpolation matrix: rows are d-th tau-derivatives at tau = 0 and tau = 1.
    H = [
        [Fraction(_falling(n, d)) if n == d else Fraction(0) for n in range(NCOEF)]
        for d in range(NCONT)
    ]
    H += [[Fraction(_falling(n, d)) for n in range(NCOEF)] for d in range(NCONT)]
    Hinv = _exact_inverse(H)
    k = COST_ORDER
    Q = [
        [
            Fraction(_falling(a, k) * _falling(b, k), a + b - 2 * k + 1)
            if a >= k and b >= k
            else Fraction(0)
            for b in range(NCOEF)
        ]
        for a in range(NCOEF)
    ]
    K = [
        [
            sum(Hinv[n][i] * Q[n][m] * Hinv[m][j] for n in range(NCOEF) for m in range(NCOEF))
            for j in range(NCOEF)
        ]
        for i in range(NCOEF)
    ]
    # Square-root factor: the 6th tau-derivative is a quintic; its shifted-Legendre coefficients
    # beta_k give int_0^1 |x^(6)|^2 = sum_k beta_k^2 / (2k+1) exactly.
    n6 = NCOEF - k
    Lg = [[Fraction(0)] * n6 for _ in range(n6)]
    for kk in range(n6):
        for i, v in enumerate(_shifted_legendre(kk)):
            Lg[i][kk] = v
    Lginv = _exact_inverse(Lg)  # monomial coefficients of the quintic -> Legendre coefficients
    # quintic coefficient i = c[i + 6] (i + 6)! / i!
    B = [
        [
            sum(Lginv[r][i] * _falling(i + k, k) * Hinv[i + k][j] for i in range(n6))
            for j in range(NCOEF)
        ]
        for r in range(n6)
    ]
    to_np = lambda X: np.array([[float(v) for v in row] for row in X])  # noqa: E731
    L = to_np(B) * np.sqrt(1.0 / (2.0 * np.arange(n6) + 1.0))[:, None]
    return to_np(Hinv), to_np(Q), to_np(K), L


HERMITE_INV, COST_TAU, COST_HERMITE, COST_FACTOR = _build()
for _m in (HERMITE_INV, COST_TAU, COST_HERMITE, COST_FACTOR):
    _m.setflags(write=False)

# FALLING[k, n] = n!/(n-k)! : coefficient of tau^(n-k) in the k-th derivative of tau^n.
FALLING = np.array([[_falling(n, k) for n in range(NCOEF)] for k in range(NCOEF + 1)], dtype=float)
FALLING.setflags(write=False)


def end_scaling(T: float | np.ndarray) -> np.ndarray:
    """``T^d`` for the 12 local end variables (d = derivative order), shape (..., 12)."""
    T = np.asarray(T, dtype=float)
    return T[..., None] ** LOCAL_ORDER


def segment_cost_matrix(T: float) -> np.ndarray:
    """12x12 cost Hessian of one segment in its physical end derivatives.

    ``int_0^T |x^(6)|^2 dt = z^T K(T) z`` per axis with ``z = [x^(d)(start), x^(d)(end)]``.
    """
    s = end_scaling(T)
    return COST_HERMITE * np.outer(s, s) * T ** (-2 * COST_ORDER + 1)


def segment_cost_factor(T: float) -> np.ndarray:
    """6x12 square root ``L(T)`` of :func:`segment_cost_matrix`: ``K(T) = L^T L``.

    Solving the QP as a least-squares problem in these factors (QR) avoids forming ``L^T L``,
    whose rounding would erase long segments' cost next to short ones (it scales as T^-11).
    """
    return COST_FACTOR * end_scaling(T)[None, :] * float(T) ** (-COST_ORDER + 0.5)


def segment_cost_gradient(T: float) -> np.ndarray:
    """d K(T) / dT (entries are monomials in T)."""
    e = LOCAL_ORDER[:, None] + LOCAL_ORDER[None, :] - (2 * COST_ORDER - 1)
    return COST_HERMITE * e * float(T) ** (e - 1.0)


def coefficients(z_start: np.ndarray, z_end: np.ndarray, T: float) -> np.ndarray:
    """Tau-monomial coefficients (12, d) from the physical end derivatives, (6, d) at each end."""
    b = np.concatenate([z_start, z_end], axis=0) * end_scaling(T)[:, None]
    return HERMITE_INV @ b


def tau_basis(tau: np.ndarray, order: int = 0) -> np.ndarray:
    """Rows ``d^order/dtau^order [tau^n]``, n = 0..11, shape (len(tau), 12)."""
    tau = np.asarray(tau, dtype=float)
    if order > ORDER:
        return np.zeros(tau.shape + (NCOEF,))
    n = np.arange(NCOEF)
    pw = np.maximum(n - order, 0)
    return FALLING[order] * tau[..., None] ** pw


def end_basis(tau: np.ndarray, T: float, order: int = 0) -> np.ndarray:
    """Weights of the 12 physical end variables giving ``x^(order)(t_j + tau T)``: (len(tau), 12)."""
    return (tau_basis(tau, order) @ HERMITE_INV) * end_scaling(T) / float(T) ** order


def evaluate(coeffs: np.ndarray, tau: np.ndarray, order: int) -> np.ndarray:
    """``d^order/dtau^order`` of per-sample polynomials: coeffs (N, 12, d), tau (N,) -> (N, d).

    Horner's rule on the differentiated coefficients (tau in [0, 1] keeps it well conditioned).
    """
    if order > ORDER:
        return np.zeros((coeffs.shape[0], coeffs.shape[2]))
    c = coeffs[:, order:, :] * FALLING[order, order:][None, :, None]
    out = c[:, -1, :].copy()
    for k in range(c.shape[1] - 2, -1, -1):
        out = out * tau[:, None] + c[:, k, :]
    return out


__all__ = [
    "COST_FACTOR",
    "COST_HERMITE",
    "COST_TAU",
    "HERMITE_INV",
    "LOCAL_ORDER",
    "NCOEF",
    "NCONT",
    "ORDER",
    "coefficients",
    "end_basis",
    "evaluate",
    "segment_cost_factor",
    "segment_cost_gradient",
    "segment_cost_matrix",
    "tau_basis",
]
