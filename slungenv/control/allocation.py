"""Motor allocation: collective thrust and body moments -> 4 rotor thrusts, with saturation.

Saturation policy (``allocate``), in order of priority, because attitude is what keeps the
vehicle (and so the payload) controllable:
1. exact allocation if every rotor stays within [thrust_min, thrust_max];
2. otherwise the yaw moment is scaled down (yaw matters least for the payload);
3. then the collective thrust is shifted so the roll/pitch differential fits;
4. only if roll/pitch alone cannot fit are they scaled down too, collective set mid-range.
The result always lies within the limits and is finite for finite inputs.
"""

from __future__ import annotations

import numpy as np

from slungenv.params import SystemParams


def allocation_inverse(params: SystemParams) -> np.ndarray:
    """Inverse of :attr:`SystemParams.allocation_matrix` (4x4)."""
    return np.linalg.inv(params.allocation_matrix)


def wrench_from_thrusts(params: SystemParams, thrusts: np.ndarray) -> np.ndarray:
    """[f, Mx, My, Mz] produced by the 4 rotor thrusts."""
    return params.allocation_matrix @ np.asarray(thrusts, dtype=float)


def allocate(
    params: SystemParams, f: float, M: np.ndarray, Ainv: np.ndarray | None = None
) -> np.ndarray:
    """Rotor thrusts [N] for collective thrust ``f`` [N] and body moment ``M`` [N m].

    Raises ValueError for non-finite input. See the module docstring for the saturation policy.
    """
    M = np.asarray(M, dtype=float)
    if not (np.isfinite(f) and M.shape == (3,) and np.isfinite(M).all()):
        raise ValueError(f"allocate needs finite f and M of shape (3,), got f={f!r}, M={M!r}")
    if Ainv is None:
        Ainv = allocation_inverse(params)
    lo, hi = params.thrust_min, params.thrust_max
    u_f = Ainv[:, 0] * f
    u_rp = Ainv[:, 1:3] @ M[:2]
    u_y = Ainv[:, 3] * M[2]
    u = u_f + u_rp + u_y
    if (u >= lo - 1e-12).all() and (u <= hi + 1e-12).all():  # ndarray methods: per-step path
        return u.clip(lo, hi)
    # Collective per rotor (u_f is f/4 on each rotor for the X layout).
    c = f / 4.0
    base = u_rp
    # 2. largest yaw scale s in [0, 1] such that some collective fits: max(base + s u_y) - min(...) <= hi - lo
    span = hi - lo
    s = 1.0
    if np.ptp(base + u_y) > span:
        # ptp is convex in s; bisection on the monotone feasibility is exact enough (1e-6).
        a, b = 0.0, 1.0
        if np.ptp(base) > span:
            b = 0.0
        else:
            for _ in range(40):
                m = 0.5 * (a + b)
                if np.ptp(base + m * u_y) <= span:
                    a = m
                else:
                    b = m
            b = a
        s = b
    d = base + s * u_y
    if np.ptp(d) > span:
        # 4. roll/pitch alone do not fit: scale them, collective mid-range.
        k = span / np.ptp(base)
        d = k * base
        c = lo - d.min()
        return np.clip(c + d, lo, hi)
    # 3. shift the collective into the feasible interval [lo - min d, hi - max d].
    c = float(np.clip(c, lo - d.min(), hi - d.max()))
    return np.clip(c + d, lo, hi)
