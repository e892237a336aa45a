# `make demo`: a short Tactile-AIRL run on PushBall with dense reward that finishes in under
# 15 minutes on 2 CPU cores, then prints and plots its learning curve.
defaults:
  - config
  - _self_

# A second `make demo` continues (or, when finished, reprints) the first one's run instead of
# being refused for the folder it left.
resume: true

collector:
  episodes: 60

logger:
  run_dir: runs/demo/airl-${env.name}-${env.kwargs.reward_type}

eval:
  every: 60                   # one evaluation episode at the end, saved as a video
