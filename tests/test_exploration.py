"""Sparse-reward exploration: information gain finds a distant reward, reward alone does not.

The task (tests/point_mass.py): a point mass starts at x = -0.8 in a corridor x in [-1, 1] and is
rewarded only within 0.4 of (1, 0), about 14 full-speed steps away; episodes of 30 steps. After one
random seed episode, each episode refits the ensemble and reward model on all data and plans with
FEEFPlanner. Over 8 seeds and 3 planned episodes, with expl_scale = 1 every seed found the
reward (by episode 0-2) and with expl_scale = 0 none did, because a reward model that has
seen only zeros predicts exactly zero and the reward-only planner has no reason to go anywhere.
"""

from __future__ import annotations

import pytest
import torch
from point_mass import PointMassEnv
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_airl.feef import FEEF
from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, WorldModel
from torchrl_airl.objectives import WorldModelLoss
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.trainers import fit_world_model

SEEDS = range(5)
PLANNED_EPISODES = 3  # "within a few episodes"
EPISODE_STEPS = 30
FIT_STEPS = 150  # gradient steps per refit; small nets, so about 0.2 s


def episodes_to_reward(seed: int, expl_scale: float) -> int | None:
    """Index of the first planned episode that collects a reward, or None."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    env = PointMassEnv()
    ensemble = ProbabilisticEnsemble(2, 2, ensemble_size=5, hidden_size=64, num_hidden_layers=2)
    reward_model = RewardModel(2, 2, hidden_size=64)
    planner = FEEFPlanner(
        WorldModel(ensemble, reward_model),
        FEEF(reward_scale=1.0, expl_scale=expl_scale),
        env.action_spec,
        planning_horizon=10,
        optim_steps=3,
        num_candidates=100,
        top_k=10,
        seed=seed,
    )
    loss = WorldModelLoss(ensemble, reward_model)
    buffer = ReplayBuffer(storage=LazyTensorStorage(10_000))
    seed_episode = env.rollout(EPISODE_STEPS)  # random actions
    assert seed_episode["next", "reward"].sum() == 0, "the random seed episode must not succeed"
    buffer.extend(seed_episode)
    for episode in range(PLANNED_EPISODES):
        fit_world_model(loss, buffer, max_steps=FIT_STEPS, batch_size=64, generator=generator)
        planner.reset()
        rollout = env.rollout(EPISODE_STEPS, planner)
        buffer.extend(rollout)
        if rollout["next", "reward"].sum() > 0:
            return episode
    return None


@pytest.mark.parametrize("expl_scale", [1.0, 0.0])
def test_information_gain_finds_sparse_reward(expl_scale):
    found = [episodes_to_reward(seed, expl_scale) is not None for seed in SEEDS]
    if expl_scale > 0:
        assert sum(found) >= 4, f"with information gain only {sum(found)}/5 seeds found it"
    else:
        assert sum(found) <= 1, f"reward-only planning found it in {sum(found)}/5 seeds"
