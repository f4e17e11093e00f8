"""A planned route driven by ArduPilot Rover SITL, for tests and the bench only: parameters set, mission
and fence uploaded and read back, driven in AUTO to the end, the track scored against the plan."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from headland.mission.items import MissionType
from headland.mission.mavlink.client import MissionClient
from headland.mission.mavlink.params import set_params
from headland.mission.mavlink.testing.ardupilot import ArduRoverSitl, Drive, connect, drive, wait_position
from headland.mission.mission_items import fence_items, item_legs, mission_items
from headland.mission.route import Route
from headland.mission.rover import RoverConfig
from headland.mission.track_score import TrackScore, score_track

LonLat = Callable[[np.ndarray], np.ndarray]


@dataclass
class DriveResult:
    mission_items: int
    fence_items: int
    upload_s: float  # mission and fence, each uploaded and read back
    drive: Drive
    score: TrackScore


def home_pose(route: Route, to_lonlat: LonLat) -> tuple[float, float, float, float]:
    """Where the rover waits: a metre before the route's start, facing along its first leg, as an
    operator would set it down in front of the field (lat, lon, alt, heading). Set down on the start
    itself, a rover that moves before AUTO holds (the SITL's EKF drops it back to HOLD early after
    boot and it is armed again) has passed its first waypoint and loops back to reach it."""
    first = route.legs[0].points_px
    ahead = first[-1] - first[0]
    back = first[0] - ahead / max(float(np.linalg.norm(ahead)), 1e-9) / route.m_per_px
    lon, lat = to_lonlat(back[None])[0]
    east, north = to_lonlat(first[:1])[0] - to_lonlat(back[None])[0]
    heading = math.degrees(math.atan2(east * math.cos(math.radians(lat)), north)) % 360
    return float(lat), float(lon), 0.0, heading


def drive_route(
    route: Route,
    rows: np.ndarray,
    to_lonlat: LonLat,
    to_pixel: LonLat,
    rover: RoverConfig,
    autopilot: Mapping[str, float],
    *,
    speedup: float = 10.0,
    timeout_wall: float = 600.0,
    report: Callable[[str], None] | None = None,
) -> DriveResult:
    """Start a fresh SITL at the route's start, set ``autopilot``, upload, drive and score."""
    mission = mission_items(route, to_lonlat, rover)
    legs = np.array(item_legs(route, to_lonlat, rover))
    fence = fence_items(to_lonlat(route.fence_px))
    with ArduRoverSitl(home_pose(route, to_lonlat), speedup=speedup) as sitl, connect(sitl) as link:
        if autopilot:
            set_params(link, autopilot)
        wait_position(link)
        client = MissionClient(link)
        start = time.monotonic()
        for items, mission_type in ((mission, MissionType.MISSION), (fence, MissionType.FENCE)):
            result = client.upload_verified(items, mission_type)
            if not result.ok:
                raise RuntimeError(result.message)
        upload_s = time.monotonic() - start
        run = drive(link, timeout_wall, report)
    track_px = to_pixel(run.lonlat) if run.fixes else np.empty((0, 2))
    score = score_track(route, rows, track_px, legs[np.asarray(run.current, int)])
    return DriveResult(len(mission), len(fence), upload_s, run, score)
