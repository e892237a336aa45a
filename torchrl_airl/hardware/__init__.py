"""The hardware path: a GelSight Mini, a robot, and the screwing task as a Gymnasium env.

It gives the paper's physical task the observation, action and reward of the simulated
``TactileAIRL/ScrewNut-v0``, so an agent runs on either without code changes:

- :mod:`~torchrl_airl.hardware.gelsight`: :class:`GelSightSource`, frames of the sensor or of a
  recording, with a no-contact reference, the depth proxy and frame-health checks;
- :mod:`~torchrl_airl.hardware.robot`: the :class:`RobotInterface` protocol, the
  :class:`RobotState` it reports, the :class:`SafetyLimits` and the robot errors;
- :mod:`~torchrl_airl.hardware.screw_env`: :class:`RealScrewEnv` and
  :func:`make_real_screw_env`;
- :mod:`~torchrl_airl.hardware.screw_task`: the task's constants, shared with ScrewNut;
- :mod:`~torchrl_airl.hardware.ros2`: :class:`Ros2ScrewRobot`, a robot over ROS 2.

Importing the package registers ``TactileAIRL/RealScrew-v0`` (entry point
:func:`make_real_screw_env`, ScrewNut's 80-step ``TimeLimit``), so that
``gym.make("torchrl_airl.hardware:TactileAIRL/RealScrew-v0", ...)`` finds it. A simulated robot
backed by ScrewNut's thread model is ``tactile_airl_envs.screw_robot`` (the library never imports
the simulated tasks). Wiring, references and limits: ``docs/hardware.md``.

Example:
    >>> import gymnasium as gym
    >>> gym.spec(REAL_SCREW_ID).max_episode_steps
    80
"""

import gymnasium as gym

from torchrl_airl.hardware.gelsight import (
    GelSightSource,
    SensorError,
    SensorWarning,
    TactileFrame,
)
from torchrl_airl.hardware.robot import (
    RobotError,
    RobotInterface,
    RobotState,
    RobotTimeoutError,
    SafetyLimits,
)
from torchrl_airl.hardware.ros2 import Ros2ScrewRobot
from torchrl_airl.hardware.screw_env import REAL_SCREW_ID, RealScrewEnv, make_real_screw_env
from torchrl_airl.hardware.screw_task import EPISODE_STEPS

__all__ = [
    "REAL_SCREW_ID",
    "GelSightSource",
    "RealScrewEnv",
    "RobotError",
    "RobotInterface",
    "RobotState",
    "RobotTimeoutError",
    "Ros2ScrewRobot",
    "SafetyLimits",
    "SensorError",
    "SensorWarning",
    "TactileFrame",
    "make_real_screw_env",
]

if REAL_SCREW_ID not in gym.registry:
    gym.register(
        id=REAL_SCREW_ID,
        entry_point="torchrl_airl.hardware.screw_env:make_real_screw_env",
        max_episode_steps=EPISODE_STEPS,
    )
