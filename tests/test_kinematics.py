"""The rear-steer model, its integrators, the controller layer and the actuators."""

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forkctl import Command, ForkliftParams
from forkctl.kinematics import (
    ActuatorLags,
    ControllerLayer,
    DriveTrain,
    SetpointShaper,
    TruckFootprint,
    body_rates,
    exact_arc,
    pose_derivative,
    rk4,
    state_derivative,
)

finite = st.floats(-10, 10, allow_nan=False)


def drive(command: Command, seconds: float, dt: float = 0.01, jerk_limited: bool = True):
    """Integrate the actuators and the exact arc for ``seconds``; return the pose trace."""
    params = ForkliftParams()
    train = DriveTrain(params, dt, jerk_limited)
    train.set_command(command)
    x = y = yaw = 0.0
    trace = [(x, y, yaw, 0.0, 0.0)]
    for _ in range(int(round(seconds / dt))):
        speed_before, swivel_before = train.speed, train.swivel
        (speed,), (swivel,) = train.advance(1)
        x, y, yaw = exact_arc(
            x,
            y,
            yaw,
            0.5 * (speed + speed_before),
            0.5 * (swivel + swivel_before),
            dt,
            params.wheelbase,
        )
        trace.append((x, y, yaw, speed, swivel))
    return np.array(trace)


@settings(max_examples=200, deadline=None)
@given(finite, finite, st.floats(-4, 4), st.floats(-2, 2), st.floats(-math.pi / 2, math.pi / 2))
def test_numpy_and_casadi_model_forms_agree(x, y, yaw, v, delta):
    params = ForkliftParams()
    state = np.array([x, y, yaw, v, delta])
    control = np.array([0.3, -0.2])
    numeric = state_derivative(state, control, params.wheelbase)
    s, u = ca.SX.sym("s", 5), ca.SX.sym("u", 2)
    function = ca.Function("f", [s, u], [state_derivative(s, u, params.wheelbase)])
    symbolic = np.asarray(function(state, control)).ravel()
    assert np.max(np.abs(numeric - symbolic)) <= 1e-12
    # The plain-float path the simulator takes is the same function too.
    speed, yaw_rate = body_rates(float(v), float(delta), params.wheelbase)
    assert math.isclose(yaw_rate, numeric[2], abs_tol=1e-12)
    assert math.isclose(speed * math.cos(yaw), numeric[0], abs_tol=1e-12)


def test_pose_derivative_uses_sin_form_not_tan():
    # δ = 90°: no translation of the front axle, finite yaw rate −v/L (tan δ would blow up).
    rate = pose_derivative(np.array([0.0, 0.0, 0.3]), 1.0, math.pi / 2, 1.6)
    assert np.allclose(rate[:2], 0.0, atol=1e-15)
    assert rate[2] == pytest.approx(-1.0 / 1.6)


def test_rk4_matches_exact_arc():
    params = ForkliftParams()
    v, delta, dt = 1.2, 0.4, 0.05
    pose = np.array([1.0, -2.0, 0.3])
    for _ in range(40):
        pose = rk4(
            lambda p, u: pose_derivative(p, u[0], u[1], params.wheelbase), pose, (v, delta), dt
        )
    exact = exact_arc(1.0, -2.0, 0.3, [v] * 40, [delta] * 40, dt, params.wheelbase)
    assert np.allclose(pose, exact, atol=1e-7)


def test_exact_arc_is_exact_for_a_full_circle():
    params = ForkliftParams()
    v, delta = 1.0, -0.5
    speed, yaw_rate = body_rates(v, delta, params.wheelbase)
    period = 2 * math.pi / abs(yaw_rate)
    x, y, yaw = exact_arc(0.0, 0.0, 0.0, v, delta, period, params.wheelbase)
    assert math.hypot(x, y) < 1e-12 and yaw == pytest.approx(2 * math.pi)


def test_steer_zero_drives_straight_at_commanded_speed_once_actuators_settle():
    trace = drive(Command(0.5, 0.0), 6.0)
    x, y, yaw, speed, swivel = trace[-1]
    assert speed == pytest.approx(0.5 * 1.6, abs=1e-9)
    assert abs(y) < 1e-12 and abs(yaw) < 1e-12
    settled = trace[-101:]  # the last second
    assert np.diff(settled[:, 0]).mean() / 0.01 == pytest.approx(0.8, abs=1e-6)


@pytest.mark.parametrize("steer", [1.0, -1.0])
def test_swivel_90_turns_in_place_about_front_axle(steer):
    params = ForkliftParams()
    # Swivel to full lock at rest first, then drive: the front-axle point must not move.
    train = DriveTrain(params, 0.01)
    train.set_command(Command(0.0, steer))
    for _ in range(300):
        train.advance(1)
    assert abs(train.swivel) == pytest.approx(math.pi / 2, abs=1e-9)
    train.set_command(Command(0.5, steer))
    x = y = yaw = 0.0
    for _ in range(600):
        (speed,), (swivel,) = train.advance(1)
        x, y, yaw = exact_arc(x, y, yaw, speed, swivel, 0.01, params.wheelbase)
    assert math.hypot(x, y) < 1e-3
    yaw_rate = body_rates(train.speed, train.swivel, params.wheelbase)[1]
    assert abs(yaw_rate) == pytest.approx(0.5 * 1.6 / params.wheelbase, rel=1e-9)
    assert math.copysign(1, yaw_rate) == math.copysign(
        1, steer
    )  # positive steer: counter-clockwise


@pytest.mark.parametrize("steer", [0.1, 0.3, -0.5, 0.7])
def test_steady_state_turning_radius_is_wheelbase_over_tan_swivel(steer):
    params = ForkliftParams()
    trace = drive(Command(0.4, steer), 60.0)
    delta = abs(steer) * params.max_swivel
    expected = params.wheelbase / math.tan(delta)
    # Fit a circle to the last full turn of the front-axle path (steady state).
    points = trace[-1500:, :2]
    a = np.column_stack([2 * points, np.ones(len(points))])
    b = (points**2).sum(axis=1)
    cx, cy, c = np.linalg.lstsq(a, b, rcond=None)[0]
    radius = math.sqrt(c + cx**2 + cy**2)
    assert radius == pytest.approx(expected, rel=1e-6)


def test_positive_steer_turns_left_when_driving_forward():
    trace = drive(Command(0.5, 0.4), 3.0)
    assert trace[-1, 2] > 0.1  # yaw grew: counter-clockwise
    assert trace[-1, 1] > 0.0  # and the truck went to its left (+y)
    assert trace[-1, 4] < 0.0  # through a clockwise swivel of the rear wheel


def test_controller_layer_clips_and_counts_out_of_range_commands():
    controller = ControllerLayer(ForkliftParams())
    assert controller.setpoints(Command(2.0, -3.0)) == (1.6, pytest.approx(math.pi / 2))
    assert controller.setpoints(Command(0.5, 0.5)) == (0.8, pytest.approx(-math.pi / 4))
    assert controller.clipped_commands == 1


def test_actuator_lag_is_the_zoh_discretization_of_a_first_order_lag():
    params = ForkliftParams()
    dt = 0.01
    lags = ActuatorLags(params, dt)
    speeds, swivels = lags.respond([1.0] * 50, [0.5] * 50)
    k = np.arange(1, 51)
    assert np.allclose(speeds, 1 - np.exp(-k * dt / params.drive_time_constant), atol=1e-12)
    assert np.allclose(
        swivels, 0.5 * (1 - np.exp(-k * dt / params.swivel_time_constant)), atol=1e-12
    )


@pytest.mark.parametrize("jerk_limited", [True, False])
def test_setpoint_shaper_respects_rate_acceleration_and_jerk_limits(jerk_limited):
    params = ForkliftParams()
    dt = 0.01
    shaper = SetpointShaper(params, dt, jerk_limited)
    speeds, swivels = [0.0], [0.0]
    for target_speed, target_swivel in [(1.6, -1.5), (-0.8, 1.5), (0.0, 0.0)]:
        for _ in range(40):
            s, d = shaper.profile(target_speed, target_swivel, 10)
            speeds += s
            swivels += d
    speed_rate = np.diff(speeds) / dt
    swivel_rate = np.diff(swivels) / dt
    assert np.max(np.abs(speed_rate)) <= params.acceleration_limit * (1 + 1e-6)
    assert np.max(np.abs(swivel_rate)) <= params.swivel_rate_limit * (1 + 1e-6)
    assert speeds[-1] == pytest.approx(0.0, abs=1e-9) and swivels[-1] == pytest.approx(
        0.0, abs=1e-9
    )
    if jerk_limited:
        jerk = np.diff(speed_rate) / dt
        assert np.max(np.abs(jerk)) <= params.jerk_limit * (1 + 1e-3)
        assert shaper.shaper_errors == 0


def test_footprint_matches_design_geometry(params):
    footprint = TruckFootprint.from_params(params)
    assert footprint.left_tine[:, 0].min() == pytest.approx(0.35)
    assert footprint.left_tine[:, 0].max() == pytest.approx(1.50)
    assert footprint.left_tine[:, 1].mean() == pytest.approx(0.186)
    assert footprint.right_tine[:, 1].mean() == pytest.approx(-0.186)
    assert footprint.body[:, 0].min() == pytest.approx(0.35 - 2.45)
    from forkctl import Pose2D

    body = footprint.body_polygon(Pose2D(1.0, 2.0, math.pi / 2))
    assert body.area == pytest.approx(2.45 * 1.10)
    assert body.bounds[1] == pytest.approx(2.0 - 2.10) and body.bounds[3] == pytest.approx(2.35)


def test_params_reject_nonsense():
    with pytest.raises(ValueError, match="wheelbase"):
        ForkliftParams(wheelbase=-1.0)
    with pytest.raises(ValueError, match="90"):
        ForkliftParams(max_swivel=2.0)
