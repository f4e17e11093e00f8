"""The ground station's MAVLink 2 link to one autopilot, over pymavlink."""

from __future__ import annotations

import time
from collections.abc import Collection

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

HEARTBEAT_PERIOD = 1.0  # s: MAVLink's usual rate; ArduPilot and MAVSDK drop a GCS after a few missed ones
MAV_COMP_ID_MISSIONPLANNER = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # 190, what ground stations use
# Connection-string schemes that are not serial devices; anything else with ",BAUD" is a serial port.
_NETWORK_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "mcast:")


class LinkError(Exception):
    """The link to the autopilot cannot be opened, or no autopilot answers on it."""


class ConnectionStringError(LinkError, ValueError):
    """The connection string is malformed or names a device that cannot be opened (bad input)."""


def split_serial_baud(connection: str, default_baud: int = 57600) -> tuple[str, int]:
    """'/dev/ttyACM0,57600' -> ('/dev/ttyACM0', 57600); network strings keep the default baud."""
    if connection.startswith(_NETWORK_PREFIXES) or "," not in connection:
        return connection, default_baud
    device, _, baud_text = connection.rpartition(",")
    try:
        baud = int(baud_text)
    except ValueError:
        raise ConnectionStringError(
            f"baud rate {baud_text!r} in {connection!r} is not a whole number"
        ) from None
    if baud <= 0:
        raise ConnectionStringError(f"baud rate in {connection!r} must be positive, got {baud}")
    return device, baud


class VehicleLink:
    """One ground-station connection to one autopilot, always speaking MAVLink 2.

    The connection string is pymavlink's: ``udpin:127.0.0.1:14550``, ``udpout:HOST:PORT``,
    ``tcp:HOST:PORT`` or a serial device with its baud rate, ``/dev/ttyACM0,57600``.
    MAVLink 2 is forced on this connection only (its encoder is swapped for the v2 one) rather than
    through pymavlink's process-wide MAVLINK20 switch: fence upload needs MAVLink 2 (mission_type is
    a v2 extension field) and signing exists only in v2.

    While the link waits for anything it sends the ground station's own HEARTBEAT once a second, so the
    vehicle keeps the ground station's link alive and a ``udpout`` vehicle learns where to answer.
    """

    def __init__(
        self,
        connection: str,
        *,
        source_system: int = 255,
        source_component: int = MAV_COMP_ID_MISSIONPLANNER,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
    ) -> None:
        for name, value in (("source system id", source_system), ("source component id", source_component)):
            if not 1 <= value <= 255:
                raise ConnectionStringError(f"{name} must be 1..255, got {value}")
        device, baud = split_serial_baud(connection)
        self.connection = connection
        try:
            self._conn = mavutil.mavlink_connection(
                device, baud=baud, source_system=source_system, source_component=source_component
            )
        except Exception as err:  # pymavlink raises bare OSError, ValueError, SerialException...
            raise ConnectionStringError(f"cannot open {connection!r}: {err}") from None
        self._conn.mav = mavlink2.MAVLink(self._conn, srcSystem=source_system, srcComponent=source_component)
        self._conn.mav.robust_parsing = True  # a corrupt packet is skipped, not raised
        self._conn.WIRE_PROTOCOL_VERSION = "2.0"
        self._conn.first_byte = False  # stop pymavlink re-detecting (and downgrading) the protocol
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = 0
        self.target_component = 0
        self.autopilot = mavlink2.MAV_AUTOPILOT_INVALID  # from the vehicle's HEARTBEAT
        self.heartbeat_at = float("-inf")  # time.monotonic() of the vehicle's last HEARTBEAT we read
        self.unsigned_rejected = 0
        if signing_key is not None:
            self._conn.setup_signing(
                signing_key, sign_outgoing=True, allow_unsigned_callback=self._reject_unsigned,
                link_id=signing_link_id,
            )  # fmt: skip
        self._next_heartbeat = 0.0

    @property
    def mav(self) -> mavlink2.MAVLink:
        """The MAVLink 2 encoder: ``link.mav.mission_count_send(...)`` and so on."""
        return self._conn.mav

    @property
    def signing(self) -> bool:
        return self._conn.mav.signing.sign_outgoing

    def _reject_unsigned(self, _mav: mavlink2.MAVLink, _msg_id: int) -> bool:
        # Counted only to explain a silent vehicle: with a key, unsigned traffic is never accepted.
        self.unsigned_rejected += 1
        return False

    def send_heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD
            self.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait_heartbeat(
        self, timeout: float, target_system: int | None = None, target_component: int | None = None
    ) -> None:
        """Wait for the autopilot's HEARTBEAT and take its ids as the target (unless given).

        Heartbeats from ground stations (MAV_TYPE_GCS) are skipped: another ground station or a
        MAVProxy on the same link is not the vehicle.
        """
        deadline = time.monotonic() + timeout
        while True:
            msg = self._next_message(deadline)
            if msg is None:
                raise LinkError(self._no_heartbeat_message(timeout))
            if msg.get_type() != "HEARTBEAT" or msg.type == mavlink2.MAV_TYPE_GCS:
                continue
            if target_system is not None and msg.get_srcSystem() != target_system:
                continue
            if target_component is not None and msg.get_srcComponent() != target_component:
                continue
            self.target_system = msg.get_srcSystem()
            self.target_component = msg.get_srcComponent()
            self.autopilot = msg.autopilot
            self.heartbeat_at = time.monotonic()
            return

    @property
    def answers_any_order(self) -> bool:
        """ArduPilot answers a MISSION_REQUEST_INT for any item at any time; others only in order."""
        return self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    def _no_heartbeat_message(self, timeout: float) -> str:
        text = f"no HEARTBEAT from an autopilot on {self.connection} within {timeout:g} s"
        if self.signing and self._conn.mav.signing.badsig_count:
            return text + ": its messages are signed with another key"
        if self.signing and self.unsigned_rejected:
            return text + ": it sends unsigned messages; is signing set up on the vehicle with this key?"
        return text + " (check the connection string, the baud rate and that the vehicle is powered)"

    def receive(self, types: Collection[str], deadline: float) -> mavlink2.MAVLink_message | None:
        """The next message of one of `types` from the target autopilot for us, or None at `deadline`.

        Messages from other systems or addressed to another ground station are skipped. The target's
        HEARTBEATs are noted (`heartbeat_at`) whatever `types` asks for.
        """
        while True:
            msg = self._next_message(deadline)
            if msg is None:
                return None
            if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.target_system:
                if msg.type != mavlink2.MAV_TYPE_GCS:
                    self.heartbeat_at = time.monotonic()
            if msg.get_type() not in types or msg.get_srcSystem() != self.target_system:
                continue
            if self.target_component and msg.get_srcComponent() != self.target_component:
                continue
            if getattr(msg, "target_system", 0) not in (0, self.source_system):
                continue
            if getattr(msg, "target_component", 0) not in (0, self.source_component):
                continue
            return msg

    def _next_message(self, deadline: float) -> mavlink2.MAVLink_message | None:
        while True:
            self.send_heartbeat_if_due()
            msg = self._conn.recv_msg()
            if msg is not None:
                if msg.get_type() != "BAD_DATA":
                    return msg
                continue
            now = time.monotonic()
            if now >= deadline:
                return None
            # select() rather than sleep: wake as soon as bytes arrive, but in time for the heartbeat.
            self._conn.select(max(0.0, min(deadline, self._next_heartbeat) - now))

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
