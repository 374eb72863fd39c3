"""``PurePursuit``: the classical aisle-following teacher (pure pursuit on the ideal line).

Pure pursuit (Coulter 1992) steers the truck's reference point onto a circle through a
point ``lookahead`` m ahead on the line. The reference point is the front (load) axle,
the fixed axle of the rear-steered truck, so the circle's curvature ``κ = 2·y/L_d²``
(``y`` the lookahead point's lateral offset in the truck frame, ``L_d`` its distance) maps
exactly onto the swivel: the front axle's path curvature is ``−tan δ / wheelbase``
(``forkctl.kinematics.model.body_rates``), so ``δ = −atan(κ·wheelbase)``. The lookahead
grows with speed (``lookahead + lookahead_per_speed · v``), which keeps the loop damped
against the swivel servo's lag. It drives at a set speed.

Written by hand: it is a dozen lines on the navigator's line samples, and no library
in the dependency list offers it for this model.
"""

from __future__ import annotations

import math

import numpy as np

from forkctl.experiments.aisle.warehouse import SAMPLE_SPACING, Navigator
from forkctl.kinematics.actuators import setpoint_command
from forkctl.kinematics.params import ForkliftParams
from forkctl.types import Command, Observation


class PurePursuit:
    """Pure pursuit along the ideal line that ``navigator`` tracks.

    The navigator must have been updated for the current pose before ``act`` (the aisle
    protocol does it every step); the teacher follows the commanded piece, or the branch
    the truck has clearly taken instead (``NavigationState.followed``).

    Args:
        navigator: the route being driven.
        speed: the set speed, normalized (``Command.speed``).
        lookahead, lookahead_per_speed: ``L_d = lookahead + lookahead_per_speed · v`` m.
        params: the truck.
    """

    uses_privileged = True

    def __init__(
        self,
        navigator: Navigator,
        speed: float = 0.35,
        lookahead: float = 1.2,
        lookahead_per_speed: float = 1.0,
        params: ForkliftParams = ForkliftParams(),
    ) -> None:
        if not 0 < speed <= 1:
            raise ValueError(f"PurePursuit: speed must be in (0, 1], got {speed}")
        self.navigator, self.speed, self.params = navigator, speed, params
        self.lookahead, self.lookahead_per_speed = lookahead, lookahead_per_speed

    def reset(self) -> None:
        pass

    def act(self, observation: Observation) -> Command:
        if observation.privileged is None:
            raise ValueError("PurePursuit needs the truck's pose (observation.privileged)")
        state = self.navigator.state
        if state is None:
            raise ValueError("PurePursuit: the navigator has not been updated yet")
        truck = observation.privileged.truck
        piece, index = state.followed, state.followed_index
        distance = self.lookahead + self.lookahead_per_speed * abs(observation.twist.linear)
        target = index + int(round(distance / SAMPLE_SPACING))
        if target < len(piece.points):
            point = piece.points[target]
        else:  # past the piece's end: it ends on a straight, extend it
            overshoot = (target - len(piece.points) + 1) * SAMPLE_SPACING
            heading = piece.headings[-1]
            point = piece.points[-1] + overshoot * np.array([math.cos(heading), math.sin(heading)])
        ahead, left = truck.to_local(point[0], point[1])
        curvature = 2.0 * left / max(ahead * ahead + left * left, 1e-6)
        swivel = -math.atan(curvature * self.params.wheelbase)
        return setpoint_command(self.speed * self.params.max_speed, swivel, self.params)
