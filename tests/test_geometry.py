"""SO(3) kernels of :mod:`slungenv.geometry` against independent references: the former numpy
implementation (kept here as the reference), exact rational arithmetic for the fused dot product,
the group properties and the derivative of the exponential."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from numpy_order import matrix_products_fused

from slungenv.fma import dot3, fma
from slungenv.geometry import (
    expm_so3,
    expm_so3_kernel,
    geodesic,
    hat,
    logm_so3,
    propagate_attitude,
    propagate_attitude_kernel,
    rot_angle,
)


def _expm_ref(w: np.ndarray) -> np.ndarray:
    """NumPy reference of the exponential (the former implementation: Rodrigues)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w)
    K = hat(w)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K


def _rotvecs(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Rotation vectors from 1e-10 rad to just below pi (both branches of Rodrigues)."""
    out = []
    for _ in range(n):
        d = rng.standard_normal(3)
        out.append(d / np.linalg.norm(d) * 10.0 ** rng.uniform(-10, np.log10(3.1)))
    return out


def test_dot3_is_one_rounding_per_term_left_to_right() -> None:
    """dot3 = round(a2 b2 + round(a1 b1 + round(a0 b0))): each fused step rounded once, exactly."""
    rng = np.random.default_rng(0)
    for _ in range(500):
        a, b = rng.standard_normal(3), rng.standard_normal(3) * 10.0 ** rng.uniform(-8, 8)
        s = float(Fraction(a[0]) * Fraction(b[0]))
        s = float(Fraction(a[1]) * Fraction(b[1]) + Fraction(s))
        s = float(Fraction(a[2]) * Fraction(b[2]) + Fraction(s))
        assert dot3(*a, *b) == s
    # The fused step is visible: 1 + 2^-30 squared minus its rounded square is not 0.
    x = 1.0 + 2.0**-30
    assert dot3(1.0, x, 0.0, -(x * x), x, 0.0) == 2.0**-60
    # fma itself: one rounding (a plain product and sum would lose the 2**-60).
    assert fma(x, x, -(x * x)) == 2.0**-60


def test_expm_matches_the_numpy_reference() -> None:
    rng = np.random.default_rng(1)
    for w in _rotvecs(rng, 2000):
        np.testing.assert_allclose(expm_so3(w), _expm_ref(w), rtol=0, atol=1e-12)


def test_expm_is_a_rotation_and_inverts_logm() -> None:
    rng = np.random.default_rng(2)
    for w in _rotvecs(rng, 500):
        R = expm_so3(w)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(R @ w, w, atol=1e-14 * max(1.0, np.linalg.norm(w)))  # axis
        if np.linalg.norm(w) < 3.0:
            np.testing.assert_allclose(logm_so3(R), w, atol=1e-12)
        np.testing.assert_allclose(expm_so3(-w), R.T, atol=1e-15)


def test_expm_derivative_is_the_hat_map() -> None:
    """d/dh exp(h w) at h = 0 is hat(w) (central differences), and exp((a + b) w) factors."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        w = rng.standard_normal(3)
        h = 1e-5
        D = (expm_so3(h * w) - expm_so3(-h * w)) / (2 * h)
        np.testing.assert_allclose(D, hat(w), atol=1e-9)
        a, b = rng.uniform(-1, 1, 2)
        np.testing.assert_allclose(
            expm_so3(a * w) @ expm_so3(b * w), expm_so3((a + b) * w), atol=1e-14
        )


def test_propagate_attitude_is_R_times_the_exponential() -> None:
    rng = np.random.default_rng(4)
    for w in _rotvecs(rng, 500):
        R = _expm_ref(rng.standard_normal(3))
        h = 10.0 ** rng.uniform(-4, 0)
        ref = R @ _expm_ref(w * h)
        np.testing.assert_allclose(propagate_attitude(R, w, h), ref, rtol=0, atol=1e-12)
        # the kernel the loop calls directly is the same function
        np.testing.assert_array_equal(
            propagate_attitude_kernel(R, w, h), propagate_attitude(R, w, h)
        )
    np.testing.assert_array_equal(expm_so3_kernel(np.zeros(3)), np.eye(3))


def test_bad_shapes_raise_naming_the_argument() -> None:
    with pytest.raises(ValueError, match=r"w must have shape \(3,\), got shape \(2,\)"):
        expm_so3([1.0, 2.0])
    with pytest.raises(ValueError, match=r"R must have shape \(3, 3\)"):
        propagate_attitude(np.eye(2), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="w must have shape"):
        propagate_attitude(np.eye(3), np.zeros(4), 0.1)
    with pytest.raises(ValueError):
        expm_so3("abc")


def _geodesic_cases(n: int):  # noqa: ANN202
    """(Ra, Rb, s, step angle): steps from zero to near pi (both small-angle branches)."""
    rng = np.random.default_rng(12)
    for k in range(n):
        Ra = expm_so3(rng.standard_normal(3))
        step = rng.standard_normal(3)
        step *= 10.0 ** rng.uniform(-12, 0) / np.linalg.norm(step) if k % 50 else 0.0
        if k % 97 == 1:  # near pi: the formula's own branch
            step = rng.standard_normal(3)
            step *= (np.pi - 1e-8) / np.linalg.norm(step)
        yield Ra, Ra @ expm_so3(step), float(rng.uniform(0.0, 1.0)), float(np.linalg.norm(step))


def test_geodesic_is_the_numpy_formula_bit_for_bit() -> None:
    """geodesic(Ra, Rb, s) is its numpy formula Ra @ expm(s logm(Ra^T Rb)) to the bit where
    numpy's products are the recording machine's fused chains (the fixtures' condition)."""
    if not matrix_products_fused():
        pytest.skip("this numpy's 3 x 3 products are not the fused chains the kernels use")
    for k, (Ra, Rb, s, _) in enumerate(_geodesic_cases(3000)):
        assert np.array_equal(geodesic(Ra, Rb, s), Ra @ expm_so3(s * logm_so3(Ra.T @ Rb))), k


def test_geodesic_is_a_geodesic() -> None:
    """Against the geometry, on any machine: the ends, and the angle from Ra growing as s."""
    for Ra, Rb, s, th in _geodesic_cases(3000):
        got = geodesic(Ra, Rb, s)
        np.testing.assert_allclose(got, Ra @ expm_so3(s * logm_so3(Ra.T @ Rb)), atol=1e-15)
        if 1e-3 < th < 3.0:  # (rot_angle is an arccos: coarse at small angles)
            assert rot_angle(Ra, got) == pytest.approx(s * th, rel=1e-7, abs=1e-10)
        np.testing.assert_array_equal(geodesic(Ra, Rb, 0.0), Ra)
        # (near pi, logm_so3's axis from the symmetric part is good to about sqrt(eps))
        tol = 1e-7 if np.pi - th < 1e-6 else 1e-12
        np.testing.assert_allclose(geodesic(Ra, Rb, 1.0), Rb, rtol=0, atol=tol)
