"""``python -m forkctl.cli``: the ``forkctl`` command."""

import sys

from forkctl.cli import main

sys.exit(main())
