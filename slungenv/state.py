"""The named state of the quadrotor + cable + payload system, shared by every module."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slungenv.params import SystemParams


def _vec(name: str, v: object, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def cable_angle(p_z: float | np.ndarray) -> float | np.ndarray:
    """Angle of the cable from the downward vertical [rad] from the z entry of the cable
    direction ``p`` (any shape; NaN stays NaN)."""
    return np.arccos(np.clip(-np.asarray(p_z, dtype=float), -1.0, 1.0))


@dataclass
class SlungState:
    """State of the system in the inertial frame (z up). ``p`` points from quadrotor to payload.

    Build it by keyword from the payload side ``x_L, v_L, p, p_dot, R, Omega``; the quadrotor
    position then follows from the cable, ``x_Q = x_L - l p`` (use :meth:`from_payload` or let
    :meth:`slungenv.Simulator.reset` fill it). Give ``x_Q, v_Q`` explicitly for a slack cable.

    Attributes:
        x_L, v_L: payload position [m] and velocity [m/s].
        p, p_dot: unit cable direction (quadrotor to payload) and its rate [1/s].
        R: body-to-world rotation (3x3).  Omega: body angular velocity [rad/s].
        x_Q, v_Q: quadrotor position and velocity (None until derived).
        tension: cable tension [N] (nan when unknown). taut: whether the cable is taut.
        t: time [s].
    """

    x_L: np.ndarray
    v_L: np.ndarray
    p: np.ndarray
    p_dot: np.ndarray
    R: np.ndarray
    Omega: np.ndarray
    x_Q: np.ndarray | None = None
    v_Q: np.ndarray | None = None
    tension: float = float("nan")
    taut: bool = True
    t: float = 0.0
    motor_thrusts: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.x_L = _vec("x_L", self.x_L, (3,))
        self.v_L = _vec("v_L", self.v_L, (3,))
        self.p = _vec("p", self.p, (3,))
        n = np.linalg.norm(self.p)
        if not n > 1e-9:
            raise ValueError(f"p must be a nonzero direction, got {self.p.tolist()}")
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"p must be a unit vector, got norm {n:.6g}")
        self.p_dot = _vec("p_dot", self.p_dot, (3,))
        self.R = _vec("R", self.R, (3, 3))
        if not np.allclose(self.R.T @ self.R, np.eye(3), atol=1e-6) or np.linalg.det(self.R) < 0:
            raise ValueError("R must be a rotation matrix (orthonormal, det +1)")
        self.Omega = _vec("Omega", self.Omega, (3,))
        if self.x_Q is not None:
            self.x_Q = _vec("x_Q", self.x_Q, (3,))
        if self.v_Q is not None:
            self.v_Q = _vec("v_Q", self.v_Q, (3,))

    @classmethod
    def from_payload(
        cls,
        params: SystemParams,
        x_L: object,
        v_L: object = (0.0, 0.0, 0.0),
        p: object = (0.0, 0.0, -1.0),
        p_dot: object = (0.0, 0.0, 0.0),
        R: object | None = None,
        Omega: object = (0.0, 0.0, 0.0),
        t: float = 0.0,
    ) -> SlungState:
        """A taut state: the quadrotor sits at ``x_L - l p`` moving at ``v_L - l p_dot``."""
        s = cls(
            x_L=x_L, v_L=v_L, p=p, p_dot=p_dot, R=np.eye(3) if R is None else R, Omega=Omega, t=t
        )
        s.p_dot = s.p_dot - np.dot(s.p_dot, s.p) * s.p  # keep p_dot tangent to S^2
        s.x_Q = s.x_L - params.cable_length * s.p
        s.v_Q = s.v_L - params.cable_length * s.p_dot
        return s

    def with_quadrotor(self, params: SystemParams) -> SlungState:
        """Fill x_Q, v_Q from the cable if they are missing."""
        if self.x_Q is None or self.v_Q is None:
            return SlungState.from_payload(
                params, self.x_L, self.v_L, self.p, self.p_dot, self.R, self.Omega, self.t
            )
        return self

    @property
    def cable_angle(self) -> float:
        """Angle of the cable from the downward vertical [rad]."""
        # cable_angle's value (np.arccos of the clipped float) without np.clip's scalar cost
        return float(np.arccos(min(max(-float(self.p[2]), -1.0), 1.0)))

    def copy(self) -> SlungState:
        return SlungState(
            x_L=self.x_L.copy(),
            v_L=self.v_L.copy(),
            p=self.p.copy(),
            p_dot=self.p_dot.copy(),
            R=self.R.copy(),
            Omega=self.Omega.copy(),
            x_Q=None if self.x_Q is None else self.x_Q.copy(),
            v_Q=None if self.v_Q is None else self.v_Q.copy(),
            tension=self.tension,
            taut=self.taut,
            t=self.t,
            motor_thrusts=None if self.motor_thrusts is None else self.motor_thrusts.copy(),
        )
