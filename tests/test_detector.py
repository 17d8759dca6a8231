"""Tag detector: synthetic tags with known centres, false positives, MuJoCo renders."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy import ndimage

from slungenv.geometry import rot_x, rot_y, rot_z
from slungenv.model import TAG_INNER_GEOM
from slungenv.params import DEFAULT_PARAMS
from slungenv.sensors import detector as D
from slungenv.sensors.camera import CameraCalibration, world_to_camera
from slungenv.sensors.detector import TagDetection, TagDetector, otsu_threshold, to_gray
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


@pytest.mark.parametrize("phi", [0.0, 0.4, 1.3, 2.0, 2.9])
def test_outer_angle_is_the_major_axis_direction(phi: float) -> None:
    """A tag drawn with its major axis at phi (from +u towards +v): outer_angle = phi."""
    A = rot_z(phi)[:2, :2] @ np.diag([1.0, 0.6])
    img = _u8(_draw((120, 160), (80.3, 60.6), A, 14.0, 7.0, np.full((120, 160), 150.0)))
    det = DET.detect(img)
    assert det is not None and 0.0 <= det.outer_angle < math.pi
    gap = (det.outer_angle - phi + math.pi / 2) % math.pi - math.pi / 2
    assert abs(gap) < 0.02
    assert det.outer_axes[0] == pytest.approx(14.0, rel=0.03)
    assert det.outer_axes[1] == pytest.approx(8.4, rel=0.05)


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


# --------------------------------------------------------------------------- numpy reference
# The numpy + scipy.ndimage detector that the compiled kernels replaced, kept as the independent
# reference: the kernels must give the same detections (centre, outer centre, area ratio and
# local threshold to the bit where numpy's grey conversion rounds like the kernel's; axes and
# quality, which went through BLAS/LAPACK here, to 1e-12).
_EIGHT = np.ones((3, 3), dtype=bool)
_RING_DIRS = np.array([[np.cos(a), np.sin(a)] for a in np.arange(8) * np.pi / 4])


def _ref_to_gray(image: np.ndarray) -> np.ndarray:
    """Grey levels in [0, 255] (float) from a gray, RGB or RGBA image: integer types as 0-255,
    float types in [0, 1] (ValueError otherwise)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = img[..., :3].astype(float) @ np.array([0.299, 0.587, 0.114])
    elif img.ndim != 2:
        raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got shape {img.shape}")
    else:
        img = img.astype(float)
    if not np.all(np.isfinite(img)):
        raise ValueError("image must be finite")
    if np.asarray(image).dtype.kind == "f":
        if img.size and (img.min() < 0.0 or img.max() > 1.0):
            raise ValueError("a float image must have values in [0, 1] (use uint8 for 0-255)")
        img = img * 255.0
    return img


def _ref_otsu(gray: np.ndarray) -> float:
    """Otsu's threshold (maximum between-class variance) of a [0, 255] grey image."""
    hist = np.bincount(np.clip(gray, 0, 255).astype(np.intp).ravel(), minlength=256)
    p = hist.astype(float) / max(hist.sum(), 1)
    edges = np.arange(257, dtype=float)
    centers = edges[:-1] + 0.5
    w0 = np.cumsum(p)
    mu = np.cumsum(p * centers)
    mu_t = mu[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_b = (mu_t * w0 - mu) ** 2 / (w0 * (1 - w0))
    sigma_b[~np.isfinite(sigma_b)] = -1.0
    return float(edges[int(np.argmax(sigma_b)) + 1])


def _ref_moment_ellipse(mask: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray] | None:
    """Centre (u, v), semi-axes a >= b and covariance of the uniform ellipse with the mask's moments."""
    rows, cols = np.nonzero(mask)
    if rows.size < 3:
        return None
    u, v = cols.astype(float), rows.astype(float)
    cu, cv = u.mean(), v.mean()
    cov = np.cov(np.stack([u - cu, v - cv]), bias=True)
    # A pixel is a unit square: add its own second moment (1/12) so small blobs are not shrunk.
    ev = np.linalg.eigvalsh(cov + np.eye(2) / 12.0)
    if not ev[0] > 0:
        return None
    return (
        np.array([cu, cv]),
        2.0 * math.sqrt(ev[1]),
        2.0 * math.sqrt(ev[0]),
        cov + np.eye(2) / 12.0,
    )


class _NumpyReference(TagDetector):
    """The previous implementation (numpy, scipy.ndimage), same configuration fields."""

    def detect_all(self, image: np.ndarray) -> list[TagDetection]:
        """All distinct tags found, best first."""
        gray = _ref_to_gray(image)
        lo, hi = float(gray.min()), float(gray.max())
        if hi - lo < 1.0:
            return []
        # The hole of the white disk appears at any level between the ring and the white: a few
        # levels cover images whose ring and white disk are lit differently.
        levels = [_ref_otsu(gray)] + [lo + f * (hi - lo) for f in self.threshold_fractions]
        found: list[TagDetection] = []
        for t in levels:
            for det in self._candidates(gray, t):
                dup = [
                    i
                    for i, o in enumerate(found)
                    if np.linalg.norm(o.center - det.center) < 0.5 * o.outer_radius
                ]
                if not dup:
                    found.append(det)
                elif det.quality > found[dup[0]].quality:
                    found[dup[0]] = det
        found.sort(key=lambda d: -d.quality)
        return found

    def _candidates(self, gray: np.ndarray, threshold: float) -> list[TagDetection]:
        """Tags whose white disk is a hole of the dark mask at this threshold."""
        H, W = gray.shape
        # Holes = bright 4-connected components that do not reach the border (what
        # binary_fill_holes fills, found with one labelling pass, which is faster).
        labels, n = ndimage.label(gray >= threshold)
        if n == 0:
            return []
        areas = np.bincount(labels.ravel(), minlength=n + 1)
        border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
        areas[np.unique(border)] = 0  # reaches the border (label 0, the dark mask, too)
        min_inner = self.min_outer_area * self.inner_ratio**2 * (1 - self.area_ratio_tolerance)
        max_inner = self.max_outer_area_fraction * H * W * self.inner_ratio**2
        out = []
        objects = ndimage.find_objects(labels)
        for i in np.nonzero((areas >= min_inner) & (areas <= max_inner))[0]:
            sl = objects[i - 1]
            h, w = sl[0].stop - sl[0].start, sl[1].stop - sl[1].start
            if areas[i] < 0.4 * h * w:
                continue  # far from a filled ellipse (cheap test before the full one)
            ell = _ref_moment_ellipse(labels[sl] == i)
            if ell is None:
                continue
            # Cheap ring test before the full one: 8 points in the middle of the predicted ring
            # (normalised radius (1 + 1/inner_ratio) / 2 of the hole's moment ellipse) are dark.
            c, _, _, cov = ell
            L = np.linalg.cholesky(4.0 * cov)  # maps the unit circle onto the moment ellipse
            reach = 0.5 * (1.0 + 1.0 / self.inner_ratio)
            pts = c + np.array([sl[1].start, sl[0].start]) + reach * _RING_DIRS @ L.T
            pu, pv = np.rint(pts[:, 0]).astype(int), np.rint(pts[:, 1]).astype(int)
            if (
                pu.min() < 0
                or pv.min() < 0
                or pu.max() >= W
                or pv.max() >= H
                or np.any(gray[pv, pu] >= threshold)
            ):
                continue
            det = self._check_hole(gray, labels, i, sl, ell, threshold)
            if det is not None:
                out.append(det)
        return out

    def _check_hole(
        self,
        gray: np.ndarray,
        labels: np.ndarray,
        i: int,
        sl: tuple[slice, slice],
        ell: tuple[np.ndarray, float, float, np.ndarray],
        threshold: float,
    ) -> TagDetection | None:
        """Test one hole (its moment ellipse ``ell`` in crop coordinates) as the white disk of a
        tag; a local threshold segments the outer edge."""
        H, W = gray.shape
        c_hole, a_in, b_in, cov_in = ell
        c_hole = c_hole + np.array([sl[1].start, sl[0].start])
        k = 1.0 / self.inner_ratio
        half = int(math.ceil(1.8 * k * a_in)) + 2  # the window holds the tag and some background
        u0, v0 = int(round(c_hole[0])) - half, int(round(c_hole[1])) - half
        u1, v1 = u0 + 2 * half + 1, v0 + 2 * half + 1
        if u0 < 0 or v0 < 0 or u1 > W or v1 > H:
            return None  # the tag may be cut by the border: its centre would be biased
        g = gray[v0:v1, u0:u1]
        hole = labels[v0:v1, u0:u1] == i
        rows, cols = np.indices(g.shape)
        d = np.stack([cols + u0 - c_hole[0], rows + v0 - c_hole[1]], axis=-1)
        # Normalised radius: 1 on the hole's moment ellipse, k on the predicted outer edge.
        rad = np.sqrt(np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov_in), d)) / 2.0
        ring = (rad >= 1.0 + 0.3 * (k - 1)) & (rad <= k - 0.3 * (k - 1))
        outside = (rad >= k + 0.3 * (k - 1)) & (rad <= 1.8 * k)
        if ring.sum() < 4 or outside.sum() < 4:
            return None
        if np.mean(g[ring] < threshold) < 0.9:
            return None  # no dark ring of the predicted width around the hole
        black = float(np.median(g[ring]))
        ring_top = float(np.percentile(g[ring], 90))
        white = float(np.percentile(g[hole], 90))
        # The darkest background next to the tag (e.g. a dark floor square) sets the outer level.
        back = float(np.percentile(g[outside], 10))
        if back - ring_top < self.min_contrast or white - black < self.min_contrast:
            return None  # the outer edge is not visible against the background
        t_out = 0.5 * (ring_top + back)
        dark = g < t_out
        lab, _ = ndimage.label(dark, structure=_EIGHT)
        ids = lab[ring & dark]
        if ids.size == 0:
            return None
        comp = lab == np.bincount(ids).argmax()
        if comp[0, :].any() or comp[-1, :].any() or comp[:, 0].any() or comp[:, -1].any():
            return None  # the dark ring merges with dark background
        outer = ndimage.binary_fill_holes(comp)
        inner = outer & ~comp
        outer_area = float(outer.sum())
        if outer_area < self.min_outer_area or not inner.any():
            return None
        ratio = float(inner.sum()) / outer_area
        ratio_err = abs(ratio / self.inner_ratio**2 - 1.0)
        if ratio_err > self.area_ratio_tolerance:
            return None
        ell_out = _ref_moment_ellipse(outer)
        if ell_out is None:
            return None
        c_out, a, b, cov_out = ell_out
        if b / a < self.min_axis_ratio:
            return None
        fill_err = abs(outer_area / (math.pi * a * b) - 1.0)
        if fill_err > self.fill_tolerance:
            return None
        # Coverage-weighted centroid of the white disk against the tag's own black and white.
        region = ndimage.binary_dilation(inner, structure=_EIGHT, iterations=2) & outer
        w = np.clip((g - black) / (white - black), 0.0, 1.0) * region
        total = float(w.sum())
        if not total > 0:
            return None
        c_in = np.array([float((w * cols).sum()), float((w * rows).sum())]) / total
        offset = float(np.linalg.norm(c_in - c_out)) / math.sqrt(a * b)
        if offset > self.max_center_offset:
            return None
        quality = (
            (1 - ratio_err / self.area_ratio_tolerance)
            * (1 - offset / self.max_center_offset)
            * (1 - fill_err / self.fill_tolerance)
        )
        origin = np.array([u0, v0], dtype=float)
        return TagDetection(
            center=c_in + origin,
            outer_center=c_out + origin,
            outer_axes=(a, b),
            area_ratio=ratio,
            quality=max(float(quality), 1e-6),
            threshold=t_out,
            outer_angle=_ref_major_angle(cov_out),
        )


def _ref_major_angle(cov: np.ndarray) -> float:
    """Direction of the major axis (eigenvector of the largest eigenvalue), in [0, pi)."""
    _, vec = np.linalg.eigh(cov)
    return float(math.atan2(vec[1, 1], vec[0, 1]) % math.pi)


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


# --------------------------------------------------------------------------- kernels vs numpy
def _same_grey_rounding(image: np.ndarray) -> bool:
    """Whether numpy's ``rgb @ weights`` rounds like the kernel on this CPU (OpenBLAS picks its
    float kernel by CPU); the bitwise comparisons need it."""
    return bool(np.array_equal(to_gray(image), _ref_to_gray(image)))


def _assert_same_detections(found: list[TagDetection], ref: list[TagDetection], exact: bool):
    assert len(found) == len(ref)
    for d, r in zip(found, ref, strict=True):
        if exact:
            assert np.array_equal(d.center, r.center)
            assert np.array_equal(d.outer_center, r.outer_center)
            assert d.area_ratio == r.area_ratio
            assert d.threshold == r.threshold
        else:
            np.testing.assert_allclose(d.center, r.center, rtol=0, atol=1e-9)
            np.testing.assert_allclose(d.outer_center, r.outer_center, rtol=0, atol=1e-9)
            assert d.area_ratio == pytest.approx(r.area_ratio, rel=1e-12)
            assert d.threshold == pytest.approx(r.threshold, rel=1e-12)
        np.testing.assert_allclose(d.outer_axes, r.outer_axes, rtol=1e-12)
        # The orientation, on a circle of [0, pi) (a near-round blob's is ill-conditioned).
        a, b = r.outer_axes
        gap = (d.outer_angle - r.outer_angle + math.pi / 2) % math.pi - math.pi / 2
        assert abs(gap) <= 1e-9 / max((a - b) / a, 1e-6)
        assert d.quality == pytest.approx(r.quality, rel=1e-12, abs=1e-15)


def test_grey_conversion_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    w = np.array([0.299, 0.587, 0.114])
    for shape in [(480, 752, 3), (37, 101, 3), (20, 30, 4)]:
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        ref = img[..., :3].astype(float) @ w
        np.testing.assert_allclose(to_gray(img), ref, rtol=1e-15, atol=0)
        if _same_grey_rounding(img):
            assert np.array_equal(to_gray(img), ref)
    f = rng.random((20, 30, 3))
    np.testing.assert_allclose(to_gray(f), (f @ w) * 255.0, rtol=1e-15)
    g = rng.integers(0, 256, (9, 7)).astype(np.uint8)
    assert np.array_equal(to_gray(g), g.astype(float))
    with pytest.raises(ValueError, match="finite"):
        to_gray(np.full((3, 3, 3), np.inf))


@pytest.mark.parametrize("n", [*range(1, 140), 255, 256, 257, 1000, 4097, 29241])
def test_pairwise_sum_is_numpys(n: int) -> None:
    x = np.random.default_rng(n).normal(size=n) * 10.0 ** np.random.default_rng(n).uniform(-4, 4, n)
    assert D._pairwise_sum(x) == x.sum()
    assert D._pairwise_sum(x) == x.reshape(1, -1).sum()


def test_percentile_and_median_are_numpys() -> None:
    rng = np.random.default_rng(5)
    for n in [1, 2, 3, 4, 5, 10, 11, 64, 257, 3001]:
        for vals in (rng.normal(size=n), rng.integers(0, 4, n).astype(float)):  # ties
            for q in (10, 50, 90):
                assert D._percentile(vals.copy(), n, q / 100) == np.percentile(vals, q)
            assert D._median(vals.copy(), n) == np.median(vals)
            k = int(rng.integers(0, n))
            s = np.sort(vals)
            got = D._select_pair(vals.copy(), n, k)
            assert got == (s[k], s[min(k + 1, n - 1)])


def test_labelling_matches_scipy() -> None:
    rng = np.random.default_rng(9)
    for _ in range(60):
        shape = (int(rng.integers(1, 50)), int(rng.integers(1, 50)))
        g = rng.random(shape)
        t = rng.uniform(0.2, 0.8)
        ref, n_ref = ndimage.label(g >= t)
        rr, r0, r1, label, n = D._label_runs(g, t)
        lab = np.zeros(shape, dtype=np.int64)
        for r, a, b, lb in zip(rr, r0, r1, label, strict=True):
            lab[r, a:b] = lb
        assert n == n_ref and np.array_equal(lab, ref)
        ref8, n8 = ndimage.label(g < t, structure=_EIGHT)
        lab8, m8 = D._label8(g < t)
        assert m8 == n8 and np.array_equal(lab8, ref8)


def test_moment_ellipse_and_otsu_match_numpy() -> None:
    rng = np.random.default_rng(2)
    for _ in range(40):
        mask = rng.random((int(rng.integers(2, 30)), int(rng.integers(2, 30)))) < 0.5
        rows, cols = np.nonzero(mask)
        ref = _ref_moment_ellipse(mask)
        ok, cu, cv, a, b, c00, c01, c11 = D._ellipse(
            rows.size,
            int(cols.sum()),
            int(rows.sum()),
            int((cols * cols).sum()),
            int((rows * rows).sum()),
            int((rows * cols).sum()),
        )
        assert ok == (ref is not None)
        if ref is None:
            continue
        assert (cu, cv) == tuple(ref[0])  # exact: integer sums
        np.testing.assert_allclose([a, b], ref[1:3], rtol=1e-12)
        np.testing.assert_allclose([[c00, c01], [c01, c11]], ref[3], rtol=1e-12, atol=1e-15)
    for _ in range(10):
        g = rng.uniform(0, 255, int(rng.integers(10, 5000))) * rng.uniform(0.1, 1)
        assert otsu_threshold(g) == _ref_otsu(g)
    with pytest.raises(ValueError, match="empty"):
        otsu_threshold(np.zeros(0))


def test_synthetic_detections_match_the_numpy_reference() -> None:
    rng = np.random.default_rng(4)
    ref_det = _NumpyReference(inner_ratio=0.5)
    shape = (120, 160)
    for seed in range(8):
        c = (rng.uniform(30, 130), rng.uniform(30, 90))
        r_out = rng.uniform(4.0, 16.0)
        A = rot_z(rng.uniform(0, np.pi))[:2, :2] @ np.diag([1.0, rng.uniform(0.4, 1.0)])
        bg = _checker(shape, int(rng.integers(7, 30)), rng.uniform(40, 120), rng.uniform(120, 220))
        img = _u8(_draw(shape, c, A, r_out, 0.5 * r_out, bg) + rng.normal(0, 3.0, shape))
        if seed % 2:
            img = _u8(
                _draw(shape, (c[0] * 0.5, c[1] * 0.5), np.eye(2), 6.0, 3.0, img.astype(float))
            )
        rgb = np.repeat(img[..., None], 3, axis=2)
        found, ref = DET.detect_all(rgb), ref_det.detect_all(rgb)
        assert found  # the tag is there
        _assert_same_detections(found, ref, exact=_same_grey_rounding(rgb))
    for name, img in _no_tag_images().items():
        assert ref_det.detect(_u8(img)) is None, name


def test_rendered_detections_match_the_numpy_reference(sim) -> None:
    """MuJoCo frames (checkered floor, tilted views): the kernels find what numpy found."""
    ref_det = _NumpyReference.from_params(DEFAULT_PARAMS)
    rng = np.random.default_rng(21)
    n_found = 0
    for _ in range(6):
        ang, az = rng.uniform(0, math.radians(60)), rng.uniform(0, 2 * np.pi)
        p = np.array([math.sin(ang) * math.cos(az), math.sin(ang) * math.sin(az), -math.cos(ang)])
        R = rot_z(rng.uniform(-3, 3)) @ rot_x(rng.uniform(-0.5, 0.5))
        sim.reset(SlungState.from_payload(DEFAULT_PARAMS, x_L=[0.3, -0.2, 1.0], p=p, R=R))
        img = sim.render("downward", W, H)
        found, ref = DET.detect_all(img), ref_det.detect_all(img)
        _assert_same_detections(found, ref, exact=_same_grey_rounding(img))
        n_found += bool(found)
    assert n_found >= 4
