"""SystemParams: validation (ValueError naming the field) and derived quantities from first principles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slungenv.params import DEFAULT_PARAMS, SystemParams


def test_defaults_valid_and_physical() -> None:
    p = SystemParams()
    assert p == DEFAULT_PARAMS
    assert p.thrust_to_weight >= 2.5
    assert p.f_max / ((p.m_Q + p.m_L) * p.g) == pytest.approx(p.thrust_to_weight)
    assert p.hover_thrust == pytest.approx((p.m_Q + p.m_L) * p.g)
    np.testing.assert_allclose(p.J, np.diag(p.inertia), rtol=0, atol=0)
    assert p.swing_frequency == pytest.approx(math.sqrt(p.g * (p.m_Q + p.m_L) / (p.m_Q * p.l)))
    # The cable must be longer than frame + payload, or a taut cable would make them collide.
    assert p.l > p.frame_radius + p.payload_radius


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("m_Q", 0.0),
        ("m_Q", -0.5),
        ("m_L", 0.0),
        ("m_L", -0.1),
        ("cable_length", 0.0),
        ("cable_length", -1.0),
        ("arm_length", 0.0),
        ("payload_radius", 0.0),
        ("frame_radius", -0.1),
        ("g", 0.0),
    ],
)
def test_non_positive_rejected(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SystemParams(**{field: value})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("m_Q", float("nan")),
        ("m_L", float("inf")),
        ("cable_length", float("nan")),
        ("motor_tau", float("nan")),
        ("yaw_torque_coeff", float("nan")),
        ("inertia", (2e-3, float("nan"), 4e-3)),
        ("camera_pos", (0.0, float("nan"), 0.0)),
        ("attach_offset", (0.0, 0.0, float("inf"))),
        ("imu_pos", (float("nan"), 0.0, 0.0)),
    ],
)
def test_non_finite_rejected(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        SystemParams(**{field: value})


def test_inertia_must_be_positive_definite_and_symmetric() -> None:
    with pytest.raises(ValueError, match="inertia"):
        SystemParams(inertia=(2e-3, -2e-3, 4e-3))
    # Symmetric but indefinite: eigenvalues 1e-3 +- 5e-3.
    with pytest.raises(ValueError, match="inertia"):
        SystemParams(inertia=(1e-3, 5e-3, 0.0, 5e-3, 1e-3, 0.0, 0.0, 0.0, 2e-3))
    with pytest.raises(ValueError, match="symmetric"):
        SystemParams(inertia=(3e-3, 1e-4, 0.0, 0.0, 3e-3, 0.0, 0.0, 0.0, 4e-3))
    with pytest.raises(ValueError, match="inertia"):
        SystemParams(inertia=(1e-3, 2e-3))
    # A full symmetric positive definite inertia is accepted and kept as given.
    full = (3e-3, 1e-4, 0.0, 1e-4, 3e-3, 0.0, 0.0, 0.0, 5e-3)
    np.testing.assert_array_equal(SystemParams(inertia=full).J, np.reshape(full, (3, 3)))


def test_thrust_limits_must_hover_the_load() -> None:
    weight = DEFAULT_PARAMS.m_total * DEFAULT_PARAMS.g
    with pytest.raises(ValueError, match="thrust_max"):
        SystemParams(thrust_max=0.99 * weight / 4)
    with pytest.raises(ValueError, match="thrust_max"):  # the load alone is too heavy
        SystemParams(m_L=4 * DEFAULT_PARAMS.thrust_max / DEFAULT_PARAMS.g)
    with pytest.raises(ValueError, match="thrust_min"):
        SystemParams(thrust_min=1.01 * weight / 4)
    with pytest.raises(ValueError, match="thrust_min"):
        SystemParams(thrust_min=-0.1)
    with pytest.raises(ValueError, match="motor_tau"):
        SystemParams(motor_tau=-0.01)


@pytest.mark.parametrize("quat", [(1.0, 0.1, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
def test_bad_camera_quaternion(quat: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="camera_quat"):
        SystemParams(camera_quat=quat)


def test_replace_revalidates_and_dict_round_trip() -> None:
    with pytest.raises(ValueError, match="m_L"):
        DEFAULT_PARAMS.replace(m_L=-1.0)
    p = DEFAULT_PARAMS.replace(m_L=0.2, motor_tau=0.0)
    assert SystemParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="bogus"):
        SystemParams.from_dict({**p.to_dict(), "bogus": 1})


def test_allocation_matrix_from_cross_products() -> None:
    p = SystemParams(arm_length=0.21, yaw_torque_coeff=0.013)
    A = p.allocation_matrix
    e3 = np.array([0.0, 0.0, 1.0])
    for i, (r, spin) in enumerate(zip(p.rotor_positions, p.rotor_spin, strict=True)):
        force = e3  # unit thrust along body z at the rotor
        # A counter-clockwise (spin +1) rotor drags the air CCW, so the body feels a CW torque.
        moment = np.cross(r, force) - p.yaw_torque_coeff * spin * e3
        np.testing.assert_allclose(A[:, i], np.r_[1.0, moment], rtol=0, atol=1e-15)
        assert np.linalg.norm(r[:2]) == pytest.approx(p.arm_length)
    # X layout: front-left, back-left, back-right, front-right; adjacent rotors spin oppositely.
    r = p.rotor_positions
    assert (
        r[0, 0] > 0 < r[0, 1]
        and r[1, 0] < 0 < r[1, 1]
        and r[2, 0] < 0 > r[2, 1]
        and r[3, 0] > 0 > r[3, 1]
    )
    assert np.all(p.rotor_spin[:-1] * p.rotor_spin[1:] < 0) and p.rotor_spin.sum() == 0
    assert np.linalg.matrix_rank(A) == 4
