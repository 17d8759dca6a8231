"""Simulator against independent references: the analytic taut model, the pendulum frequency,
free fall, momentum conservation through a cable snap, the first-order motor law, finite
differences of the readouts, and the camera's pinhole projection."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from slungenv.control.allocation import allocation_inverse
from slungenv.dynamics import simulate
from slungenv.geometry import E3, expm_so3, logm_so3, quat_to_rotmat, rot_angle
from slungenv.model import (
    CABLE_STRETCH_TOLERANCE,
    DEFAULT_TIMESTEP,
    DOWNWARD_CAMERA,
    FLOOR_GEOM,
    PAYLOAD_BODY,
    QUAD_BODY,
    TAG_INNER_GEOM,
    TRACK_CAMERA,
    Box,
)
from slungenv.params import DEFAULT_PARAMS, TAG_THICKNESS
from slungenv.sim import SimulationError, Simulator
from slungenv.state import SlungState
from slungenv.world.metrics import crash_reason

P = DEFAULT_PARAMS
P0 = DEFAULT_PARAMS.replace(motor_tau=0.0)  # thrust = command, as in the analytic model


@pytest.fixture(scope="module")
def sim0() -> Simulator:
    s = Simulator(P0)
    yield s
    s.close()


@pytest.fixture(scope="module")
def sim() -> Simulator:
    s = Simulator(P)
    yield s
    s.close()


def slack_state(x_L, v_L, x_Q, v_Q, R=None, Omega=(0.0, 0.0, 0.0)) -> SlungState:
    x_L, x_Q = np.asarray(x_L, float), np.asarray(x_Q, float)
    r = x_L - x_Q
    return SlungState(
        x_L=x_L,
        v_L=v_L,
        p=r / np.linalg.norm(r),
        p_dot=np.zeros(3),
        R=np.eye(3) if R is None else R,
        Omega=Omega,
        x_Q=x_Q,
        v_Q=v_Q,
    )


def total_momentum(s: SlungState) -> np.ndarray:
    return P.m_Q * s.v_Q + P.m_L * s.v_L


# ---------------------------------------------------------------- MuJoCo vs the analytic model
ANGLES_DEG = (15.0, 25.0, 35.0, 45.0, 55.0, 60.0)


def comparison_case(seed: int) -> tuple[SlungState, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(100 + seed)
    th, az = np.deg2rad(ANGLES_DEG[seed]), rng.uniform(0, 2 * np.pi)
    p = np.array([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), -np.cos(th)])
    p_dot = rng.normal(size=3)
    p_dot -= (p_dot @ p) * p
    p_dot *= rng.uniform(0.5, 1.5) / np.linalg.norm(p_dot)
    s0 = SlungState.from_payload(
        P0,
        x_L=[0.0, 0.0, 3.0],
        v_L=0.5 * rng.normal(size=3),
        p=p,
        p_dot=p_dot,
        R=expm_so3(0.2 * rng.normal(size=3)),
        Omega=0.8 * rng.normal(size=3),
    )
    t = np.arange(100) * 0.01
    w, ph = rng.uniform(2, 6, 4), rng.uniform(0, 2 * np.pi, 4)
    f = P0.hover_thrust * (1.1 + 0.25 * np.sin(w[0] * t + ph[0]))
    M = 4e-3 * np.sin(np.outer(t, w[1:]) + ph[1:])
    return s0, f, M


@pytest.mark.parametrize("seed", range(len(ANGLES_DEG)))
def test_agrees_with_analytic_model(sim0: Simulator, seed: int) -> None:
    """1 s of open-loop (f, M) held 10 ms each from a swinging, spinning taut start."""
    s0, f_seq, M_seq = comparison_case(seed)
    ref = simulate(P0, s0, f_seq, M_seq, 0.01, substeps=5)
    assert min(r.tension for r in ref) > 0.2  # the reference stays taut: the model applies
    start = sim0.reset(s0)
    np.testing.assert_allclose(start.x_Q, s0.x_Q, atol=1e-12)
    Ainv = allocation_inverse(P0)
    n = round(0.01 / sim0.dt)
    err_x = err_p = err_R = err_T = 0.0
    for f, M, r in zip(f_seq, M_seq, ref, strict=True):
        u = Ainv @ np.r_[f, M]
        assert np.all(u > P0.thrust_min) and np.all(u < P0.thrust_max)  # no saturation
        sim0.step_motors(u, n)
        s = sim0.state
        assert s.taut
        err_x = max(err_x, np.linalg.norm(s.x_L - r.x_L))
        err_p = max(err_p, math.degrees(math.acos(min(1.0, s.p @ r.p))))
        err_R = max(err_R, math.degrees(rot_angle(s.R, r.R)))
        err_T = max(err_T, abs(s.tension - r.tension) / r.tension)
    assert sim0.time == pytest.approx(s0.t + 1.0)
    # Reached (1 ms Euler): <= 3.9 mm, 0.15 deg, attitude <= 0.045 deg, tension within 0.6 %.
    assert err_x < 5e-3 and err_p < 0.5 and err_R < 0.2, (err_x, err_p, err_R)
    assert err_T < 0.02, err_T


def test_swing_frequency() -> None:
    """Free small-angle swing at hover thrust: omega = sqrt(g (m_Q + m_L) / (m_Q l))."""
    th = np.deg2rad(2.0)
    s0 = SlungState.from_payload(P0, x_L=[0.0, 0.0, 2.0], p=[np.sin(th), 0.0, -np.cos(th)])
    T_end, omega = 6.0, P0.swing_frequency

    def measured(t: np.ndarray, x: np.ndarray) -> float:
        i = np.flatnonzero(np.signbit(x[:-1]) != np.signbit(x[1:]))
        tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])  # linear interpolation
        assert tc.size >= 6
        return math.pi / np.mean(np.diff(tc))  # half a period between zero crossings

    with Simulator(P0) as s:
        s.reset(s0)
        u = np.full(4, P0.hover_thrust / 4)
        n = round(T_end / s.dt)
        px = np.empty(n)
        for k in range(n):
            s.step_motors(u)
            px[k] = s.state.p[0]
        t_mj = s.dt * np.arange(1, n + 1)
        assert rot_angle(s.state.R, np.eye(3)) < 1e-9  # zero moment: the attitude stays fixed
    ref = simulate(P0, s0, [P0.hover_thrust] * 1200, [np.zeros(3)] * 1200, T_end / 1200)
    t_an = np.array([r.t for r in ref])
    w_mj = measured(t_mj, px)
    w_an = measured(t_an, np.array([r.p[0] for r in ref]))
    assert w_mj == pytest.approx(omega, rel=1e-2)
    assert w_an == pytest.approx(omega, rel=1e-2)
    assert w_mj == pytest.approx(w_an, rel=2e-3)  # reached: ~1e-4


# ---------------------------------------------------------------- slack cable
def test_free_fall_keeps_cable_slack(sim: Simulator) -> None:
    g = P.g
    x_L = np.array([0.2, -0.1, 10.0])
    x_Q = x_L + np.array([0.1, 0.0, 0.85 * P.l])
    sim.reset(slack_state(x_L, [0.0] * 3, x_Q, [0.0] * 3), motor_thrusts=np.zeros(4))
    L0 = sim.cable_length_now
    n = round(0.5 / sim.dt)
    for _ in range(n):
        sim.step_motors(np.zeros(4))
        s = sim.state
        assert not s.taut and s.tension == 0.0
        assert sim.cable_length_now == pytest.approx(L0, abs=1e-9) and L0 < P.l
    t = n * sim.dt
    np.testing.assert_allclose(s.v_L, -g * t * E3, atol=1e-9)
    np.testing.assert_allclose(s.v_Q, -g * t * E3, atol=1e-9)
    # Semi-implicit Euler: x_n = x_0 - g dt^2 n (n + 1) / 2.
    np.testing.assert_allclose(s.x_L, x_L - 0.5 * g * sim.dt**2 * n * (n + 1) * E3, atol=1e-9)
    gyro, acc = sim.imu()
    np.testing.assert_allclose(acc, 0.0, atol=1e-9)  # weightless
    np.testing.assert_allclose(gyro, 0.0, atol=1e-12)


def test_toss_goes_slack_and_retensions(sim0: Simulator) -> None:
    """Payload thrown up 2 m/s: slack, then a snap. The snap is internal (momentum conserved,
    mechanical energy not created), the stretch is bounded by v_rel * dt, nothing blows up."""
    x_L = np.array([0.0, 0.0, 5.0])
    v_toss = 2.0
    s0 = slack_state(x_L, [0.3, 0.0, v_toss], x_L + P0.l * E3, [0.0] * 3)
    sim0.reset(s0)
    u = np.full(4, P0.hover_thrust / 4)  # the total external force is zero
    p0 = total_momentum(sim0.state)

    def energy(s: SlungState) -> float:
        return (
            0.5 * P0.m_L * s.v_L @ s.v_L
            + 0.5 * P0.m_Q * s.v_Q @ s.v_Q
            + P0.g * (P0.m_L * s.x_L[2] + P0.m_Q * s.x_Q[2])
        )

    # The quadrotor is pushed by hover thrust minus its weight, so only the payload's own energy
    # is conserved while slack; the sum with the quadrotor's potential energy and the thrust's
    # work is checked instead: E - work(thrust) must not increase.
    work = 0.0
    E0 = energy(sim0.state)
    was_slack = retensioned = False
    stretch = 0.0
    v_rel_max = 0.0
    for _ in range(round(1.5 / sim0.dt)):
        before = sim0.state
        sim0.step_motors(u)
        s = sim0.state
        work += P0.hover_thrust * 0.5 * (before.v_Q[2] + s.v_Q[2]) * sim0.dt
        L = sim0.cable_length_now
        stretch = max(stretch, L - P0.l)
        v_rel_max = max(v_rel_max, -(s.v_L - s.v_Q) @ s.p)
        was_slack |= L < P0.l - 0.05
        retensioned |= was_slack and s.tension > 0
        np.testing.assert_allclose(total_momentum(s), p0, atol=1e-9)
        assert energy(s) - work <= E0 + 1e-6
        assert rot_angle(s.R, np.eye(3)) < 1e-9  # the cable acts at the centre of mass
    assert was_slack and retensioned
    assert np.linalg.norm(s.v_L) < v_toss + 1.0 and np.all(np.isfinite(s.x_L))
    assert stretch < v_toss * sim0.dt + 2e-4 and stretch < CABLE_STRETCH_TOLERANCE
    assert v_rel_max < v_toss + 1.0


def test_stretch_bounded_under_aggressive_inputs(sim: Simulator) -> None:
    """Random saturating rotor thrusts (tumbling, repeated slack and snaps) for 2 s each."""
    worst, slack_events = 0.0, 0
    for seed in range(4):
        rng = np.random.default_rng(seed)
        sim.reset(SlungState.from_payload(P, x_L=[0.0, 0.0, 50.0]))
        for _ in range(200):
            u = P.hover_thrust / 4 + rng.normal(0.0, 2.5, 4)  # often beyond both limits
            for _ in range(10):
                sim.step_motors(u)
                worst = max(worst, sim.cable_length_now - P.l)
            slack_events += not sim.state.taut
        np.testing.assert_array_less(sim.motor_thrusts, P.thrust_max + 1e-12)
    assert slack_events > 10  # the cable really went slack
    assert worst < CABLE_STRETCH_TOLERANCE, worst  # reached: 0.8 mm


# ---------------------------------------------------------------- motors and readouts
def test_motor_time_constant(sim: Simulator) -> None:
    """Step command hover -> 90 % of max: thrust reaches 63.2 % of the step at t = motor_tau,
    seen both in the motor state and in the total momentum (independent of the actuator)."""
    sim.reset()
    u0, u1 = P.hover_thrust / 4, 0.9 * P.thrust_max
    n = round(4 * P.motor_tau / sim.dt)
    t = sim.dt * np.arange(n)
    act, force = np.empty(n), np.empty(n)
    mom = total_momentum(sim.state)[2]
    for k in range(n):
        act[k] = sim.motor_thrusts.mean()
        sim.step_motors(np.full(4, u1))
        new = total_momentum(sim.state)[2]
        force[k] = (new - mom) / sim.dt + P.m_total * P.g  # total thrust during step k
        mom = new
    np.testing.assert_allclose(force, 4 * act, rtol=1e-9)
    target = u0 + (1 - math.exp(-1)) * (u1 - u0)
    t63 = np.interp(target, act, t)
    t63_force = np.interp(4 * target, force, t)
    assert t63 == pytest.approx(P.motor_tau, rel=0.02)  # reached: exact to interpolation
    assert t63_force == pytest.approx(P.motor_tau, rel=0.02)


def test_readouts_match_finite_differences(sim: Simulator) -> None:
    """Omega is the body rate (R_{k+1} = R_k exp(Omega dt)), velocities are position rates, the
    gyro reads Omega, the accelerometer reads R^T (a + g e3), p_dot is the rate of p."""
    rng = np.random.default_rng(7)
    s0 = SlungState.from_payload(
        P,
        x_L=[0.0, 0.0, 3.0],
        v_L=[0.5, -0.2, 0.1],
        p=[0.3, 0.0, -math.sqrt(1 - 0.09)],
        p_dot=[0.0, 1.0, 0.0],
        R=expm_so3([0.3, -0.2, 0.5]),
        Omega=[1.0, -2.0, 3.0],
    )
    sim.reset(s0)
    dt = sim.dt
    for _ in range(5):
        sim.step_motors(sim.data.ctrl.copy(), 7)
        body = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "quadrotor")
        adr = sim.model.jnt_qposadr[sim.model.body_jntadr[body]]
        q = sim.data.qpos[adr + 3 : adr + 7]  # w-first quaternion of the quadrotor's free joint
        np.testing.assert_allclose(sim.state.R, quat_to_rotmat(q / np.linalg.norm(q)), atol=1e-15)
        sim.step_motors(P.hover_thrust / 4 + rng.uniform(-0.5, 0.5, 4), 3)
        a = sim.state
        gyro, acc = sim.imu()
        sim.step_motors(sim.data.ctrl.copy())
        b = sim.state
        # MuJoCo's Euler uses the new velocity for the position update.
        np.testing.assert_allclose(logm_so3(a.R.T @ b.R) / dt, b.Omega, atol=1e-9)
        np.testing.assert_allclose((b.x_Q - a.x_Q) / dt, b.v_Q, atol=1e-9)
        np.testing.assert_allclose((b.x_L - a.x_L) / dt, b.v_L, atol=1e-9)
        np.testing.assert_allclose(gyro, a.Omega, atol=1e-12)
        np.testing.assert_allclose(acc, a.R.T @ ((b.v_Q - a.v_Q) / dt + P.g * E3), atol=1e-8)
        np.testing.assert_allclose((b.p - a.p) / dt, 0.5 * (a.p_dot + b.p_dot), atol=5e-3)
        assert a.p @ a.p_dot == pytest.approx(0.0, abs=1e-12)


def test_reset_round_trip_and_hover(sim: Simulator) -> None:
    s0 = SlungState.from_payload(
        P,
        x_L=[1.0, 2.0, 3.0],
        v_L=[0.1, 0.2, -0.3],
        p=[0.0, 0.6, -0.8],
        p_dot=[0.5, 0.0, 0.0],
        R=expm_so3([0.1, 0.2, -0.3]),
        Omega=[0.3, 0.2, 0.1],
        t=4.5,
    )
    s = sim.reset(s0, motor_thrusts=[1.0, 2.0, 3.0, 1.5])
    for name in ("x_L", "v_L", "p", "p_dot", "R", "Omega", "x_Q", "v_Q"):
        np.testing.assert_allclose(getattr(s, name), getattr(s0, name), atol=1e-12, err_msg=name)
    assert s.t == 4.5 and sim.time == 4.5
    np.testing.assert_array_equal(s.motor_thrusts, [1.0, 2.0, 3.0, 1.5])
    assert sim.cable_length_now == pytest.approx(P.l, abs=1e-12)
    # A state read back restores the simulation: same continuation, bit for bit.
    rng = np.random.default_rng(9)
    inputs = P.hover_thrust / 4 + rng.normal(0.0, 0.4, (30, 4))
    for u in inputs[:10]:
        sim.step_motors(u, 3)
    mid = sim.state
    for u in inputs[10:]:
        sim.step_motors(u, 3)
    end = sim.state
    sim.reset(mid)
    for u in inputs[10:]:
        sim.step_motors(u, 3)
    again = sim.state
    for name in ("x_L", "v_L", "R", "Omega", "x_Q", "v_Q", "motor_thrusts"):
        np.testing.assert_allclose(
            getattr(again, name), getattr(end, name), atol=1e-12, err_msg=name
        )
    h = sim.reset()
    np.testing.assert_allclose(h.x_Q - h.x_L, P.l * E3, atol=1e-12)
    np.testing.assert_allclose(h.motor_thrusts, P.hover_thrust / 4)
    assert h.tension == pytest.approx(P.m_L * P.g, rel=2e-2) and h.taut  # soft constraint at t=0
    sim.step_motors(h.motor_thrusts, round(0.5 / sim.dt))
    assert sim.state.tension == pytest.approx(P.m_L * P.g, rel=1e-6)  # settled: exact
    gyro, acc = sim.imu()
    np.testing.assert_allclose(acc, P.g * E3, atol=1e-6)


def test_reading_state_does_not_change_the_trajectory() -> None:
    rng = np.random.default_rng(3)
    inputs = P.hover_thrust / 4 + rng.normal(0.0, 0.5, (200, 4))
    with Simulator(P) as a, Simulator(P) as b:
        s0 = SlungState.from_payload(P, x_L=[0, 0, 2.0], p=[0.6, 0.0, -0.8], Omega=[0.5, 0, 0])
        a.reset(s0)
        b.reset(s0)
        for u in inputs:
            a.step_motors(u, 2)
            b.step_motors(u, 2)
            a.state, a.imu(), a.tension  # noqa: B018 - reading has no side effect on physics
        np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
        np.testing.assert_array_equal(a.data.qvel, b.data.qvel)


def test_step_wrench_uses_allocation(sim: Simulator) -> None:
    sim.reset()
    M = np.array([1e-3, -2e-3, 5e-4])
    u = sim.step_wrench(P.hover_thrust, M)
    np.testing.assert_allclose(P.allocation_matrix @ u, np.r_[P.hover_thrust, M], atol=1e-12)
    np.testing.assert_array_equal(sim.data.ctrl, u)
    u = sim.step_wrench(10 * P.f_max, np.zeros(3))  # saturates: all at max
    np.testing.assert_allclose(u, P.thrust_max)


def test_bad_inputs_raise(sim: Simulator) -> None:
    sim.reset()
    t0 = sim.time
    for bad in ([1.0, 2.0, 3.0], [1.0, np.nan, 1.0, 1.0], np.ones((2, 4)), "abcd", [np.inf] * 4):
        with pytest.raises(ValueError, match="thrusts"):
            sim.step_motors(bad)
    with pytest.raises(ValueError, match="nsteps"):
        sim.step_motors(np.ones(4), 0)
    with pytest.raises(ValueError, match="nsteps"):
        sim.step_motors(np.ones(4), 1.5)
    with pytest.raises(ValueError, match="f"):
        sim.step_wrench(float("nan"), np.zeros(3))
    with pytest.raises(ValueError, match="M"):
        sim.step_wrench(1.0, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="M"):
        sim.step_wrench(1.0, np.zeros(4))
    assert sim.time == t0  # nothing was stepped
    with pytest.raises(ValueError, match="motor_thrusts"):
        sim.reset(motor_thrusts=[P.thrust_max + 1, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="cable length"):
        sim.reset(slack_state([0, 0, 1.0], [0] * 3, [0, 0, 1.0 + 1.01 * P.l], [0] * 3))
    half = SlungState.from_payload(P, x_L=[0, 0, 1.0])
    half.v_Q = None
    with pytest.raises(ValueError, match="x_Q and v_Q"):
        sim.reset(half)
    with pytest.raises(TypeError, match="SlungState"):
        sim.reset({"x_L": [0, 0, 1]})


def test_mujoco_warning_raises(
    sim: Simulator, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo also appends the warning to ./MUJOCO_LOG.TXT
    sim.reset(SlungState.from_payload(P, x_L=[0, 0, 1.0], v_L=[1e11, 0.0, 0.0]))
    with pytest.raises(SimulationError, match="BADQVEL"):
        sim.step_motors(np.full(4, P.hover_thrust / 4))
    sim.reset()  # recovers
    sim.step_motors(np.full(4, P.hover_thrust / 4))


def test_rate_period_is_the_rate_loop_then_a_step_at_every_physics_step(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """step_period(rates=...) is RateLoop.thrusts on the true body rate, then step_motors of
    that command for one step, at every physics step: the same trajectory bit for bit, the
    same last command (before the clip) and saturation flag, with commands beyond both limits
    and with motor lag. A non-finite command and a MuJoCo warning raise as step_motors does."""
    from slungenv.envs.actions import RateLoop

    for params in (P, P.replace(motor_tau=0.02)):
        a, b = Simulator(params), Simulator(params)
        start = SlungState.from_payload(params, x_L=[0.1, -0.2, 1.0], v_L=[0.5, 0.0, -0.3])
        a.reset(start)
        b.reset(start)
        la, lb = RateLoop(params, a.dt), RateLoop(params, b.dt)
        rng = np.random.default_rng(4)
        n_sat = 0
        for _ in range(60):
            f = rng.uniform(0.5, 1.5) * params.hover_thrust
            c = rng.uniform(-2.0, 2.0, 3)
            got = b.step_period(10, rates=(f, c, lb))
            sat = False
            for _ in range(10):
                u, s = la.thrusts(f, c, a.omega_view)
                sat = sat or s
                a.step_motors(u)
            assert got.steps == 10 and not got.contact and got.readouts is None
            np.testing.assert_array_equal(got.thrusts, u)
            assert got.saturated == sat
            n_sat += sat
            np.testing.assert_array_equal(a.data.ctrl, b.data.ctrl)
            np.testing.assert_array_equal(la.state, lb.state)
        assert 5 < n_sat < 60
        np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
        np.testing.assert_array_equal(a.data.qvel, b.data.qvel)
        np.testing.assert_array_equal(a.data.act, b.data.act)
    with pytest.raises(ValueError, match="finite"):
        b.step_period(10, rates=(math.nan, np.zeros(3), lb))
    with pytest.raises(ValueError, match="either thrusts or rates"):
        b.step_period(10)
    with pytest.raises(TypeError, match="RateLoop"):
        b.step_period(10, rates=(1.0, np.zeros(3), object()))
    monkeypatch.chdir(tmp_path)
    b.reset(SlungState.from_payload(P, x_L=[0, 0, 1.0], v_L=[1e11, 0.0, 0.0]))
    with pytest.raises(SimulationError, match="BADQVEL"):
        b.step_period(10, rates=(P.hover_thrust, np.zeros(3), RateLoop(P, b.dt)))
    assert b.time == pytest.approx(b.dt)  # after the step that raised it


def test_payload_rests_on_obstacle() -> None:
    """Contacts: the payload lands on a box obstacle and rests on its top face, cable slack."""
    top = 0.5
    box = Box("table", (0.0, 0.0, top / 2), (0.3, 0.3, top / 2))
    with Simulator(P0, obstacles=(box,)) as s:
        x_L = np.array([0.0, 0.0, top + P0.payload_radius + 0.05])
        # Quadrotor held up by thrust = its own weight, cable slack (0.8 l).
        s.reset(slack_state(x_L, [0.0] * 3, x_L + 0.8 * P0.l * E3, [0.0] * 3))
        s.step_motors(np.full(4, P0.m_Q * P0.g / 4), round(1.5 / s.dt))
        st = s.state
        assert st.x_L[2] == pytest.approx(top + P0.payload_radius, abs=2e-3)
        np.testing.assert_allclose(st.v_L, 0.0, atol=1e-3)
        assert not st.taut


def test_other_timestep() -> None:
    with Simulator(P0, timestep=0.002) as s:
        assert s.dt == 0.002 and s.model.opt.timestep == 0.002
        s.step_motors(np.full(4, P0.hover_thrust / 4), 500)
        assert s.time == pytest.approx(1.0)
        np.testing.assert_allclose(s.state.x_L, [0, 0, 1.0], atol=1e-4)
    assert DEFAULT_TIMESTEP == Simulator(P0).dt


# ---------------------------------------------------------------- rendering
def _renderer_or_skip(s: Simulator, camera: str, **kw) -> np.ndarray:
    try:
        return s.render(camera, **kw)
    except mujoco.FatalError as exc:  # no OpenGL backend on this machine (MUJOCO_GL)
        pytest.skip(f"offscreen rendering unavailable: {exc}")


def test_render_track_and_downward(sim: Simulator) -> None:
    sim.reset()
    img = _renderer_or_skip(sim, "track")
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert img.std() > 10  # floor grid, sky, vehicle: not blank
    down = sim.render("downward")
    assert down.shape == (480, 640, 3) and down.std() > 10
    # Pinhole projection of the tag at hover: centre white, ring black (fovy 140 deg).
    H, W = down.shape[:2]
    f_px = 0.5 * H / math.tan(math.radians(140.0 / 2))
    s = sim.state
    cam_z = s.x_Q[2] + P.camera_pos[2]
    depth = cam_z - (s.x_L[2] + P.payload_radius)
    r_out = f_px * P.tag_radius / depth
    r_ring = f_px * 0.5 * (1 + P.tag_inner_ratio) * P.tag_radius / depth
    assert r_out > 2.5  # resolvable
    gray = down.astype(float).mean(axis=2)
    cy, cx = (H - 1) / 2, (W - 1) / 2
    centre = gray[int(round(cy)) - 1 : int(round(cy)) + 1, int(round(cx)) - 1 : int(round(cx)) + 1]
    assert centre.mean() > 170, centre
    for ang in np.linspace(0, 2 * np.pi, 8, endpoint=False):
        v, u = cy + r_ring * math.sin(ang), cx + r_ring * math.cos(ang)
        assert gray[int(round(v)), int(round(u))] < 60
    assert gray.mean() > 60  # the rest of the view is the (lit) floor
    # The cable is drawn in the track view unless hidden (the detector's view hides it).
    assert np.any(img != sim.render("track", show_cable=False))
    sim.close()


def test_downward_camera_axes(sim: Simulator) -> None:
    """Payload swung forward (+x body) appears right of centre, left (+y) appears up."""
    for p, d_uv in (
        ([0.5, 0.0, -math.sqrt(0.75)], (1, 0)),
        ([0.0, 0.5, -math.sqrt(0.75)], (0, -1)),
    ):
        s = sim.reset(SlungState.from_payload(P, x_L=[0, 0, 1.0], p=p))
        img = _renderer_or_skip(sim, "downward").astype(float).mean(axis=2)
        H, W = img.shape
        f_px = 0.5 * H / math.tan(math.radians(70.0))
        rel = s.x_L + [0, 0, P.payload_radius] - (s.x_Q + P.camera_pos)  # R = I
        u = (W - 1) / 2 + f_px * rel[0] / -rel[2]
        v = (H - 1) / 2 - f_px * rel[1] / -rel[2]
        assert np.sign(u - (W - 1) / 2) == d_uv[0] or d_uv[0] == 0
        assert np.sign(v - (H - 1) / 2) == d_uv[1] or d_uv[1] == 0
        # The darkest pixels of the image are the tag's black ring around (u, v).
        ys, xs = np.nonzero(img < 40)
        assert ys.size > 0
        assert math.hypot(xs.mean() - u, ys.mean() - v) < 2.0
    sim.close()


# ------------------------------------------------------------------------------ named readouts
def test_omega_view_is_the_live_quadrotor_rate(sim: Simulator) -> None:
    """omega_view: the quadrotor free joint's angular dofs, looked up here by name."""
    m = sim.model
    quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, QUAD_BODY)
    dof = int(m.jnt_dofadr[m.body_jntadr[quad]])
    Omega = np.array([0.3, -0.2, 0.1])
    sim.reset(SlungState.from_payload(P, x_L=[0.0, 0.0, 1.0], Omega=Omega))
    W = sim.omega_view
    np.testing.assert_array_equal(W, Omega)
    sim.step_motors(np.array([1.0, 2.0, 3.0, 4.0]), 20)  # a moment: Omega changes
    assert W is sim.omega_view  # a view: read once, valid after every step
    np.testing.assert_array_equal(W, sim.data.qvel[dof + 3 : dof + 6])
    np.testing.assert_array_equal(W, sim.state.Omega)
    assert not np.allclose(W, Omega)
    with pytest.raises(ValueError):
        W[0] = 0.0  # read-only
    sim.reset()


def test_contacts_of_the_payload_on_the_floor() -> None:
    """contacts()/n_contacts/crash_reason against MuJoCo's contact list read by id here."""
    with Simulator(P) as s:
        s.reset()
        assert s.n_contacts == 0 and s.contacts() == [] and crash_reason(s) is None
        x_L = np.array([0.0, 0.0, 0.5 * P.payload_radius])  # sunk into the floor
        s.reset(slack_state(x_L, [0.0] * 3, x_L + 0.8 * P.l * E3, [0.0] * 3))
        m, d = s.model, s.data
        assert s.n_contacts == d.ncon >= 1

        def name(kind: mujoco.mjtObj, i: int) -> str:
            return mujoco.mj_id2name(m, kind, i)

        ref = [
            tuple(
                x
                for g in (int(c.geom1), int(c.geom2))
                for x in (
                    name(mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])),
                    name(mujoco.mjtObj.mjOBJ_GEOM, g),
                )
            )
            for c in d.contact[: d.ncon]
        ]
        got = s.contacts()
        assert [tuple(c) for c in got] == ref
        assert {(c.body1, c.geom1) for c in got} | {(c.body2, c.geom2) for c in got} == {
            ("world", FLOOR_GEOM),
            (PAYLOAD_BODY, PAYLOAD_BODY + "_sphere"),
        }
        c = got[0]
        assert crash_reason(s) == f"contact {c.body1}:{c.geom1} / {c.body2}:{c.geom2}"
        assert "floor" in crash_reason(s)


def test_camera_fovy_and_tag_height_match_the_model() -> None:
    """camera_fovy and tag_height against the model read by name here, and the params."""
    p = P.replace(payload_radius=0.04)
    with Simulator(p, camera_fovy=100.0) as s:
        m = s.model
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, DOWNWARD_CAMERA)
        assert s.camera_fovy() == s.camera_fovy(DOWNWARD_CAMERA) == m.cam_fovy[cam] == 100.0
        assert s.camera_fovy(TRACK_CAMERA) == 45.0
        with pytest.raises(ValueError, match="unknown camera"):
            s.camera_fovy("nope")
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TAG_INNER_GEOM)
        assert s.tag_height == float(m.geom_pos[g][2] + m.geom_size[g][1])
        assert s.tag_height == pytest.approx(0.04 + TAG_THICKNESS, abs=1e-15)
    with Simulator(P) as s:
        assert s.camera_fovy() == 140.0
        assert s.tag_height == pytest.approx(P.payload_radius + TAG_THICKNESS, abs=1e-15)


# ------------------------------------------------------- compiled readouts vs numpy references
def _state_ref(sim: Simulator) -> dict:
    """NumPy reference of Simulator.state (the former implementation) from MuJoCo's arrays, by
    name lookups of its own; ``sim`` must be synced (``sim.state`` read just before)."""
    m, d = sim.model, sim.data
    quad = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, QUAD_BODY)
    load = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY)
    qQ, qL = m.jnt_qposadr[m.body_jntadr[quad]], m.jnt_qposadr[m.body_jntadr[load]]
    vQ, vL = m.jnt_dofadr[m.body_jntadr[quad]], m.jnt_dofadr[m.body_jntadr[load]]
    x_Q, x_L = d.qpos[qQ : qQ + 3].copy(), d.qpos[qL : qL + 3].copy()
    v_Q, Omega, v_L = d.qvel[vQ : vQ + 3], d.qvel[vQ + 3 : vQ + 6], d.qvel[vL : vL + 3]
    R = d.xmat[quad].reshape(3, 3)
    a = np.asarray(sim.params.attach_offset, dtype=float)
    x_A, v_A = x_Q + R @ a, v_Q + R @ np.cross(Omega, a)
    r = x_L - x_A
    dist = np.linalg.norm(r)
    p = r / dist
    w = v_L - v_A
    tendon = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, "cable")
    rows = np.flatnonzero(
        (d.efc_type == mujoco.mjtConstraint.mjCNSTR_LIMIT_TENDON) & (d.efc_id == tendon)
    )
    T = float(d.efc_force[rows[0]]) if rows.size else 0.0
    return dict(
        x_L=x_L, v_L=v_L, p=p, p_dot=(w - (w @ p) * p) / dist, R=R, Omega=Omega, x_Q=x_Q,
        v_Q=v_Q, tension=T, taut=T > 0.0, t=float(d.time), motor_thrusts=d.act,
    )  # fmt: skip


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.02, -0.01, -0.03)])
def test_state_kernel_matches_a_numpy_reference(offset) -> None:
    """The compiled state assembly equals the numpy one to 1e-12 (bit for bit is not assumed:
    numpy's sums follow the BLAS build), slack and taut, and every field is fresh memory."""
    params = P.replace(attach_offset=offset)
    s = Simulator(params)
    rng = np.random.default_rng(11)
    # Payload tossed up from a slack cable, spinning vehicle: slack, then the snap and taut.
    x_L = np.array([0.0, 0.0, 5.0])
    R0 = expm_so3([0.2, 0.1, 0.3])
    s.reset(
        slack_state(x_L, [0.3, 0.0, 2.0], x_L - 0.5 * P.l * E3, [0.0] * 3, R0, [1.0, -2.0, 0.5])
    )
    taut = slack = 0
    previous = None
    for _ in range(1200):
        s.step_motors(P.hover_thrust / 4 + rng.uniform(-0.2, 0.2, 4))
        st = s.state
        ref = _state_ref(s)
        for name, v in ref.items():
            got = getattr(st, name)
            if isinstance(v, np.ndarray):
                np.testing.assert_allclose(got, v, rtol=0, atol=1e-12, err_msg=name)
                assert not np.shares_memory(got, s.data.qpos) and not np.shares_memory(
                    got, s.data.qvel
                )
                assert not np.shares_memory(got, s.data.xmat) and not np.shares_memory(
                    got, s.data.act
                )
                if previous is not None:
                    assert not np.shares_memory(got, getattr(previous, name))
            else:
                assert got == pytest.approx(v, rel=1e-12, abs=1e-12), name
        assert s.tension == st.tension
        x_A = ref["x_Q"] + ref["R"] @ np.asarray(offset)
        assert s.cable_length_now == pytest.approx(np.linalg.norm(ref["x_L"] - x_A), abs=1e-12)
        taut += st.taut
        slack += not st.taut
        previous = st
    assert taut > 50 and slack > 50  # both branches of the tension readout ran
    # A state read earlier does not move with the simulation.
    kept = st.x_L.copy(), st.R.copy()
    s.step_motors(np.full(4, P.thrust_max), 20)
    np.testing.assert_array_equal(st.x_L, kept[0])
    np.testing.assert_array_equal(st.R, kept[1])
    s.close()


def test_step_motors_clips_like_numpy_and_refuses_non_finite(sim: Simulator) -> None:
    sim.reset()
    rng = np.random.default_rng(5)
    for _ in range(50):
        u = rng.uniform(P.thrust_min - 1.0, P.thrust_max + 1.0, 4)
        sim.step_motors(u)
        np.testing.assert_array_equal(sim.data.ctrl, np.clip(u, P.thrust_min, P.thrust_max))
    sim.step_motors([-0.0, 0.0, 1.0, 2.0])  # lists and signed zeros as np.clip gives them
    np.testing.assert_array_equal(
        np.signbit(sim.data.ctrl), np.signbit(np.clip([-0.0, 0.0, 1.0, 2.0], P.thrust_min, 9.0))
    )
    before = sim.data.ctrl.copy()
    for bad in ([1.0, np.inf, 1.0, 1.0], np.array([np.nan, 1.0, 1.0, 1.0])):
        with pytest.raises(ValueError, match="thrusts must be finite"):
            sim.step_motors(bad)
    np.testing.assert_array_equal(sim.data.ctrl, before)  # a refused command changes nothing
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        sim.step_motors(np.ones(3))
    sim.step_motors(np.ones(8)[::2])  # a strided view is taken as its values


def test_imu_readout_is_a_copy(sim: Simulator) -> None:
    sim.reset()
    sim.step_motors(np.full(4, P.hover_thrust / 4 + 0.3))
    gyro, acc = sim.imu()
    g0, a0 = gyro.copy(), acc.copy()
    sim.step_motors(np.full(4, P.thrust_max), 5)
    np.testing.assert_array_equal(gyro, g0)
    np.testing.assert_array_equal(acc, a0)
    assert not np.shares_memory(acc, sim.data.sensordata)


# ------------------------------------------------------------------ recorded periods
def _readout_after_step(sim: Simulator) -> np.ndarray:
    """What the per-step readouts give after a step, in ``READ_*`` layout."""
    from slungenv.sim import READ_SIZE

    gyro, acc = sim.imu()
    pose = np.empty(15)
    sim.pose_into(pose)
    row = np.concatenate([[sim.time], gyro, acc, pose, sim.state.x_L])
    assert row.shape == (READ_SIZE,)
    return row


@pytest.mark.parametrize("params", [P, P0])
@pytest.mark.parametrize("mode", ["held", "rates"])
def test_recorded_period_is_the_per_step_loop_with_its_readouts(params, mode):
    """A recorded period (one compiled call) is the same trajectory as the per-step loop, bit
    for bit, and its readouts are what imu(), pose_into(), state and time read after each
    intermediate step (each from an mj_forward there), with read_state the end state's row
    too; a period with a contact stops at the
    same step as the per-step loop, with the readouts of the steps before it."""
    from slungenv.envs.actions import RateLoop
    from slungenv.tasks import make_task

    task = make_task("hover", cable_angle_deg=20.0)
    a = Simulator(task.params.replace(motor_tau=params.motor_tau))
    b = Simulator(task.params.replace(motor_tau=params.motor_tau))
    a.reset(task.start)
    b.reset(task.start)
    la, lb = RateLoop(a.params, a.dt), RateLoop(b.params, b.dt)
    hover = task.params.hover_thrust / 4
    stopped = 0
    for k in range(120):
        scale = 0.3 if k >= 40 else 1.0  # then it falls
        if mode == "held":
            cmd = {"thrusts": hover * np.array([1.0, 1.02, 0.98, 1.0]) * scale}
            cmd_a = cmd
        else:
            Oc = np.array([0.2, -0.1, 0.05])
            cmd = {"rates": (4 * hover * scale, Oc, lb)}
            cmd_a = {"rates": (4 * hover * scale, Oc, la)}
        read_state = k % 2 == 1  # then the readouts end with the end state's row
        rec = b.step_period(10, **cmd, record=True, read_state=read_state)
        rows: list[np.ndarray] = []
        per = a.step_period(
            10, **cmd_a, after_step=lambda s, r=rows: r.append(_readout_after_step(s))
        )
        assert rec.steps == per.steps and rec.contact == per.contact
        n_rows = rec.steps if (read_state and not rec.contact) else rec.steps - 1
        assert (rec.state is not None) == (read_state and not rec.contact)
        assert np.array_equal(rec.readouts, np.array(rows[:n_rows]).reshape(-1, 25))
        assert len(rows) == rec.steps - rec.contact
        np.testing.assert_array_equal(rec.thrusts, per.thrusts)
        assert rec.saturated == per.saturated
        assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)
        assert a.time == b.time and a.n_contacts == b.n_contacts
        assert np.array_equal(a.data.qacc_warmstart, b.data.qacc_warmstart)
        if rec.contact:
            stopped += 1
            assert crash_reason(a) == crash_reason(b) and crash_reason(a)
            break
    assert stopped == 1
    with pytest.raises(ValueError, match="finite"):
        b.step_period(10, [1.0, math.nan, 1.0, 1.0], record=True)
    with pytest.raises(ValueError, match="nsteps"):
        b.step_period(0, np.ones(4))
    with pytest.raises(ValueError, match="exclude"):
        b.step_period(10, np.ones(4), record=True, after_step=lambda s: None)


def test_held_period_stops_where_single_steps_see_the_first_contact():
    """step_motors(stop_on_contact=True) (the compiled period) against single steps through
    the bindings' mj_step, checked one by one through data.ncon: the same step and state."""
    from slungenv.tasks import make_task

    task = make_task("hover", cable_angle_deg=20.0)
    a, b = Simulator(task.params), Simulator(task.params)
    a.reset(task.start)
    b.reset(task.start)
    u = np.full(4, 0.2 * task.params.hover_thrust / 4)
    for _ in range(200):
        n = b.step_motors(u, 10, stop_on_contact=True)
        k = 0
        while k < 10:
            a.step_motors(u)  # one step: mujoco.mj_step(m, d, 1)
            k += 1
            if a.data.ncon:
                break
        assert n == k
        assert np.array_equal(a.data.qpos, b.data.qpos)
        if n < 10:
            break
    assert n < 10 and b.n_contacts > 0


def _far_state(sim: Simulator) -> None:
    """Move the vehicle and payload so that qpos crosses MuJoCo's 1e10 limit (a BADQPOS
    warning) after about five steps of a period."""
    d = sim.data
    v = 0.9e9
    for q0 in (sim._qQ, sim._qL):
        d.qpos[q0] += 1e10 - 4.5 * v * sim.dt
    for v0 in (sim._vQ, sim._vL):
        d.qvel[v0] += v
    mujoco.mj_forward(sim.model, d)


def test_recorded_period_raises_a_warning_with_the_rows_before_it():
    """A MuJoCo warning inside a recorded period raises at the same step and time, with the same
    message, as the per-step loop, and the error carries the readouts of the states the
    per-step loop sensed before it. A period that starts in contact stops after one step."""
    from slungenv.tasks import make_task

    task = make_task("hover")
    u = np.full(4, task.params.hover_thrust / 4)
    errors = []
    for recorded in (False, True):
        sim = Simulator(task.params)
        sim.reset(task.start)
        _far_state(sim)
        rows: list[np.ndarray] = []
        with pytest.raises(SimulationError) as err:
            if recorded:
                sim.step_period(10, u, record=True)
            else:
                sim.step_motors(
                    u, 10, stop_on_contact=True,
                    after_step=lambda s, r=rows: r.append(_readout_after_step(s)),
                )  # fmt: skip
        got = np.array(rows) if not recorded else err.value.readouts
        errors.append((str(err.value), sim.time, got))
        sim.close()
    assert errors[0][:2] == errors[1][:2]
    assert 0 < len(errors[0][2]) < 9 and np.array_equal(errors[0][2], errors[1][2])
    sim = Simulator(task.params)
    start = task.start
    sim.reset(
        SlungState.from_payload(task.params, x_L=[0.0, 0.0, task.params.payload_radius], p=start.p)
    )
    got = sim.step_period(10, np.zeros(4), record=True)  # the payload rests on the floor
    assert got.steps == 1 and got.contact and got.readouts.shape == (0, 25)
    sim.close()


def test_render_samples_are_validated_cached_and_restored():
    sim = Simulator()
    default = sim.model.vis.quality.offsamples
    a = _renderer_or_skip(sim, "downward", width=64, height=48, shadows=False, samples=0)
    b = sim.render("downward", 64, 48, shadows=False)
    assert sim.model.vis.quality.offsamples == default  # put back after creating the renderer
    assert {k[2] for k in sim._renderers} == {0, default}
    assert a.shape == b.shape == (48, 64, 3) and not np.array_equal(a, b)  # anti-aliased edges
    for bad in (-1, 1.5, True, "4"):
        with pytest.raises(ValueError, match="samples"):
            sim.render("downward", 64, 48, samples=bad)
    sim.close()


def test_compiled_mj_step_and_forward_are_the_bindings_calls(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """slungenv.mjc calls the same C functions as mujoco.mj_step / mj_forward: a bouncing,
    spinning free body stepped both ways is the same bit for bit (contacts included), and the
    compiled mj_forward fills the same sensors and mj_getState the same state vector; MuJoCo's
    warnings are counted in data.warning."""
    from slungenv.mjc import address, mj_forward, mj_get_state, mj_step

    xml = """<mujoco><worldbody><geom type='plane' size='5 5 .1'/>
      <body pos='0 0 0.3'><freejoint/><geom type='box' size='.1 .05 .02'/>
      <site name='s'/></body></worldbody>
      <sensor><accelerometer site='s'/><gyro site='s'/></sensor></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    a, b = mujoco.MjData(m), mujoco.MjData(m)
    a.qvel[:] = b.qvel[:] = [0.3, 0.1, 0.0, 1.0, 2.0, 3.0]
    ma, da = address(m), address(a)
    touched = 0
    for _ in range(600):
        mj_step(ma, da)
        mujoco.mj_step(m, b)
        touched += a.ncon > 0
        assert a.time == b.time and a.ncon == b.ncon
    assert touched > 0
    np.testing.assert_array_equal(a.qpos, b.qpos)
    np.testing.assert_array_equal(a.qvel, b.qvel)
    a.qvel[3] = b.qvel[3] = 5.0
    mj_forward(ma, da)
    mujoco.mj_forward(m, b)
    np.testing.assert_array_equal(a.sensordata, b.sensordata)
    assert np.any(a.sensordata != 0.0)
    # the compiled mj_getState: the bindings' state vector, for two component sets
    for spec in (mujoco.mjtState.mjSTATE_INTEGRATION, mujoco.mjtState.mjSTATE_PHYSICS):
        want = np.full(mujoco.mj_stateSize(m, spec), np.nan)
        got = np.full_like(want, np.nan)
        mujoco.mj_getState(m, a, want, spec)
        mj_get_state(ma, da, got, int(spec))
        assert np.array_equal(got, want) and not np.isnan(got).any()
    monkeypatch.chdir(tmp_path)  # MuJoCo also appends the warning to ./MUJOCO_LOG.TXT
    a.qvel[:] = 1e12  # beyond MuJoCo's limit: a warning, not an exception
    mj_step(ma, da)
    assert a.warning.number.any()


def test_a_simulator_refuses_to_be_copied() -> None:
    """A copy would step the original's data through its address: refused with a clear error."""
    import copy
    import pickle

    sim = Simulator(P)
    for f in (copy.copy, copy.deepcopy, pickle.dumps):
        with pytest.raises(TypeError, match="cannot be copied"):
            f(sim)


@pytest.mark.parametrize("mode", ["held", "rates", "after_step"])
def test_period_read_state_is_the_state_read_after_it(mode):
    """step_period(read_state=True) returns, for a period that takes all its steps, exactly
    what .state and .cable_length_now read after it (synced in the same call), in fresh
    memory; the trajectory is the one without read_state; a period that stops on a contact
    returns no state."""
    from slungenv.envs.actions import RateLoop
    from slungenv.tasks import make_task

    task = make_task("hover", cable_angle_deg=30.0)
    a, b = Simulator(task.params), Simulator(task.params)
    a.reset(task.start)
    b.reset(task.start)
    la, lb = RateLoop(a.params, a.dt), RateLoop(b.params, b.dt)
    hover = task.params.hover_thrust / 4
    seen: list[float] = []
    previous = None
    for k in range(200):
        scale = 0.3 if k >= 60 else 1.0  # then it falls to the floor
        kw_a: dict = {"thrusts": hover * np.array([1.0, 1.03, 0.97, 1.0]) * scale}
        kw_b = dict(kw_a)
        if mode == "rates":
            kw_a = {"rates": (4 * hover * scale, np.array([0.3, -0.2, 0.1]), la)}
            kw_b = {"rates": (4 * hover * scale, np.array([0.3, -0.2, 0.1]), lb)}
        if mode == "after_step":
            kw_a["after_step"] = lambda s: seen.append(s.imu()[1][2])
            kw_b["after_step"] = lambda s: seen.append(s.imu()[1][2])
        pa = a.step_period(10, **kw_a, read_state=True)
        pb = b.step_period(10, **kw_b)
        assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)
        if pb.contact:
            assert pa.contact and pa.state is None and math.isnan(pa.cable_length)
            break
        assert not pa.contact and pa.state is not None
        ref = b.state
        for name in ("x_L", "v_L", "p", "p_dot", "R", "Omega", "x_Q", "v_Q", "motor_thrusts"):
            assert np.array_equal(getattr(pa.state, name), getattr(ref, name)), name
            assert not np.shares_memory(getattr(pa.state, name), a.data.qpos)
            if previous is not None:
                assert not np.shares_memory(getattr(pa.state, name), getattr(previous, name))
        assert (pa.state.tension, pa.state.taut, pa.state.t) == (ref.tension, ref.taut, ref.t)
        assert pa.cable_length == b.cable_length_now
        assert np.array_equal(a.imu()[1], b.imu()[1])  # a's data is synced: the same sensors
        previous = pa.state
    else:
        pytest.fail("the vehicle never reached the floor")
    if mode == "after_step":
        assert len(seen) > 500 and len(set(seen)) > 100
