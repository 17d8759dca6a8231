"""Omnidirectional camera model: round trips, field of view, root choice, validation, frames."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from slungenv.geometry import rot_x, rot_y, rot_z, rotmat_to_quat
from slungenv.model import DOWNWARD_CAMERA, build_spec
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.sensors.camera import (
    DEFAULT_CALIBRATION,
    R_MC,
    CameraCalibration,
    camera_extrinsics,
    world_to_camera,
)

# A deliberately non-ideal calibration: off-centre, sheared, a1 != 0, 5th order, 200 deg.
SKEWED = CameraCalibration(
    width=640,
    height=640,
    center=(331.0, 305.5),
    stretch=(1.02, 0.01, -0.015),
    poly=(160.0, -0.02, -2.6e-3, 1.0e-6, -1.0e-8, 1.0e-11),
    fov_deg=200.0,
)
CALIBRATIONS = {
    "default": DEFAULT_CALIBRATION,
    "skewed": SKEWED,
    "pinhole": CameraCalibration.pinhole(752, 480, 140.0),
}


def _directions(theta_max: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors uniformly in angle from the optical axis up to theta_max, all azimuths."""
    th = rng.uniform(0.0, theta_max, n)
    ph = rng.uniform(0.0, 2 * np.pi, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)


@pytest.mark.parametrize("name", list(CALIBRATIONS))
def test_project_back_project_round_trip(name: str) -> None:
    cal = CALIBRATIONS[name]
    rng = np.random.default_rng(0)
    d = _directions(math.radians(cal.fov_deg / 2) * (1 - 1e-9), 5000, rng)
    d = np.vstack([d, [0.0, 0.0, 1.0]])  # the optical axis itself
    X = d * rng.uniform(0.05, 20.0, (len(d), 1))
    pix, valid = cal.project(X)
    inside = cal.in_bounds(pix)
    assert np.array_equal(valid, inside)  # in the field of view: only the sensor bounds can fail
    assert valid.mean() > (0.5 if name == "pinhole" else 0.99)
    rays = cal.back_project(pix[valid])
    assert np.max(np.linalg.norm(rays - d[valid], axis=1)) < 1e-12
    # Pixel -> ray -> pixel over the same pixels.
    pix2, valid2 = cal.project(rays)
    assert valid2.all()
    assert np.max(np.abs(pix2 - pix[valid])) < 1e-9


@pytest.mark.parametrize("name", list(CALIBRATIONS))
def test_pixel_grid_round_trip(name: str) -> None:
    cal = CALIBRATIONS[name]
    u, v = np.meshgrid(
        np.linspace(-0.499, cal.width - 0.501, 97), np.linspace(-0.499, cal.height - 0.501, 61)
    )
    pix = np.stack([u.ravel(), v.ravel()], axis=1)
    pix = pix[cal.in_view(pix)]
    back, ok = cal.project(cal.back_project(pix) * 3.0)
    assert ok.all()
    assert np.max(np.abs(back - pix)) < 1e-9


def test_default_is_close_to_the_equidistant_design() -> None:
    """Angle of each pixel's ray vs rho / 145 px: the fitted polynomial is within 0.15 px."""
    cal = DEFAULT_CALIBRATION
    rng = np.random.default_rng(1)
    d = _directions(math.radians(92.5), 2000, rng)
    pix, ok = cal.project(d)
    assert ok.all()
    rho = np.linalg.norm(cal.pixel_to_sensor(pix), axis=1)
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    assert np.max(np.abs(rho - 145.0 * theta)) < 0.15
    assert cal.width == 752 and cal.height == 480 and cal.fov_deg == 185.0
    assert cal.rate_hz == 30.0 and cal.latency_s == 0.030 and cal.pixel_sigma == 0.5
    # The whole image circle lies on the sensor.
    assert cal.center[1] - cal.rho_max > -0.5 and cal.center[1] + cal.rho_max < cal.height - 0.5


def test_equidistant_constructor_fits_its_design() -> None:
    cal = CameraCalibration.equidistant(200.0, 150.0, 800, 600, degree=5)
    d = _directions(math.radians(75.0), 500, np.random.default_rng(2))
    pix, ok = cal.project(d)
    assert ok.all()
    rho = np.linalg.norm(pix - np.array(cal.center), axis=1)
    assert np.max(np.abs(rho - 200.0 * np.arccos(d[:, 2]))) < 0.02


def test_field_of_view_and_bounds() -> None:
    cal = DEFAULT_CALIBRATION
    half = math.radians(cal.fov_deg / 2)
    for az in np.linspace(0, 2 * np.pi, 7):
        for th, expect in ((half - 1e-4, True), (half + 1e-4, False), (math.pi * 0.999, False)):
            X = np.array([math.sin(th) * math.cos(az), math.sin(th) * math.sin(az), math.cos(th)])
            pix, ok = cal.project(X)
            assert ok is expect
    # Straight behind: no image point at all.
    pix, ok = cal.project(np.array([0.0, 0.0, -1.0]))
    assert not ok and np.all(np.isnan(pix))
    # Pinhole: behind the camera or past the sensor edge is invalid; the corner is the limit.
    pin = CALIBRATIONS["pinhole"]
    assert not pin.project(np.array([0.1, 0.0, -1.0]))[1]
    f = pin.poly[0]
    edge_u = (pin.width / 2) / f
    assert pin.project(np.array([edge_u * 0.999, 0.0, 1.0]))[1]
    assert not pin.project(np.array([edge_u * 1.001, 0.0, 1.0]))[1]
    assert pin.in_view(np.array([-0.5, -0.5])) and not pin.in_view(np.array([-0.51, 10.0]))
    assert not cal.in_view(np.array(cal.center) + [cal.rho_max * 1.01, 0.0])
    assert cal.in_view(np.array(cal.center) + [cal.rho_max * 0.99, 0.0])


def test_root_choice_is_the_smallest_valid_root() -> None:
    """Against np.roots per point: the smallest real root of f(rho) - m rho in [0, rho_max]."""
    cal = SKEWED
    rng = np.random.default_rng(3)
    d = _directions(math.pi * 0.99, 400, rng)
    pix, ok = cal.project(d)
    several = 0
    for X, px, good in zip(d, pix, ok, strict=True):
        r = math.hypot(X[0], X[1])
        coeffs = np.array(cal.poly, dtype=float)
        coeffs[1] -= X[2] / r
        roots = np.roots(coeffs[::-1])
        real = np.sort(roots[np.abs(roots.imag) < 1e-9].real)
        pos = real[real > 0]
        several += len(pos) >= 2
        in_range = pos[pos <= cal.rho_max]
        if in_range.size == 0:
            assert np.all(np.isnan(px))
            continue
        rho = float(np.linalg.norm(cal.pixel_to_sensor(px)))
        assert rho == pytest.approx(in_range[0], rel=1e-10)
        assert good == bool(cal.in_bounds(px))
    assert several > 50  # the test exercised points whose polynomial has several positive roots


def test_ray_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(4)
    for cal in CALIBRATIONS.values():
        for _ in range(20):
            pix = np.array(cal.center) + rng.uniform(-0.6, 0.6, 2) * min(
                cal.rho_max, cal.height / 2
            )
            J = cal.ray_jacobian(pix)
            h = 1e-5
            num = np.column_stack(
                [
                    (cal.back_project(pix + h * e) - cal.back_project(pix - h * e)) / (2 * h)
                    for e in np.eye(2)
                ]
            )
            assert np.allclose(J, num, rtol=0, atol=1e-9)
        assert np.allclose(
            cal.ray_jacobian(np.array(cal.center)),
            np.column_stack(
                [
                    (
                        cal.back_project(np.array(cal.center) + 1e-5 * e)
                        - cal.back_project(np.array(cal.center) - 1e-5 * e)
                    )
                    / 2e-5
                    for e in np.eye(2)
                ]
            ),
            atol=1e-8,
        )


@pytest.mark.parametrize(
    "changes",
    [
        {"width": 0},
        {"height": 12.5},
        {"width": True},
        {"center": (900.0, 10.0)},
        {"center": (1.0,)},
        {"stretch": (1.0, 1.0, 1.0)},
        {"stretch": (-1.0, 0.0, 0.0)},
        {"poly": (-100.0, 0.0, 0.001)},
        {"poly": (100.0, 0.0, float("nan"))},
        {"poly": ()},
        {"poly": (100.0, 0.0, 0.01)},
        {"fov_deg": 0.0},
        {"fov_deg": 360.0},
        {"rate_hz": 0.0},
        {"latency_s": -0.01},
        {"exposure_offset_s": -1.0},
        {"pixel_sigma": -0.1},
        {"outlier_prob": 1.0},
        {"outlier_prob": -0.01},
        {"max_incidence_deg": 0.0},
        {"max_incidence_deg": 91.0},
        {"rate_hz": float("inf")},
    ],
)
def test_invalid_calibration_raises(changes: dict) -> None:
    with pytest.raises(ValueError):
        DEFAULT_CALIBRATION.replace(**changes)


def test_invalid_fov_for_the_polynomial_raises() -> None:
    with pytest.raises(ValueError, match="never reaches"):
        CameraCalibration(poly=(100.0,), fov_deg=185.0)  # a pinhole cannot see 92.5 deg
    with pytest.raises(ValueError):
        CameraCalibration.pinhole(640, 480, 180.0)
    with pytest.raises(ValueError):
        CameraCalibration.equidistant(-1.0, 180.0, 640, 480)


def test_default_extrinsics_axes() -> None:
    """Identity camera_quat: image right = body forward, image down = body right, axis = down."""
    c_B, R_BC = camera_extrinsics(DEFAULT_PARAMS)
    assert np.allclose(c_B, DEFAULT_PARAMS.camera_pos)
    assert np.allclose(R_BC @ [1, 0, 0], [1, 0, 0])
    assert np.allclose(R_BC @ [0, 1, 0], [0, -1, 0])
    assert np.allclose(R_BC @ [0, 0, 1], [0, 0, -1])
    assert np.allclose(R_MC @ R_MC, np.eye(3)) and np.linalg.det(R_BC) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "camera_tilt, quad_rot",
    [
        (0.0, np.eye(3)),
        (math.radians(25.0), rot_z(0.7) @ rot_x(0.3)),
        (math.radians(-15.0), rot_y(-0.4) @ rot_z(-2.0)),
    ],
)
def test_mujoco_render_matches_projection(camera_tilt: float, quad_rot: np.ndarray) -> None:
    """Render a red marker with MuJoCo's downward camera; its pixel = our pinhole projection.

    Proves R_MC, the camera_quat composition and the pixel convention (centres at integers,
    row 0 at the top) against an independent implementation (MuJoCo's renderer).
    """
    W, H, fovy = 320, 240, 100.0
    cam_R_B = rot_x(camera_tilt) @ rot_y(0.5 * camera_tilt)  # an arbitrary mounting rotation
    params = SystemParams(camera_quat=tuple(rotmat_to_quat(cam_R_B)))
    spec = build_spec(params, camera_fovy=fovy)
    marker = spec.worldbody.add_geom()
    marker.name = "marker"
    marker.type = mujoco.mjtGeom.mjGEOM_SPHERE
    marker.size = [0.015, 0.0, 0.0]
    marker.rgba = [1.0, 0.0, 0.0, 1.0]
    marker.contype = marker.conaffinity = 0
    x_Q = np.array([0.0, 0.0, 2.0])
    target_B = np.array([0.12, -0.08, -0.6])  # a point below the vehicle, body frame
    marker.pos = (x_Q + quad_rot @ target_B).tolist()
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[0:3] = x_Q
    data.qpos[3:7] = rotmat_to_quat(quad_rot)
    data.qpos[7:10] = [5.0, 5.0, 0.2]  # payload out of the way
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height=H, width=W) as renderer:
        renderer.update_scene(data, camera=DOWNWARD_CAMERA)
        img = renderer.render().astype(float)
    red = (img[..., 0] > 120) & (img[..., 1] < 60) & (img[..., 2] < 60)
    assert red.sum() > 10
    rows, cols = np.nonzero(red)
    seen = np.array([cols.mean(), rows.mean()])
    cal = CameraCalibration.pinhole(W, H, fovy)
    pix, ok = cal.project(world_to_camera(params, x_Q, quad_rot, np.asarray(marker.pos)))
    assert ok
    assert np.linalg.norm(seen - pix) < 0.5


# ------------------------------------------------------------ the compiled projection
def _reference_project(cal: CameraCalibration, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The numpy projection the kernels replaced (vectorised, companion-matrix roots + Newton)."""
    X = np.atleast_2d(np.asarray(points, dtype=float))
    x, y, z = X[:, 0], X[:, 1], X[:, 2]
    r = np.hypot(x, y)
    norm = np.linalg.norm(X, axis=1)
    rho = np.full(len(X), np.nan)
    on_axis = r <= 1e-14 * np.maximum(norm, 1e-300)
    rho[on_axis & (z > 0)] = 0.0
    off = ~on_axis
    if np.any(off):
        rho[off] = _reference_solve_rho(cal, z[off] / r[off])
    valid_rho = np.isfinite(rho)
    scale = np.where(off & valid_rho, rho / np.where(off, r, 1.0), 0.0)
    sensor = np.stack([x * scale, y * scale], axis=1)
    pix = sensor @ cal.affine.T + np.asarray(cal.center)
    pix[~valid_rho] = np.nan
    valid = valid_rho & (norm > 0)
    valid[valid] = cal.in_bounds(pix[valid])
    return pix, valid


def _reference_solve_rho(cal: CameraCalibration, m: np.ndarray) -> np.ndarray:
    a = np.array(cal.poly, dtype=float)
    s = cal.rho_max
    n = len(a) - 1
    while n >= 2 and a[n] == 0.0:
        n -= 1
    out = np.full(m.shape, np.nan)
    a1 = a[1] if len(a) > 1 else 0.0
    if n <= 1:
        denom = m - a1
        ok = denom > 0
        rho = np.where(ok, a[0] / np.where(ok, denom, 1.0), np.nan)
        ok &= rho <= s * (1 + 1e-12)
        out[ok] = rho[ok]
        return out
    b = a[: n + 1] * s ** np.arange(n + 1)
    B = np.tile(b, (len(m), 1))
    B[:, 1] = (a1 - m) * s
    monic = B[:, :n] / B[:, n : n + 1]
    C = np.zeros((len(m), n, n))
    C[:, np.arange(1, n), np.arange(n - 1)] = 1.0
    C[:, :, -1] = -monic
    roots = np.linalg.eigvals(C)
    cand = roots.real.copy()
    good = (np.abs(roots.imag) < 1e-6) & (cand > -1e-9) & (cand < 1 + 1e-6)
    t = np.where(good, cand, np.inf).min(axis=1)
    found = np.isfinite(t)
    if not np.any(found):
        return out
    tf, Bf = t[found], B[found]
    dB = Bf[:, 1:] * np.arange(1, n + 1)
    for _ in range(3):
        val = np.polynomial.polynomial.polyval(tf, Bf.T, tensor=False)
        der = np.polynomial.polynomial.polyval(tf, dB.T, tensor=False)
        tf = tf - np.where(der != 0, val / np.where(der != 0, der, 1.0), 0.0)
    ok = (tf >= -1e-12) & (tf <= 1 + 1e-12)
    out[found] = np.where(ok, np.maximum(tf, 0.0) * s, np.nan)
    return out


@pytest.mark.parametrize(
    "cal",
    [*CALIBRATIONS.values(), CameraCalibration(poly=(150.0, 0.0, -1e-3, 0.0))],
    ids=[*CALIBRATIONS, "trailing_zero"],
)
def test_project_kernels_equal_the_numpy_reference(cal: CameraCalibration) -> None:
    """The same masks and image/no-image pattern as the numpy version (LAPACK eigenvalues of the
    companion matrix, then the same three Newton steps), and pixels within 2 ulps of the sensor
    size (Newton from another start can end one ulp apart), one point and batches, over all
    directions: behind the camera, past the field of view, on the axis both ways, the origin.
    A linear f (pinhole) is solved in closed form: bit for bit."""
    rng = np.random.default_rng(11)
    X = rng.standard_normal((3000, 3)) * rng.uniform(0.01, 10.0, (3000, 1))
    X[::50, :2] = 0.0  # on the optical axis, in front and behind
    X[7] = 0.0
    pix, valid = cal.project(X)
    ref_pix, ref_valid = _reference_project(cal, X)
    np.testing.assert_array_equal(np.isnan(pix), np.isnan(ref_pix))
    ulp2 = 2.0 * np.spacing(float(max(cal.width, cal.height)))
    np.testing.assert_allclose(pix, ref_pix, rtol=0.0, atol=ulp2)
    if len(cal.poly) == 2:
        np.testing.assert_array_equal(pix, ref_pix)
    np.testing.assert_array_equal(valid, ref_valid)
    assert valid.any() and not valid.all() and np.isnan(pix).any()
    for p in X[:300]:
        one, ok = cal.project(p)
        r_pix, r_ok = _reference_project(cal, p)
        np.testing.assert_allclose(one, r_pix[0], rtol=0.0, atol=ulp2)
        assert type(ok) is bool and ok == bool(r_ok[0])
    # Lists and integer arrays go through the same kernels.
    assert np.array_equal(cal.project([0, 0, 2])[0], cal.project(np.array([0.0, 0.0, 2.0]))[0])


def test_project_validation() -> None:
    cal = DEFAULT_CALIBRATION
    with pytest.raises(ValueError, match="finite"):
        cal.project(np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="shape"):
        cal.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="numeric"):
        cal.project(["a", "b", "c"])
    empty, ok = cal.project(np.zeros((0, 3)))
    assert empty.shape == (0, 2) and ok.shape == (0,)


def test_camera_extrinsics_cached_read_only() -> None:
    c_B, R_BC = camera_extrinsics(DEFAULT_PARAMS)
    assert camera_extrinsics(DEFAULT_PARAMS)[1] is R_BC
    with pytest.raises(ValueError):
        R_BC[0, 0] = 2.0
    other = DEFAULT_PARAMS.replace(camera_quat=tuple(rotmat_to_quat(rot_x(0.3))))
    assert np.allclose(camera_extrinsics(other)[1], rot_x(0.3) @ R_MC, atol=1e-12)
    assert np.array_equal(c_B, DEFAULT_PARAMS.camera_pos)


# The numpy back-projection and its Jacobian the kernels (ray_into, ray_jacobian_into) replaced,
# kept only as references.
def _ref_back_project(cal: CameraCalibration, pixels: np.ndarray) -> np.ndarray:
    s = cal.pixel_to_sensor(pixels)
    rho = np.linalg.norm(s, axis=-1)
    m = np.concatenate([s, cal.f(rho)[..., None]], axis=-1)
    return m / np.linalg.norm(m, axis=-1, keepdims=True)


def _ref_ray_jacobian(cal: CameraCalibration, pixel: np.ndarray) -> np.ndarray:
    s = cal.pixel_to_sensor(np.asarray(pixel, dtype=float).reshape(2))
    rho = float(np.linalg.norm(s))
    m = np.array([s[0], s[1], float(cal.f(rho))])
    nm = float(np.linalg.norm(m))
    n = m / nm
    der = np.polynomial.polynomial.polyder(np.asarray(cal.poly))
    if rho > 1e-9:
        g = float(np.polynomial.polynomial.polyval(rho, der)) / rho
    else:
        g = 2.0 * cal.poly[2] if len(cal.poly) > 2 else 0.0
        if len(cal.poly) > 1 and cal.poly[1] != 0.0:
            g = float(np.polynomial.polynomial.polyval(1e-9, der)) / 1e-9
    dm_ds = np.vstack([np.eye(2), g * s[None, :]])
    dn_dm = (np.eye(3) - np.outer(n, n)) / nm
    return dn_dm @ dm_ds @ np.linalg.inv(cal.affine)


@pytest.mark.parametrize("name", list(CALIBRATIONS))
def test_back_projection_kernels_equal_the_numpy_reference(name: str) -> None:
    cal = CALIBRATIONS[name]
    rng = np.random.default_rng(50)
    pix = np.array(cal.center) + rng.uniform(-1.2, 1.2, (500, 2)) * cal.rho_max
    pix[:3] = cal.center  # the optical axis (the f'/rho limit)
    for p in pix:
        assert np.abs(cal.back_project(p) - _ref_back_project(cal, p)).max() <= 1e-15
        J, ref = cal.ray_jacobian(p), _ref_ray_jacobian(cal, p)
        assert np.abs(J - ref).max() <= 1e-12 * max(np.abs(ref).max(), 1e-300)
    batch = pix.reshape(5, 100, 2)  # any leading shape
    assert cal.back_project(batch).shape == (5, 100, 3)
    assert np.abs(cal.back_project(batch) - _ref_back_project(cal, batch)).max() <= 1e-15
    assert np.allclose(np.linalg.norm(cal.back_project(pix), axis=-1), 1.0, atol=1e-15)


def test_back_projection_validation() -> None:
    cal = DEFAULT_CALIBRATION
    with pytest.raises(ValueError, match="pixels"):
        cal.back_project(np.zeros(3))
    with pytest.raises(ValueError, match="pixels"):
        cal.back_project("a")
    with pytest.raises(ValueError, match="pixel"):
        cal.ray_jacobian(np.zeros(3))
    assert np.all(np.isnan(cal.back_project([np.nan, 1.0])))  # no image: a NaN ray, as before


@pytest.mark.parametrize("cal", list(CALIBRATIONS.values()), ids=list(CALIBRATIONS))
def test_view_flags_equal_the_numpy_reference(cal: CameraCalibration) -> None:
    """in_bounds, in_fov and in_view (one compiled pass) against their numpy expressions on
    pixels on and off the sensor, inside and outside the field of view, NaN included; one
    pixel gives a numpy bool, batches keep their shape."""
    rng = np.random.default_rng(0)
    P = rng.uniform(-200.0, 1000.0, (20000, 2))
    P[::97] = np.nan
    u, v = P[:, 0], P[:, 1]
    bounds = (u >= -0.5) & (u <= cal.width - 0.5) & (v >= -0.5) & (v <= cal.height - 0.5)
    rho = np.linalg.norm((P - np.asarray(cal.center)) @ np.linalg.inv(cal.affine).T, axis=-1)
    fov = rho <= cal.rho_max * (1 + 1e-12)
    np.testing.assert_array_equal(cal.in_bounds(P), bounds)
    np.testing.assert_array_equal(cal.in_fov(P), fov)
    np.testing.assert_array_equal(cal.in_view(P), bounds & fov)
    assert 0.05 < fov.mean() < 0.95 and 0.05 < bounds.mean() < 0.95
    one = cal.in_view(P[1])
    assert isinstance(one, np.bool_) and one == (bounds & fov)[1]
    assert cal.in_view(P.reshape(100, 200, 2)).shape == (100, 200)
    with pytest.raises(ValueError, match="shape"):
        cal.in_view([1.0, 2.0, 3.0])
