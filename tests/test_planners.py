"""FEEFPlanner: optimum of a known quadratic reward on a known model, bounds, warm start, policy."""

from __future__ import annotations

import pytest
import torch
from point_mass import PointMassEnv
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.envs import InitTracker, TransformedEnv

from torchrl_airl.feef import FEEF
from torchrl_airl.modules import ProbabilisticEnsemble, WorldModel
from torchrl_airl.planners import FEEFPlanner


def known_model(members: int = 3) -> ProbabilisticEnsemble:
    """An ensemble whose members all compute exactly o' = o + a (2-D), via relu(a) - relu(-a)."""
    model = ProbabilisticEnsemble(2, 2, ensemble_size=members, hidden_size=4, num_hidden_layers=1)
    with torch.no_grad():
        for p in model.net.parameters():
            p.zero_()
        w0, w1 = model.net.weights
        # inputs [o1, o2, a1, a2]; hidden [a1, -a1, a2, -a2] before the ReLU
        w0[:, 2, 0], w0[:, 2, 1], w0[:, 3, 2], w0[:, 3, 3] = 1.0, -1.0, 1.0, -1.0
        w1[:, 0, 0], w1[:, 1, 0], w1[:, 2, 1], w1[:, 3, 1] = 1.0, -1.0, 1.0, -1.0
    return model


class QuadraticReward:
    """-||o' - goal||^2; records the most extreme action it was asked about."""

    def __init__(self, goal):
        self.goal = torch.tensor(goal)
        self.max_abs_action = 0.0

    def __call__(self, obs, action, next_obs):
        self.max_abs_action = max(self.max_abs_action, action.abs().max().item())
        return -((next_obs - self.goal) ** 2).sum(-1)


def make_planner(reward_fn, feef: FEEF | None = None, **kwargs) -> FEEFPlanner:
    """A planner on the exact ``known_model``, imagining with the members' means."""
    defaults = dict(
        planning_horizon=5,
        optim_steps=8,
        num_candidates=200,
        top_k=20,
        min_std=0.005,
        seed=0,
        sample=False,
    )
    defaults.update(kwargs)
    return FEEFPlanner(
        WorldModel(known_model(), reward_fn),
        feef if feef is not None else FEEF(reward_scale=1.0, expl_scale=1.0),
        Bounded(-1.0, 1.0, shape=(2,)),
        **defaults,
    )


def test_known_model_is_exact():
    model = known_model()
    obs, action = torch.randn(7, 2), torch.rand(7, 2) * 2 - 1
    mean, _ = model.predict_next(obs, action)
    torch.testing.assert_close(mean, (obs + action).expand(3, 7, 2))


@pytest.mark.parametrize(
    "goal, optimum, horizon",
    [
        ((0.3, -0.5), (0.3, -0.5), 5),  # reachable in one step, then stay
        # Beyond the bound in x. One step: over a longer horizon later steps can make up for
        # an error in the first y, so the first action is only weakly pinned down.
        ((3.0, 0.2), (1.0, 0.2), 1),
    ],
)
def test_planner_finds_quadratic_optimum_within_bounds(goal, optimum, horizon):
    reward = QuadraticReward(goal)
    planner = make_planner(reward, planning_horizon=horizon)
    out = planner(TensorDict({"observation": torch.zeros(2)}, []))
    torch.testing.assert_close(out["action"], torch.tensor(optimum), atol=0.05, rtol=0)
    assert reward.max_abs_action <= 1.0, "a candidate left the action bounds"
    # Identical members: the chosen plan carries no information gain, and its value is the
    # weighted sum of its logged terms.
    assert out["feef_info_gain"].abs().item() < 1e-4
    torch.testing.assert_close(out["feef_value"], out["feef_extrinsic"] + out["feef_info_gain"])


@pytest.mark.parametrize("noise_beta", [0.0, 1.0, 2.0])
def test_coloured_candidates_find_a_held_action_within_bounds(noise_beta):
    # The best plan holds one action for the whole horizon: the kind of plan (a push) that
    # coloured candidates make likely. (A plan that jumps and then stops is harder for them.)
    target, seen = torch.tensor((0.3, -0.5)), []

    def reward(obs, action, next_obs):
        seen.append(action.abs().max().item())
        return -((action - target) ** 2).sum(-1)

    planner = make_planner(reward, planning_horizon=8, noise_beta=noise_beta)
    out = planner(TensorDict({"observation": torch.zeros(2)}, []))
    torch.testing.assert_close(out["action"], target, atol=0.05, rtol=0)
    torch.testing.assert_close(planner._mean[0, :-1], target.expand(7, 2), atol=0.05, rtol=0)
    assert max(seen) <= 1.0, "a candidate left the action bounds"


def test_planner_is_seeded_and_batched():
    obs = TensorDict({"observation": torch.randn(3, 2)}, [3])
    a = make_planner(QuadraticReward((0.1, 0.1)), seed=3)(obs.clone())["action"]
    b = make_planner(QuadraticReward((0.1, 0.1)), seed=3)(obs.clone())["action"]
    assert a.shape == (3, 2)
    torch.testing.assert_close(a, b)
    assert (a.abs() <= 1.0).all()


def test_warm_start_shifts_and_resets_on_is_init():
    planner = make_planner(QuadraticReward((0.3, -0.5)))
    td = TensorDict({"observation": torch.zeros(2, 2)}, [2])
    planner(td)
    shifted = planner._mean.clone()
    # The plan's tail is kept (shifted by one), the new last step starts at the centre.
    assert shifted[:, -1].abs().max() == 0
    td["is_init"] = torch.tensor([[False], [True]])
    warm = planner._warm_start(td, torch.Size([2]))
    torch.testing.assert_close(warm[0], shifted[0])
    assert warm[1].abs().max() == 0
    # Another batch shape of as many rows is other envs: no warm start.
    assert planner._warm_start(td.reshape(1, 2), torch.Size([1, 2])).abs().max() == 0
    planner.reset()
    assert planner._warm_start(td, torch.Size([2])).abs().max() == 0


def test_bad_observations_raise():
    planner = make_planner(QuadraticReward((0.0, 0.0)))
    with pytest.raises(ValueError, match="NaN"):
        planner(TensorDict({"observation": torch.full((2,), float("nan"))}, []))
    with pytest.raises(ValueError, match="contains inf"):
        planner(TensorDict({"observation": torch.full((2,), float("inf"))}, []))
    with pytest.raises(ValueError, match="empty batch"):
        planner(TensorDict({"observation": torch.zeros(0, 2)}, [0]))
    with pytest.raises(ValueError, match="must be"):
        planner(TensorDict({"observation": torch.zeros(3)}, []))
    with pytest.raises(ValueError, match="Bounded"):
        FEEFPlanner(WorldModel(known_model(), QuadraticReward((0, 0))), FEEF(), None)


def test_planner_is_a_collector_policy():
    env = TransformedEnv(PointMassEnv(), InitTracker(), auto_unwrap=False)
    planner = FEEFPlanner(
        WorldModel(known_model(), lambda o, a, n: -((n - 1.0) ** 2).sum(-1)),
        FEEF(),
        env.action_spec,
        sample=False,
        planning_horizon=3,
        optim_steps=2,
        num_candidates=32,
        top_k=4,
        seed=0,
    )
    collector = Collector(env, planner, frames_per_batch=8, total_frames=16, max_frames_per_traj=5)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert (batch["action"].abs() <= 1.0).all()
        assert torch.isfinite(batch["feef_info_gain"]).all()
    # The policy moves towards (1, 1): x grows within a trajectory.
    first = batches[0]
    assert first["next", "observation"][3, 0] > first["observation"][0, 0]


def diverging_model(threshold: float | None) -> ProbabilisticEnsemble:
    """``known_model``, plus a change of ~1e39 * relu(a1 - threshold) (no threshold: always).

    1e39 is beyond float32 (and bf16): those imagined states are infinite.
    """
    model = ProbabilisticEnsemble(2, 2, ensemble_size=3, hidden_size=5, num_hidden_layers=1)
    exact = known_model()
    with torch.no_grad():
        for p in model.net.parameters():
            p.zero_()
        (w0, w1), (b0, _) = model.net.weights, model.net.biases
        w0[:, :, :4], w1[:, :4] = exact.net.weights[0], exact.net.weights[1]
        if threshold is None:
            b0[..., 4] = 1e19
        else:
            w0[:, 2, 4], b0[..., 4] = 1e19, -1e19 * threshold
        w1[:, 4, 0] = 1e20
    return model


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_action_sequences_on_which_the_model_diverges_are_never_chosen(precision):
    # The goal lies where the model blows up (a1 > 0.5): the plan stops short of it instead of
    # crashing on the NaN of those candidates.
    model = WorldModel(diverging_model(0.5), QuadraticReward((2.0, 0.0)))
    feef = FEEF(expl_scale=0.01)
    planner = FEEFPlanner(
        model,
        feef,
        Bounded(-1.0, 1.0, shape=(2,)),
        sample=False,
        planning_horizon=3,
        optim_steps=6,
        num_candidates=200,
        top_k=20,
        seed=0,
        precision=precision,
    )
    # Scored one by one: the diverged sequences get NaN, the others their usual value.
    a1 = torch.tensor([0.0, 0.4, 0.6, 1.0])
    actions = torch.stack([a1, torch.zeros(4)], -1).unsqueeze(1).expand(4, 3, 2).contiguous()
    with torch.no_grad():
        for imagine in (planner.backend.imagine, model.imagine):
            rollout = imagine(torch.zeros(4, 2), actions, sample=False)
            for term in feef(rollout):  # value, extrinsic, info_gain
                assert torch.isfinite(term[:2]).all() and torch.isnan(term[2:]).all()
    out = planner(TensorDict({"observation": torch.zeros(2)}, []))
    assert torch.isfinite(out["feef_value"]).all()
    assert 0.3 < out["action"][0].item() <= 0.5


def test_a_model_that_diverges_everywhere_is_named_and_the_run_goes_on():
    planner = FEEFPlanner(
        WorldModel(diverging_model(None), QuadraticReward((0.0, 0.0))),
        FEEF(),
        Bounded(-1.0, 1.0, shape=(2,)),
        sample=False,
        planning_horizon=3,
        optim_steps=2,
        num_candidates=16,
        top_k=4,
    )
    with pytest.warns(RuntimeWarning, match="every imagined rollout diverged"):
        out = planner(TensorDict({"observation": torch.zeros(2)}, []))
    assert out["feef_diverged"].item() == 1.0  # logged, and a bounded action executed
    assert out["action"].abs().max() <= 1.0


def unit_reward(obs, action, next_obs):
    return torch.ones(next_obs.shape[:-1])


def test_time_limit_scores_no_step_after_the_episodes_last_decision():
    """With ``d`` decisions left the imagined steps from ``d`` on are an end: a reward of 1
    per step and a terminal value of 10 score ``min(d, H)``, plus 10 where the episode goes on
    past the horizon; the information gain keeps only the steps within the episode."""

    def value(obs):
        return torch.full(obs.shape[:-1], 10.0)

    planner = make_planner(
        unit_reward, FEEF(expl_scale=0.0), planning_horizon=4, time_limit=20, terminal_value=value
    )
    obs, actions = (
        torch.zeros(5, 2),
        torch.rand(5, 4, 2, generator=torch.Generator().manual_seed(0)),
    )
    left = torch.tensor([9, 5, 4, 2, 1])
    terms = planner.score(obs, actions, left)
    assert terms.extrinsic.tolist() == pytest.approx([14.0, 14.0, 4.0, 2.0, 1.0])
    assert planner.score(obs, actions).extrinsic.tolist() == pytest.approx([14.0] * 5)
    gain = make_planner(unit_reward, FEEF(expl_scale=1.0), planning_horizon=4, time_limit=20)
    one = gain.score(obs, actions, torch.ones(5, dtype=torch.long)).info_gain
    assert one == pytest.approx(gain.score(obs, actions[:, :1]).info_gain, abs=1e-6)
    full = gain.score(obs, actions).info_gain
    assert (one <= full + 1e-6).all() and (one >= 0).all()


def test_time_limit_plans_for_what_is_left_of_the_episode():
    """A terminal value that pays for moving right and a reward that pays for staying: with a
    whole horizon left the plan moves right, with one decision left it stays."""

    def stay(obs, action, next_obs):
        return -(next_obs[..., 0] ** 2)

    def right(obs):
        return 100.0 * obs[..., 0]

    planner = make_planner(stay, FEEF(expl_scale=0.0), time_limit=20, terminal_value=right)
    assert planner.in_keys == ["observation", "is_init", "step_count"]
    obs = torch.zeros(1, 2)
    early = planner(TensorDict({"observation": obs, "step_count": torch.zeros(1, 1)}, [1]))
    planner.reset()
    last = planner(TensorDict({"observation": obs, "step_count": torch.full((1, 1), 19)}, [1]))
    assert early["action"][0, 0] > 0.9 and abs(last["action"][0, 0]) < 0.1
    with pytest.raises(ValueError, match="reads the decisions taken from 'step_count'"):
        planner(TensorDict({"observation": obs}, [1]))
    with pytest.raises(ValueError, match="time_limit must be None or an int >= 1, got 0"):
        make_planner(stay, time_limit=0)


def test_a_time_limited_planner_reads_torchrls_step_count_in_a_collector():
    from torchrl.envs import Compose, StepCounter

    env = TransformedEnv(PointMassEnv(), Compose(InitTracker(), StepCounter(5)))
    planner = make_planner(
        lambda o, a, n: -((n - 1.0) ** 2).sum(-1),
        planning_horizon=3,
        optim_steps=2,
        num_candidates=32,
        top_k=4,
        time_limit=5,
    )
    collector = Collector(env, planner, frames_per_batch=10, total_frames=10)
    [batch] = list(collector)
    collector.shutdown()
    assert batch["step_count"].reshape(-1).tolist() == [0, 1, 2, 3, 4] * 2
    assert torch.isfinite(batch["feef_value"]).all()
