"""Online identification of m_L and l, the adaptive expert and ``fly(plant=...)``.

Each claim against something independent: the regression identity and the model feed-forward
against the planner's jet flatness map, convergence and consistency on seeded flights against
the simulated vehicle, the frozen adaptive expert against the nominal expert bitwise.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from numpy_order import vector_dots_fused

from slungenv.control import AdaptivePayloadController, PayloadController
from slungenv.control.reference import ReferencePoint, reference_for_model
from slungenv.estimation.identification import (
    MASS_RANGE,
    ST_ML,
    IdentificationConfig,
    PayloadIdentifier,
)
from slungenv.flight import fly
from slungenv.params import DEFAULT_PARAMS as P0
from slungenv.tasks import make_task

E3 = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def plan():
    task = make_task("waypoints", seed=3)
    ts = np.linspace(0.3, task.duration - 0.3, 9)
    return task, ts


def test_reference_for_model_matches_the_jet_flatness_map(plan):
    task, ts = plan
    P1 = P0.replace(m_L=P0.m_L * 1.4, cable_length=P0.l * 0.85)
    f0 = task.flat(ts)
    f1 = task.trajectory.flat(ts, P1, yaw=task.yaw)
    force = ("x_Q", "v_Q", "a_Q", "j_Q", "s_Q", "F", "F_dot", "F_ddot", "f", "tension")
    for i, t in enumerate(ts):
        r0 = ReferencePoint.from_flat(f0, i, t=t, yaw=task.yaw)
        r1 = ReferencePoint.from_flat(f1, i, t=t, yaw=task.yaw)
        full = reference_for_model(r0, P0, P1.m_L, P1.l)
        np.testing.assert_allclose(full.data, r1.data, rtol=1e-10, atol=1e-10)
        assert np.abs(r0.data - r1.data).max() > 1e-2  # the model does change the reference
        part = reference_for_model(r0, P0, P1.m_L, P1.l, attitude=False)
        for name in force:
            np.testing.assert_allclose(getattr(part, name), getattr(r1, name), atol=1e-10)
        for name in ("R", "Omega", "Omega_dot", "M"):
            np.testing.assert_array_equal(getattr(part, name), getattr(r0, name))
        same = reference_for_model(r0, P0, P0.m_L, P0.l)
        np.testing.assert_allclose(same.data, r0.data, rtol=1e-12, atol=1e-12)


def _numpy_force_reference(ref, nominal, m_L, l, dots_fused):  # noqa: ANN001, ANN202
    """The numpy formulas force_reference_into replaced (the kernel's reference): the field
    values of reference_for_model's force level; the two norms as numpy takes them, or as dot3
    sums them (``dots_fused``, the recording machine's order)."""
    from slungenv.fma import dot3

    g, mQ, l0, mT0, mT = nominal.g, nominal.m_Q, nominal.l, nominal.m_total, nominal.m_Q + m_L
    u = ref.a_L + g * E3
    p3 = (mT0 * ref.j_L - ref.F_dot) / (mQ * l0)
    p4 = (mT0 * ref.s_L - ref.F_ddot) / (mQ * l0)
    F = mT * u - mQ * l * ref.p_ddot

    def norm(x):  # noqa: ANN001, ANN202
        return np.sqrt(dot3(*x, *x)) if dots_fused else float(np.linalg.norm(x))

    return {
        "x_Q": ref.x_L - l * ref.p, "v_Q": ref.v_L - l * ref.p_dot,
        "a_Q": ref.a_L - l * ref.p_ddot, "j_Q": ref.j_L - l * p3, "s_Q": ref.s_L - l * p4,
        "F": F, "F_dot": mT * ref.j_L - mQ * l * p3, "F_ddot": mT * ref.s_L - mQ * l * p4,
        "f": norm(F), "tension": m_L * norm(u),
    }  # fmt: skip


def test_force_reference_kernel_is_the_numpy_formula(plan):
    """reference_for_model's compiled force level against its numpy formulas, bit for bit (the
    norms in the recording machine's dot3 order where this numpy sums them otherwise), at 40
    points of a plan and random models; every other field is the plan's."""
    task, _ = plan
    rng = np.random.default_rng(8)
    fused = vector_dots_fused()
    ts = np.linspace(0.0, task.duration, 40)
    flat = task.flat(ts)
    for i, t in enumerate(ts):
        r0 = ReferencePoint.from_flat(flat, i, t=t, yaw=task.yaw)
        m_L, l = P0.m_L * float(rng.uniform(0.5, 1.5)), P0.l * float(rng.uniform(0.8, 1.2))
        got = reference_for_model(r0, P0, m_L, l, attitude=False)
        want = _numpy_force_reference(r0, P0, m_L, l, dots_fused=not fused)
        for name, value in want.items():
            assert np.array_equal(getattr(got, name), value), (i, name)
        for name in ("x_L", "v_L", "a_L", "p", "p_ddot", "R", "Omega", "M", "t", "yaw"):
            assert np.array_equal(getattr(got, name), getattr(r0, name)), (i, name)


def test_cable_force_regression_is_exact_on_the_taut_model(plan):
    """y = F - m_Q s_w equals m_L (a_L + g e3), with phi from the cable model at (p, p_dot):
    the signs of the module docstring, on the flatness map's states of another vehicle."""
    task, ts = plan
    P1 = P0.replace(m_L=0.21, cable_length=0.55)
    f1 = task.trajectory.flat(ts, P1, yaw=task.yaw)
    idf = PayloadIdentifier(P0, IdentificationConfig(forget_s=float("inf")))
    for _ in range(idf.config.length_start_samples):  # mass samples wait for a length
        assert idf.add_length_sample(0.0, P1.l, 1e-8)
    assert idf.l == pytest.approx(P1.l, abs=1e-6)
    for i, t in enumerate(ts):
        s_w = f1.a_Q[i] + P1.g * E3  # what an ideal accelerometer reads, in the world frame
        y = f1.F[i] - P1.m_Q * s_w
        phi_true = f1.a_L[i] + P1.g * E3
        np.testing.assert_allclose(y, P1.m_L * phi_true, rtol=1e-9, atol=1e-9)
        assert idf.add_imu_sample(float(t), float(f1.f[i]), f1.R[i], s_w, f1.p[i], f1.p_dot[i])
    # noise-free samples: the slope is the true mass up to the weak prior's pull
    assert idf.m_L == pytest.approx(P1.m_L, rel=2e-4)


def test_identifier_rejects_bad_samples_and_config():
    idf = PayloadIdentifier(P0)
    assert not idf.add_length_sample(0.0, float("nan"), 1e-6)
    assert not idf.add_mass_sample(0.0, np.zeros(3), E3 * 9.81, -E3)  # no cable force
    assert idf.m_L == P0.m_L and idf.l == P0.l
    for _ in range(20):
        assert idf.add_length_sample(0.0, 0.55, 1e-6)
    assert not idf.add_length_sample(0.0, 0.9, 1e-6)  # an outlier beyond the gate
    assert idf.samples["length_rejected"] == 1
    # robust start: a false detection first (a precise-looking 0.40 m) does not lock in
    idf = PayloadIdentifier(P0)
    idf.add_length_sample(0.0, 0.40, 1.4e-5)
    for k in range(1, 12):
        idf.add_length_sample(k / 30, 0.666 + 0.004 * (-1) ** k, 8e-5)
    assert idf.l == pytest.approx(0.666, abs=2e-3)
    # a mass estimate the data keep disagreeing with starts over instead of locking in
    idf._st[ST_ML] = 0.5 * P0.m_L
    idf._mass.n = 50
    idf._mass.s_pp, idf._mass.s_py, idf._mass.s_yy, idf._mass.s_w = (
        50 * 96.0,
        50 * 0.5 * P0.m_L * 96.0,
        50 * (0.5 * P0.m_L) ** 2 * 96.0,
        50.0,
    )
    phi = 9.81 * E3
    for k in range(idf.config.mass_restart_after):
        assert not idf.add_mass_sample(1.0 + k * 0.002, P0.m_L * phi, phi, -E3)
    assert idf.samples["mass_restarts"] == 1 and idf.m_L == P0.m_L
    assert idf.add_mass_sample(2.0, P0.m_L * phi, phi, -E3)
    with pytest.raises(ValueError, match="forget_s"):
        IdentificationConfig(forget_s=0.0)
    with pytest.raises(ValueError, match="mass_prior_sigma"):
        IdentificationConfig(mass_prior_sigma=float("nan"))
    with pytest.raises(TypeError, match="nominal"):
        PayloadIdentifier("params")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "fm, fl",
    [(0.5, 0.8), (1.5, 1.2), (0.5, 1.2), (1.5, 0.8)],
    ids=["m05l08", "m15l12", "m05l12", "m15l08"],
)
def test_identification_converges_on_the_camera_ekf(fm, fl):
    plant = {"m_L": P0.m_L * fm, "cable_length": P0.l * fl}
    r = fly("swing", "adaptive", seed=41, state_source="ekf", plant=plant, progress=False)
    m, log = r.metrics, r.log
    k = int(np.searchsorted(log["t"], 2.0))
    assert abs(log["m_L_est"][k] - plant["m_L"]) <= 0.05 * plant["m_L"]
    assert abs(log["l_est"][k] - plant["cable_length"]) <= 0.01
    assert abs(m["est_payload_mass_err_pct"]) <= 5.0
    assert abs(m["est_cable_length_err_m"]) <= 0.01
    assert m["est_mass_converged_s"] is not None and m["est_mass_converged_s"] <= 2.0
    assert m["est_length_converged_s"] is not None and m["est_length_converged_s"] <= 2.0
    assert not m["crashed"]  # (the 63 deg swing planned for the nominal vehicle is not always
    # flyable by the drawn one: m x0.5 on l x1.2 misses the RMSE criterion, both experts)
    assert m["plant"] == plant


def test_identification_uncertainty_is_consistent():
    """Normalised squared errors of both estimates over seeded flights of random vehicles: the
    mean is that of a chi-square(1) sample (1), within a wide band; over-confident variances
    (a NEES of several) or useless ones (<< 1) fail."""
    rng = np.random.default_rng(2024)
    nm, nl = [], []
    for i in range(6):
        plant = {
            "m_L": P0.m_L * rng.uniform(0.5, 1.5),
            "cable_length": P0.l * rng.uniform(0.8, 1.2),
        }
        r = fly("swing", "adaptive", seed=70 + i, state_source="ekf", plant=plant, progress=False)
        log = r.log
        for ts in (1.0, 2.0, 3.0):
            k = int(np.searchsorted(log["t"], ts))
            nm.append((log["m_L_est"][k] - plant["m_L"]) ** 2 / log["m_L_sigma"][k] ** 2)
            nl.append((log["l_est"][k] - plant["cable_length"]) ** 2 / log["l_sigma"][k] ** 2)
    assert 0.2 < np.mean(nm) < 2.5, nm
    assert 0.2 < np.mean(nl) < 2.5, nl


def test_frozen_adaptive_expert_is_the_nominal_expert():
    """At the nominal values the adaptive controller is the payload cascade, bitwise."""
    a = fly("swing", "payload", seed=5, state_source="ekf", progress=False)
    ctrl = AdaptivePayloadController(P0, identifier=PayloadIdentifier(P0, frozen=True))
    assert isinstance(ctrl, PayloadController)
    import slungenv.flight as F

    orig = F.make_controller
    F.make_controller = lambda name, params, gains: ctrl  # fly's controller factory
    try:
        b = fly("swing", "adaptive", seed=5, state_source="ekf", progress=False)
    finally:
        F.make_controller = orig
    for key in ("x_L", "thrust_cmd", "x_L_est"):
        np.testing.assert_array_equal(a.log[key], b.log[key])
    assert b.metrics["est_payload_mass_kg"] == P0.m_L and b.metrics["est_cable_length_m"] == P0.l


def test_live_identification_on_exact_noise_free_data_flies_the_expert():
    """Ground truth (no sensor noise), the nominal vehicle, the identifier live: it finds the
    nominal values and the flight is the expert's to within 0.3 mm (the velocity-difference
    mass estimate is 1e-4 off)."""
    a = fly("swing", "payload", seed=2, progress=False)
    b = fly("swing", "adaptive", seed=2, progress=False)
    assert abs(b.metrics["est_payload_mass_err_pct"]) < 0.05
    assert abs(b.metrics["est_cable_length_err_m"]) < 1e-5
    assert np.abs(a.log["x_L"] - b.log["x_L"]).max() < 3e-4
    assert abs(a.metrics["payload_rmse_m"] - b.metrics["payload_rmse_m"]) < 3e-5


def test_adaptive_expert_beats_the_nominal_one_under_mismatch():
    plant = {"m_L": P0.m_L * 1.4, "cable_length": P0.l * 1.15}
    nom = fly("swing", "payload", seed=8, state_source="ekf", plant=plant, progress=False)
    ad = fly("swing", "adaptive", seed=8, state_source="ekf", plant=plant, progress=False)
    assert ad.metrics["payload_rmse_m"] < 0.015
    assert ad.metrics["payload_rmse_m"] < 0.5 * nom.metrics["payload_rmse_m"]


def test_plant_errors_name_the_bad_input():
    with pytest.raises(ValueError, match="mL"):
        fly("hover", plant={"mL": 0.2}, progress=False)
    with pytest.raises(TypeError, match="m_L"):
        fly("hover", plant={"m_L": "heavy"}, progress=False)
    with pytest.raises(ValueError, match="cable_length"):
        fly("hover", plant={"cable_length": -1.0}, progress=False)
    with pytest.raises(ValueError, match="identifier"):
        fly("hover", "adaptive", state_source=object(), progress=False)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "arg, msg",
    [("mL=0.2", "unknown --plant field"), ("m_L=abc", "not a number"), ("m_L", "FIELD=VALUE")],
)
def test_plant_cli_exits_2_with_the_bad_value(arg, msg, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "slungenv", "fly", "--task", "hover", "--plant", arg,
         "--out", str(tmp_path / "o")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert p.returncode == 2
    assert msg in p.stderr
    assert not (tmp_path / "o").exists()


def test_env_adaptive_expert_and_policy():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    from baselines.policies import AdaptiveExpertPolicy

    env = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="residual", expert="adaptive")
    check_env(env.unwrapped, skip_render_check=True)
    u = env.unwrapped
    assert u.state_source.identifier is u.expert.identifier
    pol = AdaptiveExpertPolicy(env)
    obs, _ = env.reset(seed=3)
    a, _ = pol.predict(obs)
    np.testing.assert_array_equal(a, np.zeros(4))
    for _ in range(20):
        env.step(a)
    m = u.episode_metrics()  # the world logs the identification: evaluate reports it
    assert m["est_payload_mass_kg"] == pytest.approx(P0.m_L, rel=0.05)
    assert abs(m["est_cable_length_err_m"]) < 0.01
    env.close()
    with pytest.raises(ValueError, match="residual"):
        gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="motors", expert="adaptive")
    with pytest.raises(ValueError, match="expert"):
        gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="residual", expert="oracle")
    plain = gym.make("slungenv/Hover-v0", obs_mode="state", action_mode="residual")
    with pytest.raises(ValueError, match="expert='adaptive'"):
        AdaptiveExpertPolicy(plain)
    plain.close()


def test_imu_regressor_is_the_numpy_formula() -> None:
    """The compiled IMU regressor of add_imu_sample against its numpy formula, bit for bit
    where numpy's dot products are fused chains (as on the recording machine), else to 1e-12."""
    from slungenv.estimation.identification import _imu_regressor
    from slungenv.geometry import expm_so3

    rng = np.random.default_rng(3)
    exact = vector_dots_fused()
    for _ in range(5000):
        f, R = float(rng.uniform(0.0, 40.0)), expm_so3(rng.standard_normal(3))
        s_w = rng.standard_normal(3) * 10.0
        p = rng.standard_normal(3)
        p /= np.linalg.norm(p)
        p_dot = rng.standard_normal(3) * 10.0 ** rng.uniform(-3, 1)
        mQ, l = float(rng.uniform(0.5, 2.0)), float(rng.uniform(0.4, 1.5))
        F = f * R[:, 2]
        y_ref = F - mQ * s_w
        phi_ref = s_w + (float(p @ F) * p - F) / mQ - l * float(p_dot @ p_dot) * p
        y, phi = np.empty(3), np.empty(3)
        _imu_regressor(f, R, s_w, p, p_dot, mQ, l, y, phi)
        if exact:
            assert np.array_equal(y, y_ref) and np.array_equal(phi, phi_ref)
        else:
            np.testing.assert_allclose(np.r_[y, phi], np.r_[y_ref, phi_ref], rtol=1e-12)


class _PythonMass:
    """The mass estimate as Python code (the reference of mass_sample_kernel): the sums,
    forgetting, gate, restart and clamp of PayloadIdentifier.add_mass_sample before it was
    compiled."""

    def __init__(self, nominal, config, frozen=False):  # noqa: ANN001
        self.nom, self.c, self.frozen = nominal, config, frozen
        self.rejected = self.restarts = 0
        self.restart()

    def restart(self) -> None:
        m0 = self.nom.m_L
        self.prior, self.info = m0, 1.0 / (self.c.mass_prior_sigma * m0) ** 2
        self.t, self.n = -math.inf, 0
        self.s_pp = self.s_py = self.s_yy = self.s_w2pp = self.s_w = 0.0
        self.m, self.run = m0, 0

    def noise_var(self) -> float:
        if self.n < self.c.min_samples or self.s_w <= 0:
            return self.c.force_sigma**2
        m = self.m
        r2 = max(self.s_yy - 2.0 * m * self.s_py + m * m * self.s_pp, 0.0) / (3.0 * self.s_w)
        return max(r2, 1e-12)

    def add(self, t, y, phi, p) -> bool:  # noqa: ANN001
        c, nom = self.c, self.nom
        tension = -(y[0] * p[0] + y[1] * p[1] + y[2] * p[2])
        pp = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]
        if not (math.isfinite(tension) and math.isfinite(pp)):
            return False
        if tension < c.min_tension_frac * nom.m_L * nom.g or pp < (c.min_phi * nom.g) ** 2:
            return False
        m = self.m
        r = (y[0] - m * phi[0], y[1] - m * phi[1], y[2] - m * phi[2])
        if self.n >= c.min_samples and (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) > (
            3.0 * c.mass_gate**2 * self.noise_var()
        ):
            self.rejected += 1
            self.run += 1
            if self.run >= c.mass_restart_after:
                self.restart()
                self.restarts += 1
            return False
        self.run = 0
        if self.n and math.isfinite(c.forget_s) and t > self.t:
            lam = math.exp(-(t - self.t) / c.forget_s)
            self.s_pp *= lam
            self.s_py *= lam
            self.s_yy *= lam
            self.s_w *= lam
            self.s_w2pp *= lam * lam
        self.t = max(self.t, t)
        self.s_pp += pp
        self.s_py += phi[0] * y[0] + phi[1] * y[1] + phi[2] * y[2]
        self.s_yy += y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
        self.s_w2pp += pp
        self.s_w += 1.0
        self.n += 1
        if not self.frozen:
            nv = c.force_sigma**2
            est = (self.prior * self.info + self.s_py / nv) / (self.info + self.s_pp / nv)
            lo, hi = MASS_RANGE
            self.m = min(max(est, lo * nom.m_L), hi * nom.m_L)
        return True

    def variance(self) -> float:
        wf = 1.0 / self.c.force_sigma**2
        info = self.info + wf * self.s_pp
        data = self.c.corr_samples * self.noise_var() * wf * wf * self.s_w2pp
        return (self.info + data) / info**2


@pytest.mark.parametrize(("forget", "frozen"), [(4.0, False), (math.inf, False), (4.0, True)])
def test_mass_sample_kernel_is_the_python_estimator(forget: float, frozen: bool) -> None:
    """The compiled mass estimate against its Python formulas bit for bit over 6,000 seeded
    samples: slack and free-fall samples skipped, a gate that rejects a run of outliers until
    it restarts (twice), the forgetting (or none), frozen (counted, not used), the variance,
    a config replaced mid-flight (the kernel's settings follow), and IMU samples (their
    cable-rate wait and regressor) through the same kernel."""
    cfg = IdentificationConfig(forget_s=forget, mass_restart_after=40)
    idf, ref = PayloadIdentifier(P0, cfg, frozen=frozen), _PythonMass(P0, cfg, frozen)
    for _ in range(cfg.length_start_samples):  # mass samples wait for the length's start
        assert not idf.add_mass_sample(0.0, P0.m_L * 9.81 * E3, 9.81 * E3, -E3)
        assert idf.add_length_sample(0.0, P0.l, 1e-6)
    rng = np.random.default_rng(31)
    p = -E3
    for k in range(6000):
        t = 0.002 * k
        phi = 9.81 * E3 + rng.normal(0.0, 3.0, 3)
        m_true = 1.3 * P0.m_L if (k // 1500) % 2 else 0.8 * P0.m_L
        y = m_true * phi + rng.normal(0.0, 0.05, 3)
        if k % 97 == 0:
            y = -y  # slack: the cable pushes
        if 2000 <= k < 2100 or 4000 <= k < 4060:
            y = y + rng.normal(0.0, 5.0, 3)  # a run of outliers: rejected, then a restart
        if k % 211 == 0:
            phi = 0.01 * phi  # near free fall
        if k == 3000:  # a tighter gate from here on, in both
            idf.config = ref.c = IdentificationConfig(
                forget_s=forget, mass_restart_after=40, mass_gate=4.0
            )
        used = idf.add_mass_sample(t, y, phi, p)
        assert used == ref.add(t, y, phi, p), k
        assert idf.m_L == ref.m and idf.m_L_var == ref.variance(), k
    s = idf.samples
    assert (s["mass"], s["mass_rejected"], s["mass_restarts"]) == (
        ref.n,
        ref.rejected,
        ref.restarts,
    )
    assert ref.restarts >= (1 if frozen else 2) and ref.rejected > 50
    a = idf._mass
    assert (a.s_pp, a.s_py, a.s_yy, a.s_w2pp, a.s_w) == (
        ref.s_pp, ref.s_py, ref.s_yy, ref.s_w2pp, ref.s_w,
    )  # fmt: skip
    assert (idf.m_L == P0.m_L) == frozen
    # IMU samples: the wait for the cable rate (P's trace), then the regressor and the estimate
    from slungenv.estimation.identification import _imu_regressor
    from slungenv.geometry import expm_so3

    for k in range(500):
        t = 12.0 + 0.002 * k
        f, R = float(rng.uniform(10.0, 30.0)), expm_so3(rng.normal(0.0, 0.3, 3))
        s_w, p_dot = 9.81 * E3 + rng.normal(0.0, 2.0, 3), rng.normal(0.0, 0.3, 3)
        P = np.diag(rng.uniform(0.0, 0.02, 6))  # the wait: trace of the rate block vs 0.02
        y, phi = np.empty(3), np.empty(3)
        _imu_regressor(f, R, s_w, p, p_dot, P0.m_Q, idf.l, y, phi)
        waits = P[3, 3] + P[4, 4] + P[5, 5] > 2.0 * idf.config.max_pdot_sigma**2
        want = False if waits else ref.add(t, y, phi, p)
        assert idf.add_imu_sample(t, f, R, s_w, p, p_dot, P) == want, k
        assert idf.m_L == ref.m, k
    with pytest.raises(ValueError, match="phi must have shape"):
        idf.add_mass_sample(0.0, np.zeros(3), np.zeros(2), p)
    with pytest.raises(ValueError, match="P must have shape"):
        idf.add_imu_sample(0.0, 1.0, np.eye(3), np.zeros(3), p, np.zeros(3), np.eye(3))
    with pytest.raises(TypeError, match="t must be a number"):
        idf.add_mass_sample("0.3", np.zeros(3), np.zeros(3), p)


def test_state_pair_kernels_are_the_numpy_formulas() -> None:
    """add_state_pair's compiled regressor and cable length against the numpy formulas they
    replaced on 3,000 random state pairs: bit for bit where numpy sums its small products in
    the kernels' order (numpy_order), else to its RTOL (the length's norm and matrix-vector
    product are BLAS sums)."""
    from numpy_order import assert_same, recording_order

    from slungenv.estimation.identification import _cable_length, _state_pair_regressor
    from slungenv.geometry import expm_so3

    exact = recording_order()
    rng = np.random.default_rng(5)
    attach = np.array(P0.attach_offset, dtype=float)
    for k in range(3000):
        u0, u1 = rng.uniform(0.0, 8.0, 4), rng.uniform(0.0, 8.0, 4)
        R0, R1 = expm_so3(rng.standard_normal(3)), expm_so3(rng.standard_normal(3))
        vQ0, vQ1, vL0, vL1 = rng.standard_normal((4, 3)) * 3.0
        dt = float(rng.uniform(0.002, 0.02))
        F0, F1 = float(np.sum(u0)) * R0[:, 2], float(np.sum(u1)) * R1[:, 2]
        s_w = (vQ1 - vQ0) / dt
        s_w[2] += P0.g
        phi_ref = (vL1 - vL0) / dt
        phi_ref[2] += P0.g
        y_ref = 0.5 * (F0 + F1) - P0.m_Q * s_w
        y, phi = np.empty(3), np.empty(3)
        _state_pair_regressor(u0, R0, u1, R1, vQ0, vQ1, vL0, vL1, dt, P0.g, P0.m_Q, y, phi)
        assert y.tobytes() == y_ref.tobytes() and phi.tobytes() == phi_ref.tobytes(), k
        x_Q = rng.standard_normal(3)
        x_L = x_Q + rng.standard_normal(3)
        want = float(np.linalg.norm(x_L - x_Q - R1 @ attach))
        assert_same(_cable_length(x_L, x_Q, R1, attach), want, exact, k)
