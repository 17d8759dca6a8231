"""The tag's apparent size: the geometric ellipse, its noise, tag_range, the rendered path."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco's renderer

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from numpy_order import matrix_products_fused, vector_dots_fused  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from slungenv.geometry import rot_x, rot_y, rot_z  # noqa: E402
from slungenv.params import DEFAULT_PARAMS  # noqa: E402
from slungenv.sensors import tag_range  # noqa: E402
from slungenv.sensors.camera import (  # noqa: E402
    _RIM_COS,
    _RIM_D,
    _RIM_SIN,
    DEFAULT_CALIBRATION,
    PINHOLE_SIZE_BIAS,
    PINHOLE_SIZE_SIGMA,
    CameraCalibration,
    _closed_curve_ellipse,
    camera_extrinsics,
    world_to_camera,
)
from slungenv.sensors.measurement import (  # noqa: E402
    CameraMeasurement,
    CameraSensor,
    tag_center_world,
    view_tag,
)
from slungenv.state import SlungState  # noqa: E402

P = DEFAULT_PARAMS
R_TAG = P.tag_radius
# The geometric checks use exact ellipses: no detector bias to calibrate out.
PIN = CameraCalibration.pinhole(752, 480, 140.0, size_bias=0.0)
CALS = {"fisheye": DEFAULT_CALIBRATION, "pinhole": PIN}


def _disk_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _rim(c: np.ndarray, n: np.ndarray, k: int) -> np.ndarray:
    e1, e2 = _disk_basis(n)
    t = 2 * np.pi * np.arange(k) / k
    return c + R_TAG * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)


def _polygon_ellipse(pix: np.ndarray) -> tuple[float, float, float]:
    """Moment ellipse of a dense polygon (exact polygon moments, Green's theorem)."""
    x, y = pix[:, 0] - pix[:, 0].mean(), pix[:, 1] - pix[:, 1].mean()
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    A = cr.sum() / 2
    cx, cy = ((x + x1) * cr).sum() / (6 * A), ((y + y1) * cr).sum() / (6 * A)
    sxx = ((x * x + x * x1 + x1 * x1) * cr).sum() / (12 * A) - cx * cx
    syy = ((y * y + y * y1 + y1 * y1) * cr).sum() / (12 * A) - cy * cy
    sxy = ((x * y1 + 2 * x * y + 2 * x1 * y1 + x1 * y) * cr).sum() / (24 * A) - cx * cy
    ev, vec = np.linalg.eigh(np.array([[sxx, sxy], [sxy, syy]]))
    return 2 * math.sqrt(ev[1]), 2 * math.sqrt(ev[0]), math.atan2(vec[1, 1], vec[0, 1]) % math.pi


def _conic_ellipse(pix: np.ndarray) -> tuple[float, float, float]:
    """Least-squares conic through the points (exact for a pinhole's image of a circle)."""
    m = pix.mean(axis=0)
    s = np.abs(pix - m).max()
    x, y = ((pix - m) / s).T
    _, _, vt = np.linalg.svd(np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1))
    a, b, c, d, e, f = vt[-1]
    M = np.array([[a, b / 2], [b / 2, c]])
    x0 = np.linalg.solve(2 * M, -np.array([d, e]))
    ev, vec = np.linalg.eigh(M / (x0 @ M @ x0 - f))  # (x - x0)^T M (x - x0) = x0^T M x0 - f
    return s / math.sqrt(ev[0]), s / math.sqrt(ev[1]), math.atan2(vec[1, 0], vec[0, 0]) % math.pi


def _tilted_normal(tilt_deg: float, az: float) -> np.ndarray:
    """A tag normal facing the camera (-z in C), tilted by tilt_deg towards azimuth az."""
    t = math.radians(tilt_deg)
    return np.array([math.sin(t) * math.cos(az), math.sin(t) * math.sin(az), -math.cos(t)])


def _direction(off_deg: float, az: float) -> np.ndarray:
    o = math.radians(off_deg)
    return np.array([math.sin(o) * math.cos(az), math.sin(o) * math.sin(az), math.cos(o)])


def _angle_gap(x: float, y: float) -> float:
    return abs((x - y + math.pi / 2) % math.pi - math.pi / 2)


POSES = [  # (distance, off-axis angle, its azimuth, tag tilt from facing the camera, azimuth)
    (d, off, oaz, tilt, taz)
    for d in (0.35, 0.53, 1.0)
    for off, oaz in ((0.0, 0.0), (20.0, 0.7), (40.0, 2.5))
    for tilt, taz in ((0.0, 0.0), (30.0, 1.0), (50.0, 4.0), (60.0, 2.2))
]


# ----------------------------------------------------------------------- geometric ellipse
@pytest.mark.parametrize("name", CALS)
def test_circle_ellipse_matches_a_dense_projection(name: str) -> None:
    cal = CALS[name]
    n_checked = 0
    for d, off, oaz, tilt, taz in POSES:
        c = d * _direction(off, oaz)
        n = _tilted_normal(tilt, taz)
        got = cal.circle_ellipse(c, n, R_TAG)
        dense, valid = cal.project(_rim(c, n, 20000))
        if not valid.all():
            assert got is None
            continue
        n_checked += 1
        refs = [_polygon_ellipse(dense)]
        if name == "pinhole":
            refs.append(_conic_ellipse(dense[::20]))
        for ref in refs:
            np.testing.assert_allclose(got[:2], ref[:2], rtol=2e-5)
            if ref[0] - ref[1] > 1e-3 * ref[0]:
                assert _angle_gap(got[2], ref[2]) < 1e-4
        assert 0.0 <= got[2] < math.pi and got[0] >= got[1] > 0
    assert n_checked >= 30


def test_circle_ellipse_kernel_equals_numpy() -> None:
    """The compiled rim projection = project(); the curve moments = numpy's, to rounding."""
    for cal in CALS.values():
        for c, n in (
            (np.array([0.05, -0.1, 0.5]), _tilted_normal(40.0, 1.0)),
            (np.array([-0.2, 0.15, 0.4]), _tilted_normal(55.0, 3.0)),
        ):
            e1, e2 = _disk_basis(n)
            pix, valid = cal.project(c + R_TAG * (_RIM_COS[:, None] * e1 + _RIM_SIN[:, None] * e2))
            assert valid.all()
            ok, a, b, ang = _closed_curve_ellipse(pix, _RIM_D)
            # numpy: spectral derivative by FFT, trapezoidal Green's integrals.
            q = pix - pix.mean(axis=0)
            k = np.arange(q.shape[0] // 2 + 1)
            F = 1j * k[:, None] * np.fft.rfft(q, axis=0)
            F[-1] = 0
            dq = np.fft.irfft(F, n=q.shape[0], axis=0)
            x, y, dx, dy = q[:, 0], q[:, 1], dq[:, 0], dq[:, 1]
            area = 0.5 * np.sum(x * dy - y * dx)
            mx, my = 0.5 * np.sum(x * x * dy) / area, -0.5 * np.sum(y * y * dx) / area
            cov = np.array(
                [
                    [
                        np.sum(x**3 * dy) / 3 / area - mx * mx,
                        0.5 * np.sum(x * x * y * dy) / area - mx * my,
                    ],
                    [0.0, -np.sum(y**3 * dx) / 3 / area - my * my],
                ]
            )
            cov[1, 0] = cov[0, 1]
            ev = np.linalg.eigvalsh(cov)
            assert ok
            np.testing.assert_allclose([a, b], 2 * np.sqrt(ev[::-1]), rtol=1e-12)
            got = cal.circle_ellipse(c, n, R_TAG)
            np.testing.assert_allclose(got, (a, b, ang), rtol=1e-10)


def test_circle_ellipse_none_when_the_rim_leaves_the_sensor() -> None:
    # Centre just inside the right edge of the pinhole image: part of the rim is off it.
    pix_edge = np.array([751.0, 240.0])
    ray = PIN.back_project(pix_edge)
    c = 0.5 * ray / ray[2]
    assert PIN.project(c)[1]
    assert PIN.circle_ellipse(c, np.array([0.0, 0.0, -1.0]), R_TAG) is None


# ----------------------------------------------------------------------------- tag_range
def _measurement(cal: CameraCalibration, c: np.ndarray, n: np.ndarray) -> CameraMeasurement:
    a, b, ang = cal.circle_ellipse(c, n, R_TAG)
    pix, _ = cal.project(c)
    return CameraMeasurement(0.0, 0.0, pix, "geometry", axes=(a, b), axis_angle=ang)


@pytest.mark.parametrize("name", CALS)
def test_tag_range_recovers_the_distance_noise_free(name: str) -> None:
    """Within 0.5 % (fisheye: everywhere in the grid; pinhole: up to 20 deg off axis, where
    its stretch is mild; the method's error grows off axis there, see tag_range)."""
    cal = CALS[name]
    worst, n_checked = 0.0, 0
    for d, off, oaz, tilt, taz in POSES:
        if (name == "pinhole" and off > 20) or d < 0.5:  # the error grows like 1 / d^2
            continue
        c = d * _direction(off, oaz)
        n = _tilted_normal(tilt, taz)
        incidence = math.degrees(math.acos(-n @ c / d))
        if incidence > 60 or cal.circle_ellipse(c, n, R_TAG) is None:
            continue
        rng_m, std = tag_range(cal, _measurement(cal, c, n), R_TAG)
        worst = max(worst, abs(rng_m / d - 1))
        n_checked += 1
        assert 0 < std < 0.2 * d
    assert n_checked >= (10 if name == "pinhole" else 15)
    assert worst < 5e-3
    # Seen straight on, the method is exact (up to rounding).
    for cal in CALS.values():
        c, n = np.array([0.0, 0.0, 0.53]), np.array([0.0, 0.0, -1.0])
        m = _measurement(cal, c, n)
        assert tag_range(cal, m, R_TAG)[0] == pytest.approx(0.53, rel=1e-5)


def test_tag_range_accepts_a_circle_and_rejects_no_size() -> None:
    cal = DEFAULT_CALIBRATION
    m = CameraMeasurement(0.0, 0.0, cal.center, "geometry", axes=(10.0, 10.0), axis_angle=0.0)
    d, std = tag_range(cal, m, R_TAG)
    # Near the axis the lens is rho = a0 theta (a0 = f(0), 145.3 px); the stretch: < 0.05 %.
    assert d == pytest.approx(R_TAG / math.tan(10.0 / cal.poly[0]), rel=5e-4)
    assert std == pytest.approx(d * cal.size_sigma / 10.0, rel=1e-2)  # d ~ 1 / a
    assert tag_range(cal.replace(size_sigma=0.0), m, R_TAG)[1] == 0.0
    with pytest.raises(ValueError, match="no tag size"):
        tag_range(cal, CameraMeasurement(0.0, 0.0, cal.center, "geometry"), R_TAG)
    with pytest.raises(ValueError, match="tag_radius"):
        tag_range(cal, m, -0.04)


def _sensor_frames(cal, pose, n_frames, seed):
    """True camera-to-tag distance and the (d, std) of n_frames geometric measurements."""
    x_Q, R, x_L = pose
    cam = CameraSensor(P, cal, rng=np.random.default_rng(seed))
    x_tag, _ = tag_center_world(P, x_L)
    c_B, _ = camera_extrinsics(P)
    d_true = float(np.linalg.norm(x_tag - (x_Q + R @ c_B)))
    out = []
    for _ in range(n_frames):
        m = cam.capture_geometry(0.0, x_Q, R, x_L)
        out.append(tag_range(cal, m, R_TAG))
        cam.arrived(1.0)
    return d_true, np.array(out)


def _pose(cable_deg: float, az: float, R: np.ndarray) -> tuple:
    a = math.radians(cable_deg)
    p = [math.sin(a) * math.cos(az), math.sin(a) * math.sin(az), -math.cos(a)]
    s = SlungState.from_payload(P, x_L=[0.0, 0.0, 1.0], p=p, R=R)
    return s.x_Q, s.R, s.x_L


HONESTY_POSES = [
    _pose(0.0, 0.0, np.eye(3)),  # hover: a circle on the axis
    _pose(25.0, 0.5, np.eye(3)),
    _pose(35.0, 2.0, rot_x(0.2) @ rot_y(-0.1)),
    _pose(10.0, 4.0, rot_z(1.0) @ rot_x(-0.3)),  # a near circle off the axis
]


@pytest.mark.parametrize("k", range(len(HONESTY_POSES)))
def test_tag_range_std_is_honest_on_the_geometric_path(k: int) -> None:
    """Normalised errors over many seeded frames: mean ~0 and variance ~1."""
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.0)
    n = 1500
    d_true, res = _sensor_frames(cal, HONESTY_POSES[k], n, seed=100 + k)
    z = (res[:, 0] - d_true) / res[:, 1]
    lo, hi = chi2.ppf([0.0005, 0.9995], n - 1) / (n - 1)
    if k < 3:
        assert abs(z.mean()) < 4.0 / math.sqrt(n) + 0.05  # + the method's own bias
        assert lo < z.var(ddof=1) < hi
    else:  # near-circular off the axis: the documented bias (measured -0.24 std, var 0.89)
        assert abs(z.mean()) < 0.35
        assert 0.75 < z.var(ddof=1) < hi
    # The stated std is the size noise's: ~1.4 % of the range at the hover range.
    assert 0.005 < float(np.median(res[:, 1])) / d_true < 0.03


# -------------------------------------------------------------- the size stream is separate
def test_size_stream_leaves_the_pixel_stream_unchanged() -> None:
    """The pixels (and outliers) are the draws of the camera's Generator exactly as before
    sizes existed: reproduced here from a fresh Generator of the same seed."""
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.2)
    x_Q, R, x_L = _pose(20.0, 1.0, rot_x(0.1))
    x_tag, n_tag = tag_center_world(P, x_L)
    true = view_tag(P, cal, x_Q, R, x_tag, n_tag).pixel
    ms = {}
    for sigma in (0.0, 0.15, 3.0):
        cam = CameraSensor(P, cal.replace(size_sigma=sigma), rng=np.random.default_rng(42))
        ms[sigma] = [cam.capture_geometry(0.0, x_Q, R, x_L) for _ in range(300)]
    ref = np.random.default_rng(42)
    expected = []
    for _ in range(300):
        if ref.random() < cal.outlier_prob:
            while True:
                pix = ref.uniform([-0.5, -0.5], [cal.width - 0.5, cal.height - 0.5])
                if cal.in_view(pix):
                    break
            expected.append(pix)
        else:
            expected.append(true + cal.pixel_sigma * ref.standard_normal(2))
    for sigma, got in ms.items():
        assert np.array_equal(np.array([m.pixel for m in got]), np.array(expected)), sigma
        assert all(m.axes is not None and m.axes[0] >= m.axes[1] > 0 for m in got)
    # The sizes themselves differ with sigma; noise-free they are the true ellipse (non-outliers).
    c_B, R_BC = camera_extrinsics(P)
    ell = cal.circle_ellipse(
        R_BC.T @ (R.T @ (x_tag - x_Q) - c_B), R_BC.T @ (R.T @ n_tag), P.tag_radius
    )
    clean = [m for m, e in zip(ms[0.0], expected, strict=True) if np.linalg.norm(e - true) < 5]
    assert clean and all(m.axes == ell[:2] and m.axis_angle == ell[2] for m in clean)


def test_outliers_get_a_plausible_size() -> None:
    cal = DEFAULT_CALIBRATION.replace(outlier_prob=0.999)
    x_Q, R, x_L = _pose(0.0, 0.0, np.eye(3))
    cam = CameraSensor(P, cal, rng=np.random.default_rng(3))
    ms = [cam.capture_geometry(0.0, x_Q, R, x_L) for _ in range(200)]
    a = np.array([m.axes[0] for m in ms])
    ratio = np.array([m.axes[1] / m.axes[0] for m in ms])
    true_a = _measurement(cal, *_hover_tag_frame()).axes[0]
    assert np.all((a >= true_a / 2 - 1e-9) & (a <= 2 * true_a + 1e-9)) and a.std() > 0.2 * true_a
    assert np.all((ratio >= 0.2) & (ratio <= 1.0))


def _hover_tag_frame() -> tuple[np.ndarray, np.ndarray]:
    x_Q, R, x_L = _pose(0.0, 0.0, np.eye(3))
    x_tag, n_tag = tag_center_world(P, x_L)
    c_B, R_BC = camera_extrinsics(P)
    return R_BC.T @ (R.T @ (x_tag - x_Q) - c_B), R_BC.T @ (R.T @ n_tag)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"axes": (3.0, 4.0), "axis_angle": 0.0}, "a >= b > 0"),
        ({"axes": (3.0, 0.0), "axis_angle": 0.0}, "a >= b > 0"),
        ({"axes": (3.0, float("nan")), "axis_angle": 0.0}, "finite"),
        ({"axes": (3.0, 2.0, 1.0), "axis_angle": 0.0}, "2 finite numbers"),
        ({"axes": "big", "axis_angle": 0.0}, "axes must be"),
        ({"axes": (3.0, 2.0), "axis_angle": math.pi}, r"\[0, pi\)"),
        ({"axes": (3.0, 2.0), "axis_angle": -0.1}, r"\[0, pi\)"),
        ({"axes": (3.0, 2.0), "axis_angle": float("inf")}, r"\[0, pi\)"),
        ({"axes": (3.0, 2.0), "axis_angle": "up"}, "a number"),
        ({"axes": (3.0, 2.0)}, "come together"),
        ({"axis_angle": 1.0}, "come together"),
    ],
)
def test_bad_sizes_raise(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CameraMeasurement(0.0, 0.0, np.zeros(2), "geometry", **changes)


def test_size_fields_are_stored_as_floats_and_optional() -> None:
    m = CameraMeasurement(0.0, 0.0, np.zeros(2), "image", axes=(np.float32(4), 3), axis_angle=1)
    assert m.axes == (4.0, 3.0) and type(m.axes[0]) is float and m.axis_angle == 1.0
    assert CameraMeasurement(0.0, 0.0, np.zeros(2), "image").axes is None


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "x"])
def test_bad_size_sigma_raises(bad) -> None:
    with pytest.raises(ValueError, match="size_sigma"):
        DEFAULT_CALIBRATION.replace(size_sigma=bad)


def test_size_sigma_defaults_and_replace() -> None:
    assert DEFAULT_CALIBRATION.size_sigma == 0.15
    assert PIN.size_sigma == PINHOLE_SIZE_SIGMA
    assert CameraCalibration.pinhole(64, 48, 90.0, size_sigma=0.3).size_sigma == 0.3
    assert CameraCalibration.pinhole(64, 48, 90.0).size_bias == PINHOLE_SIZE_BIAS
    with pytest.raises(ValueError, match="size_bias"):
        CameraCalibration(size_bias=float("nan"))
    assert DEFAULT_CALIBRATION.replace(size_sigma=0.4).replace(rate_hz=60.0).size_sigma == 0.4


# ------------------------------------------------------------------------ rendered frames
W, H, FOVY = 752, 480, 140.0
RENDER_FRAMES = 60


@pytest.fixture(scope="module")
def sim():
    from slungenv.sim import Simulator

    s = Simulator(P, camera_fovy=FOVY)
    yield s
    s.close()


def test_rendered_range_from_the_detector(sim) -> None:
    """Image path on MuJoCo frames (cable up to 40 deg, vehicle tilts up to 0.3 rad, range
    ~0.53 m): the detector's semi-major axis against the true ellipse of the rendered rim, and
    tag_range against the true distance to the rim's plane.

    Rendered as the image path renders (IMAGE_RENDER_SAMPLES). Measured on 300 frames
    (PINHOLE_SIZE_SIGMA, PINHOLE_SIZE_BIAS): axis error +0.04 +- 0.09 px, range -0.2 % +- 0.9 %;
    on these 60 frames +0.05 % +- 1.1 %. The orientation, where a - b > 1 px: on the 300 frames
    within 0.32 rad (RMS 0.06 rad), and within 0.12 rad where a - b > 1.5 px; one sample per
    pixel makes the nearly round ones noisier (4 samples: 0.20 rad, RMS 0.05), where the
    orientation hardly moves the range. Asserted with margins: |mean axis error| < 0.2
    px, its std < 0.25 px, |mean range error| < 1 % (4 standard errors), std < 3 %, every frame
    within 7 %, and the stated std honest to a factor 2."""
    import mujoco

    from slungenv.estimation.loop import IMAGE_RENDER_SAMPLES
    from slungenv.model import TAG_OUTER_GEOM
    from slungenv.params import TAG_THICKNESS

    cal = CameraCalibration.pinhole(W, H, FOVY)
    cam = CameraSensor(P, cal, rng=np.random.default_rng(0))
    g = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, TAG_OUTER_GEOM)
    rng = np.random.default_rng(0)
    da, rel, z = [], [], []
    for _ in range(RENDER_FRAMES):
        ang, az = rng.uniform(0, math.radians(40)), rng.uniform(0, 2 * np.pi)
        p = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
        R = (
            rot_z(rng.uniform(-3, 3))
            @ rot_x(rng.uniform(-0.3, 0.3))
            @ rot_y(rng.uniform(-0.3, 0.3))
        )
        sim.reset(SlungState.from_payload(P, x_L=[0.3, -0.2, 1.0], p=p, R=R))
        s = sim.state
        normal = sim.data.geom_xmat[g].reshape(3, 3)[:, 2]
        top = sim.data.geom_xpos[g] + normal * sim.model.geom_size[g][1]  # the black disk's face
        X_C = world_to_camera(P, s.x_Q, s.R, top)
        _, R_BC = camera_extrinsics(P)
        true = cal.circle_ellipse(X_C, R_BC.T @ (s.R.T @ normal), P.tag_radius)
        m = cam.capture_image(
            0.0, sim.render("downward", W, H, shadows=False, samples=IMAGE_RENDER_SAMPLES)
        )
        cam.arrived(1.0)
        assert m is not None and true is not None and m.axes is not None
        d, std = tag_range(cal, m, P.tag_radius)
        d_true = float(np.linalg.norm(X_C))
        da.append(m.axes[0] - true[0])
        rel.append(d / d_true - 1)
        z.append((d - d_true) / std)
        if true[0] - true[1] > 1.0:  # the orientation, where the ellipse has one (see above)
            assert _angle_gap(m.axis_angle, true[2]) < (0.35 if true[0] - true[1] > 1.5 else 0.5)
    da, rel, z = np.array(da), np.array(rel), np.array(z)
    assert abs(da.mean()) < 0.2 and da.std() < 0.25
    assert abs(rel.mean()) < 0.01 and rel.std() < 0.03 and np.abs(rel).max() < 0.07
    assert 0.5 < math.sqrt(np.mean(z**2)) < 2.0
    assert TAG_THICKNESS / 2 < 0.01 * 0.53  # the rim plane vs tag_center_world: ~0.2 % of d


def test_tag_range_removes_the_calibrated_size_bias() -> None:
    """A calibration whose detector reads the semi-axes 0.08 px short: the range of (a, b) is
    the bias-free range of (a + 0.08, b + 0.08), and it is shorter than the uncorrected one."""
    biased = CameraCalibration.pinhole(752, 480, 140.0, size_bias=-0.08)
    m = CameraMeasurement(0.0, 0.0, PIN.center, "image", axes=(11.0, 9.0), axis_angle=0.3)
    m0 = CameraMeasurement(0.0, 0.0, PIN.center, "image", axes=(11.08, 9.08), axis_angle=0.3)
    assert tag_range(biased, m, R_TAG)[0] == pytest.approx(tag_range(PIN, m0, R_TAG)[0], rel=1e-12)
    assert tag_range(biased, m, R_TAG)[0] < tag_range(PIN, m, R_TAG)[0]


def _numpy_half_angle(cal, pixel, a, b, ang, fused_dots):  # noqa: ANN001, ANN202
    """The numpy formula diameter_half_angle replaced (its kernel's reference); the two ray
    dot products as numpy sums them, or as dot3 does (``fused_dots``: the recording machine's
    order, for a machine whose BLAS sums a 3-vector dot product plainly)."""
    from slungenv.fma import dot3

    c, s = math.cos(ang), math.sin(ang)
    A = np.array([[a * c, -b * s], [a * s, b * c]])  # unit circle -> the ellipse's offsets
    J = cal.ray_jacobian(pixel)
    M = A.T @ (J.T @ J) @ A
    half = 0.5 * math.atan2(2.0 * M[0, 1], M[0, 0] - M[1, 1])
    w = A @ np.array([math.cos(half), math.sin(half)])
    n1, n2 = cal.back_project(np.array([pixel + w, pixel - w]))
    cr = np.cross(n1, n2)
    if fused_dots:
        return 0.5 * math.atan2(math.sqrt(dot3(*cr, *cr)), dot3(*n1, *n2))
    return 0.5 * math.atan2(float(np.linalg.norm(cr)), float(n1 @ n2))


@pytest.mark.parametrize("name", CALS)
def test_diameter_half_angle_is_the_numpy_formula(name: str) -> None:
    """The compiled half angle of tag_range against its numpy formula on 4,000 ellipses over
    the whole sensor, circles included: bit for bit where numpy's small matrix products are
    fused chains (where its 3-vector dot products are plain sums, as on some BLAS builds,
    against the formula with those two as dot3), else to 1e-14 relative."""
    cal = CALS[name]
    mats, dots = matrix_products_fused(), vector_dots_fused()
    rng = np.random.default_rng(21)
    for k in range(4000):
        pix = np.array([rng.uniform(0.0, cal.width), rng.uniform(0.0, cal.height)])
        a = float(rng.uniform(1.0, 80.0))
        b = float(rng.uniform(0.5, a)) if k % 10 else a  # circles too (the eigenvector's tie)
        ang = float(rng.uniform(0.0, math.pi))
        got = cal.diameter_half_angle(pix[0], pix[1], a, b, ang)
        ref = _numpy_half_angle(cal, pix, a, b, ang, fused_dots=not dots)
        if mats:
            assert got == ref, (k, got, ref)
        else:
            assert got == pytest.approx(ref, rel=1e-14, abs=0.0), (k, got, ref)
