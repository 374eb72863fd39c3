"""Simulator steps/s without rendering, against a textbook solve_ivp baseline.

    python benchmarks/sim.py

One step is one 10 Hz control period: controller layer, ruckig shaping, actuator lags,
10 substeps of the exact arc, contact and success checks, the observation. The
baseline integrates the same model (``forkctl.kinematics.state_derivative``, wheel
speed and swivel following their set-points through the same first-order lags) with
``scipy.integrate.solve_ivp`` over each control period — the way one would write it
first. Goal: ≥ 20,000 steps/s on one core.
"""

from __future__ import annotations

import math

import numpy as np
from _timing import pin_one_core, rates
from scipy.integrate import solve_ivp

from forkctl import KNOWN, Command, ForkliftParams, KinematicSim
from forkctl.kinematics import state_derivative
from forkctl.kinematics.actuators import command_setpoints

COMMANDS = [Command(0.6, 0.5 * math.sin(0.07 * k)) for k in range(400)]


def drive(sim: KinematicSim) -> int:
    """A 40 s scripted run (weaving towards the pallet), restarting if it ends early."""
    sim.reset(KNOWN[28], seed=1)
    for command in COMMANDS:
        if sim.step(command).done:
            sim.reset(KNOWN[28], seed=1)
    return len(COMMANDS)


def solve_ivp_baseline() -> int:
    params = ForkliftParams()
    state = np.array([0.0, 0.0, -math.pi / 2, 0.0, 0.0])
    taus = np.array([params.drive_time_constant, params.swivel_time_constant])
    for command in COMMANDS[:100]:
        targets = np.array(command_setpoints(command, params))

        def rhs(t, s, targets=targets):
            return state_derivative(s, (targets - s[3:]) / taus, params.wheelbase)

        state = solve_ivp(rhs, (0.0, 0.1), state, rtol=1e-6, atol=1e-9).y[:, -1]
    return 100


def main() -> None:
    pin_one_core()
    variants = {
        "default (ruckig, 10 substeps)": KinematicSim(render=False),
        "rate limits, no ruckig": KinematicSim(render=False, jerk_limited=False),
        "no noise": KinematicSim(render=False, noise=False),
        "with 160² camera": KinematicSim(render=True),
    }
    candidates = {name: (lambda sim=sim: drive(sim)) for name, sim in variants.items()}
    candidates["solve_ivp baseline"] = solve_ivp_baseline
    result = rates(candidates)
    base = result["solve_ivp baseline"]
    print("KinematicSim steps/s on one core (median of 7 interleaved repeats)")
    for name, rate in result.items():
        print(f"  {name:<32} {rate:>10,.0f}   {rate / base:>6.1f}× the solve_ivp baseline")


if __name__ == "__main__":
    main()
