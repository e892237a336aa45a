"""The tactile features of the RL state, by name, and the extractor that computes them.

The features Tactile-AIRL adds to the RL state (:data:`FEATURE_NAMES`, the default list; a
caller's list sets the columns' order):

- ``mu_x, mu_y``: the contact centroid from the raw image moments of the depth image,
  :math:`\\mu = (m_{10}/m_{00},\\ m_{01}/m_{00})`, as a fraction of the image width and height
  (:func:`~torchrl_airl.tactile.moments.depth_moments`);
- ``sigma``: the depth sum :math:`\\Sigma = m_{00}`;
- ``h_x, h_y``: the entropies :math:`H(x) = -\\int p(x) \\log p(x) dx` and :math:`H(y)` of the
  x and y components of the gel's optical flow, measured on its marker dots with Lucas-Kanade;
  they grow with shear. Estimated as the Shannon entropy of a histogram of the components
  (:func:`~torchrl_airl.tactile.flow.flow_entropy`, bins of ``bin_width`` pixels), in nats: the
  values depend on the bin width.

Beyond the paper, :data:`SHEAR_FEATURES` (``shear_x, shear_y``): the mean marker displacement,
in pixels. The entropies measure how much the gel shears but not which way (a shear and its
reverse spread the flow alike); these keep the sign, which a task that has to undo a shear (the
screwing task: tool ahead of the nut or behind it) needs. :data:`ALL_FEATURES` lists both sets
in the order every output follows.

The stateful :class:`TactileFeatureExtractor` holds the no-contact reference and tracked markers
of one sensor stream and is what the TorchRL transform, the Gymnasium wrapper, the command line
and the hardware path share.

Example:
    >>> ALL_FEATURES
    ('mu_x', 'mu_y', 'sigma', 'h_x', 'h_y', 'shear_x', 'shear_y')
    >>> FEATURE_NORMALIZATION["sigma"]  # (location, scale)
    (0.0, 200.0)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from torchrl_airl.tactile.arrays import as_grey
from torchrl_airl.tactile.flow import FLOW_BIN_WIDTH_PX, flow_entropy, flow_shear
from torchrl_airl.tactile.markers import find_markers, lucas_kanade, pyramid_levels
from torchrl_airl.tactile.moments import depth_moments

__all__ = [
    "ALL_FEATURES",
    "COLUMN_FLIP_CENTRES",
    "DEPTH_FEATURES",
    "FEATURE_NAMES",
    "FEATURE_NORMALIZATION",
    "FLOW_FEATURES",
    "SHEAR_FEATURES",
    "TactileFeatureExtractor",
    "validate_features",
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

# Nominal location and scale of each tactile feature, used in place of statistics of random
# rollouts: random actions rarely touch the object, so the measured spread of the features would be
# about zero and normalising by it would blow up the first real contact. mu is a fraction of the
# pad (0.5 without contact); sigma, in mm x pixels at 64x64, reaches a few hundred while a scripted
# pusher pushes the ball (its peak over three PushBall episodes of envs/scripted.py's pusher: 170
# to 820); the flow entropies are a few nats (docs/tactile.md); the signed shear, in pixels, is
# +-0.5 at ScrewNut's slip limit (64x64) and swings by +-4 while the GelSight recording slides
# (240x320; tests/test_tactile_cli.py::test_the_slide_shears_the_gel_one_way_and_then_back).
FEATURE_NORMALIZATION = {
    "mu_x": (0.5, 0.5),
    "mu_y": (0.5, 0.5),
    "sigma": (0.0, 200.0),
    "h_x": (0.0, 2.0),
    "h_y": (0.0, 2.0),
    "shear_x": (0.0, 0.5),
    "shear_y": (0.0, 0.5),
}


def validate_features(features: Sequence[str]) -> tuple[str, ...]:
    """``features`` as a tuple, checked: a non-empty subset of :data:`ALL_FEATURES`, no repeats.

    Example:
        >>> validate_features(["h_y", "sigma"])
        ('h_y', 'sigma')
    """
    features = tuple(features)
    unknown = [f for f in features if f not in ALL_FEATURES]
    if unknown or not features:
        raise ValueError(f"features must be a non-empty subset of {ALL_FEATURES}, got {features}")
    if len(set(features)) != len(features):
        raise ValueError(f"features must not repeat a name, got {features}")
    # The caller's order is the columns' order: code that indexes the observation by its own
    # list (the recipes' normalisation and mirror maps) then finds each feature where it looks.
    return features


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
        self.features = validate_features(features)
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
        grey = as_grey("rgb", rgb)
        self.reference = np.asarray(rgb).copy()
        self._previous = grey
        self._reference_points = find_markers(grey)
        self._points = self._reference_points.copy()
        self._levels = pyramid_levels(self._reference_points)

    def flow(self, rgb) -> tuple[np.ndarray, np.ndarray]:
        """Track the markers into ``rgb``; returns reference positions and flow, ``[N, 2]`` each."""
        if self._previous is None:
            self._set_reference(rgb)
        grey = as_grey("rgb", rgb)
        if grey.shape != self._previous.shape:
            raise ValueError(
                f"frame size {grey.shape} differs from the reference {self._previous.shape}"
            )
        moved, ok = lucas_kanade(self._previous, grey, self._points, self._levels)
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
