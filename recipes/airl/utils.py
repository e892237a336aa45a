"""Factories of the Tactile-AIRL recipe: world model, its loss, the FEEF planner, buffer."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from omegaconf import DictConfig
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_airl.feef import FEEF
from torchrl_airl.objectives import TerminalValueLoss, WorldModelLoss
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.value import TerminalValue
from torchrl_airl.world_model import (
    REWARD_INPUTS,
    EnsembleModelEnv,
    ProbabilisticEnsemble,
    RewardModel,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import make_collector, make_env  # noqa: E402,F401  (the env the SAC recipe uses too)


def make_world_model(cfg: DictConfig, env) -> tuple[ProbabilisticEnsemble, RewardModel]:
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    wm = cfg.world_model
    ensemble = ProbabilisticEnsemble(
        obs_dim,
        act_dim,
        ensemble_size=wm.ensemble_size,
        hidden_size=wm.hidden_size,
        num_hidden_layers=wm.num_hidden_layers,
        activation=wm.activation,
        input_dims=wm.get("input_dims"),
    )
    reward_kwargs = {
        "hidden_size": wm.reward_hidden_size,
        "num_hidden_layers": wm.reward_hidden_layers,
        "activation": wm.activation,
    }
    reward_model = RewardModel(
        obs_dim,
        act_dim,
        input_dims=wm.get("reward_input_dims"),
        inputs=wm.get("reward_inputs") or REWARD_INPUTS,  # runs older than the key
        **reward_kwargs,
    )
    return ensemble, reward_model


def make_loss_module(
    cfg: DictConfig, ensemble, reward_model, generator: torch.Generator
) -> WorldModelLoss:
    return WorldModelLoss(
        ensemble,
        reward_model,
        nll_beta=cfg.world_model.nll_beta,
        rollout_steps=cfg.world_model.get("rollout_steps", 1),  # runs older than the key: 1
        generator=generator,
    )


def fit_settings(cfg: DictConfig) -> dict:
    """``fit_world_model`` keywords from ``world_model.*``: the train loop's and diagnose.py's."""
    wm = cfg.world_model
    return {
        "batch_size": wm.batch_size,
        "max_epochs": wm.max_epochs,
        "max_steps": wm.max_steps,
        "holdout_fraction": wm.holdout_fraction,
        "patience": wm.patience,
        "restore_best": wm.restore_best,
    }


def make_value_loss(cfg: DictConfig, env) -> TerminalValueLoss | None:
    """The terminal value's loss (its ``.value`` is the planner's), ``None`` when disabled."""
    v = cfg.get("value")
    if v is None or not v.enabled:  # runs older than the key: no terminal value
        return None
    value = TerminalValue(
        env.observation_spec["observation"].shape[-1],
        input_dims=v.get("input_dims"),
        discount=v.discount,
        hidden_size=v.hidden_size,
        num_hidden_layers=v.num_hidden_layers,
        activation=cfg.world_model.activation,
    )
    return TerminalValueLoss(value, expectile=v.expectile)


def make_planner(
    cfg: DictConfig, env, ensemble, reward_model, seed: int, terminal_value=None
) -> FEEFPlanner:
    p = cfg.planner
    model_env = EnsembleModelEnv(
        ensemble,
        reward_model,
        action_spec=env.action_spec_unbatched,
        feef=FEEF(
            reward_scale=p.reward_scale,
            expl_scale=p.expl_scale,
            estimator=p.estimator,
            info_gain_dims=p.get("info_gain_dims"),
        ),
        terminal_value=terminal_value,
    )
    return FEEFPlanner(
        model_env,
        planning_horizon=p.horizon,
        optim_steps=p.iterations,
        num_candidates=p.candidates,
        top_k=p.top_k,
        momentum=p.momentum,
        min_std=p.min_std,
        seed=seed,
    )


def make_replay_buffer(cfg: DictConfig) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.replay_buffer.size))
