"""Tactile Active Inference Reinforcement Learning (Tactile-AIRL) as TorchRL components.

Packages and modules, one concept each (``docs/architecture.md`` draws the data path):

- :mod:`torchrl_airl.tactile`: tactile features from depth and RGB tactile images and videos.
- :mod:`torchrl_airl.transforms`: TorchRL transforms, such as
  :class:`~torchrl_airl.transforms.TactileFeatures`.
- :mod:`torchrl_airl.wrappers`: the same features as a Gymnasium observation wrapper.
- :mod:`torchrl_airl.modules`: the ensemble, the reward model, the world model and its rollout,
  the packed planning backend, the terminal value.
- :mod:`torchrl_airl.feef`: information gain, extrinsic value and the FEEF of a rollout.
- :mod:`torchrl_airl.planners`: the CEM optimiser and :class:`~torchrl_airl.planners.FEEFPlanner`.
- :mod:`torchrl_airl.objectives`: the TorchRL ``LossModule`` s.
- :mod:`torchrl_airl.trainers`: the fit loops.
- :mod:`torchrl_airl.envs`: :class:`~torchrl_airl.envs.EnsembleModelEnv`, a model-based env.
- :mod:`torchrl_airl.symmetry`: :class:`~torchrl_airl.symmetry.Reflection`, data augmentation.
- :mod:`torchrl_airl.hardware`: a GelSight Mini and a robot for the real screwing task.
- :mod:`torchrl_airl.checks`: the input checks the components share.
"""

__version__ = "0.1.0"
