"""TerminalValue and its expectile TD loss: what V converges to, and how the planner uses it."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from test_planners import make_planner
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.objectives import SoftUpdate

from torchrl_airl.feef import FEEF
from torchrl_airl.modules import (
    PackedWorldModel,
    ProbabilisticEnsemble,
    RewardModel,
    Rollout,
    TerminalValue,
    WorldModel,
)
from torchrl_airl.objectives import TerminalValueLoss
from torchrl_airl.trainers import fit_terminal_value

OBS_DIM, ACTION_DIM = 10, 2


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
    updater = SoftUpdate(loss, tau=0.05)
    return fit_terminal_value(
        loss, data, optimizer=opt, target_updater=updater, steps=steps, generator=g
    )


def world_model(seed: int = 0, hidden: int = 200) -> WorldModel:
    """Ensemble and reward model with non-trivial normalisers, so the tests exercise them."""
    torch.manual_seed(seed)
    ensemble = ProbabilisticEnsemble(OBS_DIM, ACTION_DIM, hidden_size=hidden)
    reward = RewardModel(OBS_DIM, ACTION_DIM, hidden_size=hidden)
    obs = torch.randn(2000, OBS_DIM) * 3 + 1
    action = torch.rand(2000, ACTION_DIM) * 2 - 1
    next_obs = obs + 0.3 * torch.randn(2000, OBS_DIM) + 0.1 * action.sum(-1, keepdim=True)
    ensemble.update_normalizers(obs, action, next_obs)
    reward.update_normalizers(obs, action, next_obs, torch.randn(2000))
    return WorldModel(ensemble, reward)


def start_and_actions(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    obs = (torch.randn(1, OBS_DIM, generator=g) * 3 + 1).expand(400, OBS_DIM)
    return obs, torch.rand(400, 15, ACTION_DIM, generator=g) * 2 - 1


def flat_params(params) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in params.values(True, True)])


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


def test_a_bounded_value_stays_within_the_discounted_range_of_the_rewards():
    # Rewards in [-1, 2] with gamma 0.9: no discounted return lies outside [-10, 20].
    value = TerminalValue(3, hidden_size=16, discount=0.9)
    assert [b.item() for b in value.bounds()] == [0.0, 0.0]  # no reward seen yet
    obs = torch.randn(500, 3)
    value.update_normalizers(obs, torch.linspace(-1, 2, 500))
    low, high = (b.item() for b in value.bounds())
    assert low == pytest.approx(-10.0) and high == pytest.approx(20.0)
    with torch.no_grad():  # a network whose slopes leave the range far from the data
        value.net.weights[-1].normal_(0, 5.0)
    far = torch.randn(2000, 3) * 50
    with torch.no_grad():
        raw, clipped = value.unbounded(far), value(far)
    assert raw.min() < low and raw.max() > high
    assert clipped.min() >= low and clipped.max() <= high
    assert torch.equal(clipped, raw.clamp(low, high))
    value.bounded = False
    with torch.no_grad():
        assert torch.equal(value(far), raw)
    # Rewards all of one sign: the range still holds 0, the value of an episode that ends.
    value.reset_normalizers()
    value.update_normalizers(obs, torch.full((500,), 3.0))
    assert [b.item() for b in value.bounds()] == pytest.approx([0.0, 30.0])
    with pytest.raises(ValueError, match="reward"):
        value.update_normalizers(obs, torch.full((500,), float("nan")))


def test_td_brings_a_value_that_left_its_range_back_into_it():
    # A value far above every return (the drift a TD fit showed in a collapsed run): the loss
    # fits the unclipped value to clipped targets, so it has a gradient back into the range.
    torch.manual_seed(0)
    obs = torch.rand(512, 2)
    reward = obs[:, 0] - 0.5  # in [-0.5, 0.5]: returns within [-5, 5] with gamma 0.9
    value = TerminalValue(2, discount=0.9, hidden_size=32)
    data = transitions(obs, obs.roll(1, 0), reward)
    value.update_normalizers(obs, reward)
    with torch.no_grad():
        value.net.biases[-1].fill_(40.0)  # V above 100 everywhere
    with torch.no_grad():
        assert value.unbounded(obs).min() > 100
        assert value(obs).max() == value.bounds()[1]
        assert value.bounds()[1].item() == pytest.approx(reward.max().item() * 10, rel=1e-6)
    info = fit(value, data, expectile=0.5, steps=600)
    assert info["value_mean"] < 100  # the diagnostic reads the unclipped value
    with torch.no_grad():
        assert value.unbounded(obs).abs().max() <= 5.0 + 0.5


def test_fit_reads_a_replay_buffer_and_the_loss_names_missing_or_nan_inputs():
    rb = ReplayBuffer(storage=LazyTensorStorage(100))
    obs = torch.randn(50, 3)
    rb.extend(transitions(obs, obs, torch.ones(50)))
    loss = TerminalValueLoss(TerminalValue(3, hidden_size=8))
    opt = torch.optim.Adam(loss.value.parameters())
    updater = SoftUpdate(loss, tau=0.01)
    assert (
        fit_terminal_value(loss, rb, optimizer=opt, target_updater=updater, steps=3)["steps"] == 3
    )
    bad = transitions(obs, obs, torch.ones(50))
    bad["next", "reward"][0] = float("nan")
    with pytest.raises(ValueError, match="reward.*NaN"):
        loss(bad)
    with pytest.raises(ValueError, match="missing"):
        loss(bad.exclude(("next", "reward")))
    with pytest.raises(ValueError, match="expectile"):
        TerminalValueLoss(TerminalValue(3), expectile=0.3)


def test_the_target_network_is_separate_and_follows_soft_update():
    # TorchRL target parameters: target_value_net_params is its own copy of the online network;
    # a SoftUpdate (which starts the copy from the online weights when it is built) moves it
    # towards the online weights, target <- (1 - tau) target + tau online, and only then.
    torch.manual_seed(0)
    value = TerminalValue(3, hidden_size=8)
    loss = TerminalValueLoss(value)
    online, target = loss.value_net_params, loss.target_value_net_params
    for (name, p), q in zip(online.items(True, True), target.values(True, True), strict=True):
        assert p.data_ptr() != q.data_ptr(), f"target {name} shares the online storage"
        assert not q.requires_grad
    soft, hard = SoftUpdate(loss, tau=0.25), SoftUpdate(loss, tau=1.0)
    # The online parameters are the network's own: the optimiser on value.parameters() moves them.
    net = flat_params(online)
    torch.testing.assert_close(net, torch.cat([p.reshape(-1) for p in value.net.parameters()]))
    torch.testing.assert_close(flat_params(target), net)
    with torch.no_grad():
        for p in value.net.parameters():
            p.add_(torch.randn_like(p))
    moved = flat_params(online)
    assert not torch.allclose(moved, net)
    torch.testing.assert_close(flat_params(target), net)  # a step of the online net only
    soft.step()
    torch.testing.assert_close(flat_params(target), 0.75 * net + 0.25 * moved)
    torch.testing.assert_close(flat_params(online), moved)  # the online weights stay
    hard.step()
    torch.testing.assert_close(flat_params(target), moved)
    with torch.no_grad():  # and the copy stays separate after it
        for p in value.net.parameters():
            p.mul_(2.0)
    torch.testing.assert_close(flat_params(target), moved)


def test_a_fit_with_reinit_starts_from_scratch_and_its_target_with_it():
    # Fitted, V varies over the states; a reinit fit of no steps is the fresh value, constant at
    # the reward's mean / (1 - gamma) (the output layer starts at zero), its target the same
    # network; another reinit fit is the same as one from a fresh value with the same seed.
    obs = torch.randn(300, 3)
    data = transitions(obs, obs + 0.1, obs[:, 0])
    value = TerminalValue(3, hidden_size=16, discount=0.5)
    fit(value, data, 0.5, steps=200)
    assert value(obs).std() > 0.1
    loss = TerminalValueLoss(value)
    opt = torch.optim.Adam(value.parameters(), lr=1e-2)
    opt.step()  # moments to clear (no grads yet: a no-op step)
    updater = SoftUpdate(loss, tau=0.05)
    with torch.no_grad():
        for p in loss.target_value_net_params.values(True, True):
            p.add_(1.0)  # a target that differs from the online net
    fit_terminal_value(loss, data, optimizer=opt, target_updater=updater, steps=0, reinit=True)
    fresh = value(obs)
    torch.testing.assert_close(fresh, torch.full_like(fresh, obs[:, 0].mean().item() / 0.5))
    torch.testing.assert_close(
        flat_params(loss.target_value_net_params), flat_params(loss.value_net_params)
    )

    def refit(v: TerminalValue) -> torch.Tensor:
        torch.manual_seed(1)
        lv = TerminalValueLoss(v)
        o = torch.optim.Adam(v.parameters(), lr=1e-2)
        g = torch.Generator().manual_seed(1)
        before = torch.get_rng_state()
        fit_terminal_value(
            lv,
            data,
            optimizer=o,
            target_updater=SoftUpdate(lv, tau=0.05),
            steps=50,
            reinit=True,
            generator=g,
        )
        # Drawn from the fit's generator alone: a fit in a background thread does not depend
        # on what another thread draws from the global one.
        assert torch.equal(torch.get_rng_state(), before)
        return v(obs)

    torch.testing.assert_close(refit(value), refit(TerminalValue(3, hidden_size=16, discount=0.5)))


def test_the_td_target_reads_the_target_network():
    # y = r + gamma * V_target(o'): with the online output layer moved away, the loss's target
    # still comes from the target copy (zero output layer: V_target = the reward mean's constant).
    obs = torch.randn(64, 3)
    data = transitions(obs, obs + 1.0, torch.ones(64))
    value = TerminalValue(3, discount=0.5, hidden_size=8)
    value.update_normalizers(obs, reward=torch.randn(64))
    loss = TerminalValueLoss(value, expectile=0.5)
    offset, _ = value.scale()
    with torch.no_grad():
        value.net.biases[-1].fill_(3.0)  # online V = offset + 3 * scale; target unchanged
        v_online = value.unbounded(obs)  # the loss fits the unclipped value
        target = 1.0 + 0.5 * offset
    out = loss(data)
    torch.testing.assert_close(out["td_error"], (target - v_online).abs().mean())
    SoftUpdate(loss, tau=1.0).step()  # now the target bootstraps through the online weights
    out = loss(data)
    with torch.no_grad():
        target = 1.0 + 0.5 * value(obs + 1.0)
    torch.testing.assert_close(out["td_error"], (target - v_online).abs().mean())


def test_planner_heads_for_value_beyond_the_horizon():
    # Reward 0 everywhere the horizon reaches; only V(o) = o_x says that +x is better. Without
    # it the plan is arbitrary, with it the first action pushes +x to the bound.
    def planner(terminal_value):
        return make_planner(
            lambda obs, action, next_obs: torch.zeros(obs.shape[:-1]),
            FEEF(expl_scale=0.0),
            terminal_value=terminal_value,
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
    model, feef = world_model(0), FEEF(1.0, 0.01)
    obs, actions = start_and_actions(0)
    torch.manual_seed(1)
    value = TerminalValue(OBS_DIM, input_dims=[0, 3], hidden_size=32)
    value.update_normalizers(torch.randn(100, OBS_DIM), reward=torch.randn(100))
    with torch.no_grad():
        before = feef(model.imagine(obs, actions, sample=False)).extrinsic
        ref = feef(model.imagine(obs, actions, sample=False), terminal_value=value)
    assert (ref.extrinsic - before).abs().max() > 1e-3, "the terminal value changed nothing"
    rollout = PackedWorldModel(model, torch.bfloat16).imagine(obs, actions, sample=False)
    with torch.no_grad():
        got = feef(rollout, terminal_value=value)
    for r, g in zip(ref, got, strict=True):
        assert ((g - r).abs().max() / r.abs().max()) < 0.02


def test_a_terminal_value_of_the_wrong_shape_is_named():
    model = world_model(0, hidden=32)
    obs, actions = start_and_actions(0)
    with torch.no_grad():
        rollout = model.imagine(obs, actions, sample=False)
    with pytest.raises(ValueError, match="terminal value returned"):
        FEEF()(rollout, terminal_value=lambda o: o)  # [E, P, D] instead of [E, P]


def test_value_pessimism_subtracts_the_members_spread_of_the_terminal_value():
    # V(o) = o_0 at each member's own last state: the plain FEEF adds the members' mean, a
    # pessimism kappa subtracts kappa times their (population) std, and nothing where the
    # members end in the same state.
    model = world_model(0, hidden=32)
    obs, actions = start_and_actions(0)
    with torch.no_grad():
        rollout = model.imagine(obs, actions, sample=False)
    ends = rollout.states[:, :, -1, 0]  # [E, P]
    assert ends.std(0).min() > 0, "the members should end apart"

    def value(o):
        return o[..., 0]

    terms = {
        k: FEEF(value_pessimism=k)(model.imagine(obs, actions, sample=False), terminal_value=value)
        for k in (0.0, 2.0)
    }
    no_value = FEEF()(model.imagine(obs, actions, sample=False)).extrinsic
    torch.testing.assert_close(terms[0.0].extrinsic, no_value + ends.mean(0))
    torch.testing.assert_close(
        terms[2.0].extrinsic, terms[0.0].extrinsic - 2.0 * ends.std(0, correction=0)
    )
    assert (terms[2.0].info_gain == terms[0.0].info_gain).all()

    def agreeing():
        rollout = model.imagine(obs, actions, sample=False)
        rollout.states[:] = rollout.states[:1].clone()  # every member at member 0's states
        return rollout

    torch.testing.assert_close(
        FEEF(value_pessimism=2.0)(agreeing(), terminal_value=value).extrinsic,
        FEEF()(agreeing(), terminal_value=value).extrinsic,
    )


@pytest.mark.parametrize("packed", [False, True])
def test_return_pessimism_bounds_each_members_whole_return(packed):
    # pessimism_over="return": the members' mean of (their rewards summed over the horizon plus
    # their V), less kappa times the std of that sum, not of V alone. With kappa 0 it is the
    # plain FEEF; the bound never exceeds the mean, and the gain is untouched.
    model = world_model(0, hidden=32)
    obs, actions = start_and_actions(0)

    def rollout():
        with torch.no_grad():
            if packed:
                return PackedWorldModel(model, torch.float32).imagine(obs, actions, sample=False)
            return model.imagine(obs, actions, sample=False)

    def value(o):
        return o[..., 0]

    ref = rollout()
    returns = ref.reward.sum(-1) + ref.states[:, :, -1, 0]  # [E, P]
    with torch.no_grad():
        plain = FEEF(value_pessimism=2.0)(rollout(), terminal_value=value)
        bound = FEEF(value_pessimism=2.0, pessimism_over="return")(rollout(), terminal_value=value)
        mean = FEEF(value_pessimism=0.0, pessimism_over="return")(rollout(), terminal_value=value)
        rewards_only = FEEF(value_pessimism=2.0, pessimism_over="return")(rollout())
    torch.testing.assert_close(mean.extrinsic, returns.mean(0))
    torch.testing.assert_close(
        bound.extrinsic, returns.mean(0) - 2.0 * returns.std(0, correction=0)
    )
    torch.testing.assert_close(
        rewards_only.extrinsic,
        ref.reward.sum(-1).mean(0) - 2.0 * ref.reward.sum(-1).std(0, correction=0),
    )
    assert (bound.extrinsic <= mean.extrinsic + 1e-6).all()
    # The spread of the return is not the spread of V: the two bounds differ.
    assert (bound.extrinsic - plain.extrinsic).abs().max() > 1e-3
    torch.testing.assert_close(bound.info_gain, plain.info_gain)


def test_return_pessimism_weights_each_members_steps_by_its_chance_to_run():
    # With imagined ends, each member's return is its own weighted rewards plus its weighted V.
    torch.manual_seed(0)
    reward = torch.rand(3, 4, 5)  # [E, P, H]
    ends = torch.rand(3, 4, 5) * 0.5
    states = torch.randn(3, 4, 6, 2)
    mean, var = torch.randn(3, 4, 5, 2), torch.ones(3, 4, 5, 2)

    def rollout():
        return Rollout(
            states=states.clone(),
            delta_mean=mean.clone(),
            log_var=var.log(),
            mean=mean.clone(),
            var=var.clone(),
            reward=reward.clone(),
            termination=ends.clone(),
        )

    after = torch.cumprod(1 - ends, -1)
    running = torch.cat([torch.ones_like(after[..., :1]), after[..., :-1]], -1)
    returns = (reward * running).sum(-1) + after[..., -1] * states[:, :, -1, 0]
    feef = FEEF(expl_scale=0.0, value_pessimism=1.5, pessimism_over="return")
    got = feef(rollout(), terminal_value=lambda o: o[..., 0]).extrinsic
    torch.testing.assert_close(got, returns.mean(0) - 1.5 * returns.std(0, correction=0))


def test_an_unknown_pessimism_target_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="unknown pessimism_over 'members'.*'value', 'return'"):
        FEEF(pessimism_over="members")


@pytest.mark.parametrize("kappa", [-1.0, float("nan"), float("inf")])
def test_a_negative_or_non_finite_value_pessimism_is_refused(kappa):
    with pytest.raises(ValueError, match="value_pessimism must be finite and >= 0"):
        FEEF(value_pessimism=kappa)
