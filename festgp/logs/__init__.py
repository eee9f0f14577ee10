"""Run logs: record a run as a ROS 2 bag (rosbag2, mcap) and read it back as numpy arrays.

* :mod:`festgp.logs.topics`: the topic table (names, standard message types, rates, frames, units).
* :mod:`festgp.logs.bag`: :class:`BagRecorder` (write) and :func:`read_messages` (read back).
* :mod:`festgp.logs.dataset`: :func:`load_dataset`, a bag as a time-aligned :class:`LogDataset`.
* :mod:`festgp.logs.arrays`: :func:`from_dataset` / :func:`read_logs`, a log as the
  :class:`LogArrays` models are compared with (velocity :data:`Reference`, steering, laps).
* :mod:`festgp.logs.logmap`: :class:`LogMap`, where each channel is in a log festgp did not write
  (topic, field, unit, frame); :func:`default_map` is festgp's own layout.
* :mod:`festgp.logs.readers`: ROS 2 (mcap, sqlite3) and ROS 1 bags with custom message types,
  CSV and Parquet logs, read through a map. :mod:`festgp.logs.inspect`: what a log holds
  (``festgp logs inspect``) and what festgp can learn from it (``festgp logs check``).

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
from festgp.logs.logmap import LogMap, default_map, load_logmap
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
    "LogMap",
    "Reference",
    "TopicSpec",
    "bag_topics",
    "default_map",
    "from_dataset",
    "load_dataset",
    "load_logmap",
    "read_logs",
    "read_messages",
    "read_run_metadata",
    "verify_bag",
]
