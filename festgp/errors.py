"""Exception types, one per failure family, each naming the file, field and value at fault."""

from __future__ import annotations

from pathlib import Path


class FestgpError(Exception):
    """Base class of every error festgp raises on bad input."""


class InputFileError(FestgpError, ValueError):
    """A file a user gave is unreadable or malformed.

    The message always names the file and, where one is to blame, the field.
    """

    def __init__(self, path: str | Path | None, message: str, field: str | None = None):
        self.path = None if path is None else Path(path)
        self.field = field
        where = str(self.path) if self.path is not None else "<input>"
        if field is not None:
            where += f": field '{field}'"
        super().__init__(f"{where}: {message}")


class ParameterFileError(InputFileError):
    """A vehicle parameter YAML file is missing a key, has a bad value or an unknown key."""


class TirFileError(InputFileError):
    """A Pacejka `.tir` tyre property file is missing a key or has a malformed value."""


class RigDataError(InputFileError):
    """Tyre test rig data (TTC layout, CSV or MATLAB) is missing a channel or is malformed."""


class TrackFileError(InputFileError):
    """A track file or cone/centre-line input is malformed (missing field, too few cones, crossing).

    ``reason`` keeps the bare message so that a caller can re-raise it naming its own file.
    """

    def __init__(self, path: str | Path | None, message: str, field: str | None = None):
        self.reason = message
        super().__init__(path, message, field)


class LogFileError(InputFileError):
    """A run log (rosbag2 folder) is missing, unreadable or corrupt, lacks a topic or enough rows.

    ``field`` names the topic at fault where there is one.
    """


class LogMapError(LogFileError):
    """A log map (which topic, field and unit holds each channel) is malformed, or names a topic,
    field or message type the log lacks. ``field`` names the map entry at fault."""
