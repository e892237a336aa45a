"""A tiny sparse-reward 2-D point mass as a TorchRL env, for the planner and exploration tests.

A point in a corridor ``x in [-1, 1], y in [-height, height]`` moves by ``step_size * action``
(actions in ``[-1, 1]^2``), clipped at the walls. It starts at ``start`` and gets reward 1 only
when the step ends within ``goal_radius`` of ``goal`` (a distant goal region), else 0. No
termination; the caller bounds the episode length.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase


class PointMassEnv(EnvBase):
    """Sparse-reward point mass (see module docstring); batch size ``[]``.

    Example:
        >>> env = PointMassEnv()
        >>> td = env.rollout(3)
        >>> td["next", "reward"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        step_size: float = 0.1,
        height: float = 0.3,
        start: tuple[float, float] = (-0.8, 0.0),
        goal: tuple[float, float] = (1.0, 0.0),
        goal_radius: float = 0.4,
        device="cpu",
    ) -> None:
        super().__init__(device=device, batch_size=[])
        self.step_size, self.height, self.goal_radius = step_size, height, goal_radius
        self.goal = torch.tensor(goal, device=self.device)
        self.start = torch.tensor(start, device=self.device)
        self.observation_spec = Composite(observation=Unbounded((2,)), device=self.device)
        self.action_spec = Bounded(-1.0, 1.0, shape=(2,), device=self.device)
        self.reward_spec = Unbounded((1,), device=self.device)
        self._low = torch.tensor([-1.0, -height], device=self.device)
        self._high = torch.tensor([1.0, height], device=self.device)

    def reward(self, next_obs: torch.Tensor) -> torch.Tensor:
        """The known reward of ending a step at ``next_obs`` ``[..., 2]``: ``[...]``."""
        inside = (next_obs - self.goal).norm(dim=-1) <= self.goal_radius
        return inside.to(next_obs.dtype)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        return TensorDict({"observation": self.start.clone()}, batch_size=[], device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict["observation"]
        action = tensordict["action"].clamp(-1.0, 1.0)
        nxt = torch.minimum(torch.maximum(obs + self.step_size * action, self._low), self._high)
        return TensorDict(
            {
                "observation": nxt,
                "reward": self.reward(nxt).reshape(1),
                "done": torch.zeros(1, dtype=torch.bool, device=self.device),
                "terminated": torch.zeros(1, dtype=torch.bool, device=self.device),
            },
            batch_size=[],
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        # Deterministic dynamics and start: nothing to seed.
        pass
