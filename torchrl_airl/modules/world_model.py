"""The world model: the ensemble's dynamics, a reward and where episodes end, imagining whole
action sequences."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn

from torchrl_airl.modules.ensemble import ProbabilisticEnsemble
from torchrl_airl.modules.reward import RewardModel, TerminationModel
from torchrl_airl.modules.rollout import Rollout

__all__ = ["RewardFn", "WorldModel"]

RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]


class WorldModel(nn.Module):
    """A :class:`~torchrl_airl.modules.ProbabilisticEnsemble` and the reward of its transitions.

    Args:
        ensemble: the dynamics.
        reward: a :class:`~torchrl_airl.modules.RewardModel`, or a known
            ``reward_fn(obs, action, next_obs) -> [...]`` for tasks whose reward is known (a
            module-level function, so that the model pickles).
        termination: optional :class:`~torchrl_airl.modules.TerminationModel`: the rollouts
            then carry the probability that each imagined transition ends the episode
            (``Rollout.termination``). Without it no imagined episode ends.

    Example:
        >>> import torch
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel
        >>> model = WorldModel(ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=16),
        ...                    RewardModel(3, 2, hidden_size=16))
        >>> with torch.no_grad():
        ...     rollout = model.imagine(torch.randn(8, 3), torch.rand(8, 5, 2))
        >>> rollout.states.shape, rollout.mean.shape, rollout.reward.shape  # [E, P, H(+1), D]
        (torch.Size([4, 8, 6, 3]), torch.Size([4, 8, 5, 3]), torch.Size([4, 8, 5]))
    """

    def __init__(
        self,
        ensemble: ProbabilisticEnsemble,
        reward: RewardModel | RewardFn,
        termination: TerminationModel | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(ensemble, ProbabilisticEnsemble):
            raise ValueError(f"ensemble must be a ProbabilisticEnsemble, got {type(ensemble)}")
        if not callable(reward):
            raise ValueError(f"reward must be a RewardModel or a callable, got {type(reward)}")
        if isinstance(reward, TerminationModel):
            # A TerminationModel is a RewardModel's network read as a logit: in the reward's
            # place it would be fitted and read as a reward without a word.
            raise ValueError("reward is a TerminationModel: pass it as termination=")
        if termination is not None and not isinstance(termination, TerminationModel):
            raise ValueError(f"termination must be a TerminationModel, got {type(termination)}")
        self.ensemble = ensemble
        self.reward = reward
        self.termination = termination

    @property
    def obs_dim(self) -> int:
        return self.ensemble.obs_dim

    @property
    def action_dim(self) -> int:
        return self.ensemble.action_dim

    @property
    def ensemble_size(self) -> int:
        return self.ensemble.ensemble_size

    @property
    def device(self) -> torch.device:
        return self.ensemble.net.weights[0].device

    @property
    def learned_reward(self) -> bool:
        """Whether the reward is a :class:`~torchrl_airl.modules.RewardModel`."""
        return isinstance(self.reward, RewardModel)

    def reward_of(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """Reward ``[...]`` of transitions ``[..., D], [..., A], [..., D]``."""
        reward = self.reward(obs, action, next_obs)
        if reward.shape != obs.shape[:-1]:
            raise ValueError(f"reward model returned {reward.shape}, expected {obs.shape[:-1]}")
        return reward

    def imagine(
        self,
        obs: Tensor,
        actions: Tensor,
        *,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> Rollout:
        """:meth:`ProbabilisticEnsemble.imagine` with the reward of every imagined transition.

        ``obs [P, D]`` (or ``[E, P, D]``), ``actions [P, H, A]`` -> a
        :class:`~torchrl_airl.modules.Rollout` with ``reward [E, P, H]`` (and ``termination
        [E, P, H]`` with a termination model), evaluated once for all ``E * P * H`` transitions.
        """
        rollout = self.ensemble.imagine(obs, actions, sample=sample, generator=generator)
        states = rollout.states
        act = actions if actions.dim() == 4 else actions.unsqueeze(0)
        act = act.expand(states.shape[0], -1, -1, -1)  # [E, P, H, A]
        reward = self.reward_of(states[:, :, :-1], act, states[:, :, 1:])  # [E, P, H]
        if self.termination is None:
            return rollout._replace(reward=reward)
        ends = self.termination(states[:, :, :-1], act, states[:, :, 1:])  # [E, P, H]
        return rollout._replace(reward=reward, termination=ends)

    def imagine_flops(self, num_trajectories: int, horizon: int) -> int:
        """Matmul FLOPs of one :meth:`imagine` call (dynamics plus a learned reward model)."""
        flops = self.ensemble.rollout_flops(num_trajectories, horizon)
        rows = self.ensemble.ensemble_size * num_trajectories * horizon
        if self.learned_reward:
            flops += self.reward.matmul_flops(rows)
        if self.termination is not None:
            flops += self.termination.matmul_flops(rows)
        return flops
