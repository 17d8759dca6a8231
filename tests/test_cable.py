"""Cable constraint: root choice, tag offset, Jacobian, pixel pipeline, numerical derivative."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slungenv.estimation.cable import CableDifferentiator, pixel_to_cable, solve_cable
from slungenv.geometry import rot_x, rot_z
from slungenv.params import DEFAULT_PARAMS
from slungenv.sensors.camera import DEFAULT_CALIBRATION, camera_extrinsics
from slungenv.sensors.measurement import tag_center_world, view_tag
from slungenv.state import SlungState

L = DEFAULT_PARAMS.l


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=float) / np.linalg.norm(v)


def test_camera_inside_sphere_recovers_the_payload() -> None:
    rng = np.random.default_rng(0)
    c = np.array([0.02, -0.01, -0.04])
    for _ in range(50):
        p = _unit(rng.normal(size=3) + [0, 0, -1.5])
        y = L * p
        sol = solve_cable(y - c, c, L)
        assert sol is not None
        assert np.allclose(sol.z, y, atol=1e-12) and sol.d > 0
        assert np.allclose(sol.p_B, p, atol=1e-12)


def test_root_choice_both_positive_keeps_the_lower_load() -> None:
    # Camera 1 m above the attachment (outside the sphere) looking straight down: the ray crosses
    # the sphere at z = +0.6 (d = 0.4) and z = -0.6 (d = 1.6); the load hangs below.
    sol = solve_cable([0, 0, -1.0], [0, 0, 1.0], L)
    assert sol is not None and sol.d == pytest.approx(1.6) and np.allclose(sol.z, [0, 0, -L])
    # Same with an oblique ray: both roots positive, the lower one is kept.
    n = _unit([0.2, 0.1, -1.0])
    c = np.array([0.0, 0.0, 1.0])
    sol = solve_cable(n, c, L)
    b, cc = c @ n, c @ c - L * L
    roots = [-b + math.sqrt(b * b - cc), -b - math.sqrt(b * b - cc)]
    assert min(roots) > 0
    assert sol.d == pytest.approx(max(roots)) and sol.z[2] < 0


def test_root_choice_no_positive_root_or_miss() -> None:
    assert solve_cable([0, 0, 1.0], [0, 0, 1.0], L) is None  # both roots negative (behind)
    assert solve_cable([0, 1.0, 0], [1.0, 0, 0], L) is None  # misses the sphere
    with pytest.raises(ValueError):
        solve_cable([0, 0, 0], [0, 0, 0], L)
    with pytest.raises(ValueError):
        solve_cable([0, 0, -1.0], [0, 0, 0], -1.0)


def test_tag_offset_and_attachment() -> None:
    """The ray sees the tag (payload centre + o); the solution is the payload centre."""
    rng = np.random.default_rng(1)
    a = np.array([0.01, 0.0, -0.02])
    c = np.array([0.03, 0.02, -0.05])
    ignored = []
    for _ in range(30):
        R = rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-0.6, 0.6))
        p = _unit(rng.normal(size=3) + [0, 0, -2.0])
        y = L * p  # payload centre relative to the attachment
        o = 0.03 * R.T @ np.array([0, 0, 1.0])
        tag = a + y + o
        sol = solve_cable(tag - c, c, L, attach_B=a, tag_offset_B=o)
        assert np.allclose(sol.z, y, atol=1e-12) and np.allclose(sol.x_L_B, a + y, atol=1e-12)
        ignored.append(np.linalg.norm(solve_cable(tag - c, c, L, attach_B=a).z - y))
    # Ignoring the 3 cm offset costs centimetres (on average 60 % of it): the correction matters.
    assert np.mean(ignored) > 0.01


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    c = np.array([0.0, 0.0, -0.04])
    for _ in range(20):
        n = _unit(rng.normal(size=3) + [0, 0, -1.2])
        sol = solve_cable(n, c, L)
        h = 1e-6
        for t in np.linalg.svd(n[None, :])[2][1:]:  # two directions tangent to the unit ray
            zp = solve_cable(_unit(n + h * t), c, L).z
            zm = solve_cable(_unit(n - h * t), c, L).z
            assert np.allclose(sol.dz_dn @ t, (zp - zm) / (2 * h), atol=1e-7)


def test_pixel_to_cable_end_to_end_and_covariance() -> None:
    """Project the true tag, invert it: the payload comes back; the covariance matches Monte Carlo."""
    P = DEFAULT_PARAMS
    cal = DEFAULT_CALIBRATION
    R = rot_z(0.4) @ rot_x(0.25)
    p = _unit([0.4, -0.3, -1.0])
    s = SlungState.from_payload(P, x_L=[0, 0, 1.0], p=p, R=R)
    x_tag, n_tag = tag_center_world(P, s.x_L)
    view = view_tag(P, cal, s.x_Q, s.R, x_tag, n_tag)
    assert view.visible
    cm = pixel_to_cable(P, cal, view.pixel, R)
    assert np.allclose(cm.z, L * R.T @ p, atol=1e-9)
    rng = np.random.default_rng(3)
    zs = np.array(
        [
            pixel_to_cable(P, cal, view.pixel + cal.pixel_sigma * rng.standard_normal(2), R).z
            for _ in range(3000)
        ]
    )
    emp = np.cov(zs.T)
    # Compare on the two tangential directions (the radial variance is zero).
    B = np.linalg.svd(cm.z[None, :])[2][1:].T
    pred, meas = B.T @ cm.cov @ B, B.T @ emp @ B
    assert np.allclose(meas, pred, rtol=0.1, atol=0.1 * np.abs(pred).max())
    assert abs(cm.z @ cm.cov @ cm.z) / L**2 < 1e-12
    # The camera sits inside the cable sphere, so even a ray at the edge of the 185 deg view,
    # slightly above the body's horizon, meets the sphere in front of the camera.
    _, R_BC = camera_extrinsics(P)
    edge = np.array(cal.center) + [0.999 * cal.rho_max, 0.0]
    n_B = R_BC @ cal.back_project(edge)
    assert n_B[2] > 0  # looking slightly upward
    assert pixel_to_cable(P, cal, edge, np.eye(3)) is not None  # still hits the sphere ahead


def test_differentiator() -> None:
    d = CableDifferentiator(max_gap=0.1)
    S = np.eye(3) * 1e-6
    assert d.update(0.0, np.zeros(3), S) is None
    v = d.update(0.05, np.array([0.01, -0.02, 0.0]), 2 * S)
    assert np.allclose(v.zdot, [0.2, -0.4, 0.0]) and v.dt == pytest.approx(0.05)
    assert np.allclose(v.cov, 3 * S / 0.05**2) and np.allclose(v.cross, 2 * S / 0.05)
    # Exact for constant velocity; estimate() does not change the state.
    w = np.array([0.3, 0.1, -0.2])
    d.reset()
    for k in range(4):
        t = 0.03 * k
        if k:
            assert np.allclose(d.estimate(t, w * t, S).zdot, w)
            assert np.allclose(d.estimate(t, w * t, S).zdot, w)
        d.push(t, w * t, S)
    assert d.update(0.5, np.zeros(3), S) is None  # gap longer than max_gap: restart
    with pytest.raises(ValueError):
        CableDifferentiator(0.0)


# The numpy intersection and pixel chain the kernels (solve_into, measure_into) replaced, kept
# only as references.
def _ref_solve(n, c, length, a, o):
    n = np.asarray(n, dtype=float) / np.linalg.norm(n)
    w = np.asarray(c, dtype=float) - a - o
    b = float(w @ n)
    disc = b * b - float(w @ w) + length * length
    if disc < 0:
        return None
    sq = float(np.sqrt(disc))
    roots = [r for r in (-b + sq, -b - sq) if r > 0]
    if not roots:
        return None
    d = min(roots, key=lambda r: float((w + r * n)[2]))
    y = w + d * n
    yn = float(y @ n)
    if abs(yn) < 1e-9 * length:
        return None
    return y, d, d * (np.eye(3) - np.outer(n, y) / yn)


def _ref_pixel_to_cable(P, cal, pixel, R, h):
    c_B, R_BC = camera_extrinsics(P)
    s = cal.pixel_to_sensor(pixel)
    m = np.array([s[0], s[1], float(cal.f(np.linalg.norm(s)))])
    n_B = R_BC @ (m / np.linalg.norm(m))
    sol = _ref_solve(n_B, c_B, P.l, np.asarray(P.attach_offset), h * (R.T @ [0, 0, 1.0]))
    if sol is None:
        return None
    y, d, dz_dn = sol
    J = dz_dn @ R_BC @ cal.ray_jacobian(pixel)  # ray_jacobian: tests/test_camera.py
    return y, cal.pixel_sigma**2 * (J @ J.T), dz_dn, d


def _rel(a, ref):
    return float(np.abs(np.asarray(a) - ref).max() / max(np.abs(ref).max(), 1e-300))


def test_solve_kernel_matches_the_numpy_reference() -> None:
    rng = np.random.default_rng(60)
    none = 0
    for k in range(500):
        n = rng.normal(size=3) + [0, 0, -0.5]
        c = rng.normal(size=3) * (0.05 if k % 2 else 1.0)  # inside and outside the sphere
        a, o = rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.02
        sol, ref = solve_cable(n, c, L, attach_B=a, tag_offset_B=o), _ref_solve(n, c, L, a, o)
        if ref is None:
            assert sol is None
            none += 1
            continue
        assert _rel(sol.z, ref[0]) < 1e-12 and _rel(sol.d, ref[1]) < 1e-12
        assert _rel(sol.dz_dn, ref[2]) < 1e-12
        assert np.allclose(sol.x_L_B, a + ref[0]) and np.allclose(sol.p_B, ref[0] / L)
    assert 0 < none < 400


@pytest.mark.parametrize("attach", [(0.0, 0.0, 0.0), (0.01, -0.02, -0.03)])
def test_pixel_kernel_matches_the_numpy_reference(attach) -> None:
    P = DEFAULT_PARAMS.replace(attach_offset=attach)
    cal = DEFAULT_CALIBRATION
    rng = np.random.default_rng(61)
    for _ in range(300):
        R = rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-0.6, 0.6))
        pix = np.array(cal.center) + rng.uniform(-0.9, 0.9, 2) * cal.rho_max * 0.7
        cm, ref = (
            pixel_to_cable(P, cal, pix, R),
            _ref_pixel_to_cable(P, cal, pix, R, P.payload_radius),
        )
        assert (cm is None) == (ref is None)
        if cm is None:
            continue
        assert _rel(cm.z, ref[0]) < 1e-12 and _rel(cm.cov, ref[1]) < 1e-11
        assert _rel(cm.solution.dz_dn, ref[2]) < 1e-12 and _rel(cm.solution.d, ref[3]) < 1e-12


def test_pixel_to_cable_validation() -> None:
    P, cal = DEFAULT_PARAMS, DEFAULT_CALIBRATION
    with pytest.raises(ValueError, match="pixel"):
        pixel_to_cable(P, cal, [np.nan, 10.0], np.eye(3))
    with pytest.raises(ValueError):
        pixel_to_cable(P, cal, [1.0, 2.0, 3.0], np.eye(3))
    with pytest.raises(ValueError, match="R must be 3x3"):
        pixel_to_cable(P, cal, cal.center, np.eye(2))
