"""TorchRL envs of the library: :class:`EnsembleModelEnv`, a model-based env over a world model,
and :class:`StateLayout`, the named parts of an env's observation.

The simulated tasks are a separate package, ``tactile_airl_envs`` (the repository's ``envs/``),
which the library never imports.
"""

from torchrl_airl.envs.layout import StateLayout
from torchrl_airl.envs.model_based import EnsembleModelEnv, StartStates

__all__ = ["EnsembleModelEnv", "StartStates", "StateLayout"]
