"""The paper's CNN-LSTM (section 3.3, figure 2), in PyTorch: one folder for the method.

``config`` (``CNNLSTMConfig``, ``Normalization``; no torch), ``model`` (``CNNLSTM``,
checkpoints), ``policy`` (``CNNLSTMPolicy``), ``recipes`` (``RECIPES``; no torch),
``objectives`` (what a batch teaches), ``train`` (the generic trainer), ``views``
(rendered pose views), ``batches``, ``diagnostics`` and ``onnx`` (export and
``OnnxPolicy``). Importing this package imports torch.
"""

from forkctl.learning.cnn_lstm.config import CNNLSTMConfig, Normalization
from forkctl.learning.cnn_lstm.model import (
    CNNLSTM,
    POSE_EXTENDED_SCALES,
    SpatialSoftmax,
    StepModule,
    default_device,
    load_checkpoint,
    pose_from_target,
    pose_target,
    save_checkpoint,
)
from forkctl.learning.cnn_lstm.policy import CNNLSTMPolicy, cnn_lstm_policy
from forkctl.learning.cnn_lstm.recipes import DEFAULT_RECIPE, RECIPES, Recipe, recipe_from_dict

__all__ = [
    "CNNLSTM",
    "POSE_EXTENDED_SCALES",
    "DEFAULT_RECIPE",
    "RECIPES",
    "CNNLSTMConfig",
    "CNNLSTMPolicy",
    "Normalization",
    "Recipe",
    "SpatialSoftmax",
    "StepModule",
    "cnn_lstm_policy",
    "default_device",
    "load_checkpoint",
    "pose_from_target",
    "pose_target",
    "recipe_from_dict",
    "save_checkpoint",
]
