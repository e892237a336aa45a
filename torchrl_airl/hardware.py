"""The hardware path: a GelSight Mini, a robot, and the screwing task as a Gymnasium env.

The paper's physical experiment (EXPERIMENTS, "Simulator and Physical Setting") tightened a nylon
nut with a KUKA iiwa7, a gripper and a GelSight Mini on ROS 2 Humble, with the negative entropy of
the gel's optical flow along the descent as the reward. This module gives the same observation,
action and reward as the simulated ``TactileAIRL/ScrewNut-v0``, so an agent runs on either without
code changes:

- :class:`GelSightSource`: frames of a GelSight Mini (a USB camera, ``cv2.VideoCapture(index)``)
  or of a recorded video, cropped and resized to the gel's active area, with a no-contact reference
  frame, the depth proxy and dropped or stale frame detection.
- :class:`RobotInterface`: the four calls the env makes to a robot (a ``typing.Protocol``), and
  :class:`RobotState`, what it reports.
- :class:`RealScrewEnv`: ``gymnasium.Env`` over a robot and a source, with action limits and
  safety stops (excessive shear, wall-clock limit, a robot that stops answering).
- :class:`Ros2ScrewRobot`: an optional :class:`RobotInterface` over ROS 2 topics (``rclpy``,
  imported when it is constructed).

A simulated robot backed by ScrewNut's thread model is ``tactile_airl_envs.screw_robot`` (the
library never imports the simulated tasks). Wiring, references and limits: ``docs/hardware.md``.

Example (a recording stands in for the sensor; here a synthetic one):
    >>> import tempfile, pathlib
    >>> import cv2, numpy as np
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "gel.avi"
    >>> writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (80, 60))
    >>> for k in range(12):
    ...     frame = np.full((60, 80, 3), 150 + k, np.uint8)  # a live gel never repeats a frame
    ...     for x in range(8, 80, 12):
    ...         for y in range(8, 60, 12):
    ...             _ = cv2.circle(frame, (x + k // 6, y), 2, (30, 30, 30), -1)
    ...     _ = writer.write(frame)
    >>> writer.release()
    >>> with GelSightSource(path) as source:
    ...     reference = source.capture_reference(4)  # median of 4 no-contact frames
    ...     frame = source.read()
    ...     depth = source.depth(frame.rgb)
    >>> reference.shape, depth.shape, frame.index, source.closed
    ((60, 80, 3), (60, 80), 4, True)
    >>> with GelSightSource(4242) as camera:  # doctest: +SKIP
    ...     camera.capture_reference()  # a real sensor at index 4242, gel free of contact
"""

from __future__ import annotations

import importlib
import math
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from torchrl_airl.tactile import TactileFeatureExtractor, depth_from_rgb, flow_entropy

__all__ = [
    "REAL_SCREW_ID",
    "GelSightSource",
    "RealScrewEnv",
    "RobotError",
    "RobotInterface",
    "RobotState",
    "RobotTimeoutError",
    "Ros2ScrewRobot",
    "SafetyLimits",
    "SensorError",
    "SensorWarning",
    "TactileFrame",
    "make_real_screw_env",
]

# --- GelSight Mini facts (gsrobotics, GelSight's own Python package for the Mini) -------------
# It streams 25 fps (the press_and_slide recording of this project is 25 fps too).
GELSIGHT_MINI_FPS = 25.0
# gsrobotics `resize_crop_mini`: 1/7 of the camera image on each side lies outside the gel's
# active area; the rest is resized to 320 x 240.
GELSIGHT_MINI_BORDER_FRACTION = 1.0 / 7.0
GELSIGHT_MINI_SIZE = (240, 320)  # (height, width)
# gsrobotics' 3D demo: 0.0625 mm per pixel at 320 x 240 (its marker statistics use 0.063).
GELSIGHT_MINI_MM_PER_PX = 0.0625

# --- frame health -------------------------------------------------------------------------------
# Median over 10 frames (0.4 s at 25 fps): averages out sensor noise and compression artefacts.
REFERENCE_FRAMES = 10
# A gap longer than 1.5 frame periods means at least one frame never arrived.
DROP_GAP_FACTOR = 1.5
# 10 failed reads in a row (0.4 s at 25 fps) is a lost device, not a hiccup.
MAX_CONSECUTIVE_FAILURES = 10
# Bit-identical consecutive frames come from a driver redelivering a buffer: a live gel never gives
# two identical frames (sensor noise). 25 in a row (1 s) is a frozen stream.
MAX_CONSECUTIVE_STALE = 25
# A stream silent for a whole second is interrupted, whatever the frame counts say.
MAX_GAP_S = 1.0
# Frames discarded after opening a camera, a margin for UVC auto exposure and white balance to
# settle (a judgement, not a measurement; with auto exposure disabled, see docs/hardware.md, 0 is
# fine).
CAMERA_WARMUP_FRAMES = 25
# OpenCV's V4L2 backend gives up a blocking read after a 10 s select() timeout: joining the reader
# thread for longer than that always ends.
READER_JOIN_TIMEOUT_S = 11.0

# --- screwing task, the values of ScrewNut (envs/screw.py) so that sim and hardware agree -------
ROTATION_SCALE_RAD = 0.6  # rotation increment at action 1.0
EPISODE_STEPS = 80
# ScrewNut's gel slips in the grip beyond 0.5 mm of shear (0.5 N at 1 N/mm): past that the nut no
# longer follows the tool, the state the safety stop guards against.
MAX_SHEAR_MM = 0.5
# Shear is read from the markers that move the most: most of the grid lies outside the nut's flat.
SHEAR_PERCENTILE = 90.0


class SensorError(RuntimeError):
    """The tactile sensor cannot deliver frames (missing device, lost stream, frozen driver)."""


class SensorWarning(UserWarning):
    """A recoverable frame problem: a failed read, a stale (repeated) frame, dropped frames."""


class RobotError(RuntimeError):
    """A robot call failed, or the robot is in a state the env cannot continue from."""


class RobotTimeoutError(RobotError, TimeoutError):
    """A robot call did not return within its timeout."""


@dataclass(frozen=True)
class TactileFrame:
    """One frame of a :class:`GelSightSource`.

    Attributes:
        rgb: ``[H, W, 3]`` uint8, cropped and resized.
        timestamp_s: media time (files) or host ``time.monotonic()`` at capture (cameras).
        index: frames delivered since the source opened (or since :meth:`GelSightSource.rewind`).
    """

    rgb: np.ndarray
    timestamp_s: float
    index: int


def _parse_size(size, name: str) -> tuple[int, int] | None:
    if size is None:
        return None
    pair = (size, size) if np.isscalar(size) else tuple(size)
    if len(pair) != 2 or any(int(s) != s or s < 8 for s in pair):
        raise ValueError(f"{name} must be an int or (height, width) of ints >= 8, got {size}")
    return int(pair[0]), int(pair[1])


def _parse_crop(crop):
    """``None``, ``"gelsight_mini"`` or ``(x, y, width, height)`` as ints, else a ValueError."""
    if crop is None or (isinstance(crop, str) and crop == "gelsight_mini"):
        return crop
    box = None if isinstance(crop, str) or not hasattr(crop, "__len__") else tuple(crop)
    if (
        box is None
        or len(box) != 4
        or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in box)
        or min(box[:2]) < 0
        or min(box[2:]) <= 0
    ):
        raise ValueError(
            "crop must be None, 'gelsight_mini' or (x, y, width, height): 4 integers with x, y "
            f">= 0 and width, height > 0, got {crop!r}"
        )
    return tuple(int(v) for v in box)


def _crop_gelsight_mini(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    by, bx = int(h * GELSIGHT_MINI_BORDER_FRACTION), int(w * GELSIGHT_MINI_BORDER_FRACTION)
    return frame[by : h - by, bx : w - bx]


class GelSightSource:
    """Frames of a GelSight Mini or of a recording, with a reference and frame-health checks.

    Every frame is converted to RGB, cropped to the gel's active area and resized to
    ``image_size``. Frames are checked as they arrive: a failed read, a frame bit-identical to the
    previous one (stale, skipped) or a timestamp gap of more than 1.5 frame periods (dropped
    frames) is counted in :attr:`stats` and warned about (:class:`SensorWarning`);
    :class:`SensorError` is raised after ``max_consecutive_failures`` failed reads or
    ``max_consecutive_stale`` stale frames in a row, or a gap of more than ``max_gap_s``. A file
    that ends before the frame count its header announces is warned about at its end (a
    truncated copy would otherwise look like a short recording).

    A camera is read by a background thread at the sensor's rate, so that no frame waits in the
    driver's buffer and gaps are true drops; :meth:`read` returns the first frame captured after
    it was called. A file (or a capture object) is read in the caller's thread, one frame per
    :meth:`read`, at media time. :meth:`close` (or leaving the ``with`` block) stops the thread and
    releases the capture.

    Args:
        source: a camera index (int), a video file path, or an opened ``cv2.VideoCapture``-like
            object (``read``, ``release``, ``isOpened``, ``get``) that the source then owns.
        crop: ``"gelsight_mini"`` (drop 1/7 of each border, as GelSight's gsrobotics does),
            ``None`` (whole frame) or ``(x, y, width, height)``, integer pixels of the raw frame
            with width and height > 0.
            Default: ``"gelsight_mini"`` for a camera, ``None`` otherwise.
        image_size: output ``(height, width)`` or an int; default (240, 320) for a camera, the
            cropped size otherwise.
        fps: expected frame rate; default the file's, 25 for a camera (GelSight Mini).
        mm_per_px: gel millimetres per output pixel; default the Mini's 20 mm active width over
            the output width.
        loop: restart a file at its end instead of raising :class:`SensorError`.
        threaded: read in a background thread; default True for a camera only.
        warmup_frames: frames discarded after opening; default 25 for a camera, 0 otherwise.
        read_timeout_s: the longest :meth:`read` waits for a frame from the reader thread.
        max_consecutive_failures, max_consecutive_stale, max_gap_s: the error thresholds above.

    Raises:
        FileNotFoundError: a video path that does not exist.
        SensorError: a camera index with no camera, or a source whose first frame cannot be read.
        ValueError: a file OpenCV cannot decode, or bad arguments.
    """

    def __init__(
        self,
        source,
        *,
        crop="auto",
        image_size=None,
        fps: float | None = None,
        mm_per_px: float | None = None,
        loop: bool = False,
        threaded: bool | None = None,
        warmup_frames: int | None = None,
        read_timeout_s: float = 1.0,
        max_consecutive_failures: int = MAX_CONSECUTIVE_FAILURES,
        max_consecutive_stale: int = MAX_CONSECUTIVE_STALE,
        max_gap_s: float = MAX_GAP_S,
    ):
        self._capture = None
        self._thread: threading.Thread | None = None
        self._closed = False
        self._announced_frames = 0
        self.is_camera = isinstance(source, (int, np.integer)) and not isinstance(source, bool)
        self.is_file = isinstance(source, (str, Path))
        if not (self.is_camera or self.is_file or hasattr(source, "read")):
            raise ValueError(
                f"source must be a camera index, a video path or a capture object, got {source!r}"
            )
        if self.is_camera and source < 0:
            raise ValueError(f"camera index must be >= 0, got {source}")
        for name, value in (
            ("max_consecutive_failures", max_consecutive_failures),
            ("max_consecutive_stale", max_consecutive_stale),
        ):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value}")
        if not read_timeout_s > 0 or not max_gap_s > 0:
            raise ValueError("read_timeout_s and max_gap_s must be positive")
        self.name = f"camera {source}" if self.is_camera else str(source)
        if isinstance(crop, str) and crop == "auto":
            crop = "gelsight_mini" if self.is_camera else None
        self.crop = _parse_crop(crop)
        self.image_size = _parse_size(
            GELSIGHT_MINI_SIZE if image_size is None and self.is_camera else image_size,
            "image_size",
        )
        self.loop = bool(loop)
        self.read_timeout_s = float(read_timeout_s)
        self.max_consecutive_failures = int(max_consecutive_failures)
        self.max_consecutive_stale = int(max_consecutive_stale)
        self.max_gap_s = float(max_gap_s)
        self.threaded = self.is_camera if threaded is None else bool(threaded)
        if self.threaded and self.is_file:
            raise ValueError("a video file is read in the caller's thread: threaded must be False")
        warmup = (
            (CAMERA_WARMUP_FRAMES if self.is_camera else 0)
            if warmup_frames is None
            else warmup_frames
        )
        if int(warmup) != warmup or warmup < 0:
            raise ValueError(f"warmup_frames must be an int >= 0, got {warmup_frames}")
        self.reference: np.ndarray | None = None
        self.stats = {"frames": 0, "read_failures": 0, "stale": 0, "dropped": 0}
        self._reset_health()

        self._capture = self._open(source)
        try:
            file_fps = self._capture.get(cv2.CAP_PROP_FPS) if not self.is_camera else 0.0
            fps = fps or (file_fps if file_fps and math.isfinite(file_fps) else GELSIGHT_MINI_FPS)
            if not fps > 0:
                raise ValueError(f"fps must be positive, got {fps}")
            self.fps = float(fps)
            self.seekable = self.is_file
            # The first frame fixes the output size and proves the stream decodes.
            first = self._grab_first()
            self.frame_shape = first.shape
            width = self.frame_shape[1]
            self.mm_per_px = (
                float(mm_per_px)
                if mm_per_px
                else (GELSIGHT_MINI_MM_PER_PX * GELSIGHT_MINI_SIZE[1] / width)
            )
            for _ in range(int(warmup)):
                self._grab()
            if self.seekable:
                self.rewind()
            if self.threaded:
                self._cond = threading.Condition()
                self._latest: TactileFrame | None = None
                self._reader_error: BaseException | None = None
                self._stop = threading.Event()
                self._thread = threading.Thread(
                    target=self._reader, name=f"GelSightSource({self.name})", daemon=True
                )
                self._thread.start()
        except BaseException:
            self.close()
            raise

    # --- opening ---------------------------------------------------------------------------
    def _open(self, source):
        if self.is_file:
            path = Path(source)
            if not path.is_file():
                raise FileNotFoundError(f"video file not found: {path}")
            capture = cv2.VideoCapture(str(path))
            if not capture.isOpened():
                capture.release()
                raise ValueError(f"cannot open {path} as a video: not a format OpenCV can decode")
            # 0 (or garbage) when the header has no frame count: then there is nothing to check.
            announced = capture.get(cv2.CAP_PROP_FRAME_COUNT)
            self._announced_frames = int(announced) if math.isfinite(announced) else 0
            return capture
        if self.is_camera:
            capture = cv2.VideoCapture(int(source))
            if not capture.isOpened():
                capture.release()
                raise SensorError(
                    f"no camera at index {source}: is the GelSight Mini plugged in? List the "
                    "devices with `v4l2-ctl --list-devices` and pass the index of its "
                    "/dev/videoN (docs/hardware.md)"
                )
            # The reader thread drains the driver anyway; one buffer keeps latency minimal.
            capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            return capture
        if hasattr(source, "isOpened") and not source.isOpened():
            source.release()
            raise SensorError("the capture object passed as source is not opened")
        return source

    def _grab_first(self) -> np.ndarray:
        ok, frame = self._capture.read()
        if not ok or frame is None:
            if self.is_file:
                raise ValueError(f"cannot read any frame from {self.name}: not a decodable video")
            raise SensorError(f"{self.name} opened but delivered no frame")
        return self._process(frame)

    # --- frames ----------------------------------------------------------------------------
    def _reset_health(self) -> None:
        self._previous_raw: np.ndarray | None = None
        self._previous_ts: float | None = None
        self._consecutive_failures = 0
        self._consecutive_stale = 0
        self._index = 0
        self._decoded = 0  # frames read since the start, stale ones included

    def _process(self, bgr: np.ndarray) -> np.ndarray:
        if bgr.ndim == 2:
            bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
        if self.crop == "gelsight_mini":
            bgr = _crop_gelsight_mini(bgr)
        elif self.crop is not None:
            x, y, w, h = (int(v) for v in self.crop)
            if y + h > bgr.shape[0] or x + w > bgr.shape[1]:
                raise ValueError(
                    f"crop {self.crop} exceeds the frame {bgr.shape[1]}x{bgr.shape[0]}"
                )
            bgr = bgr[y : y + h, x : x + w]
        if self.image_size is not None and bgr.shape[:2] != self.image_size:
            bgr = cv2.resize(bgr, self.image_size[::-1], interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))

    def _timestamp(self) -> float:
        if self.is_camera:
            return time.monotonic()
        return float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) / 1e3

    def _grab(self) -> TactileFrame | None:
        """Read one frame and check it; ``None`` for a failed read or a stale frame."""
        ok, raw = self._capture.read()
        if not ok or raw is None:
            if self.is_file:  # a file's failed read is its end
                if 0 < self._decoded < self._announced_frames:
                    warnings.warn(
                        f"{self.name}: the file ended after {self._decoded} frames, but its "
                        f"header announces {self._announced_frames}; it is probably truncated",
                        SensorWarning,
                        stacklevel=3,
                    )
                if not self.loop:
                    raise SensorError(f"end of {self.name} after {self._index} frames")
                self.rewind()
                return None
            self.stats["read_failures"] += 1
            self._consecutive_failures += 1
            if self._consecutive_failures >= self.max_consecutive_failures:
                raise SensorError(
                    f"{self.name}: {self._consecutive_failures} failed reads in a row "
                    f"(device unplugged or busy?); stats {self.stats}"
                )
            warnings.warn(f"{self.name}: frame read failed", SensorWarning, stacklevel=3)
            return None
        self._consecutive_failures = 0
        self._decoded += 1
        timestamp = self._timestamp()
        if self._previous_raw is not None and np.array_equal(raw, self._previous_raw):
            self.stats["stale"] += 1
            self._consecutive_stale += 1
            if self._consecutive_stale >= self.max_consecutive_stale:
                raise SensorError(
                    f"{self.name}: {self._consecutive_stale} identical frames in a row, the "
                    f"stream is frozen; stats {self.stats}"
                )
            warnings.warn(
                f"{self.name}: stale frame (identical to the previous one)",
                SensorWarning,
                stacklevel=3,
            )
            return None
        self._consecutive_stale = 0
        if self._previous_ts is not None:
            gap = timestamp - self._previous_ts
            if gap > self.max_gap_s:
                raise SensorError(f"{self.name}: no frame for {gap:.2f} s; stats {self.stats}")
            if gap > DROP_GAP_FACTOR / self.fps:
                missed = max(1, round(gap * self.fps) - 1)
                self.stats["dropped"] += missed
                warnings.warn(
                    f"{self.name}: {missed} frame(s) dropped ({gap * 1e3:.0f} ms gap at "
                    f"{self.fps:g} fps)",
                    SensorWarning,
                    stacklevel=3,
                )
        self._previous_raw = raw
        self._previous_ts = timestamp
        frame = TactileFrame(self._process(raw), timestamp, self._index)
        self._index += 1
        self.stats["frames"] += 1
        return frame

    def _reader(self) -> None:
        try:
            while not self._stop.is_set():
                frame = self._grab()
                if frame is not None:
                    with self._cond:
                        self._latest = frame
                        self._cond.notify_all()
        except BaseException as err:  # handed to the caller of read()
            with self._cond:
                self._reader_error = err
                self._cond.notify_all()

    def read(self) -> TactileFrame:
        """The next checked frame (a file), or the first captured after this call (a camera).

        Raises:
            SensorError: on the thresholds of the class docstring, at the end of a file without
                ``loop``, after ``read_timeout_s`` with no frame, or if the source is closed.
        """
        if self._closed:
            raise SensorError(f"{self.name} is closed")
        if not self.threaded:
            while True:
                frame = self._grab()
                if frame is not None:
                    return frame
        deadline = time.monotonic() + self.read_timeout_s
        with self._cond:
            after = -1 if self._latest is None else self._latest.index
            while self._reader_error is None and (
                self._latest is None or self._latest.index <= after
            ):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise SensorError(
                        f"{self.name}: no frame within {self.read_timeout_s} s; stats {self.stats}"
                    )
                self._cond.wait(remaining)
            if self._reader_error is not None:
                raise SensorError(f"{self.name}: {self._reader_error}") from self._reader_error
            return self._latest

    def rewind(self) -> None:
        """Restart a file from its first frame (replays are then deterministic)."""
        if not self.seekable:
            raise SensorError(f"{self.name} is a live stream and cannot be rewound")
        self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
        self._reset_health()

    # --- reference and depth -------------------------------------------------------------
    def capture_reference(self, frames: int = REFERENCE_FRAMES) -> np.ndarray:
        """Store and return the per-pixel median of the next ``frames`` frames.

        Call it with the gel free of contact: :meth:`depth` measures the change from it.
        """
        if int(frames) != frames or frames < 1:
            raise ValueError(f"frames must be an int >= 1, got {frames}")
        stack = np.stack([self.read().rgb for _ in range(int(frames))])
        self.reference = np.median(stack, axis=0).round().astype(np.uint8)
        return self.reference

    def depth(self, rgb: np.ndarray) -> np.ndarray:
        """Contact depth proxy of ``rgb`` against the reference (:func:`depth_from_rgb`)."""
        if self.reference is None:
            raise SensorError(
                f"{self.name} has no no-contact reference: call capture_reference() first"
            )
        return depth_from_rgb(self.reference, rgb)

    # --- lifetime --------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop the reader thread and release the capture (idempotent)."""
        self._closed = True
        if self._thread is not None:
            self._stop.set()
            self._thread.join(READER_JOIN_TIMEOUT_S)
            if self._thread.is_alive():
                warnings.warn(
                    f"{self.name}: reader thread still blocked in read()",
                    SensorWarning,
                    stacklevel=2,
                )
            self._thread = None
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __enter__(self) -> GelSightSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        if getattr(self, "_closed", True) is False:
            self.close()

    def __repr__(self) -> str:
        return (
            f"GelSightSource({self.name!r}, fps={getattr(self, 'fps', None)}, stats={self.stats})"
        )


# --- robot ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RobotState:
    """What a screwing robot reports after each call.

    Attributes:
        descent_mm: tool descent since the start pose (mm, + down the bolt).
        angle_rad: tool rotation about the bolt axis since the start pose (rad).
        seated: the nut reached the end of the thread (ends the episode).
        success: seated and judged good by the robot side (the simulated robot: ScrewNut's
            low-shear criterion; a real cell: its own check, e.g. a wrist torque window, or
            always False, as the paper's physical runs used the dense reward only).
    """

    descent_mm: float
    angle_rad: float
    seated: bool = False
    success: bool = False


@runtime_checkable
class RobotInterface(Protocol):
    """The calls :class:`RealScrewEnv` makes to a robot; each should return within its timeout.

    The robot descends at its own fixed speed, one step per :meth:`send_increment` (ScrewNut:
    0.1 mm per step); the agent controls only the rotation.
    """

    def read_state(self) -> RobotState:
        """The current state, without moving."""
        ...

    def send_increment(self, rotation_rad: float) -> None:
        """Turn the tool by ``rotation_rad`` about the bolt axis and descend one step; block until
        the motion is done."""
        ...

    def reset_to_start(self) -> RobotState:
        """Go to the start pose (nut gripped on the first thread, no shear) and report it."""
        ...

    def stop(self) -> None:
        """Stop all motion now and hold; :meth:`reset_to_start` makes the robot usable again."""
        ...


def _call_with_timeout(what: str, fn, *args, timeout_s: float):
    # A Python call cannot be interrupted: it runs in a daemon thread that is abandoned on
    # timeout (it ends whenever the call returns), so the env can stop the robot and release the
    # sensor instead of hanging with them.
    result: dict = {}

    def target():
        try:
            result["value"] = fn(*args)
        except BaseException as err:  # re-raised in the caller's thread below
            result["error"] = err

    thread = threading.Thread(target=target, name=f"robot.{what}", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise RobotTimeoutError(f"robot.{what} did not answer within {timeout_s} s")
    if "error" in result:
        err = result["error"]
        raise RobotError(f"robot.{what} failed: {type(err).__name__}: {err}") from err
    return result.get("value")


@dataclass(frozen=True)
class SafetyLimits:
    """Limits :class:`RealScrewEnv` enforces on hardware.

    Attributes:
        max_shear_mm: estimated gel shear along the descent (90th percentile of the markers'
            displacement, in mm) that stops the robot and terminates the episode; default
            ScrewNut's 0.5 mm slip limit.
        angle_limits_rad: bounds of the cumulative tool rotation; increments are clipped to stay
            inside. Default +-(4 turns): ScrewNut's 6 mm thread at its finest 1.5 mm pitch needs 4.
        max_episode_s: wall-clock limit of an episode; past it the robot is stopped and the
            episode truncated.
        robot_timeout_s: limit of each ``read_state``, ``send_increment`` and ``stop`` call.
        reset_timeout_s: limit of ``reset_to_start`` (a longer motion).
    """

    max_shear_mm: float = MAX_SHEAR_MM
    angle_limits_rad: tuple[float, float] = (-8 * math.pi, 8 * math.pi)
    max_episode_s: float = 120.0
    robot_timeout_s: float = 2.0
    reset_timeout_s: float = 30.0

    def __post_init__(self):
        lo, hi = self.angle_limits_rad
        if not lo < 0 < hi:
            raise ValueError(f"angle_limits_rad must satisfy low < 0 < high, got {(lo, hi)}")
        for name in ("max_shear_mm", "max_episode_s", "robot_timeout_s", "reset_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


class RealScrewEnv(gym.Env):
    """Screw a nut with a real (or simulated) robot and a GelSight, as ScrewNut does in simulation.

    ## Description
    Each step sends the rotation increment to the robot (which descends one fixed step), reads
    the robot's state and the first tactile frame after the motion, and rewards minus the flow
    entropy of the gel's markers along the descent axis, measured from the frame at reset (the
    nut gripped, no shear), with :class:`~torchrl_airl.tactile.TactileFeatureExtractor`, as in
    ``TactileAIRL/ScrewNut-v0`` and the paper. Frames are resized to ``image_size`` before
    anything is computed, so the features have ScrewNut's scale at its default 64 x 64.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: rotation increment, ``rotation_scale_rad`` (0.6 rad, ScrewNut's)
    at 1.0. Out-of-range actions are clipped, and the increment is clipped again so that the
    cumulative angle stays in ``limits.angle_limits_rad`` (``info["action_limited"]``); NaN/inf or
    a wrong shape raise ``ValueError``.

    ## Observation Space
    ScrewNut's keys: ``state`` ``Box(-inf, inf, (2,), float32)`` = (descent, mm; angle, rad) as
    the robot reads them (unbounded below too, unlike ScrewNut's descent); ``tactile_depth``
    ``Box(0, 3, (H, W), float32)``; ``tactile_rgb`` ``Box(0, 255, (H, W, 3), uint8)``. On
    hardware ``tactile_depth`` is the uncalibrated :func:`~torchrl_airl.tactile.depth_from_rgb`
    proxy against the source's no-contact reference (0 to about 1.7, zero without contact), not
    millimetres.

    ## Rewards
    ``h``: entropy (nats) of the markers' flow along ``descent_axis`` ("y": image rows, as in
    ScrewNut).

    - ``reward_shear = -shear_weight * h`` (``reward_type="dense"``; 0 for "sparse")
    - ``reward_seated = goal_reward * state.success``
    - ``reward = reward_shear + reward_seated``

    ``info``: ``is_success``, ``descent_mm``, ``angle_rad``, ``shear_mm`` (estimated from the
    markers, see :class:`SafetyLimits`), ``h_descent``, the two reward terms, ``action_limited``,
    ``stop_reason`` (``None``, ``"shear"`` or ``"time_limit"``), ``frame_index``, ``sensor_stats``.

    ## Episode End
    - Termination: the robot reports the nut seated; or the estimated shear exceeds
      ``limits.max_shear_mm`` (the robot is stopped first).
    - Truncation: ``max_episode_steps`` (80, ScrewNut's; ``None``: no limit of its own, as
      through ``gym.make``, where the registered ``TimeLimit`` counts); or
      ``limits.max_episode_s`` of wall clock (the robot is stopped first).
    - A robot call that fails or exceeds its timeout stops the robot (best effort), closes the
      env (the sensor is released) and raises :class:`RobotError` /
      :class:`RobotTimeoutError`; the env cannot be used again.

    ## Arguments
    | Parameter          | Type              | Default          | Description                  |
    |--------------------|-------------------|------------------|------------------------------|
    | robot              | RobotInterface    |                  | the robot                    |
    | source             | GelSightSource    |                  | with a no-contact reference  |
    | reward_type        | str               | "dense"          | "dense" or "sparse"          |
    | image_size         | int or (H, W)     | 64               | observation images, pixels   |
    | descent_axis       | "x" or "y"        | "y"              | image axis along the bolt    |
    | rotation_scale_rad | float             | 0.6              | increment at action 1.0, rad |
    | shear_weight       | float             | 1.0              | weight of the entropy term   |
    | goal_reward        | float             | 1.0              | reward when seated well      |
    | max_episode_steps  | int or None       | 80               | truncation                   |
    | limits             | SafetyLimits      | SafetyLimits()   | safety stops and timeouts    |
    | owns_devices       | bool              | True             | close() closes both devices  |

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": []}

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
        self.image_size = _parse_size(image_size, "image_size")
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
            return _call_with_timeout(what, getattr(self.robot, what), *args, timeout_s=timeout)
        except RobotError as err:
            self._failure = str(err)
            self._timed_out = isinstance(err, RobotTimeoutError)
            stop_err = None
            if what != "stop":
                try:
                    _call_with_timeout(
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
                    _call_with_timeout(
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


# --- factory and registration -------------------------------------------------------------------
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


REAL_SCREW_ID = "TactileAIRL/RealScrew-v0"
if REAL_SCREW_ID not in gym.registry:
    gym.register(
        id=REAL_SCREW_ID,
        entry_point="torchrl_airl.hardware:make_real_screw_env",
        max_episode_steps=EPISODE_STEPS,
    )


# --- ROS 2 --------------------------------------------------------------------------------------
_ROS2_MISSING = (
    "Ros2ScrewRobot needs ROS 2's Python client library rclpy, which is not importable here. "
    "Install ROS 2 (the paper used Humble) and source it before starting Python, e.g. "
    "`source /opt/ros/humble/setup.bash`; rclpy is not installable from PyPI."
)


@dataclass
class Ros2ScrewRobot:
    """A :class:`RobotInterface` over four ROS 2 endpoints (topic and service names are args).

    The message contract, to be served by a node on the robot side (it drives the arm):

    - ``state_topic`` (``std_msgs/Float64MultiArray``, published after every motion):
      ``[descent_mm, angle_rad, seated, success]`` (flags as 0.0/1.0);
    - ``command_topic`` (``std_msgs/Float64``): a rotation increment in rad; the node turns by it,
      descends one step, and then publishes a state;
    - ``reset_service`` (``std_srvs/Trigger``): go to the start pose; answers when there;
    - ``stop_service`` (``std_srvs/Trigger``): stop and hold.

    ``send_increment`` returns when the first state message after the command arrives, or raises
    :class:`RobotTimeoutError` after ``timeout_s``.

    Raises:
        ImportError: with the steps to get ``rclpy``, when ROS 2 is not sourced.
    """

    state_topic: str = "/airl_screw/state"
    command_topic: str = "/airl_screw/rotation_increment"
    reset_service: str = "/airl_screw/reset"
    stop_service: str = "/airl_screw/stop"
    node_name: str = "torchrl_airl_screw"
    timeout_s: float = 2.0
    reset_timeout_s: float = 30.0
    _state: RobotState | None = field(default=None, init=False, repr=False)
    _count: int = field(default=0, init=False, repr=False)

    def __post_init__(self):
        try:
            import rclpy
            import rclpy.executors
            from std_msgs.msg import Float64, Float64MultiArray
            from std_srvs.srv import Trigger
        except ImportError as err:
            raise ImportError(_ROS2_MISSING) from err
        self._rclpy, self._Float64, self._Trigger = rclpy, Float64, Trigger
        self._context = rclpy.Context()
        rclpy.init(context=self._context)
        self._node = rclpy.create_node(self.node_name, context=self._context)
        self._node.create_subscription(Float64MultiArray, self.state_topic, self._on_state, 10)
        self._publisher = self._node.create_publisher(Float64, self.command_topic, 10)
        self._reset = self._node.create_client(Trigger, self.reset_service)
        self._stop = self._node.create_client(Trigger, self.stop_service)
        self._executor = rclpy.executors.SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)

    def _on_state(self, msg) -> None:
        d = list(msg.data)
        if len(d) != 4:
            self._node.get_logger().error(f"state message must have 4 values, got {len(d)}")
            return
        self._state = RobotState(float(d[0]), float(d[1]), bool(d[2]), bool(d[3]))
        self._count += 1

    def _spin_until(self, done, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RobotTimeoutError(f"ROS 2 robot: no answer to {what} within {timeout_s} s")
            self._executor.spin_once(timeout_sec=min(remaining, 0.05))

    def _trigger(self, client, timeout_s: float, what: str) -> None:
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise RobotTimeoutError(f"ROS 2 service {what} is not available")
        future = client.call_async(self._Trigger.Request())
        self._spin_until(future.done, timeout_s, what)
        if not future.result().success:
            raise RobotError(f"ROS 2 service {what} refused: {future.result().message}")

    def read_state(self) -> RobotState:
        self._spin_until(lambda: self._state is not None, self.timeout_s, self.state_topic)
        return self._state

    def send_increment(self, rotation_rad: float) -> None:
        seen = self._count
        self._publisher.publish(self._Float64(data=float(rotation_rad)))
        self._spin_until(lambda: self._count > seen, self.timeout_s, self.command_topic)

    def reset_to_start(self) -> RobotState:
        seen = self._count
        self._trigger(self._reset, self.reset_timeout_s, self.reset_service)
        self._spin_until(lambda: self._count > seen, self.timeout_s, self.state_topic)
        return self._state

    def stop(self) -> None:
        self._trigger(self._stop, self.timeout_s, self.stop_service)

    def close(self) -> None:
        self._executor.shutdown()
        self._node.destroy_node()
        self._rclpy.shutdown(context=self._context)
