"""BulletSim beside KinematicSim: physics steps/s, camera frames/s, closed-loop real time.

    python benchmarks/pybullet_sim.py

(Not ``pybullet.py``: a script's folder comes first on the import path, and a file of
that name would stand in for the pybullet package.)

On one core, each figure the median of 7 interleaved repeats, both simulators in the
same run:

- control steps/s without images (one step: 0.1 s of simulated time; pybullet's is 20
  physics steps of 5 ms with the controller layer, contact and success checks);
- camera frames/s at 160² of the top view (pybullet: TinyRenderer at 2× and box
  average, and without supersampling) and of pybullet's mast camera;
- the closed loop: the MPC expert driving a KNOWN situation with the 160² top view in
  every observation, as simulated seconds per wall second (the real-time factor).
  Goal on pybullet: ≥ 5× real time per core.
"""

from __future__ import annotations

import math

from _timing import pin_one_core, rates

from forkctl import KNOWN, Command, KinematicSim, Pose2D
from forkctl.planning.expert import MPCExpert
from forkctl.rollout import Episode
from forkctl.sim.bullet import BulletSim

COMMANDS = [Command(0.6, 0.5 * math.sin(0.07 * k)) for k in range(100)]


def drive(sim) -> int:
    """A 10 s scripted run (weaving towards the pallet)."""
    sim.reset(KNOWN[28], seed=1)
    for command in COMMANDS:
        if sim.step(command).done:
            sim.reset(KNOWN[28], seed=1)
    return len(COMMANDS)


def frames(render, count: int = 40) -> int:
    """``count`` top views of the pallet from poses along an approach."""
    pallet = KNOWN[28].pallet_pose
    for k in range(count):
        render(Pose2D(0.05 * k, -0.1 * k, -math.pi / 2 + 0.01 * k), pallet)
    return count


def mast_frames(sim, count: int = 40) -> int:
    sim.reset(KNOWN[28], seed=1)
    for _ in range(count):
        sim._observe(0.0, 0.0)
    return count


def closed_loop(sim, expert: MPCExpert) -> float:
    """Simulated seconds of one MPC run with images (items: 10 per simulated second)."""
    episode = Episode(expert, sim, KNOWN[9], seed=0)
    while not episode.done:
        episode.step()
    return episode.steps


def main() -> None:
    pin_one_core()
    kinematic, bullet = KinematicSim(render=False), BulletSim(render=False)
    steps = rates({"kinematic": lambda: drive(kinematic), "pybullet": lambda: drive(bullet)})
    print("control steps/s without images, one core (median of 7 interleaved repeats)")
    for name, rate in steps.items():
        print(f"  {name:<44} {rate:>9,.0f}   {rate / 10:>7,.0f}× real time")

    top_kinematic = kinematic.top_view_camera(160).render
    top_bullet = bullet.top_view_camera(160).render
    top_plain = BulletSim(render=False, supersample=1).top_view_camera(160).render
    mast = BulletSim(camera="mast")
    images = rates(
        {
            "kinematic top view": lambda: frames(top_kinematic),
            "pybullet top view (2× supersampled, default)": lambda: frames(top_bullet),
            "pybullet top view (no supersampling)": lambda: frames(top_plain),
            "pybullet mast camera (2× supersampled)": lambda: mast_frames(mast),
        }
    )
    print("camera frames/s at 160², one core")
    for name, rate in images.items():
        print(f"  {name:<44} {rate:>9,.0f}")

    loop = {"kinematic": KinematicSim(), "pybullet": BulletSim()}
    experts = {name: MPCExpert() for name in loop}
    loop_rates = rates(
        {name: (lambda name=name: closed_loop(loop[name], experts[name])) for name in loop},
        repeats=5,
    )
    print("closed loop, MPC expert with the 160² top view in every observation, one core")
    for name, rate in loop_rates.items():
        print(f"  {name:<44} {rate:>9,.0f} steps/s = {rate / 10:>5.1f}× real time")


if __name__ == "__main__":
    main()
