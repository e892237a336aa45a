"""Push a ball or a box up a slope into a goal region with a tactile finger (PushBall, PushBox)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pybullet as p
from gymnasium import spaces

from .camera import third_person_image
from .geometry import SlopeFrame
from .robot import Arm
from .tactile_sensor import make_tactile_sensor
from .validation import finite_number, parse_image_size, validate_action, validate_modes

# --- Scene, from the authors' published environment --------------------------------------
SLOPE_DEG = 10.0
TOOL_START_X = 0.25  # plane x of the pad surface at reset (m)
OBJECT_START_X = 0.32  # plane x of the object's centre at reset (m)
START_Y_HALF_RANGE = 0.4  # tool and object share one lateral start y ~ U(-0.4, 0.4) (m)
GOAL_X = (0.55, 0.65)  # goal region on the plane (m)
GOAL_Y = (-0.1, 0.1)
# Slope angles, degrees, where the scene is known to work (measured on this project's machine,
# PyBullet 3.2.7): the IK grid of the facts note (1045 pad poses) solves within 2 mm with no arm
# link within 3 mm of slope or walls from 2 to 23 degrees (below 2 the far corners miss by up
# to 3.3 mm); the untouched ball and box stay put up to 21 degrees and slide off from 22
# (tan 22 deg > 0.5 x 0.8, OBJECT_FRICTION x SLOPE_FRICTION); the scripted pusher solved 4 of 4
# episodes per object at 2, 10 and 20 degrees.
SLOPE_DEG_RANGE = (2.0, 20.0)
SIM_HZ = 240
SUBSTEPS = 24  # physics substeps per env step: one env step is 0.1 s
EPISODE_STEPS = 80  # truncation, applied by the registered TimeLimit
# Action scale: forward, lateral (m) and yaw (rad) increments of the pad target per step.
ACTION_SCALE = np.array([0.012, 0.012, 0.05])

# --- Geometry that reaches everything (shared/notes/push-task-facts.md) ----------------------
ARM_BASE_WORLD = (-0.10, 0.0, 0.10)  # on a pedestal ~18 cm behind the slope's low edge
# Pad target bounds: the IK grid of the facts note (x 0.2-0.7, |y| <= 0.45, |yaw| <= 0.8) solved
# everywhere with < 2 mm error and no arm link near the slope or walls.
TARGET_LOW = np.array([0.20, -0.45, -0.8])
TARGET_HIGH = np.array([0.70, 0.45, 0.8])
SLOPE_X = (0.08, 0.85)  # plane extent of the slope surface (m)
WALL_Y = 0.5  # inner faces of the side walls (m)
WALL_HEIGHT = 0.08
SLOPE_THICKNESS = 0.04
FLOOR_Z = -0.05

# --- Contact and friction (push-task-facts.md, "Ball physics") -------------------------------
SLOPE_FRICTION = 0.8
OBJECT_FRICTION = 0.5  # x 0.8 slope = 0.4 > tan(10 deg); 0.2 dropped a scripted success to 8/20
BALL_ROLLING_FRICTION = 0.015  # above the ~2 r tan(10 deg) = 0.011 that keeps the ball still
BALL_SPINNING_FRICTION = 0.002
BALL_DAMPING = 0.04
PAD_FRICTION = 1.0  # silicone gel grips
# Gel softness: PyBullet's per-link contact stiffness (N/m) and damping (N s/m). With these a
# 0.1 kg ball pushed up the slope sinks ~1-2 mm into the gel: the tactile depth image is then
# measurable at 64 x 64 (0.34 mm pixels) without the pad passing through the object.
PAD_CONTACT_STIFFNESS = 300.0
PAD_CONTACT_DAMPING = 20.0

BALL_RADIUS = 0.03
BOX_SIDE = 0.05
DEFAULT_OBJECT_MASS = 0.1  # kg
# The pad's centre is put at the object's mid-height, where a flat pad touches a sphere at its
# equator (push-task-facts.md).
PAD_HEIGHT = {"ball": BALL_RADIUS, "box": BOX_SIDE / 2}


class _PushEnv(gym.Env):
    """Shared implementation of PushBall and PushBox; see those classes for the documentation."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": SIM_HZ // SUBSTEPS}
    object_kind: str = ""
    # What a mirror y -> -y changes (see the subclasses' "Symmetry"); None: no symmetry.
    mirror_symmetry: dict | None = None
    # The state's parts by name (torchrl_airl.envs.StateLayout): a learner asks for "the
    # object" instead of indices that move when the layout does. Groups overlap their members.
    state_parts: dict = {
        "tool": (0, 1, 2, 3, 4, 5),
        "tool_position": (0, 1),
        "tool_yaw": (2,),
        "tool_velocity": (3, 4, 5),
        "object": (6, 7, 8, 9),
        "object_position": (6, 7),
        "object_velocity": (8, 9),
    }
    # Roles a learner's settings name, so that one setting serves every task (StateLayout's
    # groups): what the reward reads (the object's plane position alone), and the object and
    # tool whose offset says where contact is.
    part_groups: dict = {
        "reward": ("object_position",),
        "relative": ("object_position", "tool_position"),
    }
    # The touch features the paper's push tasks read: the contact centroid and the depth sum.
    tactile_features: tuple = ("mu_x", "mu_y", "sigma")

    def __init__(
        self,
        reward_type: str = "dense",
        slope_deg: float = SLOPE_DEG,
        object_mass: float = DEFAULT_OBJECT_MASS,
        image_size=64,
        tactile_backend: str = "pybullet",
        goal_reward: float = 1.0,
        distance_weight: float = 1.0,
        render_mode: str | None = None,
    ):
        self._closed = False
        validate_modes(reward_type, render_mode)
        self.slope_deg = finite_number("slope_deg", slope_deg)
        lo, hi = SLOPE_DEG_RANGE
        if not lo <= self.slope_deg <= hi:
            raise ValueError(
                f"slope_deg must lie in [{lo:g}, {hi:g}] degrees, where the arm's reach and the "
                f"object at rest were verified, got {slope_deg!r}"
            )
        self.object_mass = finite_number("object_mass", object_mass)
        if not self.object_mass > 0:
            raise ValueError(f"object_mass must be positive, got {object_mass!r}")
        self.reward_type = reward_type
        self.image_size = parse_image_size(image_size)
        self.goal_reward = finite_number("goal_reward", goal_reward)
        self.distance_weight = finite_number("distance_weight", distance_weight)
        self.render_mode = render_mode
        self.frame = SlopeFrame(self.slope_deg)
        self.goal_position = np.array([np.mean(GOAL_X), np.mean(GOAL_Y)])
        self.pad_height = PAD_HEIGHT[self.object_kind]

        # Loose physical bounds (Gymnasium warns on infinite ones): positions within 2 m of the
        # origin, yaw within pi, mean velocities over a step within 10 m/s or rad/s.
        high = [2.0, 2.0, np.pi, 10.0, 10.0, 10.0, 2.0, 2.0, 10.0, 10.0]
        if self.object_kind == "box":
            high.append(np.pi)
        high = np.asarray(high, dtype=np.float32)
        h, w = self.image_size
        gel_mm = 3.0
        self.observation_space = spaces.Dict(
            {
                "state": spaces.Box(-high, high, dtype=np.float32),
                "tactile_depth": spaces.Box(0.0, gel_mm, (h, w), np.float32),
                "tactile_rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

        self._client = None
        self.sensor = None
        try:
            self._build_world()
            shape = (
                ("sphere", BALL_RADIUS)
                if self.object_kind == "ball"
                else ("box",) + (BOX_SIDE / 2,) * 3
            )
            self.sensor = make_tactile_sensor(tactile_backend, self.image_size, {"object": shape})
        except Exception:
            self.close()
            raise
        self.tactile_backend = tactile_backend
        self._target = np.zeros(3)
        self._tactile = self.sensor.idle()
        self._in_contact = False
        self._prev_pose = None

    # --- world ---------------------------------------------------------------------------
    def _build_world(self) -> None:
        self._client = p.connect(p.DIRECT)
        self._populate_world()

    def _populate_world(self) -> None:
        c = self._client
        p.setTimeStep(1.0 / SIM_HZ, physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        fr = self.frame
        q = fr.quat.tolist()

        def static_box(half, centre_plane, rgba, collide=True):
            col = (
                p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
                if collide
                else -1
            )
            vis = p.createVisualShape(
                p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=c
            )
            return p.createMultiBody(
                0, col, vis, fr.to_world(*centre_plane).tolist(), q, physicsClientId=c
            )

        length = SLOPE_X[1] - SLOPE_X[0]
        mid_x = np.mean(SLOPE_X)
        half_y = WALL_Y + 0.02
        self.slope = static_box(
            [length / 2, half_y, SLOPE_THICKNESS / 2],
            (mid_x, 0.0, -SLOPE_THICKNESS / 2),
            [0.75, 0.72, 0.65, 1],
        )
        p.changeDynamics(self.slope, -1, lateralFriction=SLOPE_FRICTION, physicsClientId=c)
        walls = [
            static_box(
                [length / 2, 0.01, WALL_HEIGHT / 2],
                (mid_x, s * (WALL_Y + 0.01), WALL_HEIGHT / 2),
                [0.5, 0.5, 0.55, 1],
            )
            for s in (-1, 1)
        ]
        walls.append(
            static_box(
                [0.01, half_y, WALL_HEIGHT / 2],
                (SLOPE_X[1] + 0.01, 0.0, WALL_HEIGHT / 2),
                [0.5, 0.5, 0.55, 1],
            )
        )
        for wall in walls:
            p.changeDynamics(wall, -1, lateralFriction=0.3, physicsClientId=c)
        # goal region: visual only, a hair above the surface
        gx, gy = (GOAL_X[1] - GOAL_X[0]) / 2, (GOAL_Y[1] - GOAL_Y[0]) / 2
        static_box(
            [gx, gy, 0.0005],
            (self.goal_position[0], self.goal_position[1], 0.0006),
            [0.9, 0.1, 0.1, 1],
            collide=False,
        )
        floor = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        p.createMultiBody(0, floor, -1, [0, 0, FLOOR_Z], physicsClientId=c)
        ped_h = (ARM_BASE_WORLD[2] - FLOOR_Z) / 2
        ped = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=0.08, height=2 * ped_h, physicsClientId=c
        )
        ped_v = p.createVisualShape(
            p.GEOM_CYLINDER,
            radius=0.08,
            length=2 * ped_h,
            rgbaColor=[0.3, 0.3, 0.3, 1],
            physicsClientId=c,
        )
        p.createMultiBody(
            0,
            ped,
            ped_v,
            [ARM_BASE_WORLD[0], ARM_BASE_WORLD[1], FLOOR_Z + ped_h],
            physicsClientId=c,
        )

        self.arm = Arm(c, ARM_BASE_WORLD)
        p.changeDynamics(
            self.arm.body,
            self.arm.pad_link,
            lateralFriction=PAD_FRICTION,
            contactStiffness=PAD_CONTACT_STIFFNESS,
            contactDamping=PAD_CONTACT_DAMPING,
            physicsClientId=c,
        )
        self.object = self._create_object()

    def _create_object(self) -> int:
        c = self._client
        if self.object_kind == "ball":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=BALL_RADIUS, physicsClientId=c)
            vis = p.createVisualShape(
                p.GEOM_SPHERE, radius=BALL_RADIUS, rgbaColor=[0.95, 0.6, 0.1, 1], physicsClientId=c
            )
        else:
            half = [BOX_SIDE / 2] * 3
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = p.createVisualShape(
                p.GEOM_BOX, halfExtents=half, rgbaColor=[0.2, 0.6, 0.9, 1], physicsClientId=c
            )
        body = p.createMultiBody(self.object_mass, col, vis, [0, 0, 1], physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=OBJECT_FRICTION, physicsClientId=c)
        if self.object_kind == "ball":
            p.changeDynamics(
                body,
                -1,
                rollingFriction=BALL_ROLLING_FRICTION,
                spinningFriction=BALL_SPINNING_FRICTION,
                linearDamping=BALL_DAMPING,
                angularDamping=BALL_DAMPING,
                physicsClientId=c,
            )
        return body

    # --- gym API -------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        self._check_usable()
        super().reset(seed=seed)
        c = self._client
        # A fresh world for every episode: restoreState keeps the broadphase's contact pairs and
        # the solver's warm-start impulses, and episodes then differed from a fresh env's by
        # ~1e-8 after a previous episode. Rebuilding costs ~15 ms, once per 80 steps.
        p.resetSimulation(physicsClientId=c)
        self._populate_world()
        # Drawn even when options fix it, so that a seed's later draws do not depend on options.
        y0 = float(self.np_random.uniform(-START_Y_HALF_RANGE, START_Y_HALF_RANGE))
        if options and options.get("start_y") is not None:
            y0 = float(options["start_y"])
            if not abs(y0) <= START_Y_HALF_RANGE:
                raise ValueError(
                    f"options['start_y'] must lie in [-{START_Y_HALF_RANGE}, "
                    f"{START_Y_HALF_RANGE}] m, got {options['start_y']!r}"
                )
        obj_h = BALL_RADIUS if self.object_kind == "ball" else BOX_SIDE / 2
        p.resetBasePositionAndOrientation(
            self.object,
            self.frame.to_world(OBJECT_START_X, y0, obj_h).tolist(),
            self.frame.yaw_quat(0.0).tolist(),
            physicsClientId=c,
        )
        p.resetBaseVelocity(self.object, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        self._target = np.array([TOOL_START_X, y0, 0.0])
        self.arm.reset_to(*self._target_pose())
        self._in_contact = False
        self._tactile = self.sensor.idle()
        self._prev_pose = None
        return self._observation(), self._info(0.0, 0.0)

    def step(self, action):
        self._check_usable()
        a = validate_action(action, self.action_space.shape)
        self._target = np.clip(self._target + a * ACTION_SCALE, TARGET_LOW, TARGET_HIGH)
        self.arm.command(self.arm.solve_ik(*self._target_pose()))
        for _ in range(SUBSTEPS):
            p.stepSimulation(physicsClientId=self._client)
        self._read_tactile()
        obs = self._observation()
        r_goal, r_dist = self._reward_terms()
        x = self._object_plane()[0][0]
        terminated = bool(x < SLOPE_X[0])  # fell off the low edge: no way back
        return obs, r_goal + r_dist, terminated, False, self._info(r_goal, r_dist)

    def render(self):
        self._check_usable()
        if self.render_mode != "rgb_array":
            return None
        target = self.frame.to_world(0.4, 0.0, 0.0)
        return third_person_image(self._client, target, 1.25, 60.0, -35.0, near=0.05, far=5.0)

    def close(self):
        self._closed = True
        if self.sensor is not None:
            self.sensor.close()
            self.sensor = None
        if self._client is not None:
            if p.getConnectionInfo(self._client)["isConnected"]:
                p.disconnect(self._client)
            self._client = None

    # --- internals -----------------------------------------------------------------------
    def _check_usable(self) -> None:
        # After close() the physics client is gone: PyBullet's own errors would not say why.
        if self._closed:
            raise RuntimeError(f"{type(self).__name__} is closed")

    def _target_pose(self):
        x, y, yaw = self._target
        return self.frame.to_world(x, y, self.pad_height), self.frame.pad_quat(yaw)

    def _object_plane(self):
        pos, quat = p.getBasePositionAndOrientation(self.object, physicsClientId=self._client)
        return self.frame.to_plane(pos), quat

    def _read_tactile(self) -> None:
        c = self._client
        contacts = p.getContactPoints(
            self.object, self.arm.body, -1, self.arm.pad_link, physicsClientId=c
        )
        self._in_contact = len(contacts) > 0
        if not self._in_contact:
            # Skip the render: an untouched gel is a constant image.
            self._tactile = self.sensor.idle()
            return
        pad_pos, pad_quat = self.arm.pad_pose()
        obj_pos, obj_quat = p.getBasePositionAndOrientation(self.object, physicsClientId=c)
        inv_pos, inv_quat = p.invertTransform(pad_pos.tolist(), pad_quat.tolist())
        rel = p.multiplyTransforms(inv_pos, inv_quat, obj_pos, obj_quat)
        # Friction is reported as the force on body A (the object); the gel feels the opposite.
        f = np.zeros(3)
        for cp in contacts:
            f -= cp[10] * np.asarray(cp[11]) + cp[12] * np.asarray(cp[13])
        rot = np.asarray(p.getMatrixFromQuaternion(pad_quat.tolist())).reshape(3, 3)
        shear = (f @ rot[:, 1], f @ rot[:, 2])  # (image columns = pad y, image rows = pad z)
        self._tactile = self.sensor.render({"object": rel}, shear)

    def _observation(self):
        fr = self.frame
        pad_pos, pad_quat = self.arm.pad_pose()
        obj_plane, obj_quat = self._object_plane()
        pose = np.array([*fr.to_plane(pad_pos)[:2], fr.yaw_of(pad_quat), *obj_plane[:2]])
        # Velocities are the mean over the last env step (displacement / 0.1 s): the position
        # controller settles within a step, so PyBullet's instantaneous velocities at its end
        # are ~0 and say nothing about the motion. Zero at reset.
        prev = pose if self._prev_pose is None else self._prev_pose
        vel = (pose - prev) * (SIM_HZ / SUBSTEPS)
        self._prev_pose = pose
        state = [*pose[:3], *vel[:3], *pose[3:5], *vel[3:5]]
        if self.object_kind == "box":
            state.append(fr.yaw_of(obj_quat))
        depth, rgb = self._tactile
        return {
            "state": np.asarray(state, dtype=np.float32),
            "tactile_depth": depth,
            "tactile_rgb": rgb,
        }

    def _in_region(self, xy) -> bool:
        return bool(GOAL_X[0] <= xy[0] <= GOAL_X[1] and GOAL_Y[0] <= xy[1] <= GOAL_Y[1])

    def _reward_terms(self):
        xy = self._object_plane()[0][:2]
        r_goal = self.goal_reward * float(self._in_region(xy))
        r_dist = 0.0
        if self.reward_type == "dense":
            r_dist = -self.distance_weight * float(np.linalg.norm(xy - self.goal_position))
        return r_goal, r_dist

    def _info(self, r_goal, r_dist):
        obj_xy = self._object_plane()[0][:2]
        pad_pos, _ = self.arm.pad_pose()
        return {
            "is_success": self._in_region(obj_xy),
            "object_position": obj_xy.astype(np.float32),
            "goal_position": self.goal_position.astype(np.float32),
            "ee_position": self.frame.to_plane(pad_pos)[:2].astype(np.float32),
            "in_contact": self._in_contact,
            "reward_goal": r_goal,
            "reward_distance": r_dist,
        }


class PushBallEnv(_PushEnv):
    """Push a ball up a slope into a goal region with a tactile finger.

    ## Description
    A UR5-like arm (our own URDF, UR5 joint offsets, primitive shapes) carries a straight
    finger with a 22 x 22 mm tactile gel pad on its front face. It pushes a ball (radius
    30 mm, rolling friction 0.015) from the low end of a slope (``slope_deg``, 10 degrees as in
    the paper) with side walls into the red goal region at its upper end. Coordinates are
    slope-plane coordinates: ``x`` up-slope, ``y`` lateral, yaw about the slope normal (0 = pad
    facing up-slope). Metres, radians, seconds.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: increments of the pad's target pose, then IK and joint position
    control over 24 physics substeps at 240 Hz (0.1 s per step). Out-of-range values are clipped;
    NaN/inf or a wrong shape raise ``ValueError``. The target is kept in x in [0.20, 0.70],
    |y| <= 0.45, |yaw| <= 0.8 (where the IK was verified).

    | Num | Action                    | Scale at 1.0 | Unit |
    |-----|---------------------------|--------------|------|
    | 0   | forward (+x, up-slope)    | 0.012        | m    |
    | 1   | lateral (+y)              | 0.012        | m    |
    | 2   | yaw about the slope normal| 0.05         | rad  |

    ## Observation Space
    ``Dict`` of:

    ``state``, ``Box(-high, high, (10,), float32)`` with loose physical bounds (2 m for positions,
    pi for angles, 10 m/s or rad/s for velocities); velocities are the mean over the last step:

    | Num | Observation                       | Unit  |
    |-----|-----------------------------------|-------|
    | 0   | pad x                             | m     |
    | 1   | pad y                             | m     |
    | 2   | pad yaw                           | rad   |
    | 3   | pad x velocity                    | m/s   |
    | 4   | pad y velocity                    | m/s   |
    | 5   | pad yaw rate                      | rad/s |
    | 6   | ball x (centre)                   | m     |
    | 7   | ball y                            | m     |
    | 8   | ball x velocity                   | m/s   |
    | 9   | ball y velocity                   | m/s   |

    Tactile images, from the gel pad (rows along the slope normal, top = away from the slope;
    columns along the pad's lateral axis; 22 mm x 22 mm of gel):

    | Key             | Space                                  | Content                      |
    |-----------------|----------------------------------------|------------------------------|
    | tactile_depth   | ``Box(0, 3, (H, W), float32)``         | indentation of the gel, mm   |
    | tactile_rgb     | ``Box(0, 255, (H, W, 3), uint8)``      | GelSight-like shading + 8x8  |
    |                 |                                        | marker dots moved by shear   |

    ``(H, W)`` is ``image_size`` (64 x 64 by default). Without contact both are constant (zero
    depth, the reference image) and are not rendered.

    ## Rewards
    With ``d`` the distance from the ball's centre to the goal centre (0.60, 0.00), and
    ``in_goal`` = 1 when the centre is in x in [0.55, 0.65], y in [-0.10, 0.10]:

    - ``reward_type="sparse"``: ``reward = reward_goal = goal_reward * in_goal``
    - ``reward_type="dense"``: ``reward = reward_goal + reward_distance`` with
      ``reward_distance = -distance_weight * d``

    ``info`` holds ``reward_goal`` and ``reward_distance`` (0 for sparse); the reward is their
    sum. It also holds ``is_success`` (= ``in_goal`` now), ``object_position``,
    ``goal_position``, ``ee_position`` (plane x, y of the ball centre, goal centre and pad) and
    ``in_contact`` (pad touching the ball).

    ## Starting State
    One lateral ``y0 ~ U(-0.4, 0.4)`` for both: the pad at (0.25, y0, yaw 0), the ball at
    (0.32, y0) at rest on the slope; ``reset(options={"start_y": y})`` sets y0. The physics
    world is rebuilt at every reset, so the same seed and actions give the same episode.

    ## Episode End
    - Termination: the ball falls off the low edge of the slope (x < 0.08).
    - Truncation: 80 steps (``max_episode_steps`` of the registered id).

    ## Symmetry
    Mirror symmetric about the slope's centre line y = 0 (slope, walls, goal and arm base), up to
    the UR5's own asymmetry (a mirrored episode's pad matches to 0.2 mm, its ball drifts ~1 cm
    over a push). ``mirror_symmetry`` names what changes sign: the state's lateral entries,
    ``state`` (1, 2, 4, 5, 7, 9), the lateral and yaw actions ``action`` (1, 2), and the
    tactile images' columns (``tactile_columns``: reversed).

    ## Arguments
    ``gymnasium.make("TactileAIRL/PushBall-v0", **kwargs)``:

    | Parameter        | Type          | Default      | Description                               |
    |------------------|---------------|--------------|-------------------------------------------|
    | reward_type      | str           | "dense"      | "dense" or "sparse" (see Rewards)         |
    | slope_deg        | float         | 10.0         | slope angle, degrees, in [2, 20]          |
    | object_mass      | float         | 0.1          | mass of the ball, kg, > 0                 |
    | image_size       | int or (H, W) | 64           | tactile image size, pixels                |
    | tactile_backend  | str           | "pybullet"   | "pybullet" or "tacto" (optional extra)    |
    | goal_reward      | float         | 1.0          | reward per step with the ball in the goal |
    | distance_weight  | float         | 1.0          | weight of the distance term (dense)       |
    | render_mode      | str or None   | None         | "rgb_array": 320 x 240 third-person view  |

    The numbers must be finite; a value outside its range raises ``ValueError`` naming it. The
    slope's range is where the arm reaches every target and the object rests until pushed
    (``SLOPE_DEG_RANGE``). After ``close()``, ``reset``, ``step`` and ``render`` raise
    ``RuntimeError``; closing again does nothing.

    ## Version History
    - v0: initial version.
    """

    object_kind = "ball"
    mirror_symmetry = {"state": (1, 2, 4, 5, 7, 9), "action": (1, 2), "tactile_columns": True}


class PushBoxEnv(_PushEnv):
    """Push a box up a slope into a goal region with a tactile finger.

    ## Description
    A UR5-like arm (our own URDF, UR5 joint offsets, primitive shapes) carries a straight
    finger with a 22 x 22 mm tactile gel pad on its front face. It pushes a box (50 mm cube)
    from the low end of a slope (``slope_deg``, 10 degrees as in the paper) with side walls into
    the red goal region at its upper end. Coordinates are slope-plane coordinates: ``x``
    up-slope, ``y`` lateral, yaw about the slope normal (0 = pad facing up-slope). Metres,
    radians, seconds.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``: increments of the pad's target pose, then IK and joint position
    control over 24 physics substeps at 240 Hz (0.1 s per step). Out-of-range values are clipped;
    NaN/inf or a wrong shape raise ``ValueError``. The target is kept in x in [0.20, 0.70],
    |y| <= 0.45, |yaw| <= 0.8 (where the IK was verified).

    | Num | Action                    | Scale at 1.0 | Unit |
    |-----|---------------------------|--------------|------|
    | 0   | forward (+x, up-slope)    | 0.012        | m    |
    | 1   | lateral (+y)              | 0.012        | m    |
    | 2   | yaw about the slope normal| 0.05         | rad  |

    ## Observation Space
    ``Dict`` of:

    ``state``, ``Box(-high, high, (11,), float32)`` with loose physical bounds (2 m for positions,
    pi for angles, 10 m/s or rad/s for velocities); velocities are the mean over the last step:

    | Num | Observation                       | Unit  |
    |-----|-----------------------------------|-------|
    | 0   | pad x                             | m     |
    | 1   | pad y                             | m     |
    | 2   | pad yaw                           | rad   |
    | 3   | pad x velocity                    | m/s   |
    | 4   | pad y velocity                    | m/s   |
    | 5   | pad yaw rate                      | rad/s |
    | 6   | box x (centre)                   | m     |
    | 7   | box y                            | m     |
    | 8   | box x velocity                   | m/s   |
    | 9   | box y velocity                   | m/s   |
    | 10  | box yaw about the slope normal    | rad   |

    Tactile images, from the gel pad (rows along the slope normal, top = away from the slope;
    columns along the pad's lateral axis; 22 mm x 22 mm of gel):

    | Key             | Space                                  | Content                      |
    |-----------------|----------------------------------------|------------------------------|
    | tactile_depth   | ``Box(0, 3, (H, W), float32)``         | indentation of the gel, mm   |
    | tactile_rgb     | ``Box(0, 255, (H, W, 3), uint8)``      | GelSight-like shading + 8x8  |
    |                 |                                        | marker dots moved by shear   |

    ``(H, W)`` is ``image_size`` (64 x 64 by default). Without contact both are constant (zero
    depth, the reference image) and are not rendered.

    ## Rewards
    With ``d`` the distance from the box's centre to the goal centre (0.60, 0.00), and
    ``in_goal`` = 1 when the centre is in x in [0.55, 0.65], y in [-0.10, 0.10]:

    - ``reward_type="sparse"``: ``reward = reward_goal = goal_reward * in_goal``
    - ``reward_type="dense"``: ``reward = reward_goal + reward_distance`` with
      ``reward_distance = -distance_weight * d``

    ``info`` holds ``reward_goal`` and ``reward_distance`` (0 for sparse); the reward is their
    sum. It also holds ``is_success`` (= ``in_goal`` now), ``object_position``,
    ``goal_position``, ``ee_position`` (plane x, y of the box centre, goal centre and pad) and
    ``in_contact`` (pad touching the box).

    ## Starting State
    One lateral ``y0 ~ U(-0.4, 0.4)`` for both: the pad at (0.25, y0, yaw 0), the box at
    (0.32, y0) at rest on the slope; ``reset(options={"start_y": y})`` sets y0. The physics
    world is rebuilt at every reset, so the same seed and actions give the same episode.

    ## Episode End
    - Termination: the box falls off the low edge of the slope (x < 0.08).
    - Truncation: 80 steps (``max_episode_steps`` of the registered id).

    ## Symmetry
    Mirror symmetric about the slope's centre line y = 0 (slope, walls, goal and arm base), up to
    the UR5's own asymmetry (a mirrored episode's pad matches to 0.2 mm, its box drifts ~1 cm
    over a push). ``mirror_symmetry`` names what changes sign: the state's lateral entries and
    the box's yaw, ``state`` (1, 2, 4, 5, 7, 9, 10), the lateral and yaw actions ``action``
    (1, 2), and the tactile images' columns (``tactile_columns``: reversed).

    ## Arguments
    ``gymnasium.make("TactileAIRL/PushBox-v0", **kwargs)``:

    | Parameter        | Type          | Default      | Description                               |
    |------------------|---------------|--------------|-------------------------------------------|
    | reward_type      | str           | "dense"      | "dense" or "sparse" (see Rewards)         |
    | slope_deg        | float         | 10.0         | slope angle, degrees, in [2, 20]          |
    | object_mass      | float         | 0.1          | mass of the box, kg, > 0                  |
    | image_size       | int or (H, W) | 64           | tactile image size, pixels                |
    | tactile_backend  | str           | "pybullet"   | "pybullet" or "tacto" (optional extra)    |
    | goal_reward      | float         | 1.0          | reward per step with the box in the goal |
    | distance_weight  | float         | 1.0          | weight of the distance term (dense)       |
    | render_mode      | str or None   | None         | "rgb_array": 320 x 240 third-person view  |

    The numbers must be finite; a value outside its range raises ``ValueError`` naming it. The
    slope's range is where the arm reaches every target and the object rests until pushed
    (``SLOPE_DEG_RANGE``). After ``close()``, ``reset``, ``step`` and ``render`` raise
    ``RuntimeError``; closing again does nothing.

    ## Version History
    - v0: initial version.
    """

    object_kind = "box"
    mirror_symmetry = {"state": (1, 2, 4, 5, 7, 9, 10), "action": (1, 2), "tactile_columns": True}
    state_parts = {
        **_PushEnv.state_parts,
        "object": (6, 7, 8, 9, 10),  # its yaw too
        "object_yaw": (10,),
    }
