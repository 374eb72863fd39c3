"""ONNX export of the CNN-LSTM policy and a runtime that needs only onnxruntime and numpy.

onnxruntime is stateless, so the exported graph is one control step with the LSTM
state as explicit inputs and outputs::

    image   uint8   (1, 3, S, S)   the top view, resized to the model's input size S
    twist   float32 (1, 2)         linear m/s, angular rad/s
    h, c    float32 (layers, 1, hidden)
    → command float32 (1, 2) in [−1, 1], h_next, c_next

``OnnxPolicy`` carries the state between steps and resets it per episode; it is a
``Policy``, so it drives any ``Vehicle`` (ours or the user's simulator) from the ONNX file
alone — torch is not imported.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from forkctl.imaging import resize_area
from forkctl.types import CheckpointError, Command, Observation

MIRROR = np.array([1.0, -1.0], np.float32)
"""Signs that mirror a twist ``(linear, angular)`` or a command ``(speed, steer)``
left-right."""


def export_onnx(checkpoint: str | Path, out: str | Path, opset: int = 17) -> Path:
    """Write one step of the checkpoint's policy as an ONNX graph to ``out``."""
    import torch

    from forkctl.learning.cnn_lstm.model import StepModule, load_checkpoint

    model, payload = load_checkpoint(checkpoint, "cpu")
    config = model.config
    size = config.input_side
    inputs = (
        torch.zeros(1, 3, size, size, dtype=torch.uint8),
        torch.zeros(1, 2),
        *model.initial_state(1, "cpu"),
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # The graph is traced for batch 1 and the model's image size, with the LSTM state
        # as inputs: the tracer's warnings about shape checks and LSTM batch sizes apply
        # to other uses.
        warnings.simplefilter("ignore")
        torch.onnx.export(
            StepModule(model).eval(),
            inputs,
            str(out),
            input_names=["image", "twist", "h", "c"],
            output_names=["command", "h_next", "c_next"],
            opset_version=opset,
            dynamo=False,  # the TorchScript exporter: no onnxscript needed, a static graph
        )
    import onnx

    graph = onnx.load(str(out))
    meta = graph.metadata_props.add()
    meta.key, meta.value = (
        "forkctl",
        json.dumps(
            {
                "image_size": size,
                "lstm_layers": config.lstm_layers,
                "lstm_hidden": config.lstm_hidden,
                "state_shape": list(model.initial_state(1, "cpu")[0].shape),
                "recipe": payload.get("recipe", {}).get("name"),
            }
        ),
    )
    onnx.save(graph, str(out))
    return out


class OnnxPolicy:
    """The exported CNN-LSTM as a ``Policy`` on onnxruntime (one thread by default).

    ``mirror_average`` drives the graph a second time on the mirrored view, as
    ``CNNLSTMPolicy``'s does, and averages the two commands.
    """

    uses_privileged = False

    def __init__(self, path: str | Path, threads: int = 1, mirror_average: bool = False) -> None:
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        if not Path(path).is_file():
            raise FileNotFoundError(2, "no such ONNX file", str(path))
        try:
            self.session = onnxruntime.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
            meta = json.loads(self.session.get_modelmeta().custom_metadata_map["forkctl"])
        except Exception as error:  # onnxruntime's errors have no common base class
            raise CheckpointError(
                f"{path}: not a forkctl ONNX export ({type(error).__name__}); "
                "write one with forkctl export-onnx"
            ) from None
        self.image_size = meta["image_size"]
        self.state_shape = tuple(
            meta.get("state_shape", (meta["lstm_layers"], 1, meta["lstm_hidden"]))
        )
        self.mirror_average = mirror_average
        self.reset()

    def reset(self) -> None:
        # One (h, c) per stream: the direct one and, with mirror_average, the mirrored one.
        self.states = [
            (np.zeros(self.state_shape, np.float32), np.zeros(self.state_shape, np.float32))
            for _ in range(2 if self.mirror_average else 1)
        ]

    def step(self, image: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """One step on raw arrays: ``image (H, W, 3) uint8``, ``twist (2,)`` → ``(2,)``."""
        if image.shape[:2] != (self.image_size, self.image_size):
            image = resize_area(image[None], (self.image_size, self.image_size))[0]
        twist = np.asarray(twist, np.float32).reshape(2)
        command = self._run(0, image, twist)
        if not self.mirror_average:
            return command
        mirrored = self._run(1, image[:, ::-1], twist * MIRROR)
        return (command + mirrored * MIRROR) / 2

    def _run(self, stream: int, image: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """One step of the graph on ``stream``'s state (the graph is traced for batch 1)."""
        command, h, c = self.session.run(
            None,
            {
                "image": np.ascontiguousarray(image.transpose(2, 0, 1)[None]),
                "twist": twist.reshape(1, 2),
                "h": self.states[stream][0],
                "c": self.states[stream][1],
            },
        )
        self.states[stream] = (h, c)
        return command[0]

    def act(self, observation: Observation) -> Command:
        twist = (observation.twist.linear, observation.twist.angular)
        speed, steer = self.step(observation.image, np.array(twist)).tolist()
        return Command(speed, steer)


def onnx_policy(checkpoint: str | None = None, mirror_average: bool = True) -> OnnxPolicy:
    """The ``onnx`` policy (``forkctl eval --policy onnx --checkpoint FILE.onnx``),
    mirror-averaged as the ``cnn-lstm`` policy is."""
    if checkpoint is None:
        raise ValueError("the onnx policy needs --checkpoint FILE.onnx (forkctl export-onnx)")
    return OnnxPolicy(checkpoint, mirror_average=mirror_average)
