"""Learned controllers, one package per method, and DAgger beside them.

- ``forkctl.learning.cnn_lstm``: the paper's CNN-LSTM (config, model, policy, recipes,
  objectives, trainer, ONNX export); needs the ``learning`` extra (torch).
- ``forkctl.learning.hebbian``: qHebb / SOLAR channel-representation learners (numpy).
- ``forkctl.learning.dagger``: DAgger with any expert ``Policy``.

``learning`` never imports ``planning``: a teacher (the MPC expert) is handed in as a
``Policy``. The Hebbian learners are re-exported here (they need no torch).
"""

from forkctl.learning.hebbian import *  # noqa: F403
from forkctl.learning.hebbian import __all__  # noqa: F401
