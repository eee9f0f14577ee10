"""Frame protection of the festgp CAN layout: CRC-8/SAE-J1850 checksum and a 4-bit alive counter.

Checksum (last byte of every frame): CRC-8/SAE-J1850 (polynomial 0x1D, initial value 0xFF, final
XOR 0xFF, not reflected; check value 0x4B for b"123456789") over the 11-bit frame ID as two
bytes, little-endian, followed by payload bytes 0-6. Including the ID (as the data ID of AUTOSAR
E2E profile 1 does) rejects a valid payload that arrives under the wrong ID.

Alive counter: 0..15, +1 per frame of each message, wrapping to 0.
"""

from __future__ import annotations

from enum import Enum

COUNTER_MODULO = 16


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _crc8_table(0x1D)


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 of ``data`` (poly 0x1D, init 0xFF, xorout 0xFF)."""
    crc = 0xFF
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ 0xFF


def frame_checksum(frame_id: int, payload: bytes | bytearray) -> int:
    """The checksum byte for a frame: CRC over the ID (2 bytes, LE) and ``payload`` (bytes 0-6)."""
    return crc8_sae_j1850(bytes((frame_id & 0xFF, (frame_id >> 8) & 0xFF)) + bytes(payload))


class CounterStatus(Enum):
    """How a received alive counter relates to the previous one of the same message."""

    FIRST = "first"  # no previous frame to compare with
    OK = "ok"  # previous + 1
    REPEATED = "repeated"  # same as the previous: the sender did not advance (stale data)
    SKIPPED = "skipped"  # frames were lost in between (or 16 and more: undetectable)


class CounterMonitor:
    """Follows the alive counter of one message: ``update(counter) -> (status, frames lost)``."""

    def __init__(self) -> None:
        self._last: int | None = None

    def reset(self) -> None:
        self._last = None

    def update(self, counter: int) -> tuple[CounterStatus, int]:
        last, self._last = self._last, counter % COUNTER_MODULO
        if last is None:
            return CounterStatus.FIRST, 0
        gap = (counter - last) % COUNTER_MODULO
        if gap == 1:
            return CounterStatus.OK, 0
        if gap == 0:
            return CounterStatus.REPEATED, 0
        return CounterStatus.SKIPPED, gap - 1
