"""``python -m forkctl``: the ``forkctl`` command (``torchrun -m forkctl train …``)."""

import sys

from forkctl.cli import main

sys.exit(main())
