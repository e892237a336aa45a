"""The UR5-like arm with its tactile finger: loading, inverse kinematics and position control."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pybullet as p

URDF_NAME = "ur5_tactile.urdf"
# Elbow-up configuration near the start pose; resetting from it never lands on the elbow-down
# branch that passes through the slope (shared/notes/push-task-facts.md, "IK").
ELBOW_UP_SEED = (0.0, -1.2, 1.6, -1.97, -1.5708, 0.0)
# One IK call with these settings: ~0.01 mm error, 0.12-0.32 ms (push-task-facts.md, "IK").
IK_ITERATIONS = 100
IK_RESIDUAL = 1e-5
# Motor position gain 0.3 lags the target by ~1.5 mm at full speed (push-task-facts.md).
POSITION_GAIN = 0.3
# UR5 joint torque limits (N m): 150 for the base, shoulder and elbow, 28 for the wrists.
JOINT_FORCES = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
# IK calls at reset, each seeded from the previous solution: 4 calls reached < 1 mm on the whole
# workspace grid of push-task-facts.md where one call left up to 8 mm.
RESET_IK_CALLS = 4


def asset_path(name: str) -> str:
    return str(resources.files("tactile_airl_envs.assets").joinpath(name))


class Arm:
    """A position-controlled arm whose end effector is the gel pad's surface frame."""

    def __init__(self, client: int, base_position, base_orientation=(0.0, 0.0, 0.0, 1.0)):
        self.client = client
        self.body = p.loadURDF(
            asset_path(URDF_NAME),
            basePosition=list(base_position),
            baseOrientation=list(base_orientation),
            useFixedBase=True,
            physicsClientId=client,
        )
        joints = [
            p.getJointInfo(self.body, j, physicsClientId=client) for j in range(self.num_links)
        ]
        self.joints = [j for j, info in enumerate(joints) if info[2] == p.JOINT_REVOLUTE]
        names = [info[12].decode() for info in joints]
        self.pad_link = names.index("pad")
        self.links = list(range(-1, self.num_links))

    @property
    def num_links(self) -> int:
        return p.getNumJoints(self.body, physicsClientId=self.client)

    def joint_positions(self) -> np.ndarray:
        states = p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def reset_joints(self, q) -> None:
        for j, v in zip(self.joints, q, strict=True):
            p.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        self.command(q)

    def solve_ik(self, position, orientation) -> np.ndarray:
        """IK for the pad frame, seeded from the arm's current simulated joint state.

        Seeding from the last *commanded* joints instead returned solutions 176 mm off
        (push-task-facts.md), so the seed is always the simulated state.
        """
        q = p.calculateInverseKinematics(
            self.body,
            self.pad_link,
            list(position),
            list(orientation),
            maxNumIterations=IK_ITERATIONS,
            residualThreshold=IK_RESIDUAL,
            physicsClientId=self.client,
        )
        return np.asarray(q[: len(self.joints)])

    def reset_to(self, position, orientation) -> None:
        """Teleport the arm to the pad pose, starting from the elbow-up seed."""
        self.reset_joints(ELBOW_UP_SEED)
        for _ in range(RESET_IK_CALLS):
            self.reset_joints(self.solve_ik(position, orientation))

    def command(self, q) -> None:
        p.setJointMotorControlArray(
            self.body,
            self.joints,
            p.POSITION_CONTROL,
            targetPositions=[float(v) for v in q],
            positionGains=[POSITION_GAIN] * len(self.joints),
            forces=list(JOINT_FORCES),
            physicsClientId=self.client,
        )

    def pad_pose(self, velocity: bool = False):
        """World pose of the pad surface frame (and its linear, angular velocity)."""
        s = p.getLinkState(
            self.body,
            self.pad_link,
            computeLinkVelocity=int(velocity),
            computeForwardKinematics=1,
            physicsClientId=self.client,
        )
        if velocity:
            return np.array(s[4]), np.array(s[5]), np.array(s[6]), np.array(s[7])
        return np.array(s[4]), np.array(s[5])
