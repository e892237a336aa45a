"""recipes/airl/diagnose.py's measures that need no run folder."""

import math

import pytest
import torch
from tensordict import TensorDict

from recipes.airl.diagnose import auc, member_returns, past_termination
from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, TerminationModel


def transitions(n: int, ended: list[int], succeeded: list[int]) -> TensorDict:
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    terminated[ended] = True
    reward = torch.zeros(n, 1)
    reward[succeeded] = 1.0
    success = torch.zeros(n, 1, dtype=torch.bool)
    success[succeeded] = True
    return TensorDict(
        {
            "observation": torch.randn(n, 3),
            "action": torch.rand(n, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(n, 3),
                "terminated": terminated,
                "done": terminated.clone(),
                "reward": reward,
                "is_success": success,
            },
        },
        batch_size=[n],
    )


def test_past_termination_scores_the_imagined_steps_after_each_real_end():
    torch.manual_seed(0)
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=8)
    reward_model = RewardModel(3, 2, hidden_size=8)
    report = past_termination(ensemble, reward_model, None, transitions(12, [3, 7, 11], [7]), 4)
    assert (report["terminations"], report["successes"], report["steps"]) == (3, 1, 4)
    for outcome in ("success", "failure"):
        after = report["reward_after"][outcome]
        assert len(after) == 4 and all(isinstance(r, float) for r in after)
        assert abs(report["reward_after_sum"][outcome] - sum(after)) < 1e-3
    # The imagined steps are the members' own: the reward after differs from the one at the end.
    assert report["reward_after"]["success"][0] != report["reward_at_termination"]["success"]
    assert "value_after" not in report  # no terminal value given


def test_past_termination_without_an_end_reports_the_counts_alone():
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=2, hidden_size=8)
    report = past_termination(
        ensemble, RewardModel(3, 2, hidden_size=8), None, transitions(5, [], []), 3
    )
    assert report == {"terminations": 0, "successes": 0, "steps": 3}


def test_past_termination_weights_the_steps_after_an_end_by_the_termination_model():
    torch.manual_seed(0)
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=3, hidden_size=8)
    reward_model, ends = RewardModel(3, 2, hidden_size=8), TerminationModel(3, 2, hidden_size=8)
    data = transitions(10, [4, 9], [9])
    report = past_termination(ensemble, reward_model, None, data, 3, ends)
    assert 0 <= report["termination_probability"]["at_ends"] <= 1
    for outcome in ("success", "failure"):
        plain, weighted = (
            report["reward_after_sum"][outcome],
            report["reward_after_weighted_sum"][outcome],
        )
        # Scaled by probabilities below 1: not the plain sum, and finite.
        assert math.isfinite(weighted)
        assert weighted != plain


def test_auc_is_the_chance_that_a_high_draw_beats_a_low_one():
    assert auc(torch.tensor([2.0, 3.0]), torch.tensor([0.0, 1.0])) == 1.0
    assert auc(torch.tensor([0.0]), torch.tensor([1.0])) == 0.0
    assert auc(torch.tensor([1.0, 1.0]), torch.tensor([1.0])) == 0.5  # ties count half
    assert auc(torch.tensor([1.0]), torch.tensor([])) is None


def test_member_returns_scores_the_windows_that_end_an_episode():
    # Episodes end at 2, 9 and 14 (the last two succeed), 3, 7 and 5 transitions long: a
    # window of 3 fits in each, one of 5 in the last two, one of 6 in the second, 8 in none.
    torch.manual_seed(0)
    ensemble = ProbabilisticEnsemble(3, 2, ensemble_size=3, hidden_size=8)
    reward_model = RewardModel(3, 2, hidden_size=8)
    data = transitions(15, [2, 9, 14], [9, 14])
    report = member_returns(ensemble, reward_model, None, data, 3, 1.0)
    assert (report["episodes"], report["successes"], report["diverged"]) == (3, 2, 0)
    assert report["real_reward"] == {"success": 1.0, "failure": 0.0}
    for outcome in ("success", "failure"):
        # The bounds lie below the members' mean; the return's std is their gap at kappa 1.
        mean, bound = report["mean"][outcome], report["return_bound"][outcome]
        assert bound <= mean + 1e-6
        assert abs((mean - bound) - report["return_std"][outcome]) < 2e-3
        assert report["value_bound"][outcome] == mean  # no terminal value: nothing to bound
    assert 0 <= report["mean"]["auc"] <= 1
    assert member_returns(ensemble, reward_model, None, data, 5, 1.0)["episodes"] == 2
    six = member_returns(ensemble, reward_model, None, data, 6, 1.0)
    assert (six["episodes"], six["successes"], six["mean"]["auc"]) == (1, 1, None)
    assert member_returns(ensemble, reward_model, None, data, 8, 1.0) == {
        "episodes": 0,
        "steps": 8,
        "kappa": 1.0,
    }
    last = member_returns(ensemble, reward_model, None, data, 3, 1.0, episodes=1)
    assert (last["episodes"], last["successes"]) == (1, 1)


def test_plan_with_changes_planning_keys_only_and_names_what_it_refuses(capsys):
    import argparse

    from omegaconf import OmegaConf

    from recipes.airl.diagnose import planning_config

    cfg = OmegaConf.create(
        {"planner": {"expl_scale": 1.0, "info_gain_dims": None}, "value": {"pessimism": 1.0}}
    )
    parser = argparse.ArgumentParser()
    changed = planning_config(
        cfg, ["planner.expl_scale=0", "value.pessimism=0.5", "planner.info_gain_dims=[a]"], parser
    )
    assert changed.planner.expl_scale == 0 and changed.value.pessimism == 0.5
    assert list(changed.planner.info_gain_dims) == ["a"]  # a key whose value was null
    assert cfg.planner.expl_scale == 1.0  # the run's own config is left as it was
    for bad, named in [
        (["world_model.lr=1"], "planner.* and value.pessimism*"),
        (["planner.expl_scale"], "KEY=VALUE"),
        (["planner.no_such_key=1"], "no ['planner.no_such_key']"),
    ]:
        with pytest.raises(SystemExit):
            planning_config(cfg, bad, parser)
        assert named in capsys.readouterr().err
