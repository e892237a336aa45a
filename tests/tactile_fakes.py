"""Synthetic tactile images with known answers, and a tiny Gymnasium env that emits them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

BACKGROUND = 200.0
DOT_DEPTH = 160.0
DOT_SIGMA_PX = 1.6


def marker_grid(height: int, width: int, spacing: float) -> np.ndarray:
    """Marker centres (x, y) on a regular grid, half a spacing in from the border, ``[N, 2]``."""
    xs = np.arange(spacing / 2, width, spacing)
    ys = np.arange(spacing / 2, height, spacing)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def render_markers(height: int, width: int, centres: np.ndarray, sigma: float = DOT_SIGMA_PX):
    """A grey gel image: dark Gaussian dots at sub-pixel ``centres`` on a bright background."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    image = np.full((height, width), BACKGROUND)
    for x, y in centres:
        image -= DOT_DEPTH * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
    return np.clip(image, 0, 255).round().astype(np.uint8)


def shear_field(centres: np.ndarray, amplitude, centre, radius: float) -> np.ndarray:
    """Displacement of a gel sheared by a contact: ``amplitude`` (dx, dy) at the contact centre,
    decaying as a Gaussian of ``radius`` pixels, ``[N, 2]``."""
    r2 = ((centres - np.asarray(centre)) ** 2).sum(-1, keepdims=True)
    return np.asarray(amplitude, dtype=np.float64) * np.exp(-r2 / (2 * radius**2))


def contact_depth(height: int, width: int, centre, radius: float, depth_mm: float) -> np.ndarray:
    """A spherical-cap indentation ``[H, W]`` in mm."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    r2 = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2
    return (depth_mm * np.clip(1 - r2 / radius**2, 0, None)).astype(np.float32)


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
