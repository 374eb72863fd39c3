"""The CNN-LSTM's configuration and input statistics: plain data, no torch (the CLI and the
recipes read them without importing torch)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CNNLSTMConfig:
    """Layer sizes of the CNN-LSTM.

    Attributes:
        image_size: side of the square input image, pixels.
        conv_channels, conv_kernels, conv_strides: one convolution each (stride 2 unless
            given; padding ``(k − s + 1) // 2``).
        image_features: width of the linear layer after the flattened CNN output.
        velocity_hidden: widths of the velocity MLP's layers.
        lstm_hidden, lstm_layers: the LSTM (two layers in the paper). ``lstm_layers=0``:
            no LSTM, the head reads each frame's inputs alone (a memoryless policy; its
            state is a ``(1, B, 1)`` placeholder, so that policies, training and ONNX
            treat every model alike).
        head_hidden, head_layers: width and number of the head MLP's hidden layers.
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
            fit the demonstrations and fail in closed loop (the retired ``keypoints``
            recipe did). Off, the velocity MLP sees the forward speed only (the angular input
            is zeroed).
        input_size: side of the images the model takes (0: ``image_size``). Larger than
            ``image_size``, the image is area-averaged to ``image_size`` for the main CNN
            and the fovea is cut from it at full resolution.
        fovea: ``(top, left, side)`` in input pixels: a square of the full-resolution
            image, seen by a second CNN of the same layer sizes. The ``pose-bottleneck``
            recipe puts it in front of the forks (the last 5 m of the approach), where
            the tines need the pallet's pose to a few centimetres and the downsampled
            view has 16 cm pixels.
        pose_head: predict the truck's pose in the pallet's frame (``pose_target``)
            from the image features, as an auxiliary training target, and feed the
            prediction to the LSTM beside the features.
        pose_hidden: width of a hidden ReLU layer of the pose head (0: a linear head).
        pose_extended: the pose head predicts ``pose_target(..., extended=True)``, 6
            outputs: the lateral offset and heading also on linear scales (the asinh
            warp makes the far field cheap, where metres of lateral error cost little
            loss) and the distance to full insertion, warped at 5 cm (the stop).
        pose_bottleneck: the LSTM reads the pose (and the twist) only, not the image
            features: the CNN is a pose estimator and the LSTM a controller on its
            estimate. Trained with the ``pose-bottleneck`` recipe, the controller learns
            from the recorded poses and the estimator from recorded and rendered views.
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
    head_layers: int = 1
    dropout: float = 0.0
    readout: str = "flatten"
    keypoints: int = 32
    use_twist: bool = True
    use_angular: bool = True
    input_size: int = 0
    fovea: tuple[int, int, int] | None = None
    pose_head: bool = False
    pose_hidden: int = 0
    pose_extended: bool = False
    pose_bottleneck: bool = False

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
        if self.input_size and self.input_size < self.image_size:
            raise ValueError("CNNLSTMConfig.input_size must be at least image_size")
        if self.fovea is not None:
            top, left, side = (int(v) for v in self.fovea)
            if min(top, left) < 0 or side < 1 or max(top, left) + side > self.input_side:
                raise ValueError(
                    f"CNNLSTMConfig.fovea {self.fovea} must lie inside the {self.input_side}² input"
                )
            object.__setattr__(self, "fovea", (top, left, side))
        if (self.pose_hidden or self.pose_extended or self.pose_bottleneck) and not self.pose_head:
            raise ValueError(
                "CNNLSTMConfig: pose_hidden, pose_extended and pose_bottleneck need pose_head=True"
            )
        if self.lstm_layers < 0 or self.head_layers < 1:
            raise ValueError("CNNLSTMConfig: lstm_layers must be ≥ 0 and head_layers ≥ 1")

    @property
    def pose_width(self) -> int:
        """Outputs of the pose head (0 without one)."""
        return (6 if self.pose_extended else 3) if self.pose_head else 0

    @property
    def input_side(self) -> int:
        """Side of the images the model takes (and the cache must hold)."""
        return self.input_size or self.image_size

    @property
    def feature_map_size(self) -> int:
        return self.map_size(self.image_size)

    def map_size(self, size: int) -> int:
        """Side of the last feature maps of a ``size``² input."""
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
