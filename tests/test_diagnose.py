"""recipes/airl/diagnose.py's measures that need no run folder."""

import math

import torch
from tensordict import TensorDict

from recipes.airl.diagnose import past_termination
from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, TerminationModel


def transitions(n: int, ended: list[int], succeeded: list[int]) -> TensorDict:
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    terminated[ended] = True
    success = torch.zeros(n, 1, dtype=torch.bool)
    success[succeeded] = True
    return TensorDict(
        {
            "observation": torch.randn(n, 3),
            "action": torch.rand(n, 2) * 2 - 1,
            "next": {
                "observation": torch.randn(n, 3),
                "terminated": terminated,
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
