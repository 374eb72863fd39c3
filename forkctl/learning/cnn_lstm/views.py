"""Ground truth for the pose head: recorded poses in the pallet's frame, and views rendered
around the demonstrations by the recording vehicle's camera."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from forkctl.data.cache import Cache
from forkctl.interface import TopViewRenderer
from forkctl.learning.cnn_lstm.model import pose_target
from forkctl.types import Pose2D
from forkctl.world.situations import Situation


def pallet_frame_poses(cache: Cache) -> np.ndarray:
    """Every frame's truck pose in its run's pallet frame, ``(N, 3)`` (along, lateral,
    heading in m, m, rad) from the recorded ground truth and the run's situation; NaN
    rows where either is missing (an imported bag without them)."""
    out = np.full((len(cache), 3), np.nan, np.float64)
    for run in cache.runs:
        situation = run.info.get("situation") if isinstance(run.info, dict) else None
        if not situation:
            continue
        pallet = Situation(**situation).pallet_pose
        truck = np.asarray(cache.poses[run.start : run.stop], dtype=np.float64)
        along, lateral = pallet.to_local(truck[:, 0], truck[:, 1])  # elementwise on arrays
        heading = np.remainder(truck[:, 2] - pallet.yaw + math.pi, 2 * math.pi) - math.pi
        out[run.start : run.stop] = np.stack([along, lateral, heading], 1)
    return out


class PoseViews:
    """Top views rendered around the demonstrations, labelled with their pose, for the pose
    head alone.

    Demonstrations converge onto the pallet's axis, so near the pallet a pose head trained
    on them has seen only on-axis views and learns that prior: a learner 1 m off the axis
    at 2 m is told it is on it, and drives into the blocks. The camera is a renderer, so
    views of the states around the demonstrations cost microseconds: each view takes a
    recorded frame's pose in the pallet's frame, shifts it by Gaussian offsets (``along``,
    ``lateral`` m, ``heading_deg``), keeps it if the whole pallet is in view and the
    tines are not past the entry face, and renders it with ``camera``, the recording
    vehicle's own (``vehicle.top_view_camera(resolution)``, the optional capability of
    ``forkctl.interface.Vehicle``) at the caches' resolution, the pallet at the origin:
    the view depends only on the relative pose. Only for uncropped caches recorded by
    that vehicle: their frames are these renders.

    With ``pool > 0`` the views are rendered once, ``pool`` of them drawn as above with
    ``pool_seed``, and each batch samples from that pool: for renderers that cost
    milliseconds a view (pybullet's TinyRenderer: 2–5 ms at 160², where a training run
    of the pose-bottleneck recipe asks for some 460,000 views).
    """

    def __init__(
        self,
        caches: Sequence[Cache],
        camera: TopViewRenderer,
        along: float = 0.3,
        lateral: float = 0.5,
        heading_deg: float = 10.0,
        extended: bool = False,
        pool: int = 0,
        pool_seed: int = 0,
        progress: bool = False,
    ) -> None:
        if pool < 0:
            raise ValueError(f"PoseViews: pool must be ≥ 0, got {pool}")
        self.extended = extended
        poses = [pallet_frame_poses(cache) for cache in caches]
        poses = np.concatenate(poses) if poses else np.zeros((0, 3))
        self.poses = poses[np.isfinite(poses).all(axis=1)]
        if not len(self.poses):
            raise ValueError("PoseViews: no frame has a known pose in its pallet's frame")
        sizes = {cache.images.shape[1:3] for cache in caches}
        if len(sizes) != 1 or len(next(iter(sizes))) != 2 or len(set(next(iter(sizes)))) != 1:
            raise ValueError(f"PoseViews: the caches must hold square images of one size: {sizes}")
        for cache in caches:
            if cache.preprocess.get("crop") is not None:
                raise ValueError(f"PoseViews: cache {cache.root} is cropped; views would differ")
        side = next(iter(sizes))[0]
        if camera.resolution != side:
            raise ValueError(
                f"PoseViews: the camera renders {camera.resolution}² views, the caches hold {side}²"
            )
        self.camera = camera
        self.scale = np.array([along, lateral, math.radians(heading_deg)])
        self.deepest = float(np.max(self.poses[:, 0]))  # the demonstrations' full insertion
        self._pool: tuple[np.ndarray, np.ndarray] | None = None
        if pool:
            rng = np.random.default_rng(pool_seed)
            chunks = [self._render(min(256, pool - k), rng) for k in _progress(pool, progress)]
            self._pool = (
                np.concatenate([c[0] for c in chunks]),
                np.concatenate([c[1] for c in chunks]),
            )

    def batch(self, count: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` views ``(count, 3, H, W) uint8`` and their ``pose_target`` ``(count, 3)``
        (``(count, 6)`` with ``extended``)."""
        if self._pool is None:
            images, poses = self._render(count, rng)
        else:
            index = rng.integers(len(self._pool[0]), size=count)
            images, poses = self._pool[0][index], self._pool[1][index]
        return (
            torch.from_numpy(images).permute(0, 3, 1, 2),
            torch.from_numpy(pose_target(poses, self.extended)),
        )

    def _render(self, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``count`` fresh views ``(count, H, W, 3) uint8`` and their poses ``(count, 3)``."""
        side = self.camera.resolution
        images = np.empty((count, side, side, 3), np.uint8)
        poses = np.empty((count, 3))
        origin = Pose2D(0.0, 0.0, 0.0)
        k = 0
        while k < count:
            pose = self.poses[rng.integers(len(self.poses))] + rng.normal(0.0, self.scale)
            pose[0] = min(pose[0], self.deepest)
            pose[2] = math.remainder(pose[2], 2 * math.pi)
            truck = Pose2D(*pose)
            if not self.camera.pallet_fully_visible(truck, origin):
                continue
            images[k] = self.camera.render(truck, origin)
            poses[k] = pose
            k += 1
        return images, poses


def _progress(total: int, show: bool):
    """Chunk starts ``0, 256, …`` below ``total``, with a bar of views when ``show``."""
    from tqdm import tqdm

    with tqdm(total=total, desc="rendering views", unit="view", disable=not show) as bar:
        for start in range(0, total, 256):
            yield start
            bar.update(min(256, total - start))
