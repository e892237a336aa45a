"""The world model's TorchRL LossModule.

Per member ``e`` the dynamics loss is the Gaussian negative log-likelihood of the normalised state
change ``y = (o_t+1 - o_t - m) / s`` (PETS, Chua et al. 2018):

    L_e = mean_batch,d [ 0.5 * (y - mu_e)^2 * exp(-logvar_e) + 0.5 * logvar_e ]

summed over members, plus ``0.01 * (sum max_logvar - sum min_logvar)`` that keeps the learnable
log-variance bounds tight (mbrl-lib's coefficient), plus a reward MSE in normalised units, plus
(with a termination model) the binary cross-entropy of ``p(terminated)``. The fit loop is
:func:`torchrl_airl.trainers.fit_world_model`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import Tensor
from torchrl.objectives import LossModule

from torchrl_airl.checks import check_dtype, check_finite
from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel, TerminationModel

__all__ = ["DIAGNOSTIC_SAMPLES", "LOGVAR_BOUND_COEF", "WorldModelLoss", "read_checked"]

# mbrl-lib (GaussianMLP._nll_loss): weight of the log-variance-bound regulariser.
LOGVAR_BOUND_COEF = 0.01
# Transitions on which the detached disagreement diagnostic is computed (cheap, indicative).
DIAGNOSTIC_SAMPLES = 64


def read_checked(
    owner: str, tensordict: TensorDictBase, names: dict[str, NestedKey]
) -> dict[str, Tensor]:
    """``{name: tensordict[key]}``; a missing key, a NaN or an inf raises, naming loss and key."""
    out = {}
    for name, key in names.items():
        value = tensordict.get(key, None)
        if value is None:
            raise ValueError(f"{owner}: key {key!r} ({name}) missing from the input")
        check_finite(f"{owner}: {name} ({key!r})", value)
        out[name] = value
    return out


class WorldModelLoss(LossModule):
    """Gaussian NLL per ensemble member plus reward MSE (and, with a ``termination_model``,
    the binary cross-entropy of where episodes end), read straight from transitions.

    Reads a ``[B]`` (or any-shaped, it is flattened) tensordict of transitions as a TorchRL
    replay buffer samples it. With ``bootstrap=True`` each member trains on its own resample
    (with replacement) of the batch, so the members stay diverse where data is scarce.

    Args:
        ensemble: the :class:`~torchrl_airl.modules.ProbabilisticEnsemble`.
        reward_model: optional :class:`~torchrl_airl.modules.RewardModel`; without it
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
            tool passing through the ball within 4 decisions.
            :func:`~torchrl_airl.trainers.fit_world_model` samples the windows.
        generator: random source of the bootstrap indices.
        termination_model: optional :class:`~torchrl_airl.modules.TerminationModel`, fitted
            on the ``terminated`` flags (``loss_termination``, a binary cross-entropy).

    Returns (``forward``), a TensorDict with ``loss_dynamics``, ``loss_logvar_bounds``,
    ``loss_reward`` (and ``loss_termination``) and the detached diagnostics ``mse_dynamics``
    (normalised units), ``disagreement`` (variance of member means) and ``logvar_mean``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel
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
            terminated (NestedKey): the transition ended the episode (read with a termination
                model). Defaults to ``("next", "terminated")``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")
        terminated: NestedKey = ("next", "terminated")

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
        termination_model: TerminationModel | None = None,
    ) -> None:
        super().__init__()
        if termination_model is not None and not isinstance(termination_model, TerminationModel):
            raise ValueError(
                f"termination_model must be a TerminationModel, got {type(termination_model)}"
            )
        if isinstance(reward_model, TerminationModel):
            raise ValueError("reward_model is a TerminationModel: pass it as termination_model=")
        if not 0.0 <= nll_beta <= 1.0:
            raise ValueError(f"nll_beta must be in [0, 1], got {nll_beta}")
        if int(rollout_steps) != rollout_steps or rollout_steps < 1:
            raise ValueError(f"rollout_steps must be a positive integer, got {rollout_steps}")
        self.rollout_steps = int(rollout_steps)
        self.nll_beta = float(nll_beta)
        self.ensemble = ensemble
        self.reward_model = reward_model
        self.termination_model = termination_model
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
        if self.termination_model is not None:
            keys.append(self.tensor_keys.terminated)
        return keys

    @property
    def out_keys(self) -> list[str]:
        keys = ["loss_dynamics", "loss_logvar_bounds", "mse_dynamics", "disagreement"]
        keys.append("logvar_mean")
        if self.reward_model is not None:
            keys.append("loss_reward")
        if self.termination_model is not None:
            keys.append("loss_termination")
        return keys

    def read_transitions(self, tensordict: TensorDictBase) -> dict[str, Tensor]:
        """The loss's inputs, flattened to ``[n, *]`` and checked: each problem named by key."""
        keys = self.tensor_keys
        out = {}
        names = {
            "observation": keys.observation,
            "action": keys.action,
            "next_observation": keys.next_observation,
        }
        if self.reward_model is not None:
            names["reward"] = keys.reward
        if self.termination_model is not None:
            names["terminated"] = keys.terminated
        for name, value in read_checked("WorldModelLoss", tensordict, names).items():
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
            check_dtype(f"WorldModelLoss: {name} ({names[name]!r})", out[name], dtype)
        if out["observation"].shape[0] == 0:
            raise ValueError("WorldModelLoss: the batch holds no transitions")
        if "reward" in out and out["reward"].numel() != out["observation"].shape[0]:
            raise ValueError(
                f"WorldModelLoss: reward ({names['reward']!r}) must hold one value per "
                f"transition, got shape {tuple(tensordict.get(names['reward']).shape)} for "
                f"{out['observation'].shape[0]} transitions"
            )
        if "terminated" in out and out["terminated"].numel() != out["observation"].shape[0]:
            raise ValueError(
                f"WorldModelLoss: terminated ({names['terminated']!r}) must hold one flag per "
                f"transition, got shape {tuple(tensordict.get(names['terminated']).shape)} for "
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
        windows = self._windows(tensordict)
        return self._dynamics_nll(self.read_transitions(tensordict), windows, bootstrap)

    def _windows(self, tensordict: TensorDictBase) -> int | None:
        """The number of ``rollout_steps`` windows in ``tensordict`` (None: a flat batch)."""
        steps = self.rollout_steps
        if steps > 1 and tensordict.batch_dims == 2 and tensordict.shape[-1] == steps:
            return tensordict.shape[0]
        if steps > 1 and tensordict.batch_dims >= 2:
            raise ValueError(
                f"WorldModelLoss(rollout_steps={steps}) reads [B, {steps}] windows of consecutive "
                f"transitions (or a flat [B] batch, one-step), got batch shape "
                f"{tuple(tensordict.shape)}"
            )
        return None

    def _dynamics_nll(
        self, data: dict[str, Tensor], windows: int | None, bootstrap: bool | None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        if windows is not None:
            return self._rollout_nll(windows, data, bootstrap)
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
        self, windows: int, data: dict[str, Tensor], bootstrap: bool | None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        steps = self.rollout_steps  # data: flattened [B * K, *], window-major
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
        rollout = self.ensemble.imagine(state, action, sample=False)  # the means, with grad
        norm = self.ensemble.target_normalizer
        nlls, targets = [], []
        for j in range(steps):
            # The real o_j+1 as a change from the *predicted* o_j: the member learns to correct
            # its own drift, not only the step from a real state.
            target = norm.normalize(next_obs[:, :, j] - rollout.states[:, :, j])
            mean, log_var = rollout.delta_mean[:, :, j], rollout.log_var[:, :, j]
            nlls.append(self._weighted_nll(target, mean, log_var).mean((1, 2)))
            targets.append(target)
        with torch.no_grad():
            few = slice(0, DIAGNOSTIC_SAMPLES)
            # The members compared on the first member's windows (the same inputs for all).
            shared_mean = self.ensemble(state[0, few], action[0, few, 0])[0]
        # [K, E, B, D]: the rollout's time-major blocks, as the per-step loop read them.
        meta = self._diagnostics(
            torch.stack(targets),
            rollout.delta_mean.permute(2, 0, 1, 3),
            rollout.log_var.permute(2, 0, 1, 3),
            shared_mean,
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
        return self._reward_loss(self.read_transitions(tensordict))

    def _reward_loss(self, data: dict[str, Tensor]) -> Tensor:
        pred = self.reward_model.normalized(
            data["observation"], data["action"], data["next_observation"]
        )
        target = self.reward_model.target_normalizer.normalize(data["reward"].reshape(-1, 1))
        return self.reward_coef * ((pred - target[:, 0]) ** 2).mean()

    def termination_loss(self, tensordict: TensorDictBase) -> Tensor:
        """Binary cross-entropy of the termination model against the ``terminated`` flags."""
        if self.termination_model is None:
            raise ValueError("WorldModelLoss has no termination model")
        return self._termination_loss(self.read_transitions(tensordict))

    def _termination_loss(self, data: dict[str, Tensor]) -> Tensor:
        logits = self.termination_model.logits(
            data["observation"], data["action"], data["next_observation"]
        )
        target = data["terminated"].reshape(-1).to(logits.dtype)
        return F.binary_cross_entropy_with_logits(logits, target)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # The batch is read and checked once; each term takes its tensors from that read.
        windows = self._windows(tensordict)
        data = self.read_transitions(tensordict)
        nll, meta = self._dynamics_nll(data, windows, None)
        out = {
            "loss_dynamics": nll.sum(),
            "loss_logvar_bounds": self.logvar_bound_loss(),
            **meta,
        }
        if self.reward_model is not None:
            out["loss_reward"] = self._reward_loss(data)
        if self.termination_model is not None:
            out["loss_termination"] = self._termination_loss(data)
        return TensorDict(out, batch_size=[])
