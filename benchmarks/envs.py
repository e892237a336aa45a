"""Throughput of the simulated tasks; prints ONE JSON object.

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/envs.py [--steps N]

- ``steps_per_s``: PushBall-v0 env steps per second with 64 x 64 tactile images, driven by the
  scripted pusher (so the pad is in contact for part of each episode), resets excluded;
  ``steps_per_s_random`` with uniform random actions (rarely in contact).
- ``contact_fraction``: share of the scripted steps that rendered the tactile camera.
- ``reset_ms``: one reset (the world is rebuilt every episode).
- ``tactile_ms``: render time of one in-contact tactile frame (depth + RGB) per available
  backend, measured on the same ball contact in the same run; ``null`` where not installed.
- ``steps_per_s_tacto``: as ``steps_per_s`` with ``tactile_backend="tacto"`` (a quarter of the
  steps); ``null`` where TACTO is not installed (docs/envs.md, "TACTO backend").
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time

import gymnasium as gym
import numpy as np

import tactile_airl_envs  # noqa: F401
from tactile_airl_envs.push import BALL_RADIUS
from tactile_airl_envs.scripted import ScriptedPusher

TARGET_STEPS_PER_S = 300  # the simulated tasks' speed target: env steps per second, one core


def run_steps(env, n_steps, policy, seed=0):
    """Env steps per second and contact fraction over ``n_steps``, resets timed apart."""
    obs, _ = env.reset(seed=seed)
    step_time = reset_time = 0.0
    resets = contacts = 0
    for _ in range(n_steps):
        t0 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(policy(obs))
        step_time += time.perf_counter() - t0
        contacts += info["in_contact"]
        if terminated or truncated:
            seed += 1
            t0 = time.perf_counter()
            obs, _ = env.reset(seed=seed)
            reset_time += time.perf_counter() - t0
            resets += 1
            if hasattr(policy, "reset"):
                policy.reset()
    return n_steps / step_time, contacts / n_steps, 1e3 * reset_time / max(resets, 1)


def tactile_ms(backend, repeats=200):
    """Time of one in-contact read of the sensor, pushing the ball until it is touched."""
    env = gym.make("TactileAIRL/PushBall-v0", tactile_backend=backend).unwrapped
    obs, _ = env.reset(seed=0)
    for _ in range(40):  # slow pushes, so that the ball does not coast off the pad
        if env._in_contact:
            break
        obs, *_ = env.step(np.array([0.3, 0.0, 0.0]))
    assert env._in_contact, "the pad never touched the ball"
    t0 = time.perf_counter()
    for _ in range(repeats):
        env._read_tactile()
    ms = 1e3 * (time.perf_counter() - t0) / repeats
    env.close()
    return ms


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args()
    env = gym.make("TactileAIRL/PushBall-v0", image_size=64)
    pusher = ScriptedPusher(BALL_RADIUS)
    run_steps(env, 200, pusher)  # warm-up
    sps, contact, reset_ms = run_steps(env, args.steps, pusher)
    rng = np.random.default_rng(0)
    sps_random, _, _ = run_steps(env, args.steps // 2, lambda _: rng.uniform(-1, 1, 3))
    env.close()
    have_tacto = importlib.util.find_spec("tacto") is not None
    sps_tacto = None
    if have_tacto:
        env = gym.make("TactileAIRL/PushBall-v0", image_size=64, tactile_backend="tacto")
        run_steps(env, 50, pusher)  # warm-up
        sps_tacto = run_steps(env, max(args.steps // 4, 1), pusher)[0]
        env.close()
    backends = {
        "pybullet": tactile_ms("pybullet"),
        "tacto": tactile_ms("tacto") if have_tacto else None,
    }
    print(
        json.dumps(
            {
                "env": "TactileAIRL/PushBall-v0",
                "image_size": [64, 64],
                "steps_per_s": round(sps, 1),
                "steps_per_s_random": round(sps_random, 1),
                "target_steps_per_s": TARGET_STEPS_PER_S,
                "contact_fraction": round(contact, 3),
                "reset_ms": round(reset_ms, 2),
                "steps_per_s_tacto": None if sps_tacto is None else round(sps_tacto, 1),
                "tactile_ms": {
                    k: (None if v is None else round(v, 3)) for k, v in backends.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
