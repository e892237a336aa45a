"""Contact depth images from a sensor's output: a Poisson solve of calibrated surface
gradients, or a colour-change proxy for an uncalibrated RGB gel.

Example:
    >>> import numpy as np
    >>> gel = np.full((32, 32, 3), 150, np.uint8)
    >>> pressed = gel.copy()
    >>> pressed[8:16, 8:16] += 60
    >>> depth = depth_from_rgb(gel, pressed)
    >>> bool(depth[12, 12] > 0.1), float(depth[28, 28])
    (True, 0.0)
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.fft

from torchrl_airl.tactile.arrays import as_grey, check_finite_array
from torchrl_airl.tactile.markers import marker_mask

__all__ = ["depth_from_rgb", "poisson_depth"]


def poisson_depth(gx, gy, boundary: str = "dirichlet") -> np.ndarray:
    """Height map from a surface-gradient field by solving the Poisson equation.

    Solves :math:`\\nabla^2 z = \\partial_x g_x + \\partial_y g_y` with a fast sine transform
    (``boundary="dirichlet"``: z = 0 on the image border, the gel's rim that never moves) or a
    cosine transform (``"neumann"``: zero normal slope at the border, z defined up to a constant and
    returned with zero mean). For GelSight-style sensors whose calibration gives gradients.

    Args:
        gx, gy: gradients dz/dx (along columns) and dz/dy (along rows) per pixel, ``[..., H, W]``.
        boundary: ``"dirichlet"`` (DST-I) or ``"neumann"`` (DCT-II).

    Returns:
        z, float64 ``[..., H, W]``.

    Example:
        >>> import numpy as np
        >>> yy, xx = np.mgrid[0:64, 0:64]
        >>> z = np.exp(-((xx - 32) ** 2 + (yy - 32) ** 2) / 128.0)  # a smooth bump, ~0 at the rim
        >>> gy, gx = np.gradient(z)
        >>> bool(np.abs(poisson_depth(gx, gy) - z).max() < 1e-2)
        True
    """
    gx = np.asarray(gx, dtype=np.float64)
    gy = np.asarray(gy, dtype=np.float64)
    if gx.shape != gy.shape or gx.ndim < 2:
        raise ValueError(f"gx and gy must share a shape [..., H, W], got {gx.shape} and {gy.shape}")
    if min(gx.shape[-2:]) < 3:
        raise ValueError(f"gradient images must be at least 3x3, got {gx.shape[-2:]}")
    check_finite_array("gx", gx)
    check_finite_array("gy", gy)
    height, width = gx.shape[-2:]
    # Divergence by central differences matches np.gradient's central-difference gradients.
    div = np.gradient(gx, axis=-1) + np.gradient(gy, axis=-2)
    if boundary == "dirichlet":
        f = div[..., 1:-1, 1:-1]
        i = np.arange(1, height - 1)[:, None]
        j = np.arange(1, width - 1)[None, :]
        # Eigenvalues of the 5-point Laplacian for the sine basis of a grid with zero border.
        eig = (2 * np.cos(np.pi * i / (height - 1)) - 2) + (2 * np.cos(np.pi * j / (width - 1)) - 2)
        coeffs = scipy.fft.dstn(f, type=1, axes=(-2, -1)) / eig
        z = np.zeros_like(div)
        z[..., 1:-1, 1:-1] = scipy.fft.idstn(coeffs, type=1, axes=(-2, -1))
        return z
    if boundary == "neumann":
        i = np.arange(height)[:, None]
        j = np.arange(width)[None, :]
        eig = (2 * np.cos(np.pi * i / height) - 2) + (2 * np.cos(np.pi * j / width) - 2)
        eig[0, 0] = 1.0  # the constant mode is free; it is set to zero below
        coeffs = scipy.fft.dctn(div, type=2, axes=(-2, -1)) / eig
        coeffs[..., 0, 0] = 0.0
        return scipy.fft.idctn(coeffs, type=2, axes=(-2, -1))
    raise ValueError(f"boundary must be 'dirichlet' or 'neumann', got {boundary!r}")


def depth_from_rgb(reference, current, noise_floor: float = 0.02) -> np.ndarray:
    """A contact depth proxy for uncalibrated RGB tactile sensors, ``[H, W]`` float32 >= 0.

    The gel's colour changes where it is pressed: the proxy is the per-pixel colour distance of
    ``current`` to the no-contact ``reference`` (in units of full scale, 0..~1.7), after removing
    the median change per channel (global exposure drift), with marker dots of either frame masked
    out and filled from their neighbourhood, smoothed, and minus ``noise_floor``. It is not a
    calibrated depth in mm, but it is zero without contact and grows with indentation, which is
    what the moments need.

    Args:
        reference: no-contact frame ``[H, W, 3]`` uint8.
        current: frame ``[H, W, 3]`` uint8 of the same size.
        noise_floor: colour distance treated as no contact (sensor noise, compression).
    """
    reference = np.asarray(reference)
    current = np.asarray(current)
    for name, image in (("reference", reference), ("current", current)):
        if image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"{name} must be an RGB image [H, W, 3], got {image.shape}")
    if reference.shape != current.shape:
        raise ValueError(f"reference {reference.shape} and current {current.shape} sizes differ")
    diff = current.astype(np.float32) - reference.astype(np.float32)
    diff -= np.median(diff.reshape(-1, 3), axis=0)
    magnitude = np.sqrt((diff * diff).sum(axis=-1)) / 255.0
    valid = ~(
        marker_mask(as_grey("reference", reference)) | marker_mask(as_grey("current", current))
    )
    valid = valid.astype(np.float32)
    # Normalised convolution fills the masked dots with the mean of their unmasked surroundings.
    height, width = magnitude.shape
    ksize = max(3, (min(height, width) // 16) | 1)
    num = cv2.GaussianBlur(magnitude * valid, (ksize, ksize), 0)
    den = cv2.GaussianBlur(valid, (ksize, ksize), 0)
    filled = num / np.maximum(den, 1e-6)
    return np.maximum(filled - noise_floor, 0.0).astype(np.float32)
