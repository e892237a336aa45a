"""The learned parts of Tactile-AIRL: dynamics ensemble, reward model, terminal value.

- :mod:`~torchrl_airl.modules.layers`: :class:`StackedMLP`, ``E`` networks as stacked weights.
- :mod:`~torchrl_airl.modules.normalizers`: :class:`RunningNormalizer`.
- :mod:`~torchrl_airl.modules.rollout`: :class:`Rollout`, the one contract of imagination.
- :mod:`~torchrl_airl.modules.ensemble`: :class:`ProbabilisticEnsemble`, :class:`DerivedFeatures`.
- :mod:`~torchrl_airl.modules.reward`: :class:`RewardModel`, :class:`TerminationModel`.
- :mod:`~torchrl_airl.modules.world_model`: :class:`WorldModel`, ensemble plus reward.
- :mod:`~torchrl_airl.modules.packed`: :class:`PackedWorldModel`, the planner's bf16/fp32 backend.
- :mod:`~torchrl_airl.modules.value`: :class:`TerminalValue`.
- :mod:`~torchrl_airl.modules.goal_frame`: :class:`GoalFrame`, the value's view from the goal.
- :mod:`~torchrl_airl.modules.policy`: :class:`PolicyPrior`, the planner's proposals.

None of these imports the FEEF (:mod:`torchrl_airl.feef`): a model imagines, the FEEF scores.
"""

from torchrl_airl.modules.ensemble import DerivedFeatures, ProbabilisticEnsemble
from torchrl_airl.modules.goal_frame import GoalFrame
from torchrl_airl.modules.layers import ACTIVATIONS, StackedMLP, get_activation
from torchrl_airl.modules.normalizers import NORMALIZER_MIN_STD, RunningNormalizer
from torchrl_airl.modules.packed import (
    PRECISION_DTYPES,
    PRECISIONS,
    PackedMLP,
    PackedWorldModel,
    fast_bf16_available,
    resolve_precision,
)
from torchrl_airl.modules.policy import PRIOR_LOG_STD_BOUNDS, PolicyPrior
from torchrl_airl.modules.reward import REWARD_INPUTS, RewardModel, TerminationModel
from torchrl_airl.modules.rollout import (
    OUT_OF_RANGE_STDS,
    Rollout,
    diverged_trajectories,
    states_in_range,
)
from torchrl_airl.modules.value import TerminalValue
from torchrl_airl.modules.world_model import RewardFn, WorldModel

__all__ = [
    "ACTIVATIONS",
    "NORMALIZER_MIN_STD",
    "OUT_OF_RANGE_STDS",
    "PRECISIONS",
    "PRECISION_DTYPES",
    "PRIOR_LOG_STD_BOUNDS",
    "REWARD_INPUTS",
    "DerivedFeatures",
    "GoalFrame",
    "PackedMLP",
    "PackedWorldModel",
    "PolicyPrior",
    "ProbabilisticEnsemble",
    "RewardFn",
    "RewardModel",
    "Rollout",
    "RunningNormalizer",
    "StackedMLP",
    "TerminalValue",
    "TerminationModel",
    "WorldModel",
    "diverged_trajectories",
    "states_in_range",
    "fast_bf16_available",
    "get_activation",
    "resolve_precision",
]
