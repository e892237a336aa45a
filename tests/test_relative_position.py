"""RelativePosition, the transform checklist of TorchRL's own: specs on single, serial and
parallel envs, a replay buffer, a compose; and its derived features, exact after a norm."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, ObservationNorm, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_airl.transforms import RelativePosition

PAIRS = [(1, 0), (4, 2)]


def make_env():
    return TransformedEnv(ContinuousActionVecMockEnv(), RelativePosition(PAIRS))


def appended(obs: torch.Tensor) -> torch.Tensor:
    return torch.stack([obs[..., a] - obs[..., b] for a, b in PAIRS], dim=-1)


def test_single_env_spec_and_values():
    env = make_env()
    check_env_specs(env)
    base_dim = env.base_env.observation_spec["observation"].shape[-1]
    assert env.observation_spec["observation"].shape == (base_dim + len(PAIRS),)
    rollout = env.rollout(3)
    for obs in (rollout["observation"], rollout["next", "observation"]):
        torch.testing.assert_close(obs[..., base_dim:], appended(obs[..., :base_dim]))


@pytest.mark.parametrize("batched", [SerialEnv, ParallelEnv])
def test_batched_envs(batched):
    # The transform inside each worker, and around the batched env.
    inside = batched(2, make_env)
    outside = TransformedEnv(batched(2, ContinuousActionVecMockEnv), RelativePosition(PAIRS))
    try:
        for env in (inside, outside):
            check_env_specs(env)
            obs = env.rollout(2)["next", "observation"]
            assert obs.shape == (2, 2, 7 + len(PAIRS))
            torch.testing.assert_close(obs[..., 7:], appended(obs[..., :7]))
    finally:
        inside.close()
        outside.close()


def test_replay_buffer_transform():
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(10), transform=RelativePosition(PAIRS), batch_size=4
    )
    buffer.extend(TensorDict({"observation": torch.randn(10, 5)}, [10]))
    obs = buffer.sample()["observation"]
    assert obs.shape == (4, 7)
    torch.testing.assert_close(obs[:, 5:], appended(obs[:, :5]))


def test_compose_with_other_keys():
    t = Compose(RelativePosition([(1, 0)], in_keys=["a"], out_keys=["b"]))
    td = t(TensorDict({"a": torch.tensor([2.0, 7.0])}))
    assert td["a"].tolist() == [2.0, 7.0] and td["b"].tolist() == [2.0, 7.0, 5.0]


def test_derived_features_are_exact_after_a_norm():
    env = make_env()
    env.append_transform(ObservationNorm(in_keys=["observation"], standard_normal=True))
    env.transform[-1].init_stats(20)
    norm = env.transform[-1]
    derived = env.transform[0].derived_features(norm.loc, norm.scale)
    obs = env.rollout(5)["next", "observation"]
    assert list(derived.index) == [7, 8]
    assert derived.weight[:, derived.index].eq(0).all()
    torch.testing.assert_close(obs[:, derived.index], obs @ derived.weight.T + derived.bias)


def test_bad_pairs_and_observations_are_named():
    with pytest.raises(ValueError, match="pairs must be"):
        RelativePosition([])
    with pytest.raises(ValueError, match="pairs must be"):
        RelativePosition([(0, 1, 2)])
    with pytest.raises(ValueError, match="in_keys but"):
        RelativePosition([(0, 1)], in_keys=["a", "b"], out_keys=["c"])
    with pytest.raises(ValueError, match="index 5 is out of range"):
        RelativePosition([(5, 0)])(TensorDict({"observation": torch.zeros(3)}))
    with pytest.raises(ValueError, match="must both cover the output"):
        RelativePosition([(5, 0)]).derived_features(torch.zeros(4), torch.ones(4))
