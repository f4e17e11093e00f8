"""Upload, download and clear against MAVSDK's MissionRawServer as the vehicle, through a lossy link.

Each test gets a fresh MAVSDK autopilot on a free loopback UDP port (after a broken-off transfer
MAVSDK stays busy for seconds) and a LossyLink proxy between it and the ground station that drops
`loss` of the packets in each direction and duplicates and reorders a further loss/5 each.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from headland.mission.items import Command, Frame, MissionItem, MissionType
from headland.mission.mavlink.cli import add_upload_arguments, run_upload_command
from headland.mission.mavlink.client import MissionClient
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, LossyLink, free_udp_port, messages_in
from headland.mission.mavlink.upload import upload
from headland.mission.mavlink.verify import item_difference

# MAVSDK (the vehicle peer) is a test dependency: without it these tests skip rather than error.
sim = pytest.importorskip("headland.mission.mavlink.testing.sim_vehicle", reason="needs the mavsdk package")
MavsdkVehicle = sim.MavsdkVehicle

LOSSES = [0.0, 0.1, 0.3]


def field_mission(n: int) -> list[MissionItem]:
    """n items as headland writes them: home, then waypoints along rows, implement on / off, speed."""
    items = [MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=45.0700000, lon=7.6100000, alt=0.0)]
    for i in range(1, n):
        if i % 50 == 1:
            items.append(MissionItem(Command.DO_CHANGE_SPEED, params=(1.0, 1.2 + (i % 3) * 0.1, -1.0, 0.0)))
        elif i % 25 == 0:
            items.append(MissionItem(Command.DO_SET_SERVO, params=(9.0, 1100.0 + 800.0 * (i % 2), 0.0, 0.0)))
        else:
            row, along = divmod(i, 50)
            items.append(MissionItem(
                Command.NAV_WAYPOINT, params=(0.0, 0.0, 0.0, math.nan),
                lat=45.0700000 + along * 3.3e-6 + 1e-7 * (i % 7), lon=7.6100000 + row * 2.7e-5, alt=0.5,
            ))  # fmt: skip
    return items


def fence_square() -> list[MissionItem]:
    corners = [(45.0695, 7.6095), (45.0695, 7.6130), (45.0720, 7.6130), (45.0720, 7.6095)]
    return [
        MissionItem(Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION, 5, (4.0, 0.0, 0.0, 0.0), la, lo)
        for la, lo in corners
    ]


@pytest.fixture
def vehicle() -> Iterator[sim.MavsdkVehicle]:
    with MavsdkVehicle() as v:
        yield v


def lossy(vehicle: sim.MavsdkVehicle, loss: float, seed: int) -> LossyLink:
    return LossyLink(
        vehicle.port, drop=loss, duplicate=loss / 5, reorder=loss / 5, seed=seed, max_seconds=120
    )


def connect(proxy: LossyLink) -> VehicleLink:
    link = VehicleLink(f"udpout:{LOOPBACK}:{proxy.client_port}")
    link.wait_heartbeat(10.0)  # MAVSDK beats at 1 Hz; at 30% loss a few may be lost
    return link


def same(a: list[MissionItem], b: list[MissionItem], mission_type: MissionType) -> bool:
    """Item by item including seq 0 (MAVSDK, unlike ArduPilot, returns the uploaded home as sent)."""
    pairs = zip(a, b, strict=True) if len(a) == len(b) else []
    return len(a) == len(b) and all(item_difference(x, y, mission_type) is None for x, y in pairs)


@pytest.mark.parametrize("loss", LOSSES)
def test_mission_of_500_items_uploads_and_reads_back(vehicle, loss):
    mission = field_mission(500)
    with lossy(vehicle, loss, seed=int(loss * 100)) as proxy, connect(proxy) as link:
        # upload, then download and compare; the final ACK may be lost, so the read-back decides
        result = MissionClient(link).upload_verified(mission)
    assert result.ok, result.message
    assert same(mission, result.items, MissionType.MISSION)
    assert vehicle.stored_counts == [500]  # MAVSDK's own record of what it stored
    if loss:
        assert proxy.uplink.stats.dropped > 0 and proxy.downlink.stats.dropped > 0
        assert proxy.uplink.stats.duplicated + proxy.uplink.stats.reordered > 0
        assert result.retransmissions > 0
    else:  # a loaded CPU can delay an answer past the 10 ms resend floor now and then, no more
        assert result.retransmissions < 25


@pytest.mark.parametrize("loss", LOSSES)
def test_fence_and_rally_round_trip_then_clear(vehicle, loss):
    fence = fence_square()
    rally = [
        MissionItem(Command.NAV_RALLY_POINT, Frame.GLOBAL_RELATIVE_ALT, lat=45.0698, lon=7.6098, alt=5.0)
    ]
    with lossy(vehicle, loss, seed=7 + int(loss * 100)) as proxy, connect(proxy) as link:
        client = MissionClient(link)
        fenced = client.upload_verified(fence, MissionType.FENCE)
        rallied = client.upload_verified(rally, MissionType.RALLY)
        mission = client.upload_verified(field_mission(20))
        cleared = [client.clear(t) for t in MissionType]
        after = [client.download(t) for t in MissionType]
    assert fenced.ok and rallied.ok and mission.ok, (fenced.message, rallied.message, mission.message)
    assert same(fence, fenced.items, MissionType.FENCE) and same(rally, rallied.items, MissionType.RALLY)
    assert all(c.ok for c in cleared), [c.message for c in cleared]
    assert all(a.ok and a.items == [] for a in after), [a.message for a in after]


def test_upload_reports_progress_and_verifies_each_type(vehicle):
    seen: list[tuple[str, int, int]] = []
    with lossy(vehicle, 0.1, seed=3) as proxy:
        result = upload(
            f"udpout:{LOOPBACK}:{proxy.client_port}", field_mission(60), fence_square(), None,
            progress=lambda stage, done, total: seen.append((stage, done, total)), heartbeat_timeout=10.0,
        )  # fmt: skip
    assert result.ok, result.message
    assert [t.mission_type for t in result.transfers] == [MissionType.MISSION, MissionType.FENCE]
    assert len(result.read_back(MissionType.MISSION)) == 60
    assert "verified by read-back" in result.message
    uploads = [done for stage, done, total in seen if stage == "upload mission"]
    assert uploads == sorted(uploads) and uploads[-1] == 60
    assert ("read back fence", 4, 4) in seen


def _plan_file(folder: Path, waypoints: list[tuple[float, float]]) -> Path:
    items = [{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 0, 0, None, la, lo, 1.0],
              "autoContinue": True, "doJumpId": i + 1} for i, (la, lo) in enumerate(waypoints)]  # fmt: skip
    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "headland",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 10, "cruiseSpeed": 1.5, "hoverSpeed": 1,
                    "globalPlanAltitudeMode": 1, "plannedHomePosition": [45.07, 7.61, 230.0], "items": items},
        "geoFence": {"version": 2, "circles": [],
                     "polygons": [{"inclusion": True, "version": 1,
                                   "polygon": [[45.069, 7.609], [45.069, 7.613], [45.072, 7.613]]}]},
        "rallyPoints": {"version": 2, "points": [[45.0698, 7.6098, 5.0]]},
    }  # fmt: skip
    path = folder / "field.plan"
    path.write_text(json.dumps(doc))
    return path


def _cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="headland upload")
    add_upload_arguments(parser)
    return run_upload_command(parser.parse_args(argv))


def test_cli_uploads_a_plan_folder_and_exits_0(vehicle, tmp_path, capsys):
    _plan_file(tmp_path, [(45.0701 + i * 1e-5, 7.6101) for i in range(30)])
    code = _cli(
        [str(tmp_path), "--to", vehicle.connection, "--fence", "--rally", "--heartbeat-timeout", "10"]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "mission 31 items, fence 3 items, rally 1 items uploaded and verified" in out.out
    assert vehicle.stored_counts[0] == 31


def test_cli_exit_codes_for_bad_input_and_failed_upload(tmp_path, capsys):
    assert _cli([str(tmp_path), "--to", "udpout:127.0.0.1:9"]) == 2  # no .plan in the folder
    assert "exactly one .plan" in capsys.readouterr().err
    plan = _plan_file(tmp_path, [(45.0701, 7.6101)])
    assert _cli([str(plan), "--to", "/dev/ttyACM0,fast"]) == 2  # baud rate is not a number
    err = capsys.readouterr().err
    assert "baud rate 'fast'" in err and len(err.strip().splitlines()) == 1
    no_vehicle = f"udpout:127.0.0.1:{free_udp_port()}"
    assert _cli([str(plan), "--to", no_vehicle, "--heartbeat-timeout", "0.3"]) == 1
    assert "no HEARTBEAT" in capsys.readouterr().err


# -- faults made on purpose: a lost final ACK, a broken-off upload, a read-back the vehicle abandons --


def _is(packet: bytes, kind: str, **fields: int) -> bool:
    """Whether the packet holds a `kind` message with these field values (for a LossyLink drop_if)."""
    found = (m for m in messages_in(packet) if m.get_type() == kind)
    return any(all(getattr(m, k) == v for k, v in fields.items()) for m in found)


@pytest.mark.parametrize("verify", [False, True])
def test_lost_final_ack_is_settled_by_the_read_back(vehicle, verify):
    mission = field_mission(120)
    # MAVSDK sends its final ACCEPTED once: every one lost, the upload alone cannot tell how it went
    no_acks = LossyLink(vehicle.port, drop_downlink_if=lambda p: _is(p, "MISSION_ACK"), max_seconds=60)
    with no_acks as proxy, connect(proxy) as link:
        client = MissionClient(link)
        result = client.upload_verified(mission) if verify else client.upload(mission)
    assert result.ok, result.message
    assert "no final MISSION_ACK came, but the read-back matched the upload" in result.note
    assert same(mission, result.items, MissionType.MISSION) and vehicle.stored_counts == [120]
    assert proxy.downlink.stats.dropped >= 1


def test_upload_broken_off_before_its_last_item_is_an_honest_failure(vehicle):
    mission = field_mission(60)
    last_item_lost = LossyLink(
        vehicle.port, drop_uplink_if=lambda p: _is(p, "MISSION_ITEM_INT", seq=59), max_seconds=60
    )
    with last_item_lost as proxy, connect(proxy) as link:
        result = MissionClient(link, read_deadline=8.0).upload(mission)
    assert not result.ok
    assert "all 60 mission items were sent but no final MISSION_ACK came" in result.message
    assert "may be partial: upload again" in result.message
    assert vehicle.stored_counts == []  # MAVSDK never completed it: the failure is not false


def test_read_back_goes_on_after_the_vehicle_abandons_it(vehicle):
    mission = field_mission(200)
    lists: list[float] = []
    outage: list[float] = []  # from the first request for item 150, no request gets through for 3 s

    def uplink(packet: bytes) -> bool:
        if _is(packet, "MISSION_REQUEST_LIST"):
            lists.append(time.monotonic())
        if not outage and _is(packet, "MISSION_REQUEST_INT", seq=150):
            outage.append(time.monotonic())
        return bool(outage) and time.monotonic() < outage[0] + 3.0 and _is(packet, "MISSION_REQUEST_INT")

    with LossyLink(vehicle.port, drop_uplink_if=uplink, max_seconds=60) as proxy, connect(proxy) as link:
        client = MissionClient(link, silence_timeout=2.0)
        uploaded = client.upload(mission)
        result = client.download()
    assert uploaded.ok, uploaded.message
    assert result.ok, result.message
    assert same(mission, result.items, MissionType.MISSION)
    # MAVSDK gave the download up after 2.5 s without a request: we read on past the silence timeout
    # (its HEARTBEATs said it was there), asked for the list again and walked the items from 0
    assert result.elapsed > 3.0 and len(lists) >= 2 and lists[-1] > outage[0] + 2.5


def test_read_back_walks_from_0_when_the_vehicle_started_over_and_its_count_was_lost(vehicle):
    mission = field_mission(200)
    outage: list[bool] = []  # from the first request for item 150 until a MISSION_COUNT was lost
    count_lost: list[bool] = []
    after: list[tuple[str, int]] = []  # what the vehicle sent once its MISSION_COUNT was lost
    lost_before: list[bool] = []  # the first request for item 100 is lost: the walk goes on from there

    def uplink(packet: bytes) -> bool:
        if not lost_before and _is(packet, "MISSION_REQUEST_INT", seq=100):
            lost_before.append(True)
            return True
        if not outage and _is(packet, "MISSION_REQUEST_INT", seq=150):
            outage.append(True)
        return bool(outage) and not count_lost and _is(packet, "MISSION_REQUEST_INT")

    def downlink(packet: bytes) -> bool:
        if count_lost:
            after.extend((m.get_type(), getattr(m, "seq", -1)) for m in messages_in(packet))
        elif outage and _is(packet, "MISSION_COUNT"):
            count_lost.append(True)  # MAVSDK gave the download up and answered a list again: lost
            return True
        return False

    link_faults = LossyLink(vehicle.port, drop_uplink_if=uplink, drop_downlink_if=downlink, max_seconds=60)
    with link_faults as proxy, connect(proxy) as link:
        client = MissionClient(link, silence_timeout=2.0)
        uploaded = client.upload(mission)
        result = client.download()
    assert uploaded.ok, uploaded.message
    assert result.ok, result.message
    assert same(mission, result.items, MissionType.MISSION) and count_lost
    # MAVSDK then serves only item 0 and ignores every list until it gives that download up too: it
    # was asked for item 0 in that download, not walked again from a later MISSION_COUNT.
    sent = [kind for kind, seq in after if kind == "MISSION_COUNT" or (kind, seq) == ("MISSION_ITEM_INT", 0)]
    assert sent and sent[0] == "MISSION_ITEM_INT", sent[:5]


def test_a_vehicle_still_asking_for_the_last_item_is_waited_for(vehicle):
    mission = field_mission(60)
    asked: list[bool] = []  # MAVSDK asks again for an item it lacks every 0.5 s, five times

    def downlink(packet: bytes) -> bool:
        if _is(packet, "MISSION_REQUEST_INT", seq=59):
            asked.append(True)
        return False

    def uplink(packet: bytes) -> bool:  # the last item is lost until MAVSDK asked for it three times
        return len(asked) < 3 and _is(packet, "MISSION_ITEM_INT", seq=59)

    last_item_late = LossyLink(vehicle.port, drop_uplink_if=uplink, drop_downlink_if=downlink, max_seconds=60)
    with last_item_late as proxy, connect(proxy) as link:
        result = MissionClient(link).upload(mission)
    assert result.ok, result.message
    # The resends of the last item went unanswered for a second, but the vehicle's own requests said
    # it was still waiting: the upload ended on its ACCEPTED, not on a read-back.
    assert result.note == "" and vehicle.stored_counts == [60] and len(asked) >= 3


def test_read_back_stops_at_the_callers_deadline(vehicle):
    no_items = LossyLink(vehicle.port, drop_downlink_if=lambda p: _is(p, "MISSION_ITEM_INT"), max_seconds=60)
    with no_items as proxy, connect(proxy) as link:
        # MAVSDK beats once a second: a silence timeout of two leaves room for a loaded machine.
        client = MissionClient(link, silence_timeout=2.0, read_deadline=5.0)
        assert client.upload(field_mission(30)).ok
        result = client.download()
    assert not result.ok
    assert "mission download did not finish by its deadline (0 of 30 items read)" in result.message
    assert 5.0 <= result.elapsed < 7.0  # not stopped by the 2 s silence timeout: the vehicle beats


def test_upload_the_vehicle_dropped_while_it_beats_is_started_again(vehicle):
    mission = field_mission(100)
    outage: list[float] = []  # from the first copy of item 50, no item gets through for 4 s

    def uplink(packet: bytes) -> bool:
        if not outage and _is(packet, "MISSION_ITEM_INT", seq=50):
            outage.append(time.monotonic())
        return bool(outage) and time.monotonic() < outage[0] + 4.0 and _is(packet, "MISSION_ITEM_INT")

    with LossyLink(vehicle.port, drop_uplink_if=uplink, max_seconds=60) as proxy, connect(proxy) as link:
        result = MissionClient(link, silence_timeout=2.0).upload_verified(mission)
    assert result.ok, result.message
    assert same(mission, result.items, MissionType.MISSION)
    assert vehicle.stored_counts == [100] and result.elapsed > 4.0  # MAVSDK gave the first one up
