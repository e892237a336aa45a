# Tactile-AIRL: an ensemble world model fitted between episodes, and a CEM planner that maximises
# -FEEF = reward_scale * extrinsic value + expl_scale * information gain (docs/method.md).
# Defaults start from the authors' published TactilePushBall settings (action repeat 2, horizon
# 20, 500 candidates, 10 iterations, top 20, expl_scale 0.01, models reset each episode); each
# value changed from them says why (docs/method.md, "Recommended settings").
# Run from the repository root: python -m recipes.airl.train [key=value ...]
seed: 0
tag: ""

# What the recipe reads of each task's observation is written by the parts and groups every
# task declares (torchrl_airl.envs.StateLayout: the env's `state_parts` and `part_groups`, then
# `touch` with each tactile feature by name, then `object_minus_tool`), so that one config
# serves every task: `reward` is what the task's reward reads (the push tasks: the object's
# position; ScrewNut: everything), `relative` the object and tool whose offset is appended
# (ScrewNut: none). Indices are accepted as well.

env:
  name: PushBall              # PushBall, PushBox or ScrewNut
  id: TactileAIRL/${env.name}-v0
  # Every task's constructor keywords with their defaults (envs/push.py, envs/screw.py): the task
  # of env.name gets its own; another task's keyword must keep its default (it is refused else).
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
  # Authors: 2. 4 halves the decisions (and the planning cost) per episode, and a horizon of 10
  # decisions then sees 40 of the 80 steps (docs/method.md, "Recommended settings").
  action_repeat: 4
  # `task`: the features the task declares, the paper's (push tasks: mu and Sigma; screwing:
  # the flow entropies too); or a list of names (torchrl_airl.tactile.FEATURES).
  tactile_features: task
  # Touch at the decision instant (last) or the deepest indentation over the repeated steps
  # (max): a struck ball leaves the pad within a step or two, so "last" misses most contact.
  tactile_pool: last
  # Depth sum at or below which the touch is no contact (mu the centre, sigma 0): 0 for the
  # simulated gel; a real sensor's depth proxy needs more (docs/hardware.md).
  tactile_min_sigma: 0.0
  # Appended to the observation as `object_minus_tool`: the difference of two parts of one
  # width (or index pairs [[a, b], ...]). Contact, and so the object's motion, depends on it.
  relative_position: [relative]

collector:
  episodes: 100
  seed_episodes: 5            # random episodes before planning starts

world_model:
  ensemble_size: 5
  hidden_size: 200
  num_hidden_layers: 3
  activation: relu
  input_dims: null            # observation parts the dynamics members read (null: all)
  # Imagined rollouts set the object-minus-tool features (env.relative_position) from the
  # predicted positions after each step instead of propagating their own change and noise,
  # which drifted ~1 cm per step from the positions they stand for (modules.DerivedFeatures).
  derive_relative_position: true
  reward_hidden_size: 200
  reward_hidden_layers: 2
  # The push tasks reward where the object is (its plane x, y): the reward model reads only those,
  # so that it cannot credit the tool for moving alongside the object in the few episodes it has.
  reward_input_dims: [reward]
  # What the reward network reads of (o_t, a_t, o_t+1). [next_obs] fits a cleaner region bonus
  # but did not plan better with a fixed dynamics model (docs/method.md, "Recommended
  # settings").
  reward_inputs: [obs, action, next_obs]
  # Authors: re-initialised and refitted every episode, each fit ending on its best held-out
  # snapshot. That snapshot is an early, underfitted one on PushBall (it predicted about half of
  # the ball's motion on contact; docs/method.md, "Recommended settings"): the models keep
  # training across episodes instead, a fixed number of steps per episode, and keep their last
  # weights.
  reset_each_episode: false
  # Learn where episodes end (modules.TerminationModel: the reward model's inputs and size, on
  # the buffer's terminated flags) and weight each imagined step by the probability that the
  # episode still runs. Off, imagination goes on past an end: on ScrewNut the reward model
  # credited every imagined step after a seat (recipes.airl.diagnose --past-termination).
  termination: false
  # >0: every that many fits, re-initialise and train refit_steps from scratch (the fits between
  # continue). Off: on a run's own data it changed the next episode's open-loop error of the
  # ball by 4 % (recipes/airl/prequential.py, docs/method.md, "Recommended settings").
  refit_every: 0
  refit_steps: 3000
  restore_best: false
  # Transitions that moved the object (its plane x, y, more than threshold metres in a
  # decision) drawn as this fraction of each minibatch while they are rarer (0: uniform
  # minibatches).
  oversample_moved:
    dims: [object_position]
    threshold: 0.01
    fraction: 0.0
  # The task's mirror symmetry (torchrl_airl.symmetry), where the env declares one (the push
  # tasks, about their centre line y = 0): each training window is reflected with this
  # probability (0: off), so that a push seen on one side is learnt for the other too. It
  # nearly doubled the success of starts far to the side (docs/method.md, "Recommended settings").
  reflect:
    probability: 0.5
  nll_beta: 0.5               # beta-NLL: fit the rare contact transitions instead of calling them noise
  # Train on 4-step windows of the model's own predictions: one-step fits imagined a push that
  # falls behind the real ball until the tool passes through it (docs/method.md, "Recommended
  # settings").
  rollout_steps: 4
  lr: 1.0e-3
  # Windows per gradient step. 64, from the first planned episode on: a fit then costs the
  # same at episode 75 as at 5 (benchmarks/episode_cost.py: 0.97 times; with 256 the batch
  # grows with the data until episode ~15, and the fit cost 1.8 times more by episode 75).
  batch_size: 64
  max_epochs: 1000
  max_steps: 150              # gradient steps per episode (their time: time/fit_s)
  holdout_fraction: 0.1       # held out for the logged validation NLL
  patience: 1000              # no early stop: max_steps ends each fit
  # Fit in a thread while the planner acts on a copy of the previous fit (one fit behind): the
  # fit and the planning then use a core each.
  fit_while_acting: false

planner:
  # Authors: horizon 20, 500 candidates, 10 iterations, top 20: about 7 times the model
  # evaluations of these per decision (candidates x horizon x CEM steps), 13 times per episode
  # with their action repeat of 2. benchmarks/planner.py measures either (these: --planning-
  # horizon 10 --num-candidates 300 --optim-steps 5 --top-k 30); these improved on smaller
  # settings in short runs (docs/method.md, "Recommended settings").
  planning_horizon: 10        # decisions: 40 env steps with action repeat 4
  num_candidates: 300         # action sequences scored per CEM step
  optim_steps: 5              # CEM steps per decision
  top_k: 30                   # elites that refit the sampling distribution
  momentum: 0.1               # weight of the previous distribution in each refit
  min_std: 0.05               # floor of the sampling std, a fraction of the action range
  # Candidates' deviations coloured along the horizon (iCEM's red noise): they hold a push for
  # several decisions, which i.i.d. steps of std 0.5 rarely do (0: plain CEM; docs/method.md,
  # "Recommended settings").
  noise_beta: 2.0
  reward_scale: 1.0
  # Authors: 0.01, with an unbounded estimator that gave ~50-170 nats over a horizon. The
  # bounded default gives at most log E = 1.6 per decision, 0.1-1.3 over a horizon on PushBall:
  # at 1 its weight against the extrinsic value is what 0.01 was. 0 is the "no information
  # gain" ablation.
  expl_scale: 1.0
  # The information gain's estimator (torchrl_airl.feef.ESTIMATORS): the Bhattacharyya bound
  # of the members' mutual information, in [0, log E] nats per step, measured through an
  # observation noise of `resolution` typical one-decision changes of each feature
  # (docs/method.md, "The information-gain estimator").
  estimator: bhattacharyya
  resolution: 3.0
  # Score candidates on the members' mean rollouts (the authors' choice): with sampled noise
  # the best of 300 noisy scores is lucky noise, and the executed plan no better than the mean.
  sample: false
  # Parts the information gain is measured on (null: every feature). Every feature, with the
  # bounded estimator: on PushBall (dense) it reached 80 % at 40 and 50 episodes in two seeds of
  # three (docs/results.md, airl), later than the former Gaussian gain on the push tasks' own
  # choice, [object, touch, object_minus_tool] (36, 22, 47: airl-gaussian); with the Gaussian
  # over the whole state it had sent the tool to the workspace's corners.
  info_gain_dims: null
  # With world_model.termination: the information gain of the imagined steps after an end
  # dropped, as their reward is (drop), or kept at the rate of the steps before it (rate:
  # the next episode goes on learning). Dropped, a plan that ends the episode forgoes the gain
  # of the steps it skips, and where the gain outweighs the reward (ScrewNut sparse seed 0 of
  # airl-shear-vreset-ends) the plans shun the seat (torchrl_airl.feef.FEEF).
  info_gain_after_end: drop
  # End the imagined steps at the episode's last decision (the env's time limit; the decisions
  # taken are the tensordict's step_count): past it no reward, terminal value or information
  # gain counts, as none does in the real episode (FEEFPlanner(time_limit=)). Off: a plan in
  # an episode's second half scores what it would reach after the episode has ended.
  time_limit: false
  # Matmul dtype of the candidates' scoring: auto is bf16 where bf16 matmul is fast (AMX, bf16
  # GPUs), else fp32 (docs/method.md, "Planning precision").
  precision: auto

# Terminal value V(o) at the horizon's end (torchrl_airl.modules.TerminalValue), fitted by
# expectile TD on the buffer after each world-model fit: extrinsic = imagined rewards + the
# members' lower bound of V(o_H). On with the policy prior below: on PushBall, three seeds each,
# the pair held 0.70, 0.65, 0.70 of the last 20 dense episodes against 0.70, 0.55, 0.25 without
# (the same starts), reached 60 % sooner in every seed of both reward types, and cost no more per
# episode (docs/method.md, "Today's defaults, and what holds them back"). Off: the method
# airl-noprior-novalue.
value:
  enabled: true
  input_dims: [reward, object_minus_tool]  # push tasks: object x, y and object minus tool
  # dims: V reads input_dims. goal_frame: the object's distance to the task's goal and the
  # tool's offset from the object along and across the direction to the goal
  # (torchrl_airl.modules.GoalFrame; tasks with a goal_position and a relative object and tool),
  # so that the tool behind the object is one place from every start, not one offset per start.
  features: dims
  hidden_size: 200
  num_hidden_layers: 2
  discount: 0.9               # per decision: ~10 decisions, one horizon, beyond it
  # 0.5: the value of the data's own behaviour (its mean), not an optimistic upper expectile
  # that the members' spread would then have to undo.
  expectile: 0.5
  # The planner adds the members' mean of V at their last imagined states less this many of
  # their std (FEEF(value_pessimism=)): an end state the members disagree on is where the
  # model errs, and a search would pick it for that.
  pessimism: 1.0
  # What that bound is over: `value`, V at the members' last imagined states; `return`, each
  # member's whole imagined return (its rewards over the horizon plus its V), so that a seat or
  # a push only some members imagine is credited less too (FEEF(pessimism_over=)). Applied with
  # value.enabled false as well (the rewards alone).
  pessimism_over: value
  # V clipped to the discounted range of the rewards seen (TerminalValue(bounded=)): fitted by
  # TD it drifted out of it and the planner chased its extrapolations (ScrewNut dense seed 2:
  # V of 300-500 at the plans' end states where no return exceeds 10).
  bounded: true
  lr: 1.0e-3
  steps: 200                  # gradient steps per episode
  # Refit V from scratch after every episode (`steps` steps) instead of continuing from its
  # last weights. Fitted on for many steps, V learns where the successes put the tool, and
  # rates a tool sent away from an object outside the goal above one placed to push it
  # (`python -m recipes.airl.diagnose RUN --value-members 3 --value-steps S`: the gap grows
  # with S; docs/method.md). On: the method airl-vreset (with steps 500).
  reset_each_episode: false
  batch_size: 256
  tau: 0.01                   # target network's Polyak rate per step

# Policy prior (torchrl_airl.modules.PolicyPrior): a Gaussian policy cloned, after each fit,
# from the actions of every successful episode so far; num_samples of its sequences, rolled out
# closed-loop in the model, join each CEM step's candidates (TD-MPC2 mixes 24 into 512). Until
# the first success it is not fitted, and its proposals are near-random candidates. On with the
# terminal value above, for the same measurements.
prior:
  enabled: true
  num_samples: 24             # of planner.num_candidates
  hidden_size: 200
  num_hidden_layers: 2
  lr: 1.0e-3
  steps: 200                  # gradient steps per episode
  batch_size: 256

replay_buffer:
  size: 100000                # transitions; 100 episodes are 4k

eval:
  # Episodes between evaluation episodes (0: never). The default evaluates once, at the end of
  # the run, with a video: one planned episode more than the run's.
  every: ${collector.episodes}
  episodes: 1
  video: true                 # the first evaluation episode to videos/eval_<episode>.mp4

checkpoint:
  every: 5

logger:
  run_dir: runs/airl/${env.name}-${env.kwargs.reward_type}${tag}/seed${seed}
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
    dir: runs/multirun/airl
    subdir: ${hydra.job.num}
