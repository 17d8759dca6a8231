"""Detector of the circular black-and-white tag (WhyCon-like; Krajnik et al., JINT 2014).

The tag is a black disk with a concentric white disk of ``inner_ratio`` times its radius. Under
any view that is locally affine, both project to concentric-ish ellipses whose *area ratio*
stays ``inner_ratio^2``, which is what separates the tag from other dark blobs.

Pipeline (numpy + scipy.ndimage only):

1. Grey image (luminance of RGB), float.
2. Dark masks at a few thresholds: Otsu's threshold of the whole image and fixed fractions of the
   image's grey range. Several levels because the background (e.g. a checkered floor) can make
   Otsu split the background instead of tag vs background; a black tag is found by at least one.
3. Every hole of a dark mask (a bright blob enclosed by dark pixels, found with
   ``binary_fill_holes``) of plausible size is a candidate white disk. Its moment ellipse
   predicts the ring: the annulus up to ``1 / inner_ratio`` times the ellipse must be dark. The
   outer edge is then segmented with a *local* threshold halfway between the ring's grey level
   and the background just outside the predicted edge (the tag has no white margin, so the
   ring can border a dark floor: a global threshold would merge them). The dark ring component
   must not reach the window border, its filled blob must be elliptical (second-moment ellipse:
   fill and axis ratios), concentric with the white disk, and the white/filled area ratio must
   be ``inner_ratio^2`` (tolerance).
4. Sub-pixel centre: the coverage-weighted centroid of the white disk, with the coverage
   ``(I - black) / (white - black)`` measured against the tag's own black and white levels, so
   the background does not bias it and anti-aliased edge pixels count by their fraction.

Like WhyCon's, these tests are about size ratio, concentricity and ellipticity: a polygon with
the same area ratio (e.g. concentric squares) passes them at small sizes, where a digital square
and a digital ellipse cannot be told apart by their moments.

The centroid of the projected inner disk is the projection of its centre up to a perspective
bias of order ``(r_inner / distance)^2``: below 0.1 px for the default tag and camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from slungenv.params import SystemParams, finite_number

_EIGHT = np.ones((3, 3), dtype=bool)
_RING_DIRS = np.array([[np.cos(a), np.sin(a)] for a in np.arange(8) * np.pi / 4])


@dataclass(frozen=True)
class TagDetection:
    """One detected tag.

    Attributes:
        center: sub-pixel centre ``(u, v)`` [px] (column, row; pixel centres at integers).
        outer_center: centre of the outer blob's moment ellipse [px] (a consistency check).
        outer_axes: semi-axes ``(a, b)`` of the outer ellipse [px], ``a >= b``.
        area_ratio: inner / outer blob area (``inner_ratio^2`` for a perfect tag).
        quality: in (0, 1]; 1 = perfect ratio and concentricity.
        threshold: the local grey level that segmented the outer edge.
    """

    center: np.ndarray
    outer_center: np.ndarray
    outer_axes: tuple[float, float]
    area_ratio: float
    quality: float
    threshold: float

    @property
    def outer_radius(self) -> float:
        """Geometric-mean radius of the outer ellipse [px]."""
        return math.sqrt(self.outer_axes[0] * self.outer_axes[1])


def to_gray(image: np.ndarray) -> np.ndarray:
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


def otsu_threshold(gray: np.ndarray) -> float:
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


@dataclass(frozen=True)
class TagDetector:
    """Finds the tag in an image. Frozen, validated configuration.

    Attributes:
        inner_ratio: inner / outer radius of the tag (``SystemParams.tag_inner_ratio``).
        threshold_fractions: besides Otsu, dark thresholds at these fractions of the image's
            grey range ``[min, max]``.
        min_outer_area: smallest outer blob [px^2] (below this the centre is unreliable).
        max_outer_area_fraction: largest outer blob as a fraction of the image area.
        area_ratio_tolerance: accepted relative error of the inner/outer area ratio.
        max_center_offset: accepted distance between the inner and outer centres, relative to
            the outer radius.
        min_axis_ratio: smallest minor/major axis ratio of the outer ellipse (oblique views).
        fill_tolerance: accepted relative error of the outer blob's area against its moment
            ellipse (1 for a filled ellipse).
        min_contrast: smallest grey-level step between the black ring and the white disk, and
            between the ring and the background just outside it (0-255 scale).
    """

    inner_ratio: float = 0.5
    threshold_fractions: tuple[float, ...] = (0.2, 0.35, 0.5)
    min_outer_area: float = 20.0
    max_outer_area_fraction: float = 0.25
    area_ratio_tolerance: float = 0.5
    max_center_offset: float = 0.3
    min_axis_ratio: float = 0.2
    fill_tolerance: float = 0.2
    min_contrast: float = 6.0

    def __post_init__(self) -> None:
        def num(name: str) -> float:
            return finite_number(name, getattr(self, name))

        if not 0 < num("inner_ratio") < 1:
            raise ValueError(f"inner_ratio must be in (0, 1), got {self.inner_ratio!r}")
        fr = tuple(float(x) for x in np.asarray(self.threshold_fractions, dtype=float).reshape(-1))
        if not all(0 < x < 1 for x in fr):
            raise ValueError(
                f"threshold_fractions must lie in (0, 1), got {self.threshold_fractions!r}"
            )
        object.__setattr__(self, "threshold_fractions", fr)
        if not num("min_outer_area") >= 4:
            raise ValueError(f"min_outer_area must be >= 4 px, got {self.min_outer_area!r}")
        if not 0 < num("max_outer_area_fraction") <= 1:
            raise ValueError(
                f"max_outer_area_fraction must be in (0, 1], got {self.max_outer_area_fraction!r}"
            )
        for name in ("area_ratio_tolerance", "max_center_offset", "fill_tolerance"):
            if not 0 < num(name) < 1:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)!r}")
        if not num("min_contrast") > 0:
            raise ValueError(f"min_contrast must be > 0, got {self.min_contrast!r}")
        if not 0 < num("min_axis_ratio") <= 1:
            raise ValueError(f"min_axis_ratio must be in (0, 1], got {self.min_axis_ratio!r}")

    @classmethod
    def from_params(cls, params: SystemParams, **kwargs: Any) -> TagDetector:
        """A detector for the tag of ``params`` (its inner ratio)."""
        return cls(inner_ratio=params.tag_inner_ratio, **kwargs)

    # ----------------------------------------------------------------------------------------
    def detect(self, image: np.ndarray) -> TagDetection | None:
        """The best tag in the image (highest quality), or None when there is none."""
        found = self.detect_all(image)
        return found[0] if found else None

    def detect_all(self, image: np.ndarray) -> list[TagDetection]:
        """All distinct tags found, best first."""
        gray = to_gray(image)
        lo, hi = float(gray.min()), float(gray.max())
        if hi - lo < 1.0:
            return []
        # The hole of the white disk appears at any level between the ring and the white: a few
        # levels cover images whose ring and white disk are lit differently.
        levels = [otsu_threshold(gray)] + [lo + f * (hi - lo) for f in self.threshold_fractions]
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
            ell = _moment_ellipse(labels[sl] == i)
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
        ell_out = _moment_ellipse(outer)
        if ell_out is None:
            return None
        c_out, a, b, _ = ell_out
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
        )


def _moment_ellipse(mask: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray] | None:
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


__all__ = ["TagDetection", "TagDetector", "otsu_threshold", "to_gray"]
