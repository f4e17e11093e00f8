"""Mission, fence and rally transfers with an autopilot over the MAVLink mission protocol.

Upload (sender): MISSION_COUNT, then the vehicle asks for each item and is answered
with MISSION_ITEM_INT; MISSION_ACK ends it. Download (reader): MISSION_REQUEST_LIST ->
MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ITEM_INT, and the ground station ends it
with MISSION_ACK. Clear: MISSION_CLEAR_ALL -> MISSION_ACK. Every wait is bounded: a lost message is
sent again after the link's resend interval, and a vehicle that says nothing that moves a transfer
on for `silence_timeout` fails it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.reader import ACCEPTED, ItemReader, Requester, TransferFailed, refusal
from headland.mission.mavlink.sender import ItemSender, UploadRefused, UploadSilent
from headland.mission.mavlink.timing import ResendTimer
from headland.mission.mavlink.verify import first_difference

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total), e.g. ("upload mission", 120, 500); for a progress bar."""


@dataclass
class TransferResult:
    """What one upload, download or clear of one mission type came to.

    `items` is the read-back (after a verified or an unconfirmed upload) or the download;
    `retransmissions` counts messages sent more than once, whether on our timeout or because the
    vehicle asked again. `note` says what a successful transfer met on the way (a lost final ACK).
    """

    ok: bool
    message: str
    mission_type: MissionType
    retransmissions: int = 0
    elapsed: float = 0.0
    items: list[MissionItem] = field(default_factory=list)
    note: str = ""


def _partial(sender: ItemSender) -> str:
    """What a broken-off upload may have left on the vehicle: items are stored as they arrive."""
    if not sender.sent_at:
        return "nothing was stored"
    kind = sender.mission_type.name.lower()
    sent = f"{len(sender.sent_at)} of {len(sender.items)} items sent"
    return f"the {kind} on the vehicle may be partial ({sent}): upload again"


def _unconfirmed(items: list[MissionItem], mission_type: MissionType, why: str) -> str:
    """'all 500 mission items were sent but no final MISSION_ACK came'."""
    return f"all {len(items)} {mission_type.name.lower()} items were sent but {why}"


class MissionClient:
    """Uploads, downloads and clears missions, fences and rally points on the link's autopilot.

    silence_timeout: seconds the vehicle may go without moving a transfer on before it fails (and
    at least MIN_RESENDS resends: on a slow, lossy link a few seconds can hold too few tries).
    resend_min / resend_max: bounds of the resend interval, which follows the measured round trip.
    no_space_grace: a freshly booted ArduPilot answers NO_SPACE until its mission storage is ready;
    MISSION_COUNT is sent again for this many seconds before NO_SPACE counts as a real refusal.
    final_ack_wait: after the last item, how long to wait for the final MISSION_ACK; when that ACK
    is lost (or ArduPilot answers a resent item with ERROR), the read-back decides, verified or not.
    read_deadline: the longest one download or read-back may take in all; it goes on while the
    vehicle answers, however often the link breaks it off. An upload the vehicle drops while it
    still beats is started again within the same time.
    """

    def __init__(
        self,
        link: VehicleLink,
        *,
        silence_timeout: float = 5.0,
        resend_min: float = 0.01,
        resend_max: float = 1.0,
        no_space_grace: float = 3.0,
        final_ack_wait: float = 2.0,
        read_deadline: float = 120.0,
        progress: Progress | None = None,
    ) -> None:
        self.link = link
        self.silence_timeout = silence_timeout
        self.final_ack_wait = final_ack_wait
        self.read_deadline = read_deadline
        self.no_space_grace = no_space_grace
        self.progress = progress
        # One timer for all transfers: what one learns about the link, the next one uses.
        self.timer = ResendTimer(minimum=resend_min, maximum=resend_max)
        self._retransmissions = 0
        self._note = ""

    def upload(
        self, items: list[MissionItem], mission_type: MissionType = MissionType.MISSION
    ) -> TransferResult:
        """Send `items` (seq = index); ok when the autopilot ACCEPTED them.

        Without that ACCEPTED (lost, or ArduPilot's ERROR to a resent item) the items are read back,
        and ok means the vehicle holds exactly them: an upload that may have worked is never
        reported as failed when the vehicle can say.
        """

        def transfer() -> list[MissionItem]:
            unconfirmed = self._upload(items, mission_type)
            return [] if unconfirmed is None else self._settle(items, mission_type, unconfirmed)

        return self._run(mission_type, transfer)

    def download(self, mission_type: MissionType = MissionType.MISSION) -> TransferResult:
        """Read the vehicle's items of one mission type."""
        return self._run(mission_type, lambda: self._download(mission_type, "download"))

    def clear(self, mission_type: MissionType = MissionType.MISSION, verify: bool = True) -> TransferResult:
        """MISSION_CLEAR_ALL for one type; with `verify`, read back that nothing is left.

        ArduPilot keeps its home as mission item 0 after a clear, so one MISSION item may remain.
        """
        return self._run(mission_type, lambda: self._clear(mission_type, verify))

    def upload_verified(
        self, items: list[MissionItem], mission_type: MissionType = MissionType.MISSION
    ) -> TransferResult:
        """Upload, read back and compare item by item; ok only when the read-back matches."""
        return self._run(mission_type, lambda: self._upload_verified(items, mission_type))

    def _run(self, mission_type: MissionType, transfer: Callable[[], list[MissionItem]]) -> TransferResult:
        start = time.monotonic()
        self._retransmissions, self._note = 0, ""
        try:
            items, ok, message = transfer(), True, "ok"
        except TransferFailed as err:
            items, ok, message = [], False, str(err)
        elapsed = time.monotonic() - start
        return TransferResult(ok, message, mission_type, self._retransmissions, elapsed, items, self._note)

    def _upload_verified(self, items: list[MissionItem], mission_type: MissionType) -> list[MissionItem]:
        unconfirmed = self._upload(items, mission_type)
        if unconfirmed is not None:
            return self._settle(items, mission_type, unconfirmed)
        read_back = self._download(mission_type, "read back")
        difference = first_difference(items, read_back, mission_type)
        if difference is not None:
            raise TransferFailed(f"{mission_type.name.lower()} upload not verified: {difference}")
        return read_back

    def _settle(self, items: list[MissionItem], mission_type: MissionType, why: str) -> list[MissionItem]:
        """Read back an upload that was not confirmed: the same items are a success, with a note."""
        kind = mission_type.name.lower()
        sent = _unconfirmed(items, mission_type, why)
        partial = f"the {kind} on the vehicle may be partial: upload again"
        try:
            read_back = self._download(mission_type, "read back")
        except TransferFailed as err:
            raise TransferFailed(f"{sent}, and the read-back failed ({err}): {partial}") from None
        difference = first_difference(items, read_back, mission_type)
        if difference is not None:
            raise TransferFailed(f"{sent}, and the {difference}: {partial}")
        self._note = f"{kind}: {why}, but the read-back matched the upload (its final ACCEPTED was lost)"
        return read_back

    def _upload(self, items: list[MissionItem], mission_type: MissionType) -> str | None:
        """Upload (see ItemSender); None when the final ACK confirmed it, else why it is unconfirmed.

        A vehicle that stops asking for items but still beats has dropped the upload (MAVSDK does
        after a few out-of-sequence items in a row): it is started again with MISSION_COUNT, until
        read_deadline.
        """
        kind = mission_type.name.lower()
        progress = self.progress
        deadline = time.monotonic() + self.read_deadline
        while True:
            sender = ItemSender(
                self.link, self.timer, items, mission_type, silence_timeout=self.silence_timeout,
                final_ack_wait=self.final_ack_wait, no_space_grace=self.no_space_grace,
                progress=(lambda done, total: progress(f"upload {kind}", done, total)) if progress else None,
            )  # fmt: skip
            try:
                return sender.run()
            except UploadRefused as refused:
                raise TransferFailed(
                    f"{refusal(refused.result, f'the {kind} upload')}: {_partial(sender)}"
                ) from None
            except UploadSilent:
                if time.monotonic() < deadline and self._still_beating():
                    continue
                silent = f"nothing for {self.silence_timeout:g} s"
                raise TransferFailed(
                    f"autopilot stopped answering during the {kind} upload ({silent}): {_partial(sender)}"
                ) from None
            finally:
                self._retransmissions += sender.retransmissions

    def _still_beating(self) -> bool:
        """A HEARTBEAT within the silence timeout (one a second; on a lossy link some are lost).

        One read while the upload waited counts: the vehicle beat all through its silence.
        """
        if time.monotonic() - self.link.heartbeat_at < self.silence_timeout:
            return True
        return self.link.receive({"HEARTBEAT"}, time.monotonic() + self.silence_timeout) is not None

    def _download(self, mission_type: MissionType, stage: str) -> list[MissionItem]:
        stage = f"{stage} {mission_type.name.lower()}"
        progress = self.progress
        reader = ItemReader(
            self.link, self.timer, mission_type, silence_timeout=self.silence_timeout,
            deadline=time.monotonic() + self.read_deadline, any_order=self.link.answers_any_order,
            progress=(lambda done, total: progress(stage, done, total)) if progress else None,
        )  # fmt: skip
        try:
            return reader.run()
        finally:
            self._retransmissions += reader.retransmissions

    def _clear(self, mission_type: MissionType, verify: bool) -> list[MissionItem]:
        kind = mission_type.name.lower()
        link = self.link
        requester = Requester(link, self.timer, self.silence_timeout)

        def send() -> None:
            link.mav.mission_clear_all_send(link.target_system, link.target_component, mission_type)

        def take_ack(msg: mavlink2.MAVLink_message) -> bool | None:
            requester.refuse_error_ack(msg, f"the {kind} clear")
            return True if msg.type == ACCEPTED else None

        try:
            requester.ask(send, take_ack, {"MISSION_ACK"}, mission_type, f"{kind} clear")
        finally:
            self._retransmissions += requester.retransmissions
        if not verify:
            return []
        left = self._download(mission_type, "read back")
        allowed = 1 if mission_type == MissionType.MISSION else 0  # ArduPilot's home stays at seq 0
        if len(left) > allowed:
            raise TransferFailed(f"{kind} clear not verified: {len(left)} items are still on the vehicle")
        return left
