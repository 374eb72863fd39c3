"""The top-view camera: where things appear, anti-aliasing, and the pallet always in view."""

import math

import numpy as np
import pytest

from forkctl import DOMAIN, GRIDS, KinematicSim, Pose2D, Situation, TopViewCamera
from forkctl.sim.camera import CameraColours
from forkctl.world import START_POSE, StartPerturbation

FLOOR = np.array(TopViewCamera().colours.floor)


def pallet_mask(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    return np.any(image != background, axis=-1)


def mirrored_scene(truck: Pose2D, pallet: Pose2D) -> tuple[Pose2D, Pose2D]:
    """The scene reflected in the world's x axis: every y and yaw negated."""
    return Pose2D(truck.x, -truck.y, -truck.yaw), Pose2D(pallet.x, -pallet.y, -pallet.yaw)


SCENES = [
    (Pose2D(0.3, 0.2, 0.4), Pose2D(6.0, 2.5, 0.9)),
    (Pose2D(0.0, 0.0, 0.0), Pose2D(6.0, 0.3, 0.1)),
    (START_POSE, Situation(5.0, -10.0, -45.0).pallet_pose),
]


def test_the_view_of_the_mirrored_scene_is_the_view_flipped_left_right():
    camera = TopViewCamera(resolution=160)
    for truck, pallet in SCENES:
        view = camera.render(truck, pallet)
        assert np.array_equal(camera.render(*mirrored_scene(truck, pallet)), view[:, ::-1])
        assert not np.array_equal(view, view[:, ::-1])  # the scene itself is not symmetric


def test_camera_puts_the_pallet_where_geometry_says():
    camera = TopViewCamera(resolution=320)
    truck = Pose2D(2.0, -1.0, 0.4)
    background = camera.render(truck, Pose2D(1e3, 1e3, 0.0))
    for forward, left, yaw in [(6.0, 0.0, 0.0), (9.0, 3.5, 0.7), (4.0, -5.0, -1.2)]:
        pallet = Pose2D(*truck.to_world(forward, left), truck.yaw + yaw)
        image = camera.render(truck, pallet)
        mask = pallet_mask(image, background)
        rows, cols = np.nonzero(mask)
        weights = np.abs(image.astype(float) - background).sum(axis=-1)[rows, cols]
        expected_row, expected_col = camera.truck_to_pixel(forward, left)
        assert np.average(rows + 0.5, weights=weights) == pytest.approx(expected_row, abs=1.0)
        assert np.average(cols + 0.5, weights=weights) == pytest.approx(expected_col, abs=1.0)
        # The covered area is the pallet's plan area (0.96 m²) in pixels, within the outline's AA.
        pixels = 0.96 / camera.pixel_size**2
        assert pixels * 0.9 < mask.sum() < pixels * 1.25


def test_forward_is_up_and_the_trucks_left_is_left():
    camera = TopViewCamera()
    truck = Pose2D(0.0, 0.0, 0.0)
    ahead_left = camera.render(truck, Pose2D(8.0, 4.0, 0.0))
    rows, cols = np.nonzero(np.any(ahead_left != camera.render(truck, Pose2D(1e3, 0, 0)), axis=-1))
    assert rows.mean() < camera.resolution / 2 and cols.mean() < camera.resolution / 2


def test_tines_and_body_are_visible_at_fixed_pixels():
    camera = TopViewCamera(resolution=640)  # a tine is 4 pixels wide here
    image = camera.render(START_POSE, Pose2D(1e3, 1e3, 0.0))
    row, col = camera.truck_to_pixel(0.9, 0.186)  # middle of the left tine
    assert np.all(image[int(row), int(col)] == camera.colours.tine)
    row, col = camera.truck_to_pixel(-0.3, 0.0)  # the body behind the carriage
    assert np.all(image[int(row), int(col)] == camera.colours.body)


def test_edges_are_anti_aliased():
    camera = TopViewCamera()
    image = camera.render(START_POSE, Pose2D(0.0, -10.0, -math.pi / 2 + 0.3))
    # Along a row through the pallet there are intermediate shades, not just two colours.
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert len(colours) > 20


def test_the_entry_face_is_marked_so_orientation_shows():
    camera = TopViewCamera(resolution=480)
    front = camera.render(START_POSE, Pose2D(0.0, -6.0, -math.pi / 2))
    back = camera.render(START_POSE, Pose2D(0.0, -6.0, math.pi / 2))
    assert not np.array_equal(front, back)
    row, col = camera.truck_to_pixel(6.0 - 0.6 + 0.04, 0.3)  # near edge of the entry face
    assert np.all(np.abs(front[int(row), int(col)].astype(int) - camera.colours.entry_mark) < 30)


def test_resolution_is_a_setting():
    assert TopViewCamera(resolution=960).render(START_POSE, Pose2D(0, -10, -1.5)).shape == (
        960,
        960,
        3,
    )
    sim = KinematicSim(camera=TopViewCamera(resolution=96))
    assert sim.reset(Situation(0, -10, 0)).image.shape == (96, 96, 3)


def test_render_off_gives_an_empty_image():
    observation = KinematicSim(render=False).reset(Situation(0, -10, 0))
    assert observation.image.shape == (0, 0, 3)


def test_pallet_fully_visible_at_the_start_of_every_grid_situation_and_the_domain():
    camera = TopViewCamera()
    situations = [s for grid in GRIDS.values() for s in grid]
    situations += list(DOMAIN.corners()) + list(DOMAIN.sample(200, seed=0))
    # The worst start perturbation in each direction.
    (position, yaw) = StartPerturbation().max_offset
    starts = [
        Pose2D(START_POSE.x + dx, START_POSE.y + dy, START_POSE.yaw + dyaw)
        for dx in (-position, position)
        for dy in (-position, position)
        for dyaw in (-yaw, yaw)
    ]
    for situation in situations:
        for start in starts:
            assert camera.pallet_fully_visible(start, situation.pallet_pose), situation


def test_pallet_leaving_the_view_renders_partially_without_error():
    camera = TopViewCamera()
    for forward in (-0.5, 14.3, 14.8, 30.0):
        image = camera.render(Pose2D(0, 0, 0), Pose2D(forward, 7.4, 0.3))
        assert image.shape == (160, 160, 3)


def test_cameras_of_one_configuration_share_their_static_layers_read_only():
    a, b = TopViewCamera(resolution=64), TopViewCamera(resolution=64)
    assert a._background is b._background and a._texture is b._texture
    assert not a._background.flags.writeable and not a._texture.flags.writeable
    other = TopViewCamera(resolution=64, colours=CameraColours(floor=(0, 0, 0)))
    assert other._background is not a._background
    assert tuple(other._background[0, 0, :3]) != tuple(a._background[0, 0, :3])
    assert np.array_equal(TopViewCamera(resolution=64)._background, a._background)
