"""Where the tool is about the object, seen from the goal: :class:`GoalFrame`.

A value of the object's position and of the tool's offset from it, in the world's axes, learns
what a push from one start is worth; a push from elsewhere, towards the same goal along another
direction, is a new state to it. On the push tasks the successes come from starts near the
centre line, pushed straight up the slope, and a start far to the side needs the same push along
a diagonal: in the world's axes the tool's place behind the object is then another offset. Seen
in the frame whose first axis points from the object to the goal, it is the same place, and the
distance still to go is one number. With ``p_o`` the object's plane position, ``p_t`` the
tool's and ``g`` the goal, ``e = (g - p_o) / |g - p_o|`` and ``d = p_t - p_o``::

    GoalFrame(o) = [ |g - p_o|,  d . e,  e_x d_y - e_y d_x ]   # distance, along, across

``d . e < 0`` is the tool behind the object as seen from the goal, where a push moves it
goalwards; ``across`` changes sign under a mirror through the goal's axis, as the offset does.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchrl_airl.checks import check_feature_indices, check_finite, check_last_dim

__all__ = ["GoalFrame"]

# |g - p_o| below this (metres) is the object on the goal: the frame's direction is then the
# world's first axis, so that the features stay finite and continuous enough to learn on.
MIN_DISTANCE = 1e-6


class GoalFrame(nn.Module):
    """``[..., D] -> [..., 3]``: the object's distance to a goal, and the tool's offset from the
    object along and across the direction to the goal.

    Args:
        obs_dim: ``D``.
        object_dims: the object's plane position ``p_o`` (two indices of the observation).
        tool_dims: the tool's plane position ``p_t`` (two indices).
        goal: the goal's plane position ``g``, in the units of the un-normalised observation.
        loc, scale: ``[D]``, the observation's normalisation ``o = (x - loc) / scale`` (an
            ``ObservationNorm`` with ``standard_normal=True``); default none.

    Example:
        >>> import torch
        >>> frame = GoalFrame(4, object_dims=[0, 1], tool_dims=[2, 3], goal=[0.6, 0.0])
        >>> straight = torch.tensor([0.3, 0.0, 0.25, 0.0])  # tool 5 cm behind, goal ahead
        >>> diagonal = torch.tensor([0.3, 0.3, 0.3 - 0.05 * 0.7071, 0.3 + 0.05 * 0.7071])
        >>> frame(torch.stack([straight, diagonal])).round(decimals=4)
        tensor([[ 0.3000, -0.0500,  0.0000],
                [ 0.4243, -0.0500,  0.0000]])
    """

    out_features = 3

    def __init__(
        self,
        obs_dim: int,
        *,
        object_dims: Sequence[int],
        tool_dims: Sequence[int],
        goal: Sequence[float] | Tensor,
        loc: Tensor | None = None,
        scale: Tensor | None = None,
    ) -> None:
        super().__init__()
        object_dims = check_feature_indices("object_dims", object_dims, obs_dim)
        tool_dims = check_feature_indices("tool_dims", tool_dims, obs_dim)
        if len(object_dims) != 2 or len(tool_dims) != 2:
            raise ValueError(
                "object_dims and tool_dims must each be a plane position (two indices), got "
                f"{object_dims} and {tool_dims}"
            )
        goal = torch.as_tensor(goal, dtype=torch.float32).reshape(-1)
        if goal.shape != (2,):
            raise ValueError(f"goal must be a plane position (two numbers), got {goal.tolist()}")
        check_finite("goal", goal)
        loc = torch.zeros(obs_dim) if loc is None else torch.as_tensor(loc).reshape(-1)
        scale = torch.ones(obs_dim) if scale is None else torch.as_tensor(scale).reshape(-1)
        if loc.shape != (obs_dim,) or scale.shape != (obs_dim,):
            raise ValueError(
                f"loc and scale must be [{obs_dim}], got {list(loc.shape)} and {list(scale.shape)}"
            )
        if not (scale[object_dims + tool_dims] != 0).all():
            raise ValueError("scale must be non-zero at object_dims and tool_dims")
        self.obs_dim = obs_dim
        self.object_dims, self.tool_dims = object_dims, tool_dims
        dims = object_dims + tool_dims
        self.register_buffer("goal", goal)
        self.register_buffer("loc", loc[dims].float().clone())
        self.register_buffer("scale", scale[dims].float().clone())

    def forward(self, obs: Tensor) -> Tensor:
        check_last_dim("obs", obs, self.obs_dim)
        x = obs[..., self.object_dims + self.tool_dims] * self.scale.to(obs) + self.loc.to(obs)
        p_object, p_tool = x[..., :2], x[..., 2:]
        to_goal = self.goal.to(obs) - p_object
        distance = to_goal.norm(dim=-1, keepdim=True)
        ahead = torch.zeros_like(to_goal)
        ahead[..., 0] = 1.0
        e = torch.where(distance > MIN_DISTANCE, to_goal / distance.clamp_min(MIN_DISTANCE), ahead)
        d = p_tool - p_object
        along = (d * e).sum(-1, keepdim=True)
        across = e[..., :1] * d[..., 1:] - e[..., 1:] * d[..., :1]
        return torch.cat([distance, along, across], dim=-1)
