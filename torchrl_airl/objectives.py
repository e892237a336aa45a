"""TorchRL LossModules of the learned parts, with their fit helpers.

:class:`WorldModelLoss` trains the ensemble and the reward model, :class:`TerminalValueLoss` the
optional :class:`~torchrl_airl.value.TerminalValue`.

Per member ``e`` the dynamics loss is the Gaussian negative log-likelihood of the normalised state
change ``y = (o_t+1 - o_t - m) / s`` (PETS, Chua et al. 2018):

    L_e = mean_batch,d [ 0.5 * (y - mu_e)^2 * exp(-logvar_e) + 0.5 * logvar_e ]

summed over members, plus ``0.01 * (sum max_logvar - sum min_logvar)`` that keeps the learnable
log-variance bounds tight (mbrl-lib's coefficient), plus a reward MSE in normalised units.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import ReplayBuffer
from torchrl.objectives import LossModule

from torchrl_airl.value import TerminalValue
from torchrl_airl.world_model import (
    NORMALIZER_MIN_STD,
    ProbabilisticEnsemble,
    RewardModel,
    _check_dtype,
    _check_finite,
)

__all__ = ["TerminalValueLoss", "WorldModelLoss", "fit_terminal_value", "fit_world_model"]

# mbrl-lib (GaussianMLP._nll_loss): weight of the log-variance-bound regulariser.
LOGVAR_BOUND_COEF = 0.01
# PETS / mbrl-lib ModelTrainer defaults: Adam lr 1e-3, batch 256, 10% held out, stop after
# 5 epochs without a 1% relative improvement of any member's held-out loss.
FIT_LR = 1e-3
FIT_BATCH_SIZE = 256
FIT_HOLDOUT_FRACTION = 0.1
FIT_PATIENCE = 5
FIT_MIN_IMPROVEMENT = 0.01
# Transitions on which the detached disagreement diagnostic is computed (cheap, indicative).
DIAGNOSTIC_SAMPLES = 64


def _read_checked(
    owner: str, tensordict: TensorDictBase, names: dict[str, NestedKey]
) -> dict[str, Tensor]:
    """``{name: tensordict[key]}``; a missing key, a NaN or an inf raises, naming loss and key."""
    out = {}
    for name, key in names.items():
        value = tensordict.get(key, None)
        if value is None:
            raise ValueError(f"{owner}: key {key!r} ({name}) missing from the input")
        _check_finite(f"{owner}: {name} ({key!r})", value)
        out[name] = value
    return out


class WorldModelLoss(LossModule):
    """Gaussian NLL per ensemble member plus reward MSE, read straight from transitions.

    Reads a ``[B]`` (or any-shaped, it is flattened) tensordict of transitions as a TorchRL
    replay buffer samples it. With ``bootstrap=True`` each member trains on its own resample
    (with replacement) of the batch, so the members stay diverse where data is scarce.

    Args:
        ensemble: the :class:`~torchrl_airl.world_model.ProbabilisticEnsemble`.
        reward_model: optional :class:`~torchrl_airl.world_model.RewardModel`; without it
            ``loss_reward`` is absent (a known reward function needs no training).
        bootstrap: per-member bootstrap of each batch.
        logvar_bound_coef: weight of the log-variance-bound term (PETS: it pulls the learnable
            bounds towards each other, the NLL pushes them out where the data need it). With
            ``nll_beta`` > 0 each bound's term is weighted as beta-NLL weights a point whose
            log-variance sits at that bound, ``exp(beta * bound)`` (detached): unweighted, the
            NLL's push shrinks by that factor and the pull wins, the bounds cross and every
            prediction gets the same variance (measured: within ~20 episodes of the push recipe).
        reward_coef: weight of the reward loss.
        nll_beta: beta-NLL (Seitzer et al., 2022): each point's NLL is weighted by its predicted
            variance to the power ``beta`` (detached). 0 is the plain Gaussian NLL; there, a
            member can explain rare, large changes (the object moving on contact) as noise
            rather than learn their mean. 0.5 keeps the variance and fits those means.
        rollout_steps: ``K`` > 1 trains on the model's own predictions: the input is then
            ``[B, K]`` windows of consecutive transitions, each member rolls its mean forward
            from the window's first observation under the real actions, and step ``j``'s NLL
            is that of the real ``o_j+1`` given the predicted ``o_j``, averaged over the ``K``
            steps. One-step training leaves the errors of imagined rollouts uncorrected: on the
            push task a model that predicted every single push right (ratio 1.0) imagined the
            tool passing through the ball within 4 decisions. :func:`fit_world_model` samples
            the windows.
        generator: random source of the bootstrap indices.

    Returns (``forward``), a TensorDict with ``loss_dynamics``, ``loss_logvar_bounds``,
    ``loss_reward`` and the detached diagnostics ``mse_dynamics`` (normalised units),
    ``disagreement`` (variance of member means) and ``logvar_mean``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_airl.world_model import ProbabilisticEnsemble, RewardModel
        >>> model = ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=16)
        >>> loss = WorldModelLoss(model, RewardModel(3, 2, hidden_size=16))
        >>> batch = TensorDict({
        ...     "observation": torch.randn(32, 3), "action": torch.randn(32, 2),
        ...     "next": {"observation": torch.randn(32, 3), "reward": torch.randn(32, 1)},
        ... }, batch_size=[32])
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_dynamics', 'loss_logvar_bounds', 'loss_reward']
        >>> sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        >>> loss.set_keys(next_observation=("next", "obs"))
        >>> loss.tensor_keys.next_observation
        ('next', 'obs')
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with ``set_keys``.

        Attributes:
            observation (NestedKey): ``o_t``. Defaults to ``"observation"``.
            action (NestedKey): ``a_t``. Defaults to ``"action"``.
            next_observation (NestedKey): ``o_t+1``. Defaults to ``("next", "observation")``.
            reward (NestedKey): ``r_t+1``. Defaults to ``("next", "reward")``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        ensemble: ProbabilisticEnsemble,
        reward_model: RewardModel | None = None,
        *,
        bootstrap: bool = True,
        logvar_bound_coef: float = LOGVAR_BOUND_COEF,
        reward_coef: float = 1.0,
        nll_beta: float = 0.0,
        rollout_steps: int = 1,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 <= nll_beta <= 1.0:
            raise ValueError(f"nll_beta must be in [0, 1], got {nll_beta}")
        if int(rollout_steps) != rollout_steps or rollout_steps < 1:
            raise ValueError(f"rollout_steps must be a positive integer, got {rollout_steps}")
        self.rollout_steps = int(rollout_steps)
        self.nll_beta = float(nll_beta)
        self.ensemble = ensemble
        self.reward_model = reward_model
        self.bootstrap = bootstrap
        self.logvar_bound_coef = logvar_bound_coef
        self.reward_coef = reward_coef
        self.generator = generator

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No value estimator: the keys are read directly from tensor_keys.
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = [self.tensor_keys.observation, self.tensor_keys.action]
        keys.append(self.tensor_keys.next_observation)
        if self.reward_model is not None:
            keys.append(self.tensor_keys.reward)
        return keys

    @property
    def out_keys(self) -> list[str]:
        keys = ["loss_dynamics", "loss_logvar_bounds", "mse_dynamics", "disagreement"]
        keys.append("logvar_mean")
        if self.reward_model is not None:
            keys.append("loss_reward")
        return keys

    def _read(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        keys = self.tensor_keys
        out = {}
        names = {
            "observation": keys.observation,
            "action": keys.action,
            "next_observation": keys.next_observation,
        }
        if self.reward_model is not None:
            names["reward"] = keys.reward
        for name, value in _read_checked("WorldModelLoss", tensordict, names).items():
            out[name] = value.reshape(-1, value.shape[-1]) if value.dim() > 0 else value
        dims = {
            "observation": self.ensemble.obs_dim,
            "next_observation": self.ensemble.obs_dim,
            "action": self.ensemble.action_dim,
        }
        dtype = self.ensemble.net.weights[0].dtype
        for name, dim in dims.items():
            if out[name].dim() != 2 or out[name].shape[-1] != dim:
                raise ValueError(
                    f"WorldModelLoss: {name} must end with {dim} features, got "
                    f"{tuple(tensordict.get(names[name]).shape)}"
                )
            _check_dtype(f"WorldModelLoss: {name} ({names[name]!r})", out[name], dtype)
        if out["observation"].shape[0] == 0:
            raise ValueError("WorldModelLoss: the batch holds no transitions")
        if "reward" in out and out["reward"].numel() != out["observation"].shape[0]:
            raise ValueError(
                f"WorldModelLoss: reward ({names['reward']!r}) must hold one value per "
                f"transition, got shape {tuple(tensordict.get(names['reward']).shape)} for "
                f"{out['observation'].shape[0]} transitions"
            )
        if out["observation"].shape != out["next_observation"].shape:
            raise ValueError(
                f"observation {tuple(out['observation'].shape)} and next observation "
                f"{tuple(out['next_observation'].shape)} differ in shape"
            )
        if out["action"].shape[0] != out["observation"].shape[0]:
            raise ValueError("observation and action have different numbers of transitions")
        return out

    def _member_indices(self, batch: int, device) -> Tensor | None:
        if not self.bootstrap:
            return None
        members = self.ensemble.ensemble_size
        return torch.randint(batch, (members, batch), generator=self.generator, device=device)

    def dynamics_nll(
        self, tensordict: TensorDictBase, bootstrap: bool | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Per-member Gaussian NLL ``[E]`` and detached diagnostics.

        One-step on a ``[B]`` (or flattened) input; with ``rollout_steps`` > 1 and a ``[B, K]``
        input, the ``K``-step rollout NLL of the class docstring.
        """
        steps = self.rollout_steps
        if steps > 1 and tensordict.batch_dims == 2 and tensordict.shape[-1] == steps:
            return self._rollout_nll(tensordict, bootstrap)
        if steps > 1 and tensordict.batch_dims >= 2:
            raise ValueError(
                f"WorldModelLoss(rollout_steps={steps}) reads [B, {steps}] windows of consecutive "
                f"transitions (or a flat [B] batch, one-step), got batch shape "
                f"{tuple(tensordict.shape)}"
            )
        data = self._read(tensordict)
        obs, action, next_obs = data["observation"], data["action"], data["next_observation"]
        bootstrap = self.bootstrap if bootstrap is None else bootstrap
        idx = self._member_indices(obs.shape[0], obs.device) if bootstrap else None
        if idx is not None:  # [E, B] -> [E, B, *]
            obs, action, next_obs = obs[idx], action[idx], next_obs[idx]
        target = self.ensemble.target_normalizer.normalize(next_obs - obs)
        mean, logvar = self.ensemble(obs, action)
        nll = self._weighted_nll(target, mean, logvar)
        with torch.no_grad():
            if idx is None:
                shared_mean = mean
            else:  # bootstrapped members saw different inputs: compare them on shared ones
                few = slice(0, DIAGNOSTIC_SAMPLES)
                shared_mean = self.ensemble(data["observation"][few], data["action"][few])[0]
        return nll.mean((1, 2)), self._diagnostics(target, mean, logvar, shared_mean)

    def _weighted_nll(self, target: Tensor, mean: Tensor, logvar: Tensor) -> Tensor:
        nll = 0.5 * ((target - mean) ** 2 * torch.exp(-logvar) + logvar)
        if self.nll_beta:
            nll = nll * torch.exp(self.nll_beta * logvar.detach())
        return nll

    @torch.no_grad()
    def _diagnostics(self, target, mean, logvar, shared_mean) -> dict[str, Tensor]:
        return {
            "mse_dynamics": ((target - mean) ** 2).mean(),
            "disagreement": shared_mean.var(0, unbiased=False).mean(),
            "logvar_mean": logvar.mean(),
        }

    def _rollout_nll(
        self, tensordict: TensorDictBase, bootstrap: bool | None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        windows, steps = tensordict.shape
        data = self._read(tensordict)  # flattened [B * K, *], window-major
        windowed = {
            k: data[k].reshape(windows, steps, -1)
            for k in ("observation", "action", "next_observation")
        }
        # Only a window's first observation starts its rollout: the later ones are never read.
        first, actions, targets_obs = (
            windowed["observation"][:, 0],
            windowed["action"],
            windowed["next_observation"],
        )
        bootstrap = self.bootstrap if bootstrap is None else bootstrap
        idx = self._member_indices(windows, first.device) if bootstrap else None
        if idx is not None:  # each member its own resample of windows
            state, action, next_obs = first[idx], actions[idx], targets_obs[idx]
        else:
            members = self.ensemble.ensemble_size
            state, action, next_obs = (
                x.expand(members, *x.shape) for x in (first, actions, targets_obs)
            )
        # state [E, B, D], action [E, B, K, A], next_obs [E, B, K, D]
        start = state
        norm = self.ensemble.target_normalizer
        nlls, targets, means, logvars = [], [], [], []
        for j in range(steps):
            mean, logvar = self.ensemble(state, action[:, :, j])
            # The real o_j+1 as a change from the *predicted* o_j: the member learns to correct
            # its own drift, not only the step from a real state.
            target = norm.normalize(next_obs[:, :, j] - state)
            nlls.append(self._weighted_nll(target, mean, logvar).mean((1, 2)))
            targets.append(target), means.append(mean), logvars.append(logvar)
            state = self.ensemble.derive(state + norm.denormalize(mean))
        with torch.no_grad():
            few = slice(0, DIAGNOSTIC_SAMPLES)
            # The members compared on the first member's windows (the same inputs for all).
            shared_mean = self.ensemble(start[0, few], action[0, few, 0])[0]
        meta = self._diagnostics(
            torch.stack(targets), torch.stack(means), torch.stack(logvars), shared_mean
        )
        return torch.stack(nlls).mean(0), meta

    def logvar_bound_loss(self) -> Tensor:
        """``coef * (sum w_max * max_logvar - sum w_min * min_logvar)``, ``w = exp(beta * bound)``.

        The weights are 1 for the plain NLL (``nll_beta=0``) and detached otherwise, so the pull
        on a bound keeps its PETS balance against the beta-weighted NLL's push on it.
        """
        e = self.ensemble
        max_lv, min_lv = e.max_logvar, e.min_logvar
        if self.nll_beta:
            max_lv = max_lv * torch.exp(self.nll_beta * max_lv.detach())
            min_lv = min_lv * torch.exp(self.nll_beta * min_lv.detach())
        return self.logvar_bound_coef * (max_lv.sum() - min_lv.sum())

    def reward_loss(self, tensordict: TensorDictBase) -> Tensor:
        """MSE of the reward model in normalised reward units."""
        if self.reward_model is None:
            raise ValueError("WorldModelLoss has no reward model")
        data = self._read(tensordict)
        pred = self.reward_model.normalized(
            data["observation"], data["action"], data["next_observation"]
        )
        target = self.reward_model.target_normalizer.normalize(data["reward"].reshape(-1, 1))
        return self.reward_coef * ((pred - target[:, 0]) ** 2).mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        nll, meta = self.dynamics_nll(tensordict)
        out = {
            "loss_dynamics": nll.sum(),
            "loss_logvar_bounds": self.logvar_bound_loss(),
            **meta,
        }
        if self.reward_model is not None:
            out["loss_reward"] = self.reward_loss(tensordict)
        return TensorDict(out, batch_size=[])


def _window_starts(data: TensorDictBase, steps: int, keys, usable: Tensor) -> Tensor:
    """Indices ``i`` where transitions ``i .. i+steps-1`` are consecutive and all ``usable``.

    Consecutive means the stored ``o_t+1`` of one is the ``o_t`` of the next: that holds within
    an episode whatever the storage (a ring buffer's wrap point and episode ends fail it).
    """
    obs, next_obs = data.get(keys.observation), data.get(keys.next_observation)
    n = obs.shape[0]
    if n < steps:
        return torch.empty(0, dtype=torch.long, device=obs.device)
    continues = (next_obs[:-1] == obs[1:]).all(-1)  # [n - 1]: transition i runs into i + 1
    ok = usable.unfold(0, steps, 1).all(-1)  # [n - steps + 1]
    if steps > 1:
        ok &= continues.unfold(0, steps - 1, 1).all(-1)
    return ok.nonzero().squeeze(-1)


def _transitions(data: TensorDictBase | ReplayBuffer) -> TensorDictBase:
    if isinstance(data, ReplayBuffer):
        if len(data) == 0:
            raise ValueError("the replay buffer is empty")
        data = data[:]
    if not isinstance(data, TensorDictBase):
        raise ValueError(f"expected a TensorDict or a ReplayBuffer, got {type(data).__name__}")
    if data.numel() == 0:
        raise ValueError("no transitions to fit the world model on (an empty TensorDict)")
    return data.reshape(-1)


def fit_world_model(
    loss: WorldModelLoss,
    data: TensorDictBase | ReplayBuffer,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    lr: float = FIT_LR,
    batch_size: int = FIT_BATCH_SIZE,
    max_epochs: int = 50,
    max_steps: int | None = None,
    holdout_fraction: float = FIT_HOLDOUT_FRACTION,
    patience: int = FIT_PATIENCE,
    min_improvement: float = FIT_MIN_IMPROVEMENT,
    reinit: bool = False,
    restore_best: bool = True,
    update_normalizers: bool = True,
    sample_weights: Tensor | None = None,
    augment: Callable[[TensorDictBase, torch.Generator | None], TensorDictBase] | None = None,
    generator: torch.Generator | None = None,
) -> dict:
    """Fit ensemble and reward model on all transitions, with a held-out split and early stopping.

    The normalisers are recomputed from the data (``update_normalizers``), ``holdout_fraction`` of
    the transitions is held out, and training runs in epochs of minibatches until no member's
    held-out NLL improved by ``min_improvement`` (relative) for ``patience`` epochs, or
    ``max_epochs`` / ``max_steps`` run out. Each member, and the reward model, is then restored to
    its own best held-out snapshot (mbrl-lib's ModelTrainer), unless ``restore_best`` is off.

    Args:
        loss: the :class:`WorldModelLoss` (its keys say where the transitions are).
        data: a TorchRL ``ReplayBuffer`` (all its content is used) or a tensordict of transitions.
        optimizer: reuse an optimiser across calls; default a fresh ``Adam(lr)``.
        reinit: re-initialise the weights first, as the reference did each episode.
        restore_best: end on each member's best held-out snapshot. With a few hundred
            transitions the held-out NLL is dominated by the steps where nothing moves, and its
            best snapshot is an early, underfitted one: on the push task it predicted about half
            of the object's motion on contact where the last weights predicted 0.9 of it.
            Continued training (``reinit=False`` across episodes) with the last weights is the
            alternative.
        sample_weights: ``[n]`` non-negative weights over the transitions (in the order of
            ``data``): training minibatches are then drawn with replacement in proportion to
            them, an epoch being as many draws as there are training transitions (windows are
            weighted by their first transition). The held-out score stays unweighted. For rare
            transitions that the dynamics hinge on, such as contacts, that would otherwise be a
            few per minibatch.
        augment: ``augment(minibatch, generator) -> minibatch``, applied to every training
            minibatch (``[b]`` transitions, or ``[b, K]`` windows), for example a
            :class:`~torchrl_airl.symmetry.Reflection` of the task. The normalisers are
            computed on one augmented draw of the data; the held-out score sees it as it is.
        generator: random source for the split, the minibatches and the bootstrap.

    Returns:
        a dict with ``epochs``, ``steps``, ``train_loss`` (per epoch), ``val_nll`` (``[E]`` best
        held-out NLL, empty without held-out data) and ``val_reward_mse``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_airl.world_model import ProbabilisticEnsemble, RewardModel
        >>> obs, action = torch.randn(200, 2), torch.rand(200, 1) * 2 - 1
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(1000))
        >>> _ = rb.extend(TensorDict({"observation": obs, "action": action, "next": {
        ...     "observation": obs + 0.1 * action, "reward": -obs.norm(dim=-1, keepdim=True)}},
        ...     batch_size=[200]))
        >>> loss = WorldModelLoss(ProbabilisticEnsemble(2, 1, ensemble_size=3, hidden_size=32),
        ...                       RewardModel(2, 1, hidden_size=32))
        >>> g = torch.Generator().manual_seed(0)
        >>> info = fit_world_model(loss, rb, max_epochs=3, generator=g)
        >>> info["epochs"], info["val_nll"].shape
        (3, torch.Size([3]))
    """
    data = _transitions(data)
    n = data.shape[0]
    if sample_weights is not None:
        sample_weights = torch.as_tensor(sample_weights, dtype=torch.float32).reshape(-1)
        if sample_weights.shape[0] != n:
            raise ValueError(
                f"sample_weights has {sample_weights.shape[0]} entries for {n} transitions"
            )
        if not torch.isfinite(sample_weights).all() or (sample_weights < 0).any():
            raise ValueError("sample_weights must be finite and >= 0")
    ensemble, reward_model = loss.ensemble, loss.reward_model
    previous_generator = loss.generator
    if generator is not None:
        loss.generator = generator
    if reinit:
        ensemble.reset_parameters()
        if reward_model is not None:
            reward_model.reset_parameters()
        if optimizer is not None:
            optimizer.state.clear()
    keys = loss.tensor_keys
    if update_normalizers:
        # Normalised as training will see it: an augmentation can reach beyond the data.
        seen = data if augment is None else augment(data, generator)
        loss._read(seen)  # bad data named by its key, before the normalisers are reset
        obs, action = seen.get(keys.observation), seen.get(keys.action)
        next_obs = seen.get(keys.next_observation)
        ensemble.input_normalizer.reset()
        ensemble.target_normalizer.reset()
        ensemble.update_normalizers(obs, action, next_obs)
        if reward_model is not None:
            reward_model.input_normalizer.reset()
            reward_model.target_normalizer.reset()
            reward_model.update_normalizers(obs, action, next_obs, seen.get(keys.reward))
    if optimizer is None:
        optimizer = torch.optim.Adam(loss.parameters(), lr=lr)

    device = data.device if data.device is not None else ensemble.net.weights[0].device
    perm = torch.randperm(n, generator=generator, device="cpu").to(device)
    n_val = int(math.floor(holdout_fraction * n)) if n >= 2 else 0
    val = data[perm[:n_val]]
    rollout = loss.rollout_steps
    if rollout > 1:
        # Windows of consecutive training transitions; the held-out score stays one-step.
        usable = torch.ones(n, dtype=torch.bool, device=device)
        usable[perm[:n_val]] = False
        starts = _window_starts(data, rollout, keys, usable)
        if starts.numel() == 0:
            raise ValueError(
                f"rollout_steps={rollout}: no {rollout} consecutive training transitions in the "
                f"{n} given (episodes shorter than that, or shuffled data)"
            )
        offsets = torch.arange(rollout, device=device)
        n_train = starts.numel()

        def minibatch(rows: Tensor) -> TensorDictBase:
            return data[starts[rows].unsqueeze(-1) + offsets]  # [b, K]

        train_weights = None if sample_weights is None else sample_weights[starts.cpu()]

    else:
        train = data[perm[n_val:]]  # the windows read ``data`` directly: no copy for them
        n_train = train.shape[0]

        def minibatch(rows: Tensor) -> TensorDictBase:
            return train[rows]

        train_weights = None if sample_weights is None else sample_weights[perm[n_val:].cpu()]
    if train_weights is not None and not train_weights.sum() > 0:
        raise ValueError("sample_weights are all zero on the training transitions")

    def evaluate() -> tuple[Tensor, Tensor]:
        with torch.no_grad():
            nll = loss.dynamics_nll(val, bootstrap=False)[0]
            rew = loss.reward_loss(val) if reward_model is not None else torch.zeros(())
        return nll, rew

    best_nll = best_rew = None
    best_members = best_reward_state = None
    # Snapshots only when they will be restored; the held-out scores drive early stopping anyway.
    snapshot = n_val > 0 and restore_best
    if n_val > 0:
        best_nll, best_rew = evaluate()
    if snapshot:
        best_members = {k: v.detach().clone() for k, v in ensemble.named_parameters()}
        if reward_model is not None:
            best_reward_state = copy.deepcopy(reward_model.state_dict())
    history: list[float] = []
    steps, epochs, stale = 0, 0, 0
    while epochs < max_epochs and (max_steps is None or steps < max_steps):
        if train_weights is None:
            order = torch.randperm(n_train, generator=generator, device="cpu").to(device)
        else:
            order = torch.multinomial(train_weights, n_train, True, generator=generator).to(device)
        total, count = 0.0, 0
        for start in range(0, n_train, batch_size):
            if max_steps is not None and steps >= max_steps:
                break
            batch = minibatch(order[start : start + batch_size])
            if augment is not None:
                batch = augment(batch, generator)
            out = loss(batch)
            objective = sum(v for k, v in out.items() if k.startswith("loss_"))
            optimizer.zero_grad(set_to_none=True)
            objective.backward()
            optimizer.step()
            total += objective.item()
            count += 1
            steps += 1
        epochs += 1
        history.append(total / max(count, 1))
        if n_val == 0:
            continue
        nll, rew = evaluate()
        # A member improves when its held-out NLL drops by min_improvement of its magnitude.
        improved = (best_nll - nll) > min_improvement * best_nll.abs()
        if snapshot:
            with torch.no_grad():
                for name, param in ensemble.named_parameters():
                    best_members[name][improved] = param.detach()[improved]
        best_nll = torch.where(improved, nll, best_nll)
        reward_improved = reward_model is not None and rew < best_rew * (1 - min_improvement)
        if reward_improved:
            best_rew = rew
            if snapshot:
                best_reward_state = copy.deepcopy(reward_model.state_dict())
        stale = 0 if (improved.any() or reward_improved) else stale + 1
        if stale >= patience:
            break
    if snapshot:
        with torch.no_grad():
            for name, param in ensemble.named_parameters():
                param.copy_(best_members[name])
        if reward_model is not None:
            reward_model.load_state_dict(best_reward_state)
    loss.generator = previous_generator
    return {
        "epochs": epochs,
        "steps": steps,
        "train_loss": history,
        "val_nll": best_nll if best_nll is not None else torch.empty(0),
        "val_reward_mse": best_rew,
    }


# IQL's expectile for its value loss on locomotion (Kostrikov et al. 2022: 0.7; 0.9 on AntMaze).
VALUE_EXPECTILE = 0.8
# Polyak rate of the value's target network per gradient step (TD-MPC2's 0.01).
VALUE_TARGET_TAU = 0.01


class TerminalValueLoss(LossModule):
    """Expectile TD loss of a :class:`~torchrl_airl.value.TerminalValue` on real transitions.

    ``y = r + gamma * (1 - terminated) * V_target(o_t+1)`` with a Polyak-averaged target copy of
    the weights (:meth:`update_target`), and ``|tau - 1(y < V)| * (y - V)^2`` averaged over the
    batch. Time-limit truncations bootstrap, as they are not the task's end.

    Args:
        value: the :class:`~torchrl_airl.value.TerminalValue`.
        expectile: ``tau`` in ``[0.5, 1)``; 0.5 is plain TD(0) of the behaviour policy.

    Returns (``forward``), a TensorDict with ``loss_value`` and the detached diagnostics
    ``value_mean`` and ``td_error`` (mean absolute).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_airl.value import TerminalValue
        >>> loss = TerminalValueLoss(TerminalValue(3, hidden_size=16))
        >>> batch = TensorDict({"observation": torch.randn(32, 3), "next": {
        ...     "observation": torch.randn(32, 3), "reward": torch.randn(32, 1),
        ...     "terminated": torch.zeros(32, 1, dtype=torch.bool)}}, batch_size=[32])
        >>> out = loss(batch)
        >>> out["loss_value"].backward()
        >>> loss.update_target(tau=1.0)  # hard copy
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; change them with ``set_keys``.

        Attributes:
            observation (NestedKey): ``o_t``. Defaults to ``"observation"``.
            next_observation (NestedKey): ``o_t+1``. Defaults to ``("next", "observation")``.
            reward (NestedKey): ``r_t+1``. Defaults to ``("next", "reward")``.
            terminated (NestedKey): the task ended at ``t+1`` (no bootstrap); read when
                present. Defaults to ``("next", "terminated")``.
        """

        observation: NestedKey = "observation"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")
        terminated: NestedKey = ("next", "terminated")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, value: TerminalValue, *, expectile: float = VALUE_EXPECTILE) -> None:
        super().__init__()
        if not 0.5 <= expectile < 1.0:
            raise ValueError(f"expectile must be in [0.5, 1), got {expectile}")
        self.value = value
        self.expectile = float(expectile)
        self.target_net = copy.deepcopy(value.net).requires_grad_(False)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.observation, keys.next_observation, keys.reward, keys.terminated]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_value", "value_mean", "td_error"]

    @torch.no_grad()
    def update_target(self, tau: float = VALUE_TARGET_TAU) -> None:
        """``target <- (1 - tau) * target + tau * online``."""
        for target, online in zip(
            self.target_net.parameters(), self.value.net.parameters(), strict=True
        ):
            target.lerp_(online, tau)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        names = ("observation", "next_observation", "reward")
        parts = _read_checked(
            "TerminalValueLoss", tensordict, {name: getattr(keys, name) for name in names}
        )
        obs, next_obs = parts["observation"], parts["next_observation"]
        reward = parts["reward"].reshape(obs.shape[:-1])
        terminated = tensordict.get(keys.terminated, None)
        alive = (
            torch.ones_like(reward)
            if terminated is None
            else (~terminated.reshape(reward.shape).bool()).to(reward)
        )
        value = self.value(obs)
        with torch.no_grad():
            target = reward + self.value.discount * alive * self.value(next_obs, self.target_net)
        error = target - value
        weight = torch.where(error < 0, 1.0 - self.expectile, self.expectile)
        # In the network's own units (V's scale, floored): the optimiser sees O(1) errors
        # whatever the reward's magnitude.
        scale = self.value.scale()[1].clamp_min(NORMALIZER_MIN_STD)
        return TensorDict(
            {
                "loss_value": (weight * (error / scale) ** 2).mean(),
                "value_mean": value.detach().mean(),
                "td_error": error.detach().abs().mean(),
            },
            batch_size=[],
        )


def fit_terminal_value(
    loss: TerminalValueLoss,
    data: TensorDictBase | ReplayBuffer,
    *,
    optimizer: torch.optim.Optimizer,
    steps: int,
    batch_size: int = FIT_BATCH_SIZE,
    tau: float = VALUE_TARGET_TAU,
    update_normalizers: bool = True,
    generator: torch.Generator | None = None,
) -> dict:
    """``steps`` gradient steps of :class:`TerminalValueLoss` on minibatches of ``data``.

    The normalisers (inputs and the reward's mean and std that set ``V``'s scale) are
    recomputed from all of ``data`` first, as :func:`fit_world_model` does, and the target
    network follows after every step.

    Returns:
        a dict with ``steps``, ``loss_value`` and ``value_mean`` (means over the steps).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_airl.value import TerminalValue
        >>> obs = torch.randn(100, 2)
        >>> data = TensorDict({"observation": obs, "next": {"observation": obs,
        ...     "reward": torch.ones(100, 1)}}, batch_size=[100])
        >>> loss = TerminalValueLoss(TerminalValue(2, hidden_size=16, discount=0.5))
        >>> opt = torch.optim.Adam(loss.value.parameters(), lr=1e-2)
        >>> info = fit_terminal_value(loss, data, optimizer=opt, steps=20, tau=0.5)
        >>> info["steps"]
        20
    """
    data = _transitions(data)
    n = data.shape[0]
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if update_normalizers:
        value = loss.value
        value.input_normalizer.reset()
        value.reward_normalizer.reset()
        keys = loss.tensor_keys
        value.update_normalizers(data.get(keys.observation), data.get(keys.reward))
    device = data.device if data.device is not None else loss.value.net.weights[0].device
    total = mean_value = 0.0
    for _ in range(steps):
        rows = torch.randint(n, (min(batch_size, n),), generator=generator).to(device)
        out = loss(data[rows])
        optimizer.zero_grad(set_to_none=True)
        out["loss_value"].backward()
        optimizer.step()
        loss.update_target(tau)
        total += out["loss_value"].item()
        mean_value += out["value_mean"].item()
    return {
        "steps": steps,
        "loss_value": total / max(steps, 1),
        "value_mean": mean_value / max(steps, 1),
    }
