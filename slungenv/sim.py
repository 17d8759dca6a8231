"""Simulator: MuJoCo stepping of the quadrotor + cable + payload with named state readouts.

The physics (model contents, integrator, cable constraint and their tolerances) is described in
:mod:`slungenv.model`. This class adds the edges to the rest of the package:

* inputs: rotor thrusts [N] (:meth:`Simulator.step_motors`) or a collective thrust and body
  moment (:meth:`Simulator.step_wrench`, through :func:`slungenv.control.allocation.allocate`,
  whose saturation policy is: exact if feasible, else yaw is given up first, then the collective
  is shifted, and roll/pitch are scaled only as a last resort; every rotor stays in its limits);
* outputs: :class:`slungenv.state.SlungState` in the package conventions (z up, ``p`` from the
  quadrotor to the payload, ``R`` body-to-world, ``Omega`` in the body frame), IMU readings and
  rendered images;
* the other MuJoCo readouts by name the package needs (contacts, camera field of view, tag
  geometry, a live view of ``Omega``), ids resolved once: nothing outside this class and
  :mod:`slungenv.model` looks up MuJoCo names.

Cable geometry is measured from the attachment site: ``p = (x_L - x_A) / |x_L - x_A|`` with
``x_A = x_Q + R attach_offset`` and ``p_dot`` the tangential relative velocity divided by the
distance. With the default ``attach_offset = 0`` (the analytic model's assumption) this is
``p = (x_L - x_Q) / |x_L - x_Q|`` and a taut state has ``x_Q = x_L - l p``.

Readouts are exact at the current time: ``mj_step`` leaves forces, sensors and the constraint
force of the *previous* state in ``data``, so readouts that need them run one ``mj_forward``
first (once per step, only if read). ``mj_forward`` does not change the trajectory: the next
``mj_step`` recomputes the same quantities from the same state.

Control periods: :meth:`Simulator.step_period` runs a period's physics steps in one compiled
call (:func:`period_kernel`, which calls MuJoCo's C ``mj_step`` through :mod:`slungenv.mjc`):
the held command or the ctbr rate loop at every step, the stop at the first contact, the
readouts of every intermediate state recorded for the sensing loop, and (``read_state``) the
end state and its readouts after one final ``mj_forward``, bit for bit what the per-step
bindings give. :meth:`Simulator.period_steps` is the same period as a generator that yields
that compiled call (:class:`PeriodCall`), so a vector env can run many worlds' calls together
(:mod:`slungenv.world.batch`).

Speed: the sensing loop reads the state, the IMU and the tension up to every physics step, so
the readouts go through views of the MuJoCo arrays taken once at construction (``data``'s arrays
never move) and :attr:`Simulator.state` is assembled by one compiled kernel (numba, no fastmath,
sums in a fixed left-to-right order) into a fresh buffer: a returned state never shares memory
with ``data`` or with another state.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Generator, Sequence
from typing import Any, NamedTuple

import mujoco
import numba
import numpy as np
from numba.extending import register_jitable

from slungenv.control.allocation import allocate, allocation_inverse
from slungenv.control.kernels import rate_loop as _rate_loop
from slungenv.crash import ARENA_HALF_SIZE, END_CONTACT, END_NONE, box_corners, geometry_crash
from slungenv.fma import dot3
from slungenv.geometry import rotmat_to_quat
from slungenv.mjc import address, mj_forward, mj_get_state, mj_step
from slungenv.model import (
    ACCEL_SENSOR,
    ATTACH_SITE,
    CABLE_STRETCH_TOLERANCE,
    CABLE_TENDON_GROUP,
    CABLE_TENSION_SENSOR,
    CONTACT_SENSOR,
    DEFAULT_TIMESTEP,
    DOWNWARD_CAMERA,
    GYRO_SENSOR,
    HOVER_KEY,
    PAYLOAD_BODY,
    QUAD_AXIS_SENSORS,
    QUAD_BODY,
    TAG_INNER_GEOM,
    TRACK_CAMERA,
    Box,
    build_model,
)
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.state import SlungState

_WARNING_NAMES = [
    w.name
    for w in sorted(mujoco.mjtWarning.__members__.values(), key=int)
    if w.name != "mjNWARNING"
]


# Layout of the buffer _state_into fills (one fresh buffer per state; the fields are views),
# then the tension and the attachment-payload distance.
_X_L, _V_L, _P, _P_DOT, _R, _OMEGA, _X_Q, _V_Q, _MOTORS = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 9),
    slice(9, 12),
    slice(12, 21),
    slice(21, 24),
    slice(24, 27),
    slice(27, 30),
    slice(30, 34),
)
_TENSION, _LENGTH, _END, STATE_SIZE = 34, 35, 36, 37
STATE_LAYOUT = {
    "x_L": _X_L, "v_L": _V_L, "p": _P, "p_dot": _P_DOT, "R": _R, "Omega": _OMEGA, "x_Q": _X_Q,
    "v_Q": _V_Q, "motor_thrusts": _MOTORS, "tension": slice(_TENSION, _TENSION + 1),
    "cable_length": slice(_LENGTH, _LENGTH + 1), "end": slice(_END, _END + 1),
}  # fmt: skip
"""Where each field lies in a state buffer (``STATE_SIZE`` floats: :meth:`Simulator.state_buffer`,
a period's end state; ``R`` row-major, ``end`` the period's crash test)."""


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _state_into(b, qpos, qvel, xmat, motors, sens, idx, attach):
    """The fields of :attr:`Simulator.state` into ``b`` (layout ``_X_L`` ...), the tension (the
    cable-tension sensor) and the attachment-payload distance. ``idx``: qpos/qvel addresses
    of the quadrotor and the payload, the quadrotor body, the tension sensor's address,
    whether ``attach`` is nonzero. The data must be synced (``mj_forward``)."""
    qQ, qL, vQ, vL, quad, tension, offset = idx[0], idx[1], idx[2], idx[3], idx[4], idx[5], idx[6]
    for k in range(3):
        b[k] = qpos[qL + k]  # x_L
        b[3 + k] = qvel[vL + k]  # v_L
        b[21 + k] = qvel[vQ + 3 + k]  # Omega (free joint: body frame)
        b[24 + k] = qpos[qQ + k]  # x_Q
        b[27 + k] = qvel[vQ + k]  # v_Q
    for k in range(9):
        b[12 + k] = xmat[quad, k]  # R (row-major), MuJoCo's xmat of the current qpos
    for k in range(4):
        b[30 + k] = motors[k]
    # Attachment point and velocity: x_Q + R a, v_Q + R (Omega x a). The 3-term sums are
    # geometry.dot3, in the order of the numpy products they replace (R @ v: OpenBLAS gemv's).
    xA0, xA1, xA2 = b[24], b[25], b[26]
    vA0, vA1, vA2 = b[27], b[28], b[29]
    if offset:
        a0, a1, a2 = attach[0], attach[1], attach[2]
        W0, W1, W2 = b[21], b[22], b[23]
        c0, c1, c2 = W1 * a2 - W2 * a1, W2 * a0 - W0 * a2, W0 * a1 - W1 * a0
        xA0 += dot3(b[13], b[12], b[14], a1, a0, a2)
        xA1 += dot3(b[16], b[15], b[17], a1, a0, a2)
        xA2 += dot3(b[19], b[18], b[20], a1, a0, a2)
        vA0 += dot3(b[13], b[12], b[14], c1, c0, c2)
        vA1 += dot3(b[16], b[15], b[17], c1, c0, c2)
        vA2 += dot3(b[19], b[18], b[20], c1, c0, c2)
    r0, r1, r2 = b[0] - xA0, b[1] - xA1, b[2] - xA2
    dist = math.sqrt(dot3(r0, r1, r2, r0, r1, r2))
    p0, p1, p2 = r0 / dist, r1 / dist, r2 / dist
    w0, w1, w2 = b[3] - vA0, b[4] - vA1, b[5] - vA2
    wp = dot3(w0, w1, w2, p0, p1, p2)
    b[6], b[7], b[8] = p0, p1, p2
    b[9], b[10], b[11] = (w0 - wp * p0) / dist, (w1 - wp * p1) / dist, (w2 - wp * p2) / dist
    b[_TENSION] = sens[tension]
    b[_LENGTH] = dist


# Layout of a recorded period's readout rows (Simulator.step_period): per intermediate state,
# its time, the ideal gyro and specific force (Simulator.imu), the quadrotor's x_Q, v_Q and R
# (row-major; Simulator.pose_into) and the payload's x_L.
READ_T, READ_GYRO, READ_ACC, READ_XQ, READ_VQ, READ_R, READ_XL, READ_SIZE = (
    0, 1, 4, 7, 10, 13, 22, 25,
)  # fmt: skip

# How period_kernel ended: all steps, a step with a contact, one with a MuJoCo warning, or a
# non-finite rate-loop command (before its step).
PERIOD_DONE, PERIOD_CONTACT, PERIOD_WARNING, PERIOD_NONFINITE = 0, 1, 2, 3


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _sensor_readouts(o, sens, ag, aa, ax):
    """A readout row's gyro, specific force and R from the sensors (addresses ag, aa, ax)."""
    for k in range(3):
        o[READ_GYRO + k] = sens[ag + k]
        o[READ_ACC + k] = sens[aa + k]
        for j in range(3):  # R[k, j] is the k-th entry of the j-th axis
            o[READ_R + 3 * k + j] = sens[ax + 3 * j + k]


@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _pose_readouts(o, t, qpos, qvel, qQ, vQ, qL):
    """A readout row's time, x_Q, v_Q and x_L from the state in ``qpos``, ``qvel``."""
    o[READ_T] = t
    for k in range(3):
        o[READ_XQ + k] = qpos[qQ + k]
        o[READ_VQ + k] = qvel[vQ + k]
        o[READ_XL + k] = qpos[qL + k]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def period_kernel(
    m_addr, d_addr, n, stop_on_contact, C, f, c0, c1, c2, ctrl, lo, hi, qpos, qvel, sens,
    warn, t0, dt, idx, rows, last, forward_first, fin, xmat, motors, sidx, attach, box_lo,
    box_hi, arena, saved, sig,
):  # fmt: skip
    """Up to ``n`` physics steps of the model and data at ``m_addr``, ``d_addr``, in one call.

    The command: ``ctrl`` as it is (a held command, ``C`` None), or the ctbr rate loop
    (:func:`slungenv.control.kernels.rate_loop` on ``C``, collective ``f``, rate command ``c``)
    on the body rate in ``qvel`` before every step, clipped to ``[lo, hi]`` into ``ctrl`` (its
    last unclipped command in ``last[:4]``, whether a limit cut in in ``last[4]``).

    After every step: stop on a MuJoCo warning (``warn``: data.warning's counters) and, with
    ``stop_on_contact``, on a contact (the contact sensor at ``idx[6]``: ``data.ncon > 0``).

    With ``rows`` non-empty (``n - 1`` rows, layout ``READ_*``), row ``j`` gets the readouts of
    the state after step ``j + 1``: time (``t0`` advanced by ``dt`` per step, as MuJoCo does),
    x_Q, v_Q, x_L from ``qpos``, ``qvel`` before the next step, and gyro, specific force and
    R from the sensors the next step computes at its start (that state's). ``idx``: the
    quadrotor's qpos and qvel addresses, the payload's qpos address, the gyro, accelerometer,
    axis and contact sensors' addresses. ``forward_first``: take the rows' sensors from an
    ``mj_forward`` of each state with the command of the step that led to it instead (the rate
    loop without motor lag: there the specific force depends on the command it replaces).
    With ``fin`` non-empty (``STATE_SIZE``), a period that took all its steps ends with an
    ``mj_forward`` and the state read into ``fin`` (:func:`_state_into` with ``xmat``,
    ``motors``, ``sidx``, ``attach``): what :attr:`Simulator.state` would read next, and its
    crash test in ``fin[_END]``: ``END_CONTACT`` for a contact of the end state (the contact
    sensor), else :func:`~slungenv.crash.geometry_crash` (arena ``arena``, obstacle boxes of
    corners ``box_lo``, ``box_hi``); with ``n`` rows, row ``n - 1`` gets that end state's
    readouts, from the same forward (what :meth:`Simulator.imu` and
    :meth:`Simulator.pose_into` would read next).
    With ``saved`` non-empty, the data's state components ``sig`` are saved into it first
    (``mj_getState``: the start a warned recorded period is stepped again from).
    Returns (steps taken, ``PERIOD_*``): the rows of the first ``steps - 1`` states are filled.
    """
    if saved.shape[0] > 0:
        mj_get_state(m_addr, d_addr, saved, sig)
    qQ, vQ, qL, ag, aa, ax, ac = idx[0], idx[1], idx[2], idx[3], idx[4], idx[5], idx[6]
    record = rows.shape[0] > 0
    sat = False
    t = t0
    for i in range(n):
        if record and i > 0 and forward_first:
            mj_forward(m_addr, d_addr)
            _sensor_readouts(rows[i - 1], sens, ag, aa, ax)
        if C is not None:  # None: a held command (compiled without the rate loop)
            u0, u1, u2, u3, s = _rate_loop(
                C, f, c0, c1, c2, qvel[vQ + 3], qvel[vQ + 4], qvel[vQ + 5]
            )
            sat = sat or s
            last[0], last[1], last[2], last[3] = u0, u1, u2, u3
            last[4] = 1.0 if sat else 0.0
            if not (
                math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3)
            ):
                return i, PERIOD_NONFINITE
            # min(max(.)): np.clip's value for finite floats
            ctrl[0], ctrl[1] = min(max(u0, lo), hi), min(max(u1, lo), hi)
            ctrl[2], ctrl[3] = min(max(u2, lo), hi), min(max(u3, lo), hi)
        if record and i > 0:
            _pose_readouts(rows[i - 1], t, qpos, qvel, qQ, vQ, qL)
        mj_step(m_addr, d_addr)
        t += dt
        if record and i > 0 and not forward_first:
            _sensor_readouts(rows[i - 1], sens, ag, aa, ax)
        for k in range(warn.shape[0]):
            if warn[k] != 0:
                return i + 1, PERIOD_WARNING
        if stop_on_contact and sens[ac] > 0.0:
            return i + 1, PERIOD_CONTACT
    if fin.shape[0] > 0:
        mj_forward(m_addr, d_addr)
        _state_into(fin, qpos, qvel, xmat, motors, sens, sidx, attach)
        if sens[ac] > 0.0:
            fin[_END] = END_CONTACT
        else:
            fin[_END] = geometry_crash(fin[0:3], fin[24:27], box_lo, box_hi, arena)
        if rows.shape[0] >= n:  # the end state's row too, from the same forward
            _pose_readouts(rows[n - 1], t, qpos, qvel, qQ, vQ, qL)
            _sensor_readouts(rows[n - 1], sens, ag, aa, ax)
    return n, PERIOD_DONE


PERIOD_ARG = {name: i for i, name in enumerate(inspect.signature(period_kernel.py_func).parameters)}
"""The position of each of :func:`period_kernel`'s arguments in a :class:`PeriodCall`'s ``args``
(read from the kernel's own signature)."""
_A_N, _A_ROWS, _A_FIN = PERIOD_ARG["n"], PERIOD_ARG["rows"], PERIOD_ARG["fin"]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def clip_into(u, lo, hi, out):
    """``out = np.clip(u, lo, hi)`` if every ``u`` is finite (then True); else False, ``out``
    untouched."""
    for i in range(u.shape[0]):
        if not math.isfinite(u[i]):
            return False
    for i in range(u.shape[0]):
        v = u[i] if u[i] >= lo else lo  # np.maximum, then np.minimum (signed zeros included)
        out[i] = v if v <= hi else hi
    return True


class SimulationError(RuntimeError):
    """MuJoCo raised a warning (unstable or invalid simulation); the data must be reset.

    ``readouts``: from :meth:`Simulator.step_period` with ``record=True``, the readout rows of
    the period's states before the step that raised it (else None). ``thrusts``: from a period
    with the rate loop, its last rotor command, before the clip (else None)."""

    readouts: np.ndarray | None = None
    thrusts: np.ndarray | None = None


class Period(NamedTuple):
    """What :meth:`Simulator.step_period` did."""

    steps: int  # physics steps taken
    contact: bool  # the last one ended with a contact (the flight stops there)
    thrusts: np.ndarray  # the last rotor command sent, before the clip to the limits [N]
    saturated: bool  # the rate loop's limits cut in at some step (held commands: False)
    # with record=True: rows READ_* of the states after steps 1 .. steps - 1, then (with
    # read_state=True and all steps taken, state not None) the end state's row
    readouts: np.ndarray | None
    # with read_state=True and all steps taken: the state at the end, its cable length [m] and
    # its crash test (slungenv.crash: END_NONE, END_ARENA, END_CONTACT or an obstacle's index)
    state: SlungState | None = None
    cable_length: float = math.nan
    end: int = END_NONE


class PeriodCall(NamedTuple):
    """The compiled call of one control period (:meth:`Simulator.period_call`, which
    :meth:`Simulator.period_steps` yields): ``period_kernel(*args)``, whose ``(steps, status)``
    goes to :meth:`Simulator.period_end` (through the generator)."""

    sim: Simulator  # whose model and data the call steps
    args: tuple  # period_kernel's arguments, in its order
    ctx: tuple = ()  # what Simulator.period_end needs besides the outcome


def drive(steps: Generator[PeriodCall, Any, Any], result: Sequence[int] | None = None) -> Any:
    """Run a generator of :class:`PeriodCall` (:meth:`Simulator.period_steps`) to its end here,
    each call by :func:`period_kernel`; returns the generator's value. ``result``: a generator
    waiting at a call that was run elsewhere, and that call's ``(steps, status)``."""
    try:
        call = next(steps) if result is None else steps.send(result)
        while True:
            call = steps.send(period_kernel(*call.args))
    except StopIteration as stop:
        return stop.value


class Contact(NamedTuple):
    """One active MuJoCo contact by name: each geom (``geom<id>`` if unnamed) and its body
    (``world`` for the static world), in MuJoCo's order (``geom1``, ``geom2``)."""

    body1: str
    geom1: str
    body2: str
    geom2: str


class Simulator:
    """MuJoCo simulation of the quadrotor with a cable-suspended payload.

    Args:
        params: physical parameters (the model is built from them, :func:`slungenv.model.build_model`).
        timestep: physics timestep [s].
        obstacles: static boxes (:class:`slungenv.model.Box`) added to the world.
        camera_fovy: vertical field of view of the downward camera [deg].

    Attributes:
        params, model, data: the parameters and the MuJoCo model and data.
        dt: physics timestep [s] (``model.opt.timestep``).
    """

    def __init__(
        self,
        params: SystemParams = DEFAULT_PARAMS,
        *,
        timestep: float = DEFAULT_TIMESTEP,
        obstacles: Sequence[Box] = (),
        camera_fovy: float = 140.0,
    ) -> None:
        self.params = params
        self.model = build_model(
            params, timestep=timestep, obstacles=obstacles, camera_fovy=camera_fovy
        )
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        m = self.model
        name2id = mujoco.mj_name2id
        quad = name2id(m, mujoco.mjtObj.mjOBJ_BODY, QUAD_BODY)
        load = name2id(m, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
        jq, jl = m.body_jntadr[quad], m.body_jntadr[load]
        self._qQ, self._qL = int(m.jnt_qposadr[jq]), int(m.jnt_qposadr[jl])
        self._vQ, self._vL = int(m.jnt_dofadr[jq]), int(m.jnt_dofadr[jl])
        self._quad = quad
        self._attach = np.array(m.site_pos[name2id(m, mujoco.mjtObj.mjOBJ_SITE, ATTACH_SITE)])
        gyro = name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, GYRO_SENSOR)
        acc = name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, ACCEL_SENSOR)
        self._gyro = slice(int(m.sensor_adr[gyro]), int(m.sensor_adr[gyro]) + 3)
        self._acc = slice(int(m.sensor_adr[acc]), int(m.sensor_adr[acc]) + 3)
        self._key = name2id(m, mujoco.mjtObj.mjOBJ_KEY, HOVER_KEY)
        # Views of data's arrays, taken once (they never move): the per-step readouts use them.
        d = self.data
        self._qpos, self._qvel, self._xmat, self._ctrl = d.qpos, d.qvel, d.xmat, d.ctrl
        self._motors = d.act if m.na else d.ctrl
        self._gyro_view, self._acc_view = d.sensordata[self._gyro], d.sensordata[self._acc]
        tension = name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, CABLE_TENSION_SENSOR)
        self._state_idx = np.array(
            [
                self._qQ,
                self._qL,
                self._vQ,
                self._vL,
                quad,
                int(m.sensor_adr[tension]),
                int(np.any(self._attach != 0.0)),
            ],
            dtype=np.int64,
        )
        # Readouts for the rest of the package, resolved once (the model never changes).
        # Live read-only view of Omega (body frame) in qvel: the rate loop reads it every step.
        self._omega_view = self.data.qvel[self._vQ + 3 : self._vQ + 6]
        self._omega_view.flags.writeable = False
        id2name = mujoco.mj_id2name
        self._geom_names = [
            id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in range(m.ngeom)
        ]
        self._geom_body_names = [
            id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or "world"
            for g in range(m.ngeom)
        ]
        self._cams = {id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, c): c for c in range(m.ncam)}
        self._tag = name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TAG_INNER_GEOM)
        self._lo, self._hi = params.thrust_min, params.thrust_max
        self._Ainv = allocation_inverse(params)
        self._hover_u = np.full(4, params.hover_thrust / 4.0)
        self._renderers: dict[tuple[int, int, int], mujoco.Renderer] = {}
        self._stale = False  # True when data holds forces/sensors of the previous state
        self._warn_counts = self.data.warning.number  # a view: data lives as long as self
        # A control period in one compiled call (period_kernel): addresses and readout indices.
        self._addr = (address(m), address(d))
        self._int_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self._saved = np.empty(mujoco.mj_stateSize(m, self._int_spec))
        self._int_sig = int(self._int_spec)  # (the kernel's mj_getState takes the int)
        axes = [name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, a) for a in QUAD_AXIS_SENSORS]
        if [int(m.sensor_adr[a]) for a in axes] != [
            int(m.sensor_adr[axes[0]]) + 3 * k for k in range(3)
        ]:
            raise RuntimeError("the quadrotor axis sensors must be consecutive")
        self._period_idx = np.array(
            [
                self._qQ,
                self._vQ,
                self._qL,
                self._gyro.start,
                self._acc.start,
                int(m.sensor_adr[axes[0]]),
                int(m.sensor_adr[name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, CONTACT_SENSOR)]),
            ],
            dtype=np.int64,
        )
        self._sens = d.sensordata
        self._no_rows = np.empty((0, READ_SIZE))
        self._no_state = np.empty(0)
        self._rows: dict[int, np.ndarray] = {}
        self._last = np.zeros(5)
        self._no_act = m.na == 0
        # period_kernel's arguments that never change, around those of each call
        self._args_head = self._addr
        self._args_mid = (
            self._ctrl, self._lo, self._hi, self._qpos, self._qvel, self._sens, self._warn_counts,
        )  # fmt: skip
        self._obstacles = tuple(obstacles)
        self._box_lo, self._box_hi = box_corners(self._obstacles)  # the end state's crash test
        self._args_tail = (
            self._xmat, self._motors, self._state_idx, self._attach, self._box_lo, self._box_hi,
            ARENA_HALF_SIZE,
        )  # fmt: skip
        self.reset()

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        state: SlungState | None = None,
        motor_thrusts: Sequence[float] | np.ndarray | None = None,
    ) -> SlungState:
        """Set the state and return it as read back from MuJoCo.

        Args:
            state: ``None`` for the ``hover`` keyframe. A state with ``x_Q`` and ``v_Q`` ``None``
                is taut: the attachment is put at ``x_L - l p`` moving with ``v_L - l p_dot``.
                With both given, the cable may be slack (the attachment-payload distance must
                not exceed ``l`` by more than ``model.CABLE_STRETCH_TOLERANCE``). The payload
                starts unrotated and not spinning.
            motor_thrusts: actual (filtered) rotor thrusts [N] at the start, each within the
                limits; default ``state.motor_thrusts`` if set, else ``hover_thrust / 4`` each.
                The command starts equal to them. So ``reset(sim.state)`` restores a state.
        """
        m, d, prm = self.model, self.data, self.params
        mujoco.mj_resetDataKeyframe(m, d, self._key)
        if state is not None:
            if not isinstance(state, SlungState):
                raise TypeError(f"state must be a SlungState or None, got {type(state).__name__}")
            if (state.x_Q is None) != (state.v_Q is None):
                raise ValueError("state: give both x_Q and v_Q (possibly slack) or neither (taut)")
            R = state.R
            r_A = R @ self._attach  # attachment offset in the world frame
            w_A = R @ np.cross(state.Omega, self._attach)  # its velocity relative to the COM
            if state.x_Q is None:
                p_dot = state.p_dot - (state.p_dot @ state.p) * state.p
                x_Q = state.x_L - prm.l * state.p - r_A
                v_Q = state.v_L - prm.l * p_dot - w_A
            else:
                x_Q, v_Q = state.x_Q, state.v_Q
                dist = float(np.linalg.norm(state.x_L - (x_Q + r_A)))
                # A state read back may carry the constraint's small stretch; more is an error.
                if dist > prm.l + CABLE_STRETCH_TOLERANCE:
                    raise ValueError(
                        f"state: attachment-payload distance {dist:.9g} m exceeds "
                        f"the cable length {prm.l!r} m (+ {CABLE_STRETCH_TOLERANCE} m)"
                    )
            qQ, qL, vQ, vL = self._qQ, self._qL, self._vQ, self._vL
            d.qpos[qQ : qQ + 3] = x_Q
            d.qpos[qQ + 3 : qQ + 7] = rotmat_to_quat(R)
            d.qpos[qL : qL + 3] = state.x_L
            d.qpos[qL + 3 : qL + 7] = (1.0, 0.0, 0.0, 0.0)
            d.qvel[vQ : vQ + 3] = v_Q
            d.qvel[vQ + 3 : vQ + 6] = state.Omega  # free joint: angular velocity in the body frame
            d.qvel[vL : vL + 3] = state.v_L
            d.qvel[vL + 3 : vL + 6] = 0.0
            d.time = float(state.t)
        if motor_thrusts is None and state is not None:
            motor_thrusts = state.motor_thrusts
        if motor_thrusts is None:
            u = self._hover_u
        else:
            u = self._thrusts(motor_thrusts)
            if not np.isfinite(u).all():
                raise ValueError(f"thrusts must be finite, got {u.tolist()}")
            if np.any(u < self._lo) or np.any(u > self._hi):
                raise ValueError(
                    f"motor_thrusts must lie in [{self._lo}, {self._hi}] N, got {u.tolist()}"
                )
        d.ctrl[:] = u
        if m.na:
            d.act[:] = u
        mujoco.mj_forward(m, d)
        self._stale = False
        self._check_warnings()
        return self.state

    # ------------------------------------------------------------------ stepping
    @staticmethod
    def _thrusts(thrusts: Sequence[float] | np.ndarray) -> np.ndarray:
        """``thrusts`` as a contiguous float64 array of shape (4,); finiteness is the caller's
        check (step_motors' compiled clip, reset's range check)."""
        try:
            u = np.ascontiguousarray(thrusts, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"thrusts must be 4 numbers, got {thrusts!r}") from exc
        if u.shape != (4,):
            raise ValueError(f"thrusts must have shape (4,), got shape {u.shape}: {thrusts!r}")
        return u

    @staticmethod
    def _check_nsteps(nsteps: int) -> int:
        if isinstance(nsteps, bool) or not isinstance(nsteps, (int, np.integer)) or nsteps < 1:
            raise ValueError(f"nsteps must be an integer >= 1, got {nsteps!r}")
        return int(nsteps)

    def step_motors(
        self,
        thrusts: Sequence[float] | np.ndarray,
        nsteps: int = 1,
        *,
        stop_on_contact: bool = False,
        after_step: Callable[[Simulator], None] | None = None,
    ) -> int:
        """Command rotor thrusts [N] (clipped to the limits) and hold them for ``nsteps`` steps.

        With ``motor_tau > 0`` the actual thrusts follow the command through the first-order lag.
        With ``stop_on_contact`` the steps stop after the first one that ends with a contact
        (``data.ncon > 0``), the same trajectory as single steps checked one by one.
        ``after_step(sim)`` is called after every step that ends without a contact (with
        ``stop_on_contact``) or warning (a state source's per-step sensing). Returns the number
        of steps taken. Raises ValueError for a wrong shape or non-finite value,
        SimulationError on a MuJoCo warning (after the step that raised it).
        """
        u = self._thrusts(thrusts)
        n = self._check_nsteps(nsteps)
        if not clip_into(u, self._lo, self._hi, self._ctrl):
            raise ValueError(f"thrusts must be finite, got {u.tolist()}")
        if not stop_on_contact and after_step is None:  # nothing to look at between steps
            mujoco.mj_step(self.model, self.data, n)
            self._stale = True
            if np.count_nonzero(self._warn_counts):
                self._check_warnings()
            return n
        steps, status = self._per_step(n, None, 0.0, 0.0, 0.0, 0.0, stop_on_contact, after_step)
        if status == PERIOD_WARNING:
            self._check_warnings()
        return steps

    def step_period(
        self,
        nsteps: int,
        thrusts: Sequence[float] | np.ndarray | None = None,
        *,
        rates: tuple[float, Sequence[float] | np.ndarray, object] | None = None,
        record: bool = False,
        after_step: Callable[[Simulator], None] | None = None,
        read_state: bool = False,
    ) -> Period:
        """One control period of up to ``nsteps`` physics steps, in one compiled call
        (:func:`period_kernel`); it stops after the first step that ends with a contact.

        The command: ``thrusts`` [N] held (clipped to the limits, as :meth:`step_motors`), or
        ``rates = (f, Omega_c, rate_loop)``: the ctbr rate loop (``rate_loop.state``, the
        :class:`~slungenv.envs.actions.RateLoop`'s array, updated in place) turns the
        collective ``f`` [N] and body-rate command ``Omega_c`` [rad/s] into rotor commands on the
        true body rate before every step.

        ``record``: also return the readouts of the intermediate states (:class:`Period`
        ``readouts``, layout ``READ_*``: what :meth:`imu`, :meth:`pose_into`, :attr:`state` and
        :attr:`time` would read after each of steps ``1 .. steps - 1``, from each next step's
        own sensors, without an ``mj_forward``; a buffer of this simulator, overwritten by the
        next call). ``after_step(sim)`` instead: called after every step that ends without a
        contact or warning, with the data at that step (one compiled call per step).
        ``read_state``: a period that takes all its steps also returns the state at its end
        (:class:`Period` ``state``, what :attr:`state` reads; the data synced in the same
        compiled call), its attachment-payload distance (``cable_length``) and its crash test
        (``end``: :mod:`slungenv.crash`'s ``END_*`` or the index of the obstacle the cable
        crosses); with ``record`` its readouts then end with the end state's row (``steps``
        rows in all).

        Raises ValueError for a bad command (a non-finite rotor command of the rate loop: after
        the steps before it), SimulationError on a MuJoCo warning, after the step that raised it
        (with ``record``, its ``readouts`` are the rows of the states before that step).
        """
        return drive(
            self.period_steps(
                nsteps, thrusts, rates=rates, record=record, after_step=after_step,
                read_state=read_state,
            )
        )  # fmt: skip

    def period_steps(
        self,
        nsteps: int,
        thrusts: Sequence[float] | np.ndarray | None = None,
        *,
        rates: tuple[float, Sequence[float] | np.ndarray, object] | None = None,
        record: bool = False,
        after_step: Callable[[Simulator], None] | None = None,
        read_state: bool = False,
    ) -> Generator[PeriodCall, tuple[int, int], Period]:
        """:meth:`step_period` as a generator, for a caller that runs the compiled call itself:
        it yields the period's :class:`PeriodCall` (none with ``after_step``), takes back that
        call's ``(steps, status)`` and returns the :class:`Period`. :func:`drive` runs it
        alone; :func:`slungenv.world.batch.run_periods` runs the calls of many simulators
        together. Without ``after_step`` it is :meth:`period_call`, the call, then
        :meth:`period_end`."""
        call = self.period_call(
            nsteps, thrusts, rates=rates, record=record, after_step=after_step,
            read_state=read_state,
        )  # fmt: skip
        if after_step is None:
            steps, status = yield call
        else:  # one compiled call per step, run here
            _, C, f, c, _, _ = call.ctx
            n, fin = call.args[_A_N], call.args[_A_FIN]
            steps, status = self._per_step(n, C, f, *c, True, after_step, fin)
        return self.period_end(call, steps, status)

    def period_call(
        self,
        nsteps: int,
        thrusts: Sequence[float] | np.ndarray | None = None,
        *,
        rates: tuple[float, Sequence[float] | np.ndarray, object] | None = None,
        record: bool = False,
        after_step: Callable[[Simulator], None] | None = None,
        read_state: bool = False,
    ) -> PeriodCall:
        """The compiled call of a period (arguments of :meth:`step_period`), checked and ready:
        run it (:func:`period_kernel` on its ``args``, or :func:`~slungenv.world.batch.run_periods`),
        then give its ``(steps, status)`` to :meth:`period_end`. (With ``after_step`` the
        call is :meth:`period_steps`'s to run, one step at a time.) The call's arrays, except
        the rate loop's state, the readout rows and the end state's buffer, are this
        simulator's own, bound once at construction (the batch reads their addresses once per
        simulator)."""
        n = self._check_nsteps(nsteps)
        if (thrusts is None) == (rates is None):
            raise ValueError("give either thrusts or rates")
        if record and after_step is not None:
            raise ValueError("record and after_step exclude each other")
        if rates is None:
            u = self._thrusts(thrusts)
            if not clip_into(u, self._lo, self._hi, self._ctrl):
                raise ValueError(f"thrusts must be finite, got {u.tolist()}")
            C, f, c0, c1, c2 = None, 0.0, 0.0, 0.0, 0.0
        else:
            f, Omega_c, rate_loop = rates
            C = getattr(rate_loop, "state", None)
            if not (isinstance(C, np.ndarray) and C.dtype == np.float64 and C.ndim == 1 and C.size):
                raise TypeError(f"rates[2] must be a RateLoop, got {type(rate_loop).__name__}")
            c = np.asarray(Omega_c, dtype=float)
            if c.shape != (3,):
                raise ValueError(f"Omega_c must have shape (3,), got shape {c.shape}")
            f, u = float(f), None
            c0, c1, c2 = float(c[0]), float(c[1]), float(c[2])
        saved = None
        rows = self._no_rows
        if record:  # the start, to step again on a warning (period_end; the kernel saves the
            # data's into _saved first); n rows: the states after steps 1 .. n - 1, and the end
            # state's
            saved = (None if C is None else C.copy(), self._warn_counts.copy())
            rows = self._rows.get(n)
            if rows is None:
                rows = self._rows[n] = np.empty((n, READ_SIZE))
        fin = np.empty(STATE_SIZE) if read_state else self._no_state
        self._stale = True
        args = self._call_args(
            n, C, f, c0, c1, c2, rows, C is not None and self._no_act, fin, record
        )
        return PeriodCall(self, args, (u, C, f, (c0, c1, c2), record, saved))

    def ran_period_call(
        self, nsteps: int, thrusts: np.ndarray, end_state: np.ndarray
    ) -> PeriodCall:
        """The call of a held-command period that already ran, its end state read into
        ``end_state`` (``STATE_SIZE``): a compiled loop that calls :func:`period_kernel`
        itself (:meth:`held_period_args`) hands a period that did not end cleanly to
        :meth:`period_end` with it. Unlike :meth:`period_call` the command is not written
        again (a warning's reset of the data stays as it left it)."""
        n = self._check_nsteps(nsteps)
        u = self._thrusts(thrusts)
        self._stale = True
        args = self._call_args(n, None, 0.0, 0.0, 0.0, 0.0, self._no_rows, False, end_state)
        return PeriodCall(self, args, (u, None, 0.0, (0.0, 0.0, 0.0), False, None))

    def held_period_args(self) -> tuple:
        """This simulator's arguments of :func:`period_kernel` for a held command, in the
        kernel's order without ``n, stop_on_contact, C, f, c0, c1, c2``, ``t0`` and
        ``forward_first, fin``: ``(m_addr, d_addr)``, ``(ctrl, lo, hi, qpos, qvel, sens,
        warn)``, ``(dt, idx, rows, last)`` (no readout rows) and ``(xmat, motors, sidx,
        attach, box_lo, box_hi, arena, saved, sig)`` (no state saved), for a compiled loop
        that calls the kernel itself."""
        return (
            self._args_head + self._args_mid + (self.dt, self._period_idx, self._no_rows, self._last)
            + self._args_tail + (self._no_state, 0)
        )  # fmt: skip

    def _call_args(
        self, n: int, C: np.ndarray | None, f: float, c0: float, c1: float, c2: float,
        rows: np.ndarray, forward_first: bool, fin: np.ndarray, save: bool = False,
    ) -> tuple:  # fmt: skip
        saved = (self._saved, self._int_sig) if save else (self._no_state, 0)
        return (
            self._args_head + (n, True, C, f, c0, c1, c2) + self._args_mid
            + (float(self.data.time), self.dt, self._period_idx, rows, self._last,
               forward_first, fin) + self._args_tail + saved
        )  # fmt: skip

    def period_end(self, call: PeriodCall, steps: int, status: int) -> Period:
        """The :class:`Period` of ``call`` (:meth:`period_call`) that ran with this outcome;
        raises as :meth:`step_period` does."""
        u, C, f, c, record, saved = call.ctx
        a = call.args
        rows, fin = a[_A_ROWS], a[_A_FIN]
        done = status == PERIOD_DONE and fin.shape[0] > 0  # with the end state's row
        if done:
            self._stale = False
        readouts = (rows[:steps] if done else rows[: max(steps - 1, 0)]) if record else None
        if status == PERIOD_WARNING and record:
            # The warned step may have reset the data (a bad qpos), and with it the sensors of
            # the state before it: stepped again from the start with each state's own readouts.
            mujoco.mj_setState(self.model, self.data, self._saved, self._int_spec)
            if C is not None:
                C[:] = saved[0]
            self._warn_counts[:] = saved[1]
            got: list[np.ndarray] = []
            steps, status = self._per_step(
                a[_A_N], C, f, *c, True, lambda s: got.append(s._readout()), fin
            )
            readouts = np.array(got).reshape(-1, READ_SIZE)
            # no end row: a warned period is not done (the retry stops at the warning)
        if status == PERIOD_NONFINITE:
            raise ValueError(f"thrusts must be finite, got {self._last[:4].tolist()}")
        if status == PERIOD_WARNING:
            try:
                self._check_warnings()
            except SimulationError as exc:
                exc.readouts = readouts
                exc.thrusts = None if C is None else self._last[:4].copy()
                raise
        sent = u if C is None else self._last[:4].copy()
        sat = C is not None and bool(self._last[4])
        if fin.shape[0] > 0 and status == PERIOD_DONE:
            st = self._state_of(fin)
            return Period(
                steps, False, sent, sat, readouts, st, float(fin[_LENGTH]), int(fin[_END])
            )
        return Period(steps, status == PERIOD_CONTACT, sent, sat, readouts)

    def _per_step(
        self,
        n: int,
        C: np.ndarray | None,
        f: float,
        c0: float,
        c1: float,
        c2: float,
        stop_on_contact: bool,
        after_step: Callable[[Simulator], None] | None,
        fin: np.ndarray | None = None,
    ) -> tuple[int, int]:
        """:func:`period_kernel` on this data, run here: ``n`` steps in one call without
        ``after_step``, else one call per step with ``after_step`` between (the rate loop's
        saturation then summed over the calls; the state read into a non-empty ``fin`` by the
        last, before its ``after_step``). Returns ``(steps, status)``."""
        fin = self._no_state if fin is None else fin
        head, mid, tail = self._args_head, self._args_mid, self._args_tail + (self._no_state, 0)
        idx, rows, last = self._period_idx, self._no_rows, self._last
        if after_step is None:
            self._stale = True
            steps, status = period_kernel(
                *head, n, stop_on_contact, C, f, c0, c1, c2, *mid,
                float(self.data.time), self.dt, idx, rows, last, False, fin, *tail,
            )  # fmt: skip
            if status == PERIOD_DONE and fin.shape[0]:
                self._stale = False
            return steps, status
        steps, status, sat = 0, PERIOD_DONE, 0.0
        for i in range(n):
            self._stale = True
            fin_i = fin if i == n - 1 else self._no_state
            k, status = period_kernel(
                *head, 1, stop_on_contact, C, f, c0, c1, c2, *mid,
                float(self.data.time), self.dt, idx, rows, last, False, fin_i, *tail,
            )  # fmt: skip
            steps += k
            sat = max(sat, last[4])
            if status != PERIOD_DONE:
                break
            if fin_i.shape[0]:
                self._stale = False
            after_step(self)
        last[4] = sat
        return steps, status

    def step_wrench(self, f: float, M: Sequence[float] | np.ndarray, nsteps: int = 1) -> np.ndarray:
        """Command a collective thrust ``f`` [N] and body moment ``M`` [N m] for ``nsteps`` steps.

        The rotor thrusts come from :func:`slungenv.control.allocation.allocate` (saturation
        policy in its module docstring); they are returned.
        """
        M = np.asarray(M, dtype=float)
        if M.shape != (3,):
            raise ValueError(f"M must have shape (3,), got shape {M.shape}: {M!r}")
        try:
            f = float(f)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"f must be a number, got {f!r}") from exc
        if not (math.isfinite(f) and np.isfinite(M).all()):
            raise ValueError(f"f and M must be finite, got f={f!r}, M={M.tolist()}")
        u = allocate(self.params, f, M, self._Ainv)
        self.step_motors(u, nsteps)
        return u

    def _check_warnings(self) -> None:
        counts = self.data.warning.number
        if counts.any():
            hit = [
                f"{_WARNING_NAMES[i]} (x{int(c)}, info {int(self.data.warning[i].lastinfo)})"
                for i, c in enumerate(counts)
                if c
            ]
            raise SimulationError(
                f"MuJoCo warning at t={self.data.time:.6f} s: {', '.join(hit)}; "
                "the simulation is invalid, call reset()"
            )

    def _sync(self) -> None:
        if self._stale:
            mujoco.mj_forward(self.model, self.data)
            self._stale = False

    # ------------------------------------------------------------------ readouts
    @property
    def obstacles(self) -> tuple[Box, ...]:
        """The obstacle boxes the model was built with (its period's crash test tests them)."""
        return self._obstacles

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    @property
    def tension(self) -> float:
        """Cable tension [N]: the tendon-limit constraint force (its sensor); 0 when slack."""
        self._sync()
        return float(self._sens[self._state_idx[5]])

    @property
    def motor_thrusts(self) -> np.ndarray:
        """Actual rotor thrusts [N] (the filtered motor states; the clipped command without lag)."""
        return self._motors.copy()

    @property
    def state(self) -> SlungState:
        """The current state (a fresh object; see the module docstring for the cable geometry)."""
        return self._state_of(self._read())

    def _read(self) -> np.ndarray:
        """The synced data's state buffer (:func:`_state_into`), fresh."""
        self._sync()
        b = np.empty(STATE_SIZE)
        _state_into(
            b, self._qpos, self._qvel, self._xmat, self._motors, self._sens, self._state_idx,
            self._attach,
        )  # fmt: skip
        return b

    def state_buffer(self) -> np.ndarray:
        """The current state as a fresh buffer of ``STATE_SIZE`` floats, the layout the period
        kernel's end state has (:func:`period_kernel` ``fin``); :meth:`state_of` reads it."""
        return self._read()

    def state_of(self, b: np.ndarray, t: float) -> SlungState:
        """The :class:`SlungState` at time ``t`` of a state buffer (:meth:`state_buffer`, a
        period's end state): its fields are views of ``b``."""
        return self._state_of(b, t)

    def _state_of(self, b: np.ndarray, t: float | None = None) -> SlungState:
        """The :class:`SlungState` of a buffer filled by :func:`_state_into` (views of it), at
        ``t`` (default: the data's time)."""
        T = float(b[_TENSION])
        s = object.__new__(SlungState)  # fields are valid by construction: skip re-validation
        s.__dict__.update(
            x_L=b[_X_L],
            v_L=b[_V_L],
            p=b[_P],
            p_dot=b[_P_DOT],
            R=b[_R].reshape(3, 3),
            Omega=b[_OMEGA],
            x_Q=b[_X_Q],
            v_Q=b[_V_Q],
            tension=T,
            taut=T > 0.0,
            t=float(self.data.time) if t is None else t,
            motor_thrusts=b[_MOTORS],
        )
        return s

    @property
    def cable_length_now(self) -> float:
        """Distance between the attachment point and the payload centre [m] (<= l up to the stretch)."""
        return float(self._read()[_LENGTH])

    @property
    def omega_view(self) -> np.ndarray:
        """Body angular velocity ``Omega`` [rad/s], body frame, as a live read-only view into
        ``data.qvel``: every step updates it in place (copy to keep a value). The same values as
        ``state.Omega`` without building a state, for loops that read it at every physics step."""
        return self._omega_view

    @property
    def n_contacts(self) -> int:
        """Number of active MuJoCo contacts (``data.ncon``) after the last step or reset."""
        return self.data.ncon

    def contacts(self) -> list[Contact]:
        """The active contacts by name (:class:`Contact`), in MuJoCo's order; empty if none."""
        d = self.data
        geom, body = self._geom_names, self._geom_body_names
        out = []
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            out.append(Contact(body[g1], geom[g1], body[g2], geom[g2]))
        return out

    def camera_fovy(self, camera: str = DOWNWARD_CAMERA) -> float:
        """Vertical field of view [deg] of a named model camera (the downward one by default:
        the ``camera_fovy`` given to the constructor). Raises ValueError for an unknown name."""
        cam = self._cams.get(camera) if isinstance(camera, str) else None
        if cam is None:
            raise ValueError(f"unknown camera {camera!r}")
        return float(self.model.cam_fovy[cam])

    @property
    def tag_height(self) -> float:
        """Height of the tag's white top face above the payload centre [m] in the model
        (``payload_radius + TAG_THICKNESS`` to rounding)."""
        m, g = self.model, self._tag
        return float(m.geom_pos[g][2] + m.geom_size[g][1])

    def imu(self) -> tuple[np.ndarray, np.ndarray]:
        """Ideal IMU at the ``imu`` site, body axes: (gyro [rad/s], accelerometer [m/s^2]).

        The accelerometer measures the specific force ``R^T (a - g)``: ``+g e3`` at rest.
        """
        self._sync()
        return self._gyro_view.copy(), self._acc_view.copy()

    def imu_into(self, out: np.ndarray) -> None:
        """:meth:`imu` written into ``out`` (6 floats: gyro, accelerometer), for a loop that
        buffers readings."""
        self._sync()
        out[0:3] = self._gyro_view
        out[3:6] = self._acc_view

    def _readout(self) -> np.ndarray:
        """The current state's readout row (``READ_*``) through :meth:`imu` and
        :meth:`pose_into`: what a recorded period's row holds for its states."""
        row = np.empty(READ_SIZE)
        row[READ_T] = self.time
        self.imu_into(row[READ_GYRO:READ_XQ])
        self.pose_into(row[READ_XQ:READ_XL])
        row[READ_XL:READ_SIZE] = self._qpos[self._qL : self._qL + 3]
        return row

    def pose_into(self, out: np.ndarray) -> None:
        """The quadrotor's true ``x_Q``, ``v_Q`` and ``R`` (row-major) of :attr:`state` written
        into ``out`` (15 floats), without building the state."""
        self._sync()
        qQ, vQ = self._qQ, self._vQ
        out[0:3] = self._qpos[qQ : qQ + 3]
        out[3:6] = self._qvel[vQ : vQ + 3]
        out[6:15] = self._xmat[self._quad]

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        camera: str = TRACK_CAMERA,
        width: int = 640,
        height: int = 480,
        *,
        show_cable: bool | None = None,
        shadows: bool = True,
        samples: int | None = None,
    ) -> np.ndarray:
        """RGB image (height, width, 3) uint8 from a named camera.

        Needs an OpenGL backend; on a headless machine set ``MUJOCO_GL=egl`` (or ``osmesa``)
        before ``mujoco`` is imported. One renderer per image size and sample count is cached
        until :meth:`close`.

        Args:
            camera: ``"track"`` (videos) or ``"downward"`` (the onboard camera), or any model camera.
            show_cable: draw the cable. Default: yes, except for ``"downward"``: the detector's
                view is idealised to the tag (with a camera offset from the attachment the cable
                would cross the tag's centre, where it pierces the tag to reach the payload).
            shadows: draw shadows and reflections. Without them a frame costs far less on a
                software OpenGL (llvmpipe: about 5 ms instead of 90 ms at 64 x 64, 50 instead of
                240 ms at 752 x 480, dominated by the 4096 px shadow map).
            samples: multisample anti-aliasing samples per pixel of the offscreen buffer (0:
                one sample at each pixel centre); default the model's ``offsamples`` (4).
                Without it a 752 x 480 frame costs about half on llvmpipe.
        """
        if samples is not None and (
            isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 0
        ):
            raise ValueError(f"samples must be an integer >= 0, got {samples!r}")
        if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"unknown camera {camera!r}")
        vis = self.model.vis.global_
        if not (0 < width <= vis.offwidth and 0 < height <= vis.offheight):
            raise ValueError(
                f"image size {width}x{height} must be within 1..{vis.offwidth} x 1..{vis.offheight}"
            )
        self._sync()
        quality = self.model.vis.quality
        n = int(quality.offsamples if samples is None else samples)
        key = (int(width), int(height), n)
        renderer = self._renderers.get(key)
        if renderer is None:  # the offscreen buffer takes its samples from the model at creation
            default, quality.offsamples = quality.offsamples, n
            try:
                renderer = mujoco.Renderer(self.model, height=key[1], width=key[0])
            finally:
                quality.offsamples = default
            self._renderers[key] = renderer
        if show_cable is None:
            show_cable = camera != DOWNWARD_CAMERA
        opt = mujoco.MjvOption()
        opt.tendongroup[CABLE_TENDON_GROUP] = int(show_cable)
        renderer.update_scene(self.data, camera=camera, scene_option=opt)
        flags = renderer.scene.flags  # persist in the cached renderer's scene: set every time
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(shadows)
        return renderer.render()

    def close(self) -> None:
        """Release the renderers (OpenGL contexts). The simulator can still step."""
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __getstate__(self) -> None:
        # The compiled period steps the data through its C address and the readouts read
        # views of its arrays: a copy would still point at this simulator's data.
        raise TypeError(
            "a Simulator cannot be copied or pickled (its kernels hold its MuJoCo data's "
            "address); build a new one with the same parameters"
        )

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = [
    "PERIOD_ARG",
    "STATE_LAYOUT",
    "STATE_SIZE",
    "Contact",
    "Period",
    "SimulationError",
    "Simulator",
    "clip_into",
    "period_kernel",
]
