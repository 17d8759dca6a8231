"""Reward of the slungenv environments: named terms that sum to the reward.

Per control step of length ``dt`` (so an episode's return does not depend on the control rate):

===============  ===========================================================================
term             value
===============  ===========================================================================
``tracking``     ``+w_tracking exp(-(|x_L - x_L,ref| / tracking_scale)^2) dt``
``proximity``    ``+w_proximity (1 - min(|x_L - x_L,ref|, proximity_cap) / proximity_cap) dt``:
                 a linear pull towards the reference that keeps its slope metres away, where
                 the tracking term is flat (off by default; the from-scratch RL baselines turn
                 it on). Positive and bounded like ``tracking``, so surviving far away is still
                 worth more than crashing: a negative distance penalty teaches a policy that
                 has drifted off to end the episode early
``waypoint``     ``+w_waypoint`` for each waypoint the payload passes this step (within
                 ``waypoint_radius`` of it, in order; the start point does not count)
``effort``       ``-w_effort mean_i(((u_i - u_hover) / (u_max - u_min))^2) dt``, u = commanded
                 rotor thrusts
``smoothness``   ``-w_smoothness mean_j((a_j - a_prev,j)^2 / 4) dt``, a = normalised action
``swing``        ``-w_swing max(0, angle(p, p_ref) - swing_tolerance) dt``: swing beyond the
                 plan's own cable angle (the swing task plans large angles on purpose)
``slack``        ``-w_slack dt`` when the cable is slack at the end of the step
``crash``        ``-w_crash`` on the step that ends the episode by a crash
===============  ===========================================================================

The tracking term is positive and bounded, so surviving is worth more than crashing early; the
crash penalty adds a fixed price. All terms use the ground truth (the reward is the task's
measure, not something the vehicle senses).

The terms have one implementation, ``_reward_into`` (numba, no fastmath, sums left to right as
``np.sum`` does on rows this short; inlined into every entry kernel): :func:`reward_row` fills one
world's 8 terms, :func:`reward_terms_batch` ``N`` worlds' ``(N, 8)`` array in one compiled loop,
:func:`reward_terms` is the wrapper that returns the terms by name, and :func:`step_reward` is
the env's whole per-step reward in one call (the waypoints passed, the thrust deviation, the
terms and their sum). Weights enter the
kernels as :meth:`RewardWeights.as_array` (the fields in declaration order). ``exp`` and
``arccos`` are libm's (numpy's own SIMD versions, which the numpy formulas used, differ from
them in the last bit now and then: the ``tracking`` and ``swing`` terms).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

import numba
import numpy as np
from numba.core.errors import TypingError
from numba.extending import register_jitable

from slungenv.fma import dot3
from slungenv.world.metrics import ARENA_HALF_SIZE

REWARD_TERMS = (
    "tracking",
    "proximity",
    "waypoint",
    "effort",
    "smoothness",
    "swing",
    "slack",
    "crash",
)
"""Names of the terms, in summation order (``info["reward_<name>"]``); the columns of
:func:`reward_terms_batch`."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights and scales of the reward terms (module docstring). All finite, >= 0.

    Attributes:
        tracking: weight of the tracking term [1/s].
        tracking_scale: distance at which the tracking term has fallen to 1/e [m] (> 0).
        proximity: weight of the linear proximity term [1/s].
        proximity_cap: distance at which the proximity term reaches 0 [m] (> 0); default the
            arena's half size (:data:`slungenv.world.metrics.ARENA_HALF_SIZE`), so the term has its
            slope wherever a payload can be before the episode ends.
        waypoint: bonus per waypoint passed.
        waypoint_radius: distance that counts as passing a waypoint [m] (> 0).
        effort: weight of the thrust-effort penalty [1/s].
        smoothness: weight of the action-change penalty [1/s].
        swing: weight of the excess-swing penalty [1/(rad s)].
        swing_tolerance: cable-angle deviation from the plan that is free [rad].
        slack: weight of the slack-cable penalty [1/s].
        crash: penalty for a crash.
    """

    tracking: float = 1.0
    tracking_scale: float = 0.2
    proximity: float = 0.0
    proximity_cap: float = ARENA_HALF_SIZE
    waypoint: float = 0.5
    waypoint_radius: float = 0.15
    effort: float = 0.5
    smoothness: float = 0.5
    swing: float = 1.0
    swing_tolerance: float = math.radians(15.0)
    slack: float = 1.0
    crash: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError(f"reward weight {f.name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"reward weight {f.name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, f.name, v)
        for name in ("tracking_scale", "proximity_cap", "waypoint_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"reward weight {name} must be > 0, got {getattr(self, name)!r}")
        # Built once: the kernels' view of the weights (not a field: eq/repr/replace ignore it).
        arr = np.array([getattr(self, f.name) for f in fields(self)], dtype=np.float64)
        arr.setflags(write=False)
        object.__setattr__(self, "_array", arr)

    def as_array(self) -> np.ndarray:
        """The weights as a read-only float64 array, fields in declaration order (the kernels'
        ``w`` argument; index ``i`` is ``dataclasses.fields(RewardWeights)[i]``)."""
        return self._array

    @classmethod
    def from_overrides(cls, overrides: Mapping[str, float] | RewardWeights | None) -> RewardWeights:
        """Defaults with some entries replaced (unknown names -> ValueError listing valid ones)."""
        if overrides is None:
            return cls()
        if isinstance(overrides, RewardWeights):
            return overrides
        if not isinstance(overrides, Mapping):
            raise TypeError(
                f"reward_weights must be a mapping or RewardWeights, got {type(overrides).__name__}"
            )
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(overrides) - set(valid))
        if unknown:
            raise ValueError(f"unknown reward weights {unknown}; valid: {valid}")
        return replace(cls(), **dict(overrides))


_N_WEIGHTS = len(fields(RewardWeights))
# Indices into RewardWeights.as_array() (declaration order; a test checks them by name).
_W_TRACKING, _W_TRACKING_SCALE, _W_PROXIMITY, _W_PROXIMITY_CAP = 0, 1, 2, 3
_W_WAYPOINT, _W_WAYPOINT_RADIUS, _W_EFFORT, _W_SMOOTHNESS, _W_SWING, _W_SWING_TOL = 4, 5, 6, 7, 8, 9
_W_SLACK, _W_CRASH = 10, 11


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _maximum(a, b):
    """``np.maximum`` on floats: NaN in either gives NaN."""
    return a if (a >= b or a != a) else b


@register_jitable(cache=True, no_cfunc_wrapper=True)
def _minimum(a, b):
    """``np.minimum`` on floats: NaN in either gives NaN."""
    return a if (a <= b or a != a) else b


@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _check_shapes(out, w, e_x, p, p_ref, thrust_dev, action, prev_action, slack, n, crashed):
    """Every input ``(N, ...)`` (flags ``(N,)``) with the per-world shapes of
    :func:`reward_terms`."""
    N = out.shape[0]
    if out.shape[1] != 8:
        raise ValueError("reward: out must have 8 columns (one per REWARD_TERMS name)")
    if w.shape[0] != 12:
        raise ValueError("reward: w must be RewardWeights.as_array() (12 entries)")
    if e_x.shape[0] != N or e_x.shape[1] != 3:
        raise ValueError("reward: e_x must have 3 entries per world")
    if p.shape[0] != N or p.shape[1] != 3 or p_ref.shape[0] != N or p_ref.shape[1] != 3:
        raise ValueError("reward: p and p_ref must have 3 entries per world")
    if thrust_dev.shape[0] != N or thrust_dev.shape[1] < 1:
        raise ValueError("reward: thrust_dev must not be empty")
    na = action.shape[1]
    if action.shape[0] != N or prev_action.shape[0] != N or na < 1 or prev_action.shape[1] != na:
        raise ValueError("reward: action and prev_action must have the same non-zero length")
    if slack.shape[0] != N or n.shape[0] != N or crashed.shape[0] != N:
        raise ValueError("reward: slack, waypoints_passed and crashed need one entry per world")


@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _reward_into(out, i, w, dt, e_x, p, p_ref, thrust_dev, action, prev_action, slack, n, crashed):
    """Every term of the module docstring for world ``i`` into ``out[i]`` (REWARD_TERMS order).

    ``w``: :meth:`RewardWeights.as_array`; ``slack``, ``n``, ``crashed``: floats per world (0/1,
    waypoints passed, 0/1). Sums run over the elements left to right, as ``np.sum`` does on rows
    this short; the formulas keep the numpy expressions' operation order.
    """
    nu = thrust_dev.shape[1]
    na = action.shape[1]
    dist2 = e_x[i, 0] * e_x[i, 0]
    cosang = p[i, 0] * p_ref[i, 0]
    for c in range(1, 3):
        dist2 += e_x[i, c] * e_x[i, c]
        cosang += p[i, c] * p_ref[i, c]
    su = thrust_dev[i, 0] * thrust_dev[i, 0]
    for c in range(1, nu):
        su += thrust_dev[i, c] * thrust_dev[i, c]
    d = action[i, 0] - prev_action[i, 0]
    sa = d * d
    for c in range(1, na):
        d = action[i, c] - prev_action[i, c]
        sa += d * d
    ts = w[_W_TRACKING_SCALE]
    cap = w[_W_PROXIMITY_CAP]
    cosang = _minimum(_maximum(cosang, -1.0), 1.0)
    excess = _maximum(math.acos(cosang) - w[_W_SWING_TOL], 0.0)
    # ts**2.0: a float exponent, libm pow as CPython's ``ts**2``.
    out[i, 0] = w[_W_TRACKING] * math.exp(-dist2 / ts**2.0) * dt
    out[i, 1] = w[_W_PROXIMITY] * (1.0 - _minimum(math.sqrt(dist2), cap) / cap) * dt
    out[i, 2] = w[_W_WAYPOINT] * n[i]
    out[i, 3] = -w[_W_EFFORT] * su * (dt / nu)
    out[i, 4] = -w[_W_SMOOTHNESS] * sa * (0.25 * dt / na)
    out[i, 5] = -w[_W_SWING] * excess * dt
    out[i, 6] = -w[_W_SLACK] * slack[i] * dt
    out[i, 7] = -w[_W_CRASH] * crashed[i]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def reward_row(out, w, dt, e_x, p, p_ref, thrust_dev, action, prev_action, slack, n, crashed):
    """One world's terms into ``out`` (8 entries, REWARD_TERMS order): ``e_x``, ``p``, ``p_ref``
    ``(3,)``, ``thrust_dev`` ``(U,)``, ``action``, ``prev_action`` ``(A,)``, ``slack``, ``n``
    (waypoints passed), ``crashed`` floats."""
    # Views with a batch axis of one: the batch kernel's code path, no copies.
    o = out[None, :]
    e_x, p, p_ref, thrust_dev = e_x[None, :], p[None, :], p_ref[None, :], thrust_dev[None, :]
    action, prev_action = action[None, :], prev_action[None, :]
    flags = np.empty((3, 1))
    flags[0, 0], flags[1, 0], flags[2, 0] = slack, n, crashed
    s, k, c = flags[0], flags[1], flags[2]
    _check_shapes(o, w, e_x, p, p_ref, thrust_dev, action, prev_action, s, k, c)
    _reward_into(o, 0, w, dt, e_x, p, p_ref, thrust_dev, action, prev_action, s, k, c)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _reward_batch(out, w, dt, e_x, p, p_ref, thrust_dev, action, prev_action, slack, n, crashed):
    """:func:`_reward_into` for every row of the ``(N, ...)`` inputs."""
    _check_shapes(out, w, e_x, p, p_ref, thrust_dev, action, prev_action, slack, n, crashed)
    for i in range(out.shape[0]):
        _reward_into(
            out, i, w, dt, e_x, p, p_ref, thrust_dev, action, prev_action, slack, n, crashed
        )


@numba.njit(cache=True, no_cfunc_wrapper=True)
def step_reward(
    out, w, dt, x_L, x_ref, p, p_ref, u_cmd, u_hover, u_span, action, prev_action, slack,
    wp_points, wp_next, crashed, finite,
):  # fmt: skip
    """An env step's reward in one call: the terms into ``out`` (REWARD_TERMS order) from the
    true end state (payload ``x_L``, cable ``p``), the reference (``x_ref``, ``p_ref``), the
    rotor commands ``u_cmd`` (``thrust_dev = (u_cmd - u_hover) / u_span``) and the actions.

    The waypoints: ``wp_points[wp_next:]`` are the ones still to pass, in order; each one
    within ``waypoint_radius`` of ``x_L`` is passed (``|d|^2`` as OpenBLAS's ``d @ d``).
    ``finite``: the step ended with a finite state; if not, nothing is passed and the terms
    of the state (tracking, proximity, swing, slack) are 0. Returns (the reward: the terms
    summed left to right from 0, as :func:`total_reward`; the next ``wp_next``).
    """
    dev = np.empty(u_cmd.shape[0])
    for c in range(u_cmd.shape[0]):
        dev[c] = (u_cmd[c] - u_hover) / u_span
    passed = 0
    if finite:
        r2 = w[_W_WAYPOINT_RADIUS] ** 2.0
        while wp_next < wp_points.shape[0]:
            d0 = x_L[0] - wp_points[wp_next, 0]
            d1 = x_L[1] - wp_points[wp_next, 1]
            d2 = x_L[2] - wp_points[wp_next, 2]
            if dot3(d0, d1, d2, d0, d1, d2) > r2:
                break
            wp_next += 1
            passed += 1
    e_x = np.empty(3)
    for c in range(3):
        e_x[c] = x_L[c] - x_ref[c]
    s = 1.0 if (slack and finite) else 0.0
    hit = 1.0 if crashed else 0.0
    reward_row(out, w, dt, e_x, p, p_ref, dev, action, prev_action, s, float(passed), hit)
    if not finite:
        out[0] = 0.0  # tracking
        out[1] = 0.0  # proximity
        out[5] = 0.0  # swing
        out[6] = 0.0  # slack
    total = 0.0
    for j in range(out.shape[0]):
        total = total + out[j]
    return total, wp_next


def _weights(w: RewardWeights | np.ndarray) -> np.ndarray:
    if isinstance(w, RewardWeights):
        return w.as_array()
    arr = np.ascontiguousarray(w, dtype=np.float64)
    if arr.shape != (_N_WEIGHTS,):
        raise ValueError(
            f"reward weights must be RewardWeights or its as_array() of shape ({_N_WEIGHTS},), "
            f"got shape {arr.shape}"
        )
    return arr


def _rows(x: np.ndarray, name: str) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"{name} must have shape (N, k), got {a.shape}")
    return a


def reward_terms_batch(
    w: RewardWeights | np.ndarray,
    dt: float,
    e_x: np.ndarray,
    p: np.ndarray,
    p_ref: np.ndarray,
    thrust_dev: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    slack: np.ndarray,
    waypoints_passed: np.ndarray,
    crashed: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The terms of ``N`` worlds as an ``(N, 8)`` float64 array, columns in REWARD_TERMS order.

    Row ``i`` is :func:`reward_terms` of row ``i`` of every input, bit for bit (one kernel).
    Shapes: ``e_x``, ``p``, ``p_ref`` ``(N, 3)``; ``thrust_dev`` ``(N, U)``; ``action``,
    ``prev_action`` ``(N, A)``; ``slack``, ``waypoints_passed``, ``crashed`` ``(N,)``. ``out``: an
    optional C-contiguous float64 ``(N, 8)`` array to write into (returned).
    """
    wv = _weights(w)
    e_x = _rows(e_x, "e_x")
    if out is None:
        out = np.empty((e_x.shape[0], len(REWARD_TERMS)))
    elif (
        not isinstance(out, np.ndarray)
        or out.dtype != np.float64
        or out.shape != (e_x.shape[0], len(REWARD_TERMS))
        or not out.flags.c_contiguous
    ):
        raise ValueError(
            f"out must be a C-contiguous float64 array of shape ({e_x.shape[0]}, "
            f"{len(REWARD_TERMS)})"
        )
    _reward_batch(
        out,
        wv,
        float(dt),
        e_x,
        _rows(p, "p"),
        _rows(p_ref, "p_ref"),
        _rows(thrust_dev, "thrust_dev"),
        _rows(action, "action"),
        _rows(prev_action, "prev_action"),
        np.ascontiguousarray(slack, dtype=np.float64).reshape(-1),
        np.ascontiguousarray(waypoints_passed, dtype=np.float64).reshape(-1),
        np.ascontiguousarray(crashed, dtype=np.float64).reshape(-1),
    )
    return out


def reward_terms(
    w: RewardWeights,
    dt: float,
    e_x: np.ndarray,
    p: np.ndarray,
    p_ref: np.ndarray,
    thrust_dev: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    slack: np.ndarray | bool,
    waypoints_passed: np.ndarray | int,
    crashed: np.ndarray | bool,
) -> dict[str, float | np.ndarray]:
    """Every term of the module docstring by name (batched over leading axes).

    One world (``e_x`` of shape ``(3,)``): Python floats. Leading batch shape ``B``: arrays of
    shape ``B`` (inputs broadcast against each other as numpy does).

    Args:
        w: weights.
        dt: control period [s].
        e_x: payload position error to the reference [m], ``B + (3,)``.
        p, p_ref: true and planned cable directions, ``B + (3,)``.
        thrust_dev: ``(u - u_hover) / (u_max - u_min)`` of the rotor commands, ``B + (4,)``.
        action, prev_action: normalised actions, ``B + (A,)``.
        slack: cable slack at the end of the step, ``B``.
        waypoints_passed: number of waypoints passed this step, ``B``.
        crashed: the step ended in a crash, ``B``.
    """
    wv = _weights(w)
    if np.ndim(e_x) == 1:  # the env's per-step call: straight into the kernel
        try:
            out = np.empty(len(REWARD_TERMS))
            reward_row(
                out,
                wv,
                float(dt),
                e_x,
                p,
                p_ref,
                thrust_dev,
                action,
                prev_action,
                1.0 if slack else 0.0,
                float(waypoints_passed),
                1.0 if crashed else 0.0,
            )
            return dict(zip(REWARD_TERMS, out.tolist(), strict=True))
        except TypingError:
            pass  # another type or number of dimensions: converted or named below
    vecs = [
        np.asarray(v, dtype=np.float64) for v in (e_x, p, p_ref, thrust_dev, action, prev_action)
    ]
    flags = [np.asarray(v, dtype=np.float64) for v in (slack, waypoints_passed, crashed)]
    bshape = np.broadcast_shapes(*(v.shape[:-1] for v in vecs), *(f.shape for f in flags))
    rows = [np.broadcast_to(v, bshape + v.shape[-1:]).reshape(-1, v.shape[-1]) for v in vecs]
    cols = [np.broadcast_to(f, bshape).reshape(-1) for f in flags]
    out = reward_terms_batch(wv, dt, *rows, *cols)
    return {name: out[:, j].reshape(bshape) for j, name in enumerate(REWARD_TERMS)}


def total_reward(terms: Mapping[str, float | np.ndarray] | np.ndarray) -> float | np.ndarray:
    """Sum of the terms in :data:`REWARD_TERMS` order (the order ``info`` lists them in).

    ``terms``: the mapping of :func:`reward_terms`, or an array whose last axis holds the terms
    (the rows of :func:`reward_terms_batch`); left to right from 0 either way, so the same
    terms give the same bits.
    """
    if isinstance(terms, Mapping):
        vals = [terms[name] for name in REWARD_TERMS]
    else:
        arr = np.asarray(terms, dtype=np.float64)
        if arr.ndim < 1 or arr.shape[-1] != len(REWARD_TERMS):
            raise ValueError(
                f"terms must be a mapping or an array with last axis {len(REWARD_TERMS)}, "
                f"got shape {arr.shape}"
            )
        vals = [arr[..., j] for j in range(len(REWARD_TERMS))]
    total = 0.0
    for v in vals:
        total = total + v
    return total


__all__ = [
    "REWARD_TERMS",
    "RewardWeights",
    "reward_row",
    "reward_terms",
    "reward_terms_batch",
    "step_reward",
    "total_reward",
]
