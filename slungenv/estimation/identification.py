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
from slungenv.params import SystemParams, finite_number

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


class _Accumulator:
    """Forgetting-weighted sums of one scalar regression ``y = theta phi`` (phi . phi, phi . y,
    y . y and the squared weights for the variance), with a fixed prior."""

    __slots__ = ("prior", "prior_info", "t", "n", "s_pp", "s_py", "s_yy", "s_w2pp", "s_w")

    def __init__(self, prior: float, prior_sigma: float) -> None:
        self.prior = prior
        self.prior_info = 1.0 / prior_sigma**2
        self.t = -math.inf
        self.n = 0
        self.s_pp = self.s_py = self.s_yy = self.s_w2pp = self.s_w = 0.0

    def decay(self, t: float, tau: float) -> None:
        if self.n and math.isfinite(tau) and t > self.t:
            lam = math.exp(-(t - self.t) / tau)
            self.s_pp *= lam
            self.s_py *= lam
            self.s_yy *= lam
            self.s_w *= lam
            self.s_w2pp *= lam * lam
        self.t = max(self.t, t)


@numba.njit(cache=True)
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
        self.reset()

    def reset(self) -> None:
        """Back to the nominal model, no samples."""
        nom = self.nominal
        self._restart_mass()
        self._restart_length()
        self._mass_rejected = self._mass_restarts = 0
        self._len_rejected = self._len_restarts = 0
        self._len_floor = 0.0  # the largest systematic relative error of the samples so far
        self._params: SystemParams | None = nom
        self._params_key = (nom.m_L, nom.l)

    def _restart_mass(self) -> None:
        """The mass estimate back to its prior, no samples."""
        m0 = self.nominal.m_L
        self._mass = _Accumulator(m0, self.config.mass_prior_sigma * m0)
        self._m_L = m0
        self._mass_run = 0  # consecutive rejections

    def _restart_length(self) -> None:
        """The length estimate back to its prior, no samples (none held back either)."""
        l0 = self.nominal.l
        self._len = _Accumulator(l0, self.config.length_prior_sigma * l0)
        self._l = l0
        self._len_run = 0
        self._len_start: list[tuple[float, float, float]] = []  # held back (robust start)

    # ------------------------------------------------------------------ estimates
    @property
    def m_L(self) -> float:
        """Payload mass estimate [kg]."""
        return self._m_L

    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        """Cable length estimate [m]."""
        return self._l

    @property
    def m_L_var(self) -> float:
        """Variance of the mass estimate [kg^2]."""
        return self._variance(self._mass, self._mass_noise_var())

    @property
    def l_var(self) -> float:
        """Variance of the length estimate [m^2]."""
        a = self._len
        # length samples are weighted by their own variance: s_pp = sum w / v, s_w2pp = sum w^2 / v
        info = a.prior_info + a.s_pp
        if not a.n:
            return 1.0 / a.prior_info
        return (a.s_w2pp + a.prior_info) / info**2 + (self._len_floor * self._l) ** 2

    @property
    def samples(self) -> dict[str, int]:
        """Samples used so far (mass, length) and length samples rejected by the gate."""
        return {
            "mass": self._mass.n,
            "length": self._len.n,
            "mass_rejected": self._mass_rejected,
            "mass_restarts": self._mass_restarts,
            "length_rejected": self._len_rejected,
            "length_restarts": self._len_restarts,
        }

    def params(self) -> SystemParams:
        """The nominal model with the current ``m_L`` and ``l`` (cached until they change)."""
        key = (self._m_L, self._l)
        if key != self._params_key or self._params is None:
            self._params = self.nominal.replace(m_L=self._m_L, cable_length=self._l)
            self._params_key = key
        return self._params

    def _mass_noise_var(self) -> float:
        a, c = self._mass, self.config
        if a.n < c.min_samples or a.s_w <= 0:
            return c.force_sigma**2
        # weighted residual scatter about the current slope, per component of y
        m = self._m_L
        r2 = max(a.s_yy - 2.0 * m * a.s_py + m * m * a.s_pp, 0.0) / (3.0 * a.s_w)
        return max(r2, 1e-12)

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
        c, nom = self.config, self.nominal
        if self._len.n == 0:
            return False  # phi needs the cable direction, which a wrong length biases
        tension = -(y[0] * p[0] + y[1] * p[1] + y[2] * p[2])
        pp = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
        if not (math.isfinite(tension) and math.isfinite(pp)):
            return False
        if tension < c.min_tension_frac * nom.m_L * nom.g or pp < (c.min_phi * nom.g) ** 2:
            return False
        a = self._mass
        m = self._m_L
        r = (y[0] - m * phi[0], y[1] - m * phi[1], y[2] - m * phi[2])
        if a.n >= c.min_samples and (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) > (
            3.0 * c.mass_gate**2 * self._mass_noise_var()
        ):
            self._mass_rejected += 1
            self._mass_run += 1
            if self._mass_run >= c.mass_restart_after:  # the estimate, not the data, is off
                self._restart_mass()
                self._mass_restarts += 1
            return False
        self._mass_run = 0
        a.decay(t, c.forget_s)
        py = phi[0] * y[0] + phi[1] * y[1] + phi[2] * y[2]
        a.s_pp += pp
        a.s_py += py
        a.s_yy += y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
        a.s_w2pp += pp
        a.s_w += 1.0
        a.n += 1
        if not self.frozen:
            nv = c.force_sigma**2  # a fixed weight: the slope does not depend on the noise
            m = (a.prior * a.prior_info + a.s_py / nv) / (a.prior_info + a.s_pp / nv)
            lo, hi = MASS_RANGE
            self._m_L = min(max(m, lo * nom.m_L), hi * nom.m_L)
        return True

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
        if (l_meas - self._l) ** 2 > c.length_gate**2 * (var + self.l_var):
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
        a.decay(t, c.forget_s)
        a.s_pp += 1.0 / var
        a.s_py += l_meas / var
        a.s_w2pp += 1.0 / var
        a.s_w += 1.0
        a.n += 1
        if not self.frozen:
            est = (a.prior * a.prior_info + a.s_py) / (a.prior_info + a.s_pp)
            lo, hi = LENGTH_RANGE
            self._l = min(max(est, lo * nom.l), hi * nom.l)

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
        if P is not None and P[3, 3] + P[4, 4] + P[5, 5] > 2.0 * self.config.max_pdot_sigma**2:
            return False  # (the ambient 3x3 block of a 2-dof tangent covariance: trace / 2)
        y, phi = np.empty(3), np.empty(3)
        _imu_regressor(
            float(f), np.ascontiguousarray(R, dtype=float), np.ascontiguousarray(s_w, dtype=float),
            np.ascontiguousarray(p, dtype=float), np.ascontiguousarray(p_dot, dtype=float),
            self.nominal.m_Q, self._l, y, phi,
        )  # fmt: skip
        return self.add_mass_sample(t, y, phi, p)

    def add_state_pair(self, prev: Any, cur: Any) -> None:
        """Samples from two successive true states (``obs_mode="state"``): the mass from the
        velocity differences and the mean actual thrust vector over the interval, the length
        from the attachment-to-payload distance (while taut)."""
        nom = self.nominal
        dt = float(cur.t) - float(prev.t)
        if cur.x_Q is not None and bool(cur.taut):
            d = np.asarray(cur.x_L) - np.asarray(cur.x_Q) - np.asarray(cur.R) @ self._attach
            self.add_length_sample(float(cur.t), float(np.linalg.norm(d)), 1e-6)
        if not dt > 0 or prev.v_Q is None or cur.v_Q is None:
            return
        if prev.motor_thrusts is None or cur.motor_thrusts is None:
            return
        g = nom.g
        F0 = float(np.sum(prev.motor_thrusts)) * np.asarray(prev.R)[:, 2]
        F1 = float(np.sum(cur.motor_thrusts)) * np.asarray(cur.R)[:, 2]
        s_w = (np.asarray(cur.v_Q) - np.asarray(prev.v_Q)) / dt
        s_w[2] += g
        phi = (np.asarray(cur.v_L) - np.asarray(prev.v_L)) / dt
        phi[2] += g
        y = 0.5 * (F0 + F1) - nom.m_Q * s_w
        self.add_mass_sample(float(cur.t), y, phi, np.asarray(cur.p))

    def record(self) -> dict[str, float]:
        """The current estimates and standard deviations (for logs and metrics)."""
        return {
            "m_L": self._m_L,
            "l": self._l,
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
