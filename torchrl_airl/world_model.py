"""Probabilistic ensemble world model, its reward model, and a TorchRL model-based env over them.

The paper's state transition model (METHOD, "Evaluating the Future States"):

    q(o_tau | o_tau-1, theta, pi) = E_q(o_tau-1 | theta, pi)[ p(o_tau | o_tau-1, theta, pi) ]
    q(r_tau | o_tau, theta, pi)   = E_q(o_tau | theta, pi)[ p(r_tau | o_tau) ]

``theta`` is one of ``E`` ensemble members, each a Gaussian over the normalised state change.
Imagined rollouts propagate one trajectory per member (TS-infinity in PETS terms: member ``e``
always moves its own particle), so the expectation over ``q(o_tau-1 | theta)`` is the member's own
trajectory and the disagreement between members is the epistemic part the FEEF rewards.

Axis order, everywhere in this package: ``[E, P, H, D]`` -- ensemble members, trajectories
(``P = B * N``: env batch outer, CEM candidates inner), horizon steps, features. A single step
drops ``H``: ``[E, P, D]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn
from torch.nn import functional as F
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_airl.feef import FEEF

__all__ = [
    "DerivedFeatures",
    "EnsembleModelEnv",
    "ProbabilisticEnsemble",
    "RewardModel",
    "RunningNormalizer",
]

# Initial soft bounds of the log-variance of the normalised delta, from mbrl-lib's
# GaussianMLP (PETS, Chua et al. 2018): max 0.5, min -10. They are learnable.
LOGVAR_MAX_INIT = 0.5
LOGVAR_MIN_INIT = -10.0
# Floor on a normaliser's standard deviation, so a constant feature does not blow up.
NORMALIZER_MIN_STD = 1e-6
# Rows per reward-model pass at planning time: a [2048, 200] activation block stays in the 2 MiB
# per-core L2 of this CPU; one [30000, 200] pass was measurably slower per FLOP.
REWARD_CHUNK_ROWS = 2048


# In-place activations: on this 2-core CPU an out-of-place SiLU of a [5, 400, 200] block cost as
# much as the [5, 400, 200] x [5, 200, 200] bmm before it; in-place ReLU about a fifth of it.
# Module-level functions, not lambdas, so that the models pickle (multiprocess collectors,
# ``torch.save`` of a whole module).
def _relu_(x: Tensor) -> Tensor:
    return x.relu_()


def _silu_(x: Tensor) -> Tensor:
    return F.silu(x, inplace=True)


def _tanh_(x: Tensor) -> Tensor:
    return x.tanh_()


_ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "relu": _relu_,
    "silu": _silu_,
    "elu": F.elu_,
    "tanh": _tanh_,
}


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


def _activation(name: str) -> Callable[[Tensor], Tensor]:
    if name not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; expected one of {sorted(_ACTIVATIONS)}")
    return _ACTIVATIONS[name]


def _check_finite(name: str, x: Tensor) -> None:
    # inf too: one infinite observation in a fit leaves the normaliser's mean at inf and every
    # later prediction NaN, long after the transition that caused it.
    if not torch.isfinite(x).all():
        kind = "NaN" if torch.isnan(x).any() else "inf"
        raise ValueError(f"{name} contains {kind}")


def _check_dtype(name: str, x: Tensor, dtype: torch.dtype) -> None:
    if x.dtype != dtype:
        raise ValueError(
            f"{name} is {x.dtype} but the model is {dtype}: cast it first (for an env, TorchRL's "
            "DoubleToFloat transform)"
        )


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


def _check_input_dims(input_dims: Sequence[int] | None, obs_dim: int) -> list[int] | None:
    if input_dims is None:
        return None
    dims = [int(d) for d in input_dims]
    if not dims or not all(0 <= d < obs_dim for d in dims) or len(set(dims)) != len(dims):
        raise ValueError(
            f"input_dims must be distinct indices of the {obs_dim} features, got {list(input_dims)}"
        )
    return dims


REWARD_INPUTS = ("obs", "action", "next_obs")


def _check_reward_inputs(inputs: Sequence[str]) -> tuple[str, ...]:
    names = tuple(inputs)
    if not names or len(set(names)) != len(names) or not set(names) <= set(REWARD_INPUTS):
        raise ValueError(
            f"inputs must be distinct names among {list(REWARD_INPUTS)}, got {list(inputs)}"
        )
    # One column order, whatever order the caller wrote, so a state_dict means one thing.
    return tuple(n for n in REWARD_INPUTS if n in names)


def _check_last_dim(name: str, x: Tensor, dim: int) -> None:
    if x.dim() == 0 or x.shape[-1] != dim:
        raise ValueError(f"{name} must end with a feature axis of size {dim}, got shape {x.shape}")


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
        _check_last_dim("normalizer input", x, self.dim)
        _check_finite("normalizer input", x)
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


def _mark_diverged(diverged: Tensor | None, *terms: Tensor) -> tuple[Tensor, ...]:
    if diverged is None:
        return terms
    return tuple(t.masked_fill(diverged, float("nan")) for t in terms)


def _diverged_trajectories(*rollouts: tuple[Tensor, int]) -> Tensor | None:
    """``[P]`` bool, the trajectories with a non-finite entry in any ``(tensor, its P axis)``.

    ``None`` when every entry is finite, the common case. One sum per tensor: a sum over a
    trajectory is non-finite iff an entry is (or the entries near the float range, which are
    as broken).
    """
    bad = None
    for x, axis in rollouts:
        other = [d for d in range(x.dim()) if d != axis % x.dim()]
        finite = torch.isfinite(x.sum(other))
        bad = ~finite if bad is None else bad | ~finite
    return bad if bool(bad.any()) else None


class _StackedMLP(nn.Module):
    # E independent MLPs as stacked weights [E, in, out]: one baddbmm per layer for all members.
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
        self.act = _activation(activation)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        # nn.Linear's default init, member by member (uniform in +-1/sqrt(fan_in)).
        for w, b in zip(self.weights, self.biases, strict=True):
            bound = 1.0 / math.sqrt(w.shape[1])
            nn.init.uniform_(w, -bound, bound)
            nn.init.uniform_(b, -bound, bound)

    def hidden_from_first(self, h: Tensor) -> Tensor:
        # h: first-layer pre-activation [E, P, hidden]; runs the rest of the network.
        h = self.act(h)
        for w, b in zip(self.weights[1:-1], self.biases[1:-1], strict=True):
            h = self.act(torch.baddbmm(b, h, w))
        return torch.baddbmm(self.biases[-1], h, self.weights[-1])

    def forward(self, x: Tensor) -> Tensor:  # [E, P, in] -> [E, P, out]
        return self.hidden_from_first(torch.baddbmm(self.biases[0], x, self.weights[0]))

    def matmul_flops(self, rows: int) -> int:
        """Multiply-add FLOPs (2 per MAC) of one forward over ``rows`` inputs per member."""
        members = self.weights[0].shape[0]
        return sum(2 * rows * members * w.shape[1] * w.shape[2] for w in self.weights)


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
        self.input_dims = _check_input_dims(input_dims, obs_dim)
        # Observation features the members read, ``D_in``.
        self.input_feature_dim = obs_dim if self.input_dims is None else len(self.input_dims)
        self.net = _StackedMLP(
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
        self._check_inputs(obs, action)
        _check_last_dim("next_obs", next_obs, self.obs_dim)
        _check_finite("next_obs", next_obs)
        self.input_normalizer.update(torch.cat([self.read(obs), action], -1))
        self.target_normalizer.update(next_obs - obs)

    def _check_inputs(self, obs: Tensor, action: Tensor) -> None:
        _check_last_dim("obs", obs, self.obs_dim)
        _check_last_dim("action", action, self.action_dim)
        dtype = self.net.weights[0].dtype
        _check_dtype("obs", obs, dtype)
        _check_dtype("action", action, dtype)
        _check_finite("obs", obs)
        _check_finite("action", action)

    def _members_first(self, x: Tensor) -> Tensor:
        # [P, F] -> [E, P, F] (shared input); [E, P, F] passes through.
        if x.dim() == 2:
            return x.unsqueeze(0).expand(self.ensemble_size, *x.shape)
        if x.dim() == 3 and x.shape[0] == self.ensemble_size:
            return x
        raise ValueError(
            f"expected [P, F] or [E={self.ensemble_size}, P, F] inputs, got shape {x.shape}"
        )

    def _bound_logvar(self, raw: Tensor) -> Tensor:
        logvar = self.max_logvar - F.softplus(self.max_logvar - raw)
        return self.min_logvar + F.softplus(logvar - self.min_logvar)

    def forward(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised-delta mean and bounded log-variance ``[E, P, D]`` for ``[E or -, P, *]``."""
        self._check_inputs(obs, action)
        obs, action = self._members_first(obs), self._members_first(action)
        if obs.shape[:2] != action.shape[:2]:
            raise ValueError(f"obs {obs.shape} and action {action.shape} batch axes differ")
        x = self.input_normalizer.normalize(torch.cat([self.read(obs), action], -1))
        out = self.net(x)
        return out[..., : self.obs_dim], self._bound_logvar(out[..., self.obs_dim :])

    @property
    def changing_features(self) -> Tensor:
        """``[D]`` bool: the features whose change varied in the data the normaliser has seen.

        A feature that never changed (the touch, before any contact) is imagined as exactly its
        mean change, whatever the members output, so they cannot disagree about it: the
        information gain leaves it out.
        """
        return self.target_normalizer.var > 0

    def predict_next(self, obs: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Per-member mean and variance of ``o_t+1`` in observation units, ``[E, P, D]``."""
        mean, logvar = self(obs, action)
        next_mean = self._members_first(obs) + self.target_normalizer.denormalize(mean)
        return next_mean, logvar.exp() * self.target_normalizer.var

    def rollout_flops(self, num_trajectories: int, horizon: int) -> int:
        """Matmul FLOPs of :meth:`imagine` over ``num_trajectories`` and ``horizon`` steps."""
        return self.net.matmul_flops(num_trajectories * horizon)

    @torch.no_grad()
    def imagine(
        self,
        obs: Tensor,
        actions: Tensor,
        *,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Propagate one trajectory per member through ``H`` actions (TS-infinity), no grad.

        Args:
            obs: ``[P, D]`` start states (shared by the members) or ``[E, P, D]``.
            actions: ``[P, H, A]`` action sequences.
            sample: add aleatoric noise to each step (PETS), each member scaling one standard
                normal draw per trajectory and step by its own predicted std; otherwise follow
                the means.
            generator: random source for the noise.

        Returns:
            ``states [E, P, H+1, D]`` (observation units, ``states[:, :, 0]`` is the start),
            ``pred_mean [E, P, H, D]`` and ``pred_var [E, P, H, D]``: each member's predictive
            Gaussian of the next state, in units of the target std (the scale the information
            gain is computed in; it is invariant to per-feature scaling).
        """
        if actions.dim() != 3:
            raise ValueError(f"actions must be [P, H, A], got shape {actions.shape}")
        self._check_inputs(obs, actions)
        state = self._members_first(obs)
        members, trajectories, dim = state.shape
        _, horizon, adim = actions.shape
        if actions.shape[0] != trajectories:
            raise ValueError(f"actions [P={actions.shape[0]}] vs obs [P={trajectories}]")
        in_mean, in_std = self.input_normalizer.mean, self.input_normalizer.std
        t_mean, t_std = self.target_normalizer.mean, self.target_normalizer.std
        t_scale = self.target_normalizer.var.sqrt()  # unfloored, as in denormalize
        # Normalised actions, time-major [H, P, A] so each step reads a contiguous slice. (A
        # precomputed first-layer action projection for all H steps was slower: it streams an
        # [E, P*H, hidden] block through memory instead of a cache-sized [E, P, hidden] one.)
        k = self.input_feature_dim
        a_norm = ((actions - in_mean[k:]) / in_std[k:]).transpose(0, 1).contiguous()
        x = state.new_empty(members, trajectories, k + adim)  # reused first-layer input
        states = state.new_empty(members, trajectories, horizon + 1, dim)
        pred_mean = state.new_empty(members, trajectories, horizon, dim)
        pred_var = state.new_empty(members, trajectories, horizon, dim)
        states[:, :, 0] = state
        noise = None
        if sample:
            # One draw per trajectory, shared by the members: with a draw per member, identical
            # members drift apart on noise alone and the information gain (their disagreement)
            # measured that noise: 28 nats over 10 steps for five copies of one network.
            noise = torch.randn(
                (horizon, 1, trajectories, dim),
                generator=generator,
                device=state.device,
                dtype=state.dtype,
            )
        for t in range(horizon):
            torch.div(self.read(state) - in_mean[:k], in_std[:k], out=x[..., :k])
            x[..., k:] = a_norm[t]
            out = self.net(x)
            mean, logvar = out[..., :dim], self._bound_logvar(out[..., dim:])
            var = logvar.exp()
            # Next-state prediction in target-std units: o_t / s + (delta_n + m / s).
            pred_mean[:, :, t] = state / t_std + mean + t_mean / t_std
            pred_var[:, :, t] = var
            delta = mean if noise is None else mean + var.sqrt() * noise[t]
            state = self.derive_(state + delta * t_scale + t_mean)
            states[:, :, t + 1] = state
        return states, pred_mean, pred_var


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
        self.input_dims = input_dims = _check_input_dims(input_dims, obs_dim)
        # Observation features the network reads (``D_r``), for o_t and for o_t+1.
        self.feature_dim = obs_dim if input_dims is None else len(input_dims)
        self.inputs = _check_reward_inputs(inputs)
        width = sum(self.input_widths().values())
        self.net = _StackedMLP(1, width, 1, hidden_size, num_hidden_layers, activation, **kw)
        self.input_normalizer = RunningNormalizer(width, **kw)
        self.target_normalizer = RunningNormalizer(1, **kw)

    def reset_parameters(self) -> None:
        self.net.reset_parameters()

    def input_widths(self) -> dict[str, int]:
        """Columns of each read input, in the network's column order."""
        widths = {"obs": self.feature_dim, "action": self.action_dim, "next_obs": self.feature_dim}
        return {name: widths[name] for name in self.inputs}

    def _features(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        _check_last_dim("obs", obs, self.obs_dim)
        _check_last_dim("next_obs", next_obs, self.obs_dim)
        _check_last_dim("action", action, self.action_dim)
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


RewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]


def _unbatched_action_spec(spec: Bounded, action_dim: int) -> Bounded:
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


class EnsembleModelEnv(ModelBasedEnvBase):
    """A TorchRL model-based env over a :class:`ProbabilisticEnsemble` whose reward is the FEEF.

    Its state holds one observation per member (``ensemble_key``, ``[*B, E, D]``); the
    ``observation`` is their mean. Each step rewards
    ``reward_scale * mean_e r_e + expl_scale * IG(members' next-state Gaussians)``, so TorchRL's
    stock :class:`~torchrl.modules.CEMPlanner` can plan with it. :meth:`imagine` evaluates whole
    action sequences at once and is what :class:`~torchrl_airl.planners.FEEFPlanner` uses.

    Args:
        ensemble: the dynamics.
        reward: a :class:`RewardModel`, or a known ``reward_fn(obs, action, next_obs) -> [...]``
            for tasks whose reward is known.
        action_spec: a bounded spec ``[A]``; a batched env's ``[*B, A]`` spec is taken as its
            ``[A]`` when every env has the same bounds.
        feef: the value, default ``FEEF()`` (both weights 1, the paper's sum; the recipes
            weight the information gain by 0.01, the authors' setting).
        terminal_value: optional ``V(o) -> [...]`` (a :class:`~torchrl_airl.value.TerminalValue`)
            added to the extrinsic value at each member's last imagined state by
            :meth:`imagine`: ``extrinsic = sum_tau E[r_tau] + E[V(o_H)]``. The step-by-step
            ``step`` has no horizon end and does not use it. ``V`` is in reward units: with a
            reward prior (``FEEF(prior_mean=...)``) the extrinsic term is a KL, and adding
            ``V`` to it is not meaningful.
        sample: propagate with the members' aleatoric noise.
        observation_key: key of the observation.
        ensemble_key: key of the per-member state.
        device: the env's device.

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import CEMPlanner
        >>> model = ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=16)
        >>> env = EnsembleModelEnv(model, RewardModel(3, 2, hidden_size=16),
        ...                        action_spec=Bounded(-1.0, 1.0, shape=(2,)))
        >>> td = env.reset(env.observation_spec.zero().select("observation"))
        >>> td["ensemble_observation"].shape
        torch.Size([4, 3])
        >>> planner = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=8, top_k=2)
        >>> planner(td)["action"].shape
        torch.Size([2])
    """

    def __init__(
        self,
        ensemble: ProbabilisticEnsemble,
        reward: RewardModel | RewardFn,
        *,
        action_spec: Bounded,
        feef: FEEF | None = None,
        terminal_value: Callable[[Tensor], Tensor] | None = None,
        sample: bool = True,
        observation_key: str = "observation",
        ensemble_key: str = "ensemble_observation",
        device=None,
    ) -> None:
        if device is None:
            device = ensemble.net.weights[0].device
        super().__init__(ensemble, device=device)
        if not isinstance(action_spec, Bounded):
            raise ValueError(f"action_spec must be Bounded, got {type(action_spec).__name__}")
        action_spec = _unbatched_action_spec(action_spec, ensemble.action_dim)
        if feef is not None:
            feef.check_features(ensemble.obs_dim)
        self.ensemble = ensemble
        self.reward = reward
        self.feef = feef if feef is not None else FEEF()
        self.terminal_value = terminal_value
        self.sample = sample
        self.observation_key, self.ensemble_key = observation_key, ensemble_key
        members, dim = ensemble.ensemble_size, ensemble.obs_dim
        self.observation_spec = Composite(
            {observation_key: Unbounded((dim,)), ensemble_key: Unbounded((members, dim))},
            device=self.device,
        )
        self.action_spec = action_spec.to(self.device)
        self.reward_spec = Unbounded((1,), device=self.device)
        self._generator: torch.Generator | None = None

    def _set_seed(self, seed: int | None) -> None:
        self._generator = None
        if seed is not None:
            self._generator = torch.Generator(self.device).manual_seed(seed)

    def _member_states(self, tensordict: TensorDictBase) -> Tensor:
        if self.ensemble_key in tensordict.keys():
            return tensordict.get(self.ensemble_key)
        obs = tensordict.get(self.observation_key)
        return obs.unsqueeze(-2).expand(*obs.shape[:-1], self.ensemble.ensemble_size, obs.shape[-1])

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is None or self.observation_key not in tensordict.keys():
            raise ValueError(
                f"EnsembleModelEnv.reset needs a tensordict with {self.observation_key!r} "
                "(the real start state); a model has no initial-state distribution of its own"
            )
        obs = tensordict.get(self.observation_key)
        _check_last_dim(self.observation_key, obs, self.ensemble.obs_dim)
        _check_finite(self.observation_key, obs)
        members = self._member_states(tensordict).clone()
        return TensorDict(
            {self.observation_key: members.mean(-2), self.ensemble_key: members},
            batch_size=tensordict.batch_size,
            device=self.device,
        )

    def reward_of(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """Reward ``[...]`` of transitions ``[..., D], [..., A], [..., D]``."""
        reward = self.reward(obs, action, next_obs)
        if reward.shape != obs.shape[:-1]:
            raise ValueError(f"reward model returned {reward.shape}, expected {obs.shape[:-1]}")
        return reward

    # The models are fitted through WorldModelLoss, never through the env: no autograd graph.
    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        members = self._member_states(tensordict)  # [*B, E, D]
        action = tensordict.get("action")  # [*B, A]
        batch = members.shape[:-2]
        state = members.reshape(-1, *members.shape[-2:]).transpose(0, 1)  # [E, P, D]
        flat_action = action.reshape(-1, 1, action.shape[-1])  # [P, H=1, A]
        states, pred_mean, pred_var = self.ensemble.imagine(
            state, flat_action, sample=self.sample, generator=self._generator
        )
        act = flat_action.unsqueeze(0).expand(state.shape[0], -1, -1, -1)
        reward = self.reward_of(states[:, :, :-1], act, states[:, :, 1:])  # [E, P, 1]
        changing = self.ensemble.changing_features
        _, extrinsic, info_gain = self.feef(reward, pred_mean, pred_var, changing=changing)
        value = self.feef.combine(extrinsic, info_gain)  # [P]
        next_members = states[:, :, 1].transpose(0, 1).reshape(*batch, *members.shape[-2:])
        return TensorDict(
            {
                self.observation_key: next_members.mean(-2),
                self.ensemble_key: next_members,
                "reward": value.reshape(*batch, 1),
                "done": torch.zeros(*batch, 1, dtype=torch.bool, device=self.device),
                "terminated": torch.zeros(*batch, 1, dtype=torch.bool, device=self.device),
            },
            batch_size=tensordict.batch_size,
            device=self.device,
        )

    @torch.no_grad()
    def imagine(
        self, obs: Tensor, actions: Tensor, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """FEEF of whole action sequences: ``obs [P, D], actions [P, H, A]`` -> three ``[P]``.

        Returns ``(value, extrinsic, info_gain)``, the weighted sum and its two unweighted terms
        summed over the horizon. The reward is evaluated once for all ``E * P * H`` transitions.
        """
        states, pred_mean, pred_var = self.ensemble.imagine(
            obs, actions, sample=self.sample, generator=generator
        )
        # A model that diverged for some action sequences (non-finite states): those score NaN,
        # which the CEM ranks below everything, the others as usual.
        diverged = _diverged_trajectories((states, 1), (pred_mean, 1), (pred_var, 1))
        if diverged is not None:
            states[:, diverged], pred_mean[:, diverged], pred_var[:, diverged] = 0.0, 0.0, 1.0
        act = actions.unsqueeze(0).expand(states.shape[0], -1, -1, -1)  # [E, P, H, A]
        reward = self.reward_of(states[:, :, :-1], act, states[:, :, 1:])  # [E, P, H]
        value, extrinsic, info_gain = self.feef(
            reward,
            pred_mean,
            pred_var,
            generator=generator,
            changing=self.ensemble.changing_features,
        )
        if self.terminal_value is not None:
            extrinsic = extrinsic + self.value_at_horizon(states[:, :, -1])
            value = self.feef.combine(extrinsic, info_gain)
        return _mark_diverged(diverged, value, extrinsic, info_gain)

    def value_at_horizon(self, last: Tensor) -> Tensor:
        """``E_q[V(o_H)]``: the terminal value of members' last states ``[E, P, D]`` -> ``[P]``."""
        value = self.terminal_value(last)
        if value.shape != last.shape[:-1]:
            raise ValueError(f"terminal value returned {value.shape}, expected {last.shape[:-1]}")
        return value.mean(0)

    def imagine_flops(self, num_trajectories: int, horizon: int) -> int:
        """Matmul FLOPs of one :meth:`imagine` call (dynamics plus a learned reward model)."""
        flops = self.ensemble.rollout_flops(num_trajectories, horizon)
        if isinstance(self.reward, RewardModel):
            rows = self.ensemble.ensemble_size * num_trajectories * horizon
            flops += self.reward.matmul_flops(rows)
        return flops
