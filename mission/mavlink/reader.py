"""Asking the vehicle and waiting for its answer; the mission download with several requests in flight."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.timing import MIN_RESENDS, ResendTimer, lossy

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
# ACKs that arrive during a download but do not end it. Late answers to the upload's last resends
# (ACCEPTED, INVALID_SEQUENCE, and ERROR, ArduPilot's answer to an item after a completed upload),
# and "busy": DENIED while the vehicle still takes an upload (ArduPilot), OPERATION_CANCELLED when it
# gives that upload up. Asking again gets the answer once the vehicle is free.
_NOT_FINAL_IN_DOWNLOAD = frozenset({
    ACCEPTED, INVALID_SEQUENCE, mavlink2.MAV_MISSION_ERROR, mavlink2.MAV_MISSION_DENIED,
    mavlink2.MAV_MISSION_OPERATION_CANCELLED,
})  # fmt: skip
_DOWNLOAD_REPLIES = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK", "HEARTBEAT"})


class TransferFailed(Exception):
    """A transfer ended without success; the message says why, in words for the field."""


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
    """Sends one request to the vehicle and waits for the answer, sending again on timeout (the clear).

    `retransmissions` counts every message sent more than once.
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
    ) -> T:
        """Send, and return what `accept` makes of the first fitting answer.

        `accept` returns None for a message that is not the answer (a late duplicate) and may raise
        TransferFailed for a refusal. The vehicle counts as silent after `silence_timeout` s and at
        least MIN_RESENDS resends.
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
                self.timer.timed_out()
                resends += 1
                send()
                self.retransmissions += 1
                sent_at = now

    @staticmethod
    def refuse_error_ack(msg: mavlink2.MAVLink_message, what: str) -> None:
        """An ACK amid a clear: a refusal, unless a stray ACCEPTED or INVALID_SEQUENCE."""
        if msg.type not in (ACCEPTED, INVALID_SEQUENCE):
            raise TransferFailed(refusal(msg.type, what))


@dataclass
class _Request:
    sent_at: float
    resent: bool
    overtaken: int = 0  # answers since then to requests sent after this one


class ItemReader:
    """Downloads one mission type with up to WINDOW item requests in flight.

    Nothing in the download protocol limits the ground station to one request at a time, and on a
    lossy link waiting out a lost answer before asking for the next item is what makes a read-back
    slow. Vehicles differ in what they answer, though:
    - ArduPilot (`any_order`) answers any MISSION_REQUEST_INT at any time, so only missing items are
      asked for, each resent on its own when its answer is overdue or when OVERTAKEN answers to later
      requests have come (a lost answer is then found in a round trip, not a timeout).
    - MAVSDK answers only a request for the item after the last one it answered, or for an earlier
      one (which sets it back there), and abandons the download after five backward requests in a row
      (a request for the item it expects between them clears the count) or 2.5 s without requests;
      after that it answers MISSION_REQUEST_LIST again, and then only from item 0. So up to WALK
      requests walk forward in order from where an item went missing, items already held included
      (go-back-N; a longer walk has more to walk again after each loss); once walks go back often
      (timing.lossy), every request goes out twice, the walk's first one included (when it is lost,
      the rest of the walk is ignored until the timeout). A walk is trusted only once its first item
      arrived, since answers to the previous walk's requests are still on the way. After
      RELIST_AFTER timeouts in a row without an item, the list is asked for again: an answer says
      the vehicle started over, and the walk goes back to 0 (ArduPilot answers it too, which
      changes nothing). A timeout after that list goes back to 0 as well: a vehicle that started
      over and lost its MISSION_COUNT to us answers a request for item 0 and nothing else (MAVSDK
      ignores every list and every later request then, until it gives that download up 2.5 s later).
    The download never counts break-offs: it goes on while the vehicle answers anything (HEARTBEATs
    included) and stops at `deadline` (time.monotonic()) or after `silence_timeout` s of silence.
    """

    WINDOW = 16
    WALK = 8
    OVERTAKEN = 2  # one answer overtaking another is reordering; two mean the first was lost
    RELIST_AFTER = 4

    def __init__(
        self,
        link: VehicleLink,
        timer: ResendTimer,
        mission_type: MissionType,
        *,
        silence_timeout: float,
        deadline: float,
        any_order: bool,
        progress: Callable[[int, int], None] | None = None,
    ) -> None:
        self.link, self.timer, self.mission_type = link, timer, mission_type
        self.silence_timeout, self.deadline, self.any_order = silence_timeout, deadline, any_order
        self.progress = progress
        self.retransmissions = 0
        self.what = f"{mission_type.name.lower()} download"
        self._items: list[MissionItem | None] = []
        self._count: int | None = None  # None until the vehicle's MISSION_COUNT came
        self._held = 0
        self._lowest_missing = 0
        self._requests: dict[int, _Request] = {}  # requests waiting for their item
        self._ever_requested: set[int] = set()
        self._cursor = 0  # the next seq to request for the first time (or, walking, again)
        self._walk_from = 0  # where the current walk started (in order only)
        self._previous_walk_from = 0
        self._walk_top = -1  # highest item answered in the current walk once it is trusted
        self._walk_trusted = True
        self._walk_backs = 0
        self._list_sent_at = 0.0
        self._relisted = False  # a MISSION_REQUEST_LIST went out after the count was known
        self._since_relist = 0  # timeouts since that list, without an answer
        self._heard_at = 0.0  # the vehicle's last message of any kind
        self._timeouts = 0  # in a row, without an item or count in between
        self._busy_ack: int | None = None  # the last not-final ACK, to explain a deadline

    def run(self) -> list[MissionItem]:
        """The items, seq = index; ends with MISSION_ACK ACCEPTED to the vehicle."""
        self._heard_at = time.monotonic()
        self._send_list()
        while self._count is None or self._held < self._count:
            now = time.monotonic()
            self._check_limits(now)
            msg = self.link.receive(_DOWNLOAD_REPLIES, self._wake_at())
            now = time.monotonic()
            if msg is None:
                if now >= self._resend_due():
                    self._on_timeout(now)
                continue
            self._heard_at = now
            if msg.get_type() == "HEARTBEAT" or msg.mission_type != self.mission_type:
                continue
            if msg.get_type() == "MISSION_ACK":
                self._on_ack(msg.type)
            elif msg.get_type() == "MISSION_COUNT":
                self._on_count(msg.count, now)
            else:
                self._on_item(msg, now)
        # Nothing confirms that the vehicle got this ACK, and one that waits for it (MAVSDK) stays busy
        # for seconds when it is lost, refusing the next transfer; a second copy makes that rare.
        link = self.link
        for _ in range(2):
            link.mav.mission_ack_send(link.target_system, link.target_component, ACCEPTED, self.mission_type)
        return [item for item in self._items if item is not None]

    # -- waiting -------------------------------------------------------------------------------------

    def _resend_due(self) -> float:
        """When the oldest request (or, before the count, the list) is overdue."""
        interval = self.timer.interval
        if self._count is None or not self._requests:
            return self._list_sent_at + interval
        return min(r.sent_at for r in self._requests.values()) + interval

    def _wake_at(self) -> float:
        # Silence needs MIN_RESENDS timeouts as well, so checking it at each resend is soon enough.
        return min(self._resend_due(), self.deadline)

    def _check_limits(self, now: float) -> None:
        if now >= self.deadline:
            read = f"{self._held} of {self._count} items read" if self._count is not None else "no count"
            busy = f"; the vehicle answered MISSION_ACK {ack_name(self._busy_ack)}" if self._busy_ack else ""
            raise TransferFailed(f"the {self.what} did not finish by its deadline ({read}{busy})")
        if now - self._heard_at >= self.silence_timeout and self._timeouts >= MIN_RESENDS:
            silence = f"nothing for {now - self._heard_at:.1f} s"
            raise TransferFailed(f"autopilot stopped answering during the {self.what} ({silence})")

    def _on_timeout(self, now: float) -> None:
        self.timer.timed_out()
        self._timeouts += 1
        if self._count is not None and self._timeouts % self.RELIST_AFTER == 0:
            self._relisted = True  # the vehicle may have abandoned the download: does it list again?
            self._since_relist = 0
            self._send_list(resend=True)
        elif self._relisted:
            self._since_relist += 1
        if self._count is None:
            self._send_list(resend=True)
        elif self.any_order:
            interval = self.timer.interval
            for seq, request in list(self._requests.items()):
                if now >= request.sent_at + interval:
                    self._request(seq)
        elif self._relisted and self._since_relist == 1:
            self._walk_back(0)  # the vehicle may have started over and lost its MISSION_COUNT to us
        else:
            seq = min(self._lowest_missing, self._walk_next())
            if self._timeouts > 1:
                # A request of the walk before, overtaken on the way, may have set the vehicle back
                # there: it ignores every later request until asked for one at or before that item.
                seq = min(seq, self._previous_walk_from)
            self._walk_back(seq)

    # -- answers -------------------------------------------------------------------------------------

    def _on_ack(self, result: int) -> None:
        if result not in _NOT_FINAL_IN_DOWNLOAD:
            raise TransferFailed(refusal(result, f"the {self.what}"))
        if result != ACCEPTED and result != INVALID_SEQUENCE:
            self._busy_ack = result

    def _on_count(self, count: int, now: float) -> None:
        first = self._count is None
        if first:
            self.timer.answered(now - self._list_sent_at, resent=self._timeouts > 0)
        elif not self._relisted:
            return  # a late copy of the first answer
        self._relisted = False
        if count != self._count:  # first count, or the vehicle's items changed under us: read them all
            self._count, self._items, self._held, self._lowest_missing = count, [None] * count, 0, 0
            self._ever_requested.clear()
            self._requests.clear()
            self._cursor = 0
        elif self.any_order:
            return  # ArduPilot answered the list as well as the items: nothing to do
        self._timeouts = 0
        if first:
            self._fill_window()
        elif not self.any_order:
            self._walk_back(0)  # the vehicle started over: it answers from item 0 only
        else:
            self._fill_window()

    def _on_item(self, msg: mavlink2.MAVLink_mission_item_int_message, now: float) -> None:
        seq = msg.seq
        if self._count is None or seq >= self._count:
            return  # a stray item from an earlier download
        request = self._requests.pop(seq, None)
        if request is not None:
            self.timer.answered(now - request.sent_at, request.resent)
            self._timeouts = 0
            self._relisted = False  # the vehicle answers the download we walk
        if self._items[seq] is None:
            self._items[seq] = item_from_message(msg)
            self._held += 1
            while self._lowest_missing < self._count and self._items[self._lowest_missing] is not None:
                self._lowest_missing += 1
            if self.progress:
                self.progress(self._held, self._count)
        if self.any_order:
            if request is not None:
                self._count_overtaking(request.sent_at)
        elif request is not None:
            self._walk_answered(seq)
        self._fill_window()

    def _count_overtaking(self, sent_at: float) -> None:
        """Requests sent before one just answered were overtaken; resend those overtaken OVERTAKEN times."""
        for seq, request in list(self._requests.items()):
            if request.sent_at < sent_at:
                request.overtaken += 1
                if request.overtaken >= self.OVERTAKEN:
                    self._request(seq)

    # -- in-order walks (vehicles other than ArduPilot) ----------------------------------------------

    def _walk_next(self) -> int:
        """The item the vehicle should answer next in this walk."""
        return self._walk_top + 1 if self._walk_trusted else self._walk_from

    def _walk_answered(self, seq: int) -> None:
        if not self._walk_trusted:
            if seq != self._walk_from:
                return  # an answer to the previous walk: it says nothing about this one
            self._walk_trusted = True
        if seq > self._walk_top:
            for passed in range(self._walk_top + 1, seq):
                self._requests.pop(passed, None)  # the vehicle went on past it: its answer is not needed
            self._walk_top = seq
        if self._lowest_missing + self.OVERTAKEN <= self._walk_top:
            self._walk_back(self._lowest_missing)  # its answer was lost: the vehicle went on past it

    def _walk_back(self, seq: int) -> None:
        """Start a new walk at `seq`: the vehicle answers it and then the items after it, in order."""
        self._walk_backs += 1
        if seq > self._walk_from:
            self._previous_walk_from = self._walk_from
        self._requests.clear()
        self._walk_from = self._cursor = seq
        self._walk_top = seq - 1
        self._walk_trusted = False
        self._fill_window()

    # -- requests ------------------------------------------------------------------------------------

    def _fill_window(self) -> None:
        if self._count is None:
            return
        if self.any_order:
            while len(self._requests) < self.WINDOW and self._cursor < self._count:
                if self._items[self._cursor] is None and self._cursor not in self._requests:
                    self._request(self._cursor)
                self._cursor += 1
        else:
            while self._cursor < min(self._count, self._walk_next() + self.WALK):
                self._request(self._cursor)
                self._cursor += 1

    def _request(self, seq: int) -> None:
        link = self.link
        # Walking on a lossy link, one lost request would stall the walk until the timeout: requests
        # go out twice. The copy of a request the vehicle answered is a backward request, but the
        # next request, for the item it then expects, clears its count.
        walk_lossy = not self.any_order and lossy(self._walk_backs, self._held)
        copies = 2 if walk_lossy else 1
        for _ in range(copies):
            link.mav.mission_request_int_send(
                link.target_system, link.target_component, seq, self.mission_type
            )
        resent = seq in self._ever_requested
        self.retransmissions += resent + copies - 1
        self._ever_requested.add(seq)
        self._requests[seq] = _Request(time.monotonic(), resent)

    def _send_list(self, resend: bool = False) -> None:
        link = self.link
        link.mav.mission_request_list_send(link.target_system, link.target_component, self.mission_type)
        self.retransmissions += resend
        self._list_sent_at = time.monotonic()
