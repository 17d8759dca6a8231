"""Closed-loop flights in MuJoCo (motor lag on, 100 Hz control): the targets of the expert, the
payload-unaware baseline beside it, the state-source hook, outputs and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slungenv.flight import (
    STATE_SOURCES,
    TruthSource,
    fly,
    register_state_source,
    save_results,
)
from slungenv.tasks import make_task

METRIC_KEYS = {
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "waypoint_errors_m",
    "completion_time_s",
    "crashed",
    "slack_fraction",
    "max_tilt_deg",
    "time_scale_alpha",
    "controller",
    "task",
    "seed",
    "success",
    "control_freq",
}


@pytest.fixture(scope="module")
def swing_flights():
    task = make_task("swing")
    return {c: fly(task, c, progress=False) for c in ("payload", "quad")}


def test_swing_target(swing_flights):
    m = swing_flights["payload"].metrics
    assert m["success"], m["failures"]
    assert m["max_swing_deg"] >= 55.0
    assert m["payload_rmse_m"] <= 0.02
    assert not m["crashed"] and m["slack_fraction"] == 0.0
    assert m["min_tension_N"] > 0.0


def test_baseline_is_far_worse_on_the_swing(swing_flights):
    e, b = swing_flights["payload"].metrics, swing_flights["quad"].metrics
    assert b["payload_rmse_m"] > 10 * e["payload_rmse_m"]
    assert not b["success"]


def test_hover_from_60_degrees_within_3_s():
    m = fly(make_task("hover", seed=0), "payload", progress=False).metrics
    assert m["success"], m["failures"]
    assert m["completion_time_s"] <= 3.0
    assert m["max_swing_deg"] == pytest.approx(60.0, abs=0.5)


@pytest.mark.parametrize("seed", [1, 10, 11])
def test_random_waypoints_target(seed):
    """The three hardest of the 20 reported seeds (largest RMSE)."""
    m = fly(make_task("waypoints", seed=seed), "payload", progress=False).metrics
    assert not m["crashed"]
    assert m["payload_rmse_m"] <= 0.03
    assert m["success"], m["failures"]


def test_window_expert_passes_baseline_hits_the_wall():
    task = make_task("window")
    e = fly(task, "payload", progress=False).metrics
    assert e["success"], e["failures"]
    b = fly(task, "quad", progress=False).metrics
    assert b["crashed"] and "wall" in b["crash_reason"]


def test_state_source_hook_is_what_the_controller_sees():
    """A source that reports the payload 5 cm too high makes the true payload settle 5 cm low:
    the controller acts on the source, the metrics score the truth."""

    class Biased(TruthSource):
        name = "biased"

        def __call__(self, sim, truth, last, t):
            s = truth.copy()
            s.x_L = s.x_L + np.array([0.0, 0.0, 0.05])
            s.x_Q, s.v_Q = s.x_Q + np.array([0.0, 0.0, 0.05]), s.v_Q
            return s

    register_state_source("biased", Biased)
    try:
        task = make_task("hover", cable_angle_deg=0.0, duration=4.0)
        res = fly(task, "payload", state_source="biased", progress=False)
        assert res.metrics["state_source"] == "biased"
        np.testing.assert_allclose(
            res.log["x_L"][-1] - task.hover_target, [0.0, 0.0, -0.05], atol=5e-3
        )
        np.testing.assert_allclose(
            res.log["x_L_est"][-1] - res.log["x_L"][-1], [0.0, 0.0, 0.05], atol=1e-12
        )
    finally:
        STATE_SOURCES.pop("biased")


def test_bad_flight_arguments():
    task = make_task("hover", duration=0.1)
    with pytest.raises(ValueError, match="controller"):
        fly(task, "lqr")
    with pytest.raises(ValueError, match="whole number"):
        fly(task, control_freq=300.0)
    with pytest.raises(ValueError, match="state source"):
        fly(task, state_source="oracle")
    with pytest.raises(ValueError, match="unknown task"):
        fly("spiral")


def test_save_results_writes_every_file(tmp_path, swing_flights):
    res = swing_flights["payload"]
    paths = save_results(res, tmp_path / "out")
    doc = json.loads(paths["metrics"].read_text())
    assert METRIC_KEYS <= set(doc)
    assert doc["payload_rmse_m"] == pytest.approx(res.metrics["payload_rmse_m"])
    with np.load(paths["trajectory"]) as npz:
        assert {"t", "x_L", "x_L_ref", "thrust_cmd", "thrust_actual", "cable_angle"} <= set(
            npz.files
        )
        assert npz["x_L"].shape == (len(npz["t"]), 3)
    assert paths["plot"].stat().st_size > 10_000
    assert not list((tmp_path / "out").glob(".*"))  # no temporary files left behind
    with pytest.raises(ValueError, match="frames"):
        save_results(res, tmp_path / "out", video=True)


def test_video(tmp_path):
    import imageio.v2 as imageio

    res = fly(
        make_task("hover", duration=0.5),
        video=True,
        video_size=(160, 120),
        video_fps=20,
        progress=False,
    )
    assert len(res.frames) == 10 and res.frames[0].shape == (120, 160, 3)
    paths = save_results(res, tmp_path, video=True)
    frames = imageio.mimread(paths["video"])
    assert len(frames) == 10


def test_fly_cli_writes_every_file_with_every_metric(tmp_path, capsys):
    from slungenv.cli import main

    out = tmp_path / "cli"
    wp = tmp_path / "wp.json"
    wp.write_text(json.dumps({"waypoints": [[0, 0, 1.5], [0.5, 0, 1.5]], "durations": [1.5]}))
    assert (
        main(
            [
                "fly",
                "--task",
                "waypoints",
                "--waypoints",
                str(wp),
                "--seed",
                "2",
                "--controller",
                "quad",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    for name in ("metrics.json", "trajectory.npz", "flight.png"):
        assert (out / name).is_file()
    doc = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS <= set(doc)
    assert doc["controller"] == "quad" and doc["seed"] == 2 and doc["task"] == "waypoints"
    from slungenv.provenance import provenance

    assert doc["provenance"] == json.loads(json.dumps(provenance()))  # versions, CPU, commit
    assert "payload_rmse_m" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text('{"waypoints": [[0, 0, 1]]}')
    assert main(["fly", "--task", "waypoints", "--waypoints", str(bad), "--out", str(out)]) == 2


@pytest.mark.parametrize("command", ["fly", "demo"])
@pytest.mark.parametrize("below", [(), ("sub",)])
def test_cli_refuses_an_out_that_is_a_file_before_flying(
    tmp_path, capsys, monkeypatch, command, below
):
    import slungenv.flight_io as flight_io
    from slungenv.cli import main

    def no_flight(*args, **kwargs):
        raise AssertionError("flew before checking --out")

    monkeypatch.setattr(flight_io, "fly", no_flight)
    (tmp_path / "f").write_text("x")
    bad = tmp_path.joinpath("f", *below)
    argv = [command, "--out", str(bad)] + (["--task", "hover"] if command == "fly" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "--out" in err
    assert (tmp_path / "f").read_text() == "x"


def test_flight_reexports_what_moved():
    """``slungenv.flight`` still offers the names that moved to world/ and flight_io."""
    import slungenv.flight as flight
    from slungenv import flight_io
    from slungenv.world import metrics, sources

    for mod in (flight_io, metrics, sources):
        for name in set(mod.__all__) & set(flight.__all__):
            assert getattr(flight, name) is getattr(mod, name), name
    assert {"save_results", "crash_reason", "STATE_SOURCES"} <= set(dir(flight))
    with pytest.raises(AttributeError):
        flight.no_such_name  # noqa: B018


def test_unrecorded_flight_returns_its_few_series_with_the_same_numbers() -> None:
    """record=False returns only UNRECORDED_KEYS, equal to the recorded flight's series, and
    the same metrics."""
    from slungenv.flight import UNRECORDED_KEYS, fly

    task = make_task("hover", seed=4)
    full = fly(task, "payload", record=True, progress=False)
    few = fly(task, "payload", record=False, progress=False)
    assert tuple(few.log) == UNRECORDED_KEYS
    for k in UNRECORDED_KEYS:
        np.testing.assert_array_equal(few.log[k], full.log[k], err_msg=k)
    assert json.dumps(few.metrics, sort_keys=True) == json.dumps(full.metrics, sort_keys=True)
    assert len(full.log) > len(few.log)
