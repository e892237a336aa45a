"""Config checks: every setting a recipe reads is named before anything is built.

``check_config(cfg, rules)`` refuses a config whose values are out of range, listing each
offending key with what it must be: the recipe's own ``rules``, the task (``env.name``) and the
task's keywords (``env.kwargs``), which are read from the task's constructor.
"""

from __future__ import annotations

import inspect
import math
import warnings

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator
from omegaconf import DictConfig, OmegaConf

import tactile_airl_envs  # noqa: F401  (registers the TactileAIRL/* ids)
from tactile_airl_envs.push import SLOPE_DEG_RANGE

TASK_ID_PREFIX = "TactileAIRL/"
# Keywords the recipe sets itself, not the config.
RECIPE_SET_KWARGS = ("render_mode",)


def is_int(lo: int):
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= lo


def is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def one_of(*choices):
    return lambda v: v in choices, f"one of {list(choices)}"


# Both recipes' settings with the same meaning.
COMMON_RULES = {
    "collector.episodes": (is_int(0), "an integer >= 0"),
    "checkpoint.every": (is_int(1), "an integer >= 1"),
    "eval.every": (is_int(0), "an integer >= 0 (0: never)"),
    "eval.episodes": (is_int(1), "an integer >= 1"),
    "env.action_repeat": (is_int(1), "an integer >= 1"),
    "env.tactile_pool": one_of("last", "max"),
    "replay_buffer.size": (is_int(1), "an integer >= 1"),
    "logger.backend": one_of("", "wandb", "tensorboard", "csv"),
}
# The task keywords' ranges, as the constructors in envs/push.py and envs/screw.py check them.
TASK_KWARG_RULES = {
    "reward_type": one_of("dense", "sparse"),
    "tactile_backend": one_of("pybullet", "tacto"),
    "image_size": (
        lambda v: is_int(8)(v) or (isinstance(v, list) and len(v) == 2 and all(map(is_int(8), v))),
        "an integer >= 8 or [height, width] of them",
    ),
    "slope_deg": (
        lambda v: is_number(v) and SLOPE_DEG_RANGE[0] <= v <= SLOPE_DEG_RANGE[1],
        f"a number of degrees in {list(SLOPE_DEG_RANGE)}",
    ),
    "object_mass": (lambda v: is_number(v) and v > 0, "a positive number (kg)"),
    "pitch_range_mm": (
        lambda v: (
            isinstance(v, list) and len(v) == 2 and all(map(is_number, v)) and 0 < v[0] <= v[1]
        ),
        "[low, high] in mm with 0 < low <= high",
    ),
    "goal_reward": (is_number, "a finite number"),
    "distance_weight": (is_number, "a finite number"),
    "shear_weight": (is_number, "a finite number"),
}


def task_ids() -> list[str]:
    return sorted(k for k in gym.registry if k.startswith(TASK_ID_PREFIX))


def task_parameters(env_id: str) -> dict:
    """The keywords of the task's constructor and their defaults (``render_mode`` aside)."""
    creator = load_env_creator(gym.spec(env_id).entry_point)
    return {
        name: p.default
        for name, p in inspect.signature(creator).parameters.items()
        if name not in RECIPE_SET_KWARGS and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }


def task_kwargs(env_cfg: DictConfig) -> dict:
    """The keywords of ``env.kwargs`` that the task ``env.id`` takes.

    ``env.kwargs`` lists every task's keywords, so that ``env.kwargs.slope_deg=14`` is a plain
    override; the others' (at their defaults, :func:`task_kwargs_problems`) are left out.
    """
    own = task_parameters(env_cfg.id)
    given = OmegaConf.to_container(env_cfg.kwargs, resolve=True)
    return {key: value for key, value in given.items() if key in own}


def task_kwargs_problems(env_cfg: DictConfig) -> list[str]:
    """``env.kwargs`` entries out of range, or set for a task that does not take them."""
    if env_cfg.id not in gym.registry:
        return [f"env.id={env_cfg.id!r}: must be one of {task_ids()}"]
    own = task_parameters(env_cfg.id)
    others = {}
    for env_id in task_ids():
        for key, default in task_parameters(env_id).items():
            others.setdefault(key, default)
    problems = []
    for key, value in OmegaConf.to_container(env_cfg.kwargs, resolve=True).items():
        test, meaning = TASK_KWARG_RULES.get(key, (lambda v: True, ""))
        if key not in own:
            default = others.get(key, inspect.Parameter.empty)
            as_default = list(default) if isinstance(default, tuple) else default
            if value != as_default:
                problems.append(
                    f"env.kwargs.{key}={value!r}: not a keyword of {env_cfg.id} (its keywords: "
                    f"{', '.join(own)})"
                )
        elif not test(value):
            problems.append(f"env.kwargs.{key}={value!r}: must be {meaning}")
    return problems


def check_config(cfg: DictConfig, rules: dict) -> None:
    """Refuse a config whose values are out of range: ``rules`` maps a key to (test, meaning)."""
    if cfg.env.id not in gym.registry:
        names = [t.removeprefix(TASK_ID_PREFIX).removesuffix("-v0") for t in task_ids()]
        raise SystemExit(
            f"config error: env.name={cfg.env.name!r} (env.id={cfg.env.id!r}): must be one of "
            f"{names}"
        )
    problems = []
    for key, (test, meaning) in rules.items():
        value = OmegaConf.select(cfg, key)
        ok = False
        try:
            ok = bool(test(value))
        except TypeError:
            pass
        if not ok:
            problems.append(f"{key}={value!r}: must be {meaning}")
    problems += task_kwargs_problems(cfg.env)
    if problems:
        raise SystemExit("config error: " + "; ".join(problems))


def warn_if_all_random(cfg: DictConfig, random_key: str, learner: str) -> None:
    """Warn when every episode of the run acts at random: ``collector.episodes`` at most
    ``random_key``'s count, so that the learner never acts."""
    episodes, random_episodes = cfg.collector.episodes, OmegaConf.select(cfg, random_key)
    if 0 < episodes <= random_episodes:
        warnings.warn(
            f"collector.episodes={episodes} <= {random_key}={random_episodes}: every episode "
            f"of this run acts at random and the {learner} never acts; run more than "
            f"{random_episodes} episodes, or lower {random_key}",
            stacklevel=2,
        )
