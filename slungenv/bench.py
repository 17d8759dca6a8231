"""Throughput benchmark: ``python -m slungenv bench [--out FILE.json] [--quick]``.

One run measures, on this machine and under its current load:

(a) ``physics``: the physics-only limit, raw ``mj_step`` of the environment's own MuJoCo model at
    the environment's substeps per control step, no Python work in between (one MjData, one
    thread; and ``mujoco.batch.Batch`` over ``os.cpu_count()`` threads, the limit a threaded
    vector env could reach);
(b) ``single_env``: ``env.step`` throughput of one environment per observation mode and action
    mode (random actions from a seeded action space, autoreset included);
(c) ``vector_env``: the native vector env (:mod:`slungenv.envs.vector`) for N in 1, 8, 64, 256,
    in one process (its worlds' physics batched over its default ``threads``, the CPU count);
    ``vector_env_workers``: N = 256 split over ``max(2, os.cpu_count())`` processes (one
    thread each on this many CPUs);
(d) ``expert``: the expert closed loop on the EKF estimate, as a real-time factor,
    ``expert_truth`` the same on the true state, and ``expert_adaptive`` the adaptive expert
    (the mismatch tables' controller, identifying the payload in flight) on the EKF, flying a
    vehicle whose payload is :data:`ADAPTIVE_PLANT` off the nominal;
(e) ``planner``: planner solve times for 5, 10 and 20 segments (``segments``, from
    :mod:`slungenv.planning.benchmark`), and (``large``) one plan through 1000 waypoints (200 with
    ``--quick``) in a fresh process: wall and CPU time and peak RSS, against the target of
    :data:`PLANNER_LARGE_TARGET`;
(f) ``ekf``: the EKF's predict and update cost, with inputs at 100 Hz and (``at_imu_rate``) at
    the IMU rate the flight loop's estimator runs at;
(g) ``compile``: the first-use cost of the numba kernels (``@numba.njit(cache=True)``, e.g.
    :mod:`slungenv.estimation.kernels`), each in a fresh interpreter that imports slungenv and
    the env's module, then makes :data:`BENCH_ENV_ID` and flies :data:`COMPILE_STEPS` control
    steps near hover from its first reset (the EKF initialises, predicts and updates: every
    kernel the env calls gets compiled or loaded). ``cold``: ``NUMBA_CACHE_DIR`` is a fresh
    empty folder (numba compiles and writes its cache there, not in ``__pycache__``);
    ``warm``: again with that folder populated. ``compile_s`` is the first use's time over the
    same reset and steps run again in that process (``again_s``: everything compiled or loaded
    by then), against :data:`COMPILE_TARGET`.

Every env figure is also given as ``ratio_to_physics``: its control steps per second divided by
the physics-only limit (a) in control steps per second, measured in the same run. That ratio is the
meaningful figure across machines: 1.0 means the Python around the physics costs nothing.

Timings are wall clock: each figure is repeated and reported as median, min and max, and the
load average before and after is recorded, so a run on a busy machine shows it. ``--quick`` runs
every section with few steps and repeats (for the test suite: every JSON key is present, the
numbers are rough).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from slungenv.files import atomic_write, check_out_dir
from slungenv.params import DEFAULT_PARAMS
from slungenv.provenance import provenance

VECTOR_SIZES = (1, 8, 64, 256)
"""Numbers of worlds of the vector-env section."""
PLANNER_SEGMENTS = (5, 10, 20)
"""Segment counts of the planner section."""
PLANNER_LARGE = (1000, 200)
"""Waypoints of the planner section's large plan (full run, ``--quick``)."""
PLANNER_LARGE_TARGET = {"waypoints": 1000, "max_s": 5.0, "max_peak_rss_mb": 500.0}
"""The large plan's target (issue 14): median wall time and peak RSS of the process."""
COMPILE_STEPS = 50
"""Control steps (100 Hz) of the compile section's first use: 0.5 s, past the first camera
detections, so the EKF has initialised, predicted and updated."""
COMPILE_TARGET = {"cold_max_s": 20.0, "warm_max_s": 1.0}
"""The compile cost's goals (issue 15): first use with an empty and with a populated cache."""


# ------------------------------------------------------------------------------------- timing
def _stats(samples: list[float]) -> dict[str, float]:
    """Median, min and max of repeated measurements (the spread shows the machine's load)."""
    if not samples:
        raise ValueError("no samples")
    return {
        "median": float(statistics.median(samples)),
        "min": float(min(samples)),
        "max": float(max(samples)),
        "repeats": len(samples),
    }


def _rates(fn: Callable[[], int], repeats: int) -> tuple[list[float], list[float]]:
    """Run ``fn`` ``repeats`` times (it returns the units it did): units per wall second and per
    CPU second of this process, each repeat.

    The CPU-time rate is what the code costs when it has a core to itself; on a machine shared
    with other work the wall rate is lower by the share it did not get. (Worker processes'
    CPU time is not this process's: the CPU rate of a multi-process figure is not comparable.)
    """
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        units = fn()
        t1, c1 = time.perf_counter(), time.process_time()
        wall.append(units / (t1 - t0))
        cpu.append(units / max(c1 - c0, 1e-9))
    return wall, cpu


def _loadavg() -> list[float] | None:
    try:
        return [float(v) for v in os.getloadavg()]
    except OSError:  # not available on every platform
        return None


# ------------------------------------------------------------------------------------- (a)
def physics_limit(
    model: mujoco.MjModel, substeps: int, control_steps: int, repeats: int
) -> dict[str, Any]:
    """Raw MuJoCo rate of ``model`` at ``substeps`` per control step (one thread, no Python work).

    The data starts at the model's first keyframe (hover) with the hover command held, so the
    constraint solver sees a taut cable as in flight. Returns mj_steps/s and control steps/s.
    """
    d = mujoco.MjData(model)
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, d, 0)
    mujoco.mj_forward(model, d)
    step = mujoco.mj_step

    def run() -> int:
        for _ in range(control_steps):
            step(model, d, substeps)
        return control_steps

    run()  # warm-up (caches, lazy allocations)
    ctrl, cpu = _rates(run, repeats)
    return {
        "substeps": int(substeps),
        "timestep_s": float(model.opt.timestep),
        "integrator": mujoco.mjtIntegrator(model.opt.integrator).name,
        "mj_steps_per_s": _stats([r * substeps for r in ctrl]),
        "control_steps_per_s": _stats(ctrl),
        "control_steps_per_cpu_s": _stats(cpu),
    }


def physics_limit_batch(
    model: mujoco.MjModel,
    substeps: int,
    nsim: int,
    control_steps: int,
    repeats: int,
    nthread: int,
) -> dict[str, Any]:
    """The same limit for ``nsim`` worlds on ``mujoco.batch.Batch`` with ``nthread`` threads."""
    from mujoco import batch as mjbatch

    b = mjbatch.Batch(model, nsim, nthread=nthread)
    b.reset(keyframe=np.zeros(nsim, dtype=int) if model.nkey else -1)

    def run() -> int:
        for _ in range(control_steps):
            b.step(nstep=substeps)
        return control_steps * nsim

    run()
    ctrl, _ = _rates(run, repeats)  # threads: CPU time is summed over them, not comparable
    return {
        "nsim": int(nsim),
        "nthread": int(b.nthread),
        "mj_steps_per_s": _stats([r * substeps for r in ctrl]),
        "control_steps_per_s": _stats(ctrl),
    }


# ------------------------------------------------------------------------------------- (b, c)
BENCH_ENV_ID = "slungenv/Hover-v0"
"""The env of the env sections: a fixed task (no planning in resets), 5 s episodes."""


def _hover_actions(
    scaling: Any, action_mode: str, n: int, rng: np.random.Generator, lead: tuple[int, ...] = ()
) -> np.ndarray:
    """``n`` actions near hover (plus 5 % noise) for ``action_mode``, float32, shape lead + (n, 4).

    ``scaling`` is the env's :class:`~slungenv.envs.actions.ActionScaling`. Random actions in
    [-1, 1] crash within a few steps, so a benchmark on them would time resets; near-hover
    actions fly whole episodes (truncated at the episode length), resets included.
    """
    p = scaling.params
    if action_mode == "motors":
        a0 = scaling.from_thrusts(np.full(4, p.hover_thrust / 4))
    elif action_mode == "wrench":
        a0 = scaling.from_wrench(p.hover_thrust, np.zeros(3))
    elif action_mode == "ctbr":
        a0 = scaling.from_rates(p.hover_thrust, np.zeros(3))
    else:  # residual: zero is the expert
        a0 = np.zeros(4)
    a = a0 + 0.05 * rng.standard_normal((*lead, n, 4))
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def single_env_rates(
    obs_modes: tuple[str, ...],
    action_modes: tuple[str, ...],
    steps: int,
    repeats: int,
    image_steps: int,
) -> dict[str, Any]:
    """``env.step`` per second of ``gym.make(BENCH_ENV_ID, obs_mode, action_mode)`` at 100 Hz.

    Pre-drawn near-hover actions; autoreset on episode end is counted in the time (its cost is
    part of training). The image mode renders the camera (EGL) and gets ``image_steps`` steps.
    """
    import gymnasium as gym

    from slungenv.envs import register_envs

    register_envs()
    out: dict[str, Any] = {}
    for om in obs_modes:
        for am in action_modes:
            key = f"{om}/{am}"
            try:
                env = gym.make(BENCH_ENV_ID, obs_mode=om, action_mode=am)
            except Exception as exc:  # a mode whose parts are missing here: say so, keep going
                out[key] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            n = image_steps if om == "image" else steps
            acts = _hover_actions(env.unwrapped.action_scaling, am, n, np.random.default_rng(0))

            def run(env: Any = env, acts: np.ndarray = acts) -> int:
                for a in acts:
                    _, _, term, trunc, _ = env.step(a)
                    if term or trunc:
                        env.reset()
                return len(acts)

            try:
                env.reset(seed=0)
                run(acts=acts[: max(1, n // 10)])  # warm-up
                rates, cpu = _rates(run, repeats)
            except Exception as exc:
                out[key] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            finally:
                env.close()
            out[key] = {
                "obs_mode": om,
                "action_mode": am,
                "control_hz": 100.0,
                "steps_per_s": _stats(rates),
                "steps_per_cpu_s": _stats(cpu),
            }
    return out


def vector_env_rates(
    sizes: tuple[int, ...],
    env_steps: int,
    repeats: int,
    obs_mode: str = "ekf",
    action_mode: str = "motors",
    workers: int = 1,
) -> dict[str, Any]:
    """Env-steps per second of :class:`~slungenv.envs.vector.SlungVectorEnv` for each N.

    Each repeat runs ``max(2, env_steps // N)`` vector steps (near-hover actions, autoreset on);
    the construction and the first reset are not timed. ``workers`` processes (module
    docstring of :mod:`slungenv.envs.vector`).
    """
    from slungenv.envs import register_envs
    from slungenv.envs.vector import SlungVectorEnv

    register_envs()
    out: dict[str, Any] = {}
    for n in sizes:
        try:
            venv = SlungVectorEnv(
                n,
                env_id=BENCH_ENV_ID,
                obs_mode=obs_mode,
                action_mode=action_mode,
                workers=min(workers, n),
            )
        except Exception as exc:  # a mode whose parts are missing here: say so, keep going
            out[str(n)] = {"num_envs": n, "error": f"{type(exc).__name__}: {exc}"}
            continue
        k = max(2, env_steps // n)
        scaling = venv.call_worlds([0], "action_scaling")[0]
        acts = _hover_actions(scaling, action_mode, k, np.random.default_rng(0), lead=(n,))
        acts = np.ascontiguousarray(np.swapaxes(acts, 0, 1))  # (k, n, 4)
        venv.reset(seed=0)

        def run(venv: Any = venv, acts: np.ndarray = acts) -> int:
            for a in acts:
                venv.step(a)
            return acts.shape[0] * acts.shape[1]

        run(acts=acts[:1])
        rates, cpu = _rates(run, repeats)
        venv.close()
        out[str(n)] = {
            "num_envs": n,
            "obs_mode": obs_mode,
            "action_mode": action_mode,
            "workers": venv.workers,
            "threads": venv.threads,
            "vector_steps": k,
            "env_steps_per_s": _stats(rates),
            "env_steps_per_cpu_s": _stats(cpu) if venv.workers == 1 else None,
        }
    return out


# ------------------------------------------------------------------------------------- (d)
ADAPTIVE_PLANT = {"m_L": 1.3, "l": 0.9}
"""The factors of the payload mass and cable length the adaptive expert's bench flight flies
(inside the mismatch tables' +-50 % and +-20 %)."""

EXPERT_RUNS = (
    ("expert", "ekf", "payload", None),
    ("expert_truth", "truth", "payload", None),
    ("expert_adaptive", "ekf", "adaptive", ADAPTIVE_PLANT),
)
"""Section (d): result key, state source, controller, plant factors."""


def expert_rtf(
    quick: bool,
    repeats: int,
    task_name: str = "hover",
    state_source: str = "ekf",
    controller: str = "payload",
    plant: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Real-time factor of the expert closed loop (:func:`slungenv.flight.fly`, the payload
    cascade, or ``controller="adaptive"``), on the task's vehicle or with the ``plant``
    factors of its ``m_L`` and ``l``.

    The task is built once, outside the timing (planning is section (e)), and flown for 50 ms
    once before it (the kernels compiled or loaded: section (g)); ``record=False``.
    Real-time factor = simulated seconds / wall seconds (up to a crash, if any: ``crashed``).
    """
    from dataclasses import replace

    from slungenv import flight
    from slungenv.tasks import make_task

    task = make_task(task_name, seed=0)
    if quick:
        task = replace(task, duration=min(task.duration, 1.0))
    rtfs, rtfs_cpu = [], []
    metrics: dict[str, Any] = {}
    changed = None
    if plant is not None:
        changed = {
            "m_L": task.params.m_L * plant["m_L"],
            "cable_length": task.params.l * plant["l"],
        }
    kw = {
        "control_freq": 100.0, "seed": 0, "record": False, "state_source": state_source,
        "progress": False, "plant": changed,
    }  # fmt: skip
    # untimed first: the loop's kernels compiled or loaded (section (g) times that)
    flight.fly(replace(task, duration=0.05), controller, **kw)
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = flight.fly(task, controller, **kw)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        flown = float(res.metrics.get("crash_time_s") or task.duration)
        rtfs.append(flown / wall)
        rtfs_cpu.append(flown / max(cpu, 1e-9))
        metrics = res.metrics
    return {
        "task": task_name,
        "state_source": state_source,
        "controller": controller,
        "plant_factors": plant,
        "control_hz": 100.0,
        "duration_s": float(task.duration),
        "crashed": bool(metrics.get("crashed")),
        "payload_rmse_m": metrics.get("payload_rmse_m"),
        "real_time_factor": _stats(rtfs),
        "real_time_factor_cpu": _stats(rtfs_cpu),
    }


# ------------------------------------------------------------------------------------- (e)
def planner_times(quick: bool, repeats: int) -> dict[str, Any]:
    """Planner solve times: ``segments``, per segment count, from
    :func:`slungenv.planning.benchmark.run`; ``large``, :func:`~slungenv.planning.benchmark.large`
    in a subprocess (its peak RSS is the planner's: the process does nothing else), with
    ``target_met`` against :data:`PLANNER_LARGE_TARGET` (None in quick mode: fewer waypoints).
    """
    from slungenv.planning import benchmark

    rows = benchmark.run(segments=PLANNER_SEGMENTS, repeats=1 if quick else repeats, seed=0)
    n = PLANNER_LARGE[1] if quick else PLANNER_LARGE[0]
    big = benchmark.large_in_subprocess(n, repeats=1 if quick else repeats, seed=0)
    big["plan_s"] = _stats(big["plan_s"])
    big["plan_cpu_s"] = _stats(big["plan_cpu_s"])
    tgt = PLANNER_LARGE_TARGET
    big["target"] = dict(tgt)
    big["target_met"] = (
        None
        if n != tgt["waypoints"] or big["peak_rss_mb"] is None
        else bool(
            big["plan_s"]["median"] < tgt["max_s"] and big["peak_rss_mb"] < tgt["max_peak_rss_mb"]
        )
    )
    return {"segments": {str(int(r["segments"])): r for r in rows}, "large": big}


# ------------------------------------------------------------------------------------- (f)
def ekf_costs(quick: bool, repeats: int, control_hz: float = 100.0) -> dict[str, Any]:
    """Cost of :class:`~slungenv.estimation.PayloadEKF` predict and update [us per call].

    A hovering, gently rocking vehicle sampled at ``control_hz``; camera detections at the
    default calibration's rate and latency (:data:`~slungenv.sensors.camera.DEFAULT_CALIBRATION`).

    * ``predict_us``: one input sample (``max_step_s`` sub-steps of RK4 + covariance);
    * ``update_replay_us``: one detection with latency compensation: applied at its exposure
      time and every later sample re-run (``latency * control_hz`` propagations);
    * ``update_current_us``: one detection without compensation (applied at the newest sample).
    """
    from slungenv.estimation import PayloadEKF
    from slungenv.geometry import rot_x, rot_y
    from slungenv.sensors.camera import DEFAULT_CALIBRATION

    params = DEFAULT_PARAMS
    h = 1.0 / control_hz
    latency = DEFAULT_CALIBRATION.latency_s
    frame_every = max(1, round(control_hz / DEFAULT_CALIBRATION.rate_hz))
    n_samples = 60 if quick else 600
    l = params.l
    S = (1e-3) ** 2 * np.eye(3)

    def attitude(t: float) -> tuple[np.ndarray, np.ndarray]:
        a, b = 0.05 * math.sin(3.0 * t), 0.05 * math.cos(2.0 * t)
        return rot_x(a) @ rot_y(b), np.array(
            [0.15 * math.cos(3.0 * t), -0.1 * math.sin(2.0 * t), 0.0]
        )

    def p_true(t: float) -> np.ndarray:
        v = np.array([0.1 * math.sin(2.5 * t), 0.08 * math.cos(2.5 * t), -1.0])
        return v / np.linalg.norm(v)

    def one_run(compensate: bool) -> tuple[float, float]:
        ekf = PayloadEKF(params, latency_compensation=compensate)
        R0, W0 = attitude(0.0)
        ekf.predict(0.0, params.hover_thrust, R0, W0)
        ekf.initialize(0.0, p_true(0.0), np.zeros(3), np.diag([1e-3] * 3 + [1e-1] * 3))
        t_pred = t_upd = 0.0
        n_upd = 0
        lag = round(latency * control_hz) if compensate else 0
        for k in range(1, n_samples + 1):
            t = k * h
            R, W = attitude(t)
            t0 = time.perf_counter()
            ekf.predict(t, params.hover_thrust, R, W)
            t_pred += time.perf_counter() - t0
            if k % frame_every == 0 and k > lag:
                t_e = (k - lag) * h
                R_e, _ = attitude(t_e)
                z = l * (R_e.T @ p_true(t_e))
                t0 = time.perf_counter()
                ekf.update(t_e, z, S)
                t_upd += time.perf_counter() - t0
                n_upd += 1
        return 1e6 * t_pred / n_samples, 1e6 * t_upd / max(n_upd, 1)

    pred, upd_replay, upd_now = [], [], []
    for _ in range(repeats):
        p_us, u_us = one_run(True)
        pred.append(p_us)
        upd_replay.append(u_us)
        upd_now.append(one_run(False)[1])
    return {
        "control_hz": float(control_hz),
        "camera_hz": float(DEFAULT_CALIBRATION.rate_hz),
        "latency_s": float(latency),
        "predict_us": _stats(pred),
        "update_replay_us": _stats(upd_replay),
        "update_current_us": _stats(upd_now),
    }


# ------------------------------------------------------------------------------------- (g)
_FIRST_USE = """
import time
t0, c0 = time.perf_counter(), time.process_time()
import importlib, json, sys
import gymnasium as gym
import numpy as np
import slungenv
from slungenv.envs import ENV_IDS
env_id, obs_mode, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
importlib.import_module(ENV_IDS[env_id].split(":")[0])
t1, c1 = time.perf_counter(), time.process_time()
env = gym.make(env_id, obs_mode=obs_mode, action_mode="motors")
sc = env.unwrapped.action_scaling
a = sc.from_thrusts(np.full(4, sc.params.hover_thrust / 4)).astype(np.float32)
env.reset(seed=0)
for _ in range(steps):
    _, _, term, trunc, _ = env.step(a)
    if term or trunc:
        env.reset()
t2, c2 = time.perf_counter(), time.process_time()
env.reset(seed=0)  # the same reset and steps again: everything compiled and loaded now
for _ in range(steps):
    _, _, term, trunc, _ = env.step(a)
    if term or trunc:
        env.reset()
t3, c3 = time.perf_counter(), time.process_time()
env.close()
print(json.dumps({"import_s": t1 - t0, "first_use_s": t2 - t1, "first_use_cpu_s": c2 - c1,
                  "total_s": t2 - t0, "again_s": t3 - t2, "again_cpu_s": c3 - c2}))
"""
"""The compile section's child: (i) imports, (ii) first use (make, reset, ``steps`` steps),
(iii) the same reset and steps again (the steady cost the first use is compared with)."""


def first_use_in_subprocess(
    obs_mode: str,
    cache_dir: str | os.PathLike[str],
    steps: int = COMPILE_STEPS,
    env_id: str = BENCH_ENV_ID,
    timeout: float = 600.0,
) -> dict[str, float]:
    """Import slungenv and fly ``steps`` steps of ``env_id`` in a fresh interpreter whose
    ``NUMBA_CACHE_DIR`` is ``cache_dir`` [s]: ``import_s``, ``first_use_s`` (and its
    ``first_use_cpu_s``), ``total_s`` (the two) and ``process_s`` (the whole child, interpreter
    start-up included, timed here)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=os.fspath(cache_dir))
    cmd = [sys.executable, "-c", _FIRST_USE, env_id, obs_mode, str(int(steps))]
    t0 = time.perf_counter()
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, check=False, env=env
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"first-use run ({obs_mode}) failed: {proc.stderr.strip()[-2000:]}")
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    row["process_s"] = wall
    return {k: float(v) for k, v in row.items()}


def _cache_files(root: Path) -> dict[str, float]:
    """Every file under ``root`` (relative path -> mtime)."""
    return {str(f.relative_to(root)): f.stat().st_mtime for f in root.rglob("*") if f.is_file()}


def compile_costs(repeats: int, steps: int = COMPILE_STEPS) -> dict[str, Any]:
    """The numba kernels' first-use cost, cold and warm, over the same steps run again (module
    docstring, (g)); each repeat in a new empty cache folder.

    ``cache_files`` and ``cache_indexes`` (``.nbi``, one per compiled function) count what the
    cold run left in its ``NUMBA_CACHE_DIR`` (the fewest over repeats); ``warm_wrote_cache`` is
    whether a warm run added or rewrote any cache file (False: it only loaded).
    """
    import numba

    keys = ("import_s", "first_use_s", "first_use_cpu_s", "total_s", "process_s", "again_s")
    runs: dict[str, list[dict[str, float]]] = {"cold": [], "warm": []}
    n_files, n_index, warm_wrote = [], [], False
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="slungenv-numba-") as tmp:
            cache = Path(tmp, "cache")
            cache.mkdir()
            runs["cold"].append(first_use_in_subprocess("ekf", cache, steps))
            after_cold = _cache_files(cache)
            n_files.append(len(after_cold))
            n_index.append(sum(1 for f in after_cold if f.endswith(".nbi")))
            runs["warm"].append(first_use_in_subprocess("ekf", cache, steps))
            warm_wrote |= _cache_files(cache) != after_cold
    out: dict[str, Any] = {
        "env_id": BENCH_ENV_ID,
        "obs_mode": "ekf",
        "steps": int(steps),
        "numba": numba.__version__,
        "cache_files": min(n_files),
        "cache_indexes": min(n_index),
        "warm_wrote_cache": bool(warm_wrote),
        "target": dict(COMPILE_TARGET),
    }
    for name, rows in runs.items():
        out[name] = {k: _stats([r[k] for r in rows]) for k in keys}
    for name in ("cold", "warm"):
        rows = runs[name]
        for k, src, again in (
            ("compile_s", "first_use_s", "again_s"),
            ("compile_cpu_s", "first_use_cpu_s", "again_cpu_s"),
        ):
            out[name][k] = _stats([r[src] - r[again] for r in rows])
    return out


# ------------------------------------------------------------------------------------- driver
def run_bench(quick: bool = False, repeats: int | None = None) -> dict[str, Any]:
    """Run every section and return the JSON-ready result (see the module docstring)."""
    reps = (2 if quick else 3) if repeats is None else int(repeats)
    if reps < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    from slungenv.sim import Simulator

    result: dict[str, Any] = {
        "meta": {
            "quick": bool(quick),
            "repeats": reps,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "mujoco": mujoco.__version__,
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "loadavg_before": _loadavg(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "provenance": provenance(),
        }
    }
    sim = Simulator()
    substeps = 10
    n_ctrl = 200 if quick else 3000
    result["physics"] = physics_limit(sim.model, substeps, n_ctrl, reps)
    result["physics"]["batch"] = physics_limit_batch(
        sim.model, substeps, 64, 4 if quick else 50, reps, nthread=os.cpu_count() or 1
    )
    from slungenv.envs.actions import ACTION_MODES
    from slungenv.envs.base import OBS_MODES

    result["single_env"] = single_env_rates(
        OBS_MODES,
        ACTION_MODES,
        steps=60 if quick else 1000,
        repeats=1 if quick else reps,
        image_steps=10 if quick else 100,
    )
    result["vector_env"] = vector_env_rates(
        VECTOR_SIZES, env_steps=64 if quick else 4096, repeats=1 if quick else reps
    )
    ncpu = os.cpu_count() or 1
    result["vector_env_workers"] = vector_env_rates(
        (VECTOR_SIZES[-1],),
        env_steps=64 if quick else 4096,
        repeats=1 if quick else reps,
        workers=max(2, ncpu),
    )
    for key, source, controller, plant in EXPERT_RUNS:
        try:
            result[key] = expert_rtf(
                quick, 1 if quick else reps, state_source=source, controller=controller,
                plant=plant,
            )  # fmt: skip
        except Exception as exc:
            result[key] = {"error": f"{type(exc).__name__}: {exc}"}
    result["planner"] = planner_times(quick, reps)
    from slungenv.sensors.imu import ImuNoise

    result["ekf"] = ekf_costs(quick, reps)
    # The flight loop's estimator predicts at every IMU sample (slungenv.estimation.loop).
    result["ekf"]["at_imu_rate"] = ekf_costs(quick, reps, control_hz=ImuNoise().rate_hz)
    try:
        result["compile"] = compile_costs(1 if quick else reps)
    except Exception as exc:
        result["compile"] = {"error": f"{type(exc).__name__}: {exc}"}
    _add_ratios(result)
    result["targets"] = _targets(result)
    result["meta"]["loadavg_after"] = _loadavg()
    return result


def _add_ratios(result: dict[str, Any]) -> None:
    """``ratio_to_physics`` of every env figure: its control steps/s over the physics limit's
    (wall clock), and ``ratio_to_physics_cpu`` on CPU time (both from this run)."""
    ph = result["physics"]
    limit = ph["control_steps_per_s"]["median"]
    limit_cpu = ph["control_steps_per_cpu_s"]["median"]
    for row in result["single_env"].values():
        if "steps_per_s" in row:
            row["ratio_to_physics"] = row["steps_per_s"]["median"] / limit
            row["ratio_to_physics_cpu"] = row["steps_per_cpu_s"]["median"] / limit_cpu
    for row in [*result["vector_env"].values(), *result["vector_env_workers"].values()]:
        if "env_steps_per_s" not in row:
            continue
        row["ratio_to_physics"] = row["env_steps_per_s"]["median"] / limit
        batch = ph["batch"]["control_steps_per_s"]["median"]
        row["ratio_to_batch_physics"] = row["env_steps_per_s"]["median"] / batch
        cpu = row.get("env_steps_per_cpu_s")
        row["ratio_to_physics_cpu"] = None if cpu is None else cpu["median"] / limit_cpu
        # The batch limit is multi-threaded: its CPU time is no reference; the wall one is.
        row["ratio_to_batch_physics_cpu"] = None if cpu is None else cpu["median"] / batch
    for key, *_ in EXPERT_RUNS:
        ex = result.get(key, {})
        if "real_time_factor" in ex:
            # The physics limit as a real-time factor: control steps/s times the control period.
            ex["physics_real_time_factor"] = limit / ex["control_hz"]
            ex["ratio_to_physics"] = (
                ex["real_time_factor"]["median"] / ex["physics_real_time_factor"]
            )
            ex["ratio_to_physics_cpu"] = ex["real_time_factor_cpu"]["median"] / (
                limit_cpu / ex["control_hz"]
            )


TARGETS = (
    (
        "single env, ekf/motors [ratio to physics]",
        ("single_env", "ekf/motors", "ratio_to_physics"),
        0.25,
    ),
    (
        "single env, state/motors [ratio to physics]",
        ("single_env", "state/motors", "ratio_to_physics"),
        0.5,
    ),
    (
        "single env, ekf/residual [ratio to physics]",
        ("single_env", "ekf/residual", "ratio_to_physics"),
        0.2,
    ),
    (
        "vector env, N=256, ekf/motors [ratio to the batch physics limit]",
        ("vector_env", "256", "ratio_to_batch_physics"),
        0.33,
    ),
    ("expert closed loop on the EKF [x real time]", ("expert", "real_time_factor"), 50.0),
    ("expert closed loop on truth [x real time]", ("expert_truth", "real_time_factor"), 100.0),
    ("single env, image/motors [steps/s]", ("single_env", "image/motors", "steps_per_s"), 150.0),
    (
        "compile, cold numba cache [s]",
        ("compile", "cold", "compile_s"),
        COMPILE_TARGET["cold_max_s"],
        "<=",
    ),
    (
        "compile, warm numba cache [s]",
        ("compile", "warm", "compile_s"),
        COMPILE_TARGET["warm_max_s"],
        "<=",
    ),
)
"""Issue 15's targets: (label, path into the result to a wall-clock figure (a median, or a ratio
to the physics limit of the same run), threshold[, ``"<="`` where lower is better; ``">="`` when
left out]). ``measured_cpu`` is the same figure on CPU time."""

_CPU_KEY = {
    "steps_per_s": "steps_per_cpu_s",
    "env_steps_per_s": "env_steps_per_cpu_s",
    "real_time_factor": "real_time_factor_cpu",
    "compile_s": "compile_cpu_s",
    "ratio_to_physics": "ratio_to_physics_cpu",
    "ratio_to_batch_physics": "ratio_to_batch_physics_cpu",
}


def _median_at(result: dict[str, Any], path: tuple[str, ...]) -> float | None:
    node: Any = result
    for key in path:
        node = node.get(key) if isinstance(node, dict) else None
    if isinstance(node, (int, float)) and not isinstance(node, bool):
        return float(node)  # a ratio
    return node.get("median") if isinstance(node, dict) else None


def _targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for label, path, threshold, *rest in TARGETS:
        op = rest[0] if rest else ">="
        med = _median_at(result, path)
        rows.append(
            {
                "target": label,
                "op": op,
                "threshold": threshold,
                "measured": med,
                "measured_cpu": _median_at(result, (*path[:-1], _CPU_KEY[path[-1]])),
                "met": None if med is None else _meets(med, op, threshold),
            }
        )
    return rows


def _meets(value: float, op: str, threshold: float) -> bool:
    """``value op threshold`` for ``op`` ``">="`` (higher is better) or ``"<="`` (lower)."""
    if op == ">=":
        return bool(value >= threshold)
    if op == "<=":
        return bool(value <= threshold)
    raise ValueError(f"unknown target comparison {op!r}")


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of the headline figures (medians, with min-max)."""

    def rng(s: dict[str, float], fmt: str = "{:,.0f}") -> str:
        return f"{fmt.format(s['median'])}  ({fmt.format(s['min'])} - {fmt.format(s['max'])})"

    lines = []
    m = result["meta"]
    lines.append(
        f"slungenv bench{' --quick' if m['quick'] else ''}: MuJoCo {m['mujoco']}, numpy "
        f"{m['numpy']}, {m['cpu_count']} CPUs, load {m['loadavg_before']} -> {m['loadavg_after']}"
    )
    ph = result["physics"]
    lines.append(
        f"\n(a) physics only, {ph['integrator']} dt={ph['timestep_s'] * 1e3:g} ms, "
        f"{ph['substeps']} substeps/control step"
    )
    lines.append(f"    mj_step/s              {rng(ph['mj_steps_per_s'])}")
    lines.append(
        f"    control steps/s        {rng(ph['control_steps_per_s'])}   per CPU s "
        f"{ph['control_steps_per_cpu_s']['median']:,.0f}"
    )
    b = ph["batch"]
    lines.append(
        f"    batch {b['nsim']} worlds x {b['nthread']} threads: control steps/s "
        f"{rng(b['control_steps_per_s'])}"
    )
    head = "wall: median (min - max)          / physics   per CPU s  / physics"
    lines.append(f"\n(b) single env (Hover-v0, 100 Hz) steps/s, {head}")
    for k, r in result["single_env"].items():
        if "error" in r:
            lines.append(f"    {k:<20} unavailable: {r['error']}")
        else:
            lines.append(
                f"    {k:<20} {rng(r['steps_per_s']):<32} {r['ratio_to_physics']:6.3f}"
                f"   {r['steps_per_cpu_s']['median']:>9,.0f}  {r['ratio_to_physics_cpu']:6.3f}"
            )
    lines.append(f"\n(c) vector env (ekf/motors) env-steps/s, {head}")
    for k, r in [
        *result["vector_env"].items(),
        *(
            (f"{k} x{r.get('workers', '?')} proc", r)
            for k, r in result["vector_env_workers"].items()
        ),
    ]:
        label = f"N={k}"
        if "error" in r:
            lines.append(f"    {label:<20} unavailable: {r['error']}")
            continue
        cpu = r["env_steps_per_cpu_s"]
        tail = (
            f"   {cpu['median']:>9,.0f}  {r['ratio_to_physics_cpu']:6.3f}"
            if cpu
            else "   (CPU time is in the workers)"
        )
        lines.append(
            f"    {label:<20} {rng(r['env_steps_per_s']):<32} {r['ratio_to_physics']:6.3f}{tail}"
        )
    for key, *_ in EXPERT_RUNS:
        ex = result.get(key)
        if ex is None:
            continue
        if "error" in ex:
            lines.append(f"\n(d) {key} closed loop: unavailable: {ex['error']}")
            continue
        ctrl = ex.get("controller", "payload")  # (files from before the adaptive row)
        who = "expert" if ctrl == "payload" else f"{ctrl} expert"
        pf = ex.get("plant_factors")
        off = "" if not pf else f", payload mass x{pf['m_L']:g}, cable x{pf['l']:g}"
        lines.append(
            f"\n(d) {who} closed loop ({ex['task']}, {ex['state_source']}, "
            f"{ex['control_hz']:g} Hz{off}): {rng(ex['real_time_factor'], '{:,.1f}')} x real "
            f"time (per CPU s {ex['real_time_factor_cpu']['median']:,.1f} x); physics "
            f"limit {ex['physics_real_time_factor']:.0f} x, ratio "
            f"{ex['ratio_to_physics']:.3f} (CPU {ex['ratio_to_physics_cpu']:.3f})"
        )
    lines.append("\n(e) planner [ms]          osqp    refine  qp_total  plan(aggressive)")
    for k, r in result["planner"]["segments"].items():
        lines.append(
            f"    {k:>2} segments           {r['osqp_ms']:6.2f}  {r['refine_ms']:6.2f}  "
            f"{r['qp_total_ms']:8.2f}  {r['plan_aggressive_ms']:8.1f}"
        )
    big = result["planner"]["large"]
    rss = "-" if big["peak_rss_mb"] is None else f"{big['peak_rss_mb']:,.0f}"
    tgt = big["target"]
    verdict = {None: "n/a", True: "met", False: "NOT met"}[big["target_met"]]
    lines.append(
        f"    {big['waypoints']} waypoints: plan {rng(big['plan_s'], '{:,.2f}')} s (CPU "
        f"{big['plan_cpu_s']['median']:,.2f} s; QP {big['qp_s']:.2f}, time scale "
        f"{big['time_scale_s']:.2f}), peak RSS {rss} MB; target {tgt['waypoints']} waypoints "
        f"< {tgt['max_s']:g} s, < {tgt['max_peak_rss_mb']:g} MB: {verdict}"
    )
    e = result["ekf"]
    lines.append(
        f"\n(f) EKF [us/call] at {e['control_hz']:g} Hz, camera {e['camera_hz']:g} Hz, "
        f"latency {e['latency_s'] * 1e3:g} ms"
    )
    lines.append(f"    predict                {rng(e['predict_us'], '{:,.1f}')}")
    lines.append(f"    update (replay)        {rng(e['update_replay_us'], '{:,.1f}')}")
    lines.append(f"    update (no latency)    {rng(e['update_current_us'], '{:,.1f}')}")
    ei = e["at_imu_rate"]
    lines.append(
        f"    at the IMU rate ({ei['control_hz']:g} Hz): predict "
        f"{ei['predict_us']['median']:,.1f}, update (replay) "
        f"{ei['update_replay_us']['median']:,.1f}, (no latency) "
        f"{ei['update_current_us']['median']:,.1f}"
    )
    c = result["compile"]
    if "error" in c:
        lines.append(f"\n(g) compile (numba first use): unavailable: {c['error']}")
    else:
        lines.append(
            f"\n(g) compile [s], fresh process: import slungenv, {c['env_id']} make + reset + "
            f"{c['steps']} steps; numba {c['numba']}"
        )
        lines.append("                           import   first use   total    compile (CPU)")
        for name, label in (
            ("cold", f"{c['obs_mode']}, cold cache"),
            ("warm", f"{c['obs_mode']}, warm cache"),
        ):
            r = c[name]
            tail = (
                f"   {r['compile_s']['median']:7.2f} ({r['compile_cpu_s']['median']:.2f})"
                if "compile_s" in r
                else ""
            )
            lines.append(
                f"    {label:<22} {r['import_s']['median']:6.2f}   {r['first_use_s']['median']:9.2f}"
                f"   {r['total_s']['median']:5.2f}{tail}"
            )
        lines.append(
            f"    cold run cached {c['cache_indexes']} functions ({c['cache_files']} files); warm "
            f"run {'rewrote the cache' if c['warm_wrote_cache'] else 'only loaded it'}"
        )
    lines.append("\ntargets (medians; wall clock, CPU time in brackets)")
    for t in result["targets"]:
        verdict = "n/a" if t["met"] is None else ("met" if t["met"] else "NOT met")
        fmt = "{:,.2f}" if t["op"] == "<=" else ("{:.3f}" if t["threshold"] < 1 else "{:,.1f}")
        val = "-" if t["measured"] is None else fmt.format(t["measured"])
        cpu = "-" if t["measured_cpu"] is None else fmt.format(t["measured_cpu"])
        lines.append(
            f"    {t['target']:<64} {t['op']} {t['threshold']:>6,g}: {val:>8} ({cpu})  {verdict}"
        )
    return "\n".join(lines)


def check_out_file(path: str) -> Path:
    """``--out`` FILE.json, checked before the benchmark runs: not a folder, in a folder that
    exists or can be made and is writable (ValueError naming it otherwise)."""
    out = Path(path)
    if out.is_dir():
        raise ValueError(f"--out {str(out)!r} is an existing folder; give a file path")
    check_out_dir(out.parent, "--out")
    return out


def _cmd_bench(args: argparse.Namespace) -> int:
    out = check_out_file(args.out) if args.out else None  # fail in a second, not after minutes
    result = run_bench(quick=args.quick, repeats=args.repeats)
    print(format_table(result))
    if out is not None:

        def write(fh: Any) -> None:
            json.dump(result, fh, indent=2, sort_keys=False)
            fh.write("\n")

        atomic_write(out, write)
        print(f"\nwrote {out}", file=sys.stderr)
    return 0


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench`` with the package CLI (:mod:`slungenv.cli`)."""
    p = subparsers.add_parser("bench", help="throughput benchmark against the physics limit")
    p.add_argument("--out", metavar="FILE.json", help="also write the full result as JSON")
    p.add_argument("--quick", action="store_true", help="few steps and repeats (rough numbers)")
    p.add_argument(
        "--repeats", type=int, default=None, help="repeats per figure (default 3, quick 2)"
    )
    p.set_defaults(func=_cmd_bench)


__all__ = [
    "BENCH_ENV_ID",
    "COMPILE_STEPS",
    "COMPILE_TARGET",
    "PLANNER_LARGE",
    "PLANNER_LARGE_TARGET",
    "PLANNER_SEGMENTS",
    "TARGETS",
    "VECTOR_SIZES",
    "add_cli",
    "check_out_file",
    "compile_costs",
    "ekf_costs",
    "expert_rtf",
    "first_use_in_subprocess",
    "format_table",
    "physics_limit",
    "physics_limit_batch",
    "planner_times",
    "run_bench",
    "single_env_rates",
    "vector_env_rates",
]
