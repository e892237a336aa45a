"""The probabilistic ensemble: ``E`` Gaussian dynamics models over the normalised state change.

The paper's state transition model (METHOD, "Evaluating the Future States"):

    q(o_tau | o_tau-1, theta, pi) = E_q(o_tau-1 | theta, pi)[ p(o_tau | o_tau-1, theta, pi) ]

``theta`` is one of ``E`` ensemble members, each a Gaussian over the normalised state change.
Imagined rollouts propagate one trajectory per member (TS-infinity in PETS terms: member ``e``
always moves its own particle), so the expectation over ``q(o_tau-1 | theta)`` is the member's own
trajectory and the disagreement between members is the epistemic part the FEEF rewards. Axis
order: :mod:`torchrl_airl.modules.rollout`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from torchrl_airl.checks import check_dtype, check_feature_indices, check_finite, check_last_dim
from torchrl_airl.modules.layers import StackedMLP
from torchrl_airl.modules.normalizers import RunningNormalizer
from torchrl_airl.modules.rollout import Rollout, states_in_range

__all__ = ["DerivedFeatures", "ProbabilisticEnsemble"]

# Initial soft bounds of the log-variance of the normalised delta, from mbrl-lib's
# GaussianMLP (PETS, Chua et al. 2018): max 0.5, min -10. They are learnable.
LOGVAR_MAX_INIT = 0.5
LOGVAR_MIN_INIT = -10.0


class DerivedFeatures(NamedTuple):
    """Observation features that are an affine map of the others: ``o[index] = W o + b``.

    Such as the object-minus-tool position a transform appends (after an ``ObservationNorm``, an
    affine map of the two positions). Imagined rollouts set them from the predicted state after
    every step instead of propagating their own predicted change and noise, which drifted from
    the positions they stand for by ~1 cm per step on the push task (about a third of the ball's
    radius after one step): contact, read from them, was then imagined where it was not.

    Attributes:
        index: ``K`` feature indices.
        weight: ``[K, D]``; zero in the ``index`` columns (a derived feature does not read itself
            or another derived one).
        bias: ``[K]``.

    Example:
        >>> import torch
        >>> diff = DerivedFeatures([2], torch.tensor([[1.0, -1.0, 0.0]]), torch.zeros(1))
        >>> model = ProbabilisticEnsemble(3, 1, ensemble_size=2, hidden_size=8, derived=diff)
        >>> states = model.imagine(torch.randn(4, 3), torch.randn(4, 5, 1))[0]  # [E, P, H+1, D]
        >>> torch.allclose(states[..., 1:, 2], states[..., 1:, 0] - states[..., 1:, 1])
        True
    """

    index: Sequence[int]
    weight: Tensor
    bias: Tensor


def _check_derived(derived: DerivedFeatures, obs_dim: int) -> tuple[Tensor, Tensor, Tensor]:
    index = torch.as_tensor(list(derived.index), dtype=torch.long)
    weight, bias = torch.as_tensor(derived.weight), torch.as_tensor(derived.bias)
    k = len(index)
    if k == 0 or index.unique().numel() != k or index.min() < 0 or index.max() >= obs_dim:
        raise ValueError(f"derived.index must be distinct features in [0, {obs_dim}), got {index}")
    if weight.shape != (k, obs_dim) or bias.shape != (k,):
        raise ValueError(
            f"derived.weight must be [{k}, {obs_dim}] and bias [{k}], got "
            f"{tuple(weight.shape)} and {tuple(bias.shape)}"
        )
    if weight[:, index].any():
        raise ValueError("derived.weight must be zero in the derived features' own columns")
    return index, weight, bias


class ProbabilisticEnsemble(nn.Module):
    """E Gaussian dynamics models over the normalised state change, evaluated in one batched pass.

    Member ``e`` maps ``(o_t, a_t)`` to ``N(mu_e, exp(logvar_e))`` over the normalised delta
    ``(o_t+1 - o_t - m_delta) / s_delta``; inputs are normalised by a running normaliser, and the
    log-variance is soft-bounded between learnable limits (PETS / mbrl-lib):
    ``logvar = max - softplus(max - raw)``, then ``logvar = min + softplus(logvar - min)``.
    The normalisers are buffers, so ``state_dict`` carries them.

    Args:
        obs_dim: ``D``, observation features.
        action_dim: ``A``, action features.
        ensemble_size: ``E``, members.
        hidden_size: units per hidden layer.
        num_hidden_layers: hidden layers.
        activation: ``"relu"`` (default: the cheapest in place on CPU), ``"silu"``, ``"elu"``,
            ``"tanh"``.
        input_dims: the observation features the members read (default all ``D``); they still
            predict the change of all ``D``. Leaving out absolute positions makes the model
            translation invariant: on the push tasks the object moves with the tool wherever the
            two touch, and a model that reads the absolute positions learns that only where it
            has seen pushes (near the start), and predicts the object stops beyond.
        derived: :class:`DerivedFeatures`, set from the rest of each predicted state in
            :meth:`imagine` and in rollout training (:meth:`derive`); the members still predict
            (and are trained on) their change, which the information gain reads.

    Example:
        >>> import torch
        >>> model = ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=16)
        >>> obs, action = torch.randn(10, 3), torch.randn(10, 2)
        >>> mean, logvar = model(obs, action)  # normalised delta, [E, P, D]
        >>> mean.shape, logvar.shape
        (torch.Size([4, 10, 3]), torch.Size([4, 10, 3]))
        >>> next_mean, next_var = model.predict_next(obs, action)  # in observation units
        >>> next_mean.shape
        torch.Size([4, 10, 3])
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        *,
        ensemble_size: int = 5,
        hidden_size: int = 200,
        num_hidden_layers: int = 3,
        activation: str = "relu",
        input_dims: Sequence[int] | None = None,
        derived: DerivedFeatures | None = None,
        device=None,
        dtype=None,
    ) -> None:
        super().__init__()
        if ensemble_size < 1:
            raise ValueError("ensemble_size must be >= 1")
        self.obs_dim, self.action_dim, self.ensemble_size = obs_dim, action_dim, ensemble_size
        kw = {"device": device, "dtype": dtype}
        self.input_dims = check_feature_indices("input_dims", input_dims, obs_dim)
        # Observation features the members read, ``D_in``.
        self.input_feature_dim = obs_dim if self.input_dims is None else len(self.input_dims)
        self.net = StackedMLP(
            ensemble_size,
            self.input_feature_dim + action_dim,
            2 * obs_dim,
            hidden_size,
            num_hidden_layers,
            activation,
            **kw,
        )
        self.max_logvar = nn.Parameter(
            torch.full((ensemble_size, 1, obs_dim), LOGVAR_MAX_INIT, **kw)
        )
        self.min_logvar = nn.Parameter(
            torch.full((ensemble_size, 1, obs_dim), LOGVAR_MIN_INIT, **kw)
        )
        self.input_normalizer = RunningNormalizer(self.input_feature_dim + action_dim, **kw)
        self.target_normalizer = RunningNormalizer(obs_dim, **kw)
        # The observations themselves: the scale of their changes' float32 rounding.
        self.state_normalizer = RunningNormalizer(obs_dim, **kw)
        self.derived = derived is not None
        if derived is not None:
            index, weight, bias = _check_derived(derived, obs_dim)
            # Not in the state_dict: they describe the observation, which the builder knows.
            self.register_buffer("derived_index", index.to(device), persistent=False)
            self.register_buffer("derived_weight", weight.to(**kw), persistent=False)
            self.register_buffer("derived_bias", bias.to(**kw), persistent=False)

    def derive(self, state: Tensor) -> Tensor:
        """``state [..., D]`` with its derived features set from the others (a new tensor)."""
        return self.derive_(state.clone()) if self.derived else state

    def derive_(self, state: Tensor) -> Tensor:
        """In place: ``state[..., index] = state @ weight.T + bias``."""
        if self.derived:
            flat = state.reshape(-1, self.obs_dim)
            value = torch.addmm(self.derived_bias, flat, self.derived_weight.T)
            state[..., self.derived_index] = value.view(*state.shape[:-1], -1)
        return state

    def read(self, obs: Tensor) -> Tensor:
        """The features the members read, ``[..., D] -> [..., D_in]``."""
        return obs if self.input_dims is None else obs[..., self.input_dims]

    def reset_parameters(self) -> None:
        """Re-initialise the weights and log-variance bounds; keeps the normalisers."""
        self.net.reset_parameters()
        with torch.no_grad():
            self.max_logvar.fill_(LOGVAR_MAX_INIT)
            self.min_logvar.fill_(LOGVAR_MIN_INIT)

    @torch.no_grad()
    def update_normalizers(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> None:
        """Merge a batch of transitions ``[..., D]``, ``[..., A]``, ``[..., D]`` into the stats."""
        self.check_inputs(obs, action)
        check_last_dim("next_obs", next_obs, self.obs_dim)
        check_finite("next_obs", next_obs)
        self.input_normalizer.update(torch.cat([self.read(obs), action], -1))
        self.target_normalizer.update(next_obs - obs)
        self.state_normalizer.update(obs)

    def reset_normalizers(self) -> None:
        """Forget the data statistics (before :meth:`update_normalizers` on a new data set)."""
        for norm in (self.input_normalizer, self.target_normalizer, self.state_normalizer):
            norm.reset()

    def check_inputs(self, obs: Tensor, action: Tensor) -> None:
        """Raise naming the input if ``obs`` or ``action`` is mis-shaped, of another dtype or
        not finite."""
        check_last_dim("obs", obs, self.obs_dim)
        check_last_dim("action", action, self.action_dim)
        dtype = self.net.weights[0].dtype
        check_dtype("obs", obs, dtype)
        check_dtype("action", action, dtype)
        check_finite("obs", obs)
        check_finite("action", action)

    def expand_members(self, x: Tensor) -> Tensor:
        """``[P, F]`` (one input shared by the members) as ``[E, P, F]``; ``[E, P, F]`` as is.

        The rank says which: a 2-D input is shared, a 3-D one is per member and must have ``E``
        rows on its first axis (never inferred from a size that happens to equal ``E``).
        """
        if x.dim() == 2:
            return x.unsqueeze(0).expand(self.ensemble_size, *x.shape)
        if x.dim() == 3:
            if x.shape[0] != self.ensemble_size:
                raise ValueError(
                    f"a 3-D input is per member, [E={self.ensemble_size}, P, F]; got {x.shape}"
                )
            return x
        raise ValueError(
            f"expected [P, F] or [E={self.ensemble_size}, P, F] inputs, got shape {x.shape}"
        )

    def bound_logvar(self, raw: Tensor) -> Tensor:
        """The soft bounds between ``min_logvar`` and ``max_logvar`` on a raw head output."""
        logvar = self.max_logvar - F.softplus(self.max_logvar - raw)
        return self.min_logvar + F.softplus(logvar - self.min_logvar)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised-delta mean and bounded log-variance ``[E, P, D]`` for ``[E or -, P, *]``."""
        self.check_inputs(obs, action)
        obs, action = self.expand_members(obs), self.expand_members(action)
        if obs.shape[:2] != action.shape[:2]:
            raise ValueError(f"obs {obs.shape} and action {action.shape} batch axes differ")
        return self._predict(obs, action)

    def _predict(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        # [E, P, D], [E, P, A] already checked -> normalised-delta mean, log-variance [E, P, D].
        x = self.input_normalizer.normalize(torch.cat([self.read(obs), action], -1))
        out = self.net(x)
        return out[..., : self.obs_dim], self.bound_logvar(out[..., self.obs_dim :])

    @property
    def changing_features(self) -> Tensor:
        """``[D]`` bool: the features whose change varied in the data the normaliser has seen.

        A feature that never changed (the touch, before any contact; a constant descent whose
        change varies by float32 rounding only) is imagined as its mean change, whatever the
        members output, so they cannot disagree about it: the information gain leaves it out.
        "Never changed" is :meth:`RunningNormalizer.has_spread
        <torchrl_airl.modules.RunningNormalizer.has_spread>` of the change, relative to the
        magnitude of the feature itself (its float32 rounding is the change's).
        """
        states = self.state_normalizer
        magnitude = (states.mean.square() + states.var).sqrt() if states.count > 0 else None
        return self.target_normalizer.has_spread(magnitude)

    def predict_next(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Per-member mean and variance of ``o_t+1`` in observation units, ``[E, P, D]``."""
        mean, logvar = self(obs, action)
        next_mean = self.expand_members(obs) + self.target_normalizer.denormalize(mean)
        return next_mean, logvar.exp() * self.target_normalizer.var

    def rollout_flops(self, num_trajectories: int, horizon: int) -> int:
        """Matmul FLOPs of :meth:`imagine` over ``num_trajectories`` and ``horizon`` steps."""
        return self.net.matmul_flops(num_trajectories * horizon)

    def imagine(
        self,
        obs: Tensor,
        actions: Tensor,
        *,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> Rollout:
        """Propagate one trajectory per member through ``H`` actions (TS-infinity).

        The package's one rollout: the planner's packed copy
        (:class:`~torchrl_airl.modules.PackedWorldModel`) computes the same, and the multi-step
        loss (:class:`~torchrl_airl.objectives.WorldModelLoss`) trains through it, so it builds
        an autograd graph unless called under ``torch.no_grad()``. Each step is
        ``o_t+1 = derive(o_t + m + s * (mu_e + sigma_e * eps))``.

        Args:
            obs: ``[P, D]`` start states shared by the members, or ``[E, P, D]``.
            actions: ``[P, H, A]`` action sequences, or ``[E, P, H, A]`` one per member.
            sample: add aleatoric noise to each step (PETS): each member scales one standard
                normal draw per trajectory and step by its own predicted std. Otherwise follow
                the means.
            generator: random source for the noise.

        Returns:
            a :class:`~torchrl_airl.modules.Rollout` without reward.
        """
        if actions.dim() not in (3, 4):
            raise ValueError(
                f"actions must be [P, H, A] or [E, P, H, A], got shape {actions.shape}"
            )
        self.check_inputs(obs, actions)
        state = self.expand_members(obs)  # [E, P, D]
        members, trajectories, dim = state.shape
        if actions.dim() == 3:
            actions = actions.unsqueeze(0).expand(members, *actions.shape)
        elif actions.shape[0] != members:
            raise ValueError(
                f"a 4-D actions tensor is per member, [E={members}, P, H, A]; got {actions.shape}"
            )
        horizon = actions.shape[2]
        if actions.shape[1] != trajectories:
            raise ValueError(f"actions [P={actions.shape[1]}] vs obs [P={trajectories}]")
        noise = None
        if sample:
            # One draw per trajectory, shared by the members: with a draw per member, identical
            # members drift apart on noise alone and the information gain (their disagreement)
            # measures that noise (tests/test_world_model.py, identical members).
            noise = torch.randn(
                (horizon, 1, trajectories, dim),
                generator=generator,
                device=state.device,
                dtype=state.dtype,
            )
        norm = self.target_normalizer
        states, deltas, log_vars = [state], [], []
        for t in range(horizon):
            delta, log_var = self._predict(state, actions[:, :, t])
            deltas.append(delta)
            log_vars.append(log_var)
            step = delta if noise is None else delta + log_var.exp().sqrt() * noise[t]
            state = self.derive(state + norm.denormalize(step))
            states.append(state)
        # Stored time-major [H(+1), E, P, D] and returned as [E, P, H(+1), D] views, as the
        # packed backend stores them: each step's [E, P, D] block stays contiguous, so a loss
        # reduced per step adds what the one-step loss adds.
        states_t = torch.stack(states).permute(1, 2, 0, 3)
        delta_mean = torch.stack(deltas).permute(1, 2, 0, 3)
        log_var = torch.stack(log_vars).permute(1, 2, 0, 3)
        mean = states_t[:, :, :-1] / norm.std + delta_mean
        with torch.no_grad():
            k = self.input_feature_dim
            inputs = self.input_normalizer
            read = (self.read(states_t) - inputs.mean[:k]) * inputs.inv_std[:k]
            in_range = states_in_range(read, trajectories, axis=1, start=read[:, :, :1])
        return Rollout(
            states_t,
            delta_mean,
            log_var,
            mean,
            log_var.exp(),
            None,
            self.changing_features,
            in_range,
        )
