"""The SAC recipe: ``train`` (the loop), ``builders`` (its ``make_*``), ``config.yaml``."""
