"""Route -> ArduPilot Rover mission items and the inclusion fence, in WGS84."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from headland.mission.items import Command, Frame, MissionItem
from headland.mission.route import Route
from headland.mission.rover import RoverConfig

GROUND_SPEED = 1  # DO_CHANGE_SPEED p1: speed type


def _waypoint(lonlat: np.ndarray, alt: float) -> MissionItem:
    return MissionItem(
        Command.NAV_WAYPOINT,
        Frame.GLOBAL_RELATIVE_ALT_INT,
        lat=float(lonlat[1]),
        lon=float(lonlat[0]),
        alt=alt,
    )


def _speed(speed: float) -> MissionItem:
    return MissionItem(Command.DO_CHANGE_SPEED, Frame.MISSION, (GROUND_SPEED, speed, -1, 0))


def _implement(rover: RoverConfig, on: bool) -> list[MissionItem]:
    if rover.implement == "servo":
        pwm = rover.implement_pwm_on if on else rover.implement_pwm_off
        return [MissionItem(Command.DO_SET_SERVO, Frame.MISSION, (rover.implement_channel, pwm, 0, 0))]
    if rover.implement == "relay":
        return [MissionItem(Command.DO_SET_RELAY, Frame.MISSION, (rover.implement_channel, int(on), 0, 0))]
    return []


def _items_with_legs(
    route: Route, to_lonlat: Callable[[np.ndarray], np.ndarray], rover: RoverConfig, home_lonlat=None
) -> list[tuple[MissionItem, int]]:
    """The mission items, each with the index of the route leg it belongs to (0 before the first)."""
    alt = rover.altitude_m
    start = to_lonlat(route.start_px[None])[0]
    home = np.asarray(home_lonlat, float) if home_lonlat is not None else start
    home_item = MissionItem(
        Command.NAV_WAYPOINT, Frame.GLOBAL, lat=float(home[1]), lon=float(home[0]), alt=alt
    )
    items = [(home_item, 0), (_speed(rover.turn_speed_m_s), 0), (_waypoint(start, alt), 0)]
    for index, leg in enumerate(route.legs):
        points = to_lonlat(leg.points_px)
        if leg.kind == "lane":
            items.append((_speed(rover.lane_speed_m_s), index))
            items += [(item, index) for item in _implement(rover, True)]
            items += [(_waypoint(p, alt), index) for p in points[1:]]
            items += [(item, index) for item in _implement(rover, False)]
            items.append((_speed(rover.turn_speed_m_s), index))
        else:  # its first point closes the leg before it
            items += [(_waypoint(p, alt), index) for p in points[1:]]
    return items


def mission_items(
    route: Route, to_lonlat: Callable[[np.ndarray], np.ndarray], rover: RoverConfig, home_lonlat=None
) -> list[MissionItem]:
    """Items for ArduPilot Rover; item 0 is the home placeholder that the autopilot overwrites.

    Lanes are driven at lane speed with the implement on; exits, turns and entries at turn speed
    with the implement off. Every route vertex is a NAV_WAYPOINT.
    """
    return [item for item, _ in _items_with_legs(route, to_lonlat, rover, home_lonlat)]


def item_legs(
    route: Route, to_lonlat: Callable[[np.ndarray], np.ndarray], rover: RoverConfig, home_lonlat=None
) -> list[int]:
    """Per mission item (by seq), the index of the route leg it belongs to: which leg the rover is
    driving while MISSION_CURRENT names that item."""
    return [leg for _, leg in _items_with_legs(route, to_lonlat, rover, home_lonlat)]


def fence_items(fence_lonlat: np.ndarray) -> list[MissionItem]:
    """One inclusion polygon: every vertex carries the vertex count in p1 (group 0 in p2)."""
    n = len(fence_lonlat)
    return [
        MissionItem(
            Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            Frame.GLOBAL,
            (n, 0, 0, 0),
            lat=float(p[1]),
            lon=float(p[0]),
        )
        for p in fence_lonlat
    ]
