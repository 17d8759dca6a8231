"""The geometric expert and the payload-unaware baseline as policies over the slungenv envs.

Both have the stable-baselines3 call ``predict(obs, state=None, episode_start=None,
deterministic=True) -> (action, state)`` and act through the env's observation, like a learned
policy, plus a few documented env attributes (``env.unwrapped``):

* ``nominal_params`` (the vehicle the controller is tuned for), ``control_dt``, ``action_mode``,
  ``action_scaling`` (the normalised <-> physical action maps), ``obs_layout``;
* ``reference_point()``: the plan's :class:`~slungenv.control.ReferencePoint` at the current
  tick (the feed-forward a learned policy gets as ``ref_acc`` / ``ref_ahead``), and
  ``elapsed_steps`` to know when an episode starts.

From the observation vector they use ``payload_pos_error``, ``payload_vel_error``,
``quad_vel``, ``rot_col1``, ``rot_col2``, ``body_rate``, ``cable_dir`` and ``cable_rate``, which
give back the vehicle's belief ``x_L = x_L,ref + e_x``, ``v_L``, ``p``, ``p_dot``, ``R`` (Gram-Schmidt
of the two columns), ``Omega``, ``v_Q`` and ``x_Q = x_L - l p`` up to the float32 rounding of the
observation. The tension and the motor states are not observed: the controller then estimates
them from its model (slack test) and from its own commands (motor lag), as it does on an
estimator's output. Nothing else of the env is read.

Actions per ``action_mode``: ``motors`` the controller's rotor commands; ``wrench`` the wrench of
those commands (the env's allocation gives the same commands back); ``ctbr`` the collective
thrust before the controller's motor-lag lead (the env's rate loop leads the motors itself) and
the body rate that makes the rate loop give the SO(3) law's moment at the tick, feedback and
feed-forward (:meth:`_ControllerPolicy._rate_command`); ``residual`` zeros for the expert (the
env adds the correction to its own copy of the expert), unsupported for the baseline.

One policy object drives one env (the controllers have internal state: integral, motor model);
call ``predict`` exactly once per step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slungenv.control import AdaptivePayloadController, PayloadController, QuadrotorController
from slungenv.control.attitude import ControlOutput
from slungenv.envs.observation import rotation_from_6d
from slungenv.state import SlungState

_ENV_ATTRIBUTES = (
    "nominal_params",
    "control_dt",
    "action_mode",
    "action_scaling",
    "obs_layout",
    "reference_point",
    "elapsed_steps",
)


def _slung_env(env: Any, who: str) -> Any:
    """The unwrapped slungenv env, or TypeError naming the missing attribute."""
    u = getattr(env, "unwrapped", env)
    for name in _ENV_ATTRIBUTES:
        if not hasattr(u, name):
            raise TypeError(
                f"{who} needs a slungenv env; {type(u).__name__} has no attribute {name!r}"
            )
    return u


class _ControllerPolicy:
    """A controller behind the SB3 ``predict`` interface (module docstring)."""

    supports_residual = False

    def __init__(self, env: Any, controller: Any) -> None:
        u = _slung_env(env, type(self).__name__)
        if u.action_mode == "residual" and not self.supports_residual:
            raise ValueError(
                f"{type(self).__name__} has no residual form: it is not a correction "
                "of the expert; use action_mode 'motors', 'ctbr' or 'wrench'"
            )
        self.env = u
        self.params = u.nominal_params
        self.controller = controller
        self.last_output: ControlOutput | None = None
        att = controller_attitude_gains(controller)
        self._k_omega = np.asarray(att.k_Omega, dtype=float)
        self._k_ratio = np.asarray(att.k_R, dtype=float) / self._k_omega
        L = u.obs_layout
        self._sl = {
            name: L[name].slice
            for name in (
                "payload_pos_error",
                "payload_vel_error",
                "quad_vel",
                "rot_col1",
                "rot_col2",
                "body_rate",
                "cable_dir",
                "cable_rate",
            )
        }

    def reset(self) -> None:
        """Clear the controller's state (done automatically at the first step of an episode)."""
        self.controller.reset()
        self.last_output = None

    def state_from_observation(self, obs: np.ndarray) -> SlungState:
        """The vehicle's belief, rebuilt from the observation and the current reference."""
        o = np.asarray(obs, dtype=float)
        s = self._sl
        ref = self.env.reference_point()
        p = o[s["cable_dir"]]
        p = p / np.linalg.norm(p)
        pd = o[s["cable_rate"]]
        pd = pd - (pd @ p) * p
        x_L = ref.x_L + o[s["payload_pos_error"]]
        v_L = ref.v_L + o[s["payload_vel_error"]]
        R = rotation_from_6d(o[s["rot_col1"]], o[s["rot_col2"]])
        l = self.params.l
        return SlungState(
            x_L=x_L,
            v_L=v_L,
            p=p,
            p_dot=pd,
            R=R,
            Omega=o[s["body_rate"]],
            x_Q=x_L - l * p,
            v_Q=o[s["quad_vel"]],
            taut=True,
            t=ref.t,
        )

    def predict(
        self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """The controller's action for one observation (or a batch of one)."""
        vec = obs["state"] if isinstance(obs, dict) else obs
        vec = np.asarray(vec)
        n = self.env.obs_layout.size
        batched = vec.ndim == 2
        if vec.shape not in ((n,), (1, n)):
            raise ValueError(
                f"observation must have shape ({n},) or (1, {n}) (one env per "
                f"policy), got {vec.shape}"
            )
        if not np.all(np.isfinite(vec)):
            raise ValueError("observation has non-finite entries")
        vec = vec.reshape(n)
        start = self.env.elapsed_steps == 0
        if episode_start is not None:
            start = start or bool(np.asarray(episode_start).reshape(-1)[0])
        if start:
            self.reset()
        a = self._action(vec).astype(np.float32)
        return (a[None] if batched else a), state

    def _action(self, vec: np.ndarray) -> np.ndarray:
        env = self.env
        est = self.state_from_observation(vec)
        out = self.controller.compute(est, env.reference_point(), env.control_dt)
        self.last_output = out
        sc = env.action_scaling
        mode = env.action_mode
        if mode == "motors":
            return sc.from_thrusts(out.thrusts)
        w = self.params.allocation_matrix @ out.thrusts
        if mode == "wrench":
            return sc.from_wrench(w[0], w[1:])
        if mode == "ctbr":
            return sc.from_rates(out.f, self._rate_command(est, out))  # the rate loop leads itself
        raise ValueError(f"unsupported action_mode {mode!r}")

    def _rate_command(self, est: SlungState, out: ControlOutput) -> np.ndarray:
        """Body rate whose rate loop ``J k_W (w - Omega) + Omega x J Omega`` equals the SO(3)
        law ``J(-k_R e_R - k_W e_W) + Omega x J Omega - J(Omega x w_c - R^T R_c dOmega_c)`` at
        the tick: ``w = w_c - (k_R / k_W) e_R - (Omega x w_c - R^T R_c dOmega_c) / k_W``."""
        RtRc = est.R.T @ out.R_c
        w_c = RtRc @ out.Omega_c
        ff = np.cross(est.Omega, w_c) - RtRc @ out.Omega_c_dot
        return w_c - self._k_ratio * out.e_R - ff / self._k_omega


def controller_attitude_gains(controller: Any) -> Any:
    """The attitude gains of a payload or quadrotor controller."""
    g = controller.gains
    return g.attitude


class ExpertPolicy(_ControllerPolicy):
    """The geometric payload cascade (:class:`~slungenv.control.PayloadController`) as a policy.

    Args:
        env: a slungenv env (wrapped or not).
        gains: :class:`~slungenv.control.PayloadGains`; default the tuned ones (those the env's
            residual expert and ``fly`` use).
    """

    supports_residual = True

    def __init__(self, env: Any, gains: Any = None) -> None:
        u = _slung_env(env, type(self).__name__)
        super().__init__(env, PayloadController(u.nominal_params, gains))

    def _action(self, vec: np.ndarray) -> np.ndarray:
        if self.env.action_mode == "residual":
            return np.zeros(4)
        return super()._action(vec)


class OracleExpertPolicy(ExpertPolicy):
    """The expert told the episode's true vehicle: a privileged upper bound, not a deployable
    controller.

    At each episode start the payload cascade is rebuilt for ``env.unwrapped.params`` (this
    episode's physics, e.g. the randomised payload mass and cable length of a mismatch
    evaluation) instead of ``nominal_params``, and the observation is read back with that cable
    length. On nominal episodes it equals :class:`ExpertPolicy` in the same action mode. The
    gap between the two under mismatch is what knowing the model is worth, i.e. what a
    correction learned on top of the nominal expert could win at most (through the same
    observations). Not available in ``action_mode="residual"``, where the env runs its own,
    nominal, copy of the expert.

    Args:
        env: a slungenv env whose ``action_mode`` is not ``"residual"``.
        gains: as for :class:`ExpertPolicy`.
    """

    supports_residual = False

    def __init__(self, env: Any, gains: Any = None) -> None:
        u = _slung_env(env, type(self).__name__)
        if not hasattr(u, "params"):
            raise TypeError(f"{type(self).__name__} needs the env's true params attribute")
        self._gains = gains
        super().__init__(env, gains)

    def reset(self) -> None:
        self.params = self.env.params
        self.controller = PayloadController(self.params, self._gains)
        self.last_output = None


class AdaptiveExpertPolicy(ExpertPolicy):
    """The adaptive expert (:class:`~slungenv.control.AdaptivePayloadController`): the payload
    cascade on the payload mass and cable length identified in flight from the vehicle's own
    sensors (:mod:`slungenv.estimation.identification`), with the nominal vehicle as its prior.

    The identification needs the sensors themselves (IMU specific force, the camera's apparent
    tag size; on ``obs_mode="state"`` the true velocities), not the observation: the policy
    attaches its identifier to the env's state source, which feeds it at every sample (the
    vehicle's onboard estimator; the env resets it with each episode). In
    ``action_mode="residual"`` it needs the env's own expert to be the adaptive one
    (``expert="adaptive"``) and then sends the zero residual.

    Args:
        env: a slungenv env whose state source can feed an identifier.
        gains: as for :class:`ExpertPolicy`.
    """

    supports_residual = True

    def __init__(self, env: Any, gains: Any = None) -> None:
        u = _slung_env(env, type(self).__name__)
        if u.action_mode == "residual" and getattr(u, "expert_kind", "nominal") != "adaptive":
            raise ValueError(
                f"{type(self).__name__} in action_mode='residual' needs the env's adaptive "
                "expert (env kwarg expert='adaptive'); the nominal one is the env's base"
            )
        source = u.state_source
        if not hasattr(source, "identifier"):
            raise ValueError(
                f"{type(self).__name__} needs a state source that feeds an identifier; "
                f"{getattr(source, 'name', type(source).__name__)!r} has none"
            )
        _ControllerPolicy.__init__(self, env, AdaptivePayloadController(u.nominal_params, gains))
        if u.action_mode == "residual":
            self.controller = u.expert  # the env's, fed by its source
        elif source.identifier is None:
            source.identifier = self.controller.identifier
        else:  # share the identifier another policy attached (one estimator per vehicle)
            self.controller.identifier = source.identifier


class QuadBaselinePolicy(_ControllerPolicy):
    """The payload-unaware SE(3) controller (:class:`~slungenv.control.QuadrotorController`),
    tracking the plan's quadrotor path with the lumped mass, as a policy.

    Args:
        env: a slungenv env whose ``action_mode`` is not ``"residual"``.
        gains: :class:`~slungenv.control.QuadrotorGains`; default the tuned ones.
    """

    def __init__(self, env: Any, gains: Any = None) -> None:
        u = _slung_env(env, type(self).__name__)
        super().__init__(env, QuadrotorController(u.nominal_params, gains))


__all__ = ["AdaptiveExpertPolicy", "ExpertPolicy", "OracleExpertPolicy", "QuadBaselinePolicy"]
