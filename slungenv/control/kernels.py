"""Compiled kernels of the controllers, the attitude law, the motor-lag lead and the allocation
(numba).

Each piece of math has this one implementation; :mod:`.attitude`, :mod:`.gains`,
:mod:`.allocation`, :mod:`.quadrotor`, :mod:`.payload` and the env's rate loop are thin wrappers
that pack their inputs into the flat arrays below and unpack the result.

Operation order. No ``fastmath``. The controllers' numpy code, whose trajectories the fixtures
record, took its small products from OpenBLAS (``@``, ``dot``, ``norm``), which on this
project's reference CPU fuses multiply-adds and sums in a kernel-specific order. The kernels
reproduce that order exactly with an explicit IEEE fused multiply-add (:func:`fma`, LLVM's
``llvm.fma``, correctly rounded on every CPU), so the closed loop is bitwise the recorded one
and no longer depends on the BLAS build:

- ``dot3``: ``a . b`` of 3-vectors and ``A^T B`` / ``A B`` / ``A^T v`` entries (ddot, dgemm,
  dgemv_n): ``fma(a2, b2, fma(a1, b1, a0 b0))``;
- ``rdot3``: a row of a C-ordered 3x3 matrix times a vector (dgemv_t):
  ``fma(a2, x2, fma(a0, x0, a1 x1))``;
- ``rdot4``: a row of a C-ordered 4x4 matrix times a vector: ``(a0 x0 + a2 x2) + (a1 x1 + a3 x3)``.

Flat layouts (offsets below): a state ``S_*``, a reference ``R_*`` (:class:`ReferencePoint`
holds its fields as views of one such array), the vehicle ``P_*``, the gains ``G_*`` and the
controller memory ``M_*`` (integrals, saturation and slack flags, the last attitude command,
the motor model), so that N worlds can later be a leading axis. ``cache=True`` keeps the
machine code in ``__pycache__`` (or ``NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

from slungenv.fma import dot3 as dot3_floats
from slungenv.fma import fma

# ------------------------------------------------------------------------------- layouts
# State S: what the controllers read of a (true or estimated) SlungState.
S_XL, S_VL, S_P, S_PD, S_R, S_OM, S_XQ, S_VQ = 0, 3, 6, 9, 12, 21, 24, 27
S_TEN, S_U, S_HAS_XQ, S_HAS_VQ, S_HAS_U = 30, 31, 35, 36, 37
S_SIZE = 38
# Reference R: ReferencePoint (t, the 3-vectors in reference._VEC3 order, f, R, tension, yaw).
R_T, R_XL, R_VL, R_AL, R_JL, R_SL = 0, 1, 4, 7, 10, 13
R_P, R_PD, R_PDD, R_XQ, R_VQ, R_AQ, R_JQ, R_SQ = 16, 19, 22, 25, 28, 31, 34, 37
R_F, R_FD, R_FDD, R_OM, R_OMD, R_M = 40, 43, 46, 49, 52, 55
R_FC, R_R, R_TEN, R_YAW = 58, 59, 68, 69
R_SIZE = 70
# Vehicle P (SystemParams).
P_MQ, P_ML, P_MT, P_L, P_G, P_J, P_A, P_AI, P_LO, P_HI, P_TAU = 0, 1, 2, 3, 4, 5, 14, 30, 46, 47, 48
P_SIZE = 49
# Gains G: a position loop block (PID, limits, tilt), then its attitude block.
G_KX, G_KV, G_KI, G_ILIM, G_IZONE, G_AMAX, G_TILT = 0, 3, 6, 9, 10, 11, 12
G_POS_SIZE = 13
G_KR, G_KW, G_TAU_EFF, G_TRACK, G_YAW_LIM = 0, 3, 6, 7, 8  # from the attitude block's start
G_ATT_SIZE = 9
G_LOOP_SIZE = G_POS_SIZE + G_ATT_SIZE
# Payload gains: its own loop block, then these, then the fallback's loop block.
G_MIN_LIFT, G_KP, G_KPD, G_PACC, G_CRATE, G_PCCORR, G_LAG, G_SLACK, G_TMIN, G_HOLD = range(
    G_LOOP_SIZE, G_LOOP_SIZE + 10
)
G_FALLBACK = G_LOOP_SIZE + 10
G_PAYLOAD_SIZE = G_FALLBACK + G_LOOP_SIZE
# Memory: a position loop (integral, saturated flag, last attitude command), the motor model
# (predicted state T, the state the last command started from, its decay a), the payload
# cascade (its loop, the fallback loop, the motors, slack memory and the last plan moment).
M_INT, M_SAT, M_HAS_RC, M_RC = 0, 3, 4, 5
M_LOOP_SIZE = 14
M_HAS_T, M_T, M_HAS_TNOW, M_TNOW, M_A = 0, 1, 5, 6, 10
M_MOTOR_SIZE = 11
M_QUAD_SIZE = M_LOOP_SIZE + M_MOTOR_SIZE
M_FB = M_LOOP_SIZE
M_MOT = 2 * M_LOOP_SIZE
M_SLACK, M_TAUT_T, M_HAS_LF, M_LF, M_HAS_PREV, M_PREV_T, M_PREV_M = range(
    M_MOT + M_MOTOR_SIZE, M_MOT + M_MOTOR_SIZE + 7
)
M_PAYLOAD_SIZE = M_PREV_M + 3
# Output O: ControlOutput's arrays and numbers.
O_F, O_M, O_U, O_FDES, O_MDES, O_FV, O_RC, O_OMC, O_OMDC = 0, 1, 4, 8, 9, 12, 15, 24, 27
O_EX, O_ER, O_SAT, O_MODE, O_PC, O_EP, O_NA = 30, 33, 36, 37, 38, 41, 44
O_SIZE = 45
# Status codes of the kernels (0: done).
BAD_ALLOC = 1  # allocation asked for a non-finite wrench (out[O_FDES], out[O_MDES:] hold it)
BAD_STATE = 2  # a state field is not finite


# ------------------------------------------------------------------------------- vectors
@numba.njit(cache=True, no_cfunc_wrapper=True)
def dot3(a, b):
    """a . b (3-tuples) in ddot's order."""
    return dot3_floats(a[0], a[1], a[2], b[0], b[1], b[2])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def rdot3(a, x):
    """Row a of a C-ordered matrix times x, in dgemv_t's order."""
    return fma(a[2], x[2], fma(a[0], x[0], a[1] * x[1]))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def norm(a):
    return math.sqrt(dot3(a, a))


# Helpers take array slices, not (array, offset): a constant offset would make numba compile
# one specialisation per literal value.
@numba.njit(cache=True, no_cfunc_wrapper=True)
def vec(x):
    """The 3-tuple of x[:3]."""
    return (x[0], x[1], x[2])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mat(x):
    """The row-major 9-tuple of x[:9]."""
    return (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mv(A, x):
    """A @ x for a C-ordered 3x3 A (row-major 9-tuple)."""
    return (
        rdot3((A[0], A[1], A[2]), x),
        rdot3((A[3], A[4], A[5]), x),
        rdot3((A[6], A[7], A[8]), x),
    )


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mtv(A, x):
    """A^T @ x (A row-major)."""
    return (
        dot3((A[0], A[3], A[6]), x),
        dot3((A[1], A[4], A[7]), x),
        dot3((A[2], A[5], A[8]), x),
    )


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mm(A, B, transpose_a):
    """A @ B, or A^T @ B when transpose_a (row-major 9-tuples)."""
    out = np.empty(9)
    for i in range(3):
        if transpose_a:
            a = (A[i], A[3 + i], A[6 + i])
        else:
            a = (A[3 * i], A[3 * i + 1], A[3 * i + 2])
        for j in range(3):
            out[3 * i + j] = dot3(a, (B[j], B[3 + j], B[6 + j]))
    return mat(out)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def perp(p, v):
    """v - (p . v) p."""
    s = dot3(p, v)
    return (v[0] - s * p[0], v[1] - s * p[1], v[2] - s * p[2])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def put(out, v):
    """out[:len(v)] = v."""
    for k in range(len(v)):
        out[k] = v[k]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def vee_diff(X, Y):
    """vee(X - Y) = 0.5 (S21 - S12, S02 - S20, S10 - S01) with S = X - Y."""
    return (
        0.5 * ((X[7] - Y[7]) - (X[5] - Y[5])),
        0.5 * ((X[2] - Y[2]) - (X[6] - Y[6])),
        0.5 * ((X[3] - Y[3]) - (X[1] - Y[1])),
    )


@numba.njit(cache=True, no_cfunc_wrapper=True)
def pmin(a, b):
    """Python's min(a, b) (the first on ties)."""
    return b if b < a else a


@numba.njit(cache=True, no_cfunc_wrapper=True)
def pmax(a, b):
    """Python's max(a, b) (the first on ties)."""
    return b if b > a else a


# ------------------------------------------------------------------------------- allocation
@register_jitable(cache=True, no_cfunc_wrapper=True)
def rdot4(a, i, x):
    """Row i of the C-ordered 4x4 matrix held flat in a, times the 4-vector x."""
    r = 4 * i
    return (a[r] * x[0] + a[r + 2] * x[2]) + (a[r + 1] * x[1] + a[r + 3] * x[3])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def wrench_into(A, u, w):
    """w = A u: the wrench [f, M] of the rotor thrusts u (A the allocation matrix, flat)."""
    x = (u[0], u[1], u[2], u[3])
    for i in range(4):
        w[i] = rdot4(A, i, x)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def allocate_into(Ai, lo, hi, f, m0, m1, m2, u):
    """Rotor thrusts ``u`` (4) for the wrench (f, m0, m1, m2) under the limits [lo, hi]:
    the saturation policy of :mod:`slungenv.control.allocation`. ``Ai`` is the inverse
    allocation matrix, flat (16). Returns True when the exact allocation left [lo, hi]."""
    b = np.empty(4)
    y = np.empty(4)
    d = np.empty(4)
    exact = True
    inside = True
    for i in range(4):
        r = 4 * i
        b[i] = Ai[r + 1] * m0 + Ai[r + 2] * m1
        y[i] = Ai[r + 3] * m2
        u[i] = Ai[r] * f + b[i] + y[i]
        if u[i] < lo or u[i] > hi:
            exact = False
        if u[i] < lo - 1e-12 or u[i] > hi + 1e-12:
            inside = False
    if inside:  # 1. exact (the 1e-12 band clipped onto the limits)
        for i in range(4):
            u[i] = pmin(pmax(u[i], lo), hi)
        return not exact
    c = f / 4.0  # collective per rotor (u_f is f/4 on each rotor for the X layout)
    span = hi - lo
    for i in range(4):
        d[i] = b[i] + y[i]
    bmin, bmax = _min4(b), _max4(b)
    if _max4(d) - _min4(d) > span:
        # 2. largest yaw scale s in [0, 1] with max(b + s y) - min(b + s y) <= span: one
        # linear condition (b_i - b_j) + s (y_i - y_j) <= span per rotor pair, so the bound is
        # the smallest root over the pairs whose spread grows with s (exact, no iteration).
        s = 1.0
        if bmax - bmin > span:
            s = 0.0
        else:
            for i in range(4):
                for j in range(4):
                    dy = y[i] - y[j]
                    if dy > 0.0:
                        s = pmin(s, (span - (b[i] - b[j])) / dy)
            s = pmax(s, 0.0)
        for i in range(4):
            d[i] = b[i] + s * y[i]
    if _max4(d) - _min4(d) > span + 1e-12:  # (the closed-form s may land 1 ulp beyond it)
        # 4. roll/pitch alone do not fit: scale them, collective mid-range.
        k = span / (bmax - bmin)
        for i in range(4):
            d[i] = k * b[i]
        c = lo - _min4(d)
    else:
        # 3. shift the collective into the feasible interval [lo - min d, hi - max d].
        c = pmin(pmax(c, lo - _min4(d)), hi - _max4(d))
    for i in range(4):
        u[i] = pmin(pmax(c + d[i], lo), hi)
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def allocate_finite(Ai, lo, hi, f, M, u):
    """allocate_into for a finite (f, M); False (u untouched) otherwise."""
    if not (math.isfinite(f) and math.isfinite(M[0]) and math.isfinite(M[1])):
        return False
    if not math.isfinite(M[2]):
        return False
    allocate_into(Ai, lo, hi, f, M[0], M[1], M[2], u)
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _min4(x):
    m = x[0]
    for i in range(1, 4):
        if x[i] < m:
            m = x[i]
    return m


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _max4(x):
    m = x[0]
    for i in range(1, 4):
        if x[i] > m:
            m = x[i]
    return m


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _finite4(x):
    return (
        math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2]) and math.isfinite(x[3])
    )


# ------------------------------------------------------------------------------- SO(3)
@numba.njit(cache=True, no_cfunc_wrapper=True)
def heading(yaw):
    """c1 = (cos yaw, sin yaw, 0)."""
    return (math.cos(yaw), math.sin(yaw), 0.0)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def wrap(a):
    """(a + pi) % (2 pi) - pi (numba's float % is Python's: fmod, then the divisor's sign)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


@numba.njit(cache=True, no_cfunc_wrapper=True)
def limit_tilt(b3, max_tilt):
    """b3 turned towards e3 to at most ``max_tilt`` from it; and whether it was."""
    if b3[2] >= math.cos(max_tilt):
        return b3, False
    nh = math.sqrt(fma(b3[1], b3[1], b3[0] * b3[0]))
    d0, d1 = (1.0, 0.0) if nh < 1e-12 else (b3[0] / nh, b3[1] / nh)
    s = math.sin(max_tilt)
    return (s * d0, s * d1, math.cos(max_tilt)), True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def rotation_from_b3(b3, yaw):
    """R_c = [b2 x b3, b2, b3] with b2 = b3 x c1 / ||.|| (row-major 9-tuple); a heading
    parallel to b3 is turned by 90 deg."""
    b2 = cross(b3, heading(yaw))
    n = norm(b2)
    if n < 1e-9:
        b2 = cross(b3, heading(yaw + math.pi / 2))
        n = norm(b2)
    b2 = (b2[0] / n, b2[1] / n, b2[2] / n)
    b1 = cross(b2, b3)
    return (b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2])


@numba.njit(cache=True, no_cfunc_wrapper=True)
def attitude_command(b3c, R, Rr, Om_r, Omd_r, yaw_r, track, yaw_lim):
    """(R_c, Omega_c, Omega_c_dot) for the thrust axis b3c (see attitude.attitude_command)."""
    if track:
        Rc = rotation_from_b3(b3c, yaw_r)
        Rrel = mm(Rc, Rr, True)
        return Rc, mv(Rrel, Om_r), mv(Rrel, Omd_r)
    psi = math.atan2(-R[1], R[4])  # heading of R: c1 parallel to b2 x e3
    d = wrap(yaw_r - psi)
    Rc = rotation_from_b3(b3c, psi + pmax(-yaw_lim, pmin(yaw_lim, d)))
    b3r = (Rr[2], Rr[5], Rr[8])
    w = mv(Rr, Om_r)
    w_perp = perp(b3r, w)
    e3 = (0.0, 0.0, 1.0)
    t1 = cross(Om_r, cross(Om_r, e3))
    t2 = cross(Omd_r, e3)
    b3dd = mv(Rr, (t1[0] + t2[0], t1[1] + t2[1], t1[2] + t2[2]))
    return Rc, mtv(Rc, w_perp), mtv(Rc, cross(b3r, b3dd))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _unit_derivs(v, vd, vdd, n):
    """u = v/n and its two derivatives from those of v (n = ||v||)."""
    u = (v[0] / n, v[1] / n, v[2] / n)
    nd = dot3(u, vd)
    ud = ((vd[0] - nd * u[0]) / n, (vd[1] - nd * u[1]) / n, (vd[2] - nd * u[2]) / n)
    ndd = dot3(ud, vd) + dot3(u, vdd)
    k = 2 * nd
    udd = (
        (vdd[0] - ndd * u[0] - k * ud[0]) / n,
        (vdd[1] - ndd * u[1] - k * ud[1]) / n,
        (vdd[2] - ndd * u[2] - k * ud[2]) / n,
    )
    return u, ud, udd


@numba.njit(cache=True, no_cfunc_wrapper=True)
def attitude_from_thrust(F, Fd, Fdd, yaw):
    """(status, R, Omega, Omega_dot, ||F||): the attitude pointing b3 along F(t) at constant
    yaw; status 1: ||F|| <= 1e-6, 2: F parallel to the heading (R etc. then zero)."""
    z9 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    z3 = (0.0, 0.0, 0.0)
    n = norm(F)
    if not n > 1e-6:
        return 1, z9, z3, z3, n
    b3, b3d, b3dd = _unit_derivs(F, Fd, Fdd, n)
    c1 = heading(yaw)
    w, wd, wdd = cross(b3, c1), cross(b3d, c1), cross(b3dd, c1)
    m = norm(w)
    if not m > 1e-9:
        return 2, z9, z3, z3, n
    b2, b2d, b2dd = _unit_derivs(w, wd, wdd, m)
    b1 = cross(b2, b3)
    p, q = cross(b2d, b3), cross(b2, b3d)
    b1d = (p[0] + q[0], p[1] + q[1], p[2] + q[2])
    p, q, r = cross(b2dd, b3), cross(b2d, b3d), cross(b2, b3dd)
    b1dd = (p[0] + 2 * q[0] + r[0], p[1] + 2 * q[1] + r[1], p[2] + 2 * q[2] + r[2])
    R = (b1[0], b2[0], b3[0], b1[1], b2[1], b3[1], b1[2], b2[2], b3[2])
    Rd = (b1d[0], b2d[0], b3d[0], b1d[1], b2d[1], b3d[1], b1d[2], b2d[2], b3d[2])
    Rdd = (b1dd[0], b2dd[0], b3dd[0], b1dd[1], b2dd[1], b3dd[1], b1dd[2], b2dd[2], b3dd[2])
    X = mm(R, Rd, True)
    Om = vee_diff(X, z9)
    H = (0.0, -Om[2], Om[1], Om[2], 0.0, -Om[0], -Om[1], Om[0], 0.0)
    Omd = vee_diff(mm(R, Rdd, True), mm(H, H, False))
    return 0, R, Om, Omd, n


@numba.njit(cache=True, no_cfunc_wrapper=True)
def so3_moment(J, kR, kW, R, Om, Rc, Omc, Omdc):
    """Lee (2010) attitude law, gains normalised by J: (M, e_R, e_Omega)."""
    RtRc = mm(R, Rc, True)
    e_R = vee_diff(mm(Rc, R, True), RtRc)
    e_R = (0.5 * e_R[0], 0.5 * e_R[1], 0.5 * e_R[2])
    w_c = mv(RtRc, Omc)
    e_W = (Om[0] - w_c[0], Om[1] - w_c[1], Om[2] - w_c[2])
    t = (
        -kR[0] * e_R[0] - kW[0] * e_W[0],
        -kR[1] * e_R[1] - kW[1] * e_W[1],
        -kR[2] * e_R[2] - kW[2] * e_W[2],
    )
    a = mv(J, t)
    g = cross(Om, mv(J, Om))
    c, h = cross(Om, w_c), mv(RtRc, Omdc)
    c = mv(J, (c[0] - h[0], c[1] - h[1], c[2] - h[2]))
    M = (a[0] + g[0] - c[0], a[1] + g[1] - c[1], a[2] + g[2] - c[2])
    return M, e_R, e_W


# ------------------------------------------------------------------------------- loops
@numba.njit(cache=True, no_cfunc_wrapper=True)
def position_feedback(G, e, ev, I, dt, frozen):
    """PID acceleration -k_x e - k_v e_v - k_i int e with anti-windup (gains.position_feedback)
    for a loop's gains G (layout G_KX ...); updates the integral I (3). Returns (a, capped)."""
    ki = vec(G[G_KI : G_KI + 3])
    if ki[0] > 0 or ki[1] > 0 or ki[2] > 0:
        run = not frozen and math.sqrt(dot3(e, e)) < G[G_IZONE]
        for i in range(3):
            if ki[i] > 0:
                v = I[i] + e[i] * dt if run else I[i]
                lim = G[G_ILIM] / ki[i]
                I[i] = pmin(pmax(v, -lim), lim)
            else:
                I[i] = pmin(pmax(I[i], -0.0), 0.0)
    a = (
        -G[G_KX] * e[0] - G[G_KV] * ev[0] - ki[0] * I[0],
        -G[G_KX + 1] * e[1] - G[G_KV + 1] * ev[1] - ki[1] * I[1],
        -G[G_KX + 2] * e[2] - G[G_KV + 2] * ev[2] - ki[2] * I[2],
    )
    n = norm(a)
    amax = G[G_AMAX]
    if n > amax:
        s = amax / n
        return (a[0] * s, a[1] * s, a[2] * s), True
    return a, False


@numba.njit(cache=True, no_cfunc_wrapper=True)
def allocate_checked(P, f, M, out):
    """Allocate (f, M) into out[O_U:]; out[O_F], out[O_M:] the wrench the thrusts make.
    Returns (status, whether saturation changed the wrench)."""
    if not (math.isfinite(f) and math.isfinite(M[0]) and math.isfinite(M[1])):
        return BAD_ALLOC, True
    if not math.isfinite(M[2]):
        return BAD_ALLOC, True
    u = out[O_U : O_U + 4]
    allocate_into(P[P_AI : P_AI + 16], P[P_LO], P[P_HI], f, M[0], M[1], M[2], u)
    w = out[O_F : O_F + 4]
    wrench_into(P[P_A : P_A + 16], u, w)
    sat = abs(w[0] - f) > 1e-6 * pmax(1.0, abs(f))
    for i in range(3):
        sat = sat or abs(w[1 + i] - M[i]) > 1e-7
    return 0, sat


@numba.njit(cache=True, no_cfunc_wrapper=True)
def motor_lead(P, tau_eff, mem, u_target, dt, has_meas, meas, u):
    """MotorLagInverse.command: rotor commands u (4) that drive the motor state towards
    u_target with time constant tau_eff; the motor model is mem (layout M_HAS_T ...). Returns
    (status, whether the lead was cut by the rotor limits)."""
    tau = P[P_TAU]
    if not (tau > 0 and tau_eff < tau):
        for i in range(4):
            u[i] = u_target[i]
            mem[M_T + i] = u_target[i]
        mem[M_HAS_T] = 1.0
        return 0, False
    a = math.exp(-dt / tau)
    T = np.empty(4)
    for i in range(4):
        if has_meas:
            T[i] = meas[i]
        elif mem[M_HAS_T] != 0.0:
            T[i] = mem[M_T + i]
        else:  # first call: assume on target
            T[i] = u_target[i]
    kappa = (1.0 - math.exp(-dt / tau_eff)) / (1.0 - a) if tau_eff > 0 else 1.0 / (1.0 - a)
    A = P[P_A : P_A + 16]
    WT, WU, W = np.empty(4), np.empty(4), np.empty(4)
    wrench_into(A, T, WT)
    wrench_into(A, u_target, WU)
    for i in range(4):
        W[i] = WT[i] + kappa * (WU[i] - WT[i])
    if not (_finite4(W)):
        for i in range(4):
            u[i] = W[i]  # (for the error message)
        return BAD_ALLOC, True
    allocate_into(P[P_AI : P_AI + 16], P[P_LO], P[P_HI], W[0], W[1], W[2], W[3], u)
    wrench_into(A, u, WU)
    cut = False
    for i in range(4):
        cut = cut or abs(WU[i] - W[i]) > 1e-6
    for i in range(4):
        mem[M_TNOW + i] = T[i]
        mem[M_T + i] = a * T[i] + (1.0 - a) * u[i]  # the motor state at the next step
    mem[M_HAS_TNOW] = 1.0
    mem[M_HAS_T] = 1.0
    mem[M_A] = a
    return 0, cut


@numba.njit(cache=True, no_cfunc_wrapper=True)
def check_state(S):
    """False when a state field (x_Q, v_Q when present) is not finite."""
    for i in range(S_TEN):
        if (i >= S_XQ and i < S_VQ and S[S_HAS_XQ] == 0.0) or (i >= S_VQ and S[S_HAS_VQ] == 0.0):
            continue
        if not math.isfinite(S[i]):
            return False
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def pack_state_into(S, x_L, v_L, p, p_dot, R, Om, x_Q, v_Q, tension, u):
    """Fill S (layout S_*) from a state's arrays (x_Q, v_Q, u may be None); False when a
    shape is wrong (the caller then takes its checked path)."""
    if x_L.shape[0] != 3 or v_L.shape[0] != 3 or p.shape[0] != 3 or p_dot.shape[0] != 3:
        return False
    if Om.shape[0] != 3 or R.shape[0] != 3 or R.shape[1] != 3:
        return False
    for i in range(3):
        S[S_XL + i], S[S_VL + i], S[S_P + i] = x_L[i], v_L[i], p[i]
        S[S_PD + i], S[S_OM + i] = p_dot[i], Om[i]
        for j in range(3):
            S[S_R + 3 * i + j] = R[i, j]
    S[S_HAS_XQ] = S[S_HAS_VQ] = S[S_HAS_U] = 0.0
    if x_Q is not None:
        if x_Q.shape[0] != 3:
            return False
        S[S_HAS_XQ] = 1.0
        for i in range(3):
            S[S_XQ + i] = x_Q[i]
    if v_Q is not None:
        if v_Q.shape[0] != 3:
            return False
        S[S_HAS_VQ] = 1.0
        for i in range(3):
            S[S_VQ + i] = v_Q[i]
    S[S_TEN] = tension
    if u is not None:
        if u.shape[0] != 4:
            return False
        S[S_HAS_U] = 1.0
        for i in range(4):
            S[S_U + i] = u[i]
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def quad_loop(S, REF, P, G, mem, mass, dt, out):
    """QuadrotorPositionLoop.compute: Lee (2010) position + attitude loop for the point mass
    ``mass`` at the quadrotor, gains G (a loop block), memory mem (M_INT ...); fills out.
    Returns the status."""
    xL, vL, p, pd = (
        vec(S[S_XL : S_XL + 3]),
        vec(S[S_VL : S_VL + 3]),
        vec(S[S_P : S_P + 3]),
        vec(S[S_PD : S_PD + 3]),
    )
    R, Om = mat(S[S_R : S_R + 9]), vec(S[S_OM : S_OM + 3])
    l, grav = P[P_L], P[P_G]
    if S[S_HAS_XQ] != 0.0:
        xQ = vec(S[S_XQ : S_XQ + 3])
    else:
        xQ = (xL[0] - l * p[0], xL[1] - l * p[1], xL[2] - l * p[2])
    if S[S_HAS_VQ] != 0.0:
        vQ = vec(S[S_VQ : S_VQ + 3])
    else:
        vQ = (vL[0] - l * pd[0], vL[1] - l * pd[1], vL[2] - l * pd[2])
    e = (xQ[0] - REF[R_XQ], xQ[1] - REF[R_XQ + 1], xQ[2] - REF[R_XQ + 2])
    ev = (vQ[0] - REF[R_VQ], vQ[1] - REF[R_VQ + 1], vQ[2] - REF[R_VQ + 2])
    a, sat = position_feedback(G, e, ev, mem[M_INT : M_INT + 3], dt, mem[M_SAT] != 0.0)
    aQ = vec(REF[R_AQ : R_AQ + 3])
    F = (
        mass * (a[0] + aQ[0] + grav * 0.0),
        mass * (a[1] + aQ[1] + grav * 0.0),
        mass * (a[2] + aQ[2] + grav * 1.0),
    )
    # Attitude command; commanded free fall keeps the last one.
    nF = norm(F)
    ga = G_POS_SIZE
    if nF < 1e-6:
        Rc = mat(mem[M_RC : M_RC + 9]) if mem[M_HAS_RC] != 0.0 else R
        Omc = (0.0, 0.0, 0.0)
        Omdc = Omc
        sat = True
    else:
        b3, tilted = limit_tilt((F[0] / nF, F[1] / nF, F[2] / nF), G[G_TILT])
        sat = sat or tilted
        # Point-mass flatness of the quadrotor path (the payload-unaware feed-forward).
        jQ, sQ = vec(REF[R_JQ : R_JQ + 3]), vec(REF[R_SQ : R_SQ + 3])
        Fr = (mass * (aQ[0] + grav * 0.0), mass * (aQ[1] + grav * 0.0), mass * (aQ[2] + grav))
        yaw = REF[R_YAW]
        st, Rr, Omr, Omdr, _ = attitude_from_thrust(
            Fr,
            (mass * jQ[0], mass * jQ[1], mass * jQ[2]),
            (mass * sQ[0], mass * sQ[1], mass * sQ[2]),
            yaw,
        )
        if st != 0:
            Rr = rotation_from_b3(b3, yaw)
        Rc, Omc, Omdc = attitude_command(
            b3, R, Rr, Omr, Omdr, yaw, G[ga + G_TRACK] != 0.0, G[ga + G_YAW_LIM]
        )
        put(mem[M_RC:], Rc)
        mem[M_HAS_RC] = 1.0
    f_des, Md, eR = _thrust_and_moment(P, G, ga, F, R, Om, Rc, Omc, Omdc)
    return _allocate_and_record(P, f_des, Md, sat, F, Rc, Omc, Omdc, e, eR, 0.0, mem, out)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _thrust_and_moment(P, G, ga, F, R, Om, Rc, Omc, Omdc):
    """Collective ``F . b3`` and the SO(3) moment towards ``Rc`` (attitude gains at ``ga``):
    ``(f_des, M_des, e_R)``, the common tail of both position loops."""
    f_des = dot3(F, (R[2], R[5], R[8]))
    Md, eR, _ = so3_moment(
        mat(P[P_J : P_J + 9]),
        vec(G[ga + G_KR : ga + G_KR + 3]),
        vec(G[ga + G_KW : ga + G_KW + 3]),
        R,
        Om,
        Rc,
        Omc,
        Omdc,
    )
    return f_des, Md, eR


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _allocate_and_record(P, f_des, Md, sat, F, Rc, Omc, Omdc, e, eR, mode, mem, out):
    """Allocate the wrench into ``out`` and record the loop's command there (ControlOutput's
    fields) and its saturation in ``mem``; returns the allocation status."""
    out[O_FDES] = f_des
    put(out[O_MDES:], Md)
    st, msat = allocate_checked(P, f_des, Md, out)
    if st != 0:
        return st
    mem[M_SAT] = 1.0 if (sat or msat) else 0.0
    put(out[O_FV:], F)
    put(out[O_RC:], Rc)
    put(out[O_OMC:], Omc)
    put(out[O_OMDC:], Omdc)
    put(out[O_EX:], e)
    put(out[O_ER:], eR)
    out[O_SAT] = mem[M_SAT]
    out[O_MODE] = mode
    return 0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _lead_motors(S, P, tau_eff, mem, dt, out):
    """Lead out[O_U:] through the motor model mem (MotorLagInverse)."""
    ut = out[O_U : O_U + 4].copy()
    st, _ = motor_lead(P, tau_eff, mem, ut, dt, S[S_HAS_U] != 0.0, S[S_U : S_U + 4], out[O_U:])
    if st != 0:  # the led wrench, for the error message
        out[O_FDES] = out[O_U]
        for i in range(3):
            out[O_MDES + i] = out[O_U + 1 + i]
    return st


@numba.njit(cache=True, no_cfunc_wrapper=True)
def quad_compute(S, REF, P, G, mem, mass, dt, out):
    """QuadrotorController.compute (memory layout M_QUAD_SIZE)."""
    if not check_state(S):
        return BAD_STATE
    st = quad_loop(S, REF, P, G, mem, mass, dt, out)
    if st != 0:
        return st
    return _lead_motors(S, P, G[G_POS_SIZE + G_TAU_EFF], mem[M_LOOP_SIZE:], dt, out)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def payload_law(S, REF, P, G, mem, dt, out):
    """The payload cascade of payload.py (memory layout M_PAYLOAD_SIZE); fills out."""
    mQ, mT, l, grav = P[P_MQ], P[P_MT], P[P_L], P[P_G]
    mQl = mQ * l
    xL, vL, p = vec(S[S_XL : S_XL + 3]), vec(S[S_VL : S_VL + 3]), vec(S[S_P : S_P + 3])
    R, Om = mat(S[S_R : S_R + 9]), vec(S[S_OM : S_OM + 3])
    pd = perp(p, vec(S[S_PD : S_PD + 3]))
    pd2 = dot3(pd, pd)

    # Payload position PID -> A.
    e_x = (xL[0] - REF[R_XL], xL[1] - REF[R_XL + 1], xL[2] - REF[R_XL + 2])
    e_v = (vL[0] - REF[R_VL], vL[1] - REF[R_VL + 1], vL[2] - REF[R_VL + 2])
    a_fb, sat = position_feedback(G, e_x, e_v, mem[M_INT : M_INT + 3], dt, mem[M_SAT] != 0.0)
    aL = vec(REF[R_AL : R_AL + 3])
    a2 = a_fb[2] + aL[2]
    lift_min = (G[G_MIN_LIFT] - 1.0) * grav
    if a2 < lift_min:  # keep pulling up on the cable
        a2 = lift_min
        sat = True
    # Direction from the commanded specific force alone; the centripetal term only enters
    # the normal force (identical to MODEL.md when p = p_c).
    A0 = (mT * (a_fb[0] + aL[0] + grav * 0.0), mT * (a_fb[1] + aL[1] + grav * 0.0))
    A0 = (A0[0], A0[1], mT * (a2 + grav * 1.0))
    c = mQl * pd2
    A = (A0[0] + c * p[0], A0[1] + c * p[1], A0[2] + c * p[2])
    nA = norm(A0)

    # Cable command and its rates.
    rp = vec(REF[R_P : R_P + 3])
    w_ref = cross(rp, vec(REF[R_PD : R_PD + 3]))
    dw_ref = cross(rp, vec(REF[R_PDD : R_PDD + 3]))
    if nA < 1e-6 * mT * grav:
        p_c, w_c, dw_c = rp, w_ref, dw_ref
        sat = True
    else:
        p_c = (-A0[0] / nA, -A0[1] / nA, -A0[2] / nA)
        if G[G_PCCORR] != 0.0 and not sat:
            # First-order rate of p_c = -A0/|A0| (payload.py's docstring).
            s = dot3(A0, p)
            aLe = (s * p[0] / mT - grav * 0.0, s * p[1] / mT - grav * 0.0, s * p[2] / mT - grav)
            e_a = (aLe[0] - aL[0], aLe[1] - aL[1], aLe[2] - aL[2])
            jL = vec(REF[R_JL : R_JL + 3])
            A0d = (
                mT * (-G[G_KX] * e_v[0] - G[G_KV] * e_a[0] - G[G_KI] * e_x[0] + jL[0]),
                mT * (-G[G_KX + 1] * e_v[1] - G[G_KV + 1] * e_a[1] - G[G_KI + 1] * e_x[1] + jL[1]),
                mT * (-G[G_KX + 2] * e_v[2] - G[G_KV + 2] * e_a[2] - G[G_KI + 2] * e_x[2] + jL[2]),
            )
            q = perp(p_c, A0d)
            w_c = cross(p_c, (-q[0] / nA, -q[1] / nA, -q[2] / nA))
        else:
            w_c = perp(p_c, w_ref)
        dw_c = perp(p_c, dw_ref)

    e_p = cross(p, cross(p, p_c))
    q = cross(w_c, p)
    e_pd = (pd[0] - q[0], pd[1] - q[1], pd[2] - q[2])
    # Nested saturation: the P part never asks for more than cable_rate_max of swing rate
    # (a saturated PD sum would lose its damping), then the total.
    kp, kpd = G[G_KP], G[G_KPD]
    u_p = (kp * e_p[0], kp * e_p[1], kp * e_p[2])
    n_p = norm(u_p)
    if n_p > kpd * G[G_CRATE]:
        s = kpd * G[G_CRATE] / n_p
        u_p = (u_p[0] * s, u_p[1] * s, u_p[2] * s)
        sat = True
    pa = (u_p[0] + kpd * e_pd[0], u_p[1] + kpd * e_pd[1], u_p[2] + kpd * e_pd[2])
    n_pd = norm(pa)
    if n_pd > G[G_PACC]:  # large cable errors: bounded swing-back effort
        s = G[G_PACC] / n_pd
        pa = (pa[0] * s, pa[1] * s, pa[2] * s)
        sat = True
    sA = dot3(A, p)
    cw = mQl * dot3(p, w_c)
    x = cross(p, pd)
    y = cross(dw_c, p)
    F = (
        sA * p[0] + mQl * pa[0] - cw * x[0] - mQl * y[0],
        sA * p[1] + mQl * pa[1] - cw * x[1] - mQl * y[1],
        sA * p[2] + mQl * pa[2] - cw * x[2] - mQl * y[2],
    )

    # Attitude command.
    ga = G_POS_SIZE
    nF = norm(F)
    if nF < 1e-6:  # no thrust direction: hold the last attitude command
        Rc = mat(mem[M_RC : M_RC + 9]) if mem[M_HAS_RC] != 0.0 else R
        Omc = (0.0, 0.0, 0.0)
        Omdc = Omc
        sat = True
    else:
        b3c, tilted = limit_tilt((F[0] / nF, F[1] / nF, F[2] / nF), G[G_TILT])
        sat = sat or tilted
        Rc, Omc, Omdc = attitude_command(
            b3c,
            R,
            mat(REF[R_R : R_R + 9]),
            vec(REF[R_OM : R_OM + 3]),
            vec(REF[R_OMD : R_OMD + 3]),
            REF[R_YAW],
            G[ga + G_TRACK] != 0.0,
            G[ga + G_YAW_LIM],
        )
    put(mem[M_RC:], Rc)
    mem[M_HAS_RC] = 1.0
    f_des, Md, eR = _thrust_and_moment(P, G, ga, F, R, Om, Rc, Omc, Omdc)

    # Lead the feed-forward by the motor lag.
    lag = G[G_LAG]
    if lag > 0:
        tau, tau_eff = P[P_TAU], G[ga + G_TAU_EFF]
        lead = lag * ((tau_eff if (tau > 0 and tau_eff < tau) else tau) + 0.5 * dt)
        Fr = vec(REF[R_F : R_F + 3])
        nFr = norm(Fr)
        f_dot_ff = dot3(Fr, vec(REF[R_FD : R_FD + 3])) / nFr if nFr > 0 else 0.0
        Mdot = (0.0, 0.0, 0.0)
        if mem[M_HAS_PREV] != 0.0:
            h = REF[R_T] - mem[M_PREV_T]
            if 0 < h <= 3 * dt + 1e-12:
                Mdot = (
                    (REF[R_M] - mem[M_PREV_M]) / h,
                    (REF[R_M + 1] - mem[M_PREV_M + 1]) / h,
                    (REF[R_M + 2] - mem[M_PREV_M + 2]) / h,
                )
        f_des += lead * f_dot_ff
        Md = (Md[0] + lead * Mdot[0], Md[1] + lead * Mdot[1], Md[2] + lead * Mdot[2])
    _remember_plan(REF, mem)

    st = _allocate_and_record(P, f_des, Md, sat, F, Rc, Omc, Omdc, e_x, eR, 1.0, mem, out)
    if st != 0:
        return st
    mem[M_HAS_LF] = 1.0
    mem[M_LF] = out[O_F]
    put(out[O_PC:], p_c)
    put(out[O_EP:], e_p)
    out[O_NA] = nA
    return 0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _remember_plan(REF, mem):
    mem[M_HAS_PREV] = 1.0
    mem[M_PREV_T] = REF[R_T]
    for i in range(3):
        mem[M_PREV_M + i] = REF[R_M + i]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def payload_compute(S, REF, P, G, mem, dt, out):
    """PayloadController.compute: slack detection and hysteresis, the payload law or the
    quadrotor fallback, then the motor lead. Returns the status."""
    if not check_state(S):
        return BAD_STATE
    # Thrust estimate: the motor state when given, else the last command (or the plan's).
    u = S[S_U : S_U + 4]
    if S[S_HAS_U] != 0.0 and _finite4(u):
        f_est = ((u[0] + u[1]) + u[2]) + u[3]
    else:
        f_est = mem[M_LF] if mem[M_HAS_LF] != 0.0 else REF[R_FC]
    # Slack when the quadrotor-payload distance is short of l; without x_Q, when the tension
    # (given, or the taut model's at the current thrust) is <= tension_min.
    if S[S_HAS_XQ] != 0.0:
        d = (S[S_XL] - S[S_XQ], S[S_XL + 1] - S[S_XQ + 1], S[S_XL + 2] - S[S_XQ + 2])
        slack = norm(d) < P[P_L] - G[G_SLACK]
    else:
        T = S[S_TEN]
        if not math.isfinite(T):
            F = (f_est * S[S_R + 2], f_est * S[S_R + 5], f_est * S[S_R + 8])
            p, pd = vec(S[S_P : S_P + 3]), vec(S[S_PD : S_PD + 3])
            T = P[P_ML] / P[P_MT] * (P[P_MQ] * P[P_L] * dot3(pd, pd) - dot3(p, F))
        slack = T <= G[G_TMIN]
    if slack:
        mem[M_SLACK], mem[M_TAUT_T] = 1.0, 0.0
    elif mem[M_SLACK] != 0.0:
        mem[M_TAUT_T] += dt
        if mem[M_TAUT_T] >= G[G_HOLD]:
            mem[M_SLACK] = 0.0
    if mem[M_SLACK] != 0.0:
        st = quad_loop(S, REF, P, G[G_FALLBACK:], mem[M_FB:], P[P_MT], dt, out)
        if st != 0:
            return st
        mem[M_HAS_LF] = 1.0
        mem[M_LF] = out[O_F]
        _remember_plan(REF, mem)
    else:
        st = payload_law(S, REF, P, G, mem, dt, out)
        if st != 0:
            return st
    return _lead_motors(S, P, G[G_POS_SIZE + G_TAU_EFF], mem[M_MOT:], dt, out)


# ------------------------------------------------------------------------------- rate loop
# Rate loop C: the vehicle (P_*), then its gains, lead and motor model.
C_K, C_KAPPA, C_A, C_ACTIVE, C_HAS_T, C_T = (
    P_SIZE,
    P_SIZE + 3,
    P_SIZE + 4,
    P_SIZE + 5,
    P_SIZE + 6,
    P_SIZE + 7,
)
C_SIZE = C_T + 4


@numba.njit(cache=True, no_cfunc_wrapper=True)
def rate_loop(C, f, c0, c1, c2, w0, w1, w2):
    """One step of the ctbr rate loop (envs.actions.RateLoop) on its array C (layout C_*,
    the predicted motor states updated in place): (u0, u1, u2, u3, whether a limit cut in)."""
    J = mat(C[P_J : P_J + 9])
    w = (w0, w1, w2)
    e = (C[C_K] * (c0 - w0), C[C_K + 1] * (c1 - w1), C[C_K + 2] * (c2 - w2))
    Je, g = mv(J, e), cross(w, mv(J, w))  # J k e + Omega x J Omega
    lo, hi = C[P_LO], C[P_HI]
    Ai = C[P_AI : P_AI + 16]
    u = np.empty(4)
    sat = allocate_into(Ai, lo, hi, f, Je[0] + g[0], Je[1] + g[1], Je[2] + g[2], u)
    if C[C_ACTIVE] != 0.0:
        kappa, a = C[C_KAPPA], C[C_A]
        has_T = C[C_HAS_T] != 0.0
        t = np.empty(4)
        inside = True
        for i in range(4):
            t[i] = C[C_T + i] if has_T else u[i]  # first call: on target
            u[i] = t[i] + kappa * (u[i] - t[i])
            inside = inside and lo <= u[i] <= hi
        if not inside:
            W = np.empty(4)
            wrench_into(C[P_A : P_A + 16], u, W)
            allocate_into(Ai, lo, hi, W[0], W[1], W[2], W[3], u)
            sat = True
        b = 1.0 - a
        for i in range(4):
            C[C_T + i] = a * t[i] + b * u[i]
        C[C_HAS_T] = 1.0
    return u[0], u[1], u[2], u[3], sat


# ------------------------------------------------------------------------------- reference
@numba.njit(cache=True, no_cfunc_wrapper=True)
def check_reference_rotation(REF):
    """-1 when REF's R is a rotation to np.allclose(R^T R, I, atol=1e-6), else R_R."""
    RtR = mm(mat(REF[R_R : R_R + 9]), mat(REF[R_R : R_R + 9]), True)
    for i in range(3):
        for j in range(3):
            eye = 1.0 if i == j else 0.0
            if not abs(RtR[3 * i + j] - eye) <= 1e-6 + 1e-5 * eye:
                return R_R
    return -1


@numba.njit(cache=True, no_cfunc_wrapper=True)
def force_reference_into(out, D, g, mQ, l0, mT0, l, mT, m_L):
    """``out`` = the packed reference ``D`` (flattened for the nominal ``m_Q l0``, ``m_T0``) with
    its force level for the payload mass ``m_L`` and cable length ``l`` (``m_T = m_Q + m_L``):
    ``x_Q`` .. ``s_Q``, ``F`` and its two derivatives, the collective ``|F|`` and the tension
    ``m_L |a_L + g e3|``, the formulas of :func:`~slungenv.control.reference.reference_for_model`
    in numpy's elementwise order (the norms' sums as :func:`~slungenv.fma.dot3`)."""
    for i in range(R_SIZE):
        out[i] = D[i]
    mQl, mQl0 = mQ * l, mQ * l0
    u = np.empty(3)
    F = np.empty(3)
    for i in range(3):
        u[i] = D[R_AL + i] + g * (1.0 if i == 2 else 0.0)  # a_L + g e3 (signed zeros kept)
        p3 = (mT0 * D[R_JL + i] - D[R_FD + i]) / mQl0  # p's 3rd and 4th derivatives
        p4 = (mT0 * D[R_SL + i] - D[R_FDD + i]) / mQl0
        F[i] = mT * u[i] - mQl * D[R_PDD + i]
        out[R_F + i] = F[i]
        out[R_FD + i] = mT * D[R_JL + i] - mQl * p3
        out[R_FDD + i] = mT * D[R_SL + i] - mQl * p4
        out[R_XQ + i] = D[R_XL + i] - l * D[R_P + i]
        out[R_VQ + i] = D[R_VL + i] - l * D[R_PD + i]
        out[R_AQ + i] = D[R_AL + i] - l * D[R_PDD + i]
        out[R_JQ + i] = D[R_JL + i] - l * p3
        out[R_SQ + i] = D[R_SL + i] - l * p4
    out[R_FC] = math.sqrt(dot3_floats(F[0], F[1], F[2], F[0], F[1], F[2]))
    out[R_TEN] = m_L * math.sqrt(dot3_floats(u[0], u[1], u[2], u[0], u[1], u[2]))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def check_reference(REF):
    """-1 when the packed reference is finite and R a rotation, else the index of the first
    bad entry (R_R for a non-rotation)."""
    for i in range(R_SIZE):
        if not math.isfinite(REF[i]):
            return i
    return check_reference_rotation(REF)


def pack_params(params) -> np.ndarray:
    """The vehicle's flat array P."""
    P = np.empty(P_SIZE)
    P[P_MQ], P[P_ML], P[P_MT], P[P_L], P[P_G] = (
        params.m_Q,
        params.m_L,
        params.m_total,
        params.l,
        params.g,
    )
    P[P_J : P_J + 9] = np.asarray(params.J, dtype=float).ravel()
    A = np.asarray(params.allocation_matrix, dtype=float)
    P[P_A : P_A + 16] = A.ravel()
    P[P_AI : P_AI + 16] = np.linalg.inv(A).ravel()
    P[P_LO], P[P_HI], P[P_TAU] = params.thrust_min, params.thrust_max, params.motor_tau
    return P
