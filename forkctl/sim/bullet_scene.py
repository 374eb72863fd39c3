"""The pybullet scene of ``BulletSim``: the truck's URDF, the Euro pallet body, the floor,
and the two cameras.

The truck (``forklift_urdf``) is generated from ``ForkliftParams``; the defaults' file
is checked in as ``assets/forklift.urdf`` (a test keeps the two equal). Its base link,
``chassis``, has its frame at the front-axle centre on the floor (the truck's reference
point), x towards the forks; it carries the body and the two tines as collision boxes.
Four joints hang off it: the two passive front load wheels (``continuous``, about y),
the rear ``swivel`` (``revolute`` about z, ±``max_swivel``, counter-clockwise positive
as in the kinematic model) and under it the driven rear wheel (``continuous``).

Masses and inertias, engineering choices for a small (1.5 t class) electric
counterbalance truck: chassis 2400 kg with its centre of mass 0.95 m behind the front
axle and 0.55 m up (the counterweight puts 59 % of the static load on the rear wheel,
which must carry the traction), inertia of a solid box of the body's size; load wheels
25 kg, drive wheel 35 kg, swivel carrier 15 kg, all 0.19 m in radius. The tines are
0.04 m thick, 0.02 m above the floor: they pass under the pallet's cross boards (0.100 m).

The pallet (``add_pallet``) is one rigid body of 25 kg: three block strips (the bottom
boards and blocks, 0–0.100 m), three cross boards (0.100–0.122 m) and five top boards
(0.122–0.144 m) as collision boxes, coloured like ``TopViewCamera``'s pallet, the entry
ends of the top boards painted red.

Cameras, both rendered by pybullet's TinyRenderer (CPU, headless; no lighting, so each
surface has exactly its colour, like the kinematic camera's):

- ``top``: the egocentric top view, the same window as ``TopViewCamera`` (``extent`` m
  square, ``behind`` m behind the front axle, row 0 ahead, column 0 on the left). It is
  orthographic in effect: TinyRenderer has no orthographic mode, so the camera looks
  down from 1 km with a field of view that spans the window on the floor; a point at the
  truck's roof (2 m) is imaged 0.2 % off the orthographic position, a pallet's top
  0.014 %. It renders at ``supersample``× the resolution and box-averages, the
  anti-aliasing that the kinematic camera computes exactly, and its window is shifted
  by half a rendered pixel, because TinyRenderer samples pixels at a corner, not at the
  centre as the kinematic camera does.
- ``mast``: a perspective camera on the mast, 2.3 m up at the carriage, looking ahead and
  down at the floor 4 m before the forks (75° field of view).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from PIL import Image

from forkctl.kinematics.params import ForkliftParams
from forkctl.sim.camera import CameraColours, TopViewCamera
from forkctl.types import IMAGE_RESOLUTION, Pose2D
from forkctl.world.pallet import EuroPallet

ASSETS = Path(__file__).parent / "assets"
DEFAULT_URDF = ASSETS / "forklift.urdf"
"""The checked-in URDF of ``ForkliftParams()``."""


@dataclass(frozen=True)
class TruckBuild:
    """The physical build of the truck that ``ForkliftParams`` does not say (see module)."""

    chassis_mass: float = 2400.0
    centre_of_mass: tuple[float, float] = (-0.95, 0.55)
    """``(x, z)`` of the chassis' centre of mass in the truck frame, m."""
    body_clearance: float = 0.10
    """Height of the body's underside, m."""
    body_height: float = 2.0
    """Height of the body's top (the overhead guard), m."""
    wheel_radius: float = 0.19
    load_wheel_mass: float = 25.0
    load_wheel_width: float = 0.12
    load_wheel_track: float = 0.84
    """Distance between the load wheels' centres, m."""
    drive_wheel_mass: float = 35.0
    drive_wheel_width: float = 0.14
    swivel_mass: float = 15.0
    tine_thickness: float = 0.04
    tine_clearance: float = 0.02
    """Height of the tines' underside above the floor, m."""
    pallet_mass: float = 25.0


PALLET_STRIP_TOP = 0.100
PALLET_CROSS_TOP = 0.122


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (
        mass * (sy**2 + sz**2) / 12,
        mass * (sx**2 + sz**2) / 12,
        mass * (sx**2 + sy**2) / 12,
    )


def _cylinder_inertia(mass: float, radius: float, width: float) -> tuple[float, float, float]:
    """About a y-axis cylinder: ``(ixx, iyy, izz)``."""
    side = mass * (3 * radius**2 + width**2) / 12
    return side, mass * radius**2 / 2, side


def _rgba(colour: tuple[int, int, int]) -> str:
    return " ".join(f"{c / 255:.6f}" for c in colour) + " 1"


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def forklift_urdf(
    params: ForkliftParams = ForkliftParams(),
    build: TruckBuild = TruckBuild(),
    colours: CameraColours = CameraColours(),
) -> str:
    """The truck's URDF text for ``params`` (see the module docstring)."""
    heel, tip = params.fork_heel, params.tine_tip
    body_x = heel - params.body_length / 2
    body_z = (build.body_clearance + build.body_height) / 2
    body_size = (params.body_length, params.body_width, build.body_height - build.body_clearance)
    tine_size = (params.tine_length, params.tine_width, build.tine_thickness)
    tine_x, tine_z = (heel + tip) / 2, build.tine_clearance + build.tine_thickness / 2
    cx, cz = build.centre_of_mass
    ixx, iyy, izz = _box_inertia(build.chassis_mass, *body_size)
    r = build.wheel_radius

    def box(kind: str, xyz, size, material: str = "") -> str:
        colour = f'<material name="{material}"/>' if material else ""
        return (
            f'    <{kind}><origin xyz="{_f(*xyz)}"/><geometry><box size="{_f(*size)}"/>'
            f"</geometry>{colour}</{kind}>\n"
        )

    def wheel_link(name: str, mass: float, width: float) -> str:
        wxx, wyy, wzz = _cylinder_inertia(mass, r, width)
        cylinder = f'<geometry><cylinder radius="{_f(r)}" length="{_f(width)}"/></geometry>'
        return (
            f'  <link name="{name}">\n'
            f'    <inertial><mass value="{_f(mass)}"/>'
            f'<inertia ixx="{_f(wxx)}" iyy="{_f(wyy)}" izz="{_f(wzz)}" ixy="0" ixz="0" iyz="0"/>'
            "</inertial>\n"
            f'    <collision><origin rpy="1.5707963 0 0"/>{cylinder}</collision>\n'
            f'    <visual><origin rpy="1.5707963 0 0"/>{cylinder}<material name="tine"/></visual>\n'
            "  </link>\n"
        )

    def joint(name: str, kind: str, parent: str, child: str, xyz, axis, limit: str = "") -> str:
        return (
            f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{_f(*xyz)}"/><axis xyz="{_f(*axis)}"/>'
            f"{limit}</joint>\n"
        )

    sxx, syy, szz = _box_inertia(build.swivel_mass, 0.2, 0.2, 0.1)
    swivel_limit = (
        f'<limit lower="{_f(-params.max_swivel)}" upper="{_f(params.max_swivel)}" '
        f'effort="20000" velocity="{_f(4 * params.swivel_rate_limit)}"/>'
    )
    track = build.load_wheel_track / 2
    text = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by forkctl.sim.bullet_scene.forklift_urdf(ForkliftParams()); "
        "do not edit by hand. -->\n"
        '<robot name="forklift">\n'
        f'  <material name="body"><color rgba="{_rgba(colours.body)}"/></material>\n'
        f'  <material name="tine"><color rgba="{_rgba(colours.tine)}"/></material>\n'
        '  <link name="chassis">\n'
        f'    <inertial><origin xyz="{_f(cx, 0, cz)}"/><mass value="{_f(build.chassis_mass)}"/>'
        f'<inertia ixx="{_f(ixx)}" iyy="{_f(iyy)}" izz="{_f(izz)}" ixy="0" ixz="0" iyz="0"/>'
        "</inertial>\n"
        + box("visual", (body_x, 0, body_z), body_size, "body")
        + box("collision", (body_x, 0, body_z), body_size)
    )
    for side in (1, -1):
        xyz = (tine_x, side * params.tine_offset, tine_z)
        text += box("visual", xyz, tine_size, "tine") + box("collision", xyz, tine_size)
    text += "  </link>\n"
    text += wheel_link("load_wheel_left", build.load_wheel_mass, build.load_wheel_width)
    text += wheel_link("load_wheel_right", build.load_wheel_mass, build.load_wheel_width)
    text += (
        '  <link name="swivel_carrier">\n'
        f'    <inertial><mass value="{_f(build.swivel_mass)}"/>'
        f'<inertia ixx="{_f(sxx)}" iyy="{_f(syy)}" izz="{_f(szz)}" ixy="0" ixz="0" iyz="0"/>'
        "</inertial>\n  </link>\n"
    )
    text += wheel_link("drive_wheel", build.drive_wheel_mass, build.drive_wheel_width)
    text += joint(
        "load_axle_left", "continuous", "chassis", "load_wheel_left", (0, track, r), (0, 1, 0)
    )
    text += joint(
        "load_axle_right", "continuous", "chassis", "load_wheel_right", (0, -track, r), (0, 1, 0)
    )
    text += joint(
        "swivel",
        "revolute",
        "chassis",
        "swivel_carrier",
        (-params.wheelbase, 0, r),
        (0, 0, 1),
        swivel_limit,
    )
    text += joint("drive_axle", "continuous", "swivel_carrier", "drive_wheel", (0, 0, 0), (0, 1, 0))
    text += "</robot>\n"
    return text


def pallet_boxes(pallet: EuroPallet, colours: CameraColours = CameraColours()):
    """``[(centre xyz, half extents, rgb, collides)]`` of the pallet's parts, pallet frame."""
    parts = []

    def add(corners: np.ndarray, z0: float, z1: float, colour, collides: bool = True) -> None:
        (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
        centre = ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2)
        half = ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2)
        parts.append((centre, half, colour, collides))

    for strip in pallet.block_strips:
        add(strip, 0.0, PALLET_STRIP_TOP, colours.cross_board)
    for board in pallet.cross_boards:
        add(board, PALLET_STRIP_TOP, PALLET_CROSS_TOP, colours.cross_board)
    mark_end = pallet.entry_face_x + colours.entry_mark_length
    for board in pallet.top_boards:
        add(board, PALLET_CROSS_TOP, pallet.height, colours.top_board)
        mark = board.copy()
        mark[:, 0] = np.minimum(mark[:, 0], mark_end)
        # The paint: a visual skin on the board's entry end, not a collision shape.
        add(mark, pallet.height, pallet.height + 0.001, colours.entry_mark, collides=False)
    return parts


def add_pallet(client, pallet: EuroPallet, pose: Pose2D, mass: float, colours=CameraColours()):
    """Create the pallet body at ``pose`` (on the floor) in ``client``; returns its id.

    ``mass = 0`` makes it static (the renderer's scene)."""
    parts = pallet_boxes(pallet, colours)
    solid = [p for p in parts if p[3]]
    collision = client.createCollisionShapeArray(
        [client.GEOM_BOX] * len(solid),
        halfExtents=[p[1] for p in solid],
        collisionFramePositions=[p[0] for p in solid],
    )
    visual = client.createVisualShapeArray(
        [client.GEOM_BOX] * len(parts),
        halfExtents=[p[1] for p in parts],
        visualFramePositions=[p[0] for p in parts],
        rgbaColors=[[c / 255 for c in p[2]] + [1.0] for p in parts],
    )
    return client.createMultiBody(
        baseMass=mass,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=[pose.x, pose.y, 0.0],
        baseOrientation=client.getQuaternionFromEuler([0.0, 0.0, pose.yaw]),
        baseInertialFramePosition=[0.0, 0.0, pallet.height / 2],
    )


def add_floor(client, half_size: float = 60.0) -> int:
    """A static floor slab (top at z = 0); returns its id.

    It is not drawn: the cameras paint the background in the floor's colour, which
    costs nothing, where TinyRenderer would spend most of a frame rasterizing a floor
    that fills every pixel."""
    half = [half_size, half_size, 0.05]
    collision = client.createCollisionShape(client.GEOM_BOX, halfExtents=half)
    # A body without a visual shape would be drawn from its collision shape; a speck
    # far below the floor, out of every camera's depth range, stands in.
    speck = client.createVisualShape(
        client.GEOM_BOX, halfExtents=[1e-3] * 3, visualFramePosition=[0.0, 0.0, -100.0]
    )
    return client.createMultiBody(0.0, collision, speck, [0.0, 0.0, -0.05])


def load_truck(client, params: ForkliftParams, pose: Pose2D, build: TruckBuild, fixed=False) -> int:
    """Load the truck's URDF (the checked-in one for the default params) at ``pose``."""
    import tempfile

    orientation = client.getQuaternionFromEuler([0.0, 0.0, pose.yaw])
    position = [pose.x, pose.y, 0.0]
    if params == ForkliftParams() and build == TruckBuild():
        return client.loadURDF(str(DEFAULT_URDF), position, orientation, useFixedBase=fixed)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "forklift.urdf"
        path.write_text(forklift_urdf(params, build))
        return client.loadURDF(str(path), position, orientation, useFixedBase=fixed)


def connect():
    """A new headless pybullet client (``DIRECT``), without the banners pybullet prints to
    the process's standard output and error on import and on every connection."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    sink = os.open(os.devnull, os.O_WRONLY)
    os.dup2(sink, 1)
    os.dup2(sink, 2)
    try:
        try:
            import pybullet
            from pybullet_utils.bullet_client import BulletClient
        except ImportError as error:
            raise ImportError("pybullet is missing: pip install 'forkctl[pybullet]'") from error
        return BulletClient(connection_mode=pybullet.DIRECT)
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for descriptor in (*saved, sink):
            os.close(descriptor)


CAMERAS = ("top", "mast")
"""The cameras ``BulletSim`` can observe with."""

_TOP_HEIGHT = 1000.0
_CLEAR = np.array([255, 255, 255, 255], np.uint8).view(np.uint32)[0]
_FLAT_LIGHT = {"lightAmbientCoeff": 1.0, "lightDiffuseCoeff": 0.0, "lightSpecularCoeff": 0.0}


@dataclass(frozen=True)
class BulletCamera:
    """How ``render`` looks: which camera, the image side, the top view's window."""

    kind: str = "top"
    resolution: int = IMAGE_RESOLUTION
    supersample: int = 2
    extent: float = 15.0
    behind: float = 0.75
    mast_height: float = 2.3
    mast_look_ahead: float = 4.0
    mast_fov_deg: float = 75.0

    def __post_init__(self) -> None:
        if self.kind not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {self.kind!r}")
        if self.resolution < 8 or self.supersample < 1:
            raise ValueError("camera resolution must be at least 8 and supersample at least 1")

    @cached_property
    def _top_projection(self) -> list[float]:
        import pybullet

        fov = math.degrees(2 * math.atan(self.extent / 2 / _TOP_HEIGHT))
        return pybullet.computeProjectionMatrixFOV(fov, 1.0, _TOP_HEIGHT - 20, _TOP_HEIGHT + 20)

    @cached_property
    def _mast_projection(self) -> list[float]:
        import pybullet

        return pybullet.computeProjectionMatrixFOV(self.mast_fov_deg, 1.0, 0.1, 60.0)

    floor: tuple[int, int, int] = CameraColours().floor
    """The floor's colour (the background of every frame), RGB."""

    def render(self, client, truck: Pose2D, fork_heel: float) -> np.ndarray:
        """The ``(resolution, resolution, 3) uint8`` image from the truck at ``truck``."""
        c, s = math.cos(truck.yaw), math.sin(truck.yaw)
        side = self.resolution * self.supersample  # rendered pixels per image side
        if self.kind == "top":
            # The window's centre in the truck frame, moved by half a rendered pixel forward
            # and to the right: TinyRenderer samples each pixel at its corner (row r at
            # x = centre − ½ px, column k at y = centre + ½ px), the kinematic camera at
            # its centre; after the shift both sample the same points.
            half = self.extent / (2 * side)
            ahead = self.extent / 2 - self.behind + half
            x, y = truck.x + c * ahead + s * half, truck.y + s * ahead - c * half
            view = client.computeViewMatrix([x, y, _TOP_HEIGHT], [x, y, 0.0], [c, s, 0.0])
            projection = self._top_projection
        else:
            eye = [truck.x + c * fork_heel, truck.y + s * fork_heel, self.mast_height]
            reach = fork_heel + self.mast_look_ahead
            target = [truck.x + c * reach, truck.y + s * reach, 0.0]
            view = client.computeViewMatrix(eye, target, [0.0, 0.0, 1.0])
            projection = self._mast_projection
        _w, _h, rgba, _depth, _seg = client.getCameraImage(
            side,
            side,
            view,
            projection,
            renderer=client.ER_TINY_RENDERER,
            shadow=0,
            flags=client.ER_NO_SEGMENTATION_MASK,
            **_FLAT_LIGHT,
        )
        # RGBA words; TinyRenderer clears to opaque white, which no surface here is.
        words = np.asarray(rgba, dtype=np.uint8).reshape(side, side, 4).view(np.uint32)[..., 0]
        words = np.where(words == _CLEAR, self._floor_word, words)
        pixels = words.view(np.uint8).reshape(side, side, 4)
        if self.supersample > 1:  # box average of each block (Pillow, within a grey level)
            pixels = np.asarray(Image.fromarray(pixels, "RGBA").reduce(self.supersample))
        return np.ascontiguousarray(pixels[..., :3])

    @cached_property
    def _floor_word(self) -> np.uint32:
        return np.array([*self.floor, 255], np.uint8).view(np.uint32)[0]


class BulletTopViewCamera:
    """``BulletSim``'s top view as a ``TopViewRenderer``: any relative pose, no driving.

    A scene of its own (floor, the truck's body and tines, the pallet), rendered by the
    same pybullet camera as ``BulletSim``'s observations; the pixel geometry is
    ``TopViewCamera``'s (the same window).
    """

    def __init__(
        self,
        resolution: int = IMAGE_RESOLUTION,
        params: ForkliftParams = ForkliftParams(),
        pallet: EuroPallet = EuroPallet(),
        build: TruckBuild = TruckBuild(),
        supersample: int = 2,
    ) -> None:
        self.resolution = resolution
        self.params, self.pallet, self.build = params, pallet, build
        self.camera = BulletCamera("top", resolution, supersample)
        self._geometry = TopViewCamera(
            resolution=resolution, params=params, pallet=pallet, oversample=1
        )
        self._client = connect()
        add_floor(self._client)
        self._truck = load_truck(self._client, params, Pose2D(0, 0, 0), build, fixed=True)
        self._pallet = add_pallet(self._client, pallet, Pose2D(1e3, 1e3, 0.0), mass=0.0)

    def __getstate__(self):  # pickled as its arguments: a pybullet client does not travel
        return (self.resolution, self.params, self.pallet, self.build, self.camera.supersample)

    def __setstate__(self, state) -> None:
        self.__init__(*state)

    def render(self, truck: Pose2D, pallet_pose: Pose2D) -> np.ndarray:
        local = truck.to_local(pallet_pose.x, pallet_pose.y)
        yaw = pallet_pose.yaw - truck.yaw
        client = self._client
        client.resetBasePositionAndOrientation(
            self._pallet, [local[0], local[1], 0.0], client.getQuaternionFromEuler([0, 0, yaw])
        )
        return self.camera.render(client, Pose2D(0.0, 0.0, 0.0), self.params.fork_heel)

    def pixel_to_truck(self, row, col):
        return self._geometry.pixel_to_truck(row, col)

    def truck_to_pixel(self, x, y):
        return self._geometry.truck_to_pixel(x, y)

    def pallet_fully_visible(self, truck: Pose2D, pallet_pose: Pose2D) -> bool:
        return self._geometry.pallet_fully_visible(truck, pallet_pose)
