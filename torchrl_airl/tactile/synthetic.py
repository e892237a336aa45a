"""Synthetic gel images with known answers: a marker grid, its rendering, a contact's shear field
and indentation. The tests and ``benchmarks/tactile.py`` measure the feature pipeline on them.

Example:
    >>> import numpy as np
    >>> centres = marker_grid(48, 64, 8.0)
    >>> moved = centres + shear_field(centres, (2.0, 0.0), centre=(32, 24), radius=12.0)
    >>> render_markers(48, 64, moved).shape, centres.shape
    ((48, 64), (48, 2))
"""

from __future__ import annotations

import numpy as np

__all__ = ["contact_depth", "marker_grid", "render_markers", "shear_field"]

# Grey level of the gel, how far a dot's centre darkens it, and the dots' Gaussian radius.
BACKGROUND = 200.0
DOT_DEPTH = 160.0
DOT_SIGMA_PX = 1.6


def marker_grid(height: int, width: int, spacing: float) -> np.ndarray:
    """Marker centres (x, y) on a regular grid, half a spacing in from the border, ``[N, 2]``."""
    xs = np.arange(spacing / 2, width, spacing)
    ys = np.arange(spacing / 2, height, spacing)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def render_markers(height: int, width: int, centres: np.ndarray, sigma: float = DOT_SIGMA_PX):
    """A grey gel image: dark Gaussian dots at sub-pixel ``centres`` on a bright background."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    image = np.full((height, width), BACKGROUND)
    for x, y in centres:
        image -= DOT_DEPTH * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
    return np.clip(image, 0, 255).round().astype(np.uint8)


def shear_field(centres: np.ndarray, amplitude, centre, radius: float) -> np.ndarray:
    """Displacement of a gel sheared by a contact: ``amplitude`` (dx, dy) at the contact centre,
    decaying as a Gaussian of ``radius`` pixels, ``[N, 2]``."""
    r2 = ((centres - np.asarray(centre)) ** 2).sum(-1, keepdims=True)
    return np.asarray(amplitude, dtype=np.float64) * np.exp(-r2 / (2 * radius**2))


def contact_depth(height: int, width: int, centre, radius: float, depth_mm: float) -> np.ndarray:
    """A spherical-cap indentation ``[H, W]`` in mm."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    r2 = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2
    return (depth_mm * np.clip(1 - r2 / radius**2, 0, None)).astype(np.float32)
