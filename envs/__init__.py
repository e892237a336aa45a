"""Simulated Tactile-AIRL tasks (installed as ``tactile_airl_envs``).

Importing the package registers the Gymnasium ids::

    import gymnasium as gym
    import tactile_airl_envs  # noqa: F401

    env = gym.make("TactileAIRL/PushBall-v0", reward_type="sparse")

``gym.make("tactile_airl_envs:TactileAIRL/PushBall-v0")`` imports the package itself.
"""

from gymnasium.envs.registration import register

from .push import EPISODE_STEPS, PushBallEnv, PushBoxEnv
from .screw import EPISODE_STEPS as SCREW_EPISODE_STEPS
from .screw import ScrewNutEnv

__all__ = ["PushBallEnv", "PushBoxEnv", "ScrewNutEnv"]

register(
    id="TactileAIRL/PushBall-v0",
    entry_point="tactile_airl_envs.push:PushBallEnv",
    max_episode_steps=EPISODE_STEPS,
)
register(
    id="TactileAIRL/PushBox-v0",
    entry_point="tactile_airl_envs.push:PushBoxEnv",
    max_episode_steps=EPISODE_STEPS,
)
register(
    id="TactileAIRL/ScrewNut-v0",
    entry_point="tactile_airl_envs.screw:ScrewNutEnv",
    max_episode_steps=SCREW_EPISODE_STEPS,
)
