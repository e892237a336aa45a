"""The policy prior's TorchRL LossModule: weighted behaviour cloning on real transitions.

The fit loop is :func:`torchrl_airl.trainers.fit_policy_prior`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from torchrl_airl.modules.policy import PolicyPrior
from torchrl_airl.objectives.world_model import read_checked

__all__ = ["PolicyPriorLoss"]


class PolicyPriorLoss(LossModule):
    """Gaussian NLL of the buffer's actions under a :class:`~torchrl_airl.modules.PolicyPrior`.

    ``L = -mean_i log pi(a_i | o_i)``, in units of half the action range (a constant offset
    left out), over the minibatch the trainer chose: which transitions to clone (the recipe's
    best planned episodes) is the fit loop's decision, not the loss's.

    Args:
        policy: the :class:`~torchrl_airl.modules.PolicyPrior`.

    Returns (``forward``), a TensorDict with ``loss_policy`` and the detached diagnostic
    ``action_error``, the mean absolute error of ``pi``'s mean in units of half the range.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_airl.modules import PolicyPrior
        >>> loss = PolicyPriorLoss(PolicyPrior(3, -torch.ones(2), torch.ones(2), hidden_size=16))
        >>> batch = TensorDict({"observation": torch.randn(32, 3),
        ...                     "action": torch.rand(32, 2) * 2 - 1}, batch_size=[32])
        >>> out = loss(batch)
        >>> out["loss_policy"].backward()
        >>> sorted(out.keys())
        ['action_error', 'loss_policy']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with ``set_keys``.

        Attributes:
            observation (NestedKey): ``o_t``. Defaults to ``"observation"``.
            action (NestedKey): ``a_t``. Defaults to ``"action"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, policy: PolicyPrior) -> None:
        super().__init__()
        if not isinstance(policy, PolicyPrior):
            raise ValueError(f"policy must be a PolicyPrior, got {type(policy).__name__}")
        self.policy = policy

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        return [self.tensor_keys.observation, self.tensor_keys.action]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_policy", "action_error"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        parts = read_checked(
            "PolicyPriorLoss", tensordict, {"observation": keys.observation, "action": keys.action}
        )
        obs, action = parts["observation"], parts["action"]
        if action.shape[:-1] != obs.shape[:-1] or action.shape[-1] != self.policy.action_dim:
            raise ValueError(
                f"PolicyPriorLoss: action must be [..., {self.policy.action_dim}] beside "
                f"observation {tuple(obs.shape)}, got {tuple(action.shape)}"
            )
        mean, std = self.policy(obs)
        half = self.policy.half_range
        z = (action - mean) / std
        log_std = (std / half).log()
        nll = 0.5 * z.square() + log_std + 0.5 * math.log(2 * math.pi)
        return TensorDict(
            {
                "loss_policy": nll.sum(-1).mean(),
                "action_error": ((action - mean).abs() / half).mean().detach(),
            },
            batch_size=[],
        )
