"""FEEFPlanner: CEM over the negative FEEF of an ensemble world model, as a TorchRL policy.

The paper (METHOD, "Learning Policy"): a Gaussian over action sequences is refined by CEM with
``-F_pi`` (extrinsic value plus information gain, summed over the horizon) as the score, and the
first action of the plan is executed. Here the plan is warm-started from the previous decision's
search mean shifted by one step, and reset on env reset.

Axis order: the env batch ``[*B]`` is flattened to ``B``; CEM works on ``actions [B, N, H, A]``;
the world model sees ``P = B * N`` trajectories as ``[E, P, H, D]`` (env batch outer, candidates
inner).
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from torch import Tensor
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_airl.cem import CEM_MOMENTUM, CEMOptimizer
from torchrl_airl.imagination import (
    PRECISION_DTYPES,
    PRECISIONS,
    PlanningModel,
    resolve_precision,
)
from torchrl_airl.world_model import EnsembleModelEnv, _check_finite

__all__ = ["FEEFPlanner"]

# Initial search std of a quarter of the action range: mbrl-lib's CEM starts with variance
# (high - low)^2 / 16.
INIT_STD_FRACTION_OF_RANGE = 0.25


class FEEFPlanner(MPCPlannerBase):
    """CEM planner maximising ``-F_pi = reward_scale * extrinsic + expl_scale * IG``.

    A TorchRL policy: ``planner(td)`` reads ``observation`` ``[*B, D]`` and writes ``action``
    ``[*B, A]`` within the action spec's bounds, plus the chosen plan's horizon-summed
    ``feef_value``, ``feef_extrinsic`` and ``feef_info_gain`` (``[*B, 1]``, unweighted terms) for
    logging. The search mean is warm-started from the previous decision shifted by one step; it
    restarts from the centre of the bounds for env rows whose ``is_init`` flag is set (TorchRL's
    :class:`~torchrl.envs.InitTracker`), when the batch shape changes, or after :meth:`reset`.

    Args:
        env: the :class:`~torchrl_airl.world_model.EnsembleModelEnv` binding model, reward and FEEF.
        planning_horizon: ``H``.
        optim_steps: CEM iterations.
        num_candidates: ``N``.
        top_k: elites.
        momentum: weight of the previous search distribution in each CEM update.
        min_std: floor of the search std, as a fraction of the action range.
        init_std: initial std as a fraction of the action range.
        return_mean_elites: execute the final elite mean instead of the best sequence seen.
        noise_beta: colour of the CEM sampling noise along the horizon (0: i.i.d. steps; 2:
            red noise, whose candidates hold a direction, as in iCEM).
        seed: seeds the planner's own ``torch.Generator`` (sampling and model noise); ``None``
            uses torch's global generator.
        precision: matmul precision of the candidates' evaluation, one of ``PRECISIONS``:
            ``"bf16"`` evaluates them on a bfloat16 copy of the ensemble and reward-model
            weights (:class:`~torchrl_airl.imagination.PlanningModel`; recursion, normalisation,
            log-variance bounds and information gain stay fp32), ``"fp32"`` on an fp32 copy
            (the values of :meth:`EnsembleModelEnv.imagine` up to summation order), ``"auto"``
            (default) picks ``"bf16"`` where bf16 matmul is fast (AMX on CPU, bf16 CUDA
            devices). The copy follows the model's weights automatically (version counters);
            :meth:`sync_model` forces a refresh.
        observation_key, action_key, is_init_key: tensordict keys.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_airl.feef import FEEF
        >>> from torchrl_airl.world_model import EnsembleModelEnv, ProbabilisticEnsemble
        >>> model = ProbabilisticEnsemble(2, 2, ensemble_size=3, hidden_size=16)
        >>> reward_fn = lambda obs, action, next_obs: -(next_obs**2).sum(-1)  # known reward
        >>> env = EnsembleModelEnv(model, reward_fn, action_spec=Bounded(-1.0, 1.0, shape=(2,)),
        ...                        feef=FEEF(reward_scale=1.0, expl_scale=0.1))
        >>> planner = FEEFPlanner(env, planning_horizon=4, optim_steps=2, num_candidates=16,
        ...                       top_k=4, seed=0)
        >>> out = planner(TensorDict({"observation": torch.ones(3, 2)}, batch_size=[3]))
        >>> out["action"].shape, out["feef_info_gain"].shape
        (torch.Size([3, 2]), torch.Size([3, 1]))
        >>> bool((out["action"].abs() <= 1).all())
        True
    """

    def __init__(
        self,
        env: EnsembleModelEnv,
        planning_horizon: int = 15,
        optim_steps: int = 5,
        num_candidates: int = 400,
        top_k: int = 40,
        *,
        momentum: float = CEM_MOMENTUM,
        min_std: float = 0.05,
        init_std: float = INIT_STD_FRACTION_OF_RANGE,
        return_mean_elites: bool = False,
        noise_beta: float = 0.0,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        precision: str = "auto",
    ) -> None:
        if not isinstance(env, EnsembleModelEnv):
            raise ValueError(f"env must be an EnsembleModelEnv, got {type(env).__name__}")
        if planning_horizon < 1:
            raise ValueError("planning_horizon must be >= 1")
        super().__init__(env=env, action_key=action_key)
        # The real env the collector steps has no per-member state: only the observation is read.
        self.in_keys = [observation_key]
        self.out_keys = [action_key, "feef_value", "feef_extrinsic", "feef_info_gain"]
        self.observation_key, self.is_init_key = observation_key, is_init_key
        self.planning_horizon = planning_horizon
        spec = env.action_spec
        self.register_buffer("_low", spec.space.low.clone().reshape(-1))
        self.register_buffer("_high", spec.space.high.clone().reshape(-1))
        if not (torch.isfinite(self._low).all() and torch.isfinite(self._high).all()):
            raise ValueError("FEEFPlanner needs finite action bounds")
        self.init_std = init_std
        self.cem = CEMOptimizer(
            optim_steps,
            num_candidates,
            top_k,
            momentum=momentum,
            min_std=min_std * (self._high - self._low),
            return_mean_elites=return_mean_elites,
            noise_beta=noise_beta,
        )
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.generator = torch.Generator(env.device).manual_seed(seed)
        self._mean: Tensor | None = None  # warm start, [B, H, A]
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision {precision!r}; expected one of {PRECISIONS}")
        self.precision = resolve_precision(precision, env.device)
        # fp32 too scores on a packed copy: folded biases, padded operands and reused buffers
        # measured 14 % faster than the env's own imagine (docs/planner_speed.md, session 11).
        self.planning_model = PlanningModel(env, PRECISION_DTYPES[self.precision])
        self._imagine = self.planning_model.imagine

    def sync_model(self) -> None:
        """Refresh the planning copy of the weights now (automatic after in-place updates)."""
        self.planning_model.sync()

    def reset(self) -> None:
        """Forget the warm start (call on env reset when no ``is_init`` flag is available)."""
        self._mean = None

    def _initial_mean(self, batch: int) -> Tensor:
        centre = 0.5 * (self._low + self._high)
        return centre.expand(batch, self.planning_horizon, -1).clone()

    def _warm_start(self, tensordict: TensorDictBase, batch_shape: torch.Size) -> Tensor:
        batch = batch_shape.numel()
        if self._mean is None or self._mean_batch_shape != batch_shape:
            return self._initial_mean(batch)
        mean = self._mean
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is not None:
            rows = is_init.reshape(batch, -1).any(-1)
            if rows.any():
                mean = torch.where(rows[:, None, None], self._initial_mean(batch), mean)
        return mean

    def planning(self, tensordict: TensorDictBase) -> Tensor:
        obs = tensordict.get(self.observation_key, None)
        if obs is None:
            raise ValueError(f"FEEFPlanner needs {self.observation_key!r} in the tensordict")
        dim = self.env.ensemble.obs_dim
        if obs.dim() == 0 or obs.shape[-1] != dim:
            raise ValueError(f"{self.observation_key!r} must be [*B, {dim}], got {obs.shape}")
        _check_finite(repr(self.observation_key), obs)
        batch_shape = obs.shape[:-1]
        if batch_shape.numel() == 0:
            raise ValueError(f"{self.observation_key!r} has an empty batch: {tuple(obs.shape)}")
        obs = obs.reshape(-1, dim)
        batch = obs.shape[0]
        n = self.cem.num_candidates
        horizon = self.planning_horizon
        # Start states repeated per candidate: row b * N + n, the [E, P, H, D] trajectory order.
        obs_rep = obs.repeat_interleave(n, 0)
        cache: list[tuple[Tensor, Tensor]] = []

        def objective(actions: Tensor) -> Tensor:  # [B, N, H, A] -> [B, N]
            value, extrinsic, info_gain = self._imagine(
                obs_rep, actions.reshape(batch * n, horizon, -1), generator=self.generator
            )
            cache.append((extrinsic.view(batch, n), info_gain.view(batch, n)))
            return value.view(batch, n)

        mean = self._warm_start(tensordict, batch_shape)
        std = (self.init_std * (self._high - self._low)).expand_as(mean).clone()
        with torch.no_grad():
            result = self.cem.optimize(
                objective, mean, std, self._low, self._high, generator=self.generator
            )
            if (result.iteration >= 0).all():
                rows = torch.arange(batch, device=obs.device)
                stacked = [torch.stack(c) for c in zip(*cache, strict=True)]  # 2 x [iters, B, N]
                extrinsic, info_gain = (s[result.iteration, rows, result.index] for s in stacked)
                value = result.value
            else:  # the elite mean was never scored: score it once
                value, extrinsic, info_gain = self._imagine(obs, result.actions, self.generator)
                if not torch.isfinite(value).all():
                    raise ValueError(
                        "every imagined rollout diverged (non-finite states) from "
                        f"{self.observation_key!r}: the world model is broken there"
                    )
        shifted = torch.cat([result.mean[:, 1:], self._initial_mean(batch)[:, :1]], 1)
        self._mean, self._mean_batch_shape = shifted, batch_shape
        self._last_terms = {
            "feef_value": value.reshape(*batch_shape, 1),
            "feef_extrinsic": extrinsic.reshape(*batch_shape, 1),
            "feef_info_gain": info_gain.reshape(*batch_shape, 1),
        }
        return result.actions[:, 0].reshape(*batch_shape, -1)

    def forward(
        self,
        tensordict: TensorDictBase,
        tensordict_out: TensorDictBase | None = None,
        **kwargs,
    ) -> TensorDictBase:
        if "params" in kwargs or "vmap" in kwargs:
            raise ValueError("FEEFPlanner does not support functional calls")
        action = self.action_spec.project(self.planning(tensordict))
        terms = self._last_terms
        values = (action, *(terms[key] for key in self.out_keys[1:]))
        return self._write_to_tensordict(tensordict, values, tensordict_out)
