"""Input checks of the tactile functions: finite arrays, and images as grey uint8.

They accept NumPy arrays and torch tensors alike (``torchrl_airl.checks`` holds the torch-only
checks of the models), and name the bad input.

Example:
    >>> import numpy as np
    >>> as_grey("rgb", np.full((4, 6, 3), 90, np.uint8)).shape
    (4, 6)
    >>> check_finite_array("depth", np.array([1.0, np.nan]))
    Traceback (most recent call last):
    ...
    ValueError: depth contains NaN or inf values
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

__all__ = ["as_grey", "check_finite_array"]


def check_finite_array(name: str, array) -> None:
    """Raise ``ValueError`` naming ``name`` if ``array`` (NumPy or torch) holds a NaN or an inf."""
    finite = (
        torch.isfinite(array).all() if isinstance(array, torch.Tensor) else np.isfinite(array).all()
    )
    if not bool(finite):
        raise ValueError(f"{name} contains NaN or inf values")


def as_grey(name: str, image) -> np.ndarray:
    """``image`` (grey ``[H, W]`` or RGB ``[H, W, 3]``, 0-255) as a contiguous grey uint8 image.

    Raises:
        ValueError: for another shape, NaN or inf, or a float image scaled to [0, 1].
    """
    image = np.asarray(image)
    colour = image.ndim == 3 and image.shape[-1] == 3
    if not (colour or image.ndim == 2):
        raise ValueError(
            f"{name} must be a grey [H, W] or colour [H, W, 3] image, got {image.shape}"
        )
    if image.dtype != np.uint8:
        # Checked and clipped before any cast to uint8: a cast passes NaN on as garbage and wraps
        # 300 round to 44.
        check_finite_array(name, image)
        if image.dtype.kind == "f" and image.size and image.min() >= 0 and 0 < image.max() <= 1:
            # An image scaled to [0, 1] is all 0s and 1s as uint8: no marker dot survives it,
            # and the flow features would come out 0 without an error.
            raise ValueError(
                f"{name} is a float image with all values in [0, 1] (max {image.max():.3g}): "
                "the tactile features expect 0-255 intensities; pass it as uint8 or times 255"
            )
        image = np.clip(image, 0, 255).astype(np.uint8)
    if colour:
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(image)
