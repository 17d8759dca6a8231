"""Physical parameters of the quadrotor + cable + payload system.

This module is the single place where physical constants live. Everything else (the MuJoCo
model, the analytic model, planner limits, controller feed-forward, EKF) reads them back from a
:class:`SystemParams` instance instead of copying numbers.

Default profile: a Hummingbird-class quadrotor (AscTec Hummingbird: 0.5 kg, 0.17 m arms,
inertia diag(2.32e-3, 2.32e-3, 4e-3) kg m^2) carrying a 0.15 kg payload on a 0.6 m cable.
Each motor gives up to 4.5 N, so the loaded thrust-to-weight ratio is 18 N / 6.38 N = 2.82.

Units are SI throughout. Quaternions are MuJoCo's (w, x, y, z).
"""

from __future__ import annotations

import copy
import functools
import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

G = 9.81  # m/s^2, gravity along -e3 of the inertial frame (z up)


MIN_MASS = 1e-3
"""Lightest vehicle or payload [kg] (1 g). MuJoCo's compiler refuses masses and inertias below
mjMINVAL = 1e-15 (a payload of m_L < 2.8e-12 kg at the default radius), and long before that a body
far lighter than its partner lets the soft cable limit stretch: 0.8 mm in hover at m_Q = 1e-5 kg,
60 um at 1 g (the model's tolerance is ``CABLE_STRETCH_TOLERANCE`` = 3 mm)."""

MIN_LENGTH = 1e-3
"""Shortest length of a part [m] (1 mm): arm, radii, frame half extents. MuJoCo refuses the arm
geometry below 1e-7 m ("fromto points too close")."""

MIN_INERTIA = MIN_MASS * MIN_LENGTH**2
"""Smallest principal moment of the vehicle's inertia [kg m^2] (1 g at 1 mm); MuJoCo refuses
principal moments below 1e-14."""

_MASS_WHY = "kg: a lighter body lets the soft cable limit stretch; MuJoCo refuses < 1e-15 kg"
_LENGTH_WHY = "m: the model resolves no smaller part; MuJoCo refuses arms < 1e-7 m"

TAG_THICKNESS = 2e-3
"""Height of the tag above the payload sphere [m]: two stacked disks, each half of it."""

_FLOAT_FIELDS = (
    "m_Q",
    "arm_length",
    "thrust_min",
    "thrust_max",
    "yaw_torque_coeff",
    "motor_tau",
    "m_L",
    "cable_length",
    "payload_radius",
    "tag_radius",
    "tag_inner_ratio",
    "g",
    "frame_radius",
    "frame_height",
)


def finite_number(name: str, value: Any) -> float:
    """``value`` as a float; ValueError naming ``name`` unless it is a finite real (not a bool)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.floating))
        or not math.isfinite(value)
    ):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


_F64 = np.dtype(np.float64)


def float_array(name: str, v: object, shape: tuple[int, ...]) -> np.ndarray:
    """``v`` as a C-contiguous float64 array of ``shape`` (ValueError naming ``name``
    otherwise); ``v`` itself if it is one (the compiled kernels index it unchecked)."""
    if type(v) is np.ndarray and v.dtype is _F64 and v.shape == shape and v.flags.c_contiguous:
        return v
    try:
        arr = np.ascontiguousarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a float array of shape {shape}, got {v!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    return arr


def _real(name: str, value: Any) -> float:
    """``value`` as a Python float (so ``to_dict`` is plain JSON). TypeError naming ``name`` for a
    bool, string, list or other non-number (a bool would silently count as 0 or 1); ValueError
    when it is not finite."""
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf":
        value = value[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _check_vec(name: str, value: Any, n: int | tuple[int, ...]) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` (or one of the sizes ``n``) Python floats; TypeError naming
    ``name`` for non-number entries, ValueError for a wrong size or a non-finite entry."""
    sizes = (n,) if isinstance(n, int) else n
    want = " or ".join(str(k) for k in sizes)
    if isinstance(value, (str, bytes)) or not np.iterable(value):
        raise ValueError(f"{name} must be a sequence of {want} numbers, got {value!r}")
    items = np.asarray(value, dtype=object).reshape(-1).tolist()
    if len(items) not in sizes:
        raise ValueError(f"{name} must have {want} elements, got {value!r}")
    out = []
    for i, v in enumerate(items):
        try:
            out.append(_real(f"{name}[{i}]", v))
        except ValueError:
            raise ValueError(f"{name} must be finite, got {value!r}") from None
    return tuple(out)


def _check_positive(name: str, value: float, floor: float = 0.0, why: str = "") -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if value < floor:
        raise ValueError(f"{name} = {value!r} is below the smallest allowed {floor:g} ({why})")


def _cable_clearance(p: Any) -> tuple[float, float]:
    """(vehicle reach from the attachment, payload reach from its centre) [m] of the parts of
    ``p`` (a :class:`SystemParams`, read during its validation).

    The payload (sphere plus tag on top, in any orientation: the cable acts at its centre, so
    nothing holds it upright) fits in a ball about its centre of radius
    ``max(r, hypot(tag_radius, r + TAG_THICKNESS))``. The vehicle lies in the convex hull of its
    collision box corners ``(+-frame_radius, +-frame_radius, +-frame_height)``, its rotor centres
    and the camera, whose farthest point from the attachment is a vertex. A taut cable puts the
    payload centre ``l`` from the attachment, so the two are apart for every cable direction when
    ``l`` exceeds the sum.
    """
    r = float(p.payload_radius)
    payload = max(r, math.hypot(float(p.tag_radius), r + TAG_THICKNESS))
    fr, fh = float(p.frame_radius), float(p.frame_height)
    a = float(p.arm_length) / math.sqrt(2.0)
    corners = [(sx * fr, sy * fr, sz * fh) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    rotors = [(sx * a, sy * a, 0.0) for sx in (-1, 1) for sy in (-1, 1)]
    hull = np.array([*corners, *rotors, tuple(p.camera_pos)], dtype=float)
    reach = float(np.linalg.norm(hull - np.asarray(p.attach_offset, dtype=float), axis=1).max())
    return reach, payload


def _check_cable_length(l: float, reach: float, payload: float) -> None:
    if not l > reach + payload:
        raise ValueError(
            f"cable_length = {l!r} m is too short: it must exceed "
            f"{reach + payload:.4f} m = {reach:.4f} m (the vehicle's frame box, rotors and "
            f"camera from the attachment) + {payload:.4f} m (payload sphere and tag), or a "
            "taut cable can put the payload inside the vehicle"
        )


@dataclass(frozen=True)
class SystemParams:
    """Quadrotor, cable and payload. Frozen and validated on construction.

    Attributes:
        m_Q: quadrotor mass [kg].
        inertia: quadrotor inertia about its centre of mass in the body frame [kg m^2], either the
            3 diagonal entries or the 9 entries of the full symmetric matrix (row-major).
        arm_length: distance from the centre to each rotor [m]; rotors in X layout at 45 deg.
        thrust_min, thrust_max: per-motor thrust limits [N].
        yaw_torque_coeff: reaction torque per unit thrust of a rotor [m] (torque = c * thrust).
        motor_tau: first-order motor time constant [s]; 0 disables the lag.
        m_L: payload mass [kg].
        cable_length: cable length l [m] (maximum distance from the attachment to the payload).
        payload_radius: radius of the payload sphere [m].
        tag_radius: outer radius of the circular tag on top of the payload [m]: a black disk
            with a concentric white centre of radius ``tag_inner_ratio * tag_radius`` (WhyCon-like).
        attach_offset: cable attachment point on the quadrotor in the body frame [m]. The
            analytic model assumes the attachment at the centre of mass (the default).
        camera_pos: camera centre in the body frame [m].
        camera_quat: camera orientation in the body frame, MuJoCo camera convention (looks along
            its own -z, image up along +y), (w, x, y, z). Identity = looking straight down.
        imu_pos: IMU site in the body frame [m].
        g: gravity [m/s^2].
        frame_radius, frame_height: collision box of the quadrotor frame (half extents) [m].
    """

    m_Q: float = 0.5
    inertia: tuple[float, ...] = (2.32e-3, 2.32e-3, 4.0e-3)
    arm_length: float = 0.17
    thrust_min: float = 0.0
    thrust_max: float = 4.5
    yaw_torque_coeff: float = 0.016
    motor_tau: float = 0.02
    m_L: float = 0.15
    cable_length: float = 0.6
    payload_radius: float = 0.03
    tag_radius: float = 0.04
    tag_inner_ratio: float = 0.5
    attach_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    camera_pos: tuple[float, float, float] = (0.0, 0.0, -0.04)
    camera_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    imu_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    g: float = G
    frame_radius: float = 0.2
    frame_height: float = 0.03
    _J: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Plain floats first: numpy scalars would survive into to_dict() and break json.dumps.
        for name in _FLOAT_FIELDS:
            object.__setattr__(self, name, _real(name, getattr(self, name)))
        for name in ("m_Q", "m_L"):
            _check_positive(name, getattr(self, name), MIN_MASS, _MASS_WHY)
        for name in ("arm_length", "payload_radius", "tag_radius", "frame_radius", "frame_height"):
            _check_positive(name, getattr(self, name), MIN_LENGTH, _LENGTH_WHY)
        for name in ("thrust_max", "cable_length", "g"):
            _check_positive(name, getattr(self, name))
        if self.thrust_min < 0:
            raise ValueError(f"thrust_min must be >= 0, got {self.thrust_min!r}")
        if self.motor_tau < 0:
            raise ValueError(f"motor_tau must be >= 0 (0 disables the lag), got {self.motor_tau!r}")
        if self.yaw_torque_coeff < 0:
            raise ValueError(f"yaw_torque_coeff must be >= 0, got {self.yaw_torque_coeff!r}")
        if not self.thrust_max > self.thrust_min:
            raise ValueError(
                f"thrust_max ({self.thrust_max!r}) must exceed thrust_min ({self.thrust_min!r})"
            )
        if not 0 < self.tag_inner_ratio < 1:
            raise ValueError(f"tag_inner_ratio must be in (0, 1), got {self.tag_inner_ratio!r}")
        for name in ("attach_offset", "camera_pos", "imu_pos"):
            object.__setattr__(self, name, _check_vec(name, getattr(self, name), 3))
        q = np.asarray(_check_vec("camera_quat", self.camera_quat, 4))
        if not abs(np.linalg.norm(q) - 1.0) < 1e-6:
            raise ValueError(
                f"camera_quat must be a unit quaternion (w, x, y, z), got {self.camera_quat!r}"
            )
        object.__setattr__(self, "camera_quat", tuple(float(v) for v in q))
        _check_cable_length(self.cable_length, *_cable_clearance(self))
        # Inertia: 3 diagonal entries or a full symmetric 3x3.
        inertia = np.asarray(_check_vec("inertia", self.inertia, (3, 9)))
        if inertia.size == 3:
            J = np.diag(inertia)
        else:
            J = inertia.reshape(3, 3)
            if not np.allclose(J, J.T, rtol=0, atol=1e-12):
                raise ValueError(f"inertia must be symmetric, got {self.inertia!r}")
        eig = np.linalg.eigvalsh(J)
        if not eig.min() > 0:
            raise ValueError(f"inertia must be positive definite, eigenvalues {eig.tolist()}")
        if eig.min() < MIN_INERTIA:
            raise ValueError(
                f"inertia: smallest principal moment {eig.min():g} is below the smallest allowed "
                f"{MIN_INERTIA:g} kg m^2 (1 g at 1 mm; MuJoCo refuses moments below 1e-14)"
            )
        # Principal moments must satisfy the triangle inequality of a physical rigid body.
        if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
            raise ValueError(
                f"inertia violates the triangle inequality, eigenvalues {eig.tolist()}"
            )
        object.__setattr__(self, "inertia", tuple(float(v) for v in inertia))
        J.setflags(write=False)
        object.__setattr__(self, "_J", J)
        weight = self.m_total * self.g
        if 4 * self.thrust_max <= weight:
            raise ValueError(
                f"thrust_max={self.thrust_max!r} N per motor cannot hover the loaded vehicle: "
                f"4 x {self.thrust_max} N <= (m_Q + m_L) g = {weight:.3f} N"
            )
        if 4 * self.thrust_min >= weight:
            raise ValueError(
                f"thrust_min={self.thrust_min!r} N per motor exceeds the hover thrust {weight / 4:.3f} N"
            )

    # Derived quantities (read these instead of recomputing them elsewhere).
    @property
    def J(self) -> np.ndarray:
        """Inertia matrix (3x3, read-only)."""
        return self._J

    @property
    def min_cable_length(self) -> float:
        """Shortest cable these parts allow [m]: the vehicle's reach from the attachment plus the
        payload's (see ``_cable_clearance``)."""
        return sum(_cable_clearance(self))

    @property
    def m_total(self) -> float:
        return self.m_Q + self.m_L

    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        return self.cable_length

    @property
    def hover_thrust(self) -> float:
        """Collective thrust that hovers the loaded vehicle [N]."""
        return self.m_total * self.g

    @property
    def f_max(self) -> float:
        """Largest collective thrust [N]."""
        return 4 * self.thrust_max

    @property
    def f_min(self) -> float:
        return 4 * self.thrust_min

    @property
    def thrust_to_weight(self) -> float:
        return self.f_max / self.hover_thrust

    @property
    def swing_frequency(self) -> float:
        """Small-angle pendulum frequency of the free system [rad/s]: sqrt(g (m_Q+m_L)/(m_Q l))."""
        return math.sqrt(self.g * self.m_total / (self.m_Q * self.cable_length))

    @property
    def rotor_positions(self) -> np.ndarray:
        """Rotor centres in the body frame, X layout: front-left, back-left, back-right, front-right."""
        a = self.arm_length / math.sqrt(2.0)
        return np.array([[a, a, 0.0], [-a, a, 0.0], [-a, -a, 0.0], [a, -a, 0.0]])

    @property
    def rotor_spin(self) -> np.ndarray:
        """Spin direction of each rotor (+1 counter-clockwise seen from above).

        A counter-clockwise rotor pushes a clockwise reaction torque, -c * thrust about body z.
        """
        return np.array([1.0, -1.0, 1.0, -1.0])

    @functools.cached_property
    def allocation_matrix(self) -> np.ndarray:
        """Maps the 4 rotor thrusts to [f, Mx, My, Mz] (collective thrust, body moments).

        Read-only and computed once per instance (control loops read it at every step).
        """
        r = self.rotor_positions
        c = self.yaw_torque_coeff
        A = np.vstack([np.ones(4), r[:, 1], -r[:, 0], -c * self.rotor_spin])
        A.setflags(write=False)
        return A

    def replace(self, **changes: Any) -> SystemParams:
        """A validated copy with some fields changed."""
        return replace(self, **changes)

    @functools.cached_property
    def _clearance(self) -> tuple[float, float]:
        # (no field of the clearance is the cable length: a copy with another length keeps it)
        return _cable_clearance(self)

    def with_cable_length(self, cable_length: float) -> SystemParams:
        """``replace(cable_length=...)``: the same validated copy, for a loop that changes only
        the length (an identified one, at every camera detection). The other fields were
        checked with this instance, so only the length's own checks run again."""
        l = _real("cable_length", cable_length)
        _check_positive("cable_length", l)
        _check_cable_length(l, *self._clearance)
        new = copy.copy(self)  # the fields, _J and the cached allocation matrix: none uses l
        object.__setattr__(new, "cable_length", l)
        return new

    def changed(self, changes: Any, what: str = "changes") -> SystemParams:
        """A validated copy with the fields of the mapping ``changes`` (``{"m_L": 0.2, ...}``)
        changed; ``what`` names the mapping in the errors (ValueError naming an unknown field,
        TypeError / ValueError naming a bad value, before anything is built)."""
        if not hasattr(changes, "items"):
            raise TypeError(f"{what} must be a mapping of SystemParams fields, got {changes!r}")
        names = sorted(f.name for f in fields(self) if f.init)
        bad = sorted(str(k) for k in changes if k not in names)
        if bad:
            raise ValueError(f"unknown {what} field(s) {bad}; valid: {', '.join(names)}")
        try:
            return replace(self, **dict(changes))
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{what}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("_J", None)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SystemParams:
        names = {f.name for f in fields(cls) if f.init}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown SystemParams fields: {sorted(unknown)}")
        return cls(**d)


DEFAULT_PARAMS = SystemParams()
