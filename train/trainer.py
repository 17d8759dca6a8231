"""Training runs: vector envs, the SB3 model, callbacks, checkpoints, resume.

A run directory (``--out``) ends up holding::

    config.yml                      the full resolved configuration (+ versions, command, git)
    model.zip, model_vecnormalize.pkl              the final model and its statistics
    best_model.zip, best_model_vecnormalize.pkl    best by evaluation return
    eval/evaluations.npz            periodic evaluation (SB3 EvalCallback format)
    checkpoints/last.zip, last_vecnormalize.pkl, last_replay_buffer.pkl   for --resume
    checkpoints/model_<N>_steps.zip                periodic snapshots (model only)
    monitor/*.monitor.csv           training episodes (return, length, time)
    logs/progress.csv, logs/events.out.tfevents.*  SB3 logger (CSV, TensorBoard)
    summary.json                    steps, wall time (and by phase: rollouts, updates,
                                    evaluations), steps/s, best evaluation

Seeds: the algorithm gets ``seed``, training env ``i`` gets ``seed + i`` and the evaluation
env ``seed + EVAL_SEED_OFFSET`` (reseeded before every evaluation, so each evaluation runs the
same episodes), so evaluation episodes never repeat training ones. ``config.yml`` records
these ranges (``meta.seeds``, with those of earlier starts and of ``init_from``), which the
published evaluation checks its test episodes against (:mod:`slungenv.protocol`).
"""

from __future__ import annotations

import copy
import json
import os
import sys
import time
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from slungenv.files import atomic_write
from slungenv.protocol import EVAL_SEED_OFFSET, checkpoint_seeds, resume_seed, run_seeds
from slungenv.provenance import git_state, provenance
from train.config import ACTIVATIONS, TrainConfig


def make_env(env_id: str, **env_kwargs: Any) -> Any:
    """``gym.make`` after registering slungenv's ids (also in SubprocVecEnv workers, which
    start from a fresh interpreter); ``randomization={quantity: [lo, hi]}`` randomises only
    those quantities (:func:`slungenv.evaluate.make_env`)."""
    from slungenv.evaluate import make_env as _make

    return _make(env_id, **env_kwargs)


def hover_command(cfg: TrainConfig) -> np.ndarray:
    """The normalised action of ``cfg``'s env that commands hover thrust and nothing else (the
    nominal vehicle's; :func:`slungenv.envs.timing.hover_action`)."""
    from slungenv.envs.timing import hover_action

    env = make_env(cfg.env_id, **cfg.env_kwargs)
    try:
        return np.asarray(hover_action(env), dtype=float)
    finally:
        env.close()


def linear_schedule(initial: float) -> Callable[[float], float]:
    """``progress_remaining -> progress_remaining * initial`` (1 at the start, 0 at the end)."""

    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial

    schedule.initial = initial  # type: ignore[attr-defined]
    return schedule


def _convert_schedule(name: str, v: Any) -> Any:
    if isinstance(v, str) and v.startswith("lin_"):
        try:
            return linear_schedule(float(v[4:]))
        except ValueError:
            raise ValueError(f"{name}: bad linear schedule {v!r} (want lin_<number>)") from None
    return v


def sb3_kwargs(cfg: TrainConfig, action_dim: int) -> dict[str, Any]:
    """The algorithm's constructor arguments: YAML values turned into SB3 objects."""
    from torch import nn

    kw = dict(cfg.algo_kwargs)
    for name in ("learning_rate", "clip_range", "clip_range_vf"):
        if name in kw:
            kw[name] = _convert_schedule(name, kw[name])
    pk = dict(kw.get("policy_kwargs") or {})
    if "activation_fn" in pk:
        act = pk["activation_fn"]
        if act not in ACTIVATIONS:
            raise ValueError(
                f"policy_kwargs.activation_fn must be one of {ACTIVATIONS}, got {act!r}"
            )
        pk["activation_fn"] = {
            "relu": nn.ReLU,
            "tanh": nn.Tanh,
            "elu": nn.ELU,
            "leaky_relu": nn.LeakyReLU,
            "gelu": nn.GELU,
            "silu": nn.SiLU,
        }[act]
    if pk:
        kw["policy_kwargs"] = pk
    if isinstance(kw.get("train_freq"), list):
        kw["train_freq"] = tuple(kw["train_freq"])
    if cfg.noise_type is not None:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        cls = NormalActionNoise if cfg.noise_type == "normal" else OrnsteinUhlenbeckActionNoise
        kw["action_noise"] = cls(
            mean=np.zeros(action_dim), sigma=float(cfg.noise_std) * np.ones(action_dim)
        )
    return kw


TRAINING_ONLY_ENV_KEYS = ("task_pool", "task_pool_seed")
"""``env_kwargs`` the periodic evaluation leaves out unless ``eval_env_kwargs`` sets them: a
task pool is the training's, and selection flies its seeds' own tasks (the held-out protocol,
:mod:`slungenv.protocol`)."""


def eval_env_kwargs(cfg: TrainConfig) -> dict[str, Any]:
    """The periodic evaluation env's arguments: ``env_kwargs`` without
    :data:`TRAINING_ONLY_ENV_KEYS`, then ``eval_env_kwargs`` over them."""
    base = {k: v for k, v in cfg.env_kwargs.items() if k not in TRAINING_ONLY_ENV_KEYS}
    return {**base, **cfg.eval_env_kwargs}


def build_vec_env(
    cfg: TrainConfig,
    n_envs: int,
    seed: int,
    monitor_dir: str | None,
    normalize_training: bool,
    subproc: bool,
    wrap_normalize: bool = True,
    append_monitor: bool = False,
    env_kwargs: dict[str, Any] | None = None,
) -> Any:
    """Monitored vector env, frame-stacked if configured (:func:`stack_frames`), then
    VecNormalize-wrapped if configured.

    ``cfg.vec_env``: ``"native"`` (default) is slungenv's own vector env
    (:class:`~slungenv.envs.vector.SlungVectorEnv` through its SB3 adapter, with ``VecMonitor``;
    with ``subproc`` its worlds are split over up to one process per CPU, which does not change
    any number); ``"subproc"`` / ``"dummy"`` are SB3's ``SubprocVecEnv`` (one process per env,
    when ``subproc``) / ``DummyVecEnv`` around single monitored envs. All three give the same
    episodes for the same seed: world ``i`` is reset with ``seed + i`` first, then unseeded.

    ``normalize_training=False`` makes an evaluation env: statistics frozen (the training env's
    are copied in before each evaluation) and rewards left raw. ``wrap_normalize=False`` leaves
    the wrapper off (a resumed run loads its saved one); ``append_monitor`` continues the
    monitor files instead of overwriting them. ``env_kwargs`` replaces ``cfg.env_kwargs``.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    kwargs = dict(cfg.env_kwargs if env_kwargs is None else env_kwargs)
    if cfg.vec_env == "native":
        venv = _native_vec_env(
            cfg.env_id, n_envs, seed, monitor_dir, subproc, append_monitor, kwargs
        )
        return _normalize(cfg, stack_frames(cfg, venv), normalize_training, wrap_normalize)

    def factory(**kw: Any) -> Any:
        return make_env(cfg.env_id, **kw)

    use_subproc = subproc and n_envs > 1 and cfg.vec_env == "subproc"
    venv = make_vec_env(
        factory,
        n_envs=n_envs,
        seed=seed,
        monitor_dir=monitor_dir,
        env_kwargs=kwargs,
        vec_env_cls=SubprocVecEnv if use_subproc else DummyVecEnv,
        vec_env_kwargs={"start_method": "forkserver"} if use_subproc else None,
        monitor_kwargs={"override_existing": not append_monitor},
    )
    return _normalize(cfg, stack_frames(cfg, venv), normalize_training, wrap_normalize)


def _normalize(cfg: TrainConfig, venv: Any, training: bool, wrap: bool) -> Any:
    from stable_baselines3.common.vec_env import VecNormalize

    if cfg.normalize is None or not wrap:
        return venv
    nkw = {"gamma": cfg.algo_kwargs.get("gamma", 0.99), **cfg.normalize}
    if not training:
        nkw["norm_reward"] = False
    return VecNormalize(venv, training=training, **nkw)


def _native_vec_env(
    env_id: str,
    n_envs: int,
    seed: int,
    monitor_dir: str | None,
    processes: bool,
    append_monitor: bool,
    env_kwargs: dict[str, Any],
) -> Any:
    """slungenv's vector env for SB3, seeded like ``make_vec_env`` and monitored."""
    from gymnasium.vector import AutoresetMode
    from stable_baselines3.common.monitor import ResultsWriter
    from stable_baselines3.common.vec_env import VecMonitor

    from slungenv.envs.vector import SB3VecEnv, SlungVectorEnv

    if not env_id.startswith("slungenv/"):
        raise ValueError(f"vec_env='native' needs a slungenv id, got {env_id!r}")
    workers = min(n_envs, os.cpu_count() or 1) if processes else 1
    venv = SB3VecEnv(
        SlungVectorEnv(
            n_envs,
            env_id=env_id,
            autoreset_mode=AutoresetMode.SAME_STEP,
            workers=workers,
            **env_kwargs,
        )
    )
    venv.seed(seed)
    venv = VecMonitor(venv)
    if monitor_dir is not None:
        venv.results_writer = ResultsWriter(
            os.path.join(monitor_dir, "vec"),
            header={"t_start": venv.t_start, "env_id": env_id},
            override_existing=not append_monitor,
        )
    return venv


def stack_frames(cfg: TrainConfig, venv: Any) -> Any:
    """``venv`` with ``cfg.frame_stack`` raw observations stacked, oldest first, zeros before an
    episode's first (SB3's ``VecFrameStack``). It goes inside VecNormalize: SB3's off-policy
    algorithms store ``VecNormalize.get_original_obs()`` in the replay buffer, which must be the
    stacked observation; :class:`baselines.sb3.SB3Policy` stacks, then normalises, the same."""
    if cfg.frame_stack == 1:
        return venv
    from stable_baselines3.common.vec_env import VecFrameStack

    return VecFrameStack(venv, n_stack=cfg.frame_stack, channels_order="last")


def command_line() -> str:
    argv = list(sys.argv)
    if argv and argv[0].endswith(os.path.join("train", "__main__.py")):
        argv[0] = "-m train"
    return " ".join(["python", *argv])


def write_config(cfg: TrainConfig, out: Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``config.yml``: the configuration plus provenance (versions, command, git)."""
    doc = cfg.to_dict()
    doc["meta"] = {
        "written": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": command_line(),
        **provenance(),
        "cpu_count": os.cpu_count(),
        **(extra or {}),
    }
    path = out / "config.yml"
    with open(path, "w") as fh:
        yaml.safe_dump(doc, fh, sort_keys=False)
    return path


def read_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` stored in ``run_dir/config.yml`` (provenance dropped), with
    ``out`` = ``run_dir``: a run folder that was copied or moved resumes where it is now, not
    in the folder it was started in."""
    path = Path(run_dir) / "config.yml"
    if not path.is_file():
        raise FileNotFoundError(f"no config.yml in {run_dir} (not a run directory?)")
    with open(path) as fh:
        doc = yaml.safe_load(fh) or {}
    doc.pop("meta", None)
    doc["out"] = str(run_dir)
    return TrainConfig.from_dict(doc)


def _make_callbacks(
    cfg: TrainConfig, out: Path, train_env: Any, eval_env: Any | None
) -> tuple[list, Any]:
    """The run's callbacks and, among them, its :class:`~train.callbacks.WallTime`."""
    from train.callbacks import FreezeActor, LastCheckpoint, RunEval, WallTime

    cbs: list = [LastCheckpoint(out / "checkpoints", every=cfg.checkpoint_freq, n_envs=cfg.n_envs)]
    if cfg.actor_warmup > 0:
        cbs.append(FreezeActor(cfg.actor_warmup))
    run_eval = None
    if eval_env is not None:
        run_eval = RunEval(
            eval_env,
            out,
            n_eval_episodes=cfg.eval_episodes,
            eval_freq=max(cfg.eval_freq // cfg.n_envs, 1),
            seed=cfg.seed + EVAL_SEED_OFFSET,
        )
        cbs.append(run_eval)
    clock = WallTime(run_eval)
    return [clock, *cbs], clock


def _logger(out: Path) -> Any:
    from stable_baselines3.common.logger import configure

    formats = ["csv", "log"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        print(
            "train: tensorboard is not installed, logging CSV only (pip install tensorboard)",
            file=sys.stderr,
        )
    return configure(str(out / "logs"), formats)


def train(cfg: TrainConfig, resume: bool = False) -> dict[str, Any]:
    """Train (or resume) the run described by ``cfg``; returns the run summary.

    A fresh run refuses a directory that already holds a model or checkpoint (resume it or
    pick another ``out``). A resumed run loads ``checkpoints/last*`` (model, VecNormalize
    statistics, replay buffer) and trains on to ``cfg.timesteps`` total steps; its
    evaluation history continues in the same file.
    """
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines.sb3 import algo_class, init_policy_mean, init_residual_policy

    cls = algo_class(cfg.algo)
    check_algo_kwargs(cls, cfg.algo_kwargs)
    out = Path(cfg.out)
    ckpt = out / "checkpoints" / "last.zip"
    if not resume and (ckpt.exists() or (out / "model.zip").exists()):
        raise ValueError(f"{out} already holds a run; use --resume or another --out")
    if resume and not ckpt.exists():
        raise FileNotFoundError(f"cannot resume: no checkpoint {ckpt}")
    if cfg.init_from is not None and not resume and not Path(cfg.init_from).is_file():
        raise FileNotFoundError(f"init_from: no model at {cfg.init_from}")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    (out / "monitor").mkdir(exist_ok=True)

    done = _checkpoint_step(out) if resume else 0
    # A resumed run seeds its envs past the steps done (not the first episodes again), outside
    # the selection and test ranges (slungenv.protocol.resume_seed).
    train_env = build_vec_env(
        cfg,
        cfg.n_envs,
        resume_seed(cfg.seed, done, cfg.n_envs) if done else cfg.seed,
        str(out / "monitor"),
        normalize_training=True,
        subproc=True,
        wrap_normalize=not resume,
        append_monitor=resume,
    )
    eval_env = None
    if cfg.eval_freq > 0:
        eval_env = build_vec_env(
            cfg,
            1,
            cfg.seed + EVAL_SEED_OFFSET,
            None,
            normalize_training=False,
            subproc=False,
            env_kwargs=eval_env_kwargs(cfg),
        )
    action_dim = int(np.prod(train_env.action_space.shape))
    if resume:
        if cfg.normalize is not None:
            stats = out / "checkpoints" / "last_vecnormalize.pkl"
            train_env = VecNormalize.load(str(stats), train_env)
            train_env.training = True
        model = cls.load(
            str(ckpt), env=train_env, device=cfg.device, custom_objects=_custom_objects(cfg)
        )
        buf = out / "checkpoints" / "last_replay_buffer.pkl"
        if hasattr(model, "load_replay_buffer") and buf.exists():
            model.load_replay_buffer(str(buf))
    else:
        model = cls(
            cfg.policy,
            train_env,
            seed=cfg.seed,
            device=cfg.device,
            verbose=0,
            **sb3_kwargs(cfg, action_dim),
        )
        if cfg.init_from is not None:
            _init_from(model, cfg)
        elif cfg.residual:
            init_residual_policy(model, cfg.residual_log_std)
        elif cfg.hover_init:
            init_policy_mean(model, hover_command(cfg))
    model.set_logger(_logger(out))
    seeds = _seeds(cfg, out, done, resume)
    write_config(cfg, out, {"resumed_from_step": done, **seeds} if resume else seeds)

    remaining = cfg.timesteps - done
    t0 = time.perf_counter()
    interrupted = False
    _sigterm_as_interrupt()
    callbacks, clock = _make_callbacks(cfg, out, train_env, eval_env)
    if remaining > 0:
        try:
            model.learn(
                total_timesteps=remaining,
                callback=callbacks,
                progress_bar=cfg.progress_bar,
                reset_num_timesteps=not resume,
                tb_log_name="run",
            )
        except KeyboardInterrupt:
            interrupted = True
    wall = time.perf_counter() - t0
    split = clock.split()  # before the saving below (an interrupted run's phase is still open)
    from train.callbacks import save_run_state

    save_run_state(model, out / "checkpoints", "last", replay_buffer=True)
    if not interrupted:
        model.save(str(out / "model.zip"))
        vn = model.get_vec_normalize_env()
        if vn is not None:
            vn.save(str(out / "model_vecnormalize.pkl"))
    summary = _summary(out, model, wall, done, interrupted, split)
    train_env.close()
    if eval_env is not None:
        eval_env.close()
    model.logger.close()  # its CSV / log / TensorBoard files (else closed only at collection)
    return summary


def _seeds(cfg: TrainConfig, out: Path, done: int, resume: bool) -> dict[str, Any]:
    """``{"seeds": ...}`` for ``meta``: the reset seeds this run trains and selects on
    (:mod:`slungenv.protocol`), with those of its earlier starts and of its ``init_from``."""
    previous = parent = None
    if resume:
        old = yaml.safe_load((out / "config.yml").read_text()) or {}
        previous = checkpoint_seeds(old)
    elif cfg.init_from is not None:
        pcfg = Path(cfg.init_from).parent / "config.yml"
        if pcfg.is_file():
            parent = checkpoint_seeds(yaml.safe_load(pcfg.read_text()) or {})
        else:
            print(
                f"train: {pcfg} not found: the seeds {cfg.init_from} was trained and selected "
                "on are unknown and not recorded",
                file=sys.stderr,
            )
    return {
        "seeds": run_seeds(
            cfg.seed, cfg.n_envs, cfg.eval_freq > 0, done, previous=previous, parent=parent
        )
    }


def _init_from(model: Any, cfg: TrainConfig) -> None:
    """Start ``model`` from the weights of ``cfg.init_from`` and the training env's observation
    normalisation from the statistics saved beside it (the return statistics start afresh: the
    reward may be another). The spaces must match."""
    import pickle

    from baselines.sb3 import algo_class, vecnormalize_path

    src = algo_class(cfg.algo).load(cfg.init_from, device=cfg.device)
    for name in ("observation_space", "action_space"):
        a, b = getattr(src, name), getattr(model, name)
        if a.shape != b.shape:
            raise ValueError(
                f"init_from {cfg.init_from}: its {name} has shape {a.shape}, this run's {b.shape}"
            )
    model.policy.load_state_dict(src.policy.state_dict())
    stats = vecnormalize_path(Path(cfg.init_from))
    vn = model.get_vec_normalize_env()
    if vn is not None and vn.norm_obs and stats.is_file():
        with open(stats, "rb") as fh:
            saved = pickle.load(fh)
        if getattr(saved, "norm_obs", False):
            vn.obs_rms = copy.deepcopy(saved.obs_rms)


def _sigterm_as_interrupt() -> None:
    """Let ``kill PID`` stop a run like Ctrl-C: last checkpoint and summary still written."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def check_algo_kwargs(cls: type, kwargs: dict[str, Any]) -> None:
    """Unknown constructor arguments -> ValueError before anything is built or written."""
    import inspect

    # seed, device and verbosity come from the run config, not the YAML entry.
    valid = set(inspect.signature(cls.__init__).parameters) - {
        "self",
        "policy",
        "env",
        "seed",
        "device",
        "verbose",
        "tensorboard_log",
        "_init_setup_model",
    }
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise ValueError(
            f"unknown {cls.__name__} hyperparameters {unknown}; valid: {sorted(valid)}"
        )


def _checkpoint_step(out: Path) -> int:
    """Env steps done at the last checkpoint (``checkpoints/last.json``)."""
    path = out / "checkpoints" / "last.json"
    if not path.is_file():
        raise FileNotFoundError(f"cannot resume: no {path}")
    return int(json.loads(path.read_text())["num_timesteps"])


def _custom_objects(cfg: TrainConfig) -> dict[str, Any]:
    """Objects to rebuild instead of unpickling (schedules are closures)."""
    kw = sb3_kwargs(cfg, 1)
    return {k: kw[k] for k in ("learning_rate", "clip_range") if k in kw}


def _summary(
    out: Path,
    model: Any,
    wall: float,
    start_step: int,
    interrupted: bool,
    split: dict[str, float],
) -> dict[str, Any]:
    path = out / "summary.json"
    prev: dict[str, Any] = {}
    if path.is_file():
        prev = json.loads(path.read_text())
    steps = int(model.num_timesteps)
    segments = prev.get("segments", []) + [
        {
            "from_step": start_step,
            "to_step": steps,
            "wall_s": round(wall, 2),
            # the wall time by phase (train.callbacks.WallTime); the rest: set-up and saving
            "time_split": split,
            "interrupted": interrupted,
            "git": git_state(),
        }
    ]
    total_wall = sum(s["wall_s"] for s in segments)
    splits = [s["time_split"] for s in segments if "time_split" in s]
    best = None
    npz = out / "eval" / "evaluations.npz"
    if npz.is_file():
        with np.load(npz) as d:
            if len(d["results"]):
                means = d["results"].mean(axis=1)
                i = int(np.argmax(means))
                best = {"step": int(d["timesteps"][i]), "mean_return": float(means[i])}
    summary = {
        "timesteps": steps,
        "wall_s": round(total_wall, 2),
        "steps_per_s": round(steps / total_wall, 1) if total_wall > 0 else None,
        # summed over the segments that recorded one, with their wall time (segments of a run
        # started before the split was recorded have none)
        "time_split": {
            "wall_s": round(sum(s["wall_s"] for s in segments if "time_split" in s), 2),
            **{k: round(sum(t[k] for t in splits), 2) for k in splits[0]},
        }
        if splits
        else None,
        "best_eval": best,
        "interrupted": interrupted,
        "segments": segments,
        "provenance": provenance(),  # of the last segment; each segment keeps its commit
    }
    atomic_write(path, lambda fh: fh.write(json.dumps(summary, indent=2) + "\n"))
    return summary


__all__ = [
    "EVAL_SEED_OFFSET",
    "build_vec_env",
    "check_algo_kwargs",
    "command_line",
    "linear_schedule",
    "make_env",
    "read_config",
    "sb3_kwargs",
    "train",
    "write_config",
]
