"""Which half of a ``pose-bottleneck`` checkpoint made a policy worse?

    python benchmarks/swap_halves.py ESTIMATOR.pt CONTROLLER.pt OUT.pt
    forkctl eval --policy cnn-lstm --checkpoint OUT.pt --grid known --attempts 5

Writes a checkpoint with the pose estimator of one checkpoint (its CNNs, their heads
and the pose head, and the input normalization) and the controller of another (the
velocity MLP, the command head and the LSTM where there is one). Both must share the
architecture, e.g. a behaviour-cloned run and its DAgger round.
"""

from __future__ import annotations

import argparse

import torch

from forkctl.learning.cnn_lstm.model import read_payload

CONTROLLER = ("velocity", "head", "lstm")
"""The top-level modules of ``CNNLSTM`` that map the pose and the speed to the commands."""


def swap(estimator: str, controller: str, out: str) -> list[str]:
    """Write ``out``; return the names of the tensors taken from ``controller``."""
    base, other = read_payload(estimator), read_payload(controller)
    if base["config"] != other["config"]:
        raise SystemExit(f"{estimator} and {controller} differ in architecture")
    state = dict(base["state_dict"])
    taken = [k for k in other["state_dict"] if k.split(".")[0] in CONTROLLER]
    state.update({k: other["state_dict"][k] for k in taken})
    torch.save(
        {
            **base,
            "state_dict": state,
            "swapped": {"estimator": str(estimator), "controller": str(controller)},
        },
        out,
    )
    return taken


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("estimator")
    parser.add_argument("controller")
    parser.add_argument("out")
    args = parser.parse_args()
    taken = swap(args.estimator, args.controller, args.out)
    print(
        f"wrote {args.out}: estimator of {args.estimator}, "
        f"{len(taken)} controller tensors of {args.controller}"
    )


if __name__ == "__main__":
    main()
