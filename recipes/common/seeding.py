"""Seeds and RNG states: the global generators a run draws from, and its per-episode seeds.

The env is reseeded per episode (:func:`episode_seed`) and per evaluation (:func:`eval_seed`),
so that a resumed run meets the same start states as an uninterrupted one. RNG states are
plain containers of ints and tensors, which ``torch.load(weights_only=True)`` reads back.
"""

from __future__ import annotations

import random

import numpy as np
import torch
from omegaconf import DictConfig

# Episode k of seed s is seeded s * SEED_STRIDE + k: apart for any two seeds of fewer episodes.
SEED_STRIDE = 1_000_003
# Evaluations draw from the seeds of seed + EVAL_SEED_OFFSET, apart from the training episodes'.
EVAL_SEED_OFFSET = 7


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (libraries draw from the global generator)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """The global generators' states (Python, NumPy, torch) as ints, lists and tensors."""
    name, key, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002
    return {
        "python": random.getstate(),
        "numpy": (name, torch.from_numpy(key.astype(np.int64)), pos, has_gauss, gauss),
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict) -> None:
    random.setstate(state["python"])
    name, key, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, key.numpy().astype(np.uint32), pos, has_gauss, gauss))  # noqa: NPY002
    torch.set_rng_state(state["torch"])


def episode_seed(cfg: DictConfig, episode: int) -> int:
    """Seed of training episode ``episode``."""
    return cfg.seed * SEED_STRIDE + episode


def eval_seed(cfg: DictConfig, episode: int) -> int:
    """Seed of the evaluation after ``episode``: apart from the training episodes' seeds."""
    return (cfg.seed + EVAL_SEED_OFFSET) * SEED_STRIDE + episode
