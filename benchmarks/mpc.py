"""MPC solve and step times: FATROP, IPOPT and the real-time iteration on the same problems.

    python benchmarks/mpc.py            # about three minutes (the first run also compiles)

1. Closed loop: the MPC expert drives KNOWN × 1 on the simulator; every control
   step's problem (state, reference, weights) and every observation is recorded.
2. The recorded problems are solved again, in order, by FATROP and IPOPT (converged,
   compiled) and by the real-time iteration (``rti``, with DAQP and with qpOASES as its
   QP solver), each warm-started from its own
   shifted previous solution, interleaved problem by problem in this one process;
   FATROP on CasADi's virtual machine (no JIT) runs beside them for reference. The
   RTI's first control is compared with FATROP's converged one.
3. The whole ``act``: the recorded observations are fed to the FATROP expert and to
   the RTI experts (path, observer, solve and command: what a control loop pays),
   taking turns episode by episode.
4. acados on the same problem where its Python package is installed (optional, never a
   requirement of forkctl); otherwise the line says so.
5. The state-feedback expert (``mpc-feedback``, a new path from the truck's pose every
   step) and the plain expert, each driving KNOWN × 1 closed loop, taking turns episode
   by episode: each ``act``, and the share of it that ``ReferencePath.plan`` takes.
6. The protocol: ``evaluate`` of both experts on KNOWN × 5 through the default process
   pool, wall time and success.

Goals: FATROP median ≤ 1 ms and p99 ≤ 5 ms per control step, ≥ 5× faster than IPOPT;
the RTI's whole act ≤ 0.15 ms median and ≤ 0.5 ms p99, ≥ 2.5× faster than FATROP's;
the state-feedback step ≤ 2× the plain expert's, its replanning well under half of it;
KNOWN × 5 (285 runs) in ≤ 30 s wall.
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np

from forkctl import KNOWN, KinematicSim
from forkctl.bench import evaluate
from forkctl.planning import MPCConfig, MPCExpert, PathTrackingMPC, ReferencePath
from forkctl.planning.expert import rti_expert, state_feedback_expert
from forkctl.rollout import run_episode


class RecordingMPC(PathTrackingMPC):
    """A ``PathTrackingMPC`` that keeps every problem it was asked to solve."""

    problems: list = []

    def solve(self, state, reference, weights=None):
        RecordingMPC.problems.append((state.copy(), reference.copy(), weights))
        return super().solve(state, reference, weights)


class RecordingExpert(MPCExpert):
    """An ``MPCExpert`` that keeps every observation it was asked to act on."""

    observations: list = []

    def act(self, observation):
        RecordingExpert.observations.append(observation)
        return super().act(observation)


def record_closed_loop() -> tuple[list, list, list[int], float, float]:
    """Drive KNOWN × 1 with the expert; the problems, observations, episode starts, sim
    time and wall time."""
    expert = RecordingExpert(style_seed=0)
    expert.mpc = RecordingMPC(expert.params, expert.config, expert.style.weights)
    vehicle = KinematicSim(render=False)
    starts, simulated = [], 0.0
    wall = time.perf_counter()
    for situation in KNOWN:
        starts.append(len(RecordingMPC.problems))
        simulated += run_episode(expert, vehicle, situation, seed=0).duration
    assert len(RecordingExpert.observations) == len(RecordingMPC.problems)
    problems, observations = RecordingMPC.problems, RecordingExpert.observations
    return problems, observations, starts, simulated, time.perf_counter() - wall


def replay(problems: list, starts: list[int], configs: dict[str, MPCConfig]) -> dict[str, dict]:
    """Solve every recorded problem with each configuration, interleaved; times and iterations."""
    solvers = {name: PathTrackingMPC(config=config) for name, config in configs.items()}
    results = {
        name: {"times": [], "iterations": [], "failures": 0, "first": []} for name in configs
    }
    episode_starts = set(starts)
    for index, (state, reference, weights) in enumerate(problems):
        for name, mpc in solvers.items():
            if index in episode_starts:
                mpc.reset()
            solution = mpc.solve(state, reference, weights)
            results[name]["times"].append(solution.solve_time)
            results[name]["iterations"].append(solution.iterations)
            results[name]["failures"] += not solution.ok
            results[name]["first"].append(solution.controls[0])
    return results


def whole_act(observations: list, starts: list[int], experts: dict) -> dict[str, np.ndarray]:
    """Seconds of each expert's ``act`` on every recorded observation. Episode by episode
    the experts take turns (the order alternating), each driving the whole episode's
    observations as its own control loop would, with its own caches warm."""
    times = {name: [] for name in experts}
    bounds = [*starts, len(observations)]
    for episode, (begin, end) in enumerate(zip(bounds[:-1], bounds[1:])):
        order = list(experts) if episode % 2 == 0 else list(reversed(experts))
        for name in order:
            expert = experts[name]
            expert.reset()
            for observation in observations[begin:end]:
                start = time.perf_counter()
                expert.act(observation)
                times[name].append(time.perf_counter() - start)
    return {name: np.array(t) for name, t in times.items()}


def feedback_loop() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each expert's act times and its planning times (s), driving KNOWN × 1 closed loop,
    the two taking turns episode by episode."""
    plan = ReferencePath.plan
    planned: list[float] = []

    def timed_plan(*args, **kwargs):
        start = time.perf_counter()
        path = plan(*args, **kwargs)
        planned.append(time.perf_counter() - start)
        return path

    experts = {
        "plain": MPCExpert(style_seed=0),
        "state feedback": state_feedback_expert(style_seed=0),
    }
    times = {name: ([], []) for name in experts}
    ReferencePath.plan = staticmethod(timed_plan)
    try:
        for episode, situation in enumerate(KNOWN):
            for name in list(experts)[:: 1 if episode % 2 == 0 else -1]:
                expert, (acts, plans) = experts[name], times[name]
                act = expert.act

                def timed_act(observation, act=act, acts=acts):
                    start = time.perf_counter()
                    command = act(observation)
                    acts.append(time.perf_counter() - start)
                    return command

                expert.act = timed_act
                planned.clear()
                run_episode(expert, KinematicSim(render=False), situation, seed=0)
                plans.extend(planned)
                del expert.act
    finally:
        ReferencePath.plan = staticmethod(plan)
    return {name: (np.array(a), np.array(p)) for name, (a, p) in times.items()}


def acados_line() -> str:
    """What acados gives on this machine: it is never a forkctl requirement."""
    try:
        import acados_template  # noqa: F401
    except ImportError:
        return (
            "acados: not installed here (its Python package needs the acados C library "
            "built from source; pip has no wheel): not measured"
        )
    return "acados: installed, but this benchmark has no acados transcription yet"


def main() -> None:
    problems, observations, starts, simulated, wall = record_closed_loop()
    steps = len(problems)
    print(
        f"closed loop, expert + simulator, KNOWN × 1: {steps} control steps, "
        f"{simulated:.0f} s simulated in {wall:.1f} s wall: "
        f"real-time factor {simulated / wall:.0f}×, "
        f"{1e3 * wall / steps:.2f} ms per step"
    )
    configs = {
        "FATROP (JIT)": MPCConfig(),
        "IPOPT (JIT)": MPCConfig(solver="ipopt"),
        "RTI (DAQP, JIT)": MPCConfig(solver="rti"),
        "RTI (qpOASES, JIT)": MPCConfig(solver="rti", rti_qp="qpoases"),
        "FATROP (VM, no JIT)": MPCConfig(jit=False),
    }
    results = replay(problems, starts, configs)
    print(f"\nsolve time per control step over the same {steps} problems, interleaved")
    print(f"{'solver':<22}{'median':>9}{'p95':>9}{'p99':>9}{'max':>9}  iterations  failures")
    for name, r in results.items():
        t = 1e3 * np.array(r["times"])
        print(
            f"{name:<22}{np.median(t):>7.3f}ms{np.percentile(t, 95):>7.3f}ms"
            f"{np.percentile(t, 99):>7.3f}ms{t.max():>7.2f}ms  {np.median(r['iterations']):>6.0f}"
            f"      {r['failures']:>4}"
        )
    fatrop = np.median(results["FATROP (JIT)"]["times"])
    ipopt = np.median(results["IPOPT (JIT)"]["times"])
    p99 = {name: np.percentile(r["times"], 99) for name, r in results.items()}
    print(
        f"FATROP is {ipopt / fatrop:.1f}× faster than IPOPT (medians), "
        f"{p99['IPOPT (JIT)'] / p99['FATROP (JIT)']:.1f}× at p99"
    )
    for name in ("RTI (DAQP, JIT)", "RTI (qpOASES, JIT)"):
        difference = np.abs(
            np.array(results[name]["first"]) - np.array(results["FATROP (JIT)"]["first"])
        )
        print(
            f"{name}: first control against FATROP's converged one: median "
            f"{np.median(difference[:, 0]):.1e} m/s² and {np.median(difference[:, 1]):.1e} "
            f"rad/s, p99 {np.percentile(difference[:, 0], 99):.1e} and "
            f"{np.percentile(difference[:, 1], 99):.1e}"
        )

    qpoases = MPCConfig(solver="rti", rti_qp="qpoases")
    experts = {
        "FATROP": MPCExpert(style_seed=0),
        "RTI": rti_expert(style_seed=0),
        "RTI (qpOASES)": rti_expert(style_seed=0, config=qpoases),
    }
    acts = whole_act(observations, starts, experts)
    print(f"\nwhole act per control step over the same {steps} observations, turn by turn")
    for name, t in acts.items():
        t = 1e3 * t
        print(
            f"{name:<15}median {np.median(t):.3f} ms  p99 {np.percentile(t, 99):.3f} ms  "
            f"max {t.max():.2f} ms"
        )
    print(f"RTI act is {np.median(acts['FATROP']) / np.median(acts['RTI']):.2f}× faster (medians)")
    print(acados_line())

    loops = feedback_loop()
    print("\nclosed loop on KNOWN × 1, the two experts taking turns episode by episode")
    for name, (acts, plans) in loops.items():
        print(
            f"{name:<15}act median {1e3 * np.median(acts):.3f} ms, "
            f"mean {1e3 * acts.mean():.3f} ms; "
            f"{len(plans)} plans, median {1e3 * np.median(plans):.3f} ms, "
            f"{100 * plans.sum() / acts.sum():.0f} % of its act time"
        )
    plain, feedback = (loops[name][0] for name in ("plain", "state feedback"))
    ratio = np.mean(feedback) / np.mean(plain)
    print(f"the state-feedback step costs {ratio:.2f}× the plain one (means)")

    for name, factory in (("MPCExpert", MPCExpert), ("rti_expert", rti_expert)):
        start = time.perf_counter()
        result = evaluate(
            factory, partial(KinematicSim, render=False), KNOWN, attempts=5, progress=False
        )
        elapsed = time.perf_counter() - start
        print(
            f"\n{name}: KNOWN × 5 through the default process pool: {len(result.records)} runs "
            f"in {elapsed:.1f} s wall, success {100 * result.success_rate:.1f} %, "
            f"clean {100 * result.clean_success_rate:.1f} %"
        )


if __name__ == "__main__":
    main()
