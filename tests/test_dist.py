"""Backends of evaluate (slungenv.dist): local processes and Ray give the local rows bit for bit.

The Ray tests start and stop their own local instance (2 CPUs) and share one xdist group, so
two of them never run at once on the 2-core CI machine.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from slungenv.dist import check_backend, run_jobs
from slungenv.evaluate import evaluate

POLICIES = [(None, "expert", {"action_mode": "residual"}), (None, "quad")]
ENV = "slungenv/Waypoints-v0"
KW = {"obs_mode": "ekf"}


def _rows(doc: dict) -> str:
    return json.dumps(doc["episodes"], sort_keys=True)


@pytest.fixture(scope="module")
def local_doc():
    return evaluate(POLICIES, ENV, KW, episodes=3, seed=11, mismatch=True, progress=False)


def test_run_jobs_keeps_job_order_and_names_bad_input():
    # (a builtin: a worker process imports the function by name, and tests/ is not a package)
    assert run_jobs(math.sqrt, [16, 1, 9, 4]) == [4.0, 1.0, 3.0, 2.0]
    assert run_jobs(math.sqrt, [16, 1, 9, 4], workers=2) == [4.0, 1.0, 3.0, 2.0]
    with pytest.raises(ValueError, match="unknown backend 'dask'"):
        run_jobs(math.sqrt, [1], backend="dask")
    with pytest.raises(ValueError, match="needs backend 'ray'"):
        check_backend("local", address="auto")
    with pytest.raises(ValueError, match="workers"):
        check_backend("local", workers=0)
    with pytest.raises(ValueError, match="math domain error"):
        run_jobs(math.sqrt, [4, 1, -1, 9], workers=2)


def test_local_processes_give_the_sequential_rows(local_doc):
    doc = evaluate(POLICIES, ENV, KW, episodes=3, seed=11, mismatch=True, progress=False, workers=2)
    assert _rows(doc) == _rows(local_doc)
    assert doc["summary"] == local_doc["summary"]


@pytest.mark.xdist_group("ray")
def test_ray_backend_gives_the_local_rows(local_doc, tmp_path):
    ticks = []
    doc = evaluate(
        POLICIES, ENV, KW, episodes=3, seed=11, mismatch=True, progress=False,
        backend="ray", workers=2, out=tmp_path / "ray",
    )  # fmt: skip
    assert _rows(doc) == _rows(local_doc)
    assert doc["config"]["backend"] == "ray"
    assert (tmp_path / "ray" / "results.json").is_file()
    with pytest.raises(ValueError, match="math domain error"):  # the job's own, not retried
        run_jobs(math.sqrt, [4, -1, 9], backend="ray", workers=2, progress=lambda: ticks.append(1))
    import ray

    assert not ray.is_initialized()  # the call stopped the instance it started


def _ray_task_pids(name: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if f"ray::{name}" in cmd:
            pids.append(int(d.name))
    return pids


@pytest.mark.xdist_group("ray")
def test_a_killed_worker_is_retried_and_nothing_is_lost(local_doc):
    """SIGKILL one Ray worker while it runs an episode: Ray retries the task; the rows are
    complete, each episode once, and equal to the local ones."""
    killed: list[int] = []
    stop = threading.Event()

    def killer() -> None:
        while not stop.is_set() and not killed:
            pids = _ray_task_pids("run_episode_job")
            if pids:
                time.sleep(0.3)  # mid-episode
                try:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
                except ProcessLookupError:
                    pass
            time.sleep(0.02)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    try:
        doc = evaluate(
            POLICIES, ENV, KW, episodes=3, seed=11, mismatch=True, progress=False,
            backend="ray", workers=2,
        )  # fmt: skip
    finally:
        stop.set()
        th.join(5)
    assert killed, "no Ray worker was seen running an episode"
    keys = [(r["policy"], r["episode"]) for r in doc["episodes"]]
    assert len(keys) == len(set(keys)) == 6
    assert _rows(doc) == _rows(local_doc)


def test_cli_backend_errors_exit_2(tmp_path):
    root = Path(__file__).resolve().parents[1]
    base = [sys.executable, "-m", "slungenv", "evaluate", "--policy", "expert", "--env",
            "slungenv/Hover-v0", "--episodes", "1"]  # fmt: skip
    for extra, msg in (
        (["--address", "auto"], "needs backend 'ray'"),
        (["--backend", "ray", "--videos", "1"], "videos need backend 'local'"),
        (["--backend", "spark"], "invalid choice"),
        (["--workers", "0"], "integer >= 1"),
    ):
        out = tmp_path / f"o{len(msg)}"
        p = subprocess.run(
            base + extra + ["--out", str(out)], capture_output=True, text=True, cwd=root,
            timeout=120,
        )  # fmt: skip
        assert p.returncode == 2, (extra, p.stderr)
        assert msg in p.stderr, (extra, p.stderr)


def test_suite_on_local_processes_writes_the_sequential_files(tmp_path):
    """A whole suite as one batch of jobs over 2 processes: the same episodes file."""
    from slungenv.evaluate import run_suite

    suite = {
        "seed": 3,
        "episodes": 2,
        "env_kwargs": {"obs_mode": "state"},
        "tasks": {
            "Hover": {
                "env": "slungenv/Hover-v0",
                "policies": {
                    "expert": {"spec": "expert", "env_kwargs": {"action_mode": "residual"}},
                    "quad": "quad",
                },
            },
            "Waypoints": {"env": "slungenv/Waypoints-v0", "policies": {"quad": "quad"}},
        },
    }
    run_suite(suite, tmp_path / "seq", progress=False)
    run_suite(suite, tmp_path / "par", progress=False, workers=2)
    a = (tmp_path / "seq" / "results.csv").read_bytes()
    assert a == (tmp_path / "par" / "results.csv").read_bytes()
    assert (tmp_path / "seq" / "table.md").read_text() == (
        tmp_path / "par" / "table.md"
    ).read_text()
