"""Tests of the simulated push tasks: API conformance, determinism, bad input, leaks,
and a scripted push that must solve the task."""

from __future__ import annotations

import gc
import importlib.util
import os
import warnings

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env

import tactile_airl_envs  # noqa: F401  (registers the ids)
from tactile_airl_envs.push import BALL_RADIUS
from tactile_airl_envs.scripted import OBJECT_HALF_SIZE as HALF_SIZE
from tactile_airl_envs.scripted import ScriptedPusher

PUSH_IDS = ["TactileAIRL/PushBall-v0", "TactileAIRL/PushBox-v0"]


def run_scripted(env, seed: int, repeat: int = 1, held: int | None = None, start_y=None):
    """One scripted episode, each action held for ``repeat`` steps by a pusher told it is held
    for ``held`` (default ``repeat``); returns per-step (obs, reward, info)."""
    pusher = ScriptedPusher(HALF_SIZE[env.spec.id], steps_per_action=held or repeat)
    obs, info = env.reset(seed=seed, options=None if start_y is None else {"start_y": start_y})
    pusher.reset()
    steps = [(obs, 0.0, info)]
    done = False
    while not done:
        action = pusher(obs)
        for _ in range(repeat):
            obs, reward, terminated, truncated, info = env.step(action)
            steps.append((obs, reward, info))
            done = terminated or truncated
            if done:
                break
    return steps


@pytest.mark.parametrize("env_id", PUSH_IDS)
@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_check_env(env_id, reward_type):
    env = gym.make(env_id, reward_type=reward_type, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning is a failure
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_torchrl_check_env_specs(env_id):
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(env_id)
    check_env_specs(env, seed=0)
    env.close()


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_observation_layout(env_id):
    env = gym.make(env_id, image_size=(32, 48))
    obs, info = env.reset(seed=1)
    n_state = 11 if "Box" in env_id else 10
    assert obs["state"].shape == (n_state,) and obs["state"].dtype == np.float32
    assert obs["tactile_depth"].shape == (32, 48) and obs["tactile_depth"].dtype == np.float32
    assert obs["tactile_rgb"].shape == (32, 48, 3) and obs["tactile_rgb"].dtype == np.uint8
    s = obs["state"]
    np.testing.assert_allclose(s[[0, 6]], [0.25, 0.32], atol=2e-3)  # start x of pad and object
    assert abs(s[1] - s[7]) < 2e-3 and abs(s[7]) <= 0.4  # one shared start y
    np.testing.assert_allclose(info["ee_position"], s[:2], atol=1e-6)
    np.testing.assert_allclose(info["object_position"], s[6:8], atol=1e-6)
    np.testing.assert_allclose(info["goal_position"], [0.6, 0.0])
    env.close()


@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_reward_is_sum_of_terms(reward_type):
    env = gym.make("TactileAIRL/PushBall-v0", reward_type=reward_type)
    steps = run_scripted(env, seed=0)
    for _, reward, info in steps[1:]:
        assert reward == pytest.approx(info["reward_goal"] + info["reward_distance"])
        d = np.linalg.norm(info["object_position"] - info["goal_position"])
        expected_dist = -d if reward_type == "dense" else 0.0
        assert info["reward_distance"] == pytest.approx(expected_dist, abs=1e-6)
        assert info["reward_goal"] == float(info["is_success"])
    assert any(info["is_success"] for _, _, info in steps)
    env.close()


def test_scripted_push_moves_object_up_and_touch_only_in_contact():
    env = gym.make("TactileAIRL/PushBall-v0")
    steps = run_scripted(env, seed=4)
    xs = np.array([info["object_position"][0] for _, _, info in steps])
    assert xs[-1] - xs[0] > 0.2, "the ball should travel up the slope"
    assert steps[-1][2]["is_success"]
    touched = [info["in_contact"] for _, _, info in steps]
    nonzero = [obs["tactile_depth"].max() > 0 for obs, _, _ in steps]
    ref = steps[0][0]["tactile_rgb"]
    rgb_changed = [not np.array_equal(obs["tactile_rgb"], ref) for obs, _, _ in steps]
    assert any(nonzero), "pushing must show on the gel"
    assert not any(n and not t for n, t in zip(nonzero, touched, strict=True))
    assert not any(c and not t for c, t in zip(rgb_changed, touched, strict=True))
    assert not touched[0] and not nonzero[0]
    env.close()


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_scripted_push_short(env_id):
    env = gym.make(env_id)
    successes = [run_scripted(env, seed)[-1][2]["is_success"] for seed in (0, 1)]
    assert all(successes)
    env.close()


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_scripted_push_at_the_recipes_action_repeat_solves_far_starts(env_id):
    """Held for 4 steps, as the recipes act, the pusher told so solves the starts furthest to
    the side; the same actions computed for one step overshoot and fail. A far start is then
    within reach of a learner acting at that rate."""
    env = gym.make(env_id, reward_type="sparse")
    starts = (-0.4, -0.3, 0.33, 0.4)
    told = [run_scripted(env, 0, repeat=4, start_y=y)[-1][2]["is_success"] for y in starts]
    assert all(told), told
    untold = [run_scripted(env, 0, 4, held=1, start_y=y)[-1][2]["is_success"] for y in starts]
    assert not any(untold), untold
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_scripted_push_at_four_steps_per_action_over_the_lateral_starts(env_id):
    """Every lateral start from -0.4 to 0.4 m in steps of 2 cm, each action held 4 steps: the
    pusher told so solves at least 40 of the 41 (docs/envs.md)."""
    env = gym.make(env_id, reward_type="sparse")
    starts = np.round(np.linspace(-0.4, 0.4, 41), 3)
    solved = [run_scripted(env, 0, 4, start_y=float(y))[-1][2]["is_success"] for y in starts]
    failed = [float(y) for y, ok in zip(starts, solved, strict=True) if not ok]
    assert len(failed) <= 1, f"{41 - len(failed)} of 41; failed at {failed}"
    env.close()


def test_scripted_pusher_refuses_a_bad_hold():
    with pytest.raises(ValueError, match="steps_per_action must be an int >= 1, got 0"):
        ScriptedPusher(BALL_RADIUS, steps_per_action=0)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_scripted_push_success_rate(env_id):
    env = gym.make(env_id)
    successes = []
    for seed in range(60):
        successes.append(run_scripted(env, seed)[-1][2]["is_success"])
    assert np.mean(successes) >= 0.95, f"{np.mean(successes):.2f}"
    env.close()


def _rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        out.append(env.step(a)[0])
    return out


def _assert_same(a, b):
    for oa, ob in zip(a, b, strict=True):
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_determinism(env_id):
    # a push that touches the object, then random actions
    push = [np.array([1.0, 0.0, 0.0], np.float32)] * 8
    rand = list(np.random.default_rng(0).uniform(-1, 1, (12, 3)).astype(np.float32))
    actions = push + rand
    env_a, env_b = gym.make(env_id), gym.make(env_id)
    first = _rollout(env_a, 7, actions)
    assert any(o["tactile_depth"].max() > 0 for o in first)
    _assert_same(first, _rollout(env_b, 7, actions))
    _rollout(env_a, 3, rand)  # another episode in between must not change the next one
    _assert_same(first, _rollout(env_a, 7, actions))
    env_a.close()
    env_b.close()


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([np.nan, 0.0, 0.0]), "finite"),
        (np.array([0.0, np.inf, 0.0]), "finite"),
        (np.zeros(2), "shape"),
        (np.zeros((1, 3)), "shape"),
    ],
)
def test_bad_actions_raise(action, match):
    env = gym.make("TactileAIRL/PushBall-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    env.close()


def test_out_of_range_actions_clip():
    env = gym.make("TactileAIRL/PushBall-v0")
    big = _rollout(env, 0, [np.array([5.0, -3.0, 2.0])] * 3)
    unit = _rollout(env, 0, [np.array([1.0, -1.0, 1.0])] * 3)
    _assert_same(big, unit)
    env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"reward_type": "shaped"}, "reward_type"),
        ({"image_size": 4}, "image_size"),
        ({"object_mass": 0}, "object_mass must be positive"),
        ({"object_mass": float("inf")}, "object_mass must be finite"),
        ({"goal_reward": float("nan")}, "goal_reward must be finite"),
        ({"distance_weight": float("-inf")}, "distance_weight must be finite"),
        ({"distance_weight": "heavy"}, "distance_weight must be a finite number"),
        ({"slope_deg": float("nan")}, "slope_deg must be finite"),
        ({"slope_deg": 90.0}, r"slope_deg must lie in \[2, 20\] degrees"),
        ({"slope_deg": 0.0}, r"slope_deg must lie in \[2, 20\] degrees"),
        ({"slope_deg": -10.0}, r"slope_deg must lie in \[2, 20\] degrees"),
    ],
)
def test_bad_kwargs_raise_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TactileAIRL/PushBall-v0", **kwargs)


@pytest.mark.parametrize("slope_deg", [2.0, 20.0])
def test_the_ends_of_the_slope_range_are_accepted(slope_deg):
    # Both ends were measured: every IK grid pose within 2 mm, the object at rest until pushed.
    env = gym.make("TactileAIRL/PushBox-v0", slope_deg=slope_deg)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(3, np.float32))
    assert env.observation_space.contains(obs)
    np.testing.assert_allclose(obs["state"][6], 0.32, atol=2e-3)  # the box has not slid
    env.close()


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_a_closed_env_says_so_and_closing_twice_is_harmless(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    env.close()
    env.close()
    name = env.unwrapped.__class__.__name__
    for use in (lambda: env.reset(seed=0), lambda: env.step(np.zeros(3)), env.render):
        with pytest.raises(RuntimeError, match=f"{name} is closed"):
            use()


def test_kwargs_take_effect():
    env = gym.make("TactileAIRL/PushBox-v0", slope_deg=5.0, object_mass=0.2).unwrapped
    env.reset(seed=0)
    assert p.getDynamicsInfo(env.object, -1, physicsClientId=env._client)[0] == pytest.approx(0.2)
    assert env.frame.ex[2] == pytest.approx(np.sin(np.deg2rad(5.0)))
    env.close()


def test_render_rgb_array():
    env = gym.make("TactileAIRL/PushBall-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 10
    env.close()


def _rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def test_make_close_does_not_leak():
    def cycle():
        env = gym.make("TactileAIRL/PushBall-v0")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        client = env.unwrapped._client
        env.close()
        return client

    for _ in range(20):  # warm-up: allocator pools, imports
        cycle()
    gc.collect()
    rss0 = _rss_mb()
    probe0 = p.connect(p.DIRECT)
    p.disconnect(probe0)
    for _ in range(200):
        assert not p.getConnectionInfo(cycle())["isConnected"]
    gc.collect()
    probe = p.connect(p.DIRECT)
    p.disconnect(probe)
    # PyBullet hands out the lowest free client slot: a leaked client would push it up. (The
    # tactile renderer's client goes back to a pool of at most 4 idle clients, by design.)
    assert probe == probe0
    assert _rss_mb() - rss0 < 30.0


@pytest.mark.skipif(importlib.util.find_spec("tacto") is not None, reason="tacto is installed")
def test_tacto_backend_missing_says_how_to_install():
    # The backend itself is tested in tests/test_envs_tacto.py (skipped without TACTO).
    with pytest.raises(ImportError, match="libosmesa6"):
        gym.make("TactileAIRL/PushBall-v0", tactile_backend="tacto")
    assert "float" not in np.__dict__  # no numpy shim when TACTO is not used


# Reflection about the slope's centre line y = 0: pad y, yaw, their rates, object y, its velocity.
MIRRORED_STATE = [1, 2, 4, 5, 7, 9]


def _column_centroid(depth: np.ndarray) -> float:
    """mu_x of torchrl_airl.tactile: the depth-weighted column, a fraction of the width."""
    columns = (np.arange(depth.shape[1]) + 0.5) / depth.shape[1]
    return float((depth.sum(0) * columns).sum() / depth.sum())


@pytest.mark.parametrize("env_id", PUSH_IDS)
def test_a_mirrored_start_and_mirrored_actions_give_the_mirrored_episode(env_id):
    # What torchrl_airl.symmetry.Reflection assumes of the push tasks (the recipe's
    # world_model.reflect). The UR5 is not mirror symmetric, so the object's path differs by
    # about a centimetre once pushed: as much as moving the start 15 cm along the same side.
    push = [np.array([1.0, 0.0, 0.0], np.float32)] * 8
    rand = list(np.random.default_rng(0).uniform(-1, 1, (12, 3)).astype(np.float32))
    flip = np.array([1.0, -1.0, -1.0], np.float32)
    env = gym.make(env_id)
    runs = []
    for y0, sign in ((0.25, 1.0), (-0.25, -1.0)):
        obs, _ = env.reset(seed=3, options={"start_y": y0})
        states, depths = [obs["state"]], [obs["tactile_depth"]]
        for a in push + rand:
            obs, *_ = env.step(a if sign > 0 else a * flip)
            states.append(obs["state"])
            depths.append(obs["tactile_depth"])
        runs.append((np.array(states), np.array(depths)))
    env.close()
    (right, right_depth), (left, left_depth) = runs
    mirrored = left.copy()
    mirrored[:, MIRRORED_STATE] *= -1
    np.testing.assert_allclose(mirrored[:, :6], right[:, :6], atol=1e-3)  # the pad, exactly
    np.testing.assert_allclose(mirrored[:4, 6:8], right[:4, 6:8], atol=1e-4)  # before contact
    assert np.abs(mirrored[:, 6:8] - right[:, 6:8]).max() < 0.02
    # The first touch comes within a step on both sides, at mirrored columns of the gel (its
    # columns run along the pad's lateral axis).
    touched = [
        [t for t, d in enumerate(depth) if d.max() > 0] for depth in (right_depth, left_depth)
    ]
    assert touched[0] and touched[1] and abs(touched[0][0] - touched[1][0]) <= 1
    assert _column_centroid(right_depth[touched[0][0]]) == pytest.approx(
        1 - _column_centroid(left_depth[touched[1][0]]), abs=0.05
    )


def test_start_y_option_sets_the_start_and_is_checked():
    env = gym.make("TactileAIRL/PushBall-v0")
    obs, _ = env.reset(seed=0, options={"start_y": -0.3})
    assert obs["state"][1] == pytest.approx(-0.3, abs=2e-3)
    assert obs["state"][7] == pytest.approx(-0.3, abs=1e-3)
    for bad in (0.41, float("nan")):
        with pytest.raises(ValueError, match="start_y"):
            env.reset(seed=0, options={"start_y": bad})
    env.close()
