"""The crash geometry of a flight's state, compiled: leaving the arena, a non-finite payload, and
the cable (the segment quadrotor-payload, which has no collision geometry) through an obstacle
box. :func:`slungenv.sim.period_kernel` tests a period's end state with it (in the same call) and
:func:`slungenv.world.metrics.crash_reason` names the outcome; a MuJoCo contact is the other
crash (the contact sensor)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

ARENA_HALF_SIZE = 20.0
"""Leaving this cube around the origin (or going non-finite) ends the flight as a crash [m]."""

# geometry_crash's codes besides a box index j >= 0 (and the end state's contact, which the
# period kernel tests first)
END_NONE, END_ARENA, END_CONTACT = -2, -1, -3


@numba.njit(cache=True, no_cfunc_wrapper=True)
def segment_hits(a, b, lo, hi):
    """Whether the segment ``a``-``b`` meets the box of corners ``lo``, ``hi`` (slab test)."""
    t0, t1 = 0.0, 1.0
    for i in range(3):
        d = b[i] - a[i]
        if abs(d) < 1e-15:
            if a[i] < lo[i] or a[i] > hi[i]:
                return False
            continue
        u0, u1 = (lo[i] - a[i]) / d, (hi[i] - a[i]) / d
        if u0 > u1:
            u0, u1 = u1, u0
        t0, t1 = max(t0, u0), min(t1, u1)
        if t0 > t1:
            return False
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def geometry_crash(x_L, x_Q, lo, hi, arena):
    """``END_ARENA``: the payload is non-finite or out of the arena; else the first box ``j``
    (corners ``lo[j]``, ``hi[j]``) that the segment x_Q-x_L meets, or ``END_NONE``. ``lo``,
    ``hi`` None: no boxes (numba prunes the box test for None before typing)."""
    for c in range(3):
        if not math.isfinite(x_L[c]):
            return END_ARENA
    for c in range(3):
        if abs(x_L[c]) > arena:
            return END_ARENA
    if lo is not None:
        for j in range(lo.shape[0]):
            if segment_hits(x_Q, x_L, lo[j], hi[j]):
                return j
    return END_NONE


def box_corners(boxes: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """The lower and upper corners (``pos -+ half_size``) of boxes (:class:`slungenv.model.Box`)
    as two C-contiguous (n, 3) arrays (n = 0 for none)."""
    lo = np.empty((len(boxes), 3))
    hi = np.empty((len(boxes), 3))
    for j, b in enumerate(boxes):
        c, h = np.asarray(b.pos, dtype=float), np.asarray(b.half_size, dtype=float)
        lo[j], hi[j] = c - h, c + h
    return lo, hi


__all__ = [
    "ARENA_HALF_SIZE",
    "END_ARENA",
    "END_CONTACT",
    "END_NONE",
    "box_corners",
    "geometry_crash",
    "segment_hits",
]
