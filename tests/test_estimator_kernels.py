"""The payload estimator's per-sample kernels (slungenv/estimation/kernels.py): the sample buffer
of PayloadEKF (ekf_predict, ekf_replay) and the estimate vector (estimate_into).

The references here are the numpy / list versions the kernels replaced (a list of samples pruned
by time, the old PayloadEstimator.estimate), kept only as references.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from slungenv.estimation import kernels
from slungenv.estimation.ekf import (
    EkfNoise,
    PayloadEKF,
    retract,
    retraction_jacobian,
    tangent_basis,
)
from slungenv.estimation.estimator import PayloadEstimator
from slungenv.geometry import expm_so3, rot_x
from slungenv.params import DEFAULT_PARAMS

P = DEFAULT_PARAMS


def _close(a: np.ndarray, ref: np.ndarray, rel: float = 1e-12) -> bool:
    return bool(np.abs(a - ref).max() <= rel * max(np.abs(ref).max(), 1e-300))


def _state(rng: np.random.Generator) -> np.ndarray:
    p = rng.normal(size=3)
    p /= np.linalg.norm(p)
    return np.concatenate([p, np.cross(p, rng.normal(size=3))])


def _ref_estimate(x, Pk, R, Om, x_Q, v_Q, a, l):
    """The numpy PayloadEstimate fields (the estimator's former estimate())."""
    if x is None:
        p, pd = np.array([0.0, 0.0, -1.0]), np.zeros(3)
        Pi = retraction_jacobian(np.concatenate([p, pd]))
        Pk = Pi @ np.diag([1.0, 1.0, 1.0, 10.0, 10.0, 10.0]) @ Pi.T
    else:
        p, pd = x[:3], x[3:]
    x_L = x_Q + R @ a + l * p
    v_L = v_Q + R @ np.cross(Om, a) + l * pd
    return p, pd, Pk, x_L, v_L


@pytest.mark.parametrize("attach", [(0.0, 0.0, 0.0), (0.01, -0.02, -0.03)])
def test_estimate_matches_the_numpy_reference(attach) -> None:
    rng = np.random.default_rng(30)
    a = np.array(attach)
    for k in range(50):
        ekf = PayloadEKF(P)
        R, Om = expm_so3(rng.normal(size=3)), rng.normal(size=3)
        ekf.predict(0.0, 6.0, R, Om)
        x = None
        if k % 5:
            x = _state(rng)
            B = tangent_basis(x)
            C = rng.normal(size=(4, 4))
            ekf.initialize(0.0, x[:3], x[3:], B @ C @ C.T @ B.T)
            x = ekf.x
        x_Q, v_Q = rng.normal(size=3), rng.normal(size=3)
        out = np.full(kernels.EST_SIZE, np.nan)
        init = kernels.estimate_into(
            out, ekf._X, ekf._PP, ekf._HAS, ekf._RR, ekf._OM, ekf._T, ekf._idx, x_Q, v_Q, a, P.l
        )
        assert init == (x is not None)
        ref = _ref_estimate(x, ekf.P if x is not None else None, R, Om, x_Q, v_Q, a, P.l)
        got = (out[0:3], out[3:6], out[6:42].reshape(6, 6), out[42:45], out[45:48])
        for g, r in zip(got, ref, strict=True):
            assert _close(g, r), (g, r)
        assert np.array_equal(out[48:51], x_Q) and np.array_equal(out[51:54], v_Q)
        assert np.array_equal(out[54:63].reshape(3, 3), R) and np.array_equal(out[63:66], Om)
        assert out[66] == 0.0
    empty = PayloadEKF(P)
    assert (
        kernels.estimate_into(
            out,
            empty._X,
            empty._PP,
            empty._HAS,
            empty._RR,
            empty._OM,
            empty._T,
            empty._idx,
            x_Q,
            v_Q,
            a,
            P.l,
        )  # fmt: skip
        == -1
    )


def test_estimates_are_independent_and_do_not_change_later() -> None:
    est = PayloadEstimator(P)
    R, Om = rot_x(0.1), np.array([0.1, -0.2, 0.3])
    x_Q, v_Q = np.array([0.0, 0.0, 1.0]), np.array([0.5, 0.0, 0.0])
    est.step(0.0, 6.0, R, Om, x_Q, v_Q)
    est.ekf.initialize(0.0, [0.2, 0.0, -1.0], [0.0, 0.5, 0.0], np.eye(6) * 1e-2)
    e1 = est.estimate(x_Q, v_Q)
    kept = {k: np.array(v, copy=True) for k, v in vars(e1).items() if isinstance(v, np.ndarray)}
    x_Q[:] = 7.0  # the caller's inputs are copied
    for k in range(1, 20):
        e2 = est.step(0.002 * k, 6.5, R, Om, x_Q, v_Q)
    for k, v in kept.items():
        assert np.array_equal(getattr(e1, k), v), k
    arrays = [v for v in vars(e2).values() if isinstance(v, np.ndarray)]
    for i, u in enumerate(arrays):
        assert u.flags.c_contiguous and u.dtype == np.float64
        for w in arrays[i + 1 :]:
            assert not np.shares_memory(u, w)
    assert not np.shares_memory(e1.p, e2.p)
    assert np.array_equal(e2.x_Q, [7.0, 7.0, 7.0]) and e2.t == pytest.approx(0.038)
    s = e2.as_state()
    assert np.allclose(s.x_L, e2.x_Q + P.l * e2.p) and np.allclose(s.v_L, v_Q + P.l * e2.p_dot)
    with pytest.raises(ValueError, match="x_Q"):
        est.estimate(np.zeros(2), v_Q)
    with pytest.raises(RuntimeError):
        PayloadEstimator(P).estimate(x_Q, v_Q)


def _ref_buffer(ts, fs, Rs, Ws, history, x0, P0, consts):
    """The list-of-samples filter: propagate sample to sample, keep the last sample at or before
    ``t - history`` and every later one."""
    nodes = []
    for t, f, R, W in zip(ts, fs, Rs, Ws, strict=True):
        node = [t, f, R, W, None, None]
        if nodes:
            a = nodes[-1]
            if a[4] is not None:
                node[4], node[5] = kernels.propagate(
                    a[4], a[5], a[2], R, a[0], t, f, a[0], t, *consts
                )
        else:
            node[4], node[5] = x0, P0
        nodes.append(node)
        cutoff = t - history
        k = 0
        while k + 1 < len(nodes) and nodes[k + 1][0] <= cutoff:
            k += 1
        del nodes[:k]
    return nodes


@pytest.mark.parametrize("history", [0.05, 3.0])  # pruned all along / past the 512 initial rows
def test_predict_buffer_matches_a_pruned_list(history: float) -> None:
    rng = np.random.default_rng(31)
    noise = EkfNoise(history_s=history)
    consts = (P.m_Q * P.l, noise.max_step_s, noise.accel_psd, noise.rate_psd)
    n = 700
    ts = np.cumsum(rng.uniform(0.001, 0.004, size=n))
    fs = rng.uniform(3.0, 9.0, size=n)
    Rs = [expm_so3(0.3 * rng.normal(size=3)) for _ in range(n)]
    Ws = [rng.normal(size=3) for _ in range(n)]
    x0 = _state(rng)
    B = tangent_basis(x0)
    P0 = B @ np.diag([1e-2, 2e-2, 1e-1, 3e-1]) @ B.T
    ekf = PayloadEKF(P, noise)
    for k in range(n):
        ekf.predict(ts[k], fs[k], Rs[k], Ws[k])
        if k == 0:
            ekf.initialize(ts[0], x0[:3], x0[3:], P0)
    x1 = retract(x0)
    Pi = retraction_jacobian(x1)
    ref = _ref_buffer(ts, fs, Rs, Ws, history, x1, Pi @ (0.5 * (P0 + P0.T)) @ Pi.T, consts)
    got = ekf._nodes
    assert len(got) == len(ref) and (len(got) < 60 if history < 1 else len(got) == n)
    for g, r in zip(got, ref, strict=True):
        assert g.t == r[0] and g.f == r[1]
        assert np.array_equal(g.R, r[2]) and np.array_equal(g.Omega, r[3])
    # bitwise the chained kernel (with history 3 s: all 700 rows kept, grown past the first 512)
    assert np.array_equal(got[-1].x, ref[-1][4]) and np.array_equal(got[-1].P, ref[-1][5])
    assert got[0].t <= got[-1].t - history < got[1].t or len(got) == n


def test_predict_rejects_bad_samples_and_merges_the_same_instant() -> None:
    ekf = PayloadEKF(P)
    ekf.predict(0.0, 6.0, np.eye(3), np.zeros(3))
    ekf.initialize(0.0, [0, 0, -1], [0.1, 0, 0], np.eye(6) * 1e-2)
    ekf.predict(0.01, 6.0, np.eye(3), np.zeros(3))
    x = ekf.x
    for bad in (
        (float("nan"), 6.0, np.eye(3), np.zeros(3)),
        (0.02, math.inf, np.eye(3), np.zeros(3)),
        (0.02, 6.0, np.full((3, 3), np.nan), np.zeros(3)),
        (0.02, 6.0, np.eye(3), np.array([0.0, np.nan, 0.0])),
        (0.005, 6.0, np.eye(3), np.zeros(3)),  # earlier than the last sample
        (0.02, 6.0, np.eye(2), np.zeros(3)),
        (0.02, 6.0, np.eye(3), np.zeros(4)),
    ):
        with pytest.raises(ValueError):
            ekf.predict(*bad)
    assert ekf.t == 0.01 and np.array_equal(ekf.x, x) and len(ekf._nodes) == 2
    R2 = rot_x(0.3)
    ekf.predict(0.01, 7.0, R2.T.copy().T, np.ones(3))  # same instant: newer sensing, same state
    assert len(ekf._nodes) == 2 and np.array_equal(ekf.x, x)
    R_now, W_now = ekf.attitude_at(0.01)
    assert np.array_equal(R_now, R2) and np.array_equal(W_now, np.ones(3))
    ekf.predict(0.02, 6.0, np.asfortranarray(R2), [1, 1, 1])  # any layout and dtype
    assert ekf.t == 0.02


def test_replay_applies_simultaneous_measurements_like_the_current_filter() -> None:
    """Two measurements exposed at the same sample and replayed late equal both applied at that
    sample without compensation (the replay kernel stops at the sample for each of them)."""
    noise = EkfNoise(gate_probability=1.0)
    late, now = PayloadEKF(P, noise), PayloadEKF(P, noise, latency_compensation=False)
    R = rot_x(0.15)
    x0 = np.array([0.2, 0.0, -math.sqrt(0.96), 0.0, 0.4, 0.0])
    z1, z2 = P.l * R.T @ [0.21, 0.01, -0.977], P.l * R.T @ [0.19, -0.01, -0.981]
    S = np.eye(3) * 1e-6
    for k in range(30):
        for ekf in (late, now):
            ekf.predict(0.002 * k, 6.0, R, np.zeros(3))
            if k == 0:
                ekf.initialize(0.0, x0[:3], x0[3:], np.eye(6) * 1e-2)
        if k == 10:
            assert now.update(0.02, z1, S).accepted and now.update(0.02, z2, S).accepted
        if k == 25:
            assert late.update(0.02, z1, S).accepted and late.update(0.02, z2, S).accepted
    assert np.allclose(late.x, now.x, rtol=0, atol=1e-13)
    assert np.allclose(late.P, now.P, rtol=0, atol=1e-13)
    assert [m.t for m in late._meas] == [0.02, 0.02]


# ------------------------------------------------------------------ lag model, vehicle filter, NEES
def test_thrust_lag_is_the_exact_mean_of_the_first_order_lag() -> None:
    """``kernels.thrust_lag`` against the lag ODE ``tau f' = f_cmd - f`` integrated with small
    RK4 steps: the returned mean over each interval and the state at its end."""
    tau = 0.03
    ts = np.full(2, math.nan)
    assert kernels.thrust_lag(ts, 0.0, 10.0, tau) == 10.0  # the first command starts the lag
    f, t = 10.0, 0.0
    for t1, f_cmd in ((0.002, 14.0), (0.01, 14.0), (0.0125, 6.0), (0.05, 9.0)):
        n = 4000
        h = (t1 - t) / n
        area, y = 0.0, f
        for _ in range(n):  # RK4 on (y, area)' = ((f_cmd - y) / tau, y)
            k1 = (f_cmd - y) / tau
            k2 = (f_cmd - (y + 0.5 * h * k1)) / tau
            k3 = (f_cmd - (y + 0.5 * h * k2)) / tau
            k4 = (f_cmd - (y + h * k3)) / tau
            area += h * (y + 2 * (y + 0.5 * h * k1) + 2 * (y + 0.5 * h * k2) + (y + h * k3)) / 6
            y += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        mean = kernels.thrust_lag(ts, t1, f_cmd, tau)
        assert mean == pytest.approx(area / (t1 - t), rel=1e-6)
        assert ts[0] == pytest.approx(y, rel=1e-12) and ts[1] == t1
        f, t = y, t1
    assert kernels.thrust_lag(ts, t, 3.0, tau) == ts[0]  # no time passed: the lag state
    ts0 = np.full(2, math.nan)
    kernels.thrust_lag(ts0, 0.0, 5.0, 0.0)
    assert kernels.thrust_lag(ts0, 0.01, 7.0, 0.0) == 7.0  # tau = 0: the command itself


def test_vehicle_state_kernels_are_the_kalman_filter() -> None:
    """The vehicle filter's state-vector kernels against the textbook Kalman filter in numpy
    (constant-acceleration model per axis, position and velocity measured)."""
    rng = np.random.default_rng(3)
    q, sx, sv = 0.2, 0.01, 0.05
    s = np.zeros(kernels.VEHICLE_STATE_SIZE)
    s[0] = math.nan
    assert kernels.vehicle_predict_state(s, 0.1, np.ones(3), q) == 1  # not started
    z0 = rng.normal(size=3), rng.normal(size=3)
    assert kernels.vehicle_update_state(s, 0.0, z0[0], z0[1], sx**2, sv**2, 9.0) == 0
    X = np.stack([z0[0], z0[1]])  # 2 x 3: rows x, v
    Pm = np.diag([sx**2, 9.0])
    t = 0.0
    for _ in range(20):
        h = rng.uniform(0.001, 0.01)
        a = rng.normal(size=3)
        t += h
        assert kernels.vehicle_predict_state(s, t, a, q) == 0
        F = np.array([[1.0, h], [0.0, 1.0]])
        X = F @ X + np.array([[h * h / 2], [h]]) * a
        Pm = F @ Pm @ F.T + q * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
        zx, zv = rng.normal(size=3), rng.normal(size=3)
        assert kernels.vehicle_update_state(s, t, zx, zv, sx**2, sv**2, 9.0) == 0
        Rm = np.diag([sx**2, sv**2])
        K = Pm @ np.linalg.inv(Pm + Rm)
        X = X + K @ (np.stack([zx, zv]) - X)
        Pm = (np.eye(2) - K) @ Pm
        np.testing.assert_allclose(s[1:4], X[0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s[4:7], X[1], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s[7:11].reshape(2, 2), Pm, rtol=1e-8, atol=1e-15)
    assert kernels.vehicle_predict_state(s, t - 1e-6, np.zeros(3), q) == -1  # out of order
    assert kernels.vehicle_update_state(s, t + 1e-6, zx, zv, sx**2, sv**2, 9.0) == -1


def test_nees_batch_is_the_per_estimate_formula_in_any_tangent_basis() -> None:
    """``nees_batch`` against ``e^T (B^T P B)^-1 e`` in numpy with an independent basis of the
    tangent space of ``TS^2`` (the null space, by SVD, of the constraints' Jacobian
    ``[[2 p, 0], [v, p]]``, mixed by a random invertible 4 x 4): the NEES does not depend on the
    basis; and ``nees`` is its one-row case."""
    from slungenv.estimation.ekf import nees, nees_batch

    rng = np.random.default_rng(11)
    xs, Ps, xt, ref = [], [], [], []
    for _ in range(50):
        x = _state(rng)
        p, v = x[:3], x[3:]
        J = np.block([[2 * p[None, :], np.zeros((1, 3))], [v[None, :], p[None, :]]])
        B = np.linalg.svd(J)[2][2:].T @ (rng.normal(size=(4, 4)) + 3 * np.eye(4))
        A = rng.normal(size=(4, 4))
        C = (A @ A.T + 0.1 * np.eye(4)) * 1e-3
        Pm = B @ C @ B.T
        truth = x + B @ rng.normal(size=4) * 0.05
        e = B.T @ (truth - x)
        ref.append(e @ np.linalg.solve(B.T @ Pm @ B, e))
        xs.append(x), Ps.append(Pm), xt.append(truth)
    got = nees_batch(xs, Ps, xt)
    np.testing.assert_allclose(got, ref, rtol=1e-8)
    assert nees(xs[3], Ps[3], xt[3]) == pytest.approx(ref[3], rel=1e-8)
    assert nees_batch(np.zeros((0, 6)), np.zeros((0, 6, 6)), np.zeros((0, 6))).shape == (0,)
    with pytest.raises(ValueError, match="estimates"):
        nees_batch(xs[:2], Ps[:3], xt[:2])


def test_vehicle_filter_rejects_a_non_finite_time_and_reads_its_noise_live() -> None:
    from slungenv.estimation.vehicle import VehicleFilter, VehicleFilterNoise

    vf = VehicleFilter(VehicleFilterNoise(accel_psd=0.1, position_sigma=0.01))
    with pytest.raises(ValueError, match="finite"):
        vf.update(math.nan, np.zeros(3), np.zeros(3))
    vf.update(0.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        vf.predict(math.nan, np.zeros(3))
    assert vf.velocity_var == -1.0  # position only
    vf.noise = VehicleFilterNoise(accel_psd=0.1, position_sigma=0.02, velocity_sigma=0.5)
    assert vf.position_var == 0.02**2 and vf.velocity_var == 0.25


def test_tangent_frames_kernel_equals_the_numpy_construction() -> None:
    """tangent_frames_into against the per-state numpy construction it replaced (sphere_basis,
    then ``-outer(p, v @ B)``), on both branches of sphere_basis; the frames span the tangent
    space of TS^2: orthogonal to the constraint gradients ``(p, 0)`` and ``(v, p)``."""
    from slungenv.estimation.kernels import sphere_basis, tangent_frames_into

    rng = np.random.default_rng(4)
    p = rng.normal(size=(500, 3))
    p[:100] = [0.95, 0.1, 0.2] + 0.01 * rng.normal(size=(100, 3))  # |p_0| >= 0.9 branch
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    v = rng.normal(size=(500, 3))
    v -= np.sum(v * p, axis=1, keepdims=True) * p  # p . v = 0 on TS^2
    X = np.hstack([p, v])
    G = np.empty((500, 6, 4))
    tangent_frames_into(X, G)
    for k in range(500):
        B = sphere_basis(*p[k])
        want = np.zeros((6, 4))
        want[:3, :2] = B
        want[3:, :2] = -np.outer(p[k], v[k] @ B)
        want[3:, 2:] = B
        np.testing.assert_allclose(G[k], want, rtol=1e-15, atol=1e-15)  # an ulp of v . b
        # d(p . p) = 2 p . dp and d(p . v) = v . dp + p . dv vanish along every column
        np.testing.assert_allclose(p[k] @ G[k, :3], 0.0, atol=1e-15)
        np.testing.assert_allclose(v[k] @ G[k, :3] + p[k] @ G[k, 3:], 0.0, atol=1e-14)
