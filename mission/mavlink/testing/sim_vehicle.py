"""A stand-in vehicle for tests and the bench only: MAVSDK's MissionRawServer on a loopback UDP port.

Needs the ``mavsdk`` package (4.x, the native binding), a test/bench dependency only. MAVSDK answers
the mission protocol as an autopilot would (upload, download, clear for MISSION, FENCE, RALLY) but
differs from ArduPilot: it asks only with MISSION_REQUEST_INT, ignores an out-of-sequence item and
asks again instead of sending INVALID_SEQUENCE, and accepts any command and frame.
"""

from __future__ import annotations

import threading

from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk, log_subscribe
from mavsdk.plugins.mission_raw_server import MissionItem as RawItem
from mavsdk.plugins.mission_raw_server import MissionPlan, MissionRawServer, MissionRawServerResult

from headland.mission.items import MissionItem
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, free_udp_port

_quiet = threading.Lock()
_quiet_done = False


def quiet_mavsdk_logs() -> None:
    """Silence MAVSDK's console log (it warns on every lost packet of a lossy test); process-wide."""
    global _quiet_done
    with _quiet:
        if not _quiet_done:
            log_subscribe(lambda _level, _msg, _file, _line: True)  # True: handled, do not print
            _quiet_done = True


def _as_item(it: RawItem) -> MissionItem:
    params = (it.param1, it.param2, it.param3, it.param4)
    return MissionItem(it.command, it.frame, params, it.x / 1e7, it.y / 1e7, it.z, bool(it.autocontinue))


class MavsdkVehicle:
    """One fresh MAVSDK autopilot (system 1, component 1) listening on 127.0.0.1:`port`.

    A fresh instance per test: after a broken-off transfer MAVSDK stays busy for a few seconds.
    `uploads` collects (result, item count) for each mission MAVSDK reports as received, and
    `stored` the items of the last one it completed.
    """

    def __init__(self) -> None:
        quiet_mavsdk_logs()
        self.port = free_udp_port()
        self._sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        result = self._sdk.add_any_connection(f"udpin://{LOOPBACK}:{self.port}")
        if result != ConnectionResult.SUCCESS:
            self._sdk.destroy()
            raise RuntimeError(f"MAVSDK could not listen on {LOOPBACK}:{self.port}: {result!r}")
        self._server = MissionRawServer(self._sdk.server_component())
        self.uploads: list[tuple[MissionRawServerResult, int]] = []
        self.stored: list[MissionItem] = []
        self._server.subscribe_incoming_mission(self._on_mission)

    def _on_mission(self, result: MissionRawServerResult, plan: MissionPlan, _user: object) -> None:
        self.uploads.append((result, len(plan.mission_items)))
        if result == MissionRawServerResult.SUCCESS:
            self.stored = [_as_item(it) for it in plan.mission_items]

    @property
    def stored_counts(self) -> list[int]:
        """Item counts of the uploads MAVSDK completed (its own record, independent of any read-back)."""
        return [n for result, n in self.uploads if result == MissionRawServerResult.SUCCESS]

    @property
    def connection(self) -> str:
        """The ground station's connection string for talking to this vehicle directly."""
        return f"udpout:{LOOPBACK}:{self.port}"

    def close(self) -> None:
        self._sdk.destroy()

    def __enter__(self) -> MavsdkVehicle:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
