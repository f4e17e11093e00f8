"""Mission items as the autopilot stores them (MAVLink MISSION_ITEM_INT), one list per mission type."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class MissionType(IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2


class Frame(IntEnum):
    GLOBAL = 0  # absolute altitude; fence vertices come back in this frame
    MISSION = 2  # no position: DO_ commands
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_RELATIVE_ALT_INT = 6  # the usual frame for rover waypoints


class Command(IntEnum):
    NAV_WAYPOINT = 16
    NAV_RETURN_TO_LAUNCH = 20
    DO_CHANGE_SPEED = 178
    DO_SET_RELAY = 181
    DO_SET_SERVO = 183
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001
    NAV_RALLY_POINT = 5100


@dataclass(frozen=True)
class MissionItem:
    """One item; its sequence number is its index in the list it belongs to.

    lat / lon in degrees (sent as int32 degrees * 1e7), alt in metres (ignored by a rover).
    """

    command: int
    frame: int = Frame.GLOBAL_RELATIVE_ALT_INT
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    lat: float = 0.0
    lon: float = 0.0
    alt: float = 0.0
    autocontinue: bool = True
