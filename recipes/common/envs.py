"""The env both recipes build, so that they compare fairly: :func:`make_env`.

``GymEnv(id)`` (with the action repeat), the :class:`~torchrl_airl.transforms.TactileFeatures`
transform, concatenation of the state and the tactile features into ``observation``, the
:class:`~torchrl_airl.transforms.RelativePosition` of object and tool, a fixed affine
normalisation of it, and the images dropped so that replay buffers hold vectors only.
"""

from __future__ import annotations

import math

import gymnasium as gym
import torch
from omegaconf import DictConfig, ListConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.data import Binary, Composite
from torchrl.envs import (
    CatTensors,
    Compose,
    DoubleToFloat,
    ExcludeTransform,
    GymEnv,
    InitTracker,
    ObservationNorm,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.gym_like import BaseInfoDictReader

import tactile_airl_envs  # noqa: F401  (registers the TactileAIRL/* ids)
from recipes.common.checks import task_kwargs
from torchrl_airl.envs import StateLayout
from torchrl_airl.modules import DerivedFeatures, GoalFrame
from torchrl_airl.symmetry import Reflection
from torchrl_airl.tactile import COLUMN_FLIP_CENTRES, FEATURE_NORMALIZATION
from torchrl_airl.transforms import ActionRepeat, RelativePosition, TactileFeatures

# Floor of the state normalisation scale: a coordinate that a random rollout barely moves (the
# object's velocity before any contact) would otherwise be divided by ~0.
STATE_SCALE_FLOOR = 0.05
TACTILE_POOLS = ("last", "max")
# Random episodes, on their own seed stream, that the state's normalisation is measured on.
STATS_EPISODES = 10
# The parts make_env appends after the task's state: the tactile features (each also by its
# own name, mu_x, sigma, ...) and the object-minus-tool differences (env.relative_position).
TOUCH_PART = "touch"
RELATIVE_PART = "object_minus_tool"
# ``env.tactile_features: task``: the features the task declares (its ``tactile_features``).
TASK_FEATURES = "task"


def tactile_feature_names(cfg: DictConfig, env: gym.Env | None = None) -> list[str]:
    """``env.tactile_features`` as names: a list as given, or ``task``'s, the features the
    task ``env`` declares (its ``tactile_features``: the paper's for each task)."""
    features = cfg.tactile_features
    if features == TASK_FEATURES:
        if env is None:
            raise ValueError("env.tactile_features=task is read off the env: pass it")
        declared = getattr(env.unwrapped, "tactile_features", None)
        if declared is None:
            raise ValueError(
                f"env.tactile_features=task: {cfg.id} declares no tactile_features; list the "
                f"features instead, from {sorted(FEATURE_NORMALIZATION)}"
            )
        return list(declared)
    if isinstance(features, str):
        raise ValueError(
            f"env.tactile_features must be a list of features or {TASK_FEATURES!r}, got "
            f"{features!r}"
        )
    return list(features)


class SuccessReader(BaseInfoDictReader):
    """Reads the task's ``info["is_success"]`` (a Python bool) into an ``is_success`` entry."""

    def __call__(self, info_dict, tensordict):
        success = bool(info_dict.get("is_success", False))
        return tensordict.set("is_success", torch.tensor([success]))

    @property
    def info_spec(self):
        return Composite({"is_success": Binary(1, shape=(1,), dtype=torch.bool)}, shape=())


def tactile_pool(cfg: DictConfig) -> str:
    """``env.tactile_pool``: ``"last"`` (the decision instant's touch) or ``"max"``."""
    if cfg.tactile_pool not in TACTILE_POOLS:
        pool = cfg.tactile_pool
        raise ValueError(f"env.tactile_pool must be one of {TACTILE_POOLS}, got {pool!r}")
    return cfg.tactile_pool


def make_base_env(cfg: DictConfig, from_pixels: bool = False) -> GymEnv:
    """The Gymnasium task as a TorchRL env, with ``is_success`` read.

    ``env.kwargs`` lists every task's constructor keywords; the task gets its own
    (:func:`~recipes.common.checks.task_kwargs`). It repeats each action ``env.action_repeat``
    times itself unless the touch is pooled over the repeated steps (``env.tactile_pool=max``):
    :func:`make_env` then repeats with :class:`~torchrl_airl.transforms.ActionRepeat`.
    """
    kwargs = task_kwargs(cfg)
    if from_pixels:
        kwargs["render_mode"] = "rgb_array"
    env = GymEnv(
        cfg.id,
        frame_skip=cfg.action_repeat if tactile_pool(cfg) == "last" else 1,
        from_pixels=from_pixels,
        pixels_only=False,
        **kwargs,
    )
    env.set_info_dict_reader(SuccessReader())
    return env


def make_env(
    cfg: DictConfig,
    seed: int,
    obs_loc: torch.Tensor | None = None,
    obs_scale: torch.Tensor | None = None,
    from_pixels: bool = False,
) -> TransformedEnv:
    """``GymEnv`` + tactile features + ``observation`` = [state, tactile features], normalised.

    ``obs_loc``/``obs_scale`` fix the normalisation; when omitted they are measured with
    :func:`observation_stats` (and should then be saved with the run, see the recipes).
    """
    base = make_base_env(cfg, from_pixels=from_pixels)
    features = tuple(tactile_feature_names(cfg, base._env))
    transforms = []
    if tactile_pool(cfg) == "max":
        transforms.append(ActionRepeat(cfg.action_repeat, pool={"tactile_depth": "max"}))
    # TorchRL's GymEnv reads a Dict observation's "state" entry as "observation".
    in_keys = ["observation"]
    if features:
        # A real sensor's depth proxy drifts without contact: below min_sigma it is no contact.
        transforms.append(TactileFeatures(features=features, min_sigma=cfg.tactile_min_sigma))
        in_keys.append("tactile_features")
    transforms += [
        CatTensors(in_keys=in_keys, out_key="observation", del_keys=False),
        ExcludeTransform(
            "tactile_depth", "tactile_rgb", *(["tactile_features"] if features else [])
        ),
    ]
    pairs = relative_pairs(cfg, StateLayout.from_env(base._env))
    if pairs:
        transforms.append(RelativePosition(pairs))
    transforms += [
        DoubleToFloat(),
        RewardSum(),
        StepCounter(),
        InitTracker(),  # `is_init` restarts the planner's warm start at each episode
    ]
    env = TransformedEnv(base, Compose(*transforms))
    if obs_loc is None or obs_scale is None:
        obs_loc, obs_scale = observation_stats(env, cfg, seed)
    env.append_transform(
        ObservationNorm(loc=obs_loc, scale=obs_scale, in_keys=["observation"], standard_normal=True)
    )
    env.set_seed(seed)
    return env


def make_collector(env, policy, frames_per_episode: int) -> Collector:
    """One batch = one episode: the collector resets at each batch, so batches align with them."""
    return Collector(
        env, policy, frames_per_batch=frames_per_episode, total_frames=-1, reset_at_each_iter=True
    )


def observation_stats(
    env: TransformedEnv, cfg: DictConfig, seed: int, episodes: int = STATS_EPISODES
):
    """Location and scale of ``observation``: the state's measured on random rollouts, the
    tactile features' nominal (:data:`torchrl_airl.tactile.FEATURE_NORMALIZATION`: random
    actions rarely touch, and the measured spread would be about zero)."""
    env.set_seed(seed + 10_000)  # its own stream: the run's episodes stay those of `seed`
    with torch.no_grad():
        data = torch.cat(
            [env.rollout(10_000, break_when_any_done=True)["observation"] for _ in range(episodes)]
        )
    features = tuple(tactile_feature_names(cfg, env.base_env._env))
    n_state = data.shape[-1] - len(features) - len(relative_position_pairs(env))
    loc = data.mean(0)
    scale = data.std(0).clamp_min(STATE_SCALE_FLOOR)
    for i, name in enumerate(features):
        loc[n_state + i], scale[n_state + i] = FEATURE_NORMALIZATION[name]
    return loc, scale


def relative_position_transform(env: TransformedEnv) -> RelativePosition | None:
    """:func:`make_env`'s :class:`RelativePosition`, ``None`` without one."""
    return next((t for t in env.transform if isinstance(t, RelativePosition)), None)


def relative_position_pairs(env: TransformedEnv) -> list[tuple[int, int]]:
    """The ``(a, b)`` pairs of :func:`make_env`'s :class:`RelativePosition` (none without it)."""
    relative = relative_position_transform(env)
    return [tuple(pair) for pair in relative.pairs] if relative is not None else []


def relative_position_features(env: TransformedEnv) -> DerivedFeatures | None:
    """The env's :class:`RelativePosition` columns as an affine map of its normalised
    ``observation`` (``None`` without them), for the world model's imagined rollouts."""
    relative = relative_position_transform(env)
    if relative is None:
        return None
    norm = next(t for t in env.transform if isinstance(t, ObservationNorm))
    return relative.derived_features(norm.loc, norm.scale)


def goal_frame_refusal(name: str, goal, pairs) -> str | None:
    """Why a task cannot give the value its :class:`~torchrl_airl.modules.GoalFrame`, or
    ``None``: it needs a ``goal_position`` and its object's and tool's plane positions (two
    ``env.relative_position`` pairs)."""
    if goal is not None and len(pairs) == 2:
        return None
    return (
        "value.features=goal_frame needs a task that declares a goal_position and the plane "
        f"positions of its object and tool (env.relative_position, two pairs); {name} declares "
        f"{'no goal_position' if goal is None else 'a goal_position'} and {len(pairs)} "
        "relative pair(s). Use value.features=dims on it"
    )


def check_goal_frame(cfg: DictConfig) -> None:
    """:func:`goal_frame_refusal` for the task ``env.id`` (``cfg`` is ``env``), read from a
    bare instance before anything is built: a refusal is a config error (``SystemExit``)."""
    env = gym.make(cfg.id, **task_kwargs(cfg))
    try:
        task = env.unwrapped
        pairs = relative_pairs(cfg, StateLayout.from_env(env)) or []
        refusal = goal_frame_refusal(
            type(task).__name__, getattr(task, "goal_position", None), pairs
        )
    finally:
        env.close()
    if refusal:
        raise SystemExit(f"config error: {refusal}")


def goal_frame(env: TransformedEnv) -> GoalFrame:
    """The value's :class:`~torchrl_airl.modules.GoalFrame` on :func:`make_env`'s normalised
    ``observation``: the object and tool of the task's ``relative`` positions and the
    ``goal_position`` the task declares (:func:`goal_frame_refusal` else)."""
    task = env.base_env._env.unwrapped
    goal = getattr(task, "goal_position", None)
    pairs = relative_position_pairs(env)
    refusal = goal_frame_refusal(type(task).__name__, goal, pairs)
    if refusal:
        raise ValueError(refusal)
    norm = next(t for t in env.transform if isinstance(t, ObservationNorm))
    return GoalFrame(
        env.observation_spec["observation"].shape[-1],
        object_dims=[a for a, _ in pairs],
        tool_dims=[b for _, b in pairs],
        goal=torch.as_tensor(goal, dtype=torch.float32),
        loc=norm.loc.detach().cpu(),
        scale=norm.scale.detach().cpu(),
    )


def observation_reflection(
    cfg: DictConfig, env: TransformedEnv, probability: float
) -> Reflection | None:
    """The task's mirror symmetry on :func:`make_env`'s raw observation, ``None`` if it has none.

    The Gymnasium env declares it (``mirror_symmetry``: the state entries and actions that
    change sign, and whether the tactile images' columns reverse); this maps it onto
    ``[state, tactile features, relative positions]``. A relative position ``x_a - x_b``
    changes sign when both of its entries do.
    """
    mirror = getattr(env.base_env._env.unwrapped, "mirror_symmetry", None)
    if not mirror:
        return None
    state = set(mirror["state"])
    dims, centres = sorted(state), [0.0] * len(state)
    state_dim = env.base_env.observation_spec["observation"].shape[-1]
    features = tactile_feature_names(cfg, env.base_env._env)
    if mirror.get("tactile_columns"):
        for i, name in enumerate(features):
            if name in COLUMN_FLIP_CENTRES:
                dims.append(state_dim + i)
                centres.append(COLUMN_FLIP_CENTRES[name])
    for k, (a, b) in enumerate(relative_position_pairs(env)):
        if a in state and b in state:
            dims.append(state_dim + len(features) + k)
            centres.append(0.0)
        elif a in state or b in state:
            raise ValueError(
                f"relative_position ({a}, {b}): one entry changes sign under the task's mirror "
                "and the other does not, so their difference has no mirror image"
            )
    return Reflection(dims, centres, mirror["action"], probability=probability)


def state_layout(cfg: DictConfig) -> tuple[StateLayout, list[str]]:
    """The named parts and groups the task ``env.id`` declares for its state (``state_parts``
    and ``part_groups``, or the entries of a Dict observation), and ``env.tactile_features`` as
    names, read from a bare instance that is closed again."""
    env = gym.make(cfg.id, **task_kwargs(cfg))
    try:
        return StateLayout.from_env(env), tactile_feature_names(cfg, env)
    finally:
        env.close()


def relative_pairs(cfg: DictConfig, layout: StateLayout) -> list[list[int]] | None:
    """``env.relative_position`` as ``(a, b)`` index pairs of ``x_a - x_b``.

    Given as two parts, ``[object_position, tool_position]``, of one width (their entries
    paired in order), as a group of two such parts that the task declares (``[relative]``; an
    empty group: none), or as index pairs ``[[6, 0], [7, 1]]``.
    """
    rel = cfg.relative_position
    if not rel:
        return None
    rel = OmegaConf.to_container(rel) if isinstance(rel, ListConfig) else list(rel)
    if len(rel) == 1 and isinstance(rel[0], str):  # a group of the two parts: [relative]
        rel = list(layout.parts_of(rel[0], "env.relative_position"))
        if not rel:  # the task relates none
            return None
    if all(isinstance(x, (list, tuple)) for x in rel):
        pairs = [layout.indices(list(pair), "env.relative_position") for pair in rel]
        if any(len(pair) != 2 for pair in pairs):
            raise ValueError(f"env.relative_position: each pair needs two entries, got {rel}")
        return pairs
    if len(rel) != 2:
        raise ValueError(
            "env.relative_position names two parts (the object's, then the tool's position) or "
            f"lists index pairs, got {rel}"
        )
    a, b = (layout.indices(x, "env.relative_position") for x in rel)
    if len(a) != len(b):
        raise ValueError(
            f"env.relative_position: {rel[0]!r} has {len(a)} entries and {rel[1]!r} {len(b)}"
        )
    return [[i, j] for i, j in zip(a, b, strict=True)]


def observation_layout(cfg: DictConfig, layout: StateLayout) -> StateLayout:
    """:func:`make_env`'s ``observation``: the state's parts, then ``touch`` (and each tactile
    feature by name), then ``object_minus_tool``, for a resolved ``env.relative_position``."""
    features = tactile_feature_names(cfg)
    if features:
        layout = layout.append(TOUCH_PART, len(features), members=features)
    else:  # settings that name the touch mean none of it
        layout = layout.with_group(TOUCH_PART, ())
    if cfg.relative_position:
        layout = layout.append(RELATIVE_PART, len(cfg.relative_position))
    else:
        layout = layout.with_group(RELATIVE_PART, ())
    return layout


def resolve_parts(
    cfg: DictConfig, keys: tuple[str, ...] = (), exact: tuple[str, ...] = ()
) -> StateLayout:
    """Replace part names by indices in ``env.relative_position`` and in each of ``keys``
    (dotted config keys of observation-feature lists), in place; returns the observation's
    layout.

    Each list may mix part names (``[object, touch]``), the groups the task declares
    (``[reward]``) and indices; a part the task does not declare, or an index outside the
    observation, is refused naming the key and the parts the task declares, before anything
    is built. ``env.tactile_features: task`` becomes the task's list. A list of every feature
    in order is saved as null, which says the same for each of ``keys``; the lists of
    ``exact`` (where null means something else) are kept as given.
    """
    state, cfg.env.tactile_features = state_layout(cfg.env)
    pairs = relative_pairs(cfg.env, state)
    cfg.env.relative_position = pairs
    layout = observation_layout(cfg.env, state)
    for key in (*keys, *exact):
        value = OmegaConf.select(cfg, key)
        if value is not None:
            indices = layout.indices(list(value), key)
            everything = key not in exact and indices == list(range(layout.size))
            OmegaConf.update(cfg, key, None if everything else indices, merge=False)
    return layout


def resolve_config_parts(
    cfg: DictConfig, keys: tuple[str, ...] = (), exact: tuple[str, ...] = ()
) -> StateLayout:
    """:func:`resolve_parts` for a recipe's config: a part the task lacks, or an index outside
    its observation, is a config error (``SystemExit``, naming the key and the task's parts),
    so that the recipe stops before anything is built and leaves no run folder."""
    try:
        return resolve_parts(cfg, keys, exact)
    except ValueError as error:
        raise SystemExit(f"config error: {error}") from None


def episode_frames(env, action_repeat: int) -> int:
    """Decisions per episode: the task's time limit over the action repeat."""
    return math.ceil(env.base_env._env.spec.max_episode_steps / action_repeat)
