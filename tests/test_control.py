"""Controllers: gains validation, feed-forward exactness, the signs of every loop (against the
analytic taut model), convergence from large errors, saturation and bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slungenv.control import (
    AttitudeGains,
    PayloadController,
    PayloadGains,
    QuadrotorController,
    QuadrotorGains,
    ReferencePoint,
    attitude_from_thrust,
    make_controller,
    reference_at,
    so3_moment,
    wrench_from_thrusts,
)
from slungenv.control.attitude import MotorLagInverse, heading_of, rotation_from_b3
from slungenv.dynamics import accelerations, rk4_step
from slungenv.geometry import E3, expm_so3, hat, rot_angle, rot_x, rot_y
from slungenv.params import DEFAULT_PARAMS as P
from slungenv.planning import plan_trajectory
from slungenv.state import SlungState

# A compact aggressive plan (cable angle ~55 deg) used by several tests.
WAYPOINTS = [[0.0, 0.0, 2.0], [1.0, 0.0, 1.7], [2.0, 0.3, 2.0], [1.0, -0.3, 1.7], [0.0, 0.0, 2.0]]


@pytest.fixture(scope="module")
def plan():
    return plan_trajectory(WAYPOINTS, aggressiveness=1.0)


def _no_lead(**kw):
    return PayloadGains(lag_comp=0.0, **kw)


def closed_loop_analytic(ctrl, state, ref_fn, T, dt_ctrl=0.01, h=0.001, motor_tau=P.motor_tau):
    """Analytic taut model (RK4) with first-order motors (exact discretisation), zero-order hold."""
    s = state.with_quadrotor(P)
    thr = np.full(4, P.hover_thrust / 4)
    a = math.exp(-h / motor_tau) if motor_tau > 0 else 0.0
    out_log = []
    for k in range(int(round(T / dt_ctrl))):
        s.motor_thrusts = thr.copy()
        out = ctrl.compute(s, ref_fn(k * dt_ctrl), dt_ctrl)
        for _ in range(int(round(dt_ctrl / h))):
            thr = a * thr + (1 - a) * out.thrusts
            w = wrench_from_thrusts(P, thr)
            s = rk4_step(P, s, w[0], w[1:], h)
        out_log.append((s, out))
    return out_log


# ---------------------------------------------------------------------------- gains
@pytest.mark.parametrize(
    "cls, name, bad",
    [
        (PayloadGains, "k_x", -1.0),
        (PayloadGains, "k_p", 0.0),
        (PayloadGains, "k_pd", float("nan")),
        (PayloadGains, "k_i", -0.1),
        (PayloadGains, "a_fb_max", float("inf")),
        (PayloadGains, "min_lift", 1.5),
        (PayloadGains, "max_tilt_deg", 95.0),
        (QuadrotorGains, "k_v", 0.0),
        (QuadrotorGains, "i_limit", -1.0),
        (AttitudeGains, "k_R", (1.0, -1.0, 1.0)),
        (AttitudeGains, "k_Omega", float("nan")),
        (AttitudeGains, "motor_tau_eff", -0.01),
        (AttitudeGains, "yaw_mode", "spin"),
    ],
)
def test_bad_gain_is_named(cls, name, bad):
    with pytest.raises(ValueError, match=name):
        cls(**{name: bad})


def test_gains_broadcast_and_zero_integral_allowed():
    g = PayloadGains(k_x=3.0, k_i=0.0)
    assert g.k_x == (3.0, 3.0, 3.0) and g.k_i == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="k_v"):
        PayloadGains(k_v=(1.0, 2.0))
    with pytest.raises(TypeError):
        PayloadGains(attitude=QuadrotorGains())


def test_make_controller():
    assert isinstance(make_controller("payload"), PayloadController)
    assert isinstance(make_controller("quad"), QuadrotorController)
    with pytest.raises(ValueError, match="payload"):
        make_controller("pid")


# ---------------------------------------------------------------------------- feed-forward
def test_zero_error_is_pure_feed_forward(plan):
    """On the plan's own state, (f, M) equal the flatness inputs (yaw_mode='track')."""
    ctrl = PayloadController(P, _no_lead(attitude=AttitudeGains(yaw_mode="track")))
    for t in np.linspace(0.05, plan.duration - 0.05, 25):
        ref = reference_at(plan, t, P)
        state = plan.flat(t, P).state(P)
        ctrl.reset()
        out = ctrl.compute(state, ref, 0.01)
        assert out.mode == "payload"  # (the yaw part may saturate the rotors: M_des is before that)
        assert out.f_des == pytest.approx(ref.f, abs=1e-9)
        np.testing.assert_allclose(out.M_des, ref.M, atol=1e-9)
        np.testing.assert_allclose(out.p_c, ref.p, atol=1e-12)
        np.testing.assert_allclose(out.R_c, ref.R, atol=1e-12)


def test_zero_error_thrust_axis_mode(plan):
    """yaw_mode='thrust' (default): same thrust and thrust axis, roll/pitch moment from the
    twist-free rates; no yaw moment beyond the heading correction."""
    ctrl = PayloadController(P, _no_lead())
    worst_mz = 0.0
    for t in np.linspace(0.05, plan.duration - 0.05, 25):
        ref = reference_at(plan, t, P)
        state = plan.flat(t, P).state(P)
        state.R = rotation_from_b3(ref.R[:, 2], heading_of(ref.R))  # the plan's b3, own heading
        state.Omega = state.R.T @ (np.cross(ref.R[:, 2], ref.R @ np.cross(ref.Omega, E3)))
        ctrl.reset()
        out = ctrl.compute(state, ref, 0.01)
        assert out.f_des == pytest.approx(ref.f, abs=1e-9)
        np.testing.assert_allclose(out.R_c[:, 2], ref.R[:, 2], atol=1e-12)
        worst_mz = max(worst_mz, abs(out.M_des[2]))
    ref_mz = max(abs(reference_at(plan, t, P).M[2]) for t in np.linspace(0, plan.duration, 200))
    assert worst_mz < 0.2 * ref_mz


def test_feed_forward_lead_is_motor_lag_times_rate(plan):
    """With lag_comp=1 the thrust leads by tau_eff + dt/2 times the plan's f_dot."""
    g = PayloadGains(attitude=AttitudeGains(yaw_mode="track"))
    ctrl = PayloadController(P, g)
    t = 0.3 * plan.duration
    ref = reference_at(plan, t, P)
    out = ctrl.compute(plan.flat(t, P).state(P), ref, 0.01)
    f_dot = float(ref.F @ ref.F_dot) / np.linalg.norm(ref.F)
    assert out.f_des - ref.f == pytest.approx((g.attitude.motor_tau_eff + 0.005) * f_dot, rel=1e-9)


def _finite_diff_attitude(F_fn, t, yaw, h=1e-4):
    R = [
        attitude_from_thrust(F_fn(t + k * h), np.zeros(3), np.zeros(3), yaw)[0] for k in (-1, 0, 1)
    ]
    Rd = (R[2] - R[0]) / (2 * h)
    Rdd = (R[2] - 2 * R[1] + R[0]) / h**2
    Om = 0.5 * np.array(
        [
            (R[1].T @ Rd)[2, 1] - (R[1].T @ Rd)[1, 2],
            (R[1].T @ Rd)[0, 2] - (R[1].T @ Rd)[2, 0],
            (R[1].T @ Rd)[1, 0] - (R[1].T @ Rd)[0, 1],
        ]
    )
    S = R[1].T @ Rdd - hat(Om) @ hat(Om)
    Omd = 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])
    return Om, Omd


def test_attitude_from_thrust_matches_finite_differences():
    def F_fn(t):
        return np.array([3 * math.sin(2 * t), 2 * math.cos(3 * t), 7 + math.sin(t)])

    def dF(t):
        return np.array([6 * math.cos(2 * t), -6 * math.sin(3 * t), math.cos(t)])

    def ddF(t):
        return np.array([-12 * math.sin(2 * t), -18 * math.cos(3 * t), -math.sin(t)])

    for t in (0.1, 0.7, 1.9):
        R, Om, Omd = attitude_from_thrust(F_fn(t), dF(t), ddF(t), 0.4)
        np.testing.assert_allclose(R[:, 2], F_fn(t) / np.linalg.norm(F_fn(t)), atol=1e-12)
        assert heading_of(R) == pytest.approx(0.4, abs=1e-12)
        Om_fd, Omd_fd = _finite_diff_attitude(F_fn, t, 0.4)
        np.testing.assert_allclose(Om, Om_fd, atol=1e-6)
        np.testing.assert_allclose(Omd, Omd_fd, atol=2e-3)


# ---------------------------------------------------------------------------- signs (MODEL.md claims)
def _ideal_attitude_response(ctrl, state, ref):
    """Accelerations of the analytic model when the thrust vector equals the commanded F."""
    out = ctrl.compute(state, ref, 0.01)
    b3 = out.F / np.linalg.norm(out.F)
    R = rotation_from_b3(b3, 0.0)
    return out, accelerations(
        P, state.p, state.p_dot, R, state.Omega, float(np.linalg.norm(out.F)), np.zeros(3)
    )


def test_payload_error_dynamics_are_the_pd_law():
    """With p = p_c and the commanded thrust vector, a_L - a_ref = -k_x e_x - k_v e_v exactly."""
    g = _no_lead(k_i=0.0, pc_correction=False)
    ref = ReferencePoint.hover(P, [0.0, 0.0, 1.5])
    e_x, e_v = np.array([0.03, -0.02, 0.01]), np.array([-0.05, 0.04, 0.02])
    a_fb = -np.asarray(g.k_x) * e_x - np.asarray(g.k_v) * e_v
    p = -(a_fb + P.g * E3) / np.linalg.norm(a_fb + P.g * E3)  # put the cable on p_c
    state = SlungState.from_payload(P, ref.x_L + e_x, ref.v_L + e_v, p=p)
    ctrl = PayloadController(P, g)
    out, d = _ideal_attitude_response(ctrl, state, ref)
    np.testing.assert_allclose(out.p_c, p, atol=1e-12)
    np.testing.assert_allclose(d.a_L - ref.a_L, a_fb, atol=1e-9)


def test_cable_pd_pulls_towards_p_c_and_damps():
    """m_Q l p_ddot_perp = -F_perp: the P term accelerates p towards p_c, the D term opposes
    p_dot (no feed-forward at a hover reference)."""
    ref = ReferencePoint.hover(P, [0.0, 0.0, 1.5])
    ctrl = PayloadController(P, _no_lead(k_i=0.0))
    th = math.radians(10)
    p = np.array([math.sin(th), 0.0, -math.cos(th)])
    state = SlungState.from_payload(P, ref.x_L, p=p)
    out, d = _ideal_attitude_response(ctrl, state, ref)
    towards = out.p_c - p - float((out.p_c - p) @ p) * p
    assert float(d.p_ddot @ towards) > 0
    # Damping: cable on p_c but swinging.
    ctrl.reset()
    state = SlungState.from_payload(P, ref.x_L, p=-E3, p_dot=[0.8, 0.0, 0.0])
    out, d = _ideal_attitude_response(ctrl, state, ref)
    np.testing.assert_allclose(out.p_c, -E3, atol=1e-12)
    assert float(d.p_ddot @ state.p_dot) < 0


def test_so3_law_converges_from_large_attitude_error():
    """Lee's law on the rigid body alone (J Omega_dot = M - Omega x J Omega): from 170 deg the
    attitude error decays to < 1e-4 rad in 2 s, and 1/2 tr(I - R_c^T R) never exceeds its
    start value (no unwinding the long way round)."""
    g = AttitudeGains()
    R_c = rot_x(0.3) @ rot_y(-0.2)
    R = R_c @ expm_so3(
        math.radians(170) * np.array([1.0, 1.0, 0.3]) / np.linalg.norm([1.0, 1.0, 0.3])
    )
    Om = np.zeros(3)
    h = 1e-4
    psi0 = 0.5 * np.trace(np.eye(3) - R_c.T @ R)
    for _ in range(int(2.0 / h)):
        M, _, _ = so3_moment(P.J, g, R, Om, R_c, np.zeros(3), np.zeros(3))
        Om = Om + h * np.linalg.solve(P.J, M - np.cross(Om, P.J @ Om))
        R = R @ expm_so3(h * Om)
        assert 0.5 * np.trace(np.eye(3) - R_c.T @ R) <= psi0 + 1e-12
    assert rot_angle(R, R_c) < 1e-4


@pytest.mark.parametrize("deg, start_R", [(50.0, np.eye(3)), (30.0, rot_x(math.radians(60)))])
def test_convergence_from_large_cable_and_attitude_errors(deg, start_R):
    """Analytic model with motor lag at 100 Hz: from a swung cable and a tilted vehicle, the
    payload returns to within 5 cm and the cable to within 3 deg of vertical in 4 s."""
    ref = ReferencePoint.hover(P, [0.0, 0.0, 2.0])
    th = math.radians(deg)
    p = np.array([math.sin(th), 0.0, -math.cos(th)])
    state = SlungState.from_payload(P, ref.x_L + [0.2, -0.1, 0.1], p=p, R=start_R)
    ctrl = PayloadController(P)
    log = closed_loop_analytic(ctrl, state, lambda t: ref, 4.0)
    s_end = log[-1][0]
    assert np.linalg.norm(s_end.x_L - ref.x_L) < 0.05
    assert math.degrees(s_end.cable_angle) < 3.0
    assert all(np.all(np.isfinite(o.thrusts)) for _, o in log)


def test_tracking_on_the_analytic_model(plan):
    """The cascade tracks an aggressive plan on the analytic model (an oracle independent of
    MuJoCo) within 1 cm."""
    ctrl = PayloadController(P)
    log = closed_loop_analytic(
        ctrl, plan.flat(0.0, P).state(P), lambda t: reference_at(plan, t, P), plan.duration
    )
    err = [
        np.linalg.norm(s.x_L - reference_at(plan, (k + 1) * 0.01, P).x_L)
        for k, (s, _) in enumerate(log)
    ]
    assert max(err) < 0.01


# ---------------------------------------------------------------------------- limits, modes, inputs
def test_saturation_gives_finite_bounded_commands():
    ref = ReferencePoint.hover(P, [0.0, 0.0, 2.0])
    R = expm_so3(np.array([2.9, 0.5, 0.0]))
    state = SlungState.from_payload(
        P,
        [40.0, -30.0, 25.0],
        v_L=[30.0, 0.0, -20.0],
        p=[0.6, 0.0, -0.8],
        p_dot=[0.0, 9.0, 0.0],
        R=R,
        Omega=[30.0, -20.0, 10.0],
    )
    for ctrl in (PayloadController(P), QuadrotorController(P)):
        for _ in range(5):
            out = ctrl.compute(state, ref, 0.01)
            assert out.saturated
            assert np.all(np.isfinite(out.thrusts)) and np.all(np.isfinite(out.M))
            assert np.all(out.thrusts >= P.thrust_min - 1e-12) and np.all(
                out.thrusts <= P.thrust_max + 1e-12
            )
        k_i = np.asarray(ctrl.gains.k_i)
        integral = ctrl.integral if isinstance(ctrl, PayloadController) else ctrl.loop.integral
        assert np.all(np.abs(k_i * integral) <= ctrl.gains.i_limit + 1e-12)


def test_integral_winds_only_near_the_reference_and_resets():
    ref = ReferencePoint.hover(P, [0.0, 0.0, 2.0])
    ctrl = PayloadController(P)
    far = SlungState.from_payload(P, [1.0, 0.0, 2.0])
    ctrl.compute(far, ref, 0.01)
    np.testing.assert_array_equal(ctrl.integral, 0.0)  # outside i_zone
    ctrl.reset()
    near = SlungState.from_payload(P, [0.05, 0.0, 2.0])
    ctrl.compute(near, ref, 0.01)
    ctrl.compute(near, ref, 0.01)
    assert ctrl.integral[0] == pytest.approx(2 * 0.05 * 0.01)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.integral, 0.0)


def test_slack_cable_switches_to_quadrotor_mode_and_back():
    ref = ReferencePoint.hover(P, [0.0, 0.0, 2.0])
    ctrl = PayloadController(P)
    slack = SlungState(
        x_L=[0.0, 0.0, 2.0],
        v_L=np.zeros(3),
        p=-E3,
        p_dot=np.zeros(3),
        R=np.eye(3),
        Omega=np.zeros(3),
        x_Q=[0.0, 0.0, 2.0 + P.l - 0.1],
        v_Q=np.zeros(3),
    )
    assert ctrl.compute(slack, ref, 0.01).mode == "quad"
    taut = SlungState.from_payload(P, [0.0, 0.0, 2.0])
    modes = [ctrl.compute(taut, ref, 0.01).mode for _ in range(8)]
    hold = int(round(ctrl.gains.taut_hold / 0.01))
    assert modes[: hold - 1] == ["quad"] * (hold - 1) and modes[-1] == "payload"
    # Without x_Q the taut model's tension decides: zero thrust means a slack cable.
    est = SlungState(
        x_L=[0.0, 0.0, 2.0],
        v_L=np.zeros(3),
        p=-E3,
        p_dot=np.zeros(3),
        R=np.eye(3),
        Omega=np.zeros(3),
    )
    est.motor_thrusts = np.zeros(4)
    assert PayloadController(P).compute(est, ref, 0.01).mode == "quad"


def test_bad_state_and_period_raise():
    ref = ReferencePoint.hover(P, [0.0, 0.0, 2.0])
    s = SlungState.from_payload(P, [0.0, 0.0, 2.0])
    s.v_L = np.array([0.0, np.nan, 0.0])
    for ctrl in (PayloadController(P), QuadrotorController(P)):
        with pytest.raises(ValueError, match="v_L"):
            ctrl.compute(s, ref, 0.01)
        with pytest.raises(ValueError, match="dt"):
            ctrl.compute(SlungState.from_payload(P, [0.0, 0.0, 2.0]), ref, 0.0)
    with pytest.raises(ValueError, match="reference x_L"):
        ReferencePoint.hover(P, [0.0, np.inf, 1.0])
    with pytest.raises(TypeError):
        PayloadController(P, QuadrotorGains())


def test_motor_lag_inverse_gives_the_requested_time_constant():
    """Against the exact discrete first-order motor: the thrust error shrinks by
    exp(-dt/tau_eff) per period (unsaturated)."""
    dt, tau_eff = 0.01, 0.005
    inv = MotorLagInverse(P, tau_eff)
    a = math.exp(-dt / P.motor_tau)
    T = np.full(4, 1.6)
    target = np.array([1.8, 1.5, 1.7, 1.6])
    for _ in range(3):
        u, cut = inv.command(target, dt, T)
        assert not cut
        T_next = a * T + (1 - a) * u
        np.testing.assert_allclose(
            T_next - target, math.exp(-dt / tau_eff) * (T - target), atol=1e-12
        )
        T = T_next
    # Without a measurement it predicts the motor state from its own commands.
    inv2 = MotorLagInverse(P, tau_eff)
    T = np.full(4, 1.6)
    inv2.command(np.full(4, 1.6), dt, None)
    u, _ = inv2.command(target, dt, None)
    u_meas, _ = MotorLagInverse(P, tau_eff).command(target, dt, T)
    np.testing.assert_allclose(u, u_meas, atol=1e-12)


def test_baseline_feed_forward_is_lumped_point_mass(plan):
    """The payload-unaware controller, on the plan's state, commands the lumped-mass thrust
    (m_Q + m_L)(a_Q + g e3) along its own thrust axis, not the true F of the cable model."""
    ctrl = QuadrotorController(P)
    for t in np.linspace(0.1, plan.duration - 0.1, 10):
        ref = reference_at(plan, t, P)
        state = plan.flat(t, P).state(P)
        ctrl.reset()
        out = ctrl.compute(state, ref, 0.01)
        F_lumped = P.m_total * (ref.a_Q + P.g * E3)
        np.testing.assert_allclose(out.F, F_lumped, atol=1e-12)
        assert out.f_des == pytest.approx(float(F_lumped @ state.R[:, 2]), abs=1e-12)


def test_applied_command_updates_the_motor_model():
    """After applied(u) the predicted motor state is the exact motor response to u."""
    dt = 0.01
    inv = MotorLagInverse(P, 0.005)
    T0 = np.full(4, 1.6)
    inv.command(np.array([1.8, 1.5, 1.7, 1.6]), dt, T0)
    u = np.array([2.0, 1.0, 1.2, 1.9])
    inv.applied(u)
    a = math.exp(-dt / P.motor_tau)
    ref_next, _ = MotorLagInverse(P, 0.005).command(np.full(4, 1.7), dt, a * T0 + (1 - a) * u)
    got, _ = inv.command(np.full(4, 1.7), dt, None)
    np.testing.assert_allclose(got, ref_next, atol=1e-12)


# ---------------------------------------------------------------------------- numpy reference
# The controllers as they were before the kernels (numpy on arrays, np.cross / @ / norm), kept
# here as the independent reference the compiled law is checked against.
def _ref_limit_tilt(b3, max_tilt):
    if float(b3[2]) >= math.cos(max_tilt):
        return b3, False
    h = b3[:2]
    nh = float(np.linalg.norm(h))
    d = np.array([1.0, 0.0]) if nh < 1e-12 else h / nh
    return np.array(
        [math.sin(max_tilt) * d[0], math.sin(max_tilt) * d[1], math.cos(max_tilt)]
    ), True


def _ref_heading(yaw):
    return np.array([math.cos(yaw), math.sin(yaw), 0.0])


def _ref_rotation_from_b3(b3, yaw):
    b2 = np.cross(b3, _ref_heading(yaw))
    n = float(np.linalg.norm(b2))
    if n < 1e-9:
        b2 = np.cross(b3, _ref_heading(yaw + math.pi / 2))
        n = float(np.linalg.norm(b2))
    b2 = b2 / n
    return np.column_stack([np.cross(b2, b3), b2, b3])


def _ref_attitude_command(b3c, R, R_r, Om_r, Omd_r, yaw_r, gains):
    if gains.yaw_mode == "track":
        R_c = _ref_rotation_from_b3(b3c, yaw_r)
        Rrel = R_c.T @ R_r
        return R_c, Rrel @ Om_r, Rrel @ Omd_r
    psi = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    d = (yaw_r - psi + math.pi) % (2 * math.pi) - math.pi
    lim = math.radians(gains.yaw_error_max_deg)
    R_c = _ref_rotation_from_b3(b3c, psi + max(-lim, min(lim, d)))
    b3r = R_r[:, 2]
    w = R_r @ Om_r
    w_perp = w - float(w @ b3r) * b3r
    b3dd = R_r @ (np.cross(Om_r, np.cross(Om_r, E3)) + np.cross(Omd_r, E3))
    return R_c, R_c.T @ w_perp, R_c.T @ np.cross(b3r, b3dd)


def _ref_attitude_from_thrust(F, Fd, Fdd, yaw):
    n = float(np.linalg.norm(F))
    if not n > 1e-6:
        raise ValueError("no direction")
    b3 = F / n
    nd = float(b3 @ Fd)
    b3d = (Fd - nd * b3) / n
    ndd = float(b3d @ Fd + b3 @ Fdd)
    b3dd = (Fdd - ndd * b3 - 2 * nd * b3d) / n
    c1 = _ref_heading(yaw)
    w, wd, wdd = np.cross(b3, c1), np.cross(b3d, c1), np.cross(b3dd, c1)
    m = float(np.linalg.norm(w))
    if not m > 1e-9:
        raise ValueError("parallel")
    b2 = w / m
    md = float(b2 @ wd)
    b2d = (wd - md * b2) / m
    mdd = float(b2d @ wd + b2 @ wdd)
    b2dd = (wdd - mdd * b2 - 2 * md * b2d) / m
    b1 = np.cross(b2, b3)
    b1d = np.cross(b2d, b3) + np.cross(b2, b3d)
    b1dd = np.cross(b2dd, b3) + 2 * np.cross(b2d, b3d) + np.cross(b2, b3dd)
    R = np.column_stack([b1, b2, b3])
    Rd = np.column_stack([b1d, b2d, b3d])
    Rdd = np.column_stack([b1dd, b2dd, b3dd])
    Om = _vee(R.T @ Rd)
    return R, Om, _vee(R.T @ Rdd - hat(Om) @ hat(Om))


def _vee(S):
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def _ref_so3_moment(J, gains, R, Om, R_c, Om_c, Omd_c):
    k_R, k_W = np.asarray(gains.k_R), np.asarray(gains.k_Omega)
    RtRc = R.T @ R_c
    e_R = 0.5 * _vee(R_c.T @ R - R.T @ R_c)
    w_c = RtRc @ Om_c
    e_W = Om - w_c
    M = J @ (-k_R * e_R - k_W * e_W) + np.cross(Om, J @ Om) - J @ (np.cross(Om, w_c) - RtRc @ Omd_c)
    return M, e_R, e_W


def _ref_position_feedback(k_x, k_v, k_i, i_limit, i_zone, a_max, e, e_v, integral, dt, frozen):
    k_x, k_v, k_i = np.asarray(k_x), np.asarray(k_v), np.asarray(k_i)
    on = k_i > 0
    if on.any():
        if not frozen and float(np.linalg.norm(e)) < i_zone:
            integral += np.where(on, e * dt, 0.0)
        lim = np.where(on, i_limit / np.where(on, k_i, 1.0), 0.0)
        np.clip(integral, -lim, lim, out=integral)
    a = -k_x * e - k_v * e_v - k_i * integral
    n = float(np.linalg.norm(a))
    return (a * (a_max / n), True) if n > a_max else (a, False)


def _ref_allocate(f, M):
    from test_allocation import reference_allocate

    return np.array(
        reference_allocate(np.linalg.inv(P.allocation_matrix), P.thrust_min, P.thrust_max, f, *M)
    )


def _ref_allocate_checked(f, M):
    u = _ref_allocate(f, M)
    w = P.allocation_matrix @ u
    sat = bool(abs(w[0] - f) > 1e-6 * max(1.0, abs(f)) or (np.abs(w[1:] - M) > 1e-7).any())
    return float(w[0]), w[1:].copy(), sat, u


class _RefMotors:
    def __init__(self, tau_eff):
        self.tau, self.tau_eff = P.motor_tau, tau_eff
        self.active = self.tau > 0 and tau_eff < self.tau
        self.T = None

    def command(self, u_target, dt, measured):
        A = P.allocation_matrix
        if not self.active:
            self.T = u_target.copy()
            return u_target.copy()
        a = math.exp(-dt / self.tau)
        T = measured if measured is not None else self.T
        T = u_target if T is None else T
        kappa = (1 - math.exp(-dt / self.tau_eff)) / (1 - a) if self.tau_eff > 0 else 1 / (1 - a)
        W = A @ T + kappa * (A @ u_target - A @ T)
        u = _ref_allocate(float(W[0]), W[1:])
        self.T = a * T + (1.0 - a) * u
        return u


class _RefQuadLoop:
    def __init__(self, gains, mass):
        self.g, self.m = gains, mass
        self.integral, self.sat, self.R_c_prev = np.zeros(3), False, None

    def compute(self, s, ref, dt):
        g = self.g
        x_Q = s.x_Q if s.x_Q is not None else s.x_L - P.l * s.p
        v_Q = s.v_Q if s.v_Q is not None else s.v_L - P.l * s.p_dot
        e, e_v = x_Q - ref.x_Q, v_Q - ref.v_Q
        a_fb, sat = _ref_position_feedback(
            g.k_x,
            g.k_v,
            g.k_i,
            g.i_limit,
            g.i_zone,
            g.a_fb_max,
            e,
            e_v,
            self.integral,
            dt,
            self.sat,
        )
        m = self.m
        F = m * (a_fb + ref.a_Q + P.g * E3)
        nF = float(np.linalg.norm(F))
        if nF < 1e-6:
            R_c = s.R.copy() if self.R_c_prev is None else self.R_c_prev
            Om_c, Omd_c, sat = np.zeros(3), np.zeros(3), True
        else:
            b3, tilted = _ref_limit_tilt(F / nF, math.radians(g.max_tilt_deg))
            sat |= tilted
            try:
                R_r, Om_r, Omd_r = _ref_attitude_from_thrust(
                    m * (ref.a_Q + P.g * E3), m * ref.j_Q, m * ref.s_Q, ref.yaw
                )
            except ValueError:
                R_r, Om_r, Omd_r = _ref_rotation_from_b3(b3, ref.yaw), np.zeros(3), np.zeros(3)
            R_c, Om_c, Omd_c = _ref_attitude_command(b3, s.R, R_r, Om_r, Omd_r, ref.yaw, g.attitude)
            self.R_c_prev = R_c
        f_des = float(F @ s.R[:, 2])
        M_des, e_R, _ = _ref_so3_moment(P.J, g.attitude, s.R, s.Omega, R_c, Om_c, Omd_c)
        f, M, msat, u = _ref_allocate_checked(f_des, M_des)
        self.sat = sat or msat
        return dict(
            f=f,
            M=M,
            thrusts=u,
            f_des=f_des,
            M_des=M_des,
            F=F,
            R_c=R_c,
            Omega_c=Om_c,
            Omega_c_dot=Omd_c,
            e_x=e,
            e_R=e_R,
            saturated=self.sat,
            mode="quad",
        )


class _RefPayload:
    """PayloadController before the kernels (slack hysteresis, fallback, cascade, lead)."""

    def __init__(self, g):
        self.g = g
        self.integral, self.sat, self.R_c_prev = np.zeros(3), False, None
        self.slack, self.taut_time, self.last_f, self.prev_ref = False, 0.0, None, None
        self.fallback = _RefQuadLoop(g.fallback, P.m_total)
        self.motors = _RefMotors(g.attitude.motor_tau_eff)

    def compute(self, s, ref, dt):
        g = self.g
        u = s.motor_thrusts
        f_est = (
            float(np.sum(u))
            if u is not None and np.all(np.isfinite(u))
            else (ref.f if self.last_f is None else self.last_f)
        )
        if s.x_Q is not None:
            slack = float(np.linalg.norm(s.x_L - s.x_Q)) < P.l - g.slack_margin
        else:
            T = s.tension
            if not math.isfinite(T):
                F = f_est * s.R[:, 2]
                T = P.m_L / P.m_total * (P.m_Q * P.l * float(s.p_dot @ s.p_dot) - float(s.p @ F))
            slack = T <= g.tension_min
        if slack:
            self.slack, self.taut_time = True, 0.0
        elif self.slack:
            self.taut_time += dt
            if self.taut_time >= g.taut_hold:
                self.slack = False
        if self.slack:
            out = self.fallback.compute(s, ref, dt)
            self.last_f = out["f"]
            self.prev_ref = (ref.t, ref.M.copy())
        else:
            out = self._law(s, ref, dt)
        out["thrusts"] = self.motors.command(out["thrusts"], dt, s.motor_thrusts)
        return out

    def _law(self, s, ref, dt):
        g = self.g
        mT, grav, mQl = P.m_total, P.g, P.m_Q * P.l
        p, R = s.p, s.R
        pd = s.p_dot - float(p @ s.p_dot) * p
        e_x, e_v = s.x_L - ref.x_L, s.v_L - ref.v_L
        a_fb, sat = _ref_position_feedback(
            g.k_x,
            g.k_v,
            g.k_i,
            g.i_limit,
            g.i_zone,
            g.a_fb_max,
            e_x,
            e_v,
            self.integral,
            dt,
            self.sat,
        )
        a_c = a_fb + ref.a_L
        if a_c[2] < (g.min_lift - 1.0) * grav:
            a_c[2], sat = (g.min_lift - 1.0) * grav, True
        A0 = mT * (a_c + grav * E3)
        A = A0 + mQl * float(pd @ pd) * p
        nA = float(np.linalg.norm(A0))
        w_ref, dw_ref = np.cross(ref.p, ref.p_dot), np.cross(ref.p, ref.p_ddot)
        if nA < 1e-6 * mT * grav:
            p_c, w_c, dw_c, sat = ref.p.copy(), w_ref, dw_ref, True
        else:
            p_c = -A0 / nA
            if g.pc_correction and not sat:
                a_L_est = float(A0 @ p) * p / mT - grav * E3
                A0_dot = mT * (
                    -np.asarray(g.k_x) * e_v
                    - np.asarray(g.k_v) * (a_L_est - ref.a_L)
                    - np.asarray(g.k_i) * e_x
                    + ref.j_L
                )
                w_c = np.cross(p_c, -(A0_dot - float(p_c @ A0_dot) * p_c) / nA)
            else:
                w_c = w_ref - float(p_c @ w_ref) * p_c
            dw_c = dw_ref - float(p_c @ dw_ref) * p_c
        e_p = np.cross(p, np.cross(p, p_c))
        u_p = g.k_p * e_p
        n_p = float(np.linalg.norm(u_p))
        if n_p > g.k_pd * g.cable_rate_max:
            u_p, sat = u_p * (g.k_pd * g.cable_rate_max / n_p), True
        pd_acc = u_p + g.k_pd * (pd - np.cross(w_c, p))
        n_pd = float(np.linalg.norm(pd_acc))
        if n_pd > g.p_acc_max:
            pd_acc, sat = pd_acc * (g.p_acc_max / n_pd), True
        F = (
            float(A @ p) * p
            + mQl * pd_acc
            - mQl * float(p @ w_c) * np.cross(p, pd)
            - mQl * np.cross(dw_c, p)
        )
        nF = float(np.linalg.norm(F))
        if nF < 1e-6:
            R_c = R.copy() if self.R_c_prev is None else self.R_c_prev
            Om_c, Omd_c, sat = np.zeros(3), np.zeros(3), True
        else:
            b3c, tilted = _ref_limit_tilt(F / nF, math.radians(g.max_tilt_deg))
            sat |= tilted
            R_c, Om_c, Omd_c = _ref_attitude_command(
                b3c, R, ref.R, ref.Omega, ref.Omega_dot, ref.yaw, g.attitude
            )
        self.R_c_prev = R_c
        f_des = float(F @ R[:, 2])
        M_des, e_R, _ = _ref_so3_moment(P.J, g.attitude, R, s.Omega, R_c, Om_c, Omd_c)
        if g.lag_comp > 0:
            m = self.motors
            lead = g.lag_comp * ((m.tau_eff if m.active else m.tau) + 0.5 * dt)
            nFr = float(np.linalg.norm(ref.F))
            f_dot = float(ref.F @ ref.F_dot) / nFr if nFr > 0 else 0.0
            M_dot = np.zeros(3)
            if self.prev_ref is not None and 0 < ref.t - self.prev_ref[0] <= 3 * dt + 1e-12:
                M_dot = (ref.M - self.prev_ref[1]) / (ref.t - self.prev_ref[0])
            f_des += lead * f_dot
            M_des = M_des + lead * M_dot
        self.prev_ref = (ref.t, ref.M.copy())
        f, M, msat, u = _ref_allocate_checked(f_des, M_des)
        self.sat = sat or msat
        self.last_f = f
        return dict(
            f=f,
            M=M,
            thrusts=u,
            f_des=f_des,
            M_des=M_des,
            F=F,
            R_c=R_c,
            Omega_c=Om_c,
            Omega_c_dot=Omd_c,
            e_x=e_x,
            e_R=e_R,
            saturated=self.sat,
            mode="payload",
            p_c=p_c,
            e_p=e_p,
        )


def _random_rotation(rng, scale=1.0):
    return expm_so3(rng.normal(size=3) * scale)


def test_attitude_kernels_equal_the_numpy_reference():
    """limit_tilt, rotation_from_b3, attitude_command (both yaw modes), attitude_from_thrust,
    so3_moment and position_feedback against the numpy reference on random inputs, to 1e-12."""
    from slungenv.control.attitude import attitude_command, limit_tilt
    from slungenv.control.gains import position_feedback

    rng = np.random.default_rng(11)
    close = dict(rtol=1e-12, atol=1e-12)
    J = np.array([[3e-3, 2e-4, -1e-4], [2e-4, 2.5e-3, 3e-4], [-1e-4, 3e-4, 4e-3]])
    for k in range(400):
        b3 = rng.normal(size=3)
        b3 /= np.linalg.norm(b3)
        tilt = rng.uniform(0.2, 1.5)
        for got, want in zip(limit_tilt(b3, tilt), _ref_limit_tilt(b3, tilt), strict=True):
            np.testing.assert_allclose(got, want, **close)
        yaw = rng.uniform(-4, 4)
        np.testing.assert_allclose(
            rotation_from_b3(b3, yaw), _ref_rotation_from_b3(b3, yaw), **close
        )
        R, R_r = _random_rotation(rng, 2.0), _random_rotation(rng, 2.0)
        Om_r, Omd_r = rng.normal(size=3) * 3, rng.normal(size=3) * 30
        for mode in ("thrust", "track"):
            g = AttitudeGains(yaw_mode=mode, yaw_error_max_deg=rng.uniform(1, 200))
            got = attitude_command(b3, R, R_r, Om_r, Omd_r, yaw, g)
            want = _ref_attitude_command(b3, R, R_r, Om_r, Omd_r, yaw, g)
            for a, b in zip(got, want, strict=True):
                np.testing.assert_allclose(a, b, **close)
        F, Fd, Fdd = rng.normal(size=3) * 5, rng.normal(size=3) * 20, rng.normal(size=3) * 100
        F[2] += 5.0
        for a, b in zip(
            attitude_from_thrust(F, Fd, Fdd, yaw),
            _ref_attitude_from_thrust(F, Fd, Fdd, yaw),
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11 * np.abs(b).max())
        gains = AttitudeGains(k_R=rng.uniform(1, 900, 3), k_Omega=rng.uniform(1, 50, 3))
        Om, Om_c, Omd_c = rng.normal(size=3) * 5, rng.normal(size=3) * 5, rng.normal(size=3) * 50
        for a, b in zip(
            so3_moment(J, gains, R, Om, R_r, Om_c, Omd_c),
            _ref_so3_moment(J, gains, R, Om, R_r, Om_c, Omd_c),
            strict=True,
        ):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
        k_i = rng.uniform(0, 2, 3) * (rng.uniform(size=3) > 0.3)
        args = (rng.uniform(1, 9, 3), rng.uniform(1, 5, 3), k_i, 1.5, 0.2, rng.uniform(1, 15))
        e, e_v = rng.normal(size=3) * rng.choice([0.02, 1.0]), rng.normal(size=3)
        i0 = rng.normal(size=3) * 0.5
        i1, i2 = i0.copy(), i0.copy()
        frozen = bool(k % 3 == 0)
        a1 = position_feedback(*args, e, e_v, i1, 0.01, frozen)
        a2 = _ref_position_feedback(*args, e, e_v, i2, 0.01, frozen)
        np.testing.assert_allclose(a1[0], a2[0], **close)
        assert a1[1] == a2[1]
        np.testing.assert_allclose(i1, i2, **close)
    with pytest.raises(ValueError, match="no direction"):
        attitude_from_thrust(np.zeros(3), np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="parallel"):
        attitude_from_thrust(np.array([1.0, 0.0, 0.0]), np.zeros(3), np.zeros(3), 0.0)


def _random_states(rng, plan, n):
    """States around the plan: small and large errors, slack cables, no x_Q / no motors."""
    for k in range(n):
        t = rng.uniform(0.0, plan.duration)
        s = plan.flat(t, P).state(P)
        big = rng.uniform() < 0.2
        s = SlungState(
            x_L=s.x_L + rng.normal(size=3) * (1.0 if big else 0.02),
            v_L=s.v_L + rng.normal(size=3) * (3.0 if big else 0.05),
            p=s.p,
            p_dot=s.p_dot + rng.normal(size=3) * (5.0 if big else 0.1),
            R=s.R @ _random_rotation(rng, 1.5 if big else 0.05),
            Omega=s.Omega + rng.normal(size=3) * (10.0 if big else 0.3),
        )
        kind = k % 4
        if kind != 3:
            shorten = 0.1 if rng.uniform() < 0.15 else 0.0  # slack: payload closer than l
            s.x_Q = s.x_L - (P.l - shorten) * s.p
            s.v_Q = s.v_L - P.l * s.p_dot
        if kind in (0, 1):
            s.motor_thrusts = rng.uniform(P.thrust_min, P.thrust_max, 4)
        if kind == 2:
            s.tension = float(rng.uniform(-0.5, 3.0))
        yield t, s


@pytest.mark.parametrize(
    "gains",
    [
        PayloadGains(),
        PayloadGains(pc_correction=True, k_i=(0.0, 0.5, 1.0)),
        PayloadGains(attitude=AttitudeGains(yaw_mode="track"), lag_comp=0.0),
        PayloadGains(attitude=AttitudeGains(motor_tau_eff=0.05), taut_hold=0.0),
        QuadrotorGains(),
        QuadrotorGains(k_i=0.0, attitude=AttitudeGains(yaw_mode="track", motor_tau_eff=0.0)),
    ],
    ids=["payload", "pc_correction", "track", "no-lead", "quad", "quad-track-deadbeat"],
)
def test_controllers_equal_the_numpy_reference(plan, gains):
    """The compiled controllers against the numpy reference (the pre-kernel code) over 300
    consecutive steps on random states (large errors, saturation, slack cable and its hold,
    estimates without x_Q, tension or motor state): every output field to 1e-12 relative, the
    flags and modes exactly, and the memory (integral, motor model) carried along."""
    rng = np.random.default_rng(5)
    if isinstance(gains, PayloadGains):
        ctrl, ref_ctrl = PayloadController(P, gains), _RefPayload(gains)
    else:
        ctrl = QuadrotorController(P, gains)
        loop, motors = _RefQuadLoop(gains, P.m_total), _RefMotors(gains.attitude.motor_tau_eff)

        class _RefQuad:
            def compute(self, s, ref, dt):
                out = loop.compute(s, ref, dt)
                out["thrusts"] = motors.command(out["thrusts"], dt, s.motor_thrusts)
                return out

        ref_ctrl = _RefQuad()
    modes, sat = set(), set()
    for k, (t, s) in enumerate(_random_states(rng, plan, 300)):
        ref = reference_at(plan, t if k % 5 else round(k * 0.01, 2), P)  # some M_dot leads
        got = ctrl.compute(s, ref, 0.01)
        want = ref_ctrl.compute(s, ref, 0.01)
        assert got.mode == want["mode"] and got.saturated == want["saturated"], k
        modes.add(got.mode)
        sat.add(got.saturated)
        for name, w in want.items():
            if name in ("mode", "saturated"):
                continue
            w = np.asarray(w, dtype=float)
            scale = max(1.0, float(np.abs(w).max()))
            np.testing.assert_allclose(
                getattr(got, name), w, rtol=1e-12, atol=1e-12 * scale, err_msg=f"{name} at {k}"
            )
    assert sat == {True, False}
    if isinstance(gains, PayloadGains):
        assert modes == {"payload", "quad"}


def test_rate_loop_equals_the_float_reference():
    """RateLoop (compiled) against the Python-float loop it replaced, over random rate commands
    with the motor lead on and the rotor limits cutting in, to 1e-12."""
    from test_allocation import reference_allocate

    from slungenv.envs.actions import RateLoop

    dt = 1e-3
    loop = RateLoop(P, dt)
    k = np.asarray(AttitudeGains().k_Omega)
    Ai, A = np.linalg.inv(P.allocation_matrix), P.allocation_matrix
    lo, hi = P.thrust_min, P.thrust_max
    a = math.exp(-dt / P.motor_tau)
    kappa = (1 - math.exp(-dt / AttitudeGains().motor_tau_eff)) / (1 - a)
    T = None
    rng = np.random.default_rng(9)
    n_sat = 0
    f, c, w = P.hover_thrust, np.zeros(3), np.zeros(3)
    for i in range(2000):
        # A slow random walk with occasional jumps (the jumps saturate the lead).
        jump = rng.uniform() < 0.05
        f = P.hover_thrust * rng.uniform(0.3, 1.7) if jump else f + rng.normal() * 0.01
        c = rng.normal(size=3) * 3.0 if jump else 0.9 * c + rng.normal(size=3) * 0.02
        w = 0.9 * w + rng.normal(size=3) * 0.02
        M = P.J @ (k * (c - w)) + np.cross(w, P.J @ w)
        u = Ai @ np.r_[f, M]
        sat = bool(u.min() < lo or u.max() > hi)
        if sat:
            u = np.array(reference_allocate(Ai, lo, hi, f, *M))
        t = u if T is None else T
        d = t + kappa * (u - t)
        if d.min() < lo or d.max() > hi:
            W = A @ d
            d = np.array(reference_allocate(Ai, lo, hi, *W))
            sat = True
        T = a * t + (1 - a) * d
        got, got_sat = loop.thrusts(f, c, w)
        np.testing.assert_allclose(got, d, rtol=1e-12, atol=1e-12)
        assert got_sat == sat, i
        n_sat += sat
        if i == 1000:
            loop.reset()
            T = None
    assert 100 < n_sat < 1900


def test_reference_point_from_flat_is_the_plan_sample(plan):
    """The packed fast path equals the field-by-field construction; fields are read-only
    views of ``data``; a bad sample is named; hover and the constructor pack the same way."""
    flat = plan.flat(np.linspace(0, plan.duration, 50), P)
    for i in (0, 7, 49, -1):
        fast = ReferencePoint.from_flat(flat, i, t=0.5, yaw=0.2)
        slow = ReferencePoint(**{**fast.as_dict()})
        np.testing.assert_array_equal(fast.data, slow.data)
        for name, v in fast.as_dict().items():
            np.testing.assert_array_equal(v, getattr(slow, name), err_msg=name)
            want = np.asarray(getattr(flat, name))[i] if name not in ("t", "yaw") else None
            if want is not None:
                np.testing.assert_array_equal(v, want, err_msg=name)
        assert fast.t == 0.5 and fast.yaw == 0.2
        assert np.shares_memory(fast.x_L, fast.data) and not fast.x_L.flags.writeable
    assert ReferencePoint.from_flat(flat, 3).yaw == pytest.approx(float(flat.yaw), abs=0)
    bad = plan.flat(np.linspace(0, plan.duration, 5), P)
    bad.x_Q[2, 1] = np.nan
    ReferencePoint.from_flat(bad, 1)
    with pytest.raises(ValueError, match="reference x_Q"):
        ReferencePoint.from_flat(bad, 2)
    h = ReferencePoint.hover(P, [0.0, 1.0, 2.0], yaw=0.3)
    assert h.data.shape == (70,) and h.x_L[1] == 1.0 and h.yaw == 0.3


def test_outputs_do_not_alias_between_steps():
    """Each compute returns its own arrays (logs keep them), and the controller memory is
    one array the reset clears."""
    ref = ReferencePoint.hover(P, [0.0, 0.0, 2.0])
    s = SlungState.from_payload(P, [0.03, 0.0, 2.0])
    for ctrl in (PayloadController(P), QuadrotorController(P)):
        a = ctrl.compute(s, ref, 0.01)
        u = a.thrusts.copy()
        b = ctrl.compute(SlungState.from_payload(P, [0.5, 0.0, 2.0]), ref, 0.01)
        np.testing.assert_array_equal(a.thrusts, u)
        assert not np.shares_memory(a.thrusts, b.thrusts)
        assert np.any(ctrl.mem != 0)
        ctrl.reset()
        assert not np.any(ctrl.mem)
