"""Differential-flatness map: jets vs closed forms, every output vs finite differences, and the
inputs (f, M) and states fed to the independent analytic model (slungenv.dynamics)."""

from __future__ import annotations

import numpy as np
import pytest

from slungenv.dynamics import accelerations
from slungenv.geometry import E3, cable_angle, vee
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.planning import FlatOutputs, Jet, flat_outputs

P = DEFAULT_PARAMS

# A smooth aggressive payload path: sums of sinusoids, derivatives in closed form.
# (amplitude [m], angular frequency [rad/s], phase [rad]) per term and axis.
_TERMS = {
    0: [(1.2, 3.0, 0.0), (0.2, 5.0, 0.3)],
    1: [(0.8, 2.4, 1.0)],
    2: [(0.3, 3.5, 0.5), (0.1, 6.0, 0.0)],
}


def sinusoid_derivs(t: np.ndarray, n: int = 7) -> np.ndarray:
    """x_L^(k)(t) for k < n, shape (n, len(t), 3); d^k/dt^k sin(wt + phi) = w^k sin(wt + phi + k pi/2)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    out = np.zeros((n, t.size, 3))
    for axis, terms in _TERMS.items():
        for A, w, ph in terms:
            for k in range(n):
                out[k, :, axis] += A * w**k * np.sin(w * t + ph + k * np.pi / 2)
    out[0, :, 2] += 2.0
    return out


def _fd5(fun, t: np.ndarray, h: float) -> np.ndarray:
    """5-point central difference (error h^4 f^(5) / 30)."""
    return (-fun(t + 2 * h) + 8 * fun(t + h) - 8 * fun(t - h) + fun(t - 2 * h)) / (12 * h)


def _fd(fun, t: np.ndarray, h: float) -> np.ndarray:
    """Richardson extrapolation of two 5-point differences (h, h/2): error O(h^6)."""
    return (16 * _fd5(fun, t, h / 2) - _fd5(fun, t, h)) / 15


@pytest.fixture(scope="module")
def times() -> np.ndarray:
    return np.linspace(0.0, 2.5, 41)


def _flat(t: np.ndarray, yaw: float = 0.0, params: SystemParams = P) -> FlatOutputs:
    return flat_outputs(params, sinusoid_derivs(t), yaw=yaw)


def test_path_is_aggressive(times: np.ndarray) -> None:
    fo = _flat(np.linspace(0, 2.5, 501))
    assert np.degrees(cable_angle(fo.p)).max() > 45.0


# --- Jet arithmetic against closed forms -----------------------------------------------------------
def test_jet_reciprocal_sqrt_against_exponentials() -> None:
    t = np.array([-0.3, 0.0, 0.7])
    K = 6
    k = np.arange(K + 1)[:, None, None]
    ex = Jet.from_derivatives(np.broadcast_to(np.exp(t)[None, :, None], (K + 1, 3, 1)))
    # 1/e^t = e^-t, sqrt(e^t) = e^(t/2): k-th derivatives (-1)^k e^-t and 2^-k e^(t/2).
    np.testing.assert_allclose(
        ex.reciprocal().derivatives(), (-1.0) ** k * np.exp(-t)[None, :, None], rtol=1e-13
    )
    np.testing.assert_allclose(
        ex.sqrt().derivatives(), 0.5**k * np.exp(t / 2)[None, :, None], rtol=1e-13
    )


def test_jet_products_against_polynomials() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 3))  # a[i] = coefficients of a cubic per component (ascending)
    b = rng.normal(size=(3, 3))
    t0 = 0.4
    K = 5

    def derivs_of(coef: np.ndarray) -> np.ndarray:
        polys = [np.polynomial.Polynomial(coef[:, j]) for j in range(coef.shape[1])]
        return np.array([[p.deriv(k)(t0) if k else p(t0) for p in polys] for k in range(K + 1)])[
            :, None, :
        ]

    ja, jb = Jet.from_derivatives(derivs_of(a)), Jet.from_derivatives(derivs_of(b))
    pa = [np.polynomial.Polynomial(a[:, j]) for j in range(3)]
    pb = [np.polynomial.Polynomial(b[:, j]) for j in range(3)]
    dot = pa[0] * pb[0] + pa[1] * pb[1] + pa[2] * pb[2]
    cross = [
        pa[1] * pb[2] - pa[2] * pb[1],
        pa[2] * pb[0] - pa[0] * pb[2],
        pa[0] * pb[1] - pa[1] * pb[0],
    ]
    ref_dot = np.array([dot.deriv(k)(t0) if k else dot(t0) for k in range(K + 1)])
    ref_cross = np.array([[c.deriv(k)(t0) if k else c(t0) for c in cross] for k in range(K + 1)])
    np.testing.assert_allclose(ja.dot(jb).derivatives()[:, 0, 0], ref_dot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        ja.cross(jb).derivatives()[:, 0, :], ref_cross, rtol=1e-12, atol=1e-12
    )


# --- Every output against finite differences --------------------------------------------------------
# Tolerance: Richardson-extrapolated 5-point differences with h = 1e-3 (O(h^6) truncation,
# ~1e-13 rounding). Measured worst error / peak: 8e-8 (Omega_dot, the 5th derivative of the
# payload path through the map), ~1e-10 elsewhere; the tolerance is 1e-6 of each signal's peak.
# The 5-point errors alone were checked to fall 16x per halving of h (4th order), as they must
# when the analytic derivative is exact.
FD_H = 1e-3
FD_RTOL = 1e-6

_CHAINS = [  # (derivative field, field it is the time derivative of)
    ("v_L", "x_L"),
    ("a_L", "v_L"),
    ("j_L", "a_L"),
    ("s_L", "j_L"),
    ("p_dot", "p"),
    ("p_ddot", "p_dot"),
    ("p_d3", "p_ddot"),
    ("p_d4", "p_d3"),
    ("v_Q", "x_Q"),
    ("a_Q", "v_Q"),
    ("j_Q", "a_Q"),
    ("s_Q", "j_Q"),
    ("F_dot", "F"),
    ("F_ddot", "F_dot"),
    ("f_dot", "f"),
    ("Omega_dot", "Omega"),
]


@pytest.mark.parametrize("yaw", [0.0, 0.8])
@pytest.mark.parametrize(("deriv", "base"), _CHAINS)
def test_derivative_chains_match_finite_differences(
    times: np.ndarray, deriv: str, base: str, yaw: float
) -> None:
    fo = _flat(times, yaw)
    fd = _fd(lambda s: getattr(_flat(s, yaw), base), times, FD_H)
    ref = getattr(fo, deriv)
    scale = np.abs(ref).max()
    np.testing.assert_allclose(fd, ref, rtol=0, atol=FD_RTOL * scale)


@pytest.mark.parametrize("yaw", [0.0, 0.8, -2.5])
def test_omega_from_rotation_differences(times: np.ndarray, yaw: float) -> None:
    fo = _flat(times, yaw)
    R_dot = _fd(lambda s: _flat(s, yaw).R, times, FD_H)
    Omega_fd = vee(np.swapaxes(fo.R, -1, -2) @ R_dot)
    np.testing.assert_allclose(Omega_fd, fo.Omega, rtol=0, atol=FD_RTOL * np.abs(fo.Omega).max())
    # Omega_dot against differences of Omega, then M against the Euler equation.
    Omega_dot_fd = _fd(lambda s: _flat(s, yaw).Omega, times, FD_H)
    J = P.J
    M_fd = Omega_dot_fd @ J.T + np.cross(fo.Omega, fo.Omega @ J.T)
    np.testing.assert_allclose(M_fd, fo.M, rtol=0, atol=FD_RTOL * np.abs(fo.M).max())


def test_algebraic_relations(times: np.ndarray) -> None:
    """Relations that do not involve derivatives, checked from the definitions in MODEL.md."""
    fo = _flat(times, yaw=0.3)
    g, l = P.g, P.cable_length
    u = fo.a_L + g * E3
    np.testing.assert_allclose(np.linalg.norm(fo.p, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(fo.p, -u / np.linalg.norm(u, axis=1, keepdims=True), atol=1e-14)
    np.testing.assert_allclose(fo.x_Q, fo.x_L - l * fo.p, atol=1e-14)
    np.testing.assert_allclose(fo.tension, -P.m_L * np.sum(fo.p * u, axis=1), rtol=1e-13)
    # F from the quadrotor's acceleration (differences of x_Q twice) and the payload's.
    h = FD_H
    xq = [_flat(times + k * h, 0.3).x_Q for k in (-2, -1, 0, 1, 2)]
    a_Q_fd = (-xq[0] + 16 * xq[1] - 30 * xq[2] + 16 * xq[3] - xq[4]) / (12 * h**2)  # O(h^4)
    F_fd = P.m_Q * (a_Q_fd + g * E3) + P.m_L * u
    np.testing.assert_allclose(F_fd, fo.F, atol=FD_RTOL * np.abs(fo.F).max())
    np.testing.assert_allclose(fo.f, np.linalg.norm(fo.F, axis=1), rtol=1e-14)
    RtR = np.swapaxes(fo.R, -1, -2) @ fo.R
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(fo.R), 1.0, atol=1e-14)
    np.testing.assert_allclose(fo.R[:, :, 2] * fo.f[:, None], fo.F, atol=1e-12)
    # Yaw: b2 is orthogonal to the heading c1 and b1 points along it.
    c1 = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    np.testing.assert_allclose(fo.R[:, :, 1] @ c1, 0.0, atol=1e-14)
    assert np.all(fo.R[:, :, 0] @ c1 > 0)


@pytest.mark.parametrize("yaw", [0.0, 1.2])
def test_inputs_reproduce_the_analytic_model(times: np.ndarray, yaw: float) -> None:
    """(p, p_dot, R, Omega, f, M) fed to dynamics.accelerations give back a_L, p_ddot, Omega_dot."""
    heavy = P.replace(m_L=0.4, cable_length=1.1, inertia=(3e-3, 4e-3, 6e-3), thrust_max=6.0)
    for params in (P, heavy):
        fo = flat_outputs(params, sinusoid_derivs(times), yaw=yaw)
        for i in range(len(fo)):
            s = fo.at(i)
            d = accelerations(params, s.p, s.p_dot, s.R, s.Omega, float(s.f), s.M)
            np.testing.assert_allclose(d.a_L, s.a_L, rtol=0, atol=1e-10 * (1 + np.abs(s.a_L).max()))
            np.testing.assert_allclose(
                d.p_ddot, s.p_ddot, rtol=0, atol=1e-10 * (1 + np.abs(s.p_ddot).max())
            )
            np.testing.assert_allclose(
                d.Omega_dot, s.Omega_dot, rtol=0, atol=1e-10 * (1 + np.abs(s.Omega_dot).max())
            )
            assert d.tension == pytest.approx(float(s.tension), rel=1e-10)


def test_hover_is_identity_attitude() -> None:
    d = np.zeros((7, 3))
    d[0] = [0.5, -1.0, 2.0]
    fo = flat_outputs(P, d)
    assert not fo.batched
    np.testing.assert_allclose(fo.p, -E3, atol=1e-15)
    np.testing.assert_allclose(fo.R, np.eye(3), atol=1e-15)
    assert float(fo.f) == pytest.approx(P.hover_thrust, rel=1e-14)
    assert float(fo.tension) == pytest.approx(P.m_L * P.g, rel=1e-14)
    np.testing.assert_allclose(fo.x_Q, d[0] + [0, 0, P.cable_length], atol=1e-15)
    np.testing.assert_allclose(fo.M, 0.0, atol=1e-15)


def test_single_time_matches_batch(times: np.ndarray) -> None:
    batch = _flat(times, 0.4)
    i = 7
    single = flat_outputs(P, sinusoid_derivs(times)[:, i, :], yaw=0.4)
    for name in ("x_L", "p_d4", "s_Q", "tension", "F_ddot", "f_dot", "R", "Omega_dot", "M"):
        np.testing.assert_allclose(
            getattr(single, name), getattr(batch, name)[i], rtol=1e-14, atol=1e-14
        )
    view = batch[2:5]
    assert len(view) == 3 and view.R.shape == (3, 3, 3)
    s = batch.state(P, i, t=float(times[i]))
    np.testing.assert_allclose(s.x_Q, batch.x_Q[i], atol=1e-14)
    np.testing.assert_allclose(s.v_Q, batch.v_Q[i], atol=1e-12)


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="shape"):
        flat_outputs(P, np.zeros((5, 4, 3)))
    with pytest.raises(ValueError, match="shape"):
        flat_outputs(P, np.zeros((7, 4, 2)))
    d = np.zeros((7, 3))
    d[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        flat_outputs(P, d)
    with pytest.raises(ValueError, match="yaw"):
        flat_outputs(P, np.zeros((7, 3)), yaw=float("inf"))
    d = np.zeros((7, 2, 3))
    d[2, 1, 2] = -P.g  # second sample in free fall
    with pytest.raises(ValueError, match="sample 1.*free fall"):
        flat_outputs(P, d)
    with pytest.raises(TypeError, match="SystemParams"):
        flat_outputs({"m_Q": 1.0}, np.zeros((7, 3)))  # type: ignore[arg-type]
