"""PackedWorldModel: the packed planning copy agrees with the fp32 rollout, follows its weights."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer

from torchrl_airl.feef import FEEF
from torchrl_airl.modules import (
    DerivedFeatures,
    PackedWorldModel,
    ProbabilisticEnsemble,
    RewardModel,
    WorldModel,
    resolve_precision,
)
from torchrl_airl.objectives import WorldModelLoss
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.trainers import fit_world_model

OBS_DIM, ACTION_DIM = 10, 2
# Over 3 seeds, with and without aleatoric noise (E=5, 3x200, H=15, P=400), the worst value error
# measured 0.75% of max |value|, Spearman >= 0.9999, top-40 overlap 40/40. The bounds below leave
# a margin of ~3x on the error and allow 4 of 40 elites to differ.
VALUE_RTOL = 0.02
MIN_SPEARMAN = 0.99
MIN_TOP_K_OVERLAP = 0.9
TOP_K = 40


def make_env(seed: int, sample: bool = True, activation: str = "relu", hidden: int = 200):
    torch.manual_seed(seed)
    ensemble = ProbabilisticEnsemble(OBS_DIM, ACTION_DIM, hidden_size=hidden, activation=activation)
    reward = RewardModel(OBS_DIM, ACTION_DIM, hidden_size=hidden, activation=activation)
    # Non-trivial normalisers, so the test exercises them.
    obs = torch.randn(2000, OBS_DIM) * 3 + 1
    action = torch.rand(2000, ACTION_DIM) * 2 - 1
    next_obs = obs + 0.3 * torch.randn(2000, OBS_DIM) + 0.1 * action.sum(-1, keepdim=True)
    ensemble.update_normalizers(obs, action, next_obs)
    reward.update_normalizers(obs, action, next_obs, torch.randn(2000))
    env = Case(WorldModel(ensemble, reward), FEEF(1.0, 0.01), sample)
    return env, obs[:1].expand(400, OBS_DIM), torch.rand(400, 15, ACTION_DIM) * 2 - 1


class Case:
    """A world model, the FEEF that scores it, and whether it imagines with noise."""

    def __init__(self, model: WorldModel, feef: FEEF, sample: bool) -> None:
        self.model, self.feef, self.sample = model, feef, sample

    @property
    def ensemble(self) -> ProbabilisticEnsemble:
        return self.model.ensemble

    def imagine(self, obs, actions, generator=None, backend=None):
        """FEEF terms of the reference rollout, or of ``backend``'s (a PackedWorldModel)."""
        with torch.no_grad():
            imagine = self.model.imagine if backend is None else backend.imagine
            rollout = imagine(obs, actions, sample=self.sample, generator=generator)
            return self.feef(rollout, generator=generator)

    def planner(self, **kwargs) -> FEEFPlanner:
        spec = Bounded(-1.0, 1.0, shape=(ACTION_DIM,))
        return FEEFPlanner(self.model, self.feef, spec, sample=self.sample, **kwargs)


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ranks = torch.stack([a.argsort().argsort(), b.argsort().argsort()]).float()
    return torch.corrcoef(ranks)[0, 1].item()


def both(env, obs, actions, dtype):
    ref = env.imagine(obs, actions, torch.Generator().manual_seed(0))
    backend = PackedWorldModel(env.model, dtype)
    got = env.imagine(obs, actions, torch.Generator().manual_seed(0), backend)
    return ref, got


@pytest.mark.parametrize("seed, sample", [(0, True), (1, False)])
def test_bf16_values_agree_and_rank_like_fp32(seed, sample):
    env, obs, actions = make_env(seed, sample)
    ref, got = both(env, obs, actions, torch.bfloat16)
    for name, r, g in zip(("value", "extrinsic", "info_gain"), ref, got, strict=True):
        err = (g - r).abs().max() / r.abs().max()
        assert err < VALUE_RTOL, f"{name}: bf16 error {err:.4f} of max |{name}|"
    value_ref, value = ref[0], got[0]
    assert spearman(value_ref, value) > MIN_SPEARMAN
    top_ref = set(value_ref.topk(TOP_K).indices.tolist())
    overlap = len(top_ref & set(value.topk(TOP_K).indices.tolist())) / TOP_K
    assert overlap >= MIN_TOP_K_OVERLAP, f"top-{TOP_K} overlap {overlap}"


@pytest.mark.parametrize("activation", ["relu", "silu"])
def test_fp32_packing_is_exact(activation):
    # Folded biases (relu) and separate biases (silu: silu(1) != 1) both reproduce imagine.
    env, obs, actions = make_env(0, activation=activation, hidden=32)
    ref, got = both(env, obs, actions, torch.float32)
    for r, g in zip(ref, got, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("activation", ["relu", "silu"])
@pytest.mark.parametrize("align", [1, 16, 32])
def test_zero_padding_of_the_packed_weights_leaves_the_values_unchanged(activation, align):
    # Padding is a speed choice (AMX tiles): fp32 values must not depend on it.
    env, obs, actions = make_env(0, activation=activation, hidden=20)
    generator = torch.Generator().manual_seed(0)
    ref = env.imagine(obs, actions, generator, PackedWorldModel(env.model, torch.float32, align=1))
    padded = PackedWorldModel(env.model, torch.float32, align=align)
    assert padded.dynamics.input_width % align == 0
    got = env.imagine(obs, actions, torch.Generator().manual_seed(0), padded)
    for r, g in zip(ref, got, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-5, atol=1e-5)


def test_bf16_copy_is_refreshed_after_a_fit():
    env, obs, actions = make_env(0, sample=False, hidden=32)
    planner = env.planner(
        planning_horizon=3, optim_steps=1, num_candidates=8, top_k=2, precision="bf16"
    )
    fast = planner.backend
    assert not fast.is_stale()
    n = 256
    data = TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM),
            "action": torch.rand(n, ACTION_DIM) * 2 - 1,
            "next": {"observation": torch.randn(n, OBS_DIM), "reward": torch.randn(n, 1)},
        },
        batch_size=[n],
    )
    buffer = ReplayBuffer(storage=LazyTensorStorage(n))
    buffer.extend(data)
    loss = WorldModelLoss(env.ensemble, env.model.reward)
    fit_world_model(loss, buffer, max_steps=5, batch_size=64)
    assert fast.is_stale(), "a fit must mark the planning copy stale"
    ref, got = both(env, obs[:16], actions[:16], torch.bfloat16)  # a fresh copy, for reference
    value = env.imagine(obs[:16], actions[:16], torch.Generator().manual_seed(0), fast)[0]
    assert not fast.is_stale()
    torch.testing.assert_close(value, got[0])
    # Writes through .data bypass version counters: sync_model() is the explicit refresh.
    env.ensemble.net.weights[0].data.mul_(3.0)
    assert not fast.is_stale()
    planner.sync_model()
    torch.testing.assert_close(
        env.imagine(obs[:16], actions[:16], torch.Generator().manual_seed(0), fast)[0],
        both(env, obs[:16], actions[:16], torch.bfloat16)[1][0],
    )


def test_precision_choice():
    assert resolve_precision("fp32") == "fp32"
    assert resolve_precision("auto") in ("bf16", "fp32")
    env = make_env(0, hidden=8)[0]
    # Both precisions score on a packed copy; fp32's has the reference rollout's values (above).
    assert env.planner(precision="fp32").backend.dtype == torch.float32
    assert env.planner(precision="bf16").backend.dtype == torch.bfloat16
    with pytest.raises(ValueError, match="precision"):
        env.planner(precision="fp8")


@pytest.mark.parametrize(
    "inputs", [("obs", "action", "next_obs"), ("next_obs",), ("obs", "next_obs"), ("action",)]
)
def test_a_reward_model_on_a_subset_of_features_plans_like_fp32(inputs):
    env, obs, actions = make_env(0, sample=False, hidden=32)
    reward = RewardModel(OBS_DIM, ACTION_DIM, input_dims=[2, 5], inputs=inputs, hidden_size=32)
    x = torch.randn(500, OBS_DIM)
    reward.update_normalizers(x, torch.rand(500, ACTION_DIM), x + 1, torch.randn(500))
    env.model.reward = reward
    for dtype in (torch.float32, torch.bfloat16):
        ref, got = both(env, obs, actions, dtype)
        err = (got[1] - ref[1]).abs().max() / ref[1].abs().max()
        assert err < VALUE_RTOL, f"{dtype}: extrinsic error {err:.4f}"


def test_an_ensemble_on_a_subset_of_features_plans_like_fp32():
    env, obs, actions = make_env(0, sample=True, hidden=32)
    ensemble = ProbabilisticEnsemble(OBS_DIM, ACTION_DIM, hidden_size=32, input_dims=[1, 4, 7])
    x = torch.randn(500, OBS_DIM) * 2
    action = torch.rand(500, ACTION_DIM) * 2 - 1
    ensemble.update_normalizers(x, action, x + 0.1 * torch.randn(500, OBS_DIM))
    env.model.ensemble = ensemble
    for dtype in (torch.float32, torch.bfloat16):
        ref, got = both(env, obs, actions, dtype)
        err = (got[0] - ref[0]).abs().max() / ref[0].abs().max()
        assert err < VALUE_RTOL, f"{dtype}: value error {err:.4f}"


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_copies_of_one_member_have_no_information_gain_with_sampled_noise(precision):
    # The aleatoric draw is shared by the members: with one draw each, five copies of one network
    # drifted apart on noise alone and their "disagreement" scored ~28 nats over 10 steps.
    env, obs, actions = make_env(0, sample=True, hidden=32)
    with torch.no_grad():
        for p in env.ensemble.parameters():
            p.copy_(p[:1].expand_as(p))
    generator = torch.Generator().manual_seed(0)
    backend = None if precision == "fp32" else PackedWorldModel(env.model, torch.bfloat16)
    _, _, info_gain = env.imagine(obs, actions, generator, backend)
    assert info_gain.abs().max() < 1e-3
    env.sample = False  # without noise too, and a different network gives a positive gain
    with torch.no_grad():
        env.ensemble.net.weights[-1][1:].mul_(1.5)
        assert env.imagine(obs, actions)[2].min() > 0.01


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_derived_features_follow_the_imagined_state_they_are_a_map_of(precision):
    # Feature 9 stands for 2 * o_3 - o_4 + 0.5 (an object-minus-tool coordinate after an
    # ObservationNorm): every imagined state, noise included, keeps it so.
    weight = torch.zeros(1, OBS_DIM)
    weight[0, 3], weight[0, 4] = 2.0, -1.0
    derived = DerivedFeatures([9], weight, torch.tensor([0.5]))
    trained, obs, actions = make_env(0, sample=True, hidden=32)
    ensemble = ProbabilisticEnsemble(OBS_DIM, ACTION_DIM, hidden_size=32, derived=derived)
    ensemble.load_state_dict(trained.ensemble.state_dict())
    seen = []  # the imagined next states, read back through a known reward function

    def reward_fn(obs, action, next_obs):
        seen.append(next_obs)
        return next_obs[..., 0]

    env = Case(WorldModel(ensemble, reward_fn), FEEF(1.0, 0.01), sample=True)
    generator = torch.Generator().manual_seed(0)
    backend = PackedWorldModel(env.model, torch.bfloat16) if precision == "bf16" else None
    env.imagine(obs, actions, generator, backend)
    nxt = seen[-1]
    assert nxt.shape[-1] == OBS_DIM and nxt.numel() > 1000
    torch.testing.assert_close(nxt[..., 9], 2 * nxt[..., 3] - nxt[..., 4] + 0.5)


def test_the_reward_scratch_block_follows_the_rollout_shape():
    # H * E * P rows agree (2 * 5 * 6 == 3 * 5 * 4) but (H, P) differ: the kept fp32 block of
    # the reward's inputs must not be reused for the other shape.
    env, obs, _ = make_env(0, sample=False, hidden=16)
    backend = PackedWorldModel(env.model, torch.float32)
    for horizon, trajectories in ((2, 6), (3, 4)):
        actions = torch.rand(trajectories, horizon, ACTION_DIM) * 2 - 1
        got = env.imagine(obs[:trajectories], actions, None, backend)
        ref = env.imagine(obs[:trajectories], actions)
        torch.testing.assert_close(got.value, ref.value, rtol=1e-4, atol=1e-4)


def test_both_backends_return_one_rollout_contract():
    env, obs, actions = make_env(0, sample=True, hidden=16)
    obs, actions = obs[:6], actions[:6, :4]
    backend = PackedWorldModel(env.model, torch.float32)
    with torch.no_grad():
        ref = env.model.imagine(obs, actions, generator=torch.Generator().manual_seed(1))
    got = backend.imagine(obs, actions, generator=torch.Generator().manual_seed(1))
    assert type(got) is type(ref)
    for name in ("states", "delta_mean", "log_var", "mean", "var", "reward", "changing"):
        r, g = getattr(ref, name), getattr(got, name)
        assert g.shape == r.shape, name  # [E, P, H(+1), D], [E, P, H], [D]
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-4, msg=name)
    torch.testing.assert_close(ref.var, ref.log_var.exp())
    std = env.ensemble.target_normalizer.std
    torch.testing.assert_close(ref.mean, ref.states[:, :, :-1] / std + ref.delta_mean)
