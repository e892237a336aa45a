"""The screwing task's constants, shared by the simulated ScrewNut and the real screwing env.

``tactile_airl_envs.screw.ScrewNutEnv`` and :class:`~torchrl_airl.hardware.RealScrewEnv` both
import them from here, so that an agent trained in simulation meets the same action scale,
episode length and shear limit on hardware.

Example:
    >>> import math
    >>> MAX_SHEAR_MM  # the gel slips in the grip beyond it
    0.5
    >>> round(2 * math.pi * DESCENT_PER_STEP_MM / PITCH_RANGE_MM[0] / ROTATION_SCALE_RAD, 2)
    0.7
"""

from __future__ import annotations

import math

__all__ = [
    "DESCENT_PER_STEP_MM",
    "EPISODE_STEPS",
    "GEL_SHEAR_STIFFNESS_N_PER_MM",
    "MAX_ANGLE_RAD",
    "MAX_SHEAR_MM",
    "PITCH_RANGE_MM",
    "ROTATION_SCALE_RAD",
    "SHEAR_PERCENTILE",
    "SLIP_FORCE_N",
    "SUCCESS_SHEAR_FRACTION",
    "SUCCESS_WINDOW",
    "THREAD_LENGTH_MM",
]

# Paper, "Simulator and Physical Setting": each turn lowers the nut by one pitch, 1.5-2 mm,
# unknown to the robot.
PITCH_RANGE_MM = (1.5, 2.0)
# Fixed descent of the tool per step, and the largest rotation increment per step (action 1).
# The rotation that matches the descent, 2 pi 0.1 / pitch = 0.31-0.42 rad, is then an action
# of 0.52-0.70: inside the range, but not at its edge, so it has to be found.
DESCENT_PER_STEP_MM = 0.1
ROTATION_SCALE_RAD = 0.6
THREAD_LENGTH_MM = 6.0  # nut travel from first engagement to seated: 60 steps at the ideal rate
EPISODE_STEPS = 80
# The largest cumulative rotation the task needs: the whole thread at its finest pitch (4 turns).
MAX_ANGLE_RAD = 2 * math.pi * THREAD_LENGTH_MM / PITCH_RANGE_MM[0]
# Gel in shear: a linear spring between the tool and the gripped nut along the descent axis
# that slips once its force exceeds the grip's friction limit (stick-slip).
GEL_SHEAR_STIFFNESS_N_PER_MM = 1.0
SLIP_FORCE_N = 0.5
# Past this shear the gel slips in the grip and the nut no longer follows the tool: the state the
# real env's safety stop guards against.
MAX_SHEAR_MM = SLIP_FORCE_N / GEL_SHEAR_STIFFNESS_N_PER_MM
# Success: seated, with a mean |shear| over the last steps below this fraction of the slip limit.
SUCCESS_SHEAR_FRACTION = 0.4
SUCCESS_WINDOW = 10
# The real env reads the shear from the markers that move the most (this percentile of their
# displacement along the descent): most of the grid lies outside the nut's flat.
SHEAR_PERCENTILE = 90.0
