"""The third-person view that ``render_mode="rgb_array"`` returns."""

from __future__ import annotations

import numpy as np
import pybullet as p

# 4:3 at 320x240: small enough for TinyRenderer to draw every frame of an evaluation video.
VIEW_SIZE = (320, 240)
VIEW_FOV_DEG = 45.0


def third_person_image(client: int, target, distance, yaw, pitch, near, far) -> np.ndarray:
    """RGB ``[240, 320, 3]`` uint8 of the scene in ``client``, looking at ``target`` (world)."""
    view = p.computeViewMatrixFromYawPitchRoll(
        list(target), distance, yaw, pitch, 0.0, 2, physicsClientId=client
    )
    width, height = VIEW_SIZE
    proj = p.computeProjectionMatrixFOV(
        VIEW_FOV_DEG, width / height, near, far, physicsClientId=client
    )
    img = p.getCameraImage(
        width,
        height,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client,
    )
    return np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()
