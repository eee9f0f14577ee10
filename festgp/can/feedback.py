"""Reading what the car sends back: ``FEST18_Feedback`` (rack position, wheel speeds).

:meth:`FeedbackReader.poll` drains the bus without blocking and returns the newest valid frame
of this call, with the rack position turned back into the bicycle steering angle through the same
Ackermann table the output uses. Frames with a bad checksum or out-of-range values are dropped and
counted, as are frames whose alive counter repeats (stale data); skipped counters count the lost
frames but keep the frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from festgp.can.bus import BusFactory, CanConfig, ManagedBus
from festgp.can.checksum import CounterMonitor, CounterStatus
from festgp.can.codec import (
    FEEDBACK_MESSAGE,
    CanFrameError,
    ChecksumError,
    FeedbackFrame,
    decode,
    load_dbc,
)
from festgp.can.rack import RackMap
from festgp.physics.params import load_car

log = logging.getLogger("festgp.can")


@dataclass(frozen=True)
class Feedback:
    """One decoded feedback frame (SI units).

    ``time_s`` is the reader's clock at the poll that received it; ``bus_time_s`` the bus's own
    receive timestamp (wall clock for socketcan/virtual). Wheel order: FL, FR, RL, RR.
    """

    time_s: float
    bus_time_s: float
    rack_m: float
    steer_rad: float
    wheel_speed_radps: tuple[float, float, float, float]
    wheel_speed_mps: tuple[float, float, float, float]
    counter: int
    counter_status: CounterStatus


class FeedbackReader:
    """Non-blocking reader of ``FEST18_Feedback`` on its own bus handle; other IDs are skipped."""

    def __init__(
        self,
        config: CanConfig,
        car=None,
        *,
        rack_map: RackMap | None = None,
        wheel_radius_m: float | None = None,
        bus_factory: BusFactory | None = None,
        dbc=None,
    ):
        if rack_map is None or wheel_radius_m is None:
            if car is None:
                car = load_car()
            rack_map = rack_map or RackMap.from_car(car)
            wheel_radius_m = wheel_radius_m or float(car.params.chassis.wheel_radius_m)
        self.rack_map = rack_map
        self.wheel_radius_m = float(wheel_radius_m)
        self._db = dbc or load_dbc()
        self.frame_id = self._db.get_message_by_name(FEEDBACK_MESSAGE).frame_id
        # Kernel filters on socketcan only: python-can's software filtering makes a non-blocking
        # recv() return None at the first foreign frame, which would hide the frames behind it.
        filters = None
        if config.interface == "socketcan":
            filters = [{"can_id": self.frame_id, "can_mask": 0x7FF, "extended": False}]
        self._bus = ManagedBus(
            config, name="CAN feedback", can_filters=filters, bus_factory=bus_factory
        )
        self._counter = CounterMonitor()
        self.latest: Feedback | None = None
        self._stats = dict.fromkeys(
            ("frames", "bad_checksum", "bad_frames", "counter_repeats", "frames_lost", "other_ids"),
            0,
        )
        self._warned = False

    @property
    def stats(self) -> dict[str, int]:
        return {**self._stats, **self._bus.stats}

    def poll(self, now_s: float) -> Feedback | None:
        """Decode every waiting frame; the newest valid one of this call, or None. Never raises."""
        newest = None
        for msg in self._bus.receive(now_s):
            fb = self._decode(msg, now_s)
            if fb is not None:
                newest = fb
        if newest is not None:
            self.latest = newest
        return newest

    def _decode(self, msg, now_s: float) -> Feedback | None:
        if msg.arbitration_id != self.frame_id or msg.is_extended_id:
            self._stats["other_ids"] += 1
            return None
        try:
            decoded = decode(msg, self._db)
        except ChecksumError as exc:
            self._reject("bad_checksum", exc)
            return None
        except CanFrameError as exc:
            self._reject("bad_frames", exc)
            return None
        status, lost = self._counter.update(decoded.counter)
        self._stats["frames_lost"] += lost
        if status is CounterStatus.REPEATED:
            self._stats["counter_repeats"] += 1
            return None
        frame: FeedbackFrame = decoded.value
        self._stats["frames"] += 1
        self._warned = False
        return Feedback(
            time_s=now_s,
            bus_time_s=float(msg.timestamp),
            rack_m=frame.rack_m,
            steer_rad=self.rack_map.delta_rad(frame.rack_m),
            wheel_speed_radps=frame.wheel_speed_radps,
            wheel_speed_mps=tuple(w * self.wheel_radius_m for w in frame.wheel_speed_radps),
            counter=decoded.counter,
            counter_status=status,
        )

    def _reject(self, what: str, exc: Exception) -> None:
        self._stats[what] += 1
        if not self._warned:  # once until a good frame arrives again
            log.warning("CAN feedback: frame rejected (%s); further rejections counted", exc)
            self._warned = True

    def close(self) -> None:
        self._bus.close()
