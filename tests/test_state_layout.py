"""Named state parts: an env declares them, the learner's choices name them, bad names are
refused naming the parts the env declares (torchrl_airl.envs.StateLayout)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.wrappers import FlattenObservation
from torchrl.envs import GymWrapper

from torchrl_airl.envs import StateLayout
from torchrl_airl.feef import FEEF
from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, WorldModel
from torchrl_airl.planners import FEEFPlanner


class PushDot(gym.Env):
    """A tool dot pushes an object dot along a plane: a Dict observation of named Boxes.

    The tool moves by 0.1 * action; the object, when the tool is within 0.1, moves with it.
    Reward: minus the object's distance to (1, 0).
    """

    def __init__(self):
        box = spaces.Box(-5.0, 5.0, (2,), np.float32)
        self.observation_space = spaces.Dict({"tool": box, "object": box, "goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self):
        return {"tool": self.tool.copy(), "object": self.object.copy(), "goal": self.goal}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.tool = np.zeros(2, np.float32)
        self.object = np.array([0.05, 0.0], np.float32)
        self.goal = np.array([1.0, 0.0], np.float32)
        return self._obs(), {}

    def step(self, action):
        step = 0.1 * np.clip(np.asarray(action, np.float32), -1, 1)
        touching = np.linalg.norm(self.object - self.tool) < 0.1
        self.tool = self.tool + step
        if touching:
            self.object = self.object + step
        reward = -float(np.linalg.norm(self.object - self.goal))
        return self._obs(), reward, False, False, {}


class DeclaredBox(gym.Env):
    """A Box observation whose parts the env declares with ``state_parts``."""

    state_parts = {"tool": (0, 1), "object": (2, 3), "object_x": (2,)}
    observation_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)


class GroupedBox(DeclaredBox):
    """A Box observation with groups: roles that a learner's settings name for any task."""

    part_groups = {"reward": ("object",), "contact": ("reward", "touch"), "relative": ()}


def test_groups_stand_for_the_parts_they_name_resolved_when_asked_for():
    layout = StateLayout.from_env(GroupedBox())
    assert layout.indices(["reward"]) == [2, 3]
    assert layout.indices(["relative", "tool"]) == [0, 1]  # an empty group: no entries
    with pytest.raises(
        ValueError,
        match=r"'touch' \(through the group 'contact'\).*"
        r"contact = \[reward, touch\]",
    ):
        layout.indices(["contact"], "planner.info_gain_dims")
    # a group may name what a pipeline appends after the state, and groups of groups resolve
    layout = layout.append("touch", 2, members=["mu_x", "sigma"])
    assert layout.indices(["contact"]) == [2, 3, 4, 5]
    assert layout.parts_of("contact") == ("object", "touch")
    assert StateLayout({"a": 0}, 1).with_group("touch", ()).indices(["touch", "a"]) == [0]


@pytest.mark.parametrize(
    "groups, match",
    [
        ({"tool": ("object",)}, "has the name of a part"),
        ({"g": (0,)}, "must list parts by name"),
        ({"": ("tool",)}, "non-empty string"),
    ],
)
def test_a_malformed_group_is_refused(groups, match):
    with pytest.raises(ValueError, match=match):
        StateLayout({"tool": (0,), "object": (1,)}, 2, groups=groups)


def test_a_group_that_names_itself_is_refused():
    layout = StateLayout({"a": 0}, 1, groups={"g": ("h",), "h": ("g",)})
    with pytest.raises(ValueError, match="names itself"):
        layout.indices(["g"])


def test_a_dict_observation_names_its_parts_by_its_keys_in_the_flattened_order():
    env = PushDot()
    layout = StateLayout.from_env(env)
    flat = FlattenObservation(env)
    obs, _ = flat.reset(seed=0)
    raw, _ = env.reset(seed=0)
    for name in ("tool", "object", "goal"):
        np.testing.assert_array_equal(obs[list(layout[name])], raw[name])
    assert layout.size == flat.observation_space.shape[0] == 6


def test_a_box_observation_takes_the_envs_declared_parts_and_overlapping_groups():
    layout = StateLayout.from_env(DeclaredBox())
    assert layout.indices(["object"]) == [2, 3]
    assert layout.indices(["object_x", "tool"]) == [2, 0, 1]
    assert layout.indices(["object", "object_x"]) == [2, 3]  # a group and its member: once
    bare = StateLayout.from_env(
        gym.make("Pendulum-v1")
    )  # declares none: indices only, checked against the size
    assert len(bare) == 0 and bare.indices([2, 0]) == [2, 0]


def test_appended_features_are_parts_and_each_member_too():
    layout = StateLayout.from_env(DeclaredBox()).append("touch", 3, members=["mu_x", "mu_y", "s"])
    assert layout["touch"] == (4, 5, 6) and layout["mu_y"] == (5,) and layout.size == 7
    with pytest.raises(ValueError, match="already"):
        layout.append("touch", 1)


def test_a_part_the_env_lacks_is_refused_naming_it_and_the_declared_parts():
    layout = StateLayout.from_env(PushDot())
    with pytest.raises(ValueError) as error:
        layout.indices(["object", "ball"], "planner.info_gain_dims")
    message = str(error.value)
    assert "planner.info_gain_dims" in message and "'ball'" in message
    # Gymnasium's Dict orders its keys, and FlattenObservation concatenates in that order.
    for declared in ("goal [0, 1]", "object [2, 3]", "tool [4, 5]"):
        assert declared in message


@pytest.mark.parametrize("bad", [6, -1])
def test_an_index_outside_the_state_is_refused_naming_the_declared_parts(bad):
    layout = StateLayout.from_env(PushDot())
    with pytest.raises(ValueError, match=rf"index {bad}, outside the 6-entry.*tool \[4, 5\]"):
        layout.indices([bad], "world_model.reward_input_dims")


@pytest.mark.parametrize(
    "parts, match",
    [
        ({"tool": ()}, "no indices"),
        ({"tool": (0, 9)}, "outside"),
        ({"tool": (0.5,)}, "not an integer"),
        ({"": (0,)}, "non-empty"),
    ],
)
def test_a_malformed_declaration_is_refused(parts, match):
    with pytest.raises(ValueError, match=match):
        StateLayout(parts, size=4)
    with pytest.raises(ValueError, match="neither"):
        StateLayout({"a": (0,)}, 1).indices([True])


def test_a_dict_entry_that_is_not_a_flat_box_is_refused():
    class Images(gym.Env):
        observation_space = spaces.Dict({"pixels": spaces.Box(0, 255, (4, 4, 3), np.uint8)})

    with pytest.raises(ValueError, match="'pixels'.*1-D Box"):
        StateLayout.from_env(Images())


def test_the_learner_reads_the_parts_it_names_from_an_env_of_another_package():
    # The env knows nothing of the library; the choices name its parts: the reward model reads
    # the object, the information gain is measured on the object only.
    torch.manual_seed(0)
    raw = PushDot()
    layout = StateLayout.from_env(raw)
    env = GymWrapper(FlattenObservation(raw))
    obs_dim, action_dim = layout.size, env.action_spec.shape[-1]
    ensemble = ProbabilisticEnsemble(obs_dim, action_dim, ensemble_size=3, hidden_size=16)
    reward = RewardModel(obs_dim, action_dim, input_dims=layout.indices(["object"]), hidden_size=16)
    feef = FEEF(info_gain_dims=layout.indices(["object"], "info_gain_dims"))
    planner = FEEFPlanner(
        WorldModel(ensemble, reward),
        feef,
        env.action_spec,
        planning_horizon=3,
        num_candidates=16,
        optim_steps=2,
        top_k=4,
        seed=0,
    )
    data = env.rollout(4, planner)
    assert data["action"].shape == (4, action_dim)
    assert torch.isfinite(data["feef_value"]).all()
    assert reward.input_dims == [2, 3] and feef.info_gain_dims == [2, 3]


def test_the_recipe_refuses_a_part_the_task_lacks_before_anything_is_built():
    from hydra import compose, initialize_config_module

    from recipes.airl.train import PART_KEYS
    from recipes.common.envs import resolve_parts

    def config(*overrides):
        with initialize_config_module("recipes.airl", version_base="1.3"):
            return compose("config", overrides=list(overrides))

    cfg = config("env.name=PushBox", "planner.info_gain_dims=[object,touch,object_minus_tool]")
    layout = resolve_parts(cfg, PART_KEYS)
    assert cfg.planner.info_gain_dims == list(range(6, 16))  # the box's yaw at 10 included
    assert cfg.value.input_dims == [6, 7, 14, 15] and cfg.world_model.reward_input_dims == [6, 7]
    assert cfg.env.relative_position == [[6, 0], [7, 1]]
    assert layout["object_minus_tool"] == (14, 15)
    with pytest.raises(ValueError, match=r"planner.info_gain_dims names a part 'ball'.*object \["):
        resolve_parts(config("planner.info_gain_dims=[ball]"), PART_KEYS)
    with pytest.raises(ValueError, match=r"value.input_dims names index 15, outside the 15"):
        resolve_parts(config("value.input_dims=[15]"), PART_KEYS)
    with pytest.raises(ValueError, match=r"relative_position names a part 'nut'.*descent"):
        resolve_parts(config("env.name=ScrewNut", "env.relative_position=[nut,tool]"), ())
