"""Native vector env: N slungenv worlds, ``gymnasium.make_vec(..., "vector_entry_point")``.

``gymnasium.make_vec("slungenv/Hover-v0", num_envs=N, vectorization_mode="vector_entry_point",
**env_kwargs)`` returns a :class:`SlungVectorEnv`. Each world is the single env's own class
(:class:`~slungenv.envs.base.SlungEnv` subclass), so sensors, estimator, controllers, physics,
reward and termination are the single env's code: for the same seeds and actions the vector env
gives exactly (bitwise) the single env's observations, rewards, terminations and truncations
(tested). What the vector env removes is the per-world overhead of a generic vector env around
it: the wrapper stack of ``gym.make`` (checker, order enforcing, time limit), per-key info
merging of every nested info dict and the observation copies; actions are checked once for the
batch. (Planned tasks are cached process-wide by the single env, so worlds share them.)

A step is the single env's step in two halves around its physics (``SlungEnv.step_steps``,
the one step function, a generator): every world runs its step up to its control period's
compiled physics call, then the worlds' calls run as one batch
(:func:`slungenv.world.batch.run_periods`: each world's period kernel on its own MuJoCo data,
the worlds split over ``threads`` threads, outside the GIL), then every world finishes
its step (sensing, estimator, reward, observation), in world order. If a world's step
raises, the worlds already started finish theirs and are recorded, the rest are not touched,
and the error reaches the caller (a world that must be reset, DISABLED, is refused before any
world steps). The sensors and the
payload EKF stay per world and in Python: they are event-driven (camera exposures, dropouts and
outliers drawn from each world's generator, latency replay over a per-world buffer), and a
batched re-implementation would duplicate that code and its numerics. Running the single env's
code keeps the equivalence exact by construction; the price is the per-world Python cost,
which ``python -m slungenv bench`` reports against the physics-only limit.

Seeding (as Gymnasium's ``SyncVectorEnv``): ``reset(seed=s)`` resets world ``i`` with
``seed=s + i``; a list gives one seed per world; None leaves each world's generator as it is.

Autoreset (Gymnasium 1.x, ``metadata["autoreset_mode"]``, chosen by ``autoreset_mode``):

* ``NEXT_STEP`` (default): the step after a world's episode ended resets it (the action for it is
  ignored) and returns its first observation with reward 0 and both flags False;
* ``SAME_STEP``: the ending step resets the world at once, returns the new first observation and
  puts the last one in ``info["final_obs"]`` and its info in ``info["final_info"]`` (with the
  masks ``info["_final_obs"]``, ``info["_final_info"]``);
* ``DISABLED``: no automatic reset; reset ended worlds with ``reset(options={"reset_mask": m})``.

Infos (``info_mode``): ``"minimal"`` (default) gives, per world, ``t``, ``task_seed``,
``crash_reason`` and every ``reward_<term>``, plus ``metrics`` on the step that ends an episode
(with its ``_metrics`` mask), and its worlds skip building the rest
(``SlungEnv.info_detail = False``); ``"full"`` merges every key of the single env's info the way
Gymnasium's vector envs do (nested dicts become dicts of arrays), at a cost per key and world.

Processes (``workers=W``): the worlds are split into W contiguous blocks, each stepped by an
in-process vector env in its own process (``spawn``), the parent sending the actions and merging
the results, so a step runs the blocks in parallel on W cores. Every world still runs the single
env's code with its own seed, so the results are the same (bitwise) for any W. The per-world
Python work (sensors, estimator, controllers) is what a step costs, so this is the way to use
more cores; with ``workers=1`` (default) everything stays in the calling process. As with any
``spawn`` multiprocessing, a script creating one with ``workers > 1`` needs the
``if __name__ == "__main__":`` guard.

stable-baselines3: :class:`SB3VecEnv` adapts a :class:`SlungVectorEnv` to SB3's ``VecEnv``
interface (``terminal_observation`` in the infos, ``TimeLimit.truncated``), see its docstring.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from slungenv.envs.base import SlungEnv
from slungenv.sim import PeriodCall, drive, period_kernel
from slungenv.world.batch import PhysicsThreads, run_periods

PHYSICS_BLOCK = 64
"""Worlds per batched physics call of a step (their data stays in the CPU caches from one half
of their step to the other; each call costs a hand-off to the threads)."""

INFO_MODES = ("minimal", "full")
"""Valid ``info_mode`` values."""

_MINIMAL_KEYS = ("t", "task_seed", "crash_reason")
_MASK_KEYS: dict[str, str] = {}  # info key -> its mask's key, "_" + key


def _env_class(env_id: str) -> type[SlungEnv]:
    from gymnasium.envs.registration import load_env_creator

    from slungenv.envs import ENV_IDS

    if env_id not in ENV_IDS:
        raise ValueError(f"unknown slungenv id {env_id!r}; valid: {sorted(ENV_IDS)}")
    cls = load_env_creator(ENV_IDS[env_id])
    if not (isinstance(cls, type) and issubclass(cls, SlungEnv)):
        raise TypeError(f"{env_id}: entry point {ENV_IDS[env_id]!r} is not a SlungEnv class")
    return cls


class SlungVectorEnv(VectorEnv):
    """N worlds of one slungenv task, stepped together (module docstring).

    Args:
        num_envs: number of worlds N (>= 1).
        env_id: the registered id (a subclass per id fixes it; they are the ids'
            ``vector_entry_point``, :data:`slungenv.envs.VECTOR_ENTRY_POINTS`).
        autoreset_mode: :class:`gymnasium.vector.AutoresetMode` or its value string.
        info_mode: ``"minimal"`` or ``"full"`` (module docstring).
        max_episode_steps: truncate after this many steps, as ``gym.make``'s TimeLimit does
            (``make_vec`` passes the registered value; None or -1: the env's own duration only).
        workers: number of processes the worlds are split over (contiguous blocks, module
            docstring); 1 steps them in this process.
        threads: threads of each process's batched physics (module docstring); default the
            CPUs this process may run on divided by ``workers``, at least 1. Several vector envs
            stepped side by side (one per process, say) should pass ``threads=1``.
        **env_kwargs: the single env's arguments (``obs_mode``, ``action_mode``, ...), the same
            for every world.

    Attributes:
        envs: the worlds (the single env's class), in this process only (``workers=1``).
    """

    env_id: ClassVar[str] = ""

    def __init__(
        self,
        num_envs: int = 1,
        *,
        env_id: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        info_mode: str = "minimal",
        max_episode_steps: int | None = None,
        workers: int = 1,
        threads: int | None = None,
        **env_kwargs: Any,
    ) -> None:
        super().__init__()
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        env_id = env_id or self.env_id
        if not env_id:
            raise ValueError("env_id is required (or use a per-id subclass such as HoverVectorEnv)")
        try:
            self.autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError as exc:
            raise ValueError(
                f"unknown autoreset_mode {autoreset_mode!r}; valid: "
                f"{[m.value for m in AutoresetMode]}"
            ) from exc
        if info_mode not in INFO_MODES:
            raise ValueError(f"unknown info_mode {info_mode!r}; valid: {', '.join(INFO_MODES)}")
        self.info_mode = info_mode
        if max_episode_steps is not None and max_episode_steps != -1:
            if (
                isinstance(max_episode_steps, bool)
                or not isinstance(max_episode_steps, (int, np.integer))
                or max_episode_steps < 1
            ):
                raise ValueError(
                    f"max_episode_steps must be an integer >= 1, -1 or None, got "
                    f"{max_episode_steps!r}"
                )
            self.max_episode_steps: int | None = int(max_episode_steps)
        else:
            self.max_episode_steps = None
        if (
            isinstance(workers, bool)
            or not isinstance(workers, (int, np.integer))
            or not 1 <= workers <= num_envs
        ):
            raise ValueError(
                f"workers must be an integer in [1, num_envs={num_envs}], got {workers!r}"
            )
        self.env_id = env_id
        self.workers = int(workers)
        most = 4 * _cpus()
        if threads is None:
            threads = max(1, _cpus() // self.workers)
        if (
            isinstance(threads, bool)
            or not isinstance(threads, (int, np.integer))
            or not (1 <= threads <= most)
        ):
            raise ValueError(
                f"threads must be an integer in [1, {most}] (4 x the CPU count), got {threads!r}"
            )
        self.threads = int(threads)
        self._threads: PhysicsThreads | None = None  # started at the first batched step
        cls = _env_class(env_id)
        ranges = None
        if "randomization" in env_kwargs:
            from slungenv.evaluate import randomization_kwargs

            env_kwargs = dict(env_kwargs)
            ranges = env_kwargs["randomization"]
            randomization_kwargs(env_kwargs)  # checks it against randomize, sets randomize
        self.num_envs = int(num_envs)
        self._shards: list[_Shard] = []
        if self.workers > 1:
            sizes = [len(b) for b in np.array_split(np.arange(self.num_envs), self.workers)]
            common = dict(
                env_id=env_id,
                threads=self.threads,
                autoreset_mode=self.autoreset_mode,
                info_mode=info_mode,
                max_episode_steps=self.max_episode_steps,
                **env_kwargs,
            )
            if ranges is not None:
                common["randomization"] = ranges
            self._shards = [_Shard(k, common) for k in sizes]
            self._bounds = np.cumsum([0, *sizes])
            self.envs = []
            first = cls(**env_kwargs)  # spaces and metadata (never stepped)
        else:
            first = cls(**env_kwargs)
            self.envs = [first] + [cls(**env_kwargs) for _ in range(self.num_envs - 1)]
            for env in self.envs:  # the minimal infos read none of the detailed keys
                env.info_detail = info_mode == "full"
            if ranges is not None or first.randomize:
                from slungenv.evaluate import configure_randomization

                for env in self.envs:
                    configure_randomization(env, ranges)
        self.metadata = dict(first.metadata)
        self.metadata["autoreset_mode"] = self.autoreset_mode
        self.render_mode = first.render_mode
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._dict_obs = isinstance(self.single_observation_space, gym.spaces.Dict)
        if self._shards:
            first.close()
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = np.ones(self.num_envs, dtype=bool)

    # ------------------------------------------------------------------ helpers
    def _empty_obs(self) -> Any:
        sp = self.single_observation_space
        if self._dict_obs:
            return {k: np.zeros((self.num_envs, *s.shape), dtype=s.dtype) for k, s in sp.items()}
        return np.zeros((self.num_envs, *sp.shape), dtype=sp.dtype)

    def _put(self, out: Any, i: int, obs: Any) -> None:
        if self._dict_obs:
            for k, v in obs.items():
                out[k][i] = v
        else:
            out[i] = obs

    def _obs_of(self, out: Any, i: int) -> Any:
        if self._dict_obs:
            return {k: v[i].copy() for k, v in out.items()}
        return out[i].copy()

    def _select(self, info: dict[str, Any]) -> dict[str, Any]:
        """The keys of ``info_mode`` from one world's info."""
        if self.info_mode == "full":
            return info
        small = {k: info[k] for k in _MINIMAL_KEYS if k in info}
        for k, v in info.items():
            if k.startswith("reward_") or k == "metrics":
                small[k] = v
        return small

    def _add(self, infos: dict[str, Any], info: dict[str, Any], i: int) -> dict[str, Any]:
        """Gymnasium's ``VectorEnv._add_info`` of world ``i``'s selected info, the same arrays,
        masks and key order: a leaf key's array and mask are made once per step (Gymnasium
        allocates a mask per key and world), nested dicts and ``final_obs`` go to it."""
        n = self.num_envs
        for key, value in self._select(info).items():
            if key == "final_obs" or isinstance(value, dict):
                self._add_info(infos, {key: value}, i)
                continue
            array = infos.get(key)
            if array is None:  # the batch type of the first world that has the key
                if type(value) in (int, float, bool) or issubclass(type(value), np.number):
                    array = np.zeros(n, dtype=type(value))
                elif isinstance(value, np.ndarray):
                    array = np.zeros((n, *value.shape), dtype=value.dtype)
                else:
                    array = np.full(n, fill_value=None, dtype=object)
                infos[key] = array
            array[i] = value
            mkey = _MASK_KEYS.get(key) or _MASK_KEYS.setdefault(key, "_" + key)
            mask = infos.get(mkey)
            if mask is None:
                mask = infos[mkey] = np.zeros(n, dtype=np.bool_)
            mask[i] = True
        return infos

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(
                f"seed list must have num_envs={self.num_envs} entries, got {len(seeds)}"
            )
        return seeds

    def _actions(self, actions: Any) -> np.ndarray:
        try:
            a = np.asarray(actions, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"actions must be a ({self.num_envs}, 4) array, got {actions!r}"
            ) from exc
        shape = (self.num_envs, *self.single_action_space.shape)
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():  # before any world steps
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"actions must be finite, got {a[i].tolist()} for world {i} "
                f"({int(bad.sum())} world(s) with a non-finite action)"
            )
        return a

    # ------------------------------------------------------------------ API
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """Reset every world (or those of ``options["reset_mask"]``); see the module docstring."""
        seeds = self._seeds(seed)
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape "
                    f"({self.num_envs},) with a True entry, got {mask!r}"
                )
        if self._shards:
            return self._reset_shards(seeds, mask, opts)
        if not hasattr(self, "_obs"):
            self._obs = self._empty_obs()
        infos: dict[str, Any] = {}
        for i in np.flatnonzero(mask):
            obs, info = self.envs[i].reset(seed=seeds[i], options=opts or None)
            self._put(self._obs, i, obs)
            infos = self._add(infos, info, i)
        self._steps[mask] = 0
        self._autoreset[mask] = False
        self._needs_reset[mask] = False
        return self._copy_obs(), infos

    def _copy_obs(self) -> Any:
        if self._dict_obs:
            return {k: v.copy() for k, v in self._obs.items()}
        return self._obs.copy()

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every world with its row of ``actions`` (module docstring for autoreset)."""
        if not hasattr(self, "_obs"):
            raise RuntimeError("call reset() before step()")
        a = self._actions(actions)
        if self._shards:
            return self._step_shards(a)
        n = self.num_envs
        rewards = np.zeros(n, dtype=np.float64)
        terms = np.zeros(n, dtype=bool)
        truncs = np.zeros(n, dtype=bool)
        infos: dict[str, Any] = {}
        mode = self.autoreset_mode
        limit = self.max_episode_steps
        # Each world's step up to its physics (a reset instead where one is due), the worlds'
        # physics in one call over the threads, then each step's rest; by blocks of worlds,
        # whose data then stays in the CPU caches from one half of their step to the other.
        # Every world is stepped by its own generator on its own data, so the order does not
        # matter; the results are merged in world order below.
        # An error in a world (the first is raised at the end) stops the blocks after its own;
        # the worlds started before it finish their steps and are merged, the others are not
        # touched, as when the worlds were stepped one after the other.
        stuck = self._needs_reset.copy()
        if mode is AutoresetMode.NEXT_STEP:
            stuck &= ~self._autoreset
        if stuck.any():  # before any world steps
            raise RuntimeError(
                f"world {int(np.flatnonzero(stuck)[0])}: step() after its episode ended; with "
                "autoreset_mode=DISABLED reset it with options['reset_mask']"
            )
        results: list[Any] = [None] * n
        resets: dict[int, tuple[Any, dict[str, Any]]] = {}
        error: Exception | None = None
        for lo in range(0, n, PHYSICS_BLOCK):
            block, error = self._begin(range(lo, min(lo + PHYSICS_BLOCK, n)), a, results, resets)
            outs = self._physics([c for _, _, c in block])
            for (i, steps, _), out in zip(block, outs, strict=True):
                try:
                    results[i] = drive(steps, out)
                except Exception as exc:  # the block's other steps still finish
                    error = error or exc
            if error is not None:
                break
        for i, env in enumerate(self.envs):
            if i not in resets and results[i] is None:  # not stepped: after an error
                continue
            if i in resets:  # NEXT_STEP's reset
                obs, info = resets[i]
                self._steps[i] = 0
                self._put(self._obs, i, obs)
                infos = self._add(infos, info, i)
                self._autoreset[i] = False
                continue
            obs, r, te, tr, info = results[i]
            self._steps[i] += 1
            if limit is not None and self._steps[i] >= limit:
                tr = True
            rewards[i], terms[i], truncs[i] = r, te, tr
            done = te or tr
            if done and mode is AutoresetMode.SAME_STEP:
                final_obs = obs
                obs, reset_info = env.reset()
                self._steps[i] = 0
                infos = self._add(infos, reset_info, i)
                infos = self._add_info(
                    infos, {"final_obs": final_obs, "final_info": self._select(info)}, i
                )
            else:
                infos = self._add(infos, info, i)
                if done:
                    if mode is AutoresetMode.NEXT_STEP:
                        self._autoreset[i] = True
                    else:
                        self._needs_reset[i] = True
            self._put(self._obs, i, obs)
        if error is not None:
            raise error
        return self._copy_obs(), rewards, terms, truncs, infos

    def _begin(
        self,
        worlds: range,
        a: np.ndarray,
        results: list[Any],
        resets: dict[int, tuple[Any, dict[str, Any]]],
    ) -> tuple[list[tuple[int, Any, PeriodCall]], Exception | None]:
        """Start the step of each of ``worlds`` (or reset it, NEXT_STEP): run it to its
        control period's physics call. Returns (world, its step's generator, the call) for
        each, and the error that stopped the block there (None: every world started)."""
        pending = []
        for i in worlds:
            env = self.envs[i]
            try:
                if self.autoreset_mode is AutoresetMode.NEXT_STEP and self._autoreset[i]:
                    resets[i] = env.reset()
                    continue
                steps = env.step_steps(a[i])
                try:
                    pending.append((i, steps, next(steps)))
                except StopIteration as stop:  # a source sensed at every physics step
                    results[i] = stop.value
            except Exception as exc:
                return pending, exc
        return pending, None

    def _physics(self, calls: list[PeriodCall]) -> list[Any]:
        """The calls' control periods, in one compiled call over :attr:`threads` threads
        (:func:`~slungenv.world.batch.run_periods`); a single call at once."""
        if len(calls) < 2:
            return [period_kernel(*c.args) for c in calls]
        if self._threads is None and self.threads > 1:
            self._threads = PhysicsThreads(self.threads)
        return run_periods(calls, self._threads)

    def render(self) -> tuple[Any, ...] | None:
        """Every world's frame (``render_mode="rgb_array"``), as Gymnasium's vector envs do."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._shards:
            return tuple(f for part in self._gather("render") for f in part)
        return tuple(env.render() for env in self.envs)

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Call a method (or read an attribute) of every world; results in world order."""
        return tuple(self.call_worlds(None, name, *args, **kwargs))

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return tuple(self.call_worlds(None, "__getattribute__", name))

    def set_attr(self, name: str, values: Any) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(f"set_attr: {len(values)} values for {self.num_envs} worlds")
        self.set_worlds(range(self.num_envs), name, list(values))

    def call_worlds(
        self, indices: Sequence[int] | None, name: str, *args: Any, **kwargs: Any
    ) -> list[Any]:
        """:meth:`call` on the worlds ``indices`` (None: all), results in that order."""
        idx = list(range(self.num_envs)) if indices is None else [int(i) for i in indices]
        if not self._shards:
            out = []
            for i in idx:
                attr = getattr(self.envs[i], name)
                out.append(attr(*args, **kwargs) if callable(attr) else attr)
            return out
        by_shard = self._split(idx)
        for shard, local in zip(self._shards, by_shard, strict=True):
            if local:
                shard.send("call", local, name, args, kwargs)
        used = [k for k, local in enumerate(by_shard) if local]
        parts = dict(zip(used, _results([self._shards[k].recv_raw() for k in used]), strict=True))
        pos = {k: 0 for k in parts}
        out = []
        for i in idx:  # back into the caller's order
            k = int(np.searchsorted(self._bounds, i, side="right")) - 1
            out.append(parts[k][pos[k]])
            pos[k] += 1
        return out

    def set_worlds(self, indices: Sequence[int], name: str, values: Sequence[Any]) -> None:
        """Set attribute ``name`` of world ``indices[j]`` to ``values[j]``."""
        idx = [int(i) for i in indices]
        if not self._shards:
            for i, v in zip(idx, values, strict=True):
                setattr(self.envs[i], name, v)
            return
        val = dict(zip(idx, values, strict=True))
        by_shard = self._split(idx)
        for shard, local, lo in zip(self._shards, by_shard, self._bounds, strict=False):
            if local:
                shard.send("set", local, name, [val[lo + j] for j in local])
        _results(
            [shard.recv_raw() for shard, local in zip(self._shards, by_shard, strict=True) if local]
        )

    def close_extras(self, **kwargs: Any) -> None:
        if self._threads is not None:
            self._threads.close()
            self._threads = None
        for shard in self._shards:
            shard.close()
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ worker processes
    def _split(self, idx: list[int]) -> list[list[int]]:
        """World indices -> per-shard local indices."""
        out: list[list[int]] = [[] for _ in self._shards]
        for i in idx:
            if not 0 <= i < self.num_envs:
                raise IndexError(f"world index {i} out of range for {self.num_envs} worlds")
            k = int(np.searchsorted(self._bounds, i, side="right")) - 1
            out[k].append(i - int(self._bounds[k]))
        return out

    def _gather(self, cmd: str, per_shard: list[tuple] | None = None) -> list[Any]:
        for k, shard in enumerate(self._shards):
            shard.send(cmd, *(per_shard[k] if per_shard is not None else ()))
        return _results([shard.recv_raw() for shard in self._shards])

    def _merge(self, parts: list[tuple[Any, dict[str, Any]]]) -> tuple[Any, dict[str, Any]]:
        """Concatenate the shards' observations, merge their vector infos (world offsets)."""
        if self._dict_obs:
            obs = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
        else:
            obs = np.concatenate([p[0] for p in parts])
        infos: dict[str, Any] = {}
        for (_, info), lo in zip(parts, self._bounds, strict=False):
            _merge_info(infos, info, int(lo), self.num_envs)
        return obs, infos

    def _reset_shards(
        self, seeds: list[int | None], mask: np.ndarray, opts: dict[str, Any]
    ) -> tuple[Any, dict[str, Any]]:
        args = []
        for k in range(len(self._shards)):
            lo, hi = int(self._bounds[k]), int(self._bounds[k + 1])
            m = mask[lo:hi]
            o = dict(opts, reset_mask=m) if m.any() and not m.all() else (opts or None)
            args.append((seeds[lo:hi], o if m.any() else "skip"))
        parts = self._gather("reset", args)
        obs, infos = self._merge(parts)
        self._obs = obs
        return obs, infos

    def _step_shards(
        self, a: np.ndarray
    ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        b = self._bounds
        parts = self._gather("step", [(a[b[k] : b[k + 1]],) for k in range(len(self._shards))])
        obs, infos = self._merge([(p[0], p[4]) for p in parts])
        self._obs = obs
        r = np.concatenate([p[1] for p in parts])
        te = np.concatenate([p[2] for p in parts])
        tr = np.concatenate([p[3] for p in parts])
        return obs, r, te, tr, infos


def _cpus() -> int:
    """The CPUs this process may run on (its affinity; the CPU count where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on this platform
        return os.cpu_count() or 1


def _merge_info(out: dict[str, Any], part: dict[str, Any], lo: int, n: int) -> None:
    """Write a shard's vector info (its worlds from ``lo``) into the full vector info ``out``.

    Same layout as Gymnasium's ``VectorEnv._add_info``: each key an array over all worlds with
    its ``_key`` mask, nested dicts merged key by key.
    """
    for k, v in part.items():
        if k.startswith("_"):
            continue
        mask = np.asarray(part.get("_" + k, True), dtype=bool)
        if isinstance(v, dict):
            m = len(mask) if mask.ndim else 0
            _merge_info(out.setdefault(k, {}), v, lo, n)
        else:
            v = np.asarray(v)
            m = len(v)
            if k not in out:
                out[k] = np.zeros((n, *v.shape[1:]), dtype=v.dtype)
            elif out[k].dtype != v.dtype:
                kinds = (out[k].dtype, v.dtype)
                out[k] = out[k].astype(
                    object if np.dtype(object) in kinds else np.result_type(*kinds)
                )
            out[k][lo : lo + m] = v
        if "_" + k not in out:
            out["_" + k] = np.zeros(n, dtype=bool)
        out["_" + k][lo : lo + m] = mask


def _worker_main(conn: Any, num_envs: int, kwargs: dict[str, Any]) -> None:
    """A worker process: an in-process :class:`SlungVectorEnv` driven over a pipe."""
    try:
        venv = SlungVectorEnv(num_envs, workers=1, **kwargs)
    except BaseException as exc:  # report construction errors to the parent
        conn.send(("error", exc))
        return
    conn.send(("ok", None))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            break
        cmd, args = msg[0], msg[1:]
        try:
            if cmd == "close":
                venv.close()
                conn.send(("ok", None))
                break
            if cmd == "step":
                out: Any = venv.step(args[0])
            elif cmd == "reset":
                seeds, opts = args
                out = (
                    (venv._copy_obs(), {})
                    if isinstance(opts, str)
                    else venv.reset(seed=list(seeds), options=opts)
                )
            elif cmd == "call":
                local, name, cargs, ckw = args
                out = venv.call_worlds(local, name, *cargs, **ckw)
            elif cmd == "set":
                local, name, values = args
                venv.set_worlds(local, name, values)
                out = None
            elif cmd == "render":
                out = venv.render()
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
            conn.send(("ok", out))
        except BaseException as exc:
            conn.send(("error", exc))


def _results(replies: list[tuple[str, Any]]) -> list[Any]:
    """Payloads of the workers' replies; the first error is raised once all were read (so no
    reply is left in a pipe to be taken for the next command's)."""
    for status, payload in replies:
        if status == "error":
            raise payload
    return [payload for _, payload in replies]


class _Shard:
    """One worker process holding a contiguous block of worlds."""

    def __init__(self, num_envs: int, kwargs: dict[str, Any]) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # fork is unsafe with MuJoCo's GL contexts and threads
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, num_envs, kwargs), daemon=True)
        self.proc.start()
        child.close()
        try:
            self.recv()  # construction finished (or its error raised here)
        except EOFError as exc:
            self.proc.join(timeout=10)
            raise RuntimeError(
                "a SlungVectorEnv worker process exited during start-up (see its error above); "
                "a script that creates one with workers > 1 needs the multiprocessing guard "
                "`if __name__ == '__main__':`"
            ) from exc

    def send(self, cmd: str, *args: Any) -> None:
        self.conn.send((cmd, *args))

    def recv_raw(self) -> tuple[str, Any]:
        return self.conn.recv()

    def recv(self) -> Any:
        return _results([self.recv_raw()])[0]

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self.send("close")
                self.recv()
            except (EOFError, BrokenPipeError, OSError):
                pass
            self.proc.join(timeout=10)
            if self.proc.is_alive():
                self.proc.terminate()
        self.conn.close()


class HoverVectorEnv(SlungVectorEnv):
    """Vector env of ``slungenv/Hover-v0``."""

    env_id = "slungenv/Hover-v0"


class WaypointsVectorEnv(SlungVectorEnv):
    """Vector env of ``slungenv/Waypoints-v0``."""

    env_id = "slungenv/Waypoints-v0"


class SwingVectorEnv(SlungVectorEnv):
    """Vector env of ``slungenv/Swing-v0``."""

    env_id = "slungenv/Swing-v0"


class WindowVectorEnv(SlungVectorEnv):
    """Vector env of ``slungenv/Window-v0``."""

    env_id = "slungenv/Window-v0"


# ---------------------------------------------------------------------- stable-baselines3
def _unbatch(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """World ``i``'s entries of a Gymnasium vector info dict (masks dropped, nesting kept)."""
    out: dict[str, Any] = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        mask = infos.get("_" + k)
        if mask is not None and not mask[i]:
            continue
        item = _unbatch(v, i) if isinstance(v, dict) else v[i]
        out[k] = item.item() if isinstance(item, np.generic) else item
    return out


def _sb3_class() -> type:
    """Build :class:`SB3VecEnv` on first use (importing SB3 imports torch: seconds)."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv as SB3BaseVecEnv

    class SB3VecEnv(SB3BaseVecEnv):
        """A :class:`SlungVectorEnv` as a stable-baselines3 ``VecEnv``.

        ``SB3VecEnv(SlungVectorEnv(...))`` or ``SB3VecEnv.make(env_id, num_envs, **env_kwargs)``;
        the vector env must use ``autoreset_mode="same-step"`` (SB3's convention: an ended world
        is reset in the same step and its last observation is ``info["terminal_observation"]``).
        ``info["TimeLimit.truncated"]`` is True for a truncation that is not a termination, as
        SB3's ``DummyVecEnv`` sets it. ``seed(s)`` seeds the next ``reset()`` with ``s + i``.
        Infos per world are the vector env's (``info_mode``), one dict per world.

        Example::

            from stable_baselines3 import PPO
            from slungenv.envs.vector import SB3VecEnv

            venv = SB3VecEnv.make("slungenv/Hover-v0", 8, obs_mode="ekf")
            PPO("MlpPolicy", venv).learn(100_000)
        """

        def __init__(self, venv: SlungVectorEnv) -> None:
            if not isinstance(venv, SlungVectorEnv):
                raise TypeError(f"venv must be a SlungVectorEnv, got {type(venv).__name__}")
            if venv.autoreset_mode is not AutoresetMode.SAME_STEP:
                raise ValueError(
                    f"SB3VecEnv needs autoreset_mode='same-step', got {venv.autoreset_mode.value!r}"
                )
            self.venv = venv
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
            self.render_mode = venv.render_mode
            self.metadata = venv.metadata
            self._actions: np.ndarray | None = None

        @classmethod
        def make(cls, env_id: str, num_envs: int, **kwargs: Any) -> SB3VecEnv:
            """``gymnasium.make_vec(env_id, num_envs, "vector_entry_point",
            autoreset_mode="same-step", **kwargs)`` wrapped for SB3."""
            venv = gym.make_vec(
                env_id,
                num_envs=num_envs,
                vectorization_mode="vector_entry_point",
                autoreset_mode=AutoresetMode.SAME_STEP,
                **kwargs,
            )
            return cls(venv.unwrapped)

        def reset(self) -> Any:
            seeds = self._seeds if any(s is not None for s in self._seeds) else None
            opts = self._options[0] if self._options and self._options[0] else None
            obs, infos = self.venv.reset(seed=seeds, options=opts)
            self.reset_infos = [_unbatch(infos, i) for i in range(self.num_envs)]
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self) -> tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]]:
            if self._actions is None:
                raise RuntimeError("step_wait() without step_async()")
            obs, rew, term, trunc, infos = self.venv.step(self._actions)
            self._actions = None
            dones = term | trunc
            out = []
            final = infos.get("final_info")
            for i in range(self.num_envs):
                if dones[i]:
                    info = _unbatch(final, i) if final is not None else {}
                    fo = infos["final_obs"][i]
                    info["terminal_observation"] = fo
                    self.reset_infos[i] = {
                        k: v
                        for k, v in _unbatch(infos, i).items()
                        if k not in ("final_obs", "final_info")
                    }
                else:
                    info = _unbatch(infos, i)
                info["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                out.append(info)
            return obs, rew.astype(np.float32), dones, out

        def close(self) -> None:
            self.venv.close()

        def get_images(self) -> list[Any]:
            frames = self.venv.render()
            return list(frames) if frames is not None else [None] * self.num_envs

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return self.venv.call_worlds(
                list(self._get_indices(indices)), "__getattribute__", attr_name
            )

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            idx = list(self._get_indices(indices))
            self.venv.set_worlds(idx, attr_name, [value] * len(idx))

        def env_method(
            self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
        ) -> list[Any]:
            return self.venv.call_worlds(
                list(self._get_indices(indices)), method_name, *method_args, **method_kwargs
            )

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            # The worlds are the env classes themselves: no wrappers.
            return [False for _ in self._get_indices(indices)]

    SB3VecEnv.__module__ = __name__
    SB3VecEnv.__qualname__ = "SB3VecEnv"
    return SB3VecEnv


_SB3_CLASS: type | None = None


def __getattr__(name: str) -> Any:
    # PEP 562: SB3VecEnv is built on first access, so importing this module does not import torch.
    global _SB3_CLASS
    if name == "SB3VecEnv":
        if _SB3_CLASS is None:
            _SB3_CLASS = _sb3_class()
        return _SB3_CLASS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "INFO_MODES",
    "HoverVectorEnv",
    "SlungVectorEnv",
    "SwingVectorEnv",
    "WaypointsVectorEnv",
    "WindowVectorEnv",
]
