"""What the screwing env asks of a robot: the :class:`RobotInterface` protocol, the
:class:`RobotState` it reports, the :class:`SafetyLimits` the env enforces on it, and the errors
of a robot call.

A simulated robot backed by ScrewNut's thread model is ``tactile_airl_envs.screw_robot``; a ROS 2
one is :class:`~torchrl_airl.hardware.Ros2ScrewRobot`.

Example:
    >>> import time
    >>> SafetyLimits(max_shear_mm=0.3).max_shear_mm
    0.3
    >>> call_with_timeout("read_state", time.sleep, 1.0, timeout_s=0.05)
    Traceback (most recent call last):
    ...
    torchrl_airl.hardware.robot.RobotTimeoutError: robot.read_state did not answer within 0.05 s
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from torchrl_airl.hardware.screw_task import MAX_ANGLE_RAD, MAX_SHEAR_MM

__all__ = [
    "RobotError",
    "RobotInterface",
    "RobotState",
    "RobotTimeoutError",
    "SafetyLimits",
    "call_with_timeout",
]


class RobotError(RuntimeError):
    """A robot call failed, or the robot is in a state the env cannot continue from."""


class RobotTimeoutError(RobotError, TimeoutError):
    """A robot call did not return within its timeout."""


@dataclass(frozen=True)
class RobotState:
    """What a screwing robot reports after each call.

    Attributes:
        descent_mm: tool descent since the start pose (mm, + down the bolt).
        angle_rad: tool rotation about the bolt axis since the start pose (rad).
        seated: the nut reached the end of the thread (ends the episode).
        success: seated and judged good by the robot side (the simulated robot: ScrewNut's
            low-shear criterion; a real cell: its own check, e.g. a wrist torque window, or
            always False, as the paper's physical runs used the dense reward only).
    """

    descent_mm: float
    angle_rad: float
    seated: bool = False
    success: bool = False


@runtime_checkable
class RobotInterface(Protocol):
    """The calls :class:`RealScrewEnv` makes to a robot; each should return within its timeout.

    The robot descends at its own fixed speed, one step per :meth:`send_increment` (ScrewNut:
    0.1 mm per step); the agent controls only the rotation.
    """

    def read_state(self) -> RobotState:
        """The current state, without moving."""
        ...

    def send_increment(self, rotation_rad: float) -> None:
        """Turn the tool by ``rotation_rad`` about the bolt axis and descend one step; block until
        the motion is done."""
        ...

    def reset_to_start(self) -> RobotState:
        """Go to the start pose (nut gripped on the first thread, no shear) and report it."""
        ...

    def stop(self) -> None:
        """Stop all motion now and hold; :meth:`reset_to_start` makes the robot usable again."""
        ...


def call_with_timeout(what: str, fn, *args, timeout_s: float):
    """``fn(*args)``, or :class:`RobotTimeoutError` after ``timeout_s`` seconds.

    Any exception of ``fn`` comes back as a :class:`RobotError` naming the call ``what``.
    """
    # A Python call cannot be interrupted: it runs in a daemon thread that is abandoned on
    # timeout (it ends whenever the call returns), so the env can stop the robot and release the
    # sensor instead of hanging with them.
    result: dict = {}

    def target():
        try:
            result["value"] = fn(*args)
        except BaseException as err:  # re-raised in the caller's thread below
            result["error"] = err

    thread = threading.Thread(target=target, name=f"robot.{what}", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise RobotTimeoutError(f"robot.{what} did not answer within {timeout_s} s")
    if "error" in result:
        err = result["error"]
        raise RobotError(f"robot.{what} failed: {type(err).__name__}: {err}") from err
    return result.get("value")


@dataclass(frozen=True)
class SafetyLimits:
    """Limits :class:`RealScrewEnv` enforces on hardware.

    Attributes:
        max_shear_mm: estimated gel shear along the descent (90th percentile of the markers'
            displacement, in mm) that stops the robot and terminates the episode; default
            ScrewNut's 0.5 mm slip limit.
        angle_limits_rad: bounds of the cumulative tool rotation; increments are clipped to stay
            inside. Default +-(4 turns): ScrewNut's 6 mm thread at its finest 1.5 mm pitch needs 4
            (:data:`~torchrl_airl.hardware.screw_task.MAX_ANGLE_RAD`).
        max_episode_s: wall-clock limit of an episode; past it the robot is stopped and the
            episode truncated.
        robot_timeout_s: limit of each ``read_state``, ``send_increment`` and ``stop`` call.
        reset_timeout_s: limit of ``reset_to_start`` (a longer motion).
    """

    max_shear_mm: float = MAX_SHEAR_MM
    angle_limits_rad: tuple[float, float] = (-MAX_ANGLE_RAD, MAX_ANGLE_RAD)
    max_episode_s: float = 120.0
    robot_timeout_s: float = 2.0
    reset_timeout_s: float = 30.0

    def __post_init__(self):
        lo, hi = self.angle_limits_rad
        if not lo < 0 < hi:
            raise ValueError(f"angle_limits_rad must satisfy low < 0 < high, got {(lo, hi)}")
        for name in ("max_shear_mm", "max_episode_s", "robot_timeout_s", "reset_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
