"""Observation vector of the slungenv environments: layout, bounds and a pure numpy builder.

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

:func:`build_observation` works on arrays with any leading batch shape, so a batched vector env
can call it unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    bshape = np.shape(x_L)[:-1]
    rel_ahead = (ref_ahead - x_L[..., None, :]).reshape(bshape + (3 * layout.ref_samples,))
    obs = np.concatenate(
        [
            x_L - ref_x,
            v_L - ref_v,
            ref_a,
            v_Q,
            R[..., :, 0],
            R[..., :, 1],
            Omega,
            p,
            p_dot,
            rel_ahead,
            prev_action,
        ],
        axis=-1,
    ).astype(np.float32)
    np.minimum(obs, layout.high, out=obs)  # = np.clip, with less per-call overhead
    np.maximum(obs, layout.low, out=obs)
    return obs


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


__all__ = [
    "ACC_BOUND",
    "CABLE_RATE_BOUND",
    "POS_BOUND",
    "RATE_BOUND",
    "VEL_BOUND",
    "ObsField",
    "ObsLayout",
    "build_observation",
    "rotation_from_6d",
]
