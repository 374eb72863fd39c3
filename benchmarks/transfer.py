"""What breaks when a learner trained on one simulator drives the other: perception or dynamics.

    python benchmarks/transfer.py CHECKPOINT KINEMATIC_DATA PYBULLET_DATA [--attempts K]

CHECKPOINT is a CNN-LSTM with a pose head (the ``pose-bottleneck`` recipe), the DATA
folders demonstrations recorded on ``--vehicle kinematic`` and ``--vehicle pybullet``
(``forkctl demos … --state-feedback``). Two measurements:

1. Perception, open loop: the pose head's reading of the truck's pose in the pallet's
   frame on the frames of each dataset's first 40 runs, by distance before the pallet
   (median absolute errors, 90th percentile of the lateral one). The network's command
   head sees the world only through this pose.
2. Closed loop, on KNOWN × K attempts: the policy on ``KinematicSim``; on pybullet's
   physics with the kinematic simulator's renderer (``HybridSim`` below: the truck and
   pallet of ``BulletSim``, the images of ``TopViewCamera``); on ``BulletSim``; and on
   ``BulletSim`` with its camera supersampled 4× instead of 2× (closer to the kinematic
   camera's exact pixel coverage). The first step isolates the dynamics, the rest the
   renderer.
"""

from __future__ import annotations

import argparse
from functools import partial

from forkctl import KNOWN
from forkctl.bench.evaluate import evaluate
from forkctl.data.cache import Preprocess, open_cache
from forkctl.learning.cnn_lstm.diagnostics import pose_head_errors
from forkctl.learning.cnn_lstm.model import load_checkpoint
from forkctl.learning.cnn_lstm.policy import cnn_lstm_policy
from forkctl.sim.bullet import BulletSim
from forkctl.sim.camera import TopViewCamera
from forkctl.sim.kinematic import KinematicSim


class HybridSim(BulletSim):
    """pybullet's physics, the kinematic simulator's camera."""

    def __init__(self, **options) -> None:
        super().__init__(**{**options, "render": False})
        self._kinematic_camera = TopViewCamera(params=self.params, pallet=self.pallet)

    def _observe(self, forward: float, yaw_rate: float):
        observation = super()._observe(forward, yaw_rate)
        image = self._kinematic_camera.render(self.truck_pose, self.pallet_pose)
        return type(observation)(image, observation.twist, observation.time, observation.privileged)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("kinematic_data")
    parser.add_argument("pybullet_data")
    parser.add_argument("--attempts", type=int, default=1)
    parser.add_argument("--runs", type=int, default=40, help="runs per dataset, open loop")
    args = parser.parse_args()

    model = load_checkpoint(args.checkpoint)[0]
    side = model.config.input_side
    print(f"1. pose head of {args.checkpoint}, open loop on recorded frames")
    print(
        f"   {'frames of':<10} {'distance m':>11} {'frames':>7} {'along m':>8} {'lateral m':>9} "
        f"{'p90 lat. m':>10} {'heading °':>9}"
    )
    for name, folder in (("kinematic", args.kinematic_data), ("pybullet", args.pybullet_data)):
        cache = open_cache(folder, Preprocess(size=(side, side)), progress=False)
        for row in pose_head_errors(model, cache, range(min(args.runs, len(cache.runs)))):
            print(
                f"   {name:<10} {row['from']:>5.1f}–{row['to']:<5.1f} {row['frames']:>7} "
                f"{row['along']:>8.3f} {row['lateral']:>9.3f} {row['lateral_p90']:>10.3f} "
                f"{row['heading'] * 57.29578:>9.2f}"
            )

    print(f"2. closed loop on KNOWN × {args.attempts}")
    policy = partial(cnn_lstm_policy, args.checkpoint)
    for name, vehicle in (
        ("kinematic simulator", KinematicSim),
        ("pybullet physics, kinematic renderer", HybridSim),
        ("pybullet", BulletSim),
        ("pybullet, 4× supersampled camera", partial(BulletSim, supersample=4)),
    ):
        result = evaluate(policy, vehicle, KNOWN, attempts=args.attempts, progress=False)
        print(f"   {name:<38} {result.summary()}")


if __name__ == "__main__":
    main()
