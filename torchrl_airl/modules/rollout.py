"""The imagined rollout: one contract for every backend that imagines, and for the loss.

Axis order, everywhere in this package: ``[E, P, H, D]`` -- ensemble members, trajectories
(``P = B * N``: env batch outer, CEM candidates inner), horizon steps, features. A single step
drops ``H``: ``[E, P, D]``. A backend may store its blocks in another memory order (the packed
planning copy keeps the predictive Gaussians feature-major, ``[E, D, H, P]``); what it returns
are views in this axis order.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["OUT_OF_RANGE_STDS", "Rollout", "diverged_trajectories", "states_in_range"]

# Imagined inputs beyond this many standard deviations of the fitted data mark a trajectory the
# model cannot be trusted on. Generous on purpose: no PushBall candidate reached it in 35
# episodes of the AIRL recipe (charts/diverged 0, seeds 0 and 1), while a first contact divided
# by the std floor fed the touch in at ~1e7 (tests/test_information_gain.py, first contact).
OUT_OF_RANGE_STDS = 1e3


class Rollout(NamedTuple):
    """``H`` imagined steps of ``P`` trajectories by each of ``E`` members.

    Member ``e`` predicts the normalised change ``(o_t+1 - o_t - m) / s`` as
    ``N(delta_mean_e, exp(log_var_e))``, with ``m, s`` the mean and std of the changes the model
    was fitted on.

    Attributes:
        states: ``[E, P, H+1, D]`` imagined states in observation units; ``states[:, :, 0]`` is
            the start.
        delta_mean: ``[E, P, H, D]`` the members' mean of the normalised change at each step.
        log_var: ``[E, P, H, D]`` its (bounded) log-variance.
        mean: ``[E, P, H, D]`` the members' predictive mean of ``(o_t+1 - m) / s``, that is
            ``o_t / s + delta_mean``: the next state in units of the change's std, the scale
            in which the information gain is computed.
        var: ``[E, P, H, D]`` ``exp(log_var)``, the predictive variance in the same units.
        reward: ``[E, P, H]`` the reward of each imagined transition, ``None`` for a rollout of
            the dynamics alone.
        termination: ``[E, P, H]`` the probability that each imagined transition ends the
            episode (:class:`~torchrl_airl.modules.TerminationModel`), ``None`` where no
            imagined episode ends.
        changing: ``[D]`` bool, the features whose change varied in the model's data (the
            others are imagined as a constant change, and carry no information gain); ``None``
            for all.
        in_range: ``[P]`` bool, the trajectories whose every imagined state stayed within
            :data:`OUT_OF_RANGE_STDS` standard deviations of the data the model read (its input
            normaliser), beyond where the start state lies (:func:`states_in_range`); ``None``
            when not checked. Beyond that the model extrapolates far from
            anything it was fitted on, and :class:`~torchrl_airl.feef.FEEF` scores such a
            trajectory as diverged.
    """

    states: Tensor
    delta_mean: Tensor
    log_var: Tensor
    mean: Tensor
    var: Tensor
    reward: Tensor | None = None
    changing: Tensor | None = None
    in_range: Tensor | None = None
    termination: Tensor | None = None


def states_in_range(
    normalized: Tensor, trajectories: int, axis: int, start: Tensor | None = None
) -> Tensor:
    """``[P]`` bool: no entry of ``normalized`` (a model's normalised inputs, any layout with the
    trajectory axis ``axis`` of size ``P``) beyond :data:`OUT_OF_RANGE_STDS` in magnitude.

    ``start`` (broadcastable to ``normalized``): the normalised start states, whose magnitude is
    allowed on top. The real state a plan starts from can lie far outside the data (a first
    deep contact after light ones): the plans from it are judged by how far they drift beyond
    it, not all refused. A NaN counts as in range here: non-finite states are the diverged
    ones, found apart.
    """
    if normalized.shape[axis] != trajectories:
        raise ValueError(
            f"axis {axis} of {tuple(normalized.shape)} is not the {trajectories} trajectories"
        )
    other = [d for d in range(normalized.dim()) if d != axis % normalized.dim()]
    excess = normalized.abs()
    if start is not None:
        excess = excess - start.abs()
    return ~(excess.amax(other) > OUT_OF_RANGE_STDS)


def diverged_trajectories(*tensors: Tensor | None) -> Tensor | None:
    """``[P]`` bool, the trajectories with a non-finite entry in any ``[E, P, ...]`` tensor.

    ``None`` when every entry is finite, the common case. One sum per tensor: a sum over a
    trajectory is non-finite iff an entry is (or the entries are near the float range, which
    are as broken).

    Example:
        >>> import torch
        >>> states = torch.zeros(2, 3, 4)
        >>> diverged_trajectories(states) is None
        True
        >>> states[1, 2, 0] = float("nan")
        >>> diverged_trajectories(states).tolist()
        [False, False, True]
    """
    bad = None
    for x in tensors:
        if x is None:
            continue
        other = [d for d in range(x.dim()) if d != 1]
        finite = torch.isfinite(x.sum(other))
        bad = ~finite if bad is None else bad | ~finite
    return bad if bad is not None and bool(bad.any()) else None
