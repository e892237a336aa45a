"""Tactile features from vision-based tactile sensors (paper, section "Tactile Information").

The package, one concept per module:

- :mod:`~torchrl_airl.tactile.features`: the feature names (:data:`FEATURE_NAMES`, the paper's
  mu, Sigma, H(x), H(y); :data:`ALL_FEATURES` with the signed shear), their nominal
  normalisation, and :class:`TactileFeatureExtractor`, the stateful extractor of one sensor
  stream that the TorchRL transform, the Gymnasium wrapper, the command line and the hardware
  path share;
- :mod:`~torchrl_airl.tactile.moments`: the contact centroid and depth sum (:func:`depth_moments`);
- :mod:`~torchrl_airl.tactile.depth`: depth images from gradients (:func:`poisson_depth`) or
  from an RGB gel's colour change (:func:`depth_from_rgb`);
- :mod:`~torchrl_airl.tactile.markers`: the marker dots, found and tracked with Lucas-Kanade;
- :mod:`~torchrl_airl.tactile.flow`: the flow's entropies and mean shear;
- :mod:`~torchrl_airl.tactile.video`: the one video reader and the features of a recording;
- :mod:`~torchrl_airl.tactile.cli`: the command line, ``python -m torchrl_airl.tactile`` or
  ``airl-tactile-features``;
- :mod:`~torchrl_airl.tactile.plots`, :mod:`~torchrl_airl.tactile.synthetic` (gel images with
  known answers) and :mod:`~torchrl_airl.tactile.arrays` (the input checks).

Functions work on arrays (NumPy, and for :func:`depth_moments` also torch tensors).

Example:
    >>> import numpy as np
    >>> depth = np.zeros((64, 64), np.float32)
    >>> depth[10:20, 40:50] = 1.0
    >>> depth_moments(depth).round(4)
    array([  0.7031,   0.2344, 100.    ], dtype=float32)
"""

from torchrl_airl.tactile.arrays import as_grey, check_finite_array
from torchrl_airl.tactile.cli import main
from torchrl_airl.tactile.depth import depth_from_rgb, poisson_depth
from torchrl_airl.tactile.features import (
    ALL_FEATURES,
    COLUMN_FLIP_CENTRES,
    DEPTH_FEATURES,
    FEATURE_NAMES,
    FEATURE_NORMALIZATION,
    FLOW_FEATURES,
    SHEAR_FEATURES,
    TactileFeatureExtractor,
    validate_features,
)
from torchrl_airl.tactile.flow import FLOW_BIN_WIDTH_PX, flow_entropy, flow_shear
from torchrl_airl.tactile.markers import find_markers, track_markers
from torchrl_airl.tactile.moments import depth_moments
from torchrl_airl.tactile.plots import plot_features
from torchrl_airl.tactile.video import (
    TruncatedVideoWarning,
    VideoReader,
    read_video,
    video_features,
)

__all__ = [
    "ALL_FEATURES",
    "COLUMN_FLIP_CENTRES",
    "DEPTH_FEATURES",
    "FEATURE_NAMES",
    "FEATURE_NORMALIZATION",
    "FLOW_BIN_WIDTH_PX",
    "FLOW_FEATURES",
    "SHEAR_FEATURES",
    "TactileFeatureExtractor",
    "TruncatedVideoWarning",
    "VideoReader",
    "as_grey",
    "check_finite_array",
    "depth_from_rgb",
    "depth_moments",
    "find_markers",
    "flow_entropy",
    "flow_shear",
    "main",
    "plot_features",
    "poisson_depth",
    "read_video",
    "track_markers",
    "validate_features",
    "video_features",
]
