"""Stacked MLPs: ``E`` independent networks as ``[E, in, out]`` weights, one ``baddbmm`` a layer.

The ensemble, the reward model and the terminal value are all built from :class:`StackedMLP`
(the reward model and the value as ``E = 1``), so the packed planning copy
(:mod:`torchrl_airl.modules.packed`) has one network layout to pack.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.nn import functional as F

__all__ = ["ACTIVATIONS", "StackedMLP", "get_activation"]


# In-place activations: an out-of-place SiLU of a [5, 400, 200] block costs as much as the
# [5, 400, 200] x [5, 200, 200] bmm before it, an in-place ReLU about a fifth of it
# (benchmarks/planner.py). Module-level functions, not lambdas, so that the models pickle
# (multiprocess collectors, ``torch.save`` of a whole module).
def relu_(x: Tensor) -> Tensor:
    """In-place ReLU."""
    return x.relu_()


def silu_(x: Tensor) -> Tensor:
    """In-place SiLU."""
    return F.silu(x, inplace=True)


def tanh_(x: Tensor) -> Tensor:
    """In-place tanh."""
    return x.tanh_()


ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "relu": relu_,
    "silu": silu_,
    "elu": F.elu_,
    "tanh": tanh_,
}


def get_activation(name: str) -> Callable[[Tensor], Tensor]:
    """The in-place activation called ``name``, one of :data:`ACTIVATIONS`."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; expected one of {sorted(ACTIVATIONS)}")
    return ACTIVATIONS[name]


class StackedMLP(nn.Module):
    """``E`` independent MLPs as stacked weights ``[E, in, out]``: ``[E, P, in] -> [E, P, out]``.

    Args:
        members: ``E``.
        in_features, out_features: widths of the input and output.
        hidden_size: units per hidden layer.
        num_hidden_layers: hidden layers, ``>= 1``.
        activation: a name of :data:`ACTIVATIONS`.

    Example:
        >>> import torch
        >>> net = StackedMLP(3, 4, 2, hidden_size=8, num_hidden_layers=2, activation="relu")
        >>> net(torch.randn(3, 10, 4)).shape
        torch.Size([3, 10, 2])
        >>> net.matmul_flops(10)  # 2 FLOPs per multiply-add: 10 rows x 3 members x (32+64+16)
        6720
    """

    def __init__(
        self,
        members: int,
        in_features: int,
        out_features: int,
        hidden_size: int,
        num_hidden_layers: int,
        activation: str,
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        if num_hidden_layers < 1:
            raise ValueError("num_hidden_layers must be >= 1")
        sizes = [in_features] + [hidden_size] * num_hidden_layers + [out_features]
        kw = {"device": device, "dtype": dtype}
        self.weights = nn.ParameterList(
            [
                nn.Parameter(torch.empty(members, i, o, **kw))
                for i, o in zip(sizes[:-1], sizes[1:], strict=True)
            ]
        )
        self.biases = nn.ParameterList(
            [nn.Parameter(torch.empty(members, 1, o, **kw)) for o in sizes[1:]]
        )
        self.activation_name = activation
        self.act = get_activation(activation)
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        # nn.Linear's default init, member by member (uniform in +-1/sqrt(fan_in)); drawn from
        # ``generator`` where given, so a refit in a background thread does not depend on what
        # the other thread draws from torch's global one.
        for w, b in zip(self.weights, self.biases, strict=True):
            bound = 1.0 / math.sqrt(w.shape[1])
            nn.init.uniform_(w, -bound, bound, generator=generator)
            nn.init.uniform_(b, -bound, bound, generator=generator)

    def forward(self, x: Tensor) -> Tensor:  # [E, P, in] -> [E, P, out]
        h = torch.baddbmm(self.biases[0], x, self.weights[0])
        for w, b in zip(self.weights[1:], self.biases[1:], strict=True):
            h = torch.baddbmm(b, self.act(h), w)
        return h

    def matmul_flops(self, rows: int) -> int:
        """Multiply-add FLOPs (2 per MAC) of one forward over ``rows`` inputs per member."""
        members = self.weights[0].shape[0]
        return sum(2 * rows * members * w.shape[1] * w.shape[2] for w in self.weights)
