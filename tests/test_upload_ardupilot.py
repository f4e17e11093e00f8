"""Upload to ArduPilot Rover SITL (../shared/sitl/) through the lossy proxy on its UDP port.

ArduPilot must accept what the ground station sends, and it answers otherwise than MAVSDK: it takes
item requests in any order, and once an upload is complete it answers a resent last item with
MISSION_ACK ERROR. Each test starts its own SITL (own instance number and scratch folder) whose
SERIAL1 goes to the proxy; the TCP link on SERIAL0 boots it and reads the mission back cleanly, as an
independent check. The tests skip, saying why, where the binary cannot run.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from headland.mission.items import Command, Frame, MissionItem, MissionType
from headland.mission.mavlink.client import MissionClient
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.testing import ardupilot
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, DropIf, LossyLink, messages_in
from headland.mission.mavlink.verify import first_difference

_WHY_NOT = ardupilot.unavailable_reason()
pytestmark = pytest.mark.skipif(_WHY_NOT is not None, reason=_WHY_NOT or "")

HOME = (44.6227, 8.0296, 240.0, 0.0)


def rows_mission(n: int) -> list[MissionItem]:
    """Home, then waypoints along 20-point rows near HOME, the speed set at each row's start."""
    items = [MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=HOME[0], lon=HOME[1])]
    for i in range(1, n):
        row, along = divmod(i, 20)
        if along == 0:
            items.append(MissionItem(Command.DO_CHANGE_SPEED, params=(1.0, 1.0 + 0.5 * (row % 2), -1.0, 0.0)))
        else:
            lat, lon = HOME[0] + along * 9e-6 + 1e-7 * (i % 7), HOME[1] + row * 3.1e-5
            waypoint = MissionItem(Command.NAV_WAYPOINT, lat=lat, lon=lon)
            items.append(waypoint)
    return items


@contextmanager
def ardupilot_behind_proxy(
    loss: float = 0.0, seed: int = 0, drop_downlink_if: DropIf | None = None
) -> Iterator[tuple[VehicleLink, VehicleLink, LossyLink]]:
    """(lossy link on SERIAL1, clean link on SERIAL0, proxy) to a fresh SITL with a GPS fix."""
    proxy = LossyLink(
        None, drop=loss, duplicate=loss / 5, reorder=loss / 5, seed=seed, max_seconds=120,
        drop_downlink_if=drop_downlink_if,
    )  # fmt: skip
    serial1 = f"udpclient:{LOOPBACK}:{proxy.vehicle_side_port}"
    with proxy, ardupilot.ArduRoverSitl(HOME, serial1=serial1) as sitl, ardupilot.connect(sitl) as clean:
        ardupilot.wait_position(clean)  # by then its mission storage is ready
        with VehicleLink(f"udpout:{LOOPBACK}:{proxy.client_port}") as lossy:
            lossy.wait_heartbeat(10.0)
            yield lossy, clean, proxy


def test_verified_upload_through_a_lossy_link():
    mission = rows_mission(150)
    with ardupilot_behind_proxy(loss=0.3, seed=5) as (lossy, clean, proxy):
        assert lossy.answers_any_order  # its HEARTBEAT says ArduPilot: item requests in any order
        result = MissionClient(lossy).upload_verified(mission)
        stored = MissionClient(clean).download()
    assert result.ok, result.message
    assert stored.ok and first_difference(mission, stored.items, MissionType.MISSION) is None
    assert first_difference(mission, result.items, MissionType.MISSION) is None
    assert proxy.uplink.stats.dropped > 0 and proxy.downlink.stats.dropped > 0 and result.retransmissions > 0


def _accepted(packet: bytes) -> bool:
    return any(m.get_type() == "MISSION_ACK" and m.type == 0 for m in messages_in(packet))


def test_error_to_a_resent_item_after_a_lost_accepted_is_settled_by_the_read_back():
    mission = rows_mission(40)
    # Every MISSION_ACK ACCEPTED lost: we resend the last item, and ArduPilot, done, answers ERROR
    with ardupilot_behind_proxy(drop_downlink_if=_accepted) as (lossy, clean, proxy):
        result = MissionClient(lossy).upload(mission)  # not verified: the read-back comes all the same
        stored = MissionClient(clean).download()
    assert result.ok, result.message
    assert "answered a resent item with MISSION_ACK ERROR, but the read-back matched" in result.note
    assert first_difference(mission, result.items, MissionType.MISSION) is None
    assert stored.ok and first_difference(mission, stored.items, MissionType.MISSION) is None
    assert proxy.downlink.stats.dropped >= 1
