"""Running feature normalisation, kept as buffers so a model's ``state_dict`` carries it."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchrl_airl.checks import check_finite, check_last_dim

__all__ = ["NORMALIZER_MIN_STD", "RunningNormalizer"]

# Floor on a normaliser's standard deviation, so a constant feature does not blow up.
NORMALIZER_MIN_STD = 1e-6


class RunningNormalizer(nn.Module):
    """Running mean and variance of a feature vector, kept as buffers (saved in the state_dict).

    ``update`` merges a batch with Chan et al.'s parallel formula, so feeding data in chunks gives
    the same statistics as feeding it at once; ``reset`` forgets them.

    Example:
        >>> import torch
        >>> norm = RunningNormalizer(2)
        >>> x = torch.tensor([[0.0, 10.0], [2.0, 30.0]])
        >>> norm.update(x[:1]); norm.update(x[1:])
        >>> norm.mean.tolist(), norm.std.tolist()
        ([1.0, 20.0], [1.0, 10.0])
        >>> norm.normalize(x).tolist()
        [[-1.0, -1.0], [1.0, 1.0]]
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
        return (x - self.mean) / self.std

    def denormalize(self, x: Tensor) -> Tensor:
        # The unfloored std: a target that never varied (say a sparse reward before its first
        # success) is predicted as exactly that constant, not as the model's noise times the floor.
        return x * self.var.sqrt() + self.mean
