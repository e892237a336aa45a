"""Temporally correlated (coloured) Gaussian noise for action sequences.

Power-law noise has a power spectral density ``S(f) ~ 1 / f ** beta``: ``beta = 0`` is white
noise (each step independent), 1 pink, 2 red (Brownian-like). Action sequences sampled with
``beta > 0`` keep a direction for several steps, so a planner's candidates contain sustained
motions (a push held for ten decisions) that i.i.d. steps almost never produce. iCEM (Pinneri
et al. 2020, "Sample-efficient Cross-Entropy Method for Real-time Planning") samples its CEM
candidates this way.

The sampler follows Timmer and Koenig (1995), as the ``colorednoise`` package does: Gaussian
Fourier coefficients scaled by ``f ** (-beta / 2)``, an inverse real FFT, and a division by its
exact standard deviation, so that every step has unit variance for any ``beta``. It is
written in torch for a ``torch.Generator``, a device and a batch of sequences.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["check_beta", "colored_noise"]


def check_beta(beta: float) -> float:
    """``beta`` as a float, or a ``ValueError`` unless it is a finite number >= 0.

    Draws nothing, so that validating a sampler's settings leaves every random stream as it is.
    """
    beta = float(beta)
    if beta < 0 or not math.isfinite(beta):
        raise ValueError(f"beta must be a finite number >= 0, got {beta}")
    return beta


def colored_noise(
    shape: Sequence[int],
    beta: float,
    *,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Standard Gaussian noise of ``shape``, correlated along its last axis with PSD ``1/f**beta``.

    Each entry has unit variance; ``beta = 0`` draws i.i.d. normals.

    Example:
        >>> import torch
        >>> g = torch.Generator().manual_seed(0)
        >>> x = colored_noise((20000, 16), beta=2.0, generator=g)  # [sequences, steps]
        >>> round(x.var().item(), 1)
        1.0
        >>> lag1 = (x[:, 1:] * x[:, :-1]).mean() / x.var()
        >>> bool(lag1 > 0.7)  # red noise keeps its direction from step to step
        True
    """
    beta = check_beta(beta)
    shape = tuple(shape)
    if len(shape) == 0:
        raise ValueError("shape needs at least one axis (the correlated one, last)")
    steps = shape[-1]
    if beta == 0 or steps < 2:
        return torch.randn(shape, generator=generator, device=device, dtype=dtype)
    freqs = torch.fft.rfftfreq(steps, device=device, dtype=torch.float64)
    # The mean (f = 0) gets the lowest resolved frequency's weight, not an infinite one.
    freqs[0] = 1.0 / steps
    scale = freqs ** (-beta / 2.0)
    # Exact std of each step of the inverse transform: the mean and (even length) the Nyquist
    # term are real with variance 2 s^2, every other frequency contributes 4 s^2.
    weights = torch.full_like(scale, 4.0)
    weights[0] = 2.0
    if steps % 2 == 0:
        weights[-1] = 2.0
    sigma = torch.sqrt((weights * scale**2).sum()) / steps
    coeffs = torch.randn(
        (*shape[:-1], freqs.numel(), 2), generator=generator, device=device, dtype=torch.float64
    )
    real, imag = coeffs[..., 0] * scale, coeffs[..., 1] * scale
    if steps % 2 == 0:
        imag[..., -1] = 0.0
        real[..., -1] *= math.sqrt(2.0)
    imag[..., 0] = 0.0
    real[..., 0] *= math.sqrt(2.0)
    x = torch.fft.irfft(torch.complex(real, imag), n=steps) / sigma
    return x.to(dtype)
