"""What the AIRL and SAC recipes share, so that they compare fairly, one module per concern.

- :mod:`~recipes.common.envs`: the env both build (:func:`make_env`), its observation statistics
  and the task's mirror symmetry on it.
- :mod:`~recipes.common.checks`: config checks, named before anything is built.
- :mod:`~recipes.common.run`: the run folder (its lock), checkpoints, resume, commits, the end.
- :mod:`~recipes.common.log`: one row per episode (CSV, and a TorchRL logger), the progress bar.
- :mod:`~recipes.common.evaluation`: episode outcomes, evaluation episodes and their videos.
- :mod:`~recipes.common.plots`: the learning curve, as a figure and as a table.
- :mod:`~recipes.common.seeding`: global seeds, RNG states, the per-episode seeds.
- :mod:`~recipes.common.timing`: the run's wall clock across resumes.
"""
