"""Slope-plane coordinates shared by the push tasks.

The slope surface passes through the world origin, tilted by ``slope_deg`` about the world y axis.
Plane axes (shared/notes/push-task-facts.md): ``x`` up-slope ``(cos s, 0, sin s)``, ``y`` lateral
``(0, 1, 0)``, ``h`` along the surface normal ``(-sin s, 0, cos s)``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


class SlopeFrame:
    """Maps between world coordinates and slope-plane coordinates ``(x, y, h)``."""

    def __init__(self, slope_deg: float):
        s = np.deg2rad(slope_deg)
        self.ex = np.array([np.cos(s), 0.0, np.sin(s)])
        self.ey = np.array([0.0, 1.0, 0.0])
        self.n = np.array([-np.sin(s), 0.0, np.cos(s)])
        # Columns are the plane axes in world coordinates: world = R @ plane.
        self.R = np.stack([self.ex, self.ey, self.n], axis=1)
        self.rotation = Rotation.from_matrix(self.R)
        self.quat = self.rotation.as_quat()  # xyzw, the order PyBullet uses

    def to_world(self, x: float, y: float, h: float = 0.0) -> np.ndarray:
        return self.R @ np.array([x, y, h])

    def to_plane(self, p_world) -> np.ndarray:
        return self.R.T @ np.asarray(p_world, dtype=np.float64)

    def vec_to_plane(self, v_world) -> np.ndarray:
        return self.R.T @ np.asarray(v_world, dtype=np.float64)

    def yaw_quat(self, yaw: float) -> np.ndarray:
        """World orientation of a body lying on the slope, turned by ``yaw`` about the normal."""
        return (self.rotation * Rotation.from_euler("z", yaw)).as_quat()

    def yaw_of(self, quat_world) -> float:
        """Yaw about the slope normal of a body whose x axis lies in the plane."""
        x_axis = Rotation.from_quat(quat_world).apply([1.0, 0.0, 0.0])
        return float(np.arctan2(x_axis @ self.ey, x_axis @ self.ex))

    def pad_quat(self, yaw: float) -> np.ndarray:
        """Orientation of the pad frame (x = pad normal, z into the slope) for a given yaw.

        The pad normal is the up-slope axis turned by ``yaw`` about the slope normal; the pad's z
        axis points into the slope so that the flange stands above the pad.
        """
        d = np.cos(yaw) * self.ex + np.sin(yaw) * self.ey
        z = -self.n
        y = np.cross(z, d)
        return Rotation.from_matrix(np.stack([d, y, z], axis=1)).as_quat()
