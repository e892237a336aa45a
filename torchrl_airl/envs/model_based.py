"""A TorchRL model-based env over a world model, whose reward is the FEEF of each step.

The adapter that lets TorchRL's stock :class:`~torchrl.modules.CEMPlanner` (or any rollout-based
planner) plan in the learned model: :class:`~torchrl_airl.planners.FEEFPlanner` does not need it.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_airl.checks import check_action_spec, check_finite, check_last_dim
from torchrl_airl.feef import FEEF
from torchrl_airl.modules import WorldModel

__all__ = ["EnsembleModelEnv", "StartStates"]

# ``start_states(batch_size, generator) -> [*batch_size, D]``
StartStates = Callable[[torch.Size, torch.Generator | None], Tensor]


class EnsembleModelEnv(ModelBasedEnvBase):
    """A TorchRL model-based env over a :class:`~torchrl_airl.modules.WorldModel`.

    Its state holds one observation per member (``ensemble_key``, ``[*B, E, D]``); the
    ``observation`` is their mean. Each step is a one-step rollout
    (:meth:`WorldModel.imagine <torchrl_airl.modules.WorldModel.imagine>`) scored by the FEEF:
    ``reward = reward_scale * mean_e r_e + expl_scale * IG(members' next-state Gaussians)``. The
    model never ends an episode (``done`` is always false).

    Args:
        world_model: the ensemble and reward.
        feef: the value, default ``FEEF()`` (both weights 1, the paper's sum, as the recipes
            use it with the bounded default estimator).
        action_spec: a bounded spec ``[A]``; a batched env's ``[*B, A]`` spec is taken as its
            ``[A]`` when every env has the same bounds.
        start_states: where :meth:`~torchrl.envs.EnvBase.reset` without an observation starts:
            a ``[N, D]`` tensor of states to draw from uniformly (real observations, say a
            replay buffer's), or a callable ``(batch_size, generator) -> [*batch_size, D]``.
            Without it, a reset needs the start observation in its tensordict.
        sample: propagate with the members' aleatoric noise; by default each step follows the
            members' means, as :class:`~torchrl_airl.planners.FEEFPlanner` scores candidates (a
            planner that keeps the best of many noisy scores picks lucky noise).
        observation_key: key of the observation.
        ensemble_key: key of the per-member state.
        device: the env's device (default the model's).

    Example:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl.modules import CEMPlanner
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel
        >>> model = WorldModel(ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=16),
        ...                    RewardModel(3, 2, hidden_size=16))
        >>> env = EnsembleModelEnv(model, action_spec=Bounded(-1.0, 1.0, shape=(2,)),
        ...                        start_states=torch.randn(50, 3))
        >>> check_env_specs(env)
        >>> td = env.reset()
        >>> td["ensemble_observation"].shape
        torch.Size([4, 3])
        >>> planner = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=8, top_k=2)
        >>> planner(td)["action"].shape
        torch.Size([2])
    """

    def __init__(
        self,
        world_model: WorldModel,
        feef: FEEF | None = None,
        *,
        action_spec: Bounded,
        start_states: Tensor | StartStates | None = None,
        sample: bool = False,
        observation_key: str = "observation",
        ensemble_key: str = "ensemble_observation",
        device=None,
    ) -> None:
        if not isinstance(world_model, WorldModel):
            raise ValueError(f"world_model must be a WorldModel, got {type(world_model).__name__}")
        if device is None:
            device = world_model.device
        super().__init__(world_model, device=device)
        action_spec = check_action_spec(action_spec, world_model.action_dim)
        feef = feef if feef is not None else FEEF()
        feef.check_features(world_model.obs_dim)
        members, dim = world_model.ensemble_size, world_model.obs_dim
        if isinstance(start_states, Tensor):
            check_last_dim("start_states", start_states, dim)
            check_finite("start_states", start_states)
            if start_states.dim() != 2 or start_states.shape[0] == 0:
                raise ValueError(f"start_states must be [N, {dim}], got {start_states.shape}")
        elif start_states is not None and not callable(start_states):
            raise ValueError("start_states must be a [N, D] tensor or a callable")
        self.feef = feef
        self.start_states = start_states
        self.sample = sample
        self.observation_key, self.ensemble_key = observation_key, ensemble_key
        self.observation_spec = Composite(
            {observation_key: Unbounded((dim,)), ensemble_key: Unbounded((members, dim))},
            device=self.device,
        )
        self.action_spec = action_spec.to(self.device)
        self.reward_spec = Unbounded((1,), device=self.device)
        self.done_spec = Composite(
            {
                key: Categorical(2, shape=(1,), dtype=torch.bool, device=self.device)
                for key in ("done", "terminated")
            },
            device=self.device,
        )
        self._generator: torch.Generator | None = None

    def _set_seed(self, seed: int | None) -> None:
        self._generator = None
        if seed is not None:
            self._generator = torch.Generator(self.device).manual_seed(seed)

    def _draw_start(self, batch_size: torch.Size) -> Tensor:
        if self.start_states is None:
            raise ValueError(
                f"EnsembleModelEnv.reset needs a tensordict with {self.observation_key!r} (the "
                "real start state), or start_states at construction to draw one from"
            )
        if callable(self.start_states):
            obs = self.start_states(batch_size, self._generator)
            dim = self.world_model.obs_dim
            if obs.shape != (*batch_size, dim):
                expected = (*batch_size, dim)
                raise ValueError(f"start_states returned {obs.shape}, expected {expected}")
            return obs.to(self.device)
        rows = torch.randint(
            self.start_states.shape[0],
            batch_size,
            generator=self._generator,
            device=self.start_states.device,
        )
        return self.start_states[rows].to(self.device)

    def _member_states(self, tensordict: TensorDictBase) -> Tensor:
        if self.ensemble_key in tensordict.keys():
            return tensordict.get(self.ensemble_key)
        obs = tensordict.get(self.observation_key)
        members = self.world_model.ensemble_size
        return obs.unsqueeze(-2).expand(*obs.shape[:-1], members, obs.shape[-1])

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch_size = self.batch_size if tensordict is None else tensordict.batch_size
        if tensordict is None or self.observation_key not in tensordict.keys():
            tensordict = TensorDict(
                {self.observation_key: self._draw_start(batch_size)},
                batch_size=batch_size,
                device=self.device,
            )
        obs = tensordict.get(self.observation_key)
        check_last_dim(self.observation_key, obs, self.world_model.obs_dim)
        check_finite(self.observation_key, obs)
        members = self._member_states(tensordict).clone()
        return TensorDict(
            {self.observation_key: members.mean(-2), self.ensemble_key: members},
            batch_size=tensordict.batch_size,
            device=self.device,
        )

    # The models are fitted through WorldModelLoss, never through the env: no autograd graph.
    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        members = self._member_states(tensordict)  # [*B, E, D]
        action = tensordict.get("action")  # [*B, A]
        batch = members.shape[:-2]
        state = members.reshape(-1, *members.shape[-2:]).transpose(0, 1)  # [E, P, D]
        flat_action = action.reshape(-1, 1, action.shape[-1])  # [P, H=1, A]
        rollout = self.world_model.imagine(
            state, flat_action, sample=self.sample, generator=self._generator
        )
        value = self.feef(rollout, generator=self._generator).value  # [P]
        next_members = rollout.states[:, :, 1].transpose(0, 1).reshape(*members.shape)
        false = torch.zeros(*batch, 1, dtype=torch.bool, device=self.device)
        return TensorDict(
            {
                self.observation_key: next_members.mean(-2),
                self.ensemble_key: next_members,
                "reward": value.reshape(*batch, 1),
                "done": false,
                "terminated": false.clone(),
            },
            batch_size=tensordict.batch_size,
            device=self.device,
        )
