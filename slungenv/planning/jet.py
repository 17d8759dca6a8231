"""Truncated Taylor jets of vector-valued functions of time, vectorised over a batch.

A :class:`Jet` of order K stores the normalised Taylor coefficients ``c[k] = x^(k)(t) / k!`` of a
function around a time ``t``, for a batch of times at once. Arithmetic on jets (Cauchy products,
reciprocal, square root, cross and dot products) propagates all derivatives up to K exactly (to
rounding), which is how the differential-flatness map gets its high derivatives without
hand-expanded chain rules or finite differences.

Shape convention: ``c`` has shape ``(K + 1, *batch, d)``; scalars are jets with ``d = 1`` so that
scalar * vector broadcasts over the last axis. Operands that are not jets are constants (all their
derivatives are zero).
"""

from __future__ import annotations

import math

import numpy as np

_FACT = np.array([math.factorial(k) for k in range(32)], dtype=float)


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``sum(x * y, axis=-1, keepdims=True)``; for 3-vectors summed by hand, in the same order
    (bitwise equal) and 3x faster than a reduction over a length-3 axis (the planner's
    feasibility check spends most of its time here)."""
    p = x * y
    if p.shape[-1] == 3:
        return (p[..., 0] + p[..., 1] + p[..., 2])[..., None]
    return np.sum(p, axis=-1, keepdims=True)


class Jet:
    """Truncated Taylor polynomial ``sum_k c[k] s^k`` (``s`` = time offset) of a batch of vectors."""

    __slots__ = ("c",)

    def __init__(self, c: np.ndarray) -> None:
        c = np.asarray(c, dtype=float)
        if c.ndim < 2:
            raise ValueError(f"Jet coefficients need shape (K+1, ..., d), got {c.shape}")
        self.c = c

    # Construction and readout -------------------------------------------------------------
    @classmethod
    def from_derivatives(cls, derivs: np.ndarray) -> Jet:
        """Jet from ``derivs[k] = x^(k)``, shape ``(K + 1, *batch, d)``."""
        d = np.asarray(derivs, dtype=float)
        return cls(d / _FACT[: d.shape[0]].reshape((-1,) + (1,) * (d.ndim - 1)))

    def derivatives(self) -> np.ndarray:
        """``x^(k)`` for k = 0..K, shape ``(K + 1, *batch, d)``."""
        return self.c * _FACT[: self.c.shape[0]].reshape((-1,) + (1,) * (self.c.ndim - 1))

    @property
    def order(self) -> int:
        return self.c.shape[0] - 1

    @property
    def value(self) -> np.ndarray:
        return self.c[0]

    def truncate(self, order: int) -> Jet:
        if not 0 <= order <= self.order:
            raise ValueError(f"cannot truncate a jet of order {self.order} to {order}")
        return Jet(self.c[: order + 1])

    def diff(self) -> Jet:
        """Jet of the time derivative (one order less): ``c'[k] = (k + 1) c[k + 1]``."""
        if self.order < 1:
            raise ValueError("cannot differentiate a jet of order 0")
        k = np.arange(1, self.order + 1, dtype=float).reshape((-1,) + (1,) * (self.c.ndim - 1))
        return Jet(self.c[1:] * k)

    # Arithmetic ---------------------------------------------------------------------------
    def _coeffs(self, other: Jet | np.ndarray | float) -> tuple[np.ndarray, np.ndarray, bool]:
        """Both operands' coefficients at the common order; flag True when ``other`` is constant."""
        if isinstance(other, Jet):
            k = min(self.order, other.order)
            return self.c[: k + 1], other.c[: k + 1], False
        return self.c, np.asarray(other, dtype=float), True

    def __add__(self, other: Jet | np.ndarray | float) -> Jet:
        a, b, const = self._coeffs(other)
        if const:
            out = a.copy()
            out[0] = out[0] + b
            return Jet(out)
        return Jet(a + b)

    __radd__ = __add__

    def __neg__(self) -> Jet:
        return Jet(-self.c)

    def __sub__(self, other: Jet | np.ndarray | float) -> Jet:
        return self + (-other)

    def __rsub__(self, other: Jet | np.ndarray | float) -> Jet:
        return (-self) + other

    @staticmethod
    def _cauchy(a: np.ndarray, b: np.ndarray, op: str) -> np.ndarray:
        """Coefficients of the product of two truncated series (same order), op in {mul, dot, cross}."""
        K = a.shape[0] - 1
        out = []
        for k in range(K + 1):
            acc = None
            for i in range(k + 1):
                x, y = a[i], b[k - i]
                if op == "mul":
                    term = x * y
                elif op == "dot":
                    term = _dot(x, y)
                else:
                    term = np.cross(x, y)
                acc = term if acc is None else acc + term
            out.append(acc)
        return np.stack(out)

    def _product(self, other: Jet | np.ndarray | float, op: str) -> Jet:
        a, b, const = self._coeffs(other)
        if const:
            if op == "mul":
                return Jet(a * b)
            if op == "dot":
                return Jet(_dot(a, b))
            return Jet(np.cross(a, np.broadcast_to(b, a.shape)))
        return Jet(self._cauchy(a, b, op))

    def __mul__(self, other: Jet | np.ndarray | float) -> Jet:
        """Elementwise product (a scalar jet, trailing dim 1, scales a vector jet)."""
        return self._product(other, "mul")

    __rmul__ = __mul__

    def dot(self, other: Jet | np.ndarray) -> Jet:
        """Scalar jet of the inner product over the last axis."""
        return self._product(other, "dot")

    def cross(self, other: Jet | np.ndarray) -> Jet:
        """Vector jet of ``self x other`` (last axis of length 3)."""
        return self._product(other, "cross")

    def reciprocal(self) -> Jet:
        """Jet of ``1 / x`` for a scalar jet with nonzero value (checked by the caller)."""
        a = self.c
        r = np.empty_like(a)
        r[0] = 1.0 / a[0]
        for k in range(1, self.order + 1):
            acc = sum(a[j] * r[k - j] for j in range(1, k + 1))
            r[k] = -acc * r[0]
        return Jet(r)

    def sqrt(self) -> Jet:
        """Jet of ``sqrt(x)`` for a scalar jet with positive value (checked by the caller)."""
        a = self.c
        s = np.empty_like(a)
        s[0] = np.sqrt(a[0])
        for k in range(1, self.order + 1):
            acc = sum(s[j] * s[k - j] for j in range(1, k)) if k > 1 else 0.0
            s[k] = (a[k] - acc) / (2.0 * s[0])
        return Jet(s)

    def norm(self) -> Jet:
        """Scalar jet of the Euclidean norm over the last axis (value must be nonzero)."""
        return self.dot(self).sqrt()

    def normalized(self, norm: Jet | None = None) -> Jet:
        """Jet of ``x / |x|``; pass ``norm`` if already computed."""
        n = self.norm() if norm is None else norm
        return self * n.reciprocal()


__all__ = ["Jet"]
