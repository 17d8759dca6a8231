"""Flights on estimates: the sensing loop, the vehicle filter, est_* metrics, latency
compensation, camera dropouts, NEES consistency, the image path and the CLI.

References are independent of the code under test: the true state of the simulator, the
ground-truth expert flown on the same task, chi-square bands, the discrete Riccati equation."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.stats import chi2

from slungenv.estimation.loop import EstimatorSource
from slungenv.estimation.vehicle import VehicleFilter, VehicleFilterNoise
from slungenv.flight import STATE_SOURCES, fly, nees_band, save_results
from slungenv.params import DEFAULT_PARAMS
from slungenv.sensors.camera import DEFAULT_CALIBRATION
from slungenv.sensors.measurement import CameraSensor
from slungenv.state import SlungState
from slungenv.tasks import make_task

P = DEFAULT_PARAMS
EST_KEYS = {
    "est_angle_rmse_deg",
    "est_pos_rmse_m",
    "est_vel_rmse_mps",
    "est_nees_mean",
    "est_updates",
    "est_rejected",
    "camera_dropouts",
}


@pytest.fixture(scope="module")
def swing():
    return make_task("swing")


@pytest.fixture(scope="module")
def flights(swing):
    """The swing on the truth and on the EKF (seed 0), and on the EKF without latency
    compensation (same seed: the same sensor noise streams)."""
    return {
        "truth": fly(swing, progress=False),
        "ekf": fly(swing, state_source="ekf", seed=0, progress=False),
        "no_lc": fly(swing, state_source="ekf", seed=0, latency_compensation=False, progress=False),
    }


# ------------------------------------------------------------------------------ closed loop
def test_swing_on_the_ekf_meets_the_targets(flights):
    m, ref = flights["ekf"].metrics, flights["truth"].metrics
    assert m["success"], m["failures"]
    assert m["max_swing_deg"] >= 55.0 and not m["crashed"] and m["slack_fraction"] == 0.0
    assert m["est_angle_rmse_deg"] <= 1.0
    assert m["est_pos_rmse_m"] <= 0.02
    # Measured 1.33 mm against 0.72 mm on the truth (seed 0); 20 seeds: 1.7 mm on average.
    assert m["payload_rmse_m"] <= 3.0 * ref["payload_rmse_m"]
    assert m["est_updates"] >= 100 and m["camera_exposures"] == math.ceil(m["duration_s"] * 30)
    assert m["latency_compensation"] is True and m["state_source"] == "ekf"
    # The errors are against the simulator's state, which the metrics recompute from the log.
    log = flights["ekf"].log
    ok = log["est_initialized"]
    ang = np.degrees(np.arccos(np.clip(np.sum(log["p_est"] * log["p"], axis=1), -1, 1)))[ok]
    assert m["est_angle_rmse_deg"] == pytest.approx(float(np.sqrt(np.mean(ang**2))))


def test_truth_flights_have_no_estimation_output(flights):
    m = flights["truth"].metrics
    assert not any(k.startswith(("est_", "camera_")) for k in m)
    assert "p_est" not in flights["truth"].log


def test_latency_compensation_is_measurably_better(flights):
    on, off = flights["ekf"].metrics, flights["no_lc"].metrics
    assert off["latency_compensation"] is False
    assert off["est_pos_rmse_m"] > 2.0 * on["est_pos_rmse_m"]
    assert off["est_angle_rmse_deg"] > 2.0 * on["est_angle_rmse_deg"]
    assert off["payload_rmse_m"] > on["payload_rmse_m"]


def test_sensing_runs_at_the_sensor_rates_not_the_control_rate(flights):
    """fly() calls sense() after each physics step: the EKF predicts at the IMU's 500 Hz while
    the controller runs at 100 Hz; without the hook (a loop calling the source at its ticks only)
    the samples are the ticks."""
    src = EstimatorSource()
    fly(
        replace(make_task("hover", cable_angle_deg=20.0), duration=0.3),
        state_source=src,
        progress=False,
    )
    steps = np.diff([n.t for n in src.estimator.ekf._nodes])
    assert np.allclose(steps, 1.0 / src.imu.noise.rate_hz, atol=1e-9)
    # Camera exposures at k / 30 s rounded up to the 1 ms physics step, not to the 10 ms tick.
    stamps = [m.t for m in src.estimator.ekf._meas]
    # (the exposure at 0 starts the filter; the one at 0.267 s arrives after the last tick)
    expected = [math.ceil(k / 30 * 1000 - 1e-6) / 1000 for k in range(1, 8)]
    assert stamps == pytest.approx(expected, abs=1e-12)
    # A loop without the hook (the source called at the ticks only): inputs at the ticks.
    task = replace(make_task("hover", cable_angle_deg=20.0), duration=0.3)
    tick = EstimatorSource()
    tick.sense = None  # fly() then calls the source at its ticks only
    fly(task, state_source=tick, progress=False)
    assert np.allclose(np.diff([n.t for n in tick.estimator.ekf._nodes]), 0.01, atol=1e-9)
    assert [m.t for m in tick.estimator.ekf._meas] == pytest.approx(
        [0.04, 0.07, 0.1, 0.14, 0.17, 0.2, 0.24]
    )


def test_reproducible_from_the_seed():
    task = replace(make_task("hover", cable_angle_deg=30.0), duration=0.6)
    a = fly(task, state_source="ekf", seed=3, progress=False)
    b = fly(task, state_source="ekf", seed=3, progress=False)
    c = fly(task, state_source="ekf", seed=4, progress=False)
    assert np.array_equal(a.log["x_L_est"], b.log["x_L_est"])
    assert not np.array_equal(a.log["x_L_est"], c.log["x_L_est"])


def test_dropout_recovery_in_closed_loop(swing):
    """0.5 s without the tag (forced camera dropout during the swing): the estimate keeps
    predicting with a growing covariance, the flight goes on, and within 0.5 s of the first
    detection after the window the error is back to the level of the same flight without it."""
    t0, t1 = 1.5, 2.0
    src = EstimatorSource(dropouts=[(t0, t1)])
    res = fly(swing, state_source=src, seed=0, progress=False)
    m, log = res.metrics, res.log
    assert not m["crashed"] and m["max_swing_deg"] >= 55.0
    assert m["camera_dropouts"].get("forced") == 15  # the exposures at 1.5, ..., 1.967 s
    t = log["t_est"]
    # Last update before the window is the exposure just before t0, applied one latency later.
    lat = DEFAULT_CALIBRATION.latency_s
    during = (t >= t0 + lat) & (t < t1 + lat)
    spread = np.trace(log["est_P"][:, :3, :3], axis1=1, axis2=2)
    w = P.swing_frequency
    energy = spread + np.trace(log["est_P"][:, 3:, 3:], axis1=1, axis2=2) / w**2
    # It only grows (the pendulum dynamics exchange uncertainty between p and p_dot, the
    # process noise adds to it), by a third over the window with the flight's small PSD.
    e = energy[during]
    assert np.all(np.diff(e) > -1e-3 * e[0]) and e[-1] > 1.25 * e[0]
    assert np.all(np.isfinite(log["x_L_est"][during]))
    assert np.all(log["est_update_age"][during] > 0.0)
    rel = np.linalg.norm((log["x_L_est"] - log["x_Q_est"]) - (log["x_L"] - log["x_Q"]), axis=1)
    nominal = m["est_pos_rmse_m"]
    reacq = t1 + lat  # the first detection after the window arrives then
    after = (t >= reacq + 0.5) & (t < reacq + 1.0)
    assert np.sqrt(np.mean(rel[after] ** 2)) < 2.0 * nominal
    assert m["est_pos_rmse_m"] <= 0.02


def test_nees_is_consistent_over_seeded_runs():
    """Mean NEES of 4 seeded swing flights (shortened to the aggressive part) inside the 95 %
    band of the mean of 4 chi-square(4) samples, chi2.ppf((0.025, 0.975), 16) / 4."""
    task = replace(make_task("swing"), duration=2.6)
    runs = 4
    means = []
    for seed in range(runs):
        m = fly(task, state_source="ekf", seed=seed, progress=False).metrics
        assert m["est_angle_rmse_deg"] <= 1.0
        means.append(m["est_nees_mean"])
    lo, hi = nees_band(4, runs)
    assert (lo, hi) == pytest.approx(tuple(chi2.ppf([0.025, 0.975], 4 * runs) / runs))
    assert lo < float(np.mean(means)) < hi


@pytest.mark.parametrize("gain", [1.0, 0.05])
def test_attitude_error_matches_its_model(gain):
    """The attitude the EKF and the controller get (mocap, optionally filtered with the gyro)
    against the simulator's: per-axis error std equal to EstimatorSource.attitude_sigma()."""
    from slungenv.geometry import logm_so3, quat_to_rotmat

    src = EstimatorSource(attitude_gain=gain)
    res = fly(
        replace(make_task("hover", cable_angle_deg=30.0), duration=3.0),
        state_source=src,
        seed=2,
        progress=False,
    )
    log = res.log
    e = np.array(
        [logm_so3(quat_to_rotmat(q).T @ R) for q, R in zip(log["quat"], log["R_est"], strict=True)]
    )[50:]
    sigma = src.attitude_sigma()
    assert sigma == pytest.approx(math.radians(0.2) if gain == 1.0 else 5.6e-4, rel=0.05)
    # Filtered errors are correlated over ~0.1 s: a loose bound on the sample std.
    assert np.std(e) == pytest.approx(sigma, rel=0.25)
    assert src.estimator.noise.attitude_sigma == pytest.approx(sigma)


def test_randomised_sensors_switch_to_the_robust_filter():
    from slungenv.estimation.loop import FLIGHT_EKF_NOISE, ROBUST_EKF_NOISE

    src = EstimatorSource()
    assert src.ekf_noise == FLIGHT_EKF_NOISE
    src.set_randomization(noise_scale=1.5, latency_scale=0.8)
    assert src.ekf_noise == ROBUST_EKF_NOISE
    mine = FLIGHT_EKF_NOISE.replace(accel_psd=1e-3)
    given = EstimatorSource(ekf_noise=mine)
    given.set_randomization(noise_scale=1.5)
    assert given.ekf_noise == mine
    with pytest.raises(ValueError, match="noise_scale"):
        src.set_randomization(noise_scale=0.0)


# ------------------------------------------------------------------------------ image path
def test_image_path_short_flight():
    """Rendered downward images -> tag detector -> the same EKF, on a short hover recovery; the
    pinhole calibration is built from the simulator's own camera field of view."""
    import mujoco

    task = replace(make_task("hover", cable_angle_deg=25.0, azimuth_deg=40.0), duration=0.6)
    src = STATE_SOURCES["image"]()
    res = fly(task, state_source=src, seed=1, progress=False)
    m = res.metrics
    assert m["state_source"] == "image" and not m["crashed"]
    assert m["camera_detections"] >= 17 and m["est_updates"] >= 14
    assert m["est_angle_rmse_deg"] <= 1.0 and m["est_pos_rmse_m"] <= 0.02
    cal = src.estimator.calib
    assert (cal.width, cal.height) == src.image_size
    # The pinhole's vertical field of view equals the model camera's.
    fovy = math.degrees(2 * math.atan(cal.height / 2 / cal.poly[0]))
    sim_fovy = None
    from slungenv.sim import Simulator

    with Simulator(P) as sim:
        cam = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, "downward")
        sim_fovy = float(sim.model.cam_fovy[cam])
    assert fovy == pytest.approx(sim_fovy, abs=1e-9)


def test_detector_on_swing_frames_is_within_a_pixel(flights):
    """Rendered frames of the flown swing (every 0.5 s, through the 63 deg peak) through the
    detector vs the pinhole projection of the true tag centre (the white disk's top face, read
    from the model): <= 1 px; with the tag painted over, no detection at all."""
    import mujoco

    from slungenv.geometry import quat_to_rotmat
    from slungenv.model import PAYLOAD_BODY, TAG_INNER_GEOM, TAG_OUTER_GEOM
    from slungenv.sensors.camera import CameraCalibration, world_to_camera
    from slungenv.sensors.detector import TagDetector
    from slungenv.sim import Simulator

    log = flights["truth"].log
    W, H = 752, 480
    det = TagDetector.from_params(P)
    ticks = range(0, len(log["t"]), 50)
    with Simulator(P) as sim:
        cam = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, "downward")
        cal = CameraCalibration.pinhole(W, H, float(sim.model.cam_fovy[cam]))
        gi = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, TAG_INNER_GEOM)

        def frame(k: int) -> np.ndarray:
            R = quat_to_rotmat(log["quat"][k])
            sim.reset(SlungState.from_payload(P, x_L=log["x_L"][k], p=log["p"][k], R=R))
            return sim.render("downward", W, H, shadows=False)

        errors = []
        for k in ticks:
            img = frame(k)
            top = (
                sim.data.geom_xpos[gi]
                + sim.data.geom_xmat[gi].reshape(3, 3)[:, 2] * sim.model.geom_size[gi][1]
            )
            pix, ok = cal.project(world_to_camera(P, log["x_Q"][k], sim.state.R, top))
            assert ok
            d = det.detect(img)
            assert d is not None
            errors.append(float(np.linalg.norm(d.center - pix)))
        assert max(np.degrees(log["cable_angle"][list(ticks)])) > 55.0
        assert max(errors) <= 1.0
        ball = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, f"{PAYLOAD_BODY}_sphere")
        for name in (TAG_INNER_GEOM, TAG_OUTER_GEOM):  # the tag painted like the payload
            g = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, name)
            sim.model.geom_matid[g] = -1
            sim.model.geom_rgba[g] = sim.model.geom_rgba[ball]
        assert all(det.detect(frame(k)) is None for k in ticks)


# ------------------------------------------------------------------------------ interfaces
def test_bad_obs_name_lists_the_valid_ones():
    task = replace(make_task("hover"), duration=0.05)
    with pytest.raises(ValueError, match=r"unknown state source 'lidar'.*'ekf'.*'image'.*'truth'"):
        fly(task, state_source="lidar")
    with pytest.raises(ValueError, match="latency_compensation"):
        fly(task, latency_compensation=False)  # the truth has no latency to compensate
    with pytest.raises(ValueError, match="camera path"):
        EstimatorSource("lidar")
    with pytest.raises(ValueError, match="dropouts"):
        EstimatorSource(dropouts=[(1.0, 0.5)])


def test_cli_obs_ekf_writes_the_estimation_outputs(tmp_path, capsys):
    import matplotlib.image as mpimg

    from slungenv.cli import main

    wp = tmp_path / "wp.json"
    wp.write_text(json.dumps({"waypoints": [[0, 0, 1.5], [0.6, 0, 1.5]], "durations": [1.2]}))
    out = tmp_path / "ekf"
    argv = [
        "fly",
        "--task",
        "waypoints",
        "--waypoints",
        str(wp),
        "--obs",
        "ekf",
        "--out",
        str(out),
        "--camera-dropout",
        "0.5:0.7",
    ]
    assert main(argv) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert EST_KEYS <= set(doc) and doc["state_source"] == "ekf"
    assert doc["camera_dropouts"]["forced"] == 6 and doc["latency_compensation"] is True
    with np.load(out / "trajectory.npz") as npz:
        assert {"p_est", "p_dot_est", "est_nees", "est_P", "x_L_est"} <= set(npz.files)
        assert npz["est_P"].shape == (len(npz["t"]), 6, 6)
    h_est = mpimg.imread(out / "flight.png").shape[0]
    assert "est_angle_rmse_deg" in capsys.readouterr().out
    truth = tmp_path / "truth"
    assert main(["fly", "--task", "waypoints", "--waypoints", str(wp), "--out", str(truth)]) == 0
    assert h_est > 1.3 * mpimg.imread(truth / "flight.png").shape[0]  # the estimate panels
    capsys.readouterr()
    off = tmp_path / "off"
    assert main(argv[:-2] + ["--no-latency-compensation", "--out", str(off)]) == 0
    assert json.loads((off / "metrics.json").read_text())["latency_compensation"] is False
    assert main(["fly", "--task", "hover", "--obs", "sonar"]) == 2
    err = capsys.readouterr().err
    assert "sonar" in err and "ekf" in err and "image" in err and "truth" in err


def test_save_results_with_estimates(tmp_path, flights):
    paths = save_results(flights["ekf"], tmp_path)
    doc = json.loads(paths["metrics"].read_text())
    assert doc["est_nees_band95"] == pytest.approx(list(chi2.ppf([0.025, 0.975], 4)))


# ------------------------------------------------------------------------------ sensors
def test_camera_forced_and_random_dropouts():
    s = SlungState.from_payload(P, x_L=[0, 0, 1.0])
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.0, dropout_prob=0.2)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(0), dropouts=[(1.0, 2.0)])
    got = [cam.capture_geometry(k / 30, s.x_Q, s.R, s.x_L) is not None for k in range(3000)]
    forced = sum(1.0 <= k / 30 < 2.0 for k in range(3000))
    assert cam.stats.dropped["forced"] == forced
    missed = cam.stats.dropped["missed"]
    n = 3000 - forced
    # Binomial(n, 0.2): 99.9 % two-sided bounds from the normal approximation.
    assert abs(missed - 0.2 * n) < 3.3 * math.sqrt(n * 0.2 * 0.8)
    assert sum(got) == n - missed
    assert cam.capture_image(1.5, None) is None  # nothing to render in a forced window
    with pytest.raises(ValueError, match="image is None"):
        cam.capture_image(0.0, None)
    with pytest.raises(ValueError, match="dropout_prob"):
        DEFAULT_CALIBRATION.replace(dropout_prob=1.0)
    with pytest.raises(ValueError, match="window"):
        CameraSensor(P, cal, rng=np.random.default_rng(0), dropouts=[(0.0, float("nan"))])


def test_zero_dropout_probability_leaves_the_noise_stream_unchanged():
    """dropout_prob = 0 draws nothing, so the pixel noise is what it was before the option."""
    s = SlungState.from_payload(P, x_L=[0, 0, 1.0], p=[0.3, 0.0, -math.sqrt(0.91)])
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.0)
    a = CameraSensor(P, cal, rng=np.random.default_rng(5))
    pix = [a.capture_geometry(0.0, s.x_Q, s.R, s.x_L).pixel for _ in range(5)]
    rng = np.random.default_rng(5)
    from slungenv.sensors.measurement import tag_center_world, view_tag

    view = view_tag(P, cal, s.x_Q, s.R, *tag_center_world(P, s.x_L))
    expected = [view.pixel + cal.pixel_sigma * rng.standard_normal(2) for _ in range(5)]
    assert np.allclose(pix, expected, atol=1e-12)


# ------------------------------------------------------------------------------ vehicle filter
def test_vehicle_filter_covariance_solves_the_riccati_equation_and_is_consistent():
    """IMU-rate prediction and pose-rate updates of a double integrator driven by white
    acceleration: the steady-state covariance is the discrete Riccati solution, and the error
    of the filter on a simulated truth matches it (NEES of [x, v] per axis ~ chi2(2))."""
    q, sx, sv = 4e-4, 1e-3, 1e-2
    noise = VehicleFilterNoise(accel_psd=q, position_sigma=sx, velocity_sigma=sv)
    h, per = 0.002, 5  # IMU 500 Hz, pose every 5th sample (100 Hz)
    H = h * per
    F = np.array([[1.0, H], [0.0, 1.0]])
    Qd = q * np.array([[H**3 / 3, H**2 / 2], [H**2 / 2, H]])
    Rm = np.diag([sx**2, sv**2])
    prior = solve_discrete_are(F.T, np.eye(2), Qd, Rm)  # a-priori steady state
    post = prior - prior @ np.linalg.solve(prior + Rm, prior)
    rng = np.random.default_rng(0)
    vf = VehicleFilter(noise)
    x, v = np.zeros(3), np.zeros(3)
    L = np.linalg.cholesky(q * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]]))
    nees = []
    for k in range(6001):  # ends with an update: P is then the a-posteriori one
        t = k * h
        if k:
            w = L @ rng.standard_normal((2, 3))  # exact discretisation of white acceleration
            x, v = x + h * v + w[0], v + w[1]
            vf.predict(t, np.zeros(3))
        if k % per == 0:
            vf.update(t, x + sx * rng.standard_normal(3), v + sv * rng.standard_normal(3))
            if k > 500:
                e = np.stack([x - vf.x, v - vf.v])  # (2, 3)
                nees.extend(np.einsum("ia,ij,ja->a", e, np.linalg.inv(vf.P), e))
    assert np.allclose(vf.P, post, rtol=1e-6)
    n = len(nees)
    lo, hi = chi2.ppf([0.0005, 0.9995], 2 * n) / n
    # Consecutive samples are correlated: allow a factor on the band's half width.
    mid = 2.0
    assert mid - 3 * (mid - lo) < np.mean(nees) < mid + 3 * (hi - mid)


def test_vehicle_filter_follows_a_constant_acceleration_exactly():
    vf = VehicleFilter(VehicleFilterNoise(accel_psd=1e-6, position_sigma=1e-3))
    a = np.array([0.5, -1.0, 2.0])
    vf.update(0.0, np.zeros(3), np.zeros(3))
    for k in range(1, 101):
        vf.predict(k * 0.01, a)
    assert np.allclose(vf.x, 0.5 * a * 1.0**2, atol=1e-12) and np.allclose(vf.v, a, atol=1e-12)
    with pytest.raises(ValueError, match="precedes"):
        vf.predict(0.5, a)
    with pytest.raises(ValueError, match="predict to it first"):
        vf.update(2.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="accel_psd"):
        VehicleFilterNoise(accel_psd=0.0, position_sigma=1e-3)


def _vehicle_predict_ref(x, v, P, a, h, q):
    """NumPy reference of the vehicle filter's prediction (the former Python implementation)."""
    F = np.array([[1.0, h], [0.0, 1.0]])
    Q = q * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
    return x + h * v + 0.5 * h * h * a, v + h * a, F @ P @ F.T + Q


def _vehicle_update_ref(x, v, P, zx, zv, sx, sv):
    """NumPy reference of the vehicle filter's update (the former Python implementation)."""
    if sv is None:
        k = P[:, 0] / (P[0, 0] + sx**2)
        y = zx - x
        x, v, P = x + k[0] * y, v + k[1] * y, P - np.outer(k, P[0, :])
    else:
        D = np.diag([sx**2, sv**2])
        K = np.linalg.solve(P + D, P).T
        dx = K @ np.stack([zx - x, zv - v])
        IK = np.eye(2) - K
        x, v, P = x + dx[0], v + dx[1], IK @ P @ IK.T + K @ D @ K.T
    return x, v, 0.5 * (P + P.T)


@pytest.mark.parametrize("sv", [None, 1e-2, 3.0])
def test_vehicle_kernels_match_a_numpy_reference(sv):
    from slungenv.estimation.kernels import vehicle_predict_state, vehicle_update_state

    def state(t, x, v, P):
        return np.concatenate([[t], x, v, P.reshape(4)])

    def parts(s):
        return s[1:4], s[4:7], s[7:11].reshape(2, 2)

    rng = np.random.default_rng(7)
    for _ in range(200):
        x, v, a, zx, zv = (rng.standard_normal(3) for _ in range(5))
        L = rng.standard_normal((2, 2)) * 10.0 ** rng.uniform(-4, 0)
        P = L @ L.T + 1e-9 * np.eye(2)
        h, q, sx = 10.0 ** rng.uniform(-4, -1), 10.0 ** rng.uniform(-8, 0), 1e-3
        s = state(1.0, x, v, P)
        assert vehicle_predict_state(s, 1.0 + h, a, q) == 0
        for g, r in zip(parts(s), _vehicle_predict_ref(x, v, P, a, h, q), strict=True):
            assert np.allclose(g, r, rtol=1e-12, atol=0.0)
        vv = -1.0 if sv is None else sv**2
        s = state(1.0, x, v, P)
        assert vehicle_update_state(s, 1.0, zx, zv, sx**2, vv, 1.0) == 0
        for g, r in zip(parts(s), _vehicle_update_ref(x, v, P, zx, zv, sx, sv), strict=True):
            scale = np.max(np.abs(r))
            assert np.allclose(g, r, rtol=1e-12, atol=1e-12 * scale)


# ------------------------------------------------------------------ the sensing loop's kernels
def _imu_step_ref(R, gyro, gyro_prev, h, acc, r, g, acc_prev):
    """NumPy reference of one IMU sample of the loop (its former Python implementation)."""
    from slungenv.geometry import E3, hat

    w = gyro if gyro_prev is None else 0.5 * (gyro + gyro_prev)
    if h > 0:
        v = w * h
        th, K = np.linalg.norm(v), hat(v)
        E = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K
        R = R @ E
    f = acc - np.cross(gyro, np.cross(gyro, r)) if r.any() else acc
    a = R @ f - g * E3
    return R, a, a if acc_prev is None else 0.5 * (a + acc_prev)


@pytest.mark.parametrize("imu_pos", [(0.0, 0.0, 0.0), (0.03, -0.02, 0.05)])
def test_imu_kernel_matches_a_numpy_reference(imu_pos):
    from slungenv.estimation.loop import _imu_kernel
    from slungenv.geometry import expm_so3

    rng = np.random.default_rng(3)
    r = np.array(imu_pos)
    z = np.zeros(3)
    for _ in range(300):
        R = expm_so3(rng.standard_normal(3))
        gyro, gp, acc, ap = (rng.standard_normal(3) * s for s in (3.0, 3.0, 10.0, 10.0))
        h = rng.choice([0.0, -1e-3, 10.0 ** rng.uniform(-4, -1)])
        reading = np.concatenate([gyro, acc])
        for use_gp in (False, True):
            for use_ap in (False, True):
                got = np.empty((3, 3)), np.empty(3), np.empty(3)
                _imu_kernel(
                    R, reading, gp if use_gp else z, use_gp, h, r, bool(r.any()), P.g,
                    ap if use_ap else z, use_ap, *got,
                )  # fmt: skip
                ref = _imu_step_ref(
                    R, gyro, gp if use_gp else None, h, acc, r, P.g, ap if use_ap else None
                )
                for a, b in zip(got, ref, strict=True):
                    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
                # In place, as the loop calls it (R_out is R, a_out is acc_prev): the same bits.
                R2, ap2 = R.copy(), (ap if use_ap else z).copy()
                u2 = np.empty(3)
                _imu_kernel(
                    R2, reading, gp if use_gp else z, use_gp, h, r, bool(r.any()), P.g,
                    ap2, use_ap, R2, ap2, u2,
                )  # fmt: skip
                for a, b in zip((R2, ap2, u2), got, strict=True):
                    assert np.array_equal(a, b)


def test_sense_gate_keeps_every_sensor_schedule():
    """sense() skips the steps where no sensor is due; the samples it takes are exactly those of
    asking the three sensors at every physics step (odd rates and a camera offset, so the
    schedules do not line up), and each at the first step at or after its sample time."""
    from slungenv.sensors.imu import Imu, ImuNoise
    from slungenv.sensors.pose import PoseNoise, PoseSensor
    from slungenv.sim import Simulator

    imu_n, pose_n = ImuNoise(rate_hz=333.0), PoseNoise(rate_hz=70.0)
    calib = replace(DEFAULT_CALIBRATION, rate_hz=29.0, exposure_offset_s=0.0123)
    task = make_task("hover", cable_angle_deg=20.0)
    sim = Simulator(task.params)
    sim.reset(task.start)
    src = EstimatorSource(imu_noise=imu_n, pose_noise=pose_n, calibration=calib)
    src.reset(sim, task, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    imu, pose = Imu(imu_n, rng=rng), PoseSensor(pose_n, rng=rng)
    cam = CameraSensor(task.params, calib, rng=rng)
    for s in (imu, pose, cam):
        s.reset(0.0)
    expected = []
    for _ in range(400):
        sim.step_motors(np.full(4, P.hover_thrust / 4))
        src.sense(sim)
        t = round(sim.time, 9)
        expected += [(t, "imu")] if imu.due(t) else []
        expected += [(t, "pose")] if pose.due(t) else []
        cam.exposure_due(t)
    assert src.pending_samples == expected
    assert src.cam.stats.exposures == cam.stats.exposures == 12
    # Independent of the sensors' own bookkeeping: the first 1 ms step at or after j / rate (the
    # first step is at 1 ms: sense() follows a step).
    for kind, rate in (("imu", 333.0), ("pose", 70.0)):
        times = [t for t, k in expected if k == kind]
        ref = [max(1, math.ceil(j / rate * 1000 - 1e-6)) / 1000 for j in range(len(times))]
        assert len(times) == math.floor(0.4 * rate) + 1
        assert times == pytest.approx(ref, abs=1e-12)
    sim.close()


def _reference_loop(
    sim, task, rng, n_ticks, thrusts, substeps=10, vehicle_filter=True, identifier=None,
    prior=None,
):  # fmt: skip
    """The sensing loop of the module docstring written with the public per-sample APIs
    (Imu.measure, PoseSensor.measure, CameraSensor.arrived at every IMU sample,
    VehicleFilter.predict/update, PayloadEstimator.step with its estimate at every step) and
    fresh arrays everywhere; default settings (attitude gain 1, vehicle filter, IMU at the centre
    of mass). Returns the samples and the estimate of every tick."""
    from slungenv.estimation.estimator import PayloadEstimator
    from slungenv.estimation.loop import FLIGHT_EKF_NOISE, _imu_kernel
    from slungenv.sensors.imu import Imu, ImuNoise
    from slungenv.sensors.pose import PoseNoise, PoseSensor

    params = task.params
    cam_rng, imu_rng, pose_rng = rng.spawn(3)
    cam = CameraSensor(params, DEFAULT_CALIBRATION, rng=cam_rng)
    imu, pose = Imu(ImuNoise(), rng=imu_rng), PoseSensor(PoseNoise(), rng=pose_rng)
    for s in (cam, imu, pose):
        s.reset(0.0)
    noise = FLIGHT_EKF_NOISE.replace(attitude_sigma=PoseNoise().attitude_sigma)
    est = PayloadEstimator(params, DEFAULT_CALIBRATION, noise)
    est.prior = prior
    if identifier is not None:  # as EstimatorSource.reset attaches one
        identifier.reset()
        est.identifier = identifier
        est.set_cable_length(identifier.l)
    vf = VehicleFilter(VehicleFilterNoise.from_sensors(ImuNoise(), PoseNoise(), g=params.g))
    z = np.zeros(3)
    R = gyro = acc_w = pm = None
    t_att = 0.0
    samples, estimates = [], []
    for k in range(1, n_ticks + 1):
        f_cmd = params.hover_thrust if k == 1 else float(np.sum(thrusts))
        group_times = []
        for _ in range(substeps):
            sim.step_motors(thrusts)
            t = round(sim.time, 9)
            imu_due, pose_due, cam_due = imu.due(t), pose.due(t), cam.exposure_due(t)
            s_imu = imu.measure(t, *sim.imu()) if imu_due else None
            s_pose = None
            if pose_due or cam_due:
                st = sim.state
                s_pose = pose.measure(t, st.x_Q, st.v_Q, st.R) if pose_due else None
                if cam_due:
                    cam.capture_geometry(t, st.x_Q, st.R, st.x_L)
            if s_imu is None and s_pose is None:
                continue
            samples.append((t, s_imu, s_pose))
            group_times.append(t)
            if s_imu is not None:
                if R is not None:
                    Rn, a, u = np.empty((3, 3)), np.empty(3), np.empty(3)
                    _imu_kernel(
                        R, np.concatenate([s_imu.gyro, s_imu.accel]),
                        z if gyro is None else gyro, gyro is not None, t - t_att, z, False,
                        params.g, z if acc_w is None else acc_w, acc_w is not None, Rn, a, u,
                    )  # fmt: skip
                    R, acc_w, t_att = Rn, a, max(t_att, t)
                    vf.predict(t, u)
                gyro = s_imu.gyro.copy()
            if s_pose is not None:
                if acc_w is not None:
                    vf.predict(t, acc_w)
                pm, R, t_att = s_pose, s_pose.R.copy(), t
                if vehicle_filter:
                    vf.update(t, pm.x_Q, pm.v_Q)
                if acc_w is None and gyro is not None and s_imu is not None:
                    a = np.empty(3)
                    _imu_kernel(
                        R, np.concatenate([s_imu.gyro, s_imu.accel]), z, False, 0.0, z, False,
                        params.g, z, False, np.empty((3, 3)), a, np.empty(3),
                    )  # fmt: skip
                    acc_w = a
            if s_imu is not None and R is not None:
                x_Q, v_Q = (vf.x, vf.v) if vf.initialized else (pm.x_Q, pm.v_Q)
                s_w = None
                if identifier is not None and acc_w is not None:
                    s_w = acc_w.copy()  # the specific force: the acceleration plus g e3
                    s_w[2] += params.g
                e = est.step(
                    t, f_cmd, R, gyro, x_Q.copy(), v_Q.copy(), cam.arrived(t), specific_force=s_w
                )
        assert group_times and group_times[-1] == pytest.approx(k * substeps / 1000, abs=1e-9)
        estimates.append(e)
    return samples, estimates


@pytest.mark.parametrize(
    ("substeps", "vehicle_filter", "identify", "with_prior"),
    [
        (10, True, False, False),
        (50, True, False, False),
        (10, False, False, False),
        (10, True, True, False),
        (10, True, True, True),
    ],
    ids=str,
)
def test_the_loop_replays_the_public_per_sample_api_bitwise(
    substeps, vehicle_filter, identify, with_prior
):
    """The loop's fast path (true readings buffered one row per physics step, their noise,
    filters and EKF predictions replayed in one compiled call, arrived() only once a detection
    can have arrived) gives the same sample schedule and estimates, bit for bit, as the public
    per-sample APIs on a seeded flight with camera detections (and their fusion) in it; at
    100 Hz and at 20 Hz control (30 rows a tick: the buffer grows), with the raw pose instead
    of the vehicle filter, and with an identifier (its IMU mass samples inside the replay
    against PayloadEstimator.step's specific_force; its length samples, estimates and counts
    at every tick) on a vehicle whose payload is not the nominal one, and with an estimator
    prior (the filter starts from it at the first step: the replay stops at every step while
    it waits)."""
    from slungenv.estimation.identification import PayloadIdentifier

    task = make_task("hover", cable_angle_deg=20.0)
    plant = task.params.replace(m_L=1.4 * task.params.m_L) if identify else task.params
    thrusts = np.full(4, plant.hover_thrust / 4)
    n_ticks = (600 if identify else 300) // substeps
    from slungenv.sim import Simulator

    sim = Simulator(plant)
    sim.reset(task.start)
    ref_idf = PayloadIdentifier(task.params) if identify else None
    prior = None
    if with_prior:  # hanging at rest, cable rate unknown to 0.5 rad/s
        prior = (np.array([0.0, 0.0, -1.0]), np.zeros(3), np.diag([0.05] * 3 + [0.25] * 3))
    ref_samples, ref_est = _reference_loop(
        sim, task, np.random.default_rng(7), n_ticks, thrusts, substeps, vehicle_filter, ref_idf,
        prior,
    )  # fmt: skip
    sim.reset(task.start)
    src = EstimatorSource(vehicle_filter=vehicle_filter)
    if identify:
        src.identifier = PayloadIdentifier(task.params)
    src.reset(sim, task, np.random.default_rng(7))
    src.estimator.prior = prior
    got_samples, last = [], None
    for k in range(1, n_ticks + 1):
        for _ in range(substeps):
            sim.step_motors(thrusts)
            src.sense(sim)
        got_samples += src.pending_samples  # the true readings: the replay adds the noise
        src(sim, sim.state, last, k * substeps / 1000)
        last = type("Cmd", (), {"thrusts": thrusts})()
        e, r = src.estimate, ref_est[k - 1]
        for name in ("p", "p_dot", "P", "x_L", "v_L", "x_Q", "v_Q", "R", "Omega"):
            assert np.array_equal(getattr(e, name), getattr(r, name)), (k, name)
        assert (e.t, e.initialized, e.last_update) == (r.t, r.initialized, r.last_update)
    assert src.estimator.stats.accepted >= 5  # detections were fused
    if with_prior:  # started from it at the first step, before any detection
        assert ref_est[0].initialized and ref_est[0].last_update is None
    if identify:
        idf = src.identifier
        assert (idf.m_L, idf.l, idf.m_L_var, idf.l_var) == (
            ref_idf.m_L, ref_idf.l, ref_idf.m_L_var, ref_idf.l_var,
        )  # fmt: skip
        assert idf.samples == ref_idf.samples
        assert idf.samples["mass"] > 100 and idf.m_L != task.params.m_L  # it identified
    expected = []
    for t, s_imu, s_pose in ref_samples:
        expected += [(t, "imu")] if s_imu is not None else []
        expected += [(t, "pose")] if s_pose is not None else []
    assert got_samples == expected
    sim.close()


def test_control_periods_are_stepped_as_recorded_periods_on_the_geometric_path(monkeypatch):
    """With the geometric camera the world steps each control period as one recorded call (no
    per-step hook); the image path (renders at its exposure steps) and a source without the
    per-step hook keep the per-step hook. The fixtures check that both give the same numbers."""
    from slungenv.sim import Simulator

    calls = {"rollout": 0}
    real = Simulator.period_call  # what World.hold prepares a period with (step_period's too)

    def counting(self, nsteps, thrusts=None, **kw):
        calls["rollout"] += bool(kw.get("record"))
        return real(self, nsteps, thrusts, **kw)

    monkeypatch.setattr(Simulator, "period_call", counting)
    task = replace(make_task("hover", cable_angle_deg=20.0), duration=0.2)
    fly(task, state_source="ekf", progress=False)
    assert calls["rollout"] == 20
    assert EstimatorSource("image").sense_recorded is None
    no_hook = EstimatorSource()
    no_hook.sense = None
    assert no_hook.sense_recorded is None
    calls["rollout"] = 0
    fly(task, state_source=no_hook, progress=False)
    assert calls["rollout"] == 0

    class Counting(EstimatorSource):  # an overridden hook must see every physics step
        steps = 0

        def sense(self, sim):
            Counting.steps += 1
            super().sense(sim)

    src = Counting()
    assert src.sense_recorded is None
    fly(task, state_source=src, progress=False)
    assert calls["rollout"] == 0 and Counting.steps == 200


def test_a_tick_back_in_time_is_refused_naming_the_times():
    """A tick earlier than the last one (a caller's bug) raises the filters' ValueError with
    both times, not an opaque code from the compiled replay."""
    from slungenv.sim import Simulator

    task = make_task("hover", cable_angle_deg=20.0)
    sim = Simulator(task.params)
    sim.reset(task.start)
    src = EstimatorSource()
    src.reset(sim, task, np.random.default_rng(0))
    thrusts = np.full(4, P.hover_thrust / 4)
    for k in range(1, 6):
        for _ in range(10):
            sim.step_motors(thrusts)
            src.sense(sim)
        src(sim, sim.state, None, k / 100)
    for _ in range(10):  # the samples of the next period, then a tick stamped before them
        sim.step_motors(thrusts)
        src.sense(sim)
    with pytest.raises(ValueError, match=r"time 0\.03 precedes the filter time 0\.05"):
        src(sim, sim.state, None, 0.03)
    sim.reset(task.start)
    src = EstimatorSource(vehicle_filter=False)  # no vehicle filter: the EKF's own message
    src.reset(sim, task, np.random.default_rng(0))
    src(sim, sim.state, None, 0.0)
    for _ in range(10):
        sim.step_motors(thrusts)
        src.sense(sim)
    src(sim, sim.state, None, 0.01)
    for _ in range(10):
        sim.step_motors(thrusts)
        src.sense(sim)
    with pytest.raises(ValueError, match=r"time 0\.005 precedes the last sample 0\.01"):
        src(sim, sim.state, None, 0.005)
    sim.close()
