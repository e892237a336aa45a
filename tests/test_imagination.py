"""PlanningModel: the bf16 planning copy agrees with the fp32 model and follows its weights."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer

from torchrl_airl.feef import FEEF
from torchrl_airl.imagination import PlanningModel, resolve_precision
from torchrl_airl.objectives import WorldModelLoss, fit_world_model
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.world_model import (
    DerivedFeatures,
    EnsembleModelEnv,
    ProbabilisticEnsemble,
    RewardModel,
)

OBS_DIM, ACTION_DIM = 10, 2
# Measured on this CPU over 3 seeds, with and without aleatoric noise (E=5, 3x200, H=15, P=400):
# worst value error 0.75% of max |value|, Spearman >= 0.9999, top-40 overlap 40/40. The bounds
# below leave a margin of ~3x on the error and allow 4 of 40 elites to differ.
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
    spec = Bounded(-1.0, 1.0, shape=(ACTION_DIM,))
    env = EnsembleModelEnv(ensemble, reward, action_spec=spec, feef=FEEF(1.0, 0.01), sample=sample)
    return env, obs[:1].expand(400, OBS_DIM), torch.rand(400, 15, ACTION_DIM) * 2 - 1


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ranks = torch.stack([a.argsort().argsort(), b.argsort().argsort()]).float()
    return torch.corrcoef(ranks)[0, 1].item()


def both(env, obs, actions, dtype):
    with torch.no_grad():
        ref = env.imagine(obs, actions, torch.Generator().manual_seed(0))
    got = PlanningModel(env, dtype).imagine(obs, actions, torch.Generator().manual_seed(0))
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
    ref = PlanningModel(env, torch.float32, align=1).imagine(obs, actions, generator)
    padded = PlanningModel(env, torch.float32, align=align)
    assert padded.dynamics.input_width % align == 0
    got = padded.imagine(obs, actions, torch.Generator().manual_seed(0))
    for r, g in zip(ref, got, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-5, atol=1e-5)


def test_bf16_copy_is_refreshed_after_a_fit():
    env, obs, actions = make_env(0, sample=False, hidden=32)
    planner = FEEFPlanner(
        env, planning_horizon=3, optim_steps=1, num_candidates=8, top_k=2, precision="bf16"
    )
    fast = planner.planning_model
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
    fit_world_model(WorldModelLoss(env.ensemble, env.reward), buffer, max_steps=5, batch_size=64)
    assert fast.is_stale(), "a fit must mark the planning copy stale"
    ref, got = both(env, obs[:16], actions[:16], torch.bfloat16)  # a fresh copy, for reference
    value = fast.imagine(obs[:16], actions[:16], torch.Generator().manual_seed(0))[0]
    assert not fast.is_stale()
    torch.testing.assert_close(value, got[0])
    # Writes through .data bypass version counters: sync_model() is the explicit refresh.
    env.ensemble.net.weights[0].data.mul_(3.0)
    assert not fast.is_stale()
    planner.sync_model()
    torch.testing.assert_close(
        fast.imagine(obs[:16], actions[:16], torch.Generator().manual_seed(0))[0],
        both(env, obs[:16], actions[:16], torch.bfloat16)[1][0],
    )


def test_precision_choice():
    assert resolve_precision("fp32") == "fp32"
    assert resolve_precision("auto") in ("bf16", "fp32")
    env = make_env(0, hidden=8)[0]
    # Both precisions score on a packed copy; fp32's has the values of env.imagine (above).
    assert FEEFPlanner(env, precision="fp32").planning_model.dtype == torch.float32
    assert FEEFPlanner(env, precision="bf16").planning_model.dtype == torch.bfloat16
    with pytest.raises(ValueError, match="precision"):
        FEEFPlanner(env, precision="fp8")


@pytest.mark.parametrize(
    "inputs", [("obs", "action", "next_obs"), ("next_obs",), ("obs", "next_obs"), ("action",)]
)
def test_a_reward_model_on_a_subset_of_features_plans_like_fp32(inputs):
    env, obs, actions = make_env(0, sample=False, hidden=32)
    reward = RewardModel(OBS_DIM, ACTION_DIM, input_dims=[2, 5], inputs=inputs, hidden_size=32)
    x = torch.randn(500, OBS_DIM)
    reward.update_normalizers(x, torch.rand(500, ACTION_DIM), x + 1, torch.randn(500))
    env.reward = reward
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
    env.ensemble = ensemble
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
    if precision == "fp32":
        _, _, info_gain = env.imagine(obs, actions, generator)
    else:
        _, _, info_gain = PlanningModel(env, torch.bfloat16).imagine(obs, actions, generator)
    assert info_gain.abs().max() < 1e-3
    env.sample = False  # without noise too, and a different network gives a positive gain
    with torch.no_grad():
        env.ensemble.net.weights[-1][1:].mul_(1.5)
        assert env.imagine(obs, actions)[2].min() > 0.1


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

    spec = Bounded(-1.0, 1.0, shape=(ACTION_DIM,))
    env = EnsembleModelEnv(ensemble, reward_fn, action_spec=spec, feef=FEEF(1.0, 0.01))
    generator = torch.Generator().manual_seed(0)
    if precision == "bf16":
        PlanningModel(env, torch.bfloat16).imagine(obs, actions, generator)
    else:
        env.imagine(obs, actions, generator)
    nxt = seen[-1]
    assert nxt.shape[-1] == OBS_DIM and nxt.numel() > 1000
    torch.testing.assert_close(nxt[..., 9], 2 * nxt[..., 3] - nxt[..., 4] + 0.5)
