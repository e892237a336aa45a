r"""The paper's comparison: seeds x methods x tasks x reward types, run or collected, then reported.

    # run what is missing (resuming killed runs) on this machine, two runs at a time, then report
    python -m recipes.compare --run --launcher joblib --jobs 2 --tasks PushBall \
        --reward-types dense sparse --methods airl sac --seeds 0 1 2
    # the same grid on a SLURM cluster (pip install -e '.[slurm]'), one job per run
    python -m recipes.compare --run --launcher slurm --tasks PushBall \
        --reward-types dense sparse --methods airl sac --seeds 0 1 2 \
        --extra hydra.launcher.partition=cpu
    # only collect the finished runs under runs/ and report them in runs/report/
    python -m recipes.compare --tasks PushBall --reward-types dense sparse --methods airl sac
    # the same, rewriting the shipped docs/results.{md,json} and docs/img/results_*.png
    python -m recipes.compare --write-docs --tasks PushBall --methods airl sac

``--run`` starts one Hydra multirun per method and task through a Hydra launcher (``joblib``:
processes on this machine; ``slurm``: the submitit launcher, an array job per multirun), sweeping
the seeds and reward types whose runs are missing or unfinished (``seed=0,1,2
env.kwargs.reward_type=dense,sparse``); each run resumes its folder (``resume=true``), so a
killed sweep started again continues where it stopped and finished runs are not started again.
The SAC runs go in stages (:data:`SAC_STAGES`, then ``--episodes-sac``): a run that has held
80 % for :data:`SAC_HELD` episodes in a row ends at the stage where it had, the others resume
to the next (the goal's rule: SAC runs up to 1000 episodes, or until it has held 80 % for 50).
Run folders are ``<runs>/<recipe>/<Task>-<reward><tag>/seed<N>`` (``logger.run_dir``); the
launcher's own files and each multirun's output (``sweep.log``) are under
``<runs>/multirun/<method>/<Task>/``.

Success is the object in the goal region at the episode's end; curves are smoothed over a
sliding window of 10 episodes as in the paper; ``episodes_to_80`` is the number of episodes
until the 10-episode success rate first reaches 80 % (null where it never does). Entries of an
existing ``results.json`` in the output folder that this call does not find runs for (outside
its grid, or whose runs are on another machine) are kept as they were, with their curves where
it holds them; a method's seeds not found join its runs found where both are judged alike (all
today's code or all earlier), else the runs found replace them; ``--no-keep`` drops them.
Figures: per task and reward type, ``results_<task>_<reward>.png`` compares the learners
(``HEADLINE``: AIRL and SAC with their defaults), ``results_<task>_<reward>_all.png`` has every
method reported.

Each task's first table holds the rows of today's code (:func:`earlier_because`): every run of
the row started from a commit whose run code (:data:`RUN_CODE`) is HEAD's, with the settings
that today's command for it would give. The other rows follow in a table of their own, each
with what sets it apart.
"""

from __future__ import annotations

import argparse
import csv
import functools
import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser

from recipes.common.plots import sliding_mean
from recipes.common.run import (
    COMMITS_FILE,
    MACHINES_FILE,
    config_changes,
    git_commit,
    machine,
    noted_starts,
)

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"  # where --write-docs writes the report
README = ROOT / "README.md"  # its headline table, between these lines, from results.json
README_TABLE = (
    "<!-- the headline table: written by python -m recipes.compare --write-docs -->",
    "<!-- end of the headline table -->",
)
# What a run computes: the code of these paths at the commit it started from, and its settings.
# The report and the diagnosis scripts do not run in a run; the recipes' configs are compared
# as the settings each run saved (a default changed since leaves the runs that set it as before).
RUN_CODE = ("torchrl_airl", "envs", "recipes")
NOT_RUN_CODE = (
    "recipes/compare.py",
    "recipes/airl/diagnose.py",
    "recipes/airl/prequential.py",
    "recipes/airl/starts.py",
    "recipes/**/*.yaml",
)
# The fixed-seed reference runs (benchmarks/fixed_seed_run.py --method M): a run of such a
# method whose commit's code and today's both matched its reference counts as today's code
# (matched_reference). The vreset and nopess methods have their own: their path is not the
# defaults'.
FIXED_SEED_REFERENCES = ROOT / "benchmarks" / "reference"  # <method>_fixed_seed.json
FIXED_SEED_METHODS = (
    "airl",
    "airl-shear",
    "sac",
    "sac-shear",
    "airl-vreset",
    "airl-shear-vreset",
    "airl-shear-vreset-ends",
    "airl-nopess",
    "airl-shear-nopess",
)
WINDOW = 10  # paper: sliding window of 10 episodes
HOLD_WINDOW = 20  # "holds": the success rate over a run's last 20 episodes, the skill kept
SUCCESS_LEVEL = 0.8
SPARSE_LEVEL = 0.6  # the second level reported (`episodes to 60%`), the one for sparse reward
# A SAC run is done once its WINDOW-episode success has stayed at SUCCESS_LEVEL this many
# episodes in a row; --run checks at these episode counts on the way to --episodes-sac.
SAC_HELD = 50
SAC_STAGES = (150, 300, 450, 600, 800)

# method -> (recipe, hydra overrides, run-folder tag).
NO_REFLECTION = "world_model.reflect.probability=0"
NO_IG = "planner.expl_scale=0"
NO_TACTILE = ["env.tactile_features=[]", "planner.info_gain_dims=[object,object_minus_tool]"]
POSITION_BLIND = (
    "world_model.input_dims=[tool_yaw,tool_velocity,object_velocity,touch,object_minus_tool]"
)
LEVERS_OFF = ["prior.enabled=false", "value.enabled=false"]
# The terminal value refitted from scratch after every episode, so that no fit carries a
# preference for imagined end states into the next (docs/method.md).
VALUE_RESET = ["value.reset_each_episode=true", "value.steps=500"]
OPTIMISTIC_VALUE = ["value.expectile=0.8", "value.pessimism=0"]
RETURN_LCB = "value.pessimism_over=return"
# The value reads the object's distance to the goal and the tool's place about it seen from the
# goal (torchrl_airl.modules.GoalFrame): a far start's diagonal push is then the central one.
GOAL_FRAME = "value.features=goal_frame"
METHODS = {
    "airl": ("airl", [], ""),
    # The world model fitted on the transitions as they are (no mirrored copies).
    "airl-noreflect": ("airl", [NO_REFLECTION], "-noreflect"),
    # The ablations: no information gain (extrinsic value only); no tactile features (and so no
    # touch to measure the information gain on).
    "airl-noig": ("airl", [NO_IG], "-noig"),
    # The information gain over every feature, the default since the bounded estimator (its
    # runs were made with the override, before the fit's batch of 64 windows).
    "airl-igall": ("airl", ["planner.info_gain_dims=null"], "-igall"),
    # The terminal value unclipped, as before its bound (the runs of earlier code are that);
    # on ScrewNut with the signed shear, as the headline reads it there.
    "airl-unbounded": ("airl", ["value.bounded=false"], "-unbounded"),
    # The terminal value reading the reward's parts alone (the push tasks: the object's
    # position), not its offset from the tool.
    "airl-vobj": ("airl", ["value.input_dims=[reward]"], "-vobj"),
    "airl-vreset": ("airl", VALUE_RESET, "-vreset"),
    "airl-shear-vreset": ("airl", VALUE_RESET, "-shear-vreset"),
    # And where imagined episodes end (world_model.termination): ScrewNut's seat, the push
    # tasks' low edge.
    "airl-vreset-ends": ("airl", [*VALUE_RESET, "world_model.termination=true"], "-vreset-ends"),
    "airl-shear-vreset-ends": (
        "airl",
        [*VALUE_RESET, "world_model.termination=true"],
        "-shear-vreset-ends",
    ),
    # With the gain of the steps after an imagined end kept at its rate (FEEF's
    # info_gain_after_end="rate"), not dropped.
    "airl-shear-vreset-ends-rate": (
        "airl",
        [*VALUE_RESET, "world_model.termination=true", "planner.info_gain_after_end=rate"],
        "-shear-vreset-ends-rate",
    ),
    # The members' lower confidence bound over each one's whole imagined return (the rewards
    # over the horizon and V), not over V alone (FEEF's pessimism_over="return").
    "airl-vreset-retlcb": ("airl", [*VALUE_RESET, RETURN_LCB], "-vreset-retlcb"),
    "airl-shear-vreset-retlcb": ("airl", [*VALUE_RESET, RETURN_LCB], "-shear-vreset-retlcb"),
    "airl-vreset-goal": ("airl", [*VALUE_RESET, GOAL_FRAME], "-vreset-goal"),
    # The terminal value read at the members' mean, without the bound below it.
    "airl-nopess": ("airl", ["value.pessimism=0"], "-nopess"),
    "airl-shear-nopess": ("airl", ["value.pessimism=0"], "-shear-nopess"),
    # The imagined steps after the episode's last decision end it (planner.time_limit).
    "airl-timelimit": ("airl", ["planner.time_limit=true"], "-timelimit"),
    "airl-shear-timelimit": ("airl", ["planner.time_limit=true"], "-shear-timelimit"),
    "airl-shear-unbounded": ("airl", ["value.bounded=false"], "-shear-unbounded"),
    # The information gain over the push tasks' object, touch and their relation only.
    "airl-igobj": ("airl", ["planner.info_gain_dims=[object,touch,object_minus_tool]"], "-igobj"),
    "airl-notactile": ("airl", NO_TACTILE, "-notactile"),
    "airl-noig-noreflect": ("airl", [NO_REFLECTION, NO_IG], "-noig-noreflect"),
    "airl-notactile-noreflect": ("airl", [NO_REFLECTION, *NO_TACTILE], "-notactile-noreflect"),
    # Plain CEM (i.i.d. candidate steps) and a one-step model loss.
    "airl-white-onestep": (
        "airl",
        [
            NO_REFLECTION,
            "planner.noise_beta=0",
            "world_model.rollout_steps=1",
            "world_model.max_steps=300",
        ],
        "-white-onestep",
    ),
    # The touch pooled over the repeated steps (the deepest indentation of each decision's steps).
    "airl-pool": ("airl", [NO_REFLECTION, "env.tactile_pool=max"], "-pool"),
    # Pooled touch, with the information gain over the object and the object-minus-tool features
    # only (not the touch): pooled touch varies more and drew the sparse planner
    # to touching for its own sake (docs/method.md, "Recommended settings").
    "airl-pool-objig": (
        "airl",
        [
            NO_REFLECTION,
            "env.tactile_pool=max",
            "planner.info_gain_dims=[object,object_minus_tool]",
        ],
        "-pool-objig",
    ),
    # Members that do not read absolute positions (the tool's and the object's plane x, y), so
    # that a push learnt near the centre would hold at the sides.
    "airl-transinv": (
        "airl",
        [
            NO_REFLECTION,
            POSITION_BLIND,
        ],
        "-transinv",
    ),
    # The terminal value V(o_H) alone, read at an optimistic expectile and without the members'
    # spread (the runs before the value's pessimism and the policy prior).
    "airl-value": ("airl", [NO_REFLECTION, *LEVERS_OFF[:1], *OPTIMISTIC_VALUE], "-value"),
    # The levers that hold the skill, each switched off: the policy prior cloned from the
    # successful episodes (its sequences join the CEM candidates), the terminal value read as a
    # lower confidence bound over the members; and both (the defaults of commit d95e296).
    "airl-noprior": ("airl", LEVERS_OFF[:1], "-noprior"),
    "airl-novalue": ("airl", LEVERS_OFF[1:], "-novalue"),
    "airl-noprior-novalue": ("airl", LEVERS_OFF, "-noprior-novalue"),
    # Members blind to where on the slope tool and object are (their relation, velocities, the
    # tool's yaw and the touch only): a push learnt near the centre line then predicts one at
    # the sides, where the skill fails most.
    "airl-posinv": ("airl", [POSITION_BLIND], "-posinv"),
    # The defaults before the bounded information gain and the fit's 64 windows: the
    # moment-matched Gaussian over the object, touch and relation with the authors' weight,
    # sampled imagination, 256 windows per step (the runs of commits 3e0e481-8637f4c).
    "airl-gaussian": (
        "airl",
        [
            "planner.estimator=gaussian",
            "planner.resolution=0",
            "planner.expl_scale=0.01",
            "planner.info_gain_dims=[object,touch,object_minus_tool]",
            "planner.sample=true",
            "world_model.batch_size=256",
            *LEVERS_OFF,
        ],
        "-gaussian",
    ),
    # A longer effective horizon: 15 decisions, 60 of the episode's 80 steps.
    "airl-h15": ("airl", ["planner.planning_horizon=15"], "-h15"),
    "sac": ("sac", [], ""),
    # ScrewNut with the gel's signed shear (torchrl_airl.tactile.SHEAR_FEATURES) added to the
    # paper's features, for both learners: the entropies alone cannot tell the tool running
    # ahead of the nut from behind it (TASK_OVERRIDES holds the feature list).
    "airl-shear": ("airl", [], "-shear"),
    "sac-shear": ("sac", [], "-shear"),
}
# One line per method for --help (a test checks that every method has one).
DESCRIPTIONS = {
    "airl": "the AIRL recipe's defaults (recipes/airl/config.yaml)",
    "airl-noreflect": "airl without mirrored transitions (reflect.probability=0)",
    "airl-noig": "airl without information gain: extrinsic value only",
    "airl-igall": "airl with the information gain over every feature (info_gain_dims=null)",
    "airl-igobj": "airl, info gain over the object, touch and relation; push tasks only",
    "airl-unbounded": "airl with the terminal value unclipped (value.bounded=false); push tasks",
    "airl-vobj": "airl with the terminal value reading the object's position alone; push tasks",
    "airl-vreset": "airl with the terminal value refitted from scratch after every episode "
    "(500 steps)",
    "airl-shear-unbounded": "airl-shear with the terminal value unclipped; ScrewNut only",
    "airl-shear-vreset": "airl-shear with the terminal value refitted after every episode; "
    "ScrewNut only",
    "airl-vreset-ends": "airl-vreset that learns where episodes end (world_model.termination)",
    "airl-shear-vreset-ends": "airl-shear-vreset that learns where episodes end; ScrewNut only",
    "airl-shear-vreset-ends-rate": "airl-shear-vreset-ends, the gain after an end kept at its "
    "rate; ScrewNut only",
    "airl-vreset-retlcb": "airl-vreset, the members' lower bound over their whole imagined "
    "return (value.pessimism_over=return)",
    "airl-shear-vreset-retlcb": "airl-shear-vreset, the lower bound over the whole return; "
    "ScrewNut only",
    "airl-vreset-goal": "airl-vreset, the value reading the object's distance to the goal and "
    "the tool's place about it seen from the goal (value.features=goal_frame); push tasks only",
    "airl-nopess": "airl with the terminal value read at the members' mean (value.pessimism=0)",
    "airl-shear-nopess": "airl-shear with value.pessimism=0; ScrewNut only",
    "airl-timelimit": "airl, the imagined steps after the episode's last decision scored as "
    "none (planner.time_limit)",
    "airl-shear-timelimit": "airl-shear with planner.time_limit; ScrewNut only",
    "airl-notactile": "airl without tactile features, state only; push tasks only",
    "airl-noig-noreflect": "airl-noig without mirrored transitions",
    "airl-notactile-noreflect": "airl-notactile without mirrored transitions; push tasks only",
    "airl-white-onestep": "airl-noreflect with white-noise CEM and a one-step model loss",
    "airl-pool": "airl-noreflect with the touch max-pooled over the repeated steps",
    "airl-pool-objig": "airl-pool, info gain on object features only; push tasks only",
    "airl-transinv": "airl-noreflect, dynamics blind to absolute positions; push tasks only",
    "airl-value": "airl-noreflect, no prior, value at expectile 0.8 without pessimism",
    "airl-noprior": "airl without the policy prior (the terminal value alone)",
    "airl-novalue": "airl without the terminal value (the policy prior alone)",
    "airl-noprior-novalue": "airl with neither: the defaults of commit d95e296",
    "airl-posinv": "airl, dynamics blind to positions; push tasks only",
    "airl-h15": "airl planning 15 decisions ahead instead of 10",
    "airl-gaussian": "the former defaults: Gaussian gain on object, touch, relation; 256 windows",
    "sac": "SAC with the recipe's defaults (recipes/sac/config.yaml)",
    "airl-shear": "airl with the gel's signed shear as a feature; ScrewNut only",
    "sac-shear": "sac with the gel's signed shear as a feature; ScrewNut only",
}
# The paper's comparison, the first figure of each task: both learners with their current
# defaults, on ScrewNut also with the signed shear.
HEADLINE = ("airl", "sac", "airl-shear", "sac-shear")
# Methods defined for some tasks only: the shear methods for the task that has a shear to read;
# those whose overrides name parts of the push tasks (the object, its velocity; ScrewNut
# declares neither) for those. On ScrewNut its own overrides, which come after a method's,
# would also undo them (a test checks that none does).
TASKS = ("PushBall", "PushBox", "ScrewNut")
REWARD_TYPES = ("dense", "sparse")
PUSH_ONLY = ("PushBall", "PushBox")
METHOD_TASKS = {
    "airl-shear": ("ScrewNut",),
    "airl-shear-unbounded": ("ScrewNut",),
    "airl-shear-vreset": ("ScrewNut",),
    "airl-shear-vreset-ends": ("ScrewNut",),
    "airl-shear-vreset-ends-rate": ("ScrewNut",),
    "airl-shear-vreset-retlcb": ("ScrewNut",),
    "airl-shear-timelimit": ("ScrewNut",),
    "airl-shear-nopess": ("ScrewNut",),
    "airl-unbounded": PUSH_ONLY,
    "airl-vobj": PUSH_ONLY,
    "sac-shear": ("ScrewNut",),
    "airl-notactile": PUSH_ONLY,
    "airl-notactile-noreflect": PUSH_ONLY,
    "airl-pool-objig": PUSH_ONLY,
    "airl-igobj": PUSH_ONLY,
    "airl-gaussian": PUSH_ONLY,
    "airl-transinv": PUSH_ONLY,
    "airl-posinv": PUSH_ONLY,
}
# --launcher -> (its Hydra override, the launcher key that --jobs sets, the plugin's module, how
# to install it). "slurm" is the recipes' own hydra/launcher/slurm.yaml (submitit_slurm).
LAUNCHERS = {
    "joblib": (
        "hydra/launcher=joblib",
        "n_jobs",
        "hydra_plugins.hydra_joblib_launcher",
        "pip install -e .",
    ),
    "slurm": (
        "hydra/launcher=slurm",
        "array_parallelism",
        "hydra_plugins.hydra_submitit_launcher",
        "pip install -e '.[slurm]'",
    ),
}
JOBLIB_JOBS = 2  # --jobs with the joblib launcher when not given: runs at once on this machine


def defined_for(method: str, task: str) -> bool:
    return task in METHOD_TASKS.get(method, (task,))


SCREW_SHEAR_FEATURES = "env.tactile_features=[mu_x,mu_y,sigma,h_x,h_y,shear_y]"
_SCALAR = r"(?:-?[\d.e+-]+|null|true|false)"
# json.dumps(indent=2) opens every non-empty list with a newline, which no string holds.
NUMBER_LIST = re.compile(rf"\[\n\s*({_SCALAR}(?:,\n\s*{_SCALAR})*)\n\s*\]")
# Per-seed lists of results.json that a table row is made from (a kept entry's row too).
ROW_KEYS = (
    "episodes_to_80",
    "held_at",
    "wall_to_80_s",
    "episodes_to_60",
    "final_success",
    "holds",
    "best_success",
    "successes",
    "final_return",
    "episodes",
    "wall_s",
    "finished",
    "commit",
    "machine",
)
# Method-specific overrides per task, written out in each reported command. The recipes' one
# config serves every task (its settings name the parts and groups each task declares); the
# signed shear is a feature of the screwing task alone.
# task -> {a method: its overrides on that task}
TASK_OVERRIDES = {
    "ScrewNut": {
        "airl-shear": [SCREW_SHEAR_FEATURES],
        "airl-shear-unbounded": [SCREW_SHEAR_FEATURES],
        "airl-shear-vreset": [SCREW_SHEAR_FEATURES],
        "airl-shear-vreset-ends": [SCREW_SHEAR_FEATURES],
        "airl-shear-vreset-ends-rate": [SCREW_SHEAR_FEATURES],
        "airl-shear-vreset-retlcb": [SCREW_SHEAR_FEATURES],
        "airl-shear-timelimit": [SCREW_SHEAR_FEATURES],
        "airl-shear-nopess": [SCREW_SHEAR_FEATURES],
        "sac-shear": [SCREW_SHEAR_FEATURES],
    },
}


def run_dir(runs: Path, method: str, task: str, reward_type: str, seed: int | str) -> Path:
    recipe, _, tag = METHODS[method]
    return runs / recipe / f"{task}-{reward_type}{tag}" / f"seed{seed}"


def sweep_dir(runs: Path, method: str, task: str) -> Path:
    """Where a multirun of ``method`` on ``task`` keeps the launcher's files and its output."""
    return runs / "multirun" / method / task


def recipe_command(recipe: str) -> list[str]:
    """The interpreter and the entry point of a recipe (run from the repository's root)."""
    return [sys.executable, "-m", f"recipes.{recipe}.train"]


def overrides(method: str, task: str) -> list[str]:
    """The Hydra overrides that make ``method`` on ``task``: the method's, then the task's."""
    method_overrides = METHODS[method][1]
    if not defined_for(method, task):
        raise ValueError(
            f"method {method!r} is defined for {METHOD_TASKS[method]} only, not {task}"
        )
    return [*method_overrides, *TASK_OVERRIDES.get(task, {}).get(method, [])]


def command(method, task, reward_type, seed, episodes, runs: Path, extra) -> list[str]:
    """One run's command line (the one results.json reports for the method)."""
    recipe = METHODS[method][0]
    method_overrides = overrides(method, task)
    return [
        *recipe_command(recipe),
        f"env.name={task}",
        f"env.kwargs.reward_type={reward_type}",
        f"seed={seed}",
        f"collector.episodes={episodes}",
        f"logger.run_dir={run_dir(runs, method, task, reward_type, seed)}",
        "resume=true",
        *method_overrides,
        *extra,
    ]


@functools.cache
def code_changed(commit: str, since: str = "HEAD") -> str | None:
    """Whether the run code (:data:`RUN_CODE` less :data:`NOT_RUN_CODE`) at ``commit``
    differs from ``since``'s: None where it does not, else what git says of it."""
    spec = [*RUN_CODE, *(f":(glob,exclude){p}" for p in NOT_RUN_CODE)]
    done = subprocess.run(
        ["git", "diff", "--quiet", commit, since, "--", *spec], cwd=ROOT, capture_output=True
    )
    if done.returncode == 0:
        return None
    return "run code changed since" if done.returncode == 1 else "a commit git does not know"


def fixed_seed_references(method: str) -> list[Path]:
    """``method``'s fixed-seed references, one per machine: ``<method>_fixed_seed.json`` (the
    first recorded), then ``<method>_fixed_seed_<machine>.json`` in name order."""
    first = FIXED_SEED_REFERENCES / f"{method}_fixed_seed.json"
    others = sorted(FIXED_SEED_REFERENCES.glob(f"{method}_fixed_seed_*.json"))
    return [first, *others] if first.exists() else others


def matched_reference(commit: str, method: str = "airl") -> bool:
    """Whether ``method`` at ``commit`` computes what today's does by its fixed-seed runs
    (``benchmarks/fixed_seed_run.py --method METHOD --mark``): its run code and HEAD's are
    linked by the references' ``matched`` lists (``<method>_fixed_seed.json`` in
    :data:`FIXED_SEED_REFERENCES`, and ``<method>_fixed_seed_<machine>.json`` per further
    machine). A reference links the commits whose runs matched it value by value on its
    machine; two references are linked where a commit of one has the run code of a commit of
    the other (a change that kept every value on one machine is taken to keep them on another,
    as its code computes the same sums there as before it)."""
    groups = [
        [m["commit"] for m in json.loads(p.read_text()).get("matched", [])]
        for p in fixed_seed_references(method)
    ]

    def holds(group: list[str], code_of: str) -> bool:
        return any(code_changed(code_of, m) is None for m in group)

    reached = [g for g in groups if holds(g, commit)]
    rest = [g for g in groups if g not in reached]
    grew = True
    while grew:  # the references reached through a commit of the same run code
        linked = [g for g in rest if any(holds(g, m) for r in reached for m in r)]
        rest = [g for g in rest if g not in linked]
        reached += linked
        grew = bool(linked)
    return any(code_changed(m) is None for g in reached for m in g)


@functools.cache
def todays_settings(method: str, task: str, reward_type: str, seed: int, extra) -> dict:
    """The settings today's command for a run would save: the recipe's config with the run's
    overrides, its parts' names resolved to indices as the recipe resolves them."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from recipes.airl.train import part_keys
    from recipes.common.envs import resolve_parts

    recipe = METHODS[method][0]
    line = command(method, task, reward_type, seed, 1, ROOT / "runs", extra)
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / recipe), version_base="1.3"):
        cfg = compose("config", overrides=line[len(recipe_command(recipe)) :])
    resolve_parts(cfg, *(part_keys(cfg) if recipe == "airl" else ()))
    return OmegaConf.to_container(cfg)


def earlier_because(method, task, reward_type, seed, commit, saved: dict, extra=()) -> str | None:
    """Why a run is not one of today's code (None where it is): the commit its run code
    differs from HEAD's at, or the settings in which it differs from today's command."""
    from omegaconf import OmegaConf

    if method not in METHODS:
        return "a method no longer defined"
    if not commit:
        return "no commit recorded"
    # A resumed run names each start's commit, joined by "+" (recipes.common.run.run_commits):
    # every part it ran must be today's code.
    vouched = False
    for part in commit.split("+"):
        if part.endswith("-dirty"):
            return "started beside uncommitted changes"
        changed = code_changed(part)
        # The reference is read only for a part whose code changed: it vouches for no other.
        if changed and not (method in FIXED_SEED_METHODS and matched_reference(part, method)):
            return changed
        vouched = vouched or bool(changed)
    if not saved:
        return "no saved settings"
    # A kept entry holds its first seed's settings only: compared as that seed's.
    seed = saved.get("seed", seed)
    today = OmegaConf.create(todays_settings(method, task, reward_type, seed, tuple(extra)))
    changes, missing = config_changes(OmegaConf.create(saved), today)
    # Settings added since the run, of a part that is off today (the policy prior): the run's
    # code had no such part, so it ran without it, as today's does.
    missing = [m for m in missing if today.get(m.split(".", 1)[0], {}).get("enabled") is not False]
    # Settings added since a run whose code the method's fixed-seed reference vouches for: the
    # reference's run has today's settings of the method, the added ones at their values, and
    # computed what the run's code did (an added setting whose value changed that would not
    # have matched).
    if vouched:
        missing = []
    if changes or missing:
        return "settings " + "; ".join([*changes, *(f"without {m}" for m in missing)])
    return None


def quoted(path: Path) -> str:
    """``path`` as a quoted Hydra override value (interpolations inside it still resolve)."""
    text = str(path)
    if '"' in text or "\\" in text:
        raise ValueError(f'a path for a Hydra override cannot hold " or \\: {text}')
    return f'"{text}"'


def multirun_command(
    method: str,
    task: str,
    reward_types,
    seeds,
    episodes: int,
    runs: Path,
    extra,
    launcher: str = "joblib",
    jobs: int | None = None,
) -> list[str]:
    """A Hydra multirun of ``method`` on ``task`` over ``seeds`` x ``reward_types``.

    Each job's ``logger.run_dir`` is ``run_dir(runs, method, task, reward_type, seed)``, built by
    Hydra from the job's own ``seed`` and ``env.kwargs.reward_type``. ``jobs`` caps the runs at
    once (joblib's ``n_jobs``, SLURM's ``array_parallelism``; None: the launcher's setting).
    """
    recipe = METHODS[method][0]
    launch_override, jobs_key, _, _ = LAUNCHERS[launcher]
    method_overrides = overrides(method, task)
    folder = run_dir(runs, method, task, "${env.kwargs.reward_type}", "${seed}")
    return [
        *recipe_command(recipe),
        "--multirun",
        f"env.name={task}",
        "env.kwargs.reward_type=" + ",".join(reward_types),
        "seed=" + ",".join(str(s) for s in seeds),
        f"collector.episodes={episodes}",
        f"logger.run_dir={quoted(folder)}",
        "resume=true",
        *method_overrides,
        launch_override,
        *([f"hydra.launcher.{jobs_key}={jobs}"] if jobs is not None else []),
        f"hydra.sweep.dir={quoted(sweep_dir(runs, method, task))}",
        "hydra.sweep.subdir=${env.kwargs.reward_type}-seed${seed}",
        *extra,
    ]


def unfinished(grid, runs: Path, episodes: dict | None = None) -> list[tuple]:
    """The (method, task, reward type, seed) of ``grid`` whose run is missing or unfinished,
    or, for a method given in ``episodes`` (method -> episodes), a SAC run shorter than that
    which has not yet held 80 % (``held_at``)."""
    out = []
    for key in grid:
        info = read_run(run_dir(runs, *key))
        if info is None or not info["finished"]:
            out.append(key)
        elif key[0] in (episodes or {}) and info["held_at"] is None:
            if info["episodes"] < episodes[key[0]]:
                out.append(key)
    return out


def stages(method: str, episodes: int) -> list[int]:
    """The episode counts a run of ``method`` is taken to, one stage after another: SAC's
    :data:`SAC_STAGES` below ``episodes``, then ``episodes``; the AIRL methods' ``episodes``."""
    if METHODS[method][0] != "sac":
        return [episodes]
    return [s for s in SAC_STAGES if s < episodes] + [episodes]


def sweeps(keys) -> list[tuple[str, str, list[str], list[int]]]:
    """``(method, task, reward_types, seeds)`` multiruns that run exactly ``keys``.

    One per method and task where the same seeds are wanted for each reward type; reward types
    that want other seeds (some of their runs finished) get a multirun of their own.
    """
    wanted: dict = {}  # (method, task) -> reward type -> seeds
    for m, t, r, s in keys:
        wanted.setdefault((m, t), {}).setdefault(r, []).append(s)
    out = []
    for (m, t), by_reward in wanted.items():
        by_seeds: dict = {}  # seeds -> reward types
        for r, seeds in by_reward.items():
            by_seeds.setdefault(tuple(seeds), []).append(r)
        out += [(m, t, rewards, list(seeds)) for seeds, rewards in by_seeds.items()]
    return out


def launcher_missing(launcher: str) -> str | None:
    """Why ``launcher`` cannot run here (its Hydra plugin is not installed), or None."""
    _, _, module, install = LAUNCHERS[launcher]
    if importlib.util.find_spec(module) is None:
        return f"--launcher {launcher} needs the Hydra plugin {module}: {install}"
    return None


def run_sweeps(lines: dict, launcher: str, runs: Path) -> list[str]:
    """Start the multiruns ``lines`` (``(method, task) -> [command line]``); return the failed.

    One (method, task) at a time with joblib, whose ``n_jobs`` already fills the machine; all at
    once with SLURM, where each multirun only submits its array job and waits for it. The
    multiruns of one (method, task) share its sweep folder and run one after another. Each
    one's output is appended to ``sweep.log`` in its sweep folder.
    """
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def launch(group) -> list[str]:
        failed = []
        for line in lines[group]:
            log = sweep_dir(runs, *group) / "sweep.log"
            log.parent.mkdir(parents=True, exist_ok=True)
            print(f"{shlex.join(line)}\n  output: {log}", flush=True)
            with log.open("a") as f:
                rc = subprocess.run(
                    line, env=env, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, check=False
                ).returncode
            if rc != 0:
                failed.append(f"{' '.join(group)}: exit status {rc}, see {log}")
        return failed

    workers = 1 if launcher == "joblib" else max(len(lines), 1)
    with ThreadPoolExecutor(workers) as pool:
        return [f for failed in pool.map(launch, lines) for f in failed]


def read_run(path: Path) -> dict | None:
    csv_path = path / "episodes.csv"
    if not csv_path.exists():
        return None
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    success = np.array([float(r["success"]) for r in rows])
    returns = np.array([float(r["return"]) for r in rows])
    rate = sliding_mean(success, WINDOW)

    def first_at(level: float) -> int | None:
        """Episodes until the first full window at ``level`` (None where never)."""
        hits = [i + 1 for i in range(WINDOW - 1, len(rate)) if rate[i] >= level]
        return hits[0] if hits else None

    reached = first_at(SUCCESS_LEVEL)
    # The episode by which the rate had stayed at SUCCESS_LEVEL SAC_HELD episodes in a row.
    long_enough = len(rate) >= SAC_HELD
    streak = np.convolve(rate >= SUCCESS_LEVEL, np.ones(SAC_HELD), "valid") if long_enough else []
    full = [i + SAC_HELD for i, n in enumerate(streak) if n == SAC_HELD and i >= WINDOW - 1]
    summary = (
        json.loads((path / "summary.json").read_text()) if (path / "summary.json").exists() else {}
    )
    config = (
        yaml.safe_load((path / "config.yaml").read_text())
        if (path / "config.yaml").exists()
        else {}
    )
    return {
        "returns": returns,
        "success": success,
        "episodes_to_80": reached,
        "episodes_to_60": first_at(SPARSE_LEVEL),
        "held_at": full[0] if full else None,
        # Wall time (resumes included) at the end of that episode: the "80 % in 10 minutes" aim.
        "wall_to_80_s": float(rows[reached - 1]["wall_s"]) if reached else None,
        "final_success": float(success[-WINDOW:].mean()),
        "holds": holds(success),
        "best_success": float(rate[WINDOW - 1 :].max()) if len(rate) >= WINDOW else None,
        "successes": int(success.sum()),
        "final_return": float(returns[-WINDOW:].mean()),
        "episodes": len(rows),
        "wall_s": float(rows[-1]["wall_s"]),
        "finished": bool(summary),
        # A run stopped before its end has no summary; its starts' commits are noted as it goes.
        "commit": summary.get("commit") or noted_starts(path, COMMITS_FILE),
        "machine": summary.get("machine") or noted_starts(path, MACHINES_FILE),
        "config": config,
    }


def holds(success) -> float:
    """The success rate over the last :data:`HOLD_WINDOW` episodes (all, in a shorter run)."""
    return round(float(np.asarray(success, dtype=float)[-HOLD_WINDOW:].mean()), 4)


def per_seed(infos: list[dict], key: str, fmt: str = "{}", scale: float | None = None) -> str:
    def cell(value):
        return fmt.format(value if scale is None else value * scale)

    return ", ".join("-" if i[key] is None else cell(i[key]) for i in infos)


def plot(task: str, reward_type: str, curves: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    # One colour per method: the default cycle repeats after ten (AIRL and SAC drew alike).
    palette = plt.get_cmap("tab10" if len(curves) <= 10 else "tab20").colors
    for (method, runs), colour in zip(curves.items(), palette, strict=False):
        length = min(len(r["returns"]) for r in runs)
        for ax, key in ((ax1, "returns"), (ax2, "success")):
            smooth = np.stack([sliding_mean(r[key][:length], WINDOW) for r in runs])
            x = np.arange(1, length + 1)
            mean, std = smooth.mean(0), smooth.std(0)
            ax.plot(x, mean, color=colour, label=f"{method} ({len(runs)} seeds)")
            ax.fill_between(x, mean - std, mean + std, color=colour, alpha=0.2)
    ax1.set_ylabel(f"episode return ({WINDOW}-episode mean)")
    ax2.set_ylabel(f"success rate ({WINDOW}-episode window)")
    ax2.set_ylim(-0.05, 1.05)
    for ax in (ax1, ax2):
        ax.set_xlabel("episode")
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"{task}, {reward_type} reward: mean and std over seeds")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    methods = "\n".join(f"  {m:<18} {DESCRIPTIONS[m]}" for m in METHODS)
    parser = argparse.ArgumentParser(
        prog="python -m recipes.compare",
        description=__doc__,
        epilog=f"methods (--methods):\n{methods}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    grid = parser.add_argument_group("the grid (seeds x methods x tasks x reward types)")
    grid.add_argument(
        "--tasks",
        nargs="+",
        default=["PushBall"],
        choices=TASKS,
        help="tasks (env.name); a method defined for some tasks only is left out of the others "
        "(default: %(default)s)",
    )
    grid.add_argument(
        "--reward-types",
        nargs="+",
        default=list(REWARD_TYPES),
        choices=REWARD_TYPES,
        help="reward types (env.kwargs.reward_type) (default: %(default)s)",
    )
    grid.add_argument(
        "--methods",
        nargs="+",
        default=["airl", "sac"],
        choices=list(METHODS),
        metavar="METHOD",
        help="methods, listed below (default: %(default)s)",
    )
    grid.add_argument(
        "--seeds", nargs="+", type=int, default=[0, 1, 2], help="seeds (default: %(default)s)"
    )
    grid.add_argument(
        "--episodes-airl",
        type=int,
        default=100,
        help="collector.episodes of the runs of the AIRL methods (default: %(default)s)",
    )
    grid.add_argument(
        "--episodes-sac",
        type=int,
        default=1000,
        help="collector.episodes of the runs of the SAC methods (default: %(default)s)",
    )
    grid.add_argument(
        "--extra",
        nargs="*",
        default=[],
        metavar="OVERRIDE",
        help="Hydra overrides for every run, after the method's and the task's; hydra.launcher.* "
        "ones set the launcher (hydra.launcher.partition=NAME for SLURM)",
    )
    grid.add_argument(
        "--runs",
        type=Path,
        default=ROOT / "runs",
        help="the folder of the run folders (default: runs/ of the repository)",
    )
    running = parser.add_argument_group("running")
    running.add_argument(
        "--run",
        action="store_true",
        help="first run the grid's missing and unfinished runs (resuming those that started), "
        "one Hydra multirun per method and task, then report",
    )
    running.add_argument(
        "--launcher",
        choices=list(LAUNCHERS),
        default="joblib",
        help="the Hydra launcher of --run: joblib runs processes on this machine; slurm submits "
        "an array job per multirun through submitit (pip install -e '.[slurm]'; its settings: "
        "recipes/<recipe>/hydra/launcher/slurm.yaml) (default: %(default)s)",
    )
    running.add_argument(
        "--jobs",
        type=int,
        default=None,
        help=f"runs at once: joblib's n_jobs (default {JOBLIB_JOBS}, one torch thread each), "
        "SLURM's array_parallelism (default: slurm.yaml's)",
    )
    running.add_argument(
        "--dry-run",
        action="store_true",
        help="with --run: print the multirun command lines and run nothing",
    )
    report = parser.add_argument_group("the report (results.md, results.json, img/results_*.png)")
    report.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the folder the report is written to (default: <runs>/report)",
    )
    report.add_argument(
        "--write-docs",
        action="store_true",
        help="write the report into docs/, replacing the shipped results.md, results.json and "
        "figures, instead of --out",
    )
    report.add_argument(
        "--keep",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep the entries of the output folder's results.json whose runs are not under "
        "--runs; --no-keep drops them (default: keep)",
    )
    return parser


def episodes_of(method: str, args) -> int:
    return args.episodes_sac if METHODS[method][0] == "sac" else args.episodes_airl


def run_grid(args, grid, runs: Path) -> list[str]:
    """``--run``: the multiruns of the grid's unfinished runs, printed or run, stage after
    stage (:func:`stages`); the failed ones (none of a later stage starts after a failure)."""
    jobs = args.jobs
    if jobs is None and args.launcher == "joblib":
        jobs = JOBLIB_JOBS
    plan = {m: stages(m, episodes_of(m, args)) for m in {key[0] for key in grid}}
    started = False
    for stage in range(max(map(len, plan.values()), default=0)):
        episodes = {m: counts[stage] for m, counts in plan.items() if stage < len(counts)}
        keys = [key for key in grid if key[0] in episodes]
        sac = {m: e for m, e in episodes.items() if METHODS[m][0] == "sac"}
        lines: dict = {}  # (method, task) -> multirun command lines
        for m, t, rewards, seeds in sweeps(unfinished(keys, runs, sac)):
            lines.setdefault((m, t), []).append(
                multirun_command(
                    m, t, rewards, seeds, episodes[m], runs, args.extra, args.launcher, jobs
                )
            )
        if not lines:
            continue
        if args.dry_run:
            for line in (line for group in lines.values() for line in group):
                print(shlex.join(line))
            later = sorted({c for counts in plan.values() for c in counts[stage + 1 :]})
            if later:
                print(
                    f"# then the SAC runs that have not held 80 % for {SAC_HELD} episodes "
                    f"resume to {', '.join(map(str, later))} episodes, one stage after another"
                )
            return []
        problem = launcher_missing(args.launcher)
        if problem is not None:
            raise SystemExit(problem)
        started = True
        failed = run_sweeps(lines, args.launcher, runs)
        if failed:
            return failed
    if not started:
        print("every run of the grid has finished: nothing to run")
    return []


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Written into the report, so that it says which command regenerates it.
    given = sys.argv[1:] if argv is None else argv  # main([]) is no arguments, not sys.argv's
    args.command_line = shlex.join(["python", "-m", "recipes.compare", *given])
    if args.write_docs and args.out is not None:
        parser.error("--write-docs writes to docs/: give it or --out, not both")
    if args.dry_run and not args.run:
        parser.error("--dry-run prints what --run would start: give --run too")
    if args.jobs is not None and args.jobs < 1:
        parser.error(f"--jobs {args.jobs}: must be at least 1")
    # A sweep in --extra would send several runs into one run folder.
    for override in OverridesParser.create().parse_overrides(args.extra):
        if override.is_sweep_override():
            parser.error(
                f"--extra {override.input_line}: a sweep; the runs of the grid differ by method, "
                "task, reward type and seed only (a run folder holds one run)"
            )
    runs = args.runs.resolve()
    grid = [
        (m, t, r, s)
        for t in args.tasks
        for r in args.reward_types
        for m in args.methods
        for s in args.seeds
        if defined_for(m, t)
    ]
    failed = run_grid(args, grid, runs) if args.run else []
    if args.dry_run:
        return
    out = DOCS if args.write_docs else (args.out or runs / "report")
    report(args, runs, out)
    if failed:
        raise SystemExit("multiruns that failed:\n" + "\n".join(failed))


# The goal per reward type: 80 % success within this many episodes, then held at HOLD_LEVEL
# over the last HOLD_WINDOW, in every seed; with SAC_RATIO times fewer episodes to 80 % than SAC.
GOAL_EPISODES = {"dense": 50, "sparse": 100}
HOLD_LEVEL = 0.9
SAC_RATIO = 5


def headline_pair(task: str) -> tuple[str, str]:
    """The learners the headline compares on ``task``: with the signed shear on ScrewNut."""
    return ("airl-shear", "sac-shear") if defined_for("airl-shear", task) else ("airl", "sac")


def headline_label(task: str, reward: str) -> str:
    """A row's task and reward type, saying so where the headline reads the signed shear."""
    return f"{task}, {reward}" + (
        ", signed shear" if headline_pair(task)[0] == "airl-shear" else ""
    )


def is_earlier(entry: dict) -> bool:
    """Whether a results.json entry has a run of earlier code or settings (its `earlier`)."""
    return any(entry.get("earlier", []))


def earliest_to_80() -> int:
    """The soonest AIRL's defaults can reach 80 %: after their random seed episodes (none
    succeeding), the successes of a full window at 80 %."""
    config = yaml.safe_load((ROOT / "recipes" / "airl" / "config.yaml").read_text())
    needed = int(np.ceil(SUCCESS_LEVEL * WINDOW - 1e-9))
    return max(WINDOW, config["collector"]["seed_episodes"] + needed)


def sac_ratio(airl: int | None, sac: int | None, sac_episodes: int | None) -> str:
    """SAC's episodes to 80 % over AIRL's; where SAC never got there in its ``sac_episodes``,
    the ratio is above what they allow (``> x``); - where AIRL never did."""
    if airl is None:
        return "-"
    if sac is None:
        return f"> {sac_episodes / airl:.1f}" if sac_episodes else "-"
    return f"{sac / airl:.1f}"


def goal_table(results: dict) -> list[str]:
    """Per task and reward type, AIRL's defaults against the goal, per seed: 80 % within
    :data:`GOAL_EPISODES`, the last :data:`HOLD_WINDOW` episodes held at :data:`HOLD_LEVEL`,
    and SAC's episodes to 80 % over AIRL's (:func:`sac_ratio`). Below it, the cells where SAC
    learns too soon for the goal's ratio to be reachable at all (:func:`earliest_to_80`)."""

    def mark(ok: bool | None) -> str:
        return "-" if ok is None else ("yes" if ok else "no")

    lines = ["## The goal", ""]
    lines += [
        f"AIRL's defaults per seed: 80 % within {GOAL_EPISODES['dense']} episodes (dense) or "
        f"{GOAL_EPISODES['sparse']} (sparse); holds >= {HOLD_LEVEL} over its last "
        f"{HOLD_WINDOW} episodes; SAC's episodes to 80 % over AIRL's (the goal: "
        f">= {SAC_RATIO}; `> x` where SAC never reached 80 % in its episodes, which allow no "
        "less). `earlier code`: the row is in the second table of its section.",
        "",
        "| task, reward | 80 % within | holds | SAC / AIRL to 80 % | code |",
        "|---|---|---|---|---|",
    ]
    earliest, ceilings = earliest_to_80(), []
    for task, by_reward in results.items():
        airl, sac = headline_pair(task)
        for reward, by_method in by_reward.items():
            entry = by_method.get(airl)
            label = headline_label(task, reward)
            if entry is None:
                lines.append(f"| {label} | - | - | - | no run of the defaults |")
                continue
            within = [
                mark(e is not None and e <= GOAL_EPISODES[reward]) for e in entry["episodes_to_80"]
            ]
            held = [mark(None if h is None else h >= HOLD_LEVEL) for h in entry["holds"]]
            baseline = by_method.get(sac, {})
            theirs = baseline.get("episodes_to_80", [])
            budgets = baseline.get("episodes", [None] * len(theirs))
            ratios = [
                sac_ratio(a, b, n)
                for a, b, n in zip(entry["episodes_to_80"], theirs, budgets, strict=False)
            ]
            reached = [b for b in theirs if b is not None]
            if reached and max(reached) / earliest < SAC_RATIO:
                ceilings.append(
                    f"{label}: SAC reached 80 % by episode {max(reached)} in every seed that "
                    f"did, and AIRL's defaults can reach it no sooner than episode {earliest} "
                    f"(random seed episodes, then a {WINDOW}-episode window at 80 %): at most "
                    f"{max(reached) / earliest:.1f} times, short of the goal's {SAC_RATIO}."
                )
            code = "AIRL " + ("earlier code" if is_earlier(entry) else "today's")
            if baseline:
                code += ", SAC " + ("earlier code" if is_earlier(baseline) else "today's")
            cells = [label, ", ".join(within), ", ".join(held), ", ".join(ratios) or "-", code]
            lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return lines + ([*ceilings, ""] if ceilings else [])


def goal_plot(results: dict, out: Path) -> bool:
    """Per task and reward type, each seed's :data:`WINDOW`-episode success of AIRL's
    defaults and of SAC (the goal table's pair) against the goal's lines: 80 %, the
    :data:`HOLD_LEVEL` and the episode budget of :data:`GOAL_EPISODES`. False where no entry
    has curves (nothing drawn)."""
    cells = [
        (task, reward, by_method)
        for task, by_reward in results.items()
        for reward, by_method in by_reward.items()
        if any("curves" in by_method.get(m, {}) for m in headline_pair(task))
    ]
    if not cells:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = 2
    rows = -(-len(cells) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(11, 3.2 * rows), squeeze=False)
    styles = {"airl": ("tab:blue", "-"), "sac": ("tab:orange", "--")}
    for ax, (task, reward, by_method) in zip(axes.flat, cells, strict=False):
        for method in headline_pair(task):
            entry = by_method.get(method)
            if entry is None or "curves" not in entry:
                continue
            colour, line = styles[method.split("-")[0]]
            code = "earlier code" if is_earlier(entry) else "today's code"
            for i, (seed, curve) in enumerate(zip(entry["seeds"], entry["curves"], strict=True)):
                rate = sliding_mean(np.asarray(curve["success"], dtype=float), WINDOW)
                label = f"{method} ({code})" if i == 0 else None
                x = np.arange(1, len(rate) + 1)
                ax.plot(
                    x, rate, color=colour, linestyle=line, alpha=0.5 + 0.25 * (i % 3), label=label
                )
                ax.annotate(f"s{seed}", (x[-1], rate[-1]), fontsize=7, color=colour)
        ax.axhline(0.8, color="grey", linewidth=0.8, linestyle="--")
        ax.axhline(HOLD_LEVEL, color="grey", linewidth=0.8, linestyle=":")
        ax.axvline(GOAL_EPISODES[reward], color="black", linewidth=0.8, linestyle=":")
        ax.set_title(headline_label(task, reward), fontsize=10)
        ax.set_xscale("log")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("episode")
        ax.set_ylabel(f"success ({WINDOW}-episode window)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    for ax in list(axes.flat)[len(cells) :]:
        ax.set_visible(False)
    fig.suptitle(
        f"The goal per seed: 80 % (dashed) within {GOAL_EPISODES['dense']} / "
        f"{GOAL_EPISODES['sparse']} episodes (dotted, dense / sparse), then >= {HOLD_LEVEL}"
    )
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return True


def headline_table(results: dict) -> list[str]:
    """The README's table: per task and reward type of ``results`` (results.json's), AIRL and
    SAC at their defaults (on ScrewNut with the signed shear, its headline methods), per seed."""

    def seeds(values) -> str:
        return ", ".join("-" if v is None else str(v) for v in values)

    lines = [
        "| task, reward | method | episodes to 80 % success | holds (last 20) | successes |",
        "|---|---|---|---|---|",
    ]
    for task, by_reward in results.items():
        pair = headline_pair(task)
        for reward, by_method in by_reward.items():
            for method in (m for m in pair if m in by_method):
                entry = by_method[method]
                to_80 = seeds(entry["episodes_to_80"])
                if reward == "sparse":
                    to_80 += f" (60 %: {seeds(entry['episodes_to_60'])})"
                episodes = sorted(set(entry["episodes"]))
                of = " or ".join(str(e) for e in episodes)
                name = "AIRL" if method.startswith("airl") else "SAC"
                if is_earlier(entry):
                    name += " (earlier code)"
                held = seeds(
                    None if h is None else f"{h:.2f}"
                    for h in entry.get("holds", [None] * len(entry["seeds"]))
                )
                cells = [headline_label(task, reward), name, to_80, held]
                cells.append(f"{seeds(entry['successes'])} of {of}")
                lines.append("| " + " | ".join(cells) + " |")
    return lines


def write_readme_table(results: dict, readme: Path | None = None) -> None:
    """Replace the README's headline table (between :data:`README_TABLE`'s lines)."""
    readme = README if readme is None else readme
    text = readme.read_text()
    start, end = README_TABLE
    if start not in text or end not in text:
        raise ValueError(f"{readme} lacks the headline table's marker lines {README_TABLE}")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(head + "\n".join([start, *headline_table(results), end]) + tail)


def kept_runs(entry: dict | None) -> list[tuple[int, dict]]:
    """``[(seed, run)]`` of a previous results.json entry, as :func:`read_run` gives a run;
    its settings are the entry's (its first seed's)."""
    if entry is None:
        return []
    n = len(entry["seeds"])
    infos = [{k: entry.get(k, [None] * n)[i] for k in ROW_KEYS} for i in range(n)]
    for info, curve in zip(infos, entry.get("curves", [None] * n), strict=True):
        if curve is not None:
            info["returns"] = np.array(curve["return"], dtype=float)
            info["success"] = np.array(curve["success"], dtype=float)
            if info["holds"] is None:  # an entry from before the column
                info["holds"] = holds(info["success"])
        info["config"] = entry["config"]
    return list(zip(entry["seeds"], infos, strict=True))


def report(args, runs_root: Path, out: Path) -> None:
    """Write ``results.md``, ``results.json`` and ``img/results_*.png`` of the grid into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    previous = {}
    if args.keep and (out / "results.json").exists():
        previous = json.loads((out / "results.json").read_text())["results"]
    (out / "img").mkdir(parents=True, exist_ok=True)
    lines = [
        "# Results",
        "",
        f"Generated by `recipes/compare.py` at commit {git_commit()} on {machine()}, one torch",
        "thread per run; the commit each run started from is listed per run in results.json (for",
        "runs that ended before commit d2b9727: the one checked out when they ended), and the",
        "machine it started on (`machine`, where the run recorded one); a resumed run names",
        "each start's, joined by `+`.",
        f"Regenerated by `{args.command_line}`.",
        "Success: the object in the goal region at the episode's end. `episodes to 80%`: episodes",
        f"until the {WINDOW}-episode success rate first reaches 80% (- where it never does);",
        "`min to 80%`: the run's wall time until then (it grows with the number of runs",
        "that shared the machine);",
        "`episodes to 60%`: as `episodes to 80%` at 60% (the level for sparse reward);",
        f"`holds`: the success rate over each run's last {HOLD_WINDOW} episodes; `final success`:",
        f"over the last {WINDOW}, the mean of the seeds; `commit`: the commits the row's runs",
        "started from.",
        f"SAC runs to {args.episodes_sac} episodes, or until it has held 80% for {SAC_HELD} "
        "episodes in a row: `--run` stops at",
        f"{', '.join(map(str, SAC_STAGES))} episodes, where a run that has held ends "
        "(`held_at` in results.json: the",
        "episode by which it had); a run started without the stages ran its whole budget.",
        "",
        "Each section's first table holds the runs of today's code: each started (and each",
        "resumed) from a commit whose run code (`torchrl_airl`, `envs`, `recipes` less this",
        "report and the diagnosis scripts) is today's, with the settings today's command for it",
        "gives; for the defaults (`airl`, `sac`, with `-shear` on ScrewNut) also a commit whose",
        "code, like today's, matched the method's fixed-seed reference run value by value",
        "(`benchmarks/fixed_seed_run.py --method METHOD --mark`). The runs of earlier code or",
        "settings follow in a second table, each with what sets it apart.",
        "",
    ]
    if (out / "method.md").exists():
        lines += ["The recommended settings and what the ablations showed: "]
        lines += ['[method.md](method.md), "Recommended settings"; where the defaults fall short']
        lines += ['of the goal, and why: "Today\'s defaults, and what holds them back".', ""]
    goal_at = len(lines)  # the goal's table goes here, once every section is read
    # This call's grid, plus whatever the previous report holds beyond it (kept as it was).
    # The previous report's order first, so that adding to it leaves its layout as it was.
    for t in dict.fromkeys([*previous, *args.tasks]):
        for r in dict.fromkeys([*previous.get(t, {}), *args.reward_types]):
            before = previous.get(t, {}).get(r, {})
            methods = [m for m in METHODS if m in args.methods or m in before]
            methods += [m for m in before if m not in METHODS]
            curves = {}
            found = {}  # method -> [(seed, run)], the methods with at least one run
            for m in methods:
                runs = []
                if m in args.methods and t in args.tasks and r in args.reward_types:
                    runs = [(s, read_run(run_dir(runs_root, m, t, r, s))) for s in args.seeds]
                    runs = [(s, info) for s, info in runs if info is not None]
                if not runs:
                    if m in before:
                        found[m] = kept_runs(before[m])
                    continue
                found[m] = runs
                # The previous entry's other seeds join the runs found where both are judged
                # alike (all today's code or all earlier); else the runs found replace them,
                # so that a rerun of today's code is not hidden in a row of earlier seeds.
                seeds = {s for s, _ in runs}
                rest = [(s, i) for s, i in kept_runs(before.get(m)) if s not in seeds]

                def todays(pairs, m=m, t=t, r=r) -> set[bool]:
                    return {
                        earlier_because(m, t, r, s, i["commit"], i["config"], args.extra) is None
                        for s, i in pairs
                    }

                if rest and todays(runs) == todays(rest):
                    found[m] = sorted(runs + rest, key=lambda pair: pair[0])
            found = {m: found[m] for m in methods if m in found}
            if not found:
                continue  # nothing run for this task and reward type
            lines += [f"## {t}, {r} reward", ""]
            rows, earlier = [], []  # today's code, and the rest with what sets each apart
            for m, runs in found.items():
                infos = [info for _, info in runs]
                if all("returns" in i for i in infos):
                    curves[m] = infos
                entry = {"seeds": [s for s, _ in runs]}
                entry.update({k: [i[k] for i in infos] for k in ROW_KEYS})
                entry["config"] = infos[0]["config"]
                # Today's command for the method's settings (also for runs kept from
                # results.json, made at the commits it names); the episodes the runs have,
                # which can differ from this call's budget.
                if m in METHODS:
                    entry["command"] = " ".join(
                        "python" if c == sys.executable else str(c).replace(f"{ROOT}/", "")
                        for c in command(
                            m, t, r, runs[0][0], infos[0]["episodes"], runs_root, args.extra
                        )
                    )
                else:  # a method no longer defined: the command its entry was made with
                    entry["command"] = before[m].get("command", "")
                if m in curves:  # per episode, so a later report can plot runs it lacks
                    entry["curves"] = [
                        {
                            "return": [round(float(x), 4) for x in i["returns"]],
                            "success": [int(x) for x in i["success"]],
                        }
                        for i in infos
                    ]
                results.setdefault(t, {}).setdefault(r, {})[m] = entry
                final = np.mean([i["final_success"] for i in infos])
                final_ret = np.mean([i["final_return"] for i in infos])
                wall = np.mean([i["wall_s"] for i in infos]) / 60
                cells = [m, str(len(infos)), per_seed(infos, "episodes")]
                cells += [per_seed(infos, "episodes_to_80")]
                cells += [per_seed(infos, "wall_to_80_s", "{:.1f}", scale=1 / 60)]
                cells += [per_seed(infos, "episodes_to_60"), per_seed(infos, "successes")]
                cells += [per_seed(infos, "best_success", "{:.1f}")]
                cells += [per_seed(infos, "holds", "{:.2f}"), f"{final:.2f}"]
                cells += [f"{final_ret:.1f}", f"{wall:.1f}"]
                commits = dict.fromkeys(str(i["commit"] or "-") for i in infos)
                cells.append(", ".join(commits))
                because = [
                    earlier_because(m, t, r, s, i["commit"], i["config"], args.extra)
                    for s, i in runs
                ]
                entry["earlier"] = because
                if any(because):
                    apart = dict.fromkeys(b for b in because if b)
                    earlier.append("| " + " | ".join([*cells, "; ".join(apart)]) + " |")
                else:
                    rows.append("| " + " | ".join(cells) + " |")
            header = (
                "| method | seeds | episodes | episodes to 80% | min to 80% | episodes to 60% "
                "| successes | best 10-ep rate | holds (last 20) | final success | final return "
                "| wall time (min) | commit |"
            )
            rule = "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
            if rows:
                lines += [header, rule, *rows]
            else:
                lines += ["No run of today's code and settings yet."]
            if earlier:
                lines += ["", "Runs of earlier code or settings, kept to compare (not today's):"]
                lines += [""]
                lines += [header + " apart from today's |", rule + "---|", *earlier]
            name, caption = f"results_{t}_{r}.png", f"{t} {r}"
            headline = {m: c for m, c in curves.items() if m in HEADLINE}
            if len(curves) < len(found) and (out / "img" / name).exists():
                # Kept entries without curves: their earlier plot stays, beside a new one.
                lines += ["", f"![{t} {r}](img/{name})"]
                name = f"results_{t}_{r}_{'_'.join(curves)}.png"
            elif headline and len(headline) < len(curves):
                # The comparison alone first, then every method (ten curves hide the two).
                plot(t, r, headline, out / "img" / name)
                lines += ["", f"![{t} {r}](img/{name})"]
                name, caption = f"results_{t}_{r}_all.png", f"{t} {r}, every method"
            if curves:
                plot(t, r, curves, out / "img" / name)
                lines += ["", f"![{caption}](img/{name})"]
            lines.append("")
            for m in found:
                # The command is the first seed's run (the seeds a row has may not start at 0).
                seed = results[t][r][m]["seeds"][0]
                lines += [f"- `{m}` (seed {seed}; the others change `seed=`): "]
                lines += [f"  `{results[t][r][m]['command']}`"]
            lines.append("")
    goal = goal_table(results)
    if goal_plot(results, out / "img" / "results_goal.png"):
        goal += ["![The goal per seed](img/results_goal.png)", ""]
    lines[goal_at:goal_at] = goal
    text = json.dumps({"results": results}, indent=2)
    # Lists of numbers on one line each: the per-episode curves would otherwise take a line
    # per episode.
    text = NUMBER_LIST.sub(lambda m: "[" + re.sub(r",\s*", ", ", m.group(1)) + "]", text)
    (out / "results.json").write_text(text)
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'results.md'} and {out / 'results.json'}")
    if out == DOCS:
        write_readme_table(results)
        print(f"wrote the headline table into {README}")


if __name__ == "__main__":
    main()
