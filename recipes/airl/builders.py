"""Builders of the Tactile-AIRL recipe: world model, its loss, the FEEF planner, buffer."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate

from recipes.common.envs import (
    episode_frames,
    goal_frame,
    observation_reflection,
    relative_position_features,
)
from recipes.common.evaluation import first_episode
from recipes.common.run import config_changes, load_checkpoint, run_commits
from torchrl_airl.feef import FEEF
from torchrl_airl.modules import (
    PolicyPrior,
    ProbabilisticEnsemble,
    RewardModel,
    TerminalValue,
    TerminationModel,
    WorldModel,
)
from torchrl_airl.objectives import PolicyPriorLoss, TerminalValueLoss, WorldModelLoss
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.symmetry import Reflection


def make_world_model(cfg: DictConfig, env) -> tuple[ProbabilisticEnsemble, RewardModel]:
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    wm = cfg.world_model
    ensemble = ProbabilisticEnsemble(
        obs_dim,
        act_dim,
        ensemble_size=wm.ensemble_size,
        hidden_size=wm.hidden_size,
        num_hidden_layers=wm.num_hidden_layers,
        activation=wm.activation,
        input_dims=wm.input_dims,
        derived=relative_position_features(env) if wm.derive_relative_position else None,
    )
    reward_kwargs = {
        "hidden_size": wm.reward_hidden_size,
        "num_hidden_layers": wm.reward_hidden_layers,
        "activation": wm.activation,
    }
    reward_model = RewardModel(
        obs_dim,
        act_dim,
        input_dims=wm.reward_input_dims,
        inputs=wm.reward_inputs,
        **reward_kwargs,
    )
    return ensemble, reward_model


def make_loss_module(
    cfg: DictConfig, ensemble, reward_model, generator: torch.Generator
) -> WorldModelLoss:
    """The world model's loss; with ``world_model.termination`` it holds a termination model
    (``loss.termination_model``, the reward model's inputs and size), made after the ensemble
    and the reward model so that their initial weights are what they are without it (what is
    drawn from torch's generator after it, the terminal value's and the prior's, is not)."""
    wm = cfg.world_model
    termination = None
    if wm.termination:
        termination = TerminationModel(
            reward_model.obs_dim,
            reward_model.action_dim,
            input_dims=reward_model.input_dims,
            inputs=reward_model.inputs,
            hidden_size=wm.reward_hidden_size,
            num_hidden_layers=wm.reward_hidden_layers,
            activation=wm.activation,
        )
    return WorldModelLoss(
        ensemble,
        reward_model,
        nll_beta=wm.nll_beta,
        rollout_steps=wm.rollout_steps,
        generator=generator,
        termination_model=termination,
    )


def fit_settings(cfg: DictConfig) -> dict:
    """``fit_world_model`` keywords from ``world_model.*``: the train loop's and diagnose.py's."""
    wm = cfg.world_model
    return {
        "batch_size": wm.batch_size,
        "max_epochs": wm.max_epochs,
        "max_steps": wm.max_steps,
        "holdout_fraction": wm.holdout_fraction,
        "patience": wm.patience,
        "restore_best": wm.restore_best,
    }


def episode_fit_settings(cfg: DictConfig, fits: int) -> dict:
    """``fit_world_model`` keywords for the ``fits``-th between-episode fit (0 is the first).

    ``world_model.refit_every`` > 0 re-initialises the models every that many fits and trains
    them ``refit_steps`` steps from scratch; the fits between continue from the last weights for
    ``max_steps``. ``reset_each_episode`` re-initialises at every fit, as the authors did.
    """
    wm = cfg.world_model
    settings = fit_settings(cfg)
    every = wm.refit_every
    refit = wm.reset_each_episode or (every > 0 and fits % every == 0 and fits > 0)
    if refit and every > 0:
        settings["max_steps"] = wm.refit_steps
    settings["reinit"] = bool(refit)
    return settings


def moved_sample_weights(cfg: DictConfig, data, obs_scale: torch.Tensor) -> torch.Tensor | None:
    """``fit_world_model``'s ``sample_weights``: transitions that moved the object oversampled.

    With ``world_model.oversample_moved.fraction`` > 0, the transitions in which the object
    (observation ``dims``, unnormalised with the env's ``obs_scale``) moved more than
    ``threshold`` make up that fraction of each minibatch, where they are rarer than that.
    ``None`` (uniform minibatches) when off, or when none or all of them moved.
    """
    o = cfg.world_model.oversample_moved
    if not o.fraction:
        return None
    data = data[:] if not isinstance(data, TensorDictBase) else data
    data = data.reshape(-1)
    dims = list(o.dims)
    delta = (data["next", "observation"] - data["observation"])[:, dims] * obs_scale[dims]
    moved = delta.norm(dim=-1) > o.threshold
    n, k = moved.numel(), int(moved.sum())
    if k == 0 or k >= o.fraction * n:
        return None
    return torch.where(moved, o.fraction / k, (1 - o.fraction) / (n - k))


def make_reflection(cfg: DictConfig, env) -> Reflection | None:
    """``fit_world_model``'s ``augment``: the task's mirror symmetry, ``None`` when off.

    On with ``world_model.reflect.probability`` > 0 where the task declares a symmetry (the
    push tasks), for observations normalised as ``env``'s are.
    """
    r = cfg.world_model.reflect
    if not r.probability:
        return None
    raw = observation_reflection(cfg.env, env, r.probability)
    if raw is None:
        return None
    norm = env.transform[-1]
    return raw.normalized(norm.loc.detach().cpu(), norm.scale.detach().cpu())


def make_value_loss(cfg: DictConfig, env) -> tuple[TerminalValueLoss, SoftUpdate] | None:
    """The terminal value's loss (its ``.value`` is the planner's) and the Polyak update of its
    target network (``value.tau`` per step), ``None`` when ``value.enabled`` is off.
    ``value.features``: ``dims``, ``V`` reads ``value.input_dims``; ``goal_frame``, the
    object's distance to the goal and the tool's place about it seen from the goal
    (:func:`recipes.common.envs.goal_frame`)."""
    v = cfg.value
    if not v.enabled:
        return None
    frame = v.features == "goal_frame"
    value = TerminalValue(
        env.observation_spec["observation"].shape[-1],
        input_dims=None if frame else v.input_dims,
        feature_map=goal_frame(env) if frame else None,
        discount=v.discount,
        bounded=v.bounded,
        hidden_size=v.hidden_size,
        num_hidden_layers=v.num_hidden_layers,
        activation=cfg.world_model.activation,
    )
    loss = TerminalValueLoss(value, expectile=v.expectile)
    return loss, SoftUpdate(loss, tau=v.tau)


def make_policy_prior(cfg: DictConfig, env) -> PolicyPriorLoss | None:
    """The policy prior's loss (its ``.policy`` is the planner's), ``None`` when
    ``prior.enabled`` is off."""
    p = cfg.prior
    if not p.enabled:
        return None
    spec = env.action_spec_unbatched
    policy = PolicyPrior(
        env.observation_spec["observation"].shape[-1],
        spec.space.low.reshape(-1),
        spec.space.high.reshape(-1),
        hidden_size=p.hidden_size,
        num_hidden_layers=p.num_hidden_layers,
        activation=cfg.world_model.activation,
    )
    return PolicyPriorLoss(policy)


def success_weights(data: TensorDictBase, frames_per_episode: int) -> torch.Tensor | None:
    """1 on the transitions of every successful episode in ``data``, 0 elsewhere; ``None`` when
    none succeeded. What the policy prior clones.

    ``data`` is the buffer in the recipe's order, one collector batch of ``frames_per_episode``
    transitions per logged episode; an episode that ended early is cut at its end
    (:func:`recipes.common.evaluation.first_episode`), as its logged success reads it.
    """
    n = data.shape[0]
    weights = torch.zeros(n)
    for start in range(0, n - frames_per_episode + 1, frames_per_episode):
        episode = first_episode(data[start : start + frames_per_episode])
        if bool(episode["next", "is_success"][-1].all()):
            weights[start : start + len(episode)] = 1.0
    return weights if weights.sum() > 0 else None


def make_planner(
    cfg: DictConfig,
    env,
    ensemble,
    reward_model,
    seed: int,
    terminal_value=None,
    policy_prior: PolicyPrior | None = None,
    termination=None,
) -> FEEFPlanner:
    """The FEEF planner of ``planner.*``, imagining with ``ensemble`` and ``reward_model`` (and
    where imagined episodes end, with a ``termination`` model)."""
    p = cfg.planner
    return FEEFPlanner(
        WorldModel(ensemble, reward_model, termination),
        FEEF(
            reward_scale=p.reward_scale,
            expl_scale=p.expl_scale,
            estimator=p.estimator,
            info_gain_dims=p.info_gain_dims,
            resolution=p.resolution,
            value_pessimism=cfg.value.pessimism,
            pessimism_over=cfg.value.pessimism_over,
            info_gain_after_end=p.info_gain_after_end,
        ),
        env.action_spec_unbatched,
        terminal_value=terminal_value,
        policy_prior=policy_prior,
        num_prior_samples=cfg.prior.num_samples,
        planning_horizon=p.planning_horizon,
        optim_steps=p.optim_steps,
        num_candidates=p.num_candidates,
        top_k=p.top_k,
        momentum=p.momentum,
        min_std=p.min_std,
        noise_beta=p.noise_beta,
        sample=p.sample,
        seed=seed,
        precision=p.precision,
        time_limit=episode_frames(env, cfg.env.action_repeat) if p.time_limit else None,
    )


def make_replay_buffer(cfg: DictConfig) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.replay_buffer.size))


def load_run(run_dir: Path) -> tuple[DictConfig, dict, TensorDictReplayBuffer]:
    """A run folder's config, last checkpoint and replay buffer, for the diagnosis scripts.

    A run whose config lacks settings of today's recipe is refused, naming them: what it did
    in their place is the code of its commit's, not today's defaults.
    """
    cfg = OmegaConf.load(run_dir / "config.yaml")
    defaults = OmegaConf.load(Path(__file__).resolve().parent / "config.yaml")
    defaults.pop("hydra")
    _, missing = config_changes(cfg, OmegaConf.merge(defaults, cfg))
    if missing:
        raise ValueError(
            f"{run_dir}/config.yaml lacks settings of today's recipe ({', '.join(missing)}): it "
            f"ran the code of {run_commits(run_dir)}; diagnose it there"
        )
    buffer = make_replay_buffer(cfg)
    state = load_checkpoint(run_dir, buffer)
    if state is None:
        raise FileNotFoundError(f"{run_dir} holds no checkpoint.pt")
    return cfg, state, buffer


class BackgroundFit:
    """Fits the live models in a thread while the planner acts with a copy of the last fit.

    ``start(data)`` runs ``fit(data)`` on the live modules (the loss's); ``join()`` waits for it
    and copies each live module's state into its planning copy; ``wait()`` joins and returns the
    fit's info (``None`` when nothing was pending). Planning and fitting then overlap, each on
    its own core, and the planner is one fit behind: episode ``k`` acts with the model fitted on
    the episodes before ``k - 1``. Values do not depend on timing: the fit reads a snapshot of
    the data and its own generator, and the planner's weights change only in ``join``, on the
    main thread. (A ``reinit`` fit draws its initial weights from torch's global generator.)
    """

    def __init__(
        self,
        fit: Callable[..., dict],
        pairs: list[tuple[torch.nn.Module, torch.nn.Module]],
    ) -> None:
        self.fit = fit
        self.pairs = pairs  # (live module, planning copy)
        self._thread: threading.Thread | None = None
        self._info: dict | None = None
        self._error: BaseException | None = None

    def _run(self, data: TensorDictBase, *args) -> None:
        try:
            self._info = self.fit(data, *args)
        except BaseException as error:  # re-raised in the main thread by join()
            self._error = error

    def start(self, data: TensorDictBase, *args) -> None:
        """Run ``fit(data, *args)`` in a thread."""
        if self._thread is not None:
            raise RuntimeError("a fit is already running: join() it first")
        self._thread = threading.Thread(target=self._run, args=(data, *args), daemon=True)
        self._thread.start()

    def join(self) -> None:
        if self._thread is None:
            return
        self._thread.join()
        self._thread = None
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError("the background world-model fit failed") from error
        self.copy_weights()

    def copy_weights(self) -> None:
        with torch.no_grad():
            for live, copy in self.pairs:
                if copy is not live:
                    copy.load_state_dict(live.state_dict())

    @property
    def pending_info(self) -> dict | None:
        """The finished fit's info that :meth:`wait` has not returned yet (checkpointed)."""
        return self._info

    @pending_info.setter
    def pending_info(self, info: dict | None) -> None:
        self._info = info

    def wait(self) -> dict | None:
        """Join, and return the last finished fit's info not returned yet (``None`` if none)."""
        self.join()
        info, self._info = self._info, None
        return info
