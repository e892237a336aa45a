# SAC baseline: TorchRL's SACLoss on the same env as the AIRL recipe (recipes/common/envs.py).
# Run from the repository root: python -m recipes.sac.train [key=value ...]
# Network and optimiser defaults follow TorchRL's sota-implementations/sac/config.yaml.
seed: 0
tag: ""

env:
  name: PushBall              # PushBall, PushBox or ScrewNut
  id: TactileAIRL/${env.name}-v0
  # Every task's constructor keywords, as the AIRL recipe's (recipes/airl/config.yaml).
  kwargs:
    reward_type: dense        # dense or sparse (every task)
    image_size: 64            # tactile image side in pixels, or [height, width] (every task)
    tactile_backend: pybullet # pybullet or tacto (push tasks; ScrewNut: pybullet only)
    goal_reward: 1.0          # bonus in the goal region / for the seating (every task)
    slope_deg: 10.0           # push tasks: the slope's incline, degrees in [2, 20]
    object_mass: 0.1          # push tasks: kg
    distance_weight: 1.0      # push tasks: weight of the dense reward's distance term
    pitch_range_mm: [1.5, 2.0]  # ScrewNut: the thread pitch, drawn per episode in this range
    shear_weight: 1.0         # ScrewNut: weight of the dense reward's shear penalty
  # The authors' TactilePushBall setting; the AIRL recipe repeats 4 to halve its planning cost,
  # which SAC does not have. Episodes are the same 80 steps either way.
  action_repeat: 2
  tactile_features: task      # the task's own, as the AIRL recipe's
  # Touch at the decision instant (last) or the deepest indentation over the repeated steps
  # (max): a struck ball leaves the pad within a step or two, so "last" misses most contact.
  tactile_pool: last
  # Depth sum at or below which the touch is no contact (mu the centre, sigma 0): 0 for the
  # simulated gel; a real sensor's depth proxy needs more (docs/hardware.md).
  tactile_min_sigma: 0.0
  relative_position: [relative]  # as the AIRL recipe's

collector:
  episodes: 1000              # the paper runs SAC for ~1000 episodes (dense) and more (sparse)
  init_random_episodes: 10    # uniform random actions before the policy takes over

replay_buffer:
  size: 100000                # transitions; 1000 SAC episodes are 40k
  batch_size: 256

optim:
  utd_ratio: 1.0              # gradient steps per collected frame
  gamma: 0.99
  lr: 3.0e-4
  weight_decay: 0.0
  target_update_polyak: 0.995
  alpha_init: 1.0
  adam_eps: 1.0e-8

network:
  hidden_sizes: [256, 256]
  activation: relu
  default_policy_scale: 1.0
  scale_lb: 0.1

eval:
  every: 50                   # episodes between evaluation episodes (0: never)
  episodes: 1
  video: true

checkpoint:
  every: 25                   # episodes between checkpoints

logger:
  run_dir: runs/sac/${env.name}-${env.kwargs.reward_type}${tag}/seed${seed}
  backend: ""                 # "", "wandb", "tensorboard" or "csv" (TorchRL loggers)
  project: torchrl-airl
  wandb_mode: offline
  plot: true                  # learning-curve PNG in the run folder at the end

resume: false
threads: 1                    # torch threads; run seeds side by side rather than one on two

hydra:
  run:
    dir: ${logger.run_dir}/hydra
  sweep:
    dir: runs/multirun/sac
    subdir: ${hydra.job.num}
