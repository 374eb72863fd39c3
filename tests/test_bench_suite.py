"""forkctl bench: every policy on every vehicle, its report, resuming, failures; the zoo."""

import json
import shlex
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy
import pytest

import forkctl.zoo
from forkctl import KNOWN, Command, Observation
from forkctl.bench.suite import HELD_OUT, HELD_OUT_SEED, SETS, run_bench
from forkctl.cli import main
from forkctl.world import DOMAIN
from forkctl.zoo import step_argv

TINY = ["--sets", "known,held-out", "--subsample", "2", "--attempts", "1", "--rate-steps", "3"]


class Interrupting:
    """Stands for a user's Ctrl-C in the middle of a bench."""

    uses_image = False

    def reset(self) -> None:
        pass

    def act(self, observation: Observation) -> Command:
        raise KeyboardInterrupt


class Stopping(Interrupting):
    """Stands still; takes a checkpoint file it never reads (for the cell key's test)."""

    def __init__(self, checkpoint: str | None = None) -> None:
        self.checkpoint = checkpoint

    def act(self, observation: Observation) -> Command:
        return Command(0.0, 0.0)


def test_a_finished_pair_is_reused_only_for_the_same_checkpoint_bytes_and_intact(tmp_path):
    sets = {"known": KNOWN[:1]}
    mine = tmp_path / "mine.bin"
    mine.write_bytes(b"first")
    policy = "test_bench_suite:Stopping"
    run = dict(attempts=1, out=tmp_path, executor=ThreadPoolExecutor(1), progress=False)
    run.update(rate_steps=0, checkpoints={policy: str(mine)})

    def bench_notes():
        notes = []
        run_bench([policy], ["kinematic"], sets, announce=notes.append, **run)
        return [n for n in notes if "earlier run" in n or "damaged" in n]

    saved = tmp_path / "cells" / f"{policy}@kinematic.json"
    assert bench_notes() == []
    assert len(bench_notes()) == 1  # the same file: reused
    mine.write_bytes(b"other")  # the same name, other weights: run again
    assert bench_notes() == []
    saved.write_text(saved.read_text()[:40])  # a truncated cell: run again, with a warning
    (note,) = bench_notes()
    assert note.startswith(f"warning: {saved} is damaged")
    assert json.loads(saved.read_text())["checkpoint_sha256"]  # and written whole again


def test_the_held_out_sample_is_a_seeded_stratified_sample_of_the_whole_domain():
    assert HELD_OUT == DOMAIN.stratified(len(HELD_OUT), seed=HELD_OUT_SEED)
    assert set(SETS) == {"known", "unknown-position", "unknown-both", "held-out"}
    xs = sorted(s.x for s in HELD_OUT)
    assert xs[0] < -5.5 and xs[-1] > 5.5  # it reaches the domain's edges
    training = DOMAIN.stratified(40, seed=7)  # the training's validation rollouts
    assert not set(HELD_OUT) & set(training)


def test_bench_runs_the_policies_and_writes_what_it_ran(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "--policy", "stop,mpc", *TINY, "--out", str(out), "--workers", "0"]
    assert main([*argv, "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "paper's CNN-LSTM" in printed and "`mpc` | kinematic | 100.0 / 100.0" in printed

    document = json.loads((out / "results.json").read_text())
    assert document["config"]["sets"] == ["known", "held-out"]
    assert document["config"]["held_out_seed"] == HELD_OUT_SEED
    assert document["environment"]["packages"]["numpy"] == numpy.__version__
    assert document["environment"]["cpus"] >= 1 and document["environment"]["cpu"]
    cells = {c["policy"]: c for c in document["cells"]}
    assert set(cells) == {"stop", "mpc"}
    for cell in cells.values():
        assert [len(cell["runs"][s]) for s in ("known", "held-out")] == [2, 2]
        ran = [tuple(r["situation"].values()) for r in cell["runs"]["known"]]
        assert ran == [tuple(vars(s).values()) for s in (KNOWN[0], KNOWN[28])]
        assert cell["inference_hz"] > 0
    assert cells["stop"]["metrics"]["known"]["success"] == 0.0
    assert cells["stop"]["metrics"]["known"]["time_to_pick_s"] is None
    assert cells["mpc"]["metrics"]["held-out"]["success"] == 1.0
    assert 8.0 < cells["mpc"]["metrics"]["known"]["path_length_m"] < 20.0
    assert cells["mpc"]["metrics"]["known"]["lateral_error_m"] < 0.05

    report = (out / "report.md").read_text()
    assert "| `stop` | kinematic | 0.0 / 0.0 | 0.0 / 0.0 |" in report
    assert "| `stop` | kinematic | 4 | 0 | 0 | 4 | 0 | 0 |" in report  # all four time out
    assert "| `mpc` | kinematic | 4 | 4 | 0 | 0 | 0 | 0 |" in report
    assert f"numpy {numpy.__version__}" in report
    for figure in ("success_by_set.png", "paths_kinematic.png", "success_map_mpc@kinematic.png"):
        assert (out / figure).stat().st_size > 10_000
        assert f"]({figure})" in report

    # The same command again reads every finished pair instead of driving it.
    saved = {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    assert main([*argv, "--no-progress"]) == 0
    assert capsys.readouterr().out.count("finished in an earlier run") == 2
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == saved


def test_an_interrupted_bench_keeps_the_finished_pairs(tmp_path):
    sets = {"known": KNOWN[:1]}
    run = dict(attempts=1, out=tmp_path, executor=ThreadPoolExecutor(1), progress=False)
    with pytest.raises(KeyboardInterrupt):
        run_bench(["stop", "test_bench_suite:Interrupting"], ["kinematic"], sets, **run)
    assert (tmp_path / "cells" / "stop@kinematic.json").is_file()
    notes = []
    bench = run_bench(["stop"], ["kinematic"], sets, rate_steps=0, announce=notes.append, **run)
    saved = tmp_path / "cells" / "stop@kinematic.json"
    assert notes == [f"stop@kinematic: finished in an earlier run, read from {saved}"]
    assert len(bench.cells[0].records["known"]) == 1


def test_a_pair_that_cannot_run_is_reported_and_the_others_go_on(tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "--policy", "stop,cnn-lstm", *TINY, "--out", str(out), "--workers", "0"]
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(b"not a checkpoint")
    argv += ["--checkpoint", f"cnn-lstm={damaged}", "--no-progress"]
    assert main(argv) == 1
    document = json.loads((out / "results.json").read_text())
    assert [c["policy"] for c in document["cells"]] == ["stop"]
    assert "not a plain forkctl checkpoint" in document["failures"]["cnn-lstm@kinematic"]
    assert "## Failed pairs" in (out / "report.md").read_text()
    assert "Traceback" not in capsys.readouterr().err


def test_bench_names_an_unknown_set_in_one_line(capsys):
    assert main(["bench", "--sets", "known,nowhere", "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


@pytest.mark.parametrize("policy", ["cnn-lstm", "qhebb", "solar", "onnx"])
def test_a_learned_policy_without_checkpoint_or_shipped_file_says_what_to_pass(
    policy, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(forkctl.zoo, "ZOO_DIR", tmp_path)  # an installation without the zoo
    assert main(["eval", "--policy", policy, "--workers", "0", "--no-progress"]) == 2
    error = capsys.readouterr().err
    assert "no shipped checkpoint" in error and "--checkpoint" in error
    assert "Traceback" not in error


def test_the_zoo_lists_every_shipped_policy_with_its_provenance(capsys):
    assert main(["zoo"]) == 0
    listed = capsys.readouterr().out
    for policy, entry in forkctl.zoo.SHIPPED.items():
        assert policy in listed and entry.file in listed
        assert "missing" not in listed
        provenance = entry.provenance()
        assert provenance["sha256"] == forkctl.zoo.sha256(entry.path)
        assert all(c.startswith("forkctl ") for c in provenance["commands"])
        # what a user can reproduce, in the plan's own words: no machine's folders
        plan = {f"forkctl {shlex.join(step_argv(s, 'WORK'))}" for s in forkctl.zoo.REBUILD}
        assert set(provenance["commands"]) <= plan
        assert "/work/" not in json.dumps(provenance) and "/tmp/" not in json.dumps(provenance)
        assert provenance["reproduce"].startswith("forkctl zoo rebuild --only")
        assert provenance["wall_time_min"] > 0
        needed = forkctl.zoo.PRODUCED_BY[entry.file]  # the checksum of each dataset used
        steps = [s for s in forkctl.zoo.REBUILD if s.name in needed and s.dataset]
        datasets = {Path(s.dataset).name for s in steps}
        assert set(provenance["demonstrations_sha256"]) == datasets
        if entry.file.endswith(".pt"):  # the validation rollouts its last step ran
            last = next(s for s in forkctl.zoo.REBUILD if s.name == needed[-1]).argv
            count = last[last.index("--rollouts") + 1] if "--rollouts" in last else "40"
            rollouts = provenance["results_at_training_time"]["rollouts"]
            assert rollouts.startswith(f"DOMAIN.stratified({count}, seed=7)")


@pytest.mark.parametrize(
    "policy", ["cnn-lstm", "cnn-mlp", "onnx", "qhebb", "solar", "ppo", "ppo-cnn"]
)
def test_the_shipped_policies_load_and_pick_up_pallets(policy):
    """Each shipped file loads by name alone and drives square-on placements home."""
    pytest.importorskip("torch" if policy not in ("onnx", "ppo") else "onnxruntime")
    sets = {"square-on": (KNOWN[9], KNOWN[28], KNOWN[47])}  # θ = 0 at x = 0, −5, 5
    notes = []
    bench = run_bench(
        [policy],
        ["kinematic"],
        sets,
        attempts=1,
        executor=ThreadPoolExecutor(1),
        progress=False,
        rate_steps=0,
        announce=notes.append,
    )
    assert not bench.failures
    assert notes and "the shipped" in notes[0]
    assert sum(r.success for r in bench.cells[0].records["square-on"]) >= 2


@pytest.mark.slow
def test_zoo_rebuild_runs_end_to_end_at_a_small_scale(tmp_path):
    """Demonstrations, both trainings, ONNX, five online rounds and PPO, then a bench on what
    it wrote (about 5 minutes on two cores)."""
    zoo = tmp_path / "zoo"
    rebuild = ["zoo", "rebuild", "--small", "--work", str(tmp_path / "work"), "--out", str(zoo)]
    assert main([*rebuild, "--no-progress"]) == 0
    for name in forkctl.zoo.OUTPUTS:
        provenance = json.loads((zoo / f"{name}.provenance.json").read_text())
        assert provenance["sha256"] == forkctl.zoo.sha256(zoo / name)
        assert provenance["small"] and provenance["wall_time_min"] > 0
        if name.endswith(".pt"):
            rollouts = provenance["results_at_training_time"]["rollouts"]
            assert rollouts.startswith("DOMAIN.stratified(2, seed=7)")
    checkpoints = [
        f"{policy}={zoo / entry.file}"
        for policy, entry in forkctl.zoo.SHIPPED.items()
        if policy != "cnn-mlp"
    ]
    policies = "cnn-lstm,onnx,qhebb,solar,ppo,ppo-cnn"
    argv = ["bench", "--policy", policies, *TINY, "--out", str(tmp_path / "b")]
    for item in checkpoints:
        argv += ["--checkpoint", item]
    assert main([*argv, "--workers", "0", "--no-progress"]) == 0


def _thread_counts(_=None) -> tuple[int, int]:
    import torch
    from threadpoolctl import threadpool_info

    blas = max((pool["num_threads"] for pool in threadpool_info()), default=1)
    return blas, torch.get_num_threads()


def test_pool_workers_compute_on_one_thread_each():
    """N workers on N cores must not each start a BLAS and a torch thread per core."""
    from forkctl.pool import process_pool

    with process_pool(2) as pool:
        assert list(pool.map(_thread_counts, range(2))) == [(1, 1), (1, 1)]


def test_a_damaged_shipped_file_is_refused_before_it_loads(tmp_path, monkeypatch):
    import shutil

    from forkctl.bench.registry import policy_factory
    from forkctl.types import UserError

    entry = forkctl.zoo.SHIPPED["qhebb"]
    shutil.copy(entry.provenance_path, tmp_path / entry.provenance_path.name)
    damaged = bytearray(entry.path.read_bytes())
    damaged[len(damaged) // 2] ^= 0xFF
    (tmp_path / entry.file).write_bytes(bytes(damaged))
    monkeypatch.setattr(forkctl.zoo, "ZOO_DIR", tmp_path)
    with pytest.raises(UserError, match="damaged or replaced"):
        policy_factory("qhebb", announce=lambda _: None)
    shutil.copy(entry.path.__class__(forkctl.zoo.__file__).parent / entry.file, tmp_path)
    factory, checkpoint = policy_factory("qhebb", announce=lambda _: None)  # the real file
    assert checkpoint == str(tmp_path / entry.file)
