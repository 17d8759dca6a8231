"""Observation vector of the slungenv environments: layout, bounds and a compiled builder.

One layout serves every observation mode: ``"state"`` fills it from the ground truth, ``"ekf"``
from the sensors and the payload estimator, ``"image"`` from the image-based estimator (and adds
the camera picture beside it), so a policy trained on one source runs on another.

What goes in, and why it transfers:

* nothing absolute in the horizontal plane: the payload enters as its error to the reference and
  the reference as offsets from the payload estimate, so a policy does not depend on where the
  course is;
* attitude as the first two columns of ``R`` (continuous, unlike Euler angles or a quaternion's
  sign), body rates as a gyro gives them;
* the payload as the estimator knows it: the cable direction ``p`` and its rate (the EKF state).

The vector has one implementation, ``_observation_into`` (numba, no fastmath; inlined into both
entry kernels): float64 differences, rounded once to float32, clipped to the layout's bounds.
:func:`observation_row` fills one world's preallocated float32 vector and
:func:`build_observation_batch` ``N`` worlds' ``(N, size)`` buffer in one compiled loop;
:func:`build_observation` is the per-env wrapper (any leading batch shape too). The layout's
block order is written out in ``_observation_into``: :class:`ObsLayout` and it change together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba.core.errors import TypingError

POS_BOUND = 10.0
"""|position error| and |reference offset| per axis [m] (the arena is smaller; see ``base``)."""
VEL_BOUND = 20.0
"""|velocity| per axis [m/s]."""
ACC_BOUND = 50.0
"""|reference acceleration| per axis [m/s^2] (plans stay below the thrust limit, ~3 g)."""
RATE_BOUND = 35.0
"""|body rate| per axis [rad/s]: the 2000 deg/s range of a typical MEMS gyro."""
CABLE_RATE_BOUND = 30.0
"""|cable direction rate| per axis [1/s]."""


@dataclass(frozen=True)
class ObsField:
    """One named block of the observation vector."""

    name: str
    start: int
    size: int
    unit: str
    bound: float
    doc: str

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


class ObsLayout:
    """The observation vector's blocks, in order, with their bounds.

    Args:
        ref_samples: number K of future reference samples (>= 1).
        action_dim: length of the previous-action block.
    """

    def __init__(self, ref_samples: int, action_dim: int) -> None:
        if (
            isinstance(ref_samples, bool)
            or not isinstance(ref_samples, (int, np.integer))
            or ref_samples < 1
        ):
            raise ValueError(f"ref_samples must be an integer >= 1, got {ref_samples!r}")
        if (
            isinstance(action_dim, bool)
            or not isinstance(action_dim, (int, np.integer))
            or action_dim < 1
        ):
            raise ValueError(f"action_dim must be an integer >= 1, got {action_dim!r}")
        self.ref_samples = int(ref_samples)
        self.action_dim = int(action_dim)
        spec = [
            (
                "payload_pos_error",
                3,
                "m",
                POS_BOUND,
                "payload position minus the reference now, x_L - x_L,ref(t)",
            ),
            (
                "payload_vel_error",
                3,
                "m/s",
                VEL_BOUND,
                "payload velocity minus the reference now, v_L - v_L,ref(t)",
            ),
            ("ref_acc", 3, "m/s^2", ACC_BOUND, "reference payload acceleration now, a_L,ref(t)"),
            ("quad_vel", 3, "m/s", VEL_BOUND, "quadrotor velocity v_Q (world frame)"),
            ("rot_col1", 3, "-", 1.0, "first column of R (body x axis in the world frame)"),
            ("rot_col2", 3, "-", 1.0, "second column of R (body y axis in the world frame)"),
            ("body_rate", 3, "rad/s", RATE_BOUND, "body angular velocity Omega (body frame)"),
            ("cable_dir", 3, "-", 1.0, "unit cable direction p, quadrotor to payload (world)"),
            ("cable_rate", 3, "1/s", CABLE_RATE_BOUND, "rate of the cable direction p_dot"),
            (
                "ref_ahead",
                3 * self.ref_samples,
                "m",
                POS_BOUND,
                "x_L,ref(t + k h) - x_L for k = 1..K (K rows of 3)",
            ),
            ("prev_action", self.action_dim, "-", 1.0, "the action of the previous step"),
        ]
        fields: list[ObsField] = []
        start = 0
        for name, size, unit, bound, doc in spec:
            fields.append(ObsField(name, start, size, unit, bound, doc))
            start += size
        self.fields: tuple[ObsField, ...] = tuple(fields)
        self.size = start
        self.high = np.concatenate([np.full(f.size, f.bound) for f in self.fields]).astype(
            np.float32
        )
        self.low = -self.high
        self.high.setflags(write=False)
        self.low.setflags(write=False)

    def __getitem__(self, name: str) -> ObsField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"no observation field {name!r}; fields: {[f.name for f in self.fields]}")

    def table(self) -> str:
        """The layout as a reStructuredText grid-free table (for docs and ``describe``)."""
        rows = [f"{'index':>9}  {'name':<18} {'unit':<6} {'bound':>6}  description"]
        for f in self.fields:
            idx = f"{f.start}" if f.size == 1 else f"{f.start}-{f.start + f.size - 1}"
            rows.append(f"{idx:>9}  {f.name:<18} {f.unit:<6} {f.bound:>6g}  {f.doc}")
        return "\n".join(rows)


_FIXED_SIZE = 27
"""Entries before ``ref_ahead``: nine 3-vectors (the order of :class:`ObsLayout`'s spec, which
:func:`_observation_into` writes in)."""


@numba.njit(cache=True, no_cfunc_wrapper=True)  # (a call: 9 inlined copies cost more)
def _vec_ok(a, N):
    return a.shape[0] == N and a.shape[1] == 3


@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _check_shapes(out, high, ref_samples, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev):
    """Every input ``(N, ...)`` with the per-world shapes of :func:`build_observation`."""
    N = out.shape[0]
    if not (
        _vec_ok(x_L, N)
        and _vec_ok(v_L, N)
        and _vec_ok(v_Q, N)
        and _vec_ok(Om, N)
        and _vec_ok(p, N)
        and _vec_ok(p_dot, N)
        and _vec_ok(rx, N)
        and _vec_ok(rv, N)
        and _vec_ok(ra, N)
    ):
        raise ValueError("observation: every vector input must have 3 entries per world")
    if R.shape[0] != N or R.shape[1] != 3 or R.shape[2] != 3:
        raise ValueError("observation: R must have shape (3, 3) per world")
    if ahead.shape[0] != N or ahead.shape[1] != ref_samples or ahead.shape[2] != 3:
        raise ValueError("observation: ref_ahead must have shape (layout.ref_samples, 3) per world")
    n = _FIXED_SIZE + 3 * ref_samples + prev.shape[1]
    if prev.shape[0] != N or high.shape[0] != n or out.shape[1] != n:
        raise ValueError("observation: prev_action does not fit the layout's action_dim")


@numba.njit(cache=True, inline="always", no_cfunc_wrapper=True)
def _observation_into(out, i, high, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev):
    """World ``i``'s observation into ``out[i]``, in :class:`ObsLayout` order: each entry in
    float64, rounded to float32 on the store, then clipped to ``[-high, high]`` (NaN stays NaN,
    as with ``np.clip``). Shapes already checked (:func:`_check_shapes`)."""
    for c in range(3):
        out[i, c] = x_L[i, c] - rx[i, c]
        out[i, 3 + c] = v_L[i, c] - rv[i, c]
        out[i, 6 + c] = ra[i, c]
        out[i, 9 + c] = v_Q[i, c]
        out[i, 12 + c] = R[i, c, 0]
        out[i, 15 + c] = R[i, c, 1]
        out[i, 18 + c] = Om[i, c]
        out[i, 21 + c] = p[i, c]
        out[i, 24 + c] = p_dot[i, c]
    j = _FIXED_SIZE
    for k in range(ahead.shape[1]):
        for c in range(3):
            out[i, j] = ahead[i, k, c] - x_L[i, c]
            j += 1
    for c in range(prev.shape[1]):
        out[i, j + c] = prev[i, c]
    for c in range(out.shape[1]):
        hi = high[c]
        v = out[i, c]
        if v > hi:
            out[i, c] = hi
        elif v < -hi:
            out[i, c] = -hi


@numba.njit(cache=True, no_cfunc_wrapper=True)
def observation_row(
    out, high, ref_samples, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev
):
    """One world's observation into the float32 ``out`` (``high``: the layout's float32 bounds;
    shapes as in :func:`build_observation` without batch axes)."""
    # Views with a batch axis of one: the batch kernel's code path, no copies.
    o = out[None, :]
    x_L, v_L, v_Q, R, Om = x_L[None, :], v_L[None, :], v_Q[None, :], R[None, :, :], Om[None, :]
    p, p_dot, rx, rv, ra = p[None, :], p_dot[None, :], rx[None, :], rv[None, :], ra[None, :]
    ahead, prev = ahead[None, :, :], prev[None, :]
    _check_shapes(o, high, ref_samples, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev)
    _observation_into(o, 0, high, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _observation_batch(
    out, high, ref_samples, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev
):
    """:func:`_observation_into` for every row of the ``(N, ...)`` inputs."""
    _check_shapes(out, high, ref_samples, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev)
    for i in range(out.shape[0]):
        _observation_into(out, i, high, x_L, v_L, v_Q, R, Om, p, p_dot, rx, rv, ra, ahead, prev)


def build_observation_batch(
    layout: ObsLayout,
    x_L: np.ndarray,
    v_L: np.ndarray,
    v_Q: np.ndarray,
    R: np.ndarray,
    Omega: np.ndarray,
    p: np.ndarray,
    p_dot: np.ndarray,
    ref_x: np.ndarray,
    ref_v: np.ndarray,
    ref_a: np.ndarray,
    ref_ahead: np.ndarray,
    prev_action: np.ndarray,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """The float32 observations of ``N`` worlds, ``(N, layout.size)``; row ``i`` is
    :func:`build_observation` of row ``i`` of every input, bit for bit (one kernel).

    Shapes: vectors ``(N, 3)``, ``R`` ``(N, 3, 3)``, ``ref_ahead`` ``(N, K, 3)``, ``prev_action``
    ``(N, A)``. ``out``: an optional C-contiguous float32 ``(N, layout.size)`` array to write
    into (returned).
    """
    args = []
    for name, v, nd in (
        ("x_L", x_L, 2),
        ("v_L", v_L, 2),
        ("v_Q", v_Q, 2),
        ("R", R, 3),
        ("Omega", Omega, 2),
        ("p", p, 2),
        ("p_dot", p_dot, 2),
        ("ref_x", ref_x, 2),
        ("ref_v", ref_v, 2),
        ("ref_a", ref_a, 2),
        ("ref_ahead", ref_ahead, 3),
        ("prev_action", prev_action, 2),
    ):
        a = np.ascontiguousarray(v, dtype=np.float64)
        if a.ndim != nd:
            raise ValueError(f"{name} must have {nd} dimensions (N first), got shape {a.shape}")
        args.append(a)
    shape = (args[0].shape[0], layout.size)
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif (
        not isinstance(out, np.ndarray)
        or out.dtype != np.float32
        or out.shape != shape
        or not out.flags.c_contiguous
    ):
        raise ValueError(f"out must be a C-contiguous float32 array of shape {shape}")
    _observation_batch(out, layout.high, layout.ref_samples, *args)
    return out


def build_observation(
    layout: ObsLayout,
    x_L: np.ndarray,
    v_L: np.ndarray,
    v_Q: np.ndarray,
    R: np.ndarray,
    Omega: np.ndarray,
    p: np.ndarray,
    p_dot: np.ndarray,
    ref_x: np.ndarray,
    ref_v: np.ndarray,
    ref_a: np.ndarray,
    ref_ahead: np.ndarray,
    prev_action: np.ndarray,
) -> np.ndarray:
    """The float32 observation, clipped to the layout's bounds.

    Shapes (any leading batch shape ``B``): vectors ``B + (3,)``, ``R`` ``B + (3, 3)``,
    ``ref_ahead`` ``B + (K, 3)`` (absolute reference positions), ``prev_action`` ``B + (A,)``.
    Non-finite inputs give non-finite outputs (the env terminates on them before calling this).
    """
    if np.ndim(x_L) == 1:  # the env's per-step call: straight into the kernel
        try:
            out = np.empty(layout.size, dtype=np.float32)
            observation_row(
                out,
                layout.high,
                layout.ref_samples,
                x_L,
                v_L,
                v_Q,
                R,
                Omega,
                p,
                p_dot,
                ref_x,
                ref_v,
                ref_a,
                ref_ahead,
                prev_action,
            )
            return out
        except TypingError:
            pass  # another type or number of dimensions: converted or named below
    bshape = np.shape(x_L)[:-1]
    ins = (x_L, v_L, v_Q, R, Omega, p, p_dot, ref_x, ref_v, ref_a, ref_ahead, prev_action)
    # Batch axes flattened to one; build_observation_batch names an input whose shape is off.
    flat = [
        np.reshape(np.asarray(v, dtype=np.float64), (-1,) + np.shape(v)[len(bshape) :]) for v in ins
    ]
    obs = build_observation_batch(layout, *flat)
    return obs.reshape(bshape + (layout.size,))


def rotation_from_6d(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Rotation matrix from (approximations of) its first two columns, by Gram-Schmidt.

    Inverse of the ``rot_col1`` / ``rot_col2`` blocks up to the float32 rounding: the result is
    orthonormal to machine precision.
    """
    b1 = np.asarray(c1, dtype=float)
    b1 = b1 / np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.asarray(c2, dtype=float)
    b2 = b2 - np.sum(b1 * b2, axis=-1, keepdims=True) * b1
    b2 = b2 / np.linalg.norm(b2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


# ---------------------------------------------------------------------------- image
@numba.njit(cache=True, no_cfunc_wrapper=True)
def _square_area_resize(frame, n, out):
    """Centre square of ``frame`` (H, W, C uint8, H <= W, C >= 3) averaged down to ``n x n`` by
    area: output pixel ``(i, j)`` is the mean of the source square it covers, fractional edge
    pixels weighted by their covered fraction; each channel's sum over the source pixels in a
    fixed order (rows, then columns), rounded half up. The channels are summed side by side,
    which reads the frame in memory order and leaves each channel's sum as it is."""
    H, W, C = frame.shape
    side = H
    x0 = (W - side) // 2
    s = side / n  # source pixels per output pixel (>= 1)
    for i in range(n):
        r0, r1 = i * s, (i + 1) * s
        for j in range(n):
            c0, c1 = j * s, (j + 1) * s
            a0 = a1 = a2 = 0.0
            r = int(r0)
            while r < r1:
                wr = min(r + 1.0, r1) - max(float(r), r0)
                c = int(c0)
                while c < c1:
                    w = wr * (min(c + 1.0, c1) - max(float(c), c0))
                    a0 += w * frame[r, x0 + c, 0]
                    a1 += w * frame[r, x0 + c, 1]
                    a2 += w * frame[r, x0 + c, 2]
                    c += 1
                r += 1
            ss = s * s
            out[i, j, 0] = min(255, int(a0 / ss + 0.5))
            out[i, j, 1] = min(255, int(a1 / ss + 0.5))
            out[i, j, 2] = min(255, int(a2 / ss + 0.5))


def image_observation(frame: np.ndarray, size: int) -> np.ndarray:
    """The ``obs_mode="image"`` image from a rendered downward-camera frame: its centre square
    (the field of view of a square render with the same vertical field of view) averaged down to
    ``size x size`` by area, uint8 RGB. One render per camera frame serves the tag detector and
    the observation."""
    frame = np.ascontiguousarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] < 3:
        raise ValueError(f"frame must be (H, W, >= 3) uint8, got {frame.dtype} {frame.shape}")
    h, w = frame.shape[:2]
    if not (isinstance(size, (int, np.integer)) and 1 <= size <= min(h, w)):
        raise ValueError(f"size must be an integer in [1, {min(h, w)}], got {size!r}")
    if h > w:
        raise ValueError(f"frame must be at least as wide as high, got {w} x {h}")
    out = np.empty((int(size), int(size), 3), np.uint8)
    _square_area_resize(frame, int(size), out)
    return out


__all__ = [
    "ACC_BOUND",
    "CABLE_RATE_BOUND",
    "POS_BOUND",
    "RATE_BOUND",
    "VEL_BOUND",
    "ObsField",
    "ObsLayout",
    "build_observation",
    "build_observation_batch",
    "image_observation",
    "observation_row",
    "rotation_from_6d",
]
