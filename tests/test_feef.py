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


@pytest.mark.parametrize("feature_major", [False, True])
@pytest.mark.parametrize("members, dim", [(5, 10), (7, 3), (2, 1)])
def test_gaussian_information_gain_stays_exact_when_members_disagree_by_1e4_stds(
    members, dim, feature_major
):
    # The planner meets such members after a poor fit: the float64 identity-plus-Gram determinant
    # must neither fail nor lose the identity (a float32 Cholesky of it failed in a run).
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(members, 50, dim, generator=g).double()
    mean[:, :25] *= 1e4
    var = (torch.rand(members, 50, dim, generator=g) + 0.1).double()
    centred = mean - mean.mean(0)
    cov = torch.diag_embed(var.mean(0)) + torch.einsum("ebi,ebj->bij", centred, centred) / members
    expected = 0.5 * (torch.logdet(cov) - torch.log(var).sum(-1).mean(0))
    mean32, var32 = mean.float(), var.float()
    if feature_major:  # PlanningModel's memory layout, the other code path
        mean32, var32 = (x.transpose(1, 2).contiguous().transpose(1, 2) for x in (mean32, var32))
    got = information_gain(mean32, var32)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got.double(), expected, rtol=1e-4, atol=1e-4)


def test_gaussian_information_gain_is_the_same_for_any_memory_layout_and_given_log_var():
    # PlanningModel hands over feature-major permuted views and the log-variance it already has.
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(5, 4, 6, 3, generator=g)
    var = torch.rand(5, 4, 6, 3, generator=g) + 0.1
    expected = information_gain(mean, var)
    permuted = [x.permute(0, 3, 1, 2).contiguous().permute(0, 2, 3, 1) for x in (mean, var)]
    got = information_gain(*permuted, log_var=permuted[1].log())
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    feef = FEEF(info_gain_dims=[0, 2])
    torch.testing.assert_close(
        feef.info_gain(mean, var, log_var=var.log()), feef.info_gain(mean, var)
    )


def test_a_feature_subset_keeps_the_layout_and_a_kept_workspace_keeps_no_stale_values():
    from torchrl_airl.feef import _select_features

    g = torch.Generator().manual_seed(0)
    feef = FEEF(info_gain_dims=[1, 3, 4])
    workspace = {}
    for _ in range(2):  # the second call reuses the blocks the first one left
        mean = torch.randn(5, 4, 6, 7, generator=g)
        var = torch.rand(5, 4, 6, 7, generator=g) + 0.1
        expected = feef.info_gain(mean, var)  # features last, contiguous
        major = [x.permute(0, 3, 1, 2).contiguous().permute(0, 2, 3, 1) for x in (mean, var)]
        # The selection stays feature-major, so the planner's layout keeps its fast path.
        assert _select_features(major[0], feef.info_gain_dims).stride(-1) != 1
        got = feef.info_gain(*major, log_var=major[1].log(), workspace=workspace)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert {"w", "w64"} <= set(workspace)


def test_the_unrolled_determinant_matches_logdet_and_falls_back_on_a_non_positive_pivot():
    from torchrl_airl.feef import _logdet_identity_plus, _logdet_identity_plus_gram

    g = torch.Generator().manual_seed(0)
    w = torch.randn(4, 3, 8, generator=g, dtype=torch.float64)
    identity = torch.eye(4, dtype=torch.float64)
    gram = torch.einsum("edn,fdn->nef", w, w)
    torch.testing.assert_close(_logdet_identity_plus_gram(w), torch.logdet(identity + gram))
    # No real w gives a negative Gram diagonal, but rounding can give a non-positive pivot: those
    # entries must come back as log|det| (slogdet), the others untouched.
    gram[:2, 0, 0] = -3.0
    lower = {(i, j): gram[:, i, j] for i in range(4) for j in range(i + 1)}
    expected = torch.linalg.slogdet(identity + gram).logabsdet
    torch.testing.assert_close(_logdet_identity_plus(lower, 4), expected)


def test_info_gain_dims_are_checked():
    with pytest.raises(ValueError, match="non-negative"):
        FEEF(info_gain_dims=[-1])
    with pytest.raises(ValueError, match="repeats"):
        FEEF(info_gain_dims=[1, 1])
    mean, var = torch.zeros(3, 4, 2), torch.ones(3, 4, 2)
    with pytest.raises(ValueError, match="beyond the model's 2"):
        FEEF(info_gain_dims=[0, 2]).info_gain(mean, var)
