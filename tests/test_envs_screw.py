"""Tests of the ScrewNut surrogate (issue 3)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tactile_airl_envs  # noqa: F401  (registers the ids)
from tactile_airl_envs.screw import DESCENT_PER_STEP_MM, ROTATION_SCALE_RAD
from torchrl_airl.tactile import track_markers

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
        check_env(env.unwrapped, skip_render_check=False)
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


def test_render_and_image_size():
    env = gym.make(ENV_ID, image_size=48, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs["tactile_rgb"].shape == (48, 48, 3)
    assert obs["tactile_depth"].max() == pytest.approx(1.0, abs=0.05)  # the 1 mm grip
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.std() > 10
    env.close()
