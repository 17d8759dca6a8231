"""Tasks: construction, seeded reproduction, geometry of the window, waypoint files, criteria."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from slungenv.flight import segment_hits_box
from slungenv.params import DEFAULT_PARAMS as P
from slungenv.tasks import (
    TASK_NAMES,
    SuccessCriterion,
    load_waypoints,
    make_task,
    random_waypoints,
)


def test_unknown_task_lists_valid_names():
    with pytest.raises(ValueError) as exc:
        make_task("loop")
    for name in TASK_NAMES:
        assert name in str(exc.value)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"name": "swing", "waypoints": [[0, 0, 1], [1, 0, 1]]}, "waypoints"),
        ({"name": "hover", "speed": 3}, "speed"),
        ({"name": "hover", "cable_angle_deg": 95.0}, "cable_angle_deg"),
        ({"name": "hover", "seed": 1.5}, "seed"),
    ],
)
def test_bad_task_options(kw, match):
    with pytest.raises(ValueError, match=match):
        make_task(**kw)


@pytest.mark.parametrize("seed", [0, 3])
def test_hover_start_is_the_requested_swing(seed):
    task = make_task("hover", seed=seed)
    s = task.start
    assert math.degrees(s.cable_angle) == pytest.approx(60.0, abs=1e-9)
    np.testing.assert_allclose(s.x_Q, task.hover_target + [0.0, 0.0, P.l], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s.x_L - s.x_Q), P.l, atol=1e-12)
    np.testing.assert_allclose(s.v_L, 0.0)
    # The reference is the constant hover: thrust = total weight, cable vertical.
    ref = task.reference(1.0)
    assert ref.f == pytest.approx(P.hover_thrust)
    np.testing.assert_allclose(ref.p, [0.0, 0.0, -1.0], atol=1e-12)
    again = make_task("hover", seed=seed)
    np.testing.assert_array_equal(again.start.x_L, s.x_L)


def test_hover_seeds_change_the_direction():
    a, b = make_task("hover", seed=0).start.p, make_task("hover", seed=1).start.p
    assert not np.allclose(a, b)


def test_random_waypoints_are_seeded_and_within_bounds():
    for seed in range(10):
        w = random_waypoints(seed)
        np.testing.assert_array_equal(w, random_waypoints(seed))
        assert 4 <= len(w) <= 6
        assert np.all(w[:, :2] >= -1.5) and np.all(w[:, :2] <= 1.5)
        assert np.all(w[:, 2] >= 1.2) and np.all(w[:, 2] <= 2.2)
        d = np.linalg.norm(np.diff(w, axis=0), axis=1)
        assert np.all(d >= 0.6) and np.all(d <= 2.0)
    assert not np.allclose(random_waypoints(0)[0], random_waypoints(1)[0])


def _cable_angles(task, n=3000):
    """Cable angle from the plan's acceleration alone: p = -(a + g e3)/|a + g e3|."""
    t = np.linspace(0.0, task.trajectory.duration, n)
    a = task.trajectory.derivatives(t, 2)[2]
    u = a + P.g * np.array([0.0, 0.0, 1.0])
    return np.degrees(np.arccos(u[:, 2] / np.linalg.norm(u, axis=1)))


def test_swing_plan_exceeds_55_degrees_within_the_limits():
    task = make_task("swing")
    assert _cable_angles(task).max() > 55.0
    assert task.info["plan_max_swing_deg"] == pytest.approx(_cable_angles(task).max(), abs=0.5)
    assert task.trajectory.alpha > 0 and task.trajectory.binding_constraint is not None
    np.testing.assert_allclose(task.start.x_L, task.trajectory.waypoints[0])


def test_waypoints_task_uses_given_feasible_durations_and_random_by_default():
    w = [[0.0, 0.0, 1.5], [1.0, 0.0, 1.5], [1.0, 1.0, 1.8]]
    task = make_task("waypoints", waypoints=w, durations=[3.0, 3.0])
    np.testing.assert_allclose(task.trajectory.durations, [3.0, 3.0])
    np.testing.assert_allclose(task.trajectory.waypoints, w)
    assert task.duration == pytest.approx(7.0)
    rnd = make_task("waypoints", seed=5)
    np.testing.assert_allclose(rnd.trajectory.waypoints, random_waypoints(5))
    with pytest.raises(ValueError, match="durations"):
        make_task("waypoints", waypoints=w, durations=[1.0])


def test_window_needs_the_swing_and_the_plan_clears_it():
    task = make_task("window")
    win, r = task.window, P.payload_radius
    hanging = P.l + r + P.frame_height
    assert win.height < P.l < hanging  # no hanging configuration fits through
    t = np.linspace(0.0, task.trajectory.duration, 3000)
    fo = task.flat(t)
    # Independent clearance check on the plan: payload sphere and cable against every box.
    for box in task.obstacles:
        c, h = np.asarray(box.pos), np.asarray(box.half_size)
        d = np.linalg.norm(np.maximum(np.abs(fo.x_L - c) - h, 0.0), axis=1)
        assert d.min() > r
        assert not any(segment_hits_box(a, b, box) for a, b in zip(fo.x_Q, fo.x_L, strict=True))
    # The plan does cross the wall plane, payload and quadrotor both.
    assert fo.x_L[0, 0] < win.x < fo.x_L[-1, 0] and fo.x_Q[0, 0] < win.x < fo.x_Q[-1, 0]
    # A vertical cable at the height the payload crosses would hit the wall.
    k = int(np.argmin(np.abs(fo.x_L[:, 0] - win.x)))
    top = fo.x_L[k] + [0.0, 0.0, P.l]
    assert top[2] > win.z_hi or fo.x_L[k, 2] - r < win.z_lo


def test_segment_hits_box_against_sampling():
    from slungenv.model import Box

    rng = np.random.default_rng(0)
    box = Box("b", (0.2, -0.1, 1.0), (0.3, 0.2, 0.4))
    lo = np.asarray(box.pos) - box.half_size
    hi = np.asarray(box.pos) + box.half_size
    for _ in range(300):
        a, b = rng.uniform(-1, 2, 3), rng.uniform(-1, 2, 3)
        s = np.linspace(0, 1, 4001)[:, None]
        pts = a + s * (b - a)
        sampled = bool(np.any(np.all((pts >= lo) & (pts <= hi), axis=1)))
        if sampled:
            assert segment_hits_box(a, b, box)
        elif segment_hits_box(a, b, box):  # a grazing hit between samples: check it is near
            d = np.linalg.norm(np.maximum(np.maximum(lo - pts, pts - hi), 0.0), axis=1)
            assert d.min() < 1e-3


# ---------------------------------------------------------------------------- waypoint files
def test_load_waypoints(tmp_path):
    f = tmp_path / "w.json"
    f.write_text(json.dumps({"waypoints": [[0, 0, 1], [1, 0, 1.5]], "durations": [2.0]}))
    w, d = load_waypoints(f)
    np.testing.assert_array_equal(w, [[0, 0, 1], [1, 0, 1.5]])
    np.testing.assert_array_equal(d, [2.0])
    f.write_text(json.dumps({"waypoints": [[0, 0, 1], [1, 0, 1.5]]}))
    assert load_waypoints(f)[1] is None
    with pytest.raises(ValueError, match="missing.json.*does not exist"):
        load_waypoints(tmp_path / "missing.json")


def test_unreadable_waypoint_files_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="--waypoints .* is a folder"):
        load_waypoints(tmp_path)
    latin = tmp_path / "latin1.json"
    latin.write_bytes('{"waypoints": [[0, 0, 1], [1, 0, 1]], "name": "caf\xe9"}'.encode("latin-1"))
    with pytest.raises(ValueError, match="latin1.json.*not UTF-8"):
        load_waypoints(latin)
    locked = tmp_path / "locked.json"
    locked.write_text('{"waypoints": [[0, 0, 1], [1, 0, 1]]}')
    locked.chmod(0)
    try:
        if os.access(locked, os.R_OK):  # root reads anyway
            pytest.skip("running with permission to read any file")
        with pytest.raises(ValueError, match="locked.json.*cannot be read"):
            load_waypoints(locked)
    finally:
        locked.chmod(0o644)


# ---------------------------------------------------------------------------- task bounds
def test_waypoint_below_the_floor_refused_before_planning(tmp_path, monkeypatch):
    import slungenv.tasks as tasks

    def no_plan(*a, **k):
        raise AssertionError("planned a course below the floor")

    monkeypatch.setattr(tasks, "plan_trajectory", no_plan)
    f = tmp_path / "low.json"
    f.write_text(json.dumps({"waypoints": [[0, 0, 1], [1, 0, -2]]}))
    w, d = load_waypoints(f)
    lo, _ = tasks.flight_bounds(P)
    assert lo[2] == pytest.approx(P.payload_radius + tasks.WAYPOINT_MARGIN)
    with pytest.raises(ValueError, match=r"waypoint 1 \[1.0, 0.0, -2.0\].*z = -2 .*floor") as exc:
        make_task("waypoints", waypoints=w, durations=d)
    assert f"{lo[2]:.3g}" in str(exc.value)
    with pytest.raises(ValueError, match=r"waypoint 0 .*x = 25 .*arena"):
        make_task("waypoints", waypoints=[[25, 0, 1], [1, 0, 1]])


def test_cli_refuses_a_course_below_the_floor(tmp_path, capsys):
    from slungenv.cli import main

    f = tmp_path / "low.json"
    f.write_text(json.dumps({"waypoints": [[0, 0, 1], [1, 0, -2]]}))
    out = tmp_path / "out"
    assert main(["fly", "--task", "waypoints", "--waypoints", str(f), "--out", str(out)]) == 2
    assert "waypoint 1" in capsys.readouterr().err
    assert not (out / "metrics.json").exists()


def test_given_waypoints_plan_stays_above_the_floor():
    from slungenv.planning import plan_trajectory
    from slungenv.tasks import flight_bounds

    lo, _ = flight_bounds(P)
    # A dive to the floor bound then along it: unconstrained, the plan undershoots into the floor.
    w = [[0.0, 0.0, 1.5], [0.5, 0.0, lo[2]], [3.0, 0.0, lo[2]]]
    free = plan_trajectory(w, params=P)
    t = np.linspace(0.0, free.duration, 20000)
    assert free.derivatives(t, 0)[0][:, 2].min() < 0.0
    task = make_task("waypoints", waypoints=w)
    t = np.linspace(0.0, task.trajectory.duration, 20000)
    z = task.trajectory.derivatives(t, 0)[0][:, 2]
    assert z.min() > lo[2] - 3e-3  # kept at sample points: a small dip between them
    assert z.min() > P.payload_radius + 0.05


@pytest.mark.parametrize(
    "text, match",
    [
        ("{not json", "JSON"),
        ("[[0, 0, 1], [1, 0, 1]]", "object"),
        ('{"points": [[0, 0, 1]]}', "unknown fields"),
        ('{"durations": [1]}', "missing"),
        ('{"waypoints": [[0, 0], [1, 0]]}', "triples"),
        ('{"waypoints": [[0, 0, 1]]}', "at least 2"),
        ('{"waypoints": [[0, 0, 1], [1, 0, "x"]]}', "numbers"),
        ('{"waypoints": [[0, 0, 1], [1, 0, NaN]]}', "not finite"),
        ('{"waypoints": [[0, 0, 1], [1, 0, 1]], "durations": [1, 2]}', "one duration per segment"),
        ('{"waypoints": [[0, 0, 1], [1, 0, 1]], "durations": [-1]}', "positive"),
    ],
)
def test_malformed_waypoint_files(tmp_path, text, match):
    f = tmp_path / "bad.json"
    f.write_text(text)
    with pytest.raises(ValueError, match=match) as exc:
        load_waypoints(f)
    assert "bad.json" in str(exc.value)


# ---------------------------------------------------------------------------- criteria
def _metrics(**kw):
    m = {
        "crashed": False,
        "completion_time_s": 2.0,
        "payload_rmse_m": 0.01,
        "max_swing_deg": 60.0,
        "waypoint_errors_m": [0.0, 0.02],
        "slack_fraction": 0.0,
    }
    m.update(kw)
    return m


def test_success_criterion():
    c = SuccessCriterion(
        max_rmse_m=0.02,
        min_swing_deg=55.0,
        max_completion_s=3.0,
        max_waypoint_err_m=0.05,
        require_taut=True,
    )
    assert c.failures(_metrics()) == []
    assert "crashed" in c.failures(_metrics(crashed=True, crash_reason="floor"))[0]
    assert c.failures(_metrics(completion_time_s=None)) == ["goal not reached"]
    for kw in (
        {"payload_rmse_m": 0.03},
        {"max_swing_deg": 50.0},
        {"completion_time_s": 3.5},
        {"waypoint_errors_m": [0.1]},
        {"slack_fraction": 0.01},
    ):
        assert len(c.failures(_metrics(**kw))) == 1


def test_a_task_joined_at_a_time_starts_on_the_plan():
    """``Task.from_time(t0)`` starts on the plan's own state at ``t0`` (payload, cable,
    attitude, body rate and rotor thrusts): the expert, flying the joined task closed loop,
    is within 1 mm of the reference over its first 0.5 s and 2.5 mm over the flight, as on
    the whole plan (a start
    off the plan's velocity, attitude or thrust shows as a transient of centimetres). The
    reference is the original's from t0 on; a hover task has no plan to join."""
    from dataclasses import replace

    from slungenv.control.allocation import wrench_from_thrusts
    from slungenv.flight import fly

    task = replace(make_task("waypoints", seed=3), duration=6.0)
    for t0 in (1.1, 2.5):
        j = task.from_time(t0)
        assert j.duration == pytest.approx(6.0 - t0) and j.info["from_time"] == t0
        s = task.flat(t0)
        np.testing.assert_allclose(j.start.x_L, s.x_L, atol=1e-12)
        np.testing.assert_allclose(j.start.v_L, s.v_L, atol=1e-12)
        np.testing.assert_allclose(j.start.R, s.R, atol=1e-12)
        np.testing.assert_allclose(j.start.Omega, s.Omega, atol=1e-12)
        t = np.linspace(0.0, 3.0, 31)
        np.testing.assert_allclose(j.flat(t).x_L, task.flat(t0 + t).x_L, atol=1e-9)
        np.testing.assert_allclose(j.start.p, s.p, atol=1e-12)
        # the rotors make the plan's collective and moment (within the limits here)
        w = wrench_from_thrusts(P, j.start.motor_thrusts)
        np.testing.assert_allclose(w, np.r_[s.f, s.M], rtol=1e-9, atol=1e-12)
        r = fly(j)
        e = np.linalg.norm(r.log["x_L"] - r.log["x_L_ref"], axis=1)
        # (measured: 0.84 / 0.29 mm in the first 0.5 s, 2.2 / 1.2 mm at most; with hover
        # thrusts at the start 2.5 mm, without the body rate 1.4 mm, at rest 0.56 m)
        assert not r.metrics["crashed"] and e[:50].max() < 1e-3 and e.max() < 2.5e-3, (t0, e)
    assert task.from_time(0.0) is task
    with pytest.raises(ValueError, match="no plan"):
        make_task("hover").from_time(1.0)
