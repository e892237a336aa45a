"""A simulated screwing robot: ScrewNut's thread model behind ``torchrl_airl.hardware``'s protocol.

It lets the hardware path (:class:`torchrl_airl.hardware.RealScrewEnv`) run without an arm: the
robot's state (descent, angle, seated, success) comes from
:class:`~tactile_airl_envs.screw.ScrewNutEnv`, stepped with the same rotation increments; the
tactile frames come from whatever :class:`~torchrl_airl.hardware.GelSightSource` the env is given
(a recording, in the tests). The library never imports this package; this module imports the
library's protocol types and task constants only.

Example:
    >>> robot = SimulatedScrewRobot(seed=0)
    >>> robot.reset_to_start()
    RobotState(descent_mm=0.0, angle_rad=0.0, seated=False, success=False)
    >>> robot.send_increment(0.3)
    >>> state = robot.read_state()
    >>> round(state.descent_mm, 3), round(state.angle_rad, 3)
    (0.1, 0.3)
    >>> robot.close()
"""

from __future__ import annotations

import time

import numpy as np

from torchrl_airl.hardware import RobotState
from torchrl_airl.hardware.screw_task import ROTATION_SCALE_RAD

from .screw import ScrewNutEnv

__all__ = ["SimulatedScrewRobot"]

# ScrewNut renders a tactile image every step; the robot only needs its kinematics, so the
# smallest image ScrewNut accepts keeps that render cheap.
_SIM_IMAGE_SIZE = 8


class SimulatedScrewRobot:
    """A :class:`~torchrl_airl.hardware.RobotInterface` backed by ScrewNut's thread kinematics.

    Each :meth:`send_increment` is one ScrewNut step (0.1 mm descent, the given rotation); the
    pitch is drawn from ``pitch_range_mm`` at every :meth:`reset_to_start`, from the robot's own
    generator. ``seated`` is ScrewNut's termination and ``success`` its ``is_success``.

    Args:
        seed: seeds the pitch draws.
        pitch_range_mm: range of the per-episode pitch (ScrewNut's default 1.5-2.0 mm).
        latency_s: sleep before each motion returns, to rehearse a slow controller.

    Raises (from the calls):
        ValueError: an increment beyond ScrewNut's 0.6 rad per step (its actuator limit) or not
            finite.
        RuntimeError: a motion after :meth:`stop` or before :meth:`reset_to_start`.
    """

    def __init__(self, seed: int | None = None, pitch_range_mm=None, latency_s: float = 0.0):
        kwargs = {} if pitch_range_mm is None else {"pitch_range_mm": pitch_range_mm}
        self.sim = ScrewNutEnv(image_size=_SIM_IMAGE_SIZE, **kwargs)
        self._rng = np.random.default_rng(seed)
        self.latency_s = float(latency_s)
        self._state: RobotState | None = None
        self.stopped = True
        self.stop_calls = 0

    @property
    def pitch_mm(self) -> float:
        """This episode's pitch (privileged, for tests and evaluation)."""
        return self.sim.pitch_mm

    def reset_to_start(self) -> RobotState:
        _, info = self.sim.reset(seed=int(self._rng.integers(2**31)))
        self.stopped = False
        self._state = RobotState(0.0, 0.0, False, False)
        return self._state

    def send_increment(self, rotation_rad: float) -> None:
        if self.stopped:
            raise RuntimeError("robot is stopped: call reset_to_start() first")
        rotation = float(rotation_rad)
        if not np.isfinite(rotation):
            raise ValueError(f"rotation increment must be finite, got {rotation_rad}")
        if abs(rotation) > ROTATION_SCALE_RAD * (1 + 1e-6):
            raise ValueError(
                f"rotation increment {rotation:.3f} rad exceeds the simulated actuator's "
                f"{ROTATION_SCALE_RAD} rad per step"
            )
        if self.latency_s:
            time.sleep(self.latency_s)
        action = np.array([rotation / ROTATION_SCALE_RAD], dtype=np.float32)
        obs, _, terminated, _, info = self.sim.step(action)
        self._state = RobotState(
            float(info["descent_mm"]),
            float(obs["state"][1]),
            bool(terminated),
            bool(info["is_success"]),
        )

    def read_state(self) -> RobotState:
        if self._state is None:
            raise RuntimeError("robot has no state yet: call reset_to_start() first")
        return self._state

    def stop(self) -> None:
        self.stopped = True
        self.stop_calls += 1

    def close(self) -> None:
        self.stopped = True
        self.sim.close()
