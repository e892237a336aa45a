"""The terminal value's TorchRL LossModule: expectile TD on real transitions.

The fit loop is :func:`torchrl_airl.trainers.fit_terminal_value`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, TensorDictParams
from torchrl.objectives import LossModule

from torchrl_airl.modules import NORMALIZER_MIN_STD, StackedMLP, TerminalValue
from torchrl_airl.objectives.world_model import read_checked

__all__ = ["VALUE_EXPECTILE", "VALUE_TARGET_TAU", "TerminalValueLoss"]

# IQL's expectile for its value loss on locomotion (Kostrikov et al. 2022: 0.7; 0.9 on AntMaze).
VALUE_EXPECTILE = 0.8
# Polyak rate of the value's target network per gradient step (TD-MPC2's 0.01).
VALUE_TARGET_TAU = 0.01


class TerminalValueLoss(LossModule):
    """Expectile TD loss of a :class:`~torchrl_airl.modules.TerminalValue` on real transitions.

    ``y = r + gamma * (1 - terminated) * V_target(o_t+1)`` with a Polyak-averaged target copy of
    the network's weights (TorchRL's target parameters, ``target_value_net_params``, updated by a
    :class:`~torchrl.objectives.SoftUpdate` of the loss), and ``|tau - 1(y < V)| * (y - V)^2``
    averaged over the batch. Time-limit truncations bootstrap, as they are not the task's end.
    Where the value is ``bounded``, ``V_target`` is clipped to the rewards' discounted range and
    the online ``V`` is not, so a value that left the range is fitted back into it.

    Args:
        value: the :class:`~torchrl_airl.modules.TerminalValue`.
        expectile: ``tau`` in ``[0.5, 1)``; 0.5 is plain TD(0) of the behaviour policy.

    Returns (``forward``), a TensorDict with ``loss_value`` and the detached diagnostics
    ``value_mean`` and ``td_error`` (mean absolute).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_airl.modules import TerminalValue
        >>> loss = TerminalValueLoss(TerminalValue(3, hidden_size=16))
        >>> updater = SoftUpdate(loss, tau=0.01)
        >>> batch = TensorDict({"observation": torch.randn(32, 3), "next": {
        ...     "observation": torch.randn(32, 3), "reward": torch.randn(32, 1),
        ...     "terminated": torch.zeros(32, 1, dtype=torch.bool)}}, batch_size=[32])
        >>> out = loss(batch)
        >>> out["loss_value"].backward()
        >>> updater.step()  # target <- 0.99 target + 0.01 online
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with ``set_keys``.

        Attributes:
            observation (NestedKey): ``o_t``. Defaults to ``"observation"``.
            next_observation (NestedKey): ``o_t+1``. Defaults to ``("next", "observation")``.
            reward (NestedKey): ``r_t+1``. Defaults to ``("next", "reward")``.
            terminated (NestedKey): the task ended at ``t+1`` (no bootstrap); read when
                present. Defaults to ``("next", "terminated")``.
        """

        observation: NestedKey = "observation"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")
        terminated: NestedKey = ("next", "terminated")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    # Set by convert_to_functional (TorchRL's LossModule warns about undeclared ones).
    value_net: StackedMLP
    value_net_params: TensorDictParams
    target_value_net_params: TensorDictParams

    def __init__(self, value: TerminalValue, *, expectile: float = VALUE_EXPECTILE) -> None:
        super().__init__()
        if not 0.5 <= expectile < 1.0:
            raise ValueError(f"expectile must be in [0.5, 1), got {expectile}")
        self.value = value
        self.expectile = float(expectile)
        # Target parameters for the network only: the normalisers are the data's, shared.
        self.convert_to_functional(value.net, "value_net", create_target_params=True)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """Re-initialise the value's network (from ``generator`` where given) and set its
        target copy to it: a fit from scratch. The normalisers are the data's and stay."""
        self.value.reset_parameters(generator)
        self.target_value_net_params.data.copy_(self.value_net_params.data)

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.observation, keys.next_observation, keys.reward, keys.terminated]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_value", "value_mean", "td_error"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        names = ("observation", "next_observation", "reward")
        parts = read_checked(
            "TerminalValueLoss", tensordict, {name: getattr(keys, name) for name in names}
        )
        obs, next_obs = parts["observation"], parts["next_observation"]
        reward = parts["reward"].reshape(obs.shape[:-1])
        terminated = tensordict.get(keys.terminated, None)
        alive = (
            torch.ones_like(reward)
            if terminated is None
            else (~terminated.reshape(reward.shape).bool()).to(reward)
        )
        # The online value unclipped (a value out of range is pulled back in); the target
        # through forward, so within the rewards' range when the value is bounded.
        value = self.value.unbounded(obs)
        with torch.no_grad(), self.target_value_net_params.to_module(self.value.net):
            target = reward + self.value.discount * alive * self.value(next_obs)
        error = target - value
        weight = torch.where(error < 0, 1.0 - self.expectile, self.expectile)
        # In the network's own units (V's scale, floored): the optimiser sees O(1) errors
        # whatever the reward's magnitude.
        scale = self.value.scale()[1].clamp_min(NORMALIZER_MIN_STD)
        return TensorDict(
            {
                "loss_value": (weight * (error / scale) ** 2).mean(),
                "value_mean": value.detach().mean(),
                "td_error": error.detach().abs().mean(),
            },
            batch_size=[],
        )
