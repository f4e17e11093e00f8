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


def mission_items(
    route: Route, to_lonlat: Callable[[np.ndarray], np.ndarray], rover: RoverConfig, home_lonlat=None
) -> list[MissionItem]:
    """Items for ArduPilot Rover; item 0 is the home placeholder that the autopilot overwrites.

    Lanes are driven at lane speed with the implement on; exits, turns and entries at turn speed
    with the implement off. Every route vertex is a NAV_WAYPOINT.
    """
    alt = rover.altitude_m
    start = to_lonlat(route.start_px[None])[0]
    home = np.asarray(home_lonlat, float) if home_lonlat is not None else start
    items = [MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=float(home[1]), lon=float(home[0]), alt=alt)]
    items.append(_speed(rover.turn_speed_m_s))
    items.append(_waypoint(start, alt))
    for leg in route.legs:
        points = to_lonlat(leg.points_px)
        if leg.kind == "lane":
            items.append(_speed(rover.lane_speed_m_s))
            items += _implement(rover, True)
            items += [_waypoint(p, alt) for p in points[1:]]
            items += _implement(rover, False)
            items.append(_speed(rover.turn_speed_m_s))
        else:  # its first point closes the leg before it
            items += [_waypoint(p, alt) for p in points[1:]]
    return items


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
