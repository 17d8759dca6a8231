"""The evaluation protocol: training, selection and test episodes never share a seed.

An episode is named by the seed of its ``env.reset(seed=...)`` (:mod:`slungenv.evaluate`:
episode ``i`` of a run from ``seed`` is ``seed + i``). A trained checkpoint has seen two kinds of
episodes before anyone tests it:

* **train**: the reset seeds of its training envs (``python -m train``: env ``i`` is reset with
  ``seed + i``, a resumed run with ``resume_seed(seed, steps_done, n_envs) + i``; later
  episodes continue those streams), and those of the run it was fine-tuned from
  (``init_from``);
* **selection**: episodes it was chosen on: the periodic evaluation that picks ``best_model``
  (``seed + EVAL_SEED_OFFSET``), and any comparison of checkpoints or hyperparameters made by
  hand (recorded with ``python -m train.publish --selection LO:HI``).

A run records both in its ``config.yml`` (``meta.seeds``: lists of half-open ``[lo, hi)``
ranges); :func:`checkpoint_seeds` reads them back. The published table runs on
:data:`TEST_SEEDS` only, and ``evaluate --suite`` refuses a suite whose episodes overlap a
checkpoint's train or selection ranges (:func:`check_disjoint`).

Conventions for new work (each range half-open):

* :data:`TRAIN_SEEDS` ``[0, 100000)``: ``python -m train --seed``;
* :data:`SELECTION_SEEDS` ``[100000, 500000)``: the training evaluation (``seed + 100000``)
  and every comparison used to choose;
* :data:`TEST_SEEDS` ``[500000, 600000)``: the published table, looked at once per result.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

SeedRange = tuple[int, int]
"""Half-open ``[lo, hi)`` range of reset seeds."""

TRAIN_SEEDS: SeedRange = (0, 100_000)
SELECTION_SEEDS: SeedRange = (100_000, 500_000)
TEST_SEEDS: SeedRange = (500_000, 600_000)

EVAL_SEED_OFFSET = 100_000
"""Offset of a training run's evaluation env seed from its ``seed`` (``train.trainer``)."""

KINDS = ("train", "selection")


def seed_range(value: Any, what: str = "seed range") -> SeedRange:
    """``[lo, hi)`` from a 2-sequence (or ``"LO:HI"``) of integers ``0 <= lo < hi``."""
    if isinstance(value, str):
        parts = value.split(":")
        if len(parts) != 2:
            raise ValueError(f"{what} must be LO:HI, got {value!r}")
        try:
            value = [int(p) for p in parts]
        except ValueError:
            raise ValueError(f"{what} must be LO:HI with integers, got {value!r}") from None
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{what} must be [lo, hi), got {value!r}")
    lo, hi = value
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{what} must hold integers, got {value!r}")
    if not 0 <= lo < hi:
        raise ValueError(f"{what} must have 0 <= lo < hi, got {value!r}")
    return (lo, hi)


def overlap(a: SeedRange, b: SeedRange) -> SeedRange | None:
    """The common part of two ranges, or None."""
    lo, hi = max(a[0], b[0]), min(a[1], b[1])
    return (lo, hi) if lo < hi else None


def merge(ranges: Iterable[Sequence[int]]) -> list[SeedRange]:
    """Sorted, with overlapping and touching ranges joined."""
    out: list[list[int]] = []
    for lo, hi in sorted(seed_range(r) for r in ranges):
        if out and lo <= out[-1][1]:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(lo, hi) for lo, hi in out]


def resume_seed(seed: int, steps_done: int, n_envs: int) -> int:
    """The reset seed of env 0 of a training run resumed at ``steps_done`` (its envs reset with
    this ``+ i``): ``seed + steps_done``, new episodes rather than the first start's, moved
    past :data:`TEST_SEEDS` when its ``n_envs`` seeds would meet the selection or test range
    (a resume between about 100k and 600k steps), so that training never resets on a seed that
    selection or the published table uses."""
    start = int(seed) + int(steps_done)
    if start < TEST_SEEDS[1] and start + int(n_envs) > TRAIN_SEEDS[1]:
        start += TEST_SEEDS[1] - TRAIN_SEEDS[1] + int(n_envs)
    return start


def run_seeds(
    seed: int,
    n_envs: int,
    evaluates: bool,
    steps_done: int = 0,
    previous: Mapping[str, Any] | None = None,
    parent: Mapping[str, Any] | None = None,
) -> dict[str, list[list[int]]]:
    """The ``meta.seeds`` of a training run started (or resumed at ``steps_done``) now:
    its training envs' reset seeds, its evaluation env's, plus the ranges of the
    ``previous`` start of the same run and of the ``parent`` it was initialised from."""
    start = resume_seed(seed, steps_done, n_envs) if steps_done else seed
    train: list[Sequence[int]] = [(start, start + n_envs)]
    selection: list[Sequence[int]] = [(seed + EVAL_SEED_OFFSET, seed + EVAL_SEED_OFFSET + 1)]
    if not evaluates:
        selection = []
    for src in (previous, parent):
        if src:
            # the parent's selection chose the weights this run starts from: selection too
            train += list(src.get("train", []))
            selection += list(src.get("selection", []))
    return {"train": _lists(merge(train)), "selection": _lists(merge(selection))}


def _lists(ranges: Sequence[SeedRange]) -> list[list[int]]:
    return [[lo, hi] for lo, hi in ranges]


def checkpoint_seeds(config: Mapping[str, Any]) -> dict[str, list[SeedRange]]:
    """A checkpoint's train and selection ranges from its ``config.yml`` document.

    Read from ``meta.seeds`` where the run recorded them; a config written before they were
    recorded gives what the config implies (``seed`` .. ``seed + n_envs`` and the evaluation
    seed), which misses resumes and hand comparisons: publish such a run with ``--selection``.
    """
    meta = config.get("meta") or {}
    rec = meta.get("seeds") if isinstance(meta, Mapping) else None
    if rec is None:
        seed, n = int(config.get("seed", 0)), int(config.get("n_envs", 1))
        rec = run_seeds(seed, n, bool(config.get("eval_freq", 1)))
    if not isinstance(rec, Mapping):
        raise ValueError(f"meta.seeds must be a mapping of {list(KINDS)}, got {rec!r}")
    unknown = sorted(set(rec) - set(KINDS))
    if unknown:
        raise ValueError(f"meta.seeds: unknown kinds {unknown}; valid: {list(KINDS)}")
    return {k: merge(seed_range(r, f"meta.seeds.{k}") for r in rec.get(k, [])) for k in KINDS}


def overlaps(config: Mapping[str, Any], episodes: SeedRange) -> list[str]:
    """Where the ``episodes`` range meets the checkpoint's train or selection ranges (a
    sentence each; empty when disjoint)."""
    found = []
    for kind, ranges in checkpoint_seeds(config).items():
        for r in ranges:
            o = overlap(r, episodes)
            if o is not None:
                found.append(f"seeds {o[0]}-{o[1] - 1} are in its {kind} range {r[0]}-{r[1] - 1}")
    return found


def check_disjoint(label: str, config: Mapping[str, Any], episodes: SeedRange) -> None:
    """ValueError naming the checkpoint and the seeds where ``episodes`` overlap its train or
    selection ranges: a published figure must be on episodes the checkpoint never saw."""
    found = overlaps(config, episodes)
    if found:
        raise ValueError(
            f"{label}: test episodes {episodes[0]}-{episodes[1] - 1} are not held out: "
            + "; ".join(found)
            + f" (test on seeds in {TEST_SEEDS[0]}-{TEST_SEEDS[1] - 1})"
        )


__all__ = [
    "EVAL_SEED_OFFSET",
    "SELECTION_SEEDS",
    "TEST_SEEDS",
    "TRAIN_SEEDS",
    "SeedRange",
    "check_disjoint",
    "checkpoint_seeds",
    "merge",
    "overlap",
    "overlaps",
    "resume_seed",
    "run_seeds",
    "seed_range",
]
