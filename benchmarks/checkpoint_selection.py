"""Does the validation-rollout score pick the checkpoint that does best on a grid?

    python benchmarks/checkpoint_selection.py RUN [RUN ...] [--grid known] [--attempts 5]
                                              [--from-epoch 15] [--out FIGURE.png]

Each RUN is a ``forkctl train --keep-rollout-checkpoints`` folder: its ``epoch_NNN.pt``
files carry the epoch's row of ``log.csv``, validation rollout success included. Every
one is evaluated on the grid with the paper's protocol (``forkctl eval``'s
``evaluate``); the script prints, per run, the epoch's rollout success, validation loss
and grid success (clean success beside), marks the epoch ``train`` keeps among those studied
(``selection_key``: rollout success, then clean success where the checkpoints record
it, then the validation loss), and plots rollout success against grid success per
epoch. About a minute per checkpoint for KNOWN × 5 on
this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

from forkctl import GRIDS, KinematicSim
from forkctl.bench.evaluate import evaluate
from forkctl.learning.cnn_lstm import CNNLSTMPolicy
from forkctl.learning.cnn_lstm.model import read_payload
from forkctl.learning.cnn_lstm.train import selection_key


def _row(path: Path) -> dict:
    payload = read_payload(path)
    return {"epoch": payload["epoch"] + 1, **payload.get("row", {})}


def study(run: Path, grid: str, attempts: int, workers: int, first: int = 0) -> list[dict]:
    """Rollout success, validation loss and grid success of the kept epochs ≥ ``first``."""
    checkpoints = [p for p in sorted(run.glob("epoch_*.pt")) if int(p.stem[6:]) >= first]
    if not checkpoints:
        raise SystemExit(f"{run}: no epoch_NNN.pt (train with --keep-rollout-checkpoints)")
    rows = []
    with ProcessPoolExecutor(workers) as executor:
        for path in checkpoints:
            row = _row(path)
            result = evaluate(
                partial(CNNLSTMPolicy, checkpoint=str(path)),
                KinematicSim,
                GRIDS[grid],
                attempts=attempts,
                executor=executor,
                progress=False,
                grid_name=grid,
            )
            rows.append(
                {
                    "epoch": row["epoch"],
                    "rollout_success": row.get("rollout_success", float("nan")),
                    "val_loss": row.get("val_loss", float("nan")),
                    "key": selection_key(row),
                    "success": result.success_rate,
                    "clean_success": result.clean_success_rate,
                }
            )
            last = rows[-1]
            print(
                f"{run.name} epoch {last['epoch']:3d}: "
                f"rollouts {100 * last['rollout_success']:5.1f} %, "
                f"val loss {last['val_loss']:.5f}, "
                f"{grid} {100 * last['success']:5.1f} % "
                f"(clean {100 * last['clean_success']:5.1f} %)",
                flush=True,
            )
    kept = max(rows, key=lambda r: r["key"])  # train's rule, among the epochs studied
    for row in rows:
        row["kept"] = row is kept
    return rows


def plot(studies: dict[str, list[dict]], grid: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(
        1, len(studies), figsize=(4.2 * len(studies), 3.4), sharey=True, squeeze=False
    )
    for axis, (name, rows) in zip(axes[0], studies.items()):
        epochs = [r["epoch"] for r in rows]
        axis.plot(
            epochs, [100 * r["rollout_success"] for r in rows], "s-", label="validation rollouts"
        )
        axis.plot(epochs, [100 * r["success"] for r in rows], "o-", label=f"{grid} × 5: success")
        axis.plot(epochs, [100 * r["clean_success"] for r in rows], "o:", label="clean success")
        kept = next(r for r in rows if r["kept"])
        axis.axvline(kept["epoch"], color="grey", lw=0.8, ls="--")
        axis.set_title(f"{name} (kept: epoch {kept['epoch']})", fontsize=10)
        axis.set_xlabel("epoch")
        axis.grid(alpha=0.3)
    axes[0][0].set_ylabel("%")
    axes[0][0].legend(fontsize=8, loc="lower right")
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--grid", default="known", choices=sorted(GRIDS))
    parser.add_argument("--attempts", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--from-epoch", type=int, default=0, help="skip earlier checkpoints")
    parser.add_argument("--out", type=Path, default=Path("docs/figures/cnn_lstm_selection.png"))
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    studies = {
        run.name: study(run, args.grid, args.attempts, args.workers, args.from_epoch)
        for run in args.runs
    }
    if args.json:
        args.json.write_text(json.dumps(studies, indent=1))
    plot(studies, args.grid, args.out)


if __name__ == "__main__":
    main()
