"""``python -m torchrl_airl.tactile``: the feature command line (torchrl_airl.tactile.cli)."""

import sys

from torchrl_airl.tactile.cli import main

sys.exit(main())
