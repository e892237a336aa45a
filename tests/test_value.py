"""TerminalValue and its expectile TD loss: what V converges to, and how the planner uses it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from test_imagination import make_env
from test_planners import make_planner
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_airl.feef import FEEF
from torchrl_airl.imagination import PlanningModel
from torchrl_airl.objectives import TerminalValueLoss, fit_terminal_value
from torchrl_airl.value import TerminalValue


def transitions(obs, next_obs, reward, terminated=None) -> TensorDict:
    n = obs.shape[0]
    if terminated is None:
        terminated = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(
        {
            "observation": obs,
            "next": {
                "observation": next_obs,
                "reward": reward.reshape(n, 1),
                "terminated": terminated,
            },
        },
        batch_size=[n],
    )


def fit(value, data, expectile, steps=1500, lr=3e-3, seed=0):
    torch.manual_seed(seed)
    loss = TerminalValueLoss(value, expectile=expectile)
    opt = torch.optim.Adam(value.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    return fit_terminal_value(loss, data, optimizer=opt, steps=steps, tau=0.05, generator=g)


def test_td_value_of_a_known_chain_is_its_discounted_return():
    # Each state loops on itself with reward r = x: V(x) = x / (1 - gamma), reached only by
    # bootstrapping through the target network.
    torch.manual_seed(0)
    obs = torch.rand(512, 1)
    value = TerminalValue(1, discount=0.5, hidden_size=32)
    fit(value, transitions(obs, obs, obs[:, 0]), expectile=0.5, steps=2000)
    probe = torch.linspace(0.1, 0.9, 9).unsqueeze(-1)
    torch.testing.assert_close(value(probe), 2.0 * probe[:, 0], atol=0.06, rtol=0)


@pytest.mark.parametrize("expectile", [0.5, 0.8])
def test_expectile_weights_the_better_outcome_and_terminated_does_not_bootstrap(expectile):
    # From one state, half the transitions end the task with reward 1 and half with 0: the
    # tau-expectile of {0, 1} with equal weights is tau. A bootstrap through the terminated
    # next state (whose V is tau too) would add gamma * tau.
    obs = torch.zeros(400, 1)
    reward = (torch.arange(400) % 2).float()
    terminated = torch.ones(400, 1, dtype=torch.bool)
    value = TerminalValue(1, discount=0.9, hidden_size=16)
    fit(value, transitions(obs, obs, reward, terminated), expectile=expectile, steps=800)
    assert value(torch.zeros(1, 1)).item() == pytest.approx(expectile, abs=0.05)


def test_fit_reads_a_replay_buffer_and_the_loss_names_missing_or_nan_inputs():
    rb = ReplayBuffer(storage=LazyTensorStorage(100))
    obs = torch.randn(50, 3)
    rb.extend(transitions(obs, obs, torch.ones(50)))
    loss = TerminalValueLoss(TerminalValue(3, hidden_size=8))
    opt = torch.optim.Adam(loss.value.parameters())
    assert fit_terminal_value(loss, rb, optimizer=opt, steps=3)["steps"] == 3
    bad = transitions(obs, obs, torch.ones(50))
    bad["next", "reward"][0] = float("nan")
    with pytest.raises(ValueError, match="reward.*NaN"):
        loss(bad)
    with pytest.raises(ValueError, match="missing"):
        loss(bad.exclude(("next", "reward")))
    with pytest.raises(ValueError, match="expectile"):
        TerminalValueLoss(TerminalValue(3), expectile=0.3)


def test_planner_heads_for_value_beyond_the_horizon():
    # Reward 0 everywhere the horizon reaches; only V(o) = o_x says that +x is better. Without
    # it the plan is arbitrary, with it the first action pushes +x to the bound.
    def planner(terminal_value):
        return make_planner(
            lambda obs, action, next_obs: torch.zeros(obs.shape[:-1]),
            env_kwargs={"feef": FEEF(expl_scale=0.0), "terminal_value": terminal_value},
            planning_horizon=3,
            optim_steps=6,
            precision="fp32",
        )

    obs = TensorDict({"observation": torch.zeros(2)}, [])
    out = planner(lambda o: o[..., 0])(obs.clone())
    assert out["action"][0].item() > 0.95
    # The logged extrinsic value includes V at the horizon: three steps of +1 reach x = 3.
    assert out["feef_extrinsic"].item() == pytest.approx(3.0, abs=0.1)
    assert abs(planner(None)(obs.clone())["action"][0].item()) < 0.95


def test_bf16_planning_adds_the_same_terminal_value():
    env, obs, actions = make_env(0, sample=False)
    torch.manual_seed(1)
    value = TerminalValue(env.ensemble.obs_dim, input_dims=[0, 3], hidden_size=32)
    value.update_normalizers(torch.randn(100, env.ensemble.obs_dim), reward=torch.randn(100))
    with torch.no_grad():
        before = env.imagine(obs, actions)[1]
        env.terminal_value = value
        ref = env.imagine(obs, actions)
    assert (ref[1] - before).abs().max() > 1e-3, "the terminal value changed nothing"
    got = PlanningModel(env, torch.bfloat16).imagine(obs, actions)
    for r, g in zip(ref, got, strict=True):
        assert ((g - r).abs().max() / r.abs().max()) < 0.02


def test_a_terminal_value_of_the_wrong_shape_is_named():
    env, obs, actions = make_env(0, sample=False)
    env.terminal_value = lambda o: o  # [E, P, D] instead of [E, P]
    with pytest.raises(ValueError, match="terminal value returned"):
        env.imagine(obs, actions)
