"""Training of RL baselines on the slungenv environments (``python -m train``).

:func:`~train.config.build_config` resolves YAML hyperparameters (keyed by env id, in
``train/hyperparams/<algo>.yml``) and overrides into a :class:`~train.config.TrainConfig`;
:func:`~train.trainer.train` runs it and writes the run directory (model, statistics,
evaluations, checkpoints, logs, ``config.yml``). Trained models load as policies with
:class:`baselines.sb3.SB3Policy`.
"""

from train.config import ALGOS, TrainConfig, build_config, load_hyperparams, parse_overrides
from train.trainer import read_config, train

__all__ = [
    "ALGOS",
    "TrainConfig",
    "build_config",
    "load_hyperparams",
    "parse_overrides",
    "read_config",
    "train",
]
