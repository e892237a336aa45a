"""The policy prior: its behaviour cloning, its closed-loop proposals, and CEM scoring them."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from test_planners import QuadraticReward, make_planner

from torchrl_airl.modules import PRIOR_LOG_STD_BOUNDS, PolicyPrior
from torchrl_airl.objectives import PolicyPriorLoss
from torchrl_airl.planners import CEMOptimizer
from torchrl_airl.trainers import fit_policy_prior

LOW, HIGH = -torch.ones(2), torch.ones(2)


def cloned_prior(obs, action, steps=600, weights=None, seed=0) -> PolicyPrior:
    torch.manual_seed(seed)
    prior = PolicyPrior(obs.shape[-1], LOW, HIGH, hidden_size=64)
    loss = PolicyPriorLoss(prior)
    data = TensorDict({"observation": obs, "action": action}, [obs.shape[0]])
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(seed)
    fit_policy_prior(loss, data, optimizer=opt, steps=steps, weights=weights, generator=g)
    return prior


def test_weighted_cloning_follows_the_weighted_in_transitions_only():
    # Two behaviours in the same states: +0.6 in the weighted-in half, -0.6 in the other.
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(200, 2, generator=g).repeat(2, 1)
    action = torch.full((400, 2), 0.6)
    action[200:] = -0.6
    weights = torch.zeros(400)
    weights[:200] = 1.0
    prior = cloned_prior(obs, action, weights=weights)
    mean, std = prior(torch.randn(50, 2, generator=g))
    assert (mean - 0.6).abs().max() < 0.1
    assert std.max() < 0.2, "one consistent behaviour: the std shrinks"
    # Unweighted, the same data has two modes: the mean sits between them, the std spans them.
    mean, std = cloned_prior(obs, action)(torch.randn(50, 2, generator=g))
    assert mean.abs().max() < 0.2 and std.min() > 0.4


def test_bad_weights_and_actions_are_named():
    prior = PolicyPrior(2, LOW, HIGH, hidden_size=8)
    loss = PolicyPriorLoss(prior)
    data = TensorDict({"observation": torch.randn(10, 2), "action": torch.zeros(10, 2)}, [10])
    opt = torch.optim.Adam(loss.parameters())
    with pytest.raises(ValueError, match="one value per transition"):
        fit_policy_prior(loss, data, optimizer=opt, steps=1, weights=torch.ones(9))
    with pytest.raises(ValueError, match="not all zero"):
        fit_policy_prior(loss, data, optimizer=opt, steps=1, weights=torch.zeros(10))
    with pytest.raises(ValueError, match=r"action must be \[\.\.\., 2\]"):
        loss(TensorDict({"observation": torch.randn(4, 2), "action": torch.zeros(4, 3)}, [4]))
    with pytest.raises(ValueError, match="missing"):
        loss(TensorDict({"observation": torch.randn(4, 2)}, [4]))
    with pytest.raises(ValueError, match="finite bounds"):
        PolicyPrior(2, LOW, LOW)


def test_the_prior_std_stays_within_its_bounds():
    prior = PolicyPrior(2, LOW, HIGH, hidden_size=8)
    with torch.no_grad():
        prior.log_std.fill_(-50.0)
    assert prior(torch.zeros(1, 2))[1].min().item() == pytest.approx(
        math.exp(PRIOR_LOG_STD_BOUNDS[0]), rel=1e-5
    )
    with torch.no_grad():
        prior.log_std.fill_(50.0)
    assert prior(torch.zeros(1, 2))[1].max().item() == pytest.approx(1.0)


def test_proposals_follow_the_prior_closed_loop_through_the_model():
    # A prior cloned from a = -0.5 o, on the exact model o' = o + a: each proposed action is
    # the prior's at the state the previous ones led to (o halves each step), not a repeat.
    g = torch.Generator().manual_seed(1)
    obs = torch.rand(2000, 2, generator=g) * 2 - 1
    prior = cloned_prior(obs, -0.5 * obs, steps=1500)
    planner = make_planner(
        QuadraticReward((0.0, 0.0)), policy_prior=prior, num_prior_samples=4, planning_horizon=3
    )
    start = torch.tensor([[0.8, -0.6]])
    proposals = planner.propose(start)
    assert proposals.shape == (1, 4, 3, 2)
    state = start.clone()
    for t in range(3):
        expected = -0.5 * state
        assert (proposals[0, :, t] - expected).abs().max() < 0.15
        state = state + expected


def test_cem_scores_proposals_in_every_iteration_and_returns_the_best():
    target = torch.tensor([0.9, -0.9])

    def objective(a):  # [B, N, H, A] -> [B, N]: sharp, far from the initial mean
        return -((a - target) ** 2).sum((-1, -2))

    cem = CEMOptimizer(optim_steps=1, num_candidates=8, top_k=2)
    mean, std = torch.zeros(1, 3, 2), 0.05 * torch.ones(1, 3, 2)
    g = torch.Generator().manual_seed(0)
    plain = cem.optimize(objective, mean, std, LOW, HIGH, generator=g)
    proposal = target.expand(1, 1, 3, 2).clone()
    with_prior = cem.optimize(objective, mean, std, LOW, HIGH, generator=g, proposals=proposal)
    torch.testing.assert_close(with_prior.actions, proposal[:, 0])
    assert with_prior.index.item() == 1, "after the kept mean"
    assert with_prior.value.item() > plain.value.item()
    with pytest.raises(ValueError, match="proposals must be"):
        cem.optimize(objective, mean, std, LOW, HIGH, proposals=torch.zeros(1, 2, 4, 2))
    with pytest.raises(ValueError, match="leave no sampled candidate"):
        cem.optimize(objective, mean, std, LOW, HIGH, proposals=torch.zeros(1, 7, 3, 2))


def test_a_planner_with_a_good_prior_plans_better_with_a_small_search():
    # Goal far along +x, +y: one CEM step of 30 candidates from the centre does not get there,
    # the prior's proposals (cloned from "push +x, +y at 0.9") do.
    obs = torch.randn(500, 2)
    prior = cloned_prior(obs, torch.full((500, 2), 0.9))
    kwargs = dict(optim_steps=1, num_candidates=30, top_k=5, planning_horizon=5)
    state = TensorDict({"observation": torch.zeros(2)}, [])
    plain = make_planner(QuadraticReward((5.0, 5.0)), **kwargs)(state.clone())
    guided = make_planner(
        QuadraticReward((5.0, 5.0)), policy_prior=prior, num_prior_samples=4, **kwargs
    )(state.clone())
    assert guided["feef_value"].item() > plain["feef_value"].item()
    assert (guided["action"] > 0.8).all()


def test_the_planner_refuses_a_prior_that_does_not_fit():
    with pytest.raises(ValueError, match="policy_prior maps 3 observation features"):
        make_planner(QuadraticReward((0.0, 0.0)), policy_prior=PolicyPrior(3, LOW, HIGH))
    with pytest.raises(ValueError, match="num_prior_samples must be in"):
        make_planner(
            QuadraticReward((0.0, 0.0)),
            policy_prior=PolicyPrior(2, LOW, HIGH),
            num_candidates=10,
            num_prior_samples=9,
        )
    with pytest.raises(ValueError, match="must be a PolicyPrior"):
        make_planner(QuadraticReward((0.0, 0.0)), policy_prior=lambda o: o)
