"""Features of the markers' flow field: its entropies (the paper's H(x), H(y)) and mean shear.

Example:
    >>> import numpy as np
    >>> flow = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])  # sheared along x
    >>> flow_entropy(flow).round(4), flow_shear(flow)
    (array([1.3863, 0.    ], dtype=float32), array([1.5, 0. ], dtype=float32))
"""

from __future__ import annotations

import numpy as np

from torchrl_airl.tactile.arrays import check_finite_array

__all__ = ["FLOW_BIN_WIDTH_PX", "flow_entropy", "flow_shear"]

# Histogram bin width of the flow entropy, in pixels: a quarter pixel is about the precision of
# pyramidal Lucas-Kanade on marker dots, so finer bins would measure tracking noise, not shear.
FLOW_BIN_WIDTH_PX = 0.25


def _as_flow(flow) -> np.ndarray:
    """``flow`` as float64 ``[..., N, 2]``, or a ValueError naming what is wrong."""
    flow = np.asarray(flow, dtype=np.float64)
    if flow.ndim < 2 or flow.shape[-1] != 2:
        raise ValueError(f"flow must have shape [..., N, 2], got {flow.shape}")
    check_finite_array("flow", flow)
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
