"""``AisleTruck``: a registered truck on a warehouse floor, seen by a forward-looking camera.

``AisleTruck`` drives a registered vehicle (``kinematic`` or ``pybullet``: the truck's own
dynamics, unchanged) on the floor of an ``AisleLayout`` and replaces its observation's
image with the view of ``FloorCamera``. It is not a pallet-task ``Vehicle``: where a
vehicle's ``reset`` takes a pallet placement, the aisle truck's takes the truck's start
pose (``Navigator.start_pose`` gives one on the ideal line); otherwise it steps as a
vehicle does, so the one episode loop drives it. A run lasts ``duration`` s; nothing
ends it earlier: touching a rack is counted (``departures`` in the last step's info,
``on_aisle`` per step), not fatal, because the scenario's supervisor is meant to take
over before it happens and a kinematic truck could not show the crash anyway. With
``pybullet`` the dynamics are pybullet's and the view is ``FloorCamera``'s (the pybullet
scene holds no racks).
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from forkctl.experiments.aisle.camera import FloorCamera
from forkctl.experiments.aisle.warehouse import AisleLayout, default_warehouse
from forkctl.interface import capability
from forkctl.kinematics.footprint import TruckFootprint, transform_points
from forkctl.kinematics.params import ForkliftParams
from forkctl.types import (
    IMAGE_RESOLUTION,
    Command,
    Observation,
    Outcome,
    Pose2D,
    Privileged,
    StepResult,
)
from forkctl.world.situations import Situation

_FAR_AWAY = Situation(1000.0, 1000.0, 0.0)
"""Where the inner vehicle's pallet is put: out of the way."""


class AisleTruck:
    """A registered truck on a warehouse floor with a forward-looking camera.

    Args:
        vehicle: the registered truck (``kinematic``, ``pybullet``) or ``module:factory``;
            it is built with ``noise``, ``render=False``, a timeout past ``duration`` and
            a workspace around the hall.
        layout: the floor (``default_warehouse()``).
        noise: the truck's actuator and sensor noise.
        render: whether observations carry the camera's image.
        resolution: the camera's image side, px.
        duration: run length, s of simulated time (the protocol's whole drive).
        camera: a ``FloorCamera`` to use instead of the default one.

    ``reset(start, seed)`` takes the start pose (a ``Pose2D``) where a vehicle takes a
    situation; ``control_period`` is the inner truck's.
    """

    def __init__(
        self,
        vehicle: str = "kinematic",
        layout: AisleLayout | None = None,
        noise: bool = True,
        render: bool = True,
        resolution: int = IMAGE_RESOLUTION,
        duration: float = 600.0,
        camera: FloorCamera | None = None,
        params: ForkliftParams = ForkliftParams(),
    ) -> None:
        from forkctl.sim.kinematic import Workspace
        from forkctl.sim.registry import VEHICLES

        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"AisleTruck: duration must be positive and finite, got {duration!r}")
        self.layout = layout or default_warehouse()
        x0, y0, x1, y1 = self.layout.hall
        self.vehicle_name = vehicle
        self.inner = VEHICLES.resolve(vehicle)(
            params=params,
            noise=noise,
            render=False,
            timeout=duration,
            workspace=Workspace((x0 - 5.0, x1 + 5.0), (y0 - 5.0, y1 + 5.0)),
        )
        self.params = params
        self.duration = duration
        self.camera = (camera or FloorCamera(self.layout, resolution)) if render else None
        self.footprint = TruckFootprint.from_params(params)
        self._parts = (self.footprint.body, self.footprint.left_tine, self.footprint.right_tine)
        self.control_period = float(capability(self.inner, "control_period"))
        self.departures = 0
        self.on_aisle = True
        self.truck_pose: Pose2D | None = None
        """The truck's pose after the last reset or step."""

    def reset(self, situation: Pose2D, seed: int = 0) -> Observation:
        """Put the truck at ``situation`` (its start pose) at rest; ``seed`` fixes the noise."""
        if not isinstance(situation, Pose2D):
            raise TypeError(
                "AisleTruck.reset takes the start pose (a Pose2D) as its situation, e.g. "
                "Navigator.start_pose"
            )
        observation = self.inner.reset(_FAR_AWAY, seed=seed, start=situation)
        self.departures = 0
        self.on_aisle = True
        return self._observe(observation)

    def step(self, command: Command) -> StepResult:
        result = self.inner.step(command)
        truck = result.observation.privileged.truck
        on_aisle = all(
            self.layout.on_aisle(shapely.Polygon(transform_points(part, truck)))
            for part in self._parts
        )
        if self.on_aisle and not on_aisle:
            self.departures += 1
        self.on_aisle = on_aisle
        observation = self._observe(result.observation)
        if result.outcome is Outcome.RUNNING:
            return StepResult(observation, Outcome.RUNNING)
        return StepResult(observation, result.outcome, {"departures": self.departures}, None, None)

    def random_views(
        self, count: int = 300, seed: int = 0, lateral: float = 0.5, heading_deg: float = 15.0
    ) -> list[np.ndarray]:
        """``count`` camera images from random poses near the ideal lines (uniform along all
        pieces, within ``lateral`` m and ``heading_deg`` of the line): unlabelled views for
        calibrating an input coding beforehand."""
        if self.camera is None:
            raise ValueError("AisleTruck.random_views needs render=True")
        rng = np.random.default_rng(seed)
        layout = self.layout
        pieces = [
            layout.piece(u, v, w)
            for u in layout.nodes
            for v in layout.neighbours(u)
            for w in layout.continuations(u, v)
        ]
        views = []
        for _ in range(count):
            piece = pieces[int(rng.integers(len(pieces)))]
            k = int(rng.integers(len(piece.points)))
            heading = float(piece.headings[k])
            offset = rng.uniform(-lateral, lateral)
            x = piece.points[k, 0] - math.sin(heading) * offset
            y = piece.points[k, 1] + math.cos(heading) * offset
            yaw = heading + math.radians(rng.uniform(-heading_deg, heading_deg))
            views.append(self.camera.render(Pose2D(float(x), float(y), yaw)))
        return views

    def _observe(self, observation: Observation) -> Observation:
        truck = self.truck_pose = observation.privileged.truck
        image = (
            self.camera.render(truck) if self.camera is not None else np.zeros((0, 0, 3), np.uint8)
        )
        return Observation(
            image,
            observation.twist,
            observation.time,
            Privileged(truck, observation.privileged.pallet),
        )

    def close(self) -> None:
        close = capability(self.inner, "close")
        if close is not None:
            close()
