"""MuJoCo model of the quadrotor + cable + payload, built with :class:`mujoco.MjSpec`.

Every physical quantity is read from :class:`slungenv.params.SystemParams`; this module only
adds what is not physics (colours, visual proportions, camera placement for videos, solver
settings of the cable).

Bodies and elements (names are module constants, so readers never hard-code strings):

* ``quadrotor``: free body, mass ``m_Q``, full inertia ``J`` about its centre of mass, one
  collision box (half extents ``frame_radius, frame_radius, frame_height``), visual arms and
  rotor disks (no mass, no contact). Sites ``rotor0..3`` at ``params.rotor_positions`` (order
  front-left, back-left, back-right, front-right), ``imu`` at ``imu_pos`` with a gyro and an
  accelerometer, ``attach`` at ``attach_offset``; camera ``downward`` at ``camera_pos`` /
  ``camera_quat`` (MuJoCo camera convention: looks along its own -z).
* 4 actuators ``thrust0..3``: site transmission with gear ``[0, 0, 1, 0, 0, -c s_i]``
  (c = ``yaw_torque_coeff``, s_i = ``rotor_spin``), so unit control gives exactly the column i
  of ``params.allocation_matrix`` as the body wrench (the moment arm comes from the site
  position). ``ctrlrange = [thrust_min, thrust_max]``. Motor lag: ``dyntype filterexact`` with
  time constant ``motor_tau`` (the exact discretisation of the first-order lag, so the 63 %
  point is at ``motor_tau`` for any timestep); no dynamics when ``motor_tau == 0``.
* ``payload``: free body, sphere of ``payload_radius``, mass ``m_L`` (explicit inertial, so the
  tag geoms add nothing). On top, a WhyCon-like tag facing up: a black disk of ``tag_radius``
  and a concentric white disk of ``tag_inner_ratio * tag_radius`` (thin cylinders, no contact).
* ``cable``: spatial tendon from ``attach`` to the payload centre, limited to ``[0, l]``: a
  one-sided constraint, so it pulls but never pushes and can go slack.
* ``floor`` (checker texture) at z = 0, lights, a skybox, a tracking camera ``track`` (mode
  trackcom on the whole system) for videos, and the keyframe ``hover`` (payload at (0, 0, 1),
  the attachment straight above at height 1 + l, so the quadrotor is at 1 + l with the default
  ``attach_offset = 0``; every motor at ``hover_thrust / 4``, at rest).

Contacts: floor, obstacles, quadrotor box and payload sphere all collide with each other. The
quadrotor-payload contact cannot occur while the cable is taut (``SystemParams`` requires ``l``
above ``min_cable_length``, the vehicle's reach from the attachment plus the payload's), but a
slack payload can hit the frame in aggressive flight; letting it pass through would be unphysical.

Solver choices, measured against the analytic taut model (:mod:`slungenv.dynamics`) on the six
open-loop cases of ``tests/test_sim.py`` (cable at 15-60 deg, swinging and spinning, 1 s of
random held (f, M), no motor lag); max payload position error over 1 s and mj_step rate:

    ==========  ============  ===========  =========  =================
    timestep    Euler         implicitfast RK4        steps/s E / if / RK4
    ==========  ============  ===========  =========  =================
    2 ms        7.8 mm        7.4 mm       1.2 mm     ~240k / 150k / 60k
    1 ms        3.9 mm        3.7 mm       0.3 mm
    0.5 ms      2.0 mm        1.9 mm       0.08 mm
    ==========  ============  ===========  =========  =================

* Integrator: semi-implicit ``Euler`` at ``DEFAULT_TIMESTEP = 1 ms``. Its error is first order
  (halves with dt) and within the 1 cm / 1 deg target (3.9 mm, 0.15 deg of cable direction);
  implicitfast only adds cost (the model has no velocity-dependent passive forces for it to
  treat implicitly); RK4 is far more accurate on smooth taut motion but about 4x the cost per
  step, and the events that matter for the payload (slack, snap, contact) are impulsive, where
  a small step beats a high order. 1 ms also keeps a snap's overshoot at ``v_rel * dt``.
* Cable limit: ``solref = (2 dt, 1)`` (the stiffest time constant MuJoCo allows, critically
  damped) and ``solimp = (0.99, 0.999, 1e-3)`` (nearly hard). Stretch beyond ``l``: < 1 um in
  steady hover, about 0.1 mm in taut swinging flight (MuJoCo's constraint ignores the centripetal
  term ``J_dot qvel``, which the stabilisation must absorb), and at a snap from slack up to
  ``v_rel * dt`` (the step that crosses ``l`` is not yet constrained): 1 mm per m/s of radial
  relative speed at 1 ms. ``CABLE_STRETCH_TOLERANCE = 3 mm`` covers snaps up to 3 m/s; under
  random saturating rotor inputs with repeated slack/snap the measured maximum is 1.1 mm.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from slungenv.geometry import rotmat_to_quat
from slungenv.params import DEFAULT_PARAMS, TAG_THICKNESS, SystemParams

DEFAULT_TIMESTEP = 0.001
"""Physics timestep [s] (see the module docstring for the choice)."""

CABLE_STRETCH_TOLERANCE = 0.003
"""Stretch of the cable beyond ``l`` [m] the default model stays within: snaps up to 3 m/s (tested)."""

# Names of model elements: the only place they are spelled.
QUAD_BODY = "quadrotor"
PAYLOAD_BODY = "payload"
CABLE_TENDON = "cable"
ATTACH_SITE = "attach"
PAYLOAD_SITE = "payload_center"
IMU_SITE = "imu"
GYRO_SENSOR = "gyro"
ACCEL_SENSOR = "accelerometer"
CONTACT_SENSOR = "contacts"
CABLE_TENSION_SENSOR = "cable_tension"  # the tendon-limit force: the cable tension [N]
QUAD_AXIS_SENSORS = ("quad_xaxis", "quad_yaxis", "quad_zaxis")
DOWNWARD_CAMERA = "downward"
TRACK_CAMERA = "track"
HOVER_KEY = "hover"
FLOOR_GEOM = "floor"
TAG_OUTER_GEOM = "tag_outer"
TAG_INNER_GEOM = "tag_inner"
ROTOR_SITES = tuple(f"rotor{i}" for i in range(4))
THRUST_ACTUATORS = tuple(f"thrust{i}" for i in range(4))

# Visual groups: the cable is drawn in its own tendon group so an image for the tag detector can
# hide it (it runs straight through the downward camera when the attachment is at the centre).
CABLE_TENDON_GROUP = 1
COLLISION_GEOM_GROUP = 3

# Height of the hover keyframe's payload [m] (a start pose, not a physical constant).
HOVER_PAYLOAD_HEIGHT = 1.0

_CABLE_SOLIMP = (0.99, 0.999, 1e-3, 0.5, 2.0)
_TAG_HALF_THICKNESS = TAG_THICKNESS / 4  # two disks, the white one on the black one


@dataclass(frozen=True)
class Box:
    """A static box obstacle in the world (e.g. the frame of a window).

    Attributes:
        name: unique geom name.
        pos: centre in the world frame [m].
        half_size: half extents along x, y, z [m], all > 0.
        rgba: colour.
    """

    name: str
    pos: tuple[float, float, float]
    half_size: tuple[float, float, float]
    rgba: tuple[float, float, float, float] = (0.55, 0.45, 0.35, 1.0)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Box name must be a non-empty string, got {self.name!r}")
        for field_name, n in (("pos", 3), ("half_size", 3), ("rgba", 4)):
            value = getattr(self, field_name)
            try:
                arr = np.asarray(value, dtype=float).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise ValueError(
                    f"Box {self.name!r}: {field_name} must be {n} numbers, got {value!r}"
                ) from exc
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"Box {self.name!r}: {field_name} must be {n} finite numbers, got {value!r}"
                )
            object.__setattr__(self, field_name, tuple(float(v) for v in arr))
        if min(self.half_size) <= 0:
            raise ValueError(f"Box {self.name!r}: half_size must be > 0, got {self.half_size!r}")


def _check_options(timestep: float, camera_fovy: float, obstacles: Sequence[Box]) -> None:
    if not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep must be a finite number > 0, got {timestep!r}")
    if not (isinstance(camera_fovy, (int, float)) and 0 < camera_fovy < 180):
        raise ValueError(f"camera_fovy must be in (0, 180) degrees, got {camera_fovy!r}")
    names = set()
    for ob in obstacles:
        if not isinstance(ob, Box):
            raise TypeError(f"obstacles must be Box instances, got {type(ob).__name__}")
        if ob.name in names or ob.name == FLOOR_GEOM:
            raise ValueError(f"duplicate obstacle name {ob.name!r}")
        names.add(ob.name)


def _add_assets(spec: mujoco.MjSpec) -> None:
    sky = spec.add_texture()
    sky.name = "skybox"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1 = [0.55, 0.7, 0.9]
    sky.rgb2 = [0.1, 0.15, 0.25]
    sky.width = sky.height = 256

    grid = spec.add_texture()
    grid.name = "grid"
    grid.type = mujoco.mjtTexture.mjTEXTURE_2D
    grid.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    grid.rgb1 = [0.32, 0.36, 0.40]
    grid.rgb2 = [0.22, 0.25, 0.28]
    grid.mark = mujoco.mjtMark.mjMARK_EDGE
    grid.markrgb = [0.7, 0.7, 0.7]
    grid.width = grid.height = 512

    mat = spec.add_material()
    mat.name = "grid"
    textures = [""] * int(mujoco.mjtTextureRole.mjNTEXROLE)
    textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = "grid"
    mat.textures = textures
    mat.texrepeat = [1.0, 1.0]  # one checker square per metre (texuniform)
    mat.texuniform = True
    mat.reflectance = 0.1

    # Matte tag materials: no specular highlight, so the black ring stays black for the detector.
    for name, rgb in (("tag_black", 0.0), ("tag_white", 1.0)):
        tag = spec.add_material()
        tag.name = name
        tag.rgba = [rgb, rgb, rgb, 1.0]
        tag.specular = 0.0
        tag.shininess = 0.0
        tag.reflectance = 0.0


def _visual_geom(body: mujoco.MjsBody, name: str, rgba: Sequence[float]) -> mujoco.MjsGeom:
    """A geom that is only drawn: no contact, no mass (the body's inertial is explicit anyway)."""
    g = body.add_geom()
    g.name = name
    g.contype = 0
    g.conaffinity = 0
    g.density = 0.0
    g.mass = 0.0
    g.rgba = list(rgba)
    return g


def _add_quadrotor(
    spec: mujoco.MjSpec, params: SystemParams, pos: np.ndarray, camera_fovy: float
) -> None:
    quad = spec.worldbody.add_body()
    quad.name = QUAD_BODY
    quad.pos = pos.tolist()
    quad.add_freejoint().name = QUAD_BODY + "_free"
    quad.explicitinertial = True
    quad.mass = params.m_Q
    quad.ipos = [0.0, 0.0, 0.0]
    J = params.J
    quad.fullinertia = [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]

    box = quad.add_geom()
    box.name = QUAD_BODY + "_frame"
    box.type = mujoco.mjtGeom.mjGEOM_BOX
    box.size = [params.frame_radius, params.frame_radius, params.frame_height]
    box.density = 0.0
    box.mass = 0.0
    box.group = COLLISION_GEOM_GROUP
    box.rgba = [0.8, 0.2, 0.2, 0.25]

    # Visual proportions relative to the arm length (appearance only).
    arm_r = 0.06 * params.arm_length
    rotor_r = 0.42 * params.arm_length
    hub = _visual_geom(quad, QUAD_BODY + "_hub", (0.15, 0.15, 0.18, 1.0))
    hub.type = mujoco.mjtGeom.mjGEOM_BOX
    hub.size = [0.3 * params.arm_length, 0.2 * params.arm_length, 0.5 * params.frame_height]
    front = _visual_geom(quad, QUAD_BODY + "_front", (0.9, 0.5, 0.1, 1.0))
    front.type = mujoco.mjtGeom.mjGEOM_SPHERE
    front.size = [1.5 * arm_r, 0.0, 0.0]
    front.pos = [0.3 * params.arm_length, 0.0, 0.5 * params.frame_height]
    for i, (r, spin) in enumerate(zip(params.rotor_positions, params.rotor_spin, strict=True)):
        arm = _visual_geom(quad, f"arm{i}", (0.2, 0.2, 0.22, 1.0))
        arm.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        arm.fromto = [0.0, 0.0, 0.0, *r.tolist()]
        arm.size = [arm_r, 0.0, 0.0]
        disk = _visual_geom(
            quad, f"rotor{i}_disk", (0.2, 0.5, 0.9, 0.45) if spin > 0 else (0.9, 0.3, 0.3, 0.45)
        )
        disk.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        disk.pos = (r + [0.0, 0.0, 0.5 * params.frame_height]).tolist()
        disk.size = [rotor_r, 0.1 * params.frame_height, 0.0]
        site = quad.add_site()
        site.name = ROTOR_SITES[i]
        site.pos = r.tolist()
        site.size = [0.5 * arm_r, 0.0, 0.0]

    imu = quad.add_site()
    imu.name = IMU_SITE
    imu.pos = list(params.imu_pos)
    imu.size = [arm_r, 0.0, 0.0]
    attach = quad.add_site()
    attach.name = ATTACH_SITE
    attach.pos = list(params.attach_offset)
    attach.size = [arm_r, 0.0, 0.0]

    cam = quad.add_camera()
    cam.name = DOWNWARD_CAMERA
    cam.pos = list(params.camera_pos)
    cam.quat = list(params.camera_quat)
    cam.fovy = float(camera_fovy)


def _add_payload(spec: mujoco.MjSpec, params: SystemParams, pos: np.ndarray) -> None:
    body = spec.worldbody.add_body()
    body.name = PAYLOAD_BODY
    body.pos = pos.tolist()
    body.add_freejoint().name = PAYLOAD_BODY + "_free"
    body.explicitinertial = True
    body.mass = params.m_L
    body.ipos = [0.0, 0.0, 0.0]
    # Solid sphere. The cable acts at the centre, so this inertia never couples to the swing.
    i_sphere = 0.4 * params.m_L * params.payload_radius**2
    body.inertia = [i_sphere, i_sphere, i_sphere]

    ball = body.add_geom()
    ball.name = PAYLOAD_BODY + "_sphere"
    ball.type = mujoco.mjtGeom.mjGEOM_SPHERE
    ball.size = [params.payload_radius, 0.0, 0.0]
    ball.density = 0.0
    ball.mass = 0.0
    ball.rgba = [0.85, 0.75, 0.2, 1.0]

    h = _TAG_HALF_THICKNESS
    outer = _visual_geom(body, TAG_OUTER_GEOM, (0.0, 0.0, 0.0, 1.0))
    outer.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    outer.size = [params.tag_radius, h, 0.0]
    outer.pos = [0.0, 0.0, params.payload_radius + h]
    outer.material = "tag_black"
    inner = _visual_geom(body, TAG_INNER_GEOM, (1.0, 1.0, 1.0, 1.0))
    inner.type = mujoco.mjtGeom.mjGEOM_CYLINDER
    inner.size = [params.tag_inner_ratio * params.tag_radius, h, 0.0]
    inner.pos = [0.0, 0.0, params.payload_radius + 3 * h]
    inner.material = "tag_white"

    site = body.add_site()
    site.name = PAYLOAD_SITE
    site.size = [0.2 * params.payload_radius, 0.0, 0.0]


def _add_cable(spec: mujoco.MjSpec, params: SystemParams, timestep: float) -> None:
    cable = spec.add_tendon()
    cable.name = CABLE_TENDON
    cable.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    cable.range = [0.0, params.cable_length]
    cable.solref_limit = [2.0 * timestep, 1.0]
    cable.solimp_limit = list(_CABLE_SOLIMP)
    cable.width = max(0.002, 0.05 * params.payload_radius)
    cable.rgba = [0.95, 0.95, 0.9, 1.0]
    cable.group = CABLE_TENDON_GROUP
    cable.wrap_site(ATTACH_SITE)
    cable.wrap_site(PAYLOAD_SITE)


def _add_actuators(spec: mujoco.MjSpec, params: SystemParams) -> None:
    c = params.yaw_torque_coeff
    for i, spin in enumerate(params.rotor_spin):
        act = spec.add_actuator()
        act.name = THRUST_ACTUATORS[i]
        act.trntype = mujoco.mjtTrn.mjTRN_SITE
        act.target = ROTOR_SITES[i]
        act.gear = [0.0, 0.0, 1.0, 0.0, 0.0, -c * float(spin)]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [params.thrust_min, params.thrust_max]
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_NONE
        gain = np.zeros(10)
        gain[0] = 1.0
        act.gainprm = gain.tolist()
        act.biasprm = np.zeros(10).tolist()
        dyn = np.zeros(10)
        if params.motor_tau > 0:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTEREXACT
            dyn[0] = params.motor_tau
        else:
            act.dyntype = mujoco.mjtDyn.mjDYN_NONE
        act.dynprm = dyn.tolist()


def _add_sensors(spec: mujoco.MjSpec) -> None:
    for name, kind in (
        (GYRO_SENSOR, mujoco.mjtSensor.mjSENS_GYRO),
        (ACCEL_SENSOR, mujoco.mjtSensor.mjSENS_ACCELEROMETER),
    ):
        s = spec.add_sensor()
        s.name = name
        s.type = kind
        s.objtype = mujoco.mjtObj.mjOBJ_SITE
        s.objname = IMU_SITE
    # For readouts of a recorded period (Simulator.step_period): a step's sensordata is that of
    # the state before it, so these give each intermediate state's contacts and attitude without
    # an mj_forward: the number of active contacts (all geoms: data "found", num 1) and the
    # columns of the quadrotor's xmat (frame sensors on the body's regular frame, XBODY).
    t = spec.add_sensor()
    t.name = CABLE_TENSION_SENSOR
    t.type = mujoco.mjtSensor.mjSENS_TENDONLIMITFRC
    t.objtype = mujoco.mjtObj.mjOBJ_TENDON
    t.objname = CABLE_TENDON
    c = spec.add_sensor()
    c.name = CONTACT_SENSOR
    c.type = mujoco.mjtSensor.mjSENS_CONTACT
    c.intprm[0] = 1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)
    c.intprm[2] = 1
    for name, kind in zip(
        QUAD_AXIS_SENSORS,
        (
            mujoco.mjtSensor.mjSENS_FRAMEXAXIS,
            mujoco.mjtSensor.mjSENS_FRAMEYAXIS,
            mujoco.mjtSensor.mjSENS_FRAMEZAXIS,
        ),
        strict=True,
    ):
        s = spec.add_sensor()
        s.name = name
        s.type = kind
        s.objtype = mujoco.mjtObj.mjOBJ_XBODY
        s.objname = QUAD_BODY


def _look_at_quat(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera quaternion (w-first) looking from eye to target with the image up near world z."""
    back = eye - target
    z = back / np.linalg.norm(back)  # MuJoCo cameras look along their -z
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return rotmat_to_quat(np.column_stack([x, y, z]))


def build_spec(
    params: SystemParams = DEFAULT_PARAMS,
    *,
    timestep: float = DEFAULT_TIMESTEP,
    obstacles: Sequence[Box] = (),
    camera_fovy: float = 140.0,
) -> mujoco.MjSpec:
    """The model as an editable :class:`mujoco.MjSpec` (see the module docstring for contents).

    Args:
        params: physical parameters.
        timestep: physics timestep [s].
        obstacles: static boxes added to the world (they collide with both bodies).
        camera_fovy: vertical field of view of the downward camera [deg], in (0, 180).
    """
    if not isinstance(params, SystemParams):
        raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
    obstacles = tuple(obstacles)
    _check_options(timestep, camera_fovy, obstacles)

    spec = mujoco.MjSpec()
    spec.modelname = "slungenv"
    spec.option.timestep = float(timestep)
    spec.option.gravity = [0.0, 0.0, -params.g]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.visual.global_.offwidth = 1920
    spec.visual.global_.offheight = 1080
    spec.visual.map.znear = 0.005  # fraction of the extent: the tag is close to the camera
    spec.stat.extent = 2.0
    _add_assets(spec)

    world = spec.worldbody
    floor = world.add_geom()
    floor.name = FLOOR_GEOM
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0.0, 0.0, 0.05]  # infinite plane
    floor.material = "grid"
    for name, direction, diffuse in (
        ("sun", (0.3, 0.2, -1.0), 0.7),
        ("fill", (-0.5, -0.4, -0.6), 0.3),
    ):
        light = world.add_light()
        light.name = name
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
        light.dir = list(direction)
        light.diffuse = [diffuse] * 3
        light.specular = [0.1] * 3
        light.castshadow = name == "sun"
    for ob in obstacles:
        g = world.add_geom()
        g.name = ob.name
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.pos = list(ob.pos)
        g.size = list(ob.half_size)
        g.rgba = list(ob.rgba)

    x_L = np.array([0.0, 0.0, HOVER_PAYLOAD_HEIGHT])
    # Attachment point straight above the payload at distance l (x_Q = x_L - l p, p = -e3).
    x_Q = x_L + np.array([0.0, 0.0, params.cable_length]) - np.asarray(params.attach_offset)
    # Bodies are placed in the hover pose so qpos0 is the hover configuration and the tracking
    # camera's offset (fixed at compile time from qpos0) is taken from it.
    _add_quadrotor(spec, params, x_Q, camera_fovy)
    _add_payload(spec, params, x_L)
    _add_cable(spec, params, timestep)
    _add_actuators(spec, params)
    _add_sensors(spec)

    com = (params.m_Q * x_Q + params.m_L * x_L) / params.m_total
    dist = 1.0 + 2.5 * params.cable_length
    eye = com + dist * np.array([-0.55, -0.75, 0.35]) / np.linalg.norm([-0.55, -0.75, 0.35])
    track = world.add_camera()
    track.name = TRACK_CAMERA
    track.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM
    track.pos = eye.tolist()
    track.quat = _look_at_quat(eye, com).tolist()
    track.fovy = 45.0

    u = params.hover_thrust / 4.0
    key = spec.add_key()
    key.name = HOVER_KEY
    key.time = 0.0
    key.qpos = [*x_Q, 1.0, 0.0, 0.0, 0.0, *x_L, 1.0, 0.0, 0.0, 0.0]
    key.qvel = [0.0] * 12
    key.ctrl = [u] * 4
    key.act = [u] * 4 if params.motor_tau > 0 else []
    return spec


def build_model(
    params: SystemParams = DEFAULT_PARAMS,
    *,
    timestep: float = DEFAULT_TIMESTEP,
    obstacles: Sequence[Box] = (),
    camera_fovy: float = 140.0,
) -> mujoco.MjModel:
    """Compile :func:`build_spec` into a :class:`mujoco.MjModel`: a fresh copy, owned by the
    caller (changing it changes no other model).

    The compiled models of the last :data:`MODEL_CACHE_SIZE` distinct argument sets are kept
    process-wide and copied (``copy.copy``, MuJoCo's ``mj_copyModel``: about 0.5 ms against
    6 ms for a compile), so the flights and episodes of one task compile its model once.
    """
    key = (params, float(timestep), tuple(obstacles), float(camera_fovy))
    model = _MODELS.pop(key, None)
    if model is None:
        model = build_spec(
            params, timestep=timestep, obstacles=obstacles, camera_fovy=camera_fovy
        ).compile()
        while len(_MODELS) >= MODEL_CACHE_SIZE:
            _MODELS.pop(next(iter(_MODELS)))
    _MODELS[key] = model  # most recently used last
    return copy.copy(model)


MODEL_CACHE_SIZE = 64
"""How many compiled models :func:`build_model` keeps (least recently used dropped first)."""

_MODELS: dict[tuple[Any, ...], mujoco.MjModel] = {}


__all__ = [
    "ACCEL_SENSOR",
    "CABLE_TENSION_SENSOR",
    "CONTACT_SENSOR",
    "QUAD_AXIS_SENSORS",
    "ATTACH_SITE",
    "CABLE_STRETCH_TOLERANCE",
    "CABLE_TENDON",
    "CABLE_TENDON_GROUP",
    "COLLISION_GEOM_GROUP",
    "DEFAULT_TIMESTEP",
    "DOWNWARD_CAMERA",
    "FLOOR_GEOM",
    "GYRO_SENSOR",
    "HOVER_KEY",
    "HOVER_PAYLOAD_HEIGHT",
    "IMU_SITE",
    "PAYLOAD_BODY",
    "PAYLOAD_SITE",
    "QUAD_BODY",
    "ROTOR_SITES",
    "TAG_INNER_GEOM",
    "TAG_OUTER_GEOM",
    "THRUST_ACTUATORS",
    "TRACK_CAMERA",
    "Box",
    "MODEL_CACHE_SIZE",
    "build_model",
    "build_spec",
]
