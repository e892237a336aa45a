"""Terminal value: the extrinsic value beyond the planning horizon, learned from the buffer.

The paper's planner scores ``-F_pi`` over ``H`` imagined steps only. Where the reward lies further
away than the model can imagine reliably (a sparse goal region at the horizon's edge), the
extrinsic term of every candidate is ~0 and the plan is chosen by the information gain alone. A
state value ``V(o)`` added at the last imagined state (POLO, Lowrey et al. 2019; TD-MPC, Hansen
et al. 2022) lets the extrinsic value see past ``H``::

    extrinsic(pi) = sum_{tau=1..H} E_q[r_tau] + E_q(o_H)[ V(o_H) ]

``V`` is fitted off-policy on the replay buffer's real transitions by expectile TD regression
(IQL's value loss, Kostrikov et al. 2022, on ``V`` alone): with ``y = r + gamma * V'(o_t+1)``::

    L(V) = E[ |tau - 1(y < V(o_t))| * (y - V(o_t))^2 ],

``tau > 0.5`` weights the better outcomes seen from a state more, so ``V`` approaches the best
discounted return the data shows from there rather than the mixed behaviour's average (random
seed episodes, exploration). :class:`~torchrl_airl.objectives.TerminalValueLoss` is the loss.

With rewards in ``[r_min, r_max]`` every discounted return lies in
``[min(r_min, 0), max(r_max, 0)] / (1 - gamma)``, and ``V`` is clipped to it (``bounded``).
Bootstrapped on its own target, an unclipped ``V`` can drift out of that range, and it
extrapolates beyond it in imagined end states, which the planner then seeks out.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchrl_airl.checks import check_feature_indices, check_finite, check_last_dim
from torchrl_airl.modules.layers import StackedMLP
from torchrl_airl.modules.normalizers import RunningNormalizer

__all__ = ["TerminalValue"]


class TerminalValue(nn.Module):
    """State value ``V(o) -> [...]`` of an observation ``[..., D]``, inputs normalised.

    Args:
        obs_dim: ``D``.
        input_dims: the observation features ``V`` reads (default all). On the push tasks the
            object's position and the object-minus-tool offset say how far the reward is;
            velocities and the touch, imagined at the horizon's end, are where the model is
            least reliable.
        feature_map: a module ``[..., D] -> [..., F]`` with an ``out_features`` attribute
            (:class:`~torchrl_airl.modules.GoalFrame`) whose features ``V`` reads instead of
            ``input_dims``' entries (passing both is refused).
        discount: ``gamma`` per transition of the buffer (one decision with action repeat).
        bounded: clip ``V`` to the discounted range of the rewards seen,
            ``[min(r_min, 0), max(r_max, 0)] / (1 - gamma)``: no return of such rewards lies
            outside it (the 0 is an episode that ends). Fitted by TD, ``V`` can drift out of it
            and extrapolate beyond it in imagined states, which a planner then chases.
        hidden_size, num_hidden_layers, activation: the MLP.

    Example:
        >>> import torch
        >>> value = TerminalValue(4, input_dims=[0, 1], hidden_size=16)
        >>> value.update_normalizers(torch.randn(100, 4), reward=torch.randn(100))
        >>> value(torch.randn(5, 7, 4)).shape
        torch.Size([5, 7])
        >>> flat = TerminalValue(4, hidden_size=16)  # a reward that never varied: V is constant
        >>> flat.update_normalizers(torch.randn(9, 4), reward=torch.zeros(9))
        >>> flat(torch.randn(3, 4)).tolist()
        [0.0, 0.0, 0.0]
        >>> seen = TerminalValue(2, hidden_size=8, discount=0.9)
        >>> seen.update_normalizers(torch.zeros(3, 2), reward=torch.tensor([-1.0, 0.5, 2.0]))
        >>> [round(b.item(), 4) for b in seen.bounds()]  # [r_min, r_max] / (1 - gamma)
        [-10.0, 20.0]
    """

    def __init__(
        self,
        obs_dim: int,
        *,
        input_dims: Sequence[int] | None = None,
        feature_map: torch.nn.Module | None = None,
        discount: float = 0.9,
        bounded: bool = True,
        hidden_size: int = 200,
        num_hidden_layers: int = 2,
        activation: str = "relu",
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        if not 0.0 <= discount < 1.0:
            raise ValueError(f"discount must be in [0, 1), got {discount}")
        self.obs_dim = obs_dim
        self.discount = float(discount)
        self.bounded = bool(bounded)
        self.input_dims = check_feature_indices("input_dims", input_dims, obs_dim)
        if feature_map is not None and self.input_dims is not None:
            raise ValueError("pass input_dims or feature_map, not both: V reads one of them")
        if feature_map is not None and not isinstance(
            getattr(feature_map, "out_features", None), int
        ):
            raise ValueError("feature_map must have an integer out_features attribute")
        self.feature_map = feature_map
        if feature_map is not None:
            width = feature_map.out_features
        else:
            width = obs_dim if self.input_dims is None else len(self.input_dims)
        kw = {"device": device, "dtype": dtype}
        self.net = StackedMLP(1, width, 1, hidden_size, num_hidden_layers, activation, **kw)
        self.input_normalizer = RunningNormalizer(width, **kw)
        self.reward_normalizer = RunningNormalizer(1, **kw)
        # The smallest and largest reward seen (+inf, -inf before any).
        self.register_buffer("reward_range", torch.tensor([float("inf"), -float("inf")], **kw))
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        # The output layer starts at zero, so V starts at the constant ``m / (1 - gamma)``: the
        # network gets no gradient while the reward has not varied (sparse reward before the
        # first success), and at the first reward its random slopes would reach the planner.
        self.net.reset_parameters(generator)
        with torch.no_grad():
            self.net.weights[-1].zero_()
            self.net.biases[-1].zero_()

    def features(self, obs: Tensor) -> Tensor:
        check_last_dim("obs", obs, self.obs_dim)
        if self.feature_map is not None:
            return self.feature_map(obs)
        return obs if self.input_dims is None else obs[..., self.input_dims]

    @torch.no_grad()
    def update_normalizers(self, obs: Tensor, reward: Tensor | None = None) -> None:
        check_finite("obs", obs)
        self.input_normalizer.update(self.features(obs))
        if reward is not None:
            check_finite("reward", reward)
            self.reward_normalizer.update(reward.reshape(-1, 1))
            if reward.numel():
                low, high = self.reward_range
                self.reward_range.copy_(
                    torch.stack([low.clamp(max=reward.min()), high.clamp(min=reward.max())])
                )

    def reset_normalizers(self) -> None:
        """Forget the inputs' and rewards' statistics and the reward range."""
        self.input_normalizer.reset()
        self.reward_normalizer.reset()
        self.reward_range.copy_(torch.tensor([float("inf"), -float("inf")]))

    def bounds(self) -> tuple[Tensor, Tensor]:
        """``[min(r_min, 0), max(r_max, 0)] / (1 - gamma)``: every discounted return of the
        rewards seen lies in it (``[0, 0]`` before any reward)."""
        low, high = self.reward_range
        steps = self.effective_horizon
        return low.clamp(max=0.0) * steps, high.clamp(min=0.0) * steps

    @property
    def effective_horizon(self) -> float:
        """``1 / (1 - gamma)``: the discounted sum of a reward of one at every step."""
        return 1.0 / (1.0 - self.discount)

    def scale(self) -> tuple[Tensor, Tensor]:
        """``V = offset + scale * net``: the value of a constant reward, and the reward std's.

        With the reward's mean ``m`` and std ``s``, ``V = (m + s * net(o)) / (1 - gamma)``: the
        network works in units of ``O(1)``, and a reward that never varied (a sparse reward
        before its first success) gives exactly the constant ``m / (1 - gamma)``, so the
        planner does not follow an untrained network's slopes.
        """
        norm, steps = self.reward_normalizer, self.effective_horizon
        return norm.mean[0] * steps, norm.var[0].sqrt() * steps

    def unbounded(self, obs: Tensor) -> Tensor:
        """``V(o)`` as the network gives it, before the clip to :meth:`bounds`: what the TD
        loss fits, so that a value outside the range still gets a gradient back into it."""
        x = self.input_normalizer.normalize(self.features(obs))
        lead = x.shape[:-1]
        offset, scale = self.scale()
        return offset + scale * self.net(x.reshape(1, -1, x.shape[-1])).reshape(lead)

    def forward(self, obs: Tensor) -> Tensor:
        """``V(o)``, within :meth:`bounds` when ``bounded``."""
        value = self.unbounded(obs)
        if not self.bounded:
            return value
        low, high = self.bounds()
        return value.clamp(low, high)
