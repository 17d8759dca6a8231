"""Policy evaluation on seeded episodes: ``python -m slungenv evaluate``.

Every policy runs on the same episodes: episode ``i`` is ``env.reset(seed=seed + i)``, so the
start state, the plan, the sensor noise stream and (with randomisation) the drawn vehicle are
the same for every policy; differences in the metrics come from the policies alone.

Policies (``--policy``, repeatable; ``LABEL=SPEC`` names a column):

* ``expert``: the payload-aware geometric cascade (:class:`baselines.policies.ExpertPolicy`);
* ``quad``: the payload-unaware SE(3) baseline (:class:`baselines.policies.QuadBaselinePolicy`);
* ``PATH.zip`` or a run directory: a trained SB3 model (:class:`baselines.sb3.SB3Policy`).
  Its training ``env_kwargs`` (observation and action mode, ...) are used, with the command
  line's ``--env-kwargs`` on top.

``--mismatch`` is the model-error test of the residual baseline: each episode draws the payload
mass within +-50 % and the cable length within +-20 % of nominal (everything else nominal),
while the expert, the estimator and the action scaling keep the nominal parameters.

Outputs in ``--out``: ``results.json`` (configuration, per-episode metrics, summary),
``results.csv`` (one row per policy and episode), ``comparison.png`` (means with 95 %
confidence intervals) and, with ``--videos K``, ``<label>_ep<i>.mp4`` of the first K episodes.

Confidence intervals: Student-t interval of the mean for continuous metrics, Wilson score
interval for rates (success, crash), both at 95 %.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

MISMATCH_RANGES = {"payload_mass": (0.5, 1.5), "cable_length": (0.8, 1.2)}
"""Factor ranges of the mismatch evaluation (all other randomisation disabled)."""

RATE_METRICS = ("success", "crashed")
"""Boolean metrics, summarised as rates with Wilson intervals."""

VALUE_METRICS = (
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "final_err_m",
    "return",
    "length",
)
"""Continuous metrics, summarised as means with t intervals."""

PLOT_METRICS = ("success", "crashed", "payload_rmse_m", "max_swing_deg")
"""Panels of ``comparison.png``."""

CONFIDENCE = 0.95


# ---------------------------------------------------------------------------- statistics
def mean_ci(values: Sequence[float], confidence: float = CONFIDENCE) -> dict[str, float | int]:
    """Mean and Student-t confidence interval of the mean (NaN bounds for n < 2).

    Non-finite values are an error: a metric that is missing for an episode must be left out
    by the caller, not averaged in.
    """
    from scipy import stats

    x = np.asarray(list(values), dtype=float)
    if x.size and not np.all(np.isfinite(x)):
        raise ValueError(f"mean_ci got non-finite values: {x[~np.isfinite(x)][:5].tolist()}")
    n = int(x.size)
    if n == 0:
        return {"mean": math.nan, "ci_low": math.nan, "ci_high": math.nan, "n": 0}
    m = float(x.mean())
    if n < 2:
        return {"mean": m, "ci_low": math.nan, "ci_high": math.nan, "n": n}
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return {"mean": m, "ci_low": m - half, "ci_high": m + half, "n": n}


def wilson_ci(successes: int, n: int, confidence: float = CONFIDENCE) -> dict[str, float | int]:
    """Rate and Wilson score interval (stays inside [0, 1], sensible at 0 % and 100 %)."""
    from scipy import stats

    if n == 0:
        return {"mean": math.nan, "ci_low": math.nan, "ci_high": math.nan, "n": 0}
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes}")
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return {
        "mean": p,
        "ci_low": max(0.0, centre - half),
        "ci_high": min(1.0, centre + half),
        "n": n,
    }


def summarize(episodes: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float | int]]:
    """Per-metric mean and 95 % interval over episodes (metrics that are None are skipped)."""
    out: dict[str, dict[str, float | int]] = {}
    for k in RATE_METRICS:
        vals = [bool(e[k]) for e in episodes if e.get(k) is not None]
        out[k] = wilson_ci(sum(vals), len(vals))
    for k in VALUE_METRICS:
        out[k] = mean_ci([float(e[k]) for e in episodes if e.get(k) is not None])
    return out


# ---------------------------------------------------------------------------- envs
POLICY_ENV_KEYS = (
    "obs_mode",
    "action_mode",
    "control_freq",
    "ref_samples",
    "ref_spacing",
    "residual_scale",
    "image_size",
)
"""Env arguments that define a trained policy's interface; evaluation takes these from the
checkpoint's training config (the task conditions come from the command line)."""


def randomization_ranges(ranges: Mapping[str, Sequence[float]]) -> Any:
    """:class:`~slungenv.envs.randomization.RandomizationRanges` with only ``ranges`` active.

    Every quantity not named keeps the factor range (1, 1), i.e. stays nominal.
    """
    from dataclasses import fields

    from slungenv.envs.randomization import RandomizationRanges

    valid = [f.name for f in fields(RandomizationRanges)]
    unknown = sorted(set(ranges) - set(valid))
    if unknown:
        raise ValueError(f"unknown randomization quantities {unknown}; valid: {valid}")
    kw: dict[str, tuple[float, float]] = {name: (1.0, 1.0) for name in valid}
    for name, r in ranges.items():
        try:
            lo, hi = (float(v) for v in r)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"randomization range {name} must be [low, high], got {r!r}") from exc
        kw[name] = (lo, hi)
    return RandomizationRanges(**kw)


def make_env(env_id: str, **env_kwargs: Any) -> Any:
    """``gym.make`` with slungenv's ids registered, plus one extra argument:

    ``randomization={quantity: [low, high], ...}`` randomises only the named quantities
    (:func:`randomization_ranges`; e.g. :data:`MISMATCH_RANGES`) at every reset, instead of
    the full default set that ``randomize=True`` draws.
    """
    import gymnasium as gym

    if env_id.startswith("slungenv/"):
        from slungenv.envs import register_envs

        register_envs()
    ranges = env_kwargs.pop("randomization", None)
    if ranges is not None:
        if env_kwargs.get("randomize") is False:
            raise ValueError("randomization=... contradicts randomize=False")
        env_kwargs["randomize"] = True
    env = gym.make(env_id, **env_kwargs)
    if ranges is not None:
        env.unwrapped.randomization_ranges = randomization_ranges(ranges)
    if env_kwargs.get("randomize"):
        _start_on_drawn_cable(env.unwrapped)
    return env


def _start_on_drawn_cable(u: Any) -> None:
    """Put the quadrotor of the task's start state at the *drawn* cable length.

    The task (start state included) is built for the nominal vehicle; with a randomised cable
    length its quadrotor would sit ``l_nominal`` from the payload, which the simulator rejects
    for a shorter cable (and starts slack for a longer one). The payload keeps its start; the
    quadrotor moves along the cable. A no-op when the start already fits the drawn length.
    """
    from dataclasses import replace

    from slungenv.state import SlungState

    build = u._world

    def world(task: Any, params: Any) -> Any:
        sim = build(task, params)
        s = task.start
        if (
            s.x_Q is not None
            and abs(float(np.linalg.norm(s.x_L - s.x_Q)) - params.cable_length) > 1e-9
        ):
            fixed = SlungState.from_payload(params, s.x_L, s.v_L, s.p, s.p_dot, s.R, s.Omega, s.t)
            fixed.motor_thrusts = s.motor_thrusts
            u.task = replace(task, start=fixed)
        return sim

    u._world = world


# ---------------------------------------------------------------------------- policies
@dataclass
class LoadedPolicy:
    """A policy spec resolved: the env arguments it needs and a factory bound to an env."""

    label: str
    spec: str
    kind: str  # "expert", "expert-oracle", "quad" or "sb3"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    sb3: Any = None

    def bind(self, env: Any) -> Any:
        """A policy object for ``env`` (controllers hold per-env state: one per env)."""
        if self.kind == "sb3":
            return self.sb3
        from baselines.policies import ExpertPolicy, OracleExpertPolicy, QuadBaselinePolicy

        cls = {"expert": ExpertPolicy, "expert-oracle": OracleExpertPolicy}.get(
            self.kind, QuadBaselinePolicy
        )
        return cls(env)


def load_policy(
    spec: str, label: str | None = None, env_kwargs: Mapping[str, Any] | None = None
) -> LoadedPolicy:
    """``expert``, ``expert-oracle`` (the expert told each episode's true vehicle:
    :class:`baselines.policies.OracleExpertPolicy`), ``quad`` or the path of an SB3 checkpoint
    (zip or run directory).

    ``env_kwargs`` are this policy's own env arguments (over the common ones); a checkpoint's
    interface keys (:data:`POLICY_ENV_KEYS`) from its training config come on top of both.
    """
    extra = dict(env_kwargs or {})
    if not isinstance(spec, str) or not spec:
        raise ValueError(
            f"policy must be 'expert', 'expert-oracle', 'quad' or a checkpoint path, got {spec!r}"
        )
    if spec in ("expert", "expert-oracle", "quad"):
        return LoadedPolicy(label or spec, spec, spec, extra)
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(
            f"policy {spec!r} is neither 'expert', 'expert-oracle', 'quad' nor an existing "
            "checkpoint path"
        )
    from baselines.sb3 import SB3Policy

    pol = SB3Policy.load(path)
    env_kw = {**extra, **{k: v for k, v in pol.env_kwargs.items() if k in POLICY_ENV_KEYS}}
    return LoadedPolicy(label or _default_label(path), spec, "sb3", env_kw, pol)


def _default_label(path: Path) -> str:
    """Run directory name for ``.../<run>/model.zip`` or ``.../<run>``; else the file stem."""
    if path.is_dir():
        return path.resolve().name
    if path.stem in ("model", "best_model"):
        return path.resolve().parent.name + ("" if path.stem == "model" else "/best")
    return path.stem


def parse_policy_args(items: Sequence[str]) -> list[tuple[str | None, str]]:
    """``["expert", "SAC=runs/sac/model.zip"]`` -> ``[(None, "expert"), ("SAC", "runs/...")]``."""
    out: list[tuple[str | None, str]] = []
    for item in items:
        label, sep, spec = item.partition("=")
        if sep and label and not Path(item).exists():
            out.append((label.strip(), spec.strip()))
        else:
            out.append((None, item))
    return out


# ---------------------------------------------------------------------------- rollouts
EPISODE_KEYS = (
    "success",
    "crashed",
    "crash_reason",
    "payload_rmse_m",
    "payload_max_err_m",
    "max_swing_deg",
    "final_err_m",
    "completion_time_s",
    "slack_fraction",
    "max_tilt_deg",
    "saturation_fraction",
)
"""Flight metrics (``info["metrics"]``) kept per episode."""


def run_episodes(
    policy: LoadedPolicy,
    env_id: str,
    env_kwargs: Mapping[str, Any],
    episodes: int,
    seed: int,
    videos: int = 0,
    video_dir: Path | None = None,
    video_fps: float = 25.0,
    progress: Any = None,
) -> list[dict[str, Any]]:
    """Roll ``policy`` out on episodes ``seed + 0 .. seed + episodes - 1`` (deterministic
    actions); one dict of metrics per episode. The first ``videos`` episodes are rendered
    (tracking camera) to ``video_dir/<label>_ep<i>.mp4``."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    kw = {**dict(env_kwargs), **policy.env_kwargs}
    rows: list[dict[str, Any]] = []
    env = make_env(env_id, **kw)
    venv = make_env(env_id, **kw, render_mode="rgb_array") if videos > 0 else None
    try:
        for i in range(episodes):
            e = venv if i < videos else env
            rows.append(_episode(policy, e, seed + i, i, videos > i, video_dir, video_fps))
            if progress is not None:
                progress()
    finally:
        env.close()
        if venv is not None:
            venv.close()
    return rows


def _episode(
    policy: LoadedPolicy,
    env: Any,
    seed: int,
    index: int,
    record: bool,
    video_dir: Path | None,
    video_fps: float,
) -> dict[str, Any]:
    pol = policy.bind(env)
    obs, info = env.reset(seed=seed)
    u = env.unwrapped
    factors = dict(info.get("randomization") or {})
    every = max(1, int(round(u.control_freq / video_fps))) if record else 0
    frames = [env.render()] if record else []
    ret, n, state, start = 0.0, 0, None, True
    while True:
        action, state = pol.predict(
            obs, state=state, episode_start=np.array([start]), deterministic=True
        )
        start = False
        obs, r, term, trunc, info = env.step(action)
        ret += float(r)
        n += 1
        if record and n % every == 0:
            frames.append(env.render())
        if term or trunc:
            break
    if record:
        from slungenv.flight import write_video

        assert video_dir is not None
        video_dir.mkdir(parents=True, exist_ok=True)
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in policy.label)
        write_video(frames, video_dir / f"{safe}_ep{index}.mp4", u.control_freq / every)
    m = info.get("metrics")
    if m is None:
        raise RuntimeError(
            f"{u.env_id or type(u).__name__} gave no info['metrics'] on the last step"
        )
    row: dict[str, Any] = {
        "policy": policy.label,
        "episode": index,
        "seed": seed,
        "task_seed": info.get("task_seed"),
        "return": ret,
        "length": n,
    }
    row.update({k: m.get(k) for k in EPISODE_KEYS})
    if factors:
        row["payload_mass_factor"] = factors.get("payload_mass")
        row["cable_length_factor"] = factors.get("cable_length")
    return row


# ---------------------------------------------------------------------------- evaluate + files
def evaluate(
    policies: Sequence[tuple[str | None, str] | tuple[str | None, str, Mapping]],
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    episodes: int = 50,
    seed: int = 0,
    mismatch: bool = False,
    out: str | Path | None = None,
    videos: int = 0,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Evaluate every policy on the same seeded episodes; write the files if ``out`` is given.

    Args:
        policies: ``(label or None, spec)`` pairs (spec: ``expert``, ``quad``, a checkpoint),
            or triples with the policy's own env arguments last.
        env_id: Gymnasium id.
        env_kwargs: env arguments for every policy (a checkpoint's interface keys override).
        episodes, seed: episodes ``seed .. seed + episodes - 1``.
        mismatch: randomise payload mass and cable length (:data:`MISMATCH_RANGES`).
        out: directory for results.json, results.csv, comparison.png and videos.
        videos: render the first ``videos`` episodes of every policy.
        progress: progress bar (default: when stderr is a terminal).

    Returns the results document (what results.json holds).
    """
    if not policies:
        raise ValueError("give at least one policy")
    kw = dict(env_kwargs or {})
    if mismatch:
        if "randomization" in kw or kw.get("randomize"):
            raise ValueError(
                "--mismatch sets the randomisation itself; drop randomize/"
                "randomization from the env kwargs"
            )
        kw["randomization"] = {k: list(v) for k, v in MISMATCH_RANGES.items()}
    loaded = [load_policy(p[1], p[0], p[2] if len(p) > 2 else None) for p in policies]
    labels = [p.label for p in loaded]
    if len(set(labels)) != len(labels):
        raise ValueError(f"policy labels must be unique, got {labels}; name them LABEL=SPEC")
    outdir = Path(out) if out is not None else None
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    bar = _bar(len(loaded) * episodes, progress)
    try:
        for p in loaded:
            rows += run_episodes(p, env_id, kw, episodes, seed, videos, outdir, progress=bar)
    finally:
        _close_bar(bar)
    doc = {
        "config": {
            "env_id": env_id,
            "env_kwargs": kw,
            "episodes": episodes,
            "seed": seed,
            "mismatch": mismatch,
            "confidence": CONFIDENCE,
            "policies": {
                p.label: {"spec": p.spec, "kind": p.kind, "env_kwargs": {**kw, **p.env_kwargs}}
                for p in loaded
            },
            "command": " ".join(["python -m slungenv", *sys.argv[1:]])
            if Path(sys.argv[0]).name in ("__main__.py", "slungenv")
            else None,
            "wall_s": round(time.perf_counter() - t0, 2),
        },
        "summary": {
            p.label: summarize([r for r in rows if r["policy"] == p.label]) for p in loaded
        },
        "episodes": rows,
    }
    if outdir is not None:
        write_results(doc, outdir)
        plot_comparison({env_id: doc["summary"]}, outdir / "comparison.png")
    return doc


def _bar(total: int, show: bool | None) -> Any:
    if show is None:
        show = sys.stderr.isatty()
    if not show:
        return None
    from tqdm import tqdm

    t = tqdm(total=total, unit="ep", file=sys.stderr)
    fn = lambda: t.update(1)  # noqa: E731
    fn.close = t.close  # type: ignore[attr-defined]
    return fn


def _close_bar(bar: Any) -> None:
    if bar is not None:
        bar.close()


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def write_results(doc: Mapping[str, Any], out: str | Path) -> dict[str, Path]:
    """``results.json`` (the whole document; NaN -> null) and ``results.csv`` (episodes)."""
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    jpath = outdir / "results.json"
    jpath.write_text(json.dumps(_jsonable(doc), indent=1) + "\n")
    cpath = outdir / "results.csv"
    rows = doc["episodes"]
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with open(cpath, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_cell(r.get(k)) for k in cols})
    return {"json": jpath, "csv": cpath}


def _csv_cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


PLOT_LABELS = {
    "success": "success [%]",
    "crashed": "crashes [%]",
    "payload_rmse_m": "payload RMSE [cm]",
    "max_swing_deg": "max cable angle [deg]",
}


def plot_comparison(
    summaries: Mapping[str, Mapping[str, Mapping[str, Mapping[str, float]]]],
    path: str | Path,
    metrics: Sequence[str] = PLOT_METRICS,
) -> Path:
    """Bar chart: one panel per metric, groups = tasks, bars = policies, whiskers = 95 % CI.

    ``summaries`` maps a task label to ``{policy: summarize(...)}``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(summaries)
    policies = list(dict.fromkeys(p for s in summaries.values() for p in s))
    scale = {"success": 100.0, "crashed": 100.0, "payload_rmse_m": 100.0}
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.4), squeeze=False)
    width = 0.8 / max(1, len(policies))
    for a, metric in enumerate(metrics):
        ax = axes[0, a]
        for j, pol in enumerate(policies):
            xs, ys, lo, hi = [], [], [], []
            for i, task in enumerate(tasks):
                s = summaries[task].get(pol, {}).get(metric)
                if not s or s.get("n", 0) == 0:
                    continue
                k = scale.get(metric, 1.0)
                m = float(s["mean"]) * k
                cl = s.get("ci_low")
                ch = s.get("ci_high")
                xs.append(i + (j - (len(policies) - 1) / 2) * width)
                ys.append(m)
                # max(0, .): rounding can put a zero-width interval a hair past the mean.
                lo.append(
                    max(0.0, m - float(cl) * k) if cl is not None and math.isfinite(cl) else 0.0
                )
                hi.append(
                    max(0.0, float(ch) * k - m) if ch is not None and math.isfinite(ch) else 0.0
                )
            if xs:
                ax.bar(
                    xs,
                    ys,
                    width,
                    yerr=[lo, hi],
                    capsize=2,
                    color=f"C{j}",
                    label=pol if a == 0 else None,
                )
        if metric == "payload_rmse_m":  # failed policies are metres off, the expert mm
            ax.set_yscale("log")
        ax.set_xticks(range(len(tasks)))
        ax.set_xticklabels(
            [t.replace("slungenv/", "").replace(", ", "\n") for t in tasks], fontsize=8
        )
        ax.set_title(PLOT_LABELS.get(metric, metric), fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    fig.legend(
        loc="upper center", ncol=min(len(policies), 6), fontsize=8, bbox_to_anchor=(0.5, 1.02)
    )
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- suites, table
def run_suite(
    suite: str | Path | Mapping[str, Any],
    out: str | Path,
    episodes: int | None = None,
    seed: int | None = None,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Evaluate a results suite (YAML file or mapping) and write the published files.

    The suite names a ``seed``, ``episodes``, common ``env_kwargs``, the table's ``columns``
    (policy labels, in order) and ``tasks``: ``{task label: {env, env_kwargs, mismatch,
    policies: {label: spec}}}``. ``episodes`` / ``seed`` override the suite's. Writes into
    ``out``: ``results.json`` (every task's configuration and summary, and all episodes with a
    ``task`` key), ``results.csv`` (the episodes), ``comparison.png`` and ``table.md``. Relative checkpoint paths are
    resolved against the current directory (run it from the repository root).
    """
    import yaml

    if isinstance(suite, (str, Path)):
        suite_path = Path(suite)
        doc = yaml.safe_load(suite_path.read_text()) or {}
    else:
        suite_path, doc = None, dict(suite)
    if not isinstance(doc.get("tasks"), dict) or not doc["tasks"]:
        raise ValueError("a suite needs a non-empty 'tasks' mapping")
    n = int(episodes if episodes is not None else doc.get("episodes", 50))
    s0 = int(seed if seed is not None else doc.get("seed", 0))
    common = dict(doc.get("env_kwargs") or {})
    results: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for task, t in doc["tasks"].items():
        if not isinstance(t, dict) or "env" not in t or not t.get("policies"):
            raise ValueError(f"suite task {task!r} needs 'env' and 'policies'")
        kw = {**common, **dict(t.get("env_kwargs") or {})}
        pols = [_suite_policy(task, label, spec) for label, spec in t["policies"].items()]
        res = evaluate(
            pols,
            t["env"],
            kw,
            episodes=n,
            seed=s0,
            mismatch=bool(t.get("mismatch", False)),
            out=None,
            progress=progress,
        )
        results[task] = res
        rows += [{"task": task, **r} for r in res["episodes"]]
        print(
            f"{task}: "
            + ", ".join(
                f"{p} {100 * sm['success']['mean']:.0f}% / {100 * sm['payload_rmse_m']['mean']:.1f} cm"
                for p, sm in res["summary"].items()
            ),
            file=sys.stderr,
        )
    columns = list(
        doc.get("columns") or dict.fromkeys(p for r in results.values() for p in r["summary"])
    )
    command = (
        (
            f"python -m slungenv evaluate --suite {suite_path} --out {out}"
            + (f" --episodes {n}" if episodes is not None else "")
            + (f" --seed {s0}" if seed is not None else "")
        )
        if suite_path
        else None
    )
    full = {
        "suite": str(suite_path) if suite_path else None,
        "episodes_per_task": n,
        "seed": s0,
        "command": command,
        "wall_s": round(time.perf_counter() - t0, 1),
        "tasks": results,
    }
    outdir = Path(out)
    # Per-task configuration and summary; the episodes once, at the top, with a task column.
    slim = {task: {k: v for k, v in r.items() if k != "episodes"} for task, r in results.items()}
    write_results({**full, "tasks": slim, "episodes": rows}, outdir)
    plot_comparison({task: r["summary"] for task, r in results.items()}, outdir / "comparison.png")
    (outdir / "table.md").write_text(results_table(results, columns, n, s0, command))
    return full


def _suite_policy(task: str, label: str, spec: Any) -> tuple[str, str, dict[str, Any]]:
    """A suite entry: ``label: spec`` or ``label: {spec: ..., env_kwargs: {...}}``."""
    if isinstance(spec, str):
        return label, spec, {}
    if isinstance(spec, dict) and isinstance(spec.get("spec"), str):
        unknown = sorted(set(spec) - {"spec", "env_kwargs"})
        if unknown:
            raise ValueError(f"suite task {task!r}, policy {label!r}: unknown keys {unknown}")
        return label, spec["spec"], dict(spec.get("env_kwargs") or {})
    raise ValueError(
        f"suite task {task!r}, policy {label!r}: want a spec string or "
        f"{{spec, env_kwargs}}, got {spec!r}"
    )


def _fmt_ci(s: Mapping[str, Any], scale: float, digits: int) -> str:
    m = s.get("mean")
    if m is None or not math.isfinite(float(m)):
        return "-"
    lo, hi = s.get("ci_low"), s.get("ci_high")
    txt = f"{float(m) * scale:.{digits}f}"
    if lo is not None and hi is not None and math.isfinite(float(lo)) and math.isfinite(float(hi)):
        txt += f" [{float(lo) * scale:.{digits}f}, {float(hi) * scale:.{digits}f}]"
    return txt


def results_table(
    results: Mapping[str, Mapping[str, Any]],
    columns: Sequence[str],
    episodes: int,
    seed: int,
    command: str | None = None,
) -> str:
    """Markdown table: one row per task and policy (in ``columns`` order), means with 95 %
    intervals in brackets (Wilson for rates, Student-t for means)."""
    lines = [
        f"Same {episodes} seeded episodes per task for every policy (seeds {seed}-"
        f"{seed + episodes - 1}); mean [95 % CI].",
        "",
        "| task | policy | success % | payload RMSE cm | max cable angle deg | crashes % | return |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, res in results.items():
        summ = res["summary"]
        for pol in columns:
            if pol not in summ:
                continue
            sm = summ[pol]
            lines.append(
                f"| {task} | {pol} | {_fmt_ci(sm['success'], 100, 0)} | "
                f"{_fmt_ci(sm['payload_rmse_m'], 100, 1)} | "
                f"{_fmt_ci(sm['max_swing_deg'], 1, 1)} | {_fmt_ci(sm['crashed'], 100, 0)} | "
                f"{_fmt_ci(sm['return'], 1, 2)} |"
            )
    if command:
        lines += ["", f"Reproduce: `{command}`"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- CLI
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from train.config import parse_overrides

    kw = parse_overrides(args.env_kwargs)
    if args.suite:
        if args.policy or args.env_id:
            raise ValueError(
                "--suite takes its policies and envs from the suite file; drop --policy/--env"
            )
        run_suite(
            args.suite,
            args.out,
            episodes=args.episodes,
            seed=args.seed,
            progress=None if not args.no_progress else False,
        )
        print(Path(args.out) / "table.md")
        return 0
    if not args.policy or not args.env_id:
        raise ValueError("give --policy (one or more) and --env, or --suite FILE")
    doc = evaluate(
        parse_policy_args(args.policy),
        args.env_id,
        kw,
        episodes=args.episodes or 50,
        seed=args.seed or 0,
        mismatch=args.mismatch,
        out=args.out,
        videos=args.videos,
        progress=None if not args.no_progress else False,
    )
    for label, sm in doc["summary"].items():
        print(
            f"{label:>16s}: success {_fmt_ci(sm['success'], 100, 0)} %, payload RMSE "
            f"{_fmt_ci(sm['payload_rmse_m'], 100, 1)} cm, crashes "
            f"{_fmt_ci(sm['crashed'], 100, 0)} %, return {_fmt_ci(sm['return'], 1, 2)}"
        )
    print(f"-> {args.out}/results.json, results.csv, comparison.png")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``evaluate`` with the ``python -m slungenv`` parser."""
    p = subparsers.add_parser(
        "evaluate",
        help="evaluate policies on seeded episodes (results.json/.csv, plot)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="[LABEL=]SPEC",
        help="expert | expert-oracle | quad | PATH.zip | run directory (repeatable)",
    )
    p.add_argument("--env", dest="env_id", help="env id, e.g. slungenv/Waypoints-v0")
    p.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="env arguments for every policy, e.g. obs_mode=state",
    )
    p.add_argument("--episodes", type=int, help="episodes per policy (default 50)")
    p.add_argument("--seed", type=int, help="first episode seed (default 0)")
    p.add_argument(
        "--mismatch",
        action="store_true",
        help="randomise payload mass +-50 %% and cable length +-20 %% per episode; "
        "controllers keep the nominal model",
    )
    p.add_argument(
        "--videos",
        type=int,
        default=0,
        metavar="K",
        help="MP4 of the first K episodes of every policy",
    )
    p.add_argument("--suite", help="YAML results suite (see run_suite); writes table.md too")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_evaluate)


__all__ = [
    "MISMATCH_RANGES",
    "LoadedPolicy",
    "add_cli",
    "evaluate",
    "load_policy",
    "make_env",
    "mean_ci",
    "plot_comparison",
    "randomization_ranges",
    "results_table",
    "run_episodes",
    "run_suite",
    "summarize",
    "wilson_ci",
    "write_results",
]
