"""The reference a controller tracks at one instant: the flat outputs of the planned payload path.

Both controllers read a :class:`ReferencePoint`. It is the planner's flatness map evaluated at one
time (``FlatOutputs`` of :mod:`slungenv.planning` with its leading axis removed), so everything
the cascade needs as feed-forward is exact along the plan: payload position and its derivatives,
the cable direction ``p`` with two derivatives, the quadrotor position with four derivatives, the
thrust vector ``F`` with two derivatives, the attitude ``R``, ``Omega``, ``Omega_dot``, the inputs
``f`` and ``M``, and the yaw the plan was built with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from slungenv.geometry import E3
from slungenv.params import SystemParams

_VEC3 = (
    "x_L",
    "v_L",
    "a_L",
    "j_L",
    "s_L",
    "p",
    "p_dot",
    "p_ddot",
    "x_Q",
    "v_Q",
    "a_Q",
    "j_Q",
    "s_Q",
    "F",
    "F_dot",
    "F_ddot",
    "Omega",
    "Omega_dot",
    "M",
)

_EYE3 = np.eye(3)
# np.allclose(R^T R, I, atol=1e-6) with its default rtol=1e-5: |a - b| <= atol + rtol |b|.
_ORTHO_TOL = 1e-6 + 1e-5 * np.abs(_EYE3)


def yaw_from_rotation(R: np.ndarray) -> float:
    """Yaw angle psi whose heading c1 = [cos psi, sin psi, 0] builds R (Lee 2010 construction).

    The construction puts b2 orthogonal to c1 and to b3, so c1 is parallel to b2 x e3.
    """
    b2 = np.asarray(R, dtype=float)[:, 1]
    return math.atan2(-b2[0], b2[1])


@dataclass(frozen=True)
class ReferencePoint:
    """Flat outputs of the plan at one time (SI units, inertial frame unless noted).

    Attributes:
        t: time along the plan [s].
        x_L, v_L, a_L, j_L, s_L: payload position and derivatives 1..4.
        p, p_dot, p_ddot: cable direction (quadrotor to payload) and derivatives.
        x_Q, v_Q, a_Q, j_Q, s_Q: quadrotor position and derivatives 1..4.
        F, F_dot, F_ddot: thrust vector f R e3 and derivatives [N, N/s, N/s^2].
        f: collective thrust [N]. R: attitude (body to world).
        Omega, Omega_dot: body angular velocity and acceleration (body frame).
        M: body moment [N m]. tension: cable tension [N]. yaw: heading psi [rad].
    """

    t: float
    x_L: np.ndarray
    v_L: np.ndarray
    a_L: np.ndarray
    j_L: np.ndarray
    s_L: np.ndarray
    p: np.ndarray
    p_dot: np.ndarray
    p_ddot: np.ndarray
    x_Q: np.ndarray
    v_Q: np.ndarray
    a_Q: np.ndarray
    j_Q: np.ndarray
    s_Q: np.ndarray
    F: np.ndarray
    F_dot: np.ndarray
    F_ddot: np.ndarray
    f: float
    R: np.ndarray
    Omega: np.ndarray
    Omega_dot: np.ndarray
    M: np.ndarray
    tension: float
    yaw: float

    def __post_init__(self) -> None:
        # Built once per control step: ndarray methods instead of the np.all/np.allclose
        # wrappers (same tests, a fifth of the time).
        for name in _VEC3:
            a = np.array(getattr(self, name), dtype=float).reshape(-1)
            if a.shape != (3,) or not np.isfinite(a).all():
                raise ValueError(
                    f"reference {name} must be 3 finite numbers, got {getattr(self, name)!r}"
                )
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        R = np.array(self.R, dtype=float).reshape(3, 3)
        if not np.isfinite(R).all() or not (np.abs(R.T @ R - _EYE3) <= _ORTHO_TOL).all():
            raise ValueError("reference R must be a finite rotation matrix")
        R.setflags(write=False)
        object.__setattr__(self, "R", R)
        for name in ("t", "f", "tension", "yaw"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"reference {name} must be finite, got {v!r}")
            object.__setattr__(self, name, v)

    @classmethod
    def from_flat(
        cls, flat: Any, index: int = 0, *, t: float | None = None, yaw: float | None = None
    ) -> ReferencePoint:
        """One sample of a planner ``FlatOutputs`` (array fields with a leading axis N).

        Fields of shape (3,) / (3, 3) (a single sample) are accepted too. The yaw is read from a
        ``yaw`` field when present, else recovered from R; ``t`` from a ``t`` field, else 0.
        """
        kw: dict[str, Any] = {}
        for name in (*_VEC3, "R"):
            if not hasattr(flat, name):
                raise ValueError(f"flat outputs lack the field {name!r} the controller needs")
            a = np.asarray(getattr(flat, name), dtype=float)
            want = 2 if name == "R" else 1
            kw[name] = a[index] if a.ndim > want else a
        for name in ("f", "tension"):
            a = np.asarray(getattr(flat, name), dtype=float).reshape(-1)
            kw[name] = float(a[index] if a.size > 1 else a[0])
        if yaw is None:
            y = getattr(flat, "yaw", None)
            if y is not None:
                ya = np.asarray(y, dtype=float).reshape(-1)
                yaw = float(ya[index] if ya.size > 1 else ya[0])
            else:
                yaw = yaw_from_rotation(kw["R"])
        if t is None:
            ts = getattr(flat, "t", None)
            ta = np.asarray(0.0 if ts is None else ts, dtype=float).reshape(-1)
            t = float(ta[index] if ta.size > 1 else ta[0])
        return cls(t=t, yaw=yaw, **kw)

    @classmethod
    def hover(
        cls, params: SystemParams, x_L: Any, yaw: float = 0.0, t: float = 0.0
    ) -> ReferencePoint:
        """Closed-form hover with the payload at ``x_L``: p = -e3, F = (m_Q + m_L) g e3."""
        x_L = np.asarray(x_L, dtype=float)
        z = np.zeros(3)
        c, s = math.cos(yaw), math.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        F = params.hover_thrust * E3
        return cls(
            t=t,
            x_L=x_L,
            v_L=z,
            a_L=z,
            j_L=z,
            s_L=z,
            p=-E3,
            p_dot=z,
            p_ddot=z,
            x_Q=x_L + params.l * E3,
            v_Q=z,
            a_Q=z,
            j_Q=z,
            s_Q=z,
            F=F,
            F_dot=z,
            F_ddot=z,
            f=params.hover_thrust,
            R=R,
            Omega=z,
            Omega_dot=z,
            M=z,
            tension=params.m_L * params.g,
            yaw=yaw,
        )

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def reference_at(
    trajectory: Any, t: float, params: SystemParams, yaw: float = 0.0
) -> ReferencePoint:
    """Evaluate a ``PayloadTrajectory`` at time ``t``; outside [0, duration] it hovers at its
    end points with all derivatives zero (PayloadTrajectory's convention)."""
    return ReferencePoint.from_flat(
        trajectory.flat(float(t), params, yaw=yaw), 0, t=float(t), yaw=yaw
    )


__all__ = ["ReferencePoint", "reference_at", "yaw_from_rotation"]
