"""Evaluation CLI: statistics, seeded episodes shared by policies, mismatch draws, files,
committed checkpoints and the README results table."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from slungenv.evaluate import (
    MISMATCH_RANGES,
    evaluate,
    make_env,
    mean_ci,
    randomization_ranges,
    run_suite,
    seed_group,
    suite_policy,
    wilson_ci,
)

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINTS = ROOT / "baselines" / "checkpoints"
SUITE = ROOT / "docs" / "results" / "suite.yml"
HOVER = "slungenv/Hover-v0"


# ---------------------------------------------------------------------------- statistics
def test_mean_ci_matches_the_t_table():
    # n = 4, mean 2.5, s = sqrt(5/3); t_{0.975, 3} = 3.182446 (tables).
    got = mean_ci([1.0, 2.0, 3.0, 4.0])
    half = 3.182446 * math.sqrt(5.0 / 3.0) / 2.0
    assert got["n"] == 4 and got["mean"] == 2.5
    assert got["ci_low"] == pytest.approx(2.5 - half, abs=1e-5)
    assert got["ci_high"] == pytest.approx(2.5 + half, abs=1e-5)
    one = mean_ci([3.0])
    assert one["mean"] == 3.0 and math.isnan(one["ci_low"])
    with pytest.raises(ValueError, match="non-finite"):
        mean_ci([1.0, float("nan")])


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (9, 10, 0.5958, 0.9821),  # Wilson score interval at z = 1.96, evaluated by hand
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (45, 50, 0.7864, 0.9565),
    ],
)
def test_wilson_interval_matches_published_values(k, n, lo, hi):
    got = wilson_ci(k, n)
    assert got["mean"] == k / n
    assert got["ci_low"] == pytest.approx(lo, abs=1e-4)
    assert got["ci_high"] == pytest.approx(hi, abs=1e-4)
    with pytest.raises(ValueError):
        wilson_ci(n + 1, n)


# ---------------------------------------------------------------------------- mismatch
def test_mismatch_randomizes_only_payload_mass_and_cable_length():
    env = make_env(
        HOVER, obs_mode="state", randomization={k: list(v) for k, v in MISMATCH_RANGES.items()}
    )
    u = env.unwrapped
    nom = u.nominal_params
    mass, length = [], []
    for s in range(40):
        _, info = env.reset(seed=s)
        p = u.params
        mass.append(p.m_L / nom.m_L)
        length.append(p.cable_length / nom.cable_length)
        assert info["randomization"]["payload_mass"] == pytest.approx(mass[-1])
        for name in ("m_Q", "thrust_max", "yaw_torque_coeff", "motor_tau"):
            assert getattr(p, name) == getattr(nom, name), name
        np.testing.assert_array_equal(np.asarray(p.inertia), np.asarray(nom.inertia))
    assert 0.5 <= min(mass) < 0.65 and 1.35 < max(mass) <= 1.5
    assert 0.8 <= min(length) < 0.87 and 1.13 < max(length) <= 1.2
    # The controller side keeps the nominal model.
    assert u.action_scaling.params is nom
    with pytest.raises(ValueError, match="unknown randomization quantities"):
        randomization_ranges({"gravity": (0.9, 1.1)})


# ---------------------------------------------------------------------------- evaluate
def test_policies_share_seeded_episodes_and_files_are_consistent(tmp_path):
    doc = evaluate(
        [(None, "expert"), ("unaware", "quad")],
        HOVER,
        {"obs_mode": "state"},
        episodes=3,
        seed=7,
        mismatch=True,
        out=tmp_path,
        progress=False,
    )
    rows = doc["episodes"]
    assert [r["policy"] for r in rows] == ["expert"] * 3 + ["unaware"] * 3
    by = {(r["policy"], r["episode"]): r for r in rows}
    for i in range(3):
        e, q = by["expert", i], by["unaware", i]
        assert e["seed"] == q["seed"] == 7 + i
        assert e["task_seed"] == q["task_seed"]
        assert e["payload_mass_factor"] == q["payload_mass_factor"]
        assert e["cable_length_factor"] == q["cable_length_factor"]
    assert len({by["expert", i]["payload_mass_factor"] for i in range(3)}) == 3
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["config"]["mismatch"] is True and len(saved["episodes"]) == 6
    assert saved["provenance"]["versions"]["numpy"] == np.__version__
    assert not [f.name for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temp files
    s = saved["summary"]["expert"]["payload_rmse_m"]
    vals = [by["expert", i]["payload_rmse_m"] for i in range(3)]
    assert s["mean"] == pytest.approx(np.mean(vals)) and s["n"] == 3
    with open(tmp_path / "results.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == 6
    assert float(table[4]["payload_rmse_m"]) == pytest.approx(
        by["unaware", 1]["payload_rmse_m"], rel=1e-5
    )
    assert (tmp_path / "comparison.png").stat().st_size > 5000


def test_expert_episode_scores_like_the_flight_loop(tmp_path):
    """The evaluation's expert row equals ``fly`` on the same task (independent loop)."""
    from slungenv.flight import fly

    doc = evaluate(
        [(None, "expert")],
        HOVER,
        {"obs_mode": "state", "action_mode": "residual"},
        episodes=1,
        seed=11,
        progress=False,
    )
    row = doc["episodes"][0]
    env = make_env(HOVER, obs_mode="state")
    env.reset(seed=11)
    ref = fly(env.unwrapped.task, "payload", seed=11, progress=False).metrics
    assert row["payload_rmse_m"] == ref["payload_rmse_m"]
    assert row["success"] == ref["success"] and row["length"] == 500


def test_bad_policy_and_arguments_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="no/such.zip"):
        evaluate([(None, "no/such.zip")], HOVER, episodes=1)
    with pytest.raises(ValueError, match="episodes"):
        evaluate([(None, "expert")], HOVER, episodes=0)
    with pytest.raises(ValueError, match="unique"):
        evaluate([("a", "expert"), ("a", "quad")], HOVER, episodes=1)
    # numpy integers are integers; a float or a bool is named with its type.
    with pytest.raises(ValueError, match=r"episodes must be an integer >= 1, got np.int64\(0\)"):
        evaluate([(None, "expert")], HOVER, episodes=np.int64(0))
    for bad in (2.0, True):
        with pytest.raises(ValueError, match=f"got {type(bad).__name__} {bad!r}"):
            evaluate([(None, "expert")], HOVER, episodes=bad)


def _committed() -> list[Path]:
    return sorted(p for p in CHECKPOINTS.rglob("model.zip"))


def test_committed_checkpoints_are_small_and_complete():
    models = _committed()
    assert len(models) >= 14, "PPO and SAC on Hover and Waypoints, 3 seeds per new entry"
    total = sum(f.stat().st_size for f in CHECKPOINTS.rglob("*") if f.is_file())
    assert total < 10 * 1024 * 1024  # about 0.2 MB per PPO and 0.5 MB per SAC checkpoint
    for m in models:
        assert (m.parent / "config.yml").is_file(), m


def test_evaluate_cli_on_a_committed_checkpoint_writes_the_files(tmp_path):
    from slungenv.cli import main

    ckpt = CHECKPOINTS / "sac_hover"
    rc = main(
        [
            "evaluate",
            "--policy",
            "expert",
            "--policy",
            f"SAC={ckpt}",
            "--env",
            HOVER,
            "--env-kwargs",
            "obs_mode=state",
            "render_size=[96,72]",
            "--episodes",
            "1",
            "--seed",
            "3",
            "--out",
            str(tmp_path),
            "--videos",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert set(doc["summary"]) == {"expert", "SAC"}
    # The checkpoint's interface (action mode, control rate) comes from its training config.
    sac = doc["config"]["policies"]["SAC"]["env_kwargs"]
    assert sac["action_mode"] == "ctbr"
    for name in ("results.csv", "comparison.png", "expert_ep0.mp4", "SAC_ep0.mp4"):
        assert (tmp_path / name).stat().st_size > 0, name


def _reproducibility_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("reproducibility", REPRO_SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


REPRO_SCRIPT = SUITE.parent / "reproducibility.py"
REPRO_JSON = SUITE.parent / "reproducibility.json"


def test_readme_table_command_on_a_short_episode_count(tmp_path):
    import subprocess
    import sys

    import yaml

    # The same command in a second process at the same time: same seed, same bytes.
    twin = subprocess.Popen(
        [sys.executable, "-c", REPRO_CHILD, str(SUITE), str(tmp_path / "twin"), "1"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    suite = yaml.safe_load(SUITE.read_text())
    full = run_suite(SUITE, tmp_path / "run", episodes=1, progress=False)
    table = (tmp_path / "run" / "table.md").read_text()
    for task, t in suite["tasks"].items():
        assert {seed_group(p) for p in full["tasks"][task]["summary"]} == set(t["policies"])
        for label in t["policies"]:
            assert any(
                line.startswith(f"| {task} | ") and f" | {label} " in line
                for line in table.splitlines()
            ), (task, label)
    assert "python -m slungenv evaluate --suite" in table
    assert (tmp_path / "run" / "comparison.png").is_file()
    _, err = twin.communicate(timeout=600)
    assert twin.returncode == 0, err
    csv_bytes = (tmp_path / "run" / "results.csv").read_bytes()
    assert csv_bytes == (tmp_path / "twin" / "results.csv").read_bytes()

    # Seeded reproduction of the published table (every policy's first episode, seed 1000)
    # within the tolerances measured across CPU kernels (docs/results/reproducibility.py).
    repro = _reproducibility_module()
    measured = json.loads(REPRO_JSON.read_text())["by_policy"]
    published = repro.read_rows(SUITE.parent / "results.csv", 1)
    rerun = repro.read_rows(tmp_path / "run" / "results.csv", 1)
    assert set(rerun) == set(published)
    inexact = {tuple(x) for x in json.loads(REPRO_JSON.read_text())["inexact"]}
    for key, row in rerun.items():
        ref = published[key]
        for col in repro.EXACT:
            if ("/".join(key[:2]), col) not in inexact:
                assert row[col] == ref[col], (key, col)
        for col in ("return", "payload_rmse_m", "completion_time_s"):
            if col in repro.THRESHOLD and ("/".join(key[:2]), col) in inexact:
                continue  # reached in one setting and not in another (a recorded change)
            rel = repro.rtol(measured, "/".join(key[:2]), col)
            assert repro.within(row[col], ref[col], col, rel), (key, col, row[col], ref[col], rel)


REPRO_CHILD = """
import sys
from slungenv.evaluate import run_suite
run_suite(sys.argv[1], sys.argv[2], episodes=int(sys.argv[3]), progress=False)
"""


def test_table_tolerances_come_from_the_committed_measurement():
    """The measurement covers every policy of the suite, and each tolerance has its margin over
    every deviation measured, including the one reported from another machine."""
    import yaml

    repro = _reproducibility_module()
    doc = json.loads(REPRO_JSON.read_text())
    suite = yaml.safe_load(SUITE.read_text())
    rows = {
        f"{task}/{label}"
        for task, t in suite["tasks"].items()
        for entry, spec in t["policies"].items()
        for label, _, _ in suite_policy(task, entry, spec)
    }
    assert set(doc["by_policy"]) == rows
    assert doc["episodes_per_policy"] >= 3 and len(doc["settings"]) >= 4
    # A discrete outcome that a CPU setting changed can only come from a diverging network
    # (chaotic by nature: it fails every episode anyway); the model-based rows stay exact.
    for row, col in doc["inexact"]:
        assert doc["by_policy"][row]["kind"] == "network", (row, col)
        assert col in repro.EXACT + repro.THRESHOLD
    assert {tuple(x) for x in doc["inexact"]} == {
        (r.rsplit("/", 1)[0], c) for r, c in doc["discrete_changes"]
    }
    for row, m in doc["by_policy"].items():
        for col in ("return", "payload_rmse_m"):
            assert repro.rtol(doc["by_policy"], row, col) >= repro.MARGIN * m.get(col, 0.0)
    for r in doc["reported_elsewhere"]:
        dev = abs(r["rerun"] - r["published"]) / abs(r["published"])
        assert repro.rtol(doc["by_policy"], r["row"].rsplit("/", 1)[0], r["column"]) >= 5 * dev
    assert repro.within("1.00009", "1", "return", 1e-4)
    assert not repro.within("1.00011", "1", "return", 1e-4)
    assert repro.within("", "", "payload_rmse_m", 1e-4)
    assert not repro.within("", "0.1", "payload_rmse_m", 1e-4)
    assert repro.within("2.02", "2", "completion_time_s", 0.0)
    assert not repro.within("2.04", "2", "completion_time_s", 0.0)


def test_oracle_expert_spec_runs_on_the_same_mismatched_episodes(tmp_path):
    doc = evaluate(
        [(None, "expert-oracle")],
        HOVER,
        {"obs_mode": "state", "action_mode": "motors"},
        episodes=2,
        seed=7,
        mismatch=True,
        out=tmp_path,
        progress=False,
    )
    ref = evaluate(
        [(None, "expert")], HOVER, {"obs_mode": "state"}, episodes=2, seed=7, mismatch=True
    )
    for a, b in zip(doc["episodes"], ref["episodes"], strict=True):
        assert a["policy"] == "expert-oracle" and a["seed"] == b["seed"]
        assert a["payload_mass_factor"] == b["payload_mass_factor"] != 1.0
        assert not a["crashed"]


# ---------------------------------------------------------------------------- bad input, early
def _count_episodes(monkeypatch) -> list[int]:
    """Make every episode a failure that is counted: the checks must come before the first."""
    import slungenv.evaluate as ev

    calls: list[int] = []

    def episode(*args, **kwargs):
        calls.append(1)
        raise AssertionError("an episode ran before the input was checked")

    monkeypatch.setattr(ev, "_episode", episode)
    return calls


def _cli(args: list[str]) -> int:
    from slungenv.cli import main

    try:
        return main(args)
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code)


@pytest.mark.parametrize(
    ("option", "value"),
    [("--episodes", "0"), ("--episodes", "-3"), ("--seed", "-1"), ("--videos", "-1")],
)
def test_cli_refuses_out_of_range_numbers(tmp_path, capsys, monkeypatch, option, value):
    calls = _count_episodes(monkeypatch)
    out = tmp_path / "out"
    rc = _cli(["evaluate", "--policy", "expert", "--env", HOVER, option, value, "--out", str(out)])
    assert rc == 2 and not calls and not out.exists()
    assert option in capsys.readouterr().err


def test_cli_defaults_to_50_episodes_from_seed_0(tmp_path, monkeypatch):
    import slungenv.evaluate as ev

    seen = {}
    monkeypatch.setattr(ev, "evaluate", lambda *a, **kw: seen.update(kw) or {"summary": {}})
    assert _cli(["evaluate", "--policy", "expert", "--env", HOVER, "--out", str(tmp_path)]) == 0
    assert seen["episodes"] == 50 and seen["seed"] == 0 and seen["videos"] == 0


def test_cli_suite_refuses_options_it_would_ignore(tmp_path, capsys):
    rc = _cli(["evaluate", "--suite", str(SUITE), "--videos", "1", "--out", str(tmp_path)])
    assert rc == 2 and "--videos" in capsys.readouterr().err


def _bad_out_dirs(tmp_path: Path) -> dict[str, Path]:
    (tmp_path / "file").write_text("x")
    return {"an existing file": tmp_path / "file", "below the file": tmp_path / "file" / "sub"}


def test_bad_out_is_refused_before_any_episode(tmp_path, capsys, monkeypatch):
    calls = _count_episodes(monkeypatch)
    for why, out in _bad_out_dirs(tmp_path).items():
        rc = _cli(["evaluate", "--policy", "expert", "--env", HOVER, "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and "--out" in err and str(out) in err, why
        rc = _cli(["evaluate", "--suite", str(SUITE), "--out", str(out)])
        assert rc == 2 and str(out) in capsys.readouterr().err, why
        with pytest.raises(ValueError, match="out"):
            evaluate([(None, "expert")], HOVER, episodes=1, out=out)
        with pytest.raises(ValueError, match="out"):
            run_suite(SUITE, out, episodes=1)
    assert not calls


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_out_is_refused_before_any_episode(tmp_path, monkeypatch):
    calls = _count_episodes(monkeypatch)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        with pytest.raises(ValueError, match="cannot be written"):
            evaluate([(None, "expert")], HOVER, episodes=1, out=locked / "out")
    finally:
        locked.chmod(0o700)
    assert not calls


def test_suite_results_carry_provenance_and_are_written_whole(tmp_path):
    suite = {
        "seed": 5,
        "episodes": 1,
        "env_kwargs": {"obs_mode": "state"},
        "tasks": {"Hover": {"env": HOVER, "policies": {"expert": "expert"}}},
    }
    full = run_suite(suite, tmp_path, progress=False)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["provenance"]["git"] == full["provenance"]["git"]
    assert "provenance" not in saved["tasks"]["Hover"]  # once, at the top
    assert saved["tasks"]["Hover"]["summary"]["expert"]["success"]["n"] == 1
    assert "| Hover | state | expert |" in (tmp_path / "table.md").read_text()
    assert sorted(f.name for f in tmp_path.iterdir()) == [
        "comparison.png",
        "results.csv",
        "results.json",
        "table.md",
    ]


def test_bad_suites_are_named_before_any_episode(tmp_path, monkeypatch):
    calls = _count_episodes(monkeypatch)
    bad = tmp_path / "bad.yml"
    bad.write_text("tasks:\n  Hover: {env: slungenv/Hover-v0, policies: [expert\n")
    with pytest.raises(ValueError, match=r"bad\.yml.*not valid YAML.*line"):
        run_suite(bad, tmp_path / "out")
    bad.write_text("- a list\n")
    with pytest.raises(ValueError, match=r"bad\.yml.*must be a mapping"):
        run_suite(bad, tmp_path / "out")
    task = {"env": HOVER, "policies": {"expert": "expert"}}
    for suite, match in (
        ({"tasks": {"Hover": {**task, "mismach": True}}}, "unknown keys.*mismach"),
        ({"tasks": {"Hover": task}, "episode": 3}, "unknown keys.*episode"),
        ({"tasks": {"Hover": task}, "episodes": 0}, "episodes"),
        ({"tasks": {"Hover": task}, "seed": "one"}, "seed"),
        ({"tasks": {"Hover": task}, "columns": ["expert", "SAC"]}, "columns.*SAC"),
        ({"tasks": {"Hover": {**task, "mismatch": "yes"}}}, "mismatch"),
    ):
        with pytest.raises(ValueError, match=match):
            run_suite(suite, tmp_path / "out")
    assert not calls


def test_incompatible_policy_fails_before_the_first_episode(monkeypatch):
    calls = _count_episodes(monkeypatch)
    residual = {"obs_mode": "state", "action_mode": "residual"}
    # A slow checkpoint listed first would have run for minutes before the oracle failed.
    pols = [("slow", str(CHECKPOINTS / "rsac_waypoints_mismatch")), (None, "expert-oracle")]
    with pytest.raises(ValueError, match="'expert-oracle'.*residual"):
        evaluate(pols, HOVER, residual, episodes=50, progress=False)
    suite = {
        "env_kwargs": {"obs_mode": "state"},
        "tasks": {
            "Hover": {"env": HOVER, "policies": {"expert": "expert"}},
            "Hover, oracle": {
                "env": HOVER,
                "env_kwargs": {"action_mode": "residual"},
                "policies": {"expert": "expert", "oracle": "expert-oracle"},
            },
        },
    }
    with pytest.raises(ValueError, match="'Hover, oracle'.*'oracle'.*residual"):
        run_suite(suite, "unused", progress=False)
    with pytest.raises(ValueError, match="'quad'.*residual"):
        evaluate([(None, "quad")], HOVER, residual, episodes=1)
    with pytest.raises(ValueError, match="cannot make the env.*obs_mode"):
        evaluate([(None, "expert")], HOVER, {"obs_mode": "gps"}, episodes=1)
    assert not calls


# ---------------------------------------------------------------------------- bad checkpoints
def _flip_byte_in(path: Path, member: str) -> None:
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(member)
    data = bytearray(path.read_bytes())
    at = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size // 2
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


CORRUPTIONS = {
    "truncated model": ("model.zip", _truncate, "truncated"),
    "model missing its end": (
        "model.zip",
        lambda p: p.write_bytes(p.read_bytes()[:-100]),
        "truncated",
    ),
    "bad CRC": ("model.zip", lambda p: _flip_byte_in(p, "policy.pth"), "CRC"),
    "empty model": ("model.zip", lambda p: p.write_bytes(b""), "empty"),
    "model not a zip": ("model.zip", lambda p: p.write_text("not a zip"), "not a zip"),
    "malformed config": ("config.yml", lambda p: p.write_text("algo: [ppo\nx: :"), "YAML"),
    "config not a mapping": ("config.yml", lambda p: p.write_text("- ppo\n"), "mapping"),
    "config algo unknown": ("config.yml", lambda p: p.write_text("algo: dqn\n"), "algo"),
    "garbage statistics": (
        "model_vecnormalize.pkl",
        lambda p: p.write_bytes(b"\x80\x05garbage"),
        "cannot be read",
    ),
    "statistics missing": ("model_vecnormalize.pkl", lambda p: p.unlink(), "normalised"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupt_checkpoint_is_a_value_error_naming_the_file(tmp_path, case):
    from slungenv.evaluate import load_policy

    name, corrupt, what = CORRUPTIONS[case]
    run = tmp_path / "run"
    shutil.copytree(CHECKPOINTS / "ppo_waypoints" / "seed11", run)
    corrupt(run / name)
    with pytest.raises(ValueError, match=what) as err:
        load_policy(str(run))
    assert str(run / name) in str(err.value)


def test_corrupt_checkpoint_on_the_cli_exits_2_naming_the_file(tmp_path, capsys, monkeypatch):
    calls = _count_episodes(monkeypatch)
    run = tmp_path / "run"
    shutil.copytree(CHECKPOINTS / "ppo_waypoints" / "seed11", run)
    _flip_byte_in(run / "model.zip", "policy.pth")
    rc = _cli(
        ["evaluate", "--policy", "expert", "--policy", str(run), "--env", HOVER]
        + ["--out", str(tmp_path / "out")]
    )
    err = capsys.readouterr().err
    assert rc == 2 and str(run / "model.zip") in err and "CRC" in err and not calls
    (run / "model.zip").write_bytes(
        (CHECKPOINTS / "ppo_waypoints" / "seed11" / "model.zip").read_bytes()
    )
    (run / "config.yml").write_text("algo: [ppo\n")
    rc = _cli(["evaluate", "--policy", str(run), "--env", HOVER, "--out", str(tmp_path / "out")])
    assert rc == 2 and str(run / "config.yml") in capsys.readouterr().err


def test_model_zip_without_its_config_needs_the_env_settings_given(tmp_path, monkeypatch):
    from slungenv.evaluate import load_policy

    src = CHECKPOINTS / "sac_hover"  # state observations, ctbr actions at 50 Hz
    bare = tmp_path / "copied"
    bare.mkdir()
    for name in ("model.zip", "model_vecnormalize.pkl"):
        shutil.copyfile(src / name, bare / name)
    spec = str(bare / "model.zip")
    with pytest.raises(ValueError, match="no config.yml.*action_mode, control_freq") as err:
        evaluate([(None, spec)], HOVER, {"obs_mode": "state"}, episodes=1)
    assert spec in str(err.value)
    settings = {"obs_mode": "state", "action_mode": "ctbr", "control_freq": 50.0}
    pol = load_policy(spec, env_kwargs={"control_freq": 50.0}, common_env_kwargs=settings)
    assert pol.sb3.obs_rms is not None and pol.env_kwargs == {"control_freq": 50.0}
    # Given settings are checked against the model: 3 reference samples change the shape.
    calls = _count_episodes(monkeypatch)
    with pytest.raises(ValueError, match="observations have shape"):
        evaluate([(None, spec)], HOVER, {**settings, "ref_samples": 3}, episodes=1)
    assert not calls


def test_cli_obs_mode_flies_every_policy_on_it(tmp_path, monkeypatch):
    """``--env-kwargs obs_mode=ekf`` on the command line flies a state-trained checkpoint on the
    EKF too (it used to keep its training obs_mode silently); without it the checkpoint's
    own; its other interface keys (action mode, rate) stay its training ones."""
    import slungenv.evaluate as ev

    ckpt = str(CHECKPOINTS / "sac_hover")  # trained on obs_mode=state
    for given, want in ((["obs_mode=ekf"], "ekf"), ([], "state")):
        seen = {}

        def fake(policies, env_id, kw, seen=seen, **rest):
            _, loaded = ev._prepare(policies, env_id, kw, False)
            seen.update({p.label: p.env_kwargs for p in loaded})
            return {"summary": {}}

        monkeypatch.setattr(ev, "evaluate", fake)
        args = ["evaluate", "--policy", "expert", "--policy", f"SAC={ckpt}", "--env", HOVER]
        args += (["--env-kwargs", *given] if given else []) + ["--out", str(tmp_path / want)]
        assert _cli(args) == 0
        assert seen["SAC"]["obs_mode"] == want and seen["SAC"]["action_mode"] == "ctbr"


def test_a_checkpoints_interface_keys_come_from_its_config(tmp_path) -> None:
    """Every interface key of POLICY_ENV_KEYS in a run's config.yml (here the ctbr rate range
    and the residual scale) reaches the env the checkpoint flies in, over the command line's."""
    import yaml

    from slungenv.evaluate import POLICY_ENV_KEYS, load_policy, make_env

    run = tmp_path / "run"
    shutil.copytree(CHECKPOINTS / "sac_hover", run)
    cfg = yaml.safe_load((run / "config.yml").read_text())
    cfg["env_kwargs"]["ctbr_max_rate"] = [25.0, 25.0, 5.0]
    (run / "config.yml").write_text(yaml.safe_dump(cfg))
    assert {"ctbr_max_rate", "residual_scale"} <= set(POLICY_ENV_KEYS)
    pol = load_policy(str(run), common_env_kwargs={"ctbr_max_rate": 8.0})
    assert pol.env_kwargs["ctbr_max_rate"] == [25.0, 25.0, 5.0]
    env = make_env(HOVER, **{"obs_mode": "state", "ctbr_max_rate": 8.0, **pol.env_kwargs})
    np.testing.assert_array_equal(env.unwrapped.action_scaling.rate_max, [25.0, 25.0, 5.0])


def test_make_env_above_100_hz_runs_the_whole_episode() -> None:
    """At 200 Hz make_env leaves out the registered 100 Hz step limit (500 steps for Hover),
    so the episode lasts its 5 s (1000 steps) and ends with its metrics; an explicit
    max_episode_steps still applies."""
    from slungenv.envs.episode import EPISODE_SECONDS, EPISODE_STEPS
    from slungenv.evaluate import make_env

    assert EPISODE_STEPS["slungenv/Hover-v0"] == 500

    env = make_env("slungenv/Hover-v0", obs_mode="state", action_mode="motors", control_freq=200)
    sc = env.unwrapped.action_scaling
    a = sc.from_thrusts(np.full(4, sc.params.hover_thrust / 4)).astype(np.float32)
    env.reset(seed=0)
    steps, done, info = 0, False, {}
    while not done:
        _, _, term, trunc, info = env.step(a)
        steps += 1
        done = term or trunc
    assert steps == round(EPISODE_SECONDS["slungenv/Hover-v0"] * 200) == 1000
    assert "metrics" in info
    short = make_env("slungenv/Hover-v0", obs_mode="state", control_freq=200, max_episode_steps=7)
    short.reset(seed=0)
    assert [short.step(a)[3] for _ in range(7)][-1]  # truncated at 7
