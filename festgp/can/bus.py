"""The python-can bus behind the sender and the reader: configuration, and a bus that never raises.

:class:`ManagedBus` catches every send/receive failure (``can.CanError``, ``OSError``, a closed or
vanished bus), counts it, logs it once per episode (the first failure, then one line when the bus
works again), closes the bus and reopens it with exponential back-off on the caller's clock.

Interfaces: ``virtual`` (python-can's in-process bus; what the tests use), ``socketcan`` (the
car: Linux SocketCAN, e.g. ``can0``; the bit rate is set outside python-can with
``ip link set can0 up type can bitrate 500000``, and ``vcan0`` works the same for a desk test),
or any other python-can interface name (``pcan``, ``kvaser``, ``slcan``, ...), which gets
``channel`` and ``bitrate`` passed through.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can

log = logging.getLogger("festgp.can")


@dataclass(frozen=True)
class CanConfig:
    """CAN output settings (SI units). ``bus_kwargs`` go to ``can.Bus`` as they are.

    ``send_rate_hz`` caps command frames; keep it above the control rate. ``watchdog_s`` is the
    longest a command, and with ``watch_state`` the last ``CommandSender.mark_state``, may be old
    before the output goes to safe stop (set ``watch_state=False`` only where the caller checks
    its state's age itself). Safe stop brakes at ``safe_stop_decel_mps2`` and repeats every
    ``safe_stop_period_s``. A failed bus is reopened after ``reopen_initial_s``, doubling up to
    ``reopen_max_s``. The receiving side uses only the bus fields. The defaults are a desk set-up
    (python-can's ``virtual`` bus under the simulator bridge's channel name); on the car, set
    ``interface="socketcan", channel="can0"``. ``watchdog_s`` allows one lost pose of a 10 Hz
    SLAM plus jitter; the controller node sets ``safe_stop_decel_mps2`` to its control loop's
    ``safe_decel_mps2`` (:class:`festgp.onboard.loop.LoopConfig`), whose default this is too.
    """

    interface: str = "virtual"
    channel: str = "festgp"
    bitrate: int = 500_000
    send_rate_hz: float = 100.0
    watchdog_s: float = 0.25
    watch_state: bool = True
    safe_stop_decel_mps2: float = 4.0
    safe_stop_period_s: float = 0.05
    reopen_initial_s: float = 0.05
    reopen_max_s: float = 2.0
    bus_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for name in (
            "send_rate_hz",
            "watchdog_s",
            "safe_stop_decel_mps2",
            "safe_stop_period_s",
            "reopen_initial_s",
            "reopen_max_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"CanConfig.{name} must be a positive number, got {value!r}")
        if not self.interface or not isinstance(self.interface, str):
            raise ValueError(f"CanConfig.interface must name an interface, got {self.interface!r}")
        if self.reopen_max_s < self.reopen_initial_s:
            raise ValueError("CanConfig.reopen_max_s must be at least reopen_initial_s")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CanConfig:
        """Build from a dict (a YAML section, ROS parameters); unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown CAN setting {unknown[0]!r}; expected one of {sorted(known)}")
        return cls(**dict(values))


def open_python_can(config: CanConfig, can_filters=None) -> can.BusABC:
    """``can.Bus`` for a config: the thin, documented path to socketcan and the rest."""
    kwargs = dict(config.bus_kwargs)
    if config.interface != "socketcan":  # socketcan takes its bit rate from `ip link`
        kwargs.setdefault("bitrate", config.bitrate)
    return can.Bus(
        interface=config.interface,
        channel=config.channel,
        can_filters=can_filters,
        **kwargs,
    )


BusFactory = Callable[[CanConfig, Any], can.BusABC]

_CONFIG_ERRORS = (can.CanInterfaceNotImplementedError, ValueError, TypeError, ImportError)


class ManagedBus:
    """A bus that reopens itself: ``send``/``receive`` return instead of raising.

    ``now_s`` is the caller's clock; it only schedules reopen attempts. A configuration error
    (unknown interface, missing driver, bad argument) raises :class:`ValueError` from the
    constructor (``open_now=True``), because no retry can fix it; anything else is retried.
    """

    def __init__(
        self,
        config: CanConfig,
        *,
        name: str = "CAN",
        can_filters=None,
        bus_factory: BusFactory | None = None,
        open_now: bool = True,
    ):
        self.config = config
        self.name = name
        self._filters = can_filters
        self._factory = bus_factory or open_python_can
        self.bus: can.BusABC | None = None
        self._next_open_s = -math.inf
        self._backoff_s = config.reopen_initial_s
        self._opened_once = False
        self._episode_errors = 0  # failures in the current outage; 0 while healthy
        self.stats = {
            "send_errors": 0,
            "recv_errors": 0,
            "open_errors": 0,
            "frames_dropped": 0,
            "reconnects": 0,
        }
        if open_now:
            self._open(-math.inf, strict=True)

    @property
    def is_open(self) -> bool:
        return self.bus is not None

    def _open(self, now_s: float, strict: bool = False) -> bool:
        try:
            self.bus = self._factory(self.config, self._filters)
        except _CONFIG_ERRORS as exc:
            if strict:
                raise ValueError(
                    f"cannot open {self.name} bus {self.config.interface}:{self.config.channel}"
                    f" ({type(exc).__name__}: {exc})"
                ) from exc
            self._failed(now_s, "open", exc)
            return False
        except Exception as exc:  # OSError, CanError: interface down or gone; retry later
            self._failed(now_s, "open", exc)
            return False
        if self._opened_once:
            self.stats["reconnects"] += 1
            log.info("%s bus %s reopened", self.name, self.config.channel)
        self._opened_once = True
        return True

    def _failed(self, now_s: float, what: str, exc: BaseException) -> None:
        self.stats[f"{what}_errors"] += 1
        if self._episode_errors == 0:
            log.warning(
                "%s bus %s:%s %s failed (%s: %s); retrying with back-off, further errors are"
                " counted, not logged, until it recovers",
                self.name,
                self.config.interface,
                self.config.channel,
                what,
                type(exc).__name__,
                exc,
            )
        self._episode_errors += 1
        self._close_quietly()
        if math.isfinite(now_s):
            self._next_open_s = now_s + self._backoff_s
        self._backoff_s = min(2.0 * self._backoff_s, self.config.reopen_max_s)

    def _recovered(self) -> None:
        if self._episode_errors:
            log.info(
                "%s bus %s works again after %d errors (%d frames dropped so far)",
                self.name,
                self.config.channel,
                self._episode_errors,
                self.stats["frames_dropped"],
            )
        self._episode_errors = 0
        self._backoff_s = self.config.reopen_initial_s

    def _ensure_open(self, now_s: float) -> bool:
        if self.bus is not None:
            return True
        if now_s < self._next_open_s:
            return False
        return self._open(now_s)

    def send(self, message: can.Message, now_s: float) -> bool:
        """Put a frame on the bus; False (counted) if the bus is down or the send failed."""
        if not self._ensure_open(now_s):
            self.stats["frames_dropped"] += 1
            return False
        try:
            self.bus.send(message, timeout=0.0)
        except Exception as exc:  # can.CanError, OSError, closed bus, driver bugs
            self.stats["frames_dropped"] += 1
            self._failed(now_s, "send", exc)
            return False
        self._recovered()
        return True

    def receive(self, now_s: float, max_frames: int = 1024) -> list[can.Message]:
        """Every frame waiting now (non-blocking, at most ``max_frames``); [] if the bus is down.

        Open the bus without software ``can_filters``: with them python-can's ``recv(0)``
        returns None at the first frame they reject, before the queue is empty.
        """
        if not self._ensure_open(now_s):
            return []
        frames = []
        try:
            while len(frames) < max_frames:
                msg = self.bus.recv(timeout=0.0)
                if msg is None:
                    break
                frames.append(msg)
        except Exception as exc:
            self._failed(now_s, "recv", exc)
            return frames
        self._recovered()
        return frames

    def _close_quietly(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:
                log.debug("%s bus shutdown raised %s: %s", self.name, type(exc).__name__, exc)

    def close(self) -> None:
        """Shut the bus down; a later send or receive opens it again."""
        self._close_quietly()
        self._next_open_s = -math.inf
