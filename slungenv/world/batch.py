"""Many worlds' control periods in one compiled call: the physics of the vector env.

A vector env step runs each world's step up to its control period's physics
(:meth:`SlungEnv.step_steps <slungenv.envs.base.SlungEnv.step_steps>` yields a
:class:`~slungenv.sim.PeriodCall`), then :func:`run_periods` runs all those calls at once
(:func:`periods_kernel`: :func:`~slungenv.sim.period_kernel` for each world, outside the GIL;
with a :class:`PhysicsThreads` the worlds are split into contiguous slices, one per thread,
this one included: MuJoCo's ``mj_step`` is thread-safe on separate data), and each world's
step goes on from its own result. A world's period is the single env's kernel on that world's
own arrays, so every trajectory is the single env's bit for bit (tested); what changes is only
that the worlds' physics runs side by side.

Threads, not numba's ``prange``: numba's OpenMP pool spins between parallel regions, which cost
a second core's time for nothing while this thread runs the worlds' Python; these threads block
on a queue between calls.

The kernel gets each world's arrays as addresses and rebuilds them with ``numba.carray``: the
simulator's views of its MuJoCo data never move (:mod:`slungenv.mjc`), and the other arrays of
a call (the rate loop's state, the readout rows, the end state's buffer) live while the call
waits. Shapes travel with the addresses, so worlds may differ in model size.
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba import carray, types
from numba.extending import intrinsic

from slungenv.sim import PERIOD_ARG, READ_SIZE, PeriodCall, Simulator, period_kernel

# Columns of the per-world address table (ptr) ...
(P_M, P_D, P_CTRL, P_QPOS, P_QVEL, P_SENS, P_WARN, P_IDX, P_LAST, P_XMAT, P_MOTORS, P_SIDX,
 P_ATTACH, P_C, P_ROWS, P_FIN, P_BLO, P_BHI, P_SAVED, N_PTR) = range(20)  # fmt: skip
# ... of the float values (val) ...
V_F, V_C0, V_C1, V_C2, V_LO, V_HI, V_T0, V_DT, V_ARENA, N_VAL = range(10)
# ... and of the sizes and flags (dim).
(D_N, D_STOP, D_FORWARD, D_HAS_C, D_NU, D_NQ, D_NV, D_NSENS, D_NWARN, D_NIDX, D_NLAST,
 D_NBODY, D_NMOTORS, D_NSIDX, D_NATTACH, D_NC, D_ROWS, D_FIN, D_NBOX, D_NSAVED, D_SIG,
 N_DIM) = range(22)  # fmt: skip


def _pointer_intrinsic(dtype: types.Type):  # noqa: ANN202 (numba intrinsic)
    @intrinsic
    def as_pointer(typingctx, address):  # noqa: ARG001 (numba's intrinsic signature)
        ptr = types.CPointer(dtype)
        sig = ptr(address)

        def codegen(context, builder, signature, args):  # noqa: ARG001
            return builder.inttoptr(args[0], context.get_value_type(ptr))

        return sig, codegen

    return as_pointer


_f64 = _pointer_intrinsic(types.float64)
_i32 = _pointer_intrinsic(types.int32)
_i64 = _pointer_intrinsic(types.int64)


@intrinsic
def _data_address(typingctx, arr):  # noqa: ARG001 (numba's intrinsic signature)
    sig = types.intp(arr)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.ptrtoint(ary.data, context.get_value_type(types.intp))

    return sig, codegen


@numba.njit(cache=True, no_cfunc_wrapper=True)
def address_of(a):
    """The address of an array's first element (cheaper than ``a.ctypes.data``)."""
    return _data_address(a)


@numba.njit(cache=True, nogil=True, no_cfunc_wrapper=True)
def periods_kernel(ptr, val, dim, out):
    """:func:`~slungenv.sim.period_kernel` for every row of the tables (module docstring), in
    order, without the GIL; ``out[w]``: world ``w``'s ``(steps, status)``."""
    for w in range(ptr.shape[0]):
        p, v, d = ptr[w], val[w], dim[w]
        ctrl = carray(_f64(p[P_CTRL]), d[D_NU])
        qpos = carray(_f64(p[P_QPOS]), d[D_NQ])
        qvel = carray(_f64(p[P_QVEL]), d[D_NV])
        sens = carray(_f64(p[P_SENS]), d[D_NSENS])
        # data.warning[k].number: every other int32 of the warning structs (lastinfo, number)
        warn = carray(_i32(p[P_WARN]), 2 * d[D_NWARN] - 1)[::2]
        idx = carray(_i64(p[P_IDX]), d[D_NIDX])
        last = carray(_f64(p[P_LAST]), d[D_NLAST])
        xmat = carray(_f64(p[P_XMAT]), (d[D_NBODY], 9))
        motors = carray(_f64(p[P_MOTORS]), d[D_NMOTORS])
        sidx = carray(_i64(p[P_SIDX]), d[D_NSIDX])
        attach = carray(_f64(p[P_ATTACH]), d[D_NATTACH])
        rows = carray(_f64(p[P_ROWS]), (d[D_ROWS], READ_SIZE))
        fin = carray(_f64(p[P_FIN]), d[D_FIN])
        box_lo = carray(_f64(p[P_BLO]), (d[D_NBOX], 3))
        box_hi = carray(_f64(p[P_BHI]), (d[D_NBOX], 3))
        saved = carray(_f64(p[P_SAVED]), d[D_NSAVED])
        stop, forward = d[D_STOP] != 0, d[D_FORWARD] != 0
        if d[D_HAS_C] != 0:
            C = carray(_f64(p[P_C]), d[D_NC])
            steps, status = period_kernel(
                p[P_M], p[P_D], d[D_N], stop, C, v[V_F], v[V_C0], v[V_C1], v[V_C2], ctrl,
                v[V_LO], v[V_HI], qpos, qvel, sens, warn, v[V_T0], v[V_DT], idx, rows, last,
                forward, fin, xmat, motors, sidx, attach, box_lo, box_hi, v[V_ARENA], saved,
                d[D_SIG],
            )  # fmt: skip
        else:
            steps, status = period_kernel(
                p[P_M], p[P_D], d[D_N], stop, None, v[V_F], v[V_C0], v[V_C1], v[V_C2], ctrl,
                v[V_LO], v[V_HI], qpos, qvel, sens, warn, v[V_T0], v[V_DT], idx, rows, last,
                forward, fin, xmat, motors, sidx, attach, box_lo, box_hi, v[V_ARENA], saved,
                d[D_SIG],
            )  # fmt: skip
        out[w, 0] = steps
        out[w, 1] = status


# The arrays of a simulator that every call passes: its views of the MuJoCo data and its own
# index and buffer arrays, bound once at its construction (Simulator's contract, tested), so
# their addresses and sizes are read once per simulator.
_STATIC = ((P_CTRL, D_NU, "ctrl"), (P_QPOS, D_NQ, "qpos"), (P_QVEL, D_NV, "qvel"),
           (P_SENS, D_NSENS, "sens"), (P_IDX, D_NIDX, "idx"), (P_LAST, D_NLAST, "last"),
           (P_MOTORS, D_NMOTORS, "motors"), (P_SIDX, D_NSIDX, "sidx"),
           (P_ATTACH, D_NATTACH, "attach"))  # fmt: skip
_A = PERIOD_ARG
# the per-call arguments run_periods reads, and those of the float table (column order V_*)
_C, _ROWS, _FIN, _N, _STOP, _FORWARD, _SAVED, _SIG = (
    _A[k] for k in ("C", "rows", "fin", "n", "stop_on_contact", "forward_first", "saved", "sig")
)
_VALUES = [_A[k] for k in ("f", "c0", "c1", "c2", "lo", "hi", "t0", "dt", "arena")]
_cache: weakref.WeakKeyDictionary[Simulator, tuple[np.ndarray, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)


def static_rows(call: PeriodCall) -> tuple[np.ndarray, np.ndarray]:
    """The address and size rows of ``call``'s fixed arrays (the columns ``P_*``, ``D_*``)."""
    a = call.args
    ptr = np.zeros(N_PTR, dtype=np.int64)
    dim = np.zeros(N_DIM, dtype=np.int64)
    ptr[P_M], ptr[P_D] = a[_A["m_addr"]], a[_A["d_addr"]]
    for col, size, name in _STATIC:
        x = a[_A[name]]
        want = np.int64 if col in (P_IDX, P_SIDX) else np.float64
        if not (isinstance(x, np.ndarray) and x.flags.c_contiguous and x.ndim == 1) or (
            x.dtype != want
        ):
            raise TypeError(f"period argument {name} must be a contiguous {want.__name__} vector")
        ptr[col], dim[size] = address_of(x), x.shape[0]
    warn, xmat = a[_A["warn"]], a[_A["xmat"]]
    if warn.dtype != np.int32 or warn.strides != (8,):
        raise TypeError("the warning counters must be data.warning.number (int32, stride 8)")
    ptr[P_WARN], dim[D_NWARN] = warn.__array_interface__["data"][0], warn.shape[0]
    if (
        not (xmat.flags.c_contiguous and xmat.ndim == 2 and xmat.shape[1] == 9)
        or xmat.dtype != np.float64
    ):
        raise TypeError("xmat must be a contiguous float64 (nbody, 9) array")
    ptr[P_XMAT], dim[D_NBODY] = address_of(xmat), xmat.shape[0]
    lo, hi = a[_A["box_lo"]], a[_A["box_hi"]]
    for x in (lo, hi):
        if not (isinstance(x, np.ndarray) and x.flags.c_contiguous and x.ndim == 2) or (
            x.dtype != np.float64 or x.shape != lo.shape or x.shape[1] != 3
        ):
            raise TypeError("the obstacle corners must be contiguous float64 (n, 3) arrays")
    ptr[P_BLO], ptr[P_BHI], dim[D_NBOX] = address_of(lo), address_of(hi), lo.shape[0]
    return ptr, dim


class PhysicsThreads:
    """``n`` threads for :func:`run_periods`: the calling one and ``n - 1`` workers, which wait
    (blocked, not spinning) for a slice of the worlds. :meth:`close` ends the workers."""

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"threads must be an integer >= 1, got {n!r}")
        self.n = int(n)
        self._pool = (
            ThreadPoolExecutor(self.n - 1, thread_name_prefix="slungenv-physics")
            if self.n > 1
            else None
        )

    def run(self, ptr: np.ndarray, val: np.ndarray, dim: np.ndarray, out: np.ndarray) -> None:
        """:func:`periods_kernel` on the tables, their rows split over the threads."""
        n = ptr.shape[0]
        if self._pool is None or n < 2:
            periods_kernel(ptr, val, dim, out)
            return
        edges = np.linspace(0, n, min(self.n, n) + 1).astype(np.int64).tolist()
        parts = [
            self._pool.submit(periods_kernel, ptr[a:b], val[a:b], dim[a:b], out[a:b])
            for a, b in zip(edges[1:-1], edges[2:], strict=True)
        ]
        try:
            periods_kernel(ptr[: edges[1]], val[: edges[1]], dim[: edges[1]], out[: edges[1]])
        finally:  # every slice done before the worlds' data is touched again
            for f in parts:
                f.result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


def run_periods(
    calls: Sequence[PeriodCall], threads: PhysicsThreads | None = None
) -> list[list[int]]:
    """Run the control periods of ``calls`` (each a different simulator) in one compiled call,
    over ``threads`` (default: this thread alone); returns each call's ``[steps, status]``,
    what :func:`~slungenv.sim.period_kernel` returns for it alone."""
    n = len(calls)
    if len({id(c.sim) for c in calls}) != n:
        raise ValueError("run_periods: two calls step the same simulator")
    ptr = np.empty((n, N_PTR), dtype=np.int64)
    dim = np.empty((n, N_DIM), dtype=np.int64)
    val = np.empty((n, N_VAL))
    cache = _cache
    for w, call in enumerate(calls):
        a = call.args
        rows = cache.get(call.sim)
        if rows is None:
            rows = cache[call.sim] = static_rows(call)
        p, d = ptr[w], dim[w]
        p[:], d[:] = rows
        C, out_rows, fin = a[_C], a[_ROWS], a[_FIN]
        d[D_N], d[D_STOP], d[D_FORWARD] = a[_N], a[_STOP], a[_FORWARD]
        if C is not None:
            if not C.flags.c_contiguous:  # (float64 and 1-D: checked by period_call)
                raise TypeError("the rate loop's state must be a contiguous array")
            d[D_HAS_C], d[D_NC], p[P_C] = 1, C.shape[0], address_of(C)
        p[P_ROWS], d[D_ROWS] = address_of(out_rows), out_rows.shape[0]
        p[P_FIN], d[D_FIN] = address_of(fin), fin.shape[0]
        saved = a[_SAVED]  # (float64, 1-D, contiguous: the simulator's own buffers)
        p[P_SAVED], d[D_NSAVED], d[D_SIG] = address_of(saved), saved.shape[0], a[_SIG]
        val[w] = [a[i] for i in _VALUES]
    out = np.empty((n, 2), dtype=np.int64)
    if n:
        if threads is None:
            periods_kernel(ptr, val, dim, out)
        else:
            threads.run(ptr, val, dim, out)
    return out.tolist()


__all__ = ["PhysicsThreads", "address_of", "periods_kernel", "run_periods", "static_rows"]
