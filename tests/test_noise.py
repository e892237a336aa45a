"""Coloured noise: unit variance at every step for any exponent, correlation that grows with it."""

from __future__ import annotations

import pytest
import torch

from torchrl_airl.planners import CEMOptimizer, colored_noise


def lag1_correlation(x: torch.Tensor) -> float:
    return ((x[:, 1:] * x[:, :-1]).mean() / x.var()).item()


@pytest.mark.parametrize("steps", [2, 9, 10, 20])
@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0, 3.0])
def test_every_step_has_unit_variance(beta, steps):
    x = colored_noise((40000, steps), beta, generator=torch.Generator().manual_seed(0))
    assert x.shape == (40000, steps)
    torch.testing.assert_close(x.mean(0), torch.zeros(steps), atol=0.03, rtol=0)
    torch.testing.assert_close(x.var(0), torch.ones(steps), atol=0.05, rtol=0)


def test_correlation_along_the_last_axis_grows_with_beta():
    g = torch.Generator().manual_seed(0)
    lags = [lag1_correlation(colored_noise((20000, 10), b, generator=g)) for b in (0, 1, 2, 3)]
    assert abs(lags[0]) < 0.02, "beta = 0 is white noise"
    assert lags[1] < lags[2] < lags[3]
    assert lags[2] > 0.6


def test_other_axes_are_independent():
    x = colored_noise((20000, 2, 10), 2.0, generator=torch.Generator().manual_seed(0))
    cross = (x[:, 0] * x[:, 1]).mean().item()
    assert abs(cross) < 0.03


def test_seeded():
    a = colored_noise((3, 8), 2.0, generator=torch.Generator().manual_seed(1))
    b = colored_noise((3, 8), 2.0, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("beta", [-1.0, float("nan"), float("inf")])
def test_bad_exponent_raises(beta):
    with pytest.raises(ValueError, match="beta"):
        colored_noise((2, 8), beta)


@pytest.mark.parametrize("beta", [-1.0, float("nan")])
def test_a_cem_with_a_bad_exponent_does_not_build(beta):
    with pytest.raises(ValueError, match="beta"):
        CEMOptimizer(num_candidates=8, top_k=2, noise_beta=beta)


def test_building_a_cem_leaves_the_global_random_stream_as_it_is():
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    CEMOptimizer(num_candidates=8, top_k=2, noise_beta=2.0)
    torch.testing.assert_close(torch.rand(3), expected)
