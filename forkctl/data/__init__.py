"""Recording runs as ROS 2 bags, reading them back, the parse-once cache, imports.

The torch datasets live in ``forkctl.data.datasets`` (needs torch) and teleoperation in
``forkctl.data.teleop`` (needs pygame).
"""

from forkctl.data.cache import Cache, CachedRun, Preprocess, open_cache
from forkctl.data.demos import record_demonstrations
from forkctl.data.importer import BagMapping, ImportReport, import_bag
from forkctl.data.reader import BagError, MissingTopicError, RunData, decode_image, read_run
from forkctl.data.recorder import DatasetRecorder, RunRecorder, Topics

__all__ = [
    "BagError",
    "BagMapping",
    "Cache",
    "CachedRun",
    "DatasetRecorder",
    "ImportReport",
    "MissingTopicError",
    "Preprocess",
    "RunData",
    "RunRecorder",
    "Topics",
    "decode_image",
    "import_bag",
    "open_cache",
    "read_run",
    "record_demonstrations",
]
