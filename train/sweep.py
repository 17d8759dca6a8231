"""``python -m train sweep``: a grid of seeds x hyperparameter overrides, one training run each.

Usage::

    python -m train sweep --config train/sweeps/tiny.yml --out runs/sweep_tiny
    python -m train sweep --config sweep.yml --out runs/s --workers 2            # 2 processes
    python -m train sweep --config sweep.yml --out runs/s --backend ray          # local Ray
    python -m train sweep --config sweep.yml --out runs/s --backend ray --address auto

Config file (YAML; every key is checked, and every run's configuration is built and checked,
before any run starts: an unknown key or a bad value is an error naming it, exit status 2)::

    algo: ppo                      # required: ppo, sac or td3
    env: slungenv/Hover-v0         # required: env id (its entry in train/hyperparams/<algo>.yml)
    seeds: [0, 1]                  # required: distinct integers >= 0
    grid:                          # required: configuration name -> hyperparameter overrides
      lr3e-4: {learning_rate: 3.0e-4}
      lr1e-3: {learning_rate: 1.0e-3, policy_kwargs: {net_arch: [32, 32]}}
    # optional, as the options of ``python -m train`` of the same name:
    timesteps: 2048                # --timesteps (default: the entry's n_timesteps)
    n_envs: 1                      # --n-envs
    vec_env: dummy                 # --vec-env; here the default is dummy (see below)
    residual: false                # --residual
    env_kwargs: {obs_mode: state}  # --env-kwargs (merged over the entry's and the overrides')
    hyperparams: {n_epochs: 5}     # --hyperparams: overrides common to every configuration
    hyperparams_file: my.yml       # --hyperparams-file
    eval_freq: 1024                # --eval-freq
    eval_episodes: 5               # --eval-episodes
    checkpoint_freq: 0             # --checkpoint-freq
    init_from: model.zip           # --init-from
    device: cpu                    # --device

Configuration names become folder names (letters, digits, ``._+-``). An override is an entry of
the hyperparameter YAML (nested mappings as there, e.g. ``policy_kwargs: {net_arch: [64]}``):
algorithm arguments and trainer keys (:data:`train.config.TRAINER_KEYS`) alike. Precedence,
lowest first: the env's entry in the hyperparameter YAML, the options ``timesteps``, ``n_envs``,
``eval_freq``, ``eval_episodes``, ``checkpoint_freq`` (the entry keys ``n_timesteps``, ...) and
the common ``hyperparams`` (a key may be given in only one of those two), then the
configuration's overrides; ``env_kwargs`` last, over all of them. Numbers such as ``1e-3`` are read as
numbers (plain YAML 1.1 would make that a string). Relative paths in the file
(``hyperparams_file``, ``init_from``) are relative to the file's folder.

Outputs::

    OUT/<name>/seed<k>/     one run: exactly what ``python -m train --out ...`` writes
                            (config.yml, model.zip, summary.json, eval/, checkpoints/, ...)
    OUT/sweep.json          per configuration: overrides, seeds, the per-seed figures and
                            across seeds n, mean, std (population, ddof=0), min, max and the
                            interquartile mean with its 95 % stratified-bootstrap interval
                            (rliable's statistics, slungenv.stats); plus the resolved sweep
                            config, the command and provenance
    OUT/sweep.csv           one row per configuration: the same numbers, flat

The per-run figures: ``best_return`` / ``best_step`` (the run's ``summary.json`` ``best_eval``:
the best mean evaluation return and its step), ``last_return`` / ``last_step`` (the last
periodic evaluation, ``eval/evaluations.npz``), ``last_success_rate`` (that evaluation's
success fraction, when the env reports success), ``timesteps`` and ``wall_s``. With
``eval_freq: 0`` there is no evaluation and the return figures are null.

Every run gets one torch thread (``threads=1``) and no progress bar, and, unless ``vec_env`` is
given, SB3's ``DummyVecEnv`` (its envs in the run's own process, the same episodes as the
default ``native``, which splits ``n_envs > 1`` worlds over processes): one run, one CPU.

Resume: running the same command again skips every run that is finished (its ``summary.json``,
written last and atomically by the trainer, says it was not interrupted, ``model.zip`` exists
and its ``config.yml`` equals the run's configuration, apart from the folder) and runs the
others from scratch (a partial folder is deleted first), then rewrites the summary; the skipped
runs are listed on stderr and returned. A finished run whose configuration differs (the config
file was edited) is an error before anything runs: pick another ``--out``, or delete that run.
Runs of ``OUT`` that the config no longer names are left alone and not summarised. If a run
fails, the sweep stops with its error (the finished runs stay; a rerun skips them) and no
summary is written; Ctrl-C stops it the same way.

Backends (:func:`slungenv.dist.run_jobs`; one job is one run): ``local`` runs here, one run
after another (``--workers N``: N ``spawn`` processes); ``ray`` runs each as a Ray task with one
CPU (a local instance for the call, ``--workers`` CPUs, or ``--address`` of a running cluster,
whose nodes must see ``OUT`` at the same path). Training is seeded and single-threaded, so the
backend changes where a run happens, not its numbers. Progress (finished / total runs) goes to
stderr.

Python: :func:`run_sweep` (``config`` a mapping or the path of a YAML file).
"""

from __future__ import annotations

import argparse
import copy
import csv
import inspect
import io
import json
import math
import re
import shutil
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from slungenv.files import atomic_write, check_out_dir, read_text
from slungenv.provenance import provenance
from train.config import VEC_ENVS, TrainConfig, build_config, check_algo, deep_merge

REQUIRED = ("algo", "env", "seeds", "grid")
OPTIONAL = (
    "timesteps",
    "n_envs",
    "vec_env",
    "residual",
    "env_kwargs",
    "hyperparams",
    "hyperparams_file",
    "eval_freq",
    "eval_episodes",
    "checkpoint_freq",
    "init_from",
    "device",
)
KEYS = REQUIRED + OPTIONAL
"""Keys a sweep config may have."""

ENTRY_KEYS = {
    "timesteps": "n_timesteps",
    "n_envs": "n_envs",
    "eval_freq": "eval_freq",
    "eval_episodes": "eval_episodes",
    "checkpoint_freq": "checkpoint_freq",
}
"""Options that are hyperparameter entry keys (option -> key): common to every run, and a
configuration's override of the key wins."""

METRICS = ("best_return", "last_return", "last_success_rate")
"""Per-run figures summarised across seeds (:data:`STAT_KEYS`)."""

RUN_FIELDS = ("best_return", "best_step", "last_return", "last_step", "last_success_rate",
              "timesteps", "wall_s")  # fmt: skip
"""Per-run figures recorded for every seed."""

SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")
"""Algorithm arguments that also take a ``lin_<number>`` schedule."""

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")

# Keys of TrainConfig that do not decide a run's results (compared when resuming: all others).
_NOT_COMPARED = ("out", "progress_bar")


class RunFailed(RuntimeError):
    """A run raised: the sweep stops (the message names the run and the error)."""


class SweepInterrupted(RunFailed):
    """A run was interrupted (Ctrl-C, SIGTERM): the sweep stops."""


# ---------------------------------------------------------------------------- config
class _Loader(yaml.SafeLoader):
    """Safe YAML that refuses duplicate keys and reads ``1e-3`` as a number."""


def _mapping(loader: _Loader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    out: dict[Any, Any] = {}
    for k_node, v_node in node.value:
        key = loader.construct_object(k_node, deep=True)
        if key in out:
            raise ValueError(f"duplicate key {key!r} (line {k_node.start_mark.line + 1})")
        out[key] = loader.construct_object(v_node, deep=True)
    return out


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_config(path: str | Path) -> dict[str, Any]:
    """The sweep config in the YAML file ``path``, validated (:func:`check_config`); relative
    paths in it are taken from the file's folder."""
    text = read_text(path, "--config")
    try:
        doc = yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        raise ValueError(f"sweep config {str(path)!r} is not valid YAML: {exc}") from None
    except ValueError as exc:
        raise ValueError(f"sweep config {str(path)!r}: {exc}") from None
    return check_config(doc, base_dir=Path(path).resolve().parent)


def _err(msg: str) -> ValueError:
    return ValueError(f"sweep config: {msg}")


def _int(name: str, v: Any, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer():
        raise _err(f"{name} must be an integer >= {low}, got {v!r}")
    if v < low:
        raise _err(f"{name} must be an integer >= {low}, got {v!r}")
    return int(v)


def check_config(config: Mapping[str, Any], base_dir: str | Path | None = None) -> dict[str, Any]:
    """A validated, normalised copy of the sweep ``config`` (module docstring).

    ValueError naming the bad key and value: an unknown or missing key, an empty or repeated
    seed list, a bad configuration name, an override that is not a mapping. Relative paths are
    resolved from ``base_dir`` (default: the working directory). The runs' own configurations
    are checked by :func:`plan`.
    """
    if not isinstance(config, Mapping):
        raise _err(f"must be a mapping of {', '.join(REQUIRED)}, ..., got {config!r}")
    unknown = [k for k in config if k not in KEYS]
    if unknown:
        raise _err(f"unknown key(s) {unknown}; valid: {list(KEYS)}")
    missing = [k for k in REQUIRED if k not in config]
    if missing:
        raise _err(f"missing key(s) {missing} (required: {list(REQUIRED)})")
    base = Path.cwd() if base_dir is None else Path(base_dir)
    c: dict[str, Any] = {}
    try:
        c["algo"] = check_algo(config["algo"])
    except ValueError as exc:
        raise _err(str(exc)) from None
    env = config["env"]
    if not isinstance(env, str) or not env:
        raise _err(f"env must be a non-empty env id, got {env!r}")
    c["env"] = env

    seeds = config["seeds"]
    if not isinstance(seeds, list) or not seeds:
        raise _err(f"seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    c["seeds"] = [_int("seeds[]", s, 0) for s in seeds]
    if len(set(c["seeds"])) != len(c["seeds"]):
        raise _err(f"seeds must be distinct, got {seeds!r}")

    grid = config["grid"]
    if not isinstance(grid, Mapping) or not grid:
        raise _err(f"grid must be a non-empty mapping of name -> overrides, got {grid!r}")
    c["grid"] = {}
    for name, over in grid.items():
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise _err(
                f"grid name {name!r} must be a folder name: letters, digits and ._+- "
                f"(not starting with one of ._+-)"
            )
        if over is None:
            over = {}
        if not isinstance(over, Mapping):
            raise _err(
                f"grid.{name} must be a mapping of hyperparameter overrides, e.g. "
                f"{{learning_rate: 3.0e-4}}, got {over!r}"
            )
        c["grid"][name] = copy.deepcopy(dict(over))

    if config.get("timesteps") is not None:
        c["timesteps"] = _int("timesteps", config["timesteps"], 1)
    if config.get("n_envs") is not None:
        c["n_envs"] = _int("n_envs", config["n_envs"], 1)
    vec = config.get("vec_env", "dummy")
    if vec not in VEC_ENVS:
        raise _err(f"vec_env must be one of {list(VEC_ENVS)}, got {vec!r}")
    c["vec_env"] = vec
    residual = config.get("residual", False)
    if not isinstance(residual, bool):
        raise _err(f"residual must be true or false, got {residual!r}")
    c["residual"] = residual
    for key in ("env_kwargs", "hyperparams"):
        v = config.get(key)
        if v is None:
            v = {}
        if not isinstance(v, Mapping):
            raise _err(f"{key} must be a mapping, got {v!r}")
        c[key] = copy.deepcopy(dict(v))
    for key in ("eval_freq", "checkpoint_freq"):
        if config.get(key) is not None:
            c[key] = _int(key, config[key], 0)
    if config.get("eval_episodes") is not None:
        c["eval_episodes"] = _int("eval_episodes", config["eval_episodes"], 1)
    for key in ("hyperparams_file", "init_from"):
        v = config.get(key)
        if v is None:
            continue
        if not isinstance(v, str) or not v:
            raise _err(f"{key} must be a file path, got {v!r}")
        p = Path(v) if Path(v).is_absolute() else base / v
        if not p.is_file():
            raise _err(f"{key}: no file {str(p)!r}")
        if key == "init_from" and p.suffix != ".zip":
            raise _err(f"init_from must be a model .zip, got {v!r}")
        c[key] = str(p.resolve())
    if config.get("device") is not None:
        if not isinstance(config["device"], str) or not config["device"]:
            raise _err(f"device must be a torch device name, got {config['device']!r}")
        c["device"] = config["device"]
    return c


def _check_types(algo: str, kwargs: Mapping[str, Any]) -> dict[str, int]:
    """A value of a different kind than the algorithm's default for that argument (a string
    where a number goes, a fraction where an integer goes, ...) -> ValueError naming it.
    Returns the whole numbers written as floats (``buffer_size: 1e6``) where an integer goes,
    as ints."""
    from baselines.sb3 import algo_class

    params = inspect.signature(algo_class(algo).__init__).parameters
    ints: dict[str, int] = {}
    for key, v in kwargs.items():
        if key not in params or params[key].default is inspect.Parameter.empty:
            continue
        d = params[key].default
        bad = None
        if isinstance(d, bool):
            if not isinstance(v, bool):
                bad = "true or false"
        elif isinstance(d, (int, float)):
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            if key in SCHEDULE_KEYS and isinstance(v, str) and v.startswith("lin_"):
                continue
            if key == "train_freq" and isinstance(v, list):
                continue
            if not number or not math.isfinite(v):
                bad = "a number" + (" or lin_<number>" if key in SCHEDULE_KEYS else "")
            elif isinstance(d, int) and not float(v).is_integer():
                bad = "an integer"
            elif isinstance(d, int) and isinstance(v, float):
                ints[key] = int(v)
        elif isinstance(d, str):
            if not isinstance(v, (str, int, float)) or isinstance(v, bool):
                bad = f"a string or a number (default {d!r})"
        if key == "policy_kwargs" and not isinstance(v, Mapping):
            bad = "a mapping"
        if bad:
            raise ValueError(f"{key} must be {bad}, got {v!r}")
    return ints


def _run_label(name: str, seed: int) -> str:
    return f"{name}/seed{seed}"


def plan(config: Mapping[str, Any], out: str | Path) -> list[dict[str, Any]]:
    """One entry per run, configuration by configuration, seed by seed: ``name``, ``seed``,
    ``label`` (``name/seed<k>``), ``dir`` (absolute) and ``config`` (the run's
    :class:`TrainConfig` as a dict). Everything a run will use is checked here (trainer keys,
    algorithm arguments and their kinds, schedules, the env and its arguments), so a bad value
    fails before the first run. ``config`` must come from :func:`check_config`."""
    from baselines.sb3 import algo_class
    from train.trainer import check_algo_kwargs, make_env, sb3_kwargs

    out = Path(out).resolve()
    runs: list[dict[str, Any]] = []
    envs_checked: set[str] = set()
    trainer_kw = {k: config.get(k) for k in ("init_from", "device")}
    # The top-level options are entry keys common to every run, so a configuration's own
    # override of one (e.g. n_envs) wins, as the more specific.
    base = {key: config[opt] for opt, key in ENTRY_KEYS.items() if config.get(opt) is not None}
    both = [f"{opt} / hyperparams.{key}" for opt, key in ENTRY_KEYS.items()
            if key in base and key in config["hyperparams"]]  # fmt: skip
    if both:
        raise _err(f"given twice: {', '.join(both)}; give each once")
    common = deep_merge(base, config["hyperparams"])
    for name, over in config["grid"].items():
        try:
            hyper = deep_merge(common, over)
            cfgs = [
                build_config(
                    config["algo"],
                    config["env"],
                    str(out / name / f"seed{seed}"),
                    timesteps=None,
                    seed=seed,
                    residual=config["residual"],
                    env_kwargs=config["env_kwargs"],
                    hyperparams=hyper,
                    hyperparams_file=config.get("hyperparams_file"),
                    vec_env=config["vec_env"],
                    threads=1,
                    progress_bar=False,
                    **trainer_kw,
                )
                for seed in config["seeds"]
            ]
            cfg = cfgs[0]
            ints = _check_types(cfg.algo, cfg.algo_kwargs)
            for c in cfgs:
                c.algo_kwargs.update(ints)
            check_algo_kwargs(algo_class(cfg.algo), cfg.algo_kwargs)
            sb3_kwargs(cfg, 1)
        except (ValueError, TypeError, FileNotFoundError) as exc:
            msg = str(exc).removeprefix("sweep config: ")
            raise _err(f"grid.{name}: {msg}") from None
        for kw in (cfg.env_kwargs, {**cfg.env_kwargs, **cfg.eval_env_kwargs}):
            key = json.dumps([cfg.env_id, kw], sort_keys=True, default=repr)
            if key in envs_checked:
                continue
            envs_checked.add(key)
            try:
                make_env(cfg.env_id, **copy.deepcopy(kw)).close()
            except Exception as exc:  # noqa: BLE001 (any failure to build the env is the config's)
                raise _err(
                    f"grid.{name}: env {cfg.env_id!r} cannot be made with env_kwargs {kw}: "
                    f"{type(exc).__name__}: {exc}"
                ) from None
        for seed, c in zip(config["seeds"], cfgs, strict=True):
            runs.append(
                {
                    "name": name,
                    "seed": seed,
                    "label": _run_label(name, seed),
                    "dir": c.out,
                    "config": c.to_dict(),
                }
            )
    return runs


# ---------------------------------------------------------------------------- runs
def _comparable(d: Mapping[str, Any]) -> dict[str, Any]:
    """A TrainConfig dict as config.yml holds it (YAML round trip), less the keys that do not
    decide the results."""
    doc = yaml.safe_load(yaml.safe_dump(dict(d), sort_keys=True))
    for k in _NOT_COMPARED:
        doc.pop(k, None)
    return doc


def _diff(a: Any, b: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """``(dotted key, a's value, b's value)`` wherever two nested mappings differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b), key=str):
            missing = "<absent>"
            out += _diff(a.get(k, missing), b.get(k, missing), f"{prefix}{k}.")
        return out
    return [] if a == b else [(prefix.rstrip("."), a, b)]


def run_status(run: Mapping[str, Any]) -> tuple[str, str]:
    """``(status, why)`` of a run's folder: ``absent``, ``partial`` (unfinished: no summary, an
    interrupted one, no model, too few steps), ``finished`` (the same configuration) or
    ``differs`` (finished with another configuration; ``why`` names the keys)."""
    d = Path(run["dir"])
    if not d.exists():
        return "absent", ""
    try:
        summary = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return "partial", "no readable summary.json"
    if not isinstance(summary, dict) or summary.get("interrupted", True):
        return "partial", "interrupted"
    if not (d / "model.zip").is_file():
        return "partial", "no model.zip"
    try:
        with open(d / "config.yml") as fh:
            have = yaml.safe_load(fh) or {}
    except (OSError, yaml.YAMLError):
        return "partial", "no readable config.yml"
    if not isinstance(have, dict):
        return "partial", "config.yml is not a mapping"
    have.pop("meta", None)
    want = _comparable(run["config"])
    have = _comparable(have)
    if have != want:
        detail = ", ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in _diff(have, want))
        return "differs", detail
    if int(summary.get("timesteps", 0)) < int(run["config"]["timesteps"]):
        return "partial", "fewer steps than asked"
    return "finished", ""


def run_figures(run_dir: str | Path) -> dict[str, Any]:
    """The figures of a finished run (:data:`RUN_FIELDS`): from its ``summary.json`` and
    ``eval/evaluations.npz``; None where there is no evaluation (or no success signal)."""
    d = Path(run_dir)
    summary = json.loads((d / "summary.json").read_text())
    best = summary.get("best_eval") or {}
    fig: dict[str, Any] = {
        "best_return": best.get("mean_return"),
        "best_step": best.get("step"),
        "last_return": None,
        "last_step": None,
        "last_success_rate": None,
        "timesteps": summary.get("timesteps"),
        "wall_s": summary.get("wall_s"),
    }
    npz = d / "eval" / "evaluations.npz"
    if npz.is_file():
        with np.load(npz) as e:
            if len(e["results"]):
                fig["last_return"] = float(np.mean(e["results"][-1]))
                fig["last_step"] = int(e["timesteps"][-1])
                if "successes" in e.files and len(e["successes"]) == len(e["results"]):
                    fig["last_success_rate"] = float(np.mean(e["successes"][-1]))
    return fig


def _run_one(job: dict[str, Any]) -> dict[str, Any]:
    """One run (a job of :func:`slungenv.dist.run_jobs`): clear a partial folder, train, return
    the run's figures. Module-level so that worker processes and Ray can import it."""
    from train.trainer import train

    d = Path(job["dir"])
    if d.exists():  # unfinished (the driver skips finished runs), or a retried Ray task
        shutil.rmtree(d)
    argv, sys.argv = sys.argv, list(job["argv"])  # config.yml records the sweep's command
    try:
        summary = train(TrainConfig.from_dict(job["config"]))
    except Exception as exc:  # not a usage error: the run itself failed
        raise RunFailed(f"run {job['label']} failed: {type(exc).__name__}: {exc}") from exc
    finally:
        sys.argv = argv
    if summary["interrupted"]:
        raise SweepInterrupted(f"run {job['label']} was interrupted")
    return run_figures(d)


# ---------------------------------------------------------------------------- summary
STAT_KEYS = ("n", "mean", "std", "min", "max", "iqm", "iqm_lo", "iqm_hi")
"""Across-seed statistics of a sweep configuration (:func:`stats`)."""


def stats(values: list[Any]) -> dict[str, Any]:
    """``n``, ``mean``, ``std`` (population, ddof=0), ``min``, ``max`` of the non-null values,
    and the field's reference aggregate (rliable): the interquartile mean with its 95 %
    stratified-bootstrap interval ``iqm_lo``, ``iqm_hi`` (:mod:`slungenv.stats`, 2000
    resamples, seeded); all None but ``n`` when there are none."""
    from slungenv.stats import iqm_with_ci

    v = [float(x) for x in values if x is not None]
    if not v:
        return {k: (0 if k == "n" else None) for k in STAT_KEYS}
    a = np.asarray(v)
    q = iqm_with_ci(v)
    return {
        "n": len(v),
        "mean": float(a.mean()),
        "std": float(a.std()),
        "min": float(a.min()),
        "max": float(a.max()),
        "iqm": q["iqm"],
        "iqm_lo": q["ci"][0],
        "iqm_hi": q["ci"][1],
    }


def summarize(config: Mapping[str, Any], runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per configuration: name, overrides, seeds, per-seed runs (seed, folder relative
    to OUT, figures) and across-seed statistics per :data:`METRICS`."""
    out = []
    for name, over in config["grid"].items():
        mine = [r for r in runs if r["name"] == name]
        per_seed = [{"seed": r["seed"], "dir": r["label"], **r["figures"]} for r in mine]
        out.append(
            {
                "name": name,
                "overrides": over,
                "seeds": [r["seed"] for r in mine],
                "runs": per_seed,
                "stats": {m: stats([r[m] for r in per_seed]) for m in METRICS},
            }
        )
    return out


def _csv_text(configs: list[dict[str, Any]], seeds: list[int]) -> str:
    header = ["config", "overrides", "seeds"]
    for m in METRICS:
        header += [f"{m}_{s}" for s in STAT_KEYS]
        header += [f"{m}_seed{k}" for k in seeds]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for c in configs:
        row: list[Any] = [c["name"], json.dumps(c["overrides"], sort_keys=True)]
        row.append(" ".join(str(s) for s in c["seeds"]))
        by_seed = {r["seed"]: r for r in c["runs"]}
        for m in METRICS:
            st = c["stats"][m]
            row += ["" if st[s] is None else repr(st[s]) for s in STAT_KEYS]
            row += ["" if by_seed[k][m] is None else repr(by_seed[k][m]) for k in seeds]
        w.writerow(row)
    return buf.getvalue()


# ---------------------------------------------------------------------------- API
def _default_command() -> str:
    from train.trainer import command_line

    return command_line()


def run_sweep(
    config: Mapping[str, Any] | str | Path,
    out: str | Path,
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | bool | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Run the sweep ``config`` (a mapping, or the path of its YAML file) into ``out``.

    Everything is checked first (config, every run's configuration, backend, ``out``, finished
    runs with another configuration): ValueError (ImportError for ``ray`` without Ray) before
    any run. Finished runs are skipped, the others run on ``backend`` (:mod:`slungenv.dist`),
    then ``out/sweep.json`` and ``out/sweep.csv`` are written.

    Args:
        progress: None prints ``done/total`` to stderr after each run; a callable gets
            ``(done, total)`` instead; False: silent.
        command: recorded in ``sweep.json`` (default: this process's command line).

    Returns:
        ``sweep.json``'s content plus ``out``, ``ran`` and ``skipped`` (run labels
        ``name/seed<k>``).
    """
    from slungenv.dist import check_backend, run_jobs

    cfg = load_config(config) if isinstance(config, (str, Path)) else check_config(config)
    check_backend(backend, address, workers)
    runs = plan(cfg, out)
    out = check_out_dir(Path(out).resolve(), "--out")
    status = {r["label"]: run_status(r) for r in runs}
    differ = {k: why for k, (s, why) in status.items() if s == "differs"}
    if differ:
        lines = "; ".join(f"{k} ({why})" for k, why in differ.items())
        raise ValueError(
            f"{out} holds finished runs with another configuration: {lines}; use another "
            "--out or delete those runs"
        )
    skipped = [r["label"] for r in runs if status[r["label"]][0] == "finished"]
    todo = [r for r in runs if status[r["label"]][0] != "finished"]

    def say(msg: str) -> None:
        if progress is None or progress is True:
            print(f"sweep: {msg}", file=sys.stderr, flush=True)

    say(
        f"{len(runs)} runs ({len(cfg['grid'])} configurations x {len(cfg['seeds'])} seeds) "
        f"into {out}; {len(todo)} to run, {len(skipped)} finished and skipped"
        + (f": {', '.join(skipped)}" if skipped else "")
    )
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if callable(progress):
            progress(done, len(todo))
        else:
            say(f"{done}/{len(todo)} runs finished")

    argv = list(sys.argv)
    jobs = [
        {"label": r["label"], "dir": r["dir"], "config": r["config"], "argv": argv} for r in todo
    ]
    results = run_jobs(
        _run_one, jobs, backend=backend, address=address, workers=workers, progress=tick
    )
    fresh = dict(zip((r["label"] for r in todo), results, strict=True))
    for r in runs:
        r["figures"] = fresh[r["label"]] if r["label"] in fresh else run_figures(r["dir"])

    doc = {
        "config": cfg,
        "command": command if command is not None else _default_command(),
        "provenance": provenance(),
        "metrics": list(METRICS),
        "configs": summarize(cfg, runs),
    }
    atomic_write(out / "sweep.json", lambda fh: fh.write(json.dumps(doc, indent=2) + "\n"))
    csv_text = _csv_text(doc["configs"], cfg["seeds"])
    atomic_write(out / "sweep.csv", lambda fh: fh.write(csv_text))
    say(f"wrote {out / 'sweep.json'} and {out / 'sweep.csv'}")
    return {**doc, "out": str(out), "ran": [r["label"] for r in todo], "skipped": skipped}


# ---------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m train sweep",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", required=True, help="sweep YAML file (format above)")
    p.add_argument("--out", required=True, help="sweep folder, e.g. runs/sweep_lr")
    p.add_argument("--backend", default="local", choices=("local", "ray"))
    p.add_argument(
        "--address", help="Ray cluster to join (auto, HOST:PORT, ray://HOST:10001; backend ray)"
    )
    p.add_argument(
        "--workers",
        type=int,
        help="local: processes (default 1: here, in turn); ray: CPUs of the local instance",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = run_sweep(
            args.config, args.out, backend=args.backend, address=args.address, workers=args.workers
        )
    except (ValueError, TypeError, FileNotFoundError, ImportError) as exc:
        parser.print_usage(sys.stderr)
        print(f"python -m train sweep: error: {exc}", file=sys.stderr)
        return 2
    except (RunFailed, KeyboardInterrupt) as exc:
        why = str(exc) or "interrupted"
        print(f"python -m train sweep: {why}; rerun the command to continue", file=sys.stderr)
        return 1
    for c in result["configs"]:
        st = c["stats"]["best_return"]
        line = f"{c['name']}: best eval return "
        if st["n"]:
            line += f"{st['mean']:.3f} +- {st['std']:.3f} (n={st['n']})"
        else:
            line += "- (no evaluation)"
        print(line)
    print(f"{len(result['ran'])} run, {len(result['skipped'])} skipped -> {result['out']}")
    return 0


__all__ = [
    "KEYS",
    "METRICS",
    "RUN_FIELDS",
    "RunFailed",
    "SweepInterrupted",
    "check_config",
    "load_config",
    "main",
    "plan",
    "run_figures",
    "run_status",
    "run_sweep",
    "stats",
    "summarize",
]
