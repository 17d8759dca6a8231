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


# ---------------------------------------------------------------------------- input types
@pytest.mark.parametrize("value", [True, False, np.bool_(True)])
def test_bool_refused(value: object) -> None:
    with pytest.raises(TypeError, match="m_Q"):
        SystemParams(m_Q=value)
    with pytest.raises(TypeError, match="attach_offset"):
        SystemParams(attach_offset=(value, 0.0, 0.0))


@pytest.mark.parametrize("value", ["0.2", [0.2], None, (0.2,)])
def test_non_number_scalar_names_the_field(value: object) -> None:
    with pytest.raises(TypeError, match="m_L"):
        SystemParams(m_L=value)


def test_numpy_inputs_stored_as_python_floats_and_json_round_trip() -> None:
    import json

    given = {
        "m_Q": np.float32(0.55),
        "m_L": np.int64(1),
        "thrust_max": np.int64(5),
        "cable_length": np.float32(0.7),
        "motor_tau": np.float64(0.03),
        "inertia": np.array([2.5e-3, 2.5e-3, 4e-3], dtype=np.float32),
        "camera_pos": np.array([0.0, 0.0, -0.05], dtype=np.float32),
    }
    p = SystemParams(**given)
    d = json.loads(json.dumps(p.to_dict()))
    assert SystemParams.from_dict(d) == p
    for name, value in given.items():
        stored = getattr(p, name)
        if np.ndim(value):
            assert type(stored) is tuple and all(type(v) is float for v in stored)
            np.testing.assert_array_equal(stored, value)
        else:
            assert type(stored) is float and stored == value
        np.testing.assert_array_equal(d[name], value)


# ---------------------------------------------------------------------------- cable length
def test_min_cable_length_closed_form() -> None:
    # Default: the frame box corner (0.2, 0.2, 0.03) is the vehicle's farthest point from the
    # attachment at the centre (rotors at 0.17 m, camera at 0.04 m); the payload reaches
    # hypot(tag radius, payload radius + tag thickness) from its centre.
    box = math.sqrt(2 * 0.2**2 + 0.03**2)
    tag = math.hypot(0.04, 0.03 + 0.002)
    assert DEFAULT_PARAMS.min_cable_length == pytest.approx(box + tag, rel=1e-12)
    assert DEFAULT_PARAMS.min_cable_length == pytest.approx(0.33565, abs=1e-5)
    # An attachment below the centre: the upper corners are farther.
    low = DEFAULT_PARAMS.replace(attach_offset=(0.0, 0.0, -0.02))
    assert low.min_cable_length == pytest.approx(math.sqrt(2 * 0.2**2 + 0.05**2) + tag)
    # Rotors beyond the box and a camera below it count too.
    wide = DEFAULT_PARAMS.replace(arm_length=0.35)
    assert wide.min_cable_length == pytest.approx(0.35 + tag)
    cam = DEFAULT_PARAMS.replace(camera_pos=(0.0, 0.0, -0.4))
    assert cam.min_cable_length == pytest.approx(0.4 + tag)


def test_short_cable_refused_naming_the_bound() -> None:
    with pytest.raises(ValueError, match="cable_length") as exc:
        SystemParams(cable_length=0.1)
    assert f"{DEFAULT_PARAMS.min_cable_length:.4f}" in str(exc.value)
    with pytest.raises(ValueError, match="cable_length"):
        SystemParams(cable_length=DEFAULT_PARAMS.min_cable_length)


def test_cable_just_above_the_bound_flies_without_contact() -> None:
    from dataclasses import replace

    from slungenv.flight import fly
    from slungenv.sim import Simulator
    from slungenv.state import SlungState
    from slungenv.tasks import make_task

    p = DEFAULT_PARAMS.replace(cable_length=DEFAULT_PARAMS.min_cable_length + 1e-3)
    with Simulator(p) as sim:
        assert sim.data.ncon == 0  # hover keyframe
        assert sim.step_motors(np.full(4, p.hover_thrust / 4), 50, stop_on_contact=True) == 50
        # The worst taut direction: the payload on the ray through a frame box corner.
        corner = np.array([p.frame_radius, p.frame_radius, -p.frame_height])
        sim.reset(SlungState.from_payload(p, [0.0, 0.0, 1.5], p=-corner / np.linalg.norm(corner)))
        assert sim.data.ncon == 0
    task = replace(make_task("hover", params=p, cable_angle_deg=0.0), duration=0.05)
    m = fly(task, "payload", progress=False).metrics
    assert not m["crashed"], m["crash_reason"]


# ---------------------------------------------------------------------------- size floors
@pytest.mark.parametrize(("field", "value"), [("m_L", 1e-12), ("arm_length", 1e-9)])
def test_tiny_mass_or_length_refused_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        SystemParams(**{field: value})


def test_values_at_the_floors_compile_and_hover() -> None:
    import mujoco

    from slungenv import model as mdl
    from slungenv.params import MIN_INERTIA, MIN_LENGTH, MIN_MASS

    # MuJoCo's own limits sit far below the floors (measured): it refuses m_L = 1e-12 (payload
    # inertia below mjMINVAL = 1e-15) and arm_length = 1e-9 ("fromto points too close").
    for bad in ({"m_L": 1e-12}, {"arm_length": 1e-9}):
        spec = mdl.build_spec(DEFAULT_PARAMS)
        body = spec.body(mdl.PAYLOAD_BODY) if "m_L" in bad else None
        if body is not None:
            body.mass = bad["m_L"]
            i = 0.4 * bad["m_L"] * DEFAULT_PARAMS.payload_radius**2
            body.inertia = [i, i, i]
        else:
            spec.geom("arm0").fromto = [0.0, 0.0, 0.0, bad["arm_length"], 0.0, 0.0]
        with pytest.raises(ValueError, match="mjMINVAL|too close"):
            spec.compile()
    smallest = [
        {"m_L": MIN_MASS},
        {"m_Q": MIN_MASS},
        {"arm_length": MIN_LENGTH},
        {"inertia": (MIN_INERTIA,) * 3},
        {"payload_radius": MIN_LENGTH, "tag_radius": MIN_LENGTH, "frame_height": MIN_LENGTH},
    ]
    for changes in smallest:
        p = DEFAULT_PARAMS.replace(**changes)
        m = mdl.build_spec(p).compile()
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "hover"))
        mujoco.mj_step(m, d, 300)
        assert not d.warning.number.any() and d.ncon == 0, changes
        assert np.all(np.isfinite(d.qpos)), changes
        stretch = np.linalg.norm(d.qpos[:3] - d.qpos[7:10]) - p.cable_length
        assert stretch < mdl.CABLE_STRETCH_TOLERANCE, changes
        for name, value in changes.items():  # just below the floor: refused, naming the field
            below = tuple(0.99 * v for v in value) if isinstance(value, tuple) else 0.99 * value
            with pytest.raises(ValueError, match=name):
                DEFAULT_PARAMS.replace(**{name: below})


def test_with_cable_length_is_replace() -> None:
    """with_cable_length (the identified length's update) against replace(cable_length=...):
    equal parameters, the same derived quantities and the same errors for a bad length."""
    rng = np.random.default_rng(5)
    bases = [DEFAULT_PARAMS, DEFAULT_PARAMS.replace(arm_length=0.2, inertia=(0.01, 0.02, 0.03))]
    for p in bases:
        for l in [*rng.uniform(p.min_cable_length + 1e-9, 3.0, 50), np.float64(0.9), 2]:
            a, b = p.replace(cable_length=l), p.with_cable_length(l)
            assert a == b and a.to_dict() == b.to_dict() and type(b.cable_length) is float
            assert np.array_equal(a.J, b.J)
            assert np.array_equal(a.allocation_matrix, b.allocation_matrix)
            assert (a.swing_frequency, a.min_cable_length) == (
                b.swing_frequency,
                b.min_cable_length,
            )
        assert p.cable_length == DEFAULT_PARAMS.cable_length  # the original is unchanged
        for bad in (p.min_cable_length * 0.99, -1.0, 0.0, math.nan, math.inf, True, "0.6"):
            with pytest.raises((ValueError, TypeError)) as want:
                p.replace(cable_length=bad)
            with pytest.raises(want.type, match="cable_length") as got:
                p.with_cable_length(bad)
            assert str(got.value) == str(want.value)
