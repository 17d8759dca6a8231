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

Speed: the sensing loop reads the state, the IMU and the tension up to every physics step, so
the readouts go through views of the MuJoCo arrays taken once at construction (``data``'s arrays
never move) and :attr:`Simulator.state` is assembled by one compiled kernel (numba, no fastmath,
sums in a fixed left-to-right order) into a fresh buffer: a returned state never shares memory
with ``data`` or with another state.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import mujoco
import numba
import numpy as np
from mujoco import rollout as mj_rollout

from slungenv.control.allocation import allocate, allocation_inverse
from slungenv.fma import dot3
from slungenv.geometry import quat_to_rotmat, rotmat_to_quat
from slungenv.model import (
    ACCEL_SENSOR,
    ATTACH_SITE,
    CABLE_STRETCH_TOLERANCE,
    CABLE_TENDON,
    CABLE_TENDON_GROUP,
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

_LIMIT_TENDON = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON)
_WARNING_NAMES = [
    w.name
    for w in sorted(mujoco.mjtWarning.__members__.values(), key=int)
    if w.name != "mjNWARNING"
]


# Layout of the buffer _state_kernel fills (one fresh buffer per state; the fields are views).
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


@numba.njit(cache=True)
def _limit_force(efc_type, efc_id, efc_force, limit_type, tendon):
    """Force of the first constraint row of type ``limit_type`` on ``tendon``; 0 if none."""
    for i in range(efc_type.shape[0]):
        if efc_type[i] == limit_type and efc_id[i] == tendon:
            return efc_force[i]
    return 0.0


@numba.njit(cache=True)
def _state_kernel(qpos, qvel, xmat, motors, efc_type, efc_id, efc_force, idx, attach):
    """The fields of :attr:`Simulator.state` in one fresh buffer (layout ``_X_L`` ...) and the
    tension. ``idx``: qpos/qvel addresses of the quadrotor and the payload, the quadrotor body,
    the cable tendon, the tendon-limit constraint type, whether ``attach`` is nonzero."""
    qQ, qL, vQ, vL, quad, tendon, limit_type, offset = (
        idx[0],
        idx[1],
        idx[2],
        idx[3],
        idx[4],
        idx[5],
        idx[6],
        idx[7],
    )
    b = np.empty(34)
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
    return b, _limit_force(efc_type, efc_id, efc_force, limit_type, tendon)


# Layout of a recorded period's readout rows (Simulator.rollout_motors): per intermediate state,
# its time, the ideal gyro and specific force (Simulator.imu), the quadrotor's x_Q, v_Q and R
# (row-major; Simulator.pose_into) and the payload's x_L.
READ_T, READ_GYRO, READ_ACC, READ_XQ, READ_VQ, READ_R, READ_XL, READ_SIZE = (
    0, 1, 4, 7, 10, 13, 22, 25,
)  # fmt: skip


_ROLLOUT: list[mj_rollout.Rollout] = []


def _rollout() -> mj_rollout.Rollout:
    """The process's rollout runner (no thread pool: it steps on the calling thread); one for
    all simulators, so a Simulator holds nothing that cannot be copied."""
    if not _ROLLOUT:
        _ROLLOUT.append(mj_rollout.Rollout(nthread=0))
    return _ROLLOUT[0]


@numba.njit(cache=True)
def _readout_kernel(states, sens, n, idx, out):
    """The readout rows (``READ_*``) of the states after steps ``1 .. n - 1`` of a recorded
    period: ``states[j]`` is the state after step ``j + 1`` and ``sens[j + 1]`` the sensors
    computed at its start, i.e. of that state. ``idx``: the FULLPHYSICS offsets of qpos and
    qvel, the quadrotor's and payload's qpos/qvel addresses, the gyro, accelerometer and axis
    sensors' addresses. Returns the number of steps with a contact (``sens[:, contact]``)."""
    oq, ov, qQ, vQ, qL, ag, aa, ax, ac = (
        idx[0], idx[1], idx[2], idx[3], idx[4], idx[5], idx[6], idx[7], idx[8],
    )  # fmt: skip
    contacts = 0
    for j in range(n):
        if sens[j, ac] > 0.0:
            contacts += 1
    for j in range(n - 1):
        st, se, o = states[j], sens[j + 1], out[j]
        o[READ_T] = st[0]
        for i in range(3):
            o[READ_GYRO + i] = se[ag + i]
            o[READ_ACC + i] = se[aa + i]
            o[READ_XQ + i] = st[oq + qQ + i]
            o[READ_VQ + i] = st[ov + vQ + i]
            o[READ_XL + i] = st[oq + qL + i]
            for k in range(3):  # R[i, k] is the i-th entry of the k-th axis
                o[READ_R + 3 * i + k] = se[ax + 3 * k + i]
    return contacts


@numba.njit(cache=True)
def _clip_into(u, lo, hi, out):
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
    """MuJoCo raised a warning (unstable or invalid simulation); the data must be reset."""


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
        self._tendon = name2id(m, mujoco.mjtObj.mjOBJ_TENDON, CABLE_TENDON)
        self._attach = np.array(m.site_pos[name2id(m, mujoco.mjtObj.mjOBJ_SITE, ATTACH_SITE)])
        self._has_offset = bool(np.any(self._attach != 0.0))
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
        self._state_idx = np.array(
            [
                self._qQ,
                self._qL,
                self._vQ,
                self._vL,
                quad,
                self._tendon,
                _LIMIT_TENDON,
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
        # A recorded period (rollout_motors): one rollout on this data, no thread pool.
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._full_spec = full
        self._int_spec = mujoco.mjtState.mjSTATE_INTEGRATION
        # rollout() sets only the state and ctrl: applied forces, mocap and equality activity
        # would be reset, so a model with mocap bodies or equalities never uses it
        self._rollout_model_ok = m.nmocap == 0 and m.neq == 0
        self._state0 = np.empty((1, mujoco.mj_stateSize(m, full)))
        self._saved = np.empty(mujoco.mj_stateSize(m, self._int_spec))
        axes = [name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, a) for a in QUAD_AXIS_SENSORS]
        if [int(m.sensor_adr[a]) for a in axes] != [
            int(m.sensor_adr[axes[0]]) + 3 * k for k in range(3)
        ]:
            raise RuntimeError("the quadrotor axis sensors must be consecutive")
        self._read_idx = np.array(
            [
                1,  # FULLPHYSICS: time, qpos, qvel, ...
                1 + m.nq,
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
        self._ro_bufs: dict[int, tuple[np.ndarray, ...]] = {}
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
        ``after_step(sim)`` is called after every step that ends without a contact or warning
        (a state source's per-step sensing). Returns the number of steps taken. Raises
        ValueError for a wrong shape or non-finite value, SimulationError on a MuJoCo warning
        (after the step that raised it).
        """
        u = self._thrusts(thrusts)
        n = self._check_nsteps(nsteps)
        if not _clip_into(u, self._lo, self._hi, self._ctrl):
            raise ValueError(f"thrusts must be finite, got {u.tolist()}")
        m, d = self.model, self.data
        warn = self._warn_counts
        if not stop_on_contact and after_step is None:
            mujoco.mj_step(m, d, n)
        else:
            for i in range(n):
                mujoco.mj_step(m, d)
                self._stale = True
                if (stop_on_contact and d.ncon) or np.count_nonzero(warn):
                    n = i + 1
                    break
                if after_step is not None:
                    after_step(self)
        self._stale = True
        if np.count_nonzero(warn):
            self._check_warnings()
        return n

    def rollout_motors(
        self, thrusts: Sequence[float] | np.ndarray, nsteps: int
    ) -> np.ndarray | None:
        """:meth:`step_motors` ``(thrusts, nsteps, stop_on_contact=True)`` as one recorded
        ``mujoco.rollout`` on this data (the same trajectory, bitwise): returns the readouts of
        the intermediate states (``nsteps - 1`` rows, layout ``READ_*``: what :meth:`imu`,
        :meth:`pose_into` and :attr:`state` would read after each of steps ``1 .. nsteps - 1``),
        from each step's own sensors, without an ``mj_forward``. The data ends at the last step
        as after :meth:`step_motors`.

        If a step of the period ends with a contact or a MuJoCo warning, the data is put back
        as it was and None is returned: the caller steps the period with :meth:`step_motors`,
        which stops at that step (or raises) exactly as before. None, without stepping, also
        when forces are applied (``qfrc_applied``, ``xfrc_applied``: a rollout would zero them)
        or the model has mocap bodies or equality constraints. The returned array is this
        simulator's buffer, overwritten by the next call.
        """
        u = self._thrusts(thrusts)
        n = self._check_nsteps(nsteps)
        if not _clip_into(u, self._lo, self._hi, self._ctrl):
            raise ValueError(f"thrusts must be finite, got {u.tolist()}")
        m, d = self.model, self.data
        if not self._rollout_model_ok or d.qfrc_applied.any() or d.xfrc_applied.any():
            return None
        bufs = self._ro_bufs.get(n)
        if bufs is None:
            bufs = (
                np.empty((1, n, m.nu)),
                np.empty((1, n, self._state0.shape[1])),
                np.empty((1, n, m.nsensordata)),
                np.empty((max(n - 1, 0), READ_SIZE)),
            )
            self._ro_bufs[n] = bufs
        ctrl, states, sens, out = bufs
        ctrl[0, :] = self._ctrl
        mujoco.mj_getState(m, d, self._saved, self._int_spec)
        mujoco.mj_getState(m, d, self._state0[0], self._full_spec)
        warned = self._warn_counts.copy()
        _rollout().rollout(
            [m], [d], self._state0, ctrl, skip_checks=True, nstep=n,
            initial_warmstart=d.qacc_warmstart.reshape(1, -1), state=states, sensordata=sens,
        )  # fmt: skip
        self._stale = True
        contacts = _readout_kernel(states[0], sens[0], n, self._read_idx, out)
        if contacts or not np.array_equal(self._warn_counts, warned):
            mujoco.mj_setState(m, d, self._saved, self._int_spec)
            self._warn_counts[:] = warned
            return None
        return out

    def step_floats(self, thrusts: Sequence[float]) -> None:
        """One physics step with rotor commands given as 4 Python floats (clipped to the
        limits): :meth:`step_motors` ``(thrusts)`` without building a numpy array, for loops
        that compute the command at every physics step (the ctbr rate loop). Raises ValueError
        for a non-finite value, SimulationError on a MuJoCo warning."""
        u0, u1, u2, u3 = thrusts
        if not (
            math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2) and math.isfinite(u3)
        ):
            raise ValueError(f"thrusts must be finite, got {list(thrusts)}")
        lo, hi = self._lo, self._hi
        # min(max(.)) is np.clip's value for finite floats: the same ctrl as step_motors.
        self._ctrl[:] = (
            min(max(u0, lo), hi),
            min(max(u1, lo), hi),
            min(max(u2, lo), hi),
            min(max(u3, lo), hi),
        )
        mujoco.mj_step(self.model, self.data)
        self._stale = True
        if np.count_nonzero(self._warn_counts):
            self._check_warnings()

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
    def time(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    @property
    def tension(self) -> float:
        """Cable tension [N] from the tendon-limit constraint force; 0 when slack."""
        self._sync()
        d = self.data
        return float(_limit_force(d.efc_type, d.efc_id, d.efc_force, _LIMIT_TENDON, self._tendon))

    @property
    def motor_thrusts(self) -> np.ndarray:
        """Actual rotor thrusts [N] (the filtered motor states; the clipped command without lag)."""
        return self._motors.copy()

    @property
    def state(self) -> SlungState:
        """The current state (a fresh object; see the module docstring for the cable geometry)."""
        self._sync()
        d = self.data
        b, T = _state_kernel(
            self._qpos,
            self._qvel,
            self._xmat,
            self._motors,
            d.efc_type,
            d.efc_id,
            d.efc_force,
            self._state_idx,
            self._attach,
        )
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
            t=float(d.time),
            motor_thrusts=b[_MOTORS],
        )
        return s

    @property
    def cable_length_now(self) -> float:
        """Distance between the attachment point and the payload centre [m] (<= l up to the stretch)."""
        d = self.data
        qQ, qL = self._qQ, self._qL
        x_A = d.qpos[qQ : qQ + 3]
        if self._has_offset:
            x_A = x_A + quat_to_rotmat(d.qpos[qQ + 3 : qQ + 7]) @ self._attach
        r = d.qpos[qL : qL + 3] - x_A
        return math.sqrt(r @ r)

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

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["Contact", "SimulationError", "Simulator"]
