# @package hydra.launcher
# SLURM sweeps through submitit (pip install -e '.[slurm]'), one job per run, one CPU each, from
# the repository's root (the jobs start in the folder they were submitted from):
#   python -m recipes.sac.train --multirun hydra/launcher=slurm hydra.launcher.partition=cpu \
#       seed=0,1,2 env.kwargs.reward_type=dense,sparse
# or for the comparison's grid: python -m recipes.compare --run --launcher slurm ...
# (docs/recipes.md, "Sweeps"). Set the partition (and account, if your cluster needs one).
defaults:
  - submitit_slurm

partition: null
timeout_min: 240
cpus_per_task: 1
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 64
setup:
  - export OMP_NUM_THREADS=1
