"""Pallet geometry, grids, start perturbation, success and contact on hand-built poses."""

import math

import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from forkctl import (
    DOMAIN,
    KNOWN,
    UNKNOWN_BOTH,
    UNKNOWN_POSITION,
    EuroPallet,
    ForkliftParams,
    Pose2D,
    Situation,
)
from forkctl.kinematics import TruckFootprint
from forkctl.kinematics.footprint import transform_points
from forkctl.world import Domain, StartPerturbation, check_contact, check_success, overlaps_pallet

PARAMS = ForkliftParams()
PALLET_POSE = Pose2D(0.0, -10.0, -math.pi / 2)  # θ = 0: entry face towards the truck at the origin


def truck_at_depth(
    depth: float, lateral: float = 0.0, heading: float = 0.0, pallet_pose: Pose2D = PALLET_POSE
):
    """The truck pose whose tine tips are ``depth`` past the entry face of ``pallet_pose``."""
    # In the pallet frame the truck drives along +x; tips at x = −0.6 + depth.
    x_local = -0.6 + depth - PARAMS.tine_tip
    truck_local = (x_local, lateral)
    x, y = pallet_pose.to_world(*truck_local)
    return Pose2D(x, y, pallet_pose.yaw + heading)


def test_euro_pallet_dimensions(pallet):
    assert pallet.pocket_width == pytest.approx(0.2275)
    assert pallet.pocket_centre == pytest.approx(0.18625)
    widths = [r[:, 1].max() - r[:, 1].min() for r in pallet.block_strips]
    assert widths == pytest.approx([0.100, 0.145, 0.100])
    assert sum(widths) + 2 * pallet.pocket_width == pytest.approx(0.800)
    assert all(r[:, 0].max() - r[:, 0].min() == pytest.approx(1.2) for r in pallet.block_strips)
    assert pallet.outline_geometry.area == pytest.approx(0.96)
    assert sum(b[:, 1].max() - b[:, 1].min() for b in pallet.top_boards) == pytest.approx(0.635)


def test_grids_have_the_papers_sizes_and_values():
    assert len(KNOWN) == 57 and len(UNKNOWN_POSITION) == 19 and len(UNKNOWN_BOTH) == 18
    assert {s.x for s in KNOWN} == {0.0, -5.0, 5.0} and {s.y for s in KNOWN} == {-10.0}
    assert sorted({s.yaw_deg for s in KNOWN}) == [float(t) for t in range(-45, 46, 5)]
    assert {s.x for s in UNKNOWN_POSITION} == {-2.5}
    assert sorted(s.yaw_deg for s in UNKNOWN_BOTH) == [t - 42.5 for t in range(0, 86, 5)]


def test_situation_zero_faces_the_truck():
    pose = Situation(0.0, -10.0, 0.0).pallet_pose
    assert pose.yaw == pytest.approx(-math.pi / 2)  # forks travel along −y, like the truck heads
    assert Situation(0.0, -10.0, 30.0).pallet_pose.yaw == pytest.approx(math.radians(-60))


def test_start_perturbation_is_small_and_seeded():
    perturbation = StartPerturbation()
    poses = [perturbation.start_pose(seed) for seed in range(50)]
    assert perturbation.start_pose(3) == poses[3]
    assert len({p.x for p in poses}) == 50
    assert max(math.hypot(p.x, p.y) for p in poses) < 0.09  # a few cm
    assert max(abs(p.yaw + math.pi / 2) for p in poses) < math.radians(1.6)  # about a degree


def test_domain_sample_is_seeded_and_inside():
    sample = DOMAIN.sample(100, seed=1)
    assert sample == DOMAIN.sample(100, seed=1) and sample != DOMAIN.sample(100, seed=2)
    assert all(-6 <= s.x <= 6 and -12 <= s.y <= -8 and -45 <= s.yaw_deg <= 45 for s in sample)


def test_stratified_situations_fill_every_slice_of_every_axis():
    sample = DOMAIN.stratified(40, seed=7)
    assert sample == DOMAIN.stratified(40, seed=7) and sample != DOMAIN.stratified(40, seed=8)
    for axis, (low, high) in zip(("x", "y", "yaw_deg"), (DOMAIN.x, DOMAIN.y, DOMAIN.yaw_deg)):
        slices = sorted(int((getattr(s, axis) - low) / (high - low) * 40) for s in sample)
        assert slices == list(range(40)), axis  # one situation per fortieth of the axis
    with pytest.raises(ValueError):
        DOMAIN.stratified(0)


def test_the_domain_around_the_known_grid_is_its_box_at_one_distance():
    box = Domain.around(KNOWN)
    assert (box.x, box.y, box.yaw_deg) == ((-5.0, 5.0), (-10.0, -10.0), (-45.0, 45.0))
    inside = box.stratified(20, seed=0)
    assert {s.y for s in inside} == {-10.0}
    assert all(-5 <= s.x <= 5 and -45 <= s.yaw_deg <= 45 for s in inside)
    assert all(box.x[0] <= s.x <= box.x[1] for s in UNKNOWN_BOTH)
    with pytest.raises(ValueError):
        Domain.around([])


def test_fully_inserted_and_stopped_is_success():
    check = check_success(truck_at_depth(1.10), 0.0, PALLET_POSE)
    assert check.success and check.correct_face and check.tines_in_pockets and check.stopped
    assert check.insertion_depth == pytest.approx(1.10)
    assert check.lateral_error == pytest.approx(0.0, abs=1e-12)
    assert check.heading_error == pytest.approx(0.0, abs=1e-12)
    assert not check_contact(truck_at_depth(1.10), PALLET_POSE).in_contact


def test_still_moving_is_not_success():
    check = check_success(truck_at_depth(1.10), 0.05, PALLET_POSE)
    assert not check.success and not check.stopped


def test_half_in_is_not_success():
    check = check_success(truck_at_depth(0.6), 0.0, PALLET_POSE)
    assert not check.success and check.tines_in_pockets
    assert check.insertion_depth == pytest.approx(0.6)


def test_depth_threshold_is_1_05_m():
    assert not check_success(truck_at_depth(1.049), 0.0, PALLET_POSE).success
    assert check_success(truck_at_depth(1.051), 0.0, PALLET_POSE).success


def test_wrong_face_is_not_success():
    # Same pallet turned by 180°: the truck now enters through the back face.
    back = Pose2D(PALLET_POSE.x, PALLET_POSE.y, PALLET_POSE.yaw + math.pi)
    truck = truck_at_depth(1.10)
    check = check_success(truck, 0.0, back)
    assert not check.correct_face and not check.success
    assert check.insertion_depth == pytest.approx(1.10)  # deep enough, tines even in pockets
    assert check.tines_in_pockets


def test_tine_on_a_block_is_contact_and_not_success():
    # Shifted sideways by 0.14 m the left tine lies over the outer strip.
    truck = truck_at_depth(1.10, lateral=0.14)
    check = check_success(truck, 0.0, PALLET_POSE)
    contact = check_contact(truck, PALLET_POSE)
    assert not check.success and not check.tines_in_pockets
    assert contact.in_contact and contact.tine_area > 0.01 and contact.body_area == 0.0
    assert check.lateral_error == pytest.approx(0.14)


def test_body_against_the_pallet_is_body_contact():
    truck = truck_at_depth(1.25)  # carriage face 0.1 m inside the pallet
    contact = check_contact(truck, PALLET_POSE)
    assert contact.body_area == pytest.approx(0.10 * 0.80)


def test_lateral_slack_inside_pockets_is_still_clean():
    slack = (0.2275 - 0.10) / 2 - 0.005
    truck = truck_at_depth(1.10, lateral=slack)
    assert check_success(truck, 0.0, PALLET_POSE).success
    assert not check_contact(truck, PALLET_POSE).in_contact


@pytest.mark.parametrize(
    "pose, expected",
    [
        (truck_at_depth(1.10), True),
        (truck_at_depth(-0.5), False),
        (Pose2D(0.0, 0.0, -math.pi / 2), False),
        (truck_at_depth(1.10, lateral=0.5), True),
        (truck_at_depth(0.02, lateral=1.0), False),
    ],
)
def test_overlap_broadphase_agrees_with_shapely(pose, expected):
    footprint = TruckFootprint.from_params(PARAMS)
    pallet = EuroPallet()
    polygons = [footprint.body_polygon(pose), *footprint.tine_polygons(pose)]
    outline = pallet.outline_geometry
    world_outline = shapely.Polygon(transform_points(pallet.outline, PALLET_POSE))
    shapely_says = any(p.intersection(world_outline).area > 0 for p in polygons)
    assert overlaps_pallet(pose, PALLET_POSE, footprint, pallet) == shapely_says == expected
    assert outline.area == pytest.approx(0.96)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-4, 4), st.floats(-4, 4), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi)
)
def test_overlap_broadphase_is_exact_for_random_poses(x, y, yaw, pallet_yaw):
    footprint, pallet = TruckFootprint.from_params(PARAMS), EuroPallet()
    pallet_pose, truck = Pose2D(0.0, 0.0, pallet_yaw), Pose2D(x, y, yaw)
    world_outline = shapely.Polygon(transform_points(pallet.outline, pallet_pose))
    parts = [footprint.body_polygon(truck), *footprint.tine_polygons(truck)]
    area = sum(p.intersection(world_outline).area for p in parts)
    fast = overlaps_pallet(truck, pallet_pose, footprint, pallet)
    if area > 1e-9:
        assert fast
    if not fast:
        assert area <= 1e-9


def test_the_lanes_checks_are_the_single_checks_on_random_poses():
    """``check_lanes`` (numpy, for the batch simulator) gives ``overlaps_pallet``,
    ``check_contact``'s area and ``check_success`` of each pose, near the pockets, beside
    and behind the pallet, forks pointing either way."""
    import numpy as np

    from forkctl.kinematics.footprint import TruckFootprint
    from forkctl.kinematics.params import ForkliftParams
    from forkctl.types import Pose2D
    from forkctl.world.pallet import EuroPallet
    from forkctl.world.success import check_contact, check_lanes, check_success, overlaps_pallet

    params, pallet = ForkliftParams(), EuroPallet()
    footprint = TruckFootprint.from_params(params)
    rng = np.random.default_rng(4)
    n = 1500
    relative = np.c_[rng.uniform(-3.5, 1.5, n), rng.uniform(-0.8, 0.8, n), rng.normal(0, 0.3, n)]
    inserted = slice(0, 500)  # about full insertion, nearly aligned: successes and grazes
    relative[inserted, 0] = rng.uniform(-1.1, -0.9, 500)
    relative[inserted, 1] = rng.normal(0, 0.02, 500)
    relative[inserted, 2] = rng.normal(0, 0.01, 500)
    relative[500:560, 2] += np.pi  # forks pointing out of the pallet
    speeds = rng.uniform(-0.03, 0.03, n)
    lanes = check_lanes(relative, speeds, params, pallet, footprint)
    origin = Pose2D(0.0, 0.0, 0.0)
    for i in range(n):
        truck = Pose2D(*relative[i])
        assert lanes.overlaps[i] == overlaps_pallet(truck, origin, footprint, pallet), i
        contact = check_contact(truck, origin, params, pallet, footprint)
        assert abs(lanes.area[i] - contact.area) < 1e-12, i
        success = check_success(truck, speeds[i], origin, params, pallet, footprint).success
        assert lanes.success[i] == success, i
    assert 100 < lanes.success.sum() < 500 and lanes.overlaps.sum() > n // 2


def test_box_areas_are_shapely_areas_for_every_kind_of_pair():
    """``box_areas`` pair by pair: rectangles clear of their box, wholly inside it, around
    it and crossing it, each against shapely's intersection area."""
    import numpy as np
    import shapely

    from forkctl.world.success import box_areas

    rng = np.random.default_rng(8)
    n = 600
    centre = rng.uniform(-1.0, 1.0, (n, 2))
    half = rng.uniform(0.05, 1.2, (n, 2))
    angle = rng.uniform(-np.pi, np.pi, n)
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)  # counter-clockwise
    c, s = np.cos(angle), np.sin(angle)
    u, v = local[:, :1] * half[:, 0], local[:, 1:] * half[:, 1]  # (4, n)
    xs, ys = centre[:, 0] + c * u - s * v, centre[:, 1] + s * u + c * v
    low = rng.uniform(-1.5, 0.5, (2, n))
    high = low + rng.uniform(0.1, 1.5, (2, n))
    small = slice(0, 150)  # little rectangles in big boxes: wholly inside, or crossing an edge
    xs[:, small], ys[:, small] = 0.1 * xs[:, small], 0.1 * ys[:, small]
    low[:, small], high[:, small] = low[:, small] - 1.0, high[:, small] + 1.0
    areas = box_areas(xs, ys, low, high)
    kinds = {"clear": 0, "inside": 0, "crossing": 0}
    for i in range(n):
        quad = shapely.Polygon(np.c_[xs[:, i], ys[:, i]])
        box = shapely.box(low[0, i], low[1, i], high[0, i], high[1, i])
        expected = quad.intersection(box).area
        assert abs(areas[i] - expected) < 1e-13, i
        if expected == 0.0:
            kinds["clear"] += 1
        elif abs(expected - quad.area) < 1e-12:
            kinds["inside"] += 1
        else:
            kinds["crossing"] += 1
    assert min(kinds.values()) > 10, kinds


def test_pallet_poses_of_many_situations_are_each_ones_pallet_pose_to_the_bit():
    import numpy as np

    from forkctl.world.situations import DOMAIN, Situation, pallet_poses

    situations = [*KNOWN, *DOMAIN.sample(500, seed=1), Situation(0.0, -10.0, -45.0)]
    expected = np.array([s.pallet_pose.as_array() for s in situations])
    np.testing.assert_array_equal(pallet_poses(situations), expected)
    assert pallet_poses([]).shape == (0, 3)
