"""Information gain estimators, extrinsic value and the FEEF weighting."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_airl.feef import (
    FEEF,
    extrinsic_value,
    gaussian_entropy,
    information_gain,
    knn_entropy,
)

ESTIMATORS = ["gaussian", "knn", "disagreement"]


def _members(separation: float, members: int = 5, batch: int = 3, dim: int = 2):
    # Member means spread along a fixed random direction by `separation`; unit variances.
    g = torch.Generator().manual_seed(0)
    offsets = torch.randn(members, 1, dim, generator=g)
    mean = (separation * offsets).expand(members, batch, dim).clone()
    return mean, torch.ones(members, batch, dim)


def _ig(mean, var, estimator):
    g = torch.Generator().manual_seed(1)
    return information_gain(mean, var, estimator, num_samples=400, generator=g)


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_identical_members_give_no_information_gain(estimator):
    mean, var = _members(0.0)
    ig = _ig(mean, var, estimator)
    assert ig.shape == (3,)
    # knn is a finite-sample estimate (2000 pooled draws): its error, not a true gain.
    tol = 0.03 if estimator == "knn" else 1e-5
    assert ig.abs().max() < tol


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_information_gain_grows_with_disagreement(estimator):
    values = [_ig(*_members(s), estimator).mean().item() for s in (0.0, 0.5, 1.0, 2.0, 4.0)]
    assert all(b > a for a, b in zip(values, values[1:], strict=False)), values
    assert values[-1] > 0.5


def test_gaussian_information_gain_matches_full_covariance_logdet():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 6, 3, generator=g)
    var = torch.rand(4, 6, 3, generator=g) + 0.1
    m_bar = mean.mean(0)
    centred = mean - m_bar
    cov = torch.diag_embed(var.mean(0)) + torch.einsum("ebi,ebj->bij", centred, centred) / 4
    expected = 0.5 * (torch.logdet(cov) - torch.log(var).sum(-1).mean(0))
    torch.testing.assert_close(information_gain(mean, var), expected, rtol=1e-4, atol=1e-5)


def test_knn_entropy_matches_gaussian_closed_form():
    g = torch.Generator().manual_seed(0)
    std = torch.tensor([0.5, 1.0, 2.0])
    samples = torch.randn(8000, 3, generator=g) * std
    exact = gaussian_entropy(std**2).item()
    assert abs(knn_entropy(samples).item() - exact) / abs(exact) < 0.05


def test_knn_entropy_excludes_the_sample_itself():
    # Two points at distance 1, k = 1: the neighbour is the other point, not itself (distance 0).
    x = torch.tensor([[0.0], [1.0]])
    expected = (
        torch.special.digamma(torch.tensor(2.0))
        - torch.special.digamma(torch.tensor(1.0))
        + math.log(2.0)  # unit "ball" in 1-D has length 2
    )
    torch.testing.assert_close(knn_entropy(x, k=1), expected)


def test_extrinsic_value_kl_to_gaussian_prior():
    reward = torch.tensor([[0.5, -1.0], [1.5, 0.0]])
    reward_var = torch.tensor([[0.2, 0.3], [0.4, 0.5]])
    prior = torch.distributions.Normal(1.0, 2.0)
    q = torch.distributions.Normal(reward, reward_var.sqrt())
    expected = -torch.distributions.kl_divergence(q, prior).mean(0)
    got = extrinsic_value(reward, reward_var=reward_var, prior_mean=1.0, prior_std=2.0)
    torch.testing.assert_close(got, expected)
    torch.testing.assert_close(extrinsic_value(reward), reward.mean(0))


def test_feef_applies_each_weight_once():
    g = torch.Generator().manual_seed(0)
    reward = torch.randn(5, 4, 3, generator=g)
    mean = torch.randn(5, 4, 3, 2, generator=g)
    var = torch.rand(5, 4, 3, 2, generator=g) + 0.1
    value, extrinsic, ig = FEEF(reward_scale=2.0, expl_scale=0.3)(reward, mean, var)
    torch.testing.assert_close(extrinsic, reward.mean(0).sum(-1))
    torch.testing.assert_close(ig, information_gain(mean, var).sum(-1))
    torch.testing.assert_close(value, 2.0 * extrinsic + 0.3 * ig)


def test_bad_inputs_raise_value_error():
    mean, var = torch.zeros(3, 4, 2), torch.ones(3, 4, 2)
    with pytest.raises(ValueError, match="same shape"):
        information_gain(mean, var[..., :1])
    with pytest.raises(ValueError, match="NaN"):
        information_gain(mean.clone().fill_(float("nan")), var)
    with pytest.raises(ValueError, match="positive"):
        information_gain(mean, -var)
    with pytest.raises(ValueError, match="unknown estimator"):
        information_gain(mean, var, "entropy")
    with pytest.raises(ValueError, match="reward must be"):
        FEEF()(torch.zeros(3, 4), torch.zeros(3, 4, 5, 2), torch.ones(3, 4, 5, 2))


def test_information_gain_can_be_restricted_to_task_relevant_features():
    # Members disagree about feature 0 only (say, the object) and agree about feature 1 (the tool).
    mean = torch.zeros(5, 7, 3, 2)
    mean[..., 0] = torch.linspace(-1.0, 1.0, 5).view(5, 1, 1)
    var = torch.ones(5, 7, 3, 2)
    reward = torch.zeros(5, 7, 3)
    _, _, on_object = FEEF(info_gain_dims=[0])(reward, mean, var)
    _, _, on_tool = FEEF(info_gain_dims=[1])(reward, mean, var)
    _, _, on_all = FEEF()(reward, mean, var)
    assert torch.all(on_object > 0.1)
    torch.testing.assert_close(on_tool, torch.zeros(7), atol=1e-5, rtol=0)
    torch.testing.assert_close(on_all, on_object)
