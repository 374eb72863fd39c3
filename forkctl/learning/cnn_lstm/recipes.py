"""Training recipes of the CNN-LSTM, by name (plain data, no torch: the CLI lists them).

- ``pose-bottleneck`` (the default): the CNN as a pose estimator and a memoryless
  controller on its estimate (``CNNLSTMConfig.pose_bottleneck``). The controller learns
  from the recorded pallet-frame poses (teacher forcing, noise-free), the estimator from
  recorded frames and views rendered widely around them (``PoseViews``: 0.5 m, 1 m,
  20°). 30 epochs. The policy reads only the image and the speed; training needs the
  recorded ground truth (``forkctl demos`` writes it) and the recording vehicle's camera.
- ``pose-lstm``: the same split with the paper's controller: the estimated pose and the
  speed's MLP into a two-layer LSTM (2 × 128) and an MLP head (2 × 128), taught by
  truncated back-propagation through the recorded runs in 32-step chunks. This is the
  paper's figure 2 with the CNN's output made the pose; the first stage of the shipped
  ``cnn-lstm``.
- ``pose-lstm-controller``: the second stage of the shipped ``cnn-lstm``. It starts from
  a trained ``pose-lstm`` checkpoint (``--init``), keeps its estimator frozen, and trains
  the controller again from a fresh initialisation, on what that estimator reads from
  the recorded frames instead of the recorded poses, so that the controller learns to
  drive on the estimates it will get. With ``forkctl dagger`` the same controller also
  learns from the runs it drives itself, labelled by the MPC expert. 20 epochs; an
  epoch costs seconds, because the images are read once, up front.
- ``pose-lstm-controller-mirror``: the same, and every chunk is learned a second time
  mirrored left-right in the pallet's axis (lateral offset, heading, yaw rate and
  steering negated): the truck, the pallet and the camera are symmetric, so the mirrored
  run is as real as the recorded one, and every turn is taught to both sides.
- ``bc``: plain behaviour cloning for datasets without ground truth (imported bags):
  80 × 80 images, a 2-layer LSTM, AdamW with a cosine decay and gradient clipping,
  truncated back-propagation through whole runs in 32-step chunks.
- ``paper``: the paper's section 3.3 — MSE loss, Adagrad at a fixed 0.0005, 300
  epochs, 160 × 160 images, shuffled 16-step windows from a zero LSTM state.

The other designs that were tried are on the CNN-LSTM result page (``docs/results/cnn_lstm.md``).

A recipe names its objective (``OBJECTIVES``) and that objective's options:

- ``cloning``: behaviour cloning of the whole model on the recorded inputs, with the pose
  head's MSE (``pose_weight``) where the model has one, and on ``pose_views`` rendered
  views per batch;
- ``pose-teacher``: a ``pose_bottleneck`` model's two halves apart: the controller on the
  recorded poses (with ``pose_noise``), the estimator on ``pose_frames`` recorded frames
  per batch (and rendered views); needs ``pose_weight > 0``;
- ``estimated-controller``: only the controller of a trained ``pose_bottleneck`` model,
  on its frozen estimator's readings (``mirror``: every chunk also mirrored left-right).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from forkctl.learning.cnn_lstm.config import CNNLSTMConfig
from forkctl.types import IMAGE_RESOLUTION

OBJECTIVES = ("cloning", "pose-teacher", "estimated-controller")
"""The objectives a recipe may name (their losses: ``objectives.py``)."""


@dataclass(frozen=True)
class Recipe:
    """How to train: the objective and its options, optimizer, schedule, sequences, model."""

    name: str
    objective: str = "cloning"  # one of OBJECTIVES
    optimizer: str = "adamw"  # "adagrad" | "adamw"
    lr: float = 1e-3
    weight_decay: float = 0.0
    epochs: int = 30
    schedule: str = "cosine"  # "constant" | "cosine"
    sequence_length: int = 32
    batch_size: int = 16  # sequences (stateful: runs) per batch
    stateful: bool = True  # truncated BPTT through whole runs, else shuffled windows
    grad_clip: float | None = 1.0
    ema: float = 0.0  # per-step decay of the weights' moving average, validated and kept (0: off)
    pose_weight: float = 0.0  # weight of the pose head's MSE beside the commands' MSE
    pose_views: int = 0  # rendered views per batch for the pose head (``PoseViews``)
    view_scale: tuple[float, float, float] = (0.3, 0.5, 10.0)  # PoseViews: m, m, degrees
    pose_noise: float = 0.0  # pose-teacher: the taught poses' noise, pose_target units
    pose_frames: int = 0  # pose-teacher: recorded frames per batch for the pose head
    mirror: bool = False  # estimated-controller: every chunk also learned mirrored
    model: CNNLSTMConfig = field(default_factory=CNNLSTMConfig)

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(
                f"Recipe.objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}"
            )
        if self.pose_weight < 0:
            raise ValueError("Recipe.pose_weight must be ≥ 0")
        if self.pose_weight > 0 and not self.model.pose_head:
            raise ValueError("Recipe.pose_weight needs a model with pose_head=True")
        if self.pose_weight > 0 and not self.stateful:
            raise ValueError("Recipe.pose_weight needs stateful=True (runs cut into chunks)")
        if self.pose_views and not self.pose_weight:
            raise ValueError("Recipe.pose_views needs pose_weight > 0")
        if self.objective == "pose-teacher" and not (
            self.model.pose_bottleneck and self.pose_weight > 0
        ):
            raise ValueError(
                "the pose-teacher objective needs pose_weight > 0 and a pose_bottleneck"
            )
        if not 0.0 <= self.ema < 1.0:
            raise ValueError(f"Recipe.ema must be in [0, 1), got {self.ema}")
        if self.pose_noise < 0 or self.pose_frames < 0:
            raise ValueError("Recipe.pose_noise and pose_frames must be ≥ 0")
        if self.estimated_poses and not (self.model.pose_bottleneck and self.stateful):
            raise ValueError(
                "the estimated-controller objective needs a pose_bottleneck model and "
                "stateful=True (runs cut into chunks)"
            )
        if self.mirror and not self.estimated_poses:
            raise ValueError("Recipe.mirror needs the estimated-controller objective")
        object.__setattr__(self, "view_scale", tuple(float(v) for v in self.view_scale))

    @property
    def estimated_poses(self) -> bool:
        """Whether the controller learns on a frozen estimator's readings (it needs a trained
        estimator to start from)."""
        return self.objective == "estimated-controller"

    @property
    def needs_recorded_poses(self) -> bool:
        """Whether the objective learns from the recorded truck and pallet poses (datasets
        without ground truth, such as imported bags, cannot teach it)."""
        return self.objective != "cloning"

    @property
    def image_size(self) -> int:
        """Side of the images the model takes (the size of the cache to train on)."""
        return self.model.input_side


_BOTTLENECK = Recipe(
    "pose-bottleneck",
    objective="pose-teacher",
    epochs=30,
    pose_weight=1.0,
    pose_views=192,
    view_scale=(0.5, 1.0, 20.0),
    pose_noise=0.0,
    pose_frames=192,
    model=CNNLSTMConfig(
        input_size=IMAGE_RESOLUTION,
        fovea=(96, 48, 64),
        pose_head=True,
        pose_hidden=128,
        pose_extended=True,
        lstm_layers=0,
        head_hidden=256,
        head_layers=3,
        pose_bottleneck=True,
        use_angular=False,
    ),
)

_CONTROLLER = replace(  # the pose-lstm's controller, anew, on its estimates
    _BOTTLENECK,
    name="pose-lstm-controller",
    objective="estimated-controller",
    epochs=20,
    pose_views=0,
    pose_frames=0,
    model=replace(
        _BOTTLENECK.model, lstm_hidden=128, lstm_layers=2, head_hidden=128, head_layers=2
    ),
)

RECIPES = {
    "pose-bottleneck": _BOTTLENECK,
    "pose-lstm": replace(  # the same split, the paper's LSTM as the controller
        _BOTTLENECK,
        name="pose-lstm",
        model=replace(
            _BOTTLENECK.model, lstm_hidden=128, lstm_layers=2, head_hidden=128, head_layers=2
        ),
    ),
    "pose-lstm-controller": _CONTROLLER,
    "pose-lstm-controller-mirror": replace(
        _CONTROLLER, name="pose-lstm-controller-mirror", mirror=True
    ),
    "bc": Recipe("bc"),
    "paper": Recipe(
        "paper",
        optimizer="adagrad",
        lr=5e-4,
        epochs=300,
        schedule="constant",
        sequence_length=16,
        batch_size=32,
        stateful=False,
        grad_clip=None,
        model=CNNLSTMConfig(
            image_size=IMAGE_RESOLUTION,
            conv_channels=(24, 36, 48, 64, 64),
            conv_kernels=(5, 5, 5, 3, 3),
        ),
    ),
}
"""The recipes a user should choose from, by name; the first is ``forkctl train``'s default."""

DEFAULT_RECIPE = next(iter(RECIPES))


def recipe_dict(recipe: Recipe) -> dict:
    return asdict(recipe)


def recipe_from_dict(values: dict) -> Recipe:
    """The recipe ``recipe_dict`` wrote, also in the older form of two mode flags
    (``pose_teacher``, ``controller_poses``) that checkpoints written before carry."""
    values = dict(values)
    values["model"] = CNNLSTMConfig(**values["model"])
    teacher, poses = values.pop("pose_teacher", False), values.pop("controller_poses", None)
    if "objective" not in values:
        values["objective"] = (
            "estimated-controller"
            if poses == "estimated"
            else "pose-teacher"
            if teacher
            else "cloning"
        )
    return Recipe(**values)
