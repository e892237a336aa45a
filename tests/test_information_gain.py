"""The information gain and imagination stay true: bounds, exact limits, shifts, float32,
first contact, unbiased plan choice, and bf16's ranking of candidates."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_airl.feef import FEEF, information_gain
from torchrl_airl.modules import (
    PackedWorldModel,
    ProbabilisticEnsemble,
    RunningNormalizer,
    WorldModel,
)
from torchrl_airl.objectives import WorldModelLoss
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.trainers import fit_world_model

BOUNDED = ("bhattacharyya", "kl")


def random_ensembles(members: int, cases: int, dim: int, generator):
    """Means from 0 to 1e6 stds apart, log-variances from -8 to 8: ``[E, cases, D]``."""
    scale = torch.logspace(-3, 6, cases).view(1, cases, 1)
    mean = torch.randn(members, cases, dim, generator=generator) * scale
    var = torch.exp(torch.empty(members, cases, dim).uniform_(-8, 8, generator=generator))
    return mean, var


@pytest.mark.parametrize("estimator", BOUNDED)
@pytest.mark.parametrize("members", [2, 5, 7])
def test_the_gain_is_bounded_by_log_e(estimator, members):
    g = torch.Generator().manual_seed(members)
    for dim in (1, 4, 15):
        mean, var = random_ensembles(members, 400, dim, g)
        gain = information_gain(mean, var, estimator)
        assert torch.isfinite(gain).all()
        assert (gain >= 0).all() and (gain <= math.log(members)).all()


@pytest.mark.parametrize("estimator", BOUNDED)
def test_the_gain_is_exact_for_identical_members_and_at_large_separation(estimator):
    g = torch.Generator().manual_seed(0)
    one = torch.randn(1, 30, 6, generator=g) * 100
    var = torch.rand(1, 30, 6, generator=g) + 0.01
    identical = information_gain(one.expand(5, -1, -1), var.expand(5, -1, -1), estimator)
    assert identical.abs().max() < 1e-6
    # Five members at distinct places 1e4 stds apart: the member is known from the prediction.
    apart = torch.randn(5, 30, 6, generator=g) * 1e4
    gain = information_gain(apart, torch.ones_like(apart), estimator)
    torch.testing.assert_close(gain, torch.full_like(gain, math.log(5)))
    # The unbounded moment-matched estimate grows past log E instead.
    assert (information_gain(apart, torch.ones_like(apart), "gaussian") > math.log(5) + 5).all()


@pytest.mark.parametrize("estimator", [*BOUNDED, "gaussian", "knn"])
def test_the_gain_is_unchanged_by_a_shift_of_every_mean(estimator):
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(5, 64, 3, generator=g)
    var = torch.rand(5, 64, 3, generator=g) + 0.5

    def gain(m):
        return information_gain(m, var, estimator, generator=torch.Generator().manual_seed(1))

    for shift in (1e3, -1e4):
        torch.testing.assert_close(gain(mean + shift), gain(mean), rtol=1e-3, atol=1e-3)


def test_a_feature_that_never_changed_is_judged_relative_to_its_scale_in_float32():
    # A constant descent of 2e-3 per step from 0.4 and 1000: its change is constant but for
    # float32 rounding, a variance of ~1e-15 that a `var > 0` test took for a changing feature.
    steps = torch.arange(500, dtype=torch.float32)
    descent = torch.stack([0.4 - 2e-3 * steps, 1000.0 - 2e-3 * steps], -1)
    change = descent[1:] - descent[:-1]
    assert change.var(0).max() > 0  # rounding, not change
    norm = RunningNormalizer(2)
    norm.update(change)
    assert not norm.spread[0]  # rounding of 0.4: within 1e-5 of the change itself
    # Rounding of 1000 is 3 % of the change: judged against the feature's own magnitude.
    assert not norm.has_spread(descent.abs().mean(0)).any()
    moving = RunningNormalizer(1)
    moving.update(torch.randn(500, 1) * 1e-4 + 2e-3)  # a change that does vary, if little
    assert moving.spread.all()
    # In an ensemble: the information gain leaves the constant feature out.
    obs = torch.cat([descent[:-1], torch.randn(499, 1)], -1)
    next_obs = torch.cat([descent[1:], obs[:, 2:] + 0.1 * torch.randn(499, 1)], -1)
    ensemble = ProbabilisticEnsemble(3, 1, ensemble_size=5, hidden_size=16)
    ensemble.update_normalizers(obs, torch.rand(499, 1), next_obs)
    assert ensemble.changing_features.tolist() == [False, False, True]
    model = WorldModel(ensemble, lambda o, a, n: n[..., 2])
    with torch.no_grad():
        rollout = model.imagine(obs[:8], torch.rand(8, 4, 1), sample=False)
    every = FEEF()(rollout).info_gain
    only_the_changing = FEEF(info_gain_dims=[2])(rollout).info_gain
    torch.testing.assert_close(every, only_the_changing)


@pytest.mark.parametrize("backend", ["reference", "fp32", "bf16"])
def test_imagined_rollouts_stay_finite_at_first_contact(backend):
    # The touch (feature 2) is 0 in every transition of the fit's data; the imagined first
    # contact brings it to 26. Its normaliser has no spread, so it enters the network as 0,
    # not at 26 / 1e-6 = 2.6e7 standard deviations.
    torch.manual_seed(0)
    n = 400
    obs = torch.cat([torch.randn(n, 2), torch.zeros(n, 1)], -1)
    action = torch.rand(n, 1) * 2 - 1
    next_obs = obs.clone()
    next_obs[:, :2] += 0.1 * action
    data = TensorDict(
        {"observation": obs, "action": action, "next": {"observation": next_obs}}, batch_size=[n]
    )
    ensemble = ProbabilisticEnsemble(3, 1, ensemble_size=5, hidden_size=32)
    fit_world_model(WorldModelLoss(ensemble), data, max_steps=100)
    assert ensemble.input_normalizer.spread.tolist() == [True, True, False, True]
    model = WorldModel(ensemble, lambda o, a, n: -n[..., 0].abs())
    start = torch.tensor([[0.1, -0.2, 26.0]]).expand(16, 3)
    actions = torch.rand(16, 10, 1) * 2 - 1
    with torch.no_grad():
        if backend == "reference":
            rollout = model.imagine(start, actions)
        else:
            dtype = torch.float32 if backend == "fp32" else torch.bfloat16
            rollout = PackedWorldModel(model, dtype).imagine(start, actions)
        terms = FEEF(expl_scale=1.0)(rollout)
    assert torch.isfinite(rollout.states).all()
    assert rollout.states[..., :2].abs().max() < 10  # it moves as the fitted data does
    assert rollout.in_range.all() and torch.isfinite(terms.value).all()


def pushing_model(gain: float, bias: float = 0.0) -> WorldModel:
    """o' = o + (gain * a + bias) target stds on feature 0 (2-D state, 1-D action), r = o'_0."""
    ensemble = ProbabilisticEnsemble(2, 1, ensemble_size=3, hidden_size=2, num_hidden_layers=1)
    x, a = torch.randn(200, 2), torch.rand(200, 1) * 2 - 1
    ensemble.update_normalizers(x, a, x + 0.01 * a)
    with torch.no_grad():
        for p in ensemble.net.parameters():
            p.zero_()
        w0, w1 = ensemble.net.weights
        w0[:, 2, 0], w0[:, 2, 1] = 1.0, -1.0  # hidden [relu(a), relu(-a)]
        w1[:, 0, 0], w1[:, 1, 0] = gain, -gain
        ensemble.net.biases[1][..., 0] = bias
    return WorldModel(ensemble, lambda o, a, n: n[..., 0])


def test_imagined_states_far_outside_the_data_are_scored_as_diverged_and_counted():
    model = pushing_model(1e7)  # an action of 1 moves feature 0 by thousands of data stds
    start = torch.zeros(2, 2)
    actions = torch.zeros(2, 3, 1)
    actions[1] = 1.0
    with torch.no_grad():
        rollout = model.imagine(start, actions, sample=False)
        assert rollout.in_range.tolist() == [True, False]
        packed = PackedWorldModel(model, torch.float32).imagine(start, actions)
        assert packed.in_range.tolist() == [True, False]
        value = FEEF()(rollout).value
        assert torch.isfinite(value[0]) and torch.isnan(value[1])
        # A real start far outside the data (a first deep contact) is allowed: what counts is
        # how far the plan drifts beyond it.
        far = torch.tensor([[5e3, 0.0], [5e3, 0.0]])
        for backend in (model, PackedWorldModel(model, torch.float32)):
            assert backend.imagine(far, actions, sample=False).in_range.tolist() == [True, False]
    planner = FEEFPlanner(
        model, FEEF(), Bounded(-1.0, 1.0, (1,)), planning_horizon=3, num_candidates=16, top_k=4
    )
    out = planner(TensorDict({"observation": far[:1]}, [1]))
    assert torch.isfinite(out["feef_value"]).all()
    assert 0 < out["feef_diverged"].item() < 1  # the pushes that left the data, counted
    drifting = pushing_model(0.0, bias=1e7)  # every action leaves the data
    planner = FEEFPlanner(
        drifting, FEEF(), Bounded(-1.0, 1.0, (1,)), planning_horizon=3, num_candidates=16, top_k=4
    )
    with pytest.warns(RuntimeWarning, match="diverged"):  # a run goes on, unscored
        out = planner(TensorDict({"observation": start[:1]}, [1]))
    assert out["feef_diverged"].item() == 1.0 and out["action"].abs().max() <= 1.0
    assert torch.isnan(out["feef_value"]).all()


def noisy_known_model() -> WorldModel:
    """o' = o + a (1-D) with a predicted std of ~1.6 per step, and the reward r = o'."""
    ensemble = ProbabilisticEnsemble(1, 1, ensemble_size=3, hidden_size=2, num_hidden_layers=1)
    with torch.no_grad():
        for p in ensemble.net.parameters():
            p.zero_()
        w0, w1 = ensemble.net.weights
        b1 = ensemble.net.biases[1]
        # hidden [relu(a), relu(-a)]; outputs mean = a, raw log-variance = 1 (bounded to ~0.5)
        w0[:, 1, 0], w0[:, 1, 1] = 1.0, -1.0
        w1[:, 0, 0], w1[:, 1, 0] = 1.0, -1.0
        b1[..., 1] = 1.0
    return WorldModel(ensemble, lambda o, a, n: n[..., 0])


@pytest.mark.parametrize("sample", [False, True])
def test_plan_selection_is_unbiased_on_a_model_with_known_noise(sample):
    model = noisy_known_model()
    planner = FEEFPlanner(
        model,
        FEEF(expl_scale=0.0),
        Bounded(-1.0, 1.0, (1,)),
        planning_horizon=4,
        optim_steps=3,
        num_candidates=64,
        top_k=8,
        sample=sample,
        seed=0,
    )
    out = planner(TensorDict({"observation": torch.zeros(1)}, []))
    reported = out["feef_extrinsic"].item()
    # The chosen plan scored again on 4000 fresh noise draws: its expected extrinsic value.
    draws = 4000
    with torch.no_grad():
        rollout = planner.backend.imagine(
            torch.zeros(draws, 1),
            planner.plan.expand(draws, -1, -1),
            sample=True,
            generator=torch.Generator().manual_seed(1),
        )
        fresh = FEEF(expl_scale=0.0)(rollout).extrinsic
    expected, error = fresh.mean().item(), 3 * fresh.std().item() / math.sqrt(draws)
    if sample:  # the best of 64 noisy scores is lucky noise: the winner's curse
        assert reported > expected + 10 * error
    else:  # the mean rollouts score each plan at its expected value
        assert abs(reported - expected) < error + 1e-4


def test_bf16_keeps_the_information_gains_ranking_of_candidates():
    # A fitted model's candidates, as the planner scores them: the gain of each under the bf16
    # copy ranks them as fp32 does (Spearman >= 0.95), near-agreeing members included.
    torch.manual_seed(0)
    n, dim = 1000, 6
    obs = torch.randn(n, dim)
    action = torch.rand(n, 2) * 2 - 1
    next_obs = obs + 0.1 * torch.tanh(
        obs[:, :2].sum(-1, keepdim=True) + action.sum(-1, keepdim=True)
    )
    data = TensorDict(
        {"observation": obs, "action": action, "next": {"observation": next_obs}}, batch_size=[n]
    )
    ensemble = ProbabilisticEnsemble(dim, 2, ensemble_size=5, hidden_size=64)
    fit_world_model(
        WorldModelLoss(ensemble), data, max_steps=300, generator=torch.Generator().manual_seed(0)
    )
    model = WorldModel(ensemble, lambda o, a, n: n[..., 0])
    start = obs[:1].expand(300, dim)
    actions = torch.rand(300, 8, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    gains = {}
    for dtype in (torch.float32, torch.bfloat16):
        with torch.no_grad():
            rollout = PackedWorldModel(model, dtype).imagine(start, actions, sample=False)
            gains[dtype] = FEEF()(rollout).info_gain.clone()
    ranks = torch.stack([g.argsort().argsort() for g in gains.values()]).float()
    assert torch.corrcoef(ranks)[0, 1] >= 0.95


def test_the_resolution_keeps_the_bounds_and_lets_close_members_earn_less():
    # An observation noise of std r added to every member: still in [0, log E], 0 for
    # identical members, log E far apart; members closer than r earn less than bare ones.
    g = torch.Generator().manual_seed(0)
    mean, var = random_ensembles(5, 400, 4, g)
    for estimator in BOUNDED:
        bare = information_gain(mean, var, estimator)
        noisy = information_gain(mean, var, estimator, resolution=3.0)
        assert (noisy >= 0).all() and (noisy <= math.log(5)).all()
        assert (noisy <= bare + 1e-5).all()  # noise never adds information
        near, unit = torch.randn(5, 30, 4, generator=g), torch.ones(5, 30, 4)
        close = information_gain(near, unit, estimator, resolution=3.0)
        assert (close < 0.5 * information_gain(near, unit, estimator)).all()
        apart = torch.randn(5, 30, 4, generator=g) * 1e4
        far = information_gain(apart, torch.ones_like(apart), estimator, resolution=3.0)
        torch.testing.assert_close(far, torch.full_like(far, math.log(5)))
    with pytest.raises(ValueError, match="resolution"):
        information_gain(mean, var, resolution=-1.0)
    with pytest.raises(ValueError, match="resolution"):
        FEEF(resolution=float("nan"))
