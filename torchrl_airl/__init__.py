"""Tactile Active Inference Reinforcement Learning (Tactile-AIRL) as TorchRL components.

Modules, one concept each:

- :mod:`torchrl_airl.tactile`: tactile features from depth and RGB tactile images.
- :mod:`torchrl_airl.transforms`: :class:`TactileFeatures`, a TorchRL transform.
- :mod:`torchrl_airl.wrappers`: the same features as a Gymnasium observation wrapper.
- :mod:`torchrl_airl.world_model`: the probabilistic ensemble and its model-based env.
- :mod:`torchrl_airl.value`: :class:`TerminalValue`, the extrinsic value beyond the horizon.
- :mod:`torchrl_airl.symmetry`: :class:`Reflection`, a task's mirror symmetry as data
  augmentation for the world model.
- :mod:`torchrl_airl.objectives`: :class:`WorldModelLoss` and :class:`TerminalValueLoss`,
  TorchRL ``LossModule`` s.
- :mod:`torchrl_airl.feef`: information gain, extrinsic value and the FEEF.
- :mod:`torchrl_airl.planners`: :class:`FEEFPlanner`, a CEM planner policy.
"""

__version__ = "0.1.0"
