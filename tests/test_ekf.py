"""Payload EKF: model and Jacobians, manifold, latency replay, accuracy and NEES on synthetic truth.

The truth comes from the analytic model (:func:`slungenv.dynamics.rk4_step`): a quadrotor whose
attitude follows a slow random oscillation under a PD moment, swinging its payload up to ~65 deg.
The filter sees the commanded thrust, a noisy attitude (``R exp(hat(w))``, ``w`` white) and gyro,
and camera pixels from :class:`slungenv.sensors.measurement.CameraSensor` (default fisheye, 30 Hz,
30 ms latency, 0.5 px noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.stats import chi2

from slungenv.dynamics import accelerations, rk4_step
from slungenv.estimation import ekf as ekf_module
from slungenv.estimation import kernels
from slungenv.estimation.ekf import (
    EkfNoise,
    PayloadEKF,
    measurement_jacobian,
    measurement_model,
    nees,
    process_jacobian,
    process_rhs,
    retract,
    retraction_jacobian,
    tangent_basis,
)
from slungenv.estimation.estimator import PayloadEstimator, with_yaw
from slungenv.geometry import expm_so3, rot_x, rot_y, rot_z, vee
from slungenv.params import DEFAULT_PARAMS
from slungenv.sensors.camera import DEFAULT_CALIBRATION
from slungenv.sensors.measurement import CameraMeasurement, CameraSensor
from slungenv.sensors.pose import yaw_of
from slungenv.state import SlungState

P = DEFAULT_PARAMS
DT = 0.002  # IMU / filter rate 500 Hz
N_RUNS = 8
T_RUN = 2.0


def _tangent_state(rng: np.random.Generator, speed: float = 1.0) -> np.ndarray:
    p = rng.normal(size=3)
    p /= np.linalg.norm(p)
    v = np.cross(p, rng.normal(size=3)) * speed
    return np.concatenate([p, v])


# ----------------------------------------------------------------------------- model parts
def test_process_model_matches_the_dynamics_module() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = _tangent_state(rng)
        R = expm_so3(rng.normal(size=3))
        f = rng.uniform(2, 12)
        d = accelerations(P, x[:3], x[3:], R, np.zeros(3), f, np.zeros(3))
        xd = process_rhs(x, f * R[:, 2], P.m_Q, P.l)
        assert np.allclose(xd[:3], x[3:]) and np.allclose(xd[3:], d.p_ddot, atol=1e-12)


def test_process_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    h = 1e-6
    for k in range(20):
        x = _tangent_state(rng) if k % 2 else rng.normal(size=6)  # on and off the manifold
        F = rng.normal(size=3) * 5
        A = process_jacobian(x, F, P.m_Q, P.l)
        num = np.column_stack(
            [
                (process_rhs(x + h * e, F, P.m_Q, P.l) - process_rhs(x - h * e, F, P.m_Q, P.l))
                / (2 * h)
                for e in np.eye(6)
            ]
        )
        assert np.allclose(A, num, atol=1e-6 * max(1.0, np.abs(num).max()))


@pytest.mark.parametrize("with_velocity", [False, True])
def test_measurement_jacobian_matches_finite_differences(with_velocity: bool) -> None:
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(10):
        x = rng.normal(size=6)
        R = expm_so3(rng.normal(size=3))
        Om = rng.normal(size=3)
        H = measurement_jacobian(R, Om, P.l, with_velocity)
        num = np.column_stack(
            [
                (
                    measurement_model(x + h * e, R, Om, P.l, with_velocity)
                    - measurement_model(x - h * e, R, Om, P.l, with_velocity)
                )
                / (2 * h)
                for e in np.eye(6)
            ]
        )
        assert np.allclose(H, num, atol=1e-8)
    # The velocity measurement is the time derivative of the position one along a rotation.
    x = _tangent_state(rng)
    R0, Om = expm_so3(rng.normal(size=3)), rng.normal(size=3)

    def z_at(t: float) -> np.ndarray:
        p_t = math.cos(t * np.linalg.norm(x[3:])) * x[:3] + math.sin(t * np.linalg.norm(x[3:])) * x[
            3:
        ] / np.linalg.norm(x[3:])
        return measurement_model(
            np.concatenate([p_t, np.zeros(3)]), R0 @ expm_so3(Om * t), Om, P.l, False
        )

    zd = (z_at(1e-6) - z_at(-1e-6)) / 2e-6
    assert np.allclose(measurement_model(x, R0, Om, P.l, True)[3:], zd, atol=1e-6)


def test_retraction_and_tangent_space() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = _tangent_state(rng, speed=2.0)
        C = np.zeros((2, 6))
        C[0, :3], C[1, :3], C[1, 3:] = x[:3], x[3:], x[:3]
        Pi = retraction_jacobian(x)
        num = np.column_stack(
            [(retract(x + 1e-6 * e) - retract(x - 1e-6 * e)) / 2e-6 for e in np.eye(6)]
        )
        assert np.allclose(Pi, num, atol=1e-8)
        assert np.allclose(Pi @ Pi, Pi) and np.allclose(C @ Pi, 0, atol=1e-12)
        B = tangent_basis(x)
        assert np.allclose(B.T @ B, np.eye(4)) and np.allclose(C @ B, 0, atol=1e-12)
        y = retract(x + 0.1 * rng.normal(size=6))
        assert abs(np.linalg.norm(y[:3]) - 1) < 1e-15 and abs(y[:3] @ y[3:]) < 1e-15


def test_prediction_follows_the_analytic_model() -> None:
    """No noise: 1 s of prediction at 500 Hz tracks rk4_step's truth to 1e-5 (thrust direction
    interpolated between attitude samples), and the state stays on TS^2, P tangent to it."""
    s = SlungState.from_payload(
        P,
        x_L=[0, 0, 1],
        p=[0.5, 0.0, -math.sqrt(0.75)],
        p_dot=[0, 0.8, 0],
        R=rot_x(0.1),
        Omega=[0.3, -0.2, 0.5],
    )
    ekf = PayloadEKF(P, EkfNoise(accel_psd=1e-3))
    ekf.predict(0.0, 0.0, s.R, s.Omega)
    ekf.initialize(0.0, s.p, s.p_dot, np.eye(6) * 1e-4)
    f = P.hover_thrust
    for k in range(500):
        M = 1e-3 * np.array([math.sin(3 * k * DT), math.cos(2 * k * DT), 0.2])
        s = rk4_step(P, s, f, M, DT)
        ekf.predict((k + 1) * DT, f, s.R, s.Omega)
    x, Pk = ekf.x, ekf.P
    assert np.linalg.norm(x[:3] - s.p) < 1e-5 and np.linalg.norm(x[3:] - s.p_dot) < 1e-4
    C = np.array([np.r_[x[:3], 0, 0, 0], np.r_[x[3:], x[:3]]])
    assert np.allclose(C @ Pk, 0, atol=1e-12) and abs(np.linalg.norm(x[:3]) - 1) < 1e-14


# -------------------------------------------------------------------------- synthetic truth
@dataclass
class Truth:
    states: list[SlungState]
    f: np.ndarray  # thrust applied over [t_k, t_k+1]


def _truth(seed: int) -> Truth:
    rng = np.random.default_rng(seed)
    ang, az = math.radians(rng.uniform(10, 35)), rng.uniform(0, 2 * np.pi)
    p0 = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
    s = SlungState.from_payload(
        P, x_L=[0, 0, 1.0], p=p0, p_dot=np.cross(p0, rng.normal(size=3)) * 0.5
    )
    ph = rng.uniform(0, 2 * np.pi, 3)
    amp = np.radians(rng.uniform(3, 12, 2))
    w = 15.0  # attitude loop bandwidth [rad/s]
    kR, kW = P.J[0, 0] * w**2, 2 * 0.8 * w * P.J[0, 0]
    states, fs = [s], []
    for k in range(int(round(T_RUN / DT))):
        t = k * DT
        Rd = rot_x(amp[0] * math.sin(2 * np.pi * 0.25 * t + ph[0])) @ rot_y(
            amp[1] * math.sin(2 * np.pi * 0.35 * t + ph[1])
        )
        M = -kR * 0.5 * vee(Rd.T @ s.R - s.R.T @ Rd) - kW * s.Omega
        f = P.hover_thrust * (1 + 0.1 * math.sin(2 * np.pi * 0.3 * t + ph[2])) / max(s.R[2, 2], 0.5)
        s = rk4_step(P, s, f, M, DT)
        states.append(s)
        fs.append(f)
    return Truth(states, np.array(fs))


@pytest.fixture(scope="module")
def truths() -> list[Truth]:
    return [_truth(seed) for seed in range(N_RUNS)]


@dataclass
class Run:
    t: np.ndarray
    nees: np.ndarray
    err_x: np.ndarray  # |x_L error| [m]
    err_v: np.ndarray
    spread: np.ndarray  # trace(P_pp) + trace(P_vv) / w^2: w the swing frequency
    est: PayloadEstimator


def _run(
    tr: Truth,
    seed: int,
    *,
    att_sigma: float = math.radians(0.5),
    gyro_sigma: float = 5e-3,
    outlier_prob: float = 0.0,
    latency: float = 0.03,
    dropout: tuple[float, float] | None = None,
    noise: EkfNoise | None = None,
    thrust_scale: float = 1.0,
    **kwargs: object,
) -> Run:
    rng = np.random.default_rng(1000 + seed)
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=outlier_prob, latency_s=latency)
    cam = CameraSensor(P, cal, rng=rng)
    if noise is None:
        # Matched to the truth: the attitude noise moves the thrust direction by att_sigma per
        # sample, i.e. white noise on p_ddot of PSD (att_sigma f / (m_Q l))^2 dt.
        q = (att_sigma * P.hover_thrust / (P.m_Q * P.l)) ** 2 * DT
        noise = EkfNoise(
            accel_psd=q, attitude_sigma=att_sigma, gyro_sigma=gyro_sigma, position_floor=1e-5
        )
    est = PayloadEstimator(P, cal, noise, thrust_tau=0.0, **kwargs)
    rows = []
    for k, s in enumerate(tr.states):
        t = k * DT
        R_s = s.R @ expm_so3(att_sigma * rng.standard_normal(3))
        Om_s = s.Omega + gyro_sigma * rng.standard_normal(3)
        if cam.exposure_due(t) and not (dropout and dropout[0] <= t < dropout[1]):
            cam.capture_geometry(t, s.x_Q, s.R, s.x_L)
        f = thrust_scale * (tr.f[k - 1] if k else tr.f[0])
        e = est.step(t, f, R_s, Om_s, s.x_Q, s.v_Q, cam.arrived(t))
        if e.initialized:
            rows.append(
                (
                    t,
                    e.nees(s.p, s.p_dot),
                    np.linalg.norm(e.x_L - s.x_L),
                    np.linalg.norm(e.v_L - s.v_L),
                    np.trace(e.P[:3, :3]) + np.trace(e.P[3:, 3:]) / P.swing_frequency**2,
                )
            )
    a = np.array(rows)
    return Run(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], est)


def _rms(runs: list[Run], t0: float = 0.5) -> tuple[float, float]:
    ex = np.concatenate([r.err_x[r.t >= t0] for r in runs])
    ev = np.concatenate([r.err_v[r.t >= t0] for r in runs])
    return float(np.sqrt(np.mean(ex**2))), float(np.sqrt(np.mean(ev**2)))


def test_truth_is_an_interesting_swing(truths: list[Truth]) -> None:
    angles = [max(s.cable_angle for s in tr.states) for tr in truths]
    assert max(angles) > math.radians(45) and all(
        s.tension > 0 for tr in truths for s in tr.states[1:]
    )


def test_accuracy_and_nees_consistency(truths: list[Truth]) -> None:
    """Mean NEES over the seeded runs inside the two-sided 95 % chi-square band (4 dof)."""
    runs = [_run(tr, i) for i, tr in enumerate(truths)]
    n = min(len(r.nees) for r in runs)
    eps = np.array([r.nees[-n:] for r in runs])  # aligned on the end: same times in every run
    mean_t = eps.mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 4 * N_RUNS) / N_RUNS
    assert lo < mean_t.mean() < hi
    assert np.mean((mean_t > lo) & (mean_t < hi)) > 0.7  # most instants are in the band too
    rms_x, rms_v = _rms(runs)
    assert rms_x < 0.004 and rms_v < 0.03
    assert all(r.est.stats.rejected == 0 for r in runs)


def test_latency_compensation_matters(truths: list[Truth]) -> None:
    on = [_run(tr, i) for i, tr in enumerate(truths[:4])]
    off = [_run(tr, i, latency_compensation=False) for i, tr in enumerate(truths[:4])]
    assert _rms(off)[0] > 3 * _rms(on)[0]


def test_outliers_are_gated(truths: list[Truth]) -> None:
    clean = [_run(tr, i) for i, tr in enumerate(truths[:4])]
    gated = [_run(tr, i, outlier_prob=0.05) for i, tr in enumerate(truths[:4])]
    q = (math.radians(0.5) * P.hover_thrust / (P.m_Q * P.l)) ** 2 * DT
    ungated_noise = EkfNoise(
        accel_psd=q,
        attitude_sigma=math.radians(0.5),
        gyro_sigma=5e-3,
        position_floor=1e-5,
        gate_probability=1.0,
    )
    ungated = [
        _run(tr, i, outlier_prob=0.05, noise=ungated_noise) for i, tr in enumerate(truths[:4])
    ]
    assert sum(r.est.stats.rejected for r in gated) >= 3
    assert _rms(gated)[0] < 1.5 * _rms(clean)[0]
    assert _rms(ungated)[0] > 3 * _rms(gated)[0]


def test_dropout_recovery(truths: list[Truth]) -> None:
    """0.5 s without detections: the covariance grows, the estimate drifts (the filter is given a
    thrust 8 % too low, a model error), then within 0.5 s of reacquisition the error is back.

    The growth is measured on ``trace(P_pp) + trace(P_vv) / w^2`` (``w`` the swing frequency),
    which the pendulum's own dynamics only exchange between p and p_dot (the "energy" of the
    uncertainty), so only the process noise changes it.
    """
    drop = (0.8, 1.3)
    noise = EkfNoise(accel_psd=0.05, attitude_sigma=math.radians(0.5), gyro_sigma=5e-3)
    for i, tr in enumerate(truths[:3]):
        base = _run(tr, i, noise=noise, thrust_scale=0.92)
        r = _run(tr, i, dropout=drop, noise=noise, thrust_scale=0.92)
        during = r.spread[(r.t >= drop[0] + 0.04) & (r.t < drop[1] + 0.03)]  # last update + latency
        assert during[-1] > 2.5 * during[0]
        assert np.min(np.diff(during)) > -0.01 * during[0]
        nominal = np.sqrt(np.mean(base.err_x[base.t >= 0.5] ** 2))
        end = (r.t >= drop[1] - 0.05) & (r.t < drop[1] + 0.03)
        assert r.err_x[end].max() > 2 * nominal  # it did drift
        after = r.t >= drop[1] + 0.5
        assert np.sqrt(np.mean(r.err_x[after] ** 2)) < 1.5 * nominal


def test_paper_velocity_measurement_runs(truths: list[Truth]) -> None:
    """The paper's 6-D measurement (backward-difference x_L^B dot): works, but double counts."""
    runs = [_run(tr, i, use_velocity=True) for i, tr in enumerate(truths[:3])]
    assert all(r.est.stats.accepted > 40 for r in runs)
    assert _rms(runs)[0] < 0.015


# ---------------------------------------------------------------------------- latency replay
def _inputs(n: int, seed: int) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    f = P.hover_thrust * (1 + 0.2 * np.sin(np.arange(n) * 0.05))
    R = [rot_z(0.3 * math.sin(0.01 * k)) @ rot_x(0.2 * math.sin(0.02 * k)) for k in range(n)]
    Om = [rng.normal(size=3) * 0.1 for _ in range(n)]
    return f, R, Om


def test_replayed_late_updates_equal_immediate_updates() -> None:
    """A filter fed each measurement at its exposure (no replay: plain predict/update) and one fed
    them 30-60 ms late and out of order (replay) end in the same state to 1e-12."""
    n = 300
    f, R, Om = _inputs(n, 4)
    rng = np.random.default_rng(5)
    exposures = list(range(10, n - 40, 9))  # at input samples
    meas = {
        k: (rng.normal(size=3) * 0.01 + P.l * R[k].T @ [0.1, 0.0, -0.995], np.eye(3) * 1e-6)
        for k in exposures
    }
    delay = {k: int(rng.integers(15, 31)) for k in exposures}  # 30-60 ms, so arrivals reorder
    noise = EkfNoise(accel_psd=0.5, gate_probability=1.0)  # synthetic z: no gating here
    now = PayloadEKF(P, noise, latency_compensation=False)
    late = PayloadEKF(P, noise, latency_compensation=True)
    x0 = np.array([0.1, 0.0, -math.sqrt(1 - 0.01), 0.0, 0.3, 0.0])
    reordered = any(i < j and i + delay[i] > j + delay[j] for i in exposures for j in exposures)
    gap = 0.0
    for k in range(n):
        for ekf in (now, late):
            ekf.predict(k * DT, f[k], R[k], Om[k])
            if k == 0:
                ekf.initialize(0.0, x0[:3], x0[3:], np.eye(6) * 1e-2)
        if k in meas:
            assert now.update(k * DT, *meas[k]).accepted
        arriving = sorted((j for j in exposures if j + delay[j] == k), key=lambda j: -j)
        for j in arriving:
            assert late.update(j * DT, *meas[j]).accepted
        gap = max(gap, float(np.abs(late.x - now.x).max()))
    assert np.allclose(late.x, now.x, rtol=0, atol=1e-12)
    assert np.allclose(late.P, now.P, rtol=0, atol=1e-12)
    assert reordered and gap > 1e-3  # arrivals did reorder; the filters differed in between


def test_replay_between_samples_matches_a_split_interval() -> None:
    """A measurement stamped between two input samples is applied at its own time: the result
    equals that of a filter whose input samples include that time (same thrust, same attitude)."""
    R = rot_x(0.2)
    a = PayloadEKF(P, EkfNoise(accel_psd=0.5))
    b = PayloadEKF(P, EkfNoise(accel_psd=0.5))
    x0 = np.array([0.3, 0.0, -math.sqrt(0.91), 0.0, 0.5, 0.0])
    for ekf in (a, b):
        ekf.predict(0.0, 6.0, R, np.zeros(3))
        ekf.initialize(0.0, x0[:3], x0[3:], np.eye(6) * 1e-2)
    z, S = P.l * R.T @ np.array([0.32, 0.03, -0.946]), np.eye(3) * 1e-6
    a.predict(0.004, 6.0, R, np.zeros(3))
    a.update(0.0013, z, S)
    b.predict(0.0013, 6.0, R, np.zeros(3))
    b.update(0.0013, z, S)
    b.predict(0.004, 6.0, R, np.zeros(3))
    assert np.allclose(a.x, b.x, atol=1e-14) and np.allclose(a.P, b.P, atol=1e-14)


# ------------------------------------------------------------------------------- interfaces
@pytest.mark.parametrize(
    "changes",
    [
        {"accel_psd": 0.0},
        {"rate_psd": -1.0},
        {"attitude_sigma": float("nan")},
        {"position_floor": 0.0},
        {"gate_probability": 0.0},
        {"gate_probability": 1.5},
        {"history_s": 0.0},
        {"max_step_s": -1.0},
        {"init_pdot_sigma": True},
        {"velocity_floor": "big"},
    ],
)
def test_invalid_noise_raises(changes: dict) -> None:
    with pytest.raises(ValueError):
        EkfNoise(**changes)


def test_ekf_misuse_raises() -> None:
    ekf = PayloadEKF(P)
    with pytest.raises(RuntimeError):
        ekf.initialize(0.0, [0, 0, -1], [0, 0, 0], np.eye(6))
    ekf.predict(0.0, 6.0, np.eye(3), np.zeros(3))
    assert ekf.update(0.0, np.zeros(3) + [0, 0, -P.l], np.eye(3)).status == "not_initialized"
    with pytest.raises(RuntimeError):
        _ = ekf.x
    ekf.initialize(0.0, [0, 0, -1], [0, 0, 0], np.eye(6) * 0.01)
    ekf.predict(0.01, 6.0, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError):
        ekf.predict(0.005, 6.0, np.eye(3), np.zeros(3))
    with pytest.raises(ValueError):
        ekf.update(0.02, np.array([0, 0, -P.l]), np.eye(3))
    with pytest.raises(ValueError):
        ekf.update(0.01, np.zeros(4), np.eye(4))
    with pytest.raises(ValueError):
        ekf.predict(0.02, float("nan"), np.eye(3), np.zeros(3))
    for _ in range(400):  # 2 s: the buffer (0.5 s) forgets t = 0.01
        ekf.predict(ekf.t + 0.005, 6.0, np.eye(3), np.zeros(3))
    assert ekf.update(0.01, np.array([0, 0, -P.l]), np.eye(3) * 1e-6).status == "too_old"


def test_estimator_outputs_and_start_up() -> None:
    cal = DEFAULT_CALIBRATION
    est = PayloadEstimator(P, cal, thrust_tau=0.0)
    s = SlungState.from_payload(
        P, x_L=[1.0, 2.0, 3.0], p=[0.3, 0.0, -math.sqrt(0.91)], R=rot_z(0.5)
    )
    e = est.step(0.0, P.hover_thrust, s.R, s.Omega, s.x_Q, s.v_Q)
    assert not e.initialized and np.allclose(e.p, [0, 0, -1])
    cam = CameraSensor(
        P, cal.replace(outlier_prob=0.0, pixel_sigma=0.0), rng=np.random.default_rng(0)
    )
    m = cam.capture_geometry(0.0, s.x_Q, s.R, s.x_L)
    with pytest.raises(ValueError):
        est.step(0.01, P.hover_thrust, s.R, s.Omega, s.x_Q, s.v_Q, [m])  # not arrived yet
    s_now = s
    for _ in range(15):
        s_now = rk4_step(P, s_now, P.hover_thrust, np.zeros(3), DT)
    e = est.step(
        0.03, P.hover_thrust, s_now.R, s_now.Omega, s_now.x_Q, s_now.v_Q, cam.arrived(0.03)
    )
    assert e.initialized and e.last_update == 0.0
    # From one noise-free pixel at t = 0 (payload at rest) and 30 ms of prediction.
    assert np.linalg.norm(e.p - s_now.p) < 1e-4 and np.linalg.norm(e.p_dot - s_now.p_dot) < 1e-3
    st = e.as_state()
    assert isinstance(st, SlungState) and np.allclose(st.x_Q, st.x_L - P.l * st.p)
    assert np.allclose(e.cov_x_L, P.l**2 * e.P[:3, :3])


def test_estimator_restarts_after_consecutive_rejections() -> None:
    """The filter tracks a payload hanging at rest; at 0.3 s the measurements switch to another
    payload (released at rest at 30 deg): rejected, then after ``reinit_after`` rejections the
    filter restarts from a detection and tracks the new one."""
    est = PayloadEstimator(P, DEFAULT_CALIBRATION, thrust_tau=0.0, reinit_after=3)
    cam = CameraSensor(
        P, DEFAULT_CALIBRATION.replace(outlier_prob=0.0), rng=np.random.default_rng(1)
    )
    a = SlungState.from_payload(P, x_L=[0, 0, 1.0])
    b = SlungState.from_payload(P, x_L=[0, 0, 1.0], p=[math.sin(0.5), 0.0, -math.cos(0.5)])
    f = P.hover_thrust
    for k in range(451):
        t = k * DT
        if k >= 150:
            s = b
            b = rk4_step(P, b, f, np.zeros(3), DT)
        else:
            s = a
        if cam.exposure_due(t):
            cam.capture_geometry(t, s.x_Q, s.R, s.x_L)
        e = est.step(t, f, s.R, s.Omega, s.x_Q, s.v_Q, cam.arrived(t))
    assert est.stats.initializations == 2 and est.stats.rejected >= 3
    assert np.linalg.norm(e.p - s.p) < 0.01


def test_with_yaw_and_thrust_lag() -> None:
    R = rot_z(0.3) @ rot_y(0.2) @ rot_x(-0.1)
    R2 = with_yaw(R, -1.2)
    assert yaw_of(R2) == pytest.approx(-1.2)
    assert np.allclose(R2[2], R[2])  # roll and pitch (the third row) unchanged
    # Thrust lag: the mean over an interval equals the average of a finely integrated lag.
    est = PayloadEstimator(P, DEFAULT_CALIBRATION, thrust_tau=0.02)
    est._thrust(0.0, 5.0)
    mean = est._thrust(0.01, 8.0)
    n = 100000
    ts = (np.arange(n) + 0.5) * 0.01 / n
    fine = 8.0 + (5.0 - 8.0) * np.exp(-ts / 0.02)
    assert mean == pytest.approx(fine.mean(), rel=1e-8)


def test_nees_function_is_chi_square_for_sampled_errors() -> None:
    """Errors drawn from the covariance (tangent space) give NEES ~ chi2(4)."""
    rng = np.random.default_rng(6)
    x = _tangent_state(rng)
    B = tangent_basis(x)
    C4 = np.diag([1e-3, 2e-3, 5e-2, 1e-2])
    Pm = B @ C4 @ B.T
    vals = [
        nees(x, Pm, x + B @ (np.sqrt(np.diag(C4)) * rng.standard_normal(4))) for _ in range(4000)
    ]
    assert np.mean(vals) == pytest.approx(4.0, rel=0.05)


def test_camera_measurement_type_is_what_the_estimator_takes() -> None:
    m = CameraMeasurement(
        t_exposure=0.0, t_arrival=0.03, pixel=np.array([376.0, 240.0]), source="image"
    )
    est = PayloadEstimator(P, DEFAULT_CALIBRATION, thrust_tau=0.0)
    e = est.step(0.03, P.hover_thrust, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3), [m])
    assert e.initialized and e.p[2] < -0.99  # the image centre is straight down


# ------------------------------------------------------------------------- MuJoCo end to end
def _mujoco_flight(seed: int, source: str, T: float) -> tuple[float, float, PayloadEstimator]:
    """Open-loop swinging flight in the simulator with the default sensors and estimator.

    Returns the payload position and velocity error RMS after 0.5 s [m, m/s] and the estimator.
    """
    from slungenv.estimation.loop import IMAGE_RENDER_SAMPLES
    from slungenv.sensors import CameraCalibration, Imu, ImuNoise, PoseNoise, PoseSensor
    from slungenv.sim import Simulator

    rng = np.random.default_rng(seed)
    W, H, fovy = 752, 480, 140.0
    ang, az = math.radians(rng.uniform(10, 35)), rng.uniform(0, 2 * np.pi)
    p0 = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
    cal = DEFAULT_CALIBRATION if source == "geometry" else CameraCalibration.pinhole(W, H, fovy)
    cam = CameraSensor(P, cal, rng=rng)
    imu, pose = Imu(ImuNoise(), rng=rng), PoseSensor(PoseNoise(), rng=rng)
    est = PayloadEstimator(P, cal)  # default noise, motor lag from params
    ph, amp = rng.uniform(0, 2 * np.pi, 3), np.radians(rng.uniform(3, 12, 2))
    w = 15.0
    kR, kW = P.J[0, 0] * w**2, 2 * 0.8 * w * P.J[0, 0]
    f_cmd, errs = P.hover_thrust, []
    with Simulator(P, camera_fovy=fovy) as sim:
        sim.reset(SlungState.from_payload(P, x_L=[0, 0, 1.5], p=p0))
        for k in range(int(round(T / DT)) + 1):
            t = k * DT
            s = sim.state
            gyro = imu.measure(t, *sim.imu()).gyro
            pm = pose.measure(t, s.x_Q, s.v_Q, s.R)
            if cam.exposure_due(t):
                if source == "geometry":
                    cam.capture_geometry(t, s.x_Q, s.R, s.x_L)
                else:
                    cam.capture_image(t, sim.render("downward", W, H, samples=IMAGE_RENDER_SAMPLES))
            e = est.step(t, f_cmd, pm.R, gyro, pm.x_Q, pm.v_Q, cam.arrived(t))
            if e.initialized and t >= 0.5:
                assert s.taut
                errs.append((np.linalg.norm(e.x_L - s.x_L), np.linalg.norm(e.v_L - s.v_L)))
            Rd = rot_x(amp[0] * math.sin(2 * np.pi * 0.25 * t + ph[0])) @ rot_y(
                amp[1] * math.sin(2 * np.pi * 0.35 * t + ph[1])
            )
            M = -kR * 0.5 * vee(Rd.T @ s.R - s.R.T @ Rd) - kW * s.Omega
            f = (
                P.hover_thrust
                * (1 + 0.1 * math.sin(2 * np.pi * 0.3 * t + ph[2]))
                / max(s.R[2, 2], 0.5)
            )
            f_cmd = float(np.sum(sim.step_wrench(f, M, int(round(DT / sim.dt)))))
    a = np.array(errs)
    return float(np.sqrt(np.mean(a[:, 0] ** 2))), float(np.sqrt(np.mean(a[:, 1] ** 2))), est


def test_mujoco_flight_geometric_camera() -> None:
    """Against the MuJoCo truth (not the analytic model): fisheye pixels, sensed pose, motor lag."""
    for seed in (0, 1):
        rms_x, rms_v, est = _mujoco_flight(seed, "geometry", 2.0)
        assert rms_x < 0.008 and rms_v < 0.1
        assert est.stats.accepted > 50


def test_mujoco_flight_rendered_images() -> None:
    """The image path end to end: MuJoCo renders -> detector -> pinhole calibration -> EKF."""
    rms_x, rms_v, est = _mujoco_flight(0, "image", 1.5)
    assert rms_x < 0.008 and rms_v < 0.1
    assert est.stats.accepted >= 40


# ------------------------------------------------- the filter's own propagation (issue 15)
# predict() runs the compiled kernel slungenv.estimation.kernels.propagate; these tests go through
# predict() and compare with references written here from MODEL.md (numpy references of each
# kernel at the end of the file).
_MQL = P.m_Q * P.cable_length
_TINY_Q = EkfNoise(accel_psd=1e-12)  # Q ~ 1e-15: P_1 = M P_0 M^T to far below the tolerances


def _swing_state(ang: float, az: float, speed: float, phi: float) -> np.ndarray:
    """[p, p_dot] with p at ``ang`` from the vertical, |p_dot| = speed at angle phi in T_p S^2."""
    p = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
    b1 = np.cross(p, [0.0, 0.0, 1.0])
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(p, b1)
    return np.concatenate([p, speed * (math.cos(phi) * b1 + math.sin(phi) * b2)])


# (state, thrust / hover, R_0, body rate): swinging 17-57 deg at 2-4 rad/s, tilted thrust.
_JAC_CASES = [
    (_swing_state(0.7, 0.3, 3.0, 0.4), 1.3, rot_x(0.3) @ rot_y(-0.2), np.array([0.3, -0.2, 0.5])),
    (_swing_state(1.0, 2.0, 4.0, 2.0), 0.8, rot_y(0.25), np.array([-0.5, 0.4, 0.1])),
    (_swing_state(0.3, -1.0, 2.0, -1.0), 1.6, rot_x(-0.2) @ rot_z(0.7), np.array([0.0, 0.6, -0.3])),
]


def _predict_once(
    x0: np.ndarray, P0: np.ndarray, f: float, R0: np.ndarray, Om: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """Start the filter at (x0, P0), one predict() over h (one RK4 sub-step for h <= 5 ms)."""
    ekf = PayloadEKF(P, _TINY_Q)
    ekf.predict(0.0, 0.0, R0, Om)
    ekf.initialize(0.0, x0[:3], x0[3:], P0)
    ekf.predict(h, f, R0 @ expm_so3(Om * h), Om)
    return ekf.x, ekf.P


@pytest.mark.parametrize("case", range(len(_JAC_CASES)))
def test_propagated_covariance_matches_finite_differences_of_the_mean(case: int) -> None:
    """P_1 of predict() against J P_0 J^T, J the central difference of the propagated mean
    along the tangent basis (x0 + eps b, retracted: the filter's own parametrisation).

    Error budget: central differences at eps = 1e-5 are exact to ~1e-10 (truncation
    eps^2 / 6 * |third derivative| ~ 1e-11, rounding 1e-16 / eps ~ 1e-11). The filter's
    Phi = exp(A(x0) h) freezes A at the step start: an O(h^2 |dA/dt|) difference, <= 1.6e-5
    at h = 0.5 ms here (measured), growing 4x when h doubles. A wrong Jacobian entry leaves an
    O(h) error instead (>= 3e-4 at 0.5 ms for the issue's mutants), growing only 2x.
    """
    x0, thrust, R0, Om = _JAC_CASES[case]
    f = thrust * P.hover_thrust
    B = tangent_basis(x0)
    C = np.random.default_rng(case).normal(size=(4, 4))  # a dense P0 too: pins J up to sign
    eps = 1e-5
    err = {}
    for h in (5e-4, 1e-3):
        J = np.column_stack(
            [
                (
                    _predict_once(retract(x0 + eps * b), np.zeros((6, 6)), f, R0, Om, h)[0]
                    - _predict_once(retract(x0 - eps * b), np.zeros((6, 6)), f, R0, Om, h)[0]
                )
                / (2 * eps)
                for b in B.T
            ]
        )
        assert np.abs(J - B).max() > 10 * h  # a real step: J is not the identity
        e = 0.0
        for S in (np.eye(4), C @ C.T / 4):
            P1 = _predict_once(x0, B @ S @ B.T, f, R0, Om, h)[1]
            e = max(e, np.abs(P1 - J @ S @ J.T).max() / max(1.0, np.abs(S).max()))
        err[h] = e
    assert err[5e-4] < 5e-5, err
    assert err[1e-3] > 3.0 * err[5e-4], err  # the O(h^2) of a consistent Phi, not O(h)


def _taut_rhs(t: float, y: np.ndarray, f: float, R0: np.ndarray, Om: np.ndarray) -> np.ndarray:
    """MODEL.md, EKF process: p' = p_dot, p_ddot = p x (p x F) / (m_Q l) - |p_dot|^2 p,
    F = f R(t) e3 with R(t) = R0 exp(hat(Om) t) (constant body rate)."""
    p, v = y[:3], y[3:]
    F = f * (R0 @ expm_so3(Om * t))[:, 2]
    return np.concatenate([v, np.cross(p, np.cross(p, F)) / _MQL - (v @ v) * p])


def test_predicted_mean_matches_an_independent_integration() -> None:
    """0.2 s of predict() at 500 Hz with a varying thrust against DOP853 (rtol 1e-12) on the
    taut-cable equations; the tolerance covers RK4 at 2 ms and the filter's chordal thrust
    direction between samples (~(|Om| dt)^2 / 8), measured 5e-8 / 5e-7."""
    x0 = _swing_state(0.8, 0.0, 2.6, 0.3)
    R0, Om = rot_x(0.25) @ rot_y(-0.15), np.array([0.6, -0.8, 0.4])
    ekf = PayloadEKF(P, _TINY_Q)
    ekf.predict(0.0, 0.0, R0, Om)
    ekf.initialize(0.0, x0[:3], x0[3:], np.eye(6) * 1e-4)
    y = x0.copy()
    for k in range(100):
        f = P.hover_thrust * (1.2 + 0.3 * math.sin(0.1 * k))  # held over [k dt, (k+1) dt]
        sol = solve_ivp(
            _taut_rhs,
            (k * DT, (k + 1) * DT),
            y,
            method="DOP853",
            rtol=1e-12,
            atol=1e-13,
            args=(f, R0, Om),
        )
        y = sol.y[:, -1]
        ekf.predict((k + 1) * DT, f, R0 @ expm_so3(Om * (k + 1) * DT), Om)
    x = ekf.x
    assert np.linalg.norm(y[:3] - x0[:3]) > 0.3  # it swung
    assert abs(np.linalg.norm(y[:3]) - 1) < 1e-9 and abs(y[:3] @ y[3:]) < 1e-8  # truth on TS^2
    assert np.abs(x[:3] - y[:3]).max() < 1e-6 and np.abs(x[3:] - y[3:]).max() < 1e-5


def _batch_rhs(X: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The taut-cable process model of MODEL.md on a batch of states (N, 6)."""
    p, v = X[:, :3], X[:, 3:]
    pxpxF = p * (p @ F)[:, None] - F * np.sum(p * p, axis=1)[:, None]
    return np.hstack([v, pxpxF / _MQL - np.sum(v * v, axis=1)[:, None] * p])


def _prediction_nees(seed: int, n_mc: int = 1000, T: float = 0.4) -> np.ndarray:
    """NEES at T of predict() alone against n_mc truths drawn from its initial covariance and
    integrated with RK4 at 0.5 ms on the model above (no measurements: the covariance is all
    propagation, so it is the Jacobian that decides it)."""
    rng = np.random.default_rng(seed)
    x0 = _swing_state(rng.uniform(0.4, 0.9), rng.uniform(0, 2 * np.pi), rng.uniform(2.5, 3.5), 0)
    x0[3:] = np.cross(x0[:3], x0[3:]) if seed % 2 else x0[3:]  # both swing directions
    R0 = rot_x(rng.uniform(-0.3, 0.3)) @ rot_y(rng.uniform(-0.3, 0.3))
    Om = 0.5 * rng.normal(size=3)
    f = 1.15 * P.hover_thrust
    B = tangent_basis(x0)
    C = np.diag([2e-3, 2e-3, 1e-2, 1e-2])  # small: linearisation errors ~ sigma^2, negligible
    ekf = PayloadEKF(P, _TINY_Q)
    ekf.predict(0.0, 0.0, R0, Om)
    ekf.initialize(0.0, x0[:3], x0[3:], B @ C @ C @ B.T)
    X = np.array([retract(x0 + B @ C @ rng.standard_normal(4)) for _ in range(n_mc)])
    sub = 4
    h = DT / sub
    for k in range(int(round(T / DT))):
        for j in range(sub):
            t = k * DT + j * h
            Fa, Fm, Fb = (f * (R0 @ expm_so3(Om * (t + c * h)))[:, 2] for c in (0.0, 0.5, 1.0))
            k1 = _batch_rhs(X, Fa)
            k2 = _batch_rhs(X + h / 2 * k1, Fm)
            k3 = _batch_rhs(X + h / 2 * k2, Fm)
            X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + _batch_rhs(X + h * k3, Fb))
        ekf.predict((k + 1) * DT, f, R0 @ expm_so3(Om * (k + 1) * DT), Om)
    x, Pk = ekf.x, ekf.P
    Bk = tangent_basis(x)
    E = (X - x) @ Bk
    return np.einsum("ij,ji->i", E, np.linalg.solve(Bk.T @ Pk @ Bk, E.T))


def test_prediction_nees_is_chi_square_over_seeded_monte_carlo_runs() -> None:
    """Mean NEES (4 dof) of the predicted covariance over 6 x 1000 seeded truths inside the
    two-sided 99.9 % chi-square band, per seed and pooled. test_accuracy_and_nees_consistency
    does not see a Jacobian error of order |p_dot|^2 (it passes with the issue's mutants): its
    camera updates every 33 ms keep P small whatever the prediction does."""
    means = []
    for seed in range(6):
        eps = _prediction_nees(seed)
        lo, hi = chi2.ppf([0.0005, 0.9995], 4 * eps.size) / eps.size
        assert lo < eps.mean() < hi, (seed, eps.mean(), lo, hi)
        means.append(eps.mean())
    n = 6 * 1000
    lo, hi = chi2.ppf([0.0005, 0.9995], 4 * n) / n
    assert lo < np.mean(means) < hi, (means, lo, hi)


# ------------------------------------------------- numpy references of the compiled kernels
# The kernels (slungenv/estimation/kernels.py) are the only implementation in the package; these
# are written independently from MODEL.md and the module docstring of ekf.py (cross products,
# np.kron, numpy matmuls) and are kept here only as references.
def _ref_rhs(x: np.ndarray, F: np.ndarray, mQl: float) -> np.ndarray:
    p, v = x[:3], x[3:]
    return np.concatenate([v, np.cross(p, np.cross(p, F)) / mQl - (v @ v) * p])


def _ref_jacobian(x: np.ndarray, F: np.ndarray, mQl: float) -> np.ndarray:
    p, v = x[:3], x[3:]
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, :3] = ((p @ F) * np.eye(3) + np.outer(p, F) - 2 * np.outer(F, p)) / mQl - (
        v @ v
    ) * np.eye(3)
    A[3:, 3:] = -2 * np.outer(p, v)
    return A


def _ref_retract(x: np.ndarray) -> np.ndarray:
    p = x[:3] / np.linalg.norm(x[:3])
    return np.concatenate([p, x[3:] - (p @ x[3:]) * p])


def _ref_retraction_jacobian(x: np.ndarray) -> np.ndarray:
    p, v = x[:3], x[3:]
    T = np.eye(3) - np.outer(p, p)
    return np.block([[T, np.zeros((3, 3))], [-np.outer(p, v), T]])


def _ref_process_noise(h: float, qa: float, qv: float) -> np.ndarray:
    return np.kron(
        np.array([[qa * h**3 / 3 + qv * h, qa * h**2 / 2], [qa * h**2 / 2, qa * h]]), np.eye(3)
    )


def _ref_step(
    X: np.ndarray, Pk: np.ndarray, F_at, tc: float, h: float, mQl: float, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One propagation sub-step: RK4 of the mean, P <- (Pi Phi) P (Pi Phi)^T + Pi Q Pi^T."""
    Fs, Fm, Fe = F_at(tc), F_at(tc + h / 2), F_at(tc + h)
    k1 = _ref_rhs(X, Fs, mQl)
    k2 = _ref_rhs(X + h / 2 * k1, Fm, mQl)
    k3 = _ref_rhs(X + h / 2 * k2, Fm, mQl)
    k4 = _ref_rhs(X + h * k3, Fe, mQl)
    Ah = _ref_jacobian(X, Fs, mQl) * h  # at the start of the step
    Phi = np.eye(6) + Ah + Ah @ Ah / 2 + Ah @ Ah @ Ah / 6
    X = _ref_retract(X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    Pi = _ref_retraction_jacobian(X)
    Pk = Pi @ Phi @ Pk @ (Pi @ Phi).T + Pi @ Q @ Pi.T
    return X, (Pk + Pk.T) / 2


def _ref_propagate(
    x: np.ndarray,
    Pk: np.ndarray,
    Ra: np.ndarray,
    Rb: np.ndarray,
    ta: float,
    tb: float,
    f: float,
    t0: float,
    t1: float,
    mQl: float,
    max_step: float,
    qa: float,
    qv: float,
) -> tuple[np.ndarray, np.ndarray]:
    """kernels.propagate over [t0, t1] in the input interval [ta, tb]: n equal sub-steps, the
    thrust direction interpolated linearly in time between Ra e3 and Rb e3."""
    n = max(1, math.ceil((t1 - t0) / max_step - 1e-9))
    h = (t1 - t0) / n

    def F_at(t: float) -> np.ndarray:
        e = Ra[:, 2] + (t - ta) / (tb - ta) * (Rb[:, 2] - Ra[:, 2])
        return f * e / np.linalg.norm(e)

    Q = _ref_process_noise(h, qa, qv)
    for k in range(n):
        x, Pk = _ref_step(x, Pk, F_at, t0 + k * h, h, mQl, Q)
    return x, Pk


def _close(a: np.ndarray, ref: np.ndarray, rel: float = 1e-12) -> bool:
    return bool(np.abs(a - ref).max() <= rel * np.abs(ref).max())


def test_model_functions_are_the_compiled_kernels() -> None:
    for name in ("process_rhs", "process_jacobian", "retract", "retraction_jacobian"):
        f = getattr(ekf_module, name)
        assert f is getattr(kernels, name) and hasattr(f, "py_func")  # a numba dispatcher


def test_compiled_model_parts_match_numpy_references() -> None:
    rng = np.random.default_rng(20)
    mQl = P.m_Q * P.l
    for k in range(200):
        x = _tangent_state(rng, speed=3.0) if k % 2 else rng.normal(size=6)  # on and off TS^2
        F = rng.normal(size=3) * 8
        assert _close(process_rhs(x, F, P.m_Q, P.l), _ref_rhs(x, F, mQl))
        assert _close(process_jacobian(x, F, P.m_Q, P.l), _ref_jacobian(x, F, mQl))
        assert _close(retract(x), _ref_retract(x))
        y = _ref_retract(x)
        assert _close(retraction_jacobian(y), _ref_retraction_jacobian(y))
        h, qa, qv = rng.uniform(1e-4, 5e-3), rng.uniform(1e-3, 2.0), rng.uniform(0.0, 0.1)
        assert _close(kernels.process_noise(h, qa, qv), _ref_process_noise(h, qa, qv))


def test_compiled_propagation_matches_numpy_reference() -> None:
    """kernels.propagate (1 to 6 sub-steps, a sub-interval of the input interval, tilted and
    turning thrust) against _ref_propagate on random tangent states and covariances."""
    rng = np.random.default_rng(21)
    mQl = P.m_Q * P.l
    for _ in range(100):
        x = _tangent_state(rng, speed=rng.uniform(0.0, 4.0))
        B = tangent_basis(x)
        C = rng.normal(size=(4, 4))
        P0 = B @ (C @ C.T) @ B.T
        Ra, Rb = expm_so3(0.4 * rng.normal(size=3)), expm_so3(0.4 * rng.normal(size=3))
        tb = rng.uniform(1e-3, 0.03)
        t0 = rng.uniform(0.0, tb / 2)
        t1 = rng.uniform(t0 + 1e-5, tb)
        args = (Ra, Rb, 0.0, tb, rng.uniform(2, 12), t0, t1, mQl, 5e-3, 0.5, 0.01)
        x1, P1 = kernels.propagate(x, P0, *args)
        x_ref, P_ref = _ref_propagate(x, P0, *args)
        assert _close(x1, x_ref) and _close(P1, P_ref)


def test_predict_runs_the_reference_propagation() -> None:
    """predict() over input samples (thrust b.f, attitudes of both ends, 2 sub-steps at 100 Hz)
    equals the chained reference."""
    rng = np.random.default_rng(22)
    noise = EkfNoise(rate_psd=0.01)
    ekf = PayloadEKF(P, noise)
    R0, Om = rot_x(0.2), np.array([0.4, -0.6, 0.3])
    ekf.predict(0.0, 0.0, R0, Om)
    x0 = _swing_state(0.6, 1.0, 3.0, 0.5)
    ekf.initialize(0.0, x0[:3], x0[3:], tangent_basis(x0) @ np.eye(4) @ tangent_basis(x0).T)
    x, Pk, Ra = ekf.x, ekf.P, R0
    consts = (P.m_Q * P.l, noise.max_step_s, noise.accel_psd, noise.rate_psd)
    for k in range(1, 31):
        ta, tb = 0.01 * (k - 1), 0.01 * k
        f, Rb = P.hover_thrust * rng.uniform(0.8, 1.3), R0 @ expm_so3(Om * tb)
        ekf.predict(tb, f, Rb, Om)
        x, Pk = _ref_propagate(x, Pk, Ra, Rb, ta, tb, f, ta, tb, *consts)
        Ra = Rb
    assert _close(ekf.x, x, 1e-11) and _close(ekf.P, Pk, 1e-11)


# ------------------------------------------------------------------ measurement update references
# The numpy measurement model and update the kernels (kernels.measurement_model,
# measurement_jacobian, sphere_basis, measurement_cov, lu_solve, ekf_update) replaced, kept
# only as references (np.linalg.solve for the solves).
def _ref_measurement_model(x, R, Omega, l, with_velocity):
    pb = R.T @ x[:3]
    z = l * pb
    if not with_velocity:
        return z
    return np.concatenate([z, l * (R.T @ x[3:] - np.cross(Omega, pb))])


def _ref_measurement_jacobian(R, Omega, l, with_velocity):
    H = np.zeros((6 if with_velocity else 3, 6))
    H[:3, :3] = l * R.T
    if with_velocity:
        H[3:, :3] = -l * _hat(Omega) @ R.T
        H[3:, 3:] = l * R.T
    return H


def _hat(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _ref_sphere_basis(u):
    u = u / np.linalg.norm(u)
    b = np.cross(u, [1.0, 0, 0]) if abs(u[0]) < 0.9 else np.cross(u, [0, 1.0, 0])
    b = b / np.linalg.norm(b)
    return np.column_stack([b, np.cross(u, b)])


def _ref_measurement_cov(noise, l, x, S, R):
    zb = l * (R.T @ x[:3])
    Hz = _hat(zb)
    S = S.copy()
    S[:3, :3] += noise.attitude_sigma**2 * Hz @ Hz.T + noise.position_floor**2 * np.eye(3)
    if S.shape[0] == 6:
        Hv = _hat(l * (R.T @ x[3:]))
        S[3:, 3:] += (
            noise.gyro_sigma**2 * Hz @ Hz.T
            + noise.attitude_sigma**2 * Hv @ Hv.T
            + noise.velocity_floor**2 * np.eye(3)
        )
    return S


def _ref_apply(noise, l, x, Pk, z, S, R, Omega):
    """The former PayloadEKF._apply: (x, P, status, nis)."""
    vel = z.size == 6
    Tm = np.zeros((5 if vel else 2, z.size))
    Tm[:2, :3] = _ref_sphere_basis(R.T @ x[:3]).T
    if vel:
        Tm[2:, 3:] = np.eye(3)
    H = Tm @ _ref_measurement_jacobian(R, Omega, l, vel)
    y = Tm @ (z - _ref_measurement_model(x, R, Omega, l, vel))
    Sm = Tm @ _ref_measurement_cov(noise, l, x, S, R) @ Tm.T
    St = H @ Pk @ H.T + Sm
    nis = float(y @ np.linalg.solve(St, y))
    if nis > noise.gate(y.size):
        return x, Pk, "rejected", nis
    K = np.linalg.solve(St, H @ Pk).T
    x_new = _ref_retract(x + K @ y)
    IKH = np.eye(6) - K @ H
    P_new = IKH @ Pk @ IKH.T + K @ Sm @ K.T
    Pi = _ref_retraction_jacobian(x_new)
    P_new = Pi @ P_new @ Pi.T
    return x_new, 0.5 * (P_new + P_new.T), "accepted", nis


def _update_case(rng, with_velocity):
    """A prediction, a measurement near it and its covariance (pixel noise of ~1 mm, rank 2)."""
    x = _tangent_state(rng, speed=rng.uniform(0.0, 3.0))
    B = tangent_basis(x)
    C = rng.normal(size=(4, 4)) * rng.uniform(0.01, 0.3)
    Pk = B @ (C @ C.T) @ B.T
    R, Om = expm_so3(0.5 * rng.normal(size=3)), rng.normal(size=3)
    z = _ref_measurement_model(x, R, Om, P.l, with_velocity) + 0.01 * rng.normal(
        size=6 if with_velocity else 3
    )
    G = rng.normal(size=(z.size, 2 if not with_velocity else 5)) * 1e-3
    return x, Pk, z, G @ G.T, R, Om


def test_measurement_functions_are_the_compiled_kernels() -> None:
    for name in ("measurement_model", "measurement_jacobian", "sphere_basis"):
        f = getattr(ekf_module, name)
        assert f is getattr(kernels, name) and hasattr(f, "py_func")


@pytest.mark.parametrize("with_velocity", [False, True])
def test_measurement_kernels_match_numpy_references(with_velocity: bool) -> None:
    rng = np.random.default_rng(40)
    noise = EkfNoise()
    ekf = PayloadEKF(P, noise)
    for _ in range(200):
        x, _, _, S, R, Om = _update_case(rng, with_velocity)
        assert _close(measurement_model(x, R, Om, P.l, with_velocity),
                      _ref_measurement_model(x, R, Om, P.l, with_velocity))  # fmt: skip
        assert _close(measurement_jacobian(R, Om, P.l, with_velocity),
                      _ref_measurement_jacobian(R, Om, P.l, with_velocity))  # fmt: skip
        u = rng.normal(size=3)
        B = kernels.sphere_basis(*u)
        assert _close(B, _ref_sphere_basis(u))
        assert np.allclose(B.T @ B, np.eye(2), atol=1e-15) and np.allclose(u @ B, 0, atol=1e-14)
        assert _close(ekf.measurement_cov(x, S, R, Om), _ref_measurement_cov(noise, P.l, x, S, R))


@pytest.mark.parametrize("n", [2, 5])
def test_lu_solve_matches_numpy(n: int) -> None:
    rng = np.random.default_rng(41)
    for k in range(300):
        A = rng.normal(size=(n, n))
        A = A @ A.T + 0.1 * np.eye(n) if k % 2 else A  # SPD (the innovation) and general
        for m in (1, 6):
            Bm = rng.normal(size=(n, m))
            X = kernels.lu_solve(A, Bm, m == 1)
            ref = np.linalg.solve(A, Bm)
            assert np.abs(X - ref).max() <= 1e-12 * np.linalg.cond(A) * np.abs(ref).max()
            assert np.allclose(A @ X, Bm, atol=1e-12 * np.abs(A).max() * np.abs(X).max() * n)
    assert kernels.lu_solve(np.zeros((2, 2)), np.ones((2, 1)), True) is None  # singular


@pytest.mark.parametrize("with_velocity", [False, True])
def test_update_kernel_matches_the_numpy_reference(with_velocity: bool) -> None:
    """ekf_update (through PayloadEKF._apply) against the former numpy update, accepted and
    gated (a tight gate rejects some: then nothing changes)."""
    rng = np.random.default_rng(42)
    seen = set()
    for k in range(300):
        noise = EkfNoise(gate_probability=0.9999 if k % 3 else 0.5)
        ekf = PayloadEKF(P, noise)
        x, Pk, z, S, R, Om = _update_case(rng, with_velocity)
        x1, P1 = x.copy(), Pk.copy()
        res = ekf._apply(x1, P1, z, S, R, Om)
        rx, rP, status, nis = _ref_apply(noise, P.l, x, Pk, z, S, R, Om)
        seen.add(status)
        assert res.status == status and res.dim == (5 if with_velocity else 2)
        assert res.nis == pytest.approx(nis, rel=1e-11)
        assert _close(x1, rx) and _close(P1, rP, 1e-11)
        if status == "rejected":
            assert np.array_equal(x1, x) and np.array_equal(P1, Pk)
    assert seen == {"accepted", "rejected"}


def test_update_uses_the_attitude_at_the_exposure_once() -> None:
    """A late update replays with the attitude interpolated once (cached on the measurement);
    the cache equals a fresh interpolation, and a same-time sample that changes the rows it
    was interpolated on invalidates it."""
    ekf = PayloadEKF(P)
    Om = np.array([0.5, -0.3, 0.8])
    for k in range(6):
        ekf.predict(0.002 * k, P.hover_thrust, expm_so3(Om * 0.002 * k), Om)
    x0 = _swing_state(0.3, 0.5, 0.0, 0.0)
    ekf.initialize(0.0, x0[:3], x0[3:], np.eye(6) * 0.01)
    z = _ref_measurement_model(x0, np.eye(3), Om, P.l, False)
    assert ekf.update(0.0071, z, np.eye(3) * 1e-6).accepted
    m = ekf._meas[-1]
    R, W = ekf.attitude_at(0.0071)
    assert np.array_equal(m.R, R) and np.array_equal(m.Omega, W) and m.gen == ekf._att_gen
    ekf.predict(0.010, P.hover_thrust, rot_x(0.3), Om)  # the newest row, replaced:
    gen = ekf._att_gen
    ekf.predict(0.010, P.hover_thrust, rot_x(0.3), Om)
    assert ekf._att_gen == gen + 1
    assert ekf.update(0.0095, z, np.eye(3) * 1e-6).status in ("accepted", "rejected")
    m = next(q for q in ekf._meas if q.t == 0.0095)
    assert np.array_equal(m.R, ekf.attitude_at(0.0095)[0])
