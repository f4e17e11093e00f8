"""The daemon's upload step against MAVSDK's MissionRawServer as the rover: a dropped mask ends with its
mission and fence on the vehicle and the read-back in out/<name>/upload.json and report.json; a rover
that is not there yet is retried."""

from __future__ import annotations

import json
import os

import pytest
from test_daemon_harness import (
    DaemonProcess,
    complete_out,
    field_fixtures,
    finished,
    no_daemon_outlives_its_test,  # noqa: F401 (autouse fixture)
    wait_until,
    write_config,
    write_field_tif,
    write_replay_csv,
)

from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.plan_reader import read_plan
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, free_udp_port
from headland.mission.mavlink.verify import item_difference

sim = pytest.importorskip("headland.mission.mavlink.testing.sim_vehicle", reason="needs the mavsdk package")


def _items(records: list[dict]) -> list[MissionItem]:
    return [
        MissionItem(
            r["command"],
            r["frame"],
            tuple(float("nan") if p is None else p for p in r["params"]),
            r["lat"],
            r["lon"],
            r["alt"],
            r["autocontinue"],
        )  # fmt: skip
        for r in records
    ]


def _same(sent: list[MissionItem], got: list[MissionItem], mission_type: MissionType) -> bool:
    pairs = zip(sent, got, strict=True) if len(sent) == len(got) else []
    return len(sent) == len(got) and all(item_difference(a, b, mission_type) is None for a, b in pairs)


@pytest.fixture
def field(tmp_path, tmp_path_factory):
    (spec,), _ = field_fixtures(tmp_path_factory.getbasetemp() / "daemon-fields", valid=1)
    write_replay_csv(tmp_path / "waypoints.csv", {"to the rover": spec})
    write_field_tif(tmp_path / "to the rover.tif", spec)
    return tmp_path / "to the rover.tif"


def test_a_dropped_mask_ends_as_the_mission_on_the_vehicle(tmp_path, field):
    root = tmp_path / "data"
    with sim.MavsdkVehicle() as vehicle:
        config = write_config(
            tmp_path / "edge.toml", root, {"waypoints_csv": tmp_path / "waypoints.csv"},
            upload={"to": vehicle.connection, "fence": True, "verify": True},
        )  # fmt: skip
        daemon = DaemonProcess(config, tmp_path / "daemon.log")
        daemon.wait_for("^ready")
        os.rename(field, root / "inbox" / field.name)
        wait_until(lambda: finished(root, [field.name]), 120, daemon.text)
        assert daemon.stop() == 0
        stored = vehicle.stored_counts
    assert (root / "done" / field.name).is_file(), daemon.text()
    out = root / "out" / "to the rover"
    assert complete_out(out)
    plan = read_plan(out)
    upload = json.loads((out / "upload.json").read_text())
    assert upload["ok"] and len(upload["attempts"]) == 1 and upload["to"] == vehicle.connection
    assert stored == [len(plan.mission), len(plan.fence)]  # MAVSDK's own record: the mission, then the fence
    assert _same(plan.mission, _items(upload["read_back"]["mission"]), MissionType.MISSION)
    assert len(plan.fence) >= 3 and _same(plan.fence, _items(upload["read_back"]["fence"]), MissionType.FENCE)
    report = json.loads((out / "report.json").read_text())
    assert report["upload"]["ok"] and "verified by read-back" in report["upload"]["message"]
    assert 'uploaded "to the rover.tif"' in daemon.text()


def test_a_rover_that_comes_up_late_gets_the_mission_on_a_later_attempt(tmp_path, field, monkeypatch):
    root = tmp_path / "data"
    port = free_udp_port()
    rover = {
        "to": f"udpout:{LOOPBACK}:{port}",
        "attempts": 4,
        "retry_delay_s": 1.0,
        "heartbeat_timeout_s": 1.0,
    }
    config = write_config(
        tmp_path / "edge.toml", root, {"waypoints_csv": tmp_path / "waypoints.csv"}, upload=rover
    )
    daemon = DaemonProcess(config, tmp_path / "daemon.log")
    daemon.wait_for("^ready")
    os.rename(field, root / "inbox" / field.name)
    daemon.wait_for("^<4>upload 1 of 4 to .* failed: no HEARTBEAT", timeout=120)
    monkeypatch.setattr(sim, "free_udp_port", lambda: port)  # the vehicle listens where the daemon sends
    with sim.MavsdkVehicle() as vehicle:
        wait_until(lambda: finished(root, [field.name]), 120, daemon.text)
        assert daemon.stop() == 0
        stored = vehicle.stored_counts
    upload = json.loads((root / "out" / "to the rover" / "upload.json").read_text())
    assert upload["ok"], upload
    assert [a["ok"] for a in upload["attempts"]][-1] and not upload["attempts"][0]["ok"]
    assert len(stored) == 2 and (root / "done" / field.name).is_file()  # mission and fence, once each
