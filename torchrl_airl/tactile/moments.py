"""Contact centroid and depth sum of tactile depth images: the paper's mu and Sigma.

Example:
    >>> import numpy as np
    >>> depth = np.zeros((64, 64), np.float32)
    >>> depth[10:20, 40:50] = 1.0
    >>> depth_moments(depth).round(4)
    array([  0.7031,   0.2344, 100.    ], dtype=float32)
"""

from __future__ import annotations

import numpy as np
import torch

from torchrl_airl.tactile.arrays import check_finite_array

__all__ = ["depth_moments"]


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
    check_finite_array("depth", d)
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
