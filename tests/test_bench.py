"""The evaluation protocol, its table layout, the registry and the command line."""

import json
import math
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import numpy as np
import pytest

from forkctl import KNOWN, UNKNOWN_BOTH, Command, KinematicSim, Observation, Situation
from forkctl.bench import (
    PAPER_CNN_LSTM,
    UnknownPolicyError,
    evaluate,
    paper_success_rate,
    resolve_factory,
)
from forkctl.bench.baselines import ScriptedPolicy, StopPolicy
from forkctl.cli import main
from forkctl.rollout import run_episode

BLIND_SIM = partial(KinematicSim, render=False)
EXACT_SIM = partial(KinematicSim, render=False, noise=False)


class PeekingPolicy:
    """Records whether it was shown the ground truth."""

    def __init__(self, privileged: bool):
        self.uses_privileged = privileged
        self.saw_privileged: list[bool] = []

    def reset(self) -> None:
        pass

    def act(self, observation: Observation) -> Command:
        self.saw_privileged.append(observation.privileged is not None)
        return Command(0.0, 0.0)


def straight_in_policy():
    """Open-loop commands that drive the θ = 0 situation to a clean success (see test_sim)."""
    return _StraightIn()


class _StraightIn:
    uses_privileged = True

    def reset(self) -> None:
        pass

    def act(self, observation: Observation) -> Command:
        target = -10.0 + 0.6 - 1.10 + 1.50
        remaining = observation.privileged.truck.y - target
        return Command(min(1.0, math.sqrt(max(0.0, 2 * 0.25 * (remaining - 0.03))) / 1.6), 0.0)


def test_the_paper_figures_reproduce_its_reported_rates():
    assert paper_success_rate("known") == pytest.approx(0.53, abs=0.005)
    assert paper_success_rate("unknown-position") == pytest.approx(0.84, abs=0.005)
    assert paper_success_rate("unknown-both") == pytest.approx(0.87, abs=0.005)
    assert len(PAPER_CNN_LSTM["known"][(5.0, -10.0)]) == 19


def test_learned_policies_never_see_the_ground_truth():
    for privileged in (False, True):
        policy = PeekingPolicy(privileged)
        vehicle = KinematicSim(render=False)
        vehicle.reset(KNOWN[0])
        run_episode(policy, vehicle, KNOWN[0], seed=0)
        assert set(policy.saw_privileged) == {privileged}


def test_evaluate_records_every_attempt_with_its_seed():
    situations = [Situation(0.0, -10.0, 0.0), Situation(0.0, -10.0, 45.0)]
    result = evaluate(
        straight_in_policy,
        EXACT_SIM,
        situations,
        attempts=3,
        executor=ThreadPoolExecutor(2),
        progress=False,
    )
    assert [(r.situation, r.attempt, r.seed) for r in result.records] == [
        (s, k, k) for s in situations for k in range(3)
    ]
    straight = [r for r in result.records if r.situation.yaw_deg == 0.0]
    assert all(r.success and r.clean_success for r in straight)
    assert all(r.insertion_depth >= 1.05 for r in straight)
    turned = [r for r in result.records if r.situation.yaw_deg == 45.0]
    assert not any(r.success for r in turned)
    assert result.success_rate == pytest.approx(0.5)
    first = result.records[0]
    assert first.path.shape[1] == 3 and len(first.path) == len(first.commands) + 1
    assert np.allclose(first.path[0, :2], 0.0, atol=0.1)


def test_evaluate_runs_in_a_process_pool_by_default():
    result = evaluate(StopPolicy, BLIND_SIM, KNOWN[:2], attempts=1, progress=False)
    assert [r.outcome.value for r in result.records] == ["timeout", "timeout"]


def test_unpicklable_factories_are_refused_with_a_clear_error():
    with pytest.raises(TypeError, match="picklable"):
        evaluate(lambda: StopPolicy(), BLIND_SIM, KNOWN[:1], attempts=1, progress=False)


def test_table_has_the_appendix_layout_with_the_papers_row():
    result = evaluate(
        StopPolicy, BLIND_SIM, KNOWN, attempts=1, executor=ThreadPoolExecutor(2), progress=False
    )
    table = result.table("success", reference=PAPER_CNN_LSTM["known"])
    lines = table.splitlines()
    header = lines[1].split("|")[1].split()
    assert header == [str(t) for t in range(-45, 46, 5)]
    rows = [line for line in lines[3:] if not line.strip().startswith("paper")]
    assert [tuple(map(float, r.split("|")[0].split())) for r in rows] == [
        (0, -10),
        (-5, -10),
        (5, -10),
    ]
    assert all(set(r.split("|")[1].split()) == {"0"} for r in rows)
    paper_zero = [line for line in lines if line.strip().startswith("paper")][0]
    assert paper_zero.split("|")[1].split()[:3] == ["0.2", "0.6", "0.8"]


def test_cells_are_fractions_of_attempts():
    from dataclasses import replace

    from forkctl.bench import EvaluationResult

    situation = Situation(0.0, -10.0, 0.0)
    result = evaluate(
        straight_in_policy,
        EXACT_SIM,
        [situation],
        attempts=1,
        executor=ThreadPoolExecutor(1),
        progress=False,
    )
    won = result.records[0]
    lost = replace(won, attempt=1, seed=1, success=False, clean_success=False)
    touched = replace(won, attempt=2, seed=2, clean_success=False)
    mixed = EvaluationResult([won, lost, touched, lost], attempts=4)
    assert mixed.cell_fractions()[(0.0, -10.0)][0.0] == 0.5
    assert mixed.cell_fractions("clean_success")[(0.0, -10.0)][0.0] == 0.25
    assert "0.5" in mixed.table() and "0.2" in mixed.table("clean_success")


def test_json_output_round_trips(tmp_path):
    result = evaluate(
        StopPolicy,
        BLIND_SIM,
        UNKNOWN_BOTH[:2],
        attempts=2,
        executor=ThreadPoolExecutor(1),
        progress=False,
        grid_name="unknown-both",
    )
    path = tmp_path / "r.json"
    result.to_json(path)
    document = json.loads(path.read_text())
    assert document["grid"] == "unknown-both" and len(document["runs"]) == 4
    assert document["runs"][0]["outcome"] == "timeout" and len(document["runs"][0]["path"]) == 601


def test_registry_resolves_names_and_module_paths():
    assert resolve_factory("stop") is StopPolicy
    assert resolve_factory("forkctl.bench.baselines:ScriptedPolicy") is ScriptedPolicy
    with pytest.raises(
        UnknownPolicyError,
        match="registered: cnn-lstm, cnn-mlp, mpc, mpc-feedback, mpc-rti, onnx, ppo, ppo-cnn, "
        "qhebb, solar, stop",
    ):
        resolve_factory("nonsense")
    with pytest.raises(UnknownPolicyError, match="cannot import"):
        resolve_factory("no_such_module:thing")


def test_cli_eval_stop_prints_a_zero_table(capsys, tmp_path):
    out = tmp_path / "stop.json"
    code = main(
        [
            "eval",
            "--policy",
            "stop",
            "--grid",
            "unknown-both",
            "--attempts",
            "1",
            "--workers",
            "0",
            "--no-render",
            "--no-progress",
            "--json",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "-42.5" in printed and "success 0.0 %" in printed and "paper" in printed
    assert json.loads(out.read_text())["success_rate"] == 0.0


def test_cli_rejects_an_unknown_policy(capsys):
    assert main(["eval", "--policy", "nope", "--workers", "0"]) == 2
    assert "unknown policy" in capsys.readouterr().err


def test_policies_that_take_a_camera_get_the_driven_vehicle_s():
    from forkctl.bench.registry import with_vehicle_camera
    from forkctl.sim.camera import TopViewCamera

    def perceiving(camera=None):
        return camera

    perceiving.takes_camera = True  # the declared capability (forkctl.interface.CAPABILITIES)

    bound = with_vehicle_camera(perceiving, partial(KinematicSim, render=False), resolution=64)
    camera = bound()
    assert isinstance(camera, TopViewCamera) and camera.resolution == 64
    assert with_vehicle_camera(StopPolicy, KinematicSim) is StopPolicy  # takes none: unchanged

    class Blind:  # a vehicle without the rendering capability
        def reset(self, situation, seed=0): ...

        def step(self, command): ...

    assert with_vehicle_camera(perceiving, Blind) is perceiving


class EpisodeCounter:
    """Creeps at a speed set by how many episodes this instance has started: a policy
    whose state runs on from one episode to the next, as the experts' style draws do."""

    uses_image = False

    def __init__(self) -> None:
        self.episode = -1

    def reset(self) -> None:
        self.episode += 1

    def act(self, observation: Observation) -> Command:
        return Command(0.01 * (self.episode + 1), 0.0)


def test_every_situation_is_driven_by_a_fresh_policy_whatever_the_task_grouping():
    from forkctl.pool import InProcessExecutor

    vehicle = partial(KinematicSim, render=False, timeout=1.0)
    result = evaluate(
        EpisodeCounter, vehicle, KNOWN[:5], attempts=2, executor=InProcessExecutor(), progress=False
    )
    first_commands = [float(r.commands[0][0]) for r in result.records]
    assert first_commands == pytest.approx([0.01, 0.02] * 5)  # episodes 0 and 1, each time
