"""The world core (slungenv/world/core.py): one control-period loop for fly and the envs.

Checked against independent things: the env driven with the zero residual must write the very
same flight log as ``fly`` (every series, bitwise: the commander differs, the loop is the same);
a held command must equal the simulator stepped by hand with a contact check after every step;
the rate command must equal the rate loop run by hand; the reference grid must equal the plan's
flatness map evaluated tick by tick.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import slungenv  # noqa: F401  (registers the ids)
from slungenv.envs.actions import RateLoop
from slungenv.flight import fly
from slungenv.params import DEFAULT_PARAMS
from slungenv.sim import Simulator
from slungenv.state import SlungState
from slungenv.tasks import make_task
from slungenv.world.core import LOG_SPEC, ReferenceGrid, World, reference_grid
from slungenv.world.sources import TruthSource


def _run_env(env_id: str, obs_mode: str, seed: int) -> gym.Env:
    env = gym.make(env_id, obs_mode=obs_mode, action_mode="residual").unwrapped
    env.reset(seed=seed)
    while True:
        _, _, term, trunc, _ = env.step(np.zeros(4))
        if term or trunc:
            return env


@pytest.mark.parametrize(
    ("env_id", "obs_mode"), [("slungenv/Swing-v0", "state"), ("slungenv/Hover-v0", "ekf")]
)
def test_env_with_zero_residual_writes_fly_s_log_bitwise(env_id: str, obs_mode: str) -> None:
    env = _run_env(env_id, obs_mode, seed=3)
    source = {"state": "truth", "ekf": "ekf"}[obs_mode]
    res = fly(env.task, "payload", seed=3, state_source=source)
    log = env.world.log.arrays()
    log.update(env.world.log.estimate_arrays())
    assert log.keys() == res.log.keys()
    for k, v in res.log.items():
        assert v.dtype == log[k].dtype and v.shape == log[k].shape, k
        assert np.array_equal(v, log[k], equal_nan=True), k
    assert set(LOG_SPEC) <= set(log)


def test_reference_grid_is_the_flatness_map_per_tick() -> None:
    task = make_task("waypoints", seed=5)
    dt = 0.01
    grid = ReferenceGrid(task, dt, 120)
    for k in (0, 37, 119):
        one = task.flat(np.array([k * dt]))
        assert grid.t[k] == k * dt
        assert np.array_equal(grid.x[k], one.x_L[0]) and np.array_equal(grid.p[k], one.p[0])
        assert np.array_equal(grid.x_Q[k], one.x_Q[0])
        assert grid.cable_angle[k] == math.acos(max(-1.0, min(1.0, -float(one.p[0, 2]))))
        pt = grid.point(k)
        assert pt.t == k * dt and np.array_equal(pt.x_L, one.x_L[0])
    with pytest.raises(ValueError):
        grid.x[0, 0] = 1.0  # shared between envs: read-only


def _world(task, n: int = 50, dt: float = 0.01) -> World:
    sim = Simulator(task.params, obstacles=task.obstacles)
    return World(sim, task, TruthSource(), dt, n, ReferenceGrid(task, dt, n))


def test_hover_grids_are_shared_only_between_equal_references() -> None:
    """A hover task's reference is its constant target: the tasks of two seeds (different
    starts) share one grid, equal field by field to the grid each would build alone; another
    target, model, period or length builds its own; a planned course never shares."""
    dt, n = 0.01, 80
    a, b = make_task("hover", seed=1), make_task("hover", seed=2)
    assert not np.array_equal(a.start.x_L, b.start.x_L)
    ga, gb = reference_grid(a, dt, n), reference_grid(b, dt, n)
    assert gb is ga
    alone = ReferenceGrid(b, dt, n)
    for f in ("t", "x", "v", "a", "p", "x_Q", "cable_angle"):
        assert np.array_equal(getattr(ga, f), getattr(alone, f)), f
    assert ga.yaw == alone.yaw
    other = make_task("hover", seed=1, target=(0.5, 0.0, 1.5))
    heavy = make_task("hover", seed=1, params=DEFAULT_PARAMS.replace(m_L=0.4))
    for g in (
        reference_grid(other, dt, n),
        reference_grid(heavy, dt, n),
        reference_grid(a, 0.02, n),
        reference_grid(a, dt, n + 1),
    ):
        assert g is not ga
    assert not np.array_equal(reference_grid(other, dt, n).x, ga.x)
    w = make_task("waypoints", seed=5)
    assert reference_grid(w, dt, n) is not reference_grid(w, dt, n)


def test_hold_equals_single_steps_checked_for_contacts() -> None:
    P = DEFAULT_PARAMS
    task = make_task("hover", seed=0)
    start = SlungState.from_payload(P, x_L=[0.0, 0.0, 0.06])  # payload 3 cm above the floor
    w = _world(task)
    w.reset(start, np.random.default_rng(0))
    u = np.full(4, P.thrust_min)
    ref = Simulator(P)
    ref.reset(start)
    crash_time = None
    for _period in range(20):
        w.hold(u)
        if w.crash is not None:
            break
    for _ in range(200):
        ref.step_motors(u)
        if ref.data.ncon:
            crash_time = ref.time
            break
    assert w.crash is not None and w.crash[0].startswith("contact")
    assert crash_time is not None and w.crash[1] == crash_time
    assert np.array_equal(w.sim.data.qpos, ref.data.qpos)
    # The state at the contact is the flight's last one (the env scores its crash step on it).
    assert w.fresh and np.array_equal(w.truth.x_L, ref.state.x_L)
    assert np.array_equal(w.truth.x_Q, ref.state.x_Q)


def test_the_end_state_crash_test_of_a_period_is_crash_reason_on_that_state() -> None:
    """The period kernel tests its end state (arena, the cable through an obstacle) in the same
    compiled call; the world's crash must be :func:`crash_reason` on the state it ends with,
    each way to end, in the simulator with obstacles and in the batch of the vector env."""
    from dataclasses import replace

    from slungenv.crash import ARENA_HALF_SIZE, END_CONTACT, END_NONE
    from slungenv.model import Box
    from slungenv.sim import drive
    from slungenv.world.batch import run_periods
    from slungenv.world.metrics import crash_reason

    P = DEFAULT_PARAMS
    u = np.full(4, P.hover_thrust / 4)
    hover = SlungState.from_payload(P, x_L=[0.0, 0.0, 1.0])
    # A thin slab around the cable's middle (no body touches it), one far away, none.
    slab = Box("slab", (0.0, 0.0, 1.0 + 0.5 * P.l), (0.3, 0.3, 0.01))
    far = Box("far", (5.0, 5.0, 1.0), (0.1, 0.1, 0.1))
    # The payload 1 mm inside the arena, leaving it at 2 m/s: out after the first period.
    edge = SlungState.from_payload(P, x_L=[ARENA_HALF_SIZE - 1e-3, 0.0, 1.0], v_L=[2.0, 0, 0])
    cases = [
        ((far, slab), hover, "cable through slab"),
        ((far,), hover, None),
        ((), edge, "left the arena"),
    ]
    for obstacles, start, want in cases:
        task = replace(make_task("hover", seed=0), obstacles=obstacles, start=start)
        worlds = []
        for _ in range(2):
            w = _world(task, n=3)
            w.reset(start, np.random.default_rng(0))
            worlds.append(w)
        one, batched = worlds
        one.hold(u)
        gen = batched.hold_steps(u)
        (res,) = run_periods([next(gen)])
        drive(gen, res)
        for w in (one, batched):
            got = None if w.crash is None else w.crash[0]
            assert got == want == crash_reason(w.sim, w.truth, obstacles), (want, got)
            if want is not None:
                assert w.crash[1] == w.sim.time == w.truth.t
        assert np.array_equal(one.truth.x_L, batched.truth.x_L)
    # A contact that begins with the end state of a period (no step of it ended in one): the
    # payload falling onto the floor, found by the period's closing forward (END_CONTACT),
    # three periods in; the next period would meet it only after its first step.
    fall = SlungState.from_payload(P, x_L=[0.0, 0.0, 0.207], v_L=[0.0, 0.0, -6.0])
    task = replace(make_task("hover", seed=0), start=fall)
    probe = Simulator(P)
    probe.reset(fall)
    ends = [probe.step_period(10, u, read_state=True) for _ in range(3)]
    assert [p.state is not None and p.end for p in ends] == [END_NONE, END_NONE, END_CONTACT]
    w = _world(task, n=10)
    w.reset(fall, np.random.default_rng(0))
    while w.crash is None:
        w.hold(u)
    assert w.ticks == 3 and w.crash[1] == w.sim.time == probe.time
    assert w.crash[0].startswith("contact") and w.crash[0] == crash_reason(w.sim, w.truth)
    with pytest.raises(ValueError, match="obstacles"):
        World(
            Simulator(P), replace(make_task("hover"), obstacles=(far,)), TruthSource(), 0.01, 3,
            ReferenceGrid(make_task("hover"), 0.01, 3),
        )  # fmt: skip


def test_rate_command_is_the_rate_loop_at_every_physics_step() -> None:
    P = DEFAULT_PARAMS
    task = make_task("hover", seed=0)
    w = _world(task)
    w.reset(task.start, np.random.default_rng(0))
    loop_a, loop_b = RateLoop(P, w.sim.dt), RateLoop(P, w.sim.dt)
    ref = Simulator(P)
    ref.reset(task.start)
    f, rates = P.hover_thrust * 1.02, np.array([0.3, -0.2, 0.1])
    for _ in range(5):
        u_w, _ = w.hold(rates=(f, rates, loop_a))
        for _ in range(w.n_substeps):
            u, _ = loop_b.thrusts(f, rates, ref.omega_view)
            ref.step_motors(u)
        assert np.array_equal(u_w, u)
    assert np.array_equal(w.sim.data.qpos, ref.data.qpos)
    assert w.ticks == 5 and w.fresh and w.crash is None


def test_log_columns_are_the_states_logged() -> None:
    task = make_task("hover", seed=0)
    w = _world(task, n=7)
    assert w.log.arrays()["t"].shape == (0,) and w.log.arrays()["quat"].shape == (0, 4)
    assert w.log.estimate_arrays() == {}
    w.reset(task.start, np.random.default_rng(0))
    states = []
    for k in range(3):
        states.append(w.estimate(None))
        w.log.command(k, np.full(4, 1.0 + k), 2.0, np.zeros(3), False, 1)
        w.hold(np.full(4, task.params.hover_thrust / 4))
    log = w.log.arrays()
    assert all(v.shape[0] == 3 for v in log.values())
    assert np.array_equal(log["x_L"], [s.x_L for s in states])
    assert np.array_equal(log["tilt"], [math.acos(min(1.0, s.R[2, 2])) for s in states])
    assert np.array_equal(log["x_L_ref"], w.ref.x[:3]) and np.array_equal(log["t"], w.ref.t[:3])
    assert np.array_equal(log["thrust_cmd"][:, 0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="tick 5"):
        w.log.state(5, 0.05, states[0], states[0], False)


def test_world_checks_its_grid_and_period() -> None:
    task = make_task("hover", seed=0)
    sim = Simulator(task.params)
    with pytest.raises(ValueError, match="whole number"):
        World(sim, task, TruthSource(), 0.0105, 10, ReferenceGrid(task, 0.0105, 10))
    with pytest.raises(ValueError, match="reference grid"):
        World(sim, task, TruthSource(), 0.01, 10, ReferenceGrid(task, 0.01, 9))


def test_slack_is_judged_against_the_simulated_cable() -> None:
    """A randomised episode's cable is the drawn one: the log's slack flag compares the cable's
    length with that l (not the nominal model's), as the env always did."""
    env = gym.make("slungenv/Hover-v0", obs_mode="state", randomize=True).unwrapped
    for seed in range(20):
        env.reset(seed=seed)
        if env.params.l < env.nominal_params.l - 0.01:
            break
    else:
        pytest.fail("no drawn cable is 1 cm shorter than the nominal one")
    w = env.world
    assert w.sim.params is env.params
    # The state at reset is taut on the drawn, shorter cable: not slack against it, while
    # against the nominal length it would count as slack.
    assert w.cable_length == pytest.approx(env.params.l, abs=1e-4)
    assert not w.slack
    assert env.world.log.arrays(("slack",))["slack"].tolist() == [False]


def _slab_reference(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """The segment-box slab test in plain Python (the former implementation)."""
    d = b - a
    t0, t1 = 0.0, 1.0
    for i in range(3):
        if abs(d[i]) < 1e-15:
            if a[i] < lo[i] or a[i] > hi[i]:
                return False
            continue
        u0, u1 = (lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]
        if u0 > u1:
            u0, u1 = u1, u0
        t0, t1 = max(t0, u0), min(t1, u1)
        if t0 > t1:
            return False
    return True


def test_crash_geometry_against_a_python_reference() -> None:
    """The compiled segment-box test equals the plain slab method on random segments (axis-
    parallel ones included), and crash_reason names the arena and the first box crossed."""
    from slungenv.model import Box
    from slungenv.world.metrics import ARENA_HALF_SIZE, crash_reason, segment_hits_box

    rng = np.random.default_rng(3)
    box = Box("frame", (0.5, -0.2, 1.0), (0.3, 0.1, 0.6))
    lo = np.asarray(box.pos) - np.asarray(box.half_size)
    hi = np.asarray(box.pos) + np.asarray(box.half_size)
    hits = 0
    for _ in range(3000):
        a, b = rng.uniform(-1.0, 2.0, 3), rng.uniform(-1.0, 2.0, 3)
        if rng.random() < 0.2:
            b[rng.integers(3)] = a[rng.integers(3)] = a[0]  # a component parallel to an axis
        got = segment_hits_box(a, b, box)
        assert got == _slab_reference(a, b, lo, hi)
        hits += got
    assert 100 < hits < 2900  # both outcomes well represented

    class NoContact:
        n_contacts = 0

    sim = NoContact()
    state = SlungState.from_payload(DEFAULT_PARAMS, x_L=[0.5, -0.2, 1.0])
    other = Box("other", (5.0, 5.0, 1.0), (0.1, 0.1, 0.1))
    assert crash_reason(sim, state, (other, box)) == "cable through frame"
    assert crash_reason(sim, state, (other,)) is None
    assert crash_reason(sim, state) is None
    far = SlungState.from_payload(DEFAULT_PARAMS, x_L=[0.0, ARENA_HALF_SIZE + 0.01, 1.0])
    assert crash_reason(sim, far, (box,)) == "left the arena"
    edge = SlungState.from_payload(DEFAULT_PARAMS, x_L=[0.0, 0.0, -ARENA_HALF_SIZE])
    assert crash_reason(sim, edge) is None
    bad = SlungState.from_payload(DEFAULT_PARAMS, x_L=[0.0, 0.0, 1.0])
    bad.x_L = np.array([0.0, math.nan, 1.0])
    assert crash_reason(sim, bad, (box,)) == "left the arena"


def _crashing_tasks() -> list:
    """A flight that starts on a slack cable (the cascade's fallback mode first), and flights
    that end each way a compiled chunk can stop: a contact within a period (the payload thrown
    at the floor), the end state's crash (the cable through a slab; leaving the arena)."""
    from dataclasses import replace

    from slungenv.crash import ARENA_HALF_SIZE
    from slungenv.model import Box

    P = DEFAULT_PARAMS
    hover = make_task("hover", seed=0)
    slab = Box("slab", (0.0, 0.0, 1.0 + 0.5 * P.l), (0.3, 0.3, 0.01))
    thrown = SlungState.from_payload(P, x_L=[0.0, 0.0, 0.3], v_L=[0.0, 0.0, -6.0])
    edge = SlungState.from_payload(P, x_L=[ARENA_HALF_SIZE - 0.05, 0, 1.0], v_L=[4.0, 0, 0])
    slack = SlungState(
        x_L=[0, 0, 1.0], v_L=[0, 0, 0], p=[0, 0, -1.0], p_dot=[0, 0, 0], R=np.eye(3),
        Omega=[0, 0, 0], x_Q=[0, 0, 1.0 + 0.5 * P.l], v_Q=[0, 0, 0],
    )  # fmt: skip
    return [
        (replace(hover, start=slack), None),  # the slack-cable fallback, then the cascade
        (replace(hover, start=thrown), "contact"),
        (
            replace(hover, obstacles=(slab,), start=SlungState.from_payload(P, x_L=[0, 0, 1.0])),
            "cable through slab",
        ),  # fmt: skip
        (replace(hover, start=edge), "left the arena"),
    ]


@pytest.mark.parametrize("chunk", [250, 7])
def test_the_compiled_expert_flight_is_fly_s_python_loop_bitwise(monkeypatch, chunk) -> None:
    """fly on truth with the payload cascade runs in compiled chunks (slungenv.world.expert);
    the Python loop (the same World, the controller's own compute, a period per hold) must give
    the same flight: every log series and metric, bit for bit, on whole courses (a plan with
    obstacles, a plant unlike the model) and on flights that end each way a chunk can stop,
    with chunks that end between ticks; the progress bar counts every tick flown."""
    import slungenv.flight as F
    from slungenv.world.expert import ExpertFlight

    run = ExpertFlight.run
    monkeypatch.setattr(
        ExpertFlight, "run", lambda self, n, progress=None: run(self, n, progress, chunk)
    )
    counted: list[int] = []

    class Bar:
        def update(self, k: int) -> None:
            counted.append(k)

        def close(self) -> None:
            pass

    monkeypatch.setattr(F, "_progress", lambda total, label, show: Bar())
    cases = [
        (make_task("waypoints", seed=3), {}, None),
        (make_task("window", seed=1), {}, None),
        (make_task("swing", seed=2), {"plant": {"m_L": DEFAULT_PARAMS.m_L * 1.4}}, None),
        *[(task, {}, want) for task, want in _crashing_tasks()],
    ]
    used = []
    of = ExpertFlight.of
    for task, kw, want in cases:
        monkeypatch.setattr(ExpertFlight, "of", lambda *a: used.append(of(*a)) or used[-1])
        counted.clear()
        fast = fly(task, "payload", **kw)
        assert used and used[0] is not None  # the compiled flight, not the Python loop twice
        assert sum(counted) == len(fast.log["t"])
        monkeypatch.setattr(ExpertFlight, "of", lambda *a: None)
        counted.clear()
        slow = fly(task, "payload", **kw)
        assert sum(counted) == len(slow.log["t"])
        assert fast.log.keys() == slow.log.keys()
        for k, v in slow.log.items():
            assert np.array_equal(v, fast.log[k], equal_nan=True), (task.name, k)
        assert fast.metrics == slow.metrics, task.name
        reason = fast.metrics["crash_reason"]
        assert (reason is None) if want is None else reason.startswith(want), (want, reason)
        used.clear()


def a_log_mode(w: World) -> np.ndarray:
    return w.log.arrays(("mode",))["mode"]


def test_the_compiled_expert_flight_leaves_the_world_as_the_python_loop() -> None:
    """After the compiled chunks the world is where fly's Python loop leaves it: the ticks, the
    crash, the true state (every field and its time, MuJoCo's), the controller's memory and the
    simulator's data (also after a MuJoCo warning, whose reset of the data stays)."""
    from dataclasses import replace

    import slungenv.flight as F
    from slungenv.control import PayloadController
    from slungenv.world.expert import ExpertFlight

    dt = 0.01
    spin = SlungState.from_payload(DEFAULT_PARAMS, x_L=[0, 0, 1.0], Omega=[1e11, 0, 0])
    warned = (replace(make_task("hover"), start=spin), "simulation error")  # MuJoCo's warning
    for task, _ in [(make_task("waypoints", seed=4), None), *_crashing_tasks(), warned]:
        n = int(math.ceil(task.duration / dt - 1e-9))
        worlds, ctrls = [], []
        for _ in range(2):
            w = _world(task, n=n, dt=dt)
            w.reset(task.start, np.random.default_rng(0))
            worlds.append(w)
            ctrls.append(PayloadController(task.params))
        ExpertFlight.of(worlds[0], ctrls[0], dt).run(n, chunk=13)
        st = task.start
        if np.linalg.norm(st.x_L - st.x_Q) < task.params.l - 0.01:  # slack: the fallback flown
            assert not a_log_mode(worlds[0]).all()
        F._python_loop(worlds[1], ctrls[1], n, dt, worlds[1].sim, 0, [], (8, 8), None)
        a, b = worlds
        assert (a.ticks, a.crash, a.fresh, a.cable_length) == (
            b.ticks,
            b.crash,
            b.fresh,
            b.cable_length,
        )
        assert a.truth.t == b.truth.t
        assert not a.fresh or a.truth.t == a.sim.data.time  # (a failure keeps the last state)
        for f in ("x_L", "v_L", "p", "p_dot", "R", "Omega", "x_Q", "v_Q", "motor_thrusts"):
            assert np.array_equal(getattr(a.truth, f), getattr(b.truth, f)), f
        assert a.truth.tension == b.truth.tension
        assert np.array_equal(ctrls[0].mem, ctrls[1].mem)
        for f in ("ctrl", "act", "qpos", "qvel", "qacc_warmstart", "sensordata"):  # the data
            assert np.array_equal(getattr(a.sim.data, f), getattr(b.sim.data, f)), f
        assert a.sim.data.time == b.sim.data.time
        for k, v in b.log.arrays().items():
            assert np.array_equal(v, a.log.arrays()[k], equal_nan=True), k


def test_the_compiled_expert_flight_refuses_bad_arguments() -> None:
    """A tick count past the world or its reference table (the kernel does not check its
    indices), a negative or fractional one, and a chunk that would never advance: ValueError
    naming the value, before any tick; the flight applies only to what it compiles."""
    from slungenv.control import AdaptivePayloadController, PayloadController
    from slungenv.world.expert import ExpertFlight

    task = make_task("hover", seed=0)
    w = _world(task, n=20)
    w.reset(task.start, np.random.default_rng(0))
    flight = ExpertFlight.of(w, PayloadController(task.params), 0.01)
    for n in (-1, 1.5, True, 21):
        with pytest.raises(ValueError, match=r"\bn\b"):
            flight.run(n)
    for chunk in (0, -3, True, 2.0):
        with pytest.raises(ValueError, match="chunk"):
            flight.run(5, chunk=chunk)
    assert w.ticks == 0 and w.log.n == 0
    assert ExpertFlight.of(w, AdaptivePayloadController(task.params), 0.01) is None
    with pytest.raises(ValueError, match="dt"):
        ExpertFlight.of(w, PayloadController(task.params), 0.0)
