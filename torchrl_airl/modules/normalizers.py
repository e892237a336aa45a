"""Running feature normalisation, kept as buffers so a model's ``state_dict`` carries it."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchrl_airl.checks import check_finite, check_last_dim

__all__ = ["NORMALIZER_MIN_STD", "SPREAD_RTOL", "RunningNormalizer"]

# Floor on a normaliser's standard deviation, and the absolute part of the spread test below.
NORMALIZER_MIN_STD = 1e-6
# A feature has no spread when its std is within this fraction of its mean's magnitude: float32
# keeps ~7 digits, so a quantity computed from values of that size carries rounding of about
# 1e-7 of them (a constant descent's change measured a variance of 8e-15 after normalisation).
SPREAD_RTOL = 1e-5


class RunningNormalizer(nn.Module):
    """Running mean and variance of a feature vector, kept as buffers (saved in the state_dict).

    ``update`` merges a batch with Chan et al.'s parallel formula, so feeding data in chunks gives
    the same statistics as feeding it at once; ``reset`` forgets them.

    A feature with no spread in the data (:attr:`spread`: a constant, up to float32 rounding)
    normalises to 0 whatever its value: a model has learnt nothing about it, and dividing a new
    value by the std floor would feed it in at ~1e6 standard deviations (a touch feature at the
    first imagined contact, before any contact was in the data).

    Example:
        >>> import torch
        >>> norm = RunningNormalizer(2)
        >>> x = torch.tensor([[0.0, 10.0], [2.0, 30.0]])
        >>> norm.update(x[:1]); norm.update(x[1:])
        >>> norm.mean.tolist(), norm.std.tolist()
        ([1.0, 20.0], [1.0, 10.0])
        >>> norm.normalize(x).tolist()
        [[-1.0, -1.0], [1.0, 1.0]]
        >>> flat = RunningNormalizer(1)
        >>> flat.update(torch.zeros(5, 1))  # never changed
        >>> flat.spread.tolist(), flat.normalize(torch.tensor([[26.0]])).tolist()
        ([False], [[0.0]])
    """

    count: Tensor
    mean: Tensor
    var: Tensor

    def __init__(self, dim: int, *, device=None, dtype=None) -> None:
        super().__init__()
        self.dim = dim
        kw = {"device": device, "dtype": dtype}
        self.register_buffer("count", torch.zeros((), **kw))
        self.register_buffer("mean", torch.zeros(dim, **kw))
        self.register_buffer("var", torch.ones(dim, **kw))

    @property
    def std(self) -> Tensor:
        return self.var.sqrt().clamp_min(NORMALIZER_MIN_STD)

    @property
    def spread(self) -> Tensor:
        """``[D]`` bool: the features whose std exceeds ``max(1e-6, 1e-5 * |mean|)``."""
        return self.has_spread()

    def has_spread(self, scale: Tensor | None = None) -> Tensor:
        """``[D]`` bool: std above ``max(1e-6, 1e-5 * (|mean| + scale))``.

        ``scale`` is the magnitude of what the statistics were computed from, where that is
        larger than their mean: a change ``o_t+1 - o_t`` of a feature near 1000 carries the
        float32 rounding of 1000, not of the change.
        """
        magnitude = self.mean.abs() if scale is None else self.mean.abs() + scale
        return self.var.sqrt() > (SPREAD_RTOL * magnitude).clamp_min(NORMALIZER_MIN_STD)

    @property
    def inv_std(self) -> Tensor:
        """``1 / std`` where there is :attr:`spread`, 0 elsewhere: ``normalize`` as a scale."""
        return torch.where(self.spread, self.std.reciprocal(), 0.0)

    def reset(self) -> None:
        self.count.zero_()
        self.mean.zero_()
        self.var.fill_(1.0)

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        check_last_dim("normalizer input", x, self.dim)
        check_finite("normalizer input", x)
        x = x.reshape(-1, self.dim).to(self.mean)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        if self.count == 0:
            self.mean.copy_(batch_mean)
            self.var.copy_(batch_var)
        else:
            m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
            self.mean.add_(delta * n / total)
            self.var.copy_(m2 / total)
        self.count.copy_(total)

    def normalize(self, x: Tensor) -> Tensor:
        return torch.where(self.spread, (x - self.mean) / self.std, 0.0)

    def denormalize(self, x: Tensor) -> Tensor:
        # The unfloored std: a target that never varied (say a sparse reward before its first
        # success) is predicted as exactly that constant, not as the model's noise times the floor.
        return x * self.var.sqrt() + self.mean
