# Tactile-AIRL: an ensemble world model fitted between episodes, and a CEM planner that maximises
# -FEEF = reward_scale * extrinsic value + expl_scale * information gain (docs/method.md).
# Defaults start from the authors' published TactilePushBall settings (action repeat 2, horizon
# 20, 500 candidates, 10 iterations, top 20, expl_scale 0.01, models reset each episode); the
# values changed to fit this 2-core CPU say so.
seed: 0
tag: ""

env:
  name: PushBall              # PushBall, PushBox or ScrewNut
  id: TactileAIRL/${env.name}-v0
  kwargs:
    reward_type: dense
  action_repeat: 2            # authors
  tactile_features: [mu_x, mu_y, sigma]   # the paper's simulated tasks use mu and Sigma
  # Appended to the observation: object minus tool, plane x and y (state indices of the push
  # tasks). Contact, and so the object's motion, depends on them.
  relative_position: [[6, 0], [7, 1]]

collector:
  episodes: 100
  seed_episodes: 5            # uniform random episodes before planning starts
  device: cpu

world_model:
  ensemble_size: 5
  hidden_size: 200
  num_hidden_layers: 3
  activation: relu
  input_dims: null            # observation features the dynamics members read (null: all)
  reward_hidden_size: 200
  reward_hidden_layers: 2
  # The push tasks reward where the object is (its plane x, y): the reward model reads only those,
  # so that it cannot credit the tool for moving alongside the object in the few episodes it has.
  reward_input_dims: [6, 7]
  reset_each_episode: true    # authors: models re-initialised and refitted every episode
  restore_best: true          # end each fit on the best held-out snapshot
  nll_beta: 0.0               # beta-NLL weight (0: the plain Gaussian NLL)
  lr: 1.0e-3
  batch_size: 256
  max_epochs: 100
  max_steps: 600              # cap on gradient steps per fit (CPU budget)
  holdout_fraction: 0.1
  patience: 5

planner:
  # Authors: horizon 20, 500 candidates, 10 iterations, top 20: about 2 s per decision here (80 s
  # per episode). These take about 0.2 s (bf16 on this CPU) and improved on smaller settings in
  # short runs (docs/results.md).
  horizon: 15
  candidates: 300
  iterations: 5
  top_k: 30
  momentum: 0.1
  min_std: 0.05
  reward_scale: 1.0
  expl_scale: 0.01            # authors; 0 is the "no information gain" ablation
  estimator: gaussian
  # Information gain on the object, the touch and their relation (observation indices 6-14):
  # over the whole state it sent the tool to the workspace's corners, away from the ball.
  info_gain_dims: [6, 7, 8, 9, 10, 11, 12, 13, 14]

replay_buffer:
  size: 100000                # transitions; 100 episodes are 4k

eval:
  every: 0                    # episodes between evaluation episodes (0: never)
  episodes: 1
  video: true

checkpoint:
  every: 5

logger:
  run_dir: runs/airl/${env.name}-${env.kwargs.reward_type}${tag}/seed${seed}
  backend: ""                 # "", "wandb", "tensorboard" or "csv" (TorchRL loggers)
  project: torchrl-airl
  wandb_mode: offline
  plot: true                  # learning-curve PNG in the run folder at the end

resume: false
threads: 1                    # measured: 1 torch thread beats 2 at these sizes

hydra:
  run:
    dir: ${logger.run_dir}/hydra
  sweep:
    dir: runs/multirun/airl
    subdir: ${hydra.job.num}
