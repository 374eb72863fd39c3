"""Import a ROS 2 bag recorded on a real system and look at what the loader made of it.

    python examples/import_real_bag.py [BAG]

Defaults to the Autoware INS recording shipped as test data,
``tests/data/realbags/autoware-ins-odometry``
(sqlite3, ``nav_msgs/Odometry`` at 32 Hz, no camera). The odometry gives twist and pose;
without a command topic the command is derived from the measured twist through the
truck's inverse kinematics. Everything is resampled to the 10 Hz command rate and every
message left out is counted.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from forkctl.data import DatasetRecorder
from forkctl.data.cache import open_cache
from forkctl.data.importer import BagMapping, import_bag

DEFAULT = Path(__file__).resolve().parents[1] / "tests/data/realbags/autoware-ins-odometry"


def main(bag: Path) -> None:
    dataset = DatasetRecorder(root=Path(tempfile.mkdtemp(prefix="forkctl-import-")) / "ds")
    mapping = BagMapping(odometry="/ins/odometry", command_from_twist=True)
    print(import_bag(bag, dataset, mapping).summary())
    cache = open_cache(dataset.root, progress=False)
    print(cache.describe())
    print("first twists (m/s, rad/s):", cache.twists[:3].tolist())
    print("derived commands (speed, steer):", cache.commands[:3].tolist())


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT)
