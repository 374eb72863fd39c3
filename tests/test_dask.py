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
