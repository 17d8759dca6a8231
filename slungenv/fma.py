"""Fused multiply-add for the compiled kernels: :func:`fma` and :func:`dot3`, defined once.

Why the kernels use it: the closed loop was recorded (``tests/fixtures``) with numpy's small
products (``@``, ``dot``, ``norm``), which on this project's reference machine go through
OpenBLAS's FMA kernels, each in its own fixed order. Plain ``a * b + c`` rounds twice and moves a
flight by more than the fixtures' 1e-9; LLVM's ``llvm.fma`` rounds once, on every CPU (one
instruction where the CPU has FMA, a correctly rounded libm call where it has none), so the
kernels reproduce those products bitwise and do not depend on the BLAS build at run time.
"""

from __future__ import annotations

import numba
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic


@intrinsic
def _llvm_fma(typingctx, a, b, c):  # noqa: ARG001 (numba's intrinsic signature)
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # noqa: ARG001
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@numba.njit(cache=True, no_cfunc_wrapper=True)
def fma(a, b, c):
    """``a * b + c`` rounded once (IEEE 754 fused multiply-add)."""
    return _llvm_fma(a, b, c)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def dot3(a0, a1, a2, b0, b1, b2):
    """``a . b`` of 3-vectors as fused multiply-adds from the first pair on:
    ``fma(a2, b2, fma(a1, b1, a0 * b0))`` (OpenBLAS's ``ddot`` order; a matrix-vector row in
    ``dgemv``'s order (1, 0, 2) is this with the pairs permuted)."""
    return fma(a2, b2, fma(a1, b1, a0 * b0))


__all__ = ["dot3", "fma"]
