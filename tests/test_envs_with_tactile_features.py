"""The simulated tasks through TorchRL with the TactileFeatures transform."""

import pytest
import torch
from torchrl.envs import GymEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

import tactile_airl_envs  # noqa: F401
from torchrl_airl.tactile import FEATURE_NAMES
from torchrl_airl.transforms import TactileFeatures

IDS = ["TactileAIRL/PushBall-v0", "TactileAIRL/PushBox-v0", "TactileAIRL/ScrewNut-v0"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_specs_with_all_tactile_features(env_id, reward_type):
    env = TransformedEnv(
        GymEnv(env_id, reward_type=reward_type), TactileFeatures(features=FEATURE_NAMES)
    )
    try:
        check_env_specs(env, seed=0)
        rollout = env.rollout(5)
        features = rollout["next", "tactile_features"]
        assert features.shape == (5, 5) and features.dtype == torch.float32
        assert torch.isfinite(features).all()
    finally:
        env.close()
