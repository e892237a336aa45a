"""The hardware path, run with a recording for the sensor and ScrewNut for the robot."""

from __future__ import annotations

import os
import threading
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from torchrl_airl.hardware import (
    GelSightSource,
    RealScrewEnv,
    RobotError,
    RobotInterface,
    RobotTimeoutError,
    Ros2ScrewRobot,
    SafetyLimits,
    SensorError,
    SensorWarning,
    make_real_screw_env,
)
from torchrl_airl.tactile import TruncatedVideoWarning

tactile_airl_envs = pytest.importorskip("tactile_airl_envs.screw_robot")
SimulatedScrewRobot = tactile_airl_envs.SimulatedScrewRobot

RECORDING = Path(__file__).resolve().parents[2] / "shared/data/gelsight_mini/press_and_slide.avi"
needs_recording = pytest.mark.skipif(not RECORDING.is_file(), reason=f"{RECORDING} is absent")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def child_processes() -> set[int]:
    """Live children of this process. Compare before and after: earlier tests in the same pytest run
    may leave long-lived helpers (multiprocessing's resource tracker after a ParallelEnv)."""
    me, children = os.getpid(), set()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == me:
                        children.add(int(entry))
            except (OSError, IndexError, ValueError):
                continue
    return children


def make_env(limits=None, **kwargs):
    source = GelSightSource(RECORDING, loop=True)
    source.capture_reference()  # frames 0-9: no contact
    return RealScrewEnv(SimulatedScrewRobot(seed=0), source, limits=limits, **kwargs)


# --- GelSightSource --------------------------------------------------------------------------
@needs_recording
def test_file_source_reference_depth_and_release():
    before = open_fds()
    with GelSightSource(RECORDING) as source:
        assert source.fps == 25.0 and source.frame_shape == (240, 320, 3)
        reference = source.capture_reference(10)
        frames = [source.read() for _ in range(120)]
        assert [f.index for f in frames[:2]] == [10, 11]
        assert frames[1].timestamp_s == pytest.approx(11 / 25.0)
        free = float(source.depth(frames[20].rgb).sum())  # frame 30: no contact
        pressed = float(source.depth(frames[90].rgb).sum())  # frame 100: pressed
        assert reference.dtype == np.uint8
        assert pressed > 50 * max(free, 1.0)
        assert source.stats == {"frames": 130, "read_failures": 0, "stale": 0, "dropped": 0}
    assert source.closed and open_fds() == before
    with pytest.raises(SensorError, match="closed"):
        source.read()


@needs_recording
def test_file_end_without_loop_and_resize():
    with GelSightSource(RECORDING, image_size=64, crop=(0, 0, 320, 240)) as source:
        assert source.frame_shape == (64, 64, 3)
        assert source.mm_per_px == pytest.approx(0.0625 * 320 / 64)
        for _ in range(219):
            source.read()
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # the whole file, as its header announces: no warning
            with pytest.raises(SensorError, match="end of .* after 219 frames"):
                source.read()


@needs_recording
def test_a_truncated_file_warns_at_its_end_with_both_frame_counts(tmp_path):
    # The first 20 kB of the recording: its header announces 219 frames, 22 decode.
    truncated = tmp_path / "truncated.avi"
    truncated.write_bytes(RECORDING.read_bytes()[:20_000])
    with GelSightSource(truncated) as source:
        for _ in range(22):
            source.read()
        with pytest.warns(TruncatedVideoWarning, match="truncated.avi: decoded 22 frames, .* 219"):
            with pytest.raises(SensorError, match="end of .* after 22 frames"):
                source.read()


@needs_recording
@pytest.mark.parametrize(
    "crop",
    [
        (0, 0, 0, 0),
        (0, 0, 320, 0),
        (10, 10, -5, 20),
        (-1, 0, 10, 10),
        (0, 0, 320),
        "mini",
        (0.5, 0, 10, 10),
        (True, 0, 10, 10),
        7,
    ],
)
def test_a_malformed_crop_is_named(crop):
    with pytest.raises(ValueError, match=r"crop must be .*\(x, y, width, height\): 4 integers"):
        GelSightSource(RECORDING, crop=crop)


@needs_recording
def test_a_crop_window_of_integers_is_taken_as_given():
    with GelSightSource(RECORDING, crop=[np.int64(40), 20, 100, 60]) as source:
        assert source.crop == (40, 20, 100, 60) and source.frame_shape == (60, 100, 3)


def test_missing_or_unreadable_video_and_missing_camera(tmp_path):
    before, children = open_fds(), child_processes()
    with pytest.raises(FileNotFoundError, match="video file not found"):
        GelSightSource(tmp_path / "nope.avi")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video" * 100)
    with pytest.raises(ValueError, match="junk.avi"):
        GelSightSource(junk)
    with pytest.raises(SensorError, match="no camera at index 99"):
        GelSightSource(99)
    with pytest.raises(ValueError, match="camera index"):
        GelSightSource(-1)
    assert open_fds() == before and child_processes() <= children


class FakeCapture:
    """A cv2.VideoCapture stand-in scripted frame by frame: arrays, "fail", or "same"."""

    def __init__(self, script, fps=25.0, delay_s=0.0):
        self.script, self.fps, self.delay_s = list(script), fps, delay_s
        self.t_ms, self.last, self.released = 0.0, None, False

    def isOpened(self):  # noqa: N802 (cv2's name)
        return not self.released

    def read(self):
        time.sleep(self.delay_s)
        if not self.script:
            return False, None
        item = self.script.pop(0)
        if isinstance(item, str) and item == "fail":
            return False, None
        if isinstance(item, tuple):  # (frame, gap in frame periods)
            item, gap = item
            self.t_ms += 1e3 * (gap - 1) / self.fps
        self.t_ms += 1e3 / self.fps
        self.last = self.last if isinstance(item, str) else item
        return True, self.last.copy()

    def get(self, prop):
        return {cv2.CAP_PROP_POS_MSEC: self.t_ms, cv2.CAP_PROP_FPS: self.fps}.get(prop, 0.0)

    def release(self):
        self.released = True


def noise(seed, size=(24, 32, 3)):
    return np.random.default_rng(seed).integers(0, 255, size, dtype=np.uint8)


def test_stale_dropped_and_failed_frames_are_counted_and_warned():
    script = [noise(0), noise(1), "same", noise(2), (noise(3), 4), "fail", noise(4)]
    source = GelSightSource(FakeCapture(script), fps=25.0)
    with pytest.warns(SensorWarning) as record:
        indices = [source.read().index for _ in range(4)]
    messages = " | ".join(str(w.message) for w in record)
    assert indices == [0, 1, 2, 3]
    assert "stale" in messages and "3 frame(s) dropped" in messages and "read failed" in messages
    # The slot of the stale frame brought no new frame either: 1 + 3 dropped.
    assert source.stats == {"frames": 4, "read_failures": 1, "stale": 1, "dropped": 4}
    source.close()
    assert source._capture is None


def test_too_many_failures_or_stale_frames_raise():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SensorWarning)
        failing = GelSightSource(FakeCapture([noise(0)] + ["fail"] * 5), max_consecutive_failures=3)
        with pytest.raises(SensorError, match="3 failed reads in a row"):
            failing.read()
        frozen = GelSightSource(
            FakeCapture([noise(0), noise(1)] + ["same"] * 5), max_consecutive_stale=4
        )
        frozen.read()
        with pytest.raises(SensorError, match="4 identical frames in a row"):
            frozen.read()
        gap = GelSightSource(FakeCapture([noise(0), noise(1), (noise(2), 50)]))
        gap.read()
        with pytest.raises(SensorError, match="no frame for 2.00 s"):
            gap.read()
    for s in (failing, frozen, gap):
        s.close()


def test_threaded_source_returns_fresh_frames_and_joins_its_thread():
    threads = threading.active_count()
    frames = [noise(k) for k in range(40)]
    with GelSightSource(FakeCapture(frames, delay_s=0.01), threaded=True, read_timeout_s=0.5) as s:
        a = s.read()
        b = s.read()
        assert b.index > a.index
        assert threading.active_count() == threads + 1
        with (
            pytest.warns(SensorWarning, match="read failed"),
            pytest.raises(SensorError, match="failed reads in a row|no frame within"),
        ):
            while True:  # the script ends: the reader sees failures, read() reports them
                s.read()
    assert threading.active_count() == threads


# --- RealScrewEnv ----------------------------------------------------------------------------
def test_simulated_robot_implements_the_protocol():
    robot = SimulatedScrewRobot(seed=0)
    assert isinstance(robot, RobotInterface)
    robot.reset_to_start()
    with pytest.raises(ValueError, match="exceeds the simulated actuator"):
        robot.send_increment(1.0)
    robot.stop()
    with pytest.raises(RuntimeError, match="stopped"):
        robot.send_increment(0.1)
    robot.close()


def test_real_screw_env_declares_the_parts_and_touch_of_the_simulated_task():
    # The library may not import envs/, so RealScrewEnv writes ScrewNut's declarations again:
    # the recipes' settings for ScrewNut must name the same parts on the hardware.
    from tactile_airl_envs.screw import ScrewNutEnv

    for name in ("state_parts", "part_groups", "tactile_features"):
        assert getattr(RealScrewEnv, name) == getattr(ScrewNutEnv, name), name


@needs_recording
def test_real_screw_env_passes_check_env_and_releases_everything():
    before = open_fds()
    env = make_env()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["state"].tolist() == [0.0, 0.0] and obs["tactile_rgb"].shape == (64, 64, 3)
    obs, reward, terminated, truncated, info = env.step(np.array([0.55], np.float32))
    assert obs["state"][0] == pytest.approx(0.1) and obs["state"][1] == pytest.approx(0.33)
    assert reward == pytest.approx(info["reward_shear"] + info["reward_seated"])
    env.close()
    assert env.source.closed and open_fds() == before


@needs_recording
def test_reward_follows_the_recording_and_the_nut_seats():
    env = make_env()
    env.reset(seed=0)
    rewards, infos = [], []
    for _ in range(80):
        _, r, terminated, truncated, info = env.step(np.array([0.55], np.float32))
        rewards.append(r)
        infos.append(info)
        if terminated or truncated:
            break
    # Frames 10-50 of the recording are free of contact, 60 on pressed: the entropy follows.
    # Step t shows frame t + 10 (after the 10 reference frames).
    assert len(rewards) > 56, "the nut seated before the recording's contact"
    assert max(abs(r) for r in rewards[:35]) < 0.5 and min(rewards[55:]) < -1.0
    assert (terminated or truncated) and infos[-1]["descent_mm"] == pytest.approx(
        0.1 * len(rewards)
    )
    assert infos[-1]["stop_reason"] is None
    env.close()


@needs_recording
def test_action_limits_and_bad_actions():
    env = make_env(limits=SafetyLimits(angle_limits_rad=(-1.0, 1.0)))
    env.reset(seed=0)
    for _ in range(3):
        obs, *_, info = env.step(np.array([5.0], np.float32))  # clipped to 0.6 rad, then limit
    assert obs["state"][1] == pytest.approx(1.0) and info["action_limited"]
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    env.close()


@needs_recording
def test_excessive_shear_stops_the_robot_and_terminates():
    env = make_env(limits=SafetyLimits(max_shear_mm=0.05))
    env.reset(seed=0)
    for _ in range(80):
        _, _, terminated, truncated, info = env.step(np.array([0.6], np.float32))
        if terminated or truncated:
            break
    assert terminated and info["stop_reason"] == "shear" and info["shear_mm"] > 0.05
    assert env.robot.stop_calls == 1 and env.robot.stopped
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.array([0.0], np.float32))
    env.reset()  # usable again after a safety stop
    env.close()


@needs_recording
def test_wall_clock_limit_stops_the_robot_and_truncates():
    env = make_env(limits=SafetyLimits(max_episode_s=0.05))
    env.reset(seed=0)
    time.sleep(0.06)
    _, _, terminated, truncated, info = env.step(np.array([0.6], np.float32))
    assert truncated and not terminated and info["stop_reason"] == "time_limit"
    assert env.robot.stopped
    env.close()


class HangingRobot(SimulatedScrewRobot):
    """Stops answering send_increment after ``answers`` calls, until ``release`` is set."""

    def __init__(self, answers=2):
        super().__init__(seed=0)
        self.answers, self.release = answers, threading.Event()

    def send_increment(self, rotation_rad):
        if self.answers == 0:
            self.release.wait()
            raise ConnectionError("link lost")
        self.answers -= 1
        super().send_increment(rotation_rad)


@needs_recording
def test_robot_that_stops_answering_raises_and_leaks_nothing():
    fds, threads, children = open_fds(), threading.active_count(), child_processes()
    source = GelSightSource(RECORDING)
    source.capture_reference()
    robot = HangingRobot(answers=2)
    env = RealScrewEnv(robot, source, limits=SafetyLimits(robot_timeout_s=0.2))
    env.reset(seed=0)
    env.step(np.array([0.5], np.float32))
    env.step(np.array([0.5], np.float32))
    t0 = time.monotonic()
    with pytest.raises(RobotTimeoutError, match=r"send_increment did not answer within 0.2 s"):
        env.step(np.array([0.5], np.float32))
    assert time.monotonic() - t0 < 2.0
    assert robot.stopped and source.closed  # stopped, and the sensor released at once
    assert open_fds() == fds and child_processes() <= children
    with pytest.raises(RobotError, match="unusable after a robot failure"):
        env.reset()
    # The abandoned call is a daemon thread; it ends as soon as the robot's call returns.
    robot.release.set()
    deadline = time.monotonic() + 2.0
    while threading.active_count() > threads and time.monotonic() < deadline:
        time.sleep(0.01)
    assert threading.active_count() == threads
    env.close()
    robot.close()


class FailingRobot(SimulatedScrewRobot):
    def read_state(self):
        raise ConnectionError("controller rebooted")


@needs_recording
def test_robot_call_that_fails_raises_a_robot_error():
    env = RealScrewEnv(FailingRobot(seed=0), GelSightSource(RECORDING))
    env.source.capture_reference()
    env.reset(seed=0)
    with pytest.raises(RobotError, match="robot.read_state failed: ConnectionError"):
        env.step(np.array([0.1], np.float32))
    assert env.source.closed and env.robot.stopped


def test_env_rejects_non_robots_and_sources_without_reference(tmp_path):
    with pytest.raises(TypeError, match="missing"):
        RealScrewEnv(object(), None)


@needs_recording
def test_reset_needs_a_no_contact_reference():
    env = RealScrewEnv(SimulatedScrewRobot(seed=0), GelSightSource(RECORDING))
    with pytest.raises(SensorError, match="capture_reference"):
        env.reset()
    env.close()


@needs_recording
def test_registered_id_builds_from_plain_values_as_a_recipe_config_would():
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    fds = open_fds()
    kwargs = {
        "robot": "tactile_airl_envs.screw_robot:SimulatedScrewRobot",
        "robot_kwargs": {"seed": 0},
        "sensor": str(RECORDING),
        "sensor_kwargs": {"loop": True},
        "limits": {"max_shear_mm": 0.5, "angle_limits_rad": [-20.0, 20.0]},
    }
    env = GymEnv("torchrl_airl.hardware:TactileAIRL/RealScrew-v0", **kwargs)
    assert env._env.spec.max_episode_steps == 80
    assert env._env.unwrapped.limits.angle_limits_rad == (-20.0, 20.0)
    check_env_specs(env, seed=0)
    assert env.rollout(100).shape == (80,)  # the registered TimeLimit: ScrewNut's 80 steps
    env.close()
    assert open_fds() == fds
    with pytest.raises(ValueError, match="'module:Class'"):
        make_real_screw_env("SimulatedScrewRobot", str(RECORDING))
    with pytest.raises(FileNotFoundError):
        make_real_screw_env(SimulatedScrewRobot(seed=0), "missing.avi")
    assert open_fds() == fds


def test_ros2_adaptor_explains_a_missing_rclpy():
    try:
        import rclpy  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="rclpy.*source /opt/ros/humble/setup.bash"):
            Ros2ScrewRobot(state_topic="/s", command_topic="/c")
    else:
        pytest.skip("ROS 2 is installed: the adaptor needs a robot-side node to test against")


# --- the AIRL loop on the hardware path --------------------------------------------------------
@needs_recording
def test_short_airl_episode_on_the_hardware_path():
    from torchrl.envs import CatTensors, GymWrapper, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from torchrl_airl.feef import FEEF
    from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, WorldModel
    from torchrl_airl.objectives import WorldModelLoss
    from torchrl_airl.planners import FEEFPlanner
    from torchrl_airl.trainers import fit_world_model
    from torchrl_airl.transforms import TactileFeatures

    torch.manual_seed(0)
    env = TransformedEnv(
        GymWrapper(make_env()),
        TactileFeatures(features=("sigma", "h_x", "h_y")),
    )
    # GymWrapper names the Dict entry "state" "observation" (TorchRL's convention).
    env.append_transform(
        CatTensors(["observation", "tactile_features"], "model_observation", del_keys=False)
    )
    check_env_specs(env, seed=0)
    # Random exploration (the paper's first episodes), then fit the world model on it.
    data = env.rollout(30, break_when_any_done=False)
    model = ProbabilisticEnsemble(5, 1, ensemble_size=3, hidden_size=32)
    reward_model = RewardModel(5, 1, hidden_size=32)
    loss = WorldModelLoss(model, reward_model)
    loss.set_keys(observation="model_observation", next_observation=("next", "model_observation"))
    fit = fit_world_model(
        loss,
        data.select("model_observation", "action", "next").reshape(-1),
        max_epochs=3,
        generator=torch.Generator().manual_seed(0),
    )
    assert fit["steps"] > 0
    planner = FEEFPlanner(
        WorldModel(model, reward_model),
        FEEF(reward_scale=1.0, expl_scale=0.1),
        env.action_spec,
        planning_horizon=3,
        optim_steps=2,
        num_candidates=16,
        top_k=4,
        seed=0,
        observation_key="model_observation",
    )
    episode = env.rollout(10, planner)
    actions = episode["action"]
    assert actions.shape == (10, 1) and bool((actions.abs() <= 1).all())
    assert torch.isfinite(episode["next", "reward"]).all()
    assert torch.isfinite(episode["feef_info_gain"]).all()
    env.close()


@needs_recording
def test_sparse_reward_keeps_only_the_seated_term():
    env = make_env(reward_type="sparse")
    env.reset(seed=0)
    for _ in range(70):  # into the recording's contact: the dense term would be about -2
        _, reward, terminated, truncated, info = env.step(np.array([0.5], np.float32))
        assert reward == info["reward_seated"] and info["reward_shear"] == 0.0
        if terminated or truncated:
            break
    assert info["h_descent"] > 1.0
    with pytest.raises(ValueError, match="reward_type"):
        make_env(reward_type="shaped")
    env.close()
