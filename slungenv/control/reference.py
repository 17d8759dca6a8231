"""The reference a controller tracks at one instant: the flat outputs of the planned payload path.

Both controllers read a :class:`ReferencePoint`. It is the planner's flatness map evaluated at one
time (``FlatOutputs`` of :mod:`slungenv.planning` with its leading axis removed), so everything
the cascade needs as feed-forward is exact along the plan: payload position and its derivatives,
the cable direction ``p`` with two derivatives, the quadrotor position with four derivatives, the
thrust vector ``F`` with two derivatives, the attitude ``R``, ``Omega``, ``Omega_dot``, the inputs
``f`` and ``M``, and the yaw the plan was built with.

A point holds its numbers in one flat float64 array (``data``, the layout ``R_*`` of
:mod:`slungenv.control.kernels`) and its fields are read-only views of it, so the compiled
controllers read a reference without any packing.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from slungenv.control import kernels as K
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
# Offsets of the fields in ``ReferencePoint.data`` (kernels.R_*: t, the 3-vectors in _VEC3
# order, f, R row-major, tension, yaw).
_OFFSET = {name: K.R_XL + 3 * i for i, name in enumerate(_VEC3)}
_SCALARS = {"t": K.R_T, "f": K.R_FC, "tension": K.R_TEN, "yaw": K.R_YAW}
assert _OFFSET["M"] == K.R_M and _OFFSET["Omega"] == K.R_OM and _OFFSET["F"] == K.R_F
_FLAT_FIELDS = (*_VEC3, "R")
_COLUMNS = [(name, _OFFSET[name], 3) for name in _VEC3] + [("R", K.R_R, 9)]


def yaw_from_rotation(R: np.ndarray) -> float:
    """Yaw angle psi whose heading c1 = [cos psi, sin psi, 0] builds R (Lee 2010 construction).

    The construction puts b2 orthogonal to c1 and to b3, so c1 is parallel to b2 x e3.
    """
    b2 = np.asarray(R, dtype=float)[:, 1]
    return math.atan2(-b2[0], b2[1])


def _field(data: np.ndarray, name: str) -> Any:
    """One field of a packed reference: a read-only view, or a float."""
    if name in _OFFSET:
        o = _OFFSET[name]
        return data[o : o + 3]
    if name == "R":
        return data[K.R_R : K.R_R + 9].reshape(3, 3)
    return float(data[_SCALARS[name]])


class _FlatTable:
    """Every sample of one FlatOutputs packed as rows of the reference layout, built once.

    ``from_flat`` is called with the same plan at every control tick; one row copy then
    replaces twenty field reads. The table lives as long as the plan (a weak reference), one
    per plan (a vector env flies many); the plan is treated as immutable once flown.
    """

    def __init__(self, flat: Any) -> None:
        key = id(flat)
        self.ref = weakref.ref(flat, lambda _, key=key: _TABLES.pop(key, None))
        self.x_L = getattr(flat, "x_L", None)
        cols = {}
        n = None
        for name in _FLAT_FIELDS:
            a = getattr(flat, name, None)
            if not isinstance(a, np.ndarray) or a.dtype != np.float64:
                raise _NoTable
            want = 2 if name == "R" else 1
            if a.ndim != want + 1 or a.shape[1:] != ((3, 3) if name == "R" else (3,)):
                raise _NoTable
            n = a.shape[0] if n is None else n
            if a.shape[0] != n:
                raise _NoTable
            cols[name] = a
        if n is None or n < 1:
            raise _NoTable
        table = np.zeros((n, K.R_SIZE))
        for name, o, k in _COLUMNS:
            table[:, o : o + k] = cols[name].reshape(n, k)
        self.has = {}
        for name in ("f", "tension", "yaw", "t"):
            a = getattr(flat, name, None)
            self.has[name] = a is not None  # (else yaw from R per sample, t = 0)
            if a is None:
                if name in ("f", "tension"):
                    raise _NoTable  # the general path names the missing field
                continue
            a = np.asarray(a, dtype=float).reshape(-1)
            if a.size not in (1, n):
                raise _NoTable
            table[:, _SCALARS[name]] = a
        table.setflags(write=False)
        self.table = table


class _NoTable(Exception):
    """The flat outputs are not a plain (N, ...) float64 table: take the general path."""


_TABLES: dict[int, _FlatTable] = {}


def _table_for(flat: Any) -> _FlatTable | None:
    tab = _TABLES.get(id(flat))
    if tab is not None and tab.ref() is flat and getattr(flat, "x_L", None) is tab.x_L:
        return tab
    try:
        tab = _FlatTable(flat)
    except (_NoTable, TypeError):  # (TypeError: an object without weak references)
        return None
    _TABLES[id(flat)] = tab
    return tab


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
        data: all of the above packed (``kernels.R_*`` layout); the array fields are
            read-only views of it.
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
    data: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        data = np.empty(K.R_SIZE)
        for name in _VEC3:
            a = np.array(getattr(self, name), dtype=float).reshape(-1)
            if a.shape != (3,) or not np.isfinite(a).all():
                raise ValueError(
                    f"reference {name} must be 3 finite numbers, got {getattr(self, name)!r}"
                )
            data[_OFFSET[name] : _OFFSET[name] + 3] = a
        R = np.array(self.R, dtype=float).reshape(3, 3)
        data[K.R_R : K.R_R + 9] = R.reshape(9)
        if not np.isfinite(R).all() or K.check_reference_rotation(data) >= 0:
            raise ValueError("reference R must be a finite rotation matrix")
        for name, o in _SCALARS.items():
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise ValueError(f"reference {name} must be finite, got {v!r}")
            data[o] = v
        data.setflags(write=False)
        d = self.__dict__
        d["data"] = data
        for name in (*_FLAT_FIELDS, *_SCALARS):
            d[name] = _field(data, name)

    def __getattr__(self, name: str) -> Any:
        # A point made by from_flat holds only ``data``; a field is made on its first read
        # (the controllers read ``data`` alone, a flight log three fields).
        d = self.__dict__
        if "data" not in d or not (name in _OFFSET or name in _SCALARS or name == "R"):
            raise AttributeError(name)
        v = d[name] = _field(d["data"], name)
        return v

    @classmethod
    def _from_data(cls, data: np.ndarray) -> ReferencePoint:
        """A point on a packed, already checked array (owned by the point from now on)."""
        data.setflags(write=False)
        obj = object.__new__(cls)
        obj.__dict__["data"] = data
        return obj

    @classmethod
    def from_flat(
        cls, flat: Any, index: int = 0, *, t: float | None = None, yaw: float | None = None
    ) -> ReferencePoint:
        """One sample of a planner ``FlatOutputs`` (array fields with a leading axis N).

        Fields of shape (3,) / (3, 3) (a single sample) are accepted too. The yaw is read from a
        ``yaw`` field when present, else recovered from R; ``t`` from a ``t`` field, else 0.
        A plan of (N, ...) float64 arrays is packed once into a table (the last one is kept,
        by identity: a plan is not changed in place once it is flown).
        """
        tab = _table_for(flat)
        if tab is not None and isinstance(index, (int, np.integer)):
            try:
                data = tab.table[index].copy()
            except IndexError:
                data = None
            if data is not None:
                if t is not None:
                    data[K.R_T] = t
                if yaw is not None:
                    data[K.R_YAW] = yaw
                elif not tab.has["yaw"]:
                    data[K.R_YAW] = math.atan2(-data[K.R_R + 1], data[K.R_R + 4])
                if K.check_reference(data) < 0:
                    return cls._from_data(data)
        # General path (and the errors of the fast one, named by the constructor).
        kw: dict[str, Any] = {}
        for name in _FLAT_FIELDS:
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
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "data"}


def reference_table(flat: Any, t: np.ndarray, yaw: float | None) -> np.ndarray | None:
    """The packed arrays (``kernels.R_*``) of ``ReferencePoint.from_flat(flat, k, t=t[k],
    yaw=yaw)`` for every ``k < len(t)``, as one read-only (len(t), R_SIZE) table; None when
    some sample would not take from_flat's packed path (then read the points one by one)."""
    tab = _table_for(flat)
    n = len(t)
    if tab is None or tab.table.shape[0] < n:
        return None
    data = tab.table[:n].copy()
    data[:, K.R_T] = np.asarray(t, dtype=float)
    for row in data:  # from_flat's yaw and check, sample by sample
        if yaw is not None:
            row[K.R_YAW] = yaw
        elif not tab.has["yaw"]:
            row[K.R_YAW] = math.atan2(-row[K.R_R + 1], row[K.R_R + 4])
        if K.check_reference(row) >= 0:
            return None
    data.setflags(write=False)
    return data


def reference_data(ref: Any) -> np.ndarray:
    """The packed array (``kernels.R_*``) of a ReferencePoint, or of any object with its
    fields (packed and checked here)."""
    data = getattr(ref, "data", None)
    if type(data) is np.ndarray and data.shape == (K.R_SIZE,):
        return data
    kw = {f.name: getattr(ref, f.name) for f in fields(ReferencePoint) if f.name != "data"}
    return ReferencePoint(**kw).data  # type: ignore[return-value]


def reference_for_model(
    ref: ReferencePoint,
    nominal: SystemParams,
    m_L: float,
    cable_length: float,
    attitude: bool = True,
) -> ReferencePoint:
    """``ref`` (a point of a plan flattened for ``nominal``) for another payload mass ``m_L``
    [kg] and cable length ``cable_length`` [m], same ``m_Q`` and inertia: the adaptive expert's
    feed-forward on its current estimates.

    The payload path and the cable direction with its derivatives do not depend on the model
    (``p = -(a_L + g e3) / |a_L + g e3|``); the rest is, in closed form,
    ``F = m_T (a_L + g e3) - m_Q l p_ddot`` and its two derivatives (the 3rd and 4th derivative of
    ``p`` recovered exactly from the nominal ``F_dot``, ``F_ddot``), ``x_Q = x_L - l p`` with its
    derivatives, the tension ``m_L |a_L + g e3|``, the attitude, rates and moment from ``F``
    (:func:`~slungenv.control.kernels.attitude_from_thrust`, the flatness map's last step).
    ``attitude=False`` keeps the plan's attitude, rates and moment (the force level only).
    """
    D = reference_data(ref)
    out = np.empty(K.R_SIZE)
    K.force_reference_into(
        out, D, nominal.g, nominal.m_Q, nominal.l, nominal.m_total, float(cable_length),
        nominal.m_Q + float(m_L), float(m_L),
    )  # fmt: skip
    if attitude:
        F, Fd, Fdd = (out[o : o + 3] for o in (K.R_F, K.R_FD, K.R_FDD))
        status, Rt, Om, Omd, _ = K.attitude_from_thrust(
            tuple(F.tolist()), tuple(Fd.tolist()), tuple(Fdd.tolist()), float(D[K.R_YAW])
        )
        if status:
            raise ValueError(
                f"no attitude for m_L = {m_L!r}, l = {cable_length!r}: thrust {F.tolist()} "
                + ("has no direction" if status == 1 else "is parallel to the heading")
            )
        J = nominal.J
        Om_a, Omd_a = np.array(Om), np.array(Omd)
        out[K.R_OM : K.R_OM + 3] = Om_a
        out[K.R_OMD : K.R_OMD + 3] = Omd_a
        out[K.R_M : K.R_M + 3] = J @ Omd_a + np.cross(Om_a, J @ Om_a)
        out[K.R_R : K.R_R + 9] = np.array(Rt, dtype=float)
    if K.check_reference(out) >= 0:
        raise ValueError(f"reference for m_L = {m_L!r}, l = {cable_length!r} is not finite")
    return ReferencePoint._from_data(out)


def reference_at(
    trajectory: Any, t: float, params: SystemParams, yaw: float = 0.0
) -> ReferencePoint:
    """Evaluate a ``PayloadTrajectory`` at time ``t``; outside [0, duration] it hovers at its
    end points with all derivatives zero (PayloadTrajectory's convention)."""
    return ReferencePoint.from_flat(
        trajectory.flat(float(t), params, yaw=yaw), 0, t=float(t), yaw=yaw
    )


__all__ = [
    "ReferencePoint",
    "reference_at",
    "reference_data",
    "reference_table",
    "reference_for_model",
    "yaw_from_rotation",
]
