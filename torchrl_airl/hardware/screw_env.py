"""The screwing task on a robot with a GelSight: :class:`RealScrewEnv`, a Gymnasium env with
the observation, action and reward of the simulated ``TactileAIRL/ScrewNut-v0``, and
:func:`make_real_screw_env`, its builder from plain values (the entry point of
``TactileAIRL/RealScrew-v0``).

The paper's physical experiment (EXPERIMENTS, "Simulator and Physical Setting") tightened a nylon
nut with a KUKA iiwa7, a gripper and a GelSight Mini on ROS 2 Humble, with the negative entropy of
the gel's optical flow along the descent as the reward; an agent runs on this env or on ScrewNut
without code changes.

Example (ScrewNut's kinematics for the robot, a synthetic recording for the sensor):
    >>> import tempfile, pathlib
    >>> import cv2, numpy as np
    >>> from tactile_airl_envs.screw_robot import SimulatedScrewRobot
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "gel.avi"
    >>> writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (80, 60))
    >>> for k in range(30):
    ...     frame = np.full((60, 80, 3), 150 + k % 2, np.uint8)
    ...     for x in range(8, 80, 12):
    ...         for y in range(8, 60, 12):
    ...             _ = cv2.circle(frame, (x, y + k // 10), 2, (30, 30, 30), -1)
    ...     _ = writer.write(frame)
    >>> writer.release()
    >>> robot = SimulatedScrewRobot(seed=0)
    >>> env = make_real_screw_env(robot, str(path), sensor_kwargs={"loop": True})
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(np.array([0.5], np.float32))
    >>> [round(float(v), 2) for v in obs["state"]]  # descent (mm), angle (rad)
    [0.1, 0.3]
    >>> reward == info["reward_shear"] + info["reward_seated"]
    True
    >>> env.close()
"""

from __future__ import annotations

import importlib
import math
import time
import warnings

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torchrl_airl.hardware.gelsight import (
    REFERENCE_FRAMES,
    GelSightSource,
    SensorError,
    parse_image_size,
)
from torchrl_airl.hardware.robot import (
    RobotError,
    RobotInterface,
    RobotState,
    RobotTimeoutError,
    SafetyLimits,
    call_with_timeout,
)
from torchrl_airl.hardware.screw_task import EPISODE_STEPS, ROTATION_SCALE_RAD, SHEAR_PERCENTILE
from torchrl_airl.tactile import TactileFeatureExtractor, depth_from_rgb, flow_entropy

__all__ = ["REAL_SCREW_ID", "RealScrewEnv", "make_real_screw_env"]

REAL_SCREW_ID = "TactileAIRL/RealScrew-v0"


class RealScrewEnv(gym.Env):
    """Screw a nut with a real (or simulated) robot and a GelSight, as ScrewNut does in simulation.

    .. rubric:: Description

    Each step sends the rotation increment to the robot (which descends one fixed step), reads
    the robot's state and the first tactile frame after the motion, and rewards minus the flow
    entropy of the gel's markers along the descent axis, measured from the frame at reset (the
    nut gripped, no shear), with :class:`~torchrl_airl.tactile.TactileFeatureExtractor`, as in
    ``TactileAIRL/ScrewNut-v0`` and the paper. Frames are resized to ``image_size`` before
    anything is computed, so the features have ScrewNut's scale at its default 64 x 64.

    .. rubric:: Action Space

    ``Box(-1, 1, (1,), float32)``: rotation increment, ``rotation_scale_rad`` (0.6 rad, ScrewNut's)
    at 1.0. Out-of-range actions are clipped, and the increment is clipped again so that the
    cumulative angle stays in ``limits.angle_limits_rad`` (``info["action_limited"]``); NaN/inf or
    a wrong shape raise ``ValueError``.

    .. rubric:: Observation Space

    ScrewNut's keys: ``state`` ``Box(-inf, inf, (2,), float32)`` = (descent, mm; angle, rad) as
    the robot reads them (unbounded below too, unlike ScrewNut's descent); ``tactile_depth``
    ``Box(0, 3, (H, W), float32)``; ``tactile_rgb`` ``Box(0, 255, (H, W, 3), uint8)``. On
    hardware ``tactile_depth`` is the uncalibrated :func:`~torchrl_airl.tactile.depth_from_rgb`
    proxy against the source's no-contact reference (0 to about 1.7, zero without contact), not
    millimetres.

    .. rubric:: Rewards

    ``h``: entropy (nats) of the markers' flow along ``descent_axis`` ("y": image rows, as in
    ScrewNut).

    - ``reward_shear = -shear_weight * h`` (``reward_type="dense"``; 0 for "sparse")
    - ``reward_seated = goal_reward * state.success``
    - ``reward = reward_shear + reward_seated``

    ``info``: ``is_success``, ``descent_mm``, ``angle_rad``, ``shear_mm`` (estimated from the
    markers, see :class:`SafetyLimits`), ``h_descent``, the two reward terms, ``action_limited``,
    ``stop_reason`` (``None``, ``"shear"`` or ``"time_limit"``), ``frame_index``, ``sensor_stats``.

    .. rubric:: Episode End

    - Termination: the robot reports the nut seated; or the estimated shear exceeds
      ``limits.max_shear_mm`` (the robot is stopped first).
    - Truncation: ``max_episode_steps`` (80, ScrewNut's; ``None``: no limit of its own, as
      through ``gym.make``, where the registered ``TimeLimit`` counts); or
      ``limits.max_episode_s`` of wall clock (the robot is stopped first).
    - A robot call that fails or exceeds its timeout stops the robot (best effort), closes the
      env (the sensor is released) and raises :class:`RobotError` /
      :class:`RobotTimeoutError`; the env cannot be used again.

    .. rubric:: Arguments

    ==================  ==============  ==============  ============================
    Parameter           Type            Default         Description
    ==================  ==============  ==============  ============================
    robot               RobotInterface                  the robot
    source              GelSightSource                  with a no-contact reference
    reward_type         str             "dense"         "dense" or "sparse"
    image_size          int or (H, W)   64              observation images, pixels
    descent_axis        "x" or "y"      "y"             image axis along the bolt
    rotation_scale_rad  float           0.6             increment at action 1.0, rad
    shear_weight        float           1.0             weight of the entropy term
    goal_reward         float           1.0             reward when seated well
    max_episode_steps   int or None     80              truncation
    limits              SafetyLimits    SafetyLimits()  safety stops and timeouts
    owns_devices        bool            True            close() closes both devices
    ==================  ==============  ==============  ============================

    .. rubric:: Version History

    - v0: initial version.
    """

    metadata = {"render_modes": []}
    # ScrewNut's parts, groups and touch features (torchrl_airl.envs.StateLayout), so that the
    # recipes' settings for it name the same parts here.
    state_parts = {"tool": (0, 1), "descent": (0,), "angle": (1,)}
    part_groups = {"reward": ("tool", "touch"), "relative": ()}
    tactile_features = ("mu_x", "mu_y", "sigma", "h_x", "h_y")

    def __init__(
        self,
        robot: RobotInterface,
        source: GelSightSource,
        *,
        reward_type: str = "dense",
        image_size=64,
        descent_axis: str = "y",
        rotation_scale_rad: float = ROTATION_SCALE_RAD,
        shear_weight: float = 1.0,
        goal_reward: float = 1.0,
        max_episode_steps: int | None = EPISODE_STEPS,
        limits: SafetyLimits | None = None,
        owns_devices: bool = True,
    ):
        missing = [
            m
            for m in ("read_state", "send_increment", "reset_to_start", "stop")
            if not callable(getattr(robot, m, None))
        ]
        if missing:
            raise TypeError(f"robot does not implement RobotInterface: missing {missing}")
        if not isinstance(source, GelSightSource):
            raise TypeError(f"source must be a GelSightSource, got {type(source).__name__}")
        if reward_type not in ("dense", "sparse"):
            raise ValueError(f"reward_type must be 'dense' or 'sparse', got {reward_type!r}")
        if descent_axis not in ("x", "y"):
            raise ValueError(f"descent_axis must be 'x' or 'y', got {descent_axis!r}")
        if not rotation_scale_rad > 0:
            raise ValueError(f"rotation_scale_rad must be positive, got {rotation_scale_rad}")
        if max_episode_steps is not None and (
            int(max_episode_steps) != max_episode_steps or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps}"
            )
        self.robot, self.source = robot, source
        self.reward_type = reward_type
        self.image_size = parse_image_size(image_size, "image_size")
        self.descent_axis = descent_axis
        self._axis = 0 if descent_axis == "x" else 1
        self.rotation_scale_rad = float(rotation_scale_rad)
        self.shear_weight, self.goal_reward = float(shear_weight), float(goal_reward)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.limits = limits if limits is not None else SafetyLimits()
        self.owns_devices = owns_devices
        # Gel mm per observation pixel along the descent: the source's scale, resampled.
        src_h, src_w = source.frame_shape[:2]
        src_len = src_h if self._axis == 1 else src_w
        self._mm_per_px = source.mm_per_px * src_len / self.image_size[1 - self._axis]
        h, w = self.image_size
        self.observation_space = spaces.Dict(
            {
                "state": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "tactile_depth": spaces.Box(0.0, 3.0, (h, w), np.float32),
                "tactile_rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.features = TactileFeatureExtractor(features=("h_x", "h_y"))
        self._reference: np.ndarray | None = None
        self._needs_reset = True
        self._closed = False
        self._failure: str | None = None
        self._timed_out = False
        self._stats0: dict = {}
        self._t = 0
        self._t0 = 0.0

    # --- helpers ---------------------------------------------------------------------------
    def _robot(self, what: str, *args, timeout_s: float | None = None):
        timeout = self.limits.robot_timeout_s if timeout_s is None else timeout_s
        try:
            return call_with_timeout(what, getattr(self.robot, what), *args, timeout_s=timeout)
        except RobotError as err:
            self._failure = str(err)
            self._timed_out = isinstance(err, RobotTimeoutError)
            stop_err = None
            if what != "stop":
                try:
                    call_with_timeout(
                        "stop", self.robot.stop, timeout_s=self.limits.robot_timeout_s
                    )
                except RobotError as e:
                    stop_err = e
            self.close()
            if stop_err is not None:
                raise type(err)(f"{err}; stopping the robot failed too: {stop_err}") from err
            raise

    def _resize(self, rgb: np.ndarray) -> np.ndarray:
        if rgb.shape[:2] == self.image_size:
            return rgb
        return cv2.resize(rgb, self.image_size[::-1], interpolation=cv2.INTER_AREA)

    def _check_usable(self) -> None:
        if self._failure is not None:
            raise RobotError(f"RealScrewEnv is unusable after a robot failure: {self._failure}")
        if self._closed:
            raise RuntimeError("RealScrewEnv is closed")

    def _observation(self, state: RobotState, rgb: np.ndarray):
        depth = np.minimum(depth_from_rgb(self._reference, rgb), 3.0).astype(np.float32)
        vector = np.array([state.descent_mm, state.angle_rad], dtype=np.float32)
        return {"state": vector, "tactile_depth": depth, "tactile_rgb": rgb}

    def _info(self, state, frame, h, shear_mm, r_shear, r_seated, limited, stop_reason):
        return {
            "is_success": bool(state.success),
            "descent_mm": float(state.descent_mm),
            "angle_rad": float(state.angle_rad),
            "shear_mm": float(shear_mm),
            "h_descent": float(h),
            "reward_shear": float(r_shear),
            "reward_seated": float(r_seated),
            "action_limited": bool(limited),
            "stop_reason": stop_reason,
            "frame_index": frame.index,
            # Counted from the reset, so that replays of one recording give equal infos.
            "sensor_stats": {k: v - self._stats0.get(k, 0) for k, v in self.source.stats.items()},
        }

    # --- gym API -------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._check_usable()
        if self.source.reference is None:
            raise SensorError(
                "the GelSightSource has no no-contact reference: call source.capture_reference() "
                "with the gel free of contact (before gripping the nut)"
            )
        self._reference = self._resize(self.source.reference)
        if self.source.seekable:
            self.source.rewind()  # a recording replays from its start every episode
        state = self._robot("reset_to_start", timeout_s=self.limits.reset_timeout_s)
        frame = self.source.read()
        rgb = self._resize(frame.rgb)
        self.features.reset(rgb)  # the grip frame: flow is measured from here
        self._stats0 = dict(self.source.stats)
        self._t, self._t0 = 0, time.monotonic()
        self._angle = float(state.angle_rad)
        self._needs_reset = False
        return self._observation(state, rgb), self._info(
            state, frame, 0.0, 0.0, 0.0, 0.0, False, None
        )

    def step(self, action):
        self._check_usable()
        if self._needs_reset:
            raise RuntimeError("call reset() before step() (the episode ended or never started)")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()} (NaN or inf)")
        increment = float(np.clip(a[0], -1.0, 1.0)) * self.rotation_scale_rad
        lo, hi = self.limits.angle_limits_rad
        limited_increment = float(np.clip(self._angle + increment, lo, hi)) - self._angle
        limited = not math.isclose(limited_increment, increment, abs_tol=1e-12)
        self._robot("send_increment", limited_increment)
        state = self._robot("read_state")
        self._angle = float(state.angle_rad)
        self._t += 1
        frame = self.source.read()
        rgb = self._resize(frame.rgb)
        _, flow = self.features.flow(rgb)
        h = float(flow_entropy(flow)[self._axis])
        along = np.abs(flow[:, self._axis]) if len(flow) else np.zeros(1)
        shear_mm = float(np.percentile(along, SHEAR_PERCENTILE)) * self._mm_per_px
        r_shear = -self.shear_weight * h if self.reward_type == "dense" else 0.0
        r_seated = self.goal_reward * float(state.success)
        terminated, truncated, stop_reason = bool(state.seated), False, None
        if shear_mm > self.limits.max_shear_mm:
            terminated, stop_reason = True, "shear"
        elif time.monotonic() - self._t0 > self.limits.max_episode_s:
            truncated, stop_reason = True, "time_limit"
        if stop_reason is not None:
            self._robot("stop")
        at_limit = self.max_episode_steps is not None and self._t >= self.max_episode_steps
        truncated = truncated or (not terminated and at_limit)
        self._needs_reset = terminated or truncated
        info = self._info(state, frame, h, shear_mm, r_shear, r_seated, limited, stop_reason)
        return self._observation(state, rgb), r_shear + r_seated, terminated, truncated, info

    def close(self):
        """Stop the robot (unless it failed) and, with ``owns_devices``, close the source and the
        robot (its ``close()``, if it has one and is not stuck in a timed-out call)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._failure is None:
                try:
                    call_with_timeout(
                        "stop", self.robot.stop, timeout_s=self.limits.robot_timeout_s
                    )
                except RobotError as err:
                    warnings.warn(f"stopping the robot on close failed: {err}", stacklevel=2)
        finally:
            if self.owns_devices:
                self.source.close()
                robot_close = getattr(self.robot, "close", None)
                # A robot still blocked in a timed-out call may be inside its own resources.
                if callable(robot_close) and not self._timed_out:
                    robot_close()


def _import_object(path: str):
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"robot must be a RobotInterface or a 'module:Class' path, got {path!r}")
    module = importlib.import_module(module_name)
    try:
        return getattr(module, attr)
    except AttributeError as err:
        raise ValueError(f"{module_name} has no {attr!r} (from robot={path!r})") from err


def make_real_screw_env(
    robot,
    sensor,
    *,
    robot_kwargs: dict | None = None,
    sensor_kwargs: dict | None = None,
    reference_frames: int = REFERENCE_FRAMES,
    limits: SafetyLimits | dict | None = None,
    **env_kwargs,
) -> RealScrewEnv:
    """Open the sensor, capture its no-contact reference, and build a :class:`RealScrewEnv`.

    The entry point of ``TactileAIRL/RealScrew-v0``, so that everything is a plain value a config
    file can hold: ``gym.make("torchrl_airl.hardware:TactileAIRL/RealScrew-v0", ...)``. The gel
    must be free of contact when it is called (gripper open): the reference is captured here,
    before the first ``reset`` grips the nut. It runs without a step limit of its own; the
    registered ``TimeLimit`` (80 steps, ScrewNut's) truncates.

    Args:
        robot: a :class:`RobotInterface`, or a ``"module:Class"`` path built with ``robot_kwargs``
            (e.g. ``"tactile_airl_envs.screw_robot:SimulatedScrewRobot"``).
        sensor: a camera index or a video path, for :class:`GelSightSource`.
        sensor_kwargs: more :class:`GelSightSource` arguments (``crop``, ``loop``, ...).
        reference_frames: frames of the median reference.
        limits: a :class:`SafetyLimits` or a dict of its fields.
        **env_kwargs: the other :class:`RealScrewEnv` arguments (``image_size``, ...).
    """
    if isinstance(robot, str):
        robot = _import_object(robot)(**(robot_kwargs or {}))
    elif robot_kwargs:
        raise ValueError("robot_kwargs is only used with a 'module:Class' robot path")
    if isinstance(limits, dict):
        limits = SafetyLimits(
            **{k: tuple(v) if k == "angle_limits_rad" else v for k, v in limits.items()}
        )
    env_kwargs.setdefault("max_episode_steps", None)
    source = GelSightSource(sensor, **(sensor_kwargs or {}))
    try:
        source.capture_reference(reference_frames)
        return RealScrewEnv(robot, source, limits=limits, **env_kwargs)
    except BaseException:
        source.close()
        raise
