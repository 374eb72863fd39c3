"""Drive the simulator by hand-written commands, look at the camera, and evaluate a policy.

    python examples/drive_and_look.py [OUT_DIR]   # writes OUT_DIR/top_view.png, prints a table

OUT_DIR defaults to a new temporary folder.

Shows the two protocols: a ``Vehicle`` (``KinematicSim``) and a ``Policy`` (anything
with ``reset`` and ``act``), and the evaluation protocol that joins them.
"""

from __future__ import annotations

import math
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from forkctl import KNOWN, Command, KinematicSim, Observation, Situation  # noqa: E402
from forkctl.bench import PAPER_CNN_LSTM, evaluate  # noqa: E402


class StraightInPolicy:
    """Drives straight ahead and brakes at the right moment: enough for θ = 0, nothing else.

    It reads the ground truth (``uses_privileged = True``), as an expert would.
    """

    uses_privileged = True

    def reset(self) -> None:
        pass

    def act(self, observation: Observation) -> Command:
        truck, pallet = observation.privileged.truck, observation.privileged.pallet
        # Stop with the tine tips 1.10 m past the entry face, braking at 0.25 m/s².
        target = pallet.y + 0.6 - 1.10 + 1.50
        remaining = truck.y - target
        return Command(min(1.0, math.sqrt(max(0.0, 2 * 0.25 * (remaining - 0.03))) / 1.6), 0.0)


def main(out: Path) -> None:
    sim = KinematicSim(noise=False)
    situation = Situation(0.0, -10.0, 0.0)
    observation = sim.reset(situation)
    policy = StraightInPolicy()
    snapshots = [observation.image]
    while True:
        result = sim.step(policy.act(observation))
        observation = result.observation
        if sim.steps % 30 == 0:
            snapshots.append(observation.image)
        if result.done:
            break
    snapshots.append(observation.image)
    print(
        f"{situation}: {result.outcome.value} after {observation.time:.1f} s, "
        f"depth {result.success_check.insertion_depth:.3f} m"
    )

    figure, axes = plt.subplots(1, len(snapshots), figsize=(2 * len(snapshots), 2.2))
    for axis, image in zip(axes, snapshots):
        axis.imshow(image)
        axis.axis("off")
    figure.suptitle("egocentric top view, every 3 s")
    out.mkdir(parents=True, exist_ok=True)
    figure.savefig(out / "top_view.png", dpi=120, bbox_inches="tight")
    print(f"wrote {out / 'top_view.png'}")

    # The same policy on the paper's centre row, with noise: only the straight-on pallet
    # works; the turned ones need a planner (the MPC expert) or a learned policy.
    centre_row = [s for s in KNOWN if s.x == 0.0]
    result = evaluate(
        StraightInPolicy,
        partial(KinematicSim, render=False),
        centre_row,
        attempts=5,
        executor=ThreadPoolExecutor(1),
        progress=False,
        grid_name="known",
    )
    print(result.table(reference=PAPER_CNN_LSTM["known"]))
    print(result.summary())


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="forkctl-")))
