"""Command output to the car: rate limit, watchdog, safe stop, and a bus failure never raising.

:class:`CommandSender` turns a :class:`DriveCommand` (SI units, bicycle steering angle) into a
``FESTGP_Command`` frame: the angle goes through the Ackermann table to a rack position, values
are clipped to the DBC ranges, the alive counter advances and the checksum is set.

Safe stop (``Mode.SAFE_STOP``: brake at ``safe_stop_decel_mps2``, target speed 0, hold the last
rack position, zero steering rate) replaces the command when

- the command holds a NaN or infinity (no non-finite value ever reaches the bus);
- no fresh state (:meth:`CommandSender.mark_state`) or command arrived within ``watchdog_s``
  (checked by :meth:`CommandSender.tick`, which the node calls on a timer);
- a fault was flagged (:meth:`CommandSender.flag_fault`, latched until cleared);
- the clock jumped backwards (all freshness is forgotten until fresh marks arrive);
- :meth:`CommandSender.safe_stop` is called (deactivation).

The entry into safe stop goes out at once; further safe-stop frames repeat every
``safe_stop_period_s``. A finite command on fresh state resumes driving. Commands faster than
``send_rate_hz`` are held back; the newest one held goes out at the next free slot from
:meth:`tick`, unless a newer :meth:`send` supersedes it (counted as ``merged``).
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

from festgp.can.bus import BusFactory, CanConfig, ManagedBus
from festgp.can.codec import (
    CarCommand,
    ControllerStatus,
    FaultCode,
    Mode,
    encode_command,
    encode_status,
    load_dbc,
)
from festgp.can.rack import RackMap
from festgp.physics.params import load_car

log = logging.getLogger("festgp.can")


@dataclass(frozen=True)
class DriveCommand:
    """What the controller asks for: acceleration (m/s^2), target speed (m/s), bicycle steering
    angle (rad, positive left) and its rate (rad/s)."""

    accel_mps2: float
    speed_mps: float
    steer_rad: float
    steer_rate_radps: float

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v)
            for v in (self.accel_mps2, self.speed_mps, self.steer_rad, self.steer_rate_radps)
        )


_STALE = (FaultCode.STALE_STATE, FaultCode.STALE_COMMAND)


class CommandSender:
    """Owns the output bus; ``send(command, now_s)`` and ``tick(now_s)`` never raise.

    ``now_s`` is the control loop's clock (s, monotonic in normal operation). ``car`` is a
    :class:`festgp.physics.params.Car` (default: the FEST18 file); ``rack_map`` overrides its map.
    ``bus_factory(config, can_filters) -> can.BusABC`` replaces ``can.Bus`` (tests, adapters).
    """

    def __init__(
        self,
        config: CanConfig,
        car=None,
        *,
        rack_map: RackMap | None = None,
        bus_factory: BusFactory | None = None,
        dbc=None,
    ):
        if rack_map is None:
            if car is None:
                car = load_car()
            rack_map = RackMap.from_car(car)
        self.config = config
        self.rack_map = rack_map
        self._db = dbc or load_dbc()
        self._min_interval_s = 1.0 / config.send_rate_hz
        self._bus = ManagedBus(config, name="CAN output", bus_factory=bus_factory)
        self._lock = threading.RLock()
        self._counter = 0
        self._status_counter = 0
        self._clock_s: float | None = None  # latest time seen, for backward jumps
        self._last_state_s: float | None = None
        self._last_command_s: float | None = None
        self._last_frame_s: float | None = None  # last command frame attempted
        self._pending: CarCommand | None = None
        self._pending_s = 0.0
        self._fault: str | None = None
        self._safe_code: FaultCode | None = FaultCode.NOT_STARTED  # None while driving
        self._hold_rack_m = 0.0
        self.last_sent: CarCommand | None = None
        self._internal_logged = False
        self._stats = dict.fromkeys(
            (
                "frames_sent",
                "commands_sent",
                "safe_stop_frames",
                "safe_stop_events",
                "watchdog_trips",
                "nonfinite",
                "rate_limited",
                "merged",
                "clipped",
                "status_sent",
                "time_jumps",
                "internal_errors",
            ),
            0,
        )

    # --- inputs of the watchdog -----------------------------------------------------------

    def mark_state(self, now_s: float) -> None:
        """A fresh, valid state estimate arrived at ``now_s`` (feeds the watchdog)."""
        with self._lock:
            try:
                if self._advance_clock(now_s):
                    self._last_state_s = now_s
                else:
                    self._stats["nonfinite"] += 1
            except Exception:
                self._internal_error(now_s)

    def flag_fault(self, reason: str) -> None:
        """Latch a controller fault: safe stop until :meth:`clear_fault`."""
        with self._lock:
            if self._fault is None:
                log.warning("CAN output: controller fault flagged (%s)", reason)
            self._fault = reason

    def clear_fault(self) -> None:
        with self._lock:
            self._fault = None

    @property
    def in_safe_stop(self) -> bool:
        return self._safe_code is not None

    @property
    def fault_code(self) -> FaultCode:
        """Why the output is in safe stop; ``FaultCode.NONE`` while driving."""
        return FaultCode.NONE if self._safe_code is None else self._safe_code

    @property
    def stats(self) -> dict[str, int]:
        """Counters: frames, safe stops, watchdog trips, clipping, bus errors and reconnects."""
        with self._lock:
            return {**self._stats, **self._bus.stats}

    # --- output ---------------------------------------------------------------------------

    def send(self, command: DriveCommand, now_s: float) -> bool:
        """Send a command (or the safe stop that replaces it); True if a frame went out."""
        with self._lock:
            try:
                return self._send(command, now_s)
            except Exception:  # never into the control loop
                return self._internal_error(now_s)

    def tick(self, now_s: float) -> bool:
        """Watchdog and rate-limit flush; call on a timer. True if a frame went out."""
        with self._lock:
            try:
                return self._tick(now_s)
            except Exception:
                return self._internal_error(now_s)

    def safe_stop(self, now_s: float, reason: str = "requested") -> bool:
        """Send a safe-stop frame now (e.g. on deactivation); the next good command resumes."""
        with self._lock:
            try:
                t = now_s if self._advance_clock(now_s) else self._fallback_time()
                return self._safe_stop(t, FaultCode.REQUESTED, reason, urgent=True)
            except Exception:
                return self._internal_error(now_s)

    def send_status(self, now_s: float, solve_time_s: float = 0.0, fallback_count: int = 0) -> bool:
        """Send a ``FESTGP_Status`` heartbeat with the current mode and fault code."""
        with self._lock:
            try:
                solve = solve_time_s if math.isfinite(solve_time_s) else 0.0
                status = ControllerStatus(
                    solve_time_s=max(solve, 0.0),
                    fallback_count=max(int(fallback_count), 0),
                    fault=self.fault_code,
                    mode=Mode.SAFE_STOP if self.in_safe_stop else Mode.DRIVE,
                )
                encoded = encode_status(status, self._status_counter, self._db)
                self._status_counter = (self._status_counter + 1) % 16
                t = now_s if math.isfinite(now_s) else self._fallback_time()
                ok = self._bus.send(encoded.message, t)
                self._stats["status_sent"] += ok
                return ok
            except Exception:
                return self._internal_error(now_s)

    def close(self) -> None:
        """Shut the bus down (send a :meth:`safe_stop` first when the car may be moving)."""
        with self._lock:
            self._bus.close()

    # --- internals ------------------------------------------------------------------------

    def _fallback_time(self) -> float:
        return self._clock_s if self._clock_s is not None else 0.0

    def _advance_clock(self, now_s: float) -> bool:
        """False for a non-finite time; a backward jump forgets every freshness mark."""
        if not math.isfinite(now_s):
            return False
        if self._clock_s is not None and now_s < self._clock_s:
            self._stats["time_jumps"] += 1
            log.warning(
                "CAN output: clock jumped back %.3f s; safe stop until fresh data",
                self._clock_s - now_s,
            )
            self._last_state_s = self._last_command_s = self._last_frame_s = None
            self._clock_s = now_s
            self._safe_stop(now_s, FaultCode.TIME_JUMP, "clock jumped backwards", urgent=True)
        self._clock_s = now_s
        return True

    def _slot_free(self, now_s: float) -> bool:
        if self._last_frame_s is None:
            return True
        return now_s - self._last_frame_s >= self._min_interval_s - 1e-9  # float slack

    def _stale(self, now_s: float, check_command: bool) -> tuple[FaultCode, str] | None:
        if self._fault is not None:
            return FaultCode.CONTROLLER_FAULT, f"controller fault: {self._fault}"
        deadline = self.config.watchdog_s
        if self.config.watch_state and (
            self._last_state_s is None or now_s - self._last_state_s > deadline
        ):
            return FaultCode.STALE_STATE, f"no fresh state within {deadline:g} s"
        if check_command and (
            self._last_command_s is None or now_s - self._last_command_s > deadline
        ):
            return FaultCode.STALE_COMMAND, f"no fresh command within {deadline:g} s"
        return None

    def _send(self, command: DriveCommand, now_s: float) -> bool:
        if not self._advance_clock(now_s):
            self._stats["nonfinite"] += 1
            return self._safe_stop(self._fallback_time(), FaultCode.NON_FINITE, "non-finite time")
        if not command.is_finite():
            self._stats["nonfinite"] += 1
            return self._safe_stop(now_s, FaultCode.NON_FINITE, f"non-finite command {command}")
        self._last_command_s = now_s
        stale = self._stale(now_s, check_command=False)
        if stale is not None:
            return self._safe_stop(now_s, *stale)
        wire = CarCommand(
            accel_mps2=command.accel_mps2,
            speed_mps=command.speed_mps,
            rack_m=self.rack_map.rack_m(command.steer_rad),
            steer_rate_radps=command.steer_rate_radps,
            mode=Mode.DRIVE,
        )
        if not self._slot_free(now_s):
            self._stats["rate_limited"] += 1
            self._stats["merged"] += self._pending is not None
            self._pending, self._pending_s = wire, now_s
            return False
        self._stats["merged"] += self._pending is not None
        self._pending = None
        return self._emit(wire, now_s)

    def _tick(self, now_s: float) -> bool:
        if not self._advance_clock(now_s):
            return False
        stale = self._stale(now_s, check_command=True)
        if stale is not None:
            return self._safe_stop(now_s, *stale)
        if self._pending is not None and self._slot_free(now_s):
            wire, self._pending = self._pending, None
            return self._emit(wire, now_s)
        if self._safe_code is not None:  # e.g. after a non-finite command: keep braking
            return self._safe_stop(now_s, self._safe_code, "")
        return False

    def _enter_safe(self, code: FaultCode, reason: str) -> None:
        self._stats["safe_stop_events"] += 1
        if code in _STALE:
            self._stats["watchdog_trips"] += 1
        log.warning("CAN output: safe stop (%s)", reason)
        self._safe_code = code

    def _safe_stop(self, now_s: float, code: FaultCode, reason: str, urgent: bool = False) -> bool:
        self._pending = None
        if self._safe_code is None:
            self._enter_safe(code, reason)
            urgent = True
        elif reason:  # already stopped: keep the latest reason for the status frame
            self._safe_code = code
        if not urgent and self._last_frame_s is not None:
            if now_s - self._last_frame_s < self.config.safe_stop_period_s:
                return False
        wire = CarCommand(
            accel_mps2=-self.config.safe_stop_decel_mps2,
            speed_mps=0.0,
            rack_m=self._hold_rack_m,
            steer_rate_radps=0.0,
            mode=Mode.SAFE_STOP,
        )
        return self._emit(wire, now_s)

    def _emit(self, wire: CarCommand, now_s: float) -> bool:
        encoded = encode_command(wire, self._counter, self._db)
        self._counter = (self._counter + 1) % 16
        self._last_frame_s = now_s
        self._stats["clipped"] += len(encoded.clipped)
        if wire.mode == Mode.DRIVE:
            limit = self.rack_map.max_rack_m
            self._hold_rack_m = min(max(wire.rack_m, -limit), limit)
            if self._safe_code is not None:
                log.info("CAN output: driving again (after %s)", self._safe_code.name)
            self._safe_code = None
        ok = self._bus.send(encoded.message, now_s)
        if ok:
            self._internal_logged = False
            self._stats["frames_sent"] += 1
            self._stats["commands_sent" if wire.mode == Mode.DRIVE else "safe_stop_frames"] += 1
            self.last_sent = wire
        return ok

    def _internal_error(self, now_s: float) -> bool:
        self._stats["internal_errors"] += 1
        if not self._internal_logged:  # once until a frame goes out again
            log.exception("CAN output: internal error (counted, not raised; further ones silent)")
            self._internal_logged = True
        return False
