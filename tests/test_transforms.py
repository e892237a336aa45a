"""Specification of TactileFeatures (TorchRL) and TactileFeaturesObservation (Gymnasium)."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tactile_fakes import FAKE_PAD_ID
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_airl.tactile import FEATURE_NAMES
from torchrl_airl.transforms import TactileFeatures
from torchrl_airl.wrappers import TactileFeaturesObservation

SHEAR_X = torch.tensor([1.0, 0.0])


def make_env(features=FEATURE_NAMES, min_sigma=0.0):
    return TransformedEnv(
        GymEnv(FAKE_PAD_ID), TactileFeatures(features=features, min_sigma=min_sigma)
    )


def make_base_env():
    return GymEnv(FAKE_PAD_ID)


def shear_steps(env, n, action=SHEAR_X, td=None):
    td = env.reset() if td is None else td
    out = []
    for _ in range(n):
        td["action"] = action.expand(*env.batch_size, 2).clone()
        td = env.step(td)
        out.append(td["next", "tactile_features"].clone())
        td = td["next"].clone()
    return out, td


class TestTactileFeaturesSpecs:
    @pytest.mark.parametrize("features", [FEATURE_NAMES, ("mu_x", "mu_y", "sigma"), ("h_x",)])
    def test_specs_of_a_single_env(self, features):
        env = make_env(features)
        check_env_specs(env)
        spec = env.observation_spec["tactile_features"]
        assert spec.shape == (len(features),) and spec.dtype == torch.float32

    def test_specs_of_a_serial_env(self):
        env = TransformedEnv(SerialEnv(2, make_base_env), TactileFeatures())
        check_env_specs(env)
        assert env.observation_spec["tactile_features"].shape == (2, 5)

    def test_specs_of_a_parallel_env_with_the_transform_in_the_workers(self):
        env = ParallelEnv(2, make_env, mp_start_method="spawn")
        try:
            check_env_specs(env)
            rollout = env.rollout(3, break_when_any_done=False)
            assert rollout["next", "tactile_features"].shape == (2, 3, 5)
        finally:
            env.close()

    def test_specs_of_a_parallel_env_with_the_transform_outside(self):
        env = TransformedEnv(
            ParallelEnv(2, make_base_env, mp_start_method="spawn"), TactileFeatures()
        )
        try:
            check_env_specs(env)
        finally:
            env.close()

    def test_a_missing_input_is_named(self):
        env = TransformedEnv(GymEnv(FAKE_PAD_ID), TactileFeatures(depth_key="gel_depth"))
        with pytest.raises(KeyError, match="gel_depth"):
            _ = env.observation_spec


class TestTactileFeaturesValues:
    def test_the_columns_follow_the_order_the_features_are_listed_in(self):
        # Depth and flow features interleaved: code indexing the observation by its own list
        # must find each feature there.
        listed = ("h_y", "sigma", "mu_x", "h_x")
        features = {}
        for order in (FEATURE_NAMES, listed):
            env = make_env(features=order)
            assert env.transform.features == order
            values = shear_steps(env, 3)[0][-1]
            features[order] = dict(zip(order, values.tolist(), strict=True))
        for name in listed:
            assert features[listed][name] == pytest.approx(features[FEATURE_NAMES][name])
        with pytest.raises(ValueError, match="repeat"):
            make_env(features=("mu_x", "mu_x"))

    def test_shear_along_x_raises_h_x_step_by_step(self):
        env = make_env()
        features, _ = shear_steps(env, 4)
        h_x = torch.stack(features)[:, 3]
        h_y = torch.stack(features)[:, 4]
        assert torch.all(h_x[1:] > h_x[:-1]), h_x
        assert torch.all(h_x > h_y)
        # The fake contact is centred: mu is the image centre, sigma its indentation sum.
        np.testing.assert_allclose(features[-1][:2], [0.5 + 0.5 / 64, 0.5 + 0.5 / 48], atol=1e-4)
        assert features[-1][2] > 0

    def test_reset_restarts_the_flow_from_the_new_reference(self):
        env = make_env()
        sheared, _ = shear_steps(env, 3)
        assert sheared[-1][3] > 0
        td = env.reset()
        np.testing.assert_array_equal(td["tactile_features"][3:], [0.0, 0.0])
        # After the reset, the same actions give the same features as the first episode.
        again, _ = shear_steps(env, 3, td=td)
        for a, b in zip(sheared, again, strict=True):
            torch.testing.assert_close(a, b)

    def test_a_partial_reset_restarts_only_the_elements_it_names(self):
        env = TransformedEnv(SerialEnv(2, make_base_env), TactileFeatures())
        features, td = shear_steps(env, 3)
        before = features[-1]
        assert torch.all(before[:, 3] > 0)
        td["_reset"] = torch.tensor([[True], [False]])
        out = env.reset(td)
        np.testing.assert_array_equal(out["tactile_features"][0, 3:], [0.0, 0.0])
        torch.testing.assert_close(out["tactile_features"][1], before[1])

    def test_nan_and_wrongly_shaped_depth_are_refused(self):
        transform = TactileFeatures(features=("sigma",))
        with pytest.raises(ValueError, match="NaN or inf"):
            transform(TensorDict({"tactile_depth": torch.full((2, 8, 8), float("nan"))}, [2]))
        with pytest.raises(ValueError, match=r"\[\*batch, H, W\]"):
            transform(TensorDict({"tactile_depth": torch.zeros(2, 8)}, [2]))

    def test_wrongly_shaped_rgb_is_refused(self):
        env = make_env(features=("h_x",))
        td = env.reset()
        with pytest.raises(ValueError, match=r"\[\*batch, H, W, 3\]"):
            env.transform._call(TensorDict({"tactile_rgb": td["tactile_rgb"][..., 0]}, []))

    def test_depth_features_on_a_replay_buffer_sample(self):
        env = make_env()
        rollout = env.rollout(5, break_when_any_done=False)
        buffer = ReplayBuffer(storage=LazyTensorStorage(10))
        buffer.extend(rollout["next"].exclude("tactile_features"))
        sample = buffer.sample(4)
        out = TactileFeatures(features=("mu_x", "mu_y", "sigma"))(sample)
        assert out["tactile_features"].shape == (4, 3)
        with pytest.raises(RuntimeError, match="inside an env"):
            TactileFeatures()(sample)


class TestGymnasiumWrapper:
    def test_passes_the_gymnasium_env_checker(self):
        check_env(
            TactileFeaturesObservation(gym.make(FAKE_PAD_ID).unwrapped), skip_render_check=True
        )

    @pytest.mark.parametrize("min_sigma", [0.0, 1e9])
    def test_gives_the_same_features_as_the_torchrl_transform(self, min_sigma):
        # min_sigma 1e9: every frame is no contact, in both.
        wrapped = TactileFeaturesObservation(gym.make(FAKE_PAD_ID), min_sigma=min_sigma)
        obs, _ = wrapped.reset(seed=0)
        gym_features = [obs["tactile_features"]]
        for _ in range(4):
            obs, *_ = wrapped.step(np.array([1.0, 0.5], np.float32))
            gym_features.append(obs["tactile_features"])
        env = make_env(min_sigma=min_sigma)
        td = env.reset()
        rl_features = [td["tactile_features"]]
        out, _ = shear_steps(env, 4, action=torch.tensor([1.0, 0.5]), td=td)
        rl_features += out
        np.testing.assert_allclose(
            np.stack(gym_features), torch.stack(rl_features).numpy(), rtol=1e-6
        )
        assert (np.stack(gym_features)[:, 2] == 0).all() == (min_sigma > 0)

    def test_drop_images_leaves_only_the_state_and_the_features(self):
        wrapped = TactileFeaturesObservation(gym.make(FAKE_PAD_ID), drop_images=True)
        obs, _ = wrapped.reset(seed=0)
        assert set(obs) == {"state", "tactile_features"}
        assert set(wrapped.observation_space.spaces) == {"state", "tactile_features"}

    def test_a_non_dict_env_or_missing_image_is_named(self):
        with pytest.raises(TypeError, match="Dict observation"):
            TactileFeaturesObservation(gym.make("Pendulum-v1"))
        with pytest.raises(KeyError, match="gel"):
            TactileFeaturesObservation(gym.make(FAKE_PAD_ID), rgb_key="gel")
