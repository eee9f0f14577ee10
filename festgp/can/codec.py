"""Encode and decode the frames of ``data/can/fest18.dbc`` with cantools (SI units outside).

The DBC holds festgp's proposed layout (see ``data/can/README.md``). Encoding clips every physical
value to its DBC range first (reporting which signals were clipped), then lets cantools encode with
``strict=True``; a non-finite value never reaches the encoder (:class:`NonFiniteValueError`).
Decoding checks ID, length, checksum (:class:`ChecksumError`) and DBC ranges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache
from pathlib import Path

import can
import cantools

from festgp.can.checksum import COUNTER_MODULO, frame_checksum
from festgp.errors import FestgpError, InputFileError

DEFAULT_DBC_FILE = Path(__file__).resolve().parents[2] / "data" / "can" / "fest18.dbc"

COMMAND_MESSAGE = "FESTGP_Command"
STATUS_MESSAGE = "FESTGP_Status"
FEEDBACK_MESSAGE = "FEST18_Feedback"


class CanFrameError(FestgpError, ValueError):
    """A frame cannot be encoded or decoded (unknown ID, wrong length, value outside the DBC)."""


class ChecksumError(CanFrameError):
    """A received frame's checksum byte does not match its content."""


class NonFiniteValueError(CanFrameError):
    """A NaN or infinite value was given to the encoder (it never goes on the bus)."""


class DbcError(InputFileError):
    """The DBC file is unreadable or lacks a message/signal festgp needs."""


class Mode(IntEnum):
    """``Mode`` signal of the command: what the car should do with the frame."""

    OFF = 0  # festgp not in control
    DRIVE = 1  # follow the targets
    SAFE_STOP = 2  # brake with the target deceleration, hold the rack


class FaultCode(IntEnum):
    """``FaultCode`` of the status frame: why the output is in safe stop."""

    NONE = 0
    NOT_STARTED = 1
    STALE_STATE = 2
    STALE_COMMAND = 3
    NON_FINITE = 4
    CONTROLLER_FAULT = 5
    TIME_JUMP = 6
    REQUESTED = 7


@dataclass(frozen=True)
class CarCommand:
    """What goes on the bus: acceleration (m/s^2), speed (m/s), rack (m), bicycle rate (rad/s)."""

    accel_mps2: float
    speed_mps: float
    rack_m: float
    steer_rate_radps: float
    mode: Mode = Mode.DRIVE


@dataclass(frozen=True)
class ControllerStatus:
    """Heartbeat: last solve time (s), fallbacks since start, fault code, current mode."""

    solve_time_s: float
    fallback_count: int
    fault: FaultCode = FaultCode.NONE
    mode: Mode = Mode.DRIVE


@dataclass(frozen=True)
class FeedbackFrame:
    """Car feedback: rack position (m), wheel speeds (rad/s) in the order FL, FR, RL, RR."""

    rack_m: float
    wheel_speed_radps: tuple[float, float, float, float]


@dataclass(frozen=True)
class Encoded:
    """An encoded frame and the names of the signals clipped to their DBC range."""

    message: can.Message
    clipped: tuple[str, ...] = ()


@dataclass(frozen=True)
class Decoded:
    """A decoded frame: its value (one of the dataclasses above) and its alive counter."""

    name: str
    value: CarCommand | ControllerStatus | FeedbackFrame
    counter: int


# message -> field -> (signal, SI units per DBC unit)
_COMMAND_SIGNALS = {
    "accel_mps2": ("TargetAccel", 1.0),
    "speed_mps": ("TargetSpeed", 1.0),
    "rack_m": ("RackPosCmd", 1e-3),
    "steer_rate_radps": ("SteerRateCmd", 1.0),
}
_STATUS_SIGNALS = {"solve_time_s": ("SolveTime", 1e-3), "fallback_count": ("FallbackCount", 1.0)}
_WHEELS = ("WheelSpeedFL", "WheelSpeedFR", "WheelSpeedRL", "WheelSpeedRR")
_REQUIRED = {
    COMMAND_MESSAGE: [s for s, _ in _COMMAND_SIGNALS.values()] + ["Mode"],
    STATUS_MESSAGE: ["SolveTime", "FallbackCount", "FaultCode", "Mode"],
    FEEDBACK_MESSAGE: ["RackPos", *_WHEELS],
}


@lru_cache(maxsize=4)
def _load(path: str) -> cantools.database.can.Database:
    try:
        db = cantools.database.load_file(path, strict=True)
    except (OSError, cantools.database.UnsupportedDatabaseFormatError) as exc:
        raise DbcError(path, f"cannot load DBC ({exc})") from None
    for name, signals in _REQUIRED.items():
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            raise DbcError(path, "missing message", field=name) from None
        if msg.is_extended_frame or msg.length != 8:
            raise DbcError(path, "expected a standard-ID frame of 8 bytes", field=name)
        have = {s.name: s for s in msg.signals}
        for sig in [*signals, "AliveCounter", "Checksum"]:
            if sig not in have:
                raise DbcError(path, "missing signal", field=f"{name}.{sig}")
        if (have["Checksum"].start, have["Checksum"].length) != (56, 8):
            raise DbcError(path, "Checksum must fill byte 7", field=f"{name}.Checksum")
        if have["AliveCounter"].length != 4:
            raise DbcError(path, "AliveCounter must be 4 bits", field=f"{name}.AliveCounter")
    return db


def load_dbc(path: str | Path = DEFAULT_DBC_FILE) -> cantools.database.can.Database:
    """The DBC database (loaded once per path and checked for the messages festgp uses)."""
    return _load(str(Path(path).resolve()))


def signal_range(name: str, signal: str, db=None) -> tuple[float, float]:
    """(minimum, maximum) of a signal in DBC units (mm, m/s, ...)."""
    sig = (db or load_dbc()).get_message_by_name(name).get_signal_by_name(signal)
    return float(sig.minimum), float(sig.maximum)


def _encode(db, name: str, values: dict[str, float], counter: int) -> Encoded:
    msg_def = db.get_message_by_name(name)
    clipped = []
    values = dict(values)
    for sig_name, value in values.items():
        if not math.isfinite(value):
            raise NonFiniteValueError(f"{name}.{sig_name}: non-finite value {value!r}")
        sig = msg_def.get_signal_by_name(sig_name)
        lo = -math.inf if sig.minimum is None else sig.minimum
        hi = math.inf if sig.maximum is None else sig.maximum
        if not lo <= value <= hi:
            values[sig_name] = min(max(value, lo), hi)
            clipped.append(sig_name)
    values["AliveCounter"] = int(counter) % COUNTER_MODULO
    values["Checksum"] = 0
    try:
        data = bytearray(msg_def.encode(values, scaling=True, strict=True))
    except (cantools.database.EncodeError, ValueError, KeyError) as exc:
        raise CanFrameError(f"{name}: cannot encode {values} ({exc})") from None
    data[7] = frame_checksum(msg_def.frame_id, data[:7])
    message = can.Message(arbitration_id=msg_def.frame_id, data=data, is_extended_id=False)
    return Encoded(message, tuple(clipped))


def encode_command(cmd: CarCommand, counter: int, db=None) -> Encoded:
    """``FESTGP_Command`` frame for ``cmd``; values outside the DBC range are clipped."""
    values = {sig: float(getattr(cmd, f)) / k for f, (sig, k) in _COMMAND_SIGNALS.items()}
    values["Mode"] = int(Mode(cmd.mode))
    return _encode(db or load_dbc(), COMMAND_MESSAGE, values, counter)


def encode_status(status: ControllerStatus, counter: int, db=None) -> Encoded:
    """``FESTGP_Status`` frame (solve time and fallback count saturate at the DBC range)."""
    values = {sig: float(getattr(status, f)) / k for f, (sig, k) in _STATUS_SIGNALS.items()}
    values["FallbackCount"] = round(values["FallbackCount"])
    values["FaultCode"] = int(FaultCode(status.fault))
    values["Mode"] = int(Mode(status.mode))
    return _encode(db or load_dbc(), STATUS_MESSAGE, values, counter)


def encode_feedback(fb: FeedbackFrame, counter: int, db=None) -> Encoded:
    """``FEST18_Feedback`` frame, as the car would send it (for the simulator bridge and tests)."""
    values = {"RackPos": float(fb.rack_m) * 1e3}
    values.update({sig: float(w) for sig, w in zip(_WHEELS, fb.wheel_speed_radps, strict=True)})
    return _encode(db or load_dbc(), FEEDBACK_MESSAGE, values, counter)


def decode(message: can.Message, db=None) -> Decoded:
    """Decode a festgp frame; raises :class:`CanFrameError` (:class:`ChecksumError`) if bad.

    Checks, in order: standard data frame with a known ID, length, checksum, DBC ranges.
    """
    db = db or load_dbc()
    if message.is_extended_id or message.is_remote_frame or message.is_error_frame:
        raise CanFrameError(f"not a standard data frame: {message}")
    try:
        msg_def = db.get_message_by_frame_id(message.arbitration_id)
    except KeyError:
        raise CanFrameError(f"unknown frame ID 0x{message.arbitration_id:03X}") from None
    data = bytes(message.data)
    if len(data) != msg_def.length:
        raise CanFrameError(f"{msg_def.name}: {len(data)} bytes, expected {msg_def.length}")
    expected = frame_checksum(msg_def.frame_id, data[:7])
    if data[7] != expected:
        raise ChecksumError(
            f"{msg_def.name}: checksum 0x{data[7]:02X}, expected 0x{expected:02X}"
            f" (data {data.hex()})"
        )
    values = msg_def.decode(data, decode_choices=False, scaling=True)
    for sig in msg_def.signals:
        v, lo, hi = values[sig.name], sig.minimum, sig.maximum
        tol = 1e-9 * max(1.0, abs(lo or 0.0), abs(hi or 0.0))
        if (lo is not None and v < lo - tol) or (hi is not None and v > hi + tol):
            raise CanFrameError(f"{msg_def.name}.{sig.name} = {v} outside [{lo}, {hi}]")
    counter = int(values["AliveCounter"])
    if msg_def.name == COMMAND_MESSAGE:
        fields = {f: float(values[sig]) * k for f, (sig, k) in _COMMAND_SIGNALS.items()}
        value = CarCommand(**fields, mode=Mode(int(values["Mode"])))
    elif msg_def.name == STATUS_MESSAGE:
        value = ControllerStatus(
            solve_time_s=float(values["SolveTime"]) * 1e-3,
            fallback_count=int(values["FallbackCount"]),
            fault=FaultCode(int(values["FaultCode"])),
            mode=Mode(int(values["Mode"])),
        )
    elif msg_def.name == FEEDBACK_MESSAGE:
        wheels = tuple(float(values[s]) for s in _WHEELS)
        value = FeedbackFrame(rack_m=float(values["RackPos"]) * 1e-3, wheel_speed_radps=wheels)
    else:
        raise CanFrameError(f"frame {msg_def.name} is in the DBC but festgp does not decode it")
    return Decoded(msg_def.name, value, counter)


def resolution(name: str, db=None) -> dict[str, float]:
    """Scale of each signal of a message in SI units (what a round trip may lose, times 1/2)."""
    msg_def = (db or load_dbc()).get_message_by_name(name)
    factors = {sig: k for sig, k in [*_COMMAND_SIGNALS.values(), *_STATUS_SIGNALS.values()]}
    factors["RackPos"] = 1e-3
    return {s.name: float(s.scale) * factors.get(s.name, 1.0) for s in msg_def.signals}
