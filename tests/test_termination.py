"""Where imagined episodes end: the termination model, its loss, and the FEEF that credits an
end once."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_airl.feef import FEEF
from torchrl_airl.modules import (
    PackedWorldModel,
    ProbabilisticEnsemble,
    RewardModel,
    Rollout,
    TerminationModel,
    WorldModel,
)
from torchrl_airl.objectives import WorldModelLoss
from torchrl_airl.trainers import fit_world_model


def rollout_with(reward, termination, members=3, dim=2) -> Rollout:
    _, trajectories, horizon = reward.shape
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(members, trajectories, horizon, dim, generator=g)
    var = torch.rand(members, trajectories, horizon, dim, generator=g) + 0.1
    states = torch.randn(members, trajectories, horizon + 1, dim, generator=g)
    return Rollout(states, mean.clone(), var.log(), mean, var, reward, termination=termination)


def last_state_value(last: torch.Tensor) -> torch.Tensor:
    return torch.full(last.shape[:-1], 10.0)


def test_an_imagined_end_is_credited_once_and_nothing_after_it_counts():
    reward = torch.ones(3, 2, 4)  # [E, P, H]
    ends = torch.zeros(3, 2, 4)
    ends[:, 0, 1] = 1.0  # trajectory 0 ends at its second step; trajectory 1 runs on
    feef = FEEF(expl_scale=1.0)
    with_ends = feef(rollout_with(reward, ends), terminal_value=last_state_value)
    without = feef(rollout_with(reward, None), terminal_value=last_state_value)
    # Steps 0 and 1 rewarded, no terminal value; the other trajectory as without ends.
    assert with_ends.extrinsic[0].item() == pytest.approx(2.0)
    assert with_ends.extrinsic[1].item() == pytest.approx(without.extrinsic[1].item())
    assert without.extrinsic[0].item() == pytest.approx(4.0 + 10.0)
    # The gain of the steps after the end is not counted, and it stays non-negative.
    assert 0 <= with_ends.info_gain[0] < without.info_gain[0]
    assert with_ends.info_gain[1].item() == pytest.approx(without.info_gain[1].item())


def test_an_end_probability_discounts_the_steps_after_it():
    reward = torch.ones(1, 1, 3)
    ends = torch.full((1, 1, 3), 0.5)
    terms = FEEF(expl_scale=0.0)(
        rollout_with(reward, ends, members=1), terminal_value=last_state_value
    )
    # 1 + 0.5 + 0.25 of reward, and V weighted by the 0.125 still running after the last step.
    assert terms.extrinsic.item() == pytest.approx(1.75 + 1.25)


@pytest.mark.parametrize("after_end", ["drop", "rate"])
def test_the_gain_after_an_end_is_dropped_or_kept_at_its_rate(after_end):
    reward = torch.ones(3, 2, 4)  # [E, P, H]
    ends = torch.zeros(3, 2, 4)
    ends[:, 0, 1] = 1.0  # trajectory 0 ends at its second step
    feef = FEEF(expl_scale=1.0, info_gain_after_end=after_end)
    rollout = rollout_with(reward, ends)
    steps = feef.info_gain(rollout.mean, rollout.var, log_var=rollout.log_var)  # [P, H]
    terms = feef(rollout_with(reward, ends))
    expected = steps[0, :2].sum() * (2.0 if after_end == "rate" else 1.0)  # 4 steps over 2
    assert terms.info_gain[0].item() == pytest.approx(expected.item(), rel=1e-5)
    assert terms.info_gain[1].item() == pytest.approx(steps[1].sum().item(), rel=1e-5)
    # Either way within the estimator's range: [0, log E] nats a step, over H steps.
    assert 0 <= terms.info_gain.min() and terms.info_gain.max() <= 4 * math.log(3) + 1e-6


def test_an_unknown_rule_for_the_gain_after_an_end_names_the_choices():
    with pytest.raises(ValueError, match="'drop', 'rate'"):
        FEEF(info_gain_after_end="keep")


def test_termination_of_another_shape_is_refused():
    with pytest.raises(ValueError, match="termination must be"):
        FEEF()(rollout_with(torch.ones(3, 2, 4), torch.zeros(3, 2, 3)))


def test_under_a_reward_prior_the_steps_after_an_end_are_dropped_not_scored_as_zero():
    # A prior preferring reward 1: a reward of 0 after the end would score its (negative)
    # log-density, not nothing.
    reward = torch.ones(3, 1, 4)
    ends = torch.zeros(3, 1, 4)
    ends[:, 0, 0] = 1.0  # ends at its first step
    feef = FEEF(expl_scale=0.0, prior_mean=1.0)
    full = feef(rollout_with(reward, None)).extrinsic.item()
    one_step = feef(rollout_with(reward, ends)).extrinsic.item()
    assert one_step == pytest.approx(full / 4)  # the first step's term, and nothing else


def test_a_non_finite_end_probability_ranks_its_trajectory_last():
    reward = torch.ones(3, 2, 4)
    ends = torch.zeros(3, 2, 4)
    ends[1, 0, 2] = float("nan")
    terms = FEEF(expl_scale=1.0)(rollout_with(reward, ends))
    # As a diverged state is: NaN in every term, which a CEM ranks below everything.
    assert torch.isnan(terms.value[0]) and torch.isnan(terms.extrinsic[0])
    assert torch.isfinite(terms.value[1])


def test_a_termination_model_in_the_reward_slot_is_refused():
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=2, hidden_size=8)
    ends = TerminationModel(3, 2, hidden_size=8)
    with pytest.raises(ValueError, match="pass it as termination="):
        WorldModel(ensemble, ends)
    with pytest.raises(ValueError, match="pass it as termination_model="):
        WorldModelLoss(ensemble, ends)


def transitions(n: int = 64, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    nxt = obs + 0.1 * torch.randn(n, 3, generator=g)
    # The episode ends where the next state's first feature passes 1: a rule the model can learn.
    terminated = (nxt[:, :1] > 1.0).clone()
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, 2, generator=g) * 2 - 1,
            "next": {
                "observation": nxt,
                "reward": torch.randn(n, 1, generator=g),
                "terminated": terminated,
            },
        },
        batch_size=[n],
    )


def loss_with_ends() -> tuple[WorldModelLoss, TerminationModel]:
    torch.manual_seed(0)
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=2, hidden_size=16)
    ends = TerminationModel(3, 2, hidden_size=32, inputs=["next_obs"])
    return WorldModelLoss(ensemble, RewardModel(3, 2, hidden_size=16), termination_model=ends), ends


def test_the_loss_fits_the_termination_model_to_the_flags():
    loss, ends = loss_with_ends()
    data = transitions(256)
    assert "loss_termination" in loss.out_keys and ("next", "terminated") in loss.in_keys
    before = loss(data)["loss_termination"].item()
    fit_world_model(
        loss,
        data,
        max_steps=300,
        batch_size=64,
        holdout_fraction=0.0,
        generator=torch.Generator().manual_seed(0),
    )
    after = loss(data)["loss_termination"].item()
    assert after < 0.5 * before
    with torch.no_grad():
        p = ends(data["observation"], data["action"], data["next", "observation"])
    flags = data["next", "terminated"].reshape(-1)
    assert ((p >= 0) & (p <= 1)).all() and p[flags].mean() > 0.5 > p[~flags].mean()


def test_the_fit_reports_the_held_out_termination_loss():
    loss, _ = loss_with_ends()
    data = transitions(256)
    g = torch.Generator().manual_seed(0)
    short = fit_world_model(loss, data, max_steps=1, batch_size=64, generator=g)
    longer = fit_world_model(loss, data, max_steps=300, batch_size=64, patience=300, generator=g)
    # A binary cross-entropy: non-negative, and it falls as the model learns the flags.
    assert 0 <= longer["val_termination_bce"] < 0.5 * short["val_termination_bce"]
    # None where there is no termination model, or nothing held out to score it on.
    no_ends = WorldModelLoss(loss.ensemble, RewardModel(3, 2, hidden_size=16))
    assert fit_world_model(no_ends, data, max_steps=1, generator=g)["val_termination_bce"] is None
    unscored = fit_world_model(loss, data, max_steps=1, holdout_fraction=0.0, generator=g)
    assert unscored["val_termination_bce"] is None


def test_restore_best_ends_the_termination_model_on_its_best_held_out_snapshot():
    """With restore_best, each model ends on its best held-out score: the termination model's
    held-out BCE after the fit is the least of those seen, not the last one. A learning rate
    that overshoots makes the last weights worse than the best."""
    data = transitions(256)
    losses = {}
    for restore in (True, False):
        loss, _ = loss_with_ends()
        seen = []
        score = loss.termination_loss
        loss.termination_loss = lambda td, score=score, seen=seen: (
            seen.append(score(td)) or seen[-1]
        )
        info = fit_world_model(
            loss,
            data,
            max_epochs=40,
            batch_size=64,
            lr=0.3,
            restore_best=restore,
            patience=40,
            generator=torch.Generator().manual_seed(0),
        )
        losses[restore] = info["val_termination_bce"], seen
    best, seen = losses[True]
    scores = [x.item() for x in seen[:-1]]  # the last call scores the weights it ends on
    assert best == pytest.approx(min(scores), rel=1e-5) and best < scores[-1]
    last, _ = losses[False]
    assert best < last


def test_the_loss_names_the_missing_flags():
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=2, hidden_size=8)
    loss = WorldModelLoss(
        ensemble,
        RewardModel(3, 2, hidden_size=8),
        termination_model=TerminationModel(3, 2, hidden_size=8),
    )
    data = transitions(8)
    del data["next", "terminated"]
    with pytest.raises(ValueError, match="terminated"):
        loss(data)
    with pytest.raises(ValueError, match="TerminationModel"):
        WorldModelLoss(ensemble, termination_model=RewardModel(3, 2, hidden_size=8))


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_the_planning_copy_imagines_the_same_ends(dtype):
    torch.manual_seed(0)
    model = WorldModel(
        ProbabilisticEnsemble(3, 2, ensemble_size=3, hidden_size=16),
        RewardModel(3, 2, hidden_size=16),
        TerminationModel(3, 2, hidden_size=16),
    )
    obs, actions = torch.randn(5, 3), torch.rand(5, 4, 2) * 2 - 1
    with torch.no_grad():
        reference = model.imagine(obs, actions, sample=False)
        packed = PackedWorldModel(model, dtype).imagine(obs, actions, sample=False)
    assert reference.termination.shape == (3, 5, 4)
    tolerance = 1e-5 if dtype == torch.float32 else 0.05
    torch.testing.assert_close(packed.termination, reference.termination, atol=tolerance, rtol=0)
    assert WorldModel(model.ensemble, model.reward).imagine(obs, actions).termination is None
