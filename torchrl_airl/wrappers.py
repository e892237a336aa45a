"""Gymnasium wrappers of Tactile-AIRL, for users outside TorchRL (SB3, plain Gymnasium loops)."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from torchrl_airl.tactile import (
    FEATURE_NAMES,
    FLOW_BIN_WIDTH_PX,
    TactileFeatureExtractor,
)

__all__ = ["TactileFeaturesObservation"]

# Bounds of each feature: mu is a fraction of the image, sigma and the entropies are >= 0, the
# shear is signed.
_LOW = {"mu_x": 0.0, "mu_y": 0.0, "sigma": 0.0, "h_x": 0.0, "h_y": 0.0}
_LOW |= {"shear_x": -np.inf, "shear_y": -np.inf}
_HIGH = {"mu_x": 1.0, "mu_y": 1.0, "sigma": np.inf, "h_x": np.inf, "h_y": np.inf}
_HIGH |= {"shear_x": np.inf, "shear_y": np.inf}


class TactileFeaturesObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Adds the tactile features (mu, Sigma, H(x), H(y)) to a Dict observation.

    The same computation as :class:`torchrl_airl.transforms.TactileFeatures`, through the same
    :class:`~torchrl_airl.tactile.TactileFeatureExtractor`: the flow is measured from the gel's
    state at the last ``reset``.

    Args:
        env: an env with a ``gymnasium.spaces.Dict`` observation holding ``depth_key`` (and
            ``rgb_key`` for flow features).
        features: subset of :data:`~torchrl_airl.tactile.ALL_FEATURES`, in the order given
            (default: the paper's five, :data:`~torchrl_airl.tactile.FEATURE_NAMES`).
        depth_key, rgb_key: observation entries of the depth and RGB tactile images.
        out_key: observation entry of the features, a ``Box`` of shape ``(len(features),)``.
        drop_images: remove the image entries from the observation (smaller replay buffers).
        bin_width: histogram bin width of the flow entropy, pixels.
        min_sigma: a depth sum at or below it is no contact
            (:func:`~torchrl_airl.tactile.depth_moments`).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> class Pad(gym.Env):
        ...     observation_space = gym.spaces.Dict(
        ...         {"tactile_depth": gym.spaces.Box(0.0, 5.0, (8, 8), np.float32)}
        ...     )
        ...     action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        ...     def reset(self, *, seed=None, options=None):
        ...         return {"tactile_depth": np.ones((8, 8), np.float32)}, {}
        >>> env = TactileFeaturesObservation(Pad(), features=("mu_x", "mu_y", "sigma"))
        >>> env.reset()[0]["tactile_features"]
        array([ 0.5,  0.5, 64. ], dtype=float32)
    """

    def __init__(
        self,
        env: gym.Env,
        features: Sequence[str] = FEATURE_NAMES,
        depth_key: str = "tactile_depth",
        rgb_key: str = "tactile_rgb",
        out_key: str = "tactile_features",
        drop_images: bool = False,
        bin_width: float = FLOW_BIN_WIDTH_PX,
        min_sigma: float = 0.0,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self,
            features=features,
            depth_key=depth_key,
            rgb_key=rgb_key,
            out_key=out_key,
            drop_images=drop_images,
            bin_width=bin_width,
            min_sigma=min_sigma,
        )
        gym.ObservationWrapper.__init__(self, env)
        self.extractor = TactileFeatureExtractor(features, bin_width, min_sigma)
        self.features = self.extractor.features
        self.depth_key, self.rgb_key, self.out_key = depth_key, rgb_key, out_key
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise TypeError(
                f"TactileFeaturesObservation needs a Dict observation space, got {space}"
            )
        needed = ([depth_key] if self.extractor.needs_depth else []) + (
            [rgb_key] if self.extractor.needs_flow else []
        )
        missing = [k for k in needed if k not in space.spaces]
        if missing:
            raise KeyError(f"observation has no {missing}; it has {list(space.spaces)}")
        self._dropped = {depth_key, rgb_key} if drop_images else set()
        spaces = {k: v for k, v in space.spaces.items() if k not in self._dropped}
        spaces[out_key] = gym.spaces.Box(
            low=np.array([_LOW[f] for f in self.features], dtype=np.float32),
            high=np.array([_HIGH[f] for f in self.features], dtype=np.float32),
            dtype=np.float32,
        )
        self.observation_space = gym.spaces.Dict(spaces)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.extractor.reset(obs[self.rgb_key] if self.extractor.needs_flow else None)
        return self.observation(obs), info

    def observation(self, observation):
        features = self.extractor(
            depth=observation.get(self.depth_key),
            rgb=observation.get(self.rgb_key) if self.extractor.needs_flow else None,
        )
        out = {k: v for k, v in observation.items() if k not in self._dropped}
        out[self.out_key] = features
        return out
