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

import math
from collections.abc import Sequence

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
    if M.shape != (3,):
        raise ValueError(f"allocate needs finite f and M of shape (3,), got f={f!r}, M={M!r}")
    m0, m1, m2 = M.tolist()
    f = float(f)
    if not (math.isfinite(f) and math.isfinite(m0) and math.isfinite(m1) and math.isfinite(m2)):
        raise ValueError(f"allocate needs finite f and M of shape (3,), got f={f!r}, M={M!r}")
    rows = (allocation_inverse(params) if Ainv is None else Ainv).tolist()
    return np.array(allocate_floats(rows, params.thrust_min, params.thrust_max, f, m0, m1, m2))


def allocate_floats(
    rows: Sequence[Sequence[float]],
    lo: float,
    hi: float,
    f: float,
    m0: float,
    m1: float,
    m2: float,
) -> list[float]:
    """:func:`allocate` on Python floats, unchecked: ``rows`` the inverse allocation matrix as
    nested lists, ``lo``/``hi`` the rotor limits, ``f`` and ``(m0, m1, m2)`` finite. For loops
    that already hold floats (the ctbr rate loop, at every physics step), where numpy's
    per-call cost on 4-vectors would be most of the work."""
    u_rp = [r[1] * m0 + r[2] * m1 for r in rows]
    u_y = [r[3] * m2 for r in rows]
    u = [r[0] * f + b + y for r, b, y in zip(rows, u_rp, u_y, strict=True)]
    if min(u) >= lo - 1e-12 and max(u) <= hi + 1e-12:
        return [min(max(ui, lo), hi) for ui in u]
    c = f / 4.0  # collective per rotor (u_f is f/4 on each rotor for the X layout)
    b4, y4 = u_rp, u_y
    span = hi - lo
    # 2. largest yaw scale s in [0, 1] with max(base + s u_y) - min(base + s u_y) <= span:
    # one linear condition (b_i - b_j) + s (y_i - y_j) <= span per rotor pair, so the bound is
    # the smallest root over the pairs whose spread grows with s (exact, no iteration).
    s = 1.0
    d = [b + y for b, y in zip(b4, y4, strict=True)]
    if max(d) - min(d) > span:
        if max(b4) - min(b4) > span:
            s = 0.0
        else:
            for i in range(4):
                for j in range(4):
                    dy = y4[i] - y4[j]
                    if dy > 0.0:
                        s = min(s, (span - (b4[i] - b4[j])) / dy)
            s = max(s, 0.0)
        d = [b + s * y for b, y in zip(b4, y4, strict=True)]
    if max(d) - min(d) > span + 1e-12:  # (the closed-form s may land 1 ulp beyond the bound)
        # 4. roll/pitch alone do not fit: scale them, collective mid-range.
        k = span / (max(b4) - min(b4))
        d = [k * b for b in b4]
        c = lo - min(d)
    else:
        # 3. shift the collective into the feasible interval [lo - min d, hi - max d].
        c = min(max(c, lo - min(d)), hi - max(d))
    return [min(max(c + di, lo), hi) for di in d]
