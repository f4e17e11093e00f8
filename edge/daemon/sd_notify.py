"""Telling systemd how the daemon is doing: the sd_notify datagram protocol, without libsystemd.

A service of ``Type=notify`` gets ``$NOTIFY_SOCKET`` (a path, or ``@name`` for an abstract socket) and,
with ``WatchdogSec=``, ``$WATCHDOG_USEC``. Each message is one datagram of ``KEY=value`` lines:
``READY=1`` once the model is loaded, ``WATCHDOG=1`` from the main loop, ``STATUS=...`` for
``systemctl status``, ``RELOADING=1`` / ``STOPPING=1`` around a reload or a stop. Outside systemd
(no ``$NOTIFY_SOCKET``) every call does nothing.
"""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    """The service's side of the notify socket; the watchdog pings are rate-limited.

    ``WATCHDOG=1`` goes out at most every quarter of the watchdog interval: the main loop may call
    :meth:`watchdog` as often as it likes, and systemd still hears from it well within the interval.
    """

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.address = _address(env.get("NOTIFY_SOCKET", ""))
        self.watchdog_s = _watchdog_interval(env)
        self._last_ping = -float("inf")
        self._sock: socket.socket | None = None
        if self.address is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, **fields: str) -> bool:
        """One datagram, e.g. ``send(READY="1", STATUS="idle")``; False when nobody listens."""
        if self._sock is None:
            return False
        # A newline inside a value would start a new KEY=value line: STATUS comes from file names.
        message = "\n".join(f"{key}={' '.join(str(value).splitlines())}" for key, value in fields.items())
        try:
            self._sock.sendto(message.encode("utf-8", "backslashreplace"), self.address)
        except OSError:
            # systemd restarted, or the socket went away: the daemon's work matters more than telling.
            return False
        return True

    def ready(self, status: str) -> None:
        self.send(READY="1", STATUS=status)

    def status(self, status: str) -> None:
        self.send(STATUS=status)

    def watchdog(self) -> None:
        """Called from the main loop: a hung plan or upload stops the pings, and systemd restarts us."""
        if self.watchdog_s is None:
            return
        now = time.monotonic()
        if now - self._last_ping >= self.watchdog_s / 4:
            self._last_ping = now
            self.send(WATCHDOG="1")

    def reloading(self) -> None:
        # systemd >= 253 wants the monotonic time with RELOADING=1; older ones ignore the extra field.
        self.send(RELOADING="1", MONOTONIC_USEC=str(time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000))

    def stopping(self) -> None:
        self.send(STOPPING="1", STATUS="stopping")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _address(value: str) -> str | bytes | None:
    if not value:
        return None
    if value.startswith("@"):  # abstract namespace: a leading NUL byte instead of the '@'
        return b"\0" + value[1:].encode()
    return value


def _watchdog_interval(env) -> float | None:
    """Seconds between the pings systemd expects, or None when no watchdog is set for this process."""
    usec = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    if pid and pid != str(os.getpid()):  # meant for another process of the service
        return None
    return int(usec) / 1e6
