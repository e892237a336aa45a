"""Latency of one FEEFPlanner decision, its share of the matmul peak, and TorchRL's CEMPlanner.

Prints ONE JSON object. Stated default: E=5 members, 3 hidden layers of 200, a 2x200
reward model, 400 candidates, horizon 15, 5 CEM iterations, 40 elites, "gaussian" information
gain, a 10-D observation and 2-D action (the push task's state in the prototype), one env, one
torch thread on CPU.

Three planners are timed in interleaved rounds (one call of each per round, so a slow spell of the
shared machine hits all of them) and each number is the median over rounds:

- ``latency_ms``: one ``FEEFPlanner`` decision with ``--precision`` (default ``"auto"``, which is
  ``"bf16"`` on a CPU with AMX: candidates scored on a bfloat16 copy of the weights, recursion,
  normalisation, log-variance bounds and information gain in fp32); ``precision`` says which.
- ``latency_ms_fp32``: the same planner with ``precision="fp32"`` (candidates scored on the
  fp32 packed copy, every op fp32).
- ``latency_ms_fp32_reference_rollout``: the fp32 planner imagining with the reference rollout,
  ``WorldModel.imagine``, instead of the packed copy, and ``speedup_fp32_packing`` its ratio to
  ``latency_ms_fp32``.
- ``stock_cem_latency_ms``: ``torchrl.modules.CEMPlanner`` over an ``EnsembleModelEnv`` of the
  same model (fp32, stepped one horizon step at a time through ``_step``), same horizon,
  candidates, iterations and elites; ``speedup_vs_stock`` and ``speedup_fp32_vs_stock`` the
  ratios.
- ``model_gflop``: matmul FLOPs of the ensemble and reward model in one decision, 2 per MAC of the
  model's own layers (the bias rows that the packed bf16 weights add are not counted).
- ``matmul_peak_gflops_per_s``: best square ``torch.matmul`` FLOP/s per dtype (fp32 and bf16,
  sizes 512-2048), measured in the same run.
- ``fraction_of_peak``: ``model_gflop / latency_ms`` over the peak of the dtype the planner's
  matmuls ran in (the bf16 peak for ``"bf16"``); ``fraction_of_peak_fp32``: the fp32 planner
  over the fp32 peak.
- ``matmul_only_ms``: the packed layers that one decision of the ``--precision`` planner runs
  (the dynamics layers for every step and iteration, the reward model's row chunks: their bmm
  and in-place ReLU), timed alone in the same rounds, with no normalisation, noise,
  log-variance bound, information gain or CEM update in between;
  ``fraction_of_peak_matmul_only`` is ``model_gflop`` over that time and that dtype's peak: the
  ceiling of ``fraction_of_peak`` for this planner's matmul shapes.

Usage: ``python benchmarks/planner.py [--device cuda] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.modules import CEMPlanner

from torchrl_airl.envs import EnsembleModelEnv
from torchrl_airl.feef import DEFAULT_ESTIMATOR, DEFAULT_RESOLUTION, ESTIMATORS, FEEF
from torchrl_airl.modules import PRECISIONS, ProbabilisticEnsemble, RewardModel, WorldModel
from torchrl_airl.modules.packed import REWARD_CHUNK_ROWS_BF16
from torchrl_airl.planners import FEEFPlanner


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn, device: torch.device, repeats: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return times


def matmul_peak(device: torch.device, repeats: int, dtype=torch.float32) -> tuple[float, int]:
    """Best ``torch.matmul`` FLOP/s of ``dtype`` over a few square sizes, and that size."""
    best, best_n = 0.0, 0
    sizes = (512, 1024, 2048) if device.type == "cpu" else (4096, 8192)
    for n in sizes:
        a = torch.randn(n, n, device=device, dtype=dtype)
        b = torch.randn(n, n, device=device, dtype=dtype)
        dt = min(_time(lambda a=a, b=b: torch.matmul(a, b), device, repeats))
        flops = 2 * n**3 / dt
        if flops > best:
            best, best_n = flops, n
    return best, best_n


def _matmul_only(model, candidates: int, horizon: int, iterations: int, device: torch.device):
    """One decision's packed matmuls of ``model`` (a ``PackedWorldModel``) and nothing else."""
    model.sync()
    dyn, rew = model.dynamics, model.reward_net
    x = dyn.input_buffer(model.world_model.ensemble_size, candidates, device=device)
    dyn_out = dyn.buffers(candidates, device)
    rows = horizon * x.shape[0] * candidates
    chunks = [min(REWARD_CHUNK_ROWS_BF16, rows - s) for s in range(0, rows, REWARD_CHUNK_ROWS_BF16)]
    rew_in = {n: rew.input_buffer(1, n, device=device) for n in set(chunks)}
    rew_out = {n: rew.buffers(n, device) for n in set(chunks)}

    def run() -> None:
        for _ in range(iterations):
            for _ in range(horizon):
                dyn.forward(x, dyn_out)
            for n in chunks:
                rew.forward(rew_in[n], rew_out[n])

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stock-repeats", type=int, default=3)
    parser.add_argument("--ensemble-size", type=int, default=5)
    parser.add_argument("--hidden-size", type=int, default=200)
    parser.add_argument("--hidden-layers", type=int, default=3)
    parser.add_argument("--num-candidates", type=int, default=400)
    parser.add_argument("--planning-horizon", type=int, default=15)
    parser.add_argument("--optim-steps", type=int, default=5)
    parser.add_argument("--top-k", type=int, default=40)
    parser.add_argument("--obs-dim", type=int, default=10)
    parser.add_argument("--action-dim", type=int, default=2)
    parser.add_argument("--activation", default="relu")
    parser.add_argument("--estimator", default=DEFAULT_ESTIMATOR, choices=ESTIMATORS)
    parser.add_argument("--resolution", type=float, default=DEFAULT_RESOLUTION)
    # The AIRL recipe's planner: --obs-dim 15 --num-candidates 300 --planning-horizon 10
    # --top-k 30 --noise-beta 2, the information gain over every feature (planner.info_gain_dims
    # null; its former nine: --info-gain-dims 6 7 8 9 10 11 12 13 14).
    parser.add_argument("--info-gain-dims", type=int, nargs="*", default=None)
    parser.add_argument("--skip-stock", action="store_true")
    # The AIRL recipe's red-noise candidates (planner.noise_beta); TorchRL's CEMPlanner is white.
    parser.add_argument("--noise-beta", type=float, default=0.0)
    parser.add_argument("--precision", default="auto", choices=PRECISIONS)
    parser.add_argument("--bf16-peak", action="store_true", help="measure bf16's peak anyway")
    # Imagine with the members' aleatoric noise (the planner's default follows their means).
    parser.add_argument("--sample", action="store_true")
    args = parser.parse_args()

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda given but no GPU is available")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    ensemble = ProbabilisticEnsemble(
        args.obs_dim,
        args.action_dim,
        ensemble_size=args.ensemble_size,
        hidden_size=args.hidden_size,
        num_hidden_layers=args.hidden_layers,
        activation=args.activation,
        device=device,
    )
    reward = RewardModel(args.obs_dim, args.action_dim, activation=args.activation, device=device)
    spec = Bounded(-1.0, 1.0, shape=(args.action_dim,), device=device)
    feef = FEEF(
        reward_scale=1.0,
        expl_scale=0.01,
        estimator=args.estimator,
        info_gain_dims=args.info_gain_dims,
        resolution=args.resolution,
    )
    model = WorldModel(ensemble, reward)
    env = EnsembleModelEnv(model, feef, action_spec=spec, sample=args.sample)

    def make_planner(precision: str) -> FEEFPlanner:
        return FEEFPlanner(
            model,
            feef,
            spec,
            planning_horizon=args.planning_horizon,
            optim_steps=args.optim_steps,
            num_candidates=args.num_candidates,
            top_k=args.top_k,
            noise_beta=args.noise_beta,
            sample=args.sample,
            seed=0,
            precision=precision,
        )

    planner, planner_fp32 = make_planner(args.precision), make_planner("fp32")
    planner_reference = make_planner("fp32")
    planner_reference.backend = model  # the reference rollout, for the packing's gain
    stock = CEMPlanner(
        env, args.planning_horizon, args.optim_steps, args.num_candidates, args.top_k
    )
    td = TensorDict({"observation": torch.randn(args.obs_dim, device=device)}, [], device=device)
    start_td = env.reset(td.clone())
    contenders = {
        "ours": lambda: planner(td.clone()),
        "fp32": lambda: planner_fp32(td.clone()),
        "fp32_reference_rollout": lambda: planner_reference(td.clone()),
    }
    if not args.skip_stock:
        contenders["stock"] = lambda: stock(start_td.clone())
    contenders["matmul_only"] = _matmul_only(
        planner.backend, args.num_candidates, args.planning_horizon, args.optim_steps, device
    )
    # Interleaved rounds: the 2-core machine is shared, so a slow spell hits every contender
    # instead of one; each number is the median over rounds.
    times: dict[str, list[float]] = {name: [] for name in contenders}
    with torch.no_grad():
        for fn in contenders.values():
            fn()  # warm-up: allocations, oneDNN kernel selection
        for round_ in range(args.repeats):
            for name, fn in contenders.items():
                if name == "stock" and round_ >= args.stock_repeats:
                    continue
                times[name] += _time(fn, device, 1, warmup=0)
    latency = statistics.median(times["ours"])
    latency_fp32 = statistics.median(times["fp32"])
    flops = args.optim_steps * model.imagine_flops(args.num_candidates, args.planning_horizon)
    peaks = {
        "fp32": matmul_peak(device, args.repeats, torch.float32),
    }
    # bf16's peak only where bf16 runs: emulated bf16 matmuls (no AMX, no bf16 GPU) take minutes
    # at these sizes, for a fraction of peak that no planner here would run at.
    if planner.precision == "bf16" or args.bf16_peak:
        peaks["bf16"] = matmul_peak(device, args.repeats, torch.bfloat16)
    peak = peaks[planner.precision][0]

    result = {
        "latency_ms": 1e3 * latency,
        "latency_min_ms": 1e3 * min(times["ours"]),
        "precision": planner.precision,
        "latency_ms_fp32": 1e3 * latency_fp32,
        "model_gflop": flops / 1e9,
        "model_gflops_per_s": flops / latency / 1e9,
        "matmul_peak_gflops_per_s": {k: v[0] / 1e9 for k, v in peaks.items()},
        "matmul_peak_size": {k: v[1] for k, v in peaks.items()},
        "fraction_of_peak": flops / latency / peak,
        "fraction_of_peak_fp32": flops / latency_fp32 / peaks["fp32"][0],
        "latency_ms_fp32_reference_rollout": 1e3
        * statistics.median(times["fp32_reference_rollout"]),
        "speedup_fp32_packing": statistics.median(times["fp32_reference_rollout"]) / latency_fp32,
    }
    matmul_only = statistics.median(times["matmul_only"])
    result["matmul_only_ms"] = 1e3 * matmul_only
    result["fraction_of_peak_matmul_only"] = flops / matmul_only / peak
    if not args.skip_stock:
        stock_latency = statistics.median(times["stock"])
        result["stock_cem_latency_ms"] = 1e3 * stock_latency
        result["speedup_vs_stock"] = stock_latency / latency
        result["speedup_fp32_vs_stock"] = stock_latency / latency_fp32
    result["config"] = {
        "device": str(device),
        "threads": torch.get_num_threads(),
        "ensemble_size": args.ensemble_size,
        "hidden": [args.hidden_size] * args.hidden_layers,
        "reward_model_hidden": [200, 200],
        "candidates": args.num_candidates,
        "horizon": args.planning_horizon,
        "noise_beta": args.noise_beta,
        "sample": args.sample,
        "iterations": args.optim_steps,
        "elites": args.top_k,
        "obs_dim": args.obs_dim,
        "action_dim": args.action_dim,
        "activation": args.activation,
        "estimator": args.estimator,
        "resolution": args.resolution,
        "info_gain_dims": args.info_gain_dims,
        "torch": torch.__version__,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
