"""``python -m slungenv bench --quick``: every section runs and the JSON has every key.

No timing thresholds here (speed is the benchmark's business, not the suite's); the checks are
on structure and on relations that hold whatever the machine: mj_step/s = control steps/s x
substeps, every ratio = its figure over the physics limit of the same run, min <= median <= max.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slungenv import bench, provenance
from slungenv.envs.actions import ACTION_MODES
from slungenv.envs.base import OBS_MODES


def _check_stats(s: dict) -> None:
    assert set(s) == {"median", "min", "max", "repeats"}
    assert s["repeats"] >= 1
    assert 0 < s["min"] <= s["median"] <= s["max"] and math.isfinite(s["max"])


@pytest.fixture(scope="module")
def quick_result(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    proc = subprocess.run(
        [sys.executable, "-m", "slungenv", "bench", "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "(a) physics only" in proc.stdout and "targets" in proc.stdout
    # Written atomically: through a temporary file beside it, renamed over it; none is left.
    assert [p.name for p in out.parent.iterdir()] == ["bench.json"]
    return json.loads(Path(out).read_text())


def test_quick_bench_has_every_key(quick_result: dict) -> None:
    r = quick_result
    assert set(r) == {
        "meta",
        "physics",
        "single_env",
        "vector_env",
        "vector_env_workers",
        "expert",
        "expert_truth",
        "expert_adaptive",
        "planner",
        "ekf",
        "compile",
        "targets",
    }
    assert r["meta"]["quick"] is True
    prov = r["meta"]["provenance"]
    assert set(prov) >= {"versions", "cpu", "platform", "git", "lock_matches"}
    assert prov["versions"] == provenance.versions()
    assert prov["versions"]["numpy"] == np.__version__
    assert prov["versions"]["mujoco"] == r["meta"]["mujoco"]

    ph = r["physics"]
    for key in ("mj_steps_per_s", "control_steps_per_s"):
        _check_stats(ph[key])
        _check_stats(ph["batch"][key])
    _check_stats(ph["control_steps_per_cpu_s"])
    limit_cpu = ph["control_steps_per_cpu_s"]["median"]
    assert ph["substeps"] == 10 and ph["timestep_s"] == 0.001
    assert ph["mj_steps_per_s"]["median"] == pytest.approx(
        ph["control_steps_per_s"]["median"] * ph["substeps"], rel=1e-12
    )
    limit = ph["control_steps_per_s"]["median"]

    assert set(r["single_env"]) == {f"{o}/{a}" for o in OBS_MODES for a in ACTION_MODES}
    for key, row in r["single_env"].items():
        assert "error" not in row, f"{key}: {row.get('error')}"
        _check_stats(row["steps_per_s"])
        _check_stats(row["steps_per_cpu_s"])
        assert row["ratio_to_physics"] == pytest.approx(row["steps_per_s"]["median"] / limit)
        assert row["ratio_to_physics_cpu"] == pytest.approx(
            row["steps_per_cpu_s"]["median"] / limit_cpu
        )

    assert set(r["vector_env"]) == {str(n) for n in bench.VECTOR_SIZES}
    assert set(r["vector_env_workers"]) == {str(bench.VECTOR_SIZES[-1])}
    for key, row in [*r["vector_env"].items(), *r["vector_env_workers"].items()]:
        assert "error" not in row, f"N={key}: {row.get('error')}"
        assert row["num_envs"] == int(key)
        _check_stats(row["env_steps_per_s"])
        assert row["ratio_to_physics"] == pytest.approx(row["env_steps_per_s"]["median"] / limit)
        if row["workers"] == 1:
            _check_stats(row["env_steps_per_cpu_s"])
        else:  # the parent's CPU time does not include the workers'
            assert row["env_steps_per_cpu_s"] is None and row["ratio_to_physics_cpu"] is None
    assert r["vector_env_workers"]["256"]["workers"] >= 2

    for key, source, controller, plant in bench.EXPERT_RUNS:
        ex = r[key]
        assert "error" not in ex, ex.get("error")
        assert (ex["state_source"], ex["controller"], ex["plant_factors"]) == (
            source, controller, plant,
        )  # fmt: skip
        _check_stats(ex["real_time_factor"])
        _check_stats(ex["real_time_factor_cpu"])
        assert ex["physics_real_time_factor"] == pytest.approx(limit / ex["control_hz"])
        assert ex["ratio_to_physics"] == pytest.approx(
            ex["real_time_factor"]["median"] / ex["physics_real_time_factor"]
        )
    # The same loop without the sensors is faster (a truth flight has no sensing to do).
    assert (
        r["expert_truth"]["real_time_factor"]["median"] > r["expert"]["real_time_factor"]["median"]
    )

    assert set(r["planner"]) == {"segments", "large"}
    assert set(r["planner"]["segments"]) == {str(m) for m in bench.PLANNER_SEGMENTS}
    for key, row in r["planner"]["segments"].items():
        assert row["segments"] == int(key)
        assert row["qp_total_ms"] > 0 and row["plan_aggressive_ms"] > 0
    big = r["planner"]["large"]
    assert big["waypoints"] == bench.PLANNER_LARGE[1]  # quick: fewer than the target's 1000
    _check_stats(big["plan_s"])
    _check_stats(big["plan_cpu_s"])
    assert 0 < big["qp_s"] < big["plan_s"]["max"] and 0 < big["time_scale_s"] < big["plan_s"]["max"]
    assert big["peak_rss_mb"] >= big["rss_before_mb"] > 0
    assert big["target"] == bench.PLANNER_LARGE_TARGET and big["target_met"] is None
    assert big["alpha"] >= 1.0

    for key in ("predict_us", "update_replay_us", "update_current_us"):
        _check_stats(r["ekf"][key])
        _check_stats(r["ekf"]["at_imu_rate"][key])
    assert r["ekf"]["at_imu_rate"]["control_hz"] > r["ekf"]["control_hz"]

    c = r["compile"]
    assert "error" not in c, c.get("error")
    assert c["steps"] == bench.COMPILE_STEPS and c["target"] == bench.COMPILE_TARGET
    for name in ("cold", "warm"):
        for key in (
            "import_s",
            "first_use_s",
            "first_use_cpu_s",
            "total_s",
            "process_s",
            "again_s",
        ):
            _check_stats(c[name][key])
        assert c[name]["total_s"]["median"] == pytest.approx(
            c[name]["import_s"]["median"] + c[name]["first_use_s"]["median"]
        )
        assert c[name]["total_s"]["median"] < c[name]["process_s"]["median"]
    for name in ("cold", "warm"):
        for key in ("compile_s", "compile_cpu_s"):
            assert math.isfinite(c[name][key]["median"])
    assert "baseline" not in c
    # The cold run compiled into its own NUMBA_CACHE_DIR; the warm one only loaded from it.
    assert c["cache_indexes"] >= 1 and c["cache_files"] > c["cache_indexes"]
    assert c["warm_wrote_cache"] is False

    assert [t["target"] for t in r["targets"]] == [t[0] for t in bench.TARGETS]
    for t in r["targets"]:
        assert t["measured"] is not None and t["measured_cpu"] is not None
        if t["op"] == ">=":
            assert t["met"] == (t["measured"] >= t["threshold"])
        else:
            assert t["op"] == "<=" and t["met"] == (t["measured"] <= t["threshold"])
    ops = {t["target"]: t["op"] for t in r["targets"]}
    assert ops["compile, cold numba cache [s]"] == ops["compile, warm numba cache [s]"] == "<="


def test_stats_and_repeat_validation() -> None:
    assert bench._stats([3.0, 1.0, 2.0]) == {"median": 2.0, "min": 1.0, "max": 3.0, "repeats": 3}
    with pytest.raises(ValueError, match="samples"):
        bench._stats([])
    with pytest.raises(ValueError, match="repeats"):
        bench.run_bench(quick=True, repeats=0)


@pytest.mark.parametrize("action_mode", ACTION_MODES)
def test_benchmark_actions_command_hover(action_mode: str) -> None:
    """The bench flies near hover: its mean action maps back to the hover thrust (params)."""
    import gymnasium as gym

    env = gym.make(bench.BENCH_ENV_ID, obs_mode="state", action_mode=action_mode)
    sc = env.unwrapped.action_scaling
    a = bench._hover_actions(sc, action_mode, 4000, np.random.default_rng(0))
    assert a.dtype == np.float32 and a.shape == (4000, 4) and np.all(np.abs(a) <= 1)
    mean = a.mean(axis=0).astype(float)
    hover = sc.params.hover_thrust
    if action_mode == "motors":
        assert sc.thrusts(mean).sum() == pytest.approx(hover, rel=0.01)
    elif action_mode == "residual":
        assert np.abs(mean).max() < 0.01
    else:
        f, rest = sc.wrench(mean) if action_mode == "wrench" else sc.rates(mean)
        assert (
            f == pytest.approx(hover, rel=0.01)
            and np.abs(rest).max()
            < 0.05 * np.abs(sc.M_max if action_mode == "wrench" else sc.rate_max).max()
        )


def test_out_is_checked_before_the_benchmark_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """--out FILE.json: an existing folder, or a parent that is a file, fails at once (exit 2,
    naming the path) without running the benchmark; a missing parent folder is made."""
    from slungenv import cli

    def no_run(**kwargs: object) -> dict:
        raise AssertionError("the benchmark ran before --out was checked")

    monkeypatch.setattr(bench, "run_bench", no_run)
    (tmp_path / "afile").write_text("x")
    for bad, what in ((tmp_path, "existing folder"), (tmp_path / "afile" / "b.json", "afile")):
        assert cli.main(["bench", "--quick", "--out", str(bad)]) == 2
        err = capsys.readouterr().err
        assert what in err and str(bad if what != "afile" else tmp_path / "afile") in err
    with pytest.raises(ValueError, match="existing folder"):
        bench.check_out_file(str(tmp_path))
    new = tmp_path / "new" / "deeper" / "b.json"
    assert bench.check_out_file(str(new)) == new and new.parent.is_dir()


def test_targets_compare_both_ways() -> None:
    """A target is ">=" (throughput, the default) or "<=" (a cost such as the compile time)."""
    assert bench._meets(2.0, ">=", 1.0) and not bench._meets(0.5, ">=", 1.0)
    assert bench._meets(0.5, "<=", 1.0) and not bench._meets(2.0, "<=", 1.0)
    with pytest.raises(ValueError, match="comparison"):
        bench._meets(1.0, "<", 1.0)
    med = {"median": 0.5, "min": 0.5, "max": 0.5, "repeats": 1}
    result = {"compile": {"warm": {"compile_s": med, "compile_cpu_s": med}}}
    rows = {t["target"]: t for t in bench._targets(result)}
    warm = rows["compile, warm numba cache [s]"]
    assert warm["op"] == "<=" and warm["measured"] == warm["measured_cpu"] == 0.5
    assert warm["met"] is True and warm["threshold"] == bench.COMPILE_TARGET["warm_max_s"]
    assert rows["compile, cold numba cache [s]"]["met"] is None  # not measured: n/a
    assert rows["vector env, N=256, ekf/motors [ratio to the batch physics limit]"]["op"] == ">="


def test_first_use_compiles_into_the_given_cache_dir(tmp_path: Path) -> None:
    """NUMBA_CACHE_DIR redirects numba's cache: the child's kernels land under it (an index,
    ``.nbi``, per compiled function); a failing child raises with its stderr."""
    row = bench.first_use_in_subprocess("ekf", tmp_path)
    assert set(row) == {
        "import_s",
        "first_use_s",
        "first_use_cpu_s",
        "total_s",
        "process_s",
        "again_s",
        "again_cpu_s",
    }
    assert all(math.isfinite(v) and v > 0 for v in row.values())
    index = [p.name for p in tmp_path.rglob("*.nbi")]
    # The EKF's prediction and the estimate assembly ran, so their kernels were compiled.
    for kernel in ("kernels.ekf_predict-", "kernels.estimate_into-"):
        assert any(name.startswith(kernel) for name in index), (kernel, index)
    with pytest.raises(RuntimeError, match="no-such-mode"):
        bench.first_use_in_subprocess("no-such-mode", tmp_path, steps=1)


def test_ratio_targets_read_the_ratio_of_the_same_run() -> None:
    """Issue 15's env targets are ratios to the physics limit: a plain float in the result."""
    result = {
        "single_env": {"ekf/motors": {"ratio_to_physics": 0.3, "ratio_to_physics_cpu": 0.2}},
        "vector_env": {"256": {"ratio_to_batch_physics": 0.1, "ratio_to_batch_physics_cpu": 0.1}},
    }
    rows = {t["target"]: t for t in bench._targets(result)}
    single = rows["single env, ekf/motors [ratio to physics]"]
    assert single["measured"] == 0.3 and single["measured_cpu"] == 0.2 and single["met"] is True
    vec = rows["vector env, N=256, ekf/motors [ratio to the batch physics limit]"]
    assert vec["measured"] == 0.1 and vec["met"] is False
    assert rows["single env, state/motors [ratio to physics]"]["met"] is None  # not measured
