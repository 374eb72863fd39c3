"""Recording runs as ROS 2 bags and reading them back."""

from forkctl.data.demos import record_demonstrations
from forkctl.data.reader import BagError, MissingTopicError, RunData, read_run
from forkctl.data.recorder import DatasetRecorder, RunRecorder, Topics

__all__ = [
    "BagError",
    "DatasetRecorder",
    "MissingTopicError",
    "RunData",
    "RunRecorder",
    "Topics",
    "read_run",
    "record_demonstrations",
]
