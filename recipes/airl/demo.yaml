# `make demo`: a short Tactile-AIRL run on PushBall with dense reward (its time on a fresh clone
# is in the README's quick start), then its learning curve printed and plotted, and one
# evaluation episode at the end saved as a video (the recipe's default eval.every).
#   python -m recipes.airl.train --config-name demo
defaults:
  - config
  - _self_

# A second `make demo` continues (or, when finished, reprints) the first one's run instead of
# being refused for the folder it left.
resume: true

# 35 episodes: the first successes come at about 20-30 on PushBall dense (docs/results.md), and
# the whole demo stays within a quarter of an hour on two cores, the venv's install included.
collector:
  episodes: 35

logger:
  run_dir: runs/demo/airl-${env.name}-${env.kwargs.reward_type}
