"""Free Energy of the Expected Future (FEEF): information gain, extrinsic value and their sum.

The paper (METHOD, "Evaluating F_pi", per planning step tau) writes the negative FEEF as

    -F_tau ~= -E_q(o,theta)[ KL( q(r_tau | o_tau, theta) || p^Phi(r_tau) ) ]          (extrinsic, r)
              + H[ E_q(theta) q(o_tau | o_tau-1, theta) ] - E_q(theta) H[ q(o_tau | ., theta) ]
                                                                       (state information gain, c)

and the value of an action sequence is the sum over the horizon. This module holds the two terms,
their estimators and :class:`FEEF`, which scores an imagined
:class:`~torchrl_airl.modules.Rollout`; it knows nothing of planners, and the models know nothing
of it. Tensors follow the imagined-rollout axis order of the package, ``[E, ...]`` with the
ensemble members first and the features ``D`` last; every estimator reduces the member axis (and
``D``) and returns ``[...]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from torchrl_airl.modules.rollout import Rollout, diverged_trajectories

__all__ = [
    "DEFAULT_ESTIMATOR",
    "DEFAULT_RESOLUTION",
    "ESTIMATORS",
    "FEEF",
    "FEEFTerms",
    "INFO_GAIN_AFTER_END",
    "extrinsic_value",
    "gaussian_entropy",
    "information_gain",
    "knn_entropy",
]

ESTIMATORS = ("bhattacharyya", "kl", "gaussian", "knn", "disagreement")
# The Bhattacharyya lower bound: bounded by log E and the closest of the closed forms to the
# Monte Carlo mutual information (benchmarks/information_gain.py, 0.09 nats mean error).
DEFAULT_ESTIMATOR = "bhattacharyya"
# Std of the observation noise the gain is measured through, in units of each feature's typical
# one-decision change (the models' target normaliser): members that differ by less than that
# are not told apart. Without it the bounded gain saturates at log E wherever the confident
# members differ at all, and the planner has no reason to go further: on
# tests/test_exploration.py's point mass the sparse reward was found in 9 of 16 seeds without
# it, 30 of 32 with 3 (docs/method.md, "The information-gain estimator").
DEFAULT_RESOLUTION = 3.0

# Kozachenko-Leonenko with k = 3: the usual bias/variance compromise (Kraskov, Stoegbauer and
# Grassberger 2004 use k = 2..4).
KNN_DEFAULT_K = 3
# Samples drawn from each member for the "knn" estimator.
KNN_DEFAULT_SAMPLES_PER_MEMBER = 64


def _check_resolution(resolution: float) -> float:
    if not (math.isfinite(resolution) and resolution >= 0):
        raise ValueError(f"resolution must be a finite std >= 0, got {resolution}")
    return resolution


def _check_mean_var(mean: Tensor, var: Tensor) -> None:
    if mean.shape != var.shape:
        raise ValueError(f"mean and var must have the same shape, got {mean.shape} and {var.shape}")
    if mean.dim() < 2:
        raise ValueError(f"mean and var must be [E, ..., D] (at least 2-D), got shape {mean.shape}")
    # Two reductions instead of three full passes (the planner calls this on every candidate
    # batch): a NaN propagates through both sum and amin.
    var_min = var.amin()
    if torch.isnan(mean.sum()) or torch.isnan(var_min):
        if torch.isnan(mean).any() or torch.isnan(var).any():
            raise ValueError("mean or var contains NaN")
    if var_min <= 0:
        raise ValueError("var must be strictly positive")


def gaussian_entropy(var: Tensor) -> Tensor:
    """Differential entropy in nats of a diagonal Gaussian with variances ``var`` ``[..., D]``.

    ``H = 0.5 * sum_d log(2 pi e var_d)``.

    Example:
        >>> import math, torch
        >>> h = gaussian_entropy(torch.ones(3))
        >>> round(h.item(), 4) == round(1.5 * math.log(2 * math.pi * math.e), 4)
        True
    """
    return 0.5 * (torch.log(var) + math.log(2 * math.pi * math.e)).sum(-1)


def knn_entropy(samples: Tensor, k: int = KNN_DEFAULT_K) -> Tensor:
    """Kozachenko-Leonenko k-nearest-neighbour entropy estimate in nats.

    ``H ~= psi(S) - psi(k) + log V_D + (D / S) * sum_i log eps_i``, with ``eps_i`` the Euclidean
    distance from sample ``i`` to its k-th nearest *other* sample (the sample itself, at distance
    zero, is not a neighbour) and ``V_D = pi^(D/2) / Gamma(D/2 + 1)`` the volume of the unit ball.

    Args:
        samples: ``[..., S, D]``, ``S`` samples of a ``D``-dimensional variable per batch entry.
        k: which neighbour, ``1 <= k < S``.

    Returns:
        ``[...]`` entropy estimates.

    Example:
        >>> import math, torch
        >>> g = torch.Generator().manual_seed(0)
        >>> x = torch.randn(4000, 2, generator=g)
        >>> exact = math.log(2 * math.pi * math.e)  # entropy of N(0, I_2)
        >>> abs(knn_entropy(x).item() - exact) / exact < 0.05
        True
    """
    if samples.dim() < 2:
        raise ValueError(f"samples must be [..., S, D], got shape {samples.shape}")
    num, dim = samples.shape[-2], samples.shape[-1]
    if not 1 <= k < num:
        raise ValueError(f"k must be in [1, S) with S = {num} samples, got k = {k}")
    dist = torch.cdist(samples, samples)
    # The diagonal is each sample's distance to itself: excluding it is the "correct neighbour".
    dist.diagonal(dim1=-2, dim2=-1).fill_(float("inf"))
    eps = dist.topk(k, dim=-1, largest=False).values[..., k - 1]
    # Coincident samples would give log(0); the floor only matters for degenerate input.
    log_eps = torch.log(eps.clamp_min(torch.finfo(samples.dtype).tiny))
    log_unit_ball = 0.5 * dim * math.log(math.pi) - math.lgamma(0.5 * dim + 1)
    return (
        torch.special.digamma(torch.tensor(float(num), dtype=samples.dtype))
        - torch.special.digamma(torch.tensor(float(k), dtype=samples.dtype))
        + log_unit_ball
        + dim * log_eps.mean(-1)
    )


def _select_features(x: Tensor, dims: list[int]) -> Tensor:
    """``x[..., dims]`` in ``x``'s layout: a feature-major ``x`` stays feature-major.

    Plain indexing returns a features-last copy, which would send a feature-major planner's
    information gain down the slower features-last path.
    """
    if x.stride(-1) == 1:
        return x[..., dims]
    return x.movedim(-1, 1)[:, dims].movedim(1, -1)


def _workspace_buffer(
    workspace: dict | None, name: str, like: Tensor, dtype: torch.dtype
) -> Tensor:
    """A ``like``-shaped block of ``dtype``, kept in ``workspace`` for the next call that fits.

    A fresh multi-megabyte block is faulted in page by page on every call once glibc has
    returned the last one to the system (measured: 6800 page faults, ~10 % of a planning
    decision); a kept block is written in place.
    """
    wanted = (like.shape, dtype, like.device)
    if workspace is None:
        return torch.empty(like.shape, dtype=dtype, device=like.device)
    block = workspace.get(name)
    if block is None or (block.shape, block.dtype, block.device) != wanted:
        block = workspace[name] = torch.empty(like.shape, dtype=dtype, device=like.device)
    return block


def _gaussian_information_gain(
    mean: Tensor, var: Tensor, log_var: Tensor | None = None, workspace: dict | None = None
) -> Tensor:
    # Entropy of the moment-matched mixture minus the mean member entropy, in closed form.
    # Mixture covariance: Sigma = diag(v_bar) + U U^T, U = (mu_e - mu_bar) / sqrt(E) [..., D, E].
    # Matrix determinant lemma: logdet Sigma = sum log v_bar + logdet(I_E + U^T diag(1/v_bar) U),
    # an E x E determinant, cheap however large D is. The 2*pi*e constants cancel.
    members, lead, dim = mean.shape[0], mean.shape[1:-1], mean.shape[-1]
    if mean.dtype in (torch.float16, torch.bfloat16):
        # nats need more than 3 digits.
        mean, var = mean.float(), var.float()
        log_var = None if log_var is None else log_var.float()
    if mean.stride(-1) == 1:
        return _gaussian_information_gain_feature_last(mean, var, log_var).view(lead)
    # Feature-major [E, D, N]: every reduction over members or features then adds contiguous
    # rows of N. A caller that stores its tensors that way (PackedWorldModel) pays no copy here.
    mean = mean.movedim(-1, 1).reshape(members, dim, -1)
    var = var.movedim(-1, 1).reshape(members, dim, -1)
    if log_var is None:
        log_var = torch.log(var)
    else:
        log_var = log_var.movedim(-1, 1).reshape(members, dim, -1)
    v_bar = var.mean(0)  # [D, N]
    w = _workspace_buffer(workspace, "w", mean, mean.dtype)  # [E, D, N]
    torch.sub(mean, mean.mean(0), out=w).mul_(v_bar.rsqrt().mul_(1 / math.sqrt(members)))
    # The E x E Gram and its factorisation in float64: members that disagree by many standard
    # deviations give a Gram matrix of 1e8 or more, whose float32 Cholesky fails although
    # I + W^T W is positive definite (seen in a run). Computed from the rounded w in float64,
    # the Gram stays positive semi-definite.
    w64 = _workspace_buffer(workspace, "w64", w, torch.float64).copy_(w)
    logdet_small = _logdet_identity_plus_gram(w64)
    logdet_ratio = (torch.log(v_bar) - log_var.mean(0)).sum(0)  # sum log v_bar - mean logdet_e
    return (0.5 * (logdet_ratio + logdet_small.to(v_bar.dtype))).view(lead)


def _gaussian_information_gain_feature_last(
    mean: Tensor, var: Tensor, log_var: Tensor | None
) -> Tensor:
    # The same estimate for features-last tensors (EnsembleModelEnv's [E, P, H, D]), as [E, N, D]:
    # moving D first would cost three copies, and a stepped env's N of a few hundred is too small
    # for the unrolled factorisation's few dozen ops to beat one batched cholesky_ex.
    members, dim = mean.shape[0], mean.shape[-1]
    mean, var = mean.reshape(members, -1, dim), var.reshape(members, -1, dim)
    log_var = torch.log(var) if log_var is None else log_var.reshape(members, -1, dim)
    v_bar = var.mean(0)  # [N, D]
    w = (mean - mean.mean(0)) * (v_bar.rsqrt() / math.sqrt(members))  # [E, N, D]
    # float64 for the reason given in _gaussian_information_gain.
    w64 = w.double().transpose(0, 1)  # [N, E, D]
    gram = torch.einsum("ned,nfd->nef", w64, w64)  # [N, E, E]
    gram.diagonal(dim1=-2, dim2=-1).add_(1.0)
    logdet_mixture = torch.log(v_bar).sum(-1) + _logdet_cholesky(gram).to(v_bar.dtype)
    return 0.5 * (logdet_mixture - log_var.sum(-1).mean(0))


def _logdet_identity_plus_gram(w: Tensor) -> Tensor:
    """``logdet(I + G)``, ``G[e, f] = sum_d w[e, d] * w[f, d]``, for ``w [E, D, N]`` -> ``[N]``.

    An LDL^T factorisation unrolled over the E x E entries, each op a vector over ``N``: for the
    few members of an ensemble this is a few dozen vector ops, where ``cholesky_ex`` on ``N``
    batched 5 x 5 matrices spent most of its time in per-matrix overhead (and a batched
    ``einsum`` Gram in 5 x 10 matmuls). Entries with a non-positive pivot (rounding on a
    near-singular Gram) fall back to ``cholesky_ex`` and then ``slogdet``.
    """
    members = w.shape[0]
    gram = {}
    scratch = torch.empty_like(w[0])
    for i in range(members):
        for j in range(i + 1):
            gram[i, j] = torch.mul(w[i], w[j], out=scratch).sum(0)
    return _logdet_identity_plus(gram, members)


def _logdet_identity_plus(gram: dict[tuple[int, int], Tensor], members: int) -> Tensor:
    """``logdet(I + G)`` from the lower triangle ``gram[i, j] [N]`` (``i >= j``) of ``G``."""
    # pivots[j] = D_jj; lower[i, j] = L_ij; scaled[i, j] = L_ij * D_jj.
    pivots, lower, scaled = [], {}, {}
    for j in range(members):
        pivot = gram[j, j] + 1.0
        for k in range(j):
            pivot = pivot - lower[j, k] * scaled[j, k]
        pivots.append(pivot)
        for i in range(j + 1, members):
            entry = gram[i, j]
            for k in range(j):
                entry = entry - lower[i, k] * scaled[j, k]
            scaled[i, j] = entry
            lower[i, j] = entry / pivot
    pivots = torch.stack(pivots)  # [E, N]
    logdet = pivots.log().sum(0)
    failed = ~(pivots > 0).all(0)
    if failed.any():
        diagonal = gram[0, 0]
        matrix = torch.eye(members, dtype=diagonal.dtype, device=diagonal.device)
        matrix = matrix.repeat(int(failed.sum()), 1, 1)
        for (i, j), g in gram.items():
            matrix[:, i, j] += g[failed]
            if i != j:
                matrix[:, j, i] += g[failed]
        logdet[failed] = _logdet_cholesky(matrix)
    return logdet


def _logdet_cholesky(matrix: Tensor) -> Tensor:
    """``log|det|`` of positive-definite ``[N, E, E]``: Cholesky, ``slogdet`` where it fails."""
    factor, info = torch.linalg.cholesky_ex(matrix)
    logdet = 2.0 * factor.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    failed = info != 0
    if failed.any():
        logdet[failed] = torch.linalg.slogdet(matrix[failed]).logabsdet
    return logdet


def _pairwise_information_gain(
    mean: Tensor, var: Tensor, log_var: Tensor | None, distance: str
) -> Tensor:
    # Kolchinsky & Tracey (2017), eq. 8-10: for a mixture of E equally weighted components,
    #   MI(member; o) ~= -1/E sum_i log( 1/E sum_j exp(-D(p_i, p_j)) ),
    # a lower bound with the Bhattacharyya distance, an upper bound with the KL divergence.
    # D(p_i, p_i) = 0 and D >= 0 put it in [0, log E]: 0 for identical members, log E for
    # members far apart; it reads the means only through their differences.
    members, lead = mean.shape[0], mean.shape[1:-1]
    if members == 1:
        return torch.zeros(lead, device=mean.device)
    if mean.dtype in (torch.float16, torch.bfloat16):
        mean, var = mean.float(), var.float()
        log_var = None if log_var is None else log_var.float()
    if log_var is None:
        log_var = torch.log(var)
    if mean.stride(-1) != 1:  # feature-major [E, D, N]: reductions over D add contiguous rows
        mean, var, log_var = (
            x.movedim(-1, 1).reshape(members, x.shape[-1], -1) for x in (mean, var, log_var)
        )
        features = 1  # of the [pairs, D, N] blocks below
    else:
        mean, var, log_var = (x.reshape(members, -1, x.shape[-1]) for x in (mean, var, log_var))
        features = -1
    sum_log_var = log_var.sum(features)  # [E, N]
    if distance == "bhattacharyya":  # symmetric: the E (E - 1) / 2 pairs i < j
        i, j = torch.triu_indices(members, members, 1, device=mean.device)
        v = (var[i] + var[j]).mul_(0.5)  # [pairs, D, N] or [pairs, N, D]
        quad = (mean[i] - mean[j]).square_().div_(v).sum(features)
        # 1/8 sum (m_i - m_j)^2 / v + 1/2 sum log v - 1/4 (sum log v_i + sum log v_j)
        pair = quad.mul_(0.125).add_(v.log_().sum(features), alpha=0.5)
        pair.sub_((sum_log_var[i] + sum_log_var[j]).mul_(0.25))
        dist = pair.new_zeros(members, members, pair.shape[-1])
        dist[i, j] = pair
        dist[j, i] = pair
    else:  # KL(p_i || p_j) over the ordered pairs i != j
        i, j = (~torch.eye(members, dtype=torch.bool, device=mean.device)).nonzero().unbind(1)
        quad = (mean[i] - mean[j]).square_().add_(var[i]).div_(var[j]).sum(features)
        dim = mean.shape[features]
        # 1/2 [sum log v_j - sum log v_i + sum (v_i + (m_i - m_j)^2) / v_j - D]
        pair = quad.sub_(dim).add_(sum_log_var[j] - sum_log_var[i]).mul_(0.5)
        dist = pair.new_zeros(members, members, pair.shape[-1])
        dist[i, j] = pair
    # log sum_j exp(-D_ij) per member i, with D_ii = 0.
    log_affinity = torch.logsumexp(dist.neg_(), 1)  # [E, N]
    gain = math.log(members) - log_affinity.mean(0)
    # Rounding can step a hair outside the bounds the exact value lies in.
    return gain.clamp_(0.0, math.log(members)).reshape(lead)


def _knn_information_gain(
    mean: Tensor,
    var: Tensor,
    num_samples: int,
    k: int,
    generator: torch.Generator | None,
) -> Tensor:
    noise = torch.randn(
        (num_samples, *mean.shape), generator=generator, device=mean.device, dtype=mean.dtype
    )
    # Centred on the mixture's mean first: float32 distances between samples far from the
    # origin lose their digits (a shift of every mean by 1000 moved the estimate from 1.41 to
    # -120), and the entropy does not depend on where the mixture sits.
    samples = (mean - mean.mean(0)) + var.sqrt() * noise  # [M, E, ..., D]
    # Pool the M * E draws of the mixture into one sample axis per batch entry: [..., M*E, D].
    pooled = samples.flatten(0, 1).movedim(0, -2)
    if pooled.shape[-2] <= k:
        raise ValueError(f"knn needs more than k = {k} pooled samples, got {pooled.shape[-2]}")
    mixture_entropy = knn_entropy(pooled, k=k)
    member_entropy = gaussian_entropy(var).mean(0)
    return mixture_entropy - member_entropy


def information_gain(
    mean: Tensor,
    var: Tensor,
    estimator: str = DEFAULT_ESTIMATOR,
    *,
    num_samples: int = KNN_DEFAULT_SAMPLES_PER_MEMBER,
    k: int = KNN_DEFAULT_K,
    generator: torch.Generator | None = None,
    log_var: Tensor | None = None,
    workspace: dict | None = None,
    resolution: float = 0.0,
) -> Tensor:
    """Expected information gain about the model parameters, the paper's state term ``c``.

    ``IG = H[ E_q(theta) q(o | theta) ] - E_q(theta) H[ q(o | theta) ]``: the entropy of the
    ensemble's mixture prediction minus the average entropy of its members. Each member ``e``
    predicts a diagonal Gaussian ``N(mean[e], var[e])``.

    The mutual information between the member index and the prediction lies in ``[0, log E]``:
    0 when the members agree, ``log E`` when they are far apart.

    Args:
        mean: ``[E, ..., D]`` member means.
        var: ``[E, ..., D]`` member variances (strictly positive).
        estimator:
            ``"gaussian"``: entropy of the moment-matched mixture (full covariance)
            minus the mean member entropy, closed form, nats; not bounded by ``log E``: it grows
            without limit with the members' separation (5 nats for 5 unit-variance members 100
            apart), which is what drives the planner far from its data.
            ``"bhattacharyya"`` (default): the pairwise-distance estimate of Kolchinsky and
            Tracey (2017) with the Bhattacharyya distance,
            ``-1/E sum_i log(1/E sum_j exp(-BD_ij))``, a lower bound of the mutual
            information; closed form, nats, always in ``[0, log E]``, exact for identical and
            for far-apart members, invariant to a shift of every mean.
            ``"kl"``: the same with the KL divergence, an upper bound; the same properties.
            ``"knn"``: Kozachenko-Leonenko entropy of ``num_samples`` draws per member pooled,
            minus the closed-form member entropies, nats; sampled, not bounded.
            ``"disagreement"``: variance of the member means summed over features (Pathak et
            al. 2019), in squared feature units, not nats.
            ``benchmarks/information_gain.py`` measures their errors against a Monte Carlo
            ground truth.
        num_samples: draws per member for ``"knn"``.
        k: neighbour index for ``"knn"``.
        generator: random source for ``"knn"``.
        log_var: ``log(var)`` where the caller has it (a model's log-variance head), so
            ``"gaussian"`` need not take the log again; ``var`` is still required.
        workspace: a dict the caller keeps between calls of one shape (a planner scoring
            candidate batches): ``"gaussian"`` writes its large temporaries there instead of
            allocating them again.
        resolution: std of an observation noise added to every member's prediction, in the
            units of ``mean``: the gain is then that of the noisy observation, so members closer
            than about ``resolution`` earn little. 0 (default here) measures the predictions
            themselves; :class:`FEEF` uses :data:`DEFAULT_RESOLUTION`.

    Returns:
        ``[...]`` information gain per batch entry; ~0 when all members agree.

    Example:
        >>> import math, torch
        >>> mean, var = torch.zeros(5, 7, 3), torch.ones(5, 7, 3)
        >>> information_gain(mean, var).abs().max().item() < 1e-5
        True
        >>> mean[0] += 2.0  # one member disagrees
        >>> bool((information_gain(mean, var) > 0.1).all())
        True
        >>> apart = torch.arange(5.0).mul(100).view(5, 1, 1)  # five members 100 stds apart
        >>> bounded = information_gain(apart, torch.ones(5, 1, 1))  # the default: <= log E
        >>> round(bounded.item(), 4) == round(math.log(5), 4)
        True
        >>> round(information_gain(apart, torch.ones(5, 1, 1), "gaussian").item(), 1)  # unbounded
        5.0
        >>> noisy = information_gain(mean, var, resolution=3.0)  # through an observation noise
        >>> bool((noisy < information_gain(mean, var)).all())
        True
        >>> information_gain(mean, var, estimator="disagreement").shape
        torch.Size([7])
    """
    _check_mean_var(mean, var)
    _check_resolution(resolution)
    if resolution > 0 and estimator != "disagreement":
        var, log_var = var + resolution**2, None
    if estimator in ("bhattacharyya", "kl"):
        return _pairwise_information_gain(mean, var, log_var, estimator)
    if estimator == "gaussian":
        return _gaussian_information_gain(mean, var, log_var, workspace)
    if estimator == "knn":
        return _knn_information_gain(mean, var, num_samples, k, generator)
    if estimator == "disagreement":
        return mean.var(0, unbiased=False).sum(-1)
    raise ValueError(f"unknown estimator {estimator!r}; expected one of {ESTIMATORS}")


def extrinsic_value(
    reward: Tensor,
    *,
    reward_var: Tensor | None = None,
    prior_mean: float | None = None,
    prior_std: float = 1.0,
    weight: Tensor | None = None,
    per_member: bool = False,
) -> Tensor:
    """Extrinsic value, the paper's term ``-E_q(o,theta)[ KL( q(r | o, theta) || p^Phi(r) ) ]``.

    With ``prior_mean=None`` it is the expected reward under the ensemble, ``mean_e r_e``, the
    common reading of the prior preference (reward as a log-preference). With a Gaussian prior
    ``p^Phi(r) = N(prior_mean, prior_std^2)`` it is ``-mean_e KL( N(r_e, reward_var_e) || p^Phi )``;
    without ``reward_var`` (a point-mass reward model) the KL's ``q``-entropy is infinite but
    constant, and the value is the expected prior log-density ``mean_e log p^Phi(r_e)`` instead.

    Args:
        reward: ``[E, ...]`` reward predicted along each member's imagined trajectory.
        reward_var: optional ``[E, ...]`` predictive variance of the reward.
        prior_mean: mean of the Gaussian reward prior; ``None`` for the expected reward.
        prior_std: standard deviation of the reward prior.
        weight: optional ``[E, ...]`` weight of each member's term before the mean over
            members (the probability that the imagined episode still runs): a weight of 0
            drops the term, whatever the prior makes of a reward of 0.
        per_member: return each member's term, ``[E, ...]``, not their mean (a lower
            confidence bound over the members' returns needs them apart).

    Returns:
        ``[...]`` (``[E, ...]`` with ``per_member``).

    Example:
        >>> import torch
        >>> r = torch.tensor([[1.0, 0.0], [3.0, 0.0]])  # E=2 members, 2 trajectories
        >>> extrinsic_value(r)
        tensor([2., 0.])
        >>> v = extrinsic_value(r, reward_var=torch.ones_like(r), prior_mean=2.0)
        >>> bool(v[0] > v[1])  # closer to the preferred reward
        True
    """
    if reward.dim() < 1:
        raise ValueError("reward must be [E, ...]")
    if torch.isnan(reward).any():
        raise ValueError("reward contains NaN")
    if weight is not None and weight.shape != reward.shape:
        raise ValueError(f"weight shape {weight.shape} != reward shape {reward.shape}")

    def members_mean(term: Tensor) -> Tensor:
        return term if per_member else term.mean(0)

    if prior_mean is None:
        return members_mean(reward if weight is None else reward * weight)
    if prior_std <= 0:
        raise ValueError(f"prior_std must be positive, got {prior_std}")
    prior_var = prior_std**2
    sq = (reward - prior_mean) ** 2
    if reward_var is None:
        log_density = -0.5 * sq / prior_var - 0.5 * math.log(2 * math.pi * prior_var)
        return members_mean(log_density if weight is None else log_density * weight)
    if reward_var.shape != reward.shape:
        raise ValueError(f"reward_var shape {reward_var.shape} != reward shape {reward.shape}")
    kl = 0.5 * (math.log(prior_var) - torch.log(reward_var) + (reward_var + sq) / prior_var - 1.0)
    return -members_mean(kl if weight is None else kl * weight)


# FEEF(info_gain_after_end=): the gain of the imagined steps after an end dropped, or the
# gain per running step kept over the whole horizon.
INFO_GAIN_AFTER_END = ("drop", "rate")
# FEEF(pessimism_over=): what the members' lower confidence bound is taken over, the terminal
# value at their last imagined states alone or each member's whole imagined return.
PESSIMISM_OVER = ("value", "return")


class FEEF(nn.Module):
    """Negative FEEF of imagined trajectories: ``reward_scale * extrinsic + expl_scale * IG``.

    Each weight is applied exactly once, here (the reference code applied the exploration weight
    twice). Values are summed over the horizon axis; larger is better (it is ``-F_pi``).

    Pick ``expl_scale`` so the two terms are commensurate: with the default estimator a step's
    gain is at most ``log E`` nats (1.61 with five members), the moment-matched ``"gaussian"``
    has no such ceiling (docs/method.md).

    Args:
        reward_scale: weight of the extrinsic term.
        expl_scale: weight of the information gain; 0 turns exploration off.
        estimator: information-gain estimator, see :func:`information_gain`.
        prior_mean, prior_std: Gaussian reward prior ``p^Phi(r)``; ``prior_mean=None`` uses the
            expected reward, see :func:`extrinsic_value`.
        info_gain_dims: observation features the information gain is measured on (default all).
            Information about the task-relevant part of the state (the object, the touch) is what
            exploration should seek; a robot's own kinematics are easy to learn and, measured
            over the whole state, send the exploration to the workspace's corners.
        resolution: std of the observation noise the gain is measured through, in units of each
            feature's typical one-decision change (the rollout's normalised units), see
            :func:`information_gain` and :data:`DEFAULT_RESOLUTION`; 0 measures the bare
            predictions.
        value_pessimism: ``kappa`` of the terminal value's lower confidence bound over the
            members, ``E_q[V(o_H)] - kappa * std_q[V(o_H)]`` (each member's own last imagined
            state): a plan whose end the members disagree on is credited less, so that the
            search cannot pick end states for the model's error there. 0 (the default) is the
            members' mean.
        pessimism_over: what ``value_pessimism`` bounds. ``"value"`` (the default): the
            terminal value alone, as above. ``"return"``: each member's whole imagined return,
            its extrinsic value summed over the horizon plus its ``V(o_H)`` (where a terminal
            value is given), ``E_q[R] - kappa * std_q[R]``: a plan whose reward only some
            members imagine, a seat or a push that the others miss, is credited less too.
        info_gain_after_end: what a rollout's ``termination`` does to the information gain.
            ``"drop"`` (the default): each step's gain weighted by the probability that the
            episode still runs, as the reward is; a plan that ends early forgoes the gain of
            the steps it skips, so exploration shuns ends. ``"rate"``: the gain per step the
            episode runs, times the horizon, ``H * sum_t c_t IG_t / sum_t c_t``: the
            experiment goes on after an end, in the next episode, so an end costs no gain. The
            two are one where no episode ends.

    Shapes (the package's imagined-rollout order ``[E, P, H, D]``: members, trajectories,
    horizon, features): a :class:`~torchrl_airl.modules.Rollout` -> value, extrinsic,
    info_gain ``[P]``.

    Example:
        >>> import torch
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, WorldModel
        >>> model = WorldModel(ProbabilisticEnsemble(3, 2, ensemble_size=5, hidden_size=16),
        ...                    RewardModel(3, 2, hidden_size=16))
        >>> feef = FEEF(reward_scale=1.0, expl_scale=0.5)
        >>> with torch.no_grad():
        ...     terms = feef(model.imagine(torch.randn(4, 3), torch.rand(4, 6, 2)))
        >>> terms.value.shape, bool((terms.info_gain >= 0).all())
        (torch.Size([4]), True)
        >>> torch.allclose(terms.value, terms.extrinsic + 0.5 * terms.info_gain)
        True
    """

    def __init__(
        self,
        reward_scale: float = 1.0,
        expl_scale: float = 1.0,
        estimator: str = DEFAULT_ESTIMATOR,
        prior_mean: float | None = None,
        prior_std: float = 1.0,
        info_gain_dims: Sequence[int] | None = None,
        resolution: float = DEFAULT_RESOLUTION,
        value_pessimism: float = 0.0,
        info_gain_after_end: str = "drop",
        pessimism_over: str = "value",
    ) -> None:
        super().__init__()
        if pessimism_over not in PESSIMISM_OVER:
            raise ValueError(
                f"unknown pessimism_over {pessimism_over!r}; expected one of {PESSIMISM_OVER}"
            )
        self.pessimism_over = pessimism_over
        if info_gain_after_end not in INFO_GAIN_AFTER_END:
            raise ValueError(
                f"unknown info_gain_after_end {info_gain_after_end!r}; expected one of "
                f"{INFO_GAIN_AFTER_END}"
            )
        self.info_gain_after_end = info_gain_after_end
        if not math.isfinite(value_pessimism) or value_pessimism < 0:
            raise ValueError(f"value_pessimism must be finite and >= 0, got {value_pessimism}")
        self.value_pessimism = float(value_pessimism)
        if estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; expected one of {ESTIMATORS}")
        self.resolution = _check_resolution(float(resolution))
        self.reward_scale = float(reward_scale)
        self.expl_scale = float(expl_scale)
        self.estimator = estimator
        self.prior_mean = prior_mean
        self.prior_std = float(prior_std)
        if info_gain_dims is not None:
            info_gain_dims = [int(d) for d in info_gain_dims]
            if not info_gain_dims or min(info_gain_dims) < 0:
                raise ValueError(
                    f"info_gain_dims must be non-negative feature indices, got {info_gain_dims}"
                )
            if len(set(info_gain_dims)) != len(info_gain_dims):
                raise ValueError(f"info_gain_dims repeats a feature: {info_gain_dims}")
        self.info_gain_dims = info_gain_dims

    def check_features(self, num_features: int) -> None:
        """Raise if ``info_gain_dims`` names a feature beyond a model's ``num_features``."""
        dims = self.info_gain_dims
        if dims is not None and max(dims) >= num_features:
            raise ValueError(
                f"info_gain_dims {dims} name a feature beyond the model's {num_features}"
            )

    def extrinsic(
        self,
        reward: Tensor,
        reward_var: Tensor | None = None,
        weight: Tensor | None = None,
        per_member: bool = False,
    ) -> Tensor:
        """Unweighted extrinsic value per step, ``[E, ...] -> [...]`` (``weight``: each
        member's; ``per_member``: ``[E, ...]``, see :func:`extrinsic_value`)."""
        return extrinsic_value(
            reward,
            reward_var=reward_var,
            prior_mean=self.prior_mean,
            prior_std=self.prior_std,
            weight=weight,
            per_member=per_member,
        )

    def info_gain(
        self,
        mean: Tensor,
        var: Tensor,
        generator: torch.Generator | None = None,
        log_var: Tensor | None = None,
        workspace: dict | None = None,
        changing: Tensor | None = None,
    ) -> Tensor:
        """Unweighted information gain per step, ``[E, ..., D] -> [...]``.

        ``changing`` (``[D]`` bool, optional): the features the model can change at all
        (:attr:`~torchrl_airl.modules.ProbabilisticEnsemble.changing_features`); the others
        are left out, with ``info_gain_dims`` applied as well.
        """
        self.check_features(mean.shape[-1])
        dims = self.info_gain_dims
        if changing is not None and not bool(changing.all()):
            keep = changing.tolist()
            dims = [d for d in (range(len(keep)) if dims is None else dims) if keep[d]]
            if not dims:
                return mean.new_zeros(mean.shape[1:-1])
        if dims is not None:
            mean, var = _select_features(mean, dims), _select_features(var, dims)
            log_var = None if log_var is None else _select_features(log_var, dims)
        return information_gain(
            mean,
            var,
            self.estimator,
            generator=generator,
            log_var=log_var,
            workspace=workspace,
            resolution=self.resolution,
        )

    def combine(self, extrinsic: Tensor, info_gain: Tensor) -> Tensor:
        """``reward_scale * extrinsic + expl_scale * info_gain``; the only place weights enter."""
        return self.reward_scale * extrinsic + self.expl_scale * info_gain

    def forward(
        self,
        rollout: Rollout,
        *,
        terminal_value: Callable[[Tensor], Tensor] | None = None,
        generator: torch.Generator | None = None,
        workspace: dict | None = None,
    ) -> FEEFTerms:
        """``-F_pi`` of each imagined trajectory: the one place the FEEF is summed.

        Trajectories on which the model diverged (a non-finite state, prediction or reward, or
        states beyond the data's range, ``rollout.in_range``) score NaN in all three terms,
        which a CEM ranks below everything; the others get the extrinsic value summed over the
        horizon (plus ``E_q[V(o_H)]`` with a ``terminal_value``), the information gain summed
        over the horizon, and their weighted sum. A rollout with ``termination`` weights each
        step's reward and gain by the probability that the episode still runs at its start,
        and ``V(o_H)`` by the probability that it runs after the last step
        (:class:`~torchrl_airl.modules.TerminationModel`).

        Args:
            rollout: a :class:`~torchrl_airl.modules.Rollout` with its ``reward``. Diverged
                trajectories are zeroed in place in its tensors before they are scored.
            terminal_value: ``V(o) -> [...]`` (a :class:`~torchrl_airl.modules.TerminalValue`)
                evaluated at each member's last imagined state, in reward units, and
                aggregated over the members as ``value_pessimism`` and ``pessimism_over``
                say. With a reward
                prior (``prior_mean``) the extrinsic term is a KL, to which adding ``V`` is not
                meaningful.
            generator: random source of the ``"knn"`` estimator.
            workspace: a dict the caller keeps between calls of one shape (a planner scoring
                candidate batches), see :func:`information_gain`.

        Returns:
            :class:`FEEFTerms` of ``[P]`` tensors: ``value``, and its unweighted ``extrinsic``
            and ``info_gain`` terms.
        """
        states, reward = rollout.states, rollout.reward
        if reward is None:
            raise ValueError("FEEF scores a rollout with rewards (WorldModel.imagine)")
        if reward.shape != rollout.mean.shape[:-1]:
            raise ValueError(
                f"reward must be [E, P, H] matching mean [E, P, H, D]; got {reward.shape} "
                f"and {rollout.mean.shape}"
            )
        ends = rollout.termination
        if ends is not None and ends.shape != reward.shape:
            raise ValueError(
                f"termination must be [E, P, H] like reward {reward.shape}, got {ends.shape}"
            )
        # A non-finite probability of an end is a diverged trajectory as a non-finite state is.
        diverged = diverged_trajectories(states, rollout.mean, rollout.var, reward, ends)
        if rollout.in_range is not None and not bool(rollout.in_range.all()):
            diverged = ~rollout.in_range if diverged is None else diverged | ~rollout.in_range
        if diverged is not None:
            for x in (states, rollout.delta_mean, rollout.mean, rollout.log_var, reward):
                x[:, diverged] = 0.0
            rollout.var[:, diverged] = 1.0
        # [E, P, H] the probability that the episode still runs at each step's start, and [E, P]
        # after the last: an imagined end (Rollout.termination) is credited once, and nothing
        # after it counts (c_0 = 1, c_t+1 = c_t (1 - p_t)).
        running = last_running = None
        if ends is not None:
            if diverged is not None:
                ends = ends.masked_fill(diverged[None, :, None], 0.0)
            after = torch.cumprod(1.0 - ends, dim=-1)
            running = torch.cat([torch.ones_like(after[..., :1]), after[..., :-1]], -1)
            last_running = after[..., -1]
        members = reward.shape[0]
        kappa = self.value_pessimism if members > 1 else 0.0
        # The members' returns apart ([E, P]) where the bound is over them, else their mean.
        per_member = kappa > 0 and self.pessimism_over == "return"
        # Each sum over the horizon runs along the axis the backend stores outermost, so every
        # reduction adds contiguous rows (the packed backend keeps H outside P).
        if reward.stride(1) < reward.stride(2):
            weight = None if running is None else running.transpose(1, 2)
            steps = self.extrinsic(reward.transpose(1, 2), weight=weight, per_member=per_member)
            extrinsic = steps.sum(1 if per_member else 0)
        else:
            extrinsic = self.extrinsic(reward, weight=running, per_member=per_member).sum(-1)
        if terminal_value is not None:
            last = states[:, :, -1]  # [E, P, D]
            value_h = terminal_value(last)
            if value_h.shape != last.shape[:-1]:
                raise ValueError(
                    f"terminal value returned {value_h.shape}, expected {last.shape[:-1]}"
                )
            if last_running is not None:
                value_h = value_h * last_running
            if per_member:
                extrinsic = extrinsic + value_h
            else:
                # [E, P] -> [P]: the members' mean, less kappa of their spread.
                extrinsic = extrinsic + value_h.mean(0)
                if kappa > 0:
                    extrinsic = extrinsic - kappa * value_h.std(0, correction=0)
        if per_member:  # [E, P] -> [P]: the members' returns' mean, less kappa of their spread
            extrinsic = extrinsic.mean(0) - kappa * extrinsic.std(0, correction=0)
        mean, var, log_var = rollout.mean, rollout.var, rollout.log_var
        # Each step's gain weighted by the members' mean probability that the episode still
        # runs (info_gain_after_end "drop": nothing is learnt in an episode that has ended), or
        # that weight rescaled to the horizon's length ("rate": the gain per running step).
        weight = None if running is None else running.mean(0)  # [P, H]
        if weight is not None and self.info_gain_after_end == "rate":
            # c_0 = 1, so the sum is at least 1: a plan that ends at once keeps its first step.
            weight = weight * (weight.shape[-1] / weight.sum(-1, keepdim=True))
        if mean.stride(-1) == 1:
            steps = self.info_gain(mean, var, generator, log_var, workspace, rollout.changing)
            info_gain = (steps if weight is None else steps * weight).sum(-1)
        else:  # feature-major storage [E, D, H, P]: reduced as [E, H, P, D], contiguous rows
            steps = self.info_gain(
                mean.transpose(1, 2),
                var.transpose(1, 2),
                generator,
                log_var.transpose(1, 2),
                workspace,
                rollout.changing,
            )
            info_gain = (steps if weight is None else steps * weight.T).sum(0)
        value = self.combine(extrinsic, info_gain)
        if diverged is None:
            return FEEFTerms(value, extrinsic, info_gain)
        return FEEFTerms(
            *(t.masked_fill(diverged, float("nan")) for t in (value, extrinsic, info_gain))
        )


class FEEFTerms(NamedTuple):
    """The FEEF of ``P`` trajectories, each ``[P]``: the weighted sum and its two terms.

    A trajectory on which the model diverged (a non-finite state, prediction or reward) or whose
    states left the data's range (:attr:`Rollout.in_range
    <torchrl_airl.modules.Rollout.in_range>`) is NaN in all three.
    """

    value: Tensor
    extrinsic: Tensor
    info_gain: Tensor
