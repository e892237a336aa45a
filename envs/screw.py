"""ScrewNut: a simulated surrogate of the paper's physical screwing task.

The task's constants (pitch range, descent and rotation per step, episode length, the gel's slip
limit) are ``torchrl_airl.hardware.screw_task``'s, shared with the real screwing env.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pybullet as p
from gymnasium import spaces
from scipy.spatial.transform import Rotation

from torchrl_airl.hardware.screw_task import (
    DESCENT_PER_STEP_MM,
    EPISODE_STEPS,
    GEL_SHEAR_STIFFNESS_N_PER_MM,
    PITCH_RANGE_MM,
    ROTATION_SCALE_RAD,
    SLIP_FORCE_N,
    SUCCESS_SHEAR_FRACTION,
    SUCCESS_WINDOW,
    THREAD_LENGTH_MM,
)
from torchrl_airl.tactile import TactileFeatureExtractor

from .camera import third_person_image
from .tactile_sensor import GEL_THICKNESS_M, make_tactile_sensor
from .validation import finite_number, parse_image_size, validate_action, validate_modes

# EPISODE_STEPS: the registered id's step limit (tactile_airl_envs' __init__).
__all__ = ["EPISODE_STEPS", "ScrewNutEnv"]

GRIP_INDENTATION_M = 0.001  # the nut's flat sinks 1 mm into the gel while gripped
# M10 nut (ISO 4032): 16 mm across flats, 8.4 mm thick; bolt shank 10 mm.
NUT_ACROSS_FLATS_M = 0.016
NUT_HEIGHT_M = 0.0084
BOLT_RADIUS_M = 0.005
BOLT_LENGTH_M = 0.04
START_HEIGHT_M = 0.05  # nut centre above the bolt's base plate at first engagement (render only)
SIM_HZ = 10  # one step is 0.1 s, as in the push tasks (render_fps)


class ScrewNutEnv(gym.Env):
    """Screw a nut onto a bolt of unknown pitch, guided by the gel's shear.

    ## Description
    A simulated surrogate of the paper's physical task (KUKA iiwa, GelSight mini). A gripper
    whose finger carries the gel pad holds an M10 nut on the first thread of a bolt. The tool
    descends at a fixed 0.1 mm per step; the action turns it. The nut rides the thread: it
    advances ``pitch * angle / (2 pi)``, with a pitch drawn per episode in [1.5, 2.0] mm and
    hidden from the agent. Any mismatch between descent and advance shears the gel along the
    descent axis (a spring of 1 N/mm that slips in the grip beyond 0.5 N), and the marker dots of
    ``tactile_rgb`` move down or up the image. The dynamics are this kinematic model; PyBullet
    renders the tactile images and the third-person view.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: rotation increment about the bolt axis, 0.6 rad at 1.0. The
    rotation matching the descent is ``2 pi 0.1 / pitch`` = 0.31-0.42 rad (actions 0.52-0.70).
    Out-of-range values are clipped; NaN/inf or a wrong shape raise ``ValueError``.

    ## Observation Space
    ``state``, ``Box(low=(0, -inf), high=(inf, inf), float32)`` (0-8 mm and -48 to 48 rad in
    the registered 80 steps of 0.1 mm and at most 0.6 rad):

    | Num | Observation                     | Unit |
    |-----|---------------------------------|------|
    | 0   | descent height since engagement | mm   |
    | 1   | rotation angle of the tool      | rad  |

    | Key             | Space                              | Content                           |
    |-----------------|------------------------------------|-----------------------------------|
    | tactile_depth   | ``Box(0, 3, (H, W), float32)``     | indentation, mm (the gripped flat)|
    | tactile_rgb     | ``Box(0, 255, (H, W, 3), uint8)``  | GelSight-like, markers sheared    |
    |                 |                                    | along the rows (descent axis)     |

    ## Rewards
    ``h_y``: the entropy (nats) of the markers' flow along the image rows, from the grip frame
    at reset, computed with ``torchrl_airl.tactile.TactileFeatureExtractor`` (Lucas-Kanade +
    histogram entropy), as in the paper (negative entropy in the downward direction).

    - ``reward_shear = -shear_weight * h_y`` (``reward_type="dense"``; 0 for "sparse")
    - ``reward_seated = goal_reward * is_success`` (both reward types)
    - ``reward = reward_shear + reward_seated``

    ``info``: ``is_success``, ``descent_mm``, ``nut_advance_mm``, ``shear_mm`` (gel shear, +
    when the tool runs ahead of the nut), ``pitch_mm`` (privileged: for evaluation only) and the
    two reward terms.

    The entropy is the same whichever way the gel shears (turning too slowly or too fast), so a
    learner that sees only ``h_x, h_y`` cannot tell which way to correct; the signed shear
    ``shear_y`` of ``torchrl_airl.tactile`` (the markers' mean displacement, negative when the
    tool runs ahead) can.

    ## Starting State
    Nut gripped with no shear, angle 0, descent 0; pitch ~ U(pitch_range_mm).

    ## Episode End
    - Termination: the nut is seated (advanced 6 mm). ``is_success`` is true when it is seated
      with a mean |shear| below 0.2 mm (40 % of the slip limit) over the last 10 steps.
    - Truncation: 80 steps (``max_episode_steps`` of the registered id).

    ## Arguments
    ``gymnasium.make("TactileAIRL/ScrewNut-v0", **kwargs)``:

    | Parameter        | Type          | Default      | Description                               |
    |------------------|---------------|--------------|-------------------------------------------|
    | reward_type      | str           | "dense"      | "dense" or "sparse" (see Rewards)         |
    | image_size       | int or (H, W) | 64           | tactile image size, pixels                |
    | tactile_backend  | str           | "pybullet"   | only "pybullet": the nut is kinematic     |
    | pitch_range_mm   | (float, float)| (1.5, 2.0)   | range of the per-episode thread pitch, mm |
    | shear_weight     | float         | 1.0          | weight of the shear entropy term          |
    | goal_reward      | float         | 1.0          | reward on the step the nut seats well     |
    | render_mode      | str or None   | None         | "rgb_array": 320 x 240 third-person view  |

    ``slope_deg`` and ``object_mass`` of the push tasks have no meaning here and are not taken.
    The numbers must be finite; a bad value raises ``ValueError`` naming it. After ``close()``,
    ``reset``, ``step`` and ``render`` raise ``RuntimeError``; closing again does nothing.

    ## Version History
    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": SIM_HZ}
    # The state's parts by name (torchrl_airl.envs.StateLayout): both are the tool's pose; the
    # nut is seen only through the touch.
    state_parts = {"tool": (0, 1), "descent": (0,), "angle": (1,)}
    # Roles a learner's settings name (StateLayout's groups): the reward reads the descent and
    # the shear, i.e. everything the agent has; no object is seen apart from the tool.
    part_groups = {"reward": ("tool", "touch"), "relative": ()}
    # The touch features the paper's screwing task reads: centroid, depth sum, flow entropies.
    tactile_features = ("mu_x", "mu_y", "sigma", "h_x", "h_y")

    def __init__(
        self,
        reward_type: str = "dense",
        image_size=64,
        tactile_backend: str = "pybullet",
        pitch_range_mm=PITCH_RANGE_MM,
        shear_weight: float = 1.0,
        goal_reward: float = 1.0,
        render_mode: str | None = None,
    ):
        self._closed = False
        validate_modes(reward_type, render_mode)
        lo, hi = (float(v) for v in pitch_range_mm)
        if not 0 < lo <= hi < np.inf:
            raise ValueError(
                f"pitch_range_mm must be finite with 0 < low <= high, got {pitch_range_mm}"
            )
        if tactile_backend != "pybullet":
            # The nut is never a PyBullet body that TACTO could see: the surrogate is kinematic.
            raise ValueError("ScrewNut supports tactile_backend='pybullet' only")
        self.reward_type = reward_type
        self.image_size = parse_image_size(image_size)
        self.pitch_range_mm = (lo, hi)
        self.shear_weight = finite_number("shear_weight", shear_weight)
        self.goal_reward = finite_number("goal_reward", goal_reward)
        self.render_mode = render_mode
        self.tactile_backend = tactile_backend
        h, w = self.image_size
        self.observation_space = spaces.Dict(
            {
                # Open above: the env has no step limit of its own (the registered id's
                # TimeLimit truncates at 80 steps, a longer max_episode_steps descends further).
                "state": spaces.Box(
                    np.array([0.0, -np.inf], np.float32),
                    np.array([np.inf, np.inf], np.float32),
                ),
                "tactile_depth": spaces.Box(0.0, GEL_THICKNESS_M * 1e3, (h, w), np.float32),
                "tactile_rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.features = TactileFeatureExtractor(features=("h_x", "h_y"))
        self.sensor = make_tactile_sensor(
            "pybullet", self.image_size, {"nut": ("hex_prism", NUT_ACROSS_FLATS_M, NUT_HEIGHT_M)}
        )
        # Pad frame: x = pad normal towards the nut, z = down (the descent axis, image rows).
        # The nut's axis is the pad's z, one of its flats against the gel.
        nut_x = NUT_ACROSS_FLATS_M / 2 - GRIP_INDENTATION_M
        self._nut_in_pad = {"nut": ((nut_x, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))}
        self._grip_depth, _ = self.sensor.render(self._nut_in_pad)
        self._client = None
        self.pitch_mm = float(np.mean(self.pitch_range_mm))
        self._zero_state()

    def _zero_state(self):
        self._t = 0
        self._angle = 0.0
        self._slip_mm = 0.0
        self._shear_history: list[float] = []

    # --- gym API -------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        self._check_usable()
        super().reset(seed=seed)
        self.pitch_mm = float(self.np_random.uniform(*self.pitch_range_mm))
        self._zero_state()
        depth, rgb = self._tactile(0.0)
        self.features.reset(rgb)
        obs = self._observation(depth, rgb)
        return obs, self._info(0.0, 0.0, 0.0)

    def step(self, action):
        self._check_usable()
        a = validate_action(action, self.action_space.shape)
        self._t += 1
        self._angle += float(a[0]) * ROTATION_SCALE_RAD
        shear_mm = self._shear_mm()
        depth, rgb = self._tactile(shear_mm)
        h_descent = float(self.features(rgb=rgb)[1])  # h_y: the image rows run down the bolt
        self._shear_history.append(abs(shear_mm))
        seated = self.nut_advance_mm >= THREAD_LENGTH_MM
        success = bool(seated and self._low_shear())
        r_shear = -self.shear_weight * h_descent if self.reward_type == "dense" else 0.0
        r_seated = self.goal_reward * float(success)
        obs = self._observation(depth, rgb)
        info = self._info(r_shear, r_seated, shear_mm)
        return obs, r_shear + r_seated, seated, False, info

    def render(self):
        self._check_usable()
        if self.render_mode != "rgb_array":
            return None
        if self._client is None:
            self._build_scene()
        self._place_scene()
        target = [0, 0, START_HEIGHT_M * 0.8]
        return third_person_image(self._client, target, 0.16, 35.0, -20.0, near=0.01, far=2.0)

    def close(self):
        self._closed = True
        if getattr(self, "sensor", None) is not None:
            self.sensor.close()
            self.sensor = None
        if getattr(self, "_client", None) is not None:
            if p.getConnectionInfo(self._client)["isConnected"]:
                p.disconnect(self._client)
            self._client = None

    def _check_usable(self) -> None:
        # After close() the renderer is gone, and render() would build a scene that nothing
        # closes any more.
        if self._closed:
            raise RuntimeError(f"{type(self).__name__} is closed")

    # --- model ---------------------------------------------------------------------------
    @property
    def descent_mm(self) -> float:
        return self._t * DESCENT_PER_STEP_MM

    @property
    def nut_advance_mm(self) -> float:
        # The nut rides the thread: its height is set by how far it has been turned. Turning
        # backwards unscrews it, down to where it first engaged.
        return max(0.0, self.pitch_mm * self._angle / (2 * np.pi))

    def _shear_mm(self) -> float:
        """Gel shear along the descent axis (mm, + when the tool runs ahead of the nut)."""
        s = self.descent_mm - self.nut_advance_mm - self._slip_mm
        limit = SLIP_FORCE_N / GEL_SHEAR_STIFFNESS_N_PER_MM
        if abs(s) > limit:  # the nut slides in the grip; the gel keeps the friction limit
            self._slip_mm += s - np.sign(s) * limit
            s = float(np.sign(s) * limit)
        return float(s)

    def _low_shear(self) -> bool:
        recent = self._shear_history[-SUCCESS_WINDOW:]
        limit = SLIP_FORCE_N / GEL_SHEAR_STIFFNESS_N_PER_MM
        return float(np.mean(recent)) < SUCCESS_SHEAR_FRACTION * limit

    def _tactile(self, shear_mm: float):
        # The tool ahead of (below) the nut drags the gel surface up relative to the pad: the nut
        # pulls the gel against the descent, towards -z, i.e. up the image.
        force = -GEL_SHEAR_STIFFNESS_N_PER_MM * shear_mm
        rgb = self.sensor.shader(self._grip_depth, (0.0, force))
        return self._grip_depth.copy(), rgb

    def _observation(self, depth, rgb):
        state = np.array([self.descent_mm, self._angle], dtype=np.float32)
        return {"state": state, "tactile_depth": depth, "tactile_rgb": rgb}

    def _info(self, r_shear, r_seated, shear_mm):
        seated = self.nut_advance_mm >= THREAD_LENGTH_MM
        return {
            "is_success": bool(seated and self._shear_history and self._low_shear()),
            "descent_mm": self.descent_mm,
            "nut_advance_mm": self.nut_advance_mm,
            "shear_mm": shear_mm,
            "pitch_mm": self.pitch_mm,
            "reward_shear": r_shear,
            "reward_seated": r_seated,
        }

    # --- third-person scene (render only: the surrogate's dynamics are the model above) --
    def _build_scene(self):
        c = self._client = p.connect(p.DIRECT)

        def body(geom, rgba, **kw):
            vis = p.createVisualShape(geom, rgbaColor=rgba, physicsClientId=c, **kw)
            return p.createMultiBody(0, -1, vis, physicsClientId=c)

        plate = body(p.GEOM_BOX, [0.5, 0.5, 0.52, 1], halfExtents=[0.04, 0.04, 0.004])
        p.resetBasePositionAndOrientation(plate, [0, 0, -0.004], [0, 0, 0, 1], physicsClientId=c)
        bolt = body(
            p.GEOM_CYLINDER, [0.7, 0.7, 0.72, 1], radius=BOLT_RADIUS_M, length=BOLT_LENGTH_M
        )
        p.resetBasePositionAndOrientation(
            bolt, [0, 0, BOLT_LENGTH_M / 2], [0, 0, 0, 1], physicsClientId=c
        )
        from .tactile_sensor import hex_prism_mesh

        verts, idx = hex_prism_mesh(NUT_ACROSS_FLATS_M, NUT_HEIGHT_M)
        self._nut = body(p.GEOM_MESH, [0.8, 0.65, 0.2, 1], vertices=verts, indices=idx)
        self._fingers = [
            body(p.GEOM_BOX, [0.2, 0.2, 0.22, 1], halfExtents=[0.004, 0.011, 0.02])
            for _ in range(2)
        ]
        self._gel = body(p.GEOM_BOX, [0.85, 0.85, 0.9, 1], halfExtents=[0.0015, 0.011, 0.011])
        self._palm = body(p.GEOM_BOX, [0.2, 0.2, 0.22, 1], halfExtents=[0.02, 0.014, 0.006])

    def _place_scene(self):
        c = self._client
        nut_z = START_HEIGHT_M - self.nut_advance_mm * 1e-3
        tool_z = START_HEIGHT_M - self.descent_mm * 1e-3
        spin = Rotation.from_euler("z", self._angle)
        nut_q = spin.as_quat()
        p.resetBasePositionAndOrientation(self._nut, [0, 0, nut_z], nut_q, physicsClientId=c)
        half = NUT_ACROSS_FLATS_M / 2
        for k, s in enumerate((-1, 1)):
            off = spin.apply([s * (half + 0.004 + 0.003), 0, 0.008])
            p.resetBasePositionAndOrientation(
                self._fingers[k],
                [off[0], off[1], tool_z + off[2]],
                spin.as_quat(),
                physicsClientId=c,
            )
        gel = spin.apply([half + 0.0015 - GRIP_INDENTATION_M, 0, 0])
        p.resetBasePositionAndOrientation(
            self._gel, [gel[0], gel[1], tool_z + gel[2]], spin.as_quat(), physicsClientId=c
        )
        p.resetBasePositionAndOrientation(
            self._palm, [0, 0, tool_z + 0.034], spin.as_quat(), physicsClientId=c
        )
