"""Tactile features from vision-based tactile sensors (paper, section "Tactile Information").

The features Tactile-AIRL adds to the RL state (:data:`FEATURE_NAMES`, the default list; a
caller's list sets the columns' order):

- ``mu_x, mu_y``: the contact centroid from the raw image moments of the depth image,
  :math:`\\mu = (m_{10}/m_{00},\\ m_{01}/m_{00})`, as a fraction of the image width and height;
- ``sigma``: the depth sum :math:`\\Sigma = m_{00}`;
- ``h_x, h_y``: the entropies :math:`H(x) = -\\int p(x) \\log p(x) dx` and :math:`H(y)` of the
  x and y components of the gel's optical flow, measured on its marker dots with Lucas-Kanade;
  they grow with shear. Estimated as the Shannon entropy of a histogram of the components
  (:func:`flow_entropy`, bins of ``bin_width`` pixels), in nats: the values depend on the bin
  width.

Beyond the paper, :data:`SHEAR_FEATURES` (``shear_x, shear_y``): the mean marker displacement,
in pixels. The entropies measure how much the gel shears but not which way (a shear and its
reverse spread the flow alike); these keep the sign, which a task that has to undo a shear (the
screwing task: tool ahead of the nut or behind it) needs. :data:`ALL_FEATURES` lists both sets
in the order every output follows.

Functions work on arrays (NumPy, and for :func:`depth_moments` also torch tensors); the stateful
:class:`TactileFeatureExtractor` holds the no-contact reference and tracked markers of one sensor
stream and is what the TorchRL transform, the Gymnasium wrapper, the command line and the hardware
path share.

Command line, for a real recording (frame ``N``, default 0, is the no-contact reference)::

    python -m torchrl_airl.tactile VIDEO --csv OUT.csv [--reference N] [--plot OUT.png]

Example:
    >>> import numpy as np
    >>> depth = np.zeros((64, 64), np.float32)
    >>> depth[10:20, 40:50] = 1.0
    >>> depth_moments(depth).round(4)
    array([  0.7031,   0.2344, 100.    ], dtype=float32)
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import scipy.fft
import torch

__all__ = [
    "ALL_FEATURES",
    "COLUMN_FLIP_CENTRES",
    "DEPTH_FEATURES",
    "FEATURE_NAMES",
    "FLOW_FEATURES",
    "SHEAR_FEATURES",
    "TactileFeatureExtractor",
    "depth_from_rgb",
    "depth_moments",
    "find_markers",
    "flow_entropy",
    "flow_shear",
    "poisson_depth",
    "track_markers",
]

DEPTH_FEATURES = ("mu_x", "mu_y", "sigma")
FLOW_FEATURES = ("h_x", "h_y")
FEATURE_NAMES = DEPTH_FEATURES + FLOW_FEATURES  # the paper's, and the default everywhere
SHEAR_FEATURES = ("shear_x", "shear_y")
ALL_FEATURES = FEATURE_NAMES + SHEAR_FEATURES
# The features that an image whose columns are reversed changes, and the centre each reflects
# about: mu_x -> 1 - mu_x, shear_x -> -shear_x (a reversed image negates the x flow). mu_y and
# sigma keep their values; so do h_x and h_y, the flow histogram's bins being symmetric about 0.
COLUMN_FLIP_CENTRES = {"mu_x": 0.5, "shear_x": 0.0}

# Histogram bin width of the flow entropy, in pixels: a quarter pixel is about the precision of
# pyramidal Lucas-Kanade on marker dots, so finer bins would measure tracking noise, not shear.
FLOW_BIN_WIDTH_PX = 0.25

# Lucas-Kanade settings: a window that covers a marker dot and its ring of background at both the
# simulated 64x64 and the real 240x320 sizes.
LK_WIN_SIZE = (15, 15)
# A pyramid level halves the image; once the dot spacing shrinks below about this many pixels the
# regular grid aliases and markers lock onto their neighbours (measured: a 12 px grid tracked with
# 3 levels jumped by whole spacings, with 1 level stayed exact).
LK_MIN_SPACING_PX = 6.0
LK_MAX_LEVEL = 3
LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def _check_finite(name: str, array) -> None:
    finite = (
        torch.isfinite(array).all() if isinstance(array, torch.Tensor) else np.isfinite(array).all()
    )
    if not bool(finite):
        raise ValueError(f"{name} contains NaN or inf values")


def depth_moments(depth, min_sigma: float = 0.0):
    """Contact centroid and depth sum of tactile depth images, from raw image moments.

    .. math:: \\mu = (m_{10}/m_{00},\\ m_{01}/m_{00}), \\qquad \\Sigma = m_{00},
        \\qquad m_{ij} = \\sum_{x,y} x^i y^j\\, d(x, y)

    with pixel centres at ``(j + 0.5) / W`` and ``(i + 0.5) / H``, so mu is a fraction of the width
    and height in [0, 1]. Negative depth (noise, a gel bulging outwards) is clipped to 0 first.
    Without contact (sigma = 0) mu is the image centre (0.5, 0.5), never NaN.

    Args:
        depth: indentation ``[..., H, W]``, a NumPy array or a torch tensor.
        min_sigma: a depth sum at or below it counts as no contact (sigma 0, mu the centre). 0
            (default) suits a simulated gel, exactly flat without contact; a real sensor's
            depth proxy leaves drift and specks whose centroid is meaningless (in the GelSight
            recording the frames before the first press sum to at most 3.8 and the press
            reaches 26 in its first frame, 2400 in the median: 10 separates them there).

    Returns:
        ``[..., 3]`` = (mu_x, mu_y, sigma), float32, of the input's kind (and device).

    Raises:
        ValueError: if ``depth`` has fewer than two dimensions or contains NaN or inf.

    Example:
        >>> import torch
        >>> depth = torch.zeros(2, 32, 32)
        >>> depth[1, 0:4, 0:4] = 2.0
        >>> depth_moments(depth)
        tensor([[ 0.5000,  0.5000,  0.0000],
                [ 0.0625,  0.0625, 32.0000]])
    """
    is_numpy = not isinstance(depth, torch.Tensor)
    d = torch.as_tensor(np.asarray(depth) if is_numpy else depth)
    if d.ndim < 2:
        raise ValueError(f"depth must have shape [..., H, W], got {tuple(d.shape)}")
    _check_finite("depth", d)
    d = d.to(torch.float32).clamp_min(0.0)
    height, width = d.shape[-2:]
    xs = (torch.arange(width, dtype=d.dtype, device=d.device) + 0.5) / width
    ys = (torch.arange(height, dtype=d.dtype, device=d.device) + 0.5) / height
    m00 = d.sum(dim=(-2, -1))
    m10 = d.sum(dim=-2) @ xs
    m01 = d.sum(dim=-1) @ ys
    if not min_sigma >= 0:
        raise ValueError(f"min_sigma must be >= 0, got {min_sigma}")
    touching = m00 > min_sigma
    safe = torch.where(touching, m00, torch.ones_like(m00))
    mu_x = torch.where(touching, m10 / safe, torch.full_like(m00, 0.5))
    mu_y = torch.where(touching, m01 / safe, torch.full_like(m00, 0.5))
    out = torch.stack([mu_x, mu_y, torch.where(touching, m00, torch.zeros_like(m00))], dim=-1)
    return out.numpy() if is_numpy else out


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
    _check_finite("gx", gx)
    _check_finite("gy", gy)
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


def _as_grey(name: str, image) -> np.ndarray:
    image = np.asarray(image)
    colour = image.ndim == 3 and image.shape[-1] == 3
    if not (colour or image.ndim == 2):
        raise ValueError(
            f"{name} must be a grey [H, W] or colour [H, W, 3] image, got {image.shape}"
        )
    if image.dtype != np.uint8:
        # Checked and clipped before any cast to uint8: a cast passes NaN on as garbage and wraps
        # 300 round to 44.
        _check_finite(name, image)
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


def _dark_dots(grey: np.ndarray) -> np.ndarray:
    """uint8 mask (255) of pixels darker than their neighbourhood: the marker dots."""
    height, width = grey.shape
    # An odd window of about a tenth of the image spans several dots at both 64x64 and 240x320.
    block = max(7, (min(height, width) // 10) | 1)
    return cv2.adaptiveThreshold(
        grey, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, block, 10
    )


def _marker_mask(grey: np.ndarray) -> np.ndarray:
    height, width = grey.shape
    # Dilated, so that the dark rim that blurs around each dot is masked too.
    radius = max(1, min(height, width) // 80)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(_dark_dots(grey), kernel) > 0


def find_markers(grey, min_area: int = 2, max_area_fraction: float = 0.01) -> np.ndarray:
    """Centres of the gel's dark marker dots in a grey image, ``[N, 2]`` float32 (x, y) pixels.

    A dot is a connected region darker than its neighbourhood (adaptive threshold over a window of
    about three dot spacings), of at least ``min_area`` pixels and at most ``max_area_fraction``
    of the image; its centre is the region's centroid.
    """
    grey = _as_grey("grey", grey)
    height, width = grey.shape
    mask = _dark_dots(grey)
    count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = (area >= min_area) & (area <= max_area_fraction * height * width)
    return centroids[1:][keep].astype(np.float32).reshape(-1, 2)


def _pyramid_levels(points: np.ndarray) -> int:
    """Pyramid levels that keep the marker grid from aliasing: spacing / 2**level >= the minimum."""
    if len(points) < 2:
        return 0
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(dist, np.inf)
    spacing = float(np.median(dist.min(axis=1)))
    return int(np.clip(np.floor(np.log2(max(spacing, 1.0) / LK_MIN_SPACING_PX)), 0, LK_MAX_LEVEL))


def _lucas_kanade(previous: np.ndarray, current: np.ndarray, points: np.ndarray, levels: int):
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
    reference = _as_grey("reference", reference)
    current = _as_grey("current", current)
    if reference.shape != current.shape:
        raise ValueError(f"reference {reference.shape} and current {current.shape} sizes differ")
    points = find_markers(reference) if points is None else np.asarray(points, np.float32)
    if points.ndim != 2 or points.shape[-1] != 2:
        raise ValueError(f"points must have shape [N, 2], got {points.shape}")
    points = points.astype(np.float32)
    moved, ok = _lucas_kanade(reference, current, points, _pyramid_levels(points))
    return points[ok], (moved - points)[ok]


def _as_flow(flow) -> np.ndarray:
    """``flow`` as float64 ``[..., N, 2]``, or a ValueError naming what is wrong."""
    flow = np.asarray(flow, dtype=np.float64)
    if flow.ndim < 2 or flow.shape[-1] != 2:
        raise ValueError(f"flow must have shape [..., N, 2], got {flow.shape}")
    _check_finite("flow", flow)
    return flow


def flow_entropy(flow, bin_width: float = FLOW_BIN_WIDTH_PX) -> np.ndarray:
    """Entropies (h_x, h_y) of the distributions of the flow's x and y components, in nats.

    Estimator: a fixed-width histogram, bins of ``bin_width`` pixels centred on multiples of it
    (so zero flow falls in one bin), and the Shannon entropy :math:`-\\sum_k p_k \\log p_k` of the
    bin frequencies. A rigid translation of the whole gel puts every marker in one bin and gives 0;
    a shear field, which displaces markers under the contact more than those around it, spreads
    the component along the shear, and the entropy grows about as the log of its amplitude.

    Args:
        flow: ``[..., N, 2]`` displacements (x, y) in pixels.
        bin_width: histogram bin width in pixels.

    Returns:
        ``[..., 2]`` float32; 0 for fewer than two markers.

    Example:
        >>> import numpy as np
        >>> x = np.linspace(0.0, 1.0, 100)
        >>> shear = np.stack([3.0 * x, np.zeros_like(x)], axis=-1)  # along x
        >>> h = flow_entropy(shear)
        >>> bool(h[0] > h[1] == 0.0)
        True
    """
    flow = _as_flow(flow)
    if not bin_width > 0:
        raise ValueError(f"bin_width must be positive, got {bin_width}")
    batch_shape = flow.shape[:-2]
    if flow.shape[-2] < 2:
        return np.zeros((*batch_shape, 2), dtype=np.float32)
    bins = np.rint(flow.reshape(-1, *flow.shape[-2:]) / bin_width).astype(np.int64)
    out = np.zeros((bins.shape[0], 2), dtype=np.float32)
    for b in range(bins.shape[0]):
        for axis in range(2):
            values = bins[b, :, axis]
            counts = np.bincount(values - values.min())
            p = counts[counts > 0] / values.size
            out[b, axis] = max(0.0, float(-(p * np.log(p)).sum()))  # no -0.0 for one bin
    return out.reshape(*batch_shape, 2)


def flow_shear(flow) -> np.ndarray:
    """The gel's net shear (shear_x, shear_y): the mean marker displacement, pixels, signed.

    .. math:: \\bar v = \\frac{1}{N} \\sum_{n=1}^{N} (p_n - p_n^{\\mathrm{ref}})

    Args:
        flow: ``[..., N, 2]`` displacements (x, y) in pixels.

    Returns:
        ``[..., 2]`` float32; 0 without markers.

    Example:
        >>> import numpy as np
        >>> down = np.array([[0.0, 2.0], [0.0, 1.0]])  # markers dragged down the image
        >>> flow_shear(down), flow_shear(-down)
        (array([0. , 1.5], dtype=float32), array([ 0. , -1.5], dtype=float32))
    """
    flow = _as_flow(flow)
    if flow.shape[-2] == 0:
        return np.zeros((*flow.shape[:-2], 2), dtype=np.float32)
    return flow.mean(axis=-2).astype(np.float32)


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
        _marker_mask(_as_grey("reference", reference)) | _marker_mask(_as_grey("current", current))
    )
    valid = valid.astype(np.float32)
    # Normalised convolution fills the masked dots with the mean of their unmasked surroundings.
    height, width = magnitude.shape
    ksize = max(3, (min(height, width) // 16) | 1)
    num = cv2.GaussianBlur(magnitude * valid, (ksize, ksize), 0)
    den = cv2.GaussianBlur(valid, (ksize, ksize), 0)
    filled = num / np.maximum(den, 1e-6)
    return np.maximum(filled - noise_floor, 0.0).astype(np.float32)


class TactileFeatureExtractor:
    """Tactile features of one sensor stream, with its no-contact reference and tracked markers.

    Depth features (mu, sigma) need only the current depth image; flow features (h_x, h_y, and
    shear_x, shear_y) follow the marker dots from the reference frame frame by frame
    (Lucas-Kanade from the previous frame, which follows larger motions than tracking from the
    reference directly), and measure the displacement from their reference positions.

    Args:
        features: which of :data:`ALL_FEATURES` to return, in the order given (no repeats).
        bin_width: histogram bin width of :func:`flow_entropy`, pixels.
        min_sigma: contact threshold of :func:`depth_moments`.

    Example:
        >>> import numpy as np
        >>> extractor = TactileFeatureExtractor(features=("sigma", "h_x", "h_y"))
        >>> rgb = np.full((64, 64, 3), 180, np.uint8)
        >>> extractor.reset(rgb)
        >>> extractor(depth=np.zeros((64, 64), np.float32), rgb=rgb)
        array([0., 0., 0.], dtype=float32)
    """

    def __init__(
        self,
        features: Sequence[str] = FEATURE_NAMES,
        bin_width: float = FLOW_BIN_WIDTH_PX,
        min_sigma: float = 0.0,
    ):
        self.features = _validate_features(features)
        self.bin_width = bin_width
        self.min_sigma = min_sigma
        self.needs_depth = any(f in DEPTH_FEATURES for f in self.features)
        self.needs_flow = any(f in FLOW_FEATURES + SHEAR_FEATURES for f in self.features)
        self._index = [ALL_FEATURES.index(f) for f in self.features]
        self.reset()

    def reset(self, rgb=None) -> None:
        """Forget the tracked markers; ``rgb`` (else the next frame seen) is the new reference."""
        self.reference = None
        self._previous = None
        self._reference_points = None
        self._points = None
        if rgb is not None:
            self._set_reference(rgb)

    def _set_reference(self, rgb) -> None:
        grey = _as_grey("rgb", rgb)
        self.reference = np.asarray(rgb).copy()
        self._previous = grey
        self._reference_points = find_markers(grey)
        self._points = self._reference_points.copy()
        self._levels = _pyramid_levels(self._reference_points)

    def flow(self, rgb) -> tuple[np.ndarray, np.ndarray]:
        """Track the markers into ``rgb``; returns reference positions and flow, ``[N, 2]`` each."""
        if self._previous is None:
            self._set_reference(rgb)
        grey = _as_grey("rgb", rgb)
        if grey.shape != self._previous.shape:
            raise ValueError(
                f"frame size {grey.shape} differs from the reference {self._previous.shape}"
            )
        moved, ok = _lucas_kanade(self._previous, grey, self._points, self._levels)
        # A marker lost in one frame keeps its last position rather than leaving the set, so the
        # flow field keeps one entry per marker of the reference.
        self._points[ok] = moved[ok]
        self._previous = grey
        return self._reference_points, self._points - self._reference_points

    def __call__(self, depth=None, rgb=None) -> np.ndarray:
        """Features of one frame, float32 ``[len(features)]``."""
        values = np.zeros(len(ALL_FEATURES), dtype=np.float32)
        if self.needs_depth:
            if depth is None:
                raise ValueError(f"features {self.features} need a depth image")
            values[:3] = depth_moments(np.asarray(depth, dtype=np.float32), self.min_sigma)
        if self.needs_flow:
            if rgb is None:
                raise ValueError(f"features {self.features} need an RGB image for the optical flow")
            _, flow = self.flow(rgb)
            values[3:5] = flow_entropy(flow, self.bin_width)
            values[5:] = flow_shear(flow)
        return values[self._index]


def _validate_features(features: Sequence[str]) -> tuple[str, ...]:
    features = tuple(features)
    unknown = [f for f in features if f not in ALL_FEATURES]
    if unknown or not features:
        raise ValueError(f"features must be a non-empty subset of {ALL_FEATURES}, got {features}")
    if len(set(features)) != len(features):
        raise ValueError(f"features must not repeat a name, got {features}")
    # The caller's order is the columns' order: code that indexes the observation by its own
    # list (the recipes' normalisation and mirror maps) then finds each feature where it looks.
    return features


def read_video(path) -> tuple[list[np.ndarray], float]:
    """All frames of a video file as RGB uint8 arrays, and its frame rate.

    Decoding stops at the first frame that does not decode. If that leaves fewer frames than the
    container's header announces, a ``UserWarning`` names both counts: the file is most likely
    truncated (a copy or a recording cut short), and the frames after the break are missing.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the file cannot be decoded as video.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"video file not found: {path}")
    capture = cv2.VideoCapture(str(path))
    try:
        frames = []
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
        fps = capture.get(cv2.CAP_PROP_FPS)
        announced = capture.get(cv2.CAP_PROP_FRAME_COUNT)
    finally:
        capture.release()
    if not frames:
        raise ValueError(f"cannot read any frame from {path}: not a video file OpenCV can decode")
    # A stream without a frame count in its header reports 0 (or garbage): only a positive
    # count is a promise to check.
    if announced and math.isfinite(announced) and 0 < len(frames) < announced:
        warnings.warn(
            f"{path}: decoded {len(frames)} frames, but its header announces {int(announced)}; "
            "the file is probably truncated",
            stacklevel=2,
        )
    return frames, float(fps) if fps and math.isfinite(fps) else 0.0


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


def plot_features(rows: np.ndarray, path, fps: float = 0.0, title: str = "") -> None:
    """Save a plot of the :data:`ALL_FEATURES` over a recording (one panel each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(rows)) / fps if fps > 0 else np.arange(len(rows))
    fig, axes = plt.subplots(len(ALL_FEATURES), 1, sharex=True, figsize=(8, 10))
    for k, (ax, name) in enumerate(zip(axes, ALL_FEATURES, strict=True)):
        ax.plot(t, rows[:, k], lw=1.2)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]" if fps > 0 else "frame")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_airl.tactile",
        description="Tactile features (mu_x, mu_y, sigma, h_x, h_y, shear_x, shear_y) of every "
        "frame of a recording.",
    )
    parser.add_argument(
        "video", help="video file of a vision-based tactile sensor (e.g. GelSight Mini)"
    )
    parser.add_argument("--csv", required=True, help="output CSV: frame and one column per feature")
    parser.add_argument("--reference", type=int, default=0, help="no-contact reference frame (0)")
    parser.add_argument("--plot", help="also save a PNG plot of the features")
    parser.add_argument(
        "--min-sigma",
        type=float,
        default=0.0,
        help="depth sum at or below which a frame counts as no contact (0: any)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        frames, fps = read_video(args.video)
        rows = video_features(
            frames, reference=args.reference, progress=not args.quiet, min_sigma=args.min_sigma
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    header = "frame," + ",".join(ALL_FEATURES)
    table = np.column_stack([np.arange(len(rows)), rows])
    fmt = ["%d"] + ["%.6g"] * len(ALL_FEATURES)
    np.savetxt(out, table, delimiter=",", header=header, comments="", fmt=fmt)
    if args.plot:
        plot_features(rows, args.plot, fps, title=Path(args.video).name)
    print(f"wrote {len(rows)} frames to {out}" + (f" and {args.plot}" if args.plot else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
