"""PPO on the vector environment: the trainer's outputs, the actor as a policy, its files."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from forkctl import KNOWN, KinematicSim
from forkctl.cli import main
from forkctl.learning.rl.policy import FEATURES, PPONetwork, PPOPolicy, features
from forkctl.rollout import run_episode
from forkctl.types import UserError
from forkctl.world.success import full_insertion_x

pytest.importorskip("torch")
pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Two updates of 16 lanes: every file the command promises."""
    out = tmp_path_factory.mktemp("ppo")
    argv = ["rl", "train", "--steps", "4096", "--envs", "16", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    return out


def test_rl_train_writes_the_checkpoints_and_the_curve(trained, capsys):
    for name in ("best.npz", "last.npz", "curve.csv", "curve.png", "summary.json"):
        assert (trained / name).is_file(), name
    rows = list(csv.DictReader(open(trained / "curve.csv")))
    assert [int(row["steps"]) for row in rows] == [4096]
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["steps"] == 4096 and summary["best"]["steps"] == 4096
    header = PPONetwork.load(trained / "best.npz").header
    assert header["validation"]["success"] == summary["best"]["success"]
    # A second run into the same folder is refused without --force.
    assert main(["rl", "train", "--steps", "4096", "--out", str(trained)]) == 2
    assert "--force" in capsys.readouterr().err


def test_the_trained_actor_drives_as_a_policy_and_as_the_trainer_validates_it(trained):
    policy = PPOPolicy(trained / "best.npz")
    assert policy.uses_privileged and not policy.uses_image
    record = run_episode(policy, KinematicSim(render=False), KNOWN[9], seed=0)
    assert record.steps > 0
    # The policy's own features: its last command is fed back, the pose in the pallet frame.
    network = policy.network
    relative = np.array([[full_insertion_x(), 0.0, 0.0]])
    x = features(relative, np.zeros((1, 2)), np.zeros((1, 2)))
    assert x.shape == (1, FEATURES) and np.allclose(x[0, [0, 1, 3]], 0.0)
    assert np.all(np.abs(network(x)) <= 1.0)


def test_a_file_that_is_not_a_ppo_checkpoint_is_refused_without_unpickling(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, header=np.array(json.dumps({"format": "something else", "layers": 0})))
    with pytest.raises(UserError, match="not a forkctl-ppo-1 checkpoint"):
        PPONetwork.load(bad)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, header=np.array([{"format": "forkctl-ppo-1"}], dtype=object))
    with pytest.raises(UserError, match="not a forkctl PPO checkpoint"):
        PPONetwork.load(pickled)
    with pytest.raises(FileNotFoundError):
        PPONetwork.load(tmp_path / "missing.npz")


def test_an_interrupt_keeps_what_training_finished_and_is_raised(tmp_path, monkeypatch):
    from forkctl.learning.rl import ppo

    updates = []
    update = ppo._update

    def interrupting(*args, **kwargs):
        updates.append(1)
        if len(updates) == 2:
            raise KeyboardInterrupt
        return update(*args, **kwargs)

    monkeypatch.setattr(ppo, "_update", interrupting)
    config = ppo.PPOConfig(total_steps=8192, num_envs=16, validate_every=1)
    with pytest.raises(KeyboardInterrupt):
        ppo.train(config, tmp_path, progress=False, log=lambda line: None)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 2048 * 2 and summary["best"]["steps"] == 2048
    assert (tmp_path / "best.npz").is_file() and (tmp_path / "last.npz").is_file()
    assert PPONetwork.load(tmp_path / "last.npz").header["steps"] == 4096


def test_ppo_cnn_reads_the_shipped_estimator_with_any_actor(trained):
    from forkctl.bench.registry import policy_factory
    from forkctl.zoo import SHIPPED

    factory, checkpoint = policy_factory(
        "ppo-cnn", str(trained / "best.npz"), announce=lambda line: None
    )
    assert checkpoint == str(trained / "best.npz")
    assert factory.keywords["estimator"] == str(SHIPPED["cnn-lstm"].path)
    policy = factory()
    assert not policy.uses_privileged and policy.uses_image
    observation = KinematicSim().reset(KNOWN[9], seed=0)
    pose = policy.relative_pose(observation)  # from the image alone
    assert abs(pose[0] - (-10.0)) < 1.0 and abs(pose[1]) < 0.5
