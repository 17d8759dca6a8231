"""IMU, pose sensor and the camera measurement pipeline (scheduling, noise, dropouts, latency)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy_order import assert_same, recording_order
from scipy.stats import chi2

from slungenv.dynamics import rk4_step
from slungenv.geometry import logm_so3, rot_x, rot_y, rot_z
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.sensors.camera import DEFAULT_CALIBRATION, CameraCalibration
from slungenv.sensors.imu import Imu, ImuNoise, imu_truth
from slungenv.sensors.measurement import (
    CameraMeasurement,
    CameraSensor,
    frame_occludes,
    tag_center_world,
    view_tag,
)
from slungenv.sensors.pose import PoseNoise, PoseSensor, yaw_of
from slungenv.state import SlungState

P = DEFAULT_PARAMS


# ------------------------------------------------------------------------------------ IMU
def test_imu_white_noise_matches_density() -> None:
    noise = ImuNoise(gyro_bias_random_walk=0.0, accel_bias_random_walk=0.0)
    imu = Imu(noise, rng=np.random.default_rng(0))
    n = 4000
    g = np.array([imu.measure(k * noise.dt, np.zeros(3), np.zeros(3)).gyro for k in range(n)])
    imu.reset()
    a = np.array([imu.measure(k * noise.dt, np.zeros(3), np.zeros(3)).accel for k in range(n)])
    # Sample variance of 3n normal draws: chi-square bounds (99.9 %).
    for x, sigma in (
        (g, noise.gyro_noise_density * math.sqrt(noise.rate_hz)),
        (a, noise.accel_noise_density * math.sqrt(noise.rate_hz)),
    ):
        dof = x.size
        lo, hi = chi2.ppf([0.0005, 0.9995], dof) / dof
        assert lo < np.mean(x**2) / sigma**2 < hi


def test_imu_bias_random_walk_variance_grows_linearly() -> None:
    noise = ImuNoise(rate_hz=100.0, gyro_bias_random_walk=1e-3, accel_bias_random_walk=1e-2)
    rng = np.random.default_rng(1)
    m, steps = 60, 100  # independent IMUs, 1 s each
    gb, ab = [], []
    for _ in range(m):
        imu = Imu(noise, rng=rng)
        for k in range(steps):
            imu.measure(k * noise.dt, np.zeros(3), np.zeros(3))
        gb.append(imu.gyro_bias)
        ab.append(imu.accel_bias)
    T = steps * noise.dt
    dof = 3 * m
    lo, hi = chi2.ppf([0.0005, 0.9995], dof) / dof
    assert lo < np.mean(np.square(gb)) / (noise.gyro_bias_random_walk**2 * T) < hi
    assert lo < np.mean(np.square(ab)) / (noise.accel_bias_random_walk**2 * T) < hi


def test_imu_truth_at_rest_and_against_finite_differences() -> None:
    s = SlungState.from_payload(P, x_L=[0, 0, 1.0])
    gyro, acc = imu_truth(P, s, P.hover_thrust, np.zeros(3))
    assert np.allclose(gyro, 0) and np.allclose(acc, [0, 0, P.g], atol=1e-12)
    # A moving, rotating vehicle with the IMU off the centre of mass: the accelerometer equals
    # R^T (second difference of the IMU site position + g e3).
    params = P.replace(imu_pos=(0.05, -0.03, 0.02))
    s = SlungState.from_payload(
        params,
        x_L=[0, 0, 1.0],
        p=[0.3, 0.0, -math.sqrt(1 - 0.09)],
        p_dot=[0.0, 0.4, 0.0],
        R=rot_x(0.2) @ rot_z(0.5),
        Omega=[0.5, -0.3, 1.0],
    )
    f, M = 7.0, np.array([0.002, -0.001, 0.0005])
    h = 1e-3
    r = np.asarray(params.imu_pos)
    s_plus = rk4_step(params, s, f, M, h)
    s_minus = rk4_step(params, s, f, M, -h)
    site = [x.x_Q + x.R @ r for x in (s_minus, s, s_plus)]
    a_fd = (site[2] - 2 * site[1] + site[0]) / h**2
    _, acc = imu_truth(params, s, f, M)
    assert np.allclose(acc, s.R.T @ (a_fd + params.g * np.array([0, 0, 1])), atol=1e-5)


def test_imu_schedule_and_validation() -> None:
    imu = Imu(ImuNoise(rate_hz=500.0), rng=np.random.default_rng(2))
    ticks = [k * 1e-3 for k in range(1000)]
    assert sum(imu.due(t) for t in ticks) == 500
    for bad in (
        {"rate_hz": 0.0},
        {"gyro_noise_density": -1.0},
        {"accel_bias_init": float("nan")},
        {"accel_noise_density": True},
    ):
        with pytest.raises(ValueError):
            ImuNoise(**bad)
    with pytest.raises(TypeError):
        Imu(rng=np.random.default_rng(0), noise="loud")  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        Imu(ImuNoise(), rng=0)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------- pose
def test_pose_noise_statistics_and_yaw() -> None:
    noise = PoseNoise()
    sensor = PoseSensor(noise, rng=np.random.default_rng(3))
    R = rot_z(0.8) @ rot_y(0.2)
    n = 2000
    ms = [sensor.measure(0.0, np.zeros(3), np.zeros(3), R) for _ in range(n)]
    ang2 = np.array([np.sum(logm_so3(R.T @ m.R) ** 2) for m in ms])  # sum of 3 squared normals
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n) / (3 * n)
    assert lo < ang2.mean() / (3 * noise.attitude_sigma**2) < hi
    pos2 = np.array([np.sum(m.x_Q**2) for m in ms])
    assert lo < pos2.mean() / (3 * noise.position_sigma**2) < hi
    assert all(abs(m.yaw - yaw_of(m.R)) < 1e-15 for m in ms)
    assert yaw_of(R) == pytest.approx(0.8)
    for bad in ({"rate_hz": -1.0}, {"attitude_sigma": 1.0}, {"velocity_sigma": float("inf")}):
        with pytest.raises(ValueError):
            PoseNoise(**bad)


# --------------------------------------------------------------------------------- camera
def _hover(p: np.ndarray | None = None, R: np.ndarray | None = None) -> SlungState:
    return SlungState.from_payload(
        P, x_L=[0, 0, 1.0], p=[0, 0, -1.0] if p is None else p, R=np.eye(3) if R is None else R
    )


def test_camera_schedule_latency_and_arrival() -> None:
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.0, exposure_offset_s=0.004)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(4))
    s = _hover()
    exposures, arrivals = [], []
    for k in range(1001):  # 1 s at 1 kHz
        t = k * 1e-3
        if cam.exposure_due(t):
            m = cam.capture_geometry(t, s.x_Q, s.R, s.x_L)
            assert m is not None
            exposures.append(t)
        for m in cam.arrived(t):
            assert m.t_arrival <= t + 1e-9 and t - m.t_arrival < 1e-3 + 1e-9
            assert m.t_arrival == pytest.approx(m.t_exposure + cal.latency_s)
            arrivals.append(m.t_exposure)
    assert len(exposures) == 30
    expected = 0.004 + np.arange(30) / 30.0
    assert np.all(np.array(exposures) - expected >= -1e-9)
    assert np.all(np.array(exposures) - expected < 1e-3)
    assert arrivals == exposures[: len(arrivals)] and cam.pending == len(exposures) - len(arrivals)


def test_camera_pixel_noise_and_outlier_rate() -> None:
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.1)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(5))
    s = _hover(p=[0.3, -0.2, -math.sqrt(1 - 0.13)])
    x_tag, n_tag = tag_center_world(P, s.x_L)
    true = view_tag(P, cal, s.x_Q, s.R, x_tag, n_tag).pixel
    n = 3000
    pix = np.array([cam.capture_geometry(0.0, s.x_Q, s.R, s.x_L).pixel for _ in range(n)])
    err = np.linalg.norm(pix - true, axis=1)
    outliers = err > 8 * cal.pixel_sigma
    k = int(outliers.sum())
    # Binomial(n, 0.1) 99.9 % interval (a near-true outlier pixel is possible but rare).
    assert abs(k - 0.1 * n) < 3.3 * math.sqrt(n * 0.1 * 0.9)
    assert cam.stats.outliers >= k
    good = pix[~outliers] - true
    dof = good.size
    lo, hi = chi2.ppf([0.0005, 0.9995], dof) / dof
    assert lo < np.mean(good**2) / cal.pixel_sigma**2 < hi
    assert np.all(cal.in_view(pix))


def test_camera_dropouts() -> None:
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.0)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(6))
    # Payload above the vehicle (cable angle 150 deg): outside the 185 deg field of view.
    s = _hover(p=[math.sin(math.radians(150)), 0.0, -math.cos(math.radians(150))])
    assert cam.capture_geometry(0.0, s.x_Q, s.R, s.x_L) is None
    assert cam.stats.dropped == {"fov": 1}
    # Cable at 75 deg: in the field of view, but the tag (facing up) is seen at 82 deg incidence.
    a = math.radians(75)
    s = _hover(p=[math.sin(a), 0.0, -math.cos(a)])
    x_tag, n_tag = tag_center_world(P, s.x_L)
    assert view_tag(P, cal, s.x_Q, s.R, x_tag, n_tag).reason == "incidence"
    assert view_tag(P, cal.replace(max_incidence_deg=85.0), s.x_Q, s.R, x_tag, n_tag).visible
    # A tilted payload whose tag faces away from the camera.
    assert (
        view_tag(P, cal, *_hover_pose(), *tag_center_world(P, [0, 0, 1.0], rot_x(math.pi))).reason
        == "facing_away"
    )
    # A narrow pinhole (half-FOV 25.9 deg horizontally, 31.2 deg to the corners): at 27 deg along
    # the image rows (cable at 24 deg) the tag is inside the field of view but off the sensor.
    pin = CameraCalibration.pinhole(320, 240, 40.0)
    a = math.radians(24)
    s = _hover(p=[math.sin(a), 0.0, -math.cos(a)])
    x_tag, n_tag = tag_center_world(P, s.x_L)
    assert view_tag(P, pin, s.x_Q, s.R, x_tag, n_tag).reason == "bounds"


def _hover_pose() -> tuple[np.ndarray, np.ndarray]:
    s = _hover()
    return s.x_Q, s.R


def test_frame_occlusion() -> None:
    # Camera above the frame looking down through it: occluded.
    params = SystemParams(camera_pos=(0.0, 0.0, 0.06))
    s = SlungState.from_payload(params, x_L=[0, 0, 1.0])
    x_tag, n_tag = tag_center_world(params, s.x_L)
    assert view_tag(params, DEFAULT_CALIBRATION, s.x_Q, s.R, x_tag, n_tag).reason == "occluded"
    # The default camera below the frame sees the payload.
    s = _hover()
    x_tag, n_tag = tag_center_world(P, s.x_L)
    assert view_tag(P, DEFAULT_CALIBRATION, s.x_Q, s.R, x_tag, n_tag).visible
    # Segment tests: camera inside the box sees out of the bottom face only.
    assert not frame_occludes(P, [0, 0, 0], [0.1, 0.0, -0.6])
    assert frame_occludes(P, [0, 0, 0], [1.0, 0.0, -0.05])  # leaves through a side
    assert frame_occludes(P, [0.5, 0, 0], [-0.5, 0.0, 0.0])  # crosses the whole frame
    assert not frame_occludes(P, [0.5, 0, 0], [0.5, 0.0, -1.0])  # beside it
    assert not frame_occludes(P, [0.0, 0.0, -0.04], [0.3, 0.2, -0.6])


def test_image_path_uses_the_detector() -> None:
    from test_detector import _draw, _u8

    cal = CameraCalibration.pinhole(160, 120, 90.0, outlier_prob=0.0)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(7))
    img = _u8(_draw((120, 160), (70.4, 50.7), np.eye(2), 9.0, 4.5, np.full((120, 160), 140.0)))
    m = cam.capture_image(0.1, img)
    assert (
        m is not None and m.source == "image" and m.t_arrival == pytest.approx(0.1 + cal.latency_s)
    )
    assert np.linalg.norm(m.pixel - [70.4, 50.7]) < 0.1
    assert cam.capture_image(0.2, np.full((120, 160), 140, dtype=np.uint8)) is None
    assert cam.stats.dropped == {"not_detected": 1}


def test_measurement_validation() -> None:
    with pytest.raises(ValueError):
        CameraMeasurement(t_exposure=1.0, t_arrival=0.5, pixel=np.zeros(2), source="geometry")
    with pytest.raises(ValueError):
        CameraMeasurement(t_exposure=0.0, t_arrival=0.0, pixel=np.zeros(3), source="geometry")
    with pytest.raises(ValueError):
        CameraMeasurement(t_exposure=0.0, t_arrival=0.0, pixel=np.zeros(2), source="lidar")
    with pytest.raises(TypeError):
        CameraSensor(P, DEFAULT_CALIBRATION, rng=None)  # type: ignore[arg-type]


# ------------------------------------------------- kernels against the numpy they replaced
def _reference_imu(noise: ImuNoise, rng: np.random.Generator, n: int, truth: np.ndarray):
    """The numpy IMU the kernel replaced: four draws of 3 per sample."""
    gb = noise.gyro_bias_init * rng.standard_normal(3)
    ab = noise.accel_bias_init * rng.standard_normal(3)
    sq = math.sqrt(noise.dt)
    out = []
    for k in range(n):
        g = truth[k, :3] + gb + noise.gyro_sigma * rng.standard_normal(3)
        a = truth[k, 3:] + ab + noise.accel_sigma * rng.standard_normal(3)
        gb = gb + noise.gyro_bias_random_walk * sq * rng.standard_normal(3)
        ab = ab + noise.accel_bias_random_walk * sq * rng.standard_normal(3)
        out.append((g, a, gb, ab))
    return out


def test_imu_equals_the_numpy_reference_bitwise() -> None:
    noise = ImuNoise(rate_hz=333.0, gyro_bias_init=0.01, accel_bias_init=0.05)
    truth = np.random.default_rng(20).standard_normal((400, 6)) * [1, 1, 1, 10, 10, 10]
    ref = _reference_imu(noise, np.random.default_rng(21), len(truth), truth)
    rng = np.random.default_rng(21)
    imu = Imu(noise, rng=rng)
    for k, (g, a, gb, ab) in enumerate(ref):
        s = imu.measure(k * noise.dt, truth[k, :3], list(truth[k, 3:]))  # a list is accepted
        assert np.array_equal(s.gyro, g) and np.array_equal(s.accel, a)
        assert np.array_equal(imu.gyro_bias, gb) and np.array_equal(imu.accel_bias, ab)
    # Same stream position afterwards: exactly the reference's draws were taken.
    ref_rng = np.random.default_rng(21)
    _reference_imu(noise, ref_rng, len(truth), truth)
    assert rng.bit_generator.state == ref_rng.bit_generator.state
    # Samples do not alias each other or the internal state.
    s1 = imu.measure(0.0, np.zeros(3), np.zeros(3))
    g1 = s1.gyro.copy()
    imu.measure(0.0, np.zeros(3), np.zeros(3))
    assert np.array_equal(s1.gyro, g1)
    with pytest.raises(ValueError, match="gyro_true"):
        imu.measure(0.0, np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError):
        imu.measure(0.0, np.zeros(3), np.zeros(4))


def test_pose_equals_the_numpy_reference_bitwise() -> None:
    from slungenv.geometry import expm_so3

    noise = PoseNoise(position_sigma=0.01, velocity_sigma=0.1, attitude_sigma=0.05)
    rng_in = np.random.default_rng(30)
    ref_rng, rng = np.random.default_rng(31), np.random.default_rng(31)
    sensor = PoseSensor(noise, rng=rng)
    for k in range(300):
        x, v = rng_in.standard_normal(3), rng_in.standard_normal(3)
        R = expm_so3(rng_in.standard_normal(3))
        ref_x = x + noise.position_sigma * ref_rng.standard_normal(3)
        ref_v = v + noise.velocity_sigma * ref_rng.standard_normal(3)
        ref_R = R @ expm_so3(noise.attitude_sigma * ref_rng.standard_normal(3))
        m = sensor.measure(k * 5e-3, x, v, R)
        assert np.array_equal(m.x_Q, ref_x) and np.array_equal(m.v_Q, ref_v)
        assert np.array_equal(m.R, ref_R) and m.yaw == yaw_of(ref_R)
    assert rng.bit_generator.state == ref_rng.bit_generator.state
    with pytest.raises(ValueError, match="R"):
        sensor.measure(0.0, np.zeros(3), np.zeros(3), np.eye(2))
    with pytest.raises(ValueError, match="x_Q"):
        sensor.measure(0.0, np.zeros(4), np.zeros(3), np.eye(3))


def _reference_frame_occludes(params: SystemParams, start_B, end_B) -> bool:
    """The numpy slab test the scalar version replaced."""
    half = np.array([params.frame_radius, params.frame_radius, params.frame_height])
    a = np.asarray(start_B, dtype=float)
    d = np.asarray(end_B, dtype=float) - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - a) / d
        t2 = (half - a) / d
    t_lo = np.where(d != 0, np.minimum(t1, t2), -np.inf)
    t_hi = np.where(d != 0, np.maximum(t1, t2), np.inf)
    if np.any((d == 0) & (np.abs(a) > half)):
        return False
    enter, leave = float(t_lo.max()), float(t_hi.min())
    if enter > leave or leave <= 0.0 or enter >= 1.0:
        return False
    if enter < 0.0:
        axis = int(np.argmin(t_hi))
        return not (axis == 2 and d[2] < 0) and leave < 1.0
    return True


def test_frame_occludes_equals_the_numpy_reference() -> None:
    rng = np.random.default_rng(40)
    seen = set()
    for k in range(4000):
        a = rng.uniform(-0.2, 0.2, 3)
        b = rng.uniform(-1.0, 1.0, 3)
        if k % 5 == 0:  # segments parallel to a face
            i = rng.integers(3)
            b[i] = a[i]
        if k % 11 == 0:
            b = a.copy()
        got = frame_occludes(P, a, b)
        assert got == _reference_frame_occludes(P, a, b)
        seen.add(got)
    assert seen == {True, False}


def test_camera_arrivals_out_of_order() -> None:
    """Measurements arrive by their own arrival time, whatever the order they were taken in."""
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.0)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(8))
    s = _hover()
    for t in (0.5, 0.1, 0.3):
        assert cam.capture_geometry(t, s.x_Q, s.R, s.x_L) is not None
    assert cam.arrived(0.1) == []
    assert [m.t_exposure for m in cam.arrived(0.1 + cal.latency_s)] == [0.1]
    assert [m.t_exposure for m in cam.arrived(0.6)] == [0.5, 0.3]  # oldest first
    assert cam.pending == 0 and cam.arrived(10.0) == []
    cam.capture_geometry(1.0, s.x_Q, s.R, s.x_L)
    cam.reset(2.0)
    assert cam.pending == 0 and cam.arrived(5.0) == []


def test_bare_readings_are_the_measurements_bitwise():
    """Imu.reading / PoseSensor.reading (the sensing loop's samples) are the numbers of
    Imu.measure / PoseSensor.measure on the same streams, and leave the streams in step."""
    noise = ImuNoise(gyro_bias_init=1e-3, accel_bias_init=1e-2)
    a, b = Imu(noise, rng=np.random.default_rng(5)), Imu(noise, rng=np.random.default_rng(5))
    pa = PoseSensor(rng=np.random.default_rng(6))
    pb = PoseSensor(rng=np.random.default_rng(6))
    rng = np.random.default_rng(0)
    for k in range(50):
        g, f = rng.standard_normal(3), rng.standard_normal(3) * 10
        s, r = a.measure(k * 2e-3, list(g), f), b.reading(g, f)
        assert np.array_equal(r, np.concatenate([s.gyro, s.accel]))
        R = rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-1, 1))
        x, v = rng.standard_normal(3), rng.standard_normal(3)
        m, (x2, v2, R2) = pa.measure(k * 5e-3, x, v, R), pb.reading(x, v, R)
        assert np.array_equal(m.x_Q, x2) and np.array_equal(m.v_Q, v2) and np.array_equal(m.R, R2)
    assert np.array_equal(a.gyro_bias, b.gyro_bias) and np.array_equal(a.accel_bias, b.accel_bias)
    with pytest.raises(ValueError):
        b.reading(np.zeros(2), np.zeros(3))  # the kernel still checks the lengths
    with pytest.raises(ValueError):
        pb.reading(np.zeros(3), np.zeros(3), np.eye(2))


def test_camera_first_arrival_gates_arrived():
    """first_arrival is the earliest queued arrival (inf when none); arrived() pops nothing
    below it, which lets the loop skip the call."""
    cam = CameraSensor(P, DEFAULT_CALIBRATION, rng=np.random.default_rng(0))
    cam.reset(0.0)
    assert cam.first_arrival == math.inf
    x_Q, R = np.array([0.0, 0.0, 1.0]), np.eye(3)
    m = cam.capture_geometry(0.0, x_Q, R, x_Q - [0.0, 0.0, P.l])
    assert m is not None and cam.first_arrival == m.t_arrival == DEFAULT_CALIBRATION.latency_s
    assert cam.arrived(m.t_arrival - 2e-9) == [] and cam.pending == 1
    assert cam.arrived(m.t_arrival) == [m] and cam.first_arrival == math.inf


def test_sample_schedule_is_the_first_step_at_or_after_each_sample_time():
    """schedule_due (the IMU's and the pose sensor's due(), and the sensing loop's recorder):
    on a 1 ms step grid a 500 Hz / 200 Hz / 30 Hz schedule samples at the first step at or after
    each k / rate; a skipped stretch samples once and moves past it; no side effect when not
    due."""
    import math

    from slungenv.sensors.schedule import schedule_due

    for rate in (500.0, 200.0, 30.0):
        sched = np.array([0.0, 1.0 / rate])
        hits = [k for k in range(1000) if schedule_due(sched, round(k * 1e-3, 9))]
        expected = sorted({math.ceil(j / rate * 1000 - 1e-6) for j in range(int(rate) + 1)})
        assert hits == [h for h in expected if h < 1000]
    sched = np.array([0.0, 0.002])
    assert schedule_due(sched, 0.0) and sched[0] == 0.002
    assert not schedule_due(sched, 0.0015) and sched[0] == 0.002  # not due: unchanged
    assert schedule_due(sched, 0.0101) and sched[0] == pytest.approx(0.012)  # 4 samples skipped


def test_ns_time_is_pythons_round_to_nine_digits_bit_for_bit():
    """ns_time (the sensing loop's nanosecond grid, compiled) against CPython's round(t, 9), the
    independent reference: on accumulated simulator clocks long enough for the drift to reach
    half a nanosecond (ties of the product, at 180 s for 1 ms steps), on random times, on exact
    decimal ties (half to even) and on edge values."""
    from slungenv.sensors.schedule import ns_time

    rng = np.random.default_rng(3)
    samples = [rng.uniform(0.0, 100.0, 20000), rng.uniform(0.0, 1e6, 20000)]
    for dt in (1e-3, 2e-3, 1.0 / 600.0):
        t, clock = 0.0, []
        for _ in range(200000):
            t += dt
            clock.append(t)
        samples.append(np.array(clock))
    k = rng.integers(0, 10**12, 20000)
    samples.append((k + 0.5) / 1e9)
    samples.append(np.array([0.0, 5e-10, 1.5e-9, 2.5e-9, 1e-300, 180.9600000005]))
    samples.append(-np.concatenate([samples[0], samples[-1], [1e-12, 4e-10, 6e-10]]))
    ties = 0
    for xs in samples:
        for v in xs.tolist():
            got, want = ns_time(v), round(v, 9)
            assert got == want and math.copysign(1, got) == math.copysign(1, want), v
            ties += abs((v * 1e9) % 1.0 - 0.5) < 1e-6
    assert ties > 1000  # the tie-breaking is exercised
    assert math.copysign(1.0, ns_time(-0.0)) == -1.0


def _occludes_reference(half, a, b) -> bool:
    """The frame-box slab test in plain Python (the former implementation)."""
    enter, leave, leave_axis = -math.inf, math.inf, 0
    for axis in range(3):
        d = b[axis] - a[axis]
        if d == 0:
            if abs(a[axis]) > half[axis]:
                return False
            continue
        t1, t2 = (-half[axis] - a[axis]) / d, (half[axis] - a[axis]) / d
        enter = max(enter, min(t1, t2))
        hi = max(t1, t2)
        if hi < leave:
            leave, leave_axis = hi, axis
    if enter > leave or leave <= 0.0 or enter >= 1.0:
        return False
    if enter < 0.0:
        return not (leave_axis == 2 and b[2] - a[2] < 0) and leave < 1.0
    return True


def test_frame_occludes_against_a_python_reference() -> None:
    """The compiled slab test equals the plain one on random segments from inside and outside
    the frame box (axis-parallel ones included)."""
    rng = np.random.default_rng(8)
    half = (P.frame_radius, P.frame_radius, P.frame_height)
    hits = 0
    for k in range(4000):
        a = rng.uniform(-0.3, 0.3, 3) * (0.2 if k % 2 else 1.0)
        b = rng.uniform(-1.0, 1.0, 3)
        if k % 7 == 0:
            b[k % 3] = a[k % 3]
        got = frame_occludes(P, a, b)
        assert got == _occludes_reference(half, [float(v) for v in a], [float(v) for v in b])
        hits += got
    assert 200 < hits < 3800


def _view_tag_numpy(params, calib, x_Q, R, x_tag, n_tag):
    """view_tag as numpy formulas (the reference of the compiled kernel): reason, pixel,
    camera-frame centre and normal."""
    from slungenv.sensors.camera import camera_extrinsics
    from slungenv.sensors.measurement import frame_occludes

    c_B, R_BC = camera_extrinsics(params)
    tag_B = R.T @ (x_tag - x_Q)
    X_C = R_BC.T @ (tag_B - c_B)
    normal = R_BC.T @ (R.T @ n_tag)
    pix, ok = calib.project(X_C)
    if not (math.isfinite(pix[0]) and math.isfinite(pix[1])):
        return "fov", pix, X_C, normal
    if not ok:
        return ("bounds" if calib.in_fov(pix) else "fov"), pix, X_C, normal
    to_cam = (x_Q + R @ c_B) - x_tag
    cos_inc = float(np.dot(n_tag, to_cam) / np.linalg.norm(to_cam))
    if cos_inc <= 0:
        return "facing_away", pix, X_C, normal
    if cos_inc < math.cos(math.radians(calib.max_incidence_deg)):
        return "incidence", pix, X_C, normal
    if frame_occludes(params, c_B, tag_B):
        return "occluded", pix, X_C, normal
    return "visible", pix, X_C, normal


@pytest.mark.parametrize("pinhole", [False, True])
def test_view_tag_kernel_equals_the_numpy_formulas(pinhole: bool) -> None:
    """The compiled view_tag against its numpy formulas on random poses: the reasons (each
    one occurs), the pixel, the camera-frame centre and normal, bit for bit where numpy sums
    its products in the kernels' order (:mod:`numpy_order`), else to its RTOL."""
    exact = recording_order()
    rng = np.random.default_rng(8)
    params = SystemParams(camera_pos=(0.02, -0.01, -0.03))
    cal = CameraCalibration.pinhole(320, 240, 70.0) if pinhole else DEFAULT_CALIBRATION
    seen = set()
    for k in range(3000):
        R = rot_z(rng.uniform(-3, 3)) @ rot_y(rng.normal(0, 0.8)) @ rot_x(rng.normal(0, 0.8))
        x_Q = rng.normal(0, 0.3, 3) + [0, 0, 1.5]
        x_tag = x_Q + rng.normal(0, 0.4, 3) + [0, 0, -0.8]
        if k % 10 == 0:  # a camera inside the frame box looking at a tag beside the frame
            x_tag = x_Q + R @ np.array([0.3, 0.0, 0.01])
        n_tag = rot_x(rng.normal(0, 0.6)) @ rot_y(rng.normal(0, 0.6)) @ np.array([0, 0, 1.0])
        if k % 7 == 0:
            n_tag = -n_tag
        v = view_tag(params, cal, x_Q, R, x_tag, n_tag)
        reason, pix, X_C, normal = _view_tag_numpy(params, cal, x_Q, R, x_tag, n_tag)
        seen.add(reason)
        assert v.reason == reason and v.visible == (reason == "visible"), k
        assert_same(v.point, X_C, exact, k)
        assert_same(v.normal, normal, exact, k)
        assert_same(v.pixel, pix, exact, k)  # the same projection kernel
    # the fisheye's image circle lies on the sensor (no "bounds"); the pinhole sees no frame
    assert seen >= {"visible", "fov", "facing_away", "incidence"} | (
        {"bounds"} if pinhole else {"occluded"}
    )
    with pytest.raises(ValueError, match="finite"):
        view_tag(params, cal, x_Q, R, np.array([np.nan, 0.0, 0.0]), n_tag)


def _capture_numpy(cam, t, x_Q, R, x_L):
    """CameraSensor.capture_geometry as numpy formulas and the sensor's Generators (the
    reference of the compiled exposure): ``(kind, pixel, size)`` or ``(drop reason,)``."""
    cal, params = cam.calib, cam.params
    x_tag, n_tag = tag_center_world(params, x_L)
    reason, pix0, X_C, normal = _view_tag_numpy(params, cal, x_Q, R, x_tag, n_tag)
    if reason != "visible":
        return (reason,)
    if cam.forced_dropout(t):
        return ("forced",)
    if cal.dropout_prob > 0 and cam.rng.random() < cal.dropout_prob:
        return ("missed",)
    true = cal.circle_ellipse(X_C, normal, params.tag_radius)
    if cal.outlier_prob > 0 and cam.rng.random() < cal.outlier_prob:
        while True:
            pix = cam.rng.uniform([-0.5, -0.5], [cal.width - 0.5, cal.height - 0.5])
            if cal.in_view(pix):
                break
        if true is None:
            return ("outlier", pix, None)
        u1, u2, u3 = cam._size_rng.random(3)
        a = true[0] * 2.0 ** (2.0 * u1 - 1.0)
        return ("outlier", pix, (a, a * (0.2 + 0.8 * u2), math.pi * u3))
    pix = pix0 + cal.pixel_sigma * cam.rng.standard_normal(2)
    if not cal.in_view(pix):
        return ("bounds",)
    if true is None:
        return ("detection", pix, None)
    a, b, ang = true
    n1, n2 = cam._size_rng.standard_normal(2)
    a_m = max(a + cal.size_sigma * n1, 1e-3 * a)
    return ("detection", pix, (a_m, min(max(b + cal.size_sigma * n2, 1e-3 * a), a_m), ang))


@pytest.mark.parametrize("pinhole", [False, True])
def test_compiled_exposure_equals_the_numpy_capture(pinhole: bool) -> None:
    """capture_geometry (its geometry in one compiled call) against the numpy reference on
    twin sensors: the same outcome per exposure (every kind occurs), the same pixel and size
    bits (where numpy sums its products in the kernels' order, :mod:`numpy_order`; else to
    its RTOL), the same counters, and the Generators left in the same state, so every later
    draw is the same too."""
    exact = recording_order()
    rng = np.random.default_rng(9)
    base = CameraCalibration.pinhole(320, 240, 70.0) if pinhole else DEFAULT_CALIBRATION
    cal = base.replace(outlier_prob=0.2, dropout_prob=0.15, pixel_sigma=3.0)
    a = CameraSensor(P, cal, rng=np.random.default_rng(1), dropouts=[(0.5, 0.6)])
    b = CameraSensor(P, cal, rng=np.random.default_rng(1), dropouts=[(0.5, 0.6)])
    kinds = {}
    for k in range(2500):
        t = k * 0.001
        R = rot_z(rng.uniform(-3, 3)) @ rot_y(rng.normal(0, 0.5)) @ rot_x(rng.normal(0, 0.5))
        x_Q = rng.normal(0, 0.2, 3) + [0, 0, 1.5]
        x_L = x_Q + rng.normal(0, 0.25, 3) + [0, 0, -0.9]
        want = _capture_numpy(b, t, x_Q, R, x_L)
        got = a.capture_geometry(t, x_Q, R, x_L)
        kinds[want[0]] = kinds.get(want[0], 0) + 1
        if len(want) == 1:
            assert got is None, (k, want)
            continue
        assert got is not None
        assert_same(got.pixel, want[1], exact, k)
        if want[2] is None:
            assert got.axes is None
        else:
            assert_same(got.axes, want[2][:2], exact, k)
            # a near-circle's orientation is ill-conditioned: where the orders differ, its
            # angle only to what the axes' last-bit differences allow
            a_, b_ = want[2][:2]
            if exact or (a_ - b_) > 1e-6 * a_:
                tol = 0.0 if exact else 1e-9 * a_ / (a_ - b_)
                assert got.axis_angle == pytest.approx(want[2][2], rel=0.0, abs=tol), k
    assert a.rng.bit_generator.state == b.rng.bit_generator.state
    assert a._size_rng.bit_generator.state == b._size_rng.bit_generator.state
    assert {"detection", "outlier", "missed", "forced", "fov", "bounds"} <= set(kinds), kinds
    assert a.stats.outliers == kinds["outlier"] and a.stats.detections == (
        kinds["outlier"] + kinds["detection"]
    )
    drops = {k: v for k, v in kinds.items() if k not in ("detection", "outlier")}
    assert a.stats.dropped == drops


def test_tag_centre_is_x_plus_r_n() -> None:
    """tag_center_world against its vector formula x_L + r n (n = R_L e3, e3 without R_L), bit
    for bit, signed zeros and float32 input included."""
    from slungenv.geometry import expm_so3

    rng = np.random.default_rng(9)
    r = P.payload_radius
    e3 = np.array([0.0, 0.0, 1.0])
    xs = [np.array([-0.0, 0.0, -0.0]), np.float32([0.1, -0.2, 0.3])]
    xs += list(rng.standard_normal((500, 3)) * 10.0 ** rng.uniform(-10, 2, (500, 1)))
    for x in xs:
        got, n = tag_center_world(P, x)
        want = np.asarray(x, dtype=float) + r * e3
        assert np.array_equal(got.view(np.int64), want.view(np.int64)) and got.dtype == np.float64
        assert np.array_equal(n, e3)
        n[0] = 5.0  # a fresh normal each call
        R_L = expm_so3(rng.standard_normal(3))
        got, n = tag_center_world(P, x, R_L)
        assert np.array_equal(got, np.asarray(x, dtype=float) + r * R_L[:, 2])
    assert tag_center_world(P, xs[0])[1][0] == 0.0
