"""Reflection: a task's mirror symmetry as data augmentation for the world model."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_airl.modules import ProbabilisticEnsemble
from torchrl_airl.objectives import WorldModelLoss
from torchrl_airl.symmetry import Reflection
from torchrl_airl.trainers import fit_world_model


def transitions(n: int, obs_dim: int = 4, action_dim: int = 2, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim, generator=g),
            "action": torch.rand(n, action_dim, generator=g) * 2 - 1,
            "next": {
                "observation": torch.randn(n, obs_dim, generator=g),
                "reward": torch.randn(n, 1, generator=g),
            },
        },
        batch_size=[n],
    )


def test_a_reflection_changes_only_its_features_and_undoes_itself():
    td = transitions(8)
    g = Reflection(obs_dims=[1, 3], obs_centres=[0.0, 0.5], action_dims=[1])
    once = g.reflect(td)
    for key in ("observation", ("next", "observation")):
        torch.testing.assert_close(once[key][:, [0, 2]], td[key][:, [0, 2]])
        torch.testing.assert_close(once[key][:, 1], -td[key][:, 1])
        torch.testing.assert_close(once[key][:, 3], 1.0 - td[key][:, 3])
    torch.testing.assert_close(once["action"][:, 0], td["action"][:, 0])
    torch.testing.assert_close(once["action"][:, 1], -td["action"][:, 1])
    torch.testing.assert_close(once["next", "reward"], td["next", "reward"])
    twice = g.reflect(once)
    for key in ("observation", ("next", "observation"), "action"):
        torch.testing.assert_close(twice[key], td[key])
    assert torch.equal(td["observation"], transitions(8)["observation"])  # input untouched


def test_reflecting_normalised_data_is_reflecting_the_raw_data():
    raw = transitions(16)
    loc, scale = torch.tensor([0.1, -0.2, 0.3, 0.5]), torch.tensor([2.0, 0.5, 1.5, 0.25])
    normalise = lambda x: (x - loc) / scale  # noqa: E731
    norm = raw.clone()
    for key in ("observation", ("next", "observation")):
        norm[key] = normalise(raw[key])
    g = Reflection(obs_dims=[1, 3], obs_centres=[0.0, 0.5], action_dims=[0])
    expected = g.reflect(raw)
    got = g.normalized(loc, scale).reflect(norm)
    for key in ("observation", ("next", "observation")):
        torch.testing.assert_close(got[key], normalise(expected[key]))


def test_probability_reflects_whole_windows():
    windows = transitions(400 * 3).reshape(400, 3)  # [B, K] windows of consecutive steps
    g = Reflection(obs_dims=[0], action_dims=[0], probability=0.5)
    out = g(windows, torch.Generator().manual_seed(0))
    flipped = out["observation"][..., 0] == -windows["observation"][..., 0]  # [B, K]
    kept = out["observation"][..., 0] == windows["observation"][..., 0]
    assert (flipped.all(-1) | kept.all(-1)).all()  # never part of a window
    assert 0.4 < flipped.all(-1).float().mean() < 0.6
    assert torch.equal(flipped.all(-1), out["action"][:, 0, 0] == -windows["action"][:, 0, 0])
    off = Reflection(obs_dims=[0], probability=0.0)
    assert off(windows) is windows
    on = Reflection(obs_dims=[0], probability=1.0)(windows)
    torch.testing.assert_close(on["observation"][..., 0], -windows["observation"][..., 0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obs_dims": [1, 1]}, "distinct"),
        ({"obs_dims": [-1]}, "non-negative"),
        ({"obs_dims": [1], "obs_centres": [0.0, 1.0]}, "obs_centres"),
        ({"obs_dims": [1], "obs_centres": [float("nan")]}, "finite"),
        ({"obs_dims": [1], "probability": 1.5}, "probability"),
    ],
)
def test_bad_reflections_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Reflection(**kwargs)


def test_features_beyond_the_data_are_named():
    with pytest.raises(ValueError, match="obs_dims"):
        Reflection(obs_dims=[7]).reflect(transitions(2))
    with pytest.raises(ValueError, match="action_dims"):
        Reflection(obs_dims=[0], action_dims=[5]).reflect(transitions(2))
    with pytest.raises(ValueError, match="normalised"):
        Reflection(obs_dims=[7]).normalized(torch.zeros(4), torch.ones(4))


def symmetric_system(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """x climbs by |y|, y follows the lateral action: symmetric under (y, a) -> (-y, -a)."""
    x, y = obs.unbind(-1)
    return torch.stack([x + 0.5 * y.abs(), y + 0.3 * action[..., 0]], -1)


def test_a_model_fitted_with_the_reflection_predicts_the_side_it_has_not_seen():
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(1000, 2, generator=g) * torch.tensor([2.0, 0.8]) + torch.tensor([-1.0, 0.2])
    action = torch.rand(1000, 1, generator=g) * 2 - 1  # only y in [0.2, 1] is ever seen
    data = TensorDict(
        {
            "observation": obs,
            "action": action,
            "next": {"observation": symmetric_system(obs, action)},
        },
        batch_size=[1000],
    )
    test_obs = obs * torch.tensor([1.0, -1.0])  # the other side
    errors = {}
    for probability in (0.0, 0.5):
        torch.manual_seed(0)
        model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=64, num_hidden_layers=2)
        fit_world_model(
            WorldModelLoss(model),
            data,
            max_epochs=80,
            holdout_fraction=0.0,
            augment=Reflection(obs_dims=[1], action_dims=[0], probability=probability),
            generator=torch.Generator().manual_seed(0),
        )
        with torch.no_grad():
            mean, _ = model.predict_next(test_obs, action)
        errors[probability] = (mean - symmetric_system(test_obs, action)).abs().mean().item()
    assert errors[0.5] < 0.03 < errors[0.0]
