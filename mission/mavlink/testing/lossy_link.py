"""A loopback UDP proxy that drops, duplicates and reorders packets, to test uploads on a bad radio link.

A test tool: used by the tests and the bench only.
"""

from __future__ import annotations

import random
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

LOOPBACK = "127.0.0.1"  # never any other address: this is a test tool
_HOLD_S = 0.02  # a packet held back for reordering goes out after the next one, or after this long


def free_udp_port() -> int:
    """A loopback UDP port free right now (for a test peer to bind next)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOOPBACK, 0))
        return sock.getsockname()[1]


@dataclass
class DirectionStats:
    """What the proxy did to the packets of one direction."""

    forwarded: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0


DropIf = Callable[[bytes], bool]
"""drop_if(packet): True to drop this packet whatever the dice say (one fault, made on purpose)."""


def messages_in(packet: bytes) -> list[mavlink2.MAVLink_message]:
    """The MAVLink messages in one UDP packet (ArduPilot may send several in one), for a DropIf."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return [m for m in parser.parse_buffer(packet) or [] if m.get_type() != "BAD_DATA"]


class _Direction:
    """One direction's random choices and its held-back packet."""

    def __init__(
        self, rng: random.Random, drop: float, duplicate: float, reorder: float, drop_if: DropIf | None
    ) -> None:
        self.rng = rng
        self.drop, self.duplicate, self.reorder, self.drop_if = drop, duplicate, reorder, drop_if
        self.held: tuple[bytes, float] | None = None  # (packet, release time)
        self.stats = DirectionStats()

    def packets_out(self, packet: bytes, now: float) -> list[bytes]:
        """The packets to send now in answer to `packet` arriving (maybe none, maybe several)."""
        if self.rng.random() < self.drop or (self.drop_if is not None and self.drop_if(packet)):
            self.stats.dropped += 1
            return []
        out = [packet]
        if self.rng.random() < self.duplicate:
            self.stats.duplicated += 1
            out.append(packet)
        if self.held is not None:  # the held packet overtaken by this one goes right after it
            out.append(self.held[0])
            self.held = None
        elif self.rng.random() < self.reorder:
            self.stats.reordered += 1
            self.held = (out.pop(0), now + _HOLD_S)
        self.stats.forwarded += len(out)
        return out

    def due(self, now: float) -> list[bytes]:
        if self.held is not None and now >= self.held[1]:
            packet, self.held = self.held[0], None
            self.stats.forwarded += 1
            return [packet]
        return []


class LossyLink:
    """UDP proxy between a ground station and a vehicle, both on 127.0.0.1, in a background thread.

    The ground station sends to `client_port` (``udpout:127.0.0.1:<client_port>``); the proxy sends
    on to the vehicle listening on `vehicle_port` and returns the vehicle's answers to whoever last
    sent from the ground side. A vehicle that sends first instead (ArduPilot SITL's
    ``--serial1 udpclient:127.0.0.1:<vehicle_side_port>``) is given `vehicle_port` None: the proxy
    answers it where its packets come from. In each direction, independently, a packet is dropped
    with probability `drop`, sent twice with `duplicate`, and held back to go out after the next one
    with `reorder`; `drop_uplink_if` / `drop_downlink_if` drop chosen packets besides. Seeded, so a
    run's choices can be repeated (the timing of the peers still varies). The thread stops on
    `stop()`, on leaving the `with` block, or after `max_seconds` regardless.
    """

    def __init__(
        self,
        vehicle_port: int | None,
        *,
        drop: float = 0.0,
        duplicate: float = 0.0,
        reorder: float = 0.0,
        seed: int = 0,
        max_seconds: float = 600.0,
        drop_uplink_if: DropIf | None = None,
        drop_downlink_if: DropIf | None = None,
    ) -> None:
        for name, p in (("drop", drop), ("duplicate", duplicate), ("reorder", reorder)):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"{name} fraction must be in [0, 1), got {p}")
        self.vehicle_address = None if vehicle_port is None else (LOOPBACK, vehicle_port)
        self.max_seconds = max_seconds
        self._ground_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._ground_sock.bind((LOOPBACK, 0))
        self._vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_sock.bind((LOOPBACK, 0))
        self.client_port: int = self._ground_sock.getsockname()[1]
        self.vehicle_side_port: int = self._vehicle_sock.getsockname()[1]
        self.uplink = _Direction(random.Random(f"{seed}-up"), drop, duplicate, reorder, drop_uplink_if)
        self.downlink = _Direction(random.Random(f"{seed}-down"), drop, duplicate, reorder, drop_downlink_if)
        self._ground_address: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-link", daemon=True)

    @property
    def stats(self) -> dict[str, DirectionStats]:
        return {"uplink": self.uplink.stats, "downlink": self.downlink.stats}

    def start(self) -> LossyLink:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._ground_sock.close()
        self._vehicle_sock.close()

    def __enter__(self) -> LossyLink:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        end = time.monotonic() + self.max_seconds
        with selectors.DefaultSelector() as selector:
            selector.register(self._ground_sock, selectors.EVENT_READ)
            selector.register(self._vehicle_sock, selectors.EVENT_READ)
            while not self._stop.is_set() and time.monotonic() < end:
                # Short wakeups so a held packet leaves on time and stop() is seen promptly.
                for key, _ in selector.select(timeout=_HOLD_S / 2):
                    self._forward(key.fileobj)
                now = time.monotonic()
                if self.vehicle_address is not None:
                    for packet in self.uplink.due(now):
                        self._vehicle_sock.sendto(packet, self.vehicle_address)
                if self._ground_address is not None:
                    for packet in self.downlink.due(now):
                        self._ground_sock.sendto(packet, self._ground_address)

    def _forward(self, sock: socket.socket) -> None:
        try:
            packet, sender = sock.recvfrom(65536)
        except OSError:  # e.g. ECONNREFUSED from an earlier send to a peer that is not up yet
            return
        now = time.monotonic()
        if sock is self._vehicle_sock and self.vehicle_address is None:
            self.vehicle_address = sender  # a vehicle that sends first: answered where it sent from
        try:
            if sock is self._ground_sock:
                self._ground_address = sender
                if self.vehicle_address is None:
                    return  # the vehicle has not said where it is yet
                for out in self.uplink.packets_out(packet, now):
                    self._vehicle_sock.sendto(out, self.vehicle_address)
            elif self._ground_address is not None:
                for out in self.downlink.packets_out(packet, now):
                    self._ground_sock.sendto(out, self._ground_address)
        except OSError:
            return  # the far side is gone; UDP gives no better answer, and the test sees the silence
