"""CAN link to the car, free of ROS: DBC codec, command output with watchdog, feedback reader.

The frame layout lives in ``data/can/fest18.dbc`` (festgp's proposal; see ``data/can/README.md``).
Needs the ``can`` extra (python-can, cantools).
"""

from festgp.can.bus import CanConfig, ManagedBus, open_python_can
from festgp.can.checksum import CounterMonitor, CounterStatus, crc8_sae_j1850, frame_checksum
from festgp.can.codec import (
    COMMAND_MESSAGE,
    DEFAULT_DBC_FILE,
    FEEDBACK_MESSAGE,
    STATUS_MESSAGE,
    CanFrameError,
    CarCommand,
    ChecksumError,
    ControllerStatus,
    DbcError,
    Decoded,
    Encoded,
    FaultCode,
    FeedbackFrame,
    Mode,
    NonFiniteValueError,
    decode,
    encode_command,
    encode_feedback,
    encode_status,
    load_dbc,
)
from festgp.can.feedback import Feedback, FeedbackReader
from festgp.can.output import CommandSender, DriveCommand
from festgp.can.rack import RackMap

__all__ = [
    "COMMAND_MESSAGE",
    "DEFAULT_DBC_FILE",
    "FEEDBACK_MESSAGE",
    "STATUS_MESSAGE",
    "CanConfig",
    "CanFrameError",
    "CarCommand",
    "ChecksumError",
    "CommandSender",
    "ControllerStatus",
    "CounterMonitor",
    "CounterStatus",
    "DbcError",
    "Decoded",
    "DriveCommand",
    "Encoded",
    "FaultCode",
    "Feedback",
    "FeedbackFrame",
    "FeedbackReader",
    "ManagedBus",
    "Mode",
    "NonFiniteValueError",
    "RackMap",
    "crc8_sae_j1850",
    "decode",
    "encode_command",
    "encode_feedback",
    "encode_status",
    "frame_checksum",
    "load_dbc",
    "open_python_can",
]
