"""Online identification of the payload mass ``m_L`` and the cable length ``l``.

Nobody weighs a payload before each flight, and the controller's cascade, the planner's flatness
feed-forward and the EKF's cable constraint all use ``m_L`` and ``l``. Both are observable by the
vehicle, so :class:`PayloadIdentifier` estimates them in flight (the adaptive expert,
:class:`slungenv.control.AdaptivePayloadController`, flies on its estimates).

**Mass: the cable force, a linear regression.** The quadrotor feels its thrust, gravity and the
cable: ``m_Q (a_Q + g e3) = F + T p`` with ``F = f R e3``; the payload only gravity and the cable:
``m_L (a_L + g e3) = -T p``. Hence, with the IMU's specific force ``s_w = a_Q + g e3`` (world
frame, at the centre of mass) and the thrust ``F`` (the rotor commands through the motor lag),

    y = F - m_Q s_w = m_L phi,     phi = a_L + g e3 = s_w + l p_ddot,

and ``p_ddot`` comes from the cable model at the filter's ``(p, p_dot)``,
``m_Q l p_ddot = p x (p x F) - m_Q l |p_dot|^2 p`` (MODEL.md), so
``phi = s_w + (p (p . F) - F) / m_Q - l |p_dot|^2 p``. ``y`` and ``phi`` are 3-vectors; the
estimate is the weighted least-squares slope ``m_L = sum w phi . y / sum w |phi|^2`` with an
exponential forgetting weight ``w`` (time constant ``forget_s``) and the nominal value as a weak
prior. A sample is used only while the cable pulls (``-p . y`` above ``min_tension_frac`` of the
nominal payload weight) and ``|phi|`` is not small (a payload in near free fall says nothing about
its mass). On ground truth (``obs_mode="state"``) the accelerations are the velocity
differences over the control period and the thrust the rotors' actual one
(:meth:`add_state_pair`).

**Length: a direct measurement.** The camera reports the tag's apparent size
(:func:`slungenv.sensors.tag_range`: its range from the camera), which with the bearing places the
tag in the body frame without using ``l``; ``l`` is then the distance from the attachment point to
the payload centre (``tag_height`` below the tag). Each accepted detection (the EKF's gate rejects
outliers first) gives one sample with its variance; the estimate is their forgetting-weighted,
inverse-variance mean with the nominal length as a weak prior. On ground truth the sample is the
attachment-to-payload distance itself (while taut).

**Robustness.** The estimates drive the feed-forward, so a bad sample must not move them: a
mass sample waits for the length estimate, for the filter's cable rate to be known
(``max_pdot_sigma``) and for its track to be confirmed by consecutive accepted detections
(:data:`~slungenv.estimation.estimator.CONFIRMED_TRACK`: a filter started from a false detection
is garbage until it starts over), and is gated on its residual (``mass_gate``); the length starts
from the median of its first samples and is gated from then on (``length_gate``). A gate that
keeps rejecting (the estimate, not the data, is off) restarts that estimate from its prior.

**Uncertainty.** Each estimate carries its variance: the prior's and the samples' information,
with the scatter of the residuals about the current estimate as the per-sample noise (estimated
online, not assumed) and inflated by ``corr_samples``: successive IMU samples share the slowly
varying model errors (the motor-lag thrust model, the filter's ``p``), so they are not
independent; the inflation is the residuals' correlation length in samples, measured on seeded
flights (``tests/test_identification.py`` checks the normalised error squared on others).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from slungenv.fma import dot3
from slungenv.params import SystemParams, finite_number, float_array

MASS_RANGE = (0.2, 3.0)
"""Factor range of the mass estimate about the nominal (clamped: a wild early sample must not
command a wild feed-forward)."""

LENGTH_RANGE = (0.5, 2.0)
"""Factor range of the length estimate about the nominal."""

LENGTH_SYSTEMATIC_REL = {"geometry": 0.0015, "image": 0.005}
"""Systematic error of a camera length sample, relative to the length, by camera path: what
averaging does not remove (the apparent-size range's model error), added to the stated variance
of the estimate. Geometric path: over 24 seeded flights of random vehicles (96 samples at 1-4 s)
the length error has mean -0.08 % and standard deviation 0.18 % (0.15 % gives a mean NEES of
about 0.9). Image path: on the image path's renders (one sample per pixel) the detector's range
from the tag's apparent size is -0.17 % +- 0.05 % off (mean and its standard error over 300
rendered frames; +0.05 % +- 0.14 % over the 60 of ``tests/test_tag_size.py``), so 0.5 % (kept from 4-sample
renders, where it was +0.23 % +- 0.25 % after the then size bias)."""


@dataclass(frozen=True)
class IdentificationConfig:
    """Settings of :class:`PayloadIdentifier`.

    Attributes:
        mass_prior_sigma: prior standard deviation of ``m_L``, relative to the nominal.
        length_prior_sigma: prior standard deviation of ``l``, relative to the nominal.
        forget_s: forgetting time constant of both estimates [s] (``inf``: none).
        force_sigma: per-sample standard deviation of the cable-force residual assumed until
            ``min_samples`` samples give their own scatter [N].
        min_tension_frac: a mass sample needs a cable force of at least this fraction of the
            nominal payload weight.
        min_phi: a mass sample needs ``|a_L + g e3|`` of at least this fraction of ``g``.
        corr_samples: variance inflation for correlated IMU-rate samples (module docstring).
        min_samples: samples before the residual scatter replaces ``force_sigma``.
        length_gate: a length sample further than this many standard deviations (its own and
            the estimate's, the prior's at first) from the estimate is rejected.
        mass_gate: a mass sample whose residual ``|y - m_L phi|`` exceeds this many times the
            residual scatter (per component) is rejected (after ``min_samples``): the cable
            snapping taut after a slack instant, when the filter's taut-cable ``p_ddot`` is
            wrong (it moved the mass 6 % on a 67 deg swing without the gate).
        mass_restart_after: this many consecutive rejected mass samples restart the mass
            estimate from its prior (the gate must not lock a wrong estimate in).
        length_start_samples: camera length samples held back to start the length estimate
            from their median.
        max_pdot_sigma: mass samples wait until the filter's cable-rate uncertainty (RMS over
            its two tangent directions) is below this [rad/s]: right after the filter starts
            from one detection, ``p_dot`` is unknown and ``phi`` with it.
    """

    mass_prior_sigma: float = 0.5
    length_prior_sigma: float = 0.2
    forget_s: float = 4.0
    force_sigma: float = 0.05
    min_tension_frac: float = 0.2
    min_phi: float = 0.2
    corr_samples: float = 10.0  # mass NEES 0.81 on those 96 samples
    min_samples: int = 10
    length_gate: float = 5.0
    mass_gate: float = 5.0
    mass_restart_after: int = 100
    length_start_samples: int = 3
    max_pdot_sigma: float = 0.1

    def __post_init__(self) -> None:
        positive = ("mass_prior_sigma", "length_prior_sigma", "force_sigma", "corr_samples")
        for name in (*positive, "max_pdot_sigma", "length_gate", "mass_gate"):
            if not finite_number(name, getattr(self, name)) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("min_tension_frac", "min_phi"):
            if not 0 <= finite_number(name, getattr(self, name)) < 1:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)!r}")
        f = self.forget_s
        if isinstance(f, bool) or not isinstance(f, (int, float)) or math.isnan(f) or f <= 0:
            raise ValueError(f"forget_s must be > 0 (inf: no forgetting), got {f!r}")
        for name in ("min_samples", "mass_restart_after", "length_start_samples"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


# An accumulator's state (one float64 array, so compiled callers update it in place): the prior
# and its information, the last sample time, the samples used, the forgetting-weighted sums of
# phi . phi, phi . y, y . y, the squared weights times phi . phi, and the weights.
A_PRIOR, A_INFO, A_T, A_N, A_PP, A_PY, A_YY, A_W2PP, A_W, A_SIZE = range(10)
# The identifier's state besides its accumulators: the estimates, the mass gate's consecutive
# rejections, its rejections and restarts.
ST_ML, ST_L, ST_MASS_RUN, ST_MASS_REJECTED, ST_MASS_RESTARTS, ST_SIZE = range(6)
# The mass sample kernel's settings (PayloadIdentifier._kernel_config): the tension and |phi|^2
# floors, min_samples, the gate 3 mass_gate^2, mass_restart_after, forget_s, force_sigma^2,
# frozen, the clamp, the prior and its information, the P trace bound 2 max_pdot_sigma^2, m_Q.
K_TENSION, K_PHI2, K_MIN_N, K_GATE, K_RESTART, K_FORGET, K_FORCE_VAR, K_FROZEN = range(8)
K_LO, K_HI, K_M0, K_INFO0, K_PDOT_VAR, K_MQ, K_SIZE = range(8, 15)


def _field(i: int, kind: type = float) -> property:
    """An accumulator field as a property of its array entry ``i``."""

    def get(self: _Accumulator) -> Any:
        return kind(self.v[i])

    def put(self: _Accumulator, value: float) -> None:
        self.v[i] = value

    return property(get, put)


class _Accumulator:
    """Forgetting-weighted sums of one scalar regression ``y = theta phi`` (phi . phi, phi . y,
    y . y and the squared weights for the variance), with a fixed prior; the fields live in
    ``v`` (layout ``A_*``), which the compiled mass sample updates in place."""

    __slots__ = ("v",)

    def __init__(self, prior: float, prior_sigma: float) -> None:
        self.v = np.zeros(A_SIZE)
        self.restart(prior, prior_sigma)

    def restart(self, prior: float, prior_sigma: float) -> None:
        """No samples, this prior (in place)."""
        self.v[:] = 0.0
        self.v[A_PRIOR] = prior
        self.v[A_INFO] = 1.0 / prior_sigma**2
        self.v[A_T] = -math.inf

    prior = _field(A_PRIOR)
    prior_info = _field(A_INFO)
    n = _field(A_N, int)
    s_pp = _field(A_PP)
    s_py = _field(A_PY)
    s_yy = _field(A_YY)
    s_w2pp = _field(A_W2PP)
    s_w = _field(A_W)

    def add(self, t: float, tau: float, pp: float, py: float, yy: float, w2pp: float) -> None:
        """One sample's terms (after the decay to ``t``)."""
        _decay(self.v, t, tau)
        v = self.v
        v[A_PP] += pp
        v[A_PY] += py
        v[A_YY] += yy
        v[A_W2PP] += w2pp
        v[A_W] += 1.0
        v[A_N] += 1.0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _pymax(a, b):
    """Python's ``max(a, b)`` (``a`` unless ``b > a``: a NaN ``a`` stays)."""
    return b if b > a else a


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _pymin(a, b):
    """Python's ``min(a, b)``."""
    return b if b < a else a


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _decay(a, t, tau):
    """Forget the sums of ``a`` (layout ``A_*``) from its last sample to ``t`` (``tau`` the
    time constant, inf: none)."""
    if a[A_N] != 0.0 and math.isfinite(tau) and t > a[A_T]:
        lam = math.exp(-(t - a[A_T]) / tau)
        a[A_PP] *= lam
        a[A_PY] *= lam
        a[A_YY] *= lam
        a[A_W] *= lam
        a[A_W2PP] *= lam * lam
    a[A_T] = _pymax(a[A_T], t)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _mass_noise_var(a, st, k):
    """Per-component variance of the cable-force residual: ``force_sigma^2`` until
    ``min_samples``, then the weighted scatter about the current slope."""
    if a[A_N] < k[K_MIN_N] or a[A_W] <= 0.0:
        return k[K_FORCE_VAR]
    m = st[ST_ML]
    r2 = _pymax(a[A_YY] - 2.0 * m * a[A_PY] + m * m * a[A_PP], 0.0) / (3.0 * a[A_W])
    return _pymax(r2, 1e-12)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def mass_sample_kernel(a, st, len_n, k, t, y, phi, p):
    """:meth:`PayloadIdentifier.add_mass_sample` on the mass accumulator ``a``, the state
    ``st`` (``ST_*``) and the settings ``k`` (``K_*``), ``len_n`` the length samples so far:
    whether the sample was used."""
    if len_n == 0.0:
        return False  # phi needs the cable direction, which a wrong length biases
    tension = -(y[0] * p[0] + y[1] * p[1] + y[2] * p[2])
    pp = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
    if not (math.isfinite(tension) and math.isfinite(pp)):
        return False
    if tension < k[K_TENSION] or pp < k[K_PHI2]:
        return False
    m = st[ST_ML]
    r0, r1, r2 = y[0] - m * phi[0], y[1] - m * phi[1], y[2] - m * phi[2]
    if a[A_N] >= k[K_MIN_N] and (r0 * r0 + r1 * r1 + r2 * r2) > k[K_GATE] * _mass_noise_var(
        a, st, k
    ):
        st[ST_MASS_REJECTED] += 1.0
        st[ST_MASS_RUN] += 1.0
        if st[ST_MASS_RUN] >= k[K_RESTART]:  # the estimate, not the data, is off
            a[:] = 0.0
            a[A_PRIOR], a[A_INFO], a[A_T] = k[K_M0], k[K_INFO0], -math.inf
            st[ST_ML], st[ST_MASS_RUN] = k[K_M0], 0.0
            st[ST_MASS_RESTARTS] += 1.0
        return False
    st[ST_MASS_RUN] = 0.0
    _decay(a, t, k[K_FORGET])
    a[A_PP] += pp
    a[A_PY] += phi[0] * y[0] + phi[1] * y[1] + phi[2] * y[2]
    a[A_YY] += y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
    a[A_W2PP] += pp
    a[A_W] += 1.0
    a[A_N] += 1.0
    if k[K_FROZEN] == 0.0:
        nv = k[K_FORCE_VAR]  # a fixed weight: the slope does not depend on the noise
        est = (a[A_PRIOR] * a[A_INFO] + a[A_PY] / nv) / (a[A_INFO] + a[A_PP] / nv)
        st[ST_ML] = _pymin(_pymax(est, k[K_LO]), k[K_HI])
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def imu_mass_sample_kernel(a, st, len_n, k, t, f, R, s_w, p, p_dot, P):
    """:meth:`PayloadIdentifier.add_imu_sample` (the arguments of :func:`mass_sample_kernel`
    and the sample's): the sample waits for the filter's cable rate (``P``'s trace bound),
    then :func:`_imu_regressor` and :func:`mass_sample_kernel`. The sensing loop's compiled
    replay calls it at the IMU rate."""
    if P[3, 3] + P[4, 4] + P[5, 5] > k[K_PDOT_VAR]:
        return False  # (the ambient 3x3 block of a 2-dof tangent covariance: trace / 2)
    y, phi = np.empty(3), np.empty(3)
    _imu_regressor(f, R, s_w, p, p_dot, k[K_MQ], st[ST_L], y, phi)
    return mass_sample_kernel(a, st, len_n, k, t, y, phi, p)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _imu_regressor(f, R, s_w, p, p_dot, mQ, l, y, phi):
    """An IMU sample's regressor, numpy's ``F = f R e3``, ``y = F - m_Q s_w`` and
    ``phi = s_w + (p.F p - F) / m_Q - l |p_dot|^2 p`` in its order (the dot products as
    ``@`` sums them: :func:`~slungenv.fma.dot3`), one call at the IMU rate."""
    F0, F1, F2 = f * R[0, 2], f * R[1, 2], f * R[2, 2]
    pF = dot3(p[0], p[1], p[2], F0, F1, F2)
    k = l * dot3(p_dot[0], p_dot[1], p_dot[2], p_dot[0], p_dot[1], p_dot[2])
    for i, Fi in enumerate((F0, F1, F2)):
        y[i] = Fi - mQ * s_w[i]
        phi[i] = (s_w[i] + (pF * p[i] - Fi) / mQ) - k * p[i]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _cable_length(x_L, x_Q, R, attach):
    """``|x_L - x_Q - R attach|``, numpy's order (``R attach`` as ``dgemv`` sums a row, the
    norm as :func:`~slungenv.fma.dot3`)."""
    d = np.empty(3)
    for i in range(3):
        d[i] = x_L[i] - x_Q[i] - dot3(R[i, 1], R[i, 0], R[i, 2], attach[1], attach[0], attach[2])
    return math.sqrt(dot3(d[0], d[1], d[2], d[0], d[1], d[2]))


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _state_pair_regressor(u0, R0, u1, R1, vQ0, vQ1, vL0, vL1, dt, g, mQ, y, phi):
    """:meth:`PayloadIdentifier.add_state_pair`'s mass regressor in numpy's order: the thrust
    ``F = (sum of the rotor thrusts) R e3`` at both states (the sum from the first, as
    ``np.sum`` adds a few numbers), ``s_w`` and ``phi`` the quadrotor's and the payload's
    velocity differences over ``dt`` plus ``g e3``, ``y = (F0 + F1) / 2 - m_Q s_w``."""
    f0, f1 = u0[0], u1[0]
    for j in range(1, u0.shape[0]):
        f0 += u0[j]
    for j in range(1, u1.shape[0]):
        f1 += u1[j]
    for i in range(3):
        s_w = (vQ1[i] - vQ0[i]) / dt
        ph = (vL1[i] - vL0[i]) / dt
        if i == 2:
            s_w += g
            ph += g
        y[i] = 0.5 * (f0 * R0[i, 2] + f1 * R1[i, 2]) - mQ * s_w
        phi[i] = ph


def _f64(x: Any) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=float)


def _time(t: Any) -> float:
    """A sample time as a float (a string or a bool is refused, not parsed)."""
    if isinstance(t, (str, bytes, bool)) or not isinstance(t, (int, float, np.number)):
        raise TypeError(f"t must be a number, got {t!r}")
    return float(t)


_NO_COV = np.zeros((6, 6))  # add_imu_sample without a covariance: no wait for the cable rate


class PayloadIdentifier:
    """Online estimates of ``m_L`` and ``l`` (module docstring), starting at the nominal model.

    Args:
        nominal: the model the vehicle is told (its ``m_L``, ``l`` are the priors; ``m_Q``,
            ``g``, the attachment point are taken as known).
        config: :class:`IdentificationConfig`.
        frozen: keep the nominal values (samples are counted but not used): the adaptive
            controller then flies exactly the nominal expert.
    """

    def __init__(
        self,
        nominal: SystemParams,
        config: IdentificationConfig | None = None,
        *,
        frozen: bool = False,
    ) -> None:
        if not isinstance(nominal, SystemParams):
            raise TypeError(f"nominal must be SystemParams, got {type(nominal).__name__}")
        self.nominal = nominal
        self.config = IdentificationConfig() if config is None else config
        if not isinstance(self.config, IdentificationConfig):
            raise TypeError(f"config must be IdentificationConfig, got {type(config).__name__}")
        self.frozen = bool(frozen)
        self._attach = np.array(nominal.attach_offset, dtype=float)
        self._st = np.zeros(ST_SIZE)
        self._mass = _Accumulator(nominal.m_L, self.config.mass_prior_sigma * nominal.m_L)
        self._len = _Accumulator(nominal.l, self.config.length_prior_sigma * nominal.l)
        self._kernel_key: tuple[Any, ...] = ()
        self.reset()

    def reset(self) -> None:
        """Back to the nominal model, no samples."""
        nom = self.nominal
        self._restart_mass()
        self._restart_length()
        self._st[ST_MASS_REJECTED] = self._st[ST_MASS_RESTARTS] = 0.0
        self._len_rejected = self._len_restarts = 0
        self._len_floor = 0.0  # the largest systematic relative error of the samples so far
        self._params: SystemParams | None = nom
        self._params_key = (nom.m_L, nom.l)

    def _restart_mass(self) -> None:
        """The mass estimate back to its prior, no samples."""
        m0 = self.nominal.m_L
        self._mass.restart(m0, self.config.mass_prior_sigma * m0)
        self._st[ST_ML] = m0
        self._st[ST_MASS_RUN] = 0.0  # consecutive rejections

    def _restart_length(self) -> None:
        """The length estimate back to its prior, no samples (none held back either)."""
        l0 = self.nominal.l
        self._len.restart(l0, self.config.length_prior_sigma * l0)
        self._st[ST_L] = l0
        self._len_run = 0
        self._len_start: list[tuple[float, float, float]] = []  # held back (robust start)

    # ------------------------------------------------------------------ estimates
    @property
    def m_L(self) -> float:
        """Payload mass estimate [kg]."""
        return float(self._st[ST_ML])

    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        """Cable length estimate [m]."""
        return float(self._st[ST_L])

    @property
    def m_L_var(self) -> float:
        """Variance of the mass estimate [kg^2]."""
        return self._variance(self._mass, _mass_noise_var(self._mass.v, self._st, self._kernel()))

    @property
    def l_var(self) -> float:
        """Variance of the length estimate [m^2]."""
        a = self._len
        # length samples are weighted by their own variance: s_pp = sum w / v, s_w2pp = sum w^2 / v
        info = a.prior_info + a.s_pp
        if not a.n:
            return 1.0 / a.prior_info
        return (a.s_w2pp + a.prior_info) / info**2 + (self._len_floor * self.l) ** 2

    @property
    def samples(self) -> dict[str, int]:
        """Samples used so far (mass, length) and length samples rejected by the gate."""
        return {
            "mass": self._mass.n,
            "length": self._len.n,
            "mass_rejected": int(self._st[ST_MASS_REJECTED]),
            "mass_restarts": int(self._st[ST_MASS_RESTARTS]),
            "length_rejected": self._len_rejected,
            "length_restarts": self._len_restarts,
        }

    def params(self) -> SystemParams:
        """The nominal model with the current ``m_L`` and ``l`` (cached until they change)."""
        key = (self.m_L, self.l)
        if key != self._params_key or self._params is None:
            self._params = self.nominal.replace(m_L=key[0], cable_length=key[1])
            self._params_key = key
        return self._params

    def _kernel(self) -> np.ndarray:
        """The settings of :func:`mass_sample_kernel` (layout ``K_*``), rebuilt when the
        config, the nominal model or ``frozen`` is replaced."""
        key, old = (self.config, self.nominal, self.frozen), self._kernel_key
        if not old or old[0] is not key[0] or old[1] is not key[1] or old[2] != key[2]:
            c, nom, m0 = self.config, self.nominal, self.nominal.m_L
            lo, hi = MASS_RANGE
            k = np.empty(K_SIZE)
            k[K_TENSION] = c.min_tension_frac * nom.m_L * nom.g
            k[K_PHI2] = (c.min_phi * nom.g) ** 2
            k[K_MIN_N], k[K_GATE] = c.min_samples, 3.0 * c.mass_gate**2
            k[K_RESTART], k[K_FORGET] = c.mass_restart_after, c.forget_s
            k[K_FORCE_VAR], k[K_FROZEN] = c.force_sigma**2, float(self.frozen)
            k[K_LO], k[K_HI] = lo * m0, hi * m0
            k[K_M0], k[K_INFO0] = m0, 1.0 / (c.mass_prior_sigma * m0) ** 2
            k[K_PDOT_VAR], k[K_MQ] = 2.0 * c.max_pdot_sigma**2, nom.m_Q
            self._kernel_key, self._kernel_cfg = key, k
        return self._kernel_cfg

    def sample_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(mass accumulator, state, length accumulator, settings)``: the arrays of
        :func:`imu_mass_sample_kernel` (``len_n`` is the length accumulator's ``A_N``), for a
        compiled caller that feeds IMU samples itself (the sensing loop's replay)."""
        return self._mass.v, self._st, self._len.v, self._kernel()

    def _variance(self, a: _Accumulator, noise_var: float) -> float:
        # The slope weighs every sample with 1 / force_sigma^2; its variance is the sandwich of
        # that weighting with the residuals' own scatter, counted with the squared forgetting
        # weights and inflated for their correlation (the prior as one more measurement).
        c = self.config
        wf = 1.0 / c.force_sigma**2
        info = a.prior_info + wf * a.s_pp
        data = c.corr_samples * noise_var * wf * wf * a.s_w2pp
        return (a.prior_info + data) / info**2

    # ------------------------------------------------------------------ samples
    def add_mass_sample(self, t: float, y: np.ndarray, phi: np.ndarray, p: np.ndarray) -> bool:
        """One cable-force sample at ``t``: ``y = F - m_Q s_w`` [N], ``phi = a_L + g e3``
        [m/s^2] and the cable direction ``p`` (module docstring). Returns whether it was used."""
        y, phi, p = (float_array(k, v, (3,)) for k, v in (("y", y), ("phi", phi), ("p", p)))
        return bool(
            mass_sample_kernel(
                self._mass.v, self._st, self._len.v[A_N], self._kernel(), _time(t), y, phi, p
            )
        )

    def add_length_sample(
        self, t: float, l_meas: float, var: float, systematic_rel: float = 0.0
    ) -> bool:
        """One cable-length sample [m] with its (random) variance [m^2] and its systematic
        relative error (:data:`LENGTH_SYSTEMATIC_REL`). Returns whether it was used.

        Robust start: the first ``length_start_samples`` plausible samples (within
        :data:`LENGTH_RANGE`) are held back, and those within ``length_gate`` of their median
        start the estimate (one false detection among three cannot: its size is random);
        after that a sample is gated against the estimate, and ``min_samples`` consecutive
        rejections (the estimate, not the data, is off) start over."""
        c, nom = self.config, self.nominal
        lo, hi = LENGTH_RANGE
        if not (math.isfinite(l_meas) and math.isfinite(var) and var > 0):
            return False
        if not lo * nom.l <= l_meas <= hi * nom.l:
            self._len_rejected += 1
            return False
        self._len_floor = max(self._len_floor, float(systematic_rel))
        a = self._len
        if a.n == 0:  # the robust start
            self._len_start.append((t, l_meas, var))
            if len(self._len_start) < c.length_start_samples:
                return True
            med = float(np.median([s[1] for s in self._len_start]))
            first, self._len_start = self._len_start, []
            used = False
            for ts, ls, vs in first:
                if (ls - med) ** 2 <= c.length_gate**2 * vs:
                    self._add_length(ts, ls, vs)
                    used = True
                else:
                    self._len_rejected += 1
            return used
        if (l_meas - self.l) ** 2 > c.length_gate**2 * (var + self.l_var):
            # (the stated variance includes the systematic floor: the gate is not too tight)
            self._len_rejected += 1
            self._len_run += 1
            if self._len_run >= c.min_samples:
                self._restart_length()
                self._len_restarts += 1
            return False
        self._len_run = 0
        self._add_length(t, l_meas, var)
        return True

    def _add_length(self, t: float, l_meas: float, var: float) -> None:
        c, nom, a = self.config, self.nominal, self._len
        a.add(t, c.forget_s, 1.0 / var, l_meas / var, 0.0, 1.0 / var)
        if not self.frozen:
            est = (a.prior * a.prior_info + a.s_py) / (a.prior_info + a.s_pp)
            lo, hi = LENGTH_RANGE
            self._st[ST_L] = min(max(est, lo * nom.l), hi * nom.l)

    def add_imu_sample(
        self,
        t: float,
        f: float,
        R: np.ndarray,
        s_w: np.ndarray,
        p: np.ndarray,
        p_dot: np.ndarray,
        P: np.ndarray | None = None,
    ) -> bool:
        """A mass sample from the IMU: thrust ``f`` [N] along ``R e3``, the world specific force
        ``s_w`` at the centre of mass [m/s^2] and the filter's cable state ``(p, p_dot)`` with
        its covariance ``P`` (6x6; the sample waits for ``max_pdot_sigma``)."""
        R = float_array("R", R, (3, 3))
        s_w, p, p_dot = (
            float_array(k, v, (3,)) for k, v in (("s_w", s_w), ("p", p), ("p_dot", p_dot))
        )
        P = _NO_COV if P is None else float_array("P", P, (6, 6))
        a, st, ln, k = self.sample_args()
        return bool(
            imu_mass_sample_kernel(a, st, ln[A_N], k, _time(t), float(f), R, s_w, p, p_dot, P)
        )

    def add_state_pair(self, prev: Any, cur: Any) -> None:
        """Samples from two successive true states (``obs_mode="state"``): the mass from the
        velocity differences and the mean actual thrust vector over the interval, the length
        from the attachment-to-payload distance (while taut)."""
        nom = self.nominal
        dt = float(cur.t) - float(prev.t)
        if cur.x_Q is not None and bool(cur.taut):
            length = _cable_length(_f64(cur.x_L), _f64(cur.x_Q), _f64(cur.R), self._attach)
            self.add_length_sample(float(cur.t), length, 1e-6)
        if not dt > 0 or prev.v_Q is None or cur.v_Q is None:
            return
        if prev.motor_thrusts is None or cur.motor_thrusts is None:
            return
        y, phi = np.empty(3), np.empty(3)
        _state_pair_regressor(
            _f64(prev.motor_thrusts), _f64(prev.R), _f64(cur.motor_thrusts), _f64(cur.R),
            _f64(prev.v_Q), _f64(cur.v_Q), _f64(prev.v_L), _f64(cur.v_L), dt, nom.g, nom.m_Q,
            y, phi,
        )  # fmt: skip
        mass_sample_kernel(
            self._mass.v, self._st, self._len.v[A_N], self._kernel(), float(cur.t), y, phi,
            _f64(cur.p),
        )  # fmt: skip

    def record(self) -> dict[str, float]:
        """The current estimates and standard deviations (for logs and metrics)."""
        return {
            "m_L": self.m_L,
            "l": self.l,
            "m_L_sigma": math.sqrt(self.m_L_var),
            "l_sigma": math.sqrt(self.l_var),
        }


__all__ = [
    "LENGTH_RANGE",
    "LENGTH_SYSTEMATIC_REL",
    "MASS_RANGE",
    "IdentificationConfig",
    "PayloadIdentifier",
]
