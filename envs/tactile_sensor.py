"""Vision-based tactile sensor for the simulated tasks.

Default backend ``pybullet``: the gel pad is a soft box in the physics client (its contact
stiffness lets objects sink a few millimetres into it). A second PyBullet DIRECT client holds only
copies of the touched objects, placed in the pad's frame each time the sensor is read, and a
depth camera behind the gel renders how far they reach past the gel surface. The RGB image is
GelSight-like: Lambertian shading of that indentation under three coloured lights, times a grid of
dark marker dots that the contact's lateral (friction) force drags across the gel, so that
optical flow between a reference frame and the current one measures shear.

Optional backend ``tacto`` (Wang et al., TACTO 0.0.3): see :class:`TactoSensor`.

Image axes: rows run along the pad's z axis (towards the slope, or downwards for the screw
task), columns along the pad's y axis, as seen by a camera behind the gel looking out.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import pybullet as p

# Pad geometry: 22 x 22 mm face, 3 mm gel (shared/notes/push-task-facts.md, "Tool").
PAD_SIZE_M = 0.022
GEL_THICKNESS_M = 0.003
# A pinhole camera this far behind the gel surface with a 22 mm field there is close to
# orthographic: over the 3 mm of gel the scale changes by 3 %. PyBullet's TinyRenderer ignores a
# hand-made orthographic projection matrix, hence the distant pinhole.
CAMERA_DISTANCE_M = 0.1
# Marker grid: 8 x 8 dots whatever the image size (8 px apart at 64 x 64, inside the 6-10 px that
# pyramidal Lucas-Kanade tracks reliably with its default 21 px window).
MARKERS_PER_SIDE = 8
MARKER_RADIUS_FRACTION = 0.22  # dot radius as a fraction of the spacing
MARKER_DARKNESS = 0.8  # a dot keeps 20 % of the background brightness
# Shear: marker displacement per newton of lateral force at 64 px, capped at 40 % of the spacing
# so that neighbouring dots are never confused by the tracker.
SHEAR_PX_PER_N = 6.0
MAX_SHIFT_FRACTION = 0.4
# GelSight-like colours: a bright grey-blue background, and three lights 120 degrees apart.
BACKGROUND_RGB = np.array([150.0, 155.0, 165.0])
LIGHT_GAIN = 250.0  # intensity per unit surface slope (mm/mm): a 1 mm bump ~ +-40 levels
LIGHT_DIRECTIONS = np.array(
    [
        [np.cos(a), np.sin(a)]
        for a in (np.pi / 2, np.pi / 2 + 2 * np.pi / 3, np.pi / 2 + 4 * np.pi / 3)
    ]
)
LIGHT_COLOURS = np.eye(3)  # red, green and blue LEDs


# Renderer clients kept for reuse, with their bodies, keyed by the shapes they hold. Creating a
# mesh visual shape costs memory that PyBullet 3.2.7 never frees, neither at resetSimulation nor
# at disconnect. A closed sensor therefore parks its client in this pool, objects and all, and the
# next sensor with the same shapes takes it over: 200 make/close cycles then create one client
# and grow RSS by less than 30 MB (tests/test_envs_push.py::test_make_close_does_not_leak).
_IDLE: dict[tuple, list[tuple[int, dict[str, int]]]] = {}
_MAX_IDLE_PER_KEY = 4
_PARKED = ((10.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))  # far out of the camera's view


def _sphere_mesh(radius: float, n_lon: int = 64, n_lat: int = 32):
    """A finely tessellated sphere: PyBullet's built-in sphere visual is too coarse, and a 2 mm
    indentation of a 30 mm ball rendered as a thin stripe with it."""
    lat = np.linspace(0.0, np.pi, n_lat + 1)
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(lat, lon, indexing="ij")
    verts = radius * np.stack(
        [np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1
    ).reshape(-1, 3)
    idx = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            idx += [a, c, b, b, c, d]
    return verts.tolist(), idx


def hex_prism_mesh(across_flats: float, height: float):
    """A hexagonal nut body, axis along z, a flat facing +x (vertices at 30 + 60 k degrees)."""
    r = across_flats / np.sqrt(3.0)  # circumradius
    ang = np.deg2rad(30.0 + 60.0 * np.arange(6))
    ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
    verts = [[x, y, -height / 2] for x, y in ring] + [[x, y, height / 2] for x, y in ring]
    verts += [[0.0, 0.0, -height / 2], [0.0, 0.0, height / 2]]
    idx = []
    for k in range(6):
        a, b = k, (k + 1) % 6
        idx += [a, b, 6 + b, a, 6 + b, 6 + a]  # side
        idx += [12, b, a]  # bottom cap
        idx += [13, 6 + a, 6 + b]  # top cap
    return verts, idx


def marker_image(height: int, width: int, points: np.ndarray | None = None) -> np.ndarray:
    """Float image in [0, 1]: 1 on the gel, ``1 - MARKER_DARKNESS`` at the dots.

    Drawn at 4x resolution and area-averaged, so that dots have anti-aliased edges and
    sub-pixel displacements change the image smoothly.
    """
    up = 4
    img = np.zeros((height * up, width * up), np.float32)
    if points is None:
        points = marker_grid(height, width)
    spacing = min(height, width) / MARKERS_PER_SIDE
    radius = int(round(MARKER_RADIUS_FRACTION * spacing * up))
    for x, y in points:
        cv2.circle(img, (int(round(x * up)), int(round(y * up))), max(radius, 1), 1.0, -1)
    img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return 1.0 - MARKER_DARKNESS * img


def apply_markers(rgb: np.ndarray, markers: np.ndarray) -> np.ndarray:
    """Darken an RGB image (float or uint8, HxWx3) by a marker image; returns uint8."""
    return np.clip(rgb * markers[..., None], 0, 255).astype(np.uint8)


def marker_grid(height: int, width: int) -> np.ndarray:
    """Marker centres (x = column, y = row) in pixels, half a spacing from the edges."""
    sx, sy = width / MARKERS_PER_SIDE, height / MARKERS_PER_SIDE
    xs = (np.arange(MARKERS_PER_SIDE) + 0.5) * sx - 0.5
    ys = (np.arange(MARKERS_PER_SIDE) + 0.5) * sy - 0.5
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


class GelSightShader:
    """Turns an indentation map (mm) and a shear force into a GelSight-like RGB image."""

    def __init__(self, height: int, width: int, pad_size_m: float = PAD_SIZE_M):
        self.height, self.width = height, width
        self.pixel_mm = pad_size_m * 1e3 / width
        self.markers = marker_image(height, width)
        cols, rows = np.meshgrid(
            np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)
        )
        self._cols, self._rows = cols, rows
        scale = min(height, width) / 64.0
        self.px_per_n = SHEAR_PX_PER_N * scale
        self.max_shift_px = MAX_SHIFT_FRACTION * min(height, width) / MARKERS_PER_SIDE
        self.blur_sigma = min(height, width) / MARKERS_PER_SIDE
        self.reference = self._compose(np.zeros((height, width), np.float32), self.markers)

    def _compose(self, depth_mm: np.ndarray, markers: np.ndarray) -> np.ndarray:
        gy, gx = np.gradient(depth_mm / self.pixel_mm)
        # slope towards each light: a surface tilted towards a light reflects more of it
        shade = -(gx[..., None] * LIGHT_DIRECTIONS[:, 0] + gy[..., None] * LIGHT_DIRECTIONS[:, 1])
        rgb = BACKGROUND_RGB + LIGHT_GAIN * shade @ LIGHT_COLOURS
        return apply_markers(rgb, markers)

    def __call__(self, depth_mm: np.ndarray, shear_n) -> np.ndarray:
        """``shear_n``: lateral force of the object on the gel, (along columns, along rows) in N."""
        return self._compose(depth_mm, self.markers_for(depth_mm, shear_n))

    def markers_for(self, depth_mm: np.ndarray, shear_n) -> np.ndarray:
        """The marker image (see :func:`marker_image`) dragged by ``shear_n`` inside the contact
        (``depth_mm > 0``); also used by the TACTO backend, whose images have no markers."""
        shift = np.asarray(shear_n, dtype=np.float64) * self.px_per_n
        norm = float(np.hypot(*shift))
        if norm > self.max_shift_px:
            shift *= self.max_shift_px / norm
        contact = (depth_mm > 0).astype(np.float32)
        if norm > 1e-6 and contact.any():
            # The gel is dragged most inside the contact and less further away: a blurred contact
            # mask, peak-normalised, weights the displacement, so its spread grows with the shear.
            weight = cv2.GaussianBlur(contact, (0, 0), self.blur_sigma)
            weight /= max(float(weight.max()), 1e-6)
            map_x = self._cols - np.float32(shift[0]) * weight
            map_y = self._rows - np.float32(shift[1]) * weight
            return cv2.remap(
                self.markers, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
        return self.markers


class PybulletTactileSensor:
    """Gel pad depth camera rendered in its own PyBullet DIRECT client.

    Args:
        image_size: ``(height, width)`` of both images.
        gel_thickness_m: indentation saturates here (the gel cannot be pressed deeper).

    Args (continued):
        shapes: name -> ``("sphere", radius)``, ``("box", hx, hy, hz)`` or
            ``("hex_prism", across_flats, height)``, in metres: the objects the pad can touch.

    The client comes from a small process-wide pool of idle ones with the same shapes, or is
    created, and :meth:`close` parks it back there (see ``_IDLE``).
    """

    backend = "pybullet"

    def __init__(self, image_size, shapes: dict, gel_thickness_m: float = GEL_THICKNESS_M):
        self.height, self.width = image_size
        self.gel_thickness_m = gel_thickness_m
        self._key = tuple(sorted((name, tuple(spec)) for name, spec in shapes.items()))
        self.client, self._bodies = self._acquire()
        half = PAD_SIZE_M / 2
        d = CAMERA_DISTANCE_M
        # near plane well inside the gel so that a deep press saturates instead of being clipped
        self._near = d - 2 * gel_thickness_m - 1e-3
        self._far = d + 1e-3
        # Camera on the pad's -x axis looking along +x (out of the gel); image up = pad -z.
        self._view = p.computeViewMatrix([-d, 0, 0], [0, 0, 0], [0, 0, -1])
        k = self._near / d
        self._proj = p.computeProjectionMatrix(
            -half * k, half * k, -half * k, half * k, self._near, self._far
        )
        self.shader = GelSightShader(self.height, self.width)
        self._zero_depth = np.zeros((self.height, self.width), np.float32)

    # -- objects ----------------------------------------------------------------------------
    def _acquire(self):
        idle = _IDLE.get(self._key, [])
        while idle:
            client, bodies = idle.pop()
            if p.getConnectionInfo(client)["isConnected"]:
                return client, bodies
        client = p.connect(p.DIRECT)
        makers = {"sphere": self._sphere, "box": self._box, "hex_prism": self._hex_prism}
        bodies = {}
        for name, (kind, *dims) in self._key:
            if kind not in makers:
                raise ValueError(f"unknown tactile shape {kind!r}; known: {sorted(makers)}")
            geom, kwargs = makers[kind](*dims)
            vis = p.createVisualShape(geom, physicsClientId=client, **kwargs)
            bodies[name] = p.createMultiBody(
                0, -1, vis, basePosition=list(_PARKED[0]), physicsClientId=client
            )
        return client, bodies

    @staticmethod
    def _sphere(radius):
        verts, idx = _sphere_mesh(radius)
        return p.GEOM_MESH, {"vertices": verts, "indices": idx}

    @staticmethod
    def _box(hx, hy, hz):
        return p.GEOM_BOX, {"halfExtents": [hx, hy, hz]}

    @staticmethod
    def _hex_prism(across_flats, height):
        verts, idx = hex_prism_mesh(across_flats, height)
        return p.GEOM_MESH, {"vertices": verts, "indices": idx}

    # -- reading ----------------------------------------------------------------------------
    def idle(self):
        """Images of an untouched gel (no rendering needed)."""
        return self._zero_depth.copy(), self.shader.reference.copy()

    def render(self, poses_in_pad: dict, shear_n=(0.0, 0.0)):
        """Render the gel with objects at ``poses_in_pad`` (name -> (position, xyzw quaternion) in
        the pad surface frame: x = outward normal). Returns ``(depth_mm float32, rgb uint8)``."""
        for name, body in self._bodies.items():
            pos, quat = poses_in_pad.get(name, _PARKED)
            p.resetBasePositionAndOrientation(
                body, list(pos), list(quat), physicsClientId=self.client
            )
        img = p.getCameraImage(
            self.width,
            self.height,
            self._view,
            self._proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        zbuf = np.asarray(img[3], dtype=np.float64).reshape(self.height, self.width)
        n, f = self._near, self._far
        dist = f * n / (f - (f - n) * zbuf)
        depth_mm = np.clip(CAMERA_DISTANCE_M - dist, 0.0, self.gel_thickness_m) * 1e3
        depth_mm = depth_mm.astype(np.float32)
        return depth_mm, self.shader(depth_mm, shear_n)

    def close(self) -> None:
        if self.client is None:
            return
        idle = _IDLE.setdefault(self._key, [])
        if p.getConnectionInfo(self.client)["isConnected"]:
            if len(idle) < _MAX_IDLE_PER_KEY:
                for body in self._bodies.values():
                    p.resetBasePositionAndOrientation(
                        body, *map(list, _PARKED), physicsClientId=self.client
                    )
                idle.append((self.client, self._bodies))
            else:
                p.disconnect(self.client)
        self.client = None


TACTO_INSTALL_HINT = (
    "tactile_backend='tacto' needs the optional TACTO install (docs/envs.md, 'TACTO backend'): "
    "apt-get install libosmesa6; pip install -e '.[tacto]'; "
    "pip install --no-deps tacto==0.0.3 urdfpy==0.0.22 pyrender==0.1.45 (or `make tacto`)"
)
# The touched objects as TACTO loads them: URDFs (xml version 1.0, read by urdfpy) per shape kind.
TACTO_URDFS = {"sphere": "tacto_ball.urdf", "box": "tacto_box.urdf"}
TACTO_CONFIG = "tacto_pad.yml"


def import_tacto():
    """Import TACTO 0.0.3 with what it needs on a current stack; returns the module.

    Only this backend does this, and only when it is asked for: ``PYOPENGL_PLATFORM`` is set to
    ``osmesa`` (CPU rendering, Debian's ``libosmesa6``) unless the user has set it (``egl`` for a
    GPU), before OpenGL is first imported; and ``numpy.float``, removed in NumPy 2 but still used
    by TACTO and urdfpy, is restored as ``float`` where it is missing.
    """
    import importlib.util
    import sys
    import warnings

    if importlib.util.find_spec("tacto") is None:  # before touching anything
        raise ImportError(f"{TACTO_INSTALL_HINT} (tacto is not installed)")
    if "PYOPENGL_PLATFORM" not in os.environ:
        if "OpenGL" in sys.modules:
            warnings.warn(
                "OpenGL was imported before the TACTO backend could set PYOPENGL_PLATFORM; "
                "set PYOPENGL_PLATFORM=osmesa (or egl) before importing OpenGL if rendering fails",
                RuntimeWarning,
                stacklevel=3,
            )
        else:
            os.environ["PYOPENGL_PLATFORM"] = "osmesa"
    if "float" not in np.__dict__:
        # numpy 2 removed the alias; TACTO 0.0.3 and urdfpy 0.0.22 still use it
        np.float = float  # noqa: NPY001
    try:
        import tacto
    except ImportError as err:
        raise ImportError(f"{TACTO_INSTALL_HINT} ({type(err).__name__}: {err})") from err
    return tacto


class _Body:
    """What ``tacto.Sensor.add_body`` reads of a body (pybulletX.Body's attributes)."""

    def __init__(self, urdf_path: str, body_id: int):
        self.urdf_path, self.id, self.global_scaling = urdf_path, body_id, 1.0


def _context_key(ctx):
    """A hashable, stable id of an OpenGL context: OSMesa and EGL hand out a new ctypes pointer
    object for the same context at every call, and ctypes pointers hash by object identity."""
    import ctypes

    if isinstance(ctx, ctypes._Pointer | ctypes.c_void_p):
        return ctypes.cast(ctx, ctypes.c_void_p).value
    return ctx


def _stable_program_cache(renderer) -> None:
    """Stop pyrender 0.1.45 from compiling two shader programs at every render.

    ``ShaderProgramCache.get_program`` keys its programs by ``OpenGL.contextdata.getContext()``,
    which under OSMesa is a fresh pointer object each call: every render missed the cache, compiled
    its programs again and kept them, 6 MB per frame
    (tests/test_envs_tacto.py::test_many_frames_do_not_grow_memory). This wraps the cache of this
    one renderer so that a program is looked up by the context's address; nothing outside the
    TACTO backend's own renderer is changed.
    """
    import OpenGL.contextdata

    cache = renderer._program_cache
    base = type(cache)
    found: dict = {}

    class StableKeyProgramCache(base):
        def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
            key = (
                _context_key(OpenGL.contextdata.getContext()),
                vertex_shader,
                fragment_shader,
                geometry_shader,
                tuple(sorted((defines or {}).items())),
            )
            if key not in found:
                found[key] = base.get_program(
                    self, vertex_shader, fragment_shader, geometry_shader, defines
                )
            return found[key]

        def clear(self):
            base.clear(self)
            found.clear()

    cache.__class__ = StableKeyProgramCache


def _tacto_sensor_class(tacto):
    class EnvFedSensor(tacto.Sensor):
        """``tacto.Sensor`` whose contacts are given by the env (``touching``: TACTO object
        name -> normal force), which has already asked the physics client whether the pad is
        touched: the sensor's own client only mirrors poses and never steps, so it has no
        contact points of its own."""

        touching: dict = {}

        def get_force(self, cam_name):
            self.normal_forces[cam_name] = dict(self.touching)
            return self.normal_forces[cam_name]

    return EnvFedSensor


class TactoSensor:
    """The gel pad rendered by TACTO 0.0.3 (pyrender, OpenGL through OSMesa or EGL).

    Same contract as :class:`PybulletTactileSensor`: ``render(poses_in_pad, shear_n)`` returns
    ``(tactile_depth, tactile_rgb)``, indentation in mm (float32, ``image_size``, clipped to the
    3 mm gel) and an RGB image (uint8). A ``tacto.Sensor`` is set up from
    ``envs/assets/tacto_pad.yml`` (a flat 22 x 22 mm gel in the pad surface frame, a camera 0.1 m
    behind it, three coloured lights, no noise, no force shift) with its own PyBullet DIRECT client
    that holds the pad (the camera body, at the origin) and the objects loaded from their URDFs
    (``envs/assets/tacto_*.urdf``); each read places the objects at their poses in the pad
    frame there, and TACTO renders them. TACTO's depth (gel depth minus rendered depth, m) becomes
    the indentation in mm; both images are rendered square and resized to ``image_size``. TACTO
    draws no marker dots, so the RGB image is multiplied by the same marker grid, dragged by the
    same shear, as the pybullet backend's (:meth:`GelSightShader.markers_for`).

    :meth:`close` deletes the OpenGL context and disconnects the client.
    """

    backend = "tacto"

    def __init__(self, image_size, shapes: dict, gel_thickness_m: float = GEL_THICKNESS_M):
        from .robot import asset_path

        tacto = import_tacto()
        self.height, self.width = image_size
        self.gel_thickness_m = gel_thickness_m
        size = max(self.height, self.width)  # the pad is square: render square, then resize
        self.client = p.connect(p.DIRECT)
        self._sensor = None
        try:
            self._bodies = {}
            camera = p.createMultiBody(0, -1, -1, physicsClientId=self.client)
            for name, (kind, *dims) in sorted(shapes.items()):
                if kind not in TACTO_URDFS:
                    raise ValueError(
                        f"the tacto backend has no URDF for shape {kind!r}; known: "
                        f"{sorted(TACTO_URDFS)}"
                    )
                urdf = asset_path(TACTO_URDFS[kind])
                _check_urdf_dims(urdf, kind, dims)
                self._bodies[name] = (
                    p.loadURDF(
                        urdf, *map(list, _PARKED), useFixedBase=True, physicsClientId=self.client
                    ),
                    urdf,
                )
            try:
                self._sensor = _tacto_sensor_class(tacto)(
                    width=size,
                    height=size,
                    config_path=asset_path(TACTO_CONFIG),
                    visualize_gui=False,
                    show_depth=False,
                    cid=self.client,
                )
            except Exception as err:  # OpenGL / OSMesa missing or unusable
                raise RuntimeError(
                    f"TACTO could not create its renderer (PYOPENGL_PLATFORM="
                    f"{os.environ.get('PYOPENGL_PLATFORM')}): "
                    f"{type(err).__name__}: {err}. {TACTO_INSTALL_HINT}"
                ) from err
            _stable_program_cache(self._sensor.renderer.r._renderer)
            self._sensor.add_camera(camera, [-1])
            for body, urdf in self._bodies.values():
                self._sensor.add_body(_Body(urdf, body))
        except Exception:
            self.close()
            raise
        self.shader = GelSightShader(self.height, self.width)
        self._zero_depth = np.zeros((self.height, self.width), np.float32)
        background = self._resize(self._sensor.renderer._background_sim[0])
        self._idle_rgb = apply_markers(background, self.shader.markers)

    def _resize(self, img: np.ndarray) -> np.ndarray:
        if img.shape[:2] == (self.height, self.width):
            return img
        return cv2.resize(img, (self.width, self.height), interpolation=cv2.INTER_AREA)

    def idle(self):
        """Images of an untouched gel: TACTO's background with the marker grid at rest."""
        return self._zero_depth.copy(), self._idle_rgb.copy()

    def render(self, poses_in_pad: dict, shear_n=(0.0, 0.0)):
        """As :meth:`PybulletTactileSensor.render`: objects at ``poses_in_pad`` (name ->
        (position, xyzw quaternion) in the pad surface frame) touch the gel."""
        touching = {}
        for name, (body, _) in self._bodies.items():
            pos, quat = poses_in_pad.get(name, _PARKED)
            p.resetBasePositionAndOrientation(
                body, list(pos), list(quat), physicsClientId=self.client
            )
            if name in poses_in_pad:
                touching[f"{body}_-1"] = 0.0  # the value is unused: TACTO's force shift is off
        if not touching:
            return self.idle()
        self._sensor.touching = touching
        colors, depths = self._sensor.render()
        # tacto.Sensor.render returns the gel's depth minus the rendered depth: how far the
        # object reaches past the gel surface towards the camera, in metres.
        depth_mm = np.clip(depths[0], 0.0, self.gel_thickness_m) * 1e3
        depth_mm = self._resize(depth_mm.astype(np.float32))
        markers = self.shader.markers_for(depth_mm, shear_n)
        return depth_mm, apply_markers(self._resize(colors[0]), markers)

    def close(self) -> None:
        if self._sensor is not None:
            self._sensor.renderer.r.delete()  # the OpenGL context and its buffers
            self._sensor = None
        if self.client is not None:
            if p.getConnectionInfo(self.client)["isConnected"]:
                p.disconnect(self.client)
            self.client = None


def _check_urdf_dims(urdf: str, kind: str, dims) -> None:
    """The URDF's visual geometry must be the shape the physics client simulates."""
    import xml.etree.ElementTree as ET

    geom = ET.parse(urdf).find("link/visual/geometry")
    if kind == "sphere":
        got = [float(geom.find("sphere").get("radius"))]
    else:
        got = [float(v) / 2 for v in geom.find("box").get("size").split()]
    if not np.allclose(got, dims, rtol=0, atol=1e-9):
        raise ValueError(f"{urdf} has {kind} dimensions {got}, the env simulates {list(dims)}")


def make_tactile_sensor(backend: str, image_size, shapes: dict):
    if backend == "pybullet":
        return PybulletTactileSensor(image_size, shapes)
    if backend == "tacto":
        return TactoSensor(image_size, shapes)
    raise ValueError(f"tactile_backend must be 'pybullet' or 'tacto', got {backend!r}")
