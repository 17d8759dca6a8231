"""Stable-baselines3 checkpoints as policies, and the residual-policy initialisation.

A checkpoint is a directory written by ``python -m train`` (or a committed copy of one under
``baselines/checkpoints/``)::

    model.zip                      SB3 model (PPO / SAC / TD3), loadable with ``SAC.load`` etc.
    model_vecnormalize.pkl         VecNormalize statistics, when the run normalised observations
    best_model.zip                 best model by evaluation return (optional)
    best_model_vecnormalize.pkl    the statistics that went with it (optional)
    config.yml                     the full training configuration (env id, env kwargs, ...)

:class:`SB3Policy` bundles a model with its observation statistics and configuration behind
the same ``predict(obs, state=None, episode_start=None, deterministic=True)`` interface as the
expert and the payload-unaware baseline, so evaluation code never needs to know which it got.
"""

from __future__ import annotations

import pickle
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ALGO_NAMES = ("ppo", "sac", "td3")


def vecnormalize_path(model_path: str | Path) -> Path:
    """The statistics file that belongs to a model file: ``<stem>_vecnormalize.pkl``."""
    p = Path(model_path)
    return p.with_name(f"{p.stem}_vecnormalize.pkl")


def algo_class(name: str) -> Any:
    from stable_baselines3 import PPO, SAC, TD3

    classes = {"ppo": PPO, "sac": SAC, "td3": TD3}
    if name not in classes:
        raise ValueError(f"algo must be one of {ALGO_NAMES}, got {name!r}")
    return classes[name]


def _detect_algo(path: Path) -> str:
    """The algorithm of an SB3 zip, from the policy class it stores (no config needed)."""
    import json

    with zipfile.ZipFile(path) as zf:
        raw = zf.read("data")
    try:
        data = json.loads(raw.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(
            f"SB3 model {str(path)!r}: its 'data' member is not JSON ({exc})"
        ) from None
    if not isinstance(data, dict):
        raise ValueError(f"SB3 model {str(path)!r}: its 'data' member is not a JSON object")
    policy = (
        str(data.get("policy_class", {}).get(":type:", ""))
        + " "
        + str(data.get("policy_class", {}).get("__module__", ""))
    )
    for name in ("sac", "td3"):
        if f"stable_baselines3.{name}." in policy:
            return name
    if "stable_baselines3.common.policies" in policy or "ppo" in policy:
        return "ppo"
    raise ValueError(f"cannot tell the algorithm of {path}; pass algo= explicitly")


# What SB3's load raises on a damaged zip (it asserts, or fails while unpickling or in torch).
_LOAD_ERRORS = (
    AssertionError,
    EOFError,
    KeyError,
    OSError,
    RuntimeError,
    TypeError,
    ValueError,
    pickle.UnpicklingError,
    zipfile.BadZipFile,
)


def _yaml_problem(exc: Exception) -> str:
    """A YAML error as ``problem (line L, column C)``, without PyYAML's multi-line layout."""
    mark = getattr(exc, "problem_mark", None)
    what = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f"{what} (line {mark.line + 1}, column {mark.column + 1})" if mark else what


def read_config(path: str | Path) -> dict[str, Any]:
    """A run's ``config.yml`` as a dict; ValueError naming the file when it is not UTF-8, not
    YAML, not a mapping, or its ``algo`` / ``env_kwargs`` / ``frame_stack`` have the wrong
    type."""
    from slungenv.files import read_text

    p = Path(path)
    try:
        cfg = yaml.safe_load(read_text(p, "checkpoint config"))
    except yaml.YAMLError as exc:
        raise ValueError(
            f"checkpoint config {str(p)!r} is not valid YAML: {_yaml_problem(exc)}"
        ) from None
    if cfg is None:
        return {}
    if not isinstance(cfg, dict):
        raise ValueError(
            f"checkpoint config {str(p)!r} must be a mapping (algo, env_kwargs, ...), "
            f"got {type(cfg).__name__}"
        )
    checks = (
        ("algo", str, "a name"),
        ("env_kwargs", dict, "a mapping"),
        ("frame_stack", int, "an integer >= 1"),
    )
    for key, typ, want in checks:
        v = cfg.get(key)
        bad = v is not None and (not isinstance(v, typ) or isinstance(v, bool))
        if bad or (key == "frame_stack" and v is not None and v < 1):
            raise ValueError(f"checkpoint config {str(p)!r}: {key} must be {want}, got {v!r}")
    return cfg


def _check_model_zip(path: Path) -> None:
    """ValueError naming ``path`` unless it is a whole zip with SB3's ``data`` and
    ``policy.pth`` members (SB3's own errors on a damaged zip do not say what is wrong)."""
    what = f"SB3 model {str(path)!r}"
    if path.stat().st_size == 0:
        raise ValueError(f"{what} is empty")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()  # reads every member: bad CRCs and truncated data
            names = set(zf.namelist())
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{what} is not a zip file or is truncated ({exc})") from None
    except (EOFError, OSError, zlib.error) as exc:
        raise ValueError(f"{what} is truncated or corrupt ({type(exc).__name__}: {exc})") from None
    if bad is not None:
        raise ValueError(f"{what} is corrupt: member {bad!r} fails its CRC check")
    missing = sorted({"data", "policy.pth"} - names)
    if missing:
        raise ValueError(
            f"{what} is truncated or not an SB3 model: no {' or '.join(map(repr, missing))} "
            "member in the zip"
        )


def _read_vecnormalize(path: Path, obs_space: Any) -> Any:
    """The VecNormalize object pickled in ``path``; ValueError naming the file when it is not
    one or its observation statistics do not fit ``obs_space``."""
    try:
        with open(path, "rb") as fh:
            vn = pickle.load(fh)
    except Exception as exc:  # noqa: BLE001 - unpickling garbage raises nearly anything
        raise ValueError(
            f"observation statistics {str(path)!r} cannot be read: {type(exc).__name__}: {exc}"
        ) from None
    if not all(hasattr(vn, a) for a in ("norm_obs", "clip_obs", "epsilon", "obs_rms")):
        raise ValueError(
            f"observation statistics {str(path)!r} hold a {type(vn).__name__}, not SB3's "
            "VecNormalize"
        )
    if vn.norm_obs:
        shape = getattr(obs_space, "shape", None)
        mean = np.shape(getattr(vn.obs_rms, "mean", None))
        if shape is not None and mean != tuple(shape):
            raise ValueError(
                f"observation statistics {str(path)!r} are for observations of shape {mean}, "
                f"the model takes {tuple(shape)}"
            )
    return vn


def _normalises_obs(normalize: Any) -> bool:
    """Whether a config's ``normalize`` entry (None, a bool or VecNormalize arguments) means
    the observations were normalised (VecNormalize's ``norm_obs`` defaults to True)."""
    if isinstance(normalize, dict):
        return bool(normalize.get("norm_obs", True))
    return bool(normalize)


class SB3Policy:
    """A trained SB3 model with its observation normalisation and training configuration.

    Build it with :meth:`load`. ``predict`` normalises the observation exactly as the
    training-time ``VecNormalize`` did (same mean, variance, epsilon and clip) and returns the
    model's action; it accepts one observation or a batch.

    Attributes:
        model: the SB3 algorithm object.
        obs_rms: running mean / variance of the observations (None without normalisation).
        clip_obs, epsilon: VecNormalize's clip and epsilon.
        config: the run's ``config.yml`` as a dict (empty if there is none).
        path: the model file.
    """

    def __init__(
        self,
        model: Any,
        obs_rms: Any | None = None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        config: dict[str, Any] | None = None,
        path: Path | None = None,
    ) -> None:
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)
        self.config = dict(config or {})
        self.path = path
        self.config_path: Path | None = None  # the config.yml it was loaded with, if any
        self.action_space = model.action_space
        # Frame stacking (``frame_stack`` in the config): the model sees the last K raw
        # observations, oldest first, zeros before an episode's first, normalised as a whole,
        # as VecNormalize(VecFrameStack(env)) builds them in training; ``observation_space``
        # is one env observation.
        self.frame_stack = int(self.config.get("frame_stack", 1) or 1)
        space = model.observation_space
        if self.frame_stack > 1:
            from gymnasium import spaces

            k, n = self.frame_stack, space.shape[-1]
            if space.shape[-1] % k:
                raise ValueError(f"model observation {space.shape} is not {k} stacked frames")
            n = n // k
            space = spaces.Box(space.low[..., -n:], space.high[..., -n:], dtype=space.dtype)
        self.observation_space = space
        self._stack: np.ndarray | None = None

    @classmethod
    def load(cls, path: str | Path, algo: str | None = None, device: str = "cpu") -> SB3Policy:
        """Load ``path`` (a model zip, or a run directory: its ``model.zip``).

        The statistics file next to the zip (:func:`vecnormalize_path`) and ``config.yml`` in
        the same directory are picked up when they exist (``config_path`` says whether one
        was). ``algo`` defaults to the config's, else it is read from the zip.

        A damaged checkpoint is a ValueError naming the file and what is wrong with it: a
        model that is not a readable SB3 zip, a ``config.yml`` that is not a YAML mapping,
        statistics that are not VecNormalize's or do not fit the model, and statistics missing
        where the config says the run normalised observations.
        """
        p = Path(path)
        if p.is_dir():
            p = p / "model.zip"
        if not p.is_file():
            raise FileNotFoundError(f"no SB3 model at {p}")
        cfg_file = p.parent / "config.yml"
        config = read_config(cfg_file) if cfg_file.is_file() else {}
        _check_model_zip(p)
        name = algo or config.get("algo") or _detect_algo(p)
        try:
            algo_cls = algo_class(name)
        except ValueError as exc:
            where = "algo=" if algo else f"'algo' of {str(cfg_file)!r}"
            raise ValueError(f"{where}: {exc}") from None
        try:
            model = algo_cls.load(str(p), device=device)
        except _LOAD_ERRORS as exc:
            raise ValueError(
                f"SB3 model {str(p)!r} cannot be loaded as {name.upper()}: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        obs_rms, clip_obs, eps = None, 10.0, 1e-8
        stats = vecnormalize_path(p)
        if stats.is_file():
            vn = _read_vecnormalize(stats, model.observation_space)
            if vn.norm_obs:
                obs_rms = vn.obs_rms
            clip_obs, eps = vn.clip_obs, vn.epsilon
        elif cfg_file.is_file() and _normalises_obs(config.get("normalize")):
            # Without the statistics the model would see raw observations: far off, silently.
            raise ValueError(
                f"{str(cfg_file)!r} says the run normalised observations, but their "
                f"statistics {str(stats)!r} are missing; copy them from the run folder"
            )
        pol = cls(model, obs_rms, clip_obs, eps, config, p)
        pol.config_path = cfg_file if cfg_file.is_file() else None
        return pol

    @property
    def env_id(self) -> str | None:
        """The env id the model was trained on (from the config)."""
        return self.config.get("env_id")

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The env arguments the model was trained with (from the config)."""
        return dict(self.config.get("env_kwargs") or {})

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """``clip((obs - mean) / sqrt(var + eps), -clip, clip)``, as VecNormalize does."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs_rms is None:
            return obs
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(
        self,
        obs: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Action(s) for an observation or a batch of them (SB3 signature)."""
        obs = np.asarray(obs)
        shape = self.observation_space.shape
        if obs.shape != shape and obs.shape[1:] != shape:
            raise ValueError(
                f"observation shape {obs.shape} does not match the model's "
                f"{shape} (or a batch of it)"
            )
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation has non-finite entries")
        if self.frame_stack > 1:
            obs = self._stacked(obs, episode_start)
        return self.model.predict(
            self.normalize(obs),
            state=state,
            episode_start=episode_start,
            deterministic=deterministic,
        )

    def _stacked(self, z: np.ndarray, episode_start: np.ndarray | None) -> np.ndarray:
        """Push raw ``z`` (one observation or a batch) into the frame buffer; rows whose
        ``episode_start`` is True (all, on the first call or a new batch size) start from zeros.
        Pass ``episode_start`` at every call, as for SB3's recurrent policies."""
        single = z.ndim == len(self.observation_space.shape)
        zb = z[None] if single else z
        n = zb.shape[-1]
        k = self.frame_stack
        buf = self._stack
        if buf is None or buf.shape[0] != zb.shape[0]:
            buf = np.zeros((zb.shape[0], k * n), dtype=np.float32)
        elif episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            buf[starts] = 0.0
        buf = np.concatenate([buf[:, n:], zb.astype(np.float32)], axis=-1)
        self._stack = buf
        return buf[0] if single else buf.copy()

    def __repr__(self) -> str:
        return f"SB3Policy({self.config.get('algo', '?')}, {self.path})"


def init_policy_mean(model: Any, mean: np.ndarray, log_std: float | None = None) -> None:
    """Make a fresh policy start at the constant action ``mean``, gradients intact.

    The layer that outputs the mean action gets zero weights and a bias that makes the
    deterministic action exactly ``mean`` whatever the observation (through the tanh squashing
    of SAC and TD3, hence ``|mean| < 1`` there); the exploration log std is set to ``log_std``
    unless None. Works for SB3 SAC (``actor.mu``, ``actor.log_std`` layers), TD3 (last Linear
    of ``actor.mu``; the target actor is re-synchronised) and PPO (``action_net``, ``log_std``
    parameter). Raises TypeError for other models, ValueError for a bad ``mean``/``log_std``.
    """
    import torch as th
    from torch import nn

    policy = model.policy
    dim = int(np.prod(model.action_space.shape))
    m = np.asarray(mean, dtype=float).reshape(-1)
    if m.shape != (dim,) or not np.all(np.isfinite(m)):
        raise ValueError(f"mean must be {dim} finite numbers, got {mean!r}")
    if log_std is not None and not np.isfinite(log_std):
        raise ValueError(f"log_std must be finite, got {log_std!r}")
    squashed = hasattr(policy, "actor")
    if squashed and not np.all(np.abs(m) < 1.0):
        raise ValueError(f"a tanh-squashed policy needs |mean| < 1, got {m.tolist()}")
    bias = th.as_tensor(np.arctanh(m) if squashed else m, dtype=th.float32)
    with th.no_grad():
        if (
            hasattr(policy, "actor")
            and hasattr(policy.actor, "log_std")
            and isinstance(policy.actor.mu, nn.Linear)
        ):  # SAC (no gSDE)
            policy.actor.mu.weight.zero_()
            policy.actor.mu.bias.copy_(bias)
            ls = policy.actor.log_std
            if log_std is not None:
                if isinstance(ls, nn.Linear):
                    ls.weight.zero_()
                    ls.bias.fill_(log_std)
                else:
                    ls.fill_(log_std)
        elif hasattr(policy, "actor") and isinstance(
            getattr(policy.actor, "mu", None), nn.Sequential
        ):  # TD3
            linears = [layer for layer in policy.actor.mu if isinstance(layer, nn.Linear)]
            linears[-1].weight.zero_()
            linears[-1].bias.copy_(bias)
            policy.actor_target.load_state_dict(policy.actor.state_dict())
        elif hasattr(policy, "action_net") and hasattr(policy, "log_std"):  # PPO / A2C
            policy.action_net.weight.zero_()
            policy.action_net.bias.copy_(bias)
            if log_std is not None:
                policy.log_std.fill_(log_std)
        else:
            raise TypeError(f"cannot initialise the policy of {type(model).__name__}")


def init_residual_policy(model: Any, log_std: float = -3.0) -> None:
    """Make a fresh policy start as "no correction": zero mean action, small exploration.

    :func:`init_policy_mean` at zero (the residual env then sends the expert's command
    unchanged) with the exploration standard deviation ``exp(log_std)``.
    """
    if not np.isfinite(log_std):
        raise ValueError(f"log_std must be finite, got {log_std!r}")
    init_policy_mean(model, np.zeros(int(np.prod(model.action_space.shape))), log_std)


__all__ = [
    "SB3Policy",
    "algo_class",
    "init_policy_mean",
    "init_residual_policy",
    "read_config",
    "vecnormalize_path",
]
