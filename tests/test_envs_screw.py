"""Tests of the ScrewNut surrogate."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tactile_airl_envs  # noqa: F401  (registers the ids)
from torchrl_airl.hardware.screw_task import DESCENT_PER_STEP_MM, ROTATION_SCALE_RAD
from torchrl_airl.tactile import track_markers
from torchrl_airl.wrappers import TactileFeaturesObservation

ENV_ID = "TactileAIRL/ScrewNut-v0"


def matched_action(env) -> np.ndarray:
    """The rotation that keeps the nut level with the tool: needs the hidden pitch."""
    pitch = env.unwrapped.pitch_mm
    return np.array([2 * np.pi * DESCENT_PER_STEP_MM / pitch / ROTATION_SCALE_RAD], np.float32)


def episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    total, done, steps = 0.0, False, []
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(env))
        assert reward == pytest.approx(info["reward_shear"] + info["reward_seated"])
        steps.append((obs, info))
        total += reward
        done = terminated or truncated
    return total, info, steps


@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_check_env(reward_type):
    env = gym.make(ENV_ID, reward_type=reward_type, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # The descent and the angle have no bound of their own (as in Gymnasium's MuJoCo envs):
        # the checker's two "probably too low/high" hints are expected, nothing else is.
        unbounded = r".*Box observation space m\w+ value is -?infinity"
        warnings.filterwarnings("ignore", message=unbounded)
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_state_stays_in_its_space_beyond_the_registered_steps():
    env = gym.make(ENV_ID, max_episode_steps=120)
    obs, _ = env.reset(seed=0)
    for _ in range(120):  # never seats: the nut is not turned
        obs, *_ = env.step(np.zeros(1, np.float32))
        assert env.observation_space.contains(obs), obs["state"]
    assert obs["state"][0] > 80 * DESCENT_PER_STEP_MM
    env.close()


def test_torchrl_check_env_specs():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(ENV_ID)
    check_env_specs(env, seed=0)
    env.close()


def test_matched_rotation_seats_the_nut_without_shear():
    env = gym.make(ENV_ID)
    total, info, _ = episode(env, matched_action, seed=0)
    assert info["is_success"] and abs(info["shear_mm"]) < 1e-6
    assert total == pytest.approx(1.0)  # no shear entropy, one seating bonus
    env.close()


def test_mismatch_shears_along_the_descent_axis_and_costs_reward():
    env = gym.make(ENV_ID)
    total, info, steps = episode(env, lambda e: np.zeros(1, np.float32), seed=0)
    assert not info["is_success"] and total < -10.0
    ref = env.unwrapped.features.reference
    _, flow = track_markers(ref, steps[10][0]["tactile_rgb"])
    # the tool runs ahead of (below) the nut: the gel is dragged up the image, not sideways
    assert flow[:, 1].min() < -1.0
    assert np.abs(flow[:, 0]).max() < 0.3
    env.close()


def test_pitch_is_drawn_per_episode_and_hidden():
    env = gym.make(ENV_ID)
    pitches = set()
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        assert 1.5 <= info["pitch_mm"] <= 2.0
        pitches.add(round(info["pitch_mm"], 6))
        np.testing.assert_array_equal(obs["state"], [0.0, 0.0])
    assert len(pitches) == 5
    env.close()


def test_determinism_and_bad_actions():
    env_a, env_b = gym.make(ENV_ID), gym.make(ENV_ID)
    actions = np.random.default_rng(0).uniform(-1, 1, (20, 1)).astype(np.float32)
    for env in (env_a, env_b):
        env.reset(seed=3)
    for a in actions:
        oa, ob = env_a.step(a)[0], env_b.step(a)[0]
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
    with pytest.raises(ValueError, match="finite"):
        env_a.unwrapped.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="shape"):
        env_a.unwrapped.step(np.zeros(3))
    env_a.close()
    env_b.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"shear_weight": float("nan")}, "shear_weight must be finite"),
        ({"goal_reward": float("inf")}, "goal_reward must be finite"),
        ({"goal_reward": None}, "goal_reward must be a finite number"),
        ({"pitch_range_mm": (1.5, float("inf"))}, "pitch_range_mm must be finite"),
        ({"pitch_range_mm": (2.0, 1.5)}, "pitch_range_mm"),
    ],
)
def test_bad_kwargs_raise_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, **kwargs)


def test_a_closed_env_says_so_and_closing_twice_is_harmless():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    env.close()
    env.close()
    for use in (lambda: env.reset(seed=0), lambda: env.step(np.zeros(1)), env.render):
        with pytest.raises(RuntimeError, match="ScrewNutEnv is closed"):
            use()


def test_render_and_image_size():
    env = gym.make(ENV_ID, image_size=48, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs["tactile_rgb"].shape == (48, 48, 3)
    assert obs["tactile_depth"].max() == pytest.approx(1.0, abs=0.05)  # the 1 mm grip
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.std() > 10
    env.close()


def test_the_entropy_cannot_tell_ahead_from_behind_and_the_signed_shear_can():
    env = TactileFeaturesObservation(gym.make(ENV_ID), features=("h_y", "shear_y"))
    features = {}
    for action in (0.0, 1.0):  # the tool ahead of the nut; the nut ahead of the tool
        env.reset(seed=0)
        for _ in range(6):
            obs, *_, info = env.step(np.array([action], np.float32))
        features[action] = obs["tactile_features"]
        assert abs(info["shear_mm"]) > 0.4
    (h_ahead, shear_ahead), (h_behind, shear_behind) = features[0.0], features[1.0]
    assert h_ahead > 1.0 and h_ahead == pytest.approx(h_behind, rel=0.05)
    # the gel dragged up the image (tool ahead) or down it (nut ahead)
    assert shear_ahead < -0.3 and shear_behind > 0.3
    env.close()


def test_feedback_on_the_signed_shear_alone_seats_the_nut_for_any_pitch():
    # A proportional controller that knows neither pitch nor state: the task is solvable from
    # touch when the touch keeps the shear's sign.
    env = TactileFeaturesObservation(gym.make(ENV_ID), features=("shear_y",))
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            action = 0.6 - obs["tactile_features"]  # gel dragged up: turn faster
            obs, _, terminated, truncated, info = env.step(np.clip(action, -1, 1))
            done = terminated or truncated
        assert info["is_success"], info
    env.close()
