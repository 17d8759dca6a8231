"""Tag detector: synthetic tags with known centres, false positives, MuJoCo renders."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from slungenv.geometry import rot_x, rot_y, rot_z
from slungenv.model import TAG_INNER_GEOM
from slungenv.params import DEFAULT_PARAMS
from slungenv.sensors.camera import CameraCalibration, world_to_camera
from slungenv.sensors.detector import TagDetector, otsu_threshold, to_gray
from slungenv.state import SlungState

DET = TagDetector.from_params(DEFAULT_PARAMS)


def _coverage(
    shape: tuple[int, int], center: tuple[float, float], A: np.ndarray, r: float, ss: int = 8
) -> np.ndarray:
    """Anti-aliased coverage (supersampled ss x ss) of the ellipse |A^-1 (x - c)| < r."""
    H, W = shape
    off = (np.arange(ss) + 0.5) / ss - 0.5
    U, V = np.meshgrid((np.arange(W)[:, None] + off).ravel(), (np.arange(H)[:, None] + off).ravel())
    Ai = np.linalg.inv(A)
    du, dv = U - center[0], V - center[1]
    inside = np.hypot(Ai[0, 0] * du + Ai[0, 1] * dv, Ai[1, 0] * du + Ai[1, 1] * dv) < r
    return inside.reshape(H, ss, W, ss).mean(axis=(1, 3))


def _draw(
    shape: tuple[int, int],
    center: tuple[float, float],
    A: np.ndarray,
    r_out: float,
    r_in: float,
    background: np.ndarray,
    black: float = 20.0,
    white: float = 235.0,
) -> np.ndarray:
    """A tag (black disk r_out, white disk r_in) painted over the background, anti-aliased."""
    c_out = _coverage(shape, center, A, r_out)
    c_in = _coverage(shape, center, A, r_in) if r_in > 0 else 0.0
    return background * (1 - c_out) + black * (c_out - c_in) + white * c_in


def _u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _checker(shape: tuple[int, int], square: int, lo: float, hi: float) -> np.ndarray:
    r, c = np.indices(shape)
    return np.where(((r // square) + (c // square)) % 2 == 0, lo, hi)


@pytest.mark.parametrize("seed", range(6))
def test_synthetic_tag_centre_is_subpixel(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (120, 160)
    c = (rng.uniform(50, 110), rng.uniform(40, 80))
    r_out = rng.uniform(5.0, 14.0)
    ang, squash = rng.uniform(0, np.pi), rng.uniform(0.5, 1.0)  # oblique view: an ellipse
    A = rot_z(ang)[:2, :2] @ np.diag([1.0, squash])
    bg = _checker(shape, 23, 90.0, 140.0)
    img = _draw(shape, c, A, r_out, 0.5 * r_out, bg) + rng.normal(0, 2.0, shape)
    det = DET.detect(_u8(img))
    assert det is not None
    assert np.linalg.norm(det.center - np.array(c)) < 0.1
    assert det.area_ratio == pytest.approx(0.25, rel=0.3)
    assert 0 < det.quality <= 1


def test_uint8_rgb_and_float_images_agree() -> None:
    shape = (80, 100)
    g = _draw(shape, (47.3, 38.8), np.eye(2), 9.0, 4.5, np.full(shape, 120.0))
    rgb = np.repeat(np.clip(np.rint(g), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    d1, d2 = DET.detect(rgb), DET.detect(g / 255.0)
    assert d1 is not None and d2 is not None
    assert np.linalg.norm(d1.center - d2.center) < 0.05
    assert np.linalg.norm(d1.center - [47.3, 38.8]) < 0.1


def _no_tag_images() -> dict[str, np.ndarray]:
    shape = (120, 160)
    bg = np.full(shape, 130.0)
    rng = np.random.default_rng(7)
    return {
        "black_disk": _draw(shape, (80, 60), np.eye(2), 12.0, 0.0, bg),
        "thin_ring": _draw(shape, (80, 60), np.eye(2), 12.0, 10.0, bg),  # area ratio 0.69
        "white_disk": bg + (235.0 - bg) * _coverage(shape, (80, 60), np.eye(2), 6.0),
        "checker": _checker(shape, 17, 60.0, 200.0),
        "noise": rng.uniform(0, 255, shape),
        "flat": bg,
        "cut_by_border": _draw(shape, (4, 60), np.eye(2), 12.0, 6.0, bg),
        # Right area ratio, but the white disk is off-centre by 0.4 outer radii.
        "offset_hole": (
            _draw(shape, (80, 60), np.eye(2), 12.0, 0.0, bg)
            + 215.0 * _coverage(shape, (84.8, 60), np.eye(2), 6.0)
        ),
    }


@pytest.mark.parametrize("name", list(_no_tag_images()))
def test_no_false_positives(name: str) -> None:
    assert DET.detect(_u8(_no_tag_images()[name])) is None


def test_two_tags_are_both_found() -> None:
    shape = (100, 200)
    bg = np.full(shape, 150.0)
    img = _draw(shape, (50.2, 50.6), np.eye(2), 10.0, 5.0, bg)
    img = _draw(shape, (150.7, 40.1), np.eye(2), 8.0, 4.0, img)
    found = DET.detect_all(_u8(img))
    assert len(found) == 2
    centres = sorted(tuple(d.center.round(1)) for d in found)
    assert np.allclose(centres, [(50.2, 50.6), (150.7, 40.1)], atol=0.1)


def test_otsu_separates_two_levels() -> None:
    img = np.concatenate([np.full(500, 40.0), np.full(500, 200.0)])
    assert 40 < otsu_threshold(img) <= 200
    with pytest.raises(ValueError, match="float image"):
        to_gray(np.full((3, 3), 2.0))
    with pytest.raises(ValueError):
        to_gray(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError):
        to_gray(np.full((3, 3), np.nan))


@pytest.mark.parametrize(
    "changes",
    [
        {"inner_ratio": 1.0},
        {"inner_ratio": 0.0},
        {"threshold_fractions": (0.0,)},
        {"min_outer_area": 1.0},
        {"max_outer_area_fraction": 0.0},
        {"area_ratio_tolerance": 1.0},
        {"max_center_offset": 0.0},
        {"min_axis_ratio": 0.0},
        {"fill_tolerance": float("nan")},
        {"min_contrast": 0.0},
        {"inner_ratio": True},
    ],
)
def test_invalid_detector_config_raises(changes: dict) -> None:
    with pytest.raises(ValueError):
        TagDetector(**changes)


# --------------------------------------------------------------------------- MuJoCo renders
W, H, FOVY = 752, 480, 140.0


@pytest.fixture(scope="module")
def sim():
    from slungenv.sim import Simulator

    s = Simulator(DEFAULT_PARAMS, camera_fovy=FOVY)
    yield s
    s.close()


def _tag_top(sim) -> np.ndarray:
    """Centre of the white disk's top face in the world (from the MuJoCo model)."""
    g = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, TAG_INNER_GEOM)
    return (
        sim.data.geom_xpos[g]
        + sim.data.geom_xmat[g].reshape(3, 3)[:, 2] * sim.model.geom_size[g][1]
    )


def test_rendered_tag_matches_geometric_projection(sim) -> None:
    """Detector on MuJoCo frames vs the pinhole projection of the true tag centre: <= 1 px."""
    cal = CameraCalibration.pinhole(W, H, FOVY)
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(12):
        ang, az = rng.uniform(0, math.radians(55)), rng.uniform(0, 2 * np.pi)
        p = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
        R = (
            rot_z(rng.uniform(-3, 3))
            @ rot_x(rng.uniform(-0.4, 0.4))
            @ rot_y(rng.uniform(-0.4, 0.4))
        )
        sim.reset(SlungState.from_payload(DEFAULT_PARAMS, x_L=[0.3, -0.2, 1.0], p=p, R=R))
        s = sim.state
        pix, ok = cal.project(world_to_camera(DEFAULT_PARAMS, s.x_Q, s.R, _tag_top(sim)))
        if not ok:
            continue
        det = DET.detect(sim.render("downward", W, H))
        assert det is not None
        errors.append(float(np.linalg.norm(det.center - pix)))
    assert len(errors) >= 8
    assert max(errors) <= 1.0
    assert float(np.mean(errors)) < 0.5


def test_rendered_frames_without_tag_give_no_detection(sim) -> None:
    # Quadrotor rolled 100 deg: the downward camera looks sideways, the payload is out of view.
    sim.reset(SlungState.from_payload(DEFAULT_PARAMS, x_L=[0, 0, 1.0], R=rot_x(math.radians(100))))
    assert DET.detect(sim.render("downward", W, H)) is None
    # Upside down above the floor: only the sky.
    sim.reset(SlungState.from_payload(DEFAULT_PARAMS, x_L=[0, 0, 1.0], R=rot_x(math.pi)))
    assert DET.detect(sim.render("downward", W, H)) is None
