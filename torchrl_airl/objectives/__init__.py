"""TorchRL LossModules of the learned parts (the fit loops are :mod:`torchrl_airl.trainers`).

- :class:`WorldModelLoss`: the ensemble's Gaussian NLL and the reward model's MSE.
- :class:`TerminalValueLoss`: expectile TD of the terminal value.
- :class:`PolicyPriorLoss`: weighted behaviour cloning of the policy prior.
"""

from torchrl_airl.objectives.policy import PolicyPriorLoss
from torchrl_airl.objectives.value import VALUE_EXPECTILE, VALUE_TARGET_TAU, TerminalValueLoss
from torchrl_airl.objectives.world_model import WorldModelLoss, read_checked

__all__ = [
    "VALUE_EXPECTILE",
    "VALUE_TARGET_TAU",
    "PolicyPriorLoss",
    "TerminalValueLoss",
    "WorldModelLoss",
    "read_checked",
]
