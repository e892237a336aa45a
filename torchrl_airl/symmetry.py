"""Mirror symmetries of a task's dynamics, as data augmentation for the world model.

A task is symmetric under a reflection ``g`` when reflecting a transition gives another possible
transition with the same reward: ``p(g o' | g o, g a) = p(o' | o, a)`` and ``r(g o, g a, g o') =
r(o, a, o')``. The push tasks are, about their centre line ``y = 0`` (slope, walls, goal and arm
base are all symmetric): the lateral positions, velocities, the pad's yaw and the lateral contact
centroid change sign, the forward ones do not. A world model fitted on reflected copies of the
transitions as well sees twice the states it would otherwise: what it learns from a push on one
side holds on the other, where it may not have seen one yet.

A reflection is affine per feature, ``x -> 2 c - x`` about a centre ``c``, and an involution
(``g g x = x``). Centres are given in the units the data is stored in: a normalised observation
``o = (x - loc) / scale`` is reflected about ``(c - loc) / scale`` (:meth:`Reflection.normalized`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

__all__ = ["Reflection"]


def _dims(name: str, dims: Sequence[int]) -> list[int]:
    out = [int(d) for d in dims]
    if len(set(out)) != len(out) or any(d < 0 for d in out):
        raise ValueError(f"{name} must be distinct non-negative indices, got {list(dims)}")
    return out


class Reflection:
    """Reflects observations and actions of transitions; a random part of each batch when called.

    Args:
        obs_dims: the observation features that the reflection changes.
        obs_centres: one centre per ``obs_dims`` entry (default 0 each), in the stored units.
        action_dims: the action features that change sign (actions reflect about 0: their bounds
            are symmetric).
        probability: the chance that each row of a batch (each window of a ``[B, K]`` batch, as
            a whole) is reflected when the object is called; 0 leaves batches unchanged.
        observation_key, next_observation_key, action_key: where the transitions keep them.

    ``reflection(td, generator)`` returns a new tensordict whose rows along the first batch
    axis are reflected with ``probability``; :meth:`reflect` reflects every row. Entries other
    than the three keys (rewards, dones) are kept as they are, which is what the symmetry says
    of them.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> g = Reflection(obs_dims=[1, 2], obs_centres=[0.0, 0.5], action_dims=[1])
        >>> td = TensorDict({"observation": torch.tensor([[0.3, 0.2, 0.9]]),
        ...                  "action": torch.tensor([[1.0, 0.4]]),
        ...                  "next": {"observation": torch.tensor([[0.3, 0.1, 0.5]])}}, [1])
        >>> g.reflect(td)["observation"]
        tensor([[ 0.3000, -0.2000,  0.1000]])
        >>> g.reflect(td)["action"]
        tensor([[ 1.0000, -0.4000]])
        >>> torch.equal(g.reflect(g.reflect(td))["next", "observation"], td["next", "observation"])
        True
    """

    def __init__(
        self,
        obs_dims: Sequence[int],
        obs_centres: Sequence[float] | None = None,
        action_dims: Sequence[int] = (),
        *,
        probability: float = 0.5,
        observation_key: NestedKey = "observation",
        next_observation_key: NestedKey = ("next", "observation"),
        action_key: NestedKey = "action",
    ) -> None:
        self.obs_dims = _dims("obs_dims", obs_dims)
        self.action_dims = _dims("action_dims", action_dims)
        centres = [0.0] * len(self.obs_dims) if obs_centres is None else list(obs_centres)
        if len(centres) != len(self.obs_dims):
            raise ValueError(
                f"obs_centres has {len(centres)} entries for {len(self.obs_dims)} obs_dims"
            )
        self.obs_centres = torch.tensor(centres, dtype=torch.float32)
        if not torch.isfinite(self.obs_centres).all():
            raise ValueError(f"obs_centres must be finite, got {centres}")
        if not 0.0 <= float(probability) <= 1.0:
            raise ValueError(f"probability must lie in [0, 1], got {probability}")
        self.probability = float(probability)
        self.observation_key = observation_key
        self.next_observation_key = next_observation_key
        self.action_key = action_key

    def normalized(self, loc: Tensor, scale: Tensor) -> Reflection:
        """The same reflection for observations stored as ``(x - loc) / scale``."""
        loc = torch.as_tensor(loc, dtype=torch.float32).reshape(-1)
        scale = torch.as_tensor(scale, dtype=torch.float32).reshape(-1)
        dims = self.obs_dims
        if dims and max(dims) >= min(loc.numel(), scale.numel()):
            raise ValueError(f"obs_dims {dims} reach beyond the {loc.numel()} normalised features")
        centres = (self.obs_centres - loc[dims]) / scale[dims]
        return Reflection(
            dims,
            centres.tolist(),
            self.action_dims,
            probability=self.probability,
            observation_key=self.observation_key,
            next_observation_key=self.next_observation_key,
            action_key=self.action_key,
        )

    @staticmethod
    def _reflect(
        x: Tensor, dims: list[int], centres: Tensor, rows: Tensor | None, name: str, what: str
    ) -> Tensor:
        """``x -> 2 c - x`` on ``dims`` of ``x``, in the flagged ``rows`` only (all if None)."""
        if not dims:
            return x
        if max(dims) >= x.shape[-1]:
            raise ValueError(f"{name} {dims} reach beyond {what} of {x.shape[-1]} features")
        out = x.clone()
        part = x[..., dims]
        reflected = 2 * centres.to(x.device, x.dtype) - part
        if rows is not None:
            reflected = torch.where(_expand(rows, x), reflected, part)
        out[..., dims] = reflected
        return out

    def _apply(self, td: TensorDictBase, rows: Tensor | None) -> TensorDictBase:
        obs = (self.obs_dims, self.obs_centres, "obs_dims", "observations")
        action_centres = torch.zeros(len(self.action_dims))  # actions reflect about 0
        parts = [(self.observation_key, *obs), (self.next_observation_key, *obs)]
        parts.append((self.action_key, self.action_dims, action_centres, "action_dims", "actions"))
        out = td.clone(recurse=False)
        for key, dims, centres, name, what in parts:
            out.set(key, self._reflect(td.get(key), dims, centres, rows, name, what))
        return out

    def reflect(self, td: TensorDictBase) -> TensorDictBase:
        """Every row reflected: ``g`` applied to observation, next observation and action."""
        return self._apply(td, None)

    def __call__(
        self, td: TensorDictBase, generator: torch.Generator | None = None
    ) -> TensorDictBase:
        if self.probability == 0.0 or td.batch_size.numel() == 0:
            return td
        device = td.get(self.observation_key).device
        draw = torch.rand(td.batch_size[0], generator=generator, device="cpu")
        return self._apply(td, (draw < self.probability).to(device))

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(obs_dims={self.obs_dims}, "
            f"obs_centres={[round(c, 4) for c in self.obs_centres.tolist()]}, "
            f"action_dims={self.action_dims}, probability={self.probability})"
        )


def _expand(rows: Tensor, like: Tensor) -> Tensor:
    """``[B]`` row flags broadcast over a ``[B, ..., D]`` tensor's middle axes and features."""
    return rows.reshape(rows.shape + (1,) * (like.dim() - 1))
