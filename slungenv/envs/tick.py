"""The compiled tail of an env step (:meth:`SlungEnv.step_steps
<slungenv.envs.base.SlungEnv.step_steps>`): after the control period, one call writes the
command's record (its wrench in the controllers' output layout, ``kernels.O_*``: what the state
source is told was commanded), the flight log's command row, and the reward
(:func:`~slungenv.envs.reward.step_reward`)."""

from __future__ import annotations

import numba
import numpy as np

from slungenv.control import kernels as K
from slungenv.control.kernels import wrench_into
from slungenv.envs.reward import step_reward


@numba.njit(cache=True, no_cfunc_wrapper=True)
def step_tail(
    A, u, saturated, mode, out, log_u, log_f, log_M, log_sat, log_mode, k, terms, w, dt, x_L,
    x_ref, p, p_ref, u_hover, u_span, action, prev_action, slack, wp_points, wp_next, crashed,
    finite,
):  # fmt: skip
    """The rotor commands ``u`` sent this step (``saturated``, ``mode``: 1 payload cascade, 0
    otherwise) into ``out`` (``O_SIZE``: their wrench ``A u`` as ``f``, ``M`` and as the desired
    ones, ``u``, the identity ``R_c``, the rest 0) and into row ``k`` of the log's command
    columns; returns :func:`~slungenv.envs.reward.step_reward` of the remaining arguments (the
    reward and the next waypoint)."""
    wv = np.empty(4)
    wrench_into(A, u, wv)
    for i in range(out.shape[0]):
        out[i] = 0.0
    out[K.O_F] = wv[0]
    out[K.O_FDES] = wv[0]
    for i in range(3):
        out[K.O_M + i] = wv[1 + i]
        out[K.O_MDES + i] = wv[1 + i]
        out[K.O_RC + 4 * i] = 1.0
    for i in range(4):
        out[K.O_U + i] = u[i]
        log_u[k, i] = u[i]
    out[K.O_SAT] = 1.0 if saturated else 0.0
    out[K.O_MODE] = mode
    log_f[k] = wv[0]
    for i in range(3):
        log_M[k, i] = wv[1 + i]
    log_sat[k] = saturated
    log_mode[k] = mode
    return step_reward(
        terms, w, dt, x_L, x_ref, p, p_ref, u, u_hover, u_span, action, prev_action, slack,
        wp_points, wp_next, crashed, finite,
    )  # fmt: skip


__all__ = ["step_tail"]
