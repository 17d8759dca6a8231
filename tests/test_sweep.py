"""``python -m train sweep``: run folders, the summary across seeds, resume, backends, bad configs.

One tiny 2 configurations x 2 seeds grid (PPO, 64 steps, 20-step episodes, an evaluation every
32 steps), run once per test process on the local backend (module fixture) and compared with
``python -m train``, with a rerun, and with the Ray backend.
"""

from __future__ import annotations

import csv
import json
import shutil
import statistics
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import trim_mean

pytest.importorskip("stable_baselines3")
import torch  # noqa: E402

from baselines.sb3 import SB3Policy  # noqa: E402
from train.__main__ import main as train_main  # noqa: E402
from train.sweep import load_config, run_sweep  # noqa: E402

HOVER = "slungenv/Hover-v0"
TINY = {
    "algo": "ppo",
    "env": HOVER,
    "timesteps": 64,
    "n_envs": 1,
    "seeds": [0, 1],
    "env_kwargs": {"obs_mode": "state", "max_episode_steps": 20},
    "eval_freq": 32,
    "eval_episodes": 1,
    "hyperparams": {
        "n_steps": 32,
        "batch_size": 32,
        "n_epochs": 1,
        "policy_kwargs": {"net_arch": [8]},
    },
    "grid": {"lr3e-4": {"learning_rate": 3.0e-4}, "lr1e-3": {"learning_rate": 1.0e-3}},
}
RUNS = [f"{name}/seed{k}" for name in TINY["grid"] for k in TINY["seeds"]]
COMMAND = "python -m train sweep --config tiny.yml --out OUT"


def _files(run: Path) -> set[str]:
    """Relative file paths of a run folder (TensorBoard's event file named generically)."""
    out = set()
    for p in run.rglob("*"):
        if p.is_file():
            rel = p.relative_to(run).as_posix()
            out.add("logs/events.out.tfevents" if "tfevents" in rel else rel)
    return out


def _stamps(out: Path) -> dict[str, int]:
    """mtime (ns) of every run's summary.json and model.zip."""
    return {
        f"{r}/{f}": (out / r / f).stat().st_mtime_ns
        for r in RUNS
        for f in ("summary.json", "model.zip")
    }


def _weights(run: Path) -> dict[str, torch.Tensor]:
    return SB3Policy.load(run).model.policy.state_dict()


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    ticks = []
    result = run_sweep(TINY, out, progress=lambda done, total: ticks.append((done, total)),
                       command=COMMAND)  # fmt: skip
    return out, result, ticks


# ---------------------------------------------------------------------------- local backend
def test_local_sweep_writes_the_runs_of_python_m_train_and_their_summary(local_sweep, tmp_path):
    out, result, ticks = local_sweep
    assert result["ran"] == RUNS and result["skipped"] == []
    assert ticks == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert sorted(p.relative_to(out).as_posix() for p in out.glob("*/seed*")) == sorted(RUNS)

    # lr3e-4/seed0 is the run `python -m train` makes with the same settings: same files,
    # same configuration (but its folder), same evaluations, same weights.
    ref = tmp_path / "ref"
    argv = ["--algo", "ppo", "--env", HOVER, "--timesteps", "64", "--seed", "0",
            "--out", str(ref), "--n-envs", "1", "--vec-env", "dummy", "--eval-freq", "32",
            "--eval-episodes", "1", "--env-kwargs", "obs_mode=state", "max_episode_steps=20",
            "--hyperparams", "n_steps=32", "batch_size=32", "n_epochs=1",
            "policy_kwargs.net_arch=[8]", "learning_rate=3.0e-4", "--no-progress"]  # fmt: skip
    assert train_main(argv) == 0
    run = out / "lr3e-4" / "seed0"
    for r in RUNS:
        assert _files(out / r) == _files(ref), r
    assert {"config.yml", "model.zip", "summary.json", "eval/evaluations.npz"} <= _files(ref)
    ours, theirs = (yaml.safe_load((d / "config.yml").read_text()) for d in (run, ref))
    assert ours.pop("out") == str(run) and theirs.pop("out") == str(ref)
    ours.pop("meta"), theirs.pop("meta")  # provenance and the command (sweep vs train)
    assert ours == theirs and ours["threads"] == 1
    s_ours, s_ref = (json.loads((d / "summary.json").read_text()) for d in (run, ref))
    assert s_ours["best_eval"] == s_ref["best_eval"] and s_ours["timesteps"] == 64
    with np.load(run / "eval/evaluations.npz") as a, np.load(ref / "eval/evaluations.npz") as b:
        assert np.array_equal(a["results"], b["results"])
    wa, wb = _weights(run), _weights(ref)
    assert all(torch.equal(wa[k], wb[k]) for k in wb)

    # sweep.json: per seed the runs' own figures, across seeds statistics computed here.
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["command"] == COMMAND and doc["provenance"]["versions"]["torch"]
    assert doc["config"]["grid"] == TINY["grid"] and doc["config"]["seeds"] == [0, 1]
    with (out / "sweep.csv").open() as fh:
        rows = {r["config"]: r for r in csv.DictReader(fh)}
    assert [c["name"] for c in doc["configs"]] == list(TINY["grid"]) == list(rows)
    for c in doc["configs"]:
        assert c["overrides"] == TINY["grid"][c["name"]] and c["seeds"] == [0, 1]
        best, last = [], []
        for r in c["runs"]:
            d = out / c["name"] / f"seed{r['seed']}"
            summary = json.loads((d / "summary.json").read_text())
            with np.load(d / "eval" / "evaluations.npz") as e:
                want_last = float(np.mean(e["results"][-1]))
                assert r["last_step"] == int(e["timesteps"][-1]) == 64
            assert r["best_return"] == summary["best_eval"]["mean_return"]
            assert r["best_step"] == summary["best_eval"]["step"]
            assert r["last_return"] == want_last and r["last_success_rate"] is None
            assert r["wall_s"] == summary["wall_s"] and r["dir"] == f"{c['name']}/seed{r['seed']}"
            best.append(r["best_return"])
            last.append(r["last_return"])
        row = rows[c["name"]]
        assert json.loads(row["overrides"]) == c["overrides"] and row["seeds"] == "0 1"
        for metric, values in (("best_return", best), ("last_return", last)):
            want = {
                "n": 2,
                "mean": statistics.fmean(values),
                "std": statistics.pstdev(values),
                "min": min(values),
                "max": max(values),
            }
            got = c["stats"][metric]
            assert got["n"] == 2
            for k in ("mean", "std", "min", "max"):
                assert got[k] == pytest.approx(want[k], rel=1e-12, abs=1e-15), (metric, k)
                assert float(row[f"{metric}_{k}"]) == got[k]
            assert [float(row[f"{metric}_seed{s}"]) for s in (0, 1)] == values
            # rliable's aggregate: the 25 % trimmed mean (of 2 seeds: their mean), in its interval
            assert got["iqm"] == pytest.approx(float(trim_mean(values, 0.25)), rel=1e-12)
            assert got["iqm_lo"] <= got["iqm"] <= got["iqm_hi"]
            assert float(row[f"{metric}_iqm"]) == got["iqm"]
        assert c["stats"]["last_success_rate"]["n"] == 0 and row["last_success_rate_mean"] == ""
    # the two learning rates did train differently
    b0 = [r["best_return"] for c in doc["configs"] for r in c["runs"] if r["seed"] == 0]
    assert b0[0] != b0[1]


def test_rerun_skips_finished_runs_and_reruns_an_unfinished_one(local_sweep, tmp_path, capsys):
    src, _, _ = local_sweep
    out = tmp_path / "moved"  # a sweep folder that moved still resumes (config.yml's out aside)
    shutil.copytree(src, out)
    before = _stamps(out)
    old_json = (out / "sweep.json").read_bytes()
    old_csv = (out / "sweep.csv").read_bytes()
    old_inode = (out / "sweep.json").stat().st_ino

    again = run_sweep(TINY, out, progress=False, command=COMMAND)
    assert again["skipped"] == RUNS and again["ran"] == []
    assert _stamps(out) == before
    assert (out / "sweep.json").stat().st_ino != old_inode  # rewritten (atomically) ...
    assert (out / "sweep.json").read_bytes() == old_json  # ... the same
    assert (out / "sweep.csv").read_bytes() == old_csv

    # An unfinished run (no completion marker, a stray file) is cleared and run again, alone.
    victim = out / "lr1e-3" / "seed1"
    (victim / "summary.json").unlink()
    (victim / "stray.txt").write_text("partial")
    cfg_file = tmp_path / "sweep.yml"
    cfg_file.write_text(yaml.safe_dump(TINY, sort_keys=False))
    capsys.readouterr()
    assert train_main(["sweep", "--config", str(cfg_file), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "1 to run, 3 finished and skipped: lr3e-4/seed0, lr3e-4/seed1, lr1e-3/seed0" in err
    assert "1/1 runs finished" in err
    after = _stamps(out)
    for key in before:
        assert (after[key] == before[key]) == (not key.startswith("lr1e-3/seed1/")), key
    assert not (victim / "stray.txt").exists() and (victim / "summary.json").is_file()
    new, old = json.loads((out / "sweep.json").read_text()), json.loads(old_json)
    for c_new, c_old in zip(new["configs"], old["configs"], strict=True):
        for r_new, r_old in zip(c_new["runs"], c_old["runs"], strict=True):
            r_new.pop("wall_s"), r_old.pop("wall_s")
            assert r_new == r_old  # seeded: the rerun has the same figures

    # A finished run whose configuration changed is refused before anything runs.
    changed = {**TINY, "grid": {**TINY["grid"], "lr1e-3": {"learning_rate": 2.0e-3}}}
    cfg_file.write_text(yaml.safe_dump(changed, sort_keys=False))
    stamps = _stamps(out)
    assert train_main(["sweep", "--config", str(cfg_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "usage:" in err and "another configuration" in err
    assert "lr1e-3/seed0 (algo_kwargs.learning_rate: 0.001 -> 0.002)" in err
    assert _stamps(out) == stamps


# ---------------------------------------------------------------------------- ray backend
@pytest.mark.xdist_group("ray")
def test_ray_backend_gives_the_local_backends_runs(local_sweep, tmp_path):
    pytest.importorskip("ray")
    src, local, _ = local_sweep
    out = tmp_path / "ray"
    result = run_sweep(TINY, out, backend="ray", workers=2, progress=False, command=COMMAND)
    assert result["ran"] == RUNS
    for c_ray, c_loc in zip(result["configs"], local["configs"], strict=True):
        assert c_ray["name"] == c_loc["name"]
        for r_ray, r_loc in zip(c_ray["runs"], c_loc["runs"], strict=True):
            assert {k: v for k, v in r_ray.items() if k != "wall_s"} == {
                k: v for k, v in r_loc.items() if k != "wall_s"
            }
    # the same training, bit for bit, in a Ray worker as in this process
    for r in RUNS:
        wa, wb = _weights(out / r), _weights(src / r)
        assert all(torch.equal(wa[k], wb[k]) for k in wb), r
    # config.yml records the driver's command (as the local runs do), not Ray's worker's
    meta, local_meta = (yaml.safe_load((d / RUNS[0] / "config.yml").read_text())["meta"]
                        for d in (out, src))  # fmt: skip
    assert meta["command"] == local_meta["command"] and "default_worker" not in meta["command"]


# ---------------------------------------------------------------------------- bad configs
BAD = [
    ({"learning_rate": 1e-3}, "unknown key(s) ['learning_rate']"),
    ({"algo": None}, "algo must be one of"),
    ({"seeds": []}, "seeds must be a non-empty list"),
    ({"seeds": 3}, "seeds must be a non-empty list"),
    ({"seeds": [0, 0]}, "seeds must be distinct"),
    ({"seeds": [0, -1]}, "seeds[] must be an integer >= 0, got -1"),
    ({"grid": {}}, "grid must be a non-empty mapping"),
    ({"grid": {"a/b": {}}}, "grid name 'a/b'"),
    ({"grid": {"a": 3.0e-4}}, "grid.a must be a mapping"),
    ({"grid": {"a": {"learning_rate": "fast"}}}, "grid.a: learning_rate must be a number"),
    ({"grid": {"a": {"n_steps": 1.5}}}, "grid.a: n_steps must be an integer, got 1.5"),
    ({"grid": {"a": {"normalize_advantage": 1}}}, "normalize_advantage must be true or false"),
    ({"grid": {"a": {"bogus": 1}}}, "grid.a: unknown PPO hyperparameters ['bogus']"),
    ({"grid": {"a": {"eval_freq": -1}}}, "grid.a: eval_freq must be an integer >= 0"),
    ({"timesteps": 0}, "timesteps must be an integer >= 1, got 0"),
    ({"vec_env": "fast"}, "vec_env must be one of"),
    ({"env_kwargs": {"obs_mode": "nope"}}, "unknown obs_mode 'nope'"),
    ({"hyperparams": {"n_envs": 2}}, "given twice: n_envs / hyperparams.n_envs"),
    ({"init_from": "missing.zip"}, "init_from: no file"),
]


@pytest.mark.parametrize("change, message", BAD, ids=[m for _, m in BAD])
def test_bad_config_is_refused_before_any_run(tmp_path, capsys, change, message):
    cfg = {**TINY, **change}
    out = tmp_path / "out"
    with pytest.raises(ValueError) as exc:
        run_sweep(cfg, out, progress=False)
    assert message in str(exc.value)
    f = tmp_path / "sweep.yml"
    f.write_text(yaml.safe_dump(cfg, sort_keys=False))
    capsys.readouterr()
    assert train_main(["sweep", "--config", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: python -m train sweep") and message in err
    assert not out.exists()


def test_config_file_errors_and_the_example(tmp_path, capsys):
    f = tmp_path / "sweep.yml"
    f.write_text("algo: ppo\nenv: x\nseeds: [0]\ngrid:\n  a: {}\n  a: {gamma: 0.9}\n")
    with pytest.raises(ValueError, match="duplicate key 'a'"):
        load_config(f)
    f.write_text("algo: ppo\nenv: x\nseeds: [0]\ngrid: {a: {learning_rate: 3e-4}}\n")
    assert load_config(f)["grid"]["a"]["learning_rate"] == 3e-4  # a number, not "3e-4"
    f.write_text("algo: [unclosed\n")
    assert train_main(["sweep", "--config", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert train_main(["sweep", "--config", str(tmp_path / "nope.yml"), "--out", "o"]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse, as for python -m train's options
        train_main(["sweep", "--config", str(f), "--out", "o", "--backend", "spark"])
    assert exc.value.code == 2 and "invalid choice: 'spark'" in capsys.readouterr().err
    from train.sweep import check_config, plan

    sac = check_config({**TINY, "algo": "sac", "hyperparams": {"buffer_size": 1e4}})
    kw = plan(sac, tmp_path / "p")[0]["config"]["algo_kwargs"]
    assert kw["buffer_size"] == 10_000 and isinstance(kw["buffer_size"], int)
    example = load_config(Path(__file__).resolve().parent.parent / "train/sweeps/tiny.yml")
    assert len(example["grid"]) * len(example["seeds"]) == 4


# ---------------------------------------------------------------------------- figures, failures
def test_run_figures_reads_the_last_evaluations_success_rate(tmp_path):
    from train.sweep import run_figures

    summary = {"timesteps": 10, "wall_s": 1.5, "best_eval": {"step": 5, "mean_return": 2.0}}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    (tmp_path / "eval").mkdir()
    np.savez(
        tmp_path / "eval" / "evaluations.npz",
        timesteps=np.array([0, 5, 10]),
        results=np.array([[0.0, 1.0], [2.0, 2.0], [1.0, 0.5]]),
        ep_lengths=np.ones((3, 2), dtype=int),
        successes=np.array([[False, False], [True, True], [True, False]]),
    )
    assert run_figures(tmp_path) == {
        "best_return": 2.0,
        "best_step": 5,
        "last_return": 0.75,
        "last_step": 10,
        "last_success_rate": 0.5,
        "timesteps": 10,
        "wall_s": 1.5,
    }


def test_a_failing_run_stops_the_sweep_without_a_summary(tmp_path, capsys, monkeypatch):
    def boom(cfg, resume=False):
        raise RuntimeError("the loss is nan")

    monkeypatch.setattr("train.trainer.train", boom)
    f = tmp_path / "sweep.yml"
    f.write_text(yaml.safe_dump(TINY, sort_keys=False))
    out = tmp_path / "out"
    assert train_main(["sweep", "--config", str(f), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "run lr3e-4/seed0 failed: RuntimeError: the loss is nan" in err
    assert not (out / "sweep.json").exists() and not (out / "sweep.csv").exists()
