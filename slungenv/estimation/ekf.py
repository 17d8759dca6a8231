"""Payload EKF on the tangent bundle of S^2, with latency compensation by replay.

State ``X = [p, p_dot]`` in the inertial frame (``p`` the unit cable direction, quadrotor to
payload); inputs: collective thrust ``f`` and the sensed attitude ``R`` and body rate ``Omega``.

Process (``slungenv/dynamics.py``, MODEL.md; ``F = f R e3``)::

    p_dot' = p_dot
    p_ddot = (1 / (m_Q l)) p x (p x F) - |p_dot|^2 p            + white noise (PSD accel_psd)

Measurement (the cable constraint gives ``x_L^B`` relative to the attachment)::

    x_L^B     = l R^T p
    x_L^B dot = l (R^T p_dot - Omega x (R^T p))                  (optional, see below)

Coordinate-free formulation: a 6-D state kept on ``TS^2 = {|p| = 1, p . p_dot = 0}`` by the
retraction ``(p, v) -> (p/|p|, v - (p.v) p/|p|^2)`` after every prediction and update, and a
covariance kept in the 4-D tangent space of ``TS^2`` by projecting it with the retraction's
Jacobian at the new state,

    Pi = [[I - p p^T, 0], [-p v^T, I - p p^T]]      (for |p| = 1, p . v = 0),

whose range is exactly ``{(dp, dv): p . dp = 0, v . dp + p . dv = 0}``. ``P`` therefore has rank 4,
no angle parameterisation and no singularity anywhere on the sphere. NEES is computed in an
orthonormal basis of that tangent space (:func:`tangent_basis`).

Prediction: RK4 on the mean over each interval between input samples (sub-stepped to at most
``max_step_s``), the thrust direction interpolated between the attitudes at both ends; covariance
by ``Phi P Phi^T + Q`` with ``Phi`` the 3rd-order series of ``exp(A h)``, ``A`` the analytic
Jacobian (tested against finite differences), and ``Q`` the discretised white-acceleration noise,
then projected by ``Pi`` at the retracted mean. The model functions and the whole propagation are
numba kernels (:mod:`slungenv.estimation.kernels`, their one implementation; compiled on first
use and cached in ``__pycache__``).

Update: ``x_L^B`` lies on the sphere of radius ``l`` by construction (the cable constraint), so its
radial component is no information and the update uses its two components tangent to that sphere
at the prediction (plus the 3 of the velocity when given); Joseph form; Mahalanobis gating
(``NIS > chi2.ppf(gate_probability, dim)`` rejects, ``dim`` = 2 or 5). The measurement model, its
covariance terms and the whole update are numba kernels as well
(:func:`~slungenv.estimation.kernels.ekf_update`, explicit LU solves).

Latency: camera detections arrive ``latency`` after their exposure. With latency compensation the
filter keeps, for ``history_s``, every input sample with the state and covariance after it, plus
the measurements already applied. A detection stamped ``t_e`` is applied at ``t_e`` (the state
propagated from the last sample before ``t_e``, the attitude interpolated to ``t_e``) and every
later prediction and measurement is re-run to now. Without compensation the detection is applied
at the newest sample as if it were current.
"""

from __future__ import annotations

import bisect
import functools
import math
import operator
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.stats import chi2

from slungenv.estimation import kernels
from slungenv.estimation.kernels import (  # compiled: the one implementation of each
    measurement_jacobian,
    measurement_model,
    process_jacobian,
    process_rhs,
    retract,
    retraction_jacobian,
    sphere_basis,
)
from slungenv.geometry import geodesic
from slungenv.params import SystemParams, finite_number


# ------------------------------------------------------------------------------------- model
def _tangent_frames(X: np.ndarray) -> np.ndarray:
    """``G`` (n x 6 x 4) for the states ``X`` (n x 6): the columns ``(b_i, -(v . b_i) p)`` and
    ``(0, b_i)`` for the orthonormal pair ``b_i`` orthogonal to ``p`` of :func:`sphere_basis`
    (:func:`~slungenv.estimation.kernels.tangent_frames_into`, one compiled loop)."""
    X = np.ascontiguousarray(X, dtype=float)
    G = np.empty((X.shape[0], 6, 4))
    kernels.tangent_frames_into(X, G)
    return G


def tangent_basis(x: np.ndarray) -> np.ndarray:
    """Orthonormal basis (6 x 4) of the tangent space of ``TS^2`` at ``x``.

    Spanned by ``(b_i, -(v . b_i) p)`` and ``(0, b_i)`` for an orthonormal pair ``b_i`` orthogonal
    to ``p``; orthonormalised by QR.
    """
    return np.linalg.qr(_tangent_frames(np.asarray(x, dtype=float).reshape(1, 6))[0])[0]


def nees_batch(x_est: np.ndarray, P: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """:func:`nees` of ``n`` estimates at once (``x_est``, ``x_true``: n x 6, ``P``: n x 6 x 6):
    stacked QR and solves, for a flight's whole log."""
    x_est = np.asarray(x_est, dtype=float).reshape(-1, 6)
    x_true = np.asarray(x_true, dtype=float).reshape(-1, 6)
    P = np.asarray(P, dtype=float).reshape(-1, 6, 6)
    if not (len(x_est) == len(x_true) == len(P)):
        raise ValueError(
            f"nees_batch: {len(x_est)} estimates, {len(P)} covariances, {len(x_true)} truths"
        )
    if len(x_est) == 0:
        return np.zeros(0)
    B = np.linalg.qr(_tangent_frames(x_est))[0]
    Bt = np.swapaxes(B, 1, 2)
    e = np.einsum("nij,nj->ni", Bt, x_true - x_est)
    S = Bt @ P @ B
    return np.einsum("ni,ni->n", e, np.linalg.solve(S, e[:, :, None])[:, :, 0])


def nees(x_est: np.ndarray, P: np.ndarray, x_true: np.ndarray) -> float:
    """Normalised estimation error squared in the 4-D tangent coordinates at the estimate.

    It does not depend on the basis of the tangent space chosen: ``e^T (B^T P B)^-1 e`` with
    ``e = B^T dx`` is the same for ``B A``, any invertible ``A``."""
    return float(nees_batch(x_est, P, x_true)[0])


# ------------------------------------------------------------------------------------- noise
@functools.lru_cache(maxsize=64)
def _chi2_gate(probability: float, dim: int) -> float:
    """``chi2.ppf(probability, dim)``, cached: scipy's ppf costs ~100 us a call, once per update."""
    return math.inf if probability >= 1 else float(chi2.ppf(probability, dim))


@dataclass(frozen=True)
class EkfNoise:
    """Noise model and settings of the payload EKF. Frozen and validated (ValueError).

    Attributes:
        accel_psd: power spectral density of the white noise on ``p_ddot`` [1/s^3] (per axis).
            It covers what the process model lacks: thrust and attitude errors (a thrust-vector
            error ``dF`` moves ``p_ddot`` by ``|dF_perp| / (m_Q l)``), drag, cable stretch, short
            slack phases. Default 0.5, chosen on MuJoCo flights with the default sensors
            (payload error RMS about 5 mm): 0.05 is ~30 % more accurate while the cable stays taut
            but loses track after a slack phase; 4 is ~2x less accurate.
        rate_psd: PSD of white noise on ``p_dot`` [1/s] (usually 0).
        attitude_sigma: noise of the sensed attitude [rad] (enters ``l R^T p``).
        gyro_sigma: per-sample noise of the sensed ``Omega`` [rad/s] (enters the velocity).
        position_floor: isotropic noise added to the ``x_L^B`` covariance [m] (model errors of
            the camera chain: tag offset, detector bias; it also keeps S positive definite).
        velocity_floor: isotropic noise added to the ``x_L^B dot`` covariance [m/s].
        gate_probability: chi-square quantile of the Mahalanobis gate; 1 disables gating.
        init_pdot_sigma: initial standard deviation of ``p_dot`` [1/s] when the filter starts
            from a single position measurement.
        history_s: length of the replay buffer [s] (longer than the camera latency).
        max_step_s: longest prediction sub-step [s].
    """

    accel_psd: float = 0.5
    rate_psd: float = 0.0
    attitude_sigma: float = math.radians(0.2)
    gyro_sigma: float = 5e-3
    position_floor: float = 1.0e-3
    velocity_floor: float = 0.02
    gate_probability: float = 0.9999
    init_pdot_sigma: float = 1.0
    history_s: float = 0.5
    max_step_s: float = 0.005

    def __post_init__(self) -> None:
        for name in (
            "accel_psd",
            "rate_psd",
            "attitude_sigma",
            "gyro_sigma",
            "position_floor",
            "velocity_floor",
            "gate_probability",
            "init_pdot_sigma",
            "history_s",
            "max_step_s",
        ):
            v = finite_number(name, getattr(self, name))
            object.__setattr__(self, name, float(v))
        for name in ("rate_psd", "attitude_sigma", "gyro_sigma"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in (
            "accel_psd",
            "position_floor",
            "velocity_floor",
            "init_pdot_sigma",
            "history_s",
            "max_step_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.gate_probability <= 1:
            raise ValueError(f"gate_probability must be in (0, 1], got {self.gate_probability!r}")

    def gate(self, dim: int) -> float:
        """Gate on the NIS for a measurement of dimension ``dim`` (inf when disabled)."""
        return _chi2_gate(self.gate_probability, int(dim))

    def replace(self, **changes: Any) -> EkfNoise:
        return replace(self, **changes)


DEFAULT_EKF_NOISE = EkfNoise()


# ------------------------------------------------------------------------------------- filter
@dataclass
class UpdateResult:
    """Outcome of one measurement update.

    Attributes:
        status: ``"accepted"``, ``"rejected"`` (gated), ``"too_old"`` (before the replay
            buffer) or ``"not_initialized"``.
        nis: normalised innovation squared (nan when not evaluated).
        dim: dimension of the innovation (2, or 5 with the velocity).
    """

    status: str
    nis: float = float("nan")
    dim: int = 0

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"


@dataclass
class _Node:
    """A snapshot of one input sample (:attr:`PayloadEKF._nodes`; the filter keeps arrays): time,
    thrust over the interval ending here, sensed R and Omega, and the estimate at this time after
    every measurement stamped at or before it (None before the filter starts)."""

    t: float
    f: float
    R: np.ndarray
    Omega: np.ndarray
    x: np.ndarray | None = None
    P: np.ndarray | None = None


@dataclass
class _Meas:
    """A stored measurement, with the sensed attitude interpolated to its time once (valid while
    :attr:`PayloadEKF._att_gen` is ``gen``: only a same-time sample changes the rows it uses)."""

    t: float
    z: np.ndarray
    S: np.ndarray
    seq: int
    result: UpdateResult = field(default_factory=lambda: UpdateResult("accepted"))
    R: np.ndarray | None = None
    Omega: np.ndarray | None = None
    gen: int = -1


def _meas_key(m: _Meas) -> tuple[float, int]:
    return (m.t, m.seq)


_meas_time = operator.attrgetter("t")


def _interp_attitude(
    Ra: np.ndarray, Wa: np.ndarray, ta: float, Rb: np.ndarray, Wb: np.ndarray, tb: float, t: float
) -> tuple[np.ndarray, np.ndarray]:
    """Attitude and body rate at ``ta <= t <= tb``: geodesic R, linear Omega."""
    if t >= tb:
        return Rb, Wb
    if t <= ta:
        return Ra, Wa
    s = (t - ta) / (tb - ta)
    return geodesic(Ra, Rb, s), (1 - s) * Wa + s * Wb


_BUFFER_ROWS = 512  # initial rows of the sample buffer (0.5 s at 500 Hz); doubled when full


class PayloadEKF:
    """The payload EKF (see the module docstring).

    Call :meth:`predict` at every input sample (IMU or control rate) and :meth:`update` with
    each camera-derived measurement once it has arrived. Start it with :meth:`initialize`.

    The input samples and the estimate after each live in preallocated arrays (rows
    ``[_idx[0], _idx[1])``, see :mod:`slungenv.estimation.kernels`) that the compiled
    :func:`~slungenv.estimation.kernels.ekf_predict` updates in place.

    Args:
        params: uses ``m_Q`` and ``l``.
        noise: noise model and settings.
        latency_compensation: apply late measurements at their exposure time (replay); if False
            they are applied at the newest sample as if current.
    """

    def __init__(
        self,
        params: SystemParams,
        noise: EkfNoise = DEFAULT_EKF_NOISE,
        *,
        latency_compensation: bool = True,
    ) -> None:
        if not isinstance(params, SystemParams):
            raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
        if not isinstance(noise, EkfNoise):
            raise TypeError(f"noise must be EkfNoise, got {type(noise).__name__}")
        self.params = params
        self.noise = noise
        self.latency_compensation = bool(latency_compensation)
        self._l = params.l
        self._mQl = params.m_Q * params.l
        self.reset()

    @property
    def cable_length(self) -> float:
        """The cable length ``l`` of the process and measurement models [m]."""
        return self._l

    def set_cable_length(self, l: float) -> None:
        """Use ``l`` [m] from the next prediction and update on (an identified length; the
        buffered samples keep the mean and covariance they were propagated with)."""
        l = float(l)
        if not (math.isfinite(l) and l > 0):
            raise ValueError(f"cable length must be a finite number > 0, got {l!r}")
        self._l = l
        self._mQl = self.params.m_Q * l

    def reset(self) -> None:
        """Forget every sample, measurement and the state."""
        self._alloc(_BUFFER_ROWS)
        self._idx = np.zeros(2, dtype=np.int64)  # live rows [start, end)
        self._meas: list[_Meas] = []
        self._seq = 0
        self._att_gen = 0  # bumped when a sample's R, Omega are replaced (cached attitudes)

    def _alloc(self, n: int) -> None:
        self._T = np.zeros(n)
        self._F = np.zeros(n)
        self._RR = np.zeros((n, 3, 3))
        self._OM = np.zeros((n, 3))
        self._X = np.zeros((n, 6))
        self._PP = np.zeros((n, 6, 6))
        self._HAS = np.zeros(n, dtype=np.bool_)

    def _make_room(self, grow: bool = False) -> None:
        """Move the live rows to the front, doubling the arrays unless that frees half (or
        doubling anyway with ``grow``)."""
        s, e = self._idx.tolist()
        old = self._buffers()
        n = old[0].shape[0]
        if grow or e - s > n // 2:
            self._alloc(2 * n)
        for src, dst in zip(old, self._buffers(), strict=True):
            dst[: e - s] = src[s:e]
        self._idx[:] = (0, e - s)

    # ------------------------------------------------------------------ compiled callers
    def predict_args(self, rows: int) -> tuple:
        """The arguments of :func:`~slungenv.estimation.kernels.ekf_predict` after its ``t, f,
        R, Omega``, with room for ``rows`` more samples: ``(T, F, RR, OM, X, PP, HAS, idx)``
        and ``(mQl, max_step, accel_psd, rate_psd, history_s)``, for a compiled loop that
        predicts several times in one call (the sensing loop's replay). Follow it with
        :meth:`predicted`."""
        while self._T.shape[0] - int(self._idx[1]) < rows:
            self._make_room(grow=self._idx[1] - self._idx[0] + rows > self._T.shape[0])
        nz = self.noise
        return (*self._buffers(), self._idx), (
            self._mQl, nz.max_step_s, nz.accel_psd, nz.rate_psd, nz.history_s,
        )  # fmt: skip

    def _buffers(self) -> tuple[np.ndarray, ...]:
        return self._T, self._F, self._RR, self._OM, self._X, self._PP, self._HAS

    def predicted(self, same_time: int) -> None:
        """The bookkeeping of :meth:`predict` after samples were added by a compiled caller
        (``same_time`` of them replaced the newest sample's attitude): forget the measurements
        older than the buffer."""
        self._att_gen += same_time
        meas = self._meas
        if meas and meas[0].t <= self._T[self._idx[0]]:  # sorted: drop the forgotten ones
            t0 = self._T[self._idx[0]]
            self._meas = [m for m in meas if m.t > t0]

    # ------------------------------------------------------------------ properties
    @property
    def _nodes(self) -> list[_Node]:
        """Snapshot of the live input samples, oldest first (diagnostics and tests)."""
        s, e = self._idx.tolist()
        return [
            _Node(
                t=float(self._T[i]),
                f=float(self._F[i]),
                R=self._RR[i].copy(),
                Omega=self._OM[i].copy(),
                x=self._X[i].copy() if self._HAS[i] else None,
                P=self._PP[i].copy() if self._HAS[i] else None,
            )
            for i in range(s, e)
        ]

    @property
    def initialized(self) -> bool:
        s, e = self._idx
        return bool(e > s and self._HAS[e - 1])

    @property
    def has_samples(self) -> bool:
        """Whether at least one input sample was given."""
        return bool(self._idx[1] > self._idx[0])

    @property
    def t(self) -> float:
        """Time of the newest input sample [s] (nan before the first)."""
        s, e = self._idx
        return float(self._T[e - 1]) if e > s else float("nan")

    @property
    def x(self) -> np.ndarray:
        """Current ``[p, p_dot]`` (a copy)."""
        self._require_init()
        return self._X[self._idx[1] - 1].copy()

    @property
    def P(self) -> np.ndarray:
        """Current covariance (6 x 6, rank 4, a copy)."""
        self._require_init()
        return self._PP[self._idx[1] - 1].copy()

    def newest(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The current ``[p, p_dot]`` and covariance as views of the filter's buffers (None
        before initialisation): for a caller that reads them at once (the identifier at the
        IMU rate) without the copies of :attr:`x` and :attr:`P`; do not keep or write them."""
        e = int(self._idx[1])
        if e > int(self._idx[0]) and self._HAS[e - 1]:
            return self._X[e - 1], self._PP[e - 1]
        return None

    def _require_init(self) -> None:
        if not self.initialized:
            raise RuntimeError("PayloadEKF is not initialized: call initialize() first")

    def _attitude_between(self, j: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(R, Omega) at ``t`` in the interval from row ``j`` to row ``j + 1``."""
        T, RR, OM = self._T, self._RR, self._OM
        return _interp_attitude(RR[j], OM[j], T[j], RR[j + 1], OM[j + 1], T[j + 1], t)

    def attitude_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Sensed (R, Omega) at time ``t`` within the buffer (interpolated between samples)."""
        s, e = self._idx.tolist()
        if e == s:
            raise RuntimeError("no input samples yet")
        if t >= self._T[e - 1]:
            return self._RR[e - 1].copy(), self._OM[e - 1].copy()
        j = self._index_before(t)
        if j < s:
            return self._RR[s].copy(), self._OM[s].copy()
        R, Om = self._attitude_between(j, t)
        return R.copy(), Om.copy()

    def _index_before(self, t: float) -> int:
        """Largest row with ``T[j] < t`` (``_idx[0] - 1`` if none); the times are increasing."""
        s, e = int(self._idx[0]), int(self._idx[1])
        return s + int(self._T[s:e].searchsorted(t, side="left")) - 1

    # ------------------------------------------------------------------ initialise
    def initialize(self, t: float, p: np.ndarray, p_dot: np.ndarray, P: np.ndarray) -> None:
        """Start (or restart) the filter at time ``t`` within the input buffer.

        The state is set at the last input sample at or before ``t`` (at most one input period
        early; before the first sample it is set at the first) and propagated to now; stored
        measurements are dropped.
        """
        if not self.has_samples:
            raise RuntimeError("initialize() needs at least one input sample (call predict first)")
        x = retract(np.concatenate([np.asarray(p, dtype=float), np.asarray(p_dot, dtype=float)]))
        P = np.asarray(P, dtype=float)
        if P.shape != (6, 6) or not np.all(np.isfinite(P)):
            raise ValueError(f"P must be a finite 6x6 matrix, got shape {P.shape}")
        Pi = retraction_jacobian(x)
        s = int(self._idx[0])
        j = max(self._index_before(t + 1e-12), s)
        self._HAS[s:j] = False
        self._X[j] = x
        self._PP[j] = Pi @ (0.5 * (P + P.T)) @ Pi.T
        self._HAS[j] = True
        self._meas.clear()
        self._replay_from(j)

    # ------------------------------------------------------------------ predict
    def predict(self, t: float, f: float, R: np.ndarray, Omega: np.ndarray) -> None:
        """Add the input sample at ``t``: propagate from the previous one with thrust ``f``.

        Args:
            t: time of the sample [s], not earlier than the previous one.
            f: collective thrust applied over the interval that ends at ``t`` [N].
            R, Omega: sensed attitude and body rate at ``t``.
        """
        t = float(t)
        f = float(f)
        R = np.ascontiguousarray(R, dtype=float)  # one compiled specialisation
        Omega = np.ascontiguousarray(Omega, dtype=float)
        if R.shape != (3, 3) or Omega.shape != (3,):
            raise ValueError(f"predict: R must be 3x3 and Omega (3,), got {R.shape}, {Omega.shape}")
        nz = self.noise
        while True:
            code = kernels.ekf_predict(
                self._T,
                self._F,
                self._RR,
                self._OM,
                self._X,
                self._PP,
                self._HAS,
                self._idx,
                t,
                f,
                R,
                Omega,
                self._mQl,
                nz.max_step_s,
                nz.accel_psd,
                nz.rate_psd,
                nz.history_s,
            )
            if code != kernels.PREDICT_FULL:
                break
            self._make_room()
        if code == kernels.PREDICT_SAME_TIME:
            self.predicted(1)
        elif code == kernels.PREDICT_OK:
            self.predicted(0)
        elif code == kernels.PREDICT_NOT_FINITE:
            raise ValueError("predict: t, f, R and Omega must be finite")
        elif code == kernels.PREDICT_EARLIER:
            raise ValueError(f"predict: time {t!r} precedes the last sample {self.t!r}")

    def _propagate(
        self, x: np.ndarray, P: np.ndarray, a: int, t0: float, t1: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Propagate over ``[t0, t1]`` inside the interval from row ``a`` to ``a + 1`` (thrust of
        ``a + 1``): one call into the compiled :func:`~slungenv.estimation.kernels.propagate`."""
        if t1 <= t0:
            return x, P
        nz = self.noise
        T, RR = self._T, self._RR
        return kernels.propagate(
            x,
            P,
            RR[a],
            RR[a + 1],
            T[a],
            T[a + 1],
            self._F[a + 1],
            t0,
            t1,
            self._mQl,
            nz.max_step_s,
            nz.accel_psd,
            nz.rate_psd,
        )

    # ------------------------------------------------------------------ update
    def update(self, t: float, z: np.ndarray, S: np.ndarray) -> UpdateResult:
        """Apply a measurement exposed at ``t``: ``z = x_L^B`` (3) or ``[x_L^B, x_L^B dot]`` (6).

        Args:
            t: exposure time [s] (not later than the newest input sample).
            z: measurement relative to the cable attachment, body frame.
            S: its covariance (3 x 3 or 6 x 6), without the attitude/gyro/floor terms, which the
                filter adds.
        """
        z = np.ascontiguousarray(z, dtype=float).reshape(-1)
        S = np.ascontiguousarray(S, dtype=float)
        if z.shape not in ((3,), (6,)) or S.shape != (z.size, z.size):
            raise ValueError(
                f"update: z must have 3 or 6 entries and S matching, got {z.shape}, {S.shape}"
            )
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(S)) and math.isfinite(t)):
            raise ValueError("update: t, z and S must be finite")
        return self._update(float(t), z, S)

    def estimate_into(
        self, out: np.ndarray, x_Q: np.ndarray, v_Q: np.ndarray, attach: np.ndarray, l: float
    ) -> int:
        """Fill ``out`` (``kernels.EST_SIZE``) with the estimate on the sensed ``x_Q``, ``v_Q``
        (:func:`~slungenv.estimation.kernels.estimate_into`, its layout); returns 1 when
        initialised, 0 before (the hanging-at-rest guess), -1 without any sample."""
        return kernels.estimate_into(
            out, self._X, self._PP, self._HAS, self._RR, self._OM, self._T, self._idx, x_Q, v_Q,
            attach, l,
        )  # fmt: skip

    def update_at(
        self, t: float, z: np.ndarray, S: np.ndarray, R: np.ndarray, Omega: np.ndarray
    ) -> UpdateResult:
        """:meth:`update` for a caller that already has the measurement's attitude
        (:meth:`attitude_at` ``(t)``) and checked float64 ``z``, ``S``: nothing computed or
        checked twice."""
        return self._update(t, z, S, attitude=(R, Omega))

    def _update(
        self,
        t: float,
        z: np.ndarray,
        S: np.ndarray,
        attitude: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> UpdateResult:
        """:meth:`update` on checked float64 arrays; ``attitude``: :meth:`attitude_at` ``(t)``
        when the caller has it (it is not computed again)."""
        if not self.initialized:
            return UpdateResult("not_initialized", dim=z.size)
        s0, e = self._idx.tolist()
        t_last = float(self._T[e - 1])
        if t > t_last + 1e-9:
            raise ValueError(f"update: exposure time {t!r} is after the newest sample {t_last!r}")
        if not self.latency_compensation:
            k = e - 1
            return self._apply(self._X[k], self._PP[k], z, S, self._RR[k], self._OM[k])
        j = self._index_before(t)
        if j < s0 or not self._HAS[j]:
            return UpdateResult("too_old", dim=z.size)
        m = _Meas(t=min(t, t_last), z=z, S=S, seq=self._seq)
        if attitude is not None:
            m.R, m.Omega = attitude
            m.gen = self._att_gen
        self._seq += 1
        # kept in (t, seq) order: seq grows, so m goes after every stored one of its time
        bisect.insort(self._meas, m, key=_meas_key)
        self._replay_from(j)
        return m.result

    def _replay_from(self, j: int) -> None:
        """Re-run every prediction and stored measurement from row ``j`` (which has a state): the
        compiled :func:`~slungenv.estimation.kernels.ekf_replay` between measurements."""
        T = self._T
        e = int(self._idx[1])
        nz = self.noise
        consts = (self._mQl, nz.max_step_s, nz.accel_psd, nz.rate_psd, e)
        bufs = (T, self._F, self._RR, self._X, self._PP, self._HAS)
        x, P = self._X[j].copy(), self._PP[j].copy()
        i, tc = j, float(T[j])
        meas = self._meas  # sorted by time: those stamped after the start row (the others
        # are already in its state)
        for k in range(bisect.bisect_right(meas, tc, key=_meas_time), len(meas)):
            m = meas[k]
            i = kernels.ekf_replay(*bufs, x, P, i, tc, m.t, *consts)
            tc = m.t
            if m.gen != self._att_gen:
                m.R, m.Omega = self._attitude_between(i, m.t)
                m.gen = self._att_gen
            m.result = self._apply(x, P, m.z, m.S, m.R, m.Omega)
        kernels.ekf_replay(*bufs, x, P, i, tc, math.inf, *consts)

    def measurement_cov(
        self, x: np.ndarray, S: np.ndarray, R: np.ndarray, Omega: np.ndarray
    ) -> np.ndarray:
        """``S`` plus the attitude, gyro and floor terms at the state ``x``
        (:func:`~slungenv.estimation.kernels.measurement_cov`)."""
        nz = self.noise
        return kernels.measurement_cov(
            np.ascontiguousarray(x, dtype=float),
            np.ascontiguousarray(S, dtype=float),
            np.ascontiguousarray(R, dtype=float),
            self._l,
            nz.attitude_sigma**2,
            nz.gyro_sigma**2,
            nz.position_floor**2,
            nz.velocity_floor**2,
        )

    def _apply(
        self,
        x: np.ndarray,
        P: np.ndarray,
        z: np.ndarray,
        S: np.ndarray,
        R: np.ndarray,
        Omega: np.ndarray,
    ) -> UpdateResult:
        """One measurement update of ``(x, P)`` in place (unchanged when gated): the compiled
        :func:`~slungenv.estimation.kernels.ekf_update`."""
        nz = self.noise
        dim = 5 if z.size == 6 else 2
        code, nis = kernels.ekf_update(
            x, P, z, S, R, Omega, self._l,
            nz.attitude_sigma**2, nz.gyro_sigma**2, nz.position_floor**2, nz.velocity_floor**2,
            nz.gate(dim),
        )  # fmt: skip
        if code == kernels.UPDATE_ACCEPTED:
            return UpdateResult("accepted", nis, dim)
        if code == kernels.UPDATE_REJECTED:
            return UpdateResult("rejected", nis, dim)
        raise np.linalg.LinAlgError("update: singular innovation covariance")


__all__ = [
    "DEFAULT_EKF_NOISE",
    "EkfNoise",
    "PayloadEKF",
    "UpdateResult",
    "measurement_jacobian",
    "measurement_model",
    "nees",
    "process_jacobian",
    "process_rhs",
    "retract",
    "retraction_jacobian",
    "sphere_basis",
    "nees_batch",
    "tangent_basis",
]
