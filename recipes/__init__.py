"""Training recipes of Tactile-AIRL, run from the repository root as modules.

    python -m recipes.airl.train      # Tactile-AIRL (recipes/airl/)
    python -m recipes.sac.train       # TorchRL's SAC, the baseline (recipes/sac/)
    python -m recipes.compare         # the paper's comparison of both

:mod:`recipes.common` holds what both recipes share, so that they compare fairly.
"""
