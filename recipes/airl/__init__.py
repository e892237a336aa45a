"""The Tactile-AIRL recipe: ``train`` (the loop), ``builders`` (its ``make_*``), ``config.yaml``,
and the diagnosis scripts ``diagnose``, ``prequential`` and ``starts`` that read its run folders."""
