"""Training callbacks: periodic evaluation that survives --resume, and resumable checkpoints."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback


def save_run_state(model: Any, folder: Path, name: str, replay_buffer: bool) -> None:
    """Write ``<name>.zip``, ``<name>_vecnormalize.pkl`` (if any), ``<name>_replay_buffer.pkl``
    (off-policy, if asked) and ``<name>.json`` (the step count) into ``folder``.

    The JSON is written last, so a run killed mid-save keeps the previous consistent step.
    """
    folder.mkdir(parents=True, exist_ok=True)
    model.save(str(folder / f"{name}.zip"))
    vn = model.get_vec_normalize_env()
    if vn is not None:
        vn.save(str(folder / f"{name}_vecnormalize.pkl"))
    if replay_buffer and getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(str(folder / f"{name}_replay_buffer.pkl"))
    (folder / f"{name}.json").write_text(json.dumps({"num_timesteps": int(model.num_timesteps)}))


class LastCheckpoint(BaseCallback):
    """Every ``every`` env steps: the resumable ``last*`` state and a numbered model snapshot.

    Only the newest state keeps the replay buffer (it can be hundreds of MB); the snapshots
    ``model_<N>_steps.zip`` are model-only. ``every=0`` disables the periodic saves (the
    trainer still writes ``last*`` at the end).
    """

    def __init__(self, folder: Path, every: int, n_envs: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.folder = Path(folder)
        self.every = int(every)
        self.n_envs = int(n_envs)
        self._next = None

    def _on_training_start(self) -> None:
        if self.every > 0:
            self._next = (self.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self._next is not None and self.num_timesteps >= self._next:
            save_run_state(self.model, self.folder, "last", replay_buffer=True)
            self.model.save(str(self.folder / f"model_{self.num_timesteps}_steps.zip"))
            self._next += self.every
        return True


class FreezeActor(BaseCallback):
    """Keep the actor's weights fixed for the first ``steps`` env steps (critic warm-up).

    A residual policy starts as "no correction"; updating it against a critic that has not
    yet learned anything moves it away from the expert at random. With ``requires_grad``
    off, the actor loss produces no gradients and Adam leaves the weights alone, while the
    critic (and the entropy coefficient) train as usual.
    """

    def __init__(self, steps: int) -> None:
        super().__init__(0)
        self.steps = int(steps)
        self.frozen = False

    def _set(self, frozen: bool) -> None:
        for p in self.model.actor.parameters():
            p.requires_grad_(not frozen)
        self.frozen = frozen

    def _on_training_start(self) -> None:
        if self.num_timesteps < self.steps:
            self._set(True)

    def _on_step(self) -> bool:
        # The update that follows env step N comes after this call: release after step
        # ``steps`` so that ``steps`` updates are critic-only.
        if self.frozen and self.num_timesteps > self.steps:
            self._set(False)
        return True

    def _on_training_end(self) -> None:
        if self.frozen:
            self._set(False)


class WallTime(BaseCallback):
    """Where a run's wall time goes, phase by phase of ``learn``: ``rollout_s`` (collecting
    experience: env steps and resets, the policy's actions, the checkpoints; for SB3's
    off-policy algorithms also their logging), ``update_s`` (the gradient updates; for PPO also
    the logging after each rollout) and ``eval_s`` (every periodic
    evaluation of ``run_eval``, :class:`RunEval`, the one before training included; taken out
    of the rollouts they interrupt). :meth:`split` reads the totals so far, also mid-phase (a
    run stopped by a signal)."""

    def __init__(self, run_eval: RunEval | None = None) -> None:
        super().__init__(0)
        self.run_eval = run_eval
        self.rollout_s = 0.0
        self.update_s = 0.0
        self._phase: str | None = None  # "rollout" or "update", since self._since
        self._since = 0.0
        self._eval_since = 0.0  # run_eval.eval_s at self._since

    def _eval_s(self) -> float:
        return 0.0 if self.run_eval is None else self.run_eval.eval_s

    def _switch(self, phase: str | None) -> None:
        now, ev = time.perf_counter(), self._eval_s()
        if self._phase == "rollout":
            self.rollout_s += (now - self._since) - (ev - self._eval_since)
        elif self._phase == "update":
            self.update_s += now - self._since
        self._phase, self._since, self._eval_since = phase, now, ev

    def _on_training_start(self) -> None:
        self._switch(None)  # learn's set-up (the first env reset) is not a phase

    def _on_rollout_start(self) -> None:
        self._switch("rollout")

    def _on_rollout_end(self) -> None:
        self._switch("update")

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self._switch(None)

    def split(self) -> dict[str, float]:
        """``rollout_s`` (without the evaluations), ``update_s`` and ``eval_s`` so far [s]."""
        self._switch(self._phase)
        return {
            "rollout_s": round(self.rollout_s, 2),
            "update_s": round(self.update_s, 2),
            "eval_s": round(self._eval_s(), 2),
        }


class _SaveBestStats(BaseCallback):
    """Called by :class:`RunEval` on a new best: saves the statistics beside ``best_model``."""

    def __init__(self, out: Path) -> None:
        super().__init__(0)
        self.out = out

    def _on_step(self) -> bool:
        vn = self.model.get_vec_normalize_env()
        if vn is not None:
            vn.save(str(self.out / "best_model_vecnormalize.pkl"))
        return True


class RunEval(EvalCallback):
    """SB3's EvalCallback writing into a run directory, continuing an earlier history.

    Results go to ``out/eval/evaluations.npz`` and the best model to ``out/best_model.zip``
    with ``best_model_vecnormalize.pkl`` beside it. On resume the earlier evaluations are read
    back so the learning curve and the best-so-far carry on. With ``seed``, every evaluation
    runs the same episodes (the env is reseeded before each).
    """

    def __init__(
        self,
        eval_env: Any,
        out: Path,
        n_eval_episodes: int,
        eval_freq: int,
        seed: int | None = None,
    ) -> None:
        out = Path(out)
        self.eval_seed = seed
        self.eval_s = 0.0  # wall time in evaluations (WallTime reads it)
        super().__init__(
            eval_env,
            callback_on_new_best=_SaveBestStats(out),
            n_eval_episodes=n_eval_episodes,
            eval_freq=eval_freq,
            log_path=str(out / "eval"),
            best_model_save_path=str(out),
            deterministic=True,
            verbose=1,
            warn=False,
        )
        npz = out / "eval" / "evaluations.npz"
        if npz.is_file():
            with np.load(npz) as d:
                self.evaluations_timesteps = [int(t) for t in d["timesteps"]]
                self.evaluations_results = [list(map(float, r)) for r in d["results"]]
                self.evaluations_length = [list(map(int, r)) for r in d["ep_lengths"]]
                if "successes" in d:
                    self.evaluations_successes = [list(map(bool, r)) for r in d["successes"]]
            if self.evaluations_results:
                self.best_mean_reward = float(max(np.mean(r) for r in self.evaluations_results))

    def _on_step(self) -> bool:
        if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return super()._on_step()
        t = time.perf_counter()
        # Same episodes at every evaluation (reseeded), so the curve compares like with like.
        if self.eval_seed is not None:
            self.eval_env.seed(self.eval_seed)
        try:
            return super()._on_step()
        finally:
            self.eval_s += time.perf_counter() - t

    def _on_training_start(self) -> None:
        # A first evaluation before any update: where the curve starts (for a residual
        # policy, the expert's own performance).
        super()._on_training_start()
        if self.num_timesteps == 0 and self.eval_freq > 0:
            n_calls, self.n_calls = self.n_calls, 0
            self._on_step()
            self.n_calls = n_calls

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        """Success of each evaluation episode: ``info["is_success"]`` if the env sets it, else
        the slungenv task criterion ``info["metrics"]["success"]`` of the last step."""
        info = locals_["info"]
        if not locals_["done"]:
            return
        if info.get("is_success") is not None:
            self._is_success_buffer.append(bool(info["is_success"]))
        elif isinstance(info.get("metrics"), dict) and "success" in info["metrics"]:
            self._is_success_buffer.append(bool(info["metrics"]["success"]))


__all__ = ["FreezeActor", "LastCheckpoint", "RunEval", "WallTime", "save_run_state"]
