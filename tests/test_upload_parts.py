"""The upload's parts on their own: resend timer, read-back check, lossy proxy, links, key files, plans."""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
import tty

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.items import Command, Frame, MissionItem, MissionType
from headland.mission.mavlink.link import ConnectionStringError, VehicleLink, split_serial_baud
from headland.mission.mavlink.plan_reader import PlanError, find_plan, read_plan
from headland.mission.mavlink.signing import SigningKeyError, load_signing_key
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, LossyLink, free_udp_port
from headland.mission.mavlink.timing import ResendTimer, lossy
from headland.mission.mavlink.upload import upload
from headland.mission.mavlink.verify import first_difference

# -- resend timer ------------------------------------------------------------------------------------


def test_timer_follows_the_round_trip_and_ignores_one_outlier():
    timer = ResendTimer(minimum=0.01, initial=0.5, maximum=1.0)
    assert timer.interval == 0.5
    for rtt in (0.02, 0.02, 0.5, 0.02, 0.02):  # 0.5: the vehicle's own timed repeat
        timer.answered(rtt)
    assert timer.interval == pytest.approx(0.06)


def test_timer_backs_off_four_times_at_most_and_answers_reset_it():
    timer = ResendTimer(minimum=0.01, maximum=1.0)
    timer.answered(0.01)
    base = timer.interval
    for _ in range(6):
        timer.timed_out()
    assert timer.interval == pytest.approx(4 * base)
    timer.answered(0.5, resent=True)  # Karn: a resent request's round trip is not a sample
    assert timer.interval == pytest.approx(base)


def test_timer_first_sample_may_come_from_a_resent_request():
    timer = ResendTimer(minimum=0.01, initial=0.5, maximum=1.0)
    timer.answered(0.002, resent=True)
    assert timer.interval == pytest.approx(0.01)


def test_a_link_counts_as_lossy_after_three_misses_and_more_than_one_in_twenty():
    assert not lossy(2, 10)  # a loaded computer's late answers on a clean link
    assert lossy(3, 10) and lossy(3, 59)
    assert not lossy(3, 60) and lossy(30, 500) and not lossy(24, 500)


# -- read-back comparison ----------------------------------------------------------------------------


def _wp(lat: float, frame: int = Frame.GLOBAL_RELATIVE_ALT_INT, **kw) -> MissionItem:
    return MissionItem(Command.NAV_WAYPOINT, frame, lat=lat, lon=7.61, **kw)


def test_readback_frames_are_normalised_as_ardupilot_returns_them():
    sent = [_wp(45.0), _wp(45.1), MissionItem(Command.DO_CHANGE_SPEED, 6, (1.0, 1.5, -1.0, 0.0))]
    got = [
        _wp(45.3, frame=0),
        _wp(45.1, frame=3),
        MissionItem(Command.DO_CHANGE_SPEED, 0, (1.0, 1.5, -1.0, 0.0)),
    ]
    assert first_difference(sent, got, MissionType.MISSION) is None  # seq 0 is home: not compared
    fence_sent = [MissionItem(5001, 5, (3.0, 0, 0, 0), 45.0, 7.0, alt=2.0)]
    fence_got = [MissionItem(5001, 0, (3.0, 0, 0, 0), 45.0, 7.0, alt=0.0)]
    assert first_difference(fence_sent, fence_got, MissionType.FENCE) is None


def test_readback_difference_names_seq_and_field():
    sent = [_wp(45.0), _wp(45.1), _wp(45.2, params=(0.0, 0.0, 0.0, math.nan))]
    assert (
        first_difference(sent, [*sent[:2], _wp(45.2, params=(0.0, 0.0, 0.0, math.nan))], MissionType.MISSION)
        is None
    )
    moved = [*sent[:2], _wp(45.2000002, params=(0.0, 0.0, 0.0, math.nan))]
    assert first_difference(sent, moved, MissionType.MISSION) == (
        "read-back mission item 2 differs: lat 45.2000000 sent, 45.2000002 read back"
    )
    nan_lost = [*sent[:2], _wp(45.2)]
    assert "item 2 differs: param4 nan sent, 0 read back" in first_difference(
        sent, nan_lost, MissionType.MISSION
    )
    assert "has 2 items, 3 were uploaded" in first_difference(sent, sent[:2], MissionType.MISSION)
    wrong_frame = [*sent[:1], _wp(45.1, frame=0), sent[2]]
    assert "item 1 differs: frame 6 sent, 0 read back" in first_difference(
        sent, wrong_frame, MissionType.MISSION
    )


# -- lossy proxy -------------------------------------------------------------------------------------


def test_lossy_link_drops_duplicates_and_reorders_about_the_set_fractions():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind((LOOPBACK, 0))
    vehicle.settimeout(0.2)
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got: list[int] = []
    with (
        vehicle,
        ground,
        LossyLink(vehicle.getsockname()[1], drop=0.2, duplicate=0.1, reorder=0.1, seed=1) as proxy,
    ):
        for i in range(2000):
            ground.sendto(i.to_bytes(4, "big"), (LOOPBACK, proxy.client_port))
            if i % 20 == 19:  # read as we go, so no socket buffer overflows and loses packets itself
                _drain(vehicle, got, until=time.monotonic() + 0.005)
        _drain(vehicle, got, until=time.monotonic() + 0.5)
    stats = proxy.uplink.stats
    assert 0.15 < stats.dropped / 2000 < 0.25
    assert 0.05 < stats.duplicated / 2000 < 0.15 and stats.reordered > 50
    assert len(got) == stats.forwarded
    assert any(b < a for a, b in zip(got, got[1:], strict=False))  # some arrive out of order
    assert len(got) - len(set(got)) == stats.duplicated


def _drain(sock: socket.socket, into: list[int], until: float) -> None:
    while (left := until - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            into.append(int.from_bytes(sock.recvfrom(16)[0], "big"))
        except TimeoutError:
            return


def test_lossy_link_stops_by_itself_after_max_seconds():
    proxy = LossyLink(free_udp_port(), max_seconds=0.2).start()
    time.sleep(0.5)
    assert not proxy._thread.is_alive()
    proxy.stop()


# -- links and connection strings ---------------------------------------------------------------------


def test_connection_strings():
    assert split_serial_baud("/dev/ttyACM0,57600") == ("/dev/ttyACM0", 57600)
    assert split_serial_baud("udpin:0.0.0.0:14550") == ("udpin:0.0.0.0:14550", 57600)
    with pytest.raises(ConnectionStringError, match="baud rate"):
        split_serial_baud("/dev/ttyUSB0,fast")
    with pytest.raises(ConnectionStringError, match="cannot open"):
        VehicleLink("/dev/does-not-exist,57600")
    with pytest.raises(ConnectionStringError, match="source system"):
        VehicleLink("udpout:127.0.0.1:9", source_system=0)


def test_serial_link_speaks_mavlink2_and_finds_the_autopilot():
    vehicle_end, ground_end = os.openpty()  # a pseudo-terminal stands in for the USB cable
    tty.setraw(ground_end)
    vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    stop = threading.Event()

    def autopilot() -> None:
        while not stop.is_set():
            os.write(vehicle_end, vehicle.heartbeat_encode(10, 3, 0, 0, 0).pack(vehicle))
            time.sleep(0.05)

    beating = threading.Thread(target=autopilot, daemon=True)
    beating.start()
    try:
        with VehicleLink(f"{os.ttyname(ground_end)},57600") as link:
            link.wait_heartbeat(2.0)
            link.send_heartbeat_if_due()
            sent = os.read(vehicle_end, 280)
    finally:
        stop.set()
        beating.join()
        os.close(vehicle_end)
        os.close(ground_end)
    assert (link.target_system, link.target_component) == (1, 1)
    assert sent[0] == 0xFD  # MAVLink 2 magic


# -- signing key files -------------------------------------------------------------------------------


def test_signing_key_file_is_64_hex_digits(tmp_path):
    key = tmp_path / "rover.key"
    key.write_text("00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF\n")
    assert load_signing_key(key) == bytes.fromhex("00112233445566778899aabbccddeeff" * 2)
    key.write_text("not a key")
    with pytest.raises(SigningKeyError, match="64 hexadecimal digits"):
        load_signing_key(key)
    with pytest.raises(SigningKeyError, match="does not exist"):
        load_signing_key(tmp_path / "missing.key")


# -- QGroundControl plans ----------------------------------------------------------------------------


def _plan(**overrides) -> dict:
    items = [
        {"type": "SimpleItem", "command": 178, "frame": 2, "params": [1, 1.5, -1, 0, 0, 0, 0]},
        {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True,
         "params": [0, 0, 0, None, 45.0701234, 7.6105678, 1.5]},
    ]  # fmt: skip
    polygon = {"inclusion": True, "polygon": [[45.0, 7.0], [45.0, 7.1], [45.1, 7.1]]}
    circle = {"inclusion": False, "circle": {"center": [45.05, 7.05], "radius": 12.5}}
    doc = {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {"version": 2, "firmwareType": 3, "vehicleType": 10, "items": items,
                    "plannedHomePosition": [45.07, 7.61, 230]},
        "geoFence": {"version": 2, "polygons": [polygon], "circles": [circle]},
        "rallyPoints": {"version": 2, "points": [[45.06, 7.06, 10.0]]},
    }  # fmt: skip
    doc.update(overrides)
    return doc


def test_plan_reader_builds_mission_fence_and_rally(tmp_path):
    (tmp_path / "field.plan").write_text(json.dumps(_plan()))
    plan = read_plan(tmp_path)  # the folder holds exactly one .plan
    assert [it.command for it in plan.mission] == [16, 178, 16]  # home placeholder first
    assert (plan.mission[0].lat, plan.mission[0].lon, plan.mission[0].frame) == (45.07, 7.61, 0)
    wp = plan.mission[2]
    assert (wp.frame, wp.lat, wp.lon, wp.alt) == (3, 45.0701234, 7.6105678, 1.5) and math.isnan(wp.params[3])
    assert [(it.command, it.params[0]) for it in plan.fence] == [(5001, 3.0)] * 3 + [(5004, 12.5)]
    assert [(it.command, it.lat, it.alt) for it in plan.rally] == [(5100, 45.06, 10.0)]


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"fileType": "Mission"}, 'no "fileType": "Plan"'),
        ({"rallyPoints": None}, '"rallyPoints" section is missing'),
        ({"geoFence": {"polygons": [{"polygon": [[45, 7], [45, 7.1]]}]}}, "fence polygon 1 needs at least 3"),
        ({"rallyPoints": {"points": [[95.0, 7.0, 1.0]]}}, "rally point 1 lat 95 is outside -90..90"),
    ],
)
def test_plan_reader_errors_are_one_line_in_field_words(tmp_path, overrides, message):
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(_plan(**overrides)))
    with pytest.raises(PlanError, match=message) as err:
        read_plan(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_plan_reader_rejects_complex_items_and_bad_files(tmp_path):
    doc = _plan()
    doc["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"})
    (tmp_path / "a.plan").write_text(json.dumps(doc))
    with pytest.raises(PlanError, match='mission item 3 is "survey"; only SimpleItem'):
        read_plan(tmp_path / "a.plan")
    (tmp_path / "b.plan").write_text("{not json")
    with pytest.raises(PlanError, match="is not JSON"):
        read_plan(tmp_path / "b.plan")
    with pytest.raises(PlanError, match="exactly one .plan file"):
        find_plan(tmp_path)


def test_unsendable_items_are_bad_input_before_any_connection():
    broken = [MissionItem(Command.NAV_WAYPOINT, lat=math.nan, lon=7.6)]
    with pytest.raises(ValueError, match="mission item 0: lat nan does not fit"):
        upload("udpout:127.0.0.1:9", broken)
