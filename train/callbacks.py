"""Training callbacks: periodic evaluation that survives --resume, and resumable checkpoints."""

from __future__ import annotations

import json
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
    back so the learning curve and the best-so-far carry on.
    """

    def __init__(self, eval_env: Any, out: Path, n_eval_episodes: int, eval_freq: int) -> None:
        out = Path(out)
        super().__init__(eval_env, callback_on_new_best=_SaveBestStats(out),
                         n_eval_episodes=n_eval_episodes, eval_freq=eval_freq,
                         log_path=str(out / "eval"), best_model_save_path=str(out),
                         deterministic=True, verbose=1, warn=False)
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


__all__ = ["LastCheckpoint", "RunEval", "save_run_state"]
