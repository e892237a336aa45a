"""Cross-entropy method over bounded action sequences: it sees only ``objective(actions)``.

Axis order: ``actions [B, N, H, A]`` (independent problems, candidates, horizon, action features)
and ``values [B, N]``; the search distribution is ``mean, std [B, H, A]``. The optimiser knows
nothing of models (mbrl-lib's split between ``planning`` and ``models``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from torchrl_airl.planners.noise import check_beta, colored_noise

__all__ = ["CEMOptimizer", "CEMResult"]

# mbrl-lib's CEMOptimizer default: keep 10% of the previous mean/std at each update.
CEM_MOMENTUM = 0.1


@dataclass
class CEMResult:
    """Outcome of :meth:`CEMOptimizer.optimize`, all batched over ``B``.

    Attributes:
        actions: ``[B, H, A]`` the best sequence evaluated (or the final elite mean).
        value: ``[B]`` its objective value (``nan`` for an elite mean, which was not evaluated).
        iteration: ``[B]`` iteration in which ``actions`` was evaluated (``-1`` for the mean).
        index: ``[B]`` its candidate index in that iteration.
        mean: ``[B, H, A]`` the final search mean (what a warm start shifts).
        std: ``[B, H, A]`` the final search std.
    """

    actions: Tensor
    value: Tensor
    iteration: Tensor
    index: Tensor
    mean: Tensor
    std: Tensor


class CEMOptimizer:
    """CEM (Botev et al. 2013) with elites, momentum, a std floor and bounds.

    Each iteration samples ``mean + std * eps`` clipped to ``[low, high]`` (so no candidate
    leaves the bounds), scores them with ``objective``, and moves ``mean, std`` towards the
    ``top_k`` best (the elites): ``mean <- momentum * mean + (1 - momentum) * elite_mean``, and
    likewise ``std``, floored at ``min_std * (high - low)``. With ``noise_beta > 0`` the sampling
    noise is coloured along the horizon (iCEM, Pinneri et al. 2020;
    :func:`torchrl_airl.planners.noise.colored_noise`): each candidate's deviation from the mean
    keeps its sign for several steps. With ``keep_mean`` the current mean is candidate 0, so a
    warm start is never discarded unevaluated. ``proposals`` (sequences from elsewhere, a policy
    prior's) take the next candidate slots in every iteration, so they are scored beside the
    samples and become elites where they score best (TD-MPC2's policy trajectories). The best
    candidate seen is returned.

    The settings are named as TorchRL's :class:`~torchrl.modules.CEMPlanner` names them, from
    the recipes' config to here.

    Args:
        optim_steps: CEM iterations.
        num_candidates: ``N``, samples per iteration.
        top_k: elites per update, ``1 <= top_k <= N``.
        momentum: weight of the previous distribution in each update.
        min_std: floor on the search std, as a fraction of the action range ``high - low`` (a
            float or an ``[A]`` tensor), as :class:`~torchrl_airl.planners.FEEFPlanner` takes it.
        keep_mean: evaluate the current mean as candidate 0.
        noise_beta: exponent of the sampling noise's power spectrum along the horizon (0: i.i.d.
            steps, Botev et al.'s CEM; 2: red noise).

    Example:
        >>> import torch
        >>> target = torch.tensor([0.3, -0.5])
        >>> objective = lambda a: -((a - target) ** 2).sum((-1, -2))  # [B, N, H, A] -> [B, N]
        >>> cem = CEMOptimizer(optim_steps=8, num_candidates=128, top_k=16, min_std=5e-4)
        >>> low, high = -torch.ones(2), torch.ones(2)
        >>> g = torch.Generator().manual_seed(0)
        >>> res = cem.optimize(objective, torch.zeros(1, 4, 2), 0.5 * torch.ones(1, 4, 2),
        ...                    low, high, generator=g)
        >>> bool((res.actions - target).abs().max() < 0.1)
        True
    """

    def __init__(
        self,
        optim_steps: int = 5,
        num_candidates: int = 400,
        top_k: int = 40,
        *,
        momentum: float = CEM_MOMENTUM,
        min_std: float | Tensor = 0.05,
        keep_mean: bool = True,
        return_mean_elites: bool = False,
        noise_beta: float = 0.0,
    ) -> None:
        if optim_steps < 1:
            raise ValueError("optim_steps must be >= 1")
        if not 1 <= top_k <= num_candidates:
            raise ValueError(f"need 1 <= top_k ({top_k}) <= num_candidates ({num_candidates})")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {momentum}")
        if (torch.as_tensor(min_std) < 0).any():
            raise ValueError("min_std must be >= 0")
        self.optim_steps = optim_steps
        self.num_candidates = num_candidates
        self.top_k = top_k
        self.momentum = momentum
        self.min_std = min_std
        self.keep_mean = keep_mean
        self.return_mean_elites = return_mean_elites
        self.noise_beta = check_beta(noise_beta)

    @torch.no_grad()
    def optimize(
        self,
        objective: Callable[[Tensor], Tensor],
        mean: Tensor,
        std: Tensor,
        low: Tensor,
        high: Tensor,
        generator: torch.Generator | None = None,
        proposals: Tensor | None = None,
    ) -> CEMResult:
        """Maximise ``objective`` from the search distribution ``mean, std [B, H, A]``.

        ``proposals`` (``[B, M, H, A]``, optional) are scored as candidates in every iteration,
        after the kept mean, clipped to the bounds as the samples are. ``M`` must leave room for
        at least one sampled candidate.
        """
        if mean.dim() != 3 or std.shape != mean.shape:
            raise ValueError(f"mean and std must both be [B, H, A], got {mean.shape}, {std.shape}")
        batch, horizon, adim = mean.shape
        n = self.num_candidates
        first = int(self.keep_mean)
        if proposals is not None:
            if proposals.dim() != 4 or proposals.shape[:1] + proposals.shape[2:] != mean.shape:
                raise ValueError(
                    f"proposals must be [B, M, H, A] with [B, H, A] = {tuple(mean.shape)}, got "
                    f"{tuple(proposals.shape)}"
                )
            if first + proposals.shape[1] >= n:
                raise ValueError(
                    f"{proposals.shape[1]} proposals leave no sampled candidate of {n}"
                    + (" (one is the kept mean)" if first else "")
                )
        mean = torch.minimum(torch.maximum(mean, low), high)
        std = std.clone()
        min_std = self.min_std * (high - low)
        best_value = mean.new_full((batch,), -float("inf"))
        best_actions = mean.clone()
        best_iter = torch.full((batch,), -1, dtype=torch.long, device=mean.device)
        best_index = torch.zeros(batch, dtype=torch.long, device=mean.device)
        rows = torch.arange(batch, device=mean.device)
        for it in range(self.optim_steps):
            kw = {"generator": generator, "device": mean.device, "dtype": mean.dtype}
            if self.noise_beta == 0:
                eps = torch.randn((batch, n, horizon, adim), **kw)
            else:  # coloured along the horizon: drawn [B, N, A, H], used [B, N, H, A]
                eps = colored_noise((batch, n, adim, horizon), self.noise_beta, **kw)
                eps = eps.transpose(-1, -2)
            actions = torch.addcmul(mean.unsqueeze(1), std.unsqueeze(1), eps)
            if self.keep_mean:
                actions[:, 0] = mean
            if proposals is not None:
                actions[:, first : first + proposals.shape[1]] = proposals
            actions = torch.minimum(torch.maximum(actions, low), high)
            values = objective(actions)
            if values.shape != (batch, n):
                raise ValueError(f"objective returned {values.shape}, expected {(batch, n)}")
            # A diverged imagined rollout must never be an elite.
            values = torch.nan_to_num(values, nan=-float("inf"))
            top_values, top_idx = values.topk(self.top_k, dim=1)
            elites = actions[rows.unsqueeze(1), top_idx]  # [B, K, H, A]
            improved = top_values[:, 0] > best_value
            best_value = torch.where(improved, top_values[:, 0], best_value)
            best_actions[improved] = elites[improved, 0]
            best_iter[improved] = it
            best_index[improved] = top_idx[improved, 0]
            elite_std = elites.std(1, unbiased=False) if self.top_k > 1 else torch.zeros_like(std)
            mean = self.momentum * mean + (1 - self.momentum) * elites.mean(1)
            std = torch.maximum(self.momentum * std + (1 - self.momentum) * elite_std, min_std)
        if self.return_mean_elites:
            return CEMResult(
                actions=mean.clone(),
                value=mean.new_full((batch,), float("nan")),
                iteration=torch.full_like(best_iter, -1),
                index=torch.zeros_like(best_index),
                mean=mean,
                std=std,
            )
        return CEMResult(best_actions, best_value, best_iter, best_index, mean, std)
