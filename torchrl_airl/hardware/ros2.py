"""An optional :class:`~torchrl_airl.hardware.RobotInterface` over ROS 2 topics and services:
:class:`Ros2ScrewRobot`. ``rclpy`` is imported when one is constructed, so the rest of the
hardware package needs no ROS 2.

Example:
    >>> robot = Ros2ScrewRobot(state_topic="/cell/state")  # doctest: +SKIP
    >>> robot.reset_to_start()  # doctest: +SKIP
    RobotState(descent_mm=0.0, angle_rad=0.0, seated=False, success=False)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from torchrl_airl.hardware.robot import RobotError, RobotState, RobotTimeoutError

__all__ = ["Ros2ScrewRobot"]

_ROS2_MISSING = (
    "Ros2ScrewRobot needs ROS 2's Python client library rclpy, which this Python cannot import. "
    "Install ROS 2 (the paper used Humble) and source it before starting Python, e.g. "
    "`source /opt/ros/humble/setup.bash`; rclpy is not installable from PyPI."
)


@dataclass
class Ros2ScrewRobot:
    """A :class:`RobotInterface` over four ROS 2 endpoints (topic and service names are args).

    The message contract, to be served by a node on the robot side (it drives the arm):

    - ``state_topic`` (``std_msgs/Float64MultiArray``, published after every motion):
      ``[descent_mm, angle_rad, seated, success]`` (flags as 0.0/1.0);
    - ``command_topic`` (``std_msgs/Float64``): a rotation increment in rad; the node turns by it,
      descends one step, and then publishes a state;
    - ``reset_service`` (``std_srvs/Trigger``): go to the start pose; answers when there;
    - ``stop_service`` (``std_srvs/Trigger``): stop and hold.

    ``send_increment`` returns when the first state message after the command arrives, or raises
    :class:`RobotTimeoutError` after ``timeout_s``.

    Raises:
        ImportError: with the steps to get ``rclpy``, when ROS 2 is not sourced.
    """

    state_topic: str = "/airl_screw/state"
    command_topic: str = "/airl_screw/rotation_increment"
    reset_service: str = "/airl_screw/reset"
    stop_service: str = "/airl_screw/stop"
    node_name: str = "torchrl_airl_screw"
    timeout_s: float = 2.0
    reset_timeout_s: float = 30.0
    _state: RobotState | None = field(default=None, init=False, repr=False)
    _count: int = field(default=0, init=False, repr=False)

    def __post_init__(self):
        try:
            import rclpy
            import rclpy.executors
            from std_msgs.msg import Float64, Float64MultiArray
            from std_srvs.srv import Trigger
        except ImportError as err:
            raise ImportError(_ROS2_MISSING) from err
        self._rclpy, self._Float64, self._Trigger = rclpy, Float64, Trigger
        self._context = rclpy.Context()
        rclpy.init(context=self._context)
        self._node = rclpy.create_node(self.node_name, context=self._context)
        self._node.create_subscription(Float64MultiArray, self.state_topic, self._on_state, 10)
        self._publisher = self._node.create_publisher(Float64, self.command_topic, 10)
        self._reset = self._node.create_client(Trigger, self.reset_service)
        self._stop = self._node.create_client(Trigger, self.stop_service)
        self._executor = rclpy.executors.SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)

    def _on_state(self, msg) -> None:
        d = list(msg.data)
        if len(d) != 4:
            self._node.get_logger().error(f"state message must have 4 values, got {len(d)}")
            return
        self._state = RobotState(float(d[0]), float(d[1]), bool(d[2]), bool(d[3]))
        self._count += 1

    def _spin_until(self, done, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise RobotTimeoutError(f"ROS 2 robot: no answer to {what} within {timeout_s} s")
            self._executor.spin_once(timeout_sec=min(remaining, 0.05))

    def _trigger(self, client, timeout_s: float, what: str) -> None:
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise RobotTimeoutError(f"ROS 2 service {what} is not available")
        future = client.call_async(self._Trigger.Request())
        self._spin_until(future.done, timeout_s, what)
        if not future.result().success:
            raise RobotError(f"ROS 2 service {what} refused: {future.result().message}")

    def read_state(self) -> RobotState:
        self._spin_until(lambda: self._state is not None, self.timeout_s, self.state_topic)
        return self._state

    def send_increment(self, rotation_rad: float) -> None:
        seen = self._count
        self._publisher.publish(self._Float64(data=float(rotation_rad)))
        self._spin_until(lambda: self._count > seen, self.timeout_s, self.command_topic)

    def reset_to_start(self) -> RobotState:
        seen = self._count
        self._trigger(self._reset, self.reset_timeout_s, self.reset_service)
        self._spin_until(lambda: self._count > seen, self.timeout_s, self.state_topic)
        return self._state

    def stop(self) -> None:
        self._trigger(self._stop, self.timeout_s, self.stop_service)

    def close(self) -> None:
        self._executor.shutdown()
        self._node.destroy_node()
        self._rclpy.shutdown(context=self._context)
