"""Compare a mission read back from the autopilot with the one uploaded, as ArduPilot stores it.

The read-back is not byte-for-byte what was sent, and these differences are not errors:
- frames: the *_INT frames come back as their float twins (6 GLOBAL_RELATIVE_ALT_INT -> 3,
  5 GLOBAL_INT -> 0, 11 TERRAIN_ALT_INT -> 10), so fence vertices in 5 or 0 are equal; items without
  a position (DO_, CONDITION_, RETURN_TO_LAUNCH) come back in whatever frame the autopilot likes
  (0), so their frame is not compared;
- mission item 0 is the vehicle's home: the autopilot replaces whatever was uploaded there, so only
  its presence is checked;
- fence vertices come back with alt 0 (a fence has no altitude); rally altitudes are kept in whole
  metres; autocontinue always comes back as 1.
lat / lon must agree to 1e-7 degree (the int32 on the wire); params to float32 precision, NaN == NaN.
"""

from __future__ import annotations

import math

from headland.mission.items import Command, MissionItem, MissionType

_INT_FRAME_TO_FLOAT = {5: 0, 6: 3, 11: 10}
_ALT_TOLERANCE = {MissionType.MISSION: 0.01, MissionType.RALLY: 1.0}  # m; FENCE alt is not compared


def degrees_to_e7(value: float) -> int:
    """Degrees as MISSION_ITEM_INT carries them: int32 degrees * 1e7."""
    return round(value * 1e7)


def has_position(command: int) -> bool:
    """NAV_ commands, fence and rally items carry a position; RTL, DO_ and CONDITION_ commands do not."""
    if command == Command.NAV_RETURN_TO_LAUNCH:
        return False
    return command < 100 or 5000 <= command <= 5004 or command == Command.NAV_RALLY_POINT


def _same_param(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-5)


def _fmt_deg(value_e7: int) -> str:
    return f"{value_e7 / 1e7:.7f}"


def item_difference(sent: MissionItem, got: MissionItem, mission_type: MissionType) -> str | None:
    """The first field in which `got` differs from `sent`, in words, or None when they agree."""
    if sent.command != got.command:
        return f"command {sent.command} sent, {got.command} read back"
    if has_position(sent.command):
        frame_sent = _INT_FRAME_TO_FLOAT.get(sent.frame, sent.frame)
        frame_got = _INT_FRAME_TO_FLOAT.get(got.frame, got.frame)
        if frame_sent != frame_got:
            return f"frame {sent.frame} sent, {got.frame} read back"
    for i, (a, b) in enumerate(zip(sent.params, got.params, strict=True), start=1):
        if not _same_param(a, b):
            return f"param{i} {a:g} sent, {b:g} read back"
    for name in ("lat", "lon"):
        a, b = degrees_to_e7(getattr(sent, name)), degrees_to_e7(getattr(got, name))
        if a != b:
            return f"{name} {_fmt_deg(a)} sent, {_fmt_deg(b)} read back"
    tolerance = _ALT_TOLERANCE.get(mission_type)
    if tolerance is not None and not abs(sent.alt - got.alt) <= tolerance:
        return f"alt {sent.alt:g} sent, {got.alt:g} read back"
    return None


def first_difference(
    sent: list[MissionItem], got: list[MissionItem], mission_type: MissionType
) -> str | None:
    """Where the read-back first differs from the upload, naming the seq and field; None if it matches."""
    kind = mission_type.name.lower()
    if len(sent) != len(got):
        return f"read-back {kind} has {len(got)} items, {len(sent)} were uploaded"
    for seq, (a, b) in enumerate(zip(sent, got, strict=True)):
        if seq == 0 and mission_type == MissionType.MISSION:
            continue  # home: the autopilot fills it in
        difference = item_difference(a, b, mission_type)
        if difference is not None:
            return f"read-back {kind} item {seq} differs: {difference}"
    return None
