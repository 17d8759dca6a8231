"""Detector of the circular black-and-white tag (WhyCon-like; Krajnik et al., JINT 2014).

The tag is a black disk with a concentric white disk of ``inner_ratio`` times its radius. Under
any view that is locally affine, both project to concentric-ish ellipses whose *area ratio*
stays ``inner_ratio^2``, which is what separates the tag from other dark blobs.

Pipeline (compiled numba kernels below; one pass over the frame per threshold, the per-blob
tests only on the few blobs that reach them):

1. Grey image (luminance of RGB), float.
2. Dark masks at a few thresholds: Otsu's threshold of the whole image and fixed fractions of the
   image's grey range. Several levels because the background (e.g. a checkered floor) can make
   Otsu split the background instead of tag vs background; a black tag is found by at least one.
3. Every hole of a dark mask (a bright 4-connected blob that does not reach the image border,
   what ``binary_fill_holes`` would fill; labelled run by run, its moments summed exactly in
   integers) of plausible size is a candidate white disk. Its moment ellipse predicts the ring:
   the annulus up to ``1 / inner_ratio`` times the ellipse must be dark. The outer edge is then
   segmented with a *local* threshold halfway between the ring's grey level and the background
   just outside the predicted edge (the tag has no white margin, so the ring can border a dark
   floor: a global threshold would merge them). The dark ring component (8-connected) must not
   reach the window border, its filled blob must be elliptical (second-moment ellipse: fill and
   axis ratios), concentric with the white disk, and the white/filled area ratio must be
   ``inner_ratio^2`` (tolerance).
4. Sub-pixel centre: the coverage-weighted centroid of the white disk, with the coverage
   ``(I - black) / (white - black)`` measured against the tag's own black and white levels, so
   the background does not bias it and anti-aliased edge pixels count by their fraction.

Like WhyCon's, these tests are about size ratio, concentricity and ellipticity: a polygon with
the same area ratio (e.g. concentric squares) passes them at small sizes, where a digital square
and a digital ellipse cannot be told apart by their moments.

The centroid of the projected inner disk is the projection of its centre up to a perspective
bias of order ``(r_inner / distance)^2``: below 0.1 px for the default tag and camera.

Rounding: the kernels reproduce the numpy/scipy pipeline they replaced (kept in
``tests/test_detector.py`` as the reference) operation for operation where the result feeds the
centre or a threshold: the grey level rounds like numpy's ``rgb @ weights`` on OpenBLAS (the
green product first, red and blue fused multiply-adds), percentiles and medians are numpy's
``linear`` ones, sums of many terms are numpy's pairwise sums, and labels are numbered in raster
order like ``scipy.ndimage.label``. So the centre, the outer centre, the area ratio and the
threshold are the reference's to the bit; the second moments are exact integer sums (numpy
went through BLAS) and the 2x2 eigenvalues and inverse closed-form (LAPACK before), so the axes
and the quality may differ from the reference's in the last bits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from slungenv.fma import fma
from slungenv.params import SystemParams, finite_number

_RING_DIRS = np.array([[np.cos(a), np.sin(a)] for a in np.arange(8) * np.pi / 4])
_LUMA = (0.299, 0.587, 0.114)


# ------------------------------------------------------------------------------------ kernels
@numba.njit(cache=True, no_cfunc_wrapper=True)
def _rgb_to_gray(img, w0, w1, w2):
    """Luminance of the first 3 channels of an (H, W, C) image; rounds like numpy's
    ``img[..., :3].astype(float) @ (w0, w1, w2)`` on OpenBLAS's FMA kernels."""
    H, W, _ = img.shape
    out = np.empty((H, W))
    for r in range(H):
        for c in range(W):
            t = float(img[r, c, 1]) * w1
            t = fma(float(img[r, c, 0]), w0, t)
            out[r, c] = fma(float(img[r, c, 2]), w2, t)
    return out


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _gray_stats(flat):
    """Minimum, maximum and the 256-bin histogram of ``clip(g, 0, 255)`` truncated to integers
    (of finite values). Four running extremes break the dependency chain."""
    n = flat.size
    lo0 = lo1 = lo2 = lo3 = flat[0]
    hi0 = hi1 = hi2 = hi3 = flat[0]
    m = n - n % 4
    for i in range(0, m, 4):
        lo0, hi0 = min(lo0, flat[i]), max(hi0, flat[i])
        lo1, hi1 = min(lo1, flat[i + 1]), max(hi1, flat[i + 1])
        lo2, hi2 = min(lo2, flat[i + 2]), max(hi2, flat[i + 2])
        lo3, hi3 = min(lo3, flat[i + 3]), max(hi3, flat[i + 3])
    for i in range(m, n):
        lo0, hi0 = min(lo0, flat[i]), max(hi0, flat[i])
    bins = np.empty(n, dtype=np.uint8)
    for i in range(n):
        bins[i] = np.uint8(min(max(flat[i], 0.0), 255.0))
    # Eight interleaved histograms: neighbouring pixels share a bin, and one counter would make
    # every increment wait for the previous one.
    sub = np.zeros(8 * 256, dtype=np.int64)
    m = n - n % 8
    for i in range(0, m, 8):
        for j in range(8):
            sub[j * 256 + bins[i + j]] += 1
    for i in range(m, n):
        sub[bins[i]] += 1
    hist = np.zeros(256, dtype=np.int64)
    for j in range(8):
        for b in range(256):
            hist[b] += sub[j * 256 + b]
    return min(min(lo0, lo1), min(lo2, lo3)), max(max(hi0, hi1), max(hi2, hi3)), hist


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _otsu_from_hist(hist):
    """Otsu's threshold from a 256-bin histogram: the upper edge of the bin maximising the
    between-class variance (first maximum; undefined classes count as -1)."""
    total = 0
    for i in range(256):
        total += hist[i]
    total = max(total, 1)
    mu_t = 0.0
    for i in range(256):  # the cumulative sums, in order, as np.cumsum
        mu_t += (hist[i] / total) * (i + 0.5)
    w0 = 0.0
    mu = 0.0
    best = -np.inf
    arg = 0
    for i in range(256):
        p = hist[i] / total
        w0 += p
        mu += p * (i + 0.5)
        num = mu_t * w0 - mu
        den = w0 * (1.0 - w0)
        s = (num * num) / den if den != 0.0 else -1.0
        if not math.isfinite(s):
            s = -1.0
        if s > best:
            best = s
            arg = i
    return float(arg + 1)


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _block_sum(a, lo, n):
    """numpy's sum of ``a[lo:lo + n]`` for ``n <= 128``: 8 accumulators, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    m = n - n % 8
    while i < m:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _pairwise_sum(a):
    """numpy's pairwise summation of the 1-D ``a`` (blocks of up to 128 terms, halves above,
    the lower half a multiple of 8), so a sum rounds like ``ndarray.sum``. The recursion runs
    on an explicit stack (numba's cache cannot reload a recursive function)."""
    lo_s = np.empty(64, dtype=np.int64)
    n_s = np.empty(64, dtype=np.int64)
    state = np.zeros(64, dtype=np.int64)  # 0: descend left, 1: descend right, 2: combine
    vals = np.empty(64)
    lo_s[0], n_s[0], state[0] = 0, a.size, 0
    top, nv = 1, 0
    while top > 0:
        i = top - 1
        lo, n = lo_s[i], n_s[i]
        if n <= 128:
            vals[nv] = _block_sum(a, lo, n)
            nv += 1
            top -= 1
            continue
        n2 = n // 2
        n2 -= n2 % 8
        if state[i] == 0:
            state[i] = 1
            lo_s[top], n_s[top], state[top] = lo, n2, 0
            top += 1
        elif state[i] == 1:
            state[i] = 2
            lo_s[top], n_s[top], state[top] = lo + n2, n - n2, 0
            top += 1
        else:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            top -= 1
    return vals[0]


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _select_pair(buf, n, k):
    """The ``k``-th and ``(k+1)``-th smallest of ``buf[:n]`` (the second is the first when
    ``k = n - 1``); reorders ``buf``. Three-way quickselect: grey levels repeat a lot."""
    lo, hi = 0, n - 1
    while lo < hi:
        a, b, c = buf[lo], buf[(lo + hi) >> 1], buf[hi]
        pivot = max(min(a, b), min(max(a, b), c))  # median of three
        lt, i, gt = lo, lo, hi
        while i <= gt:
            x = buf[i]
            if x < pivot:
                buf[i] = buf[lt]
                buf[lt] = x
                lt += 1
                i += 1
            elif x > pivot:
                buf[i] = buf[gt]
                buf[gt] = x
                gt -= 1
            else:
                i += 1
        if k < lt:
            hi = lt - 1
        elif k > gt:
            lo = gt + 1
        else:
            break
    vk = buf[k]
    vn = vk
    if k + 1 < n:
        vn = buf[k + 1]
        for i in range(k + 2, n):  # everything right of k is >= buf[k]
            vn = min(vn, buf[i])
    return vk, vn


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _percentile(buf, n, q):
    """numpy's ``percentile(buf[:n], 100 q)`` (method ``linear``); reorders ``buf``."""
    vi = (n - 1) * q
    if vi >= n - 1:
        return _select_pair(buf, n, n - 1)[0]
    prev = math.floor(vi)
    a, b = _select_pair(buf, n, int(prev))
    g = vi - prev
    d = b - a
    if g >= 0.5:
        return b - d * (1 - g)
    return a + d * g


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _median(buf, n):
    """numpy's ``median(buf[:n])``; reorders ``buf``."""
    if n % 2 == 1:
        return _select_pair(buf, n, (n - 1) // 2)[0]
    a, b = _select_pair(buf, n, n // 2 - 1)
    return (a + b) / 2.0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _central(n, s, t, st):
    """``sum (x - mean x)(y - mean y) / n`` from the integer sums ``s = sum x``, ``t = sum y``,
    ``st = sum x y`` (x, y >= 0): the integer part of ``s t / n`` is split off exactly."""
    qs = s // n
    rs = s - qs * n
    qt = t // n
    rt = t - qt * n
    j = st - qs * t - rs * qt  # = st - s t / n + rs rt / n, an exact integer
    return (float(j) - float(rs * rt) / n) / n


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _ellipse(n, su, sv, suu, svv, suv):
    """Uniform ellipse with the moments of ``n`` unit pixels (integer sums of their column u
    and row v, all >= 0): centre, semi-axes ``a >= b`` and covariance, ``ok`` False when
    degenerate. A pixel is a unit square: its own second moment (1/12) is added, so small
    blobs are not shrunk."""
    cu = su / n
    cv = sv / n
    c00 = _central(n, su, su, suu) + 1.0 / 12.0
    c01 = _central(n, su, sv, suv) + 0.0
    c11 = _central(n, sv, sv, svv) + 1.0 / 12.0
    m = 0.5 * (c00 + c11)
    d = 0.5 * (c00 - c11)
    rad = math.sqrt(d * d + c01 * c01)
    ev0 = m - rad
    ev1 = m + rad
    ok = n >= 3 and ev0 > 0
    a = 2.0 * math.sqrt(ev1) if ok else 0.0
    b = 2.0 * math.sqrt(ev0) if ok else 0.0
    return ok, cu, cv, a, b, c00, c01, c11


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _find(parent, a):
    """Root of ``a`` (path halving)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _label_runs(gray, t):
    """4-connected components of ``gray >= t`` as horizontal runs.

    Returns the runs (row, first column, end column), each run's component label (1.., numbered
    by first pixel in raster order, as ``scipy.ndimage.label``) and the label count.
    """
    H, W = gray.shape
    cap = H * ((W + 1) // 2)  # the most runs a mask can have (pages are touched as used)
    rr = np.empty(cap, dtype=np.int64)
    r0 = np.empty(cap, dtype=np.int64)
    r1 = np.empty(cap, dtype=np.int64)
    parent = np.empty(cap, dtype=np.int64)
    edges = np.empty(W + 1, dtype=np.int64)
    nr = 0
    prev_lo = 0
    prev_hi = 0
    for r in range(H):
        # The row's edges (where the mask changes), without a branch per pixel.
        row = gray[r]
        prev = False
        ne = 0
        for c in range(W):
            b = row[c] >= t
            edges[ne] = c
            ne += b != prev
            prev = b
        if prev:
            edges[ne] = W
            ne += 1
        cur_lo = nr
        for j in range(0, ne, 2):
            rr[nr] = r
            r0[nr] = edges[j]
            r1[nr] = edges[j + 1]
            parent[nr] = nr
            nr += 1
        # Union with the runs of the row above that share a column (4-connectivity); the root
        # of a component is its first run.
        j = prev_lo
        for i in range(cur_lo, nr):
            while j < prev_hi and r1[j] <= r0[i]:
                j += 1
            jj = j
            while jj < prev_hi and r0[jj] < r1[i]:
                a = _find(parent, i)
                b = _find(parent, jj)
                if a < b:
                    parent[b] = a
                elif b < a:
                    parent[a] = b
                jj += 1
        prev_lo = cur_lo
        prev_hi = nr
    label = np.empty(nr, dtype=np.int64)
    n = 0
    for i in range(nr):
        a = _find(parent, i)
        if a == i:
            n += 1
            label[i] = n
        else:
            label[i] = label[a]
    return rr[:nr], r0[:nr], r1[:nr], label, n


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _label8(mask):
    """8-connected components of a 2-D bool mask, labels 1.. in raster order of first pixel."""
    S0, S1 = mask.shape
    parent = np.empty(S0 * S1, dtype=np.int64)
    for r in range(S0):
        for c in range(S1):
            if not mask[r, c]:
                continue
            i = r * S1 + c
            parent[i] = i
            for dr, dc in ((-1, -1), (-1, 0), (-1, 1), (0, -1)):
                rn, cn = r + dr, c + dc
                if 0 <= rn and 0 <= cn < S1 and mask[rn, cn]:
                    a = _find(parent, i)
                    b = _find(parent, rn * S1 + cn)
                    if a < b:
                        parent[b] = a
                    elif b < a:
                        parent[a] = b
    lab = np.zeros((S0, S1), dtype=np.int64)
    n = 0
    for r in range(S0):
        for c in range(S1):
            if mask[r, c]:
                i = r * S1 + c
                a = _find(parent, i)
                if a == i:
                    n += 1
                    lab[r, c] = n
                else:
                    lab[r, c] = lab[a // S1, a % S1]
    return lab, n


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _radius(du, dv, m):
    """Normalised radius ``sqrt(d^T M d) / 2`` of the offset ``(du, dv)`` for the inverse
    covariance ``m = (M00, M01, M11)``: 1 on the moment ellipse."""
    return math.sqrt(du * (m[0] * du + m[1] * dv) + dv * (m[1] * du + m[2] * dv)) / 2.0


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _zone_values(g, u0, v0, cu, cv, m, c00, c11, lo, hi, threshold):
    """The values of the window ``g`` (origin ``(u0, v0)`` in the image) whose normalised radius
    about ``(cu, cv)`` is in ``[lo, hi]`` (in ``buf[:n]``), their count ``n`` and how many are
    below ``threshold``. Only the box of the ``hi`` ellipse (half-widths ``2 hi sqrt(c00)``,
    ``2 hi sqrt(c11)``, plus a pixel) is visited."""
    S0, S1 = g.shape
    eu = 2.0 * hi * math.sqrt(c00) + 1.0
    ev = 2.0 * hi * math.sqrt(c11) + 1.0
    r_lo = max(int(math.floor(cv - v0 - ev)), 0)
    r_hi = min(int(math.ceil(cv - v0 + ev)) + 1, S0)
    c_lo = max(int(math.floor(cu - u0 - eu)), 0)
    c_hi = min(int(math.ceil(cu - u0 + eu)) + 1, S1)
    buf = np.empty(max(r_hi - r_lo, 0) * max(c_hi - c_lo, 0) + 1)  # + 1: the branch-free write
    n = 0
    n_below = 0
    for r in range(r_lo, r_hi):
        dv = float(r + v0) - cv
        # Branch-free: every value is written, the count moves on only for those in the zone.
        for c in range(c_lo, c_hi):
            rad = _radius(float(c + u0) - cu, dv, m)
            x = g[r, c]
            inside = lo <= rad <= hi
            buf[n] = x
            n += inside
            n_below += inside and x < threshold
    return buf, n, n_below


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _check_hole(gray, threshold, cu, cv, a_in, c00, c01, c11, rr, r0, r1, hole, p, out):
    """Test one hole (centre ``(cu, cv)``, moment ellipse ``a_in``, ``c..``; its runs
    ``hole`` of the runs ``rr, r0, r1``) as the white disk of a tag; a local threshold segments the outer edge. Writes
    the detection into ``out`` and returns True, or False.

    ``p``: k = 1 / inner_ratio, the ring and outside bounds in normalised radius (1 on the
    hole's ellipse), inner_ratio^2, min_outer_area, area_ratio_tolerance, max_center_offset,
    min_axis_ratio, fill_tolerance, min_contrast.
    """
    k, ring_lo, ring_hi, out_lo, out_hi = p[0], p[1], p[2], p[3], p[4]
    r2, min_area, ratio_tol, max_off, min_axis, fill_tol, min_contrast = (
        p[5],
        p[6],
        p[7],
        p[8],
        p[9],
        p[10],
        p[11],
    )
    H, W = gray.shape
    half = int(math.ceil(1.8 * k * a_in)) + 2  # the window holds the tag and some background
    u0 = int(np.rint(cu)) - half
    v0 = int(np.rint(cv)) - half
    S = 2 * half + 1
    if u0 < 0 or v0 < 0 or u0 + S > W or v0 + S > H:
        return False  # the tag may be cut by the border: its centre would be biased
    g = gray[v0 : v0 + S, u0 : u0 + S]
    det = c00 * c11 - c01 * c01
    m = (c11 / det, -c01 / det, c00 / det)  # inverse covariance
    # Normalised radius: 1 on the hole's moment ellipse, k on the predicted outer edge. The ring
    # first (its box is a quarter of the window): most holes fail there or at the contrast.
    ring_vals, n_ring, n_ring_dark = _zone_values(
        g, u0, v0, cu, cv, m, c00, c11, ring_lo, ring_hi, threshold
    )
    if n_ring < 4:
        return False
    if n_ring_dark / n_ring < 0.9:
        return False  # no dark ring of the predicted width around the hole
    n_hole = 0
    for i in hole:
        n_hole += r1[i] - r0[i]
    hole_vals = np.empty(n_hole)
    n_hole = 0
    for i in hole:  # the hole's pixels inside the window
        r = rr[i] - v0
        if 0 <= r < S:
            for c in range(max(r0[i] - u0, 0), min(r1[i] - u0, S)):
                hole_vals[n_hole] = g[r, c]
                n_hole += 1
    if n_hole == 0:
        return False
    black = _median(ring_vals, n_ring)
    white = _percentile(hole_vals, n_hole, 0.9)
    if white - black < min_contrast:
        return False  # no white disk in a black ring (before the outside, the largest zone)
    out_vals, n_out, _ = _zone_values(g, u0, v0, cu, cv, m, c00, c11, out_lo, out_hi, threshold)
    if n_out < 4:
        return False
    ring_top = _percentile(ring_vals, n_ring, 0.9)
    # The darkest background next to the tag (e.g. a dark floor square) sets the outer level.
    back = _percentile(out_vals, n_out, 0.1)
    if back - ring_top < min_contrast:
        return False  # the outer edge is not visible against the background
    t_out = 0.5 * (ring_top + back)
    dark = np.empty((S, S), dtype=np.bool_)
    for r in range(S):
        for c in range(S):
            dark[r, c] = g[r, c] < t_out
    lab, n_lab = _label8(dark)
    votes = np.zeros(n_lab + 1, dtype=np.int64)
    for r in range(S):
        for c in range(S):
            if (
                dark[r, c]
                and ring_lo <= _radius(float(c + u0) - cu, float(r + v0) - cv, m) <= ring_hi
            ):
                votes[lab[r, c]] += 1
    best = 0
    for i in range(1, n_lab + 1):  # the ring's component: most ring pixels, lowest label on ties
        if votes[i] > votes[best]:
            best = i
    if best == 0:
        return False
    for i in range(S):
        if lab[0, i] == best or lab[S - 1, i] == best or lab[i, 0] == best or lab[i, S - 1] == best:
            return False  # the dark ring merges with dark background
    # Fill the ring's holes: what the background cannot reach from the border (4-connected).
    reached = np.zeros((S, S), dtype=np.bool_)
    stack = np.empty(S * S, dtype=np.int64)
    top = 0
    for i in range(S):
        for r, c in ((0, i), (S - 1, i), (i, 0), (i, S - 1)):
            if lab[r, c] != best and not reached[r, c]:
                reached[r, c] = True
                stack[top] = r * S + c
                top += 1
    while top > 0:
        top -= 1
        r, c = stack[top] // S, stack[top] % S
        for rn, cn in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= rn < S and 0 <= cn < S and not reached[rn, cn] and lab[rn, cn] != best:
                reached[rn, cn] = True
                stack[top] = rn * S + cn
                top += 1
    n_outer = 0
    n_inner = 0
    su = sv = suu = svv = suv = 0
    for r in range(S):
        for c in range(S):
            if not reached[r, c]:
                n_outer += 1
                n_inner += lab[r, c] != best
                su += c
                sv += r
                suu += c * c
                svv += r * r
                suv += r * c
    outer_area = float(n_outer)
    if outer_area < min_area or n_inner == 0:
        return False
    ratio = n_inner / outer_area
    ratio_err = abs(ratio / r2 - 1.0)
    if ratio_err > ratio_tol:
        return False
    ok, cou, cov, a, b, o00, o01, o11 = _ellipse(n_outer, su, sv, suu, svv, suv)
    if not ok or b / a < min_axis:
        return False
    fill_err = abs(outer_area / (math.pi * a * b) - 1.0)
    if fill_err > fill_tol:
        return False
    # Coverage-weighted centroid of the white disk against the tag's own black and white, over
    # the white disk dilated by 2 px (5 x 5 square) inside the outer blob.
    grow = np.zeros((S, S), dtype=np.bool_)
    for r in range(S):
        for c in range(S):
            if not reached[r, c] and lab[r, c] != best:
                for cn in range(max(c - 2, 0), min(c + 3, S)):
                    grow[r, cn] = True
    w = np.zeros((3, S * S))  # the weight and its first moments, summed as numpy would
    for r in range(S):
        for c in range(S):
            if reached[r, c]:
                continue
            hit = False
            for rn in range(max(r - 2, 0), min(r + 3, S)):
                hit = hit or grow[rn, c]
            if hit:
                x = min(max((g[r, c] - black) / (white - black), 0.0), 1.0)
                w[0, r * S + c] = x
                w[1, r * S + c] = x * c
                w[2, r * S + c] = x * r
    sums = np.empty(3)
    for j in range(3):  # one call site: the summation is compiled once
        sums[j] = _pairwise_sum(w[j])
    total = sums[0]
    if not total > 0:
        return False
    cx = sums[1] / total
    cy = sums[2] / total
    offset = math.sqrt((cx - cou) ** 2 + (cy - cov) ** 2) / math.sqrt(a * b)
    if offset > max_off:
        return False
    quality = (1 - ratio_err / ratio_tol) * (1 - offset / max_off) * (1 - fill_err / fill_tol)
    out[0] = cx + u0
    out[1] = cy + v0
    out[2] = cou + u0
    out[3] = cov + v0
    out[4] = a
    out[5] = b
    out[6] = ratio
    out[7] = max(quality, 1e-6)
    out[8] = t_out
    angle = 0.5 * math.atan2(2.0 * o01, o00 - o11)  # the major axis, from +u towards +v
    out[9] = angle + math.pi if angle < 0.0 else (angle - math.pi if angle >= math.pi else angle)
    return True


@numba.njit(cache=True, no_cfunc_wrapper=True)
def _candidates(gray, threshold, min_inner, max_inner, reach, dirs, p):
    """Tags whose white disk is a hole of the dark mask ``gray < threshold``: one row per tag
    (centre u, v, outer centre u, v, axes a, b, area ratio, quality, local threshold, major
    axis angle), in label order."""
    H, W = gray.shape
    rr, r0, r1, label, n = _label_runs(gray, threshold)
    area = np.zeros(n + 1, dtype=np.int64)
    rmin = np.empty(n + 1, dtype=np.int64)
    rmax = np.empty(n + 1, dtype=np.int64)
    cmin = np.empty(n + 1, dtype=np.int64)
    cmax = np.empty(n + 1, dtype=np.int64)
    for lb in range(n + 1):
        rmin[lb], rmax[lb], cmin[lb], cmax[lb] = H, -1, W, -1
    border = np.zeros(n + 1, dtype=np.bool_)
    for i in range(rr.size):
        lb, r, c0, c1 = label[i], rr[i], r0[i], r1[i]
        area[lb] += c1 - c0
        rmin[lb] = min(rmin[lb], r)
        rmax[lb] = max(rmax[lb], r)
        cmin[lb] = min(cmin[lb], c0)
        cmax[lb] = max(cmax[lb], c1 - 1)
        if r == 0 or r == H - 1 or c0 == 0 or c1 == W:
            border[lb] = True  # reaches the border: not a hole
    keep = np.zeros(n + 1, dtype=np.bool_)
    for lb in range(1, n + 1):
        h, w = rmax[lb] - rmin[lb] + 1, cmax[lb] - cmin[lb] + 1
        # Far from a filled ellipse (cheap test before the full one) or of implausible size.
        keep[lb] = not border[lb] and min_inner <= area[lb] <= max_inner and area[lb] >= 0.4 * h * w
    # Runs of the kept holes grouped by label (counting sort), with integer moments in the
    # hole's bounding-box coordinates.
    start = np.zeros(n + 2, dtype=np.int64)
    for i in range(rr.size):
        if keep[label[i]]:
            start[label[i] + 1] += 1
    for lb in range(n + 1):
        start[lb + 1] += start[lb]
    fill = start.copy()
    order = np.empty(start[n + 1], dtype=np.int64)
    su = np.zeros(n + 1, dtype=np.int64)
    sv = np.zeros(n + 1, dtype=np.int64)
    suu = np.zeros(n + 1, dtype=np.int64)
    svv = np.zeros(n + 1, dtype=np.int64)
    suv = np.zeros(n + 1, dtype=np.int64)
    for i in range(rr.size):
        lb = label[i]
        if not keep[lb]:
            continue
        order[fill[lb]] = i
        fill[lb] += 1
        v = rr[i] - rmin[lb]
        a, b = r0[i] - cmin[lb], r1[i] - cmin[lb]  # columns a .. b - 1
        m = b - a
        s1 = (a + b - 1) * m // 2
        s2 = ((b - 1) * b * (2 * b - 1) - (a - 1) * a * (2 * a - 1)) // 6
        su[lb] += s1
        sv[lb] += v * m
        suu[lb] += s2
        svv[lb] += v * v * m
        suv[lb] += v * s1
    n_keep = 0
    for lb in range(1, n + 1):
        n_keep += keep[lb]
    res = np.empty((n_keep, 10))
    found = 0
    for lb in range(1, n + 1):
        if not keep[lb]:
            continue
        ok, cu, cv, a_in, _, c00, c01, c11 = _ellipse(
            area[lb], su[lb], sv[lb], suu[lb], svv[lb], suv[lb]
        )
        if not ok:
            continue
        cu += cmin[lb]
        cv += rmin[lb]
        # Cheap ring test before the full one: 8 points in the middle of the predicted ring
        # (normalised radius (1 + 1/inner_ratio) / 2 of the hole's moment ellipse) are dark.
        l00 = math.sqrt(4.0 * c00)  # Cholesky factor of 4 cov: the unit circle -> the ellipse
        l10 = 4.0 * c01 / l00
        l11 = math.sqrt(4.0 * c11 - l10 * l10)
        pu = np.empty(8, dtype=np.int64)
        pv = np.empty(8, dtype=np.int64)
        inside = True
        for j in range(8):
            d0, d1 = reach * dirs[j, 0], reach * dirs[j, 1]
            pu[j] = int(np.rint(cu + (d0 * l00 + d1 * 0.0)))
            pv[j] = int(np.rint(cv + (d0 * l10 + d1 * l11)))
            inside = inside and 0 <= pu[j] < W and 0 <= pv[j] < H
        if not inside:
            continue
        lit = False
        for j in range(8):
            lit = lit or gray[pv[j], pu[j]] >= threshold
        if lit:
            continue
        hole = order[start[lb] : start[lb + 1]]
        if _check_hole(
            gray, threshold, cu, cv, a_in, c00, c01, c11, rr, r0, r1, hole, p, res[found]
        ):
            found += 1
    return res[:found]


def to_gray(image: np.ndarray) -> np.ndarray:
    """Grey levels in [0, 255] (float) from a gray, RGB or RGBA image: integer types as 0-255,
    float types in [0, 1] (ValueError otherwise)."""
    src = np.asarray(image)
    if src.ndim == 3 and src.shape[2] in (3, 4):
        # uint8 (renders) straight into the kernel; anything else through float64 (exact for
        # the integer types), so the kernel has two specialisations.
        img = src if src.dtype == np.uint8 else src.astype(np.float64)
        gray = _rgb_to_gray(np.ascontiguousarray(img), *_LUMA)
    elif src.ndim != 2:
        raise ValueError(f"image must be (H, W), (H, W, 3) or (H, W, 4), got shape {src.shape}")
    else:
        gray = src.astype(float)
    if src.dtype.kind not in "ub" and not np.all(np.isfinite(gray)):
        raise ValueError("image must be finite")
    if src.dtype.kind == "f":
        if gray.size and (gray.min() < 0.0 or gray.max() > 1.0):
            raise ValueError("a float image must have values in [0, 1] (use uint8 for 0-255)")
        gray = gray * 255.0
    return gray


def _flat(gray: np.ndarray) -> np.ndarray:
    """``gray`` as a 1-D float64 array (a view when it is one already)."""
    flat = np.ascontiguousarray(gray, dtype=np.float64).reshape(-1)
    if flat.size == 0:
        raise ValueError("the grey image is empty")
    if not np.all(np.isfinite(flat)):
        raise ValueError("the grey image must be finite")
    return flat


def otsu_threshold(gray: np.ndarray) -> float:
    """Otsu's threshold (maximum between-class variance) of a [0, 255] grey image."""
    return _otsu_from_hist(_gray_stats(_flat(gray))[2])


@dataclass(frozen=True)
class TagDetection:
    """One detected tag.

    Attributes:
        center: sub-pixel centre ``(u, v)`` [px] (column, row; pixel centres at integers).
        outer_center: centre of the outer blob's moment ellipse [px] (a consistency check).
        outer_axes: semi-axes ``(a, b)`` of the outer ellipse [px], ``a >= b``.
        outer_angle: direction of the outer ellipse's major axis [rad], from +u towards +v, in
            ``[0, pi)`` (from the blob's moment covariance; arbitrary for a circle). None when
            not computed (a detection built by hand).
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
    outer_angle: float | None = None

    @property
    def outer_radius(self) -> float:
        """Geometric-mean radius of the outer ellipse [px]."""
        return math.sqrt(self.outer_axes[0] * self.outer_axes[1])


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
        gray = to_gray(image)  # C-contiguous float64, validated
        H, W = gray.shape
        if gray.size == 0:
            raise ValueError(f"image is empty (shape {np.shape(image)})")
        lo, hi, hist = _gray_stats(gray.reshape(-1))
        if hi - lo < 1.0:
            return []
        # The hole of the white disk appears at any level between the ring and the white: a few
        # levels cover images whose ring and white disk are lit differently.
        levels = [_otsu_from_hist(hist)] + [lo + f * (hi - lo) for f in self.threshold_fractions]
        r2 = self.inner_ratio**2
        k = 1.0 / self.inner_ratio
        p = np.array(
            [
                k,
                1.0 + 0.3 * (k - 1),  # the ring, in normalised radius of the hole's ellipse
                k - 0.3 * (k - 1),
                k + 0.3 * (k - 1),  # the background just outside the predicted edge
                1.8 * k,
                r2,
                self.min_outer_area,
                self.area_ratio_tolerance,
                self.max_center_offset,
                self.min_axis_ratio,
                self.fill_tolerance,
                self.min_contrast,
            ],
            dtype=float,
        )
        min_inner = self.min_outer_area * r2 * (1 - self.area_ratio_tolerance)
        max_inner = self.max_outer_area_fraction * H * W * r2
        reach = 0.5 * (1.0 + 1.0 / self.inner_ratio)
        found: list[TagDetection] = []
        for t in levels:
            rows = _candidates(gray, float(t), min_inner, max_inner, reach, _RING_DIRS, p)
            for row in rows:
                det = TagDetection(
                    center=row[0:2].copy(),
                    outer_center=row[2:4].copy(),
                    outer_axes=(float(row[4]), float(row[5])),
                    area_ratio=float(row[6]),
                    quality=float(row[7]),
                    threshold=float(row[8]),
                    outer_angle=float(row[9]),
                )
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


__all__ = ["TagDetection", "TagDetector", "otsu_threshold", "to_gray"]
