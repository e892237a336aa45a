"""FEEFPlanner: CEM over the negative FEEF of an ensemble world model, as a TorchRL policy.

The paper (METHOD, "Learning Policy"): a Gaussian over action sequences is refined by CEM with
``-F_pi`` (extrinsic value plus information gain, summed over the horizon) as the score, and the
first action of the plan is executed. Here the plan is warm-started from the previous decision's
search mean shifted by one step, and reset on env reset.

The planner binds the three parts: the :class:`~torchrl_airl.modules.WorldModel` imagines (on its
packed copy, :class:`~torchrl_airl.modules.PackedWorldModel`), the :class:`~torchrl_airl.feef.FEEF`
scores the rollout, and the :class:`~torchrl_airl.planners.CEMOptimizer` sees only
``objective(actions) -> values``.

Axis order: the env batch ``[*B]`` is flattened to ``B``; CEM works on ``actions [B, N, H, A]``;
the world model sees ``P = B * N`` trajectories as ``[E, P, H, D]`` (env batch outer, candidates
inner).
"""

from __future__ import annotations

import warnings

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torchrl.data import Bounded, Composite, Unbounded

from torchrl_airl.checks import check_action_spec, check_finite
from torchrl_airl.feef import FEEF, FEEFTerms
from torchrl_airl.modules import (
    PRECISION_DTYPES,
    PRECISIONS,
    PackedWorldModel,
    PolicyPrior,
    Rollout,
    WorldModel,
    resolve_precision,
)
from torchrl_airl.planners.cem import CEM_MOMENTUM, CEMOptimizer

__all__ = ["FEEF_KEYS", "FEEFPlanner", "end_at_time_limit"]

# Initial search std of a quarter of the action range: mbrl-lib's CEM starts with variance
# (high - low)^2 / 16.
INIT_STD_FRACTION_OF_RANGE = 0.25
# The chosen plan's terms, written beside the action for logging, and the fraction of the
# decision's candidates that the model diverged on (scored NaN, never chosen).
FEEF_KEYS = ("feef_value", "feef_extrinsic", "feef_info_gain", "feef_diverged")


def end_at_time_limit(rollout: Rollout, decisions_left: Tensor) -> Rollout:
    """``rollout`` with its trajectories ended at their episode's last decision: for each
    ``p``, transition ``decisions_left[p] - 1`` ends it, none where the horizon ends first.
    The end ``l`` (1 there, else 0) is composed with a termination model's ``q``: a step ends
    the episode where either does, ``1 - (1 - q)(1 - l)``.

    Example:
        >>> import torch
        >>> from torchrl_airl.modules import Rollout
        >>> step = torch.zeros(1, 2, 3, 1)  # [E, P, H, D]
        >>> rollout = Rollout(torch.zeros(1, 2, 4, 1), step, step, step, step, step[..., 0])
        >>> end_at_time_limit(rollout, torch.tensor([2, 5])).termination[0]  # [P, H]
        tensor([[0., 1., 0.],
                [0., 0., 0.]])
        >>> ends = rollout._replace(termination=torch.full((1, 2, 3), 0.5))
        >>> end_at_time_limit(ends, torch.tensor([2, 5])).termination[0]
        tensor([[0.5000, 1.0000, 0.5000],
                [0.5000, 0.5000, 0.5000]])
    """
    reward = rollout.reward  # [E, P, H]
    steps = torch.arange(reward.shape[-1], device=reward.device)
    last = (steps == (decisions_left[:, None] - 1)).to(reward.dtype)  # [P, H]
    ends = last.expand_as(reward)
    if rollout.termination is not None:
        ends = 1.0 - (1.0 - rollout.termination) * (1.0 - ends)
    return rollout._replace(termination=ends)


class FEEFPlanner(TensorDictModuleBase):
    """CEM planner maximising ``-F_pi = reward_scale * extrinsic + expl_scale * IG``.

    A TorchRL policy: ``planner(td)`` reads ``observation`` ``[*B, D]`` (and ``is_init`` where
    present) and writes ``action`` ``[*B, A]`` within the action spec's bounds, plus the chosen
    plan's horizon-summed ``feef_value``, ``feef_extrinsic`` and ``feef_info_gain`` (``[*B, 1]``,
    unweighted terms) and ``feef_diverged``, the fraction of the decision's candidates scored as
    diverged, for logging; ``self.spec`` declares them. Where every candidate diverged (a model
    broken at that state) it warns and executes the sampling mean, unscored (``feef_*`` NaN,
    ``feef_diverged`` 1): the run goes on, and the next fit sees the state.

    Candidates are scored on the members' mean rollouts by default (``sample=False``, as the
    authors' configuration imagined): with sampled aleatoric noise the best of ``N`` noisy
    scores picks lucky noise, and the executed plan, and its logged value, are biased upward
    (the winner's curse; tests/test_planners.py measures it). The search mean is warm-started
    from the previous decision shifted by one step; it restarts from the centre of the bounds
    for env rows whose ``is_init`` flag is set (TorchRL's :class:`~torchrl.envs.InitTracker`),
    when the batch shape changes, or after :meth:`reset`.

    Args:
        world_model: the :class:`~torchrl_airl.modules.WorldModel` (ensemble and reward).
        feef: the :class:`~torchrl_airl.feef.FEEF` that scores its rollouts.
        action_spec: a bounded spec ``[A]``; a batched env's ``[*B, A]`` spec is taken as its
            ``[A]`` when every env has the same bounds.
        terminal_value: optional ``V(o) -> [...]`` (a
            :class:`~torchrl_airl.modules.TerminalValue`) added to the extrinsic value at each
            member's last imagined state (:meth:`FEEF.forward <torchrl_airl.feef.FEEF.forward>`).
        policy_prior: optional :class:`~torchrl_airl.modules.PolicyPrior`: at each decision
            ``num_prior_samples`` sequences are drawn from it closed-loop through the members'
            mean prediction from the current state, and join the candidates of every CEM
            iteration (:meth:`propose`).
        num_prior_samples: ``M``, the prior's sequences per decision (TD-MPC2: 24 of 512).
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
        sample: imagine with the members' aleatoric noise (PETS) instead of their means.
        seed: seeds the planner's own ``torch.Generator`` (sampling and model noise); ``None``
            uses torch's global generator.
        precision: matmul precision of the candidates' evaluation, one of ``PRECISIONS``:
            ``"bf16"`` imagines on a bfloat16 copy of the ensemble and reward-model weights
            (:class:`~torchrl_airl.modules.PackedWorldModel`; recursion, normalisation,
            log-variance bounds and information gain stay fp32), ``"fp32"`` on an fp32 copy
            (the values of :meth:`WorldModel.imagine <torchrl_airl.modules.WorldModel.imagine>`
            up to summation order), ``"auto"`` (default) picks ``"bf16"`` where bf16 matmul is
            fast (AMX on CPU, bf16 CUDA devices). The copy follows the model's weights
            automatically (version counters); :meth:`sync_model` forces a refresh.
        time_limit: decisions per episode, where the env truncates episodes at a fixed length
            (Gymnasium's ``TimeLimit``): each imagined step after the episode's last decision
            then counts as an imagined end does (``Rollout.termination``; with a termination
            model, either ends it), so that no reward, ``V(o_H)`` or information gain past
            the real episode's end enters the score. Reads the decisions taken so far from
            ``step_count_key`` (TorchRL's :class:`~torchrl.envs.StepCounter`). ``None``
            (default): the horizon ignores the episode's end.
        observation_key, action_key, is_init_key, step_count_key: tensordict keys.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_airl.feef import FEEF
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, WorldModel
        >>> def reward_fn(obs, action, next_obs):  # a known reward
        ...     return -(next_obs**2).sum(-1)
        >>> model = WorldModel(ProbabilisticEnsemble(2, 2, ensemble_size=3, hidden_size=16),
        ...                    reward_fn)
        >>> planner = FEEFPlanner(model, FEEF(expl_scale=0.1), Bounded(-1.0, 1.0, shape=(2,)),
        ...                       planning_horizon=4, optim_steps=2, num_candidates=16, top_k=4,
        ...                       seed=0)
        >>> out = planner(TensorDict({"observation": torch.ones(3, 2)}, batch_size=[3]))
        >>> out["action"].shape, out["feef_info_gain"].shape
        (torch.Size([3, 2]), torch.Size([3, 1]))
        >>> bool((out["action"].abs() <= 1).all())
        True
        >>> planner.in_keys, planner.out_keys[0]
        (['observation', 'is_init'], 'action')
    """

    def __init__(
        self,
        world_model: WorldModel,
        feef: FEEF,
        action_spec: Bounded,
        *,
        terminal_value=None,
        policy_prior: PolicyPrior | None = None,
        num_prior_samples: int = 24,
        planning_horizon: int = 15,
        optim_steps: int = 5,
        num_candidates: int = 400,
        top_k: int = 40,
        momentum: float = CEM_MOMENTUM,
        min_std: float = 0.05,
        init_std: float = INIT_STD_FRACTION_OF_RANGE,
        return_mean_elites: bool = False,
        noise_beta: float = 0.0,
        sample: bool = False,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        precision: str = "auto",
        time_limit: int | None = None,
        step_count_key: NestedKey = "step_count",
    ) -> None:
        if not isinstance(world_model, WorldModel):
            raise ValueError(f"world_model must be a WorldModel, got {type(world_model).__name__}")
        if not isinstance(feef, FEEF):
            raise ValueError(f"feef must be a FEEF, got {type(feef).__name__}")
        if planning_horizon < 1:
            raise ValueError("planning_horizon must be >= 1")
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision {precision!r}; expected one of {PRECISIONS}")
        if time_limit is not None and not (isinstance(time_limit, int) and time_limit >= 1):
            raise ValueError(f"time_limit must be None or an int >= 1, got {time_limit!r}")
        feef.check_features(world_model.obs_dim)
        if policy_prior is not None:
            if not isinstance(policy_prior, PolicyPrior):
                raise ValueError(
                    f"policy_prior must be a PolicyPrior, got {type(policy_prior).__name__}"
                )
            dims = (policy_prior.obs_dim, policy_prior.action_dim)
            if dims != (world_model.obs_dim, world_model.action_dim):
                raise ValueError(
                    f"policy_prior maps {dims[0]} observation features to {dims[1]} actions; "
                    f"the world model has {world_model.obs_dim} and {world_model.action_dim}"
                )
            if not 1 <= num_prior_samples < num_candidates - 1:
                raise ValueError(
                    f"num_prior_samples must be in [1, num_candidates - 1) = [1, "
                    f"{num_candidates - 1}), got {num_prior_samples}"
                )
        action_spec = check_action_spec(action_spec, world_model.action_dim)
        super().__init__()
        # is_init is read where present (TorchRL's InitTracker); the rest of the tensordict of
        # the real env the collector steps is not.
        self.in_keys = [observation_key, is_init_key]
        if time_limit is not None:
            self.in_keys.append(step_count_key)
        self.out_keys = [action_key, *FEEF_KEYS]
        self.observation_key, self.is_init_key = observation_key, is_init_key
        self.time_limit, self.step_count_key = time_limit, step_count_key
        self.world_model = world_model
        self.feef = feef
        self.terminal_value = terminal_value
        self.policy_prior = policy_prior
        self.num_prior_samples = num_prior_samples
        self.sample = sample
        self.planning_horizon = planning_horizon
        device = world_model.device
        self.action_spec = action_spec.to(device)
        self.spec = Composite(
            {
                action_key: self.action_spec,
                **{k: Unbounded((1,), device=device) for k in FEEF_KEYS},
            },
        )
        self.register_buffer("low", self.action_spec.space.low.clone().reshape(-1))
        self.register_buffer("high", self.action_spec.space.high.clone().reshape(-1))
        if not (torch.isfinite(self.low).all() and torch.isfinite(self.high).all()):
            raise ValueError("FEEFPlanner needs finite action bounds")
        self.init_std = init_std
        self.cem = CEMOptimizer(
            optim_steps,
            num_candidates,
            top_k,
            momentum=momentum,
            min_std=min_std,
            return_mean_elites=return_mean_elites,
            noise_beta=noise_beta,
        )
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.generator = torch.Generator(device).manual_seed(seed)
        self._mean: Tensor | None = None  # warm start, [B, H, A]
        self.plan: Tensor | None = None  # the last decision's chosen sequence, [*B, H, A]
        self._mean_batch_shape: torch.Size | None = None
        self.precision = resolve_precision(precision, device)
        # fp32 too imagines on a packed copy: folded biases, padded operands and reused buffers
        # are faster than the reference rollout (benchmarks/planner.py,
        # speedup_fp32_packing).
        self.backend = PackedWorldModel(world_model, PRECISION_DTYPES[self.precision])
        self._workspace: dict = {}  # the information gain's temporaries, kept between calls

    def sync_model(self) -> None:
        """Refresh the planning copy of the weights now (automatic after in-place updates)."""
        self.backend.sync()

    def reset(self) -> None:
        """Forget the warm start (call on env reset when no ``is_init`` flag is available)."""
        self._mean = None

    def score(
        self, obs: Tensor, actions: Tensor, decisions_left: Tensor | None = None
    ) -> FEEFTerms:
        """FEEF of action sequences ``actions [P, H, A]`` from ``obs [P, D]``: ``[P]`` terms.

        ``decisions_left [P]``: the episode's decisions from ``obs`` on, this one included
        (the planner's ``time_limit``); the imagined steps after the last of them end the
        episode."""
        rollout = self.backend.imagine(obs, actions, sample=self.sample, generator=self.generator)
        if decisions_left is not None:
            rollout = end_at_time_limit(rollout, decisions_left)
        return self.feef(
            rollout,
            terminal_value=self.terminal_value,
            generator=self.generator,
            workspace=self._workspace,
        )

    @torch.no_grad()
    def propose(self, obs: Tensor) -> Tensor:
        """The policy prior's sequences ``[B, M, H, A]`` from ``obs [B, D]``.

        Each step draws ``a ~ pi(. | o)`` and moves ``o`` to the members' mean prediction
        (derived features set from it), so a sequence follows what the prior would do in the
        model rather than repeating one action. A non-finite draw (a state the model diverged
        to) is replaced by the centre of the bounds.
        """
        prior, ensemble = self.policy_prior, self.world_model.ensemble
        batch, m = obs.shape[0], self.num_prior_samples
        state = obs.repeat_interleave(m, 0)  # [B * M, D]
        centre = 0.5 * (self.low + self.high)
        actions = []
        for _ in range(self.planning_horizon):
            action = prior.sample(state, generator=self.generator)
            action = torch.where(torch.isfinite(action), action, centre)
            actions.append(action)
            next_mean, _ = ensemble.predict_next(state, action)  # [E, B * M, D]
            state = ensemble.derive(next_mean.mean(0))
        return torch.stack(actions, 1).view(batch, m, self.planning_horizon, -1)

    def decisions_left(self, tensordict: TensorDictBase, batch: int) -> Tensor | None:
        """``[B]`` decisions of the episode from now on, this one included (``None`` without a
        ``time_limit``); at least 1."""
        if self.time_limit is None:
            return None
        steps = tensordict.get(self.step_count_key, None)
        if steps is None:
            raise ValueError(
                f"FEEFPlanner(time_limit={self.time_limit}) reads the decisions taken from "
                f"{self.step_count_key!r} (torchrl.envs.StepCounter), which the tensordict lacks"
            )
        if steps.numel() != batch:
            raise ValueError(
                f"{self.step_count_key!r} must hold one count per env, [*B, 1] for {batch} "
                f"envs; got {tuple(steps.shape)}"
            )
        return (self.time_limit - steps.reshape(batch).to(self.low.device)).clamp(min=1)

    def _initial_mean(self, batch: int) -> Tensor:
        centre = 0.5 * (self.low + self.high)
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
        """The first action ``[*B, A]`` of the plan for ``tensordict``'s observation."""
        obs = tensordict.get(self.observation_key, None)
        if obs is None:
            raise ValueError(f"FEEFPlanner needs {self.observation_key!r} in the tensordict")
        dim = self.world_model.obs_dim
        if obs.dim() == 0 or obs.shape[-1] != dim:
            raise ValueError(f"{self.observation_key!r} must be [*B, {dim}], got {obs.shape}")
        check_finite(repr(self.observation_key), obs)
        batch_shape = obs.shape[:-1]
        if batch_shape.numel() == 0:
            raise ValueError(f"{self.observation_key!r} has an empty batch: {tuple(obs.shape)}")
        obs = obs.reshape(-1, dim)
        batch = obs.shape[0]
        n = self.cem.num_candidates
        horizon = self.planning_horizon
        # Start states repeated per candidate: row b * N + n, the [E, P, H, D] trajectory order.
        obs_rep = obs.repeat_interleave(n, 0)
        left = self.decisions_left(tensordict, batch)
        left_rep = None if left is None else left.repeat_interleave(n, 0)
        cache: list[tuple[Tensor, Tensor]] = []
        diverged = torch.zeros(batch, device=obs.device)

        def objective(actions: Tensor) -> Tensor:  # [B, N, H, A] -> [B, N]
            terms = self.score(obs_rep, actions.reshape(batch * n, horizon, -1), left_rep)
            cache.append((terms.extrinsic.view(batch, n), terms.info_gain.view(batch, n)))
            diverged.add_(terms.value.view(batch, n).isnan().sum(1))
            return terms.value.view(batch, n)

        mean = self._warm_start(tensordict, batch_shape)
        std = (self.init_std * (self.high - self.low)).expand_as(mean).clone()
        with torch.no_grad():
            proposals = None if self.policy_prior is None else self.propose(obs)
            result = self.cem.optimize(
                objective,
                mean,
                std,
                self.low,
                self.high,
                generator=self.generator,
                proposals=proposals,
            )
            if (result.iteration >= 0).all():
                rows = torch.arange(batch, device=obs.device)
                stacked = [torch.stack(c) for c in zip(*cache, strict=True)]  # 2 x [iters, B, N]
                extrinsic, info_gain = (s[result.iteration, rows, result.index] for s in stacked)
                value = result.value
            else:  # the elite mean was never scored: score it once
                value, extrinsic, info_gain = self.score(obs, result.actions, left)
                if not torch.isfinite(value).all():
                    # A run must go on (the next fit sees this state): the sampling mean is
                    # executed, unscored, and feef_diverged reads 1.
                    warnings.warn(
                        "every imagined rollout diverged (non-finite, or beyond the model's "
                        f"data) from {self.observation_key!r}: executing the sampling mean "
                        "unscored",
                        RuntimeWarning,
                        stacklevel=2,
                    )
        shifted = torch.cat([result.mean[:, 1:], self._initial_mean(batch)[:, :1]], 1)
        self._mean, self._mean_batch_shape = shifted, batch_shape
        self.plan = result.actions.reshape(*batch_shape, horizon, -1)  # what the action starts
        self._last_terms = {
            "feef_value": value.reshape(*batch_shape, 1),
            "feef_extrinsic": extrinsic.reshape(*batch_shape, 1),
            "feef_info_gain": info_gain.reshape(*batch_shape, 1),
            "feef_diverged": (diverged / (n * self.cem.optim_steps)).reshape(*batch_shape, 1),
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
        out = tensordict if tensordict_out is None else tensordict_out
        out.set(self.out_keys[0], action)
        for key, name in zip(self.out_keys[1:], FEEF_KEYS, strict=True):
            out.set(key, self._last_terms[name])
        return out
