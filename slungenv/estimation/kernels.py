"""Compiled kernels of the payload EKF (propagation, measurement update) and the vehicle filter.

Each piece of math has this one implementation: :mod:`.ekf` re-exports the public ones and
:func:`propagate` composes them. No ``fastmath``: results are IEEE, and the sums run in a fixed
left-to-right order (explicit loops, not BLAS) so they do not depend on the BLAS build.
``cache=True`` keeps the machine code in ``__pycache__`` (or ``NUMBA_CACHE_DIR`` when set), so
only the first call of a fresh install compiles.

What keeps that first compile short (the package's kernels follow it; none of it changes the
code's operations or numbers): ``no_cfunc_wrapper=True`` (numba would build a C-callable wrapper
per kernel, unused here); helpers only ever called from compiled code are
``register_jitable(cache=True, ...)`` (numba's overload path: no Python entry point to build;
called from Python they run as plain Python; and numba types their arguments as run-time
values, where a jitted callee compiles once more for each literal ``True``, ``False`` or ``3`` a
caller passes); a helper with one compiled caller is ``inline="always"`` where it heads a call
tree (numba links and re-optimises a callee's whole tree into every caller); an optional part
that a caller may lack is a None argument tested with ``is None`` (numba prunes the branch
before typing it).

The measurement update (:func:`ekf_update`) replaced numpy code whose products ran in OpenBLAS:
its sums are fused multiply-adds in the order OpenBLAS took for those shapes on the machine that
recorded the trajectory fixtures (a matrix product: a chain over k from the left; the 2 x 2 solves:
LAPACK's LU with partial pivoting as OpenBLAS's getrf/getrs run it), so it gives numpy's bits
there (tested), and the same bits on any BLAS.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

from slungenv.fma import dot3, fma


# ------------------------------------------------------------------------------- model parts
@register_jitable(cache=True, no_cfunc_wrapper=True)
def _rhs_into(out, x, F0, F1, F2, mQl):
    """``out = d/dt [p, p_dot]`` for the thrust vector ``(F0, F1, F2)`` (MODEL.md)."""
    p0, p1, p2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
    pF = p0 * F0 + p1 * F1 + p2 * F2
    pp = p0 * p0 + p1 * p1 + p2 * p2
    vv = v0 * v0 + v1 * v1 + v2 * v2
    out[0], out[1], out[2] = v0, v1, v2
    # p x (p x F) = p (p.F) - F (p.p)
    out[3] = (p0 * pF - F0 * pp) / mQl - vv * p0
    out[4] = (p1 * pF - F1 * pp) / mQl - vv * p1
    out[5] = (p2 * pF - F2 * pp) / mQl - vv * p2


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _jacobian_into(A, x, F0, F1, F2, mQl):
    """``A = d rhs / d x`` (every entry written)."""
    p0, p1, p2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
    p = (p0, p1, p2)
    v = (v0, v1, v2)
    pF = (p0 * F0 + p1 * F1 + p2 * F2) / mQl
    vv = v0 * v0 + v1 * v1 + v2 * v2
    Fs = (F0 / mQl, F1 / mQl, F2 / mQl)
    d = pF - vv
    for i in range(3):
        for j in range(6):
            A[i, j] = 1.0 if j == i + 3 else 0.0  # p' = p_dot
        for j in range(3):
            # (p.F I + p F^T - 2 F p^T) / (m_Q l) - |p_dot|^2 I
            a = p[i] * Fs[j] - 2.0 * Fs[i] * p[j]
            A[3 + i, j] = a + d if i == j else a
            A[3 + i, 3 + j] = -2.0 * p[i] * v[j]


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _retract_into(out, x):
    """``out`` = the closest point of ``TS^2`` to ``x`` (``out`` may be ``x``)."""
    p0, p1, p2, v0, v1, v2 = x[0], x[1], x[2], x[3], x[4], x[5]
    nrm = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    p0, p1, p2 = p0 / nrm, p1 / nrm, p2 / nrm
    pv = p0 * v0 + p1 * v1 + p2 * v2
    out[0], out[1], out[2] = p0, p1, p2
    out[3], out[4], out[5] = v0 - pv * p0, v1 - pv * p1, v2 - pv * p2


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _retraction_jacobian_into(Pi, x):
    """``Pi = [[I - p p^T, 0], [-p v^T, I - p p^T]]`` (every entry written)."""
    for i in range(3):
        for j in range(3):
            t = (1.0 if i == j else 0.0) - x[i] * x[j]
            Pi[i, j] = t
            Pi[3 + i, 3 + j] = t
            Pi[i, 3 + j] = 0.0
            Pi[3 + i, j] = -x[i] * x[3 + j]


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _process_noise_into(Q, h, accel_psd, rate_psd):
    """Discretised white-acceleration (+ white-rate) noise over ``h``: ``kron(q, I3)``."""
    # h**3.0 is libm pow as in CPython; LLVM folds a constant **2.0 to h * h (correctly rounded)
    q00 = accel_psd * h**3.0 / 3 + rate_psd * h
    q01 = accel_psd * h**2.0 / 2
    q11 = accel_psd * h
    for i in range(6):
        for j in range(6):
            Q[i, j] = 0.0
    for i in range(3):
        Q[i, i] = q00
        Q[i, 3 + i] = q01
        Q[3 + i, i] = q01
        Q[3 + i, 3 + i] = q11


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _thrust(Ra, d0, d1, d2, ta, span, f, t):
    """``F(t)``: thrust ``f`` along ``R_a e3 + s (R_b e3 - R_a e3)`` normalised, ``s`` linear in t."""
    s = (t - ta) / span
    ex, ey, ez = Ra[0, 2] + s * d0, Ra[1, 2] + s * d1, Ra[2, 2] + s * d2
    c = f / math.sqrt(ex * ex + ey * ey + ez * ez)
    return c * ex, c * ey, c * ez


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _matmul_into(C, A, B, transpose_b):
    """``C = A @ B`` (or ``A @ B.T``) for 6 x 6, sums over k in order."""
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += A[i, k] * (B[j, k] if transpose_b else B[k, j])
            C[i, j] = s


# -------------------------------------------------------------------------------- public API
@numba.njit(cache=True, no_cfunc_wrapper=True)
def process_rhs(x, F, m_Q, l):
    """``d/dt [p, p_dot]`` of the taut cable for the thrust vector ``F = f R e3``."""
    out = np.empty(6)
    _rhs_into(out, x, F[0], F[1], F[2], m_Q * l)
    return out


@numba.njit(cache=True, no_cfunc_wrapper=True)
def process_jacobian(x, F, m_Q, l):
    """Analytic ``d process_rhs / d x`` (6 x 6)."""
    A = np.empty((6, 6))
    _jacobian_into(A, x, F[0], F[1], F[2], m_Q * l)
    return A


@numba.njit(cache=True, no_cfunc_wrapper=True)
def retract(x):
    """Closest point of ``TS^2``: normalise ``p``, remove the radial part of ``p_dot``."""
    out = np.empty(6)
    _retract_into(out, x)
    return out


@numba.njit(cache=True, no_cfunc_wrapper=True)
def retraction_jacobian(x):
    """Jacobian of :func:`retract` at a point of ``TS^2`` (a projector onto its tangent space)."""
    Pi = np.empty((6, 6))
    _retraction_jacobian_into(Pi, x)
    return Pi


@numba.njit(cache=True, no_cfunc_wrapper=True)
def process_noise(h, accel_psd, rate_psd):
    """Discretised process noise ``Q`` (6 x 6) over a step ``h``."""
    Q = np.empty((6, 6))
    _process_noise_into(Q, h, accel_psd, rate_psd)
    return Q


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _workspace():
    """Scratch arrays of :func:`_propagate_into`, allocated once per kernel call, not per step."""
    return np.empty((9, 6, 6)), np.empty((5, 6))


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _propagate_into(
    X, Pk, x, P, Ra, Rb, ta, tb, f, t0, t1, mQl, max_step, accel_psd, rate_psd, work
):
    """:func:`propagate` writing ``(x1, P1)`` into ``X``, ``Pk`` (which may be ``x``, ``P``);
    ``work``: :func:`_workspace`."""
    n = max(1, math.ceil((t1 - t0) / max_step - 1e-9))
    h = (t1 - t0) / n
    h2, h6 = h / 2, h / 6
    span = tb - ta
    d0, d1, d2 = Rb[0, 2] - Ra[0, 2], Rb[1, 2] - Ra[1, 2], Rb[2, 2] - Ra[2, 2]
    Wm, Wv = work
    Q, Ah, Ah2, Ah3, Phi, Pi, M, T1, T2 = (
        Wm[0],
        Wm[1],
        Wm[2],
        Wm[3],
        Wm[4],
        Wm[5],
        Wm[6],
        Wm[7],
        Wm[8],
    )
    k1, k2, k3, k4, Y = Wv[0], Wv[1], Wv[2], Wv[3], Wv[4]
    _process_noise_into(Q, h, accel_psd, rate_psd)
    for i in range(6):
        X[i] = x[i]
        for j in range(6):
            Pk[i, j] = P[i, j]
    tc = t0
    for _ in range(n):
        Fs0, Fs1, Fs2 = _thrust(Ra, d0, d1, d2, ta, span, f, tc)
        Fm0, Fm1, Fm2 = _thrust(Ra, d0, d1, d2, ta, span, f, tc + h2)
        Fe0, Fe1, Fe2 = _thrust(Ra, d0, d1, d2, ta, span, f, tc + h)
        _rhs_into(k1, X, Fs0, Fs1, Fs2, mQl)
        for i in range(6):
            Y[i] = X[i] + h2 * k1[i]
        _rhs_into(k2, Y, Fm0, Fm1, Fm2, mQl)
        for i in range(6):
            Y[i] = X[i] + h2 * k2[i]
        _rhs_into(k3, Y, Fm0, Fm1, Fm2, mQl)
        for i in range(6):
            Y[i] = X[i] + h * k3[i]
        _rhs_into(k4, Y, Fe0, Fe1, Fe2, mQl)
        _jacobian_into(Ah, X, Fs0, Fs1, Fs2, mQl)  # at the start of the step
        for i in range(6):
            for j in range(6):
                Ah[i, j] *= h
        _matmul_into(Ah2, Ah, Ah, False)
        _matmul_into(Ah3, Ah2, Ah, False)
        for i in range(6):
            for j in range(6):
                e = 1.0 if i == j else 0.0
                Phi[i, j] = e + Ah[i, j] + Ah2[i, j] / 2 + Ah3[i, j] / 6
        for i in range(6):
            X[i] = X[i] + h6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
        _retract_into(X, X)
        _retraction_jacobian_into(Pi, X)
        _matmul_into(M, Pi, Phi, False)
        _matmul_into(T1, M, Pk, False)
        _matmul_into(T2, T1, M, True)  # M P M^T
        _matmul_into(T1, Pi, Q, False)
        _matmul_into(M, T1, Pi, True)  # Pi Q Pi^T
        for i in range(6):
            for j in range(6):
                T1[i, j] = T2[i, j] + M[i, j]
        for i in range(6):
            for j in range(6):
                Pk[i, j] = 0.5 * (T1[i, j] + T1[j, i])
        tc += h


@numba.njit(cache=True, no_cfunc_wrapper=True)
def propagate(x, P, Ra, Rb, ta, tb, f, t0, t1, mQl, max_step, accel_psd, rate_psd):
    """Mean and covariance from ``t0`` to ``t1`` inside the input interval ``[ta, tb]``.

    RK4 over ``n = ceil((t1 - t0) / max_step)`` equal sub-steps, the thrust ``f`` along the
    direction interpolated between ``Ra e3`` and ``Rb e3``; per sub-step, with ``A`` the Jacobian
    at its start, ``Phi = I + Ah + (Ah)^2 / 2 + (Ah)^3 / 6`` and ``Pi`` the retraction's Jacobian at
    its (retracted) end: ``P <- (Pi Phi) P (Pi Phi)^T + Pi Q Pi^T``, symmetrised.
    Returns new arrays ``(x1, P1)``; needs ``t1 > t0``.
    """
    X = np.empty(6)
    Pk = np.empty((6, 6))
    _propagate_into(
        X, Pk, x, P, Ra, Rb, ta, tb, f, t0, t1, mQl, max_step, accel_psd, rate_psd, _workspace()
    )
    return X, Pk


# --------------------------------------------------------------- the EKF's sample buffer
# PayloadEKF keeps its input samples in preallocated arrays, rows [idx[0], idx[1]) live: time T,
# thrust FS (over the interval ending at the sample), sensed RR (n x 3 x 3) and OM (n x 3), and
# the estimate X (n x 6), PP (n x 6 x 6) after it where HAS is true. The kernels below update
# them in place, so a step allocates no Python objects.
PREDICT_OK, PREDICT_NOT_FINITE, PREDICT_EARLIER, PREDICT_SAME_TIME, PREDICT_FULL = 0, 1, 2, 3, 4


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _put_sample(RR, OM, row, R, Om):
    # Element loops, not RR[row, :, :] = R: numba's slicing setitem costs seconds to compile.
    for i in range(3):
        OM[row, i] = Om[i]
        for j in range(3):
            RR[row, i, j] = R[i, j]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def ekf_predict(T, FS, RR, OM, X, PP, HAS, idx, t, f, R, Om, mQl, max_step, accel, rate, hist):
    """Append the input sample ``(t, f, R, Om)``, propagate the estimate onto it, drop the
    samples older than ``hist`` before it (keeping the last one at or before the cutoff).

    Returns ``PREDICT_OK``; ``PREDICT_SAME_TIME`` when ``t`` is the newest sample's time (its
    ``R``, ``Om`` are replaced: newer sensing wins); ``PREDICT_NOT_FINITE``, ``PREDICT_EARLIER``
    (nothing changed) or ``PREDICT_FULL`` (no free row: grow the buffer and call again).
    """
    ok = math.isfinite(t) and math.isfinite(f)
    for i in range(3):
        ok = ok and math.isfinite(Om[i])
        for j in range(3):
            ok = ok and math.isfinite(R[i, j])
    if not ok:
        return PREDICT_NOT_FINITE
    s, e = idx[0], idx[1]
    if e > s:
        if t < T[e - 1]:
            return PREDICT_EARLIER
        if t == T[e - 1]:
            _put_sample(RR, OM, e - 1, R, Om)
            return PREDICT_SAME_TIME
    if e == T.shape[0]:
        return PREDICT_FULL
    T[e], FS[e] = t, f
    _put_sample(RR, OM, e, R, Om)
    HAS[e] = False
    if e > s and HAS[e - 1]:
        ta = T[e - 1]
        _propagate_into(
            X[e], PP[e], X[e - 1], PP[e - 1], RR[e - 1], RR[e], ta, t, f, ta, t,
            mQl, max_step, accel, rate, _workspace(),
        )  # fmt: skip
        HAS[e] = True
    e += 1
    cutoff = t - hist
    while s + 1 < e and T[s + 1] <= cutoff:
        s += 1
    idx[0], idx[1] = s, e
    return PREDICT_OK


@numba.njit(cache=True, no_cfunc_wrapper=True)
def ekf_replay(T, FS, RR, X, PP, HAS, x, P, i, tc, t_stop, mQl, max_step, accel, rate, end):
    """Re-run the predictions of the buffer from the state ``(x, P)`` at ``tc`` in the interval
    from row ``i`` to ``i + 1`` up to ``t_stop``, storing the estimate at every row passed.

    ``(x, P)`` are updated in place and end at ``t_stop`` (or at the last row ``end - 1``);
    returns the row whose interval holds ``t_stop`` (``t_stop`` equal to a row's time belongs to
    the interval ending there, so a measurement stamped at a sample is applied before the
    estimate is stored on it).
    """
    work = _workspace()
    while i < end - 1:
        tb = T[i + 1]
        if t_stop <= tb:
            if t_stop > tc:
                _propagate_into(
                    x, P, x, P, RR[i], RR[i + 1], T[i], tb, FS[i + 1], tc, t_stop,
                    mQl, max_step, accel, rate, work,
                )  # fmt: skip
            return i
        if tb > tc:
            _propagate_into(
                x, P, x, P, RR[i], RR[i + 1], T[i], tb, FS[i + 1], tc, tb,
                mQl, max_step, accel, rate, work,
            )  # fmt: skip
        for a in range(6):
            X[i + 1, a] = x[a]
            for b in range(6):
                PP[i + 1, a, b] = P[a, b]
        HAS[i + 1] = True
        tc = tb
        i += 1
    return i


# Layout of the estimate vector written by estimate_into (PayloadEstimate's fields are views).
EST_P, EST_PDOT, EST_COV, EST_XL, EST_VL, EST_XQ, EST_VQ, EST_R, EST_OM, EST_T = (
    0, 3, 6, 42, 45, 48, 51, 54, 63, 66,
)  # fmt: skip
EST_SIZE = 67


@numba.njit(cache=True, no_cfunc_wrapper=True)
def estimate_into(out, X, PP, HAS, RR, OM, T, idx, x_Q, v_Q, a, l):
    """The estimate at the newest sample into ``out`` (layout ``EST_*``): ``p, p_dot, P`` (the
    hanging-at-rest guess ``-e3`` with spread ``1 rad, 3 rad/s`` before the first detection), the
    payload ``x_L = x_Q + R a + l p``, ``v_L = v_Q + R (Omega x a) + l p_dot``, the inputs and t.

    Returns 1 if initialised, 0 if not, -1 without any sample.
    """
    s, e = idx[0], idx[1]
    if e == s:
        return -1
    k = e - 1
    init = HAS[k]
    if init:
        for i in range(6):
            out[i] = X[k, i]
            for j in range(6):
                out[EST_COV + 6 * i + j] = PP[k, i, j]
    else:
        g = np.zeros(6)
        g[2] = -1.0
        Pi = np.empty((6, 6))
        _retraction_jacobian_into(Pi, g)
        for i in range(6):
            out[i] = g[i]
            for j in range(6):
                c = 0.0
                for m in range(6):
                    c += Pi[i, m] * (1.0 if m < 3 else 10.0) * Pi[j, m]
                out[EST_COV + 6 * i + j] = c
    R = RR[k]
    Om = OM[k]
    if a[0] != 0.0 or a[1] != 0.0 or a[2] != 0.0:
        w0 = Om[1] * a[2] - Om[2] * a[1]  # Omega x a
        w1 = Om[2] * a[0] - Om[0] * a[2]
        w2 = Om[0] * a[1] - Om[1] * a[0]
        for i in range(3):
            ra = R[i, 0] * a[0] + R[i, 1] * a[1] + R[i, 2] * a[2]
            rw = R[i, 0] * w0 + R[i, 1] * w1 + R[i, 2] * w2
            out[EST_XL + i] = x_Q[i] + ra + l * out[i]
            out[EST_VL + i] = v_Q[i] + rw + l * out[3 + i]
    else:  # the default centred attachment: no zero terms (same sums as before)
        for i in range(3):
            out[EST_XL + i] = x_Q[i] + l * out[i]
            out[EST_VL + i] = v_Q[i] + l * out[3 + i]
    for i in range(3):
        out[EST_XQ + i] = x_Q[i]
        out[EST_VQ + i] = v_Q[i]
        out[EST_OM + i] = Om[i]
        for j in range(3):
            out[EST_R + 3 * i + j] = R[i, j]
    out[EST_T] = T[k]
    return 1 if init else 0


# ------------------------------------------------------------------ quadrotor vehicle filter
@register_jitable(cache=True, no_cfunc_wrapper=True)
def _matmul2(A, B, transpose_b):
    """``A @ B`` (or ``A @ B.T``) for 2 x 2, sums over k in order."""
    C = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            s = 0.0
            for k in range(2):
                s += A[i, k] * (B[j, k] if transpose_b else B[k, j])
            C[i, j] = s
    return C


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _vehicle_P(s):
    """The covariance of the vehicle filter's state vector ``s`` (a 2 x 2 copy)."""
    P = np.empty((2, 2))
    P[0, 0], P[0, 1], P[1, 0], P[1, 1] = s[7], s[8], s[9], s[10]
    return P


# ------------------------------------------------------------------ payload EKF measurement update
@register_jitable(cache=True, no_cfunc_wrapper=True)
def _mm(C, A, B, ta, tb):
    """``C = op(A) @ op(B)`` (``op`` = transpose where ``ta`` / ``tb``): per entry a chain of fused
    multiply-adds over k from the left, OpenBLAS's gemm order."""
    K = A.shape[0] if ta else A.shape[1]
    for i in range(C.shape[0]):
        for j in range(C.shape[1]):
            s = (A[0, i] if ta else A[i, 0]) * (B[j, 0] if tb else B[0, j])
            for k in range(1, K):
                s = fma(A[k, i] if ta else A[i, k], B[j, k] if tb else B[k, j], s)
            C[i, j] = s


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _rt_times(R, x, o):
    """``R^T x[o:o+3]`` (a transposed 3 x 3 times a vector: a chain from the left)."""
    return (
        dot3(R[0, 0], R[1, 0], R[2, 0], x[o], x[o + 1], x[o + 2]),
        dot3(R[0, 1], R[1, 1], R[2, 1], x[o], x[o + 1], x[o + 2]),
        dot3(R[0, 2], R[1, 2], R[2, 2], x[o], x[o + 1], x[o + 2]),
    )


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _hat_into(M, v0, v1, v2):
    M[0, 0], M[0, 1], M[0, 2] = 0.0, -v2, v1
    M[1, 0], M[1, 1], M[1, 2] = v2, 0.0, -v0
    M[2, 0], M[2, 1], M[2, 2] = -v1, v0, 0.0


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def measurement_model(x, R, Omega, l, with_velocity):
    """``[l R^T p]`` or ``[l R^T p, l (R^T p_dot - Omega x R^T p)]``."""
    z = np.empty(6 if with_velocity else 3)
    b0, b1, b2 = _rt_times(R, x, 0)
    z[0], z[1], z[2] = l * b0, l * b1, l * b2
    if with_velocity:
        v0, v1, v2 = _rt_times(R, x, 3)
        w0, w1, w2 = Omega[0], Omega[1], Omega[2]
        z[3] = l * (v0 - (w1 * b2 - w2 * b1))
        z[4] = l * (v1 - (w2 * b0 - w0 * b2))
        z[5] = l * (v2 - (w0 * b1 - w1 * b0))
    return z


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def measurement_jacobian(R, Omega, l, with_velocity):
    """``d measurement_model / d x`` (3 x 6 or 6 x 6; the model is linear in x)."""
    H = np.zeros((6 if with_velocity else 3, 6))
    for i in range(3):
        for j in range(3):
            H[i, j] = l * R[j, i]
    if with_velocity:
        W = np.empty((3, 3))
        _hat_into(W, -l * Omega[0], -l * Omega[1], -l * Omega[2])  # -l hat(Omega), exact
        for i in range(3):
            for j in range(3):
                H[3 + i, j] = dot3(W[i, 0], W[i, 1], W[i, 2], R[j, 0], R[j, 1], R[j, 2])
                H[3 + i, 3 + j] = l * R[j, i]
    return H


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def sphere_basis(u0, u1, u2):
    """Orthonormal basis (3 x 2) of the plane orthogonal to the nonzero vector ``u``."""
    n = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    u0, u1, u2 = u0 / n, u1 / n, u2 / n
    if abs(u0) < 0.9:  # b1 = u x e1
        b0, b1, b2 = 0.0, u2, -u1
    else:  # b1 = u x e2
        b0, b1, b2 = -u2, 0.0, u0
    m = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    b0, b1, b2 = b0 / m, b1 / m, b2 / m
    B = np.empty((3, 2))
    B[0, 0], B[1, 0], B[2, 0] = b0, b1, b2
    B[0, 1], B[1, 1], B[2, 1] = u1 * b2 - u2 * b1, u2 * b0 - u0 * b2, u0 * b1 - u1 * b0  # u x b1
    return B


@numba.njit(cache=True, no_cfunc_wrapper=True)
def tangent_frames_into(X, G):
    """``G[k]`` (6 x 4) for each state ``X[k] = (p, v)``: the columns ``(b_i, -(v . b_i) p)``
    and ``(0, b_i)`` for the pair ``b_i`` of :func:`sphere_basis` (unnormalised: QR follows)."""
    for k in range(X.shape[0]):
        p0, p1, p2 = X[k, 0], X[k, 1], X[k, 2]
        B = sphere_basis(p0, p1, p2)
        for j in range(2):
            w = X[k, 3] * B[0, j] + X[k, 4] * B[1, j] + X[k, 5] * B[2, j]
            for i in range(3):
                G[k, i, j] = B[i, j]
                G[k, i, j + 2] = 0.0
                G[k, 3 + i, j + 2] = B[i, j]
            G[k, 3, j], G[k, 4, j], G[k, 5, j] = -(p0 * w), -(p1 * w), -(p2 * w)


# inline: one compiled caller, which would otherwise re-optimise this kernel's whole call tree
@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _scaled_gram(T, A, c, H):
    """``T = (c H) H^T`` (3 x 3; ``A`` scratch), scaled first as the numpy ``c * H @ H.T``."""
    for i in range(3):
        for j in range(3):
            A[i, j] = c * H[i, j]
    _mm(T, A, H, False, True)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def measurement_cov(x, S, R, l, att2, gyro2, pos2, vel2):
    """``S`` (3 x 3 or 6 x 6) plus the attitude, gyro and floor terms at the state ``x``:
    ``att2 Hz Hz^T + pos2 I`` on the position block (``Hz = hat(l R^T p)``) and
    ``gyro2 Hz Hz^T + att2 Hv Hv^T + vel2 I`` on the velocity block (``Hv = hat(l R^T p_dot)``);
    ``att2`` etc. are the variances. Returns a new array."""
    Sm = S.copy()
    b0, b1, b2 = _rt_times(R, x, 0)
    Hz, A, T = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    _hat_into(Hz, l * b0, l * b1, l * b2)
    _scaled_gram(T, A, att2, Hz)
    for i in range(3):
        for j in range(3):
            Sm[i, j] = S[i, j] + (T[i, j] + pos2 * (1.0 if i == j else 0.0))
    if S.shape[0] == 6:
        v0, v1, v2 = _rt_times(R, x, 3)
        Hv, T2 = np.empty((3, 3)), np.empty((3, 3))
        _hat_into(Hv, l * v0, l * v1, l * v2)
        _scaled_gram(T, A, gyro2, Hz)
        _scaled_gram(T2, A, att2, Hv)
        for i in range(3):
            for j in range(3):
                e = vel2 * (1.0 if i == j else 0.0)
                Sm[3 + i, 3 + j] = S[3 + i, 3 + j] + ((T[i, j] + T2[i, j]) + e)
    return Sm


@numba.njit(cache=True, no_cfunc_wrapper=True)
def lu_solve(A, B, one_rhs):
    """``A^-1 B`` (B: n x m) by LU with partial pivoting, as LAPACK's gesv in OpenBLAS runs it:
    the pivot the first largest magnitude, multipliers times the pivot's reciprocal, the
    triangular solves by fused multiply-adds, the diagonal divided for one right-hand side and
    multiplied by its reciprocal for several. Returns None for a zero pivot
    (:func:`_lu_solve_into` on copies)."""
    X = B.copy()
    if not _lu_solve_into(A.copy(), X, one_rhs):
        return None
    return X


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _lu_solve_into(U, X, one_rhs):
    """:func:`lu_solve` in place: ``U`` (the matrix) is overwritten by its LU factors and ``X``
    (the right-hand sides) by the solution. False (both partly overwritten) for a zero pivot.
    (The compiled callers use it: no optional array to carry through their typing.)"""
    n, m = U.shape[0], X.shape[1]
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(U[i, k]) > abs(U[p, k]):
                p = i
        if U[p, k] == 0.0:
            return False
        if p != k:
            for j in range(n):
                U[k, j], U[p, j] = U[p, j], U[k, j]
            for j in range(m):
                X[k, j], X[p, j] = X[p, j], X[k, j]
        rcp = 1.0 / U[k, k]
        for i in range(k + 1, n):
            U[i, k] = U[i, k] * rcp
            for j in range(k + 1, n):
                U[i, j] = U[i, j] - U[i, k] * U[k, j]
    for k in range(n):  # L (unit diagonal)
        for i in range(k + 1, n):
            for j in range(m):
                X[i, j] = fma(-U[i, k], X[k, j], X[i, j])
    for k in range(n - 1, -1, -1):  # U
        rcp = 1.0 / U[k, k]
        for j in range(m):
            X[k, j] = X[k, j] / U[k, k] if one_rhs else X[k, j] * rcp
            for i in range(k):
                X[i, j] = fma(-X[k, j], U[i, k], X[i, j])
    return True


UPDATE_ACCEPTED, UPDATE_REJECTED, UPDATE_SINGULAR = 0, 1, 2


@numba.njit(cache=True, no_cfunc_wrapper=True)
def ekf_update(x, P, z, S, R, Om, l, att2, gyro2, pos2, vel2, gate):
    """The EKF's measurement update of ``(x, P)`` in place (:mod:`.ekf`, "Update").

    ``z = x_L^B`` (3) or ``[x_L^B, x_L^B dot]`` (6) with covariance ``S`` (without the terms of
    :func:`measurement_cov`, added here). The innovation keeps the two components of ``x_L^B``
    tangent to the cable sphere at the prediction (and the 3 of the velocity); NIS gated at
    ``gate``; Joseph form; the covariance projected by the retraction's Jacobian at the new
    state and symmetrised. Returns ``(UPDATE_ACCEPTED, nis)``, ``(UPDATE_REJECTED, nis)``
    (nothing changed) or ``(UPDATE_SINGULAR, nan)``.
    """
    nzm = z.shape[0]
    vel = nzm == 6
    dim = 5 if vel else 2
    b0, b1, b2 = _rt_times(R, x, 0)
    Bs = sphere_basis(b0, b1, b2)
    Tm = np.zeros((dim, nzm))
    for j in range(3):
        Tm[0, j], Tm[1, j] = Bs[j, 0], Bs[j, 1]
    if vel:
        for i in range(3):
            Tm[2 + i, 3 + i] = 1.0
    H = np.empty((dim, 6))
    _mm(H, Tm, measurement_jacobian(R, Om, l, vel), False, False)
    zm = measurement_model(x, R, Om, l, vel)
    r = np.empty(nzm)  # z - zm (a loop, not an array expression: compile time)
    for i in range(nzm):
        r[i] = z[i] - zm[i]
    y = np.empty(dim)
    for i in range(dim):  # Tm r, the order of OpenBLAS's gemv for 3 columns
        if nzm == 3:
            y[i] = fma(Tm[i, 2], r[2], fma(Tm[i, 0], r[0], Tm[i, 1] * r[1]))
        else:
            s = Tm[i, 0] * r[0]
            for k in range(1, nzm):
                s = fma(Tm[i, k], r[k], s)
            y[i] = s
    Sc = measurement_cov(x, S, R, l, att2, gyro2, pos2, vel2)
    T1 = np.empty((dim, nzm))
    _mm(T1, Tm, Sc, False, False)
    Sm = np.empty((dim, dim))
    _mm(Sm, T1, Tm, False, True)
    HP = np.empty((dim, 6))
    _mm(HP, H, P, False, False)
    St = np.empty((dim, dim))
    _mm(St, HP, H, False, True)
    for i in range(dim):
        for j in range(dim):
            St[i, j] += Sm[i, j]
    sy = y.reshape(dim, 1).copy()
    if not _lu_solve_into(St.copy(), sy, True):
        return UPDATE_SINGULAR, math.nan
    nis = y[0] * sy[0, 0]
    for k in range(1, dim):
        nis = fma(y[k], sy[k, 0], nis)
    if nis > gate:
        return UPDATE_REJECTED, nis
    Kt = HP.copy()  # K^T = St^-1 H P (St, P symmetric)
    if not _lu_solve_into(St.copy(), Kt, False):
        return UPDATE_SINGULAR, math.nan
    xn = np.empty(6)
    for i in range(6):  # x + K y, the order of OpenBLAS's gemv for a transposed 2-column K
        if dim == 2 and i < 4:
            ky = fma(Kt[0, i], y[0], Kt[1, i] * y[1])
        else:
            ky = Kt[0, i] * y[0]
            for k in range(1, dim):
                ky = fma(Kt[k, i], y[k], ky)
        xn[i] = x[i] + ky
    _retract_into(xn, xn)
    IKH = np.empty((6, 6))
    _mm(IKH, Kt, H, True, False)
    for i in range(6):
        for j in range(6):
            IKH[i, j] = (1.0 if i == j else 0.0) - IKH[i, j]
    M, A = np.empty((6, 6)), np.empty((6, 6))
    _mm(M, IKH, P, False, False)
    _mm(A, M, IKH, False, True)
    KS, B = np.empty((6, dim)), np.empty((6, 6))
    _mm(KS, Kt, Sm, True, False)
    _mm(B, KS, Kt, False, False)
    for i in range(6):
        for j in range(6):
            A[i, j] += B[i, j]
    Pi = np.empty((6, 6))
    _retraction_jacobian_into(Pi, xn)
    _mm(M, Pi, A, False, False)
    _mm(B, M, Pi, False, True)
    for i in range(6):
        x[i] = xn[i]
        for j in range(6):
            P[i, j] = 0.5 * (B[i, j] + B[j, i])
    return UPDATE_ACCEPTED, nis


# ------------------------------------------------------------------ thrust lag, vehicle filter state
@numba.njit(cache=True, no_cfunc_wrapper=True)
def thrust_lag(ts, t, f_cmd, tau):
    """Mean motor thrust over ``[t_prev, t]`` for the collective ``f_cmd`` held since ``t_prev``
    (the payload estimator's thrust input, its one implementation): the first-order lag
    ``tau f_dot = f_cmd - f`` integrated exactly. ``ts = [f_act, t_prev]`` (nan: none yet) is
    advanced in place; the lag state starts at the first command."""
    f_act, t_prev = ts[0], ts[1]
    ts[1] = t
    if math.isnan(f_act) or math.isnan(t_prev) or tau == 0:
        ts[0] = f_cmd
        return f_cmd
    dt = t - t_prev
    if dt <= 0:
        return f_act
    e = math.exp(-dt / tau)
    mean = f_cmd + (f_act - f_cmd) * tau / dt * (1 - e)
    ts[0] = f_cmd + (f_act - f_cmd) * e
    return mean


# Layout of VehicleFilter.state: time (nan before the first update), x (1:4), v (4:7), P (7:11,
# row-major 2 x 2).
VEHICLE_STATE_SIZE = 11


@numba.njit(cache=True, no_cfunc_wrapper=True)
def vehicle_predict_state(s, t, a, accel_psd):
    """The vehicle filter's prediction of the state vector ``s`` (``VEHICLE_STATE_SIZE``) to
    ``t``, in place. Returns 0 (propagated), 1 (nothing to do: not started, or ``t`` at the filter time)
    or -1 (``t`` precedes the filter time by more than 1e-12)."""
    t0 = s[0]
    if math.isnan(t0):
        return 1
    h = t - t0
    if h <= 0:
        return -1 if h < -1e-12 else 1
    # x + h v + h^2 a / 2, v + h a per axis; P <- F P F^T + Q, F = [[1, h], [0, 1]],
    # Q = q [[h^3/3, h^2/2], [h^2/2, h]]
    c = 0.5 * h * h
    for i in range(3):
        x, v = s[1 + i], s[4 + i]
        s[1 + i] = x + h * v + c * a[i]
        s[4 + i] = v + h * a[i]
    F = np.empty((2, 2))
    F[0, 0], F[0, 1], F[1, 0], F[1, 1] = 1.0, h, 0.0, 1.0
    q01 = accel_psd * (h**2.0 / 2)  # h**2.0 is h * h (LLVM folds it)
    Q00, Q11 = accel_psd * (h**3.0 / 3), accel_psd * h
    P1 = _matmul2(_matmul2(F, _vehicle_P(s), False), F, True)
    s[7], s[8], s[9], s[10] = P1[0, 0] + Q00, P1[0, 1] + q01, P1[1, 0] + q01, P1[1, 1] + Q11
    s[0] = t
    return 0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def vehicle_update_state(s, t, zx, zv, position_var, velocity_var, init_velocity_var):
    """The vehicle filter's update of the state vector ``s`` with the pose ``(zx, zv)`` at the
    filter time, in place (``velocity_var < 0``: position only, ``zv`` not read). The first update
    starts the filter at ``(zx, zv)`` with ``P = diag(position_var, init_velocity_var)``.
    Returns 0, or -1 when ``t`` is more than 1e-9 from the filter time (predict first)."""
    if math.isnan(s[0]):
        s[0] = t
        for i in range(3):
            s[1 + i] = zx[i]
            s[4 + i] = zv[i]
        s[7], s[8], s[9], s[10] = position_var, 0.0, 0.0, init_velocity_var
        return 0
    if abs(t - s[0]) > 1e-9:
        return -1
    # velocity_var < 0: position only, the scalar gain k = P[:, 0] / (P00 + sigma_x^2) per
    # axis, P <- P - k P[0, :]. Otherwise S = P + D, D = diag(sigma_x^2, sigma_v^2), K = P S^-1
    # (LU with partial pivoting, as LAPACK's gesv), the Joseph form
    # P <- (I - K) P (I - K)^T + K D K^T. Then P symmetrised.
    P = _vehicle_P(s)
    P1 = np.empty((2, 2))
    if velocity_var < 0:
        d = P[0, 0] + position_var
        k0, k1 = P[0, 0] / d, P[1, 0] / d
        for i in range(3):
            y = zx[i] - s[1 + i]
            s[1 + i] = s[1 + i] + k0 * y
            s[4 + i] = s[4 + i] + k1 * y
        for j in range(2):
            P1[0, j] = P[0, j] - k0 * P[0, j]
            P1[1, j] = P[1, j] - k1 * P[0, j]
    else:
        D = np.zeros((2, 2))
        D[0, 0], D[1, 1] = position_var, velocity_var
        S = np.empty((2, 2))  # P + D (element loops, not an array expression: compile time)
        for i in range(2):
            for j in range(2):
                S[i, j] = P[i, j] + D[i, j]
        # X = S^-1 P by LU with partial pivoting; K = X^T (P, S symmetric).
        r0, r1 = (1, 0) if abs(S[1, 0]) > abs(S[0, 0]) else (0, 1)
        u00, u01 = S[r0, 0], S[r0, 1]
        m = S[r1, 0] / u00
        u11 = S[r1, 1] - m * u01
        K = np.empty((2, 2))
        for j in range(2):
            b0 = P[r0, j]
            b1 = P[r1, j] - m * b0
            z1 = b1 / u11
            K[j, 1] = z1
            K[j, 0] = (b0 - u01 * z1) / u00
        for i in range(3):
            x, v = s[1 + i], s[4 + i]
            y0, y1 = zx[i] - x, zv[i] - v
            s[1 + i] = x + (K[0, 0] * y0 + K[0, 1] * y1)
            s[4 + i] = v + (K[1, 0] * y0 + K[1, 1] * y1)
        IK = np.empty((2, 2))
        for i in range(2):
            for j in range(2):
                IK[i, j] = (1.0 if i == j else 0.0) - K[i, j]
        A = _matmul2(_matmul2(IK, P, False), IK, True)
        B = _matmul2(_matmul2(K, D, False), K, True)
        for i in range(2):
            for j in range(2):
                P1[i, j] = A[i, j] + B[i, j]
    s[7], s[10] = 0.5 * (P1[0, 0] + P1[0, 0]), 0.5 * (P1[1, 1] + P1[1, 1])
    s[8] = 0.5 * (P1[0, 1] + P1[1, 0])
    s[9] = 0.5 * (P1[1, 0] + P1[0, 1])
    return 0
