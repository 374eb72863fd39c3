"""Scale-out on Dask: the same results as the local pool, through ``--executor``."""

import json

import numpy as np
import pytest

from forkctl.cli import main
from forkctl.data import read_run

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def scheduler():
    """A two-worker LocalCluster (one thread each) and its dask:// address."""
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        yield "dask://" + cluster.scheduler_address.removeprefix("tcp://")


_GRID = ["--grid", "domain", "--samples", "3", "--sample-seed", "4", "--no-progress"]


def test_evaluation_on_dask_is_byte_identical_to_the_local_pool(scheduler, tmp_path):
    local, remote = tmp_path / "local.json", tmp_path / "dask.json"
    common = ["eval", "--policy", "mpc", *_GRID, "--attempts", "2"]
    assert main([*common, "--workers", "2", "--json", str(local)]) == 0
    assert main([*common, "--executor", scheduler, "--json", str(remote)]) == 0
    assert local.read_bytes() == remote.read_bytes()
    assert json.loads(remote.read_text())["success_rate"] == 1.0


def test_demonstrations_on_dask_are_the_local_ones(scheduler, tmp_path):
    common = ["demos", *_GRID, "--runs-per-situation", "1", "--resolution", "32"]
    assert main([*common, "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--executor", scheduler, "--out", str(tmp_path / "dask")]) == 0
    listed = [
        json.loads((tmp_path / name / "dataset.json").read_text())["runs"]
        for name in ("local", "dask")
    ]
    strip = [[{k: v for k, v in run.items() if k != "sha256"} for run in runs] for runs in listed]
    assert strip[0] == strip[1] and len(strip[0]) == 3
    for run in listed[0]:
        a, b = (read_run(tmp_path / name / run["path"]) for name in ("local", "dask"))
        assert np.array_equal(a.commands, b.commands) and np.array_equal(a.images, b.images)


def test_a_scheduler_that_is_not_there_is_one_line(capsys):
    code = main(["eval", "--policy", "stop", "--executor", "dask://127.0.0.1:9", *_GRID])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "no Dask scheduler" in err


def test_dagger_rollouts_on_dask_equal_those_run_here(scheduler, tmp_path):
    from functools import partial
    from pathlib import Path

    from forkctl import KNOWN, KinematicSim
    from forkctl.data import DatasetRecorder
    from forkctl.learning.cnn_lstm.policy import CNNLSTMPolicy
    from forkctl.learning.dagger import collect_round_parallel
    from forkctl.planning.expert import MPCExpert
    from forkctl.pool import InProcessExecutor

    checkpoint = Path(__file__).resolve().parents[1] / "forkctl" / "zoo" / "cnn_lstm.pt"
    learner = partial(CNNLSTMPolicy, str(checkpoint), device="cpu")
    vehicle = partial(KinematicSim, timeout=6.0)
    episodes = [(KNOWN[9], 1000), (KNOWN[30], 1000), (KNOWN[9], 1001)]
    client = distributed.Client(scheduler.replace("dask://", "tcp://"))
    try:
        executors = {"here": InProcessExecutor(), "dask": client.get_executor()}
        stats = {}
        for name, executor in executors.items():
            data = DatasetRecorder(root=tmp_path / name)
            stats[name] = collect_round_parallel(
                learner, MPCExpert, vehicle, episodes, 0.3, data, executor, 1, 0, False, 2
            )
            data.close()
    finally:
        client.close()
    assert stats["here"].steps == stats["dask"].steps > 0
    assert stats["here"].learner_steps == stats["dask"].learner_steps
    for number in (1, 2, 3):
        a, b = (read_run(tmp_path / name / f"run_{number:04d}") for name in ("here", "dask"))
        assert np.array_equal(a.commands, b.commands) and np.array_equal(a.poses, b.poses)
