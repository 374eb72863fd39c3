"""The shipped pretrained policies: their files, their provenance, and how to rebuild them.

Each shipped file lies in this folder beside ``FILE.provenance.json``: the commands that
produced it (``REBUILD``, run by ``forkctl zoo rebuild``), the seeds, the checksum of the
demonstrations it learned from, the commit, the wall time and its results at training
time. Registered policies (``forkctl eval --policy cnn-lstm``) load the shipped file when
no ``--checkpoint`` is given.

The plan trains on MPC demonstrations over the whole documented domain (|x| ≤ 6 m,
−12 ≤ y ≤ −8 m, |θ| ≤ 45°; ``DOMAIN.sample`` with seeds 1–5, and seeds 8 and 9 for
the CNN-LSTM's DAgger rounds), never on the held-out benchmark sample
(``forkctl.bench.suite.HELD_OUT_SEED``) and never selected on it: the training's
validation rollouts use ``DOMAIN.stratified(40, seed=7)`` (200 of them for the
CNN-LSTM's last round).

The shipped ``cnn-lstm`` is made in four stages. ``pose-lstm`` trains the pose-estimating
CNN and a controller on the recorded poses; ``pose-lstm-controller`` keeps that
estimator and teaches a fresh controller on what the estimator reads in 900
demonstrations; three DAgger rounds then let that controller drive 300 placements each
and learn the state-feedback expert's labels of where it went, and the round with the
best clean success on the validation rollouts is kept; one more round driven by it
teaches a fresh controller with the weights' moving average, validated on 200
mirror-averaged rollouts (``DOMAIN.stratified(200, seed=7)``), as the registered policy
drives. The 900 demonstrations
and the labels come from the state-feedback expert with a 0.25 m staging lead
(``--staging-lead 0.25``), which straightens the truck before the tines enter: with the
0.5 m lead of the other steps and the driving style drawn per run, the demonstrations
touch the pallet more often (the figures are on the MPC result page). Every step names
the expert it was made with (``--hold-lateral 0``: the lateral offset corrected to the
end, as the expert did then), so a rebuild makes the shipped files again; today's
default expert (a 0.25 m lead, the offset kept in the last 1.8 m) is clean in every run
and would record other demonstrations.

The shipped ``ppo`` learns from the environment's reward alone (no demonstrations), on
placements drawn over the domain by the vector environment's generators (seed 0), and
keeps the checkpoint that does best on ``DOMAIN.stratified(64, seed=7)``; ``ppo-cnn``
drives the same file on the cnn-lstm's pose estimate.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from forkctl.files import sha256
from forkctl.types import UserError

ZOO_DIR = Path(__file__).resolve().parent
"""Where the shipped files lie (package data)."""


@dataclass(frozen=True)
class Shipped:
    """One shipped policy file: the registered ``policy`` name that loads it and what it is."""

    policy: str
    file: str
    summary: str
    export: str | None = None
    """The file's ONNX export, shipped beside it: what drives where torch is not installed."""
    uses: tuple[tuple[str, str], ...] = ()
    """Other shipped files the policy reads, as ``(keyword, file)``: each is checked and
    bound as ``keyword=`` its path (``ppo-cnn``: the cnn-lstm's pose estimator)."""

    @property
    def path(self) -> Path:
        return ZOO_DIR / self.file

    @property
    def provenance_path(self) -> Path:
        return ZOO_DIR / f"{self.file}.provenance.json"

    @property
    def export_path(self) -> Path | None:
        return None if self.export is None else ZOO_DIR / self.export

    def provenance(self, file: str | None = None) -> dict:
        """The provenance record of the file (or of the shipped ``file``; ``{}`` where none
        was written)."""
        try:
            return json.loads((ZOO_DIR / f"{file or self.file}.provenance.json").read_text())
        except FileNotFoundError:
            return {}

    def verify(self, file: str | None = None) -> None:
        """Check the file (or the shipped ``file``, its export) against the SHA-256 its
        provenance records: a ``UserError`` for a file that is damaged or not the one
        shipped (nothing of it runs)."""
        file = file or self.file
        recorded = self.provenance(file).get("sha256")
        if recorded is None:
            raise UserError(f"the shipped {file} has no provenance to check it against")
        if sha256(ZOO_DIR / file) != recorded:
            raise UserError(
                f"the shipped {file} is damaged or replaced (its SHA-256 is not the one "
                f"its provenance records); reinstall forkctl or run forkctl zoo rebuild"
            )


SHIPPED: dict[str, Shipped] = {
    shipped.policy: shipped
    for shipped in (
        Shipped(
            "cnn-lstm",
            "cnn_lstm.pt",
            "the paper's CNN-LSTM: a pose-estimating CNN and the speed's MLP into a 2-layer "
            "LSTM and an MLP head (recipe pose-lstm), on MPC demonstrations over the domain; "
            "its controller retrained on the CNN's estimates, by DAgger, and in one more "
            "round with the weights' moving average; driven mirror-averaged",
            export="cnn_lstm.onnx",
        ),
        Shipped(
            "cnn-mlp",
            "cnn_mlp.pt",
            "the memoryless variant: the same pose-estimating CNN and an MLP controller "
            "(recipe pose-bottleneck), on the same demonstrations; driven mirror-averaged",
            export="cnn_mlp.onnx",
        ),
        Shipped(
            "onnx",
            "cnn_lstm.onnx",
            "the shipped cnn-lstm exported to ONNX; driven mirror-averaged",
        ),
        Shipped(
            "qhebb",
            "qhebb.npz",
            "the qHebb linkage on the pallet-pose front end, taught online by the MPC "
            "expert over the domain (one round of demonstrations, four while driving)",
        ),
        Shipped("solar", "qhebb.npz", "the same linkage driven with SOLAR's self-feedback"),
        Shipped(
            "ppo",
            "ppo.npz",
            "PPO from the ground-truth pallet pose, trained on the vector environment over "
            "the domain (the batch simulator, the environment's shaped reward)",
        ),
        Shipped(
            "ppo-cnn",
            "ppo.npz",
            "the same PPO actor on the pallet pose the shipped cnn-lstm's estimator reads "
            "off the top view (needs torch)",
            uses=(("estimator", "cnn_lstm.pt"),),
        ),
    )
}
"""Registered policy name → its shipped file."""


def shipped(policy: str) -> Shipped | None:
    """The shipped file of the registered ``policy``, or ``None`` (none ships, or it is missing)."""
    entry = SHIPPED.get(policy)
    return entry if entry is not None and entry.path.is_file() else None


@dataclass(frozen=True)
class Step:
    """One command of the rebuild: ``forkctl ARGV``, with ``{work}`` (the scratch folder) and
    ``{zoo}`` (where the shipped files go) filled in; ``small`` replaces arguments at the
    small scale (``--small``: a smoke test of the whole chain)."""

    name: str
    argv: tuple[str, ...]
    small: dict[str, str]
    produces: str | None = None  # the shipped file this step writes, if any
    dataset: str | None = None  # the demonstrations folder this step records, if any


def _online(round_: int, beta: float) -> Step:
    argv = (
        "learn-online",
        "--init",
        f"{{work}}/qhebb_r{round_ - 1}.npz",
        "--state-feedback",
        *_AS_SHIPPED,
        "--grid",
        "domain",
        "--samples",
        "300",
        "--sample-seed",
        str(round_ + 1),
        "--attempts",
        "1",
        "--first-seed",
        str(100 * round_),
        "--beta",
        f"{beta:g}",
        "--seed",
        str(round_),
        "--out",
        f"{{work}}/qhebb_r{round_}.npz",
    )
    return Step(f"qhebb round {round_}", argv, {"--samples": "4"})


def _demos(name: str, samples: int, folder: str, expert: tuple[str, ...] = ()) -> Step:
    """State-feedback MPC demonstrations, one run each on ``DOMAIN.sample(samples, seed=1)``;
    ``expert`` adds options of the expert (``--staging-lead``). Raw images, as the shipped
    files' demonstrations were recorded (their checksums are in the provenance). The
    expert's paths differ from those of the shipped recording by up to 2e-5 m (the arc
    length is measured on coarser chords since), so a rebuild's demonstrations, and
    their checksums, differ slightly from the shipped ones."""
    argv = ("demos", "--grid", "domain", "--samples", str(samples), "--sample-seed", "1")
    argv += ("--runs-per-situation", "1", "--state-feedback", *expert)
    argv += ("--image-format", "raw", "--out", f"{{work}}/{folder}")
    return Step(name, argv, {"--samples": "6"}, dataset=f"{{work}}/{folder}")


_TRAIN_COMMON = ("--epochs", "20", "--rollout-domain", "full", "--seed", "0")
_LABELLER = ("--staging-lead", "0.25", "--hold-lateral", "0")
"""The state-feedback expert that teaches the CNN-LSTM's controller: it straightens the
truck before the tines enter (its clean share is on the MPC result page). It corrected
its lateral offset to the end (``--hold-lateral 0``), as the expert did when the shipped
files were made; today's default keeps the offset in the last 1.8 m and is cleaner."""
_AS_SHIPPED = ("--staging-lead", "0.5", "--hold-lateral", "0")
"""The state-feedback expert of the other shipped files' demonstrations and labels: the
0.5 m staging lead and the lateral correction to the end of the expert they were made
with."""
_DAGGER_BEST = "{work}/cnn_lstm_dagger/best.pt"  # the round kept for its clean success
_AVERAGED_BEST = "{work}/cnn_lstm_averaged/best.pt"  # what ships as cnn_lstm.pt

REBUILD: tuple[Step, ...] = (
    _demos("demonstrations", 300, "domain_fb", _AS_SHIPPED),
    Step(
        "cnn-lstm",
        ("train", "{work}/domain_fb", "--recipe", "pose-lstm", *_TRAIN_COMMON)
        + ("--out", "{work}/cnn_lstm"),
        {"--epochs": "1", "--rollouts": "2"},
    ),
    Step(
        "cnn-mlp",
        ("train", "{work}/domain_fb", "--recipe", "pose-bottleneck", "--epochs", "12")
        + ("--rollout-every", "2", "--rollout-domain", "full", "--seed", "0")
        + ("--out", "{work}/cnn_mlp"),
        {"--epochs": "1", "--rollouts": "2", "--rollout-every": "1"},
    ),
    _demos("demonstrations 900", 900, "domain900", _LABELLER),
    Step(
        "cnn-lstm controller",
        ("train", "{work}/domain900", "--recipe", "pose-lstm-controller")
        + ("--init", "{work}/cnn_lstm/best.pt", "--rollout-every", "2")
        + ("--rollout-domain", "full", "--seed", "0", "--out", "{work}/cnn_lstm_controller"),
        {"--epochs": "1", "--rollouts": "2", "--rollout-every": "1"},
    ),
    Step(
        "cnn-lstm dagger",
        ("dagger", "--checkpoint", "{work}/cnn_lstm_controller/best.pt")
        + ("--demos", "{work}/domain900", "--grid", "domain", "--samples", "300")
        + ("--sample-seed", "8", "--rounds", "3", "--beta", "0")
        + ("--episodes-per-round", "300")
        + ("--epochs-per-round", "20", "--state-feedback", *_LABELLER)
        + ("--rollout-domain", "full")
        + ("--lr", "1e-3", "--rollout-every", "2", "--workers", "2")
        + ("--out", "{work}/cnn_lstm_dagger"),
        {
            "--samples": "3",
            "--episodes-per-round": "3",
            "--epochs-per-round": "1",
            "--rollouts": "2",
            "--rollout-every": "1",
        },
    ),
    Step(
        "cnn-lstm averaged round",
        ("dagger", "--checkpoint", _DAGGER_BEST)
        + ("--demos", "{work}/domain900", "{work}/cnn_lstm_dagger/round_1/data")
        + ("--grid", "domain", "--samples", "300", "--sample-seed", "9", "--rounds", "1")
        + ("--beta", "0", "--episodes-per-round", "300", "--epochs-per-round", "20")
        + ("--state-feedback", *_LABELLER, "--rollout-domain", "full", "--rollouts", "200")
        + ("--mirror-average", "--ema", "0.995", "--lr", "1e-3", "--rollout-every", "2")
        + ("--workers", "2", "--out", "{work}/cnn_lstm_averaged"),
        {
            "--samples": "3",
            "--episodes-per-round": "3",
            "--epochs-per-round": "1",
            "--rollouts": "2",
            "--rollout-every": "1",
        },
    ),
    Step(
        "onnx",
        ("export-onnx", _AVERAGED_BEST, "{work}/cnn_lstm.onnx"),
        {},
    ),
    Step("cnn-mlp onnx", ("export-onnx", "{work}/cnn_mlp/best.pt", "{work}/cnn_mlp.onnx"), {}),
    Step(
        "qhebb round 0",
        (
            "learn-online",
            "--variant",
            "qhebb",
            "--features",
            "pallet-pose",
            "--state-feedback",
            *_AS_SHIPPED,
            "--grid",
            "domain",
            "--samples",
            "300",
            "--sample-seed",
            "1",
            "--attempts",
            "1",
            "--out",
            "{work}/qhebb_r0.npz",
        ),
        {"--samples": "4"},
    ),
    _online(1, 0.5),
    _online(2, 0.0),
    _online(3, 0.0),
    _online(4, 0.0),
    Step(
        "ppo",
        (
            "rl",
            "train",
            "--steps",
            "14000000",
            "--seed",
            "0",
            "--backend",
            "numpy",
            "--out",
            "{work}/ppo",
        ),
        {"--steps": "4096"},
    ),
)
"""The commands that produce every shipped file, in order (``forkctl zoo rebuild``)."""

_CNN_LSTM = (
    "demonstrations",
    "cnn-lstm",
    "demonstrations 900",
    "cnn-lstm controller",
    "cnn-lstm dagger",
    "cnn-lstm averaged round",
)

OUTPUTS: dict[str, str] = {
    "cnn_lstm.pt": _AVERAGED_BEST,
    "cnn_mlp.pt": "{work}/cnn_mlp/best.pt",
    "cnn_lstm.onnx": "{work}/cnn_lstm.onnx",
    "cnn_mlp.onnx": "{work}/cnn_mlp.onnx",
    "qhebb.npz": "{work}/qhebb_r4.npz",
    "ppo.npz": "{work}/ppo/best.npz",
}
"""Shipped file → the rebuild's output it is copied from."""

PRODUCED_BY: dict[str, tuple[str, ...]] = {
    "cnn_lstm.pt": _CNN_LSTM,
    "cnn_mlp.pt": ("demonstrations", "cnn-mlp"),
    "cnn_lstm.onnx": (*_CNN_LSTM, "onnx"),
    "cnn_mlp.onnx": ("demonstrations", "cnn-mlp", "cnn-mlp onnx"),
    "qhebb.npz": tuple(step.name for step in REBUILD if step.name.startswith("qhebb")),
    "ppo.npz": ("ppo",),
}
"""Shipped file → the names of the steps it depends on (its provenance lists their commands)."""


def step_argv(step: Step, work: str | Path, small: bool = False) -> list[str]:
    """The command line of ``step`` with the folders filled in (at the small scale if asked)."""
    argv = list(step.argv)
    if small:
        for flag, value in step.small.items():
            if flag in argv:
                argv[argv.index(flag) + 1] = value
            else:
                argv += [flag, value]
    return [a.replace("{work}", str(work)) for a in argv]


def dataset_checksum(root: str | Path) -> str:
    """One SHA-256 over a dataset's files (relative names and contents, sorted), so that the
    same demonstrations give the same checksum wherever they lie."""
    root = Path(root)
    digest = hashlib.sha256()
    skip = {".partial", ".cache"}  # unfinished runs and the derived cache are not the data
    for path in sorted(p for p in root.rglob("*") if p.is_file() and not skip & set(p.parts)):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(sha256(path).encode())
    return digest.hexdigest()
