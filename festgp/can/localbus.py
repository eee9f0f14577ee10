"""``festgp_local``: a CAN bus between processes of one machine, for the simulator.

python-can's ``virtual`` bus lives inside one process and a kernel may lack ``vcan``;
the simulator bridge and the controller node are separate processes, as on the car. Here the
channel is a folder: every bus opened on it binds a Unix datagram socket there, and each frame
sent goes to every other socket in the folder (the broadcast of a CAN wire). Nothing leaves the
machine. Registered with python-can as the interface ``festgp_local`` (``pyproject.toml`` entry
point), so ``can.Bus(interface="festgp_local", channel="/tmp/festgp-can0")`` works anywhere.

Frame layout on the socket (little endian): u32 arbitration id, u8 flags (1 extended, 2 remote,
4 error), u8 dlc, f64 send timestamp (s, wall clock), 8 data bytes. A full receiver drops the frame
(counted in ``dropped``), as a CAN controller with a full mailbox would; a peer that is gone is
forgotten.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
import uuid
from pathlib import Path

import can

_FMT = struct.Struct("<IBBd8s")
_REFRESH_S = 0.5


class LocalBus(can.BusABC):
    """See the module docstring; ``channel`` is the folder shared by the participants."""

    def __init__(self, channel, receive_own_messages: bool = False, **kwargs):
        self.folder = Path(str(channel))
        self.folder.mkdir(parents=True, exist_ok=True)
        self.path = self.folder / f"{os.getpid()}-{uuid.uuid4().hex[:8]}.sock"
        if len(str(self.path)) > 100:
            raise ValueError(f"festgp_local channel path too long for a socket: {self.folder}")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(self.path))
        self._sock.setblocking(False)
        self._own = receive_own_messages
        self._peers: list[str] = []
        self._peers_at = -1.0
        self.dropped = 0
        super().__init__(channel=str(channel), **kwargs)
        self.channel_info = f"festgp_local {self.folder}"

    def _peer_list(self) -> list[str]:
        now = time.monotonic()
        if now - self._peers_at > _REFRESH_S:
            me = str(self.path)
            self._peers = [str(p) for p in self.folder.glob("*.sock") if str(p) != me]
            self._peers_at = now
        return self._peers

    def send(self, msg: can.Message, timeout=None) -> None:
        flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0)
        flags |= 4 if msg.is_error_frame else 0
        data = bytes(msg.data).ljust(8, b"\0")[:8]
        frame = _FMT.pack(msg.arbitration_id, flags, msg.dlc, time.time(), data)
        for peer in list(self._peer_list()):
            try:
                self._sock.sendto(frame, peer)
            except BlockingIOError:
                self.dropped += 1
            except (ConnectionRefusedError, FileNotFoundError):
                self._peers.remove(peer)  # that participant is gone
        if self._own:
            self._sock.sendto(frame, str(self.path))

    def _recv_internal(self, timeout):
        if timeout is None or timeout > 0:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
        try:
            raw = self._sock.recv(_FMT.size)
        except BlockingIOError:
            return None, False
        arb, flags, dlc, _sent, data = _FMT.unpack(raw)
        msg = can.Message(
            timestamp=time.time(),
            arbitration_id=arb,
            is_extended_id=bool(flags & 1),
            is_remote_frame=bool(flags & 2),
            is_error_frame=bool(flags & 4),
            dlc=dlc,
            data=data[:dlc],
            channel=self.channel_info,
        )
        return msg, False

    def shutdown(self) -> None:
        try:
            self._sock.close()
        finally:
            self.path.unlink(missing_ok=True)
            super().shutdown()
