"""Asking the vehicle and waiting for its answer, with resends; the mission download built on that."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import TypeVar

from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.timing import MIN_RESENDS, ResendTimer

T = TypeVar("T")
ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
INVALID_SEQUENCE = mavlink2.MAV_MISSION_INVALID_SEQUENCE
# What a refusal means for the person at the ground station.
_ACK_HINTS = {
    mavlink2.MAV_MISSION_NO_SPACE: "more items than the autopilot can store",
    mavlink2.MAV_MISSION_DENIED: "another ground station is transferring, or the vehicle is busy",
    mavlink2.MAV_MISSION_UNSUPPORTED_FRAME: "an item uses a frame the autopilot does not accept",
    mavlink2.MAV_MISSION_UNSUPPORTED: "the autopilot does not accept this command or mission type",
    mavlink2.MAV_MISSION_OPERATION_CANCELLED: "the autopilot gave up waiting for items",
}


class TransferFailed(Exception):
    """A transfer ended without success; the message says why, in words for the field."""


class _Stalled(Exception):
    """An item went unanswered through many resends: the vehicle may have abandoned the download."""


def ack_name(result: int) -> str:
    """MAV_MISSION_RESULT value as the short name ground stations show, e.g. 14 -> 'DENIED'."""
    entry = mavlink2.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name.removeprefix("MAV_MISSION_") if entry else f"result {result}"


def refusal(result: int, what: str) -> str:
    """'autopilot refused the fence upload: MISSION_ACK DENIED (...)'."""
    hint = _ACK_HINTS.get(result)
    text = f"autopilot refused {what}: MISSION_ACK {ack_name(result)}"
    return f"{text} ({hint})" if hint else text


def item_from_message(msg: mavlink2.MAVLink_mission_item_int_message) -> MissionItem:
    return MissionItem(
        command=msg.command, frame=msg.frame, params=(msg.param1, msg.param2, msg.param3, msg.param4),
        lat=msg.x / 1e7, lon=msg.y / 1e7, alt=msg.z, autocontinue=bool(msg.autocontinue),
    )  # fmt: skip


class Requester:
    """Sends one request at a time to the vehicle and waits for the answer, sending again on timeout.

    `retransmissions` counts every message sent more than once (nudges included).
    """

    def __init__(self, link: VehicleLink, timer: ResendTimer, silence_timeout: float) -> None:
        self.link, self.timer, self.silence_timeout = link, timer, silence_timeout
        self.retransmissions = 0

    def ask(
        self,
        send: Callable[[], None],
        accept: Callable[[mavlink2.MAVLink_message], T | None],
        types: set[str],
        mission_type: MissionType,
        what: str,
        nudge: Callable[[], None] | None = None,
        stall_after: int | None = None,
    ) -> T:
        """Send, and return what `accept` makes of the first fitting answer.

        `accept` returns None for a message that is not the answer (a late duplicate) and may raise
        TransferFailed for a refusal. `nudge` goes out before every NUDGE_EVERY-th resend (see
        read_items); after `stall_after` resends without an answer, _Stalled is raised. The vehicle
        counts as silent after `silence_timeout` s and at least MIN_RESENDS resends.
        """
        sent_at = started = time.monotonic()
        resends = 0
        send()
        while True:
            now = time.monotonic()
            if now - started >= self.silence_timeout and resends >= MIN_RESENDS:
                silence = f"nothing for {now - started:.1f} s"
                raise TransferFailed(f"autopilot stopped answering during the {what} ({silence})")
            msg = self.link.receive(types, sent_at + self.timer.interval)
            now = time.monotonic()
            if msg is not None:
                answer = accept(msg) if msg.mission_type == mission_type else None
                if answer is not None:
                    self.timer.answered(now - sent_at, resent=resends > 0)
                    return answer
            elif now >= sent_at + self.timer.interval:
                if stall_after is not None and resends >= stall_after:
                    raise _Stalled()
                self.timer.timed_out()
                resends += 1
                if nudge is not None and resends % NUDGE_EVERY == 0:
                    nudge()
                    self.retransmissions += 1
                send()
                self.retransmissions += 1
                sent_at = now

    @staticmethod
    def refuse_error_ack(msg: mavlink2.MAVLink_message, what: str) -> None:
        """An ACK amid a download or clear: a refusal, unless a stray ACCEPTED or INVALID_SEQUENCE."""
        if msg.type not in (ACCEPTED, INVALID_SEQUENCE):
            raise TransferFailed(refusal(msg.type, what))


# MAVSDK's mission server answers a request for one item at most five times in a row and then
# abandons the whole download, silently; a request for another item in between resets that count.
# So every third resend of item k is preceded by a request for item k - 1 (for item 0, for the list
# again). Not every resend: the requests for k - 1 count too, and when those for k are lost they
# pile up. That makes abandoning rare, not impossible: when an item stays unanswered for
# STALL_AFTER resends, the download starts over with MISSION_REQUEST_LIST and walks the items again
# from 0, which MAVSDK requires (after a list it answers only in order). ArduPilot answers any
# request at any time, so for it the extra requests cost one message each.
NUDGE_EVERY = 3
STALL_AFTER = 12
MAX_RESTARTS = 3


def read_items(
    requester: Requester, mission_type: MissionType, progress: Callable[[int, int], None] | None = None
) -> list[MissionItem]:
    """Download one mission type, reporting progress(items read, total); ends with MISSION_ACK ACCEPTED."""
    kind = mission_type.name.lower()
    link = requester.link
    what = f"{kind} download"

    def send_list() -> None:
        link.mav.mission_request_list_send(link.target_system, link.target_component, mission_type)

    def send_request(seq: int) -> None:
        link.mav.mission_request_int_send(link.target_system, link.target_component, seq, mission_type)

    def take_count(msg: mavlink2.MAVLink_message) -> int | None:
        if msg.get_type() == "MISSION_ACK":
            return requester.refuse_error_ack(msg, f"the {what}")
        return msg.count

    def take_item(msg: mavlink2.MAVLink_message, seq: int) -> MissionItem | None:
        if msg.get_type() == "MISSION_ACK":
            return requester.refuse_error_ack(msg, f"the {what}")
        return item_from_message(msg) if msg.seq == seq else None

    items: list[MissionItem] = []
    restarts = 0
    count = requester.ask(send_list, take_count, {"MISSION_COUNT", "MISSION_ACK"}, mission_type, what)
    seq = 0
    while seq < count:
        try:
            nudge = partial(send_request, seq - 1) if seq else send_list
            item = requester.ask(
                partial(send_request, seq), partial(take_item, seq=seq), {"MISSION_ITEM_INT", "MISSION_ACK"},
                mission_type, what, nudge=nudge, stall_after=STALL_AFTER,
            )  # fmt: skip
        except _Stalled:
            restarts += 1
            if restarts > MAX_RESTARTS:
                broke = f"the {what} broke off at item {seq} {restarts} times: the link is too poor"
                raise TransferFailed(broke) from None
            fresh = requester.ask(send_list, take_count, {"MISSION_COUNT", "MISSION_ACK"}, mission_type, what)
            if fresh != count:  # the vehicle's items changed under us: read them all again
                items, count = [], fresh
            seq = 0
            continue
        if seq < len(items):
            items[seq] = item  # walking again after a restart
        else:
            items.append(item)
            if progress:
                progress(len(items), count)
        seq += 1
    # Nothing confirms that the vehicle got this ACK, and one that waits for it (MAVSDK) stays busy
    # for seconds when it is lost, refusing the next transfer; a second copy makes that rare.
    for _ in range(2):
        link.mav.mission_ack_send(link.target_system, link.target_component, ACCEPTED, mission_type)
    return items
