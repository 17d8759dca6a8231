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
