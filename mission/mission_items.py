"""Route -> ArduPilot Rover mission items and the inclusion fence, in WGS84."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from headland.mission.items import Command, Frame, MissionItem
from headland.mission.route import Route
from headland.mission.rover import RoverConfig

GROUND_SPEED = 1  # DO_CHANGE_SPEED p1: speed type
# Waypoints closer than this make ArduPilot Rover (4.7, SITL) overshoot and loop: turns traced every
# 0.5 m drove up to 10 m off the route; traced every 0.85-1 m they were followed within 0.3 m.
MIN_WAYPOINT_SPACING_M = 0.8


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


def _spaced(points_px: np.ndarray, min_px: float) -> np.ndarray:
    """The vertices without those closer than ``min_px`` to the one kept before them; both ends kept
    (a lane's ends are where the implement switches), the end replacing a kept vertex too close to it."""
    kept = [points_px[0]]
    for point in points_px[1:-1]:
        if np.linalg.norm(point - kept[-1]) >= min_px:
            kept.append(point)
    if len(kept) > 1 and np.linalg.norm(points_px[-1] - kept[-1]) < min_px:
        kept.pop()
    return np.array([*kept, points_px[-1]])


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
    min_px = MIN_WAYPOINT_SPACING_M / route.m_per_px
    placed = [(route.start_px, True)]  # the waypoints so far (px) and whether they must stay

    def add(point_px, lonlat, index: int, stays: bool) -> None:
        # A leg shorter than the spacing (an exit just past a row end) brings two waypoints too
        # close: the lane's ends and vertices keep their places, a headland waypoint gives way.
        while np.linalg.norm(point_px - placed[-1][0]) < min_px:
            if not stays:
                return
            if placed[-1][1]:
                break
            placed.pop()
            items.pop()  # a headland waypoint: no command item follows one
        items.append((_waypoint(lonlat, alt), index))
        placed.append((point_px, stays))

    for index, leg in enumerate(route.legs):
        points = _spaced(leg.points_px, min_px)[1:]  # its first point closes the leg before it
        lonlat = to_lonlat(points)
        if leg.kind == "lane":
            items.append((_speed(rover.lane_speed_m_s), index))
            items += [(item, index) for item in _implement(rover, True)]
            for p, q in zip(points, lonlat, strict=True):
                add(p, q, index, stays=True)
            items += [(item, index) for item in _implement(rover, False)]
            items.append((_speed(rover.turn_speed_m_s), index))
        else:  # an entry ends where its lane begins
            for k, (p, q) in enumerate(zip(points, lonlat, strict=True)):
                add(p, q, index, stays=leg.kind == "entry" and k == len(points) - 1)
    return items


def mission_items(
    route: Route, to_lonlat: Callable[[np.ndarray], np.ndarray], rover: RoverConfig, home_lonlat=None
) -> list[MissionItem]:
    """Items for ArduPilot Rover; item 0 is the home placeholder that the autopilot overwrites.

    Lanes are driven at lane speed with the implement on; exits, turns and entries at turn speed
    with the implement off. The route's vertices are the NAV_WAYPOINTs, thinned inside each leg to
    MIN_WAYPOINT_SPACING_M apart.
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
