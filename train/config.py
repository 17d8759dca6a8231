"""Training configuration: YAML hyperparameters keyed by env id, command-line overrides.

The YAML files ``train/hyperparams/<algo>.yml`` follow rl-baselines3-zoo: one top-level entry
per env id, holding the algorithm's keyword arguments plus a few keys read by the trainer
itself (:data:`TRAINER_KEYS`). Differences from the zoo, for safety and clarity:

* ``policy_kwargs`` is a YAML mapping, never a Python string to ``eval``; ``activation_fn``
  names a function (``relu``, ``tanh``, ``elu``, ``leaky_relu``, ``gelu``, ``silu``);
* ``learning_rate: lin_3e-4`` is a schedule that falls linearly from 3e-4 to 0 over training;
* a ``residual:`` block inside an env's entry overrides that entry when training with
  ``--residual`` (the correction-to-the-expert action mode);
* an entry ``default`` is used for env ids that have no entry of their own.

Every value is validated when the run is set up; the resolved configuration is written next
to the model (``config.yml``) so a run can be reproduced or resumed from that file alone.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

ALGOS = ("ppo", "sac", "td3")
"""Algorithms the trainer knows (stable-baselines3 classes of the same name)."""

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
"""Where ``<algo>.yml`` lives."""

TRAINER_KEYS = (
    "n_timesteps",
    "n_envs",
    "normalize",
    "policy",
    "env_kwargs",
    "eval_env_kwargs",
    "eval_freq",
    "eval_episodes",
    "checkpoint_freq",
    "residual_log_std",
    "actor_warmup",
    "hover_init",
    "frame_stack",
    "noise_type",
    "noise_std",
)
"""Entry keys the trainer consumes; every other key goes to the algorithm's constructor.

``n_timesteps`` default budget; ``n_envs`` parallel envs; ``normalize`` false, true, or
VecNormalize keyword arguments; ``policy`` SB3 policy name; ``env_kwargs`` default env
arguments (the command line adds to them); ``eval_env_kwargs`` what the periodic evaluation's
env changes from them (e.g. the task's own release angle where training draws a range, so the
best model is chosen on the task it is scored on); ``eval_freq`` / ``checkpoint_freq`` in total env
steps; ``eval_episodes`` per evaluation; ``residual_log_std`` initial log std of a residual
policy (its mean starts at zero: see :func:`baselines.sb3.init_residual_policy`);
``actor_warmup`` env steps during which only the critic learns (SAC/TD3; the actor stays as
initialised, see :class:`train.callbacks.FreezeActor`); ``hover_init`` a from-scratch policy
starts at the action that commands hover thrust (mean layer zeroed, its bias at that action:
:func:`baselines.sb3.init_policy_mean`), so early episodes are not spent falling or climbing;
``frame_stack`` the policy sees its last K (normalised) observations, oldest first (SB3's
``VecFrameStack``; zeros before the episode's first), so it can infer what one observation does
not show, e.g. a wrong payload mass from how the vehicle answers its commands;
``noise_type`` (``normal`` or ``ornstein-uhlenbeck``) and ``noise_std``: TD3 action noise.
"""

ACTIVATIONS = ("relu", "tanh", "elu", "leaky_relu", "gelu", "silu")

VEC_ENVS = ("native", "subproc", "dummy")
"""Valid ``vec_env`` values (:func:`train.trainer.build_vec_env`)."""
"""Names ``policy_kwargs.activation_fn`` accepts (torch.nn classes of the same name)."""


def parse_value(text: str) -> Any:
    """A command-line value read as YAML: ``3`` int, ``1e-3`` float, ``true``, ``[64, 64]``,
    ``{a: 1}``; anything YAML cannot read stays a string."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    # YAML 1.1 reads "1e-3" as a string (it wants "1.0e-3"); numbers are meant here.
    if isinstance(value, str):
        try:
            f = float(value)
        except ValueError:
            return value
        return int(f) if f.is_integer() and "." not in value and "e" not in value.lower() else f
    return value


def parse_overrides(items: Sequence[str] | None) -> dict[str, Any]:
    """``["a=1", "b.c=x"]`` -> ``{"a": 1, "b": {"c": "x"}}`` (dotted keys nest).

    Raises ValueError naming an item without ``=`` or with an empty key.
    """
    out: dict[str, Any] = {}
    for item in items or ():
        if not isinstance(item, str) or "=" not in item:
            raise ValueError(f"override must look like key=value, got {item!r}")
        key, _, text = item.partition("=")
        parts = key.strip().split(".")
        if not all(parts):
            raise ValueError(f"override key must be non-empty names joined by '.', got {key!r}")
        node = out
        for p in parts[:-1]:
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ValueError(f"override {item!r} nests under {p!r}, which is already a value")
            node = child
        node[parts[-1]] = parse_value(text)
    return out


def deep_merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``update`` merged in; nested mappings merge, other values replace."""
    out = copy.deepcopy(dict(base))
    for k, v in update.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_hyperparams(
    algo: str, env_id: str, residual: bool = False, path: str | Path | None = None
) -> dict[str, Any]:
    """The YAML entry for ``env_id`` (or ``default``), with its ``residual`` block applied.

    Args:
        algo: one of :data:`ALGOS`.
        env_id: Gymnasium id, e.g. ``"slungenv/Hover-v0"``.
        residual: apply the entry's ``residual:`` block.
        path: a YAML file to read instead of ``train/hyperparams/<algo>.yml``.
    """
    check_algo(algo)
    file = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    if not file.is_file():
        raise FileNotFoundError(f"hyperparameter file {file} does not exist")
    with open(file) as fh:
        table = yaml.safe_load(fh) or {}
    if not isinstance(table, dict):
        raise ValueError(f"{file} must hold a mapping of env id -> hyperparameters")
    if env_id in table:
        entry = table[env_id]
    elif "default" in table:
        entry = table["default"]
    else:
        raise ValueError(
            f"{file} has no entry for {env_id!r} and no 'default'; entries: {sorted(table)}"
        )
    entry = copy.deepcopy(entry or {})
    if not isinstance(entry, dict):
        raise ValueError(f"{file}: entry {env_id!r} must be a mapping, got {entry!r}")
    block = entry.pop("residual", None)
    if residual and block:
        if not isinstance(block, dict):
            raise ValueError(f"{file}: {env_id!r}.residual must be a mapping, got {block!r}")
        entry = deep_merge(entry, block)
    return entry


def check_algo(algo: str) -> str:
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return algo


def _positive_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer() or v < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    return int(v)


def _nonneg_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer() or v < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    return int(v)


@dataclass
class TrainConfig:
    """Everything a run needs; ``config.yml`` is :meth:`to_dict` of this.

    Attributes:
        algo: ``ppo``, ``sac`` or ``td3``.
        env_id: Gymnasium id.
        out: run directory.
        timesteps: total env steps (over all parallel envs).
        seed: seed of the algorithm, of env ``i`` (``seed + i``) and of evaluation
            (``seed + EVAL_SEED_OFFSET``).
        residual: train a correction to the expert (``action_mode="residual"``).
        env_kwargs: arguments of ``gym.make``.
        eval_env_kwargs: overrides of ``env_kwargs`` for the periodic evaluation's env.
        algo_kwargs: arguments of the algorithm's constructor (after YAML conversion).
        policy: SB3 policy name.
        n_envs: parallel envs.
        vec_env: ``native`` (slungenv's vector env; its worlds split over up to one process
            per CPU), ``subproc`` (SB3's SubprocVecEnv, one process per env) or ``dummy``
            (SB3's DummyVecEnv); the same episodes for the same seed.
        normalize: VecNormalize arguments, or None for none.
        eval_freq: env steps between evaluations (0: none).
        eval_episodes: episodes per evaluation.
        checkpoint_freq: env steps between checkpoints (0: only at the end).
        residual_log_std: initial log std of the residual policy.
        actor_warmup: env steps before the actor's first update (off-policy algorithms).
        hover_init: start a from-scratch policy at the hover command (not with ``residual``).
        frame_stack: observations the policy sees at once, the newest last (1: just the
            current one).
        noise_type, noise_std: TD3 exploration noise (None: none).
        init_from: a model zip whose weights (and observation statistics, the
            ``*_vecnormalize.pkl`` beside it) the run starts from instead of a fresh policy:
            fine-tuning, e.g. on a sharper reward (``hover_init`` and the residual init are
            not applied then). None: a fresh policy.
        threads: torch threads.
        device: torch device.
        progress_bar: show a progress bar.
    """

    algo: str
    env_id: str
    out: str
    timesteps: int
    seed: int = 0
    residual: bool = False
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    policy: str = "MlpPolicy"
    n_envs: int = 1
    vec_env: str = "native"
    normalize: dict[str, Any] | None = None
    eval_freq: int = 10_000
    eval_episodes: int = 5
    checkpoint_freq: int = 0
    residual_log_std: float = -3.0
    actor_warmup: int = 0
    hover_init: bool = False
    frame_stack: int = 1
    noise_type: str | None = None
    noise_std: float | None = None
    init_from: str | None = None
    threads: int = 1
    device: str = "cpu"
    progress_bar: bool = True

    def __post_init__(self) -> None:
        check_algo(self.algo)
        if not isinstance(self.env_id, str) or not self.env_id:
            raise ValueError(f"env_id must be a non-empty string, got {self.env_id!r}")
        self.timesteps = _positive_int("timesteps", self.timesteps)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        self.n_envs = _positive_int("n_envs", self.n_envs)
        self.eval_freq = _nonneg_int("eval_freq", self.eval_freq)
        self.eval_episodes = _positive_int("eval_episodes", self.eval_episodes)
        self.checkpoint_freq = _nonneg_int("checkpoint_freq", self.checkpoint_freq)
        self.threads = _positive_int("threads", self.threads)
        self.actor_warmup = _nonneg_int("actor_warmup", self.actor_warmup)
        if self.actor_warmup and self.algo == "ppo":
            raise ValueError("actor_warmup needs an off-policy algorithm (sac, td3), not ppo")
        self.frame_stack = _positive_int("frame_stack", self.frame_stack)
        if not isinstance(self.hover_init, bool):
            raise TypeError(f"hover_init must be true or false, got {self.hover_init!r}")
        if self.hover_init and self.residual:
            raise ValueError("hover_init is for policies from scratch; a residual starts at zero")
        if self.init_from is not None and (
            not isinstance(self.init_from, str) or not self.init_from.endswith(".zip")
        ):
            raise ValueError(f"init_from must be the path of a model .zip, got {self.init_from!r}")
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"vec_env must be one of {VEC_ENVS}, got {self.vec_env!r}")
        if not isinstance(self.env_kwargs, dict):
            raise TypeError(f"env_kwargs must be a dict, got {type(self.env_kwargs).__name__}")
        if not isinstance(self.eval_env_kwargs, dict):
            raise TypeError(
                f"eval_env_kwargs must be a dict, got {type(self.eval_env_kwargs).__name__}"
            )
        if not isinstance(self.algo_kwargs, dict):
            raise TypeError(f"algo_kwargs must be a dict, got {type(self.algo_kwargs).__name__}")
        if self.normalize is not None and not isinstance(self.normalize, dict):
            raise TypeError(
                f"normalize must be a dict of VecNormalize arguments or None, got "
                f"{self.normalize!r}"
            )
        if not (
            isinstance(self.residual_log_std, (int, float)) and math.isfinite(self.residual_log_std)
        ):
            raise ValueError(
                f"residual_log_std must be a finite number, got {self.residual_log_std!r}"
            )
        if self.noise_type not in (None, "normal", "ornstein-uhlenbeck"):
            raise ValueError(
                f"noise_type must be 'normal', 'ornstein-uhlenbeck' or None, got "
                f"{self.noise_type!r}"
            )
        if self.noise_type is not None and not (
            isinstance(self.noise_std, (int, float)) and self.noise_std > 0
        ):
            raise ValueError(
                f"noise_std must be > 0 with noise_type {self.noise_type!r}, got {self.noise_std!r}"
            )
        if self.residual:
            mode = self.env_kwargs.get("action_mode", "residual")
            if mode != "residual":
                raise ValueError(
                    f"--residual trains action_mode='residual', but env_kwargs "
                    f"asks for action_mode={mode!r}"
                )
            self.env_kwargs["action_mode"] = "residual"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid: {sorted(known)}")
        return cls(**dict(d))


def _normalize_arg(v: Any) -> dict[str, Any] | None:
    if v is None or v is False:
        return None
    if v is True:
        return {}
    if isinstance(v, dict):
        return dict(v)
    raise ValueError(
        f"normalize must be true, false or a mapping of VecNormalize arguments, got {v!r}"
    )


def build_config(
    algo: str,
    env_id: str,
    out: str,
    timesteps: int | None = None,
    seed: int = 0,
    residual: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    hyperparams_file: str | Path | None = None,
    **trainer: Any,
) -> TrainConfig:
    """Resolve YAML entry + command-line overrides into a :class:`TrainConfig`.

    Args:
        algo, env_id, out, seed, residual: as in :class:`TrainConfig`.
        timesteps: budget; None takes the entry's ``n_timesteps``.
        env_kwargs: merged over the entry's ``env_kwargs``.
        hyperparams: merged over the entry (trainer keys and algorithm keys alike).
        hyperparams_file: YAML file to read instead of the packaged one.
        **trainer: other :class:`TrainConfig` fields (``threads``, ``vec_env``, ...); a value of
            None keeps the entry's or the default.
    """
    entry = load_hyperparams(algo, env_id, residual=residual, path=hyperparams_file)
    entry = deep_merge(entry, dict(hyperparams or {}))
    kw: dict[str, Any] = {}
    entry_env = dict(entry.pop("env_kwargs", None) or {})
    if residual:  # the entry's action mode is for learning from scratch; --residual sets its own
        entry_env.pop("action_mode", None)
        entry.pop("hover_init", None)
    env_kw = deep_merge(entry_env, dict(env_kwargs or {}))
    n_timesteps = entry.pop("n_timesteps", None)
    if timesteps is None:
        if n_timesteps is None:
            raise ValueError(
                f"no --timesteps given and the {algo} entry for {env_id!r} has no n_timesteps"
            )
        timesteps = int(float(n_timesteps))
    if "normalize" in entry:
        kw["normalize"] = _normalize_arg(entry.pop("normalize"))
    for key in TRAINER_KEYS:
        if key in entry:
            kw[key] = entry.pop(key)
    for k, v in trainer.items():
        if v is not None:
            kw[k] = v
    return TrainConfig(
        algo=algo,
        env_id=env_id,
        out=str(out),
        timesteps=int(timesteps),
        seed=seed,
        residual=residual,
        env_kwargs=env_kw,
        algo_kwargs=entry,
        **kw,
    )


__all__ = [
    "ACTIVATIONS",
    "ALGOS",
    "HYPERPARAMS_DIR",
    "TRAINER_KEYS",
    "TrainConfig",
    "build_config",
    "deep_merge",
    "load_hyperparams",
    "parse_overrides",
    "parse_value",
]
