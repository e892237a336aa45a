"""A tiny Gymnasium env that emits synthetic tactile images (``torchrl_airl.tactile.synthetic``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from torchrl_airl.tactile.synthetic import contact_depth, marker_grid, render_markers, shear_field

__all__ = ["FAKE_PAD_ID", "FakePad"]


class FakePad(gym.Env):
    """A gel pad that the action shears: action[0] adds to the shear along x, action[1] along y.

    Observation: ``tactile_depth`` (a fixed contact once ``touching``), ``tactile_rgb`` (marker
    grid displaced by the accumulated shear), ``state`` (the accumulated shear).
    """

    metadata = {"render_modes": []}
    size = (48, 64)
    spacing = 8.0

    def __init__(self):
        h, w = self.size
        self.observation_space = gym.spaces.Dict(
            {
                "state": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "tactile_depth": gym.spaces.Box(0.0, 10.0, (h, w), np.float32),
                "tactile_rgb": gym.spaces.Box(0, 255, (h, w, 3), np.uint8),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._markers = marker_grid(h, w, self.spacing)
        self.shear = np.zeros(2)

    def _obs(self):
        h, w = self.size
        centre = (w / 2, h / 2)
        moved = self._markers + shear_field(self._markers, self.shear, centre, radius=12.0)
        grey = render_markers(h, w, moved)
        touching = np.abs(self.shear).sum() > 0
        depth = contact_depth(h, w, centre, 10.0, 1.0) if touching else np.zeros((h, w), np.float32)
        return {
            "state": self.shear.astype(np.float32),
            "tactile_depth": depth,
            "tactile_rgb": np.repeat(grey[..., None], 3, axis=-1),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.shear = np.zeros(2)
        return self._obs(), {}

    def step(self, action):
        self.shear = self.shear + np.clip(np.asarray(action, dtype=np.float64), -1, 1)
        return self._obs(), 0.0, False, False, {}


FAKE_PAD_ID = "TactileTest/FakePad-v0"
if FAKE_PAD_ID not in gym.registry:
    gym.register(FAKE_PAD_ID, entry_point=FakePad, max_episode_steps=20)
