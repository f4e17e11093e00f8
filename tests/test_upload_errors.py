"""Upload error paths against a scripted vehicle peer: every one ends in the right outcome, never a hang.

Why a scripted peer and not MAVSDK: MAVSDK's MissionRawServer never sends INVALID_SEQUENCE, DENIED or
NO_SPACE, never asks with the old MISSION_REQUEST (id 40), returns exactly the frames it was sent and
cannot be told to go silent; ArduPilot SITL is not available on this machine. So ScriptedVehicle plays
the ArduPilot behaviour from the reference (MissionItemProtocol.cpp), one scripted deviation per test.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, field, replace

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.items import Command, Frame, MissionItem, MissionType
from headland.mission.mavlink.client import MissionClient
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.testing.lossy_link import free_udp_port
from headland.mission.mavlink.upload import upload
from headland.mission.mavlink.verify import has_position, item_difference

FAST = dict(silence_timeout=0.6, no_space_grace=0.0)  # short timeouts: a failing test fails fast


@dataclass
class Script:
    """How the scripted vehicle deviates from a well-behaved ArduPilot."""

    legacy_requests: bool = False  # ask with MISSION_REQUEST (id 40), as ArduPilot does
    count_answers: list[int] = field(default_factory=list)  # ACK results for successive MISSION_COUNTs
    invalid_sequence_after: int | None = None  # send ACK INVALID_SEQUENCE once after this item
    refuse_item: tuple[int, int] | None = None  # (seq, result): end the upload with this ACK at seq
    silent_after: int | None = None  # stop answering anything once this many items arrived
    drop_final_ack: bool = False  # store everything but never send the final ACCEPTED
    ardupilot_readback: bool = False  # frames and home as ArduPilot returns them
    corrupt_readback: dict[int, dict] = field(default_factory=dict)  # seq -> MissionItem fields to change
    heartbeat_type: int = mavlink2.MAV_TYPE_GROUND_ROVER
    signing_key: bytes | None = None


class ScriptedVehicle:
    """A pymavlink vehicle (system 1, component 1) on 127.0.0.1 playing `script`, in a thread (max 20 s)."""

    HOME = (45.1, 7.7, 250.0)

    def __init__(self, script: Script | None = None) -> None:
        self.script = script or Script()
        self.port = free_udp_port()
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.port}", source_system=1, source_component=1
        )
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=1, srcComponent=1)
        self.conn.mav.robust_parsing = True  # a message with a bad signature is dropped, not raised
        self.conn.first_byte = False
        if self.script.signing_key is not None:
            self.conn.setup_signing(self.script.signing_key, sign_outgoing=True)
        self.stored: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self.received: list[str] = []  # message types from the ground station, in order
        self.requests_sent: list[str] = []
        self.acks_sent: list[int] = []
        self._receiving: tuple[int, int, list[MissionItem]] | None = None  # (type, count, items so far)
        self._silent = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def connection(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def __enter__(self) -> ScriptedVehicle:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()

    def _run(self) -> None:
        end = time.monotonic() + 20
        next_heartbeat = 0.0
        while not self._stop.is_set() and time.monotonic() < end:
            if not self._silent and time.monotonic() >= next_heartbeat and self.conn.clients:
                self.conn.mav.heartbeat_send(
                    self.script.heartbeat_type, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0
                )
                next_heartbeat = time.monotonic() + 0.2
            msg = self.conn.recv_msg()
            if msg is None:
                self.conn.select(0.02)
            elif msg.get_type() not in ("HEARTBEAT", "BAD_DATA") and not self._silent:
                self.received.append(msg.get_type())
                self._handle(msg)

    def _ack(self, mission_type: int, result: int) -> None:
        self.acks_sent.append(result)
        self.conn.mav.mission_ack_send(255, 190, result, mission_type)

    def _request(self, seq: int, mission_type: int) -> None:
        if self.script.legacy_requests:
            self.requests_sent.append("MISSION_REQUEST")
            self.conn.mav.mission_request_send(255, 190, seq, mission_type)
        else:
            self.requests_sent.append("MISSION_REQUEST_INT")
            self.conn.mav.mission_request_int_send(255, 190, seq, mission_type)

    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        kind, script = msg.get_type(), self.script
        if kind == "MISSION_COUNT":
            if script.count_answers:
                self._ack(msg.mission_type, script.count_answers.pop(0))
            elif msg.count == 0:
                self.stored[msg.mission_type] = []
                self._ack(msg.mission_type, mavlink2.MAV_MISSION_ACCEPTED)
            else:
                self._receiving = (msg.mission_type, msg.count, [])
                self._request(0, msg.mission_type)
        elif kind == "MISSION_ITEM_INT" and self._receiving is not None:
            self._take_item(msg)
        elif kind == "MISSION_REQUEST_LIST":
            self.conn.mav.mission_count_send(255, 190, len(self.stored[msg.mission_type]), msg.mission_type)
        elif kind == "MISSION_REQUEST_INT" and msg.seq < len(self.stored[msg.mission_type]):
            self._send_item(msg.seq, msg.mission_type)
        elif kind == "MISSION_CLEAR_ALL":
            self.stored[msg.mission_type] = []
            self._ack(msg.mission_type, mavlink2.MAV_MISSION_ACCEPTED)

    def _take_item(self, msg: mavlink2.MAVLink_mission_item_int_message) -> None:
        mission_type, count, items = self._receiving
        script = self.script
        if msg.seq != len(items):
            self._ack(mission_type, mavlink2.MAV_MISSION_INVALID_SEQUENCE)  # as ArduPilot: not final
            return
        if script.refuse_item is not None and msg.seq == script.refuse_item[0]:
            self._receiving = None
            self._ack(mission_type, script.refuse_item[1])
            return
        items.append(MissionItem(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3, msg.param4),
                                 msg.x / 1e7, msg.y / 1e7, msg.z, bool(msg.autocontinue)))  # fmt: skip
        self.stored[mission_type] = list(items)  # ArduPilot stores items as they arrive
        if script.silent_after is not None and len(items) >= script.silent_after:
            self._silent = True
            return
        if script.invalid_sequence_after == msg.seq:
            script.invalid_sequence_after = None
            self._ack(mission_type, mavlink2.MAV_MISSION_INVALID_SEQUENCE)
        if len(items) < count:
            self._request(len(items), mission_type)
            return
        self._receiving = None
        if not script.drop_final_ack:
            self._ack(mission_type, mavlink2.MAV_MISSION_ACCEPTED)

    def _send_item(self, seq: int, mission_type: int) -> None:
        it = self.stored[mission_type][seq]
        if self.script.ardupilot_readback:
            it = _as_ardupilot_returns(it, seq, mission_type, self.HOME)
        it = replace(it, **self.script.corrupt_readback.get(seq, {}))
        self.conn.mav.mission_item_int_send(
            255, 190, seq, it.frame, it.command, 0, 1, *it.params,
            round(it.lat * 1e7), round(it.lon * 1e7), it.alt, mission_type,
        )  # fmt: skip


def _as_ardupilot_returns(it: MissionItem, seq: int, mission_type: int, home: tuple) -> MissionItem:
    """The reference's observations: home at mission seq 0, 6 -> 3, DO_ items in frame 0, fence z = 0."""
    if mission_type == MissionType.MISSION and seq == 0:
        return MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=home[0], lon=home[1], alt=home[2])
    if mission_type == MissionType.FENCE:
        return replace(it, frame=Frame.GLOBAL, alt=0.0)
    if not has_position(it.command):
        return replace(it, frame=Frame.GLOBAL)
    return replace(it, frame={6: 3, 5: 0}.get(it.frame, it.frame))


def _mission(n: int = 12) -> list[MissionItem]:
    home = MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=45.0, lon=7.0)
    items = [home]
    for i in range(1, n):
        if i % 4 == 0:
            items.append(
                MissionItem(Command.DO_CHANGE_SPEED, Frame.GLOBAL_RELATIVE_ALT_INT, (1.0, 1.5, -1.0, 0.0))
            )
        else:
            items.append(MissionItem(Command.NAV_WAYPOINT, params=(0.0, 0.0, 0.0, math.nan),
                                     lat=45.0703 + i * 1.1e-6, lon=7.6101 + i * 1.3e-6, alt=1.0))  # fmt: skip
    return items


def _same_items(a: list[MissionItem], b: list[MissionItem], mission_type=MissionType.MISSION) -> bool:
    """Equal item by item, seq 0 included (NaN params equal, float32 tolerance)."""
    pairs = zip(a, b, strict=True) if len(a) == len(b) else []
    return len(a) == len(b) and all(item_difference(x, y, mission_type) is None for x, y in pairs)


def _client(vehicle: ScriptedVehicle, **kw) -> tuple[VehicleLink, MissionClient]:
    link = VehicleLink(vehicle.connection)
    link.wait_heartbeat(2.0)
    return link, MissionClient(link, **{**FAST, **kw})


def test_invalid_sequence_mid_upload_is_not_final():
    with ScriptedVehicle(Script(invalid_sequence_after=3)) as vehicle:
        link, client = _client(vehicle)
        with link:
            result = client.upload_verified(_mission())
    assert result.ok, result.message
    assert mavlink2.MAV_MISSION_INVALID_SEQUENCE in vehicle.acks_sent
    assert _same_items(vehicle.stored[0], _mission())


def test_legacy_mission_request_is_answered_with_mission_item_int():
    with ScriptedVehicle(Script(legacy_requests=True)) as vehicle:
        link, client = _client(vehicle)
        with link:
            result = client.upload_verified(_mission())
    assert result.ok, result.message
    assert set(vehicle.requests_sent) == {"MISSION_REQUEST"}
    assert "MISSION_ITEM" not in vehicle.received and vehicle.received.count("MISSION_ITEM_INT") >= 12


def test_ardupilot_style_readback_is_normalised():
    # home replaced at seq 0, frame 6 -> 3, DO_CHANGE_SPEED -> frame 0, fence -> frame 0 and alt 0
    fence = [MissionItem(5001, 5, (4.0, 0.0, 0.0, 0.0), 45.0 + i * 1e-4, 7.0, alt=3.0) for i in range(4)]
    with ScriptedVehicle(Script(ardupilot_readback=True)) as vehicle:
        link, client = _client(vehicle)
        with link:
            mission = client.upload_verified(_mission())
            fenced = client.upload_verified(fence, MissionType.FENCE)
    assert mission.ok and fenced.ok, (mission.message, fenced.message)
    assert mission.items[0].lat == pytest.approx(ScriptedVehicle.HOME[0]) and mission.items[1].frame == 3


def test_readback_mismatch_names_seq_and_field():
    with ScriptedVehicle(Script(corrupt_readback={3: {"lat": 45.0703 + 3 * 1.1e-6 + 2e-7}})) as vehicle:
        link, client = _client(vehicle)
        with link:
            result = client.upload_verified(_mission())
    assert not result.ok
    assert "item 3 differs: lat" in result.message


@pytest.mark.parametrize("result_code, name", [(mavlink2.MAV_MISSION_DENIED, "DENIED"),
                                               (mavlink2.MAV_MISSION_ERROR, "ERROR")])  # fmt: skip
def test_refused_count_fails_naming_the_ack(result_code, name):
    with ScriptedVehicle(Script(count_answers=[result_code])) as vehicle:
        link, client = _client(vehicle)
        with link:
            result = client.upload_verified(_mission())
    assert not result.ok
    assert f"MISSION_ACK {name}" in result.message and "nothing was stored" in result.message


@pytest.mark.parametrize(
    "result_code, name",
    [(mavlink2.MAV_MISSION_UNSUPPORTED_FRAME, "UNSUPPORTED_FRAME"),
     (mavlink2.MAV_MISSION_OPERATION_CANCELLED, "OPERATION_CANCELLED")],
)  # fmt: skip
def test_refused_item_fails_and_warns_of_a_partial_mission(result_code, name):
    with ScriptedVehicle(Script(refuse_item=(5, result_code))) as vehicle:
        link, client = _client(vehicle)
        with link:
            result = client.upload(_mission())
    assert not result.ok
    assert f"MISSION_ACK {name}" in result.message and "may be partial" in result.message


def test_no_space_within_grace_then_accepted():
    no_space = mavlink2.MAV_MISSION_NO_SPACE
    with ScriptedVehicle(Script(count_answers=[no_space, no_space])) as vehicle:
        link, client = _client(vehicle, no_space_grace=2.0)
        with link:
            result = client.upload_verified(_mission())
    assert result.ok, result.message
    assert vehicle.received.count("MISSION_COUNT") >= 3 and result.retransmissions >= 2


def test_persistent_no_space_fails_after_grace():
    with ScriptedVehicle(Script(count_answers=[mavlink2.MAV_MISSION_NO_SPACE] * 100)) as vehicle:
        link, client = _client(vehicle, no_space_grace=0.6)
        with link:
            start = time.monotonic()
            result = client.upload_verified(_mission())
    assert not result.ok
    assert "MISSION_ACK NO_SPACE" in result.message
    assert 0.5 <= time.monotonic() - start < 3.0
    assert vehicle.received.count("MISSION_COUNT") >= 2  # it did retry within the grace


def test_vehicle_silent_mid_upload_reports_partial_mission():
    with ScriptedVehicle(Script(silent_after=5)) as vehicle:
        link, client = _client(vehicle)
        with link:
            start = time.monotonic()
            result = client.upload_verified(_mission())
    assert not result.ok
    assert "stopped answering" in result.message and "may be partial" in result.message
    assert time.monotonic() - start < 3.0
    assert len(vehicle.stored[0]) == 5  # what the vehicle really holds: a partial mission


def test_lost_final_ack_is_settled_by_readback():
    with ScriptedVehicle(Script(drop_final_ack=True)) as vehicle:
        link, client = _client(vehicle, final_ack_wait=0.3)
        with link:
            verified = client.upload_verified(_mission())
            unverified = client.upload(_mission())
    assert verified.ok and unverified.ok, (verified.message, unverified.message)
    for result in (verified, unverified):  # both read back, and say why
        assert "no final MISSION_ACK came, but the read-back matched" in result.note
        assert _same_items(result.items, _mission())


def test_no_heartbeat_times_out_fast():
    start = time.monotonic()
    result = upload(f"udpout:127.0.0.1:{free_udp_port()}", _mission(), heartbeat_timeout=0.3)
    assert not result.ok
    assert "no HEARTBEAT" in result.message
    assert time.monotonic() - start < 2.0


def test_ground_station_heartbeats_are_not_taken_for_the_vehicle():
    with ScriptedVehicle(Script(heartbeat_type=mavlink2.MAV_TYPE_GCS)) as vehicle:
        result = upload(vehicle.connection, _mission(), heartbeat_timeout=0.5)
    assert not result.ok and "no HEARTBEAT" in result.message


def test_upload_sends_mission_fence_and_rally_in_turn():
    fence = [
        MissionItem(5001, 0, (3.0, 0.0, 0.0, 0.0), 45.0 + i * 1e-4, 7.0 + (i % 2) * 1e-4) for i in range(3)
    ]
    rally = [MissionItem(5100, 3, lat=45.01, lon=7.01, alt=10.0)]
    with ScriptedVehicle() as vehicle:
        result = upload(vehicle.connection, _mission(), fence, rally, heartbeat_timeout=2.0)
    assert result.ok, result.message
    assert [t.mission_type for t in result.transfers] == [
        MissionType.MISSION,
        MissionType.FENCE,
        MissionType.RALLY,
    ]
    assert _same_items(vehicle.stored[1], fence, MissionType.FENCE)
    assert _same_items(vehicle.stored[2], rally, MissionType.RALLY)
    assert result.read_back(MissionType.RALLY)[0].alt == pytest.approx(10.0)


# -- MAVLink 2 signing -------------------------------------------------------------------------------

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def _one_heartbeat(signing_key: bytes | None) -> bytes:
    """The raw bytes of one ground-station HEARTBEAT as a peer on the other end receives them."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(2.0)
        with VehicleLink(
            f"udpout:127.0.0.1:{peer.getsockname()[1]}", signing_key=signing_key, signing_link_id=7
        ) as link:
            link.send_heartbeat_if_due()
            return peer.recvfrom(512)[0]


def _parse(raw: bytes, key: bytes | None) -> tuple[str, mavlink2.MAVLink]:
    receiver = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    receiver.robust_parsing = True
    if key is not None:
        receiver.signing.secret_key = key
        receiver.signing.timestamp = 0  # accept any recent stream
    msg = receiver.parse_char(bytearray(raw))
    return (msg.get_type() if msg else "nothing"), receiver


def test_signed_messages_carry_the_signature_and_only_the_key_holder_accepts_them():
    raw = _one_heartbeat(KEY)
    assert raw[0] == 0xFD and raw[2] & mavlink2.MAVLINK_IFLAG_SIGNED  # MAVLink 2, incompat flag "signed"
    assert len(raw) == 10 + raw[1] + 2 + 13  # header, payload, CRC, 13-byte signature block
    assert raw[-13] == 7  # the link id
    assert _parse(raw, KEY)[0] == "HEARTBEAT"
    kind, receiver = _parse(raw, OTHER_KEY)
    assert kind == "BAD_DATA" and receiver.signing.badsig_count == 1


def test_without_a_key_nothing_is_signed():
    raw = _one_heartbeat(None)
    assert raw[0] == 0xFD and not raw[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    assert len(raw) == 10 + raw[1] + 2


def test_signed_upload_to_a_vehicle_with_the_same_key():
    with ScriptedVehicle(Script(signing_key=KEY)) as vehicle:
        result = upload(vehicle.connection, _mission(), signing_key=KEY, heartbeat_timeout=2.0)
    assert result.ok, result.message
    assert _same_items(vehicle.stored[0], _mission())


def test_vehicle_with_another_key_rejects_us_and_we_reject_it():
    with ScriptedVehicle(Script(signing_key=OTHER_KEY)) as vehicle:
        result = upload(vehicle.connection, _mission(), signing_key=KEY, heartbeat_timeout=0.5)
    assert not result.ok and "signed with another key" in result.message
    assert vehicle.received == []  # not one of our messages got past the vehicle's signature check
    assert vehicle.conn.mav.signing.badsig_count > 0


def test_unsigned_vehicle_is_named_when_we_sign():
    with ScriptedVehicle() as vehicle:
        result = upload(vehicle.connection, _mission(), signing_key=KEY, heartbeat_timeout=0.5)
    assert not result.ok and "sends unsigned messages" in result.message
