"""Factories of the Tactile-AIRL recipe: world model, its loss, the FEEF planner, buffer."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_airl.feef import FEEF
from torchrl_airl.objectives import TerminalValueLoss, WorldModelLoss
from torchrl_airl.planners import FEEFPlanner
from torchrl_airl.symmetry import Reflection
from torchrl_airl.value import TerminalValue
from torchrl_airl.world_model import (
    REWARD_INPUTS,
    EnsembleModelEnv,
    ProbabilisticEnsemble,
    RewardModel,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from common import (  # noqa: E402,F401  (the env the SAC recipe uses too)
    load_checkpoint,
    make_collector,
    make_env,
    observation_reflection,
    relative_position_features,
)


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
        input_dims=wm.get("input_dims"),
        derived=(
            relative_position_features(env, cfg.env.get("relative_position"))
            if wm.get("derive_relative_position", False)
            else None
        ),
    )
    reward_kwargs = {
        "hidden_size": wm.reward_hidden_size,
        "num_hidden_layers": wm.reward_hidden_layers,
        "activation": wm.activation,
    }
    reward_model = RewardModel(
        obs_dim,
        act_dim,
        input_dims=wm.get("reward_input_dims"),
        inputs=wm.get("reward_inputs") or REWARD_INPUTS,  # runs older than the key
        **reward_kwargs,
    )
    return ensemble, reward_model


def make_loss_module(
    cfg: DictConfig, ensemble, reward_model, generator: torch.Generator
) -> WorldModelLoss:
    return WorldModelLoss(
        ensemble,
        reward_model,
        nll_beta=cfg.world_model.nll_beta,
        rollout_steps=cfg.world_model.get("rollout_steps", 1),  # runs older than the key: 1
        generator=generator,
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
    every = wm.get("refit_every", 0)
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
    o = cfg.world_model.get("oversample_moved")
    if not o or not o.fraction:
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
    r = cfg.world_model.get("reflect")
    if not r or not r.probability:  # runs older than the key: off
        return None
    raw = observation_reflection(cfg.env, env, r.probability)
    if raw is None:
        return None
    norm = env.transform[-1]
    return raw.normalized(norm.loc.detach().cpu(), norm.scale.detach().cpu())


def make_value_loss(cfg: DictConfig, env) -> TerminalValueLoss | None:
    """The terminal value's loss (its ``.value`` is the planner's), ``None`` when disabled."""
    v = cfg.get("value")
    if v is None or not v.enabled:  # runs older than the key: no terminal value
        return None
    value = TerminalValue(
        env.observation_spec["observation"].shape[-1],
        input_dims=v.get("input_dims"),
        discount=v.discount,
        hidden_size=v.hidden_size,
        num_hidden_layers=v.num_hidden_layers,
        activation=cfg.world_model.activation,
    )
    return TerminalValueLoss(value, expectile=v.expectile)


def make_planner(
    cfg: DictConfig, env, ensemble, reward_model, seed: int, terminal_value=None
) -> FEEFPlanner:
    p = cfg.planner
    model_env = EnsembleModelEnv(
        ensemble,
        reward_model,
        action_spec=env.action_spec_unbatched,
        feef=FEEF(
            reward_scale=p.reward_scale,
            expl_scale=p.expl_scale,
            estimator=p.estimator,
            info_gain_dims=p.get("info_gain_dims"),
        ),
        terminal_value=terminal_value,
    )
    return FEEFPlanner(
        model_env,
        planning_horizon=p.horizon,
        optim_steps=p.iterations,
        num_candidates=p.candidates,
        top_k=p.top_k,
        momentum=p.momentum,
        min_std=p.min_std,
        noise_beta=p.get("noise_beta", 0.0),  # runs older than the key: i.i.d. CEM noise
        seed=seed,
        precision=p.get("precision", "auto"),
    )


def make_replay_buffer(cfg: DictConfig) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.replay_buffer.size))


def load_run(run_dir: Path) -> tuple[DictConfig, dict, TensorDictReplayBuffer]:
    """A run folder's config, last checkpoint and replay buffer, for the diagnosis scripts.

    The config is the recipe's defaults under the run's own, so runs older than a key load.
    """
    defaults = OmegaConf.load(Path(__file__).resolve().parent / "config.yaml")
    cfg = OmegaConf.merge(defaults, OmegaConf.load(run_dir / "config.yaml"))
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
