"""Specification of ActionRepeat: TorchRL's frame skip, stopping at the episode's end, pooling."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import GymEnv, GymWrapper, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_airl.transforms import ActionRepeat, TactileFeatures


class Taps(gym.Env):
    """A pad touched at the steps of ``contact_steps`` only (1-based); the episode ends at ``end``.

    Observation ``state`` = [step count, last action]; reward = the step count; the contact is a
    square of depth 1 whose column moves with the step, so pooled and last touches differ.
    """

    def __init__(self, contact_steps=(1, 5), end=10):
        self.observation_space = gym.spaces.Dict(
            {
                "state": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "tactile_depth": gym.spaces.Box(0.0, 5.0, (4, 8), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.contact_steps, self.end = set(contact_steps), end

    def _obs(self, action=0.0):
        depth = np.zeros((4, 8), np.float32)
        if self.t in self.contact_steps:
            depth[:, self.t % 8] = 1.0
        return {"state": np.array([self.t, action], np.float32), "tactile_depth": depth}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(float(action[0])), float(self.t), self.t >= self.end, False, {}


def repeated(repeat, pool=None, **kwargs):
    return TransformedEnv(GymWrapper(Taps(**kwargs)), ActionRepeat(repeat, pool=pool))


def test_specs_are_those_of_the_env():
    check_env_specs(repeated(3, pool={"tactile_depth": "max"}))


def test_each_action_runs_repeat_steps_and_the_rewards_add_up():
    out = repeated(4).rollout(2)
    torch.testing.assert_close(out["next", "observation"][:, 0], torch.tensor([4.0, 8.0]))
    torch.testing.assert_close(out["next", "reward"].squeeze(-1), torch.tensor([10.0, 26.0]))


def half_forward(td):
    return td.set("action", torch.full((1,), 0.5))


def test_agrees_with_gym_env_frame_skip_without_pooling():
    gym.register("TestTaps-v0", entry_point=Taps)
    try:
        ours = TransformedEnv(GymEnv("TestTaps-v0"), ActionRepeat(3)).rollout(5, half_forward)
        torchrl = GymEnv("TestTaps-v0", frame_skip=3).rollout(5, half_forward)
    finally:
        gym.registry.pop("TestTaps-v0")
    assert ours.batch_size == torchrl.batch_size == (4,), "the episode ends at step 10"
    for key in [("next", "observation"), ("next", "reward"), ("next", "done")]:
        torch.testing.assert_close(ours[key], torchrl[key])


def test_stops_repeating_once_the_episode_is_done():
    out = repeated(4, end=6).rollout(5)
    assert out.batch_size == (2,)
    torch.testing.assert_close(out["next", "observation"][:, 0], torch.tensor([4.0, 6.0]))
    assert out["next", "reward"][-1].item() == 5.0 + 6.0


def test_max_pooling_keeps_a_contact_that_the_last_step_has_lost():
    last = repeated(4).rollout(1)["next", "tactile_depth"]
    pooled = repeated(4, pool={"tactile_depth": "max"}).rollout(1)["next", "tactile_depth"]
    assert last.sum() == 0, "no contact at step 4"
    assert pooled.sum() == 4.0 and pooled[0, :, 1].eq(1.0).all(), "step 1's contact"


def test_mean_pooling_averages_over_the_steps_taken():
    pooled = repeated(4, pool={"tactile_depth": "mean"}).rollout(2)["next", "tactile_depth"]
    torch.testing.assert_close(pooled.sum((-1, -2)), torch.tensor([1.0, 1.0]))  # 4 px / 4 steps


def test_tactile_features_downstream_read_the_pooled_touch():
    env = TransformedEnv(GymWrapper(Taps()), ActionRepeat(4, pool={"tactile_depth": "max"}))
    env.append_transform(TactileFeatures(features=("mu_x", "sigma")))
    features = env.rollout(2)["next", "tactile_features"]
    torch.testing.assert_close(features[:, 1], torch.tensor([4.0, 4.0]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"repeat": 0}, "repeat"),
        ({"repeat": 2.5}, "repeat"),
        ({"repeat": 2, "pool": {"x": "min"}}, "pool"),
    ],
)
def test_bad_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ActionRepeat(**kwargs)


def test_a_batched_env_is_refused():
    env = TransformedEnv(SerialEnv(2, lambda: GymWrapper(Taps())), ActionRepeat(2))
    with pytest.raises(ValueError, match="unbatched"):
        env.rollout(1)
