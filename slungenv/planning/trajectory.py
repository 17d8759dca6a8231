"""Piecewise order-11 payload trajectory: evaluation, flatness, time scaling, JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from slungenv.params import SystemParams
from slungenv.planning import polynomial as poly
from slungenv.planning.flatness import FlatOutputs, flat_outputs

_FORMAT = "slungenv.PayloadTrajectory"
_VERSION = 1


class PayloadTrajectory:
    """Payload position ``x_L(t)`` as m polynomial segments of order 11 in normalised time.

    Segment j covers ``[t_j, t_{j+1}]`` with ``t_0 = 0`` and is
    ``x_L(t) = sum_n coeffs[j, n] tau^n``, ``tau = (t - t_j) / T_j`` in [0, 1]. Outside
    ``[0, duration]`` the payload hovers at the end points (all derivatives zero).

    Attributes:
        durations: (m,) segment durations T_j [s]. breaks: (m+1,) break times, t_0 = 0.
        coeffs: (m, 12, 3) coefficients per segment (tau-monomial basis, metres).
        waypoints: (m+1, 3) positions at the breaks (the planner's waypoints).
        alpha: time scale applied after the QP (durations = alpha x the solved ones).
        binding_constraint: the feasibility limit that set alpha (None when no limit was active).
        yaw: the constant yaw the plan was checked with [rad] (default of :meth:`flat`).
        info: solver and planner diagnostics (not serialised).
    """

    def __init__(
        self,
        durations: np.ndarray,
        coeffs: np.ndarray,
        *,
        waypoints: np.ndarray | None = None,
        alpha: float = 1.0,
        binding_constraint: str | None = None,
        yaw: float = 0.0,
        info: dict[str, Any] | None = None,
    ) -> None:
        T = np.array(durations, dtype=float).reshape(-1)
        if T.size < 1 or not np.all(np.isfinite(T)) or not np.all(T > 0):
            raise ValueError(f"durations must be positive and finite, got {T.tolist()}")
        c = np.array(coeffs, dtype=float)
        if c.shape != (T.size, poly.NCOEF, 3):
            raise ValueError(f"coeffs must have shape ({T.size}, {poly.NCOEF}, 3), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("coeffs must be finite")
        self._T = T
        self._c = c
        self._breaks = np.concatenate([[0.0], np.cumsum(T)])
        if waypoints is None:
            waypoints = np.vstack([c[:, 0, :], c[-1].sum(axis=0)])
        w = np.array(waypoints, dtype=float)
        if w.shape != (T.size + 1, 3) or not np.all(np.isfinite(w)):
            raise ValueError(
                f"waypoints must be a finite ({T.size + 1}, 3) array, got shape {w.shape}"
            )
        a = float(alpha)
        if not (math.isfinite(a) and a > 0):
            raise ValueError(f"alpha must be positive and finite, got {alpha!r}")
        if binding_constraint is not None and not isinstance(binding_constraint, str):
            raise ValueError(
                f"binding_constraint must be a str or None, got {binding_constraint!r}"
            )
        if not math.isfinite(float(yaw)):
            raise ValueError(f"yaw must be finite, got {yaw!r}")
        for arr in (self._T, self._c, self._breaks, w):
            arr.setflags(write=False)
        self._w = w
        self.alpha = a
        self.binding_constraint = binding_constraint
        self.yaw = float(yaw)
        self.info: dict[str, Any] = dict(info or {})

    # Read-only views ---------------------------------------------------------------------------
    @property
    def durations(self) -> np.ndarray:
        return self._T

    @property
    def breaks(self) -> np.ndarray:
        return self._breaks

    @property
    def coeffs(self) -> np.ndarray:
        return self._c

    @property
    def waypoints(self) -> np.ndarray:
        return self._w

    @property
    def duration(self) -> float:
        return float(self._breaks[-1])

    @property
    def n_segments(self) -> int:
        return int(self._T.size)

    @property
    def cost(self) -> float:
        """``int_0^duration |x_L^(6)|^2 dt`` (summed over axes)."""
        per = np.einsum("jna,nm,jma->j", self._c, poly.COST_TAU, self._c)
        return float(np.sum(per * self._T ** (-2.0 * poly.COST_ORDER + 1)))

    def __repr__(self) -> str:
        return (
            f"PayloadTrajectory(segments={self.n_segments}, duration={self.duration:.3f} s, "
            f"alpha={self.alpha:.4g}, binding_constraint={self.binding_constraint!r})"
        )

    # Evaluation ---------------------------------------------------------------------------------
    def _locate(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        ta = np.asarray(t, dtype=float)
        scalar = ta.ndim == 0
        ta = ta.reshape(-1)
        if not np.all(np.isfinite(ta)):
            raise ValueError("t must be finite (found NaN or inf)")
        seg = np.clip(np.searchsorted(self._breaks, ta, side="right") - 1, 0, self.n_segments - 1)
        tau = np.clip((ta - self._breaks[seg]) / self._T[seg], 0.0, 1.0)
        outside = (ta < 0.0) | (ta > self.duration)
        return seg, tau, outside, ta, scalar

    def _eval_at(self, seg: np.ndarray, tau: np.ndarray, order: int) -> np.ndarray:
        return poly.evaluate(self._c[seg], tau, order) / self._T[seg, None] ** order

    def eval_segment(
        self, segment: int | np.ndarray, tau: float | np.ndarray, order: int = 0
    ) -> np.ndarray:
        """``x_L^(order)`` at normalised time ``tau`` in [0, 1] of ``segment`` (arrays broadcast).

        One-sided values at the breaks (tau = 1 of segment j, tau = 0 of segment j+1), which
        :meth:`eval` cannot give at an interior break. Returns (N, 3), or (3,) for scalars.
        """
        seg, ta = np.broadcast_arrays(np.asarray(segment), np.asarray(tau, dtype=float))
        scalar = seg.ndim == 0
        seg, ta = seg.reshape(-1), ta.reshape(-1)
        if (
            not np.issubdtype(seg.dtype, np.integer)
            or seg.min() < 0
            or seg.max() >= self.n_segments
        ):
            raise ValueError(
                f"segment must be integers in [0, {self.n_segments - 1}], got {segment!r}"
            )
        if not np.all((ta >= 0) & (ta <= 1)):
            raise ValueError("tau must lie in [0, 1]")
        out = self._eval_at(seg, ta, int(order))
        return out[0] if scalar else out

    def eval(self, t: float | np.ndarray, order: int = 0) -> np.ndarray:
        """``x_L^(order)(t)``: (3,) for scalar t, (N, 3) for an array; hover outside [0, duration]."""
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
            raise ValueError(f"order must be a non-negative integer, got {order!r}")
        seg, tau, outside, _, scalar = self._locate(t)
        out = self._eval_at(seg, tau, int(order))
        if order > 0:
            out[outside] = 0.0
        return out[0] if scalar else out

    def derivatives(self, t: float | np.ndarray, max_order: int = 6) -> np.ndarray:
        """``x_L^(k)(t)`` for k = 0..max_order: (max_order+1, N, 3), or (max_order+1, 3) for scalar t."""
        if (
            isinstance(max_order, bool)
            or not isinstance(max_order, (int, np.integer))
            or max_order < 0
        ):
            raise ValueError(f"max_order must be a non-negative integer, got {max_order!r}")
        seg, tau, outside, _, scalar = self._locate(t)
        out = np.stack([self._eval_at(seg, tau, k) for k in range(int(max_order) + 1)])
        out[1:, outside] = 0.0
        return out[:, 0] if scalar else out

    def flat(
        self, t: float | np.ndarray, params: SystemParams, yaw: float | None = None
    ) -> FlatOutputs:
        """States and inputs along the plan (exact flatness map); yaw defaults to :attr:`yaw`."""
        return flat_outputs(params, self.derivatives(t, 6), self.yaw if yaw is None else yaw)

    def sample_times(self, dt: float) -> np.ndarray:
        """Uniform times 0, dt, ... up to and including the duration."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt!r}")
        n = int(math.floor(self.duration / dt + 1e-9))
        t = np.arange(n + 1) * dt
        return t if t[-1] >= self.duration - 1e-12 else np.append(t, self.duration)

    # Transformations ----------------------------------------------------------------------------
    def time_scaled(self, alpha: float) -> PayloadTrajectory:
        """Same path with every duration multiplied by alpha (derivative k divided by alpha^k).

        It is the optimum of the scaled problem unless the plan fixed nonzero velocities or
        accelerations at waypoints (those scale by 1/alpha, 1/alpha^2 too).
        """
        a = float(alpha)
        if not (math.isfinite(a) and a > 0):
            raise ValueError(f"alpha must be positive and finite, got {alpha!r}")
        return PayloadTrajectory(
            self._T * a,
            self._c,
            waypoints=self._w,
            alpha=self.alpha * a,
            binding_constraint=None,
            yaw=self.yaw,
            info={"time_scaled_from": self.alpha},
        )

    def from_time(self, t0: float) -> PayloadTrajectory:
        """The same path from time ``t0`` on, with its time starting at 0 there: ``x_L(t)`` of
        the result is ``x_L(t0 + t)`` of this one (to rounding). The segment holding ``t0`` is
        cut there (its polynomial re-expanded in the remaining part's normalised time), the
        later ones are kept; the first waypoint is ``x_L(t0)``. ``t0`` within 1 us of a break
        starts at that break. ValueError for ``t0`` outside ``[0, duration)``."""
        t0 = float(t0)
        if not (math.isfinite(t0) and 0.0 <= t0 < self.duration):
            raise ValueError(f"t0 must lie in [0, {self.duration}) s, got {t0!r}")
        b = self._breaks
        j = int(np.searchsorted(b, t0, side="right") - 1)
        if b[j + 1] - t0 < 1e-6:  # a sliver of a segment: start at the next break
            j, t0 = j + 1, float(b[j + 1])
            if j == self.n_segments:
                raise ValueError(f"t0 must lie in [0, {self.duration}) s, got {t0!r}")
        if t0 == 0.0:
            return self
        T = self._T[j:].copy()
        c = self._c[j:].copy()
        a = (t0 - b[j]) / self._T[j]  # tau = a + s u on the cut segment's own tau
        T[0] = b[j + 1] - t0
        s = T[0] / self._T[j]
        n = poly.NCOEF
        cut = np.zeros((n, 3))
        for m in range(n):  # c'_m = s^m sum_{k >= m} c_k C(k, m) a^(k - m)
            for k in range(m, n):
                cut[m] += self._c[j, k] * (math.comb(k, m) * a ** (k - m))
            cut[m] *= s**m
        c[0] = cut
        w = np.vstack([self.eval(t0), self._w[j + 1 :]])
        return PayloadTrajectory(
            T,
            c,
            waypoints=w,
            alpha=self.alpha,
            binding_constraint=self.binding_constraint,
            yaw=self.yaw,
            info={"from_time": t0},
        )

    # Serialisation ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "basis": "x(t_j + tau T_j) = sum_n coefficients[j][n] tau^n, n = 0..11",
            "durations": self._T.tolist(),
            "coefficients": self._c.tolist(),
            "waypoints": self._w.tolist(),
            "alpha": self.alpha,
            "binding_constraint": self.binding_constraint,
            "yaw": self.yaw,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PayloadTrajectory:
        if not isinstance(d, dict) or d.get("format") != _FORMAT:
            raise ValueError(
                f"not a {_FORMAT} document (format field {d.get('format') if isinstance(d, dict) else d!r})"
            )
        if d.get("version") != _VERSION:
            raise ValueError(
                f"unsupported {_FORMAT} version {d.get('version')!r} (expected {_VERSION})"
            )
        try:
            return cls(
                d["durations"],
                d["coefficients"],
                waypoints=d["waypoints"],
                alpha=d.get("alpha", 1.0),
                binding_constraint=d.get("binding_constraint"),
                yaw=d.get("yaw", 0.0),
            )
        except KeyError as exc:
            raise ValueError(f"{_FORMAT} document lacks field {exc.args[0]!r}") from exc

    def to_json(self, **kwargs: Any) -> str:
        """JSON text; floats are written with repr, so :meth:`from_json` reproduces eval exactly."""
        return json.dumps(self.to_dict(), **kwargs)

    @classmethod
    def from_json(cls, text: str) -> PayloadTrajectory:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"invalid trajectory JSON: {exc}") from exc
        return cls.from_dict(d)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json(indent=1))

    @classmethod
    def load(cls, path: str | Path) -> PayloadTrajectory:
        return cls.from_json(Path(path).read_text())


__all__ = ["PayloadTrajectory"]
