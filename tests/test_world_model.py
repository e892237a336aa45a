"""ProbabilisticEnsemble, WorldModelLoss, the fit helper and EnsembleModelEnv."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import check_env_specs
from torchrl.modules import CEMPlanner

from torchrl_airl.envs import EnsembleModelEnv
from torchrl_airl.feef import FEEF
from torchrl_airl.modules import (
    DerivedFeatures,
    PackedWorldModel,
    ProbabilisticEnsemble,
    RewardModel,
    WorldModel,
)
from torchrl_airl.objectives import WorldModelLoss
from torchrl_airl.trainers import fit_world_model, window_starts

# A known linear-Gaussian system o' = A o + B a + eps, eps ~ N(0, diag(NOISE_STD^2)).
A = torch.tensor([[0.9, 0.1], [-0.1, 0.95]])
B = torch.tensor([[0.5], [0.2]])
NOISE_STD = torch.tensor([0.05, 0.1])


def linear_gaussian_data(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(n, 2, generator=g) * 2 - 1
    action = torch.rand(n, 1, generator=g) * 2 - 1
    next_obs = obs @ A.T + action @ B.T + NOISE_STD * torch.randn(n, 2, generator=g)
    reward = -(next_obs**2).sum(-1, keepdim=True)
    return TensorDict(
        {
            "observation": obs,
            "action": action,
            "next": {"observation": next_obs, "reward": reward},
        },
        batch_size=[n],
    )


def linear_gaussian_episodes(episodes: int, length: int, seed: int = 0) -> TensorDict:
    """Consecutive transitions of the same system, ``episodes`` runs of ``length`` steps."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.rand(episodes, 2, generator=g) * 2 - 1
    rows = []
    for _ in range(length):
        action = torch.rand(episodes, 1, generator=g) * 2 - 1
        next_obs = obs @ A.T + action @ B.T + NOISE_STD * torch.randn(episodes, 2, generator=g)
        rows.append((obs, action, next_obs))
        obs = next_obs
    obs, action, next_obs = (
        torch.stack(x, 1).reshape(-1, x[0].shape[-1]) for x in zip(*rows, strict=True)
    )
    reward = -(next_obs**2).sum(-1, keepdim=True)
    return TensorDict(
        {"observation": obs, "action": action, "next": {"observation": next_obs, "reward": reward}},
        batch_size=[obs.shape[0]],
    )


@pytest.fixture(scope="module")
def fitted():
    torch.manual_seed(0)
    buffer = ReplayBuffer(storage=LazyTensorStorage(5000))
    buffer.extend(linear_gaussian_data(3000))
    model = ProbabilisticEnsemble(2, 1, ensemble_size=3, hidden_size=64, num_hidden_layers=2)
    reward_model = RewardModel(2, 1, hidden_size=64)
    loss = WorldModelLoss(model, reward_model)
    info = fit_world_model(
        loss, buffer, max_epochs=150, patience=10, generator=torch.Generator().manual_seed(0)
    )
    return model, reward_model, loss, info


def test_ensemble_recovers_linear_gaussian_system(fitted):
    model, _, _, info = fitted
    test = linear_gaussian_data(500, seed=1)
    inside = (test["observation"].abs() < 0.8).all(-1)  # away from the data's edge
    obs, action = test["observation"][inside], test["action"][inside]
    mean, var = model.predict_next(obs, action)
    true_mean = obs @ A.T + action @ B.T
    assert (mean - true_mean).abs().mean() < 0.2 * NOISE_STD.min(), "mean map not recovered"
    ratio = var.median(1).values / NOISE_STD**2  # [E, D]
    assert ((ratio > 0.75) & (ratio < 1.33)).all(), f"noise variance ratio {ratio}"
    assert info["val_nll"].shape == (3,)


def test_rollout_windows_never_cross_an_episode_end():

    data = linear_gaussian_episodes(episodes=2, length=3)  # transitions 0-2 and 3-5
    keys = WorldModelLoss(ProbabilisticEnsemble(2, 1)).tensor_keys
    usable = torch.ones(6, dtype=torch.bool)
    assert window_starts(data, 3, keys, usable).tolist() == [0, 3]
    assert window_starts(data, 2, keys, usable).tolist() == [0, 1, 3, 4]
    usable[4] = False  # held out: no window may contain it
    assert window_starts(data, 2, keys, usable).tolist() == [0, 1]


def test_a_model_trained_on_its_own_rollouts_still_recovers_the_linear_map():
    torch.manual_seed(0)
    data = linear_gaussian_episodes(episodes=150, length=20)
    model = ProbabilisticEnsemble(2, 1, ensemble_size=3, hidden_size=64, num_hidden_layers=2)
    loss = WorldModelLoss(model, rollout_steps=4)
    fit_world_model(
        loss, data, max_epochs=60, patience=10, generator=torch.Generator().manual_seed(0)
    )
    test = linear_gaussian_data(500, seed=1)
    inside = (test["observation"].abs() < 0.8).all(-1)
    obs, action = test["observation"][inside], test["action"][inside]
    mean, _ = model.predict_next(obs, action)
    true_mean = obs @ A.T + action @ B.T
    assert (mean - true_mean).abs().mean() < 0.3 * NOISE_STD.min(), "mean map not recovered"


def test_sample_weights_choose_what_the_minibatches_see():
    # Two systems in one buffer: the zero-weighted half (o' = -o) is never trained on.
    torch.manual_seed(0)
    data = linear_gaussian_data(1000)
    flipped = data[500:].clone()
    flipped["next", "observation"] = -flipped["observation"]
    data = torch.cat([data[:500], flipped])
    weights = torch.cat([torch.ones(500), torch.zeros(500)])
    model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=64, num_hidden_layers=2)
    fit_world_model(
        WorldModelLoss(model),
        data,
        max_epochs=60,
        holdout_fraction=0.0,
        sample_weights=weights,
        generator=torch.Generator().manual_seed(0),
    )
    test = linear_gaussian_data(300, seed=1)
    inside = (test["observation"].abs() < 0.8).all(-1)
    obs, action = test["observation"][inside], test["action"][inside]
    mean, _ = model.predict_next(obs, action)
    assert (mean - (obs @ A.T + action @ B.T)).abs().mean() < 0.5 * NOISE_STD.min()


def test_bad_sample_weights_raise():
    loss = WorldModelLoss(ProbabilisticEnsemble(2, 1, hidden_size=8))
    data = linear_gaussian_data(20)
    for weights, match in [
        (torch.ones(19), "19 entries for 20"),
        (torch.full((20,), -1.0), ">= 0"),
        (torch.full((20,), float("nan")), "finite"),
        (torch.zeros(20), "all zero"),
    ]:
        with pytest.raises(ValueError, match=match):
            fit_world_model(loss, data, max_epochs=1, sample_weights=weights)


def test_rollout_training_needs_consecutive_transitions():
    loss = WorldModelLoss(ProbabilisticEnsemble(2, 1, hidden_size=8), rollout_steps=3)
    with pytest.raises(ValueError, match="no 3 consecutive"):
        fit_world_model(loss, linear_gaussian_data(50), max_epochs=1)  # i.i.d. transitions
    with pytest.raises(ValueError, match=r"reads \[B, 3\] windows"):
        loss(linear_gaussian_episodes(4, 4).reshape(2, 8))
    with pytest.raises(ValueError, match="rollout_steps"):
        WorldModelLoss(ProbabilisticEnsemble(2, 1), rollout_steps=0)


def test_reward_model_uses_the_same_inputs_when_planning(fitted):
    model, reward_model, _, _ = fitted
    test = linear_gaussian_data(200, seed=2)
    pred = reward_model(test["observation"], test["action"], test["next", "observation"])
    assert (pred - test["next", "reward"][:, 0]).abs().mean() < 0.05


def test_normalisers_travel_in_the_state_dict(fitted):
    model = fitted[0]
    state = model.state_dict()
    assert {"input_normalizer.mean", "target_normalizer.var"} <= set(state)
    clone = ProbabilisticEnsemble(2, 1, ensemble_size=3, hidden_size=64, num_hidden_layers=2)
    clone.load_state_dict(state)
    obs, action = torch.randn(5, 2), torch.randn(5, 1)
    torch.testing.assert_close(clone.predict_next(obs, action), model.predict_next(obs, action))


def test_logvar_is_soft_bounded():
    model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8)
    raw = torch.linspace(-100, 100, 11).reshape(1, 11, 1).expand(2, 11, 2)
    bounded = model.bound_logvar(raw)
    # Soft bounds: the lower softplus can overshoot the upper limit by log(1 + e^-(max-min)).
    assert (bounded <= model.max_logvar + 1e-3).all() and (bounded >= model.min_logvar).all()


def test_loss_keys_terms_and_bootstrap():
    model = ProbabilisticEnsemble(2, 1, ensemble_size=4, hidden_size=16)
    with torch.no_grad():  # identical members: only their data can make them differ
        for p in model.parameters():
            p.copy_(p[:1].expand_as(p))
    data = linear_gaussian_data(64)
    loss = WorldModelLoss(model, RewardModel(2, 1, hidden_size=16), bootstrap=False)
    out = loss(data)
    assert {"loss_dynamics", "loss_logvar_bounds", "loss_reward"} <= set(out.keys())
    for key in ("mse_dynamics", "disagreement", "logvar_mean"):
        assert not out[key].requires_grad
    same = loss.dynamics_nll(data)[0]
    torch.testing.assert_close(same, same[:1].expand(4))
    loss.bootstrap = True
    loss.generator = torch.Generator().manual_seed(0)
    boot = loss.dynamics_nll(data)[0]
    assert boot.unique().numel() == 4, "each member must see its own bootstrap"

    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(observations="obs")
    renamed = data.clone()
    renamed.rename_key_("observation", "pos")
    loss.set_keys(observation="pos")
    assert torch.isfinite(loss(renamed)["loss_dynamics"])
    with pytest.raises(ValueError, match="missing"):
        loss(data)


def test_loss_rejects_nan_and_bad_shapes():
    loss = WorldModelLoss(ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8))
    data = linear_gaussian_data(8)
    bad = data.clone()
    bad["action"][0] = float("nan")
    with pytest.raises(ValueError, match="action.*NaN"):
        loss(bad)
    bad = data.clone()
    bad["observation"] = torch.zeros(8, 3)
    bad["next", "observation"] = torch.zeros(8, 3)
    with pytest.raises(ValueError, match="obs"):
        loss(bad)


def test_loss_names_the_bad_key_before_it_reaches_the_model():
    loss = WorldModelLoss(
        ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8),
        RewardModel(2, 1, hidden_size=8),
    )
    data = linear_gaussian_data(8)
    bad = data.clone()
    bad["next", "observation"][3, 0] = float("inf")  # a simulator blow-up
    with pytest.raises(ValueError, match=r"next_observation.*contains inf"):
        loss(bad)
    with pytest.raises(ValueError, match=r"next_observation.*contains inf"):
        fit_world_model(loss, bad, max_epochs=1)
    with pytest.raises(ValueError, match=r"observation.*float64.*DoubleToFloat"):
        loss(data.double())
    bad = data.clone()
    bad["next", "reward"] = torch.zeros(8, 2)
    with pytest.raises(ValueError, match="one value per transition"):
        loss(bad)
    with pytest.raises(ValueError, match="no transitions"):
        loss(data[:0])
    with pytest.raises(ValueError, match="no transitions"):
        fit_world_model(loss, data[:0])


def test_an_infinite_transition_never_reaches_the_normalisers():
    model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8)
    obs = torch.zeros(4, 2)
    with pytest.raises(ValueError, match="next_obs contains inf"):
        model.update_normalizers(obs, torch.zeros(4, 1), torch.full((4, 2), float("inf")))
    assert torch.isfinite(model.target_normalizer.mean).all()


def test_models_and_planner_pickle_for_multiprocess_collectors():
    import pickle

    from torchrl_airl.planners import FEEFPlanner

    model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8, activation="silu")
    world_model = WorldModel(model, RewardModel(2, 1, hidden_size=8))
    planner = FEEFPlanner(
        world_model,
        FEEF(),
        Bounded(-1.0, 1.0, (1,)),
        planning_horizon=2,
        optim_steps=1,
        num_candidates=4,
        top_k=2,
    )
    copy = pickle.loads(pickle.dumps(model))
    x, a = torch.randn(3, 2), torch.randn(3, 1)
    torch.testing.assert_close(copy(x, a), model(x, a))
    pickle.loads(pickle.dumps(planner))


def test_model_env_takes_a_batched_envs_action_spec_and_builds_no_graph():
    model = WorldModel(
        ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8),
        RewardModel(2, 1, hidden_size=8),
    )
    env = EnsembleModelEnv(model, action_spec=Bounded(-1.0, 2.0, shape=(3, 1)))
    assert env.action_spec.shape == (1,) and env.action_spec.space.high.item() == 2.0
    stepped = env.step(
        env.reset(TensorDict({"observation": torch.zeros(4, 2)}, [4])).set(
            "action", torch.zeros(4, 1)
        )
    )
    assert not stepped["next", "reward"].requires_grad
    assert not stepped["next", "observation"].requires_grad
    uneven = Bounded(torch.tensor([[-1.0], [-2.0]]), torch.ones(2, 1), shape=(2, 1))
    with pytest.raises(ValueError, match="bounds that differ"):
        EnsembleModelEnv(model, action_spec=uneven)
    with pytest.raises(ValueError, match="empty batch"):
        EnsembleModelEnv(model, action_spec=Bounded(-1.0, 1.0, (0, 1)))
    with pytest.raises(ValueError, match="info_gain_dims.*beyond"):
        EnsembleModelEnv(model, FEEF(info_gain_dims=[0, 5]), action_spec=Bounded(-1.0, 1.0, (1,)))
    with pytest.raises(ValueError, match="Bounded"):
        EnsembleModelEnv(model, action_spec=None)


def test_fit_stops_early_and_reinit_resets_weights():
    data = linear_gaussian_data(400)
    model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=16)
    loss = WorldModelLoss(model)
    g = torch.Generator().manual_seed(0)
    info = fit_world_model(
        loss, data, max_epochs=500, patience=2, min_improvement=0.05, generator=g
    )
    assert info["epochs"] < 500
    trained = model.net.weights[0].detach().clone()
    fit_world_model(loss, data, max_epochs=0, reinit=True, generator=g)
    assert not torch.allclose(trained, model.net.weights[0])


def test_stock_cem_planner_plans_on_ensemble_model_env():
    model = WorldModel(
        ProbabilisticEnsemble(2, 1, ensemble_size=3, hidden_size=16),
        lambda obs, action, next_obs: -(next_obs**2).sum(-1),
    )
    feef = FEEF(reward_scale=1.0, expl_scale=0.5)
    env = EnsembleModelEnv(model, feef, action_spec=Bounded(-1.0, 1.0, shape=(1,)), sample=False)
    start = env.reset(TensorDict({"observation": torch.ones(4, 2)}, [4]))
    planner = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=16, top_k=4)
    action = planner(start.clone())["action"]
    assert action.shape == (4, 1) and (action.abs() <= 1).all()
    rollout = env.rollout(3, planner, auto_reset=False, tensordict=start.clone())
    assert rollout["next", "ensemble_observation"].shape == (4, 3, 3, 2)

    # One env step's reward is the FEEF of that one-step rollout.
    step_action = torch.full((4, 1), 0.5)
    stepped = env.step(start.clone().set("action", step_action))
    with torch.no_grad():
        value = feef(model.imagine(start["observation"], step_action.unsqueeze(1), sample=False))[0]
    torch.testing.assert_close(stepped["next", "reward"][:, 0], value)


def test_model_env_passes_torchrls_spec_check_and_draws_its_start_states():
    model = WorldModel(
        ProbabilisticEnsemble(3, 2, ensemble_size=4, hidden_size=8),
        RewardModel(3, 2, hidden_size=8),
    )
    starts = torch.randn(20, 3)
    env = EnsembleModelEnv(model, action_spec=Bounded(-1.0, 1.0, (2,)), start_states=starts)
    check_env_specs(env)
    env.set_seed(0)
    first = env.reset()["observation"]
    assert (first == starts).all(-1).any(), "a reset draws one of the given start states"
    env.set_seed(0)
    torch.testing.assert_close(env.reset()["observation"], first)

    def draw(batch_size, generator):
        return torch.full((*batch_size, 3), 7.0)

    drawn = EnsembleModelEnv(model, action_spec=Bounded(-1.0, 1.0, (2,)), start_states=draw)
    check_env_specs(drawn)
    assert (drawn.reset()["observation"] == 7.0).all()
    bare = EnsembleModelEnv(model, action_spec=Bounded(-1.0, 1.0, (2,)))
    with pytest.raises(ValueError, match="start_states"):
        bare.reset()
    with pytest.raises(ValueError, match="start_states must be"):
        EnsembleModelEnv(model, action_spec=Bounded(-1.0, 1.0, (2,)), start_states=torch.ones(3))


def test_ensemble_rejects_bad_input():
    model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=8)
    with pytest.raises(ValueError, match="action contains NaN"):
        model(torch.zeros(3, 2), torch.full((3, 1), float("nan")))
    with pytest.raises(ValueError, match="obs must end"):
        model(torch.zeros(3, 4), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="actions must be"):
        model.imagine(torch.zeros(3, 2), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="per member"):  # 3-D is [E, P, F], never guessed
        model(torch.zeros(3, 4, 2), torch.zeros(3, 4, 1))
    with pytest.raises(ValueError, match="obs contains inf"):
        model(torch.full((3, 2), float("-inf")), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="obs is torch.float64"):
        model(torch.zeros(3, 2, dtype=torch.float64), torch.zeros(3, 1))


def test_a_reward_model_with_input_dims_ignores_the_other_features():
    reward = RewardModel(4, 1, input_dims=[2], hidden_size=8)
    obs, action, next_obs = torch.randn(10, 4), torch.randn(10, 1), torch.randn(10, 4)
    other_obs, other_next = torch.randn(10, 4), torch.randn(10, 4)
    other_obs[:, 2], other_next[:, 2] = obs[:, 2], next_obs[:, 2]
    torch.testing.assert_close(reward(obs, action, next_obs), reward(other_obs, action, other_next))
    with pytest.raises(ValueError, match="input_dims"):
        RewardModel(4, 1, input_dims=[4])


def test_a_reward_model_that_reads_only_the_next_state_ignores_the_step_taken():
    reward = RewardModel(4, 2, inputs=["next_obs"], hidden_size=8)
    next_obs = torch.randn(10, 4)
    torch.testing.assert_close(
        reward(torch.randn(10, 4), torch.randn(10, 2), next_obs),
        reward(torch.randn(10, 4), torch.randn(10, 2), next_obs),
    )
    # the column order is fixed, whatever order the caller names them in
    assert RewardModel(4, 2, inputs=["next_obs", "obs"]).inputs == ("obs", "next_obs")
    for bad in ([], ["obs", "obs"], ["reward"]):
        with pytest.raises(ValueError, match="inputs must be"):
            RewardModel(4, 2, inputs=bad)


def test_an_ensemble_that_does_not_read_positions_predicts_the_same_change_anywhere():
    # Features 0 and 1 are positions the members do not read: shifting them shifts the
    # predicted next state by the same amount and leaves the predicted change alone.
    model = ProbabilisticEnsemble(4, 1, ensemble_size=3, hidden_size=16, input_dims=[2, 3])
    obs, action = torch.randn(10, 4), torch.randn(10, 1)
    moved = obs.clone()
    moved[:, :2] += torch.randn(10, 2) * 5
    mean, var = model.predict_next(obs, action)
    mean_moved, var_moved = model.predict_next(moved, action)
    torch.testing.assert_close(mean_moved - moved, mean - obs)
    torch.testing.assert_close(var_moved, var)
    states = model.imagine(moved, torch.randn(10, 4, 1), sample=False)[0]
    assert states.shape == (3, 10, 5, 4)  # all four features are predicted
    for bad in ([], [4], [1, 1]):
        with pytest.raises(ValueError, match="input_dims"):
            ProbabilisticEnsemble(4, 1, input_dims=bad)


def test_derived_features_are_checked_and_kept_in_rollout_training():
    weight = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="own columns"):
        ProbabilisticEnsemble(3, 1, derived=DerivedFeatures([0], weight[:1], torch.zeros(1)))
    with pytest.raises(ValueError, match="weight must be"):
        ProbabilisticEnsemble(3, 1, derived=DerivedFeatures([2], weight, torch.zeros(1)))
    with pytest.raises(ValueError, match="index"):
        ProbabilisticEnsemble(3, 1, derived=DerivedFeatures([3], weight[:1], torch.zeros(1)))
    # o_2 = o_0: the K-step loss rolls the members forward with it, and its gradient flows.
    derived = DerivedFeatures([2], weight[:1], torch.zeros(1))
    model = ProbabilisticEnsemble(3, 1, ensemble_size=2, hidden_size=8, derived=derived)
    state = torch.randn(4, 3)
    derived_state = model.derive(state)
    torch.testing.assert_close(derived_state[:, 2], state[:, 0])
    torch.testing.assert_close(derived_state[:, :2], state[:, :2])
    episodes = linear_gaussian_episodes(4, 10)
    obs, next_obs = episodes["observation"], episodes["next", "observation"]
    pad = lambda x: torch.cat([x, x[..., :1]], -1)  # noqa: E731
    windows = TensorDict(
        {
            "observation": pad(obs),
            "action": episodes["action"],
            "next": {"observation": pad(next_obs)},
        },
        episodes.shape,
    ).reshape(4, 10)[:, :3]  # [B, K] windows of consecutive transitions
    loss = WorldModelLoss(model, rollout_steps=3)
    loss(windows)["loss_dynamics"].backward()
    assert all(w.grad is not None for w in model.net.weights)


def test_beta_nll_gradient_of_the_mean_does_not_depend_on_the_variance():
    # nll_beta=1 weights each point by its (detached) variance: the mean then moves as under
    # MSE, whatever variance the member predicts, so a rare large change is fitted rather than
    # explained as noise.
    class FixedOutput(ProbabilisticEnsemble):
        def forward(self, obs, action):
            return self.mean_out, self.logvar_out

    data = linear_gaussian_data(32)[:32]
    grads = []
    for logvar in (-3.0, 0.0):
        model = FixedOutput(2, 1, ensemble_size=1, hidden_size=4)
        model.mean_out = torch.zeros(1, 32, 2, requires_grad=True)
        model.logvar_out = torch.full((1, 32, 2), logvar)
        WorldModelLoss(model, bootstrap=False, nll_beta=1.0)(data)["loss_dynamics"].backward()
        grads.append(model.mean_out.grad)
    torch.testing.assert_close(grads[0], grads[1])
    with pytest.raises(ValueError, match="nll_beta"):
        WorldModelLoss(model, nll_beta=2.0)


@pytest.mark.parametrize("nll_beta", [0.0, 0.5])
def test_learned_variance_still_tells_quiet_from_noisy_inputs_after_a_long_fit(nll_beta):
    # Mostly near-deterministic changes with a rare noisy region, as on the push task (the object
    # moves only on contact). Unweighted against beta-NLL's push, the bound term once pulled the
    # bounds across each other (lr 1e-2 x 3000 steps here: the bound travel of ~20 episodes of
    # the recipe), after which every input got the same log-variance.
    torch.manual_seed(0)
    n, dim = 2000, 15
    obs, action = torch.randn(n, dim), torch.rand(n, 2) * 2 - 1
    noisy = obs[:, 0] > 1.8
    std = 0.01 + 0.3 * noisy.float().unsqueeze(-1)
    next_obs = obs + 0.1 * action.sum(-1, keepdim=True) + std * torch.randn(n, dim)
    data = TensorDict(
        {"observation": obs, "action": action, "next": {"observation": next_obs}}, [n]
    )
    model = ProbabilisticEnsemble(dim, 2, ensemble_size=3, hidden_size=32)
    loss = WorldModelLoss(model, nll_beta=nll_beta)
    fit_world_model(
        loss,
        data,
        optimizer=torch.optim.Adam(loss.parameters(), lr=1e-2),
        max_steps=3000,
        max_epochs=10**6,
        patience=10**6,
        restore_best=False,
        generator=torch.Generator().manual_seed(0),
    )
    assert (model.max_logvar > model.min_logvar + 1.0).all()
    with torch.no_grad():
        logvar = model(obs, action)[1]  # [E, P, D]
    assert logvar[:, noisy].mean() > logvar[:, ~noisy].mean() + 2.0


def test_fit_can_end_on_the_last_weights_instead_of_the_best_held_out_snapshot():
    data = linear_gaussian_data(400)
    last = {}
    for restore_best in (True, False):
        torch.manual_seed(0)
        model = ProbabilisticEnsemble(2, 1, ensemble_size=2, hidden_size=16)
        loss = WorldModelLoss(model)
        optimizer = torch.optim.Adam(loss.parameters(), lr=3e-2)  # noisy: snapshots differ
        optimizer.register_step_post_hook(
            lambda *_, model=model: last.update(w=model.net.weights[0].detach().clone())
        )
        g = torch.Generator().manual_seed(0)
        fit_world_model(
            loss,
            data,
            optimizer=optimizer,
            max_epochs=20,
            patience=100,
            restore_best=restore_best,
            generator=g,
        )
        ends_on_last = torch.equal(model.net.weights[0], last["w"])
        assert ends_on_last == (not restore_best)


@pytest.mark.parametrize("precision", ["model env", "fp32 copy", "bf16 copy"])
def test_a_feature_that_never_changed_adds_no_information_gain(precision):
    # The touch before any contact: feature 2's change was 0 in every transition, so every
    # member imagines it unchanged, whatever its (untrained, disagreeing) output for it says.
    torch.manual_seed(0)
    ensemble = ProbabilisticEnsemble(3, 1, ensemble_size=5, hidden_size=16)
    obs = torch.randn(500, 3)
    next_obs = obs + torch.randn(500, 3) * 0.1
    next_obs[:, 2] = obs[:, 2]
    ensemble.update_normalizers(obs, torch.rand(500, 1), next_obs)
    assert ensemble.changing_features.tolist() == [True, True, False]
    start, actions = obs[:8], torch.rand(8, 4, 1) * 2 - 1

    def info_gain(feef):
        model = WorldModel(ensemble, lambda o, a, n: n[..., 0])
        if precision == "model env":
            imagine = model.imagine
        else:
            dtype = torch.float32 if precision == "fp32 copy" else torch.bfloat16
            imagine = PackedWorldModel(model, dtype).imagine
        with torch.no_grad():
            return feef(imagine(start, actions, sample=False)).info_gain

    everything, moving = info_gain(FEEF()), info_gain(FEEF(info_gain_dims=[0, 1]))
    torch.testing.assert_close(everything, moving)
    assert (info_gain(FEEF(info_gain_dims=[2])) == 0).all()
    # What the members' outputs alone would have added had the feature changed (the test's
    # reason to exist): a change of std 0.1.
    ensemble.target_normalizer.var[2] = 1e-2
    assert (info_gain(FEEF(info_gain_dims=[2], resolution=0.0)) > 0.01).all()
