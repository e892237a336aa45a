"""Render the figures of docs/envs.md into docs/img/.

    OMP_NUM_THREADS=1 .venv/bin/python docs/make_env_figures.py

For each push task: the third-person view at the start and in contact, and the tactile RGB and
depth images in contact (scripted pusher, seed 2). For ScrewNut: the view, and the tactile image
with matched rotation and without rotation (shear) after 10 steps.

    OMP_NUM_THREADS=1 .venv-tacto/bin/python docs/make_env_figures.py --tacto

writes only the TACTO backend's tactile images of the same push contacts (``*_tactile_tacto.png``,
next to the pybullet backend's); it needs the optional TACTO install (docs/envs.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np

import tactile_airl_envs  # noqa: F401
from tactile_airl_envs.push import BALL_RADIUS, BOX_SIDE
from tactile_airl_envs.screw import DESCENT_PER_STEP_MM, ROTATION_SCALE_RAD
from tactile_airl_envs.scripted import ScriptedPusher

OUT = Path(__file__).parent / "img"
TACTILE_SCALE = 4  # 64 px -> 256 px, nearest neighbour so that pixels stay visible


def save_rgb(name, rgb):
    cv2.imwrite(str(OUT / name), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))


def tactile_panel(obs):
    rgb = obs["tactile_rgb"]
    depth = obs["tactile_depth"]
    big = cv2.resize(rgb, None, fx=TACTILE_SCALE, fy=TACTILE_SCALE, interpolation=cv2.INTER_NEAREST)
    d = np.clip(depth / max(float(depth.max()), 1e-6) * 255, 0, 255).astype(np.uint8)
    d = cv2.cvtColor(cv2.applyColorMap(d, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    d = cv2.resize(d, None, fx=TACTILE_SCALE, fy=TACTILE_SCALE, interpolation=cv2.INTER_NEAREST)
    return np.concatenate([big, np.full((big.shape[0], 8, 3), 255, np.uint8), d], axis=1)


def push_figures(env_id, tag, half_size, seed=2, backend="pybullet"):
    env = gym.make(env_id, render_mode="rgb_array", tactile_backend=backend)
    pusher = ScriptedPusher(half_size)
    obs, _ = env.reset(seed=seed)
    pusher.reset()
    save_rgb(f"{tag}_start.png", env.render())
    best = None
    for _ in range(80):
        obs, _, term, trunc, info = env.step(pusher(obs))
        depth_sum = float(obs["tactile_depth"].sum())
        if best is None or depth_sum > best[0]:
            best = (depth_sum, env.render(), tactile_panel(obs))
        if term or trunc:
            break
    if backend == "tacto":
        save_rgb(f"{tag}_tactile_tacto.png", best[2])
    else:
        save_rgb(f"{tag}_contact.png", best[1])
        save_rgb(f"{tag}_tactile.png", best[2])
        save_rgb(f"{tag}_end.png", env.render())
    env.close()


def screw_figures():
    env = gym.make("TactileAIRL/ScrewNut-v0", render_mode="rgb_array")
    for name, rate in (("matched", None), ("no_rotation", 0.0)):
        env.reset(seed=0)
        for _ in range(10):
            pitch = env.unwrapped.pitch_mm
            matched = 2 * np.pi * DESCENT_PER_STEP_MM / pitch / ROTATION_SCALE_RAD
            obs, *_ = env.step(np.array([matched if rate is None else rate], np.float32))
        save_rgb(f"screw_tactile_{name}.png", tactile_panel(obs))
    save_rgb("screw_view.png", env.render())
    env.close()


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    if "--tacto" in sys.argv[1:]:
        push_figures("TactileAIRL/PushBall-v0", "pushball", BALL_RADIUS, backend="tacto")
        push_figures("TactileAIRL/PushBox-v0", "pushbox", BOX_SIDE / 2, backend="tacto")
    else:
        push_figures("TactileAIRL/PushBall-v0", "pushball", BALL_RADIUS)
        push_figures("TactileAIRL/PushBox-v0", "pushbox", BOX_SIDE / 2)
        screw_figures()
    print("\n".join(sorted(str(p) for p in OUT.glob("*.png"))))


if __name__ == "__main__":
    main()
