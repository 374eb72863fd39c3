"""The light install: the main job drives the shipped networks without torch.

The subprocesses here block torch's import (as an install without it has none), so the
tests run on a machine that has torch.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import forkctl
from forkctl import KNOWN

pytest.importorskip("onnxruntime")

WITHOUT_TORCH = textwrap.dedent(
    """
    import sys

    class NoTorch:  # an install without torch: its import fails as a missing one does
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] == "torch":
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    sys.meta_path.insert(0, NoTorch())
    """
)


def _without_torch(code: str, tmp_path) -> subprocess.CompletedProcess:
    script = tmp_path / "without_torch.py"
    script.write_text(WITHOUT_TORCH + textwrap.dedent(code))
    return subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )


def test_the_shipped_networks_drive_on_onnxruntime_where_torch_is_missing(tmp_path):
    done = _without_torch(
        """
        import json
        from forkctl import KNOWN
        from forkctl.bench.registry import policy_for
        from forkctl.rollout import run_episode

        found = {}
        for name in ("cnn-lstm", "cnn-mlp", "ppo"):
            ready = policy_for(name, announce=lambda line: None)
            policy = ready.factory()
            record = run_episode(policy, ready.vehicle(), KNOWN[9], seed=0)
            found[name] = [policy.backend, record.success]
        found["torch imported"] = "torch" in sys.modules
        print(json.dumps(found))
        """,
        tmp_path,
    )
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert found == {
        "cnn-lstm": ["onnxruntime", True],
        "cnn-mlp": ["onnxruntime", True],
        "ppo": ["numpy", True],
        "torch imported": False,
    }


def test_with_torch_the_shipped_networks_drive_on_torch():
    from forkctl.bench.registry import policy_for

    assert policy_for("cnn-lstm", announce=lambda line: None).factory().backend == "torch"


def test_the_shipped_exports_give_the_torch_networks_commands():
    """Each shipped ``.pt`` and the export that drives in its place agree along a run."""
    from forkctl.learning.cnn_lstm.onnx import OnnxPolicy
    from forkctl.learning.cnn_lstm.policy import CNNLSTMPolicy

    for name in ("cnn-lstm", "cnn-mlp"):
        entry = forkctl.zoo.SHIPPED[name]
        torch_policy = CNNLSTMPolicy(entry.path, device="cpu", mirror_average=True)
        onnx_policy = OnnxPolicy(entry.export_path, mirror_average=True)
        sim = forkctl.KinematicSim()
        observation = sim.reset(KNOWN[3], seed=0)
        for _ in range(40):
            command = torch_policy.act(observation)
            other = onnx_policy.act(observation)
            assert np.allclose(
                (command.speed, command.steer), (other.speed, other.steer), atol=1e-5
            ), name
            observation = sim.step(command).observation


def test_a_damaged_shipped_export_is_refused(tmp_path, monkeypatch):
    from forkctl.bench.registry import policy_factory
    from forkctl.types import UserError

    entry = forkctl.zoo.SHIPPED["cnn-mlp"]
    for file in (entry.file, entry.export):
        shutil.copy(forkctl.zoo.ZOO_DIR / file, tmp_path / file)
        shutil.copy(forkctl.zoo.ZOO_DIR / f"{file}.provenance.json", tmp_path)
    damaged = bytearray((tmp_path / entry.export).read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    (tmp_path / entry.export).write_bytes(bytes(damaged))
    monkeypatch.setattr(forkctl.zoo, "ZOO_DIR", tmp_path)
    with pytest.raises(UserError, match="cnn_mlp.onnx is damaged or replaced"):
        policy_factory("cnn-mlp", announce=lambda line: None)


def test_without_torch_a_torch_only_step_is_one_line_naming_the_cpu_build(tmp_path):
    checkpoint = forkctl.zoo.SHIPPED["cnn-mlp"].path
    done = _without_torch(
        f"""
        from forkctl.cli import main
        first = main(["export-onnx", {str(checkpoint)!r}, "out.onnx"])
        second = main(["eval", "--policy", "cnn-lstm", "--checkpoint", {str(checkpoint)!r},
                       "--grid", "known", "--attempts", "1", "--workers", "0"])
        sys.exit(10 * first + second)
        """,
        tmp_path,
    )
    assert done.returncode == 22, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in done.stderr
    assert lines[0].startswith("forkctl export-onnx: this needs torch")
    assert "download.pytorch.org/whl/cpu" in lines[0]
    assert "is a torch checkpoint and torch is not installed" in lines[1]
    assert "--policy onnx" in lines[1]


def test_the_bench_names_what_ran_each_network(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    from forkctl.bench.suite import run_bench

    bench = run_bench(
        ["cnn-mlp", "stop"],
        ["kinematic"],
        sets={"known": KNOWN[9:10]},
        attempts=1,
        executor=ThreadPoolExecutor(1),
        progress=False,
        rate_steps=0,
        announce=lambda line: None,
    )
    assert [cell.backend for cell in bench.cells] == ["torch", None]
    details = bench.details().splitlines()
    assert "network on" in details[0]
    assert "| torch |" in details[2] and "| – |" in details[3]
