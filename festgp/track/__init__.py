"""Track geometry, track-file importers, built-in layouts and a quasi-steady-state lap reference.

Pure numpy/scipy; SI units and radians; lateral quantities positive to the left of the driving
direction.
"""

from festgp.track.builtin import (
    BUILTIN_TRACKS,
    acceleration,
    builtin_track,
    festgp_trackdrive,
    random_trackdrive,
    skidpad,
    straight_runs,
)
from festgp.track.geometry import LocalPath, Track, TrackSample, wrap_angle
from festgp.track.importers import detect_format, load_track
from festgp.track.polyline import find_crossings
from festgp.track.qss import QSSCar, cornering_speed_limit, lap_time, speed_profile

__all__ = [
    "BUILTIN_TRACKS",
    "LocalPath",
    "QSSCar",
    "Track",
    "TrackSample",
    "acceleration",
    "builtin_track",
    "cornering_speed_limit",
    "detect_format",
    "festgp_trackdrive",
    "find_crossings",
    "lap_time",
    "load_track",
    "random_trackdrive",
    "skidpad",
    "speed_profile",
    "straight_runs",
    "wrap_angle",
]
