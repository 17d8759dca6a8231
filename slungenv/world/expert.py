"""The expert on ground truth in compiled chunks: :func:`slungenv.flight.fly`'s loop (the state,
the payload cascade, the control period) for the case where every piece of it is compiled.

With the :class:`~slungenv.world.sources.TruthSource` (no identifier) and the
:class:`~slungenv.control.PayloadController`, a tick is: the true state packed for the controller
(:func:`~slungenv.control.kernels.pack_state_into`), the cascade
(:func:`~slungenv.control.kernels.payload_compute` on the tick's reference row,
:meth:`ReferenceGrid.table <slungenv.world.core.ReferenceGrid.table>`), and the period with the
thrusts held (:func:`~slungenv.sim.period_kernel`, its end state written into the flight's
state rows, with its crash test). :func:`expert_ticks` runs ticks in one call until a chunk
ends or a tick does not end cleanly (a contact, a warning, a crash of the end state, a
controller or thrust error). :class:`ExpertFlight` then books the clean ticks into the
:class:`~slungenv.world.core.World` (its log and state) and finishes the stopping tick with the
world's own code (:meth:`World.finish_period <slungenv.world.core.World.finish_period>`), so the
flight is the Python loop's bit for bit (``tests/test_world.py``): the same kernels on the same
numbers in the same order; only the Python between them is gone.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from slungenv.control import kernels as K
from slungenv.control.attitude import output_record, raise_status
from slungenv.control.payload import PayloadController
from slungenv.control.quadrotor import check_dt
from slungenv.crash import END_NONE
from slungenv.sim import PERIOD_DONE, STATE_LAYOUT, STATE_SIZE, clip_into, period_kernel
from slungenv.world.sources import TruthSource

# the state buffer's fields (slungenv.sim.STATE_LAYOUT), as compile-time offsets
_XL, _VL, _PP, _PD = (STATE_LAYOUT[k].start for k in ("x_L", "v_L", "p", "p_dot"))
_RR, _OM, _XQ, _VQ = (STATE_LAYOUT[k].start for k in ("R", "Omega", "x_Q", "v_Q"))
_MO, _TE, _LE, _EN = (
    STATE_LAYOUT[k].start for k in ("motor_thrusts", "tension", "cable_length", "end")
)

# How expert_ticks stopped: the chunk's ticks all clean; a tick's period not clean (finish it
# with the world's code); the controller's status; a non-finite rotor command
STOP_NONE, STOP_PERIOD, STOP_COMPUTE, STOP_THRUSTS = 0, 1, 2, 3


@numba.njit(cache=True, no_cfunc_wrapper=True)
def expert_ticks(
    states, times, outs, table, P, G, mem, dt_ctrl, k0, k1, S, m_addr, d_addr, nsub, ctrl, lo,
    hi, qpos, qvel, sens, warn, dt, idx, rows, last, xmat, motors, sidx, attach, box_lo, box_hi,
    arena, saved, sig,
):  # fmt: skip
    """Ticks ``k0 .. k1 - 1`` of the expert on truth: tick ``k`` reads the state row ``k`` (at
    ``times[k]``), writes the controller's output row ``outs[k]`` and the end state's row
    ``k + 1`` and time. Returns ``(k, a, b, stop)``: ``STOP_NONE`` with ``k = k1``; else the
    tick ``k`` that stopped and, for ``STOP_PERIOD``, its period's ``(steps, status)``
    (``a, b``), for ``STOP_COMPUTE`` the controller's status (``a``). The rest of the arguments
    are the period kernel's (its data arrays and the simulator's index arrays)."""
    t = times[k0]
    for k in range(k0, k1):
        b = states[k]
        K.pack_state_into(
            S, b[_XL : _XL + 3], b[_VL : _VL + 3], b[_PP : _PP + 3], b[_PD : _PD + 3],
            b[_RR : _RR + 9].reshape((3, 3)), b[_OM : _OM + 3], b[_XQ : _XQ + 3],
            b[_VQ : _VQ + 3], b[_TE], b[_MO : _MO + 4],
        )  # fmt: skip
        status = K.payload_compute(S, table[k], P, G, mem, dt_ctrl, outs[k])
        if status != 0:
            return k, status, 0, STOP_COMPUTE
        if not clip_into(outs[k, K.O_U : K.O_U + 4], lo, hi, ctrl):
            return k, 0, 0, STOP_THRUSTS
        steps, status = period_kernel(
            m_addr, d_addr, nsub, True, None, 0.0, 0.0, 0.0, 0.0, ctrl, lo, hi, qpos, qvel, sens,
            warn, t, dt, idx, rows, last, False, states[k + 1], xmat, motors, sidx, attach,
            box_lo, box_hi, arena, saved, sig,
        )  # fmt: skip
        for _ in range(steps):  # MuJoCo's time, step by step
            t += dt
        times[k + 1] = t
        if status != PERIOD_DONE or states[k + 1, _EN] != END_NONE:
            return k, steps, status, STOP_PERIOD
    return k1, 0, 0, STOP_NONE


class ExpertFlight:
    """:func:`expert_ticks` for a world (reset, at tick 0) and its payload controller; build it
    with :meth:`of`, which says whether the flight can run this way."""

    def __init__(self, world: Any, ctrl: PayloadController, table: np.ndarray, dt: float) -> None:
        self.world, self.ctrl, self.table, self.dt = world, ctrl, table, float(dt)

    @classmethod
    def of(cls, world: Any, ctrl: Any, dt: float) -> ExpertFlight | None:
        """The compiled flight of ``ctrl`` in ``world``, or None when a piece of the loop is not
        compiled: another controller (also the adaptive one) or source (or one that feeds an
        identifier), a plan without a packed reference table."""
        src = world.source
        if type(ctrl) is not PayloadController or type(src) is not TruthSource:
            return None
        if src.identifier is not None or world.ticks != 0:
            return None
        check_dt(dt)
        table = world.ref.table()
        if table is None:
            return None
        return cls(world, ctrl, table, dt)

    def run(self, n: int, progress: Any = None, chunk: int = 250) -> None:
        """Fly ticks ``0 .. n - 1`` (or until the flight ends), ``chunk`` ticks per call;
        ``progress.update(k)`` after each."""
        world, sim = self.world, self.world.sim
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        if n > min(world.n_ticks, len(self.table)):
            raise ValueError(f"n = {n} ticks: the world and its reference have {world.n_ticks}")
        if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
            raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
        log = world.log
        m_addr, d_addr, *arrays = sim.held_period_args()
        P, G, mem = self.ctrl.kernel_arrays()
        states = np.empty((n + 1, STATE_SIZE))
        times = np.empty(n + 1)
        outs = np.empty((n, K.O_SIZE))
        states[0] = sim.state_buffer()
        times[0] = world.truth.t
        S = np.empty(K.S_SIZE)
        k = 0
        while k < n:
            k1 = min(n, k + int(chunk))
            end, x, y, stop = expert_ticks(
                states, times, outs, self.table, P, G, mem, self.dt, k, k1, S, m_addr, d_addr,
                world.n_substeps, *arrays,
            )  # fmt: skip
            for j in range(k, end):  # the clean ticks, as fly's loop books them
                world.estimate(None)
                o = outs[j]
                log.command(j, o[K.O_U : K.O_U + 4], float(o[K.O_F]), o[K.O_M : K.O_M + 3],
                            bool(o[K.O_SAT]), 1 if o[K.O_MODE] else 0)  # fmt: skip
                world.book_period(sim.state_of(states[j + 1], float(times[j + 1])),
                                  float(states[j + 1, _LE]))  # fmt: skip
            if progress is not None:
                progress.update(end - k)
            if stop == STOP_NONE:
                k = end
                continue
            # tick `end` stopped: finished with the world's own code
            world.estimate(None)
            if stop == STOP_COMPUTE:
                raise_status(x, world.truth, outs[end])
            o = outs[end]
            out = output_record(o, "payload" if o[K.O_MODE] else "quad")
            log.command(end, out.thrusts, out.f, out.M, out.saturated, 1 if o[K.O_MODE] else 0)
            if stop == STOP_THRUSTS:  # the period's own error, before any step
                sim.period_call(world.n_substeps, out.thrusts, read_state=True)
            call = sim.ran_period_call(world.n_substeps, out.thrusts, states[end + 1])
            world.finish_period(call, x, y, out.thrusts)
            if progress is not None:
                progress.update(1)
            return


__all__ = ["ExpertFlight", "expert_ticks"]
