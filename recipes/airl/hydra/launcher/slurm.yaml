# @package hydra.launcher
# SLURM sweeps through submitit (pip install -e '.[slurm]'), one job per run, one CPU each:
#   python recipes/<method>/train.py -m hydra/launcher=slurm seed=0,1,2 env.kwargs.reward_type=dense,sparse
# Set the partition (and account, if your cluster needs one) for your cluster.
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
