"""Upload a mission (and optionally its fence and rally points) to a vehicle, verified by read-back."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from headland.mission.items import MissionItem, MissionType
from headland.mission.mavlink.client import MissionClient, Progress, TransferResult
from headland.mission.mavlink.link import MAV_COMP_ID_MISSIONPLANNER, LinkError, VehicleLink

_INT32 = 2**31 - 1


@dataclass
class UploadResult:
    """What uploading one plan to one vehicle came to.

    ok only when every requested transfer succeeded (and, with verify, its read-back matched).
    `transfers` has one entry per mission type attempted, in order MISSION, FENCE, RALLY.
    """

    ok: bool
    message: str
    retransmissions: int
    elapsed: float
    transfers: list[TransferResult]

    def read_back(self, mission_type: MissionType) -> list[MissionItem]:
        """The items read back from the vehicle for one mission type (empty if not uploaded)."""
        return next((t.items for t in self.transfers if t.mission_type == mission_type), [])


def check_items(items: list[MissionItem], mission_type: MissionType) -> None:
    """Raise ValueError, naming the item and field, for what MISSION_ITEM_INT cannot carry."""
    kind = mission_type.name.lower()
    if len(items) > 65535:
        raise ValueError(f"{kind} has {len(items)} items; MAVLink counts at most 65535")
    for seq, it in enumerate(items):
        if not (0 <= it.command <= 65535 and 0 <= it.frame <= 255):
            raise ValueError(f"{kind} item {seq}: command {it.command} / frame {it.frame} out of range")
        for name in ("lat", "lon"):
            value = getattr(it, name)
            if not math.isfinite(value) or abs(value * 1e7) > _INT32:
                raise ValueError(f"{kind} item {seq}: {name} {value} does not fit int32 degrees * 1e7")


def upload(
    connection_string: str,
    mission: list[MissionItem],
    fence: list[MissionItem] | None = None,
    rally: list[MissionItem] | None = None,
    *,
    verify: bool = True,
    progress: Progress | None = None,
    signing_key: bytes | None = None,
    source_system: int = 255,
    source_component: int = MAV_COMP_ID_MISSIONPLANNER,
    target_system: int | None = None,
    target_component: int | None = None,
    heartbeat_timeout: float = 5.0,
    silence_timeout: float = 5.0,
    no_space_grace: float = 3.0,
    read_deadline: float = 120.0,
) -> UploadResult:
    """Connect, wait for the autopilot's HEARTBEAT, then upload mission, fence and rally in turn.

    `fence` / `rally` None leaves that type on the vehicle untouched; an empty list clears it.
    Mission item 0 is the home placeholder (the autopilot replaces it with its home).
    Without `verify` an upload is still read back when its final ACK is lost (see MissionClient.upload).
    `read_deadline`: the longest one read-back may take, s.
    Raises ValueError (ConnectionStringError, ...) for bad input; everything the link or the vehicle
    does wrong comes back as a result with ok False and a message for the field.
    """
    start = time.monotonic()
    plan = [(MissionType.MISSION, mission), (MissionType.FENCE, fence), (MissionType.RALLY, rally)]
    plan = [(t, items) for t, items in plan if items is not None]
    for mission_type, items in plan:
        check_items(items, mission_type)
    link = VehicleLink(
        connection_string,
        source_system=source_system,
        source_component=source_component,
        signing_key=signing_key,
    )
    transfers: list[TransferResult] = []
    try:
        try:
            link.wait_heartbeat(heartbeat_timeout, target_system, target_component)
        except LinkError as err:
            return UploadResult(False, str(err), 0, time.monotonic() - start, [])
        client = MissionClient(
            link, silence_timeout=silence_timeout, no_space_grace=no_space_grace,
            read_deadline=read_deadline, progress=progress,
        )  # fmt: skip
        for mission_type, items in plan:
            result = (
                client.upload_verified(items, mission_type) if verify else client.upload(items, mission_type)
            )
            transfers.append(result)
            if not result.ok:
                break
    finally:
        link.close()
    retransmissions = sum(t.retransmissions for t in transfers)
    elapsed = time.monotonic() - start
    failed = next((t for t in transfers if not t.ok), None)
    if failed is not None:
        return UploadResult(False, failed.message, retransmissions, elapsed, transfers)
    done = ", ".join(f"{mission_type.name.lower()} {len(items)} items" for mission_type, items in plan)
    how = "uploaded and verified by read-back" if verify else "uploaded (accepted, not read back)"
    notes = "".join(f"; {t.note}" for t in transfers if t.note)
    message = (
        f"{done} {how} on {connection_string} ({retransmissions} retransmissions, {elapsed:.1f} s){notes}"
    )
    return UploadResult(True, message, retransmissions, elapsed, transfers)
