"""The CNN-LSTM policy of the paper (section 3.3, figure 2), in PyTorch.

The top-view image is normalized and passed through a custom CNN (not a pretrained
ResNet); the truck's linear and angular velocity are normalized and passed through an
MLP; both feature vectors are concatenated into a two-layer LSTM, whose output an MLP
head projects onto the two normalized commands, speed and steer, bounded to [−1, 1] by
``tanh``.

The paper gives no layer sizes; ours (``CNNLSTMConfig``) are documented defaults, all
configurable. The CNN is a stack of stride-2 convolutions with ReLU (a PilotNet-like
design), flattened, not pooled, so that where the pallet lies in the image reaches the
LSTM. Or, ``readout="spatial-softmax"``, the last feature maps are read out as keypoints:
the expected image coordinates of each map's spatial softmax (Levine, Finn, Darrell &
Abbeel 2016, "End-to-end training of deep visuomotor policies"; robomimic's default),
which turns *where* the pallet's corners and pockets lie into numbers with sub-pixel
precision that vary smoothly with the truck's pose. Normalization statistics
(per-channel image mean and std, twist mean and std) are buffers of the module and
travel with its checkpoint.

``CNNLSTMPolicy`` implements ``Policy``: it uses only the image and the twist (never the
privileged ground truth), carries the LSTM state from step to step and resets it per
episode. The model runs on CPU and on CUDA when present.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from forkctl.data.cache import resize_area
from forkctl.types import Command, Observation

State = tuple[torch.Tensor, torch.Tensor]


@dataclass(frozen=True)
class CNNLSTMConfig:
    """Layer sizes of the CNN-LSTM.

    Attributes:
        image_size: side of the square input image, pixels.
        conv_channels, conv_kernels, conv_strides: one convolution each (stride 2 unless
            given; padding ``(k − s + 1) // 2``).
        image_features: width of the linear layer after the flattened CNN output.
        velocity_hidden: widths of the velocity MLP's layers.
        lstm_hidden, lstm_layers: the LSTM (two layers in the paper).
        head_hidden: width of the head MLP's hidden layer.
        dropout: between the LSTM layers and before the head (training only).
        readout: ``"flatten"`` (the paper's kind of CNN: the last feature maps flattened)
            or ``"spatial-softmax"`` (a 1 × 1 convolution to ``keypoints`` maps, each read
            out as the expected ``(x, y)`` of its spatial softmax, in [−1, 1]).
        keypoints: number of keypoint maps of the spatial-softmax readout.
        use_twist: feed the twist through the velocity MLP (the paper's design); off, the
            policy sees only images (an ablation against copying the current velocity).
        use_angular: with the twist, feed its angular rate too. The angular rate is the
            truck's swivel angle in disguise (ω = v·sin δ / wheelbase), and the swivel
            follows the steer command with a lag, so a model fed it can predict the
            expert's steer from it alone and ignore the image: the "copycat" shortcut of
            behaviour cloning with observation histories (Wen et al. 2020), which can
            fit the demonstrations and fail in closed loop (the ``keypoints`` recipe
            does). Off, the velocity MLP sees the forward speed only (the angular input
            is zeroed).
    """

    image_size: int = 80
    conv_channels: tuple[int, ...] = (16, 32, 48, 64)
    conv_kernels: tuple[int, ...] = (5, 3, 3, 3)
    conv_strides: tuple[int, ...] | None = None
    image_features: int = 128
    velocity_hidden: tuple[int, ...] = (32, 32)
    lstm_hidden: int = 128
    lstm_layers: int = 2
    head_hidden: int = 64
    dropout: float = 0.0
    readout: str = "flatten"
    keypoints: int = 32
    use_twist: bool = True
    use_angular: bool = True

    def __post_init__(self) -> None:
        if len(self.conv_channels) != len(self.conv_kernels):
            raise ValueError("CNNLSTMConfig: one kernel size per convolution")
        strides = self.conv_strides or (2,) * len(self.conv_kernels)
        if len(strides) != len(self.conv_kernels):
            raise ValueError("CNNLSTMConfig: one stride per convolution")
        if self.readout not in ("flatten", "spatial-softmax"):
            raise ValueError(
                "CNNLSTMConfig.readout must be 'flatten' or 'spatial-softmax', "
                f"got {self.readout!r}"
            )
        object.__setattr__(self, "conv_strides", tuple(strides))
        object.__setattr__(self, "conv_channels", tuple(self.conv_channels))
        object.__setattr__(self, "conv_kernels", tuple(self.conv_kernels))
        object.__setattr__(self, "velocity_hidden", tuple(self.velocity_hidden))

    @property
    def feature_map_size(self) -> int:
        size = self.image_size
        for kernel, stride in zip(self.conv_kernels, self.conv_strides):
            size = (size + 2 * ((kernel - stride + 1) // 2) - kernel) // stride + 1
        return size


@dataclass
class Normalization:
    """Input statistics, computed from the training frames."""

    image_mean: list[float] = field(default_factory=lambda: [0.5, 0.5, 0.5])
    image_std: list[float] = field(default_factory=lambda: [0.25, 0.25, 0.25])
    twist_mean: list[float] = field(default_factory=lambda: [0.0, 0.0])
    twist_std: list[float] = field(default_factory=lambda: [1.0, 1.0])

    @classmethod
    def from_arrays(
        cls, images: np.ndarray, twists: np.ndarray, samples: int = 2000, seed: int = 0
    ):
        """Statistics of ``(N, H, W, 3) uint8`` images (a random sample) and ``(N, 2)`` twists."""
        rng = np.random.default_rng(seed)
        rows = np.sort(rng.choice(len(images), size=min(samples, len(images)), replace=False))
        pixels = np.asarray(images[rows], dtype=np.float64).reshape(-1, 3) / 255.0
        return cls(
            pixels.mean(axis=0).tolist(),
            np.maximum(pixels.std(axis=0), 1e-3).tolist(),
            np.asarray(twists).mean(axis=0).tolist(),
            np.maximum(np.asarray(twists).std(axis=0), 1e-3).tolist(),
        )


class SpatialSoftmax(nn.Module):
    """Feature maps ``(N, C, H, W)`` → keypoints ``(N, 2C)``: per map the expected ``x`` and
    ``y`` (each in [−1, 1], pixel centres) of its softmax over the image, with a learned
    temperature (Levine et al. 2016)."""

    def __init__(self, size: int) -> None:
        super().__init__()
        centres = (torch.arange(size, dtype=torch.float32) + 0.5) / size * 2.0 - 1.0
        self.register_buffer("centres", centres)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        n, c, h, w = maps.shape
        weights = torch.softmax(maps.reshape(n, c, h * w) / self.log_temperature.exp(), dim=-1)
        weights = weights.reshape(n, c, h, w)
        x = (weights.sum(dim=2) * self.centres).sum(dim=-1)
        y = (weights.sum(dim=3) * self.centres).sum(dim=-1)
        return torch.cat([x, y], dim=-1)


class CNNLSTM(nn.Module):
    """Image + twist sequence → command sequence.

    ``forward(images, twists, state)`` takes ``images (B, T, 3, H, W)`` (uint8 or float in
    [0, 1]) and ``twists (B, T, 2)`` and returns ``commands (B, T, 2)`` in [−1, 1] and the
    LSTM state ``(h, c)``, each ``(layers, B, hidden)``.
    """

    def __init__(
        self, config: CNNLSTMConfig = CNNLSTMConfig(), normalization: Normalization | None = None
    ) -> None:
        super().__init__()
        self.config = config
        normalization = normalization or Normalization()
        self.register_buffer("image_mean", torch.tensor(normalization.image_mean).view(3, 1, 1))
        self.register_buffer("image_std", torch.tensor(normalization.image_std).view(3, 1, 1))
        self.register_buffer("twist_mean", torch.tensor(normalization.twist_mean))
        self.register_buffer("twist_std", torch.tensor(normalization.twist_std))
        self.register_buffer("twist_mask", torch.tensor([1.0, 0.0]), persistent=False)
        layers: list[nn.Module] = []
        channels = 3
        for out, kernel, stride in zip(
            config.conv_channels, config.conv_kernels, config.conv_strides
        ):
            padding = (kernel - stride + 1) // 2
            layers += [nn.Conv2d(channels, out, kernel, stride=stride, padding=padding), nn.ReLU()]
            channels = out
        if config.readout == "spatial-softmax":
            layers += [
                nn.Conv2d(channels, config.keypoints, 1),
                SpatialSoftmax(config.feature_map_size),
            ]
            flat = 2 * config.keypoints
        else:
            layers.append(nn.Flatten())
            flat = channels * config.feature_map_size**2
        self.cnn = nn.Sequential(*layers)
        self.image_head = nn.Sequential(nn.Linear(flat, config.image_features), nn.ReLU())
        velocity: list[nn.Module] = []
        width = 2
        for hidden in config.velocity_hidden:
            velocity += [nn.Linear(width, hidden), nn.ReLU()]
            width = hidden
        self.velocity = nn.Sequential(*velocity)
        self.lstm = nn.LSTM(
            config.image_features + (width if config.use_twist else 0),
            config.lstm_hidden,
            num_layers=config.lstm_layers,
            batch_first=True,
            dropout=config.dropout if config.lstm_layers > 1 else 0.0,
        )
        self.head = nn.Sequential(
            nn.Dropout(config.dropout),
            nn.Linear(config.lstm_hidden, config.head_hidden),
            nn.ReLU(),
            nn.Linear(config.head_hidden, 2),
        )

    def normalization(self) -> Normalization:
        return Normalization(
            self.image_mean.flatten().tolist(),
            self.image_std.flatten().tolist(),
            self.twist_mean.tolist(),
            self.twist_std.tolist(),
        )

    def initial_state(self, batch: int = 1, device: torch.device | str | None = None) -> State:
        shape = (self.config.lstm_layers, batch, self.config.lstm_hidden)
        device = device or self.image_mean.device
        return torch.zeros(shape, device=device), torch.zeros(shape, device=device)

    def encode(self, images: torch.Tensor, twists: torch.Tensor) -> torch.Tensor:
        """Per-frame features of images ``(..., 3, H, W)`` and twists ``(..., 2)``."""
        lead = images.shape[:-3]
        x = images.reshape(-1, *images.shape[-3:])
        if x.dtype == torch.uint8:
            x = x.float() / 255.0
        x = (x - self.image_mean) / self.image_std
        if x.shape[-1] != self.config.image_size or x.shape[-2] != self.config.image_size:
            x = F.interpolate(x, size=(self.config.image_size,) * 2, mode="area")
        features = self.image_head(self.cnn(x))
        if self.config.use_twist:
            v = (twists.reshape(-1, 2).float() - self.twist_mean) / self.twist_std
            if not self.config.use_angular:
                v = v * self.twist_mask
            features = torch.cat([features, self.velocity(v)], dim=-1)
        return features.reshape(*lead, -1)

    def forward(
        self, images: torch.Tensor, twists: torch.Tensor, state: State | None = None
    ) -> tuple[torch.Tensor, State]:
        features = self.encode(images, twists)
        output, state = self.lstm(features, state)
        return torch.tanh(self.head(output)), state

    def step(
        self, image: torch.Tensor, twist: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One control step with explicit state (the ONNX graph): ``image (B, 3, H, W)``,
        ``twist (B, 2)``, ``h, c (layers, B, hidden)`` → ``command (B, 2), h, c``."""
        commands, (h, c) = self.forward(image[:, None], twist[:, None], (h, c))
        return commands[:, 0], h, c


class StepModule(nn.Module):
    """``CNNLSTM.step`` as a module's ``forward`` (for tracing and ONNX export)."""

    def __init__(self, model: CNNLSTM) -> None:
        super().__init__()
        self.model = model

    def forward(self, image, twist, h, c):
        return self.model.step(image, twist, h, c)


def save_checkpoint(path: str | Path, model: CNNLSTM, **extra) -> None:
    """Model weights, its config and normalization, and anything else (recipe, optimizer…)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": "forkctl-cnn-lstm-1",
        "config": asdict(model.config),
        "normalization": asdict(model.normalization()),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **extra,
    }
    partial = path.with_suffix(path.suffix + ".partial")
    torch.save(payload, partial)
    partial.replace(path)


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[CNNLSTM, dict]:
    """The model of a checkpoint (in eval mode, on ``device``) and the whole payload."""
    payload = torch.load(Path(path), map_location="cpu", weights_only=False)
    if payload.get("format") != "forkctl-cnn-lstm-1":
        raise ValueError(f"{path}: not a forkctl CNN-LSTM checkpoint")
    model = CNNLSTM(CNNLSTMConfig(**payload["config"]), Normalization(**payload["normalization"]))
    model.load_state_dict(payload["state_dict"])
    return model.to(device).eval(), payload


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class CNNLSTMPolicy:
    """The CNN-LSTM as a ``Policy``: image + twist in, command out, LSTM state carried.

    Args:
        checkpoint: a file written by ``forkctl train`` (or ``save_checkpoint``).
        model: an in-memory model instead of a checkpoint.
        device: default CUDA when present, else CPU.
        threads: torch intra-op threads for inference (1: one core, as benchmarked).
    """

    uses_privileged = False

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        model: CNNLSTM | None = None,
        device: str | torch.device | None = None,
        threads: int | None = 1,
    ) -> None:
        if (checkpoint is None) == (model is None):
            raise ValueError("CNNLSTMPolicy: give a checkpoint or a model")
        if threads is not None:
            torch.set_num_threads(threads)
        self.device = torch.device(device) if device is not None else default_device()
        if checkpoint is not None:
            model, _ = load_checkpoint(checkpoint, self.device)
        self.model = model.to(self.device).eval()
        self.reset()

    def reset(self) -> None:
        self.state = self.model.initial_state(1, self.device)

    @torch.inference_mode()
    def act(self, observation: Observation) -> Command:
        image = observation.image
        size = self.model.config.image_size
        if image.shape[:2] != (size, size):  # the cache's area filter, to the same uint8
            image = resize_area(image[None], (size, size))[0]
        image = torch.from_numpy(np.ascontiguousarray(image)).to(self.device)
        twist = torch.tensor(
            [[observation.twist.linear, observation.twist.angular]], device=self.device
        )
        command, h, c = self.model.step(image.permute(2, 0, 1)[None], twist, *self.state)
        self.state = (h, c)
        speed, steer = command[0].tolist()
        return Command(speed, steer)


def cnn_lstm_policy(checkpoint: str | None = None, device: str | None = None) -> CNNLSTMPolicy:
    """The ``cnn-lstm`` policy (``forkctl eval --policy cnn-lstm --checkpoint FILE``)."""
    if checkpoint is None:
        raise ValueError("the cnn-lstm policy needs --checkpoint FILE (written by forkctl train)")
    return CNNLSTMPolicy(checkpoint, device=device or "cpu")
