"""MuJoCo model built from SystemParams: compiled quantities equal the parameters, the actuators
reproduce the allocation matrix, the hover keyframe is an equilibrium."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from slungenv import model as mdl
from slungenv.geometry import E3, expm_so3, quat_to_rotmat, rotmat_to_quat
from slungenv.params import DEFAULT_PARAMS, SystemParams

P = DEFAULT_PARAMS
# A non-default profile: full inertia with products, offsets everywhere, other limits.
P_ODD = DEFAULT_PARAMS.replace(
    inertia=(3e-3, 1e-4, -2e-4, 1e-4, 2.5e-3, 5e-5, -2e-4, 5e-5, 4.5e-3),
    m_Q=0.7,
    m_L=0.21,
    cable_length=0.8,
    thrust_min=0.2,
    thrust_max=5.0,
    yaw_torque_coeff=0.02,
    arm_length=0.2,
    imu_pos=(0.01, -0.02, 0.005),
    camera_pos=(0.05, 0.0, -0.03),
    camera_quat=tuple(rotmat_to_quat(expm_so3([0.0, 0.3, 0.0]))),
    attach_offset=(0.0, 0.0, -0.02),
)


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    assert i >= 0, name
    return i


def _no_warnings(d: mujoco.MjData) -> bool:
    return not d.warning.number.any()


@pytest.mark.parametrize("params", [P, P_ODD, P.replace(motor_tau=0.0)])
def test_compiles_and_steps_without_warnings(params: SystemParams) -> None:
    m = mdl.build_model(params)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, _id(m, mujoco.mjtObj.mjOBJ_KEY, mdl.HOVER_KEY))
    mujoco.mj_step(m, d, 1000)
    assert _no_warnings(d)
    assert np.all(np.isfinite(d.qpos))
    assert m.opt.timestep == mdl.DEFAULT_TIMESTEP
    np.testing.assert_array_equal(m.opt.gravity, [0.0, 0.0, -params.g])
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER


@pytest.mark.parametrize("params", [P, P_ODD])
def test_masses_and_inertia_equal_params(params: SystemParams) -> None:
    m = mdl.build_model(params)
    q = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.QUAD_BODY)
    L = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.PAYLOAD_BODY)
    assert m.body_mass[q] == pytest.approx(params.m_Q, rel=1e-12)
    assert m.body_mass[L] == pytest.approx(params.m_L, rel=1e-9)  # the tag adds nothing
    assert m.body_subtreemass[0] == pytest.approx(params.m_total, rel=1e-9)
    np.testing.assert_allclose(m.body_ipos[q], 0.0, atol=1e-12)
    np.testing.assert_allclose(m.body_ipos[L], 0.0, atol=1e-12)
    # MuJoCo stores principal moments and the principal frame; rebuild the full matrix.
    Rq = quat_to_rotmat(m.body_iquat[q])
    J = Rq @ np.diag(m.body_inertia[q]) @ Rq.T
    np.testing.assert_allclose(J, params.J, rtol=0, atol=1e-12)  # J ~ 1e-3: 1e-9 relative
    np.testing.assert_allclose(
        m.body_inertia[L], 0.4 * params.m_L * params.payload_radius**2, rtol=1e-9
    )


@pytest.mark.parametrize("params", [P, P_ODD])
def test_actuators_reproduce_allocation_matrix(params: SystemParams) -> None:
    """Unit thrust on rotor i, quadrotor at a random attitude: the generalised force on the free
    joint is R e3 (world force) and column i of the allocation matrix (body moment)."""
    m = mdl.build_model(params.replace(motor_tau=0.0))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    q = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.QUAD_BODY)
    qadr, vadr = m.jnt_qposadr[m.body_jntadr[q]], m.jnt_dofadr[m.body_jntadr[q]]
    R = expm_so3([0.4, -0.7, 1.1])
    d.qpos[qadr + 3 : qadr + 7] = rotmat_to_quat(R)
    A = params.allocation_matrix
    base = np.full(4, params.thrust_min)  # inside ctrlrange; its wrench is subtracted
    d.ctrl[:] = base
    mujoco.mj_forward(m, d)
    tau0 = d.qfrc_actuator[vadr : vadr + 6].copy()
    for i in range(4):
        d.ctrl[:] = base
        d.ctrl[i] += 1.0
        mujoco.mj_forward(m, d)
        tau = d.qfrc_actuator[vadr : vadr + 6] - tau0
        np.testing.assert_allclose(tau[:3], R @ E3, atol=1e-12)
        np.testing.assert_allclose(tau[3:], A[1:, i], atol=1e-12)
        np.testing.assert_allclose(
            d.qfrc_actuator[vadr + 6 :], 0.0, atol=1e-15
        )  # payload untouched
    for i, name in enumerate(mdl.THRUST_ACTUATORS):
        a = _id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        np.testing.assert_array_equal(
            m.actuator_ctrlrange[a], [params.thrust_min, params.thrust_max]
        )
        s = m.actuator_trnid[a, 0]
        np.testing.assert_allclose(m.site_pos[s], params.rotor_positions[i], atol=1e-15)


def test_motor_dynamics_configuration() -> None:
    m = mdl.build_model(P)
    assert m.na == 4
    assert np.all(m.actuator_dyntype == mujoco.mjtDyn.mjDYN_FILTEREXACT)
    np.testing.assert_allclose(m.actuator_dynprm[:, 0], P.motor_tau)
    m0 = mdl.build_model(P.replace(motor_tau=0.0))
    assert m0.na == 0 and np.all(m0.actuator_dyntype == mujoco.mjtDyn.mjDYN_NONE)


@pytest.mark.parametrize("params", [P, P_ODD])
def test_hover_keyframe_is_equilibrium(params: SystemParams) -> None:
    m = mdl.build_model(params)
    d = mujoco.MjData(m)
    key = _id(m, mujoco.mjtObj.mjOBJ_KEY, mdl.HOVER_KEY)
    assert m.key_ctrl[key].sum() == pytest.approx((params.m_Q + params.m_L) * params.g, rel=1e-12)
    np.testing.assert_allclose(m.key_act[key], m.key_ctrl[key])
    mujoco.mj_resetDataKeyframe(m, d, key)
    q = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.QUAD_BODY)
    L = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.PAYLOAD_BODY)
    mujoco.mj_forward(m, d)
    xQ0, xL0 = d.xpos[q].copy(), d.xpos[L].copy()
    np.testing.assert_allclose(xL0, [0.0, 0.0, mdl.HOVER_PAYLOAD_HEIGHT])
    attach = d.site_xpos[_id(m, mujoco.mjtObj.mjOBJ_SITE, mdl.ATTACH_SITE)]
    np.testing.assert_allclose(attach - xL0, [0.0, 0.0, params.l], atol=1e-12)  # straight above
    mujoco.mj_step(m, d, int(round(2.0 / m.opt.timestep)))
    assert _no_warnings(d)
    assert np.linalg.norm(d.xpos[q] - xQ0) < 1e-3
    assert np.linalg.norm(d.xpos[L] - xL0) < 1e-3
    np.testing.assert_allclose(d.xpos[L][:2], d.xpos[q][:2] + attach[:2] - xQ0[:2], atol=1e-9)
    np.testing.assert_allclose(d.qvel, 0.0, atol=1e-6)


def test_cable_tendon_and_sites() -> None:
    p = P_ODD
    m = mdl.build_model(p)
    t = _id(m, mujoco.mjtObj.mjOBJ_TENDON, mdl.CABLE_TENDON)
    assert m.tendon_limited[t]
    np.testing.assert_allclose(m.tendon_range[t], [0.0, p.l])
    assert m.tendon_width[t] > 0 and m.tendon_rgba[t, 3] > 0  # drawn
    np.testing.assert_allclose(
        m.site_pos[_id(m, mujoco.mjtObj.mjOBJ_SITE, mdl.ATTACH_SITE)], p.attach_offset
    )
    np.testing.assert_allclose(
        m.site_pos[_id(m, mujoco.mjtObj.mjOBJ_SITE, mdl.IMU_SITE)], p.imu_pos
    )
    for name in (mdl.GYRO_SENSOR, mdl.ACCEL_SENSOR):
        s = _id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
        assert m.sensor_objid[s] == _id(m, mujoco.mjtObj.mjOBJ_SITE, mdl.IMU_SITE)
    c = _id(m, mujoco.mjtObj.mjOBJ_CAMERA, mdl.DOWNWARD_CAMERA)
    np.testing.assert_allclose(m.cam_pos[c], p.camera_pos)
    np.testing.assert_allclose(m.cam_quat[c], p.camera_quat, atol=1e-12)
    assert m.cam_bodyid[c] == _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.QUAD_BODY)
    assert m.cam_fovy[c] == 140.0
    assert mdl.build_model(p, camera_fovy=100.0).cam_fovy[c] == 100.0
    tr = _id(m, mujoco.mjtObj.mjOBJ_CAMERA, mdl.TRACK_CAMERA)
    assert int(m.cam_mode[tr]) in (
        int(mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM),
        int(mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODYCOM),
    )


def test_tag_geometry_and_massless_visuals() -> None:
    m = mdl.build_model(P)
    L = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.PAYLOAD_BODY)
    outer = _id(m, mujoco.mjtObj.mjOBJ_GEOM, mdl.TAG_OUTER_GEOM)
    inner = _id(m, mujoco.mjtObj.mjOBJ_GEOM, mdl.TAG_INNER_GEOM)
    assert m.geom_bodyid[outer] == m.geom_bodyid[inner] == L
    assert m.geom_size[outer, 0] == pytest.approx(P.tag_radius)
    assert m.geom_size[inner, 0] == pytest.approx(P.tag_inner_ratio * P.tag_radius)
    assert np.all(m.geom_rgba[outer, :3] == 0) and np.all(m.geom_rgba[inner, :3] == 1)
    # On top of the sphere, facing up (cylinder axis = body z), the white disk above the black.
    assert m.geom_pos[outer, 2] >= P.payload_radius and m.geom_pos[inner, 2] > m.geom_pos[outer, 2]
    np.testing.assert_allclose(m.geom_quat[[outer, inner]], [[1, 0, 0, 0]] * 2)
    # Only the frame box, the payload sphere, the floor (and obstacles) collide.
    colliding = {
        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(m.ngeom)
        if m.geom_contype[g] or m.geom_conaffinity[g]
    }
    assert colliding == {mdl.FLOOR_GEOM, mdl.QUAD_BODY + "_frame", mdl.PAYLOAD_BODY + "_sphere"}
    box = _id(m, mujoco.mjtObj.mjOBJ_GEOM, mdl.QUAD_BODY + "_frame")
    np.testing.assert_allclose(m.geom_size[box], [P.frame_radius, P.frame_radius, P.frame_height])


def test_quadrotor_payload_contact_enabled() -> None:
    m = mdl.build_model(P)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    L = _id(m, mujoco.mjtObj.mjOBJ_BODY, mdl.PAYLOAD_BODY)
    qadr = m.jnt_qposadr[m.body_jntadr[L]]
    # Slack cable, payload touching the underside of the frame.
    d.qpos[qadr + 2] = mdl.HOVER_PAYLOAD_HEIGHT + P.l - P.frame_height - 0.9 * P.payload_radius
    mujoco.mj_forward(m, d)
    box = _id(m, mujoco.mjtObj.mjOBJ_GEOM, mdl.QUAD_BODY + "_frame")
    ball = _id(m, mujoco.mjtObj.mjOBJ_GEOM, mdl.PAYLOAD_BODY + "_sphere")
    pairs = {frozenset((int(c.geom1), int(c.geom2))) for c in d.contact[: d.ncon]}
    assert frozenset((box, ball)) in pairs


def test_obstacles() -> None:
    boxes = (
        mdl.Box("wall_left", (2.0, 0.5, 1.0), (0.05, 0.3, 1.0)),
        mdl.Box("lintel", (2.0, 0.0, 2.2), (0.05, 0.8, 0.1), (0.2, 0.2, 0.2, 1.0)),
    )
    m = mdl.build_model(P, obstacles=boxes)
    for b in boxes:
        g = _id(m, mujoco.mjtObj.mjOBJ_GEOM, b.name)
        assert m.geom_bodyid[g] == 0 and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        np.testing.assert_allclose(m.geom_pos[g], b.pos)
        np.testing.assert_allclose(m.geom_size[g], b.half_size)
        assert m.geom_contype[g] and m.geom_conaffinity[g]
    with pytest.raises(ValueError, match="half_size"):
        mdl.Box("bad", (0, 0, 0), (0.1, 0.0, 0.1))
    with pytest.raises(ValueError, match="pos"):
        mdl.Box("bad", (0, float("nan"), 0), (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="duplicate"):
        mdl.build_spec(P, obstacles=(boxes[0], boxes[0]))
    with pytest.raises(TypeError, match="Box"):
        mdl.build_spec(P, obstacles=[(0, 0, 0)])


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"timestep": 0.0}, "timestep"),
        ({"timestep": float("nan")}, "timestep"),
        ({"camera_fovy": 180.0}, "camera_fovy"),
        ({"camera_fovy": -1.0}, "camera_fovy"),
    ],
)
def test_bad_options(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        mdl.build_spec(P, **kw)


def test_build_model_is_a_fresh_copy_of_one_compile() -> None:
    """build_model hands out copies of one cached compile: each equal to a fresh compile of the
    same spec (fields and a stepped trajectory, bit for bit), each changed without changing
    another, and other arguments give another model."""
    obstacles = (mdl.Box("wall", (1.0, 0.0, 1.0), (0.1, 1.0, 1.0)),)
    a = mdl.build_model(P, obstacles=obstacles)
    b = mdl.build_model(P, obstacles=obstacles)
    fresh = mdl.build_spec(P, obstacles=obstacles).compile()
    assert a is not b
    for name in ("body_mass", "body_inertia", "geom_size", "tendon_range", "actuator_dynprm"):
        np.testing.assert_array_equal(getattr(a, name), getattr(fresh, name), err_msg=name)
        assert not np.shares_memory(getattr(a, name), getattr(b, name))
    trajectories = []
    for m in (a, fresh):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.ctrl[:] = [1.0, 1.2, 0.9, 1.1]
        mujoco.mj_step(m, d, 200)
        trajectories.append(np.concatenate([d.qpos, d.qvel, d.sensordata]))
    np.testing.assert_array_equal(trajectories[0], trajectories[1])
    a.body_mass[1] += 1.0
    assert b.body_mass[1] == fresh.body_mass[1]
    assert mdl.build_model(P, obstacles=obstacles).body_mass[1] == fresh.body_mass[1]
    assert mdl.build_model(P, timestep=0.002, obstacles=obstacles).opt.timestep == 0.002
    assert mdl.build_model(P).ngeom == fresh.ngeom - 1
    cam = mujoco.mj_name2id(fresh, mujoco.mjtObj.mjOBJ_CAMERA, mdl.DOWNWARD_CAMERA)
    assert mdl.build_model(P, camera_fovy=90.0).cam_fovy[cam] == 90.0
    assert mdl.build_model(P).cam_fovy[cam] == 140.0


def test_model_cache_is_bounded() -> None:
    for k in range(mdl.MODEL_CACHE_SIZE + 5):
        mdl.build_model(P, camera_fovy=60.0 + 0.5 * k)
    assert len(mdl._MODELS) <= mdl.MODEL_CACHE_SIZE
