"""The reward model ``r(o_t, a_t, o_t+1)`` of imagined transitions, and where they end.

The paper's reward model (METHOD, "Evaluating the Future States"):

    q(r_tau | o_tau, theta, pi) = E_q(o_tau | theta, pi)[ p(r_tau | o_tau) ]

evaluated on each member's imagined transition, so the expectation over ``q(o_tau | theta)`` is
the mean over members that :func:`~torchrl_airl.feef.extrinsic_value` takes.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchrl_airl.checks import check_feature_indices, check_last_dim
from torchrl_airl.modules.layers import StackedMLP
from torchrl_airl.modules.normalizers import RunningNormalizer

__all__ = ["REWARD_CHUNK_ROWS", "REWARD_INPUTS", "RewardModel", "TerminationModel"]

# Rows per reward-model pass at planning time: a [2048, 200] fp32 activation block stays in a
# 2 MiB per-core L2; one [30000, 200] pass was measurably slower per FLOP (benchmarks/planner.py).
REWARD_CHUNK_ROWS = 2048

REWARD_INPUTS = ("obs", "action", "next_obs")


def _check_reward_inputs(inputs: Sequence[str]) -> tuple[str, ...]:
    names = tuple(inputs)
    if not names or len(set(names)) != len(names) or not set(names) <= set(REWARD_INPUTS):
        raise ValueError(
            f"inputs must be distinct names among {list(REWARD_INPUTS)}, got {list(inputs)}"
        )
    # One column order, whatever order the caller wrote, so a state_dict means one thing.
    return tuple(n for n in REWARD_INPUTS if n in names)


class RewardModel(nn.Module):
    """Deterministic reward model ``r(o_t, a_t, o_t+1)`` with normalised inputs and target.

    It is trained on real ``(o_t, a_t, o_t+1)`` and queried at planning time on
    ``(o_t, a_t, o_t+1)`` with the imagined next state: the same inputs in both places (the
    reference code trained on ``(s_t, a_t)`` but queried ``(s_t+1, a_t)``). Seeing ``o_t+1``
    directly lets a region bonus, a function of where the step ends, be a function of the input.

    Args:
        obs_dim, action_dim: ``D`` and ``A``.
        input_dims: the observation features the reward depends on (default all ``D``). A task
            that rewards where the object ends up needs only the object's coordinates; given the
            whole state, a model fitted on a few episodes also learns whatever moved together
            with the object (the tool), and a planner then earns imagined reward by moving the
            tool alone.
        inputs: which of ``"obs"``, ``"action"``, ``"next_obs"`` the network reads (default all
            three). A bonus for where the object ends up is a function of ``o_t+1`` alone; fed
            ``o_t`` and ``a_t`` too, a model fitted on ~100 rewarded transitions also keys on
            the actions that happened to be taken there, and predicts a fraction of the bonus
            for the same end state reached with other actions.
        hidden_size, num_hidden_layers, activation: the MLP.

    Example:
        >>> import torch
        >>> reward_model = RewardModel(3, 2, hidden_size=16)
        >>> obs, action, next_obs = torch.randn(5, 7, 3), torch.randn(5, 7, 2), torch.randn(5, 7, 3)
        >>> reward_model(obs, action, next_obs).shape
        torch.Size([5, 7])
        >>> RewardModel(3, 2, inputs=["action", "next_obs"]).input_widths()
        {'action': 2, 'next_obs': 3}
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        *,
        input_dims: Sequence[int] | None = None,
        inputs: Sequence[str] = REWARD_INPUTS,
        hidden_size: int = 200,
        num_hidden_layers: int = 2,
        activation: str = "relu",
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        self.obs_dim, self.action_dim = obs_dim, action_dim
        kw = {"device": device, "dtype": dtype}
        self.input_dims = input_dims = check_feature_indices("input_dims", input_dims, obs_dim)
        # Observation features the network reads (``D_r``), for o_t and for o_t+1.
        self.feature_dim = obs_dim if input_dims is None else len(input_dims)
        self.inputs = _check_reward_inputs(inputs)
        width = sum(self.input_widths().values())
        self.net = StackedMLP(1, width, 1, hidden_size, num_hidden_layers, activation, **kw)
        self.input_normalizer = RunningNormalizer(width, **kw)
        self.target_normalizer = RunningNormalizer(1, **kw)

    def reset_parameters(self) -> None:
        self.net.reset_parameters()

    def input_widths(self) -> dict[str, int]:
        """Columns of each read input, in the network's column order."""
        widths = {"obs": self.feature_dim, "action": self.action_dim, "next_obs": self.feature_dim}
        return {name: widths[name] for name in self.inputs}

    def _features(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        check_last_dim("obs", obs, self.obs_dim)
        check_last_dim("next_obs", next_obs, self.obs_dim)
        check_last_dim("action", action, self.action_dim)
        if not obs.shape[:-1] == action.shape[:-1] == next_obs.shape[:-1]:
            raise ValueError(
                f"obs {obs.shape}, action {action.shape} and next_obs {next_obs.shape} must share "
                "their leading axes"
            )
        if self.input_dims is not None:
            obs, next_obs = obs[..., self.input_dims], next_obs[..., self.input_dims]
        parts = {"obs": obs, "action": action, "next_obs": next_obs}
        return torch.cat([parts[name] for name in self.inputs], -1)

    @torch.no_grad()
    def update_normalizers(self, obs: Tensor, action: Tensor, next_obs: Tensor, reward) -> None:
        self.input_normalizer.update(self._features(obs, action, next_obs))
        self.target_normalizer.update(reward.reshape(-1, 1))

    def normalized(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """Prediction in normalised reward units ``[...]`` (what the loss compares)."""
        x = self.input_normalizer.normalize(self._features(obs, action, next_obs))
        lead = x.shape[:-1]
        x = x.reshape(1, -1, x.shape[-1])
        if x.shape[1] <= REWARD_CHUNK_ROWS or torch.is_grad_enabled():
            return self.net(x).reshape(lead)
        chunks = [self.net(c) for c in x.split(REWARD_CHUNK_ROWS, dim=1)]
        return torch.cat(chunks, 1).reshape(lead)

    def forward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        norm = self.target_normalizer
        return norm.denormalize(self.normalized(obs, action, next_obs).unsqueeze(-1))[..., 0]

    def matmul_flops(self, rows: int) -> int:
        return self.net.matmul_flops(rows)


# An episode can end before its time limit (ScrewNut: the nut seats, with or without low shear).
# The buffer holds no transition after such an end, so a reward model queried beyond it
# extrapolates: on ScrewNut it credited the imagined steps after a seat with about the seat's
# reward (python -m recipes.airl.diagnose RUN --past-termination 5). The planner weights each
# imagined step by the probability that the episode still runs (DreamerV3's continue predictor).


class TerminationModel(RewardModel):
    """Probability that a transition ``(o_t, a_t, o_t+1)`` ends the episode.

    The planner weights each imagined step by the probability that the episode still runs
    (:class:`~torchrl_airl.feef.FEEF`), so that an end is credited once:

        c_0 = 1,    c_t+1 = c_t * (1 - p_t),    V = sum_t c_t r_t + c_H V(o_H)

    The reward model's network and input normaliser (the same ``input_dims`` and ``inputs``),
    its output read as the logit of ``p(terminated)``; fitted with a binary cross-entropy on the
    buffer's ``("next", "terminated")`` flags (:class:`~torchrl_airl.objectives.WorldModelLoss`).
    A time limit (truncation) is not an end.

    Example:
        >>> import torch
        >>> model = TerminationModel(3, 2, hidden_size=16)
        >>> obs, action, next_obs = torch.randn(5, 7, 3), torch.randn(5, 7, 2), torch.randn(5, 7, 3)
        >>> p = model(obs, action, next_obs)
        >>> p.shape, bool(((p >= 0) & (p <= 1)).all())
        (torch.Size([5, 7]), True)
    """

    @torch.no_grad()
    def update_normalizers(self, obs: Tensor, action: Tensor, next_obs: Tensor, _=None) -> None:
        """The inputs' normaliser; the target is a flag, left as it is."""
        self.input_normalizer.update(self._features(obs, action, next_obs))

    def logits(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """``log p / (1 - p)`` ``[...]``, what the loss compares."""
        return self.normalized(obs, action, next_obs)

    def forward(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        return torch.sigmoid(self.logits(obs, action, next_obs))
