"""Fit loops of the learned parts, over a replay buffer or a tensordict of transitions.

:func:`fit_world_model` trains a :class:`~torchrl_airl.objectives.WorldModelLoss` with a held-out
split, early stopping and per-member best snapshots (mbrl-lib's ``ModelTrainer``);
:func:`fit_terminal_value` and :func:`fit_policy_prior` take gradient steps of a
:class:`~torchrl_airl.objectives.TerminalValueLoss` and a
:class:`~torchrl_airl.objectives.PolicyPriorLoss`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.data import ReplayBuffer
from torchrl.objectives.utils import TargetNetUpdater

from torchrl_airl.objectives import PolicyPriorLoss, TerminalValueLoss, WorldModelLoss

__all__ = ["fit_policy_prior", "fit_terminal_value", "fit_world_model", "window_starts"]

# PETS / mbrl-lib ModelTrainer defaults: Adam lr 1e-3, batch 256, 10% held out, stop after
# 5 epochs without a 1% relative improvement of any member's held-out loss.
FIT_LR = 1e-3
FIT_BATCH_SIZE = 256
FIT_HOLDOUT_FRACTION = 0.1
FIT_PATIENCE = 5
FIT_MIN_IMPROVEMENT = 0.01


def window_starts(data: TensorDictBase, steps: int, keys, usable: Tensor) -> Tensor:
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
    its own best held-out snapshot (mbrl-lib's ModelTrainer), unless ``restore_best`` is off;
    a termination model (``loss.termination_model``) trains with them and ends on its own best
    held-out snapshot too, by its binary cross-entropy (the stopping does not wait on it).

    Args:
        loss: the :class:`~torchrl_airl.objectives.WorldModelLoss` (its keys say where the
            transitions are).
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
        held-out NLL, empty without held-out data), ``val_reward_mse`` and
        ``val_termination_bce`` (the termination model's held-out binary cross-entropy with the
        weights it ends on; None without a termination model or held-out data). The early
        stopping reads the first two: a fit does not wait on the termination model.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel
        >>> obs, action = torch.randn(200, 2), torch.rand(200, 1) * 2 - 1
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(1000))
        >>> _ = rb.extend(TensorDict({"observation": obs, "action": action, "next": {
        ...     "observation": obs + 0.1 * action, "reward": -obs.norm(dim=-1, keepdim=True)}},
        ...     batch_size=[200]))
        >>> from torchrl_airl.objectives import WorldModelLoss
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
    termination_model = loss.termination_model
    previous_generator = loss.generator
    if generator is not None:
        loss.generator = generator
    if reinit:
        ensemble.reset_parameters()
        if reward_model is not None:
            reward_model.reset_parameters()
        if termination_model is not None:
            termination_model.reset_parameters()
        if optimizer is not None:
            optimizer.state.clear()
    keys = loss.tensor_keys
    if update_normalizers:
        # Normalised as training will see it: an augmentation can reach beyond the data.
        seen = data if augment is None else augment(data, generator)
        loss.read_transitions(seen)  # bad data named by its key, before the normalisers are reset
        obs, action = seen.get(keys.observation), seen.get(keys.action)
        next_obs = seen.get(keys.next_observation)
        ensemble.reset_normalizers()
        ensemble.update_normalizers(obs, action, next_obs)
        if reward_model is not None:
            reward_model.input_normalizer.reset()
            reward_model.target_normalizer.reset()
            reward_model.update_normalizers(obs, action, next_obs, seen.get(keys.reward))
        if termination_model is not None:
            termination_model.input_normalizer.reset()
            termination_model.update_normalizers(obs, action, next_obs)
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
        starts = window_starts(data, rollout, keys, usable)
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

    def termination_bce() -> float:
        with torch.no_grad():
            return loss.termination_loss(val).item()

    best_nll = best_rew = None
    best_members = best_reward_state = None
    # Snapshots only when they will be restored; the held-out scores drive early stopping anyway.
    snapshot = n_val > 0 and restore_best
    snapshot_ends = snapshot and termination_model is not None
    if n_val > 0:
        best_nll, best_rew = evaluate()
    if snapshot:
        best_members = {k: v.detach().clone() for k, v in ensemble.named_parameters()}
        if reward_model is not None:
            best_reward_state = copy.deepcopy(reward_model.state_dict())
    if snapshot_ends:
        best_ends = termination_bce()
        best_ends_state = copy.deepcopy(termination_model.state_dict())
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
        if snapshot_ends and (ends := termination_bce()) < best_ends * (1 - min_improvement):
            best_ends, best_ends_state = ends, copy.deepcopy(termination_model.state_dict())
        stale = 0 if (improved.any() or reward_improved) else stale + 1
        if stale >= patience:
            break
    if snapshot:
        with torch.no_grad():
            for name, param in ensemble.named_parameters():
                param.copy_(best_members[name])
        if reward_model is not None:
            reward_model.load_state_dict(best_reward_state)
    if snapshot_ends:
        termination_model.load_state_dict(best_ends_state)
    val_termination = None
    if n_val > 0 and loss.termination_model is not None:
        with torch.no_grad():
            val_termination = loss.termination_loss(val).item()
    loss.generator = previous_generator
    return {
        "epochs": epochs,
        "steps": steps,
        "train_loss": history,
        "val_nll": best_nll if best_nll is not None else torch.empty(0),
        "val_reward_mse": best_rew,
        "val_termination_bce": val_termination,
    }


def fit_terminal_value(
    loss: TerminalValueLoss,
    data: TensorDictBase | ReplayBuffer,
    *,
    optimizer: torch.optim.Optimizer,
    target_updater: TargetNetUpdater,
    steps: int,
    batch_size: int = FIT_BATCH_SIZE,
    update_normalizers: bool = True,
    reinit: bool = False,
    generator: torch.Generator | None = None,
) -> dict:
    """``steps`` gradient steps of a ``TerminalValueLoss`` on minibatches of ``data``.

    The normalisers (inputs, the reward's mean and std that set ``V``'s scale, its range) are
    recomputed from all of ``data`` first, as :func:`fit_world_model` does, and the target
    network follows after every step (``target_updater.step()``, a TorchRL
    :class:`~torchrl.objectives.SoftUpdate` of the loss, created once so the target persists
    across fits).

    ``reinit`` starts the fit from scratch (:meth:`TerminalValueLoss.reset_parameters
    <torchrl_airl.objectives.TerminalValueLoss.reset_parameters>`, the optimiser's moments
    cleared). Fitted on for many steps, a value learns where the data's successes put the tool
    as well as the object, and then rates a tool sent away from an object outside the goal
    above one placed to push it, which a planner exploits; fitted from scratch for a few hundred
    steps it ranks the episodes' starts about as well without doing so (docs/method.md).

    Returns:
        a dict with ``steps``, ``loss_value`` and ``value_mean`` (means over the steps).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_airl.modules import TerminalValue
        >>> from torchrl_airl.objectives import TerminalValueLoss
        >>> obs = torch.randn(100, 2)
        >>> data = TensorDict({"observation": obs, "next": {"observation": obs,
        ...     "reward": torch.ones(100, 1)}}, batch_size=[100])
        >>> loss = TerminalValueLoss(TerminalValue(2, hidden_size=16, discount=0.5))
        >>> opt = torch.optim.Adam(loss.value.parameters(), lr=1e-2)
        >>> info = fit_terminal_value(loss, data, optimizer=opt, steps=20,
        ...                           target_updater=SoftUpdate(loss, tau=0.5))
        >>> info["steps"]
        20
    """
    data = _transitions(data)
    n = data.shape[0]
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if reinit:
        loss.reset_parameters(generator)
        optimizer.state.clear()
    if update_normalizers:
        value = loss.value
        value.reset_normalizers()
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
        target_updater.step()
        total += out["loss_value"].item()
        mean_value += out["value_mean"].item()
    return {
        "steps": steps,
        "loss_value": total / max(steps, 1),
        "value_mean": mean_value / max(steps, 1),
    }


def fit_policy_prior(
    loss: PolicyPriorLoss,
    data: TensorDictBase | ReplayBuffer,
    *,
    optimizer: torch.optim.Optimizer,
    steps: int,
    batch_size: int = FIT_BATCH_SIZE,
    weights: Tensor | None = None,
    update_normalizers: bool = True,
    generator: torch.Generator | None = None,
) -> dict:
    """``steps`` gradient steps of a ``PolicyPriorLoss`` on minibatches of ``data``.

    Minibatches are drawn with replacement, in proportion to ``weights`` (``[n]``, >= 0, one
    per transition; uniform without): what to clone is the caller's choice, a zero weight
    leaves a transition out. The policy's input normaliser is recomputed from the weighted-in
    transitions first.

    Returns:
        a dict with ``steps``, ``loss_policy`` and ``action_error`` (means over the steps).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_airl.modules import PolicyPrior
        >>> from torchrl_airl.objectives import PolicyPriorLoss
        >>> obs = torch.randn(200, 2)
        >>> data = TensorDict({"observation": obs, "action": obs[:, :1].tanh()}, [200])
        >>> loss = PolicyPriorLoss(PolicyPrior(2, -torch.ones(1), torch.ones(1), hidden_size=32))
        >>> opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
        >>> g = torch.Generator().manual_seed(0)
        >>> first = fit_policy_prior(loss, data, optimizer=opt, steps=5, generator=g)
        >>> last = fit_policy_prior(loss, data, optimizer=opt, steps=300, generator=g)
        >>> bool(last["action_error"] < first["action_error"])
        True
    """
    data = _transitions(data)
    n = data.shape[0]
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if weights is not None:
        weights = torch.as_tensor(weights, dtype=torch.float32).reshape(-1)
        if weights.shape[0] != n:
            raise ValueError(
                f"weights must hold one value per transition ({n}), got {weights.shape[0]}"
            )
        if not (torch.isfinite(weights).all() and (weights >= 0).all() and weights.sum() > 0):
            raise ValueError("weights must be finite, >= 0 and not all zero")
    keys = loss.tensor_keys
    if update_normalizers:
        obs = data.get(keys.observation)
        loss.policy.input_normalizer.reset()
        loss.policy.update_normalizers(obs if weights is None else obs[weights.to(obs.device) > 0])
    device = data.device if data.device is not None else loss.policy.log_std.device
    total = error = 0.0
    size = min(batch_size, n)
    for _ in range(steps):
        if weights is None:
            rows = torch.randint(n, (size,), generator=generator)
        else:
            rows = torch.multinomial(weights, size, True, generator=generator)
        out = loss(data[rows.to(device)])
        optimizer.zero_grad(set_to_none=True)
        out["loss_policy"].backward()
        optimizer.step()
        total += out["loss_policy"].item()
        error += out["action_error"].item()
    return {
        "steps": steps,
        "loss_policy": total / max(steps, 1),
        "action_error": error / max(steps, 1),
    }
