"""Scale-out and exchange figures: export speed and size, image formats, Dask vs the local
pool, one vs two training processes.

    python benchmarks/scale_out.py export DATASET --runs 30      # LeRobot / robomimic
    python benchmarks/scale_out.py formats --runs 3              # raw / PNG / JPEG per run
    python benchmarks/scale_out.py dask --grid known --attempts 5 --workers 2
    python benchmarks/scale_out.py ddp DATASET --runs 30 --repeats 2

Each prints a table; timings are wall-clock medians, the alternatives interleaved.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _subset(dataset: Path, runs: int, into: Path) -> Path:
    """A copy of the first ``runs`` runs of ``dataset`` (its index filtered)."""
    index = json.loads((dataset / "dataset.json").read_text())
    index["runs"] = index["runs"][:runs]
    into.mkdir(parents=True)
    for run in index["runs"]:
        shutil.copytree(dataset / run["path"], into / run["path"])
    (into / "dataset.json").write_text(json.dumps(index))
    return into


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and ".cache" not in p.parts)


def export(args) -> None:
    from forkctl.data.export import export_lerobot, export_robomimic

    with tempfile.TemporaryDirectory() as scratch:
        data = _subset(Path(args.dataset), args.runs, Path(scratch) / "ds")
        raw = _size(data)
        print(f"{args.runs} runs, {raw / 1e6:.0f} MB of bags")
        print("| format | size | size vs bags | frames/s |\n|---|---|---|---|")
        for name, run in (
            ("LeRobot v3.0, H.264", lambda o: export_lerobot(data, o, progress=False)),
            ("LeRobot v3.0, lossless", lambda o: export_lerobot(data, o, video="lossless",
                                                                progress=False)),
            ("robomimic HDF5 (gzip 4)", lambda o: export_robomimic(data, o, progress=False)),
        ):  # fmt: skip
            report = run(Path(scratch) / name.replace(" ", "_"))
            size = _size(Path(scratch) / name.replace(" ", "_"))
            print(
                f"| {name} | {size / 1e6:.1f} MB | {size / raw:.3f} | "
                f"{report.frames / report.seconds:,.0f} |"
            )


def formats(args) -> None:
    from forkctl.cli import main

    with tempfile.TemporaryDirectory() as scratch:
        print("| image format | bytes per run | vs raw |\n|---|---|---|")
        sizes = {}
        for image_format in ("raw", "png", "jpeg"):
            out = Path(scratch) / image_format
            main(["demos", "--grid", "domain", "--samples", str(args.runs), "--sample-seed", "3",
                  "--runs-per-situation", "1", "--image-format", image_format, "--out", str(out),
                  "--no-progress", "--workers", "0"])  # fmt: skip
            listed = json.loads((out / "dataset.json").read_text())["runs"]
            sizes[image_format] = _size(out) / len(listed)
            steps = sum(r["length"] for r in listed) / len(listed)
            print(
                f"| {image_format} | {sizes[image_format] / 1e6:.2f} MB ({steps:.0f} steps) | "
                f"{sizes[image_format] / sizes['raw']:.3f} |"
            )


def dask(args) -> None:
    from distributed import LocalCluster

    from forkctl.cli import main

    common = ["eval", "--policy", "mpc", "--grid", args.grid, "--attempts", str(args.attempts),
              "--no-progress"]  # fmt: skip
    with (
        tempfile.TemporaryDirectory() as scratch,
        LocalCluster(
            n_workers=args.workers, threads_per_worker=1, dashboard_address=None
        ) as cluster,
    ):
        address = "dask://" + cluster.scheduler_address.removeprefix("tcp://")
        times: dict[str, list[float]] = {"local pool": [], "Dask LocalCluster": []}
        for repeat in range(args.repeats):
            for name, extra in (
                ("local pool", ["--workers", str(args.workers)]),
                ("Dask LocalCluster", ["--executor", address]),
            ):
                out = Path(scratch) / f"{name[:5]}{repeat}.json"
                start = time.perf_counter()
                assert main([*common, *extra, "--json", str(out)]) == 0
                times[name].append(time.perf_counter() - start)
        same = len({(Path(scratch) / f"{n}{r}.json").read_bytes()
                    for n in ("local", "Dask ") for r in range(args.repeats)}) == 1  # fmt: skip
        print(f"{args.grid} × {args.attempts}, {args.workers} workers; JSON identical: {same}")
        for name, values in times.items():
            print(f"| {name} | {statistics.median(values) / 60:.2f} min |")


def ddp(args) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        data = _subset(Path(args.dataset), args.runs, Path(scratch) / "ds")
        common = [sys.executable, "-m", "forkctl", "train", str(data), "--recipe",
                  args.recipe, "--epochs", "1", "--rollouts", "0", "--threads", "1",
                  "--no-progress"]  # fmt: skip
        subprocess.run([*common, "--out", str(Path(scratch) / "warm")], check=True)  # the cache
        times: dict[int, list[float]] = {1: [], 2: []}
        epochs: dict[int, list[float]] = {1: [], 2: []}
        losses: dict[int, set[str]] = {1: set(), 2: set()}
        for repeat in range(args.repeats):
            for nproc in (1, 2):
                out = Path(scratch) / f"n{nproc}_{repeat}"
                start = time.perf_counter()
                subprocess.run([*common, "--nproc", str(nproc), "--out", str(out)], check=True)
                times[nproc].append(time.perf_counter() - start)
                with (out / "log.csv").open() as handle:
                    row = next(csv.DictReader(handle))
                epochs[nproc].append(float(row["seconds"]))
                losses[nproc].add(f"{float(row['val_loss']):.6f}")
        print(f"{args.recipe}, {args.runs} runs, 1 epoch, 1 thread per process:")
        print("| processes | epoch | whole command (start-up included) | val loss |")
        print("|---|---|---|---|")
        for nproc in (1, 2):
            print(
                f"| {nproc} | {statistics.median(epochs[nproc]):.1f} s | "
                f"{statistics.median(times[nproc]):.1f} s | {', '.join(sorted(losses[nproc]))} |"
            )
        ratio = statistics.median(epochs[1]) / statistics.median(epochs[2])
        print(f"speed-up of the epoch with 2 processes: {ratio:.2f}×")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    p = commands.add_parser("export")
    p.add_argument("dataset")
    p.add_argument("--runs", type=int, default=30)
    p.set_defaults(run=export)
    p = commands.add_parser("formats")
    p.add_argument("--runs", type=int, default=3)
    p.set_defaults(run=formats)
    p = commands.add_parser("dask")
    p.add_argument("--grid", default="known")
    p.add_argument("--attempts", type=int, default=5)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeats", type=int, default=1)
    p.set_defaults(run=dask)
    p = commands.add_parser("ddp")
    p.add_argument("dataset")
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--recipe", default="bc")
    p.add_argument("--repeats", type=int, default=2)
    p.set_defaults(run=ddp)
    args = parser.parse_args()
    args.run(args)


if __name__ == "__main__":
    main()
