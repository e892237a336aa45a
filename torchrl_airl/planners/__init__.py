"""Planning: the CEM optimiser, its coloured sampling noise, and the FEEF planner policy.

- :mod:`~torchrl_airl.planners.cem`: :class:`CEMOptimizer`, which sees only
  ``objective(actions) -> values``.
- :mod:`~torchrl_airl.planners.noise`: :func:`colored_noise` along the horizon (iCEM).
- :mod:`~torchrl_airl.planners.feef_planner`: :class:`FEEFPlanner`, which binds a world model, the
  FEEF and the optimiser into a TorchRL policy.
"""

from torchrl_airl.planners.cem import CEMOptimizer, CEMResult
from torchrl_airl.planners.feef_planner import FEEF_KEYS, FEEFPlanner
from torchrl_airl.planners.noise import colored_noise

__all__ = ["FEEF_KEYS", "CEMOptimizer", "CEMResult", "FEEFPlanner", "colored_noise"]
