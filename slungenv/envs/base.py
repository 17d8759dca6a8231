"""Shared machinery of the slungenv Gymnasium environments (one subclass per task).

The env runs the same closed loop as :func:`slungenv.flight.fly`, with the policy in the place of
the controller: at each control tick it reads the truth, asks the state source (truth, or the
sensors + payload estimator) what the vehicle knows, builds the observation from that, and on
``step`` turns the action into rotor commands, holds them for one control period of physics
steps (checking for contacts after every physics step, as ``fly`` does) and scores the result.
The per-step work is a handful of small numpy operations on precomputed reference arrays; the
observation (:mod:`.observation`) and reward (:mod:`.reward`) are pure functions of arrays.

See :data:`COMMON_DOC` (appended to every env class docstring) for the spaces, reward, episode
end and arguments.
"""

from __future__ import annotations

import math
import os
import sys
from collections import OrderedDict
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import replace
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from slungenv.control.attitude import ControlOutput, output_record
from slungenv.control.kernels import O_SIZE
from slungenv.control.payload import AdaptivePayloadController, PayloadController
from slungenv.control.reference import ReferencePoint
from slungenv.envs import episode
from slungenv.envs.actions import (
    ACTION_MODES,
    CTBR_MAX_RATE,
    ActionScaling,
    RateLoop,
    check_action,
    limit_thrusts,
)
from slungenv.envs.observation import ObsLayout, build_observation, image_observation
from slungenv.envs.randomization import Draw, RandomizationRanges, sample
from slungenv.envs.reward import REWARD_TERMS, RewardWeights
from slungenv.envs.tick import step_tail
from slungenv.model import DEFAULT_TIMESTEP, TRACK_CAMERA
from slungenv.params import DEFAULT_PARAMS, SystemParams
from slungenv.sim import PeriodCall, drive
from slungenv.state import SlungState
from slungenv.tasks import Task, make_task
from slungenv.world.core import ReferenceGrid, World, reference_grid
from slungenv.world.sources import STATE_SOURCES

OBS_MODES = ("ekf", "state", "image")
EXPERT_KINDS = ("nominal", "adaptive")
IDENTIFIED_FACTORS = ("payload_mass", "cable_length")  # what the adaptive expert identifies
SENSOR_FACTORS = ("sensor_noise", "camera_latency")  # randomisation that is not model error
"""Valid ``obs_mode`` values."""

RENDER_MODES = ("human", "rgb_array")
"""Valid ``render_mode`` values (besides None)."""

STATE_SOURCE_OF_MODE = {"state": "truth", "ekf": "ekf", "image": "image"}
"""Name of the :mod:`slungenv.world.sources` state source each observation mode reads."""

_TASK_CACHE_SIZE = 32  # planned tasks kept per process (a waypoint plan costs 0.1-0.3 s)
_TASK_CACHE: OrderedDict[tuple[Any, ...], tuple[Task, ReferenceGrid]] = OrderedDict()
"""Tasks and their reference grids, shared by the envs of a process (both are read-only)."""
_POOL_TASKS: dict[tuple[Any, ...], Task] = {}
"""Every task of a ``task_pool`` drawn in this process, kept for it (a plan is about 5 kB; the
grids are rebuilt): the envs of one process, e.g. a vector env's worlds without worker
processes, share their pool's plans; each worker process keeps its own."""


COMMON_DOC = """
    ## Action Space

    ``Box(-1, 1, (4,), float32)``; the meaning depends on ``action_mode``
    (:mod:`slungenv.envs.actions`): ``"motors"`` normalised rotor thrusts (front-left, back-left,
    back-right, front-right), ``"ctbr"`` collective thrust and body rates (inner rate loop at the
    physics rate), ``"wrench"`` collective thrust and body moments, ``"residual"`` a correction
    added to the expert's command (zero action = the expert exactly). Values outside [-1, 1] are
    clipped; NaN/inf or a wrong shape raise ValueError.

    ## Observation Space

    ``Box(low, high, (31 + 3K,), float32)`` for ``obs_mode="state"`` or ``"ekf"``, with
    ``K = ref_samples`` (default 5, so 46 entries); ``obs_mode="image"`` gives
    ``Dict(state=<that Box>, image=Box(0, 255, (image_size, image_size, 3), uint8))``, the image
    being the downward camera's latest frame (the centre square of the 752 x 480 frame the tag
    detector reads, averaged down by area: one render per camera frame). Values are clipped to
    the bounds.

    =========  ==================  =====  =====  ===============================================
    index      name                unit   bound  description
    =========  ==================  =====  =====  ===============================================
    0-2        payload_pos_error   m      10     x_L - x_L,ref(t)
    3-5        payload_vel_error   m/s    20     v_L - v_L,ref(t)
    6-8        ref_acc             m/s^2  50     a_L,ref(t) (feed-forward)
    9-11       quad_vel            m/s    20     v_Q, world frame
    12-14      rot_col1            -      1      R e1 (body x axis in the world)
    15-17      rot_col2            -      1      R e2 (body y axis in the world)
    18-20      body_rate           rad/s  35     Omega, body frame
    21-23      cable_dir           -      1      p (unit, quadrotor to payload)
    24-26      cable_rate          1/s    30     p_dot
    27-(26+3K) ref_ahead           m      10     x_L,ref(t + k h) - x_L, k = 1..K, h = ref_spacing
    (27+3K)-   prev_action         -      1      the previous action (zeros after reset)
    (30+3K)
    =========  ==================  =====  =====  ===============================================

    ``x_L, v_L, p, p_dot, v_Q, R, Omega`` are what the vehicle knows: the ground truth for
    ``obs_mode="state"``; for ``"ekf"`` the pose sensor (``v_Q``, ``R``), the gyro (``Omega``)
    and the payload EKF fed by the camera's tag detections (``p``, ``p_dot``;
    ``x_L = x_Q + l p``, ``v_L = v_Q + l p_dot``); for ``"image"`` the same EKF fed by the tag
    detector run on rendered camera images. One layout for all three, so a policy transfers.

    ## Rewards

    Named terms, each in ``info["reward_<name>"]``, summing to the reward
    (:mod:`slungenv.envs.reward`): ``tracking`` (+, payload near the reference), ``proximity``
    (+, linear in the payload error; weight 0 unless set), ``waypoint``
    (+, per waypoint passed), ``effort`` (-, thrust away from hover), ``smoothness`` (-, action
    changes), ``swing`` (-, cable angle beyond the plan's), ``slack`` (-, slack cable),
    ``crash`` (-, on the crashing step). Rate terms are scaled by the control period, so the
    return does not depend on ``control_freq``.

    ## Starting State

    The task's start (:func:`slungenv.tasks.make_task`): taut cable, at rest (hover task: the
    payload released from a swung position); motors at hover thrust.

    ## Episode End

    Termination on a crash, exactly as :func:`slungenv.flight.fly` scores one: any contact
    (floor, window frame, vehicle-payload), the cable crossing an obstacle, the payload leaving
    the arena (or a non-finite state), a simulator failure; ``info["crash_reason"]`` says
    which. Truncation after the episode duration (:data:`slungenv.envs.episode.EPISODE_SECONDS`;
    ``max_episode_steps`` is that at 100 Hz; the env truncates itself at the same time at any
    control rate, so at ``control_freq > 100`` pass ``max_episode_steps=-1`` to ``gym.make``).
    On the last step ``info["metrics"]`` holds the flight metrics of ``fly`` (same keys).

    ## Arguments

    ``gym.make(id, obs_mode="ekf", action_mode="motors", control_freq=100.0, randomize=False,
    render_mode=None, task_seed=None, image_size=64, ref_samples=5, ref_spacing=0.1,
    residual_scale=0.2, ctbr_max_rate=(10.0, 10.0, 5.0), reward_weights=None, params=None,
    render_size=(640, 480), expert="nominal", task_pool=None, task_pool_seed=0)``

    * ``obs_mode``: ``"ekf"`` | ``"state"`` | ``"image"``.
    * ``action_mode``: ``"motors"`` | ``"ctbr"`` | ``"wrench"`` | ``"residual"``.
    * ``control_freq``: policy rate [Hz]; the period must be a whole number of physics steps
      (1 ms). Independent of it: physics 1000 Hz; with ``obs_mode`` ``"ekf"``/``"image"`` the
      sensors sample between the ticks at their own rates (IMU 500 Hz, pose 200 Hz, camera 30 Hz
      with 30 ms latency; :mod:`slungenv.estimation.loop`), exactly as in ``fly``; the
      ``"image"`` observation holds the camera's latest 30 Hz frame.
    * ``randomize``: domain randomisation at every reset (:mod:`slungenv.envs.randomization`).
    * ``render_mode``: ``"rgb_array"`` (tracking camera, ``render_size``) or ``"human"``
      (``mujoco.viewer``, needs a display).
    * ``task_seed``: seeds the task (hover: swing direction; waypoints: the course). None: a new
      one per reset, drawn from the env's ``np_random`` (a new waypoint course is planned then).
    * ``task_pool``, ``task_pool_seed``: for training, ``task_pool=K`` makes every reset (without
      a ``task_seed``) draw one of K fixed tasks from the reset's ``np_random`` stream instead of
      a new one. Task ``k`` (its seed and drawn options, e.g. the Waypoints aggressiveness) comes
      from ``np.random.default_rng([task_pool_seed, k])``; each is planned once per process (the
      envs of a process share the plans; each worker process of a vector env or of
      ``python -m train`` plans its own), then a reset only rebuilds its reference grid
      (milliseconds instead of the 0.1-0.3 s of a Waypoints plan). None (default): a new task
      at every reset. ``task_pool_entry(k)`` gives entry ``k``'s task seed and options.
    * ``image_size``: side of the square camera image of ``obs_mode="image"`` [px].
    * ``ref_samples``, ``ref_spacing``: K future reference samples, h apart [s].
    * ``residual_scale``: size of a full residual action as a fraction of the wrench range: a
      number, or 4 (collective thrust, then the moment about each body axis).
    * ``ctbr_max_rate``: the body rates [rad/s] that a ``ctbr`` action of +-1 commands: a
      number (every axis) or 3 (roll, pitch, yaw). The default's 10 rad/s roll and pitch
      limit the tracking of aggressive plans (the README's ctbr proxy study,
      ``docs/results/ctbr_proxy.py``).
    * ``reward_weights``: overrides of :class:`slungenv.envs.reward.RewardWeights` fields.
    * ``params``: the nominal vehicle (:class:`slungenv.params.SystemParams`).
    * ``expert``: the base of ``action_mode="residual"``: ``"nominal"`` (the payload cascade on
      the nominal vehicle) or ``"adaptive"`` (:class:`~slungenv.control.AdaptivePayloadController`:
      the cascade on the payload mass and cable length the state source identifies in flight,
      :mod:`slungenv.estimation.identification`).

    Documented attributes: ``nominal_params`` (what controllers, estimator and action scaling
    assume), ``params`` (this episode's physics), ``task``, ``control_dt``, ``time``,
    ``elapsed_steps``, ``action_scaling``, ``obs_layout``, ``reference_point()``,
    ``expert_output`` (residual mode), ``state_source`` (the flight state source),
    ``sensor_seed``, ``draw`` (the randomisation), ``sim`` (the simulator), ``world_builder``
    (what ``reset`` builds the simulator with; assign a wrapper to change it), ``world`` (the
    episode's :class:`slungenv.world.core.World`), ``info_detail`` (True; False leaves
    ``truth``, ``estimate`` and ``reference`` out of the info, as the native vector env's
    ``info_mode="minimal"`` does) and ``episode_metrics()``. :mod:`baselines.policies` reads only the first few (its docstring).

    ## Version History

    * v0: initial release.
"""


def _check_choice(name: str, value: object, valid: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(valid)}")
    return value


def _check_int(name: str, value: object, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _check_positive(name: str, value: object) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(float(value))
        or not float(value) > 0
    ):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def number_or_range(
    name: str, value: object, valid: Callable[[float, float], bool], rule: str
) -> tuple[float, float]:
    """A curriculum argument: a number (lo = hi) or a ``(lo, hi)`` pair, as floats with
    ``valid(lo, hi)`` (``rule`` says it in the error); ValueError naming ``name`` otherwise."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        lo = hi = float(value)
    elif isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 2:
        try:
            lo, hi = (float(v) for v in value)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be numbers, got {value!r}") from exc
    else:
        raise ValueError(f"{name} must be a number or a (lo, hi) pair, got {value!r}")
    if not (math.isfinite(lo) and math.isfinite(hi) and valid(lo, hi)):
        raise ValueError(f"{name} must satisfy {rule}, got {value!r}")
    return lo, hi


_INFO_REWARD_KEYS = tuple(f"reward_{name}" for name in REWARD_TERMS)


class SlungEnv(gym.Env):
    """Base class: a quadrotor carrying a cable-suspended payload on one task.

    Subclasses set :attr:`env_id` and :attr:`task_name` (and may override
    :meth:`_build_task`). See :data:`COMMON_DOC` for the interface.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": list(RENDER_MODES), "render_fps": 100}
    env_id: ClassVar[str] = ""
    task_name: ClassVar[str] = ""
    task_options: ClassVar[dict[str, Any]] = {}
    seeded_task: ClassVar[bool] = True  # False: the task does not depend on its seed

    def __init__(
        self,
        obs_mode: str = "ekf",
        action_mode: str = "motors",
        control_freq: float = episode.DEFAULT_CONTROL_FREQ,
        randomize: bool = False,
        render_mode: str | None = None,
        task_seed: int | None = None,
        image_size: int = 64,
        ref_samples: int = 5,
        ref_spacing: float = 0.1,
        residual_scale: float | Sequence[float] = 0.2,
        ctbr_max_rate: float | Sequence[float] = CTBR_MAX_RATE,
        reward_weights: Mapping[str, float] | RewardWeights | None = None,
        params: SystemParams | None = None,
        render_size: tuple[int, int] = (640, 480),
        expert: str = "nominal",
        task_pool: int | None = None,
        task_pool_seed: int = 0,
    ) -> None:
        super().__init__()
        self.obs_mode = _check_choice("obs_mode", obs_mode, OBS_MODES)
        self.action_mode = _check_choice("action_mode", action_mode, ACTION_MODES)
        if render_mode is not None:
            _check_choice("render_mode", render_mode, RENDER_MODES)
        self.render_mode = render_mode
        if not isinstance(randomize, (bool, np.bool_)):
            raise ValueError(f"randomize must be a bool, got {randomize!r}")
        self.randomize = bool(randomize)
        self.control_freq = _check_positive("control_freq", control_freq)
        self.control_dt = 1.0 / self.control_freq
        self.physics_dt = DEFAULT_TIMESTEP
        n_sub = int(round(self.control_dt / self.physics_dt))
        if n_sub < 1 or abs(n_sub * self.physics_dt - self.control_dt) > 1e-9:
            raise ValueError(
                f"control_freq={control_freq!r}: the control period must be a whole "
                f"number of physics steps of {self.physics_dt} s"
            )
        self.n_substeps = n_sub
        if task_seed is not None:
            _check_int("task_seed", task_seed, 0)
        self.task_seed = None if task_seed is None else int(task_seed)
        if task_pool is not None:
            _check_int("task_pool", task_pool, 1)
            if task_seed is not None:
                raise ValueError(
                    f"task_seed={task_seed!r} fixes the task and task_pool={task_pool!r} draws "
                    "it from a pool: give one of them"
                )
        self.task_pool = None if task_pool is None else int(task_pool)
        self.task_pool_seed = _check_int("task_pool_seed", task_pool_seed, 0)
        self._pool_tasks = _POOL_TASKS  # the pools' planned tasks (process-wide)
        self.task_options_drawn: dict[str, Any] | None = None  # this episode's drawn options
        self.image_size = _check_int("image_size", image_size, 8)
        from slungenv.estimation.loop import IMAGE_SIZE

        if self.obs_mode == "image" and self.image_size > min(IMAGE_SIZE):
            raise ValueError(
                f"image_size must be <= {min(IMAGE_SIZE)} (the camera frame's height), "
                f"got {image_size!r}"
            )
        self.ref_samples = _check_int("ref_samples", ref_samples, 1)
        self.ref_spacing = _check_positive("ref_spacing", ref_spacing)
        stride = self.ref_spacing / self.control_dt
        self._ref_stride = int(round(stride))
        if self._ref_stride < 1 or abs(self._ref_stride - stride) > 1e-6:
            raise ValueError(
                f"ref_spacing={ref_spacing!r} must be a whole number (>= 1) of "
                f"control periods of {self.control_dt} s"
            )
        self._ahead_index = np.arange(1, self.ref_samples + 1) * self._ref_stride
        self._ahead_index.setflags(write=False)
        self.reward_weights = RewardWeights.from_overrides(reward_weights)
        if params is None:
            params = DEFAULT_PARAMS
        if not isinstance(params, SystemParams):
            raise TypeError(f"params must be SystemParams, got {type(params).__name__}")
        self.nominal_params = params
        self.params = params  # the physics of the current episode (randomised or nominal)
        try:
            rw, rh = (int(v) for v in render_size)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"render_size must be (width, height), got {render_size!r}") from exc
        self.render_size = (rw, rh)
        self.metadata = {**type(self).metadata, "render_fps": int(round(self.control_freq))}
        self.randomization_ranges = RandomizationRanges()

        self.action_scaling = ActionScaling(params, residual_scale, ctbr_max_rate)
        self._ainv_flat = np.ascontiguousarray(self.action_scaling.Ainv, dtype=float).reshape(16)
        self._a_flat = np.ascontiguousarray(params.allocation_matrix, dtype=float).reshape(16)
        self.rate_loop = RateLoop(params, self.physics_dt)
        self.obs_layout = ObsLayout(self.ref_samples, 4)
        self.episode_seconds = episode.EPISODE_SECONDS[self.env_id]
        self.max_episode_steps = int(math.ceil(self.episode_seconds * self.control_freq - 1e-9))

        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        vec_space = spaces.Box(self.obs_layout.low, self.obs_layout.high, dtype=np.float32)
        if self.obs_mode == "image":
            img = spaces.Box(0, 255, shape=(self.image_size, self.image_size, 3), dtype=np.uint8)
            self.observation_space = spaces.Dict({"state": vec_space, "image": img})
        else:
            self.observation_space = vec_space

        self._source_name = STATE_SOURCE_OF_MODE[self.obs_mode]
        self.state_source = self._make_source()  # fails early when it is not available
        self.expert_kind = _check_choice("expert", expert, EXPERT_KINDS)
        if self.expert_kind == "adaptive" and self.action_mode != "residual":
            raise ValueError(
                f"expert='adaptive' is the base of action_mode='residual', not {action_mode!r}"
            )
        self.expert: PayloadController | None = None
        if self.action_mode == "residual":
            if self.expert_kind == "adaptive":
                if not hasattr(self.state_source, "identifier"):
                    raise ValueError(
                        f"expert='adaptive' needs a state source that feeds an identifier; "
                        f"{self._source_name!r} has none"
                    )
                self.expert = AdaptivePayloadController(params)
                self.state_source.identifier = self.expert.identifier
            else:
                self.expert = PayloadController(params)
        self._task_cache = _TASK_CACHE  # the process-wide cache (keys hold the env's arguments)
        self.task: Task | None = None
        self._ref: ReferenceGrid | None = None
        self._ref_ahead: np.ndarray | None = None  # the look-ahead points of each tick
        self.world: World | None = None
        self.sim: Any = None
        self._sim_key: Any = None
        self._world_builder: Callable[[Task, SystemParams], Any] | None = None
        self._viewer: Any = None
        self._obs_image: np.ndarray | None = None
        self._obs_frame: np.ndarray | None = None
        self.elapsed_steps = 0
        self.info_detail = True
        self.expert_output: ControlOutput | None = None
        self.draw: Draw | None = None
        self.sensor_seed: int | None = None
        self._done = True

    # ------------------------------------------------------------------ task and world
    def _draw_task_options(self, draws: np.random.Generator) -> dict[str, Any]:
        """Task options of this reset beyond the class's :attr:`task_options` (a subclass with
        a randomised task draws them here from the reset's stream; none by default)."""
        return {}

    def _join_task(
        self, task: Task, ref: ReferenceGrid, draws: np.random.Generator
    ) -> tuple[Task, ReferenceGrid]:
        """The episode's task and grid from the reset's task (a subclass that starts episodes
        part-way along the plan draws the time here, from the reset's stream; as it is by
        default)."""
        return task, ref

    def _build_task(self, seed: int, options: Mapping[str, Any] | None = None) -> Task:
        """The task of this env for a task seed and this reset's drawn options."""
        opts = {**self.task_options, **(options or {})}
        task = make_task(self.task_name, seed=seed, params=self.nominal_params, **opts)
        plan = 0.0 if task.trajectory is None else task.trajectory.duration
        if plan + episode.MIN_HOLD_S > self.episode_seconds:
            raise ValueError(
                f"{self.env_id}: the plan of task seed {seed} lasts {plan:.2f} s, more "
                f"than the {self.episode_seconds} s episode allows"
            )
        return replace(task, duration=self.episode_seconds)

    def task_pool_entry(self, k: int) -> tuple[int, dict[str, Any]]:
        """Task ``k`` of the pool (``task_pool``): its task seed and drawn options, from
        ``np.random.default_rng([task_pool_seed, k])``, drawn as a reset draws them."""
        if self.task_pool is None:
            raise ValueError("task_pool_entry needs an env made with task_pool=K")
        k = _check_int("k", k, 0)
        if k >= self.task_pool:
            raise ValueError(f"k must be below task_pool={self.task_pool}, got {k}")
        g = np.random.default_rng([self.task_pool_seed, k])
        seed = int(g.integers(2**31)) if self.seeded_task else 0
        return seed, self._draw_task_options(g)

    def _task_for(
        self,
        seed: int,
        options: Mapping[str, Any] | None = None,
        keep: dict[tuple[Any, ...], Task] | None = None,
    ) -> tuple[Task, ReferenceGrid]:
        """The task and its reference grid, from the process-wide cache of the last ones; else
        planned (or taken from ``keep``, which keeps every task planned into it: the pool's)."""
        key = (
            type(self),
            seed if self.seeded_task else 0,
            tuple(sorted((options or {}).items())),
            self.nominal_params,
            self.control_dt,
            self.max_episode_steps,
            self.ref_samples,
            self._ref_stride,
        )
        cache = self._task_cache
        hit = cache.get(key)
        if hit is not None:
            cache.move_to_end(key)
            if keep is not None:  # planned by another env first: the pool keeps it too
                keep.setdefault(key, hit[0])
            return hit
        task = None if keep is None else keep.get(key)
        if task is None:
            task = self._build_task(seed, options)
            if keep is not None:
                keep[key] = task
        n_grid = self.max_episode_steps + 1 + self.ref_samples * self._ref_stride
        ref = reference_grid(task, self.control_dt, n_grid)
        cache[key] = (task, ref)
        while len(cache) > _TASK_CACHE_SIZE:
            cache.popitem(last=False)
        return task, ref

    def _make_source(self) -> Any:
        factory = STATE_SOURCES.get(self._source_name)
        if factory is None:
            raise ValueError(
                f"obs_mode={self.obs_mode!r} needs the state source "
                f"{self._source_name!r}, which is not registered; available: "
                f"{sorted(STATE_SOURCES)}"
            )
        return factory()

    @property
    def world_builder(self) -> Callable[[Task, SystemParams], Any]:
        """What :meth:`reset` calls as ``world_builder(task, params)`` for the episode's
        simulator, once the task and this episode's physics are drawn and before the start state
        is read from ``self.task``. Default :meth:`build_world`.

        Assign a callable to wrap the current one (read this property first to chain); it may
        replace ``self.task`` (e.g. its start state) before returning the simulator. ``None``
        restores the default. :func:`slungenv.evaluate.make_env` uses it to start a randomised
        vehicle on its drawn cable length.
        """
        return self.build_world if self._world_builder is None else self._world_builder

    @world_builder.setter
    def world_builder(self, fn: Callable[[Task, SystemParams], Any] | None) -> None:
        if fn is not None and not callable(fn):
            raise TypeError(f"world_builder must be callable or None, got {fn!r}")
        self._world_builder = fn

    def build_world(self, task: Task, params: SystemParams) -> Any:
        """The simulator for this task and vehicle (rebuilt only when either changes); the
        default :attr:`world_builder`."""
        from slungenv.sim import Simulator

        key = (id(params), task.obstacles)
        if self.sim is None or self._sim_key != key:
            if self.sim is not None:
                self.sim.close()
                self._close_viewer()
            self.sim = Simulator(params, timestep=self.physics_dt, obstacles=task.obstacles)
            self._sim_key = key
        return self.sim

    # ------------------------------------------------------------------ reset
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Start an episode. ``options`` may hold ``task_seed`` (overrides the constructor's).

        Seeding: ``reset(seed=s)`` seeds ``np_random`` (task and randomisation draws, through a
        spawned child stream) and gives the sensors ``np.random.default_rng(s)``, exactly the
        generator ``fly(seed=s)`` gives its state source; a reset without a seed draws the sensor
        seed from ``np_random``. ``self.sensor_seed`` records it.
        """
        super().reset(seed=seed)
        opts = dict(options or {})
        task_seed = opts.pop("task_seed", self.task_seed)
        if opts:
            raise ValueError(f"unknown reset options {sorted(opts)}; valid: ['task_seed']")
        draws = self.np_random.spawn(1)[0]
        keep = None
        if task_seed is None and self.task_pool is not None:
            task_seed, task_opts = self.task_pool_entry(int(draws.integers(self.task_pool)))
            keep = self._pool_tasks
        else:
            if task_seed is None:
                task_seed = int(draws.integers(2**31)) if self.seeded_task else 0
            else:
                task_seed = _check_int("task_seed", task_seed, 0)
            task_opts = self._draw_task_options(draws)
        self.task_options_drawn = task_opts
        self.task, self._ref = self._task_for(task_seed, task_opts, keep=keep)
        self.task, self._ref = self._join_task(self.task, self._ref, draws)
        # each tick's look-ahead reference points, one contiguous row per tick (not a fancy
        # index per step); the grid has them up to the last tick
        ahead = self._ahead_index
        self._ref_ahead = self._ref.x[np.arange(len(self._ref.x) - ahead[-1])[:, None] + ahead]
        if self.randomize:
            self.draw = sample(self.nominal_params, draws, self.randomization_ranges)
            self.params = self.draw.params
        else:
            self.draw, self.params = None, self.nominal_params
        self.sensor_seed = int(seed) if seed is not None else int(self.np_random.integers(2**63))
        sim = self.world_builder(self.task, self.params)
        self._configure_source(self.state_source)
        self.world = World(
            sim, self.task, self.state_source, self.control_dt, self.max_episode_steps, self._ref
        )
        self._truth = self.world.reset(self._start_state(), np.random.default_rng(self.sensor_seed))
        if self.expert is not None:
            self.expert.reset()
        self.rate_loop.reset()
        self.elapsed_steps = 0
        self._crash: tuple[str, float] | None = None
        self._done = False
        self._last: ControlOutput | None = None
        self._prev_action = np.zeros(4)
        self._wp_next = 0
        self._wp_times, self._wp_points = self._waypoint_targets(self.task)
        self._obs_frame = None
        self._obs_image = None
        obs = self._observe()
        info = self._info(reward_terms_=None)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _start_state(self) -> SlungState:
        """The task's start; with a randomised cable the same payload state and cable
        direction, the quadrotor moved to keep the cable taut at the drawn length."""
        s = self.task.start
        if self.params is self.nominal_params:
            return s
        return SlungState.from_payload(self.params, s.x_L, s.v_L, s.p, s.p_dot, s.R, s.Omega, t=s.t)

    def _configure_source(self, source: Any) -> None:
        """Hook for sources with options (image size, noise scale under randomisation)."""
        if self.draw is not None and hasattr(source, "set_randomization"):
            kw = {}
            if getattr(source, "identifier", None) is not None:
                # the identifier learns the payload mass and cable length: a draw that changed
                # nothing else leaves the estimator's model right
                kw["model_error"] = any(
                    abs(f - 1.0) > 1e-12
                    for k, f in self.draw.factors.items()
                    if k not in IDENTIFIED_FACTORS + SENSOR_FACTORS
                )
            source.set_randomization(
                noise_scale=self.draw.noise_scale, latency_scale=self.draw.latency_scale, **kw
            )

    @staticmethod
    def _waypoint_targets(task: Task) -> tuple[np.ndarray, np.ndarray]:
        times, points = task.waypoint_schedule
        if task.trajectory is not None:  # the start point is not a target
            times, points = times[1:], points[1:]
        return np.asarray(times, dtype=float), np.asarray(points, dtype=float).reshape(-1, 3)

    # ------------------------------------------------------------------ sensing
    def _observe(self) -> Any:
        """Estimate at the current tick, log the tick, build the observation (and expert)."""
        k = self.elapsed_steps
        t = k * self.control_dt
        est = self.world.estimate(self._last)
        self._est = est
        ref = self._ref
        if self.expert is not None:
            self.expert_output = self.expert.compute(est, ref.point(k), self.control_dt)
        obs = build_observation(
            self.obs_layout,
            est.x_L,
            est.v_L,
            est.v_Q,
            est.R,
            est.Omega,
            est.p,
            est.p_dot,
            ref.x[k],
            ref.v[k],
            ref.a[k],
            self._ref_ahead[k],
            self._prev_action,
        )
        self._obs_vec = obs
        if self.obs_mode == "image":
            return {"state": obs, "image": self._camera_image(t)}
        return obs

    def _camera_image(self, t: float) -> np.ndarray:
        """The downward camera's latest frame (the one the image source rendered at its last
        exposure, 30 Hz, for its tag detector) as the ``image_size`` observation."""
        frame = getattr(self.state_source, "frame", None)
        if frame is None:
            raise RuntimeError(
                "obs_mode='image' needs a state source that keeps its latest camera frame in "
                f"`frame`; {type(self.state_source).__name__} has none"
            )
        if frame is not self._obs_frame:
            self._obs_frame = frame
            self._obs_image = image_observation(frame, self.image_size)
        return self._obs_image.copy()

    # ------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        return drive(self.step_steps(action))

    def step_steps(
        self, action: Any
    ) -> Generator[PeriodCall, tuple[int, int], tuple[Any, float, bool, bool, dict[str, Any]]]:
        """:meth:`step` as a generator: it yields the control period's compiled physics call
        (:class:`~slungenv.sim.PeriodCall`), takes back its ``(steps, status)`` and returns
        what :meth:`step` returns. :meth:`step` runs the call at once
        (:func:`~slungenv.sim.drive`); the vector env runs its worlds' calls together
        (:func:`slungenv.world.batch.run_periods`). One step, written once."""
        if self._done:
            raise RuntimeError("step() after the episode ended; call reset()")
        a, clipped = check_action(action, 4, clipped=True)
        sc = self.action_scaling
        mode = self.action_mode
        sat = clipped
        ctrl_mode = 1
        if mode == "motors":
            u = sc.thrusts(a)
        elif mode == "residual":
            out = self.expert_output
            u = sc.residual(out.thrusts, a)
            sat = sat or out.saturated
            ctrl_mode = 1 if out.mode == "payload" else 0
        elif mode == "wrench":
            f, M = sc.wrench(a)
            u, s = self._allocate(f, M)
            sat = sat or s
        else:  # ctbr: rotor commands are recomputed at every physics step below
            f, rates = sc.rates(a)
            u = None
        lo, hi = self.params.thrust_min, self.params.thrust_max
        k = self.elapsed_steps
        world = self.world
        u_cmd = np.empty(4)
        if u is not None:
            sat = limit_thrusts(u, lo, hi, u_cmd) or sat
            yield from world.hold_steps(u)
        else:
            u, s = yield from world.hold_steps(rates=(f, rates, self.rate_loop))
            limit_thrusts(u, lo, hi, u_cmd)
            sat = sat or s
        self.elapsed_steps = world.ticks
        crash = world.crash
        finite = world.fresh
        if finite:
            self._truth = world.truth
        self._crash = crash
        terminated = crash is not None
        truncated = not terminated and self.elapsed_steps >= self.max_episode_steps
        k1 = min(self.elapsed_steps, len(self._ref.x) - 1)
        T = self._truth
        terms = np.empty(len(REWARD_TERMS))
        out = np.empty(O_SIZE)
        ref = self._ref
        reward, self._wp_next = step_tail(
            self._a_flat, u_cmd, sat, ctrl_mode, out, *world.log.command_rows, k, terms,
            self.reward_weights.as_array(), self.control_dt, T.x_L, ref.x[k1], T.p, ref.p[k1],
            self.nominal_params.hover_thrust / 4, hi - lo, a, self._prev_action,
            world.slack if finite else False, self._wp_points, self._wp_next, terminated, finite,
        )  # fmt: skip
        if mode == "residual" and not a.any():  # the expert's own command and record
            last = self._last = self.expert_output
            world.log.command(k, u_cmd, last.f, last.M, sat, ctrl_mode)
        else:
            self._last = output_record(out, "payload" if ctrl_mode else "quad", cascade=False)
        self._prev_action = a
        if terminated or truncated:
            self._done = True
            obs = self._final_observation(a)
        else:
            obs = self._observe()
        info = self._info(terms.tolist())
        if self._done:
            info["metrics"] = self.episode_metrics()
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _allocate(self, f: float, M: np.ndarray) -> tuple[np.ndarray, bool]:
        """Rotor thrusts for the wrench and whether a limit cut in (the one allocation)."""
        from slungenv.control.kernels import allocate_into

        sc = self.action_scaling
        u = np.empty(4)
        sat = allocate_into(
            self._ainv_flat, sc.u_lo, sc.u_hi, float(f), float(M[0]), float(M[1]), float(M[2]), u
        )
        return u, bool(sat)

    def _final_observation(self, a: np.ndarray) -> Any:
        """Observation on the last step: from the final truth through the layout, no estimator
        call (the episode is over; after a simulator failure the last finite state is used)."""
        T = self._truth
        ref = self._ref
        k = min(self.elapsed_steps, len(ref.x) - 1 - self._ahead_index[-1])
        obs = build_observation(
            self.obs_layout,
            T.x_L,
            T.v_L,
            T.v_Q,
            T.R,
            T.Omega,
            T.p,
            T.p_dot,
            ref.x[k],
            ref.v[k],
            ref.a[k],
            self._ref_ahead[k],
            a,
        )
        self._obs_vec = obs
        if self.obs_mode == "image":
            img = (
                self._obs_image
                if self._obs_image is not None
                else np.zeros((self.image_size, self.image_size, 3), np.uint8)
            )
            return {"state": obs, "image": img.copy()}
        return obs

    # ------------------------------------------------------------------ info and metrics
    def _info(self, reward_terms_: list[float] | None) -> dict[str, Any]:
        if not self.info_detail:
            info = {
                "t": self.elapsed_steps * self.control_dt,
                "task_seed": self.task.seed,
                "crash_reason": None if self._crash is None else self._crash[0],
            }
        else:
            info = self._detailed_info()
        if reward_terms_ is not None:  # the terms in REWARD_TERMS order
            info.update(zip(_INFO_REWARD_KEYS, reward_terms_, strict=True))
        if self.draw is not None and self.elapsed_steps == 0:
            info["randomization"] = dict(self.draw.factors)
        return info

    def _detailed_info(self) -> dict[str, Any]:
        T, est, ref = self._truth, self._est, self._ref
        k = min(self.elapsed_steps, len(ref.x) - 1)
        return {
            "t": self.elapsed_steps * self.control_dt,
            # The truth's arrays are fresh from Simulator.state: no copies needed. The estimate
            # may share the filter's storage and the reference rows are views of the shared
            # grid: copies, so no two infos share memory (Gymnasium's checker tests that).
            "truth": {
                "x_L": T.x_L,
                "v_L": T.v_L,
                "x_Q": T.x_Q,
                "v_Q": T.v_Q,
                "p": T.p,
                "p_dot": T.p_dot,
                "R": T.R,
                "Omega": T.Omega,
                "tension": float(T.tension),
                "cable_angle_deg": math.degrees(T.cable_angle),
            },
            "estimate": {
                "x_L": np.array(est.x_L),
                "v_L": np.array(est.v_L),
                "p": np.array(est.p),
                "p_dot": np.array(est.p_dot),
            },
            "reference": {
                "x_L": ref.x[k].copy(),
                "v_L": ref.v[k].copy(),
                "a_L": ref.a[k].copy(),
                "p": ref.p[k].copy(),
            },
            "task_seed": self.task.seed,
            "crash_reason": None if self._crash is None else self._crash[0],
        }

    def episode_metrics(self) -> dict[str, Any]:
        """The metrics of :func:`slungenv.flight.fly` for the episode so far (same keys, same
        functions: the task metrics, the estimator's ``est_*`` metrics and the source's
        diagnostics)."""
        return self.world.metrics(
            f"policy:{self.action_mode}", int(self.sensor_seed), self.control_freq
        )

    # ------------------------------------------------------------------ for policies
    @property
    def time(self) -> float:
        """Time of the current observation [s] (``elapsed_steps * control_dt``)."""
        return self.elapsed_steps * self.control_dt

    def reference_point(self, k: int | None = None) -> ReferencePoint:
        """The plan's :class:`ReferencePoint` at control tick ``k`` (default: the current one),
        exactly what ``fly`` gives its controller at that tick."""
        if self._ref is None:
            raise RuntimeError("call reset() first")
        k = self.elapsed_steps if k is None else int(k)
        return self._ref.point(min(k, len(self._ref.t) - 1))

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode; pass render_mode='rgb_array' to make")
            return None
        if self.sim is None:
            raise RuntimeError("call reset() before render()")
        if self.render_mode == "rgb_array":
            return self.sim.render(
                TRACK_CAMERA, width=self.render_size[0], height=self.render_size[1]
            )
        if self._viewer is None:
            import mujoco.viewer

            # Without a display GLFW cannot start and MuJoCo then ends the process: check first.
            if sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            ):
                raise RuntimeError(
                    "render_mode='human' needs a display for mujoco.viewer (no "
                    "DISPLAY or WAYLAND_DISPLAY set); use render_mode='rgb_array'"
                )
            try:
                self._viewer = mujoco.viewer.launch_passive(self.sim.model, self.sim.data)
            except Exception as exc:  # e.g. macOS outside mjpython
                raise RuntimeError(
                    f"render_mode='human' could not open mujoco.viewer ({exc}); "
                    "use render_mode='rgb_array' instead"
                ) from exc
        self._viewer.sync()
        return None

    def _close_viewer(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    def close(self) -> None:
        self._close_viewer()
        if self.sim is not None:
            self.sim.close()
        super().close()


__all__ = ["COMMON_DOC", "OBS_MODES", "RENDER_MODES", "SlungEnv", "number_or_range"]
