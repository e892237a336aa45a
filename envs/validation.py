"""Argument checks the simulated tasks share: each bad value is named with what is valid."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["finite_number", "parse_image_size", "validate_action", "validate_modes"]


def validate_action(action, shape) -> np.ndarray:
    """``action`` as float64 of ``shape``, clipped to [-1, 1]; NaN, inf or another shape raise."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()} (NaN or inf)")
    return np.clip(a, -1.0, 1.0)


def finite_number(name: str, value) -> float:
    """``value`` as a float, or a ValueError naming ``name`` if it is not a finite number."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return number


def validate_modes(reward_type: str, render_mode: str | None) -> None:
    """Raise naming the valid choices unless both modes are ones the tasks support."""
    if reward_type not in ("dense", "sparse"):
        raise ValueError(f"reward_type must be 'dense' or 'sparse', got {reward_type!r}")
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")


def parse_image_size(image_size) -> tuple[int, int]:
    """``image_size`` (an int or ``(height, width)``, each >= 8) as ``(height, width)``."""
    size = (image_size, image_size) if np.isscalar(image_size) else tuple(image_size)
    if len(size) != 2 or any(int(s) != s or s < 8 for s in size):
        raise ValueError(
            f"image_size must be an int or (height, width) of ints >= 8, got {image_size}"
        )
    return int(size[0]), int(size[1])
