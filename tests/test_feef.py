"""Information gain estimators, extrinsic value, and the FEEF of an imagined rollout."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_airl.feef import (
    FEEF,
    FEEFTerms,
    extrinsic_value,
    gaussian_entropy,
    information_gain,
    knn_entropy,
)
from torchrl_airl.modules import Rollout

ESTIMATORS = ["gaussian", "knn", "disagreement"]


def as_feature_major(x: torch.Tensor) -> torch.Tensor:
    """``x [E, ..., D]`` stored feature-major, ``[E, D, ...]`` (PackedWorldModel's layout), as a
    features-last view. ``x.transpose(...).contiguous()`` is no copy when ``D = 1``."""
    out = torch.empty((x.shape[0], x.shape[-1], *x.shape[1:-1]), dtype=x.dtype)
    return out.copy_(x.movedim(-1, 1)).movedim(1, -1)


def rollout_of(reward, mean, var, states=None, changing=None) -> Rollout:
    """A :class:`Rollout` with these predictive Gaussians and rewards ``[E, P, H]``."""
    members, trajectories, horizon, dim = mean.shape
    if states is None:
        states = torch.zeros(members, trajectories, horizon + 1, dim)
    return Rollout(states, mean.clone(), var.log(), mean, var, reward, changing)


def random_rollout(seed: int = 0, members=5, trajectories=4, horizon=3, dim=2) -> Rollout:
    g = torch.Generator().manual_seed(seed)
    reward = torch.randn(members, trajectories, horizon, generator=g)
    mean = torch.randn(members, trajectories, horizon, dim, generator=g)
    var = torch.rand(members, trajectories, horizon, dim, generator=g) + 0.1
    states = torch.randn(members, trajectories, horizon + 1, dim, generator=g)
    return rollout_of(reward, mean, var, states)


def clone_rollout(rollout: Rollout) -> Rollout:
    return Rollout(*(None if x is None else x.clone() for x in rollout))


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
    got = information_gain(mean, var, "gaussian")
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)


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
    rollout = random_rollout()
    feef = FEEF(reward_scale=2.0, expl_scale=0.3)
    terms = feef(rollout)
    assert isinstance(terms, FEEFTerms)
    value, extrinsic, ig = terms
    assert value.shape == extrinsic.shape == ig.shape == (4,)
    torch.testing.assert_close(extrinsic, rollout.reward.mean(0).sum(-1))
    expected = information_gain(rollout.mean, rollout.var, resolution=feef.resolution).sum(-1)
    torch.testing.assert_close(ig, expected)
    torch.testing.assert_close(value, 2.0 * extrinsic + 0.3 * ig)


@pytest.mark.parametrize("estimator", ["bhattacharyya", "gaussian"])
def test_feef_of_a_rollout_is_the_same_in_the_packed_memory_layout(estimator):
    # PackedWorldModel stores the predictive Gaussians feature-major, [E, D, H, P], and the
    # rewards and states time-major, and hands over views in the [E, P, H, D] axis order.
    rollout = random_rollout(members=5, trajectories=6, horizon=4, dim=3)
    feef = FEEF(reward_scale=0.7, expl_scale=1.3, estimator=estimator)
    expected = feef(clone_rollout(rollout))

    def packed(x, order):  # stored in `order`, viewed in rollout order
        return x.permute(*order).contiguous().permute(*[order.index(i) for i in range(len(order))])

    gaussians = (0, 3, 2, 1)  # [E, P, H, D] stored as [E, D, H, P]
    major = Rollout(
        states=packed(rollout.states, (2, 0, 1, 3)),  # [H+1, E, P, D]
        delta_mean=packed(rollout.delta_mean, (2, 0, 1, 3)),
        log_var=packed(rollout.log_var, gaussians),
        mean=packed(rollout.mean, gaussians),
        var=packed(rollout.var, gaussians),
        reward=packed(rollout.reward, (2, 0, 1)),  # [H, E, P]
    )
    assert major.mean.stride(-1) != 1 and major.reward.stride(1) < major.reward.stride(2)
    workspace = {}
    got = feef(major, workspace=workspace)
    for name, g, e in zip(FEEFTerms._fields, got, expected, strict=True):
        torch.testing.assert_close(g, e, rtol=1e-5, atol=1e-5, msg=name)
    if estimator == "gaussian":
        assert workspace, "the feature-major information gain keeps its temporaries"


@pytest.mark.parametrize(
    "field, bad",
    [
        ("states", float("nan")),
        ("states", float("inf")),
        ("mean", float("nan")),
        ("var", float("nan")),
        ("reward", float("nan")),
    ],
)
def test_a_diverged_trajectory_scores_nan_in_all_terms_and_the_others_are_unaffected(field, bad):
    rollout = random_rollout()
    feef = FEEF(reward_scale=1.5, expl_scale=0.5)
    expected = feef(clone_rollout(rollout))
    broken = clone_rollout(rollout)
    index = (2, 1, 1) if field == "reward" else (2, 1, 1, 0)  # member 2, trajectory 1
    getattr(broken, field)[index] = bad
    got = feef(broken)
    for name, g, e in zip(FEEFTerms._fields, got, expected, strict=True):
        assert torch.isnan(g[1]), f"{name} of the diverged trajectory is {g[1]}"
        keep = [0, 2, 3]
        torch.testing.assert_close(g[keep], e[keep], msg=name)


def test_a_terminal_value_adds_its_member_mean_at_the_last_state_to_the_extrinsic_term():
    rollout = random_rollout()
    feef = FEEF(reward_scale=2.0, expl_scale=0.3)
    base = feef(clone_rollout(rollout))
    seen = []

    def value_fn(obs):  # V(o) = 3 o_0 - o_1
        seen.append(obs.clone())
        return 3.0 * obs[..., 0] - obs[..., 1]

    got = feef(clone_rollout(rollout), terminal_value=value_fn)
    last = rollout.states[:, :, -1]  # [E, P, D], differing between members
    torch.testing.assert_close(seen[0], last)
    bonus = value_fn(last).mean(0)
    torch.testing.assert_close(got.extrinsic, base.extrinsic + bonus)
    torch.testing.assert_close(got.info_gain, base.info_gain)
    torch.testing.assert_close(got.value, 2.0 * got.extrinsic + 0.3 * got.info_gain)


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
    mean4, var4 = torch.zeros(3, 4, 5, 2), torch.ones(3, 4, 5, 2)
    with pytest.raises(ValueError, match="reward must be"):
        FEEF()(rollout_of(torch.zeros(3, 4), mean4, var4))
    with pytest.raises(ValueError, match="with rewards"):
        FEEF()(rollout_of(None, mean4, var4))


def test_information_gain_can_be_restricted_to_task_relevant_features():
    # Members disagree about feature 0 only (say, the object) and agree about feature 1 (the tool).
    mean = torch.zeros(5, 7, 3, 2)
    mean[..., 0] = torch.linspace(-10.0, 10.0, 5).view(5, 1, 1)  # beyond FEEF's resolution
    var = torch.ones(5, 7, 3, 2)
    reward = torch.zeros(5, 7, 3)
    _, _, on_object = FEEF(info_gain_dims=[0])(rollout_of(reward, mean, var))
    _, _, on_tool = FEEF(info_gain_dims=[1])(rollout_of(reward, mean, var))
    _, _, on_all = FEEF()(rollout_of(reward, mean, var))
    assert torch.all(on_object > 0.1)
    torch.testing.assert_close(on_tool, torch.zeros(7), atol=1e-5, rtol=0)
    torch.testing.assert_close(on_all, on_object)
    # A feature the model's data never changed (Rollout.changing) is left out as well.
    changing = torch.tensor([True, False])
    _, _, on_changing = FEEF()(rollout_of(reward, mean, var, changing=changing))
    torch.testing.assert_close(on_changing, on_object)
    _, _, none_left = FEEF(info_gain_dims=[1])(rollout_of(reward, mean, var, changing=changing))
    torch.testing.assert_close(none_left, torch.zeros(7))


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
    if feature_major:  # PackedWorldModel's memory layout, the other code path
        mean32, var32 = (as_feature_major(x) for x in (mean32, var32))
        assert mean32.stride(-1) != 1
    got = information_gain(mean32, var32, "gaussian")
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got.double(), expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("estimator", ["gaussian", "bhattacharyya", "kl"])
def test_information_gain_is_the_same_for_any_memory_layout_and_given_log_var(estimator):
    # PackedWorldModel hands over feature-major views and the log-variance it already has.
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(5, 4, 6, 3, generator=g)
    var = torch.rand(5, 4, 6, 3, generator=g) + 0.1
    expected = information_gain(mean, var, estimator)
    permuted = [as_feature_major(x) for x in (mean, var)]
    got = information_gain(*permuted, estimator, log_var=permuted[1].log())
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    feef = FEEF(estimator=estimator, info_gain_dims=[0, 2])
    torch.testing.assert_close(
        feef.info_gain(mean, var, log_var=var.log()), feef.info_gain(mean, var)
    )


def test_a_feature_subset_keeps_the_layout_and_a_kept_workspace_keeps_no_stale_values():
    g = torch.Generator().manual_seed(0)
    feef = FEEF(estimator="gaussian", info_gain_dims=[1, 3, 4])
    workspace = {}
    for _ in range(2):  # the second call reuses the blocks the first one left
        mean = torch.randn(5, 4, 6, 7, generator=g)
        var = torch.rand(5, 4, 6, 7, generator=g) + 0.1
        expected = feef.info_gain(mean, var)  # features last, contiguous
        major = [as_feature_major(x) for x in (mean, var)]
        # The selection stays feature-major, so the planner's layout keeps its fast path: only
        # that path writes a workspace, its blocks [E, D, N] over the 3 selected features.
        fresh = {}
        feef.info_gain(*major, log_var=major[1].log(), workspace=fresh)
        assert fresh["w"].shape == (5, 3, 4 * 6) and fresh["w64"].dtype == torch.float64
        got = feef.info_gain(*major, log_var=major[1].log(), workspace=workspace)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
    assert {"w", "w64"} <= set(workspace)


def test_the_unrolled_determinant_matches_logdet_and_falls_back_on_a_non_positive_pivot():
    # The feature-major layout takes the unrolled LDL^T of I + W^T W (E x E, float64).
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(4, 8, 3, generator=g, dtype=torch.float64)
    var = torch.rand(4, 8, 3, generator=g, dtype=torch.float64) + 0.1
    centred = mean - mean.mean(0)
    cov = torch.diag_embed(var.mean(0)) + torch.einsum("ebi,ebj->bij", centred, centred) / 4
    expected = 0.5 * (torch.logdet(cov) - torch.log(var).sum(-1).mean(0))
    got = information_gain(
        as_feature_major(mean.float()), as_feature_major(var.float()), "gaussian"
    )
    torch.testing.assert_close(got.double(), expected, rtol=1e-4, atol=1e-5)
    # No real W gives a negative pivot, but rounding can: members 1e8 stds apart make I + G,
    # G ~ 1e16, indefinite in float64 (a negative determinant sign below). Those entries must
    # come back as log|det| (the dense fallback), never NaN, and the others untouched.
    members = 3
    normal = torch.randn(members, 16, 1, generator=g)
    huge = torch.randn(members, 64, 1, generator=torch.Generator().manual_seed(2)) * 1e8
    mean = torch.cat([normal, huge], 1)
    w = ((mean - mean.mean(0)) / math.sqrt(members)).double()[..., 0]  # [E, N], var = 1
    dense = torch.eye(members, dtype=torch.float64) + torch.einsum("en,fn->nef", w, w)
    indefinite = torch.linalg.slogdet(dense).sign < 0
    assert indefinite.any(), "the input no longer rounds to a non-positive pivot"
    got = information_gain(
        as_feature_major(mean), as_feature_major(torch.ones_like(mean)), "gaussian"
    )
    assert not torch.isnan(got).any()
    assert torch.isfinite(got[16:][indefinite[16:]]).all()
    alone = information_gain(
        as_feature_major(normal), as_feature_major(torch.ones_like(normal)), "gaussian"
    )
    torch.testing.assert_close(got[:16], alone)


def test_info_gain_dims_are_checked():
    with pytest.raises(ValueError, match="non-negative"):
        FEEF(info_gain_dims=[-1])
    with pytest.raises(ValueError, match="repeats"):
        FEEF(info_gain_dims=[1, 1])
    mean, var = torch.zeros(3, 4, 2), torch.ones(3, 4, 2)
    with pytest.raises(ValueError, match="beyond the model's 2"):
        FEEF(info_gain_dims=[0, 2]).info_gain(mean, var)
