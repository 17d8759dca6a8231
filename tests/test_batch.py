"""Batched control periods (slungenv.world.batch) against each simulator's own period.

Reference: :meth:`Simulator.step_period`, one simulator at a time (itself tested against the
per-step bindings in tests/test_sim.py). The batch must give every simulator exactly (bitwise)
that period: the same steps, contact, warning, readouts, end state, rate-loop state and data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from slungenv.envs.actions import RateLoop
from slungenv.params import DEFAULT_PARAMS as P
from slungenv.sim import PERIOD_ARG, PeriodCall, SimulationError, Simulator, drive
from slungenv.state import SlungState
from slungenv.world.batch import _STATIC, PhysicsThreads, run_periods

P0 = P.replace(motor_tau=0.0)

# (params, start, rate loop?, record, read_state, steps per period): held commands and the
# rate loop, with and without motor lag, recorded or not; one falls to the floor (a contact),
# one starts with an absurd velocity (a MuJoCo warning on its first step).
CASES = [
    (P, dict(x_L=[0.1, -0.2, 1.0], v_L=[0.5, 0.0, -0.3]), False, True, True, 10),
    (P0, dict(x_L=[0.0, 0.3, 1.2], v_L=[0.0, 0.4, 0.0]), True, True, True, 10),
    (P, dict(x_L=[0.2, 0.2, 0.9], v_L=[-0.3, 0.1, 0.2]), True, True, False, 7),
    (P0, dict(x_L=[0.0, 0.0, 1.0], v_L=[0.0, 0.0, 0.0]), False, False, False, 10),
    (P, dict(x_L=[0.0, 0.0, 0.35], v_L=[0.0, 0.0, -2.0]), False, True, True, 20),  # contact
    (P0, dict(x_L=[0.0, 0.0, 1.0], v_L=[1e11, 0.0, 0.0]), False, True, True, 10),  # warning
]


def _pair(params, start):  # noqa: ANN001, ANN202
    a, b = Simulator(params), Simulator(params)
    s = SlungState.from_payload(params, **start)
    a.reset(s)
    b.reset(s)
    return a, b


def _command(params, k: int, w: int, loop: RateLoop | None) -> dict:  # noqa: ANN001
    rng = np.random.default_rng([k, w])
    f = rng.uniform(0.6, 1.4) * params.hover_thrust
    if loop is None:
        return {"thrusts": f / 4 * (1.0 + 0.05 * rng.standard_normal(4))}
    return {"rates": (f, rng.uniform(-2.0, 2.0, 3), loop)}


def _outcome(run) -> tuple:  # noqa: ANN001
    try:
        return ("ok", run())
    except SimulationError as exc:
        return ("error", str(exc), exc.readouts)


def test_run_periods_is_each_simulators_own_period(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    pairs = [_pair(params, start) for params, start, *_ in CASES]
    loops = [
        (RateLoop(a.params, a.dt), RateLoop(b.params, b.dt)) if case[2] else (None, None)
        for case, (a, b) in zip(CASES, pairs, strict=True)
    ]
    live = list(range(len(CASES)))
    # this thread alone, and the worlds split over 2 and over 4 threads (slices of 1 or 2)
    threads = [None, PhysicsThreads(2), PhysicsThreads(4)]
    seen = {"contact": 0, "warning": 0, "full": 0}
    for k in range(30):
        want, gens, calls = {}, {}, []
        for w in live:
            _, _, _, record, read_state, n = CASES[w]
            (a, b), (la, lb) = pairs[w], loops[w]
            params = a.params
            kw = dict(record=record, read_state=read_state)
            cmd = _command(params, k, w, la)
            want[w] = _outcome(lambda a=a, n=n, c=cmd, kw=kw: a.step_period(n, **c, **kw))
            gens[w] = b.period_steps(n, **_command(params, k, w, lb), **kw)
            call = next(gens[w])
            assert isinstance(call, PeriodCall) and call.sim is b
            calls.append(call)
        outs = run_periods(calls, threads[k % 3])
        for w, out in zip(live, outs, strict=True):
            got = _outcome(lambda g=gens[w], out=out: drive(g, out))
            (a, b), (la, lb) = pairs[w], loops[w]
            assert got[0] == want[w][0], f"world {w} period {k}"
            if got[0] == "error":
                assert got[1] == want[w][1]
                assert np.array_equal(got[2], want[w][2])
                seen["warning"] += 1
            else:
                p, q = want[w][1], got[1]
                assert (p.steps, p.contact, p.saturated) == (q.steps, q.contact, q.saturated)
                assert np.array_equal(p.thrusts, q.thrusts)
                assert (p.readouts is None) == (q.readouts is None)
                if p.readouts is not None:
                    assert np.array_equal(p.readouts, q.readouts)
                assert (p.state is None) == (q.state is None)
                if p.state is not None:
                    for f in ("x_L", "v_L", "p", "p_dot", "R", "Omega", "x_Q", "v_Q"):
                        assert np.array_equal(getattr(p.state, f), getattr(q.state, f)), f
                    assert p.state.tension == q.state.tension and p.state.t == q.state.t
                    assert p.cable_length == q.cable_length
                seen["contact"] += p.contact
                seen["full"] += p.steps == CASES[w][5]
            for x in ("qpos", "qvel", "act", "ctrl", "qacc_warmstart"):
                assert np.array_equal(getattr(a.data, x), getattr(b.data, x)), (w, k, x)
            assert a.time == b.time
            if la is not None:
                assert np.array_equal(la.state, lb.state)
        # a world that crashed or warned is not stepped again (its flight would end there)
        live = [w for w in live if want[w][0] == "ok" and not want[w][1].contact]
    assert seen["contact"] == 1 and seen["warning"] == 1 and seen["full"] > 100
    for t in threads[1:]:
        t.close()
    with pytest.raises(ValueError, match="threads"):
        PhysicsThreads(0)


def test_run_periods_refuses_a_simulator_twice() -> None:
    sim = Simulator(P)
    g1 = sim.period_steps(10, np.full(4, P.hover_thrust / 4))
    c1 = next(g1)
    with pytest.raises(ValueError, match="same simulator"):
        run_periods([c1, c1])
    assert run_periods([]) == []


def test_a_simulators_fixed_period_arrays_never_change() -> None:
    """The batch reads the addresses of a simulator's fixed arrays once (its contract): the
    same objects in every call, after resets and with either command."""
    sim = Simulator(P)
    loop = RateLoop(P, sim.dt)
    fixed = [PERIOD_ARG[k] for _, _, k in _STATIC]
    fixed += [PERIOD_ARG[k] for k in ("warn", "xmat", "box_lo", "box_hi")]
    first = None
    for k in range(4):
        if k == 2:
            sim.reset(SlungState.from_payload(P, x_L=[0.3, 0.0, 1.1], v_L=[0.0, 0.0, 0.0]))
        cmd = (
            {"rates": (P.hover_thrust, np.zeros(3), loop)}
            if k % 2
            else {"thrusts": np.full(4, P.hover_thrust / 4)}
        )
        g = sim.period_steps(10, **cmd, record=True, read_state=True)
        call = next(g)
        if first is None:
            first = call
        assert all(call.args[i] is first.args[i] for i in fixed)
        drive(g, run_periods([call])[0])
