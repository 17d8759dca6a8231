"""Whether this machine's numpy sums small products in the order the compiled kernels use.

The kernels reproduce numpy's small products as the machine that recorded the fixtures summed
them (:mod:`slungenv.fma`): a matrix product as fused multiply-add chains over k from the left,
a 3-vector dot product as :func:`~slungenv.fma.dot3`. Where this numpy does the same, a kernel
equals its numpy reference bit for bit; elsewhere (a BLAS build that sums a short dot product
plainly, say) the two differ in the last bits and the tests compare them to ``RTOL``.
"""

from __future__ import annotations

import functools

import numpy as np

from slungenv.fma import dot3, fma

RTOL = 1e-12
"""Kernel against numpy reference where their orders differ (a few ulps, amplified a little)."""


@functools.cache
def matrix_products_fused() -> bool:
    """numpy's small matrix products in the kernels' orders: ``A^T B`` (3 x 3, 3 x 2 and
    ``J^T J``, which numpy may route to another BLAS call) as fused chains over k from the
    left, 2 x 2 ``A B`` likewise, and a 2 x 2 matrix times a vector as one rounded product
    plus a fused multiply-add (``dgemv``'s order)."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        for n in (3, 2):
            A, B = rng.standard_normal((3, n)), rng.standard_normal((3, n))
            for X, Y in ((A, B), (A, A)):
                C = X.T @ Y
                if any(C[i, j] != dot3(*X[:, i], *Y[:, j]) for i in range(n) for j in range(n)):
                    return False
        A, B, x = rng.standard_normal((2, 2)), rng.standard_normal((2, 2)), rng.standard_normal(2)
        C = A @ B
        if any(C[i, j] != fma(A[i, 1], B[1, j], A[i, 0] * B[0, j]) for i in (0, 1) for j in (0, 1)):
            return False
        w = A @ x
        if any(w[i] != fma(A[i, 0], x[0], A[i, 1] * x[1]) for i in (0, 1)):
            return False
    return True


@functools.cache
def vector_dots_fused() -> bool:
    """numpy's 3-vector ``x @ y`` (and so ``norm``) is :func:`~slungenv.fma.dot3`."""
    rng = np.random.default_rng(12)
    return all(float(x @ y) == dot3(*x, *y) for x, y in rng.standard_normal((200, 2, 3)))


def recording_order() -> bool:
    """Both: kernels and their numpy references can be compared bit for bit here."""
    return matrix_products_fused() and vector_dots_fused()


def assert_same(got, want, exact: bool, err_msg: str = "") -> None:  # noqa: ANN001
    """``got`` is ``want`` bit for bit (``exact``), else to :data:`RTOL` (and ``RTOL`` times
    the largest ``|want|`` absolute, for entries near zero)."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    if exact:
        assert got.shape == want.shape and got.tobytes() == want.tobytes(), (err_msg, got, want)
        return
    scale = float(np.abs(want).max()) if want.size else 0.0
    np.testing.assert_allclose(got, want, rtol=RTOL, atol=RTOL * scale, err_msg=err_msg)
