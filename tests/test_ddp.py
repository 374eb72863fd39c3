"""Distributed training: two gloo processes train what one process trains."""

import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from forkctl import KNOWN, Command, KinematicSim  # noqa: E402
from forkctl.cli import main  # noqa: E402
from forkctl.data import DatasetRecorder  # noqa: E402
from forkctl.learning.cnn_lstm import load_checkpoint  # noqa: E402
from forkctl.learning.cnn_lstm.recipes import RECIPES  # noqa: E402
from forkctl.sim.camera import TopViewCamera  # noqa: E402


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Eight scripted runs of 20–27 steps at the bc recipe's image size."""
    root = tmp_path_factory.mktemp("ddp") / "ds"
    recorder = DatasetRecorder(root=root)
    side = RECIPES["bc"].image_size
    sim = KinematicSim(camera=TopViewCamera(resolution=side))
    for r in range(8):
        observation = sim.reset(KNOWN[5 * r], seed=r)
        with recorder.new_run(KNOWN[5 * r], r, "scripted") as run:
            for k in range(20 + r):
                command = Command(0.5, 0.5 * np.sin(0.3 * k + r))
                run.record(observation, command)
                observation = sim.step(command).observation
            run.save("timeout")
    recorder.close()
    return root


def _train(dataset, out, *extra):
    argv = ["train", str(dataset), "--recipe", "bc", "--epochs", "2", "--rollouts", "0"]
    argv += ["--out", str(out), "--seed", "0", "--threads", "1", "--no-progress", *extra]
    start = time.perf_counter()
    assert main(argv) == 0
    return time.perf_counter() - start


def test_two_gloo_processes_train_the_single_process_weights(dataset, tmp_path):
    _train(dataset, tmp_path / "one")
    _train(dataset, tmp_path / "two", "--nproc", "2")
    one = load_checkpoint(tmp_path / "one" / "last.pt")[0].state_dict()
    two = load_checkpoint(tmp_path / "two" / "last.pt")[0].state_dict()
    assert one.keys() == two.keys()
    start = load_checkpoint(tmp_path / "one" / "last.pt")[1]["history"][0]
    assert start["epoch"] == 1
    worst = max(float((one[k].float() - two[k].float()).abs().max()) for k in one)
    moved = max(float(v.float().abs().max()) for v in one.values())
    assert worst < 1e-4 * max(1.0, moved), f"largest difference {worst:.2e}"
    assert (tmp_path / "two" / "log.csv").read_text().count("\n") == 3  # rank 0 logs alone
