"""Tests of the optional TACTO tactile backend.

Skipped unless TACTO 0.0.3 is installed (docs/envs.md, "TACTO backend"); run them with the
extra's environment, e.g. ``OMP_NUM_THREADS=1 .venv-tacto/bin/python -m pytest
tests/test_envs_tacto.py``.
"""

from __future__ import annotations

import gc
import os
import warnings
import xml.etree.ElementTree as ET

# OpenGL picks its platform at its first import: headless CPU rendering unless the user chose.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pybullet as p  # noqa: E402
import pytest  # noqa: E402

pytest.importorskip("tacto", reason="the optional TACTO backend is not installed")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

import tactile_airl_envs  # noqa: E402, F401  (registers the ids)
from tactile_airl_envs.push import BALL_RADIUS, BOX_SIDE  # noqa: E402
from tactile_airl_envs.robot import asset_path  # noqa: E402
from tactile_airl_envs.scripted import ScriptedPusher  # noqa: E402
from tactile_airl_envs.tactile_sensor import (  # noqa: E402
    CAMERA_DISTANCE_M,
    PAD_SIZE_M,
    TACTO_CONFIG,
    PybulletTactileSensor,
    TactoSensor,
)
from torchrl_airl.tactile import track_markers  # noqa: E402

BALL = {"object": ("sphere", BALL_RADIUS)}


def run_scripted(env, seed, half_size=BALL_RADIUS):
    pusher = ScriptedPusher(half_size)
    obs, info = env.reset(seed=seed)
    steps = [(obs, info)]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(pusher(obs))
        steps.append((obs, info))
        done = terminated or truncated
    return steps


def test_assets_match_the_simulated_objects_and_pad():
    ball = ET.parse(asset_path("tacto_ball.urdf"))
    box = ET.parse(asset_path("tacto_box.urdf"))
    assert float(ball.find("link/visual/geometry/sphere").get("radius")) == BALL_RADIUS
    sizes = [float(v) for v in box.find("link/visual/geometry/box").get("size").split()]
    assert sizes == [BOX_SIDE] * 3
    for urdf in ("tacto_ball.urdf", "tacto_box.urdf"):
        with open(asset_path(urdf)) as f:
            assert f.readline().strip() == '<?xml version="1.0"?>'  # what urdfpy reads
    conf = OmegaConf.load(asset_path(TACTO_CONFIG)).sensor
    cam = conf.camera[0]
    assert list(cam.position) == [-CAMERA_DISTANCE_M, 0, 0] and list(conf.gel.origin) == [0, 0, 0]
    field = 2 * CAMERA_DISTANCE_M * np.tan(np.deg2rad(cam.yfov) / 2)
    assert field == pytest.approx(PAD_SIZE_M, rel=1e-4)
    assert min(conf.gel.width, conf.gel.height) > PAD_SIZE_M  # the gel covers the whole image
    assert conf.noise.color.std == 0 and not conf.force.enable


@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_check_env(reward_type):
    env = gym.make(
        "TactileAIRL/PushBall-v0",
        reward_type=reward_type,
        tactile_backend="tacto",
        render_mode="rgb_array",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning is a failure
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_scripted_push_touch_only_in_contact():
    env = gym.make("TactileAIRL/PushBall-v0", tactile_backend="tacto")
    assert env.unwrapped.sensor.backend == "tacto"
    steps = run_scripted(env, seed=4)
    xs = np.array([info["object_position"][0] for _, info in steps])
    assert xs[-1] - xs[0] > 0.2 and steps[-1][1]["is_success"]
    touched = [info["in_contact"] for _, info in steps]
    nonzero = [obs["tactile_depth"].max() > 0 for obs, _ in steps]
    ref = steps[0][0]["tactile_rgb"]
    rgb_changed = [not np.array_equal(obs["tactile_rgb"], ref) for obs, _ in steps]
    assert sum(nonzero) >= 3, "pushing must show on the gel"
    assert not any(n and not t for n, t in zip(nonzero, touched, strict=True))
    assert not any(c and not t for c, t in zip(rgb_changed, touched, strict=True))
    assert not touched[0] and not nonzero[0]
    for obs, _ in steps:
        assert obs["tactile_depth"].shape == (64, 64) and obs["tactile_depth"].dtype == np.float32
        assert obs["tactile_rgb"].shape == (64, 64, 3) and obs["tactile_rgb"].dtype == np.uint8
        assert 0.0 <= obs["tactile_depth"].min() and obs["tactile_depth"].max() <= 3.0
    env.close()


def test_push_box_and_non_square_images():
    env = gym.make("TactileAIRL/PushBox-v0", tactile_backend="tacto", image_size=(32, 48))
    steps = run_scripted(env, seed=0, half_size=BOX_SIDE / 2)
    depths = [obs["tactile_depth"] for obs, _ in steps]
    assert all(d.shape == (32, 48) for d in depths)
    assert steps[-1][0]["tactile_rgb"].shape == (32, 48, 3)
    assert max(d.max() for d in depths) > 0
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


def test_determinism():
    push = [np.array([1.0, 0.0, 0.0], np.float32)] * 8
    rand = list(np.random.default_rng(0).uniform(-1, 1, (12, 3)).astype(np.float32))
    actions = push + rand
    env_a = gym.make("TactileAIRL/PushBall-v0", tactile_backend="tacto")
    env_b = gym.make("TactileAIRL/PushBall-v0", tactile_backend="tacto")
    first = _rollout(env_a, 7, actions)
    assert any(o["tactile_depth"].max() > 0 for o in first)
    _assert_same(first, _rollout(env_b, 7, actions))
    _rollout(env_a, 3, rand)  # another episode in between must not change the next one
    _assert_same(first, _rollout(env_a, 7, actions))
    env_a.close()
    env_b.close()


@pytest.mark.parametrize(
    "position",
    [(0.029, 0.005, 0.003), (0.0285, -0.004, -0.006), (0.028, 0.0, 0.0)],
    ids=["right-below", "left-above", "centre"],
)
def test_depth_agrees_with_pybullet_backend(position):
    """Same frames, same image axes, same millimetres: the ball pressed into the gel at a few
    poses in the pad frame gives the pybullet backend's indentation map."""
    pb, tc = PybulletTactileSensor((64, 64), BALL), TactoSensor((64, 64), BALL)
    poses = {"object": (position, (0.0, 0.0, 0.0, 1.0))}
    d_pb, _ = pb.render(poses)
    d_tc, _ = tc.render(poses)
    pb.close()
    tc.close()
    expected_mm = (BALL_RADIUS - position[0]) * 1e3
    assert d_tc.max() == pytest.approx(expected_mm, abs=0.05)
    rows, cols = np.indices(d_tc.shape)

    def centroid(d):  # of the cap within 0.1 mm of the deepest point, clear of the edges
        cap = d > d.max() - 0.1
        return np.array([rows[cap].mean(), cols[cap].mean()])

    # pixel centres: column j sits at y = (j + 0.5) * 22 mm / 64 - 11 mm
    px = PAD_SIZE_M / 64
    expected_rc = [position[2] / px + 31.5, position[1] / px + 31.5]
    np.testing.assert_allclose(centroid(d_tc), expected_rc, atol=0.5)
    np.testing.assert_allclose(centroid(d_tc), centroid(d_pb), atol=1.0)
    assert np.abs(d_tc - d_pb).mean() < 0.06  # icosphere facets against a fine mesh


def test_markers_measure_shear():
    tc = TactoSensor((64, 64), BALL)
    poses = {"object": ((0.0285, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))}
    d0, rgb0 = tc.render(poses, (0.0, 0.0))
    d1, rgb1 = tc.render(poses, (0.5, 0.0))  # 0.5 N of the ball on the gel along +columns
    idle_depth, idle_rgb = tc.idle()
    tc.close()
    np.testing.assert_array_equal(d0, d1)
    assert idle_depth.max() == 0 and not np.array_equal(idle_rgb, rgb0)
    _, flow = track_markers(rgb0, rgb1)
    assert len(flow) > 30
    moved = np.linalg.norm(flow, axis=1) > 0.5
    assert moved.sum() >= 4
    assert np.all(flow[moved, 0] > 0)  # dragged along +columns, as in the pybullet backend


def _rss_mb() -> float:
    with open(f"/proc/{os.getpid()}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def test_many_frames_do_not_grow_memory():
    """pyrender 0.1.45 under OSMesa compiled and kept two shader programs per frame (6 MB each
    time): the backend's renderer must reuse them."""
    tc = TactoSensor((64, 64), BALL)
    poses = {"object": ((0.029, 0.005, 0.003), (0.0, 0.0, 0.0, 1.0))}
    for _ in range(5):
        tc.render(poses)
    cache = tc._sensor.renderer.r._renderer._program_cache
    n_programs, rss0 = len(cache._program_cache), _rss_mb()
    for _ in range(200):
        tc.render(poses)
    assert len(cache._program_cache) == n_programs
    assert _rss_mb() - rss0 < 20.0
    tc.close()


def test_make_close_does_not_leak():
    def cycle():
        env = gym.make("TactileAIRL/PushBall-v0", tactile_backend="tacto")
        env.reset(seed=0)
        contact = False
        for _ in range(40):  # slowly into contact, so that the renderer draws the ball
            contact |= env.step(np.array([0.3, 0.0, 0.0]))[-1]["in_contact"]
            if contact:
                break
        assert contact
        clients = (env.unwrapped._client, env.unwrapped.sensor.client)
        env.close()
        return clients

    for _ in range(3):  # warm-up: imports, allocator pools
        cycle()
    gc.collect()
    rss0 = _rss_mb()
    probe0 = p.connect(p.DIRECT)
    p.disconnect(probe0)
    for _ in range(20):
        assert not any(p.getConnectionInfo(c)["isConnected"] for c in cycle())
    gc.collect()
    probe = p.connect(p.DIRECT)
    p.disconnect(probe)
    assert probe == probe0  # PyBullet hands out the lowest free slot: no client leaked
    assert _rss_mb() - rss0 < 40.0
