"""The ground station's half of one mission upload: answer the vehicle's requests, resend on silence."""

from __future__ import annotations

import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.timing import MIN_RESENDS, ResendTimer, lossy
from headland.mission.mavlink.verify import degrees_to_e7

ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
INVALID_SEQUENCE = mavlink2.MAV_MISSION_INVALID_SEQUENCE
NO_SPACE = mavlink2.MAV_MISSION_NO_SPACE
ERROR = mavlink2.MAV_MISSION_ERROR
# Why an upload whose items all went out is not confirmed; only a read-back can tell what it left.
NO_FINAL_ACK = "no final MISSION_ACK came"
ERROR_AFTER_LAST = "the autopilot answered a resent item with MISSION_ACK ERROR"
_REPLIES = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"})


class UploadRefused(Exception):
    """The vehicle ended the upload with an error MISSION_ACK (`result`)."""

    def __init__(self, result: int) -> None:
        super().__init__(result)
        self.result = result


class UploadSilent(Exception):
    """The vehicle stopped moving the upload on for the silence timeout."""


class ItemSender:
    """Sends one mission type's items as the vehicle asks for them (MISSION_COUNT first).

    The vehicle drives an upload with MISSION_REQUEST_INT or, on ArduPilot, MISSION_REQUEST (id 40);
    both are answered with MISSION_ITEM_INT. When no request comes within the resend interval, our
    answer or the vehicle's next request was lost, and we cannot tell which; the vehicle may even have
    taken items we sent ahead and lost its requests after them. So every item from the highest one
    asked for up to one past the highest one sent is sent again (at most WINDOW items): whichever the
    vehicle waits for is among them, and it takes them in order. Waiting for the vehicle's own
    re-request instead costs about a second per lost request (ArduPilot, MAVSDK), minutes for a
    500-item upload on a lossy link. The extra items are harmless: ArduPilot answers an unexpected one
    with INVALID_SEQUENCE, which is not final, and MAVSDK ignores it. When the vehicle may be past the
    window, we stop sending for LISTEN seconds so that its own re-request (which MAVSDK holds back
    while items keep arriving) tells us where it is.
    """

    WINDOW = 8
    LISTEN = 1.5  # s: longer than ArduPilot's (1 s) and MAVSDK's (0.5 s) re-request period
    FINAL_QUIET = 1.0  # s without a request after the last item before the resends can end the wait

    def __init__(
        self,
        link: VehicleLink,
        timer: ResendTimer,
        items: list[MissionItem],
        mission_type: MissionType,
        *,
        silence_timeout: float,
        final_ack_wait: float,
        no_space_grace: float,
        progress: Callable[[int, int], None] | None = None,
    ) -> None:
        self.link, self.timer, self.items, self.mission_type = link, timer, items, mission_type
        self.silence_timeout, self.final_ack_wait = silence_timeout, final_ack_wait
        self.no_space_grace, self.progress = no_space_grace, progress
        self.retransmissions = 0
        self.sent_at: dict[int, float] = {}  # when each item was last sent
        self._requested: set[int] = set()
        self._asked = -1  # highest seq the vehicle asked for; -1: none yet, MISSION_COUNT is what to resend
        self._resend_at = 0.0
        self._resent = False
        self._listened = False  # the last silence was spent listening, not resending
        self._waiting_since = 0.0  # last send of what the vehicle should answer next (for the round trip)
        self._moved_on_at = 0.0  # when the vehicle last moved the upload on (silence is measured from it)
        self._resends = 0  # since the vehicle last moved the upload on
        self._final_silences = 0  # resends of the last item in a row without an answer or a request
        self._asked_at = 0.0  # the vehicle's last request
        self._silences = 0  # in this upload

    @property
    def _lossy(self) -> bool:
        """Loss seen on this link: every item then goes out twice (see _send_item)."""
        return lossy(self._silences, len(self._requested))

    @property
    def last_sent(self) -> bool:
        """The last item went out: from now on an ACCEPTED can be the end of this upload."""
        return not self.items or len(self.items) - 1 in self.sent_at

    def run(self) -> str | None:
        """Upload; None on the final ACCEPTED, else why the upload is unconfirmed once the last item was out.

        Unconfirmed: the vehicle fell silent (NO_FINAL_ACK) or answered MISSION_ACK ERROR
        (ERROR_AFTER_LAST). Silent after the last item means `final_ack_wait` s, or sooner MIN_RESENDS
        resends of it in a row without an answer and FINAL_QUIET s without a request: a vehicle still
        waiting for it takes the copy that gets through and answers ACCEPTED (at 30 % loss each way,
        items sent twice, ten resends all unanswered are a chance of 4 in 100,000), and asks for it
        again on its own (MAVSDK every 0.5 s, ArduPilot every second). On a slow link the resends
        take longer than `final_ack_wait`, which then decides. Either way it may hold the whole
        upload or only part of it: the final ACCEPTED may have been lost (MAVSDK does not repeat it,
        and ArduPilot answers the item we then resend with ERROR, since it takes no more items), and
        only a read-back can tell. Raises
        UploadRefused for any other error MISSION_ACK, UploadSilent when the vehicle stops answering
        before the last item.
        """
        start = self._moved_on_at = time.monotonic()
        self._send_count()
        while True:
            now = time.monotonic()
            limit = self.final_ack_wait if self.last_sent else self.silence_timeout
            deadline = self._resend_at
            if self.last_sent and self._final_silences >= MIN_RESENDS:
                if now - max(self._asked_at, start) >= self.FINAL_QUIET:
                    return NO_FINAL_ACK
            if now - self._moved_on_at >= limit:
                if self.last_sent:
                    return NO_FINAL_ACK
                if self._resends >= MIN_RESENDS:
                    raise UploadSilent()
            else:
                deadline = min(deadline, self._moved_on_at + limit)
            msg = self.link.receive(_REPLIES, deadline)
            now = time.monotonic()
            if msg is None:
                if now >= self._resend_at:
                    self._on_silence(now)
            elif msg.mission_type != self.mission_type:
                continue
            elif msg.get_type() == "MISSION_ACK":
                if msg.type == ERROR and self.last_sent:
                    return ERROR_AFTER_LAST
                if self._on_ack(msg.type, now - start):
                    return None
            else:
                self._on_request(msg.seq, now)

    def _send_count(self, resend: bool = False) -> None:
        link = self.link
        count = len(self.items)
        link.mav.mission_count_send(link.target_system, link.target_component, count, self.mission_type)
        self._sent(time.monotonic(), resend)

    def _send_item(self, seq: int, resend: bool = False) -> None:
        # On a lossy link most of an upload's time is waiting out lost items (one resend interval
        # each); a second copy makes a lost item rare. The vehicle passes over the copy (MAVSDK
        # ignores it, ArduPilot answers INVALID_SEQUENCE, which is not final).
        it, link = self.items[seq], self.link
        for _ in range(2 if self._lossy else 1):
            link.mav.mission_item_int_send(
                link.target_system, link.target_component, seq, it.frame, it.command, 0, int(it.autocontinue),
                *it.params, degrees_to_e7(it.lat), degrees_to_e7(it.lon), it.alt, self.mission_type,
            )  # fmt: skip
        self.retransmissions += self._lossy
        self.sent_at[seq] = time.monotonic()
        self._sent(self.sent_at[seq], resend)

    def _sent(self, now: float, resend: bool) -> None:
        self._waiting_since, self._resent = now, resend
        self._resend_at = now + self.timer.interval

    def _on_silence(self, now: float) -> None:
        self.timer.timed_out()
        self._silences += 1
        self._resends += 1
        if self._asked < 0:
            self._send_count(resend=True)
            self.retransmissions += 1
            return
        reach = min(max(self.sent_at) + 1, len(self.items) - 1)  # the furthest the vehicle can be waiting
        top = min(reach, self._asked + self.WINDOW - 1)
        if top < reach and not self._listened:
            self._listened = True  # the vehicle may be past the window: let its re-request say where
            self._resend_at = now + self.LISTEN
            return
        self._listened = False
        for seq in range(self._asked, top + 1):
            self.retransmissions += seq in self.sent_at
            self._send_item(seq, resend=True)
        self._final_silences += top == len(self.items) - 1

    def _on_ack(self, result: int, since_start: float) -> bool:
        """True when the ACK ends the upload well; raises for a refusal."""
        if result == INVALID_SEQUENCE:
            return False  # ArduPilot: an item out of order (one we sent ahead); it asks again, not final
        if result == ACCEPTED:
            if self.last_sent and self.progress:
                self.progress(len(self.items), len(self.items))
            return self.last_sent  # before the last item: a late duplicate of an earlier transfer's ACK
        if result == NO_SPACE and not self.sent_at and since_start < self.no_space_grace:
            time.sleep(min(0.5, self.no_space_grace / 4))  # storage not ready yet after boot: ask again
            self._send_count()
            self.retransmissions += 1
            self._moved_on_at = time.monotonic()  # the vehicle is there, only not ready: not silence
            return False
        raise UploadRefused(result)

    def _on_request(self, seq: int, now: float) -> None:
        """Answer a request; one for a seq not asked for before moves the upload on."""
        if seq >= len(self.items):
            return  # a stray request from an earlier, longer upload
        self._final_silences, self._asked_at = 0, now  # the vehicle asks: it is still in the upload
        if seq not in self._requested:
            self.timer.answered(now - self._waiting_since, self._resent)
            self._requested.add(seq)
            self._moved_on_at, self._resends = now, 0
        if seq > self._asked and self.progress:
            self.progress(seq, len(self.items))  # the vehicle holds the items before the one it asks for
        self._asked = max(self._asked, seq)
        if seq in self.sent_at and now - self.sent_at[seq] < self.timer.interval:
            # Already on its way (sent ahead, or a duplicated request): answering every copy would
            # double each item from here on. Should this copy be lost, the resend timer covers it.
            self._resend_at = now + self.timer.interval
            return
        self.retransmissions += seq in self.sent_at  # asked again: our answer was lost
        self._send_item(seq)
