"""Motor allocation: collective thrust and body moments -> 4 rotor thrusts, with saturation.

Saturation policy (``allocate``), in order of priority, because attitude is what keeps the
vehicle (and so the payload) controllable:
1. exact allocation if every rotor stays within [thrust_min, thrust_max];
2. otherwise the yaw moment is scaled down (yaw matters least for the payload);
3. then the collective thrust is shifted so the roll/pitch differential fits;
4. only if roll/pitch alone cannot fit are they scaled down too, collective set mid-range.
The result always lies within the limits and is finite for finite inputs. One compiled
implementation (:func:`slungenv.control.kernels.allocate_into`) serves the controllers, the
simulator's wrench input and the env's rate loop.
"""

from __future__ import annotations

import numpy as np

from slungenv.control import kernels as K
from slungenv.params import SystemParams


def allocation_inverse(params: SystemParams) -> np.ndarray:
    """Inverse of :attr:`SystemParams.allocation_matrix` (4x4)."""
    return np.linalg.inv(params.allocation_matrix)


def wrench_from_thrusts(params: SystemParams, thrusts: np.ndarray) -> np.ndarray:
    """[f, Mx, My, Mz] produced by the 4 rotor thrusts (the controllers' compiled
    :func:`~slungenv.control.kernels.wrench_into`); ``thrusts`` (4,), or (4, N) for N
    commands as columns (then (4, N))."""
    u = np.asarray(thrusts, dtype=float)
    if u.ndim not in (1, 2) or u.shape[0] != 4:
        raise ValueError(f"thrusts must have shape (4,) or (4, N), got shape {u.shape}")
    A = np.ascontiguousarray(params.allocation_matrix, dtype=float).reshape(16)
    cols = np.ascontiguousarray(u.reshape(4, -1).T)
    w = np.empty((cols.shape[0], 4))
    for i in range(cols.shape[0]):
        K.wrench_into(A, cols[i], w[i])
    return w[0] if u.ndim == 1 else np.ascontiguousarray(w.T)


def allocate(
    params: SystemParams, f: float, M: np.ndarray, Ainv: np.ndarray | None = None
) -> np.ndarray:
    """Rotor thrusts [N] for collective thrust ``f`` [N] and body moment ``M`` [N m].

    Raises ValueError for non-finite input. See the module docstring for the saturation policy;
    the policy is :func:`slungenv.control.kernels.allocate_into`.
    """
    Mv = np.asarray(M, dtype=float)
    Ai = allocation_inverse(params) if Ainv is None else Ainv
    u = np.empty(4)
    if Mv.shape != (3,) or not K.allocate_finite(
        np.reshape(Ai, 16), params.thrust_min, params.thrust_max, float(f), Mv, u
    ):
        raise ValueError(f"allocate needs finite f and M of shape (3,), got f={f!r}, M={M!r}")
    return u
