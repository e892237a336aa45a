"""A scripted pusher for the push tasks: the reference solution used by tests and figures.

Reproduces the controller of shared/notes/push-task-facts.md ("Solvability"): approach a point
behind the object on the goal-object line, push along that line, hold once the object is inside
the goal region, never push down-slope. It reads only plane positions from ``obs["state"]``.
"""

from __future__ import annotations

import numpy as np

from .push import ACTION_SCALE, BALL_RADIUS, BOX_SIDE, GOAL_X, GOAL_Y

APPROACH_GAP_M = 0.012  # free gap between pad and object at the approach point (42 mm - 30 mm)
LINE_TOLERANCE_M = 0.008  # lateral error under which the pusher stops approaching and pushes
HOLD_MARGIN_M = 0.02
# fraction of the remaining distance commanded per step: the arm lags its target by ~1.5 mm,
# a gain below 1 keeps the approach from overshooting
APPROACH_GAIN = 0.6  # hold once the object is this far inside the region's edges


# The pusher's ``object_half_size`` per task: the centre-to-face distance of its object (m).
OBJECT_HALF_SIZE = {
    "TactileAIRL/PushBall-v0": BALL_RADIUS,
    "TactileAIRL/PushBox-v0": BOX_SIDE / 2,
}


class ScriptedPusher:
    """``action = pusher(obs)``; call :meth:`reset` at the start of each episode.

    Args:
        object_half_size: distance from the object's centre to its face touching the pad (m).
        steps_per_action: env steps each action is held for (the recipes' ``action_repeat``).
            The corrections toward the approach point, the push line and the yaw are divided
            by it, so that a held action moves as far as one step's would.

    Example:
        >>> import gymnasium as gym
        >>> import tactile_airl_envs
        >>> from tactile_airl_envs.push import BALL_RADIUS
        >>> env = gym.make("TactileAIRL/PushBall-v0")
        >>> pusher = ScriptedPusher(BALL_RADIUS, steps_per_action=4)
        >>> obs, _ = env.reset(seed=0, options={"start_y": 0.36})  # a far start
        >>> done = False
        >>> while not done:
        ...     action = pusher(obs)
        ...     for _ in range(4):
        ...         obs, _, terminated, truncated, info = env.step(action)
        ...         done = terminated or truncated
        ...         if done:
        ...             break
        >>> bool(info["is_success"])
        True
    """

    def __init__(self, object_half_size: float, steps_per_action: int = 1):
        if not (isinstance(steps_per_action, int) and steps_per_action >= 1):
            raise ValueError(f"steps_per_action must be an int >= 1, got {steps_per_action!r}")
        self.steps = steps_per_action
        self.half_size = object_half_size
        self.standoff = object_half_size + APPROACH_GAP_M
        self.goal = np.array([np.mean(GOAL_X), np.mean(GOAL_Y)])
        self._pushing = False

    def reset(self) -> None:
        self._pushing = False

    def __call__(self, obs) -> np.ndarray:
        s = np.asarray(obs["state"], dtype=np.float64)
        tool, yaw, obj = s[0:2], s[2], s[6:8]
        inside = (
            GOAL_X[0] + HOLD_MARGIN_M <= obj[0] <= GOAL_X[1] - HOLD_MARGIN_M
            and GOAL_Y[0] + HOLD_MARGIN_M <= obj[1] <= GOAL_Y[1] - HOLD_MARGIN_M
        )
        to_goal = self.goal - obj
        u = to_goal / max(np.linalg.norm(to_goal), 1e-9)
        if u[0] < 0.0:  # never push down-slope: the object is past the goal, stay put
            inside = True
        perp = np.array([-u[1], u[0]])
        rel = tool - obj
        along, across = rel @ u, rel @ perp
        yaw_des = float(np.clip(np.arctan2(u[1], u[0]), -0.8, 0.8))
        # push while on the line behind the object; hysteresis keeps small drifts from
        # flipping back to the approach
        tol = LINE_TOLERANCE_M * (2.0 if self._pushing else 1.0)
        self._pushing = abs(across) < tol and along < -0.5 * self.half_size
        if inside:
            move = np.zeros(2)
        elif self._pushing:
            move = u * ACTION_SCALE[0] * 1.5 - across * perp / self.steps
        else:
            waypoint = obj - self.standoff * u
            if along > -self.half_size:
                # beside or ahead of the object: first back off down the line so as not to drag
                # it sideways
                waypoint = waypoint - 0.03 * u
            move = APPROACH_GAIN * (waypoint - tool) / self.steps
        a = np.empty(3)
        a[:2] = move / ACTION_SCALE[:2]
        a[2] = (yaw_des - yaw) / ACTION_SCALE[2] / self.steps
        return np.clip(a, -1.0, 1.0).astype(np.float32)
