"""Input checks shared by the models, losses and planner: each names the bad input and why.

A NaN or an inf that reaches a normaliser poisons every later prediction long after the transition
that caused it, and a float64 tensor fails deep inside a matmul: these checks catch both at the
boundary, by the name of the input, before anything is updated.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor
from torchrl.data import Bounded

__all__ = ["check_dtype", "check_feature_indices", "check_finite", "check_last_dim"]


def check_finite(name: str, x: Tensor) -> None:
    """Raise ``ValueError`` naming ``name`` if ``x`` holds a NaN or an inf.

    Example:
        >>> import torch
        >>> check_finite("obs", torch.ones(2))
        >>> check_finite("obs", torch.tensor([1.0, float("inf")]))
        Traceback (most recent call last):
        ...
        ValueError: obs contains inf
    """
    # inf too: one infinite observation in a fit leaves the normaliser's mean at inf and every
    # later prediction NaN, long after the transition that caused it.
    if not torch.isfinite(x).all():
        kind = "NaN" if torch.isnan(x).any() else "inf"
        raise ValueError(f"{name} contains {kind}")


def check_dtype(name: str, x: Tensor, dtype: torch.dtype) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``x`` is of the model's ``dtype``."""
    if x.dtype != dtype:
        raise ValueError(
            f"{name} is {x.dtype} but the model is {dtype}: cast it first (for an env, TorchRL's "
            "DoubleToFloat transform)"
        )


def check_last_dim(name: str, x: Tensor, dim: int) -> None:
    """Raise ``ValueError`` unless ``x`` ends with a feature axis of size ``dim``."""
    if x.dim() == 0 or x.shape[-1] != dim:
        raise ValueError(f"{name} must end with a feature axis of size {dim}, got shape {x.shape}")


def check_feature_indices(
    name: str, dims: Sequence[int] | None, num_features: int
) -> list[int] | None:
    """``dims`` as a list of distinct indices in ``[0, num_features)``; ``None`` passes through.

    Example:
        >>> check_feature_indices("input_dims", (2, 0), 3)
        [2, 0]
        >>> check_feature_indices("input_dims", [0, 0], 3)
        Traceback (most recent call last):
        ...
        ValueError: input_dims must be distinct indices of the 3 features, got [0, 0]
    """
    if dims is None:
        return None
    out = [int(d) for d in dims]
    if not out or not all(0 <= d < num_features for d in out) or len(set(out)) != len(out):
        raise ValueError(
            f"{name} must be distinct indices of the {num_features} features, got {list(dims)}"
        )
    return out


def check_action_spec(spec: Bounded, action_dim: int) -> Bounded:
    """A bounded ``[A]`` action spec from ``spec``; a batched ``[*B, A]`` one with equal bounds.

    A batched env's spec (a ``SerialEnv`` of ``B`` copies) repeats one box ``B`` times; a model
    plans every env within one ``[A]`` box, so bounds that differ between envs are refused.

    Example:
        >>> from torchrl.data import Bounded
        >>> check_action_spec(Bounded(-1.0, 1.0, shape=(3, 2)), 2).shape
        torch.Size([2])
    """
    if not isinstance(spec, Bounded):
        raise ValueError(f"action_spec must be Bounded, got {type(spec).__name__}")
    if spec.shape[-1:] != (action_dim,):
        raise ValueError(f"action_spec shape {tuple(spec.shape)} does not end with ({action_dim},)")
    if spec.ndim == 1:
        return spec
    if spec.shape.numel() == 0:
        raise ValueError(f"action_spec {tuple(spec.shape)} has an empty batch")
    low = spec.space.low.expand(spec.shape).reshape(-1, action_dim)
    high = spec.space.high.expand(spec.shape).reshape(-1, action_dim)
    if not ((low == low[0]).all() and (high == high[0]).all()):
        raise ValueError(
            f"action_spec {tuple(spec.shape)} is batched with bounds that differ between envs; "
            "the model plans every env within one [A] box"
        )
    return Bounded(low[0], high[0], shape=(action_dim,), dtype=spec.dtype, device=spec.device)
