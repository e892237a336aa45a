"""TorchRL transforms of Tactile-AIRL."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import Transform

from torchrl_airl.modules import DerivedFeatures
from torchrl_airl.tactile import (
    DEPTH_FEATURES,
    FEATURE_NAMES,
    FLOW_BIN_WIDTH_PX,
    TactileFeatureExtractor,
    depth_moments,
    validate_features,
)

__all__ = ["ActionRepeat", "RelativePosition", "TactileFeatures"]

POOL_REDUCTIONS = ("max", "mean")


class ActionRepeat(Transform):
    """Repeats each action ``repeat`` times, summing the reward, and pools entries over the steps.

    A decision every ``repeat`` steps sees, without pooling, only its last step's touch: a ball
    that the pad strikes rolls off it within a step or two, so the contact of a push is mostly
    missed at the decision instants. ``pool={"tactile_depth": "max"}`` reports the deepest
    indentation of each pixel over the repeated steps instead (Atari's frame max-pooling, for the
    gel). Unlike TorchRL's ``FrameSkipTransform``, it stops repeating once the episode is done.

    Put it first in the env's transforms, on an env that does not repeat actions itself (a
    ``GymEnv`` with ``frame_skip=1``), so that every later transform sees the pooled entries.
    Only unbatched parents: a batch would have to keep stepping its elements that are not done.

    Args:
        repeat: steps per action, >= 1.
        pool: entry of the parent's ``"next"`` output -> reduction over the repeated steps
            (``"max"``, or ``"mean"`` for floating-point entries); other entries are those of
            the last step.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from torchrl.envs import GymWrapper, TransformedEnv
        >>> class Taps(gym.Env):  # contact at the first of every two steps only
        ...     observation_space = gym.spaces.Dict(
        ...         {"tactile_depth": gym.spaces.Box(0.0, 5.0, (2, 2), np.float32)}
        ...     )
        ...     action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        ...     def reset(self, *, seed=None, options=None):
        ...         self.t = 0
        ...         return {"tactile_depth": np.zeros((2, 2), np.float32)}, {}
        ...     def step(self, action):
        ...         self.t += 1
        ...         depth = np.full((2, 2), float(self.t % 2), np.float32)
        ...         return {"tactile_depth": depth}, 1.0, False, False, {}
        >>> env = TransformedEnv(GymWrapper(Taps()), ActionRepeat(2, pool={"tactile_depth": "max"}))
        >>> out = env.rollout(1)["next"]
        >>> out["reward"].item(), out["tactile_depth"].max().item()
        (2.0, 1.0)
    """

    def __init__(self, repeat: int, pool: Mapping[NestedKey, str] | None = None):
        if int(repeat) != repeat or repeat < 1:
            raise ValueError(f"repeat must be an integer >= 1, got {repeat}")
        pool = dict(pool or {})
        for key, reduction in pool.items():
            if reduction not in POOL_REDUCTIONS:
                raise ValueError(
                    f"pool[{key!r}] must be one of {POOL_REDUCTIONS}, got {reduction!r}"
                )
        super().__init__()
        self.repeat = int(repeat)
        self.pool = pool

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        parent = self.parent
        if parent is None:
            raise RuntimeError("ActionRepeat works inside a TransformedEnv (it steps its parent)")
        if parent.batch_size.numel() != 1:
            raise ValueError(
                f"ActionRepeat needs an unbatched env, got batch size {tuple(parent.batch_size)}"
            )
        reward_key = parent.reward_key
        reward = next_tensordict.get(reward_key)
        pooled = {key: next_tensordict.get(key) for key in self.pool}
        steps = 1
        while steps < self.repeat and not _is_done(parent, next_tensordict):
            next_tensordict = parent._step(tensordict)
            reward = reward + next_tensordict.get(reward_key)
            for key, reduction in self.pool.items():
                value = next_tensordict.get(key)
                pooled[key] = (
                    torch.maximum(pooled[key], value) if reduction == "max" else pooled[key] + value
                )
            steps += 1
        for key, reduction in self.pool.items():
            next_tensordict.set(key, pooled[key] / steps if reduction == "mean" else pooled[key])
        return next_tensordict.set(reward_key, reward)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("ActionRepeat steps an env: append it to a TransformedEnv")


def _is_done(env, next_tensordict: TensorDictBase) -> bool:
    return any(bool(next_tensordict.get(key).any()) for key in env.done_keys)


class TactileFeatures(Transform):
    """Tactile features of the paper (mu, Sigma, H(x), H(y)) as an observation entry.

    Reads a tactile depth image ``tactile_depth`` ``[*B, H, W]`` (indentation, >= 0) and, when a
    flow feature is asked for, a GelSight-like image ``tactile_rgb`` ``[*B, H, W, 3]`` uint8; writes
    ``tactile_features`` ``[*B, k]`` float32, the ``features`` in the order given:

    .. math:: \\mu = (m_{10}/m_{00},\\ m_{01}/m_{00}),\\quad \\Sigma = m_{00},\\quad
        H(x) = -\\sum_k p_k \\log p_k

    (the paper's :math:`-\\int p(x) \\log p(x)\\,dx`, estimated as the Shannon entropy of the
    flow's x components in bins of ``bin_width`` pixels, nats; so it depends on ``bin_width``;
    :math:`H(y)` likewise).

    The flow is measured from the gel's state at the last reset: every batch element keeps its own
    reference frame and tracked markers (:class:`~torchrl_airl.tactile.TactileFeatureExtractor`),
    renewed for the elements that a (partial) reset restarts. Because of that state, flow features
    exist only inside an env (``TransformedEnv``); called on a replay-buffer sample, the transform
    computes depth features only.

    Args:
        features: subset of ``("mu_x", "mu_y", "sigma", "h_x", "h_y", "shear_x", "shear_y")``,
            the output's columns in the order given; default the paper's five (without the
            signed shear, see :mod:`torchrl_airl.tactile`).
        depth_key: input entry of the depth image.
        rgb_key: input entry of the RGB tactile image (read only for flow features).
        out_key: output entry.
        bin_width: histogram bin width of the flow entropy, pixels.
        min_sigma: a depth sum at or below it is no contact
            (:func:`~torchrl_airl.tactile.depth_moments`; 0 for simulation, more for a real
            sensor's noisy depth proxy).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from torchrl.envs import GymWrapper, TransformedEnv
        >>> class Pad(gym.Env):
        ...     observation_space = gym.spaces.Dict(
        ...         {"tactile_depth": gym.spaces.Box(0.0, 5.0, (16, 16), np.float32)}
        ...     )
        ...     action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        ...     def reset(self, *, seed=None, options=None):
        ...         super().reset(seed=seed)
        ...         return {"tactile_depth": np.zeros((16, 16), np.float32)}, {}
        ...     def step(self, action):
        ...         depth = np.zeros((16, 16), np.float32)
        ...         depth[:, 12:] = 1.0  # a contact on the right quarter
        ...         return {"tactile_depth": depth}, 0.0, False, False, {}
        >>> env = TransformedEnv(GymWrapper(Pad()), TactileFeatures(features=("mu_x", "sigma")))
        >>> env.rollout(2)["next", "tactile_features"]
        tensor([[ 0.8750, 64.0000],
                [ 0.8750, 64.0000]])
    """

    def __init__(
        self,
        features: Sequence[str] = FEATURE_NAMES,
        depth_key: NestedKey = "tactile_depth",
        rgb_key: NestedKey = "tactile_rgb",
        out_key: NestedKey = "tactile_features",
        bin_width: float = FLOW_BIN_WIDTH_PX,
        min_sigma: float = 0.0,
    ):
        self.features = validate_features(features)
        self.needs_depth = any(f in DEPTH_FEATURES for f in self.features)
        self.needs_flow = len(self.features) > sum(f in DEPTH_FEATURES for f in self.features)
        in_keys = ([depth_key] if self.needs_depth else []) + ([rgb_key] if self.needs_flow else [])
        super().__init__(in_keys=in_keys, out_keys=[out_key])
        self.depth_key = depth_key
        self.rgb_key = rgb_key
        self.out_key = out_key
        self.bin_width = bin_width
        self.min_sigma = min_sigma
        self._depth_index = [DEPTH_FEATURES.index(f) for f in self.features if f in DEPTH_FEATURES]
        # Computed as [depth features, flow features], each in the caller's order; reordered
        # into the caller's order overall only where the two kinds interleave.
        computed = [f for f in self.features if f in DEPTH_FEATURES]
        computed += [f for f in self.features if f not in DEPTH_FEATURES]
        columns = [computed.index(f) for f in self.features]
        self._columns = None if columns == sorted(columns) else columns
        self._extractors: list[TactileFeatureExtractor] = []

    def _get(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(f"{type(self).__name__}: entry {key!r} not found in {tensordict}")
        return value

    def _features(self, tensordict: TensorDictBase, reset: torch.Tensor | None) -> torch.Tensor:
        batch = tensordict.batch_size
        parts = []
        if self.needs_depth:
            depth = self._get(tensordict, self.depth_key)
            if depth.shape[: len(batch)] != batch or depth.ndim != len(batch) + 2:
                raise ValueError(
                    f"{self.depth_key!r} must have shape [*batch, H, W] with batch {tuple(batch)}, "
                    f"got {tuple(depth.shape)}"
                )
            moments = depth_moments(depth.float(), self.min_sigma)
            parts.append(moments[..., self._depth_index])
        if self.needs_flow:
            parts.append(self._flow_features(self._get(tensordict, self.rgb_key), batch, reset))
        features = torch.cat(parts, dim=-1)
        return features if self._columns is None else features[..., self._columns]

    def _flow_features(self, rgb: torch.Tensor, batch, reset: torch.Tensor | None) -> torch.Tensor:
        if rgb.ndim != len(batch) + 3 or rgb.shape[-1] != 3 or rgb.shape[: len(batch)] != batch:
            raise ValueError(
                f"{self.rgb_key!r} must have shape [*batch, H, W, 3] with batch {tuple(batch)}, "
                f"got {tuple(rgb.shape)}"
            )
        frames = rgb.reshape(-1, *rgb.shape[-3:]).cpu().numpy()
        if len(self._extractors) != len(frames):
            flow_names = tuple(f for f in self.features if f not in DEPTH_FEATURES)
            self._extractors = [
                TactileFeatureExtractor(flow_names, self.bin_width) for _ in range(len(frames))
            ]
            reset = None  # new extractors start from their first frame anyway
        restart = (
            np.zeros(len(frames), dtype=bool)
            if reset is None
            else reset.reshape(-1).cpu().numpy().astype(bool)
        )
        values = np.empty((len(frames), len(self._extractors[0].features)), dtype=np.float32)
        for i, (extractor, frame) in enumerate(zip(self._extractors, frames, strict=True)):
            if restart[i]:
                extractor.reset(frame)
            # Elements that this call does not restart see their last frame again: tracking a
            # frame into itself moves no marker, so their features are unchanged.
            values[i] = extractor(rgb=frame)
        return torch.as_tensor(values, device=rgb.device).reshape(*batch, -1)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_key, self._features(next_tensordict, reset=None))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        reset = None
        if self.needs_flow:
            reset_key = self.parent.reset_keys[0] if self.parent is not None else "_reset"
            # No reset mask means a full reset (TorchRL's convention for env.reset()).
            reset = tensordict.get(reset_key, None) if tensordict is not None else None
            if reset is None:
                reset = torch.ones(tensordict_reset.batch_size, dtype=torch.bool)
            elif reset.ndim > tensordict_reset.ndim:
                reset = reset.flatten(tensordict_reset.ndim).any(-1)
        tensordict_reset.set(self.out_key, self._features(tensordict_reset, reset=reset))
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.needs_flow:
            raise RuntimeError(
                "TactileFeatures: flow features (h_x, h_y, shear_x, shear_y) follow the gel "
                "through an episode and can only be computed inside an env; outside one, use "
                "depth features only."
            )
        return self._call(tensordict)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if not isinstance(observation_spec, Composite):
            raise TypeError(f"{type(self).__name__} needs a Composite observation spec")
        for key in self.in_keys:
            if key not in observation_spec.keys(True, True):
                raise KeyError(
                    f"{type(self).__name__}: the env has no observation {key!r}; it has "
                    f"{list(observation_spec.keys(True, True))}"
                )
        batch = observation_spec.shape
        observation_spec[self.out_key] = Unbounded(
            shape=(*batch, len(self.features)),
            dtype=torch.float32,
            device=observation_spec.device,
        )
        return observation_spec

    def __repr__(self) -> str:
        return f"{type(self).__name__}(features={self.features}, out_key={self.out_key!r})"


class RelativePosition(Transform):
    """Appends the differences ``x[..., a] - x[..., b]`` of index pairs to an observation.

    Contact, and so the object's motion, depends on where the object is relative to the tool: a
    model that reads ``object - tool`` sees that directly instead of having to learn the
    difference of two of its inputs. For each ``(a, b)`` of ``pairs`` it appends one column:

    .. math:: o' = [\\,o,\\ o_{a_1} - o_{b_1},\\ \\dots,\\ o_{a_K} - o_{b_K}\\,]

    A stateless map of each observation: applied at reset and step, on replay-buffer samples
    too (``forward``), and declared in the observation spec (the last dim grows by ``K``).

    Args:
        pairs: ``K`` index pairs ``(a, b)`` into the last dim of each input entry.
        in_keys: observation entries to extend (default ``["observation"]``).
        out_keys: where the extended entries go (default ``in_keys``: in place).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
        >>> t = RelativePosition([(2, 0)])  # entry 2 minus entry 0
        >>> t(TensorDict({"observation": torch.tensor([1.0, 5.0, 4.0])}))["observation"]
        tensor([1., 5., 4., 3.])
        >>> env = TransformedEnv(ContinuousActionVecMockEnv(), RelativePosition([(1, 0), (2, 0)]))
        >>> env.observation_spec["observation"].shape
        torch.Size([9])
        >>> check_env_specs(env)
    """

    def __init__(
        self,
        pairs: Sequence[Sequence[int]],
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        in_keys = ["observation"] if in_keys is None else list(in_keys)
        out_keys = list(in_keys) if out_keys is None else list(out_keys)
        if len(out_keys) != len(in_keys):
            raise ValueError(
                f"RelativePosition: {len(in_keys)} in_keys but {len(out_keys)} out_keys"
            )
        self.pairs = [tuple(int(i) for i in pair) for pair in pairs]
        if not self.pairs or any(len(pair) != 2 or min(pair) < 0 for pair in self.pairs):
            raise ValueError(
                f"RelativePosition: pairs must be one or more (a, b) of indices >= 0, got {pairs}"
            )
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.register_buffer("minuend", torch.tensor([a for a, _ in self.pairs]))
        self.register_buffer("subtrahend", torch.tensor([b for _, b in self.pairs]))

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        largest = max(max(pair) for pair in self.pairs)
        if obs.shape[-1] <= largest:
            raise ValueError(
                f"RelativePosition: pair index {largest} is out of range for an observation of "
                f"{obs.shape[-1]} entries (shape {tuple(obs.shape)})"
            )
        return torch.cat([obs, obs[..., self.minuend] - obs[..., self.subtrahend]], dim=-1)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            spec = observation_spec[in_key]
            observation_spec[out_key] = Unbounded(
                shape=(*spec.shape[:-1], spec.shape[-1] + len(self.pairs)),
                dtype=spec.dtype,
                device=spec.device,
            )
        return observation_spec

    def derived_features(self, loc: torch.Tensor, scale: torch.Tensor) -> DerivedFeatures:
        """The appended columns as a :class:`~torchrl_airl.modules.DerivedFeatures` of the others.

        For a model that reads this transform's output normalised afterwards,
        ``o = (x - loc) / scale`` (an ``ObservationNorm`` with ``standard_normal=True``; pass
        zeros and ones for none): the column ``x_i = x_a - x_b`` is

        .. math:: o_i = (s_a o_a - s_b o_b + l_a - l_b - l_i) / s_i

        so that imagined rollouts can set it from the predicted positions
        (``ProbabilisticEnsemble(derived=...)``).

        Args:
            loc: ``[D]``, the normaliser's location over the whole output.
            scale: ``[D]``, its scale.

        Example:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> t = RelativePosition([(2, 0)])
            >>> x = t(TensorDict({"observation": torch.tensor([1.0, 5.0, 4.0])}))["observation"]
            >>> loc, scale = torch.tensor([1.0, 0.0, 2.0, 0.5]), torch.tensor([2.0, 1.0, 4.0, 0.5])
            >>> o = (x - loc) / scale
            >>> derived = t.derived_features(loc, scale)
            >>> torch.allclose(o[derived.index], derived.weight @ o + derived.bias)
            True
        """
        loc, scale = loc.detach().cpu().reshape(-1), scale.detach().cpu().reshape(-1)
        dim, k = loc.shape[-1], len(self.pairs)
        if scale.shape != loc.shape or dim <= max(max(pair) for pair in self.pairs) + k:
            raise ValueError(
                f"RelativePosition.derived_features: loc {tuple(loc.shape)} and scale "
                f"{tuple(scale.shape)} must both cover the output, its {k} appended entries last"
            )
        index = list(range(dim - k, dim))
        weight, bias = torch.zeros(k, dim), torch.zeros(k)
        for row, (i, (a, b)) in enumerate(zip(index, self.pairs, strict=True)):
            weight[row, a], weight[row, b] = scale[a] / scale[i], -scale[b] / scale[i]
            bias[row] = (loc[a] - loc[b] - loc[i]) / scale[i]
        return DerivedFeatures(index, weight, bias)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(pairs={self.pairs}, in_keys={self.in_keys})"
