"""Accuracy and cost of the information-gain estimators against a Monte Carlo ground truth.

The information gain of the FEEF is the mutual information between the ensemble member and its
prediction, for ``E`` equally weighted diagonal Gaussians: ``MI = E_c E_x~p_c[log p_c(x) - log
(1/E sum_j p_j(x))]``, in ``[0, log E]``. Each estimator of ``torchrl_airl.feef.ESTIMATORS``
measured in nats is compared with a float64 Monte Carlo estimate of it on random ensembles:
member means ``separation`` standard deviations apart along random directions, log-variances
spread by ``log_var_spread``, over a grid of separations and feature counts.

Prints ONE JSON object: per estimator the mean and max absolute error (nats), the fraction of
cases inside ``[0, log E]``, the error at large separation , the
change under a shift of every mean by 1000, and the time of one call on the planner's shapes
(``E=5``, ``N=3000`` trajectory-steps, ``D=15``), each timing the median of ``--repeats``.

Usage: ``python benchmarks/information_gain.py [--samples 20000] [--repeats 20]``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import torch

from torchrl_airl.feef import information_gain

NATS = ("bhattacharyya", "kl", "gaussian", "knn")


def monte_carlo_mi(mean: torch.Tensor, var: torch.Tensor, samples: int, generator) -> float:
    """MI of the equal-weight mixture of ``N(mean[e], var[e])`` (``[E, D]``), float64."""
    mean, var = mean.double(), var.double()
    members = mean.shape[0]
    noise = torch.randn(samples, members, mean.shape[1], generator=generator, dtype=torch.float64)
    x = mean + var.sqrt() * noise  # [S, E(source), D]
    # log N(x | mean_j, var_j) for every source e and component j: [S, E, E]
    diff = x.unsqueeze(2) - mean
    log_p = -0.5 * ((diff**2 / var) + torch.log(2 * math.pi * var)).sum(-1)
    own = log_p.diagonal(dim1=1, dim2=2)  # [S, E]
    mixture = torch.logsumexp(log_p, -1) - math.log(members)
    return (own - mixture).mean().item()


def ensembles(generator, members: int = 5):
    for dim in (1, 3, 9, 15):
        for separation in (0.0, 0.1, 0.3, 1.0, 2.0, 4.0, 10.0, 100.0):
            for spread in (0.0, 1.0):
                direction = torch.randn(members, dim, generator=generator)
                direction /= direction.norm(dim=-1, keepdim=True).clamp_min(1e-12)
                mean = separation * direction
                log_var = spread * torch.randn(members, dim, generator=generator)
                yield dim, separation, spread, mean, log_var.exp()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(0)
    errors = {name: [] for name in NATS}
    inside = {name: [] for name in NATS}
    far = {name: [] for name in NATS}
    cases = 0
    for _dim, separation, _, mean, var in ensembles(generator):
        truth = monte_carlo_mi(mean, var, args.samples, generator)
        log_e = math.log(mean.shape[0])
        cases += 1
        for name in NATS:
            kw = {"generator": torch.Generator().manual_seed(1)} if name == "knn" else {}
            value = information_gain(mean.unsqueeze(1), var.unsqueeze(1), name, **kw).item()
            errors[name].append(abs(value - truth))
            inside[name].append(-1e-6 <= value <= log_e + 1e-6)
            if separation >= 100:  # well separated: the truth is log E, or log 2 in 1-D
                far[name].append(abs(value - truth))
    shift = {}
    mean = torch.randn(5, 64, 3, generator=generator)
    var = torch.rand(5, 64, 3, generator=generator) + 0.5
    for name in NATS:
        kw = {"generator": torch.Generator().manual_seed(1)}
        base = information_gain(mean, var, name, **kw)
        moved = information_gain(
            mean + 1000.0, var, name, generator=torch.Generator().manual_seed(1)
        )
        shift[name] = (moved - base).abs().max().item()
    timing = {}
    big_mean = torch.randn(5, 3000, 15, generator=generator)
    big_var = torch.rand(5, 3000, 15, generator=generator) + 0.1
    feature_major = (
        big_mean.transpose(1, 2).contiguous().transpose(1, 2),
        big_var.transpose(1, 2).contiguous().transpose(1, 2),
    )
    for name in ("bhattacharyya", "kl", "gaussian"):
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            information_gain(*feature_major, name, workspace={})
            times.append(time.perf_counter() - start)
        timing[name] = 1e3 * statistics.median(times)
    result = {
        "cases": cases,
        "samples": args.samples,
        "mean_abs_error_nats": {k: statistics.fmean(v) for k, v in errors.items()},
        "max_abs_error_nats": {k: max(v) for k, v in errors.items()},
        "fraction_within_0_logE": {k: sum(v) / len(v) for k, v in inside.items()},
        "max_abs_error_at_separation_100_nats": {k: max(v) for k, v in far.items()},
        "change_under_shift_1000_nats": shift,
        "call_ms_E5_N3000_D15": timing,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
