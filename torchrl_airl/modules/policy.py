"""Policy prior: a Gaussian policy whose rollouts in the model join the planner's candidates.

CEM starts each decision from a broad Gaussian, or from the previous decision's plan. Once the
task has been solved a few times, the buffer holds what worked; a policy ``pi(a | o)`` learned
off it proposes whole sequences that do it again, rolled out in the world model from the
current state (TD-MPC2, Hansen et al. 2024, mixes 24 such samples into its 512 candidates). The
planner still scores them by the FEEF and keeps them only where they score best, so a prior that
proposes badly costs candidates, not the plan.

``pi`` is a diagonal Gaussian with a tanh-bounded mean inside the action bounds and one learned
log-std per action feature; :class:`~torchrl_airl.objectives.PolicyPriorLoss` fits it by
weighted behaviour cloning (the recipe clones the actions of its best planned episodes).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchrl_airl.checks import check_finite, check_last_dim
from torchrl_airl.modules.layers import StackedMLP
from torchrl_airl.modules.normalizers import RunningNormalizer

__all__ = ["PRIOR_LOG_STD_BOUNDS", "PolicyPrior"]

# Bounds of the policy's log-std, in units of half the action range: from 1 % of it (a prior
# that has cloned one consistent behaviour) to the whole range (a prior that knows nothing).
PRIOR_LOG_STD_BOUNDS = (-4.6, 0.0)


class PolicyPrior(nn.Module):
    """Gaussian policy ``pi(a | o) = N(mean(o), std)`` within bounded actions.

    ``mean(o) = centre + half_range * tanh(net(o))`` stays inside the bounds; ``std`` is
    ``half_range * exp(log_std)``, one learned value per action feature, bounded by
    :data:`PRIOR_LOG_STD_BOUNDS`. Inputs are normalised by a
    :class:`~torchrl_airl.modules.RunningNormalizer` (:meth:`update_normalizers`).

    Args:
        obs_dim: ``D``.
        low, high: the action bounds, ``[A]`` tensors (finite).
        hidden_size, num_hidden_layers, activation: the MLP.

    Shapes: ``obs [..., D]`` -> ``mean, std [..., A]``.

    Example:
        >>> import torch
        >>> prior = PolicyPrior(3, -torch.ones(2), torch.ones(2), hidden_size=16)
        >>> mean, std = prior(torch.randn(5, 3))
        >>> mean.shape, bool((mean.abs() < 1).all()), std.shape
        (torch.Size([5, 2]), True, torch.Size([5, 2]))
        >>> a = prior.sample(torch.randn(7, 3), generator=torch.Generator().manual_seed(0))
        >>> a.shape, bool((a.abs() <= 1).all())
        (torch.Size([7, 2]), True)
    """

    def __init__(
        self,
        obs_dim: int,
        low: Tensor,
        high: Tensor,
        *,
        hidden_size: int = 200,
        num_hidden_layers: int = 2,
        activation: str = "relu",
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        low, high = torch.as_tensor(low).reshape(-1), torch.as_tensor(high).reshape(-1)
        if low.shape != high.shape:
            raise ValueError(f"low {tuple(low.shape)} and high {tuple(high.shape)} differ")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (high > low).all()):
            raise ValueError(f"PolicyPrior needs finite bounds low < high, got {low}, {high}")
        kw = {"device": device, "dtype": dtype}
        self.obs_dim, self.action_dim = obs_dim, low.numel()
        self.register_buffer("centre", (0.5 * (low + high)).to(**kw))
        self.register_buffer("half_range", (0.5 * (high - low)).to(**kw))
        self.net = StackedMLP(
            1, obs_dim, self.action_dim, hidden_size, num_hidden_layers, activation, **kw
        )
        self.log_std = nn.Parameter(torch.zeros(self.action_dim, **kw))
        self.input_normalizer = RunningNormalizer(obs_dim, **kw)

    @torch.no_grad()
    def update_normalizers(self, obs: Tensor) -> None:
        check_finite("obs", obs)
        self.input_normalizer.update(obs.reshape(-1, self.obs_dim))

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``mean, std [..., A]`` of ``pi(. | obs)``."""
        check_last_dim("obs", obs, self.obs_dim)
        lead = obs.shape[:-1]
        x = self.input_normalizer.normalize(obs).reshape(1, -1, self.obs_dim)
        raw = self.net(x).reshape(*lead, self.action_dim)
        mean = self.centre + self.half_range * torch.tanh(raw)
        log_std = self.log_std.clamp(*PRIOR_LOG_STD_BOUNDS)
        return mean, (self.half_range * log_std.exp()).expand_as(mean)

    def sample(self, obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """An action ``[..., A]`` drawn from ``pi(. | obs)``, clipped to the bounds."""
        mean, std = self(obs)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        low, high = self.centre - self.half_range, self.centre + self.half_range
        return torch.minimum(torch.maximum(mean + std * noise, low), high)
