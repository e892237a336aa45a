"""Tactile recordings: the one video reader, and the features of every frame of a recording.

:class:`VideoReader` decodes a file frame by frame and warns when it ends before the frame count
its header announces (a truncated copy would otherwise pass for a short recording); both the
command line (:func:`read_video`) and the hardware path's
:class:`~torchrl_airl.hardware.GelSightSource` read files through it.

Example (a synthetic recording):
    >>> import tempfile, pathlib
    >>> import cv2, numpy as np
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "gel.avi"
    >>> writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (32, 24))
    >>> for k in range(3):
    ...     _ = writer.write(np.full((24, 32, 3), 100 + 40 * k, np.uint8))
    >>> writer.release()
    >>> frames, fps = read_video(path)
    >>> len(frames), frames[0].shape, fps
    (3, (24, 32, 3), 25.0)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from torchrl_airl.tactile.depth import depth_from_rgb
from torchrl_airl.tactile.features import ALL_FEATURES, TactileFeatureExtractor

__all__ = ["TruncatedVideoWarning", "VideoReader", "read_video", "video_features"]


class TruncatedVideoWarning(UserWarning):
    """A video file ended before the frame count its header announces: it is probably truncated."""


class VideoReader:
    """A video file decoded one frame at a time, as RGB uint8 ``[H, W, 3]`` arrays.

    Decoding ends at the first frame that does not decode. If that leaves fewer frames than the
    container's header announces, :meth:`read` warns (:class:`TruncatedVideoWarning`, naming both
    counts) when it reaches that end, once per pass through the file.

    Args:
        path: the video file.

    Attributes:
        fps: the header's frame rate, 0.0 when it has none.
        announced_frames: the header's frame count, 0 when it has none.
        decoded: frames read since the start (or the last :meth:`rewind`).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if not even its first frame decodes.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"video file not found: {self.path}")
        self._capture = cv2.VideoCapture(str(self.path))
        ok, first = self._capture.read() if self._capture.isOpened() else (False, None)
        if not ok or first is None:
            self._capture.release()
            raise ValueError(
                f"cannot read any frame from {self.path}: not a video file OpenCV can decode"
            )
        # Decoded here to prove the file is a video; read() hands it out first.
        self._pending: np.ndarray | None = first
        fps = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and math.isfinite(fps) else 0.0
        # A stream without a frame count in its header reports 0 (or garbage): only a positive
        # count is a promise to check.
        announced = self._capture.get(cv2.CAP_PROP_FRAME_COUNT)
        self.announced_frames = int(announced) if math.isfinite(announced) and announced > 0 else 0
        self.decoded = 0

    def read(self) -> np.ndarray | None:
        """The next frame, RGB uint8 ``[H, W, 3]``; ``None`` at the end of the file."""
        if self._capture is None:
            raise ValueError(f"{self.path} is closed")
        if self._pending is not None:
            bgr, self._pending = self._pending, None
        else:
            ok, bgr = self._capture.read()
            if not ok or bgr is None:
                if 0 < self.decoded < self.announced_frames:
                    warnings.warn(
                        f"{self.path}: decoded {self.decoded} frames, but its header announces "
                        f"{self.announced_frames}; the file is probably truncated",
                        TruncatedVideoWarning,
                        stacklevel=2,
                    )
                return None
        self.decoded += 1
        code = cv2.COLOR_GRAY2RGB if bgr.ndim == 2 else cv2.COLOR_BGR2RGB
        return cv2.cvtColor(bgr, code)

    @property
    def timestamp_s(self) -> float:
        """Media time of the last frame read, seconds."""
        return float(self._capture.get(cv2.CAP_PROP_POS_MSEC)) / 1e3

    def rewind(self) -> None:
        """Start again from the first frame."""
        self._pending = None
        self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
        self.decoded = 0

    def close(self) -> None:
        """Release the file (idempotent)."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __iter__(self) -> Iterator[np.ndarray]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_video(path) -> tuple[list[np.ndarray], float]:
    """All frames of a video file as RGB uint8 arrays, and its frame rate (0.0 if unknown).

    A file that ends before its header's frame count warns (see :class:`VideoReader`).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the file cannot be decoded as video.
    """
    with VideoReader(path) as video:
        return list(video), video.fps


def video_features(
    frames: Sequence[np.ndarray], reference: int = 0, progress: bool = True, min_sigma: float = 0.0
):
    """Features (:data:`ALL_FEATURES`) of every frame of a recording, ``[T, 7]`` float32.

    Depth is :func:`depth_from_rgb` against frame ``reference``, which is also the marker
    reference of the flow; ``min_sigma`` is :func:`depth_moments`' contact threshold. The markers
    are tracked frame to frame away from the reference in both directions: forward from
    ``reference`` to the last frame, then, starting again at the reference, backward to frame 0.
    Every frame is thus reached through its neighbours, and the reference row has zero flow and
    shear whatever ``reference`` is.
    """
    from tqdm.auto import tqdm

    if not 0 <= reference < len(frames):
        raise ValueError(f"reference frame {reference} is outside the video's {len(frames)} frames")
    extractor = TactileFeatureExtractor(ALL_FEATURES, min_sigma=min_sigma)
    ref = frames[reference]
    rows = np.zeros((len(frames), len(ALL_FEATURES)), dtype=np.float32)
    order = [*range(reference, len(frames)), *range(reference - 1, -1, -1)]
    for t in tqdm(order, desc="tactile features", unit="frame", disable=not progress):
        if t in (reference, reference - 1):  # each pass starts from the reference's markers
            extractor.reset(ref)
        frame = frames[t]
        if frame.shape != ref.shape:
            raise ValueError(f"frame {t} has shape {frame.shape}, the reference {ref.shape}")
        rows[t] = extractor(depth=depth_from_rgb(ref, frame), rgb=frame)
    return rows
