"""Recording runs as ROS 2 bags, reading them back, the parse-once cache, imports.

The torch datasets live in ``forkctl.data.datasets`` (needs torch) and teleoperation in
``forkctl.data.teleop`` (needs pygame)."""

from forkctl.lazy import lazy_exports

_EXPORTS = {
    "BagError": "forkctl.data.reader",
    "BagMapping": "forkctl.data.importer",
    "Cache": "forkctl.data.cache",
    "CachedRun": "forkctl.data.cache",
    "DatasetRecorder": "forkctl.data.recorder",
    "ImportReport": "forkctl.data.importer",
    "MissingTopicError": "forkctl.data.reader",
    "Preprocess": "forkctl.data.cache",
    "RunData": "forkctl.data.reader",
    "RunRecorder": "forkctl.data.recorder",
    "Topics": "forkctl.data.recorder",
    "decode_image": "forkctl.data.reader",
    "import_bag": "forkctl.data.importer",
    "open_cache": "forkctl.data.cache",
    "read_run": "forkctl.data.reader",
    "record_demonstrations": "forkctl.data.demos",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
