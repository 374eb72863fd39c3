"""Watch what a CNN-LSTM's pose head believes while the policy drives.

    python examples/pose_head_in_closed_loop.py CHECKPOINT [SITUATION_INDEX ...]

For a checkpoint trained with a pose head (``forkctl train --recipe pose`` or
``pose-views``), drive KNOWN situations (default: 0 and 47) with the policy and print,
every 1.5 s, the truck's true pose in the pallet's frame beside the pose head's reading
of the same frame (along, lateral in m; heading in rad). The policy sees only the image
and the twist; the ground truth is read here for the comparison alone.
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from forkctl import KNOWN, KinematicSim
from forkctl.learning.cnn_lstm import CNNLSTMPolicy, pose_from_target
from forkctl.world.success import relative_pose


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    policy = CNNLSTMPolicy(sys.argv[1], device="cpu")
    if policy.model.pose_head is None:
        sys.exit(f"{sys.argv[1]}: this model has no pose head")
    sim = KinematicSim()
    for index in [int(a) for a in sys.argv[2:]] or [0, 47]:
        situation = KNOWN[index]
        observation = sim.reset(situation, seed=0)
        policy.reset()
        print(f"\n{situation}:            true (along, lateral, heading)   pose head")
        step = 0
        while True:
            if step % 15 == 0:
                image = torch.from_numpy(np.ascontiguousarray(observation.image))
                with torch.no_grad():
                    _, pose = policy.model.encode(image.permute(2, 0, 1)[None], torch.zeros(1, 2))
                reading = pose_from_target(pose.numpy())[0]
                truth = observation.privileged
                true = relative_pose(truth.truck, truth.pallet).as_array()
                t = observation.time
                print(f"  t = {t:4.1f} s   {np.round(true, 2)}   {np.round(reading, 2)}")
            result = sim.step(policy.act(observation.without_privileged()))
            observation = result.observation
            step += 1
            if result.done:
                break
        print(f"  → {result.outcome.value} after {observation.time:.1f} s")


if __name__ == "__main__":
    main()
