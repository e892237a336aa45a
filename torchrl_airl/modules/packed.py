"""The planner's backend of the one rollout: a packed, reduced-precision copy of the world model.

:class:`PackedWorldModel` imagines what :meth:`~torchrl_airl.modules.WorldModel.imagine` imagines
(the same :class:`~torchrl_airl.modules.Rollout`, the same aleatoric noise for the same generator
state), but runs the matmuls of the ensemble and of a learned reward model on a packed copy of
their weights in ``dtype`` (bfloat16 where bf16 matmul is fast: on CPUs with AMX a bf16 matmul is
~6x faster than fp32, ``benchmarks/planner.py``). Everything where precision matters stays fp32:
the state recursion, the input/target normalisation, the log-variance bounds, the aleatoric
noise and the reward de-normalisation.

Packing folds each bias into its weight as an extra input row fed by a constant-1 feature that
every hidden layer passes on (``relu(1) = elu(1) = 1``), so a layer is one ``bmm`` into a reused
buffer plus one in-place activation; bf16 ReLU runs on the int16 view of the buffer
(``clamp_min_(0)`` zeroes exactly the sign-bit-set values), ~5x faster than ``relu_`` in bf16 on
AMX (``benchmarks/planner.py``).

The copy is refreshed automatically when any parameter or buffer of the ensemble or reward model
has changed since the last packing (tensor version counters: optimiser steps, ``load_state_dict``
and normaliser updates all bump them), or explicitly with :meth:`PackedWorldModel.sync`. Only writes
that bypass version counters (``param.data[...] = ...``) need the explicit call.

Axis order: inputs and outputs follow the package's ``[E, P, H, D]``
(:mod:`torchrl_airl.modules.rollout`); internally the states are time-major, ``[H, E, P, D]``, so
that each step reads and writes contiguous blocks, and the predictive Gaussians feature-major,
``[E, D, H, P]``, the layout in which the information gain reduces over members and features
fastest. The returned rollout's tensors are views of blocks kept between calls: they hold until
the next call.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

from torchrl_airl.modules.layers import StackedMLP
from torchrl_airl.modules.rollout import Rollout, states_in_range
from torchrl_airl.modules.world_model import WorldModel

__all__ = [
    "PRECISIONS",
    "PRECISION_DTYPES",
    "PackedMLP",
    "PackedWorldModel",
    "fast_bf16_available",
    "resolve_precision",
]

PRECISIONS = ("auto", "bf16", "fp32")
PRECISION_DTYPES = {"bf16": torch.bfloat16, "fp32": torch.float32}
# Rows per reward-model pass: a [4096, 201] bf16 block is the same 1.6 MB as the fp32 [2048, 200]
# block that measured best for the fp32 path (modules.reward.REWARD_CHUNK_ROWS). The fp32 copy
# uses it too: 1024 to 4096 rows measured within 1 % of each other (benchmarks/planner.py).
REWARD_CHUNK_ROWS_BF16 = 4096
# Activations with act(1) == 1 pass the constant-1 bias feature on unchanged.
_ONE_PRESERVING = ("relu", "elu")
# Feature padding of the packed weights (see PackedMLP): a multiple of oneDNN's 16-wide AMX
# bf16 tile rows; 32 measured no better (benchmarks/planner.py).
FEATURE_ALIGN = 16
_INT_VIEW = {torch.bfloat16: torch.int16, torch.float16: torch.int16, torch.float32: torch.int32}


def fast_bf16_available(device: torch.device | str = "cpu") -> bool:
    """Whether bf16 matmul is fast on ``device``: AMX on CPU, native bf16 (sm_80+) on CUDA."""
    device = torch.device(device)
    if device.type == "cuda":
        # is_bf16_supported() also says yes where bf16 is emulated (V100, T4), and asks about
        # the current device rather than this one.
        return torch.cuda.is_available() and torch.cuda.get_device_capability(device)[0] >= 8
    if device.type != "cpu":
        return False
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
    return bool(amx is not None and amx() and torch.backends.mkldnn.is_available())


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """``"auto"`` -> ``"bf16"`` where :func:`fast_bf16_available`, else ``"fp32"``."""
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; expected one of {PRECISIONS}")
    if precision == "auto":
        return "bf16" if fast_bf16_available(device) else "fp32"
    return precision


def _relu_(x: Tensor) -> Tensor:
    # Negative floats are exactly the negative integers of the same-width int view (sign bit).
    view = _INT_VIEW.get(x.dtype)
    if view is None:
        return x.relu_()
    x.view(view).clamp_min_(0)
    return x


def _round_up(n: int, multiple: int) -> int:
    return -(-n // multiple) * multiple


class PackedMLP:
    """A :class:`~torchrl_airl.modules.StackedMLP` as ``[E, in + 1, out (+1)]`` ``dtype`` weights.

    Each layer's bias is folded into its weight.

    The input carries a constant 1 right after its features; each hidden layer's extra output
    unit copies it (weight 1 from the constant, 0 from the rest) so the next layer finds it again.
    With an activation that does not preserve 1 (silu, tanh), biases are kept apart
    (``baddbmm``). Inputs and hidden layers are zero-padded to a multiple of ``align`` features:
    oneDNN's AMX kernels run 13- and 201-wide operands in partial tiles (a [400, 224] x [224, 224]
    bmm measured as fast as [400, 201] x [201, 201] on AMX, and K = 23 -> 32 cut the reward model's
    first layer by a quarter). Padded units have zero weights in and out, so the values are those
    of the unpadded network exactly.
    """

    def __init__(self, net: StackedMLP, dtype: torch.dtype, align: int = 1) -> None:
        self.dtype = dtype
        self.align = align
        self.members = net.weights[0].shape[0]
        self.folded = net.activation_name in _ONE_PRESERVING
        self.act = _relu_ if net.activation_name == "relu" else net.act
        self.in_features = net.weights[0].shape[1]
        self.out_features = net.weights[-1].shape[2]
        self.pack(net)

    @torch.no_grad()
    def pack(self, net: StackedMLP) -> None:
        layers = len(net.weights)
        self.weights, self.biases = [], []
        rows = self.input_width
        for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            members, fan_in, fan_out = w.shape
            last = i == layers - 1
            cols = fan_out if last else _round_up(fan_out + int(self.folded), self.align)
            packed = w.new_zeros(members, rows, cols)
            packed[:, :fan_in, :fan_out] = w
            if self.folded:
                packed[:, fan_in, :fan_out] = b[:, 0]
                if not last:
                    packed[:, fan_in, fan_out] = 1.0
            else:
                bias = b.new_zeros(members, 1, cols)
                bias[..., :fan_out] = b
                self.biases.append(bias.to(self.dtype))
            self.weights.append(packed.to(self.dtype))
            rows = cols

    @property
    def input_width(self) -> int:
        """Width of the input buffer in features (inputs, the folded constant 1, zero padding)."""
        return _round_up(self.in_features + int(self.folded), self.align)

    def input_buffer(self, *lead: int, device) -> Tensor:
        """``[*lead, input_width]`` with the padding zeroed and the constant 1 set.

        Only the first ``in_features`` columns are left for the caller to write.
        """
        x = torch.zeros(*lead, self.input_width, device=device, dtype=self.dtype)
        if self.folded:
            x[..., self.in_features] = 1.0
        return x

    def buffers(self, rows: int, device) -> list[Tensor]:
        """Reusable per-layer outputs ``[E, rows, width]`` for :meth:`forward`."""
        return [
            torch.empty(self.members, rows, w.shape[-1], device=device, dtype=self.dtype)
            for w in self.weights
        ]

    def forward(self, x: Tensor, out: list[Tensor]) -> Tensor:
        """``x [E, rows, input_width]`` -> ``[E, rows, out_features]`` (the last buffer)."""
        last = len(self.weights) - 1
        for i, w in enumerate(self.weights):
            if self.folded:
                torch.bmm(x, w, out=out[i])
            else:
                torch.baddbmm(self.biases[i], x, w, out=out[i])
            x = out[i]
            if i < last:
                self.act(x)
        return x

    def matmul_flops(self, rows: int) -> int:
        """FLOPs of the packed matmuls (above the model's: bias rows, constant and padding)."""
        return sum(2 * rows * self.members * w.shape[1] * w.shape[2] for w in self.weights)


def _model_tensors(module) -> list[Tensor]:
    if not isinstance(module, torch.nn.Module):
        return []
    return [*module.parameters(), *module.buffers()]


class PackedWorldModel:
    """A :class:`~torchrl_airl.modules.WorldModel` imagining on a ``dtype`` copy of its networks.

    Same contract as :meth:`WorldModel.imagine <torchrl_airl.modules.WorldModel.imagine>`
    (``obs [P, D], actions [P, H, A]`` -> :class:`~torchrl_airl.modules.Rollout`) and, given the
    same generator state, the same aleatoric noise, so the two differ only by the matmuls'
    rounding. A known ``reward_fn`` (not a :class:`~torchrl_airl.modules.RewardModel`) is
    called in fp32 on the fp32 imagined states.

    Args:
        world_model: the ensemble and reward to copy.
        dtype: matmul dtype, ``torch.bfloat16`` or ``torch.float32``.
        align: pad inputs and hidden layers to a multiple of this many features (zero weights:
            the values do not change, only the matmuls' tiling); 1 packs them unpadded.

    Example:
        >>> import torch
        >>> from torchrl_airl.modules import ProbabilisticEnsemble, RewardModel
        >>> model = WorldModel(ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=16),
        ...                    RewardModel(3, 2, hidden_size=16))
        >>> fast = PackedWorldModel(model, torch.bfloat16)
        >>> obs, actions = torch.randn(8, 3), torch.rand(8, 5, 2) * 2 - 1
        >>> reward = fast.imagine(obs, actions, sample=False).reward  # [E, P, H]
        >>> with torch.no_grad():
        ...     reference = model.imagine(obs, actions, sample=False).reward
        >>> bool(((reward - reference).abs() <= 0.05 * reference.abs() + 0.05).all())
        True
        >>> with torch.no_grad():  # a fit changes the weights: the copy follows on the next call
        ...     _ = model.ensemble.net.weights[0].mul_(2.0)
        >>> fast.is_stale()
        True
    """

    def __init__(
        self,
        world_model: WorldModel,
        dtype: torch.dtype = torch.bfloat16,
        align: int = FEATURE_ALIGN,
    ) -> None:
        if not isinstance(world_model, WorldModel):
            raise ValueError(f"world_model must be a WorldModel, got {type(world_model).__name__}")
        self.world_model = world_model
        self.dtype = dtype
        self.align = align
        self.reward_is_model = world_model.learned_reward
        self._key: tuple | None = None
        self._buffers: dict[tuple, list[Tensor]] = {}
        self.sync()

    def _version_key(self) -> tuple:
        model = self.world_model
        tensors = _model_tensors(model.ensemble) + _model_tensors(model.reward)
        return tuple((id(t), t._version) for t in tensors)

    def is_stale(self) -> bool:
        """Whether the fp32 model changed since the copy was packed."""
        return self._version_key() != self._key

    @torch.no_grad()
    def sync(self) -> None:
        """Re-pack the ``dtype`` weights from the fp32 ensemble and reward model."""
        self.dynamics = PackedMLP(self.world_model.ensemble.net, self.dtype, self.align)
        self.reward_net = (
            PackedMLP(self.world_model.reward.net, self.dtype, self.align)
            if self.reward_is_model
            else None
        )
        self._buffers.clear()
        self._key = self._version_key()

    def _scratch(self, name, make):
        if name not in self._buffers:
            self._buffers[name] = make()
        return self._buffers[name]

    @torch.no_grad()
    def imagine(
        self,
        obs: Tensor,
        actions: Tensor,
        *,
        sample: bool = True,
        generator: torch.Generator | None = None,
    ) -> Rollout:
        """The rollout of ``obs [P, D]`` (or ``[E, P, D]``) under ``actions [P, H, A]``, no grad."""
        if self.is_stale():
            self.sync()
        ensemble = self.world_model.ensemble
        if actions.dim() != 3:
            raise ValueError(f"actions must be [P, H, A], got shape {actions.shape}")
        ensemble.check_inputs(obs, actions)
        state0 = ensemble.expand_members(obs)  # [E, P, D]
        members, trajectories, dim = state0.shape
        _, horizon, adim = actions.shape
        if actions.shape[0] != trajectories:
            raise ValueError(f"actions [P={actions.shape[0]}] vs obs [P={trajectories}]")
        device = state0.device
        net = self.dynamics
        in_mean = ensemble.input_normalizer.mean
        t_mean, t_std = ensemble.target_normalizer.mean, ensemble.target_normalizer.std
        t_scale = ensemble.target_normalizer.var.sqrt()  # unfloored, as in denormalize
        inv_std = ensemble.input_normalizer.inv_std  # 0 for an input with no spread
        shift = -in_mean * inv_std  # x_norm = x * inv_std + shift: one addcmul per step

        # First-layer inputs for all steps [H, E, P, D + A (+1) + padding], actions, constant and
        # padding filled in up front; each step only writes its normalised state into the first
        # D columns.
        k = ensemble.input_feature_dim
        x = net.input_buffer(horizon, members, trajectories, device=device)
        a_norm = torch.addcmul(shift[k:], actions.transpose(0, 1), inv_std[k:])  # [H, P, A]
        x[..., k : k + adim] = a_norm.unsqueeze(1)
        layers = self._scratch(
            ("dyn", members, trajectories), lambda: net.buffers(trajectories, device)
        )
        # The per-call blocks are kept between calls (a fresh block of a few megabytes is
        # faulted in page by page once glibc has handed the last one back to the system).
        block = ("rollout", horizon, members, trajectories, dim, device)
        states, raw, logvar, pred_mean, var = self._scratch(
            block,
            lambda: [
                torch.empty(horizon + 1, members, trajectories, dim, device=device),
                torch.empty(horizon, members, trajectories, 2 * dim, device=device),
                # [E, D, H, P]: see below
                *(torch.empty(members, dim, horizon, trajectories, device=device) for _ in "lmv"),
            ],
        )
        states[0] = state0
        noise = None
        if sample:
            # Drawn as ProbabilisticEnsemble.imagine draws it, so a shared generator state gives
            # the same noise in both backends; pre-scaled by the target scale once for all steps.
            noise = torch.randn((horizon, 1, trajectories, dim), generator=generator, device=device)
            noise.mul_(t_scale)
        max_lv, min_lv = ensemble.max_logvar, ensemble.min_logvar
        # Predictive Gaussians stored feature-major [E, D, H, P] and written through [H, E, P, D]
        # views: the information gain reduces over members and features, and with D outermost
        # every such reduction adds contiguous rows instead of 10-long strided runs.
        logvar_t = logvar.permute(2, 0, 3, 1)  # [H, E, P, D] view
        for t in range(horizon):
            state = states[t]
            torch.addcmul(shift[:k], ensemble.read(state), inv_std[:k], out=x[t, ..., :k])
            raw[t].copy_(net.forward(x[t], layers))
            mean = raw[t, ..., :dim]
            lv = max_lv - F.softplus(max_lv - raw[t, ..., dim:])
            lv_t = torch.add(min_lv, F.softplus(lv - min_lv), out=logvar_t[t])
            # o_t+1 = o_t + m_delta + s_delta * (mu + sigma * eps)
            nxt = torch.addcmul(state + t_mean, mean, t_scale, out=states[t + 1])
            if noise is not None:
                nxt.addcmul_(lv_t.mul(0.5).exp_(), noise[t])
            ensemble.derive_(nxt)
        # Each member's predictive mean of (o_t+1 - m) / s, o_t / s + delta_n.
        pred_mean_t = pred_mean.permute(2, 0, 3, 1)  # [H, E, P, D] view
        torch.div(states[:-1], t_std, out=pred_mean_t).add_(raw[..., :dim])
        torch.exp(logvar, out=var)
        act = actions.transpose(0, 1).unsqueeze(1).expand(-1, members, -1, -1)  # [H, E, P, A]
        reward = self._reward(states, act)  # [H, E, P]
        termination = None
        if self.world_model.termination is not None:
            # The termination head runs unpacked, in fp32: a classifier of where episodes end
            # is not the planner's hot path, and its copy would be one more to keep in sync.
            termination = self.world_model.termination(states[:-1], act, states[1:])
            termination = termination.permute(1, 2, 0)  # [H, E, P] -> [E, P, H]
        # The normalised inputs of steps 0..H-1 are in x already; the last state apart.
        last = torch.addcmul(shift[:k], ensemble.read(states[-1]), inv_std[:k])
        start = x[0, ..., :k]  # [E, P, k]: the plans' start, allowed on top of the data's range
        in_range = states_in_range(x[..., :k], trajectories, axis=2, start=start) & (
            states_in_range(last, trajectories, axis=1, start=start)
        )
        # Views in the rollout's axis order: [H(+1), E, P, D] -> [E, P, H(+1), D] and
        # [E, D, H, P] -> [E, P, H, D].
        return Rollout(
            states=states.permute(1, 2, 0, 3),
            delta_mean=raw[..., :dim].permute(1, 2, 0, 3),
            log_var=logvar.permute(0, 3, 2, 1),
            mean=pred_mean.permute(0, 3, 2, 1),
            var=var.permute(0, 3, 2, 1),
            reward=reward.permute(1, 2, 0),
            changing=ensemble.changing_features,
            in_range=in_range,
            termination=termination,
        )

    def _reward(self, states: Tensor, act: Tensor) -> Tensor:
        """Reward ``[H, E, P]`` of the imagined transitions in ``states [H+1, E, P, D]``.

        ``act`` is ``[H, E, P, A]``: each member's view of the plans' actions.
        """
        horizon, members, trajectories, _ = states[1:].shape
        if not self.reward_is_model:
            return self.world_model.reward_of(states[:-1], act, states[1:])
        model, net = self.world_model.reward, self.reward_net
        if model.input_dims is not None:
            states = states[..., model.input_dims]
        norm = model.input_normalizer
        inv_std = norm.inv_std
        shift = -norm.mean * inv_std
        rows = horizon * members * trajectories
        device = states.device
        # The read inputs, normalised in fp32 into one reused contiguous block, then cast once
        # into the padded dtype buffer: an addcmul straight into the strided bf16 columns ran
        # as a compute plus a converting copy per block, and a fresh block (torch.cat) paid its
        # page faults on every call.
        inputs = self._scratch(
            ("rew-fp32", horizon, members, trajectories),
            lambda: [torch.empty(horizon, members, trajectories, net.in_features, device=device)],
        )[0]
        parts = {"obs": states[:-1], "action": act, "next_obs": states[1:]}
        start = 0
        for name, width in model.input_widths().items():
            cols = slice(start, start + width)
            torch.addcmul(shift[cols], parts[name], inv_std[cols], out=inputs[..., cols])
            start += width
        x = self._scratch(("rew-in", rows), lambda: [net.input_buffer(1, rows, device=device)])[0]
        x.view(horizon, members, trajectories, -1)[..., : net.in_features].copy_(inputs)
        out = torch.empty(rows, device=device)
        chunk = REWARD_CHUNK_ROWS_BF16
        layers = self._scratch(("rew", chunk), lambda: net.buffers(chunk, device))
        for start in range(0, rows, chunk):
            stop = min(start + chunk, rows)
            bufs = layers if stop - start == chunk else net.buffers(stop - start, device)
            out[start:stop] = net.forward(x[:, start:stop], bufs)[0, :, 0]
        reward = model.target_normalizer.denormalize(out.unsqueeze(-1))[..., 0]
        return reward.view(horizon, members, trajectories)

    def imagine_flops(self, num_trajectories: int, horizon: int) -> int:
        """Matmul FLOPs of the *model* (as :meth:`WorldModel.imagine_flops` counts them)."""
        return self.world_model.imagine_flops(num_trajectories, horizon)
