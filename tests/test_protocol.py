"""The evaluation protocol (slungenv.protocol): train, selection and test seeds kept apart, and
the published suite held out from every checkpoint it evaluates."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from slungenv.evaluate import run_suite, suite_policy
from slungenv.protocol import (
    SELECTION_SEEDS,
    TEST_SEEDS,
    TRAIN_SEEDS,
    check_disjoint,
    checkpoint_seeds,
    merge,
    overlap,
    overlaps,
    resume_seed,
    run_seeds,
    seed_range,
)

ROOT = Path(__file__).resolve().parents[1]
SUITE = ROOT / "docs" / "results" / "suite.yml"
CHECKPOINTS = ROOT / "baselines" / "checkpoints"


def test_ranges_parse_merge_and_overlap():
    assert seed_range("3:7") == (3, 7) and seed_range([0, 1]) == (0, 1)
    for bad in ("3", "a:b", [5, 5], [-1, 2], [1.0, 2], [True, 3], (1, 2, 3)):
        with pytest.raises(ValueError, match="seed range"):
            seed_range(bad)
    assert merge([(5, 7), (0, 2), (2, 3), (6, 9)]) == [(0, 3), (5, 9)]
    assert overlap((0, 10), (10, 20)) is None  # half-open: 10 is not in [0, 10)
    assert overlap((0, 11), (10, 20)) == (10, 11)
    # the conventions are disjoint and in order
    assert TRAIN_SEEDS[1] <= SELECTION_SEEDS[0] and SELECTION_SEEDS[1] <= TEST_SEEDS[0]


def test_run_seeds_records_starts_evaluation_and_parent():
    assert run_seeds(7, 4, True) == {"train": [[7, 11]], "selection": [[100007, 100008]]}
    assert run_seeds(7, 1, False, steps_done=150) == {"train": [[157, 158]], "selection": []}
    parent = {"train": [(1, 5)], "selection": [(1000, 1050)]}
    got = run_seeds(3, 4, True, parent=parent)
    assert got == {"train": [[1, 7]], "selection": [[1000, 1050], [100003, 100004]]}


def test_a_resumed_run_never_trains_on_selection_or_test_seeds():
    """A resume seeds its envs at seed + steps_done (new episodes), except where those seeds
    would meet the selection or test range: there they move past the test range. Checked on a
    grid of resume points, the ranges' edges included, against the ranges themselves."""
    held_out = (SELECTION_SEEDS[0], TEST_SEEDS[1])
    done_grid = [0, 150, 50_000, 99_937, 99_990, 99_999, 100_000, 250_000, 499_990, 500_000,
                 550_123, 599_990, 600_000, 2_100_000]  # fmt: skip
    for seed in (0, 7, 63, 99_000):
        for n_envs in (1, 8, 16):
            for done in done_grid:
                start = resume_seed(seed, done, n_envs)
                block = (start, start + n_envs)
                assert overlap(block, held_out) is None, (seed, n_envs, done, block)
                plain = (seed + done, seed + done + n_envs)
                if overlap(plain, held_out) is None:
                    assert start == seed + done  # unchanged where it was held out already
                else:
                    assert start >= TEST_SEEDS[1]
                rec = run_seeds(seed, n_envs, True, steps_done=done)
                if done:
                    assert rec["train"] == [[start, start + n_envs]]
    # the published resumes (2.1M steps) keep their seeds
    assert resume_seed(61, 2_100_000, 8) == 2_100_061


def test_checkpoint_seeds_derives_what_an_old_config_implies():
    old = {"seed": 2, "n_envs": 3, "eval_freq": 100}
    assert checkpoint_seeds(old) == {"train": [(2, 5)], "selection": [(100002, 100003)]}
    with pytest.raises(ValueError, match="unknown kinds"):
        checkpoint_seeds({"meta": {"seeds": {"test": [[0, 1]]}}})
    with pytest.raises(ValueError, match="meta.seeds.train"):
        checkpoint_seeds({"meta": {"seeds": {"train": [[4, 2]]}}})
    assert overlaps(old, (4, 10)) == ["seeds 4-4 are in its train range 2-4"]
    with pytest.raises(ValueError, match="not held out: seeds 100002-100002 are in its selection"):
        check_disjoint("ckpt", old, (100000, 100050))


def _suite_checkpoints() -> list[tuple[str, str, Path]]:
    doc = yaml.safe_load(SUITE.read_text())
    found = []
    for task, t in doc["tasks"].items():
        for entry, given in t["policies"].items():
            for label, spec, _ in suite_policy(task, entry, given):
                if spec.startswith("baselines/"):
                    found.append((task, label, ROOT / spec))
    return found


def test_published_suite_is_held_out_from_every_checkpoint_it_evaluates():
    """The table's episodes lie in the test range and meet no checkpoint's train or
    selection seeds; every checkpoint records its seeds (none derived)."""
    doc = yaml.safe_load(SUITE.read_text())
    episodes = (doc["seed"], doc["seed"] + doc["episodes"])
    assert TEST_SEEDS[0] <= episodes[0] and episodes[1] <= TEST_SEEDS[1]
    ckpts = _suite_checkpoints()
    assert len(ckpts) >= 5
    for task, label, path in ckpts:
        cfg = yaml.safe_load((path / "config.yml").read_text())
        assert "seeds" in cfg["meta"], f"{path} does not record its seeds"
        check_disjoint(f"{task} / {label}", cfg, episodes)
    for cfg_file in CHECKPOINTS.rglob("config.yml"):  # also those the suite does not run
        cfg = yaml.safe_load(cfg_file.read_text())
        assert "seeds" in cfg["meta"], f"{cfg_file} does not record its seeds"


def test_suite_refuses_a_checkpoint_that_saw_its_episodes(tmp_path):
    """Before any episode runs: a checkpoint selected on the suite's seeds is refused."""
    src = CHECKPOINTS / "ppo_waypoints" / "seed11"
    ck = tmp_path / "ck"
    shutil.copytree(src, ck)
    cfg = yaml.safe_load((ck / "config.yml").read_text())
    cfg["meta"]["seeds"]["selection"].append([500010, 500020])
    (ck / "config.yml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    suite = {
        "seed": 500000,
        "episodes": 50,
        "env_kwargs": {"obs_mode": "state"},
        "tasks": {"Waypoints": {"env": "slungenv/Waypoints-v0", "policies": {"PPO": str(ck)}}},
    }
    with pytest.raises(ValueError, match=r"'PPO'.*seeds 500010-500019 are in its selection"):
        run_suite(suite, tmp_path / "out")
    assert not (tmp_path / "out" / "results.json").exists()


def test_group_summary_pools_seeds_and_gives_rliable_iqm():
    from slungenv.evaluate import group_summary, seed_group
    from slungenv.stats import iqm, stratified_bootstrap_ci

    rng = np.random.default_rng(4)
    rmse = rng.gamma(2.0, 0.03, size=(3, 8))
    rows = [
        {"policy": f"R #{k + 1}", "seed": 500000 + e, "success": bool(rmse[k, e] < 0.05),
         "crashed": False, "return": 10 - rmse[k, e], "payload_rmse_m": rmse[k, e]}
        for k in range(3) for e in range(8)
    ]  # fmt: skip
    rows.reverse()  # order of the rows does not matter
    g = group_summary(rows, ["R #1", "R #2", "R #3"])
    m = g["payload_rmse_m"]
    assert m["mean"] == pytest.approx(rmse.mean(), rel=1e-12)
    assert m["per_seed"] == pytest.approx(list(rmse.mean(axis=1)), rel=1e-12)
    assert m["iqm"] == pytest.approx(iqm(rmse), rel=1e-12)
    assert m["iqm_ci"] == pytest.approx(list(stratified_bootstrap_ci(rmse)), rel=1e-12)
    assert g["success"]["per_seed"] == pytest.approx(list((rmse < 0.05).mean(axis=1)))
    assert seed_group("R #2") == "R" and seed_group("expert") == "expert"
    assert seed_group("a #b") == "a #b"
    rows[0] = {**rows[0], "seed": 1}
    with pytest.raises(ValueError, match="same episodes"):
        group_summary(rows, ["R #1", "R #2", "R #3"])


def test_suite_entry_over_training_seeds_and_a_checkpoint_on_the_ekf(tmp_path):
    """``specs`` runs one checkpoint per seed on the same episodes and the table gives the
    pooled row with each seed's mean; a policy's own obs_mode flies a state-trained
    checkpoint on the camera EKF."""
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(CHECKPOINTS / "ppo_hover", a, ignore=shutil.ignore_patterns("stage1"))
    shutil.copytree(CHECKPOINTS / "ppo_hover", b, ignore=shutil.ignore_patterns("stage1"))
    suite = {
        "seed": 500000,
        "episodes": 2,
        "env_kwargs": {"obs_mode": "state"},
        "tasks": {
            "Hover, ekf": {
                "env": "slungenv/Hover-v0",
                "env_kwargs": {"obs_mode": "ekf"},
                "policies": {
                    "PPO": {"specs": [str(a), str(b)], "env_kwargs": {"obs_mode": "ekf"}},
                    "PPO on truth": str(a),
                },
            }
        },
    }
    full = run_suite(suite, tmp_path / "out", progress=False)
    res = full["tasks"]["Hover, ekf"]
    pols = res["config"]["policies"]
    assert pols["PPO #1"]["env_kwargs"]["obs_mode"] == "ekf"
    assert pols["PPO on truth"]["env_kwargs"]["obs_mode"] == "state"  # the checkpoint's own
    g = res["groups"]["PPO"]
    assert g["runs"] == ["PPO #1", "PPO #2"] and g["episodes"] == 2
    # copies of one checkpoint: both seeds fly the same numbers
    assert g["return"]["per_seed"][0] == g["return"]["per_seed"][1]
    table = (tmp_path / "out" / "table.md").read_text()
    assert "| Hover, ekf | ekf | PPO (2 seeds) |" in table
    assert "| Hover, ekf | state | PPO on truth |" in table
    assert "| Hover, ekf | ekf | PPO | 2 |" in table  # the across-seeds table
    with pytest.raises(ValueError, match="specs must be a list of >= 2"):
        run_suite(
            {**suite, "tasks": {"H": {"env": "slungenv/Hover-v0",
                                      "policies": {"P": {"specs": [str(a)]}}}}},
            tmp_path / "bad",
        )  # fmt: skip
