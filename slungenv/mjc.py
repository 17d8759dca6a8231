"""MuJoCo's ``mj_step``, ``mj_forward`` and ``mj_getState`` callable from compiled kernels
(:func:`address`).

Why: the control period's loop (hold a command or close the ctbr rate loop, then step, check
for contacts and warnings, record the sensors' readouts) runs at every physics step; through
the Python bindings each step costs a few microseconds of calls around the C step itself. A
numba kernel that calls the C function directly runs the whole period in one call
(:func:`slungenv.sim.period_kernel`).

How: the MuJoCo library shipped inside the ``mujoco`` wheel (the one the bindings use) is loaded
into numba's JIT linker, and ``mj_step`` is declared as an external symbol resolved at link
time, so the kernels that call them stay cacheable (no address is baked into them). The models
and data are passed as their addresses (``MjModel._address``, ``MjData._address``); the arrays
the kernels read and write are the bindings' views of the same data. The C step is the same
function ``mujoco.mj_step`` calls, so the trajectory is the same bit for bit
(``tests/test_sim.py``).

Error handling: MuJoCo's warnings are counted in ``data.warning`` as with the bindings (the
kernels read the counters after every step). A MuJoCo *error* (``mju_error``: an internal
failure such as the arena running out, which the bindings turn into a Python exception) has no
Python frame to go to from a kernel; this package's models do not come near one (a few
contacts, and the flight stops at the first).
"""

from __future__ import annotations

import glob
import os

import llvmlite.binding as llvm
import mujoco
import numba
from numba.core import cgutils, types
from numba.extending import intrinsic


def _library() -> str:
    """The MuJoCo shared library inside the installed ``mujoco`` package."""
    here = os.path.dirname(mujoco.__file__)
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[-1]
    raise ImportError(
        f"slungenv needs the MuJoCo library of the mujoco wheel, not found in {here} "
        "(libmujoco.so*, libmujoco*.dylib or mujoco.dll)"
    )


LIBRARY = _library()
llvm.load_library_permanently(LIBRARY)

_mj_step = types.ExternalFunction("mj_step", types.void(types.voidptr, types.voidptr))
_mj_forward = types.ExternalFunction("mj_forward", types.void(types.voidptr, types.voidptr))
_mj_get_state = types.ExternalFunction(
    "mj_getState", types.void(types.voidptr, types.voidptr, types.voidptr, types.int32)
)


@intrinsic
def _as_pointer(typingctx, address):  # noqa: ARG001 (numba's intrinsic signature)
    sig = types.voidptr(address)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return sig, codegen


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mj_step(model_address, data_address):
    """One ``mj_step(m, d)`` of the model and data at these addresses (:func:`address`)."""
    _mj_step(_as_pointer(model_address), _as_pointer(data_address))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mj_forward(model_address, data_address):
    """One ``mj_forward(m, d)`` of the model and data at these addresses (:func:`address`)."""
    _mj_forward(_as_pointer(model_address), _as_pointer(data_address))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mj_get_state(model_address, data_address, state, sig):
    """``mj_getState(m, d, state, sig)``: the components ``sig`` (``mujoco.mjtState`` flags) of
    the data into the float64 array ``state`` (``mj_stateSize(m, sig)`` long)."""
    _mj_get_state(
        _as_pointer(model_address),
        _as_pointer(data_address),
        _as_pointer(state.ctypes.data),
        numba.int32(sig),
    )


def address(obj: mujoco.MjModel | mujoco.MjData) -> int:
    """The C address of an ``MjModel`` or ``MjData`` (valid while the object lives)."""
    return int(obj._address)


__all__ = ["LIBRARY", "address", "mj_forward", "mj_get_state", "mj_step"]
