"""Run logs: record a run as a ROS 2 bag (rosbag2, mcap) and read it back as numpy arrays.

* :mod:`festgp.logs.topics`: the topic table (names, standard message types, rates, frames, units).
* :mod:`festgp.logs.bag`: :class:`BagRecorder` (write) and :func:`read_messages` (read back).
* :mod:`festgp.logs.dataset`: :func:`load_dataset`, a bag as a time-aligned :class:`LogDataset`.
* :mod:`festgp.logs.arrays`: :func:`from_dataset` / :func:`read_logs`, a log as the
  :class:`LogArrays` models are compared with (velocity :data:`Reference`, steering, laps).

Pure Python on the ``rosbags`` library (the ``logs`` extra); nothing here imports ROS (``rclpy``).
See ``docs/logs.md``.
"""

from festgp.errors import LogFileError
from festgp.logs.arrays import REFERENCES, LogArrays, Reference, from_dataset, read_logs
from festgp.logs.bag import (
    RUN_JSON,
    BagRecorder,
    BagTopic,
    bag_topics,
    read_messages,
    read_run_metadata,
    verify_bag,
)
from festgp.logs.dataset import DATASET_TOPICS, OPTIONAL_TOPICS, LogDataset, load_dataset
from festgp.logs.topics import TOPICS, TopicSpec

__all__ = [
    "DATASET_TOPICS",
    "OPTIONAL_TOPICS",
    "REFERENCES",
    "RUN_JSON",
    "TOPICS",
    "BagRecorder",
    "BagTopic",
    "LogArrays",
    "LogDataset",
    "LogFileError",
    "Reference",
    "TopicSpec",
    "bag_topics",
    "from_dataset",
    "load_dataset",
    "read_logs",
    "read_messages",
    "read_run_metadata",
    "verify_bag",
]
