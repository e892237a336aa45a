"""The GelSight Mini as a frame source: :class:`GelSightSource` reads the sensor (a USB camera,
``cv2.VideoCapture(index)``) or a recording, crops and resizes frames to the gel's active area,
keeps a no-contact reference frame and the depth proxy, and detects dropped or stale frames.

Example (a synthetic recording stands in for the sensor):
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

import math
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from torchrl_airl.tactile import VideoReader, depth_from_rgb

__all__ = [
    "GELSIGHT_MINI_FPS",
    "GELSIGHT_MINI_MM_PER_PX",
    "GELSIGHT_MINI_SIZE",
    "REFERENCE_FRAMES",
    "GelSightSource",
    "SensorError",
    "SensorWarning",
    "TactileFrame",
    "parse_image_size",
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


class SensorError(RuntimeError):
    """The tactile sensor cannot deliver frames (missing device, lost stream, frozen driver)."""


class SensorWarning(UserWarning):
    """A recoverable frame problem: a failed read, a stale (repeated) frame, dropped frames."""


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


def parse_image_size(size, name: str) -> tuple[int, int] | None:
    """``size`` (an int or ``(height, width)``, ints >= 8) as ``(height, width)``; ``None`` passes.

    Example:
        >>> parse_image_size(64, "image_size"), parse_image_size([240, 320], "image_size")
        ((64, 64), (240, 320))
    """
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
    frames) is counted in ``stats`` and warned about (:class:`SensorWarning`);
    :class:`SensorError` is raised after ``max_consecutive_failures`` failed reads or
    ``max_consecutive_stale`` stale frames in a row, or a gap of more than ``max_gap_s``. A file
    is read through :class:`~torchrl_airl.tactile.VideoReader`, which warns
    (:class:`~torchrl_airl.tactile.TruncatedVideoWarning`) when it ends before the frame count
    its header announces.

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
        self.image_size = parse_image_size(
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
            if self.is_file:
                file_fps = self._capture.fps
            else:
                file_fps = 0.0 if self.is_camera else self._capture.get(cv2.CAP_PROP_FPS)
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
            return VideoReader(source)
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
        # A file's first frame is known to decode: VideoReader checks it on opening.
        frame = self._read_raw()
        if frame is None:
            raise SensorError(f"{self.name} opened but delivered no frame")
        return self._process(frame)

    # --- frames ----------------------------------------------------------------------------
    def _reset_health(self) -> None:
        self._previous_raw: np.ndarray | None = None
        self._previous_ts: float | None = None
        self._consecutive_failures = 0
        self._consecutive_stale = 0
        self._index = 0

    def _read_raw(self) -> np.ndarray | None:
        """The next raw frame as RGB; ``None`` for a failed read, or a file's end."""
        if self.is_file:
            return self._capture.read()
        ok, bgr = self._capture.read()
        if not ok or bgr is None:
            return None
        return cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB if bgr.ndim == 2 else cv2.COLOR_BGR2RGB)

    def _process(self, rgb: np.ndarray) -> np.ndarray:
        if self.crop == "gelsight_mini":
            rgb = _crop_gelsight_mini(rgb)
        elif self.crop is not None:
            x, y, w, h = (int(v) for v in self.crop)
            if y + h > rgb.shape[0] or x + w > rgb.shape[1]:
                raise ValueError(
                    f"crop {self.crop} exceeds the frame {rgb.shape[1]}x{rgb.shape[0]}"
                )
            rgb = rgb[y : y + h, x : x + w]
        if self.image_size is not None and rgb.shape[:2] != self.image_size:
            rgb = cv2.resize(rgb, self.image_size[::-1], interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(rgb)

    def _timestamp(self) -> float:
        if self.is_camera:
            return time.monotonic()
        if self.is_file:
            return self._capture.timestamp_s
        return float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) / 1e3

    def _grab(self) -> TactileFrame | None:
        """Read one frame and check it; ``None`` for a failed read or a stale frame."""
        raw = self._read_raw()
        if raw is None:
            if self.is_file:  # a file's failed read is its end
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
        self._capture.rewind()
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
        """Contact depth proxy of ``rgb`` against the reference.

        Computed by :func:`~torchrl_airl.tactile.depth_from_rgb`.
        """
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
            if self.is_file:
                self._capture.close()
            else:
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
