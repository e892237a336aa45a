"""The gel's marker dots: finding them, and tracking them between frames with Lucas-Kanade.

Example:
    >>> from torchrl_airl.tactile.synthetic import marker_grid, render_markers
    >>> grey = render_markers(60, 80, marker_grid(60, 80, 12.0))
    >>> find_markers(grey).shape
    (35, 2)
"""

from __future__ import annotations

import cv2
import numpy as np

from torchrl_airl.tactile.arrays import as_grey

__all__ = [
    "LK_CRITERIA",
    "LK_MAX_LEVEL",
    "LK_MIN_SPACING_PX",
    "LK_WIN_SIZE",
    "dark_dots",
    "find_markers",
    "lucas_kanade",
    "marker_mask",
    "pyramid_levels",
    "track_markers",
]

# Lucas-Kanade settings: a window that covers a marker dot and its ring of background at both the
# simulated 64x64 and the real 240x320 sizes.
LK_WIN_SIZE = (15, 15)
# A pyramid level halves the image; once the dot spacing shrinks below about this many pixels the
# regular grid aliases and markers lock onto their neighbours: on the 12 px grid of
# tests/test_tactile.py::TestMarkerTracking, rigid shifts tracked with 3 levels jump by whole
# spacings, with 1 level they stay within 0.01 px.
LK_MIN_SPACING_PX = 6.0
LK_MAX_LEVEL = 3
LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def dark_dots(grey: np.ndarray) -> np.ndarray:
    """uint8 mask (255) of pixels darker than their neighbourhood: the marker dots."""
    height, width = grey.shape
    # An odd window of about a tenth of the image spans several dots at both 64x64 and 240x320.
    block = max(7, (min(height, width) // 10) | 1)
    return cv2.adaptiveThreshold(
        grey, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, block, 10
    )


def marker_mask(grey: np.ndarray) -> np.ndarray:
    height, width = grey.shape
    # Dilated, so that the dark rim that blurs around each dot is masked too.
    radius = max(1, min(height, width) // 80)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(dark_dots(grey), kernel) > 0


def find_markers(grey, min_area: int = 2, max_area_fraction: float = 0.01) -> np.ndarray:
    """Centres of the gel's dark marker dots in a grey image, ``[N, 2]`` float32 (x, y) pixels.

    A dot is a connected region darker than its neighbourhood (adaptive threshold over a window of
    about three dot spacings), of at least ``min_area`` pixels and at most ``max_area_fraction``
    of the image; its centre is the region's centroid.
    """
    grey = as_grey("grey", grey)
    height, width = grey.shape
    mask = dark_dots(grey)
    count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = (area >= min_area) & (area <= max_area_fraction * height * width)
    return centroids[1:][keep].astype(np.float32).reshape(-1, 2)


def pyramid_levels(points: np.ndarray) -> int:
    """Pyramid levels that keep the marker grid from aliasing: spacing / 2**level >= the minimum."""
    if len(points) < 2:
        return 0
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(dist, np.inf)
    spacing = float(np.median(dist.min(axis=1)))
    return int(np.clip(np.floor(np.log2(max(spacing, 1.0) / LK_MIN_SPACING_PX)), 0, LK_MAX_LEVEL))


def lucas_kanade(previous: np.ndarray, current: np.ndarray, points: np.ndarray, levels: int):
    if len(points) == 0:
        return points.copy(), np.zeros(0, dtype=bool)
    moved, status, _ = cv2.calcOpticalFlowPyrLK(
        previous,
        current,
        points.reshape(-1, 1, 2),
        None,
        winSize=LK_WIN_SIZE,
        maxLevel=levels,
        criteria=LK_CRITERIA,
    )
    return moved.reshape(-1, 2), status.reshape(-1).astype(bool)


def track_markers(reference, current, points=None) -> tuple[np.ndarray, np.ndarray]:
    """Track the gel's marker dots from a reference frame into the current one (Lucas-Kanade).

    Args:
        reference: the no-contact (or previous) frame, grey ``[H, W]`` or RGB ``[H, W, 3]``.
        current: the frame to track into, same size.
        points: marker centres in ``reference`` ``[N, 2]`` (x, y); found with
            :func:`find_markers` when omitted.

    Returns:
        ``(points, flow)``, both float32 ``[M, 2]``: the reference positions of the markers that
        were tracked, and their displacement ``current - reference`` in pixels. Markers that
        Lucas-Kanade lost are left out, so ``M <= N``.

    Example:
        >>> import numpy as np
        >>> frame = np.full((60, 80), 200, np.uint8)
        >>> for x in range(10, 80, 12):
        ...     for y in range(10, 60, 12):
        ...         _ = cv2.circle(frame, (x, y), 2, 40, -1)
        >>> shifted = np.roll(frame, 1, axis=1)
        >>> points, flow = track_markers(frame, shifted)
        >>> bool(np.allclose(flow.mean(axis=0), [1.0, 0.0], atol=0.1))
        True
    """
    reference = as_grey("reference", reference)
    current = as_grey("current", current)
    if reference.shape != current.shape:
        raise ValueError(f"reference {reference.shape} and current {current.shape} sizes differ")
    points = find_markers(reference) if points is None else np.asarray(points, np.float32)
    if points.ndim != 2 or points.shape[-1] != 2:
        raise ValueError(f"points must have shape [N, 2], got {points.shape}")
    points = points.astype(np.float32)
    moved, ok = lucas_kanade(reference, current, points, pyramid_levels(points))
    return points[ok], (moved - points)[ok]
