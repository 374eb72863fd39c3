"""Top-view camera frames/s at 160² and 960², against a supersampled PIL baseline.

    python benchmarks/render.py

The baseline draws the same scene (floor, body, tines, pallet boards) with
``PIL.ImageDraw.polygon`` at 4× the resolution and box-downsamples it: the usual way
to get anti-aliased polygons from a 2-D library. Goal: ≥ 10,000 frames/s at 160² on
one core.
"""

from __future__ import annotations

import math

import numpy as np
from _timing import pin_one_core, rates
from PIL import Image, ImageDraw

from forkctl import KNOWN, Pose2D, TopViewCamera
from forkctl.kinematics import TruckFootprint, transform_points
from forkctl.world import START_POSE


class PillowSupersampledCamera:
    """The baseline: the same scene drawn by PIL at ``supersample``× and box-downsampled."""

    def __init__(self, camera: TopViewCamera, supersample: int = 4) -> None:
        self.camera, self.k = camera, supersample
        self.size = camera.resolution * supersample
        footprint = TruckFootprint.from_params(camera.params)
        self.static = [
            (footprint.body, camera.colours.body),
            (footprint.left_tine, camera.colours.tine),
            (footprint.right_tine, camera.colours.tine),
        ]
        pallet, colours = camera.pallet, camera.colours
        self.boards = [(b, colours.cross_board) for b in pallet.cross_boards]
        self.boards += [(b, colours.top_board) for b in pallet.top_boards]

    def _pixels(self, points_truck: np.ndarray) -> list[tuple[float, float]]:
        scale = self.k / self.camera.pixel_size
        cols = (self.camera.extent / 2 - points_truck[:, 1]) * scale
        rows = (self.camera.forward_max - points_truck[:, 0]) * scale
        return list(zip(cols.tolist(), rows.tolist()))

    def render(self, truck: Pose2D, pallet_pose: Pose2D) -> np.ndarray:
        image = Image.new("RGB", (self.size, self.size), self.camera.colours.floor)
        draw = ImageDraw.Draw(image)
        for corners, colour in self.static:
            draw.polygon(self._pixels(corners), fill=colour)
        c, s = math.cos(truck.yaw), math.sin(truck.yaw)
        dx, dy = pallet_pose.x - truck.x, pallet_pose.y - truck.y
        relative = Pose2D(c * dx + s * dy, -s * dx + c * dy, pallet_pose.yaw - truck.yaw)
        for corners, colour in self.boards:
            draw.polygon(self._pixels(transform_points(corners, relative)), fill=colour)
        small = image.resize((self.camera.resolution,) * 2, Image.Resampling.BOX)
        return np.asarray(small)


def main() -> None:
    pin_one_core()
    poses = [s.pallet_pose for s in KNOWN]
    print("top-view camera, frames/s on one core (median of 7 interleaved repeats)")
    print(f"{'resolution':>10} {'forkctl':>10} {'PIL 4x AA':>10} {'ratio':>7}")
    for resolution, frames in ((160, 4000), (960, 400)):
        camera = TopViewCamera(resolution=resolution)
        baseline = PillowSupersampledCamera(camera)

        def ours(camera=camera, frames=frames):
            for k in range(frames):
                camera.render(START_POSE, poses[k % len(poses)])
            return frames

        def theirs(baseline=baseline, frames=frames):
            n = max(20, frames // 40)
            for k in range(n):
                baseline.render(START_POSE, poses[k % len(poses)])
            return n

        result = rates({"forkctl": ours, "pil": theirs})
        print(
            f"{resolution:>8}² {result['forkctl']:>10,.0f} {result['pil']:>10,.0f} "
            f"{result['forkctl'] / result['pil']:>6.1f}×"
        )


if __name__ == "__main__":
    main()
