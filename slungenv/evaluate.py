"""Policy evaluation on seeded episodes: ``python -m slungenv evaluate``.

Every policy runs on the same episodes: episode ``i`` is ``env.reset(seed=seed + i)``, so the
start state, the plan, the sensor noise stream and (with randomisation) the drawn vehicle are
the same for every policy; differences in the metrics come from the policies alone.

Policies (``--policy``, repeatable; ``LABEL=SPEC`` names a column):

* ``expert``: the payload-aware geometric cascade (:class:`baselines.policies.ExpertPolicy`);
* ``adaptive``: the expert on the payload mass and cable length it identifies in flight
  (:class:`baselines.policies.AdaptiveExpertPolicy`);
* ``quad``: the payload-unaware SE(3) baseline (:class:`baselines.policies.QuadBaselinePolicy`);
* ``PATH.zip`` or a run directory: a trained SB3 model (:class:`baselines.sb3.SB3Policy`).
  Its training ``env_kwargs`` (observation and action mode, ...) come from the run's
  ``config.yml`` beside the zip, on top of the command line's ``--env-kwargs``, except an
  ``obs_mode`` given there: every policy then flies on that observation (a state-trained
  checkpoint with ``obs_mode=ekf``: the sensing gap; one whose observation has another layout
  is refused). A zip without
  its config is refused unless ``--env-kwargs`` gives ``obs_mode``, ``action_mode`` and
  ``control_freq`` (:func:`load_policy`).

Bad input fails before the first episode, with a message naming it (exit 2): the numbers,
``--out`` (an existing file, a path below a file, an unwritable folder), a damaged checkpoint
file (zip, ``config.yml``, statistics), a malformed suite, and a policy that cannot run on its
env (observation or action shapes, ``expert-oracle``/``quad`` with ``action_mode=residual``).

``--mismatch`` is the model-error test of the residual baseline: each episode draws the payload
mass within +-50 % and the cable length within +-20 % of nominal (everything else nominal),
while the expert, the estimator and the action scaling keep the nominal parameters.

Outputs in ``--out``, each written whole (through a temporary file): ``results.json``
(configuration, provenance, per-episode metrics, summary),
``results.csv`` (one row per policy and episode), ``comparison.png`` (means with 95 %
confidence intervals) and, with ``--videos K``, ``<label>_ep<i>.mp4`` of the first K episodes.

Confidence intervals: Student-t interval of the mean for continuous metrics, Wilson score
interval for rates (success, crash), both at 95 %.

Where the episodes run (``--backend``, :mod:`slungenv.dist`): ``local`` (default; ``--workers N``
processes, 1: this one) or ``ray`` (every (task, policy, episode) a Ray task; without
``--address`` a local Ray instance started and stopped by the command; ``--address auto`` joins
a running cluster). Each episode depends only on its seed, so every backend writes the same rows;
a Ray task whose worker dies is retried, and the files are written once every episode is in.
"""

from __future__ import annotations

import argparse
import csv
import io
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
    "ctbr_max_rate",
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

    Above 100 Hz (``control_freq``) without a ``max_episode_steps`` it passes
    ``max_episode_steps=-1``: the registered step limits count 100 Hz steps, and the env ends
    its episode at its duration by itself at any rate.
    """
    import gymnasium as gym

    if env_id.startswith("slungenv/"):
        from slungenv.envs import register_envs

        register_envs()
    ranges = randomization_kwargs(env_kwargs)
    if "max_episode_steps" not in env_kwargs and _faster_than_registered(env_kwargs):
        # the registered TimeLimit counts 100 Hz steps; the env ends its own episode on time
        env_kwargs["max_episode_steps"] = -1
    env = gym.make(env_id, **env_kwargs)
    configure_randomization(env.unwrapped, ranges)
    return env


def _faster_than_registered(env_kwargs: Mapping[str, Any]) -> bool:
    """Whether ``control_freq`` is above the 100 Hz the registered step limits count in."""
    from slungenv.envs.episode import DEFAULT_CONTROL_FREQ

    f = env_kwargs.get("control_freq")
    try:
        return f is not None and float(f) > DEFAULT_CONTROL_FREQ
    except (TypeError, ValueError):
        return False  # gym.make's env names the bad value


def randomization_kwargs(env_kwargs: dict[str, Any]) -> Any:
    """Pop ``randomization`` from ``env_kwargs`` (setting ``randomize=True`` when given) and
    return it, for :func:`configure_randomization` once the env is built."""
    ranges = env_kwargs.pop("randomization", None)
    if ranges is not None:
        if env_kwargs.get("randomize") is False:
            raise ValueError("randomization=... contradicts randomize=False")
        env_kwargs["randomize"] = True
    return ranges


def configure_randomization(env: Any, ranges: Any) -> None:
    """Give a built env (unwrapped) the ``randomization`` ranges and, when it randomises, the
    start on the drawn cable; :func:`make_env` and the native vector env's worlds both use it."""
    if ranges is not None:
        env.randomization_ranges = randomization_ranges(ranges)
    if env.randomize:
        _start_on_drawn_cable(env)


def _start_on_drawn_cable(u: Any) -> None:
    """Put the quadrotor of the task's start state at the *drawn* cable length.

    The task (start state included) is built for the nominal vehicle; with a randomised cable
    length its quadrotor would sit ``l_nominal`` from the payload, which the simulator rejects
    for a shorter cable (and starts slack for a longer one). The payload keeps its start; the
    quadrotor moves along the cable. A no-op when the start already fits the drawn length.
    """
    from dataclasses import replace

    from slungenv.state import SlungState

    build = u.world_builder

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

    u.world_builder = world


# ---------------------------------------------------------------------------- policies
@dataclass
class LoadedPolicy:
    """A policy spec resolved: the env arguments it needs and a factory bound to an env."""

    label: str
    spec: str
    kind: str  # "expert", "expert-oracle", "adaptive", "quad" or "sb3"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    sb3: Any = None

    def bind(self, env: Any) -> Any:
        """A policy object for ``env`` (controllers hold per-env state: one per env)."""
        if self.kind == "sb3":
            return self.sb3
        from baselines.policies import (
            AdaptiveExpertPolicy,
            ExpertPolicy,
            OracleExpertPolicy,
            QuadBaselinePolicy,
        )

        cls = {
            "expert": ExpertPolicy,
            "expert-oracle": OracleExpertPolicy,
            "adaptive": AdaptiveExpertPolicy,
        }.get(self.kind, QuadBaselinePolicy)
        return cls(env)


BUILTIN_POLICIES = ("expert", "expert-oracle", "adaptive", "quad")
"""The controller policies ``--policy`` names (the rest are checkpoint paths)."""

CONFIGLESS_KEYS = ("obs_mode", "action_mode", "control_freq")
"""Env settings a checkpoint without ``config.yml`` must be given explicitly: their defaults
(``ekf`` at 100 Hz, motors) keep the observation and action shapes, so a model trained with
other ones would run, and fly badly, without any error."""


def load_policy(
    spec: str,
    label: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    common_env_kwargs: Mapping[str, Any] | None = None,
) -> LoadedPolicy:
    """``expert``, ``expert-oracle`` (the expert told each episode's true vehicle:
    :class:`baselines.policies.OracleExpertPolicy`), ``quad`` or the path of an SB3 checkpoint
    (zip or run directory).

    ``env_kwargs`` are this policy's own env arguments (over the common ones); a checkpoint's
    interface keys (:data:`POLICY_ENV_KEYS`) from its training config come on top of both,
    except an ``obs_mode`` among the policy's own ``env_kwargs``: the checkpoint then runs on
    that observation (e.g. a state-trained policy on the camera EKF's estimate).

    A checkpoint needs its run's ``config.yml`` beside the zip: it says the env settings the
    model was trained with. A zip without one (copied out of its run folder) is refused,
    ValueError, unless :data:`CONFIGLESS_KEYS` (``obs_mode``, ``action_mode``,
    ``control_freq``) are all given explicitly, in ``env_kwargs`` or ``common_env_kwargs``
    (the settings given for every policy); its observations are then normalised only when
    ``<stem>_vecnormalize.pkl`` lies beside it. A damaged checkpoint is a ValueError naming
    the file (:meth:`baselines.sb3.SB3Policy.load`).
    """
    extra = dict(env_kwargs or {})
    if not isinstance(spec, str) or not spec:
        raise ValueError(
            f"policy must be 'expert', 'expert-oracle', 'adaptive', 'quad' or a checkpoint path, got {spec!r}"
        )
    if spec in BUILTIN_POLICIES:
        if spec == "adaptive":
            # the residual env's base must be the adaptive expert (the zero residual on it)
            merged = {**dict(common_env_kwargs or {}), **extra}
            if merged.get("action_mode") == "residual":
                extra.setdefault("expert", "adaptive")
        return LoadedPolicy(label or spec, spec, spec, extra)
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(
            f"policy {spec!r} is neither 'expert', 'expert-oracle', 'adaptive', 'quad' nor an existing "
            "checkpoint path"
        )
    from baselines.sb3 import SB3Policy, vecnormalize_path

    pol = SB3Policy.load(path)
    if pol.config_path is None:
        given = {**dict(common_env_kwargs or {}), **extra}
        missing = [k for k in CONFIGLESS_KEYS if k not in given]
        if missing:
            raise ValueError(
                f"checkpoint {spec!r} has no config.yml beside it ({pol.path.parent}), so the "
                "env settings it was trained with and whether it normalised its observations "
                "are unknown (the env defaults, obs_mode=ekf at control_freq=100, would "
                "silently be wrong); evaluate its run folder, copy the run's config.yml and "
                f"{vecnormalize_path(pol.path).name} beside it, or give "
                f"{', '.join(missing)} explicitly (--env-kwargs KEY=VALUE, or the policy's "
                "env_kwargs in a suite)"
            )
        if pol.obs_rms is None:
            import warnings

            warnings.warn(
                f"checkpoint {spec!r}: no config.yml and no "
                f"{vecnormalize_path(pol.path).name}: observations are not normalised",
                stacklevel=2,
            )
    env_kw = {**extra, **{k: v for k, v in pol.env_kwargs.items() if k in POLICY_ENV_KEYS}}
    if "obs_mode" in extra:
        # The sensing gap: the policy's own obs_mode runs a checkpoint on another observation
        # of the same layout (the EKF's estimate in place of the truth); check_policy_env
        # refuses a layout that differs.
        env_kw["obs_mode"] = extra["obs_mode"]
    return LoadedPolicy(label or _default_label(path), spec, "sb3", env_kw, pol)


def _space_shapes(space: Any) -> Any:
    """Shapes of a gymnasium space, per key for a Dict space."""
    sub = getattr(space, "spaces", None)
    if isinstance(sub, Mapping):
        return {k: _space_shapes(v) for k, v in sub.items()}
    shape = getattr(space, "shape", None)
    return tuple(shape) if shape is not None else type(space).__name__


def check_policy_env(policy: LoadedPolicy, env_id: str, env_kwargs: Mapping[str, Any]) -> None:
    """ValueError naming the policy unless it can run on ``env_id`` with these env arguments
    (the common ones; the policy's own come on top): the env can be made, a checkpoint's
    observation and action shapes are the env's, and a controller accepts the env's action
    mode (no payload-unaware or oracle expert in ``action_mode="residual"``). Builds the env
    once; no episode is run."""
    import gymnasium as gym

    kw = {**dict(env_kwargs), **policy.env_kwargs}
    where = f"policy {policy.label!r} ({policy.spec}) on {env_id}"
    try:
        env = make_env(env_id, **kw)
    except (gym.error.Error, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: cannot make the env with {kw}: {exc}") from exc
    try:
        if policy.kind == "sb3":
            for what, mine, env_space in (
                ("observations", policy.sb3.observation_space, env.observation_space),
                ("actions", policy.sb3.action_space, env.action_space),
            ):
                a, b = _space_shapes(mine), _space_shapes(env_space)
                if a != b:
                    raise ValueError(
                        f"the checkpoint's {what} have shape {a}, the env's {b} (env "
                        f"kwargs {kw}): not the env it was trained on"
                    )
        else:
            policy.bind(env)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    finally:
        env.close()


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

ID_EPISODE_KEYS = (
    "est_payload_mass_err_pct",
    "est_cable_length_err_m",
    "est_mass_converged_s",
    "est_length_converged_s",
)
"""Identification metrics kept per episode, for a policy that identifies (``adaptive``)."""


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
        from slungenv.flight_io import write_video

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
    if "est_payload_mass_err_pct" in m:
        row.update({k: m.get(k) for k in ID_EPISODE_KEYS})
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
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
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
        progress: progress bar of the finished episodes (default: when stderr is a terminal).
        backend, address, workers: where the episodes run (:mod:`slungenv.dist`): ``local``
            (default; ``workers`` processes, 1: this one, in order) or ``ray`` (every
            (policy, episode) a Ray task; no ``address``: a local Ray instance for the call).
            Every backend gives the same rows (each episode depends only on its seed).

    Everything is checked before the first episode: the arguments, ``out``
    (:func:`slungenv.files.check_out_dir`), every policy spec and checkpoint
    (:func:`load_policy`) and every policy on this env (:func:`check_policy_env`); a bad one
    is a ValueError (FileNotFoundError for a missing checkpoint) naming it.

    Returns the results document (what results.json holds, with its ``provenance``).
    """
    _check_int("episodes", episodes, 1)
    _check_int("seed", seed, 0)
    _check_int("videos", videos, 0)
    if videos and out is None:
        raise ValueError(f"videos={videos} needs out= (the folder the videos go to)")
    _check_where(backend, address, workers, videos)
    outdir = _out_dir(out)
    prov = _provenance()
    kw, loaded = _prepare(policies, env_id, env_kwargs, mismatch)
    for label, found in seed_overlaps(loaded, episodes, seed).items():
        if found:  # allowed (e.g. a training-curve check), but never a held-out figure
            print(
                f"evaluate: warning: {label} is not evaluated on held-out episodes: "
                + "; ".join(found),
                file=sys.stderr,
            )
    where = Where(backend, address, workers)
    doc = _run(loaded, env_id, kw, episodes, seed, mismatch, videos, outdir, progress, where)
    doc = {"config": doc.pop("config"), "provenance": prov, **doc}
    if outdir is not None:
        write_results(doc, outdir)
        plot_comparison({env_id: doc["summary"]}, outdir / "comparison.png")
    return doc


def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(
            f"{name} must be an integer >= {low}, got {type(value).__name__} {value!r}"
        )
    if value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")


def _out_dir(out: str | Path | None, what: str = "out") -> Path | None:
    from slungenv.files import check_out_dir

    return None if out is None else check_out_dir(out, what)


def _provenance() -> dict[str, Any]:
    from slungenv.provenance import provenance

    return provenance()


def _prepare(
    policies: Sequence[Sequence[Any]],
    env_id: str,
    env_kwargs: Mapping[str, Any] | None,
    mismatch: bool,
) -> tuple[dict[str, Any], list[LoadedPolicy]]:
    """The common env arguments and the loaded policies, each checked on ``env_id``."""
    if not policies:
        raise ValueError("give at least one policy")
    if not isinstance(env_id, str) or not env_id:
        raise ValueError(f"env id must be a non-empty string, got {env_id!r}")
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise ValueError(f"env kwargs must be a mapping, got {env_kwargs!r}")
    if not isinstance(mismatch, bool):
        raise ValueError(f"mismatch must be true or false, got {mismatch!r}")
    kw = dict(env_kwargs or {})
    if mismatch:
        if "randomization" in kw or kw.get("randomize"):
            raise ValueError(
                "--mismatch sets the randomisation itself; drop randomize/"
                "randomization from the env kwargs"
            )
        kw["randomization"] = {k: list(v) for k, v in MISMATCH_RANGES.items()}
    loaded = []
    for p in policies:
        if not isinstance(p, (tuple, list)) or len(p) not in (2, 3):
            raise ValueError(f"a policy is (label or None, spec[, env_kwargs]), got {p!r}")
        own = p[2] if len(p) > 2 else None
        if own is not None and not isinstance(own, Mapping):
            raise ValueError(f"policy {p[1]!r}: its env kwargs must be a mapping, got {own!r}")
        loaded.append(load_policy(p[1], p[0], own, kw))
    labels = [p.label for p in loaded]
    if len(set(labels)) != len(labels):
        raise ValueError(f"policy labels must be unique, got {labels}; name them LABEL=SPEC")
    for p in loaded:
        check_policy_env(p, env_id, kw)
    return kw, loaded


@dataclass(frozen=True)
class Where:
    """Where the episodes run (:func:`slungenv.dist.run_jobs`)."""

    backend: str = "local"
    address: str | None = None
    workers: int | None = None

    @property
    def sequential(self) -> bool:
        return self.backend == "local" and (self.workers or 1) == 1


def _check_where(backend: str, address: str | None, workers: int | None, videos: int) -> None:
    from slungenv.dist import check_backend

    check_backend(backend, address, workers)
    if videos and not Where(backend, address, workers).sequential:
        raise ValueError("videos need backend 'local' with one worker (they are written here)")


@dataclass(frozen=True)
class EpisodeJob:
    """One (policy, episode) of an evaluation: what a worker needs to rebuild the policy and
    its env and run the episode (picklable: specs and arguments, no loaded objects)."""

    spec: str
    label: str
    policy_env_kwargs: dict[str, Any]
    common_env_kwargs: dict[str, Any]
    env_id: str
    seed: int
    index: int


_WORKER_POLICIES: dict[str, LoadedPolicy] = {}
_WORKER_ENVS: dict[str, Any] = {}


def _key(*parts: Any) -> str:
    return json.dumps(parts, sort_keys=True, default=repr)


def run_episode_job(job: EpisodeJob) -> dict[str, Any]:
    """One episode in a worker (a process of the local backend, or a Ray task): the policy is
    loaded and the env built once per worker and kept for its next jobs, as the sequential
    path keeps one env per policy (an episode depends only on its seed)."""
    pk = _key(job.spec, job.label, job.policy_env_kwargs, job.common_env_kwargs)
    pol = _WORKER_POLICIES.get(pk)
    if pol is None:
        pol = _WORKER_POLICIES[pk] = load_policy(
            job.spec, job.label, job.policy_env_kwargs, job.common_env_kwargs
        )
    kw = {**job.common_env_kwargs, **pol.env_kwargs}
    ek = _key(job.env_id, kw)
    env = _WORKER_ENVS.get(ek)
    if env is None:
        env = _WORKER_ENVS[ek] = make_env(job.env_id, **kw)
    return _episode(pol, env, job.seed, job.index, False, None, 25.0)


def _jobs(
    loaded: Sequence[LoadedPolicy], env_id: str, kw: dict[str, Any], episodes: int, seed: int
) -> list[EpisodeJob]:
    return [
        EpisodeJob(p.spec, p.label, dict(p.env_kwargs), dict(kw), env_id, seed + i, i)
        for p in loaded
        for i in range(episodes)
    ]


def seed_overlaps(loaded: Sequence[LoadedPolicy], episodes: int, seed: int) -> dict[str, list[str]]:
    """Per checkpoint label, where episodes ``seed .. seed + episodes - 1`` meet the seeds it
    was trained or selected on (:func:`slungenv.protocol.overlaps`; empty lists: held out)."""
    from slungenv.protocol import overlaps

    return {
        p.label: overlaps(p.sb3.config, (seed, seed + episodes))
        for p in loaded
        if p.kind == "sb3" and p.sb3.config_path is not None
    }


def _run(
    loaded: Sequence[LoadedPolicy],
    env_id: str,
    kw: dict[str, Any],
    episodes: int,
    seed: int,
    mismatch: bool,
    videos: int,
    outdir: Path | None,
    progress: bool | None,
    where: Where = Where(),
    rows: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The episodes of every (checked) policy and the results document, without provenance
    (``rows``: already run elsewhere, e.g. a suite's whole batch)."""
    t0 = time.perf_counter()
    if rows is None:
        bar = _bar(len(loaded) * episodes, progress)
        try:
            if where.sequential:
                rows = []
                for p in loaded:
                    rows += run_episodes(
                        p, env_id, kw, episodes, seed, videos, outdir, progress=bar
                    )
            else:
                rows = _distributed(_jobs(loaded, env_id, kw, episodes, seed), where, bar)
        finally:
            _close_bar(bar)
    return {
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
            "backend": where.backend,
            "seed_overlaps": seed_overlaps(loaded, episodes, seed),
        },
        "summary": {
            p.label: summarize([r for r in rows if r["policy"] == p.label]) for p in loaded
        },
        "episodes": rows,
    }


def _distributed(jobs: list[EpisodeJob], where: Where, bar: Any) -> list[dict[str, Any]]:
    from slungenv.dist import run_jobs

    return run_jobs(
        run_episode_job, jobs, where.backend, where.address, where.workers, progress=bar
    )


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
    from slungenv.files import atomic_write

    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    jpath = outdir / "results.json"
    text = json.dumps(_jsonable(doc), indent=1) + "\n"
    atomic_write(jpath, lambda fh: fh.write(text))
    cpath = outdir / "results.csv"
    rows = doc["episodes"]
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO(newline="")  # bytes below: csv's own line ends, on every platform
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow({k: _csv_cell(r.get(k)) for k in cols})
    atomic_write(cpath, lambda fh: fh.write(buf.getvalue().encode("utf-8")), "wb")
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
    from slungenv.files import atomic_write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100), "wb")
    finally:
        plt.close(fig)
    return path


# ---------------------------------------------------------------------------- suites, table
SUITE_KEYS = ("seed", "episodes", "env_kwargs", "columns", "tasks")
TASK_KEYS = ("env", "env_kwargs", "mismatch", "policies")


def run_suite(
    suite: str | Path | Mapping[str, Any],
    out: str | Path,
    episodes: int | None = None,
    seed: int | None = None,
    progress: bool | None = None,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    """Evaluate a results suite (YAML file or mapping) and write the published files.

    The suite names a ``seed``, ``episodes``, common ``env_kwargs``, the table's ``columns``
    (policy labels, in order) and ``tasks``: ``{task label: {env, env_kwargs, mismatch,
    policies: {label: spec}}}``. ``episodes`` / ``seed`` override the suite's. Writes into
    ``out``: ``results.json`` (every task's configuration and summary, all episodes with a
    ``task`` key, and the ``provenance``), ``results.csv`` (the episodes), ``comparison.png``
    and ``table.md``. Relative checkpoint paths are resolved against the current directory
    (run it from the repository root).

    Everything is checked before the first episode of the first task: the suite (unknown
    keys included), ``out``, every checkpoint and every policy on its task's env
    (:func:`check_policy_env`); a bad one is a ValueError naming the task and policy. So is a
    checkpoint whose training or selection seeds (``meta.seeds`` of its config,
    :mod:`slungenv.protocol`) overlap the suite's episodes: the table is held out.
    """
    suite_path, doc = _read_suite(suite)
    where = f"suite {str(suite_path)!r}" if suite_path else "suite"
    unknown = sorted(set(doc) - set(SUITE_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; valid: {list(SUITE_KEYS)}")
    if not isinstance(doc.get("tasks"), dict) or not doc["tasks"]:
        raise ValueError(f"{where} needs a non-empty 'tasks' mapping")
    if episodes is not None:
        _check_int("episodes", episodes, 1)
    if seed is not None:
        _check_int("seed", seed, 0)
    n = episodes if episodes is not None else doc.get("episodes", 50)
    s0 = seed if seed is not None else doc.get("seed", 0)
    _check_int(f"{where}: episodes", n, 1)
    _check_int(f"{where}: seed", s0, 0)
    common = doc.get("env_kwargs") or {}
    if not isinstance(common, dict):
        raise ValueError(f"{where}: env_kwargs must be a mapping, got {common!r}")
    if out is None:
        raise ValueError("a suite needs out= (the folder for its files)")
    _check_where(backend, address, workers, 0)
    where = Where(backend, address, workers)
    outdir = Path(_out_dir(out))
    prov = _provenance()
    # Every task's policies are loaded and checked before any episode runs.
    plans: dict[str, tuple[dict[str, Any], list[LoadedPolicy], dict[str, Any]]] = {}
    for task, t in doc["tasks"].items():
        if not isinstance(t, dict) or "env" not in t or not t.get("policies"):
            raise ValueError(f"suite task {task!r} needs 'env' and 'policies'")
        unknown = sorted(set(t) - set(TASK_KEYS))
        if unknown:
            raise ValueError(
                f"suite task {task!r}: unknown keys {unknown}; valid: {list(TASK_KEYS)}"
            )
        if not isinstance(t["policies"], dict):
            raise ValueError(f"suite task {task!r}: policies must be a mapping label: spec")
        own = t.get("env_kwargs") or {}
        if not isinstance(own, dict):
            raise ValueError(f"suite task {task!r}: env_kwargs must be a mapping, got {own!r}")
        mismatch = t.get("mismatch", False)
        if not isinstance(mismatch, bool):
            raise ValueError(
                f"suite task {task!r}: mismatch must be true or false, got {mismatch!r}"
            )
        pols = [e for label, spec in t["policies"].items() for e in suite_policy(task, label, spec)]
        try:
            kw, loaded = _prepare(pols, t["env"], {**common, **own}, mismatch)
        except ValueError as exc:
            raise ValueError(f"suite task {task!r}: {exc}") from None
        plans[task] = (kw, loaded, t)
    # The published table is on held-out episodes only (slungenv.protocol).
    from slungenv.protocol import check_disjoint

    for task, (_, loaded, _) in plans.items():
        for p in loaded:
            if p.kind == "sb3" and p.sb3.config_path is not None:
                what = f"suite task {task!r}, policy {p.label!r} ({p.spec})"
                check_disjoint(what, p.sb3.config, (s0, s0 + n))
    labels = list(
        dict.fromkeys(seed_group(p.label) for _, loaded, _ in plans.values() for p in loaded)
    )
    columns = doc.get("columns")
    if columns is None:
        columns = labels
    if not isinstance(columns, list) or not all(isinstance(c, str) for c in columns):
        raise ValueError(f"{where}: columns must be a list of policy labels, got {columns!r}")
    # A label missing from the columns would be left out of table.md without a word.
    if sorted(set(columns) ^ set(labels)):
        raise ValueError(
            f"{where}: columns {columns} must name every policy label; not a policy: "
            f"{sorted(set(columns) - set(labels))}, not a column: "
            f"{sorted(set(labels) - set(columns))}"
        )
    results: dict[str, Any] = {}
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    batch: dict[str, list[dict[str, Any]]] = {}
    if not where.sequential:  # every episode of every task in one batch, split back by task
        jobs = {task: _jobs(loaded, t["env"], kw, n, s0) for task, (kw, loaded, t) in plans.items()}
        flat = [j for js in jobs.values() for j in js]
        bar = _bar(len(flat), progress)
        try:
            done = _distributed(flat, where, bar)
        finally:
            _close_bar(bar)
        k = 0
        for task, js in jobs.items():
            batch[task], k = done[k : k + len(js)], k + len(js)
    for task, (kw, loaded, t) in plans.items():
        res = _run(
            loaded, t["env"], kw, n, s0, t.get("mismatch", False), 0, None, progress, where,
            batch.get(task),
        )  # fmt: skip
        groups: dict[str, list[str]] = {}
        for p in loaded:
            groups.setdefault(seed_group(p.label), []).append(p.label)
        res["groups"] = {
            g: group_summary(res["episodes"], labs) for g, labs in groups.items() if len(labs) > 1
        }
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
        "provenance": prov,
        "tasks": results,
    }
    # Per-task configuration and summary; the episodes once, at the top, with a task column.
    slim = {task: {k: v for k, v in r.items() if k != "episodes"} for task, r in results.items()}
    write_results({**full, "tasks": slim, "episodes": rows}, outdir)
    plot_comparison({task: r["summary"] for task, r in results.items()}, outdir / "comparison.png")
    from slungenv.files import atomic_write

    table = results_table(results, columns, n, s0, command)
    atomic_write(outdir / "table.md", lambda fh: fh.write(table))
    return full


def _yaml_problem(exc: Exception) -> str:
    """A YAML error as ``problem (line L, column C)``, without PyYAML's multi-line layout."""
    mark = getattr(exc, "problem_mark", None)
    what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"{what} (line {mark.line + 1}, column {mark.column + 1})" if mark else what


def _read_suite(suite: str | Path | Mapping[str, Any]) -> tuple[Path | None, dict[str, Any]]:
    """``(path or None, mapping)`` of a suite file or mapping; ValueError naming the file."""
    import yaml

    from slungenv.files import read_text

    if not isinstance(suite, (str, Path)):
        if not isinstance(suite, Mapping):
            raise ValueError(f"a suite is a YAML file or a mapping, got {type(suite).__name__}")
        return None, dict(suite)
    path = Path(suite)
    try:
        doc = yaml.safe_load(read_text(path, "suite"))
    except yaml.YAMLError as exc:
        raise ValueError(f"suite {str(path)!r} is not valid YAML: {_yaml_problem(exc)}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ValueError(f"suite {str(path)!r} must be a mapping, got {type(doc).__name__}")
    return path, doc


def suite_policy(task: str, label: str, spec: Any) -> list[tuple[str, str, dict[str, Any]]]:
    """A suite entry: ``label: spec``, ``label: {spec: ..., env_kwargs: {...}}`` or, for one
    entry over several training seeds, ``label: {specs: [...], env_kwargs: {...}}``: one
    policy per spec, labelled ``label #1``, ``label #2``, ... (:func:`seed_group`)."""
    if not isinstance(label, str) or not label:
        raise ValueError(f"suite task {task!r}: policy labels must be strings, got {label!r}")
    if "#" in label:
        raise ValueError(f"suite task {task!r}: policy label {label!r} must not contain '#'")
    if isinstance(spec, str):
        return [(label, spec, {})]
    where = f"suite task {task!r}, policy {label!r}"
    if isinstance(spec, dict) and ("spec" in spec) != ("specs" in spec):
        unknown = sorted(set(spec) - {"spec", "specs", "env_kwargs"})
        if unknown:
            raise ValueError(f"{where}: unknown keys {unknown}")
        own = spec.get("env_kwargs") or {}
        if not isinstance(own, dict):
            raise ValueError(f"{where}: env_kwargs must be a mapping, got {own!r}")
        if isinstance(spec.get("spec"), str):
            return [(label, spec["spec"], dict(own))]
        specs = spec.get("specs")
        if (
            isinstance(specs, list)
            and len(specs) >= 2
            and all(isinstance(x, str) and x for x in specs)
            and len(set(specs)) == len(specs)
        ):
            return [(f"{label} #{i + 1}", x, dict(own)) for i, x in enumerate(specs)]
        raise ValueError(f"{where}: specs must be a list of >= 2 distinct specs, got {specs!r}")
    raise ValueError(
        f"{where}: want a spec string, {{spec, env_kwargs}} or {{specs, env_kwargs}}, got {spec!r}"
    )


def seed_group(label: str) -> str:
    """The suite entry of a policy label: ``"PPO #2"`` (one training seed of a ``specs``
    entry) -> ``"PPO"``; any other label is its own entry."""
    head, sep, tail = label.rpartition(" #")
    return head if sep and tail.isdigit() else label


GROUP_METRICS = ("success", "payload_rmse_m", "crashed", "return")
"""Metrics aggregated across the training seeds of a ``specs`` entry."""


def group_summary(rows: Sequence[Mapping[str, Any]], labels: Sequence[str]) -> dict[str, Any]:
    """One entry over its training seeds (``labels``, one per seed, on the same episodes):
    per metric the mean over all episodes of all seeds (``mean``), each seed's mean
    (``per_seed``) and the interquartile mean with its stratified bootstrap 95 % interval
    (rliable's aggregate, Agarwal et al. 2021: the seeds are the runs, each episode a
    stratum; :func:`slungenv.stats.iqm_with_ci`)."""
    from slungenv.stats import iqm_with_ci

    by = {
        lab: sorted((r for r in rows if r["policy"] == lab), key=lambda r: r["seed"])
        for lab in labels
    }
    seeds = [[r["seed"] for r in v] for v in by.values()]
    if any(s != seeds[0] for s in seeds):
        raise ValueError(f"the seeds of {list(labels)} did not run the same episodes")
    out: dict[str, Any] = {"runs": list(labels), "episodes": len(seeds[0])}
    for m in GROUP_METRICS:
        mat = np.array([[float(r[m]) for r in by[lab]] for lab in labels], dtype=float)
        q = iqm_with_ci(mat)
        out[m] = {
            "mean": float(mat.mean()),
            "per_seed": [float(v) for v in mat.mean(axis=1)],
            "iqm": q["iqm"],
            "iqm_ci": q["ci"],
        }
    return out


def _fmt_ci(s: Mapping[str, Any], scale: float, digits: int) -> str:
    m = s.get("mean")
    if m is None or not math.isfinite(float(m)):
        return "-"
    lo, hi = s.get("ci_low"), s.get("ci_high")
    txt = f"{float(m) * scale:.{digits}f}"
    if lo is not None and hi is not None and math.isfinite(float(lo)) and math.isfinite(float(hi)):
        txt += f" [{float(lo) * scale:.{digits}f}, {float(hi) * scale:.{digits}f}]"
    return txt


def _obs_of(res: Mapping[str, Any], label: str) -> str:
    """The observation mode ``label`` ran on in a task's results (the env default: ekf)."""
    pol = res.get("config", {}).get("policies", {}).get(label, {})
    return str(pol.get("env_kwargs", {}).get("obs_mode", "ekf"))


def _fmt_group(g: Mapping[str, Any], scale: float, digits: int) -> str:
    per = " / ".join(f"{v * scale:.{digits}f}" for v in g["per_seed"])
    return f"{g['mean'] * scale:.{digits}f} ({per})"


def results_table(
    results: Mapping[str, Mapping[str, Any]],
    columns: Sequence[str],
    episodes: int,
    seed: int,
    command: str | None = None,
) -> str:
    """Markdown tables: one row per task and policy entry (in ``columns`` order) with the
    observation it ran on; means with 95 % intervals in brackets (Wilson for rates,
    Student-t for means). An entry over several training seeds shows the mean over all its
    episodes and, in parentheses, each seed's mean; a second table gives its interquartile
    mean with the stratified bootstrap interval (:func:`group_summary`)."""
    lines = [
        f"Same {episodes} seeded episodes per task for every policy (seeds {seed}-"
        f"{seed + episodes - 1}); mean [95 % CI]; for an entry of several training seeds, the "
        "mean over all of them (each seed's mean).",
        "",
        "| task | obs | policy | success % | payload RMSE cm | max cable angle deg | crashes % "
        "| return |",
        "|---|---|---|---|---|---|---|---|",
    ]
    agg = []
    for task, res in results.items():
        summ, groups = res["summary"], res.get("groups", {})
        for pol in columns:
            if pol in groups:
                g = groups[pol]
                n = len(g["runs"])
                obs = _obs_of(res, g["runs"][0])
                lines.append(
                    f"| {task} | {obs} | {pol} ({n} seeds) | {_fmt_group(g['success'], 100, 0)} | "
                    f"{_fmt_group(g['payload_rmse_m'], 100, 1)} | - | "
                    f"{_fmt_group(g['crashed'], 100, 0)} | {_fmt_group(g['return'], 1, 2)} |"
                )
                agg.append((task, obs, pol, n, g))
                continue
            if pol not in summ:
                continue
            sm = summ[pol]
            lines.append(
                f"| {task} | {_obs_of(res, pol)} | {pol} | {_fmt_ci(sm['success'], 100, 0)} | "
                f"{_fmt_ci(sm['payload_rmse_m'], 100, 1)} | "
                f"{_fmt_ci(sm['max_swing_deg'], 1, 1)} | {_fmt_ci(sm['crashed'], 100, 0)} | "
                f"{_fmt_ci(sm['return'], 1, 2)} |"
            )
    if agg:
        lines += [
            "",
            "Across training seeds: interquartile mean [95 % stratified bootstrap interval] over "
            "seeds x episodes (rliable's aggregate; the seeds resampled within each episode).",
            "",
            "| task | obs | policy | seeds | payload RMSE cm | return |",
            "|---|---|---|---|---|---|",
        ]

        def iq(m: Mapping[str, Any], scale: float, digits: int) -> str:
            lo, hi = m["iqm_ci"]
            return (
                f"{m['iqm'] * scale:.{digits}f} [{lo * scale:.{digits}f}, {hi * scale:.{digits}f}]"
            )

        for task, obs, pol, n, g in agg:
            lines.append(
                f"| {task} | {obs} | {pol} | {n} | {iq(g['payload_rmse_m'], 100, 1)} | "
                f"{iq(g['return'], 1, 2)} |"
            )
    if command:
        lines += ["", f"Reproduce: `{command}`"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- CLI
def _cmd_evaluate(args: argparse.Namespace) -> int:
    from slungenv.files import check_out_dir
    from train.config import parse_overrides

    kw = parse_overrides(args.env_kwargs)
    if args.suite:
        # The suite file holds all of these; a value given here would be ignored silently.
        given = [
            name
            for name, v in (
                ("--policy", args.policy),
                ("--env", args.env_id),
                ("--env-kwargs", args.env_kwargs),
                ("--mismatch", args.mismatch),
                ("--videos", args.videos),
            )
            if v
        ]
        if given:
            raise ValueError(
                "--suite takes its policies, envs, env kwargs and mismatch from the suite "
                f"file and makes no videos; drop {'/'.join(given)}"
            )
        check_out_dir(args.out, "--out")
        run_suite(
            args.suite,
            args.out,
            episodes=args.episodes,
            seed=args.seed,
            progress=None if not args.no_progress else False,
            backend=args.backend,
            address=args.address,
            workers=args.workers,
        )
        print(Path(args.out) / "table.md")
        return 0
    if not args.policy or not args.env_id:
        raise ValueError("give --policy (one or more) and --env, or --suite FILE")
    check_out_dir(args.out, "--out")
    policies: list[tuple[str | None, str, dict[str, Any]]] = [
        (label, spec, {}) for label, spec in parse_policy_args(args.policy)
    ]
    if "obs_mode" in kw:  # asked for on the command line: every policy flies on it
        for _, _, own in policies:
            own["obs_mode"] = kw["obs_mode"]
    doc = evaluate(
        policies,
        args.env_id,
        kw,
        episodes=50 if args.episodes is None else args.episodes,
        seed=0 if args.seed is None else args.seed,
        mismatch=args.mismatch,
        out=args.out,
        videos=args.videos,
        progress=None if not args.no_progress else False,
        backend=args.backend,
        address=args.address,
        workers=args.workers,
    )
    for label, sm in doc["summary"].items():
        print(
            f"{label:>16s}: success {_fmt_ci(sm['success'], 100, 0)} %, payload RMSE "
            f"{_fmt_ci(sm['payload_rmse_m'], 100, 1)} cm, crashes "
            f"{_fmt_ci(sm['crashed'], 100, 0)} %, return {_fmt_ci(sm['return'], 1, 2)}"
        )
    print(f"-> {args.out}/results.json, results.csv, comparison.png")
    return 0


def _int_at_least(low: int) -> Any:
    """argparse type: an integer >= ``low`` (argparse names the option and exits 2)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"want an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"want an integer >= {low}, got {v}")
        return v

    return parse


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
        help="expert | expert-oracle | adaptive | quad | PATH.zip | run directory (repeatable); a zip "
        "without its run's config.yml beside it needs obs_mode, action_mode and control_freq "
        "given in --env-kwargs",
    )
    p.add_argument("--env", dest="env_id", help="env id, e.g. slungenv/Waypoints-v0")
    p.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY=VALUE",
        help="env arguments for every policy, e.g. obs_mode=state",
    )
    p.add_argument(
        "--episodes",
        type=_int_at_least(1),
        help="episodes per policy, >= 1 (default 50, or the suite's)",
    )
    p.add_argument(
        "--seed", type=_int_at_least(0), help="first episode seed, >= 0 (default 0, or the suite's)"
    )
    p.add_argument(
        "--mismatch",
        action="store_true",
        help="randomise payload mass +-50 %% and cable length +-20 %% per episode; "
        "controllers keep the nominal model",
    )
    p.add_argument(
        "--videos",
        type=_int_at_least(0),
        default=0,
        metavar="K",
        help="MP4 of the first K episodes of every policy",
    )
    p.add_argument("--suite", help="YAML results suite (see run_suite); writes table.md too")
    p.add_argument(
        "--out", required=True, help="output directory (created; checked before any episode)"
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="where the episodes run: local (default; --workers processes) or ray (every "
        "(task, policy, episode) a Ray task; without --address a local Ray instance is started "
        "and stopped by the command); the results are the same",
    )
    p.add_argument(
        "--address",
        help="Ray cluster to join (auto, HOST:PORT or ray://HOST:10001; with --backend ray)",
    )
    p.add_argument(
        "--workers",
        type=_int_at_least(1),
        help="worker processes of the local backend (default 1: this process), or the CPUs of "
        "the local Ray instance (default: all)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_evaluate)


__all__ = [
    "CONFIGLESS_KEYS",
    "EpisodeJob",
    "Where",
    "run_episode_job",
    "MISMATCH_RANGES",
    "LoadedPolicy",
    "add_cli",
    "check_policy_env",
    "configure_randomization",
    "evaluate",
    "load_policy",
    "make_env",
    "mean_ci",
    "plot_comparison",
    "randomization_kwargs",
    "randomization_ranges",
    "results_table",
    "run_episodes",
    "run_suite",
    "summarize",
    "wilson_ci",
    "write_results",
]
