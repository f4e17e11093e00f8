"""Read a QGroundControl .plan file into mission, fence and rally-point item lists.

A .plan is JSON: ``mission.items`` (SimpleItem: command, frame, params = p1..p4, lat, lon, alt;
null params are NaN), ``mission.plannedHomePosition`` [lat, lon, alt], ``geoFence.polygons``
(``polygon`` [[lat, lon], ...], ``inclusion``), ``geoFence.circles`` (``circle.center`` [lat, lon],
``circle.radius``, ``inclusion``) and ``rallyPoints.points`` [[lat, lon, alt], ...].
As QGroundControl does for ArduPilot, the planned home becomes mission item 0 (the autopilot
replaces it with its own home), and each fence polygon becomes one vertex item per corner with
p1 = the polygon's vertex count.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from headland.mission.items import Command, Frame, MissionItem

FENCE_POLYGON_EXCLUSION = 5002
FENCE_CIRCLE_INCLUSION = 5003
FENCE_CIRCLE_EXCLUSION = 5004
LLA = ("lat", "lon", "alt")


class PlanError(ValueError):
    """The .plan file is missing, not JSON, or not a plan this reader understands (one line, field words)."""


@dataclass(frozen=True)
class Plan:
    """The three item lists of a plan; seq = index in each list."""

    mission: list[MissionItem]
    fence: list[MissionItem] = field(default_factory=list)
    rally: list[MissionItem] = field(default_factory=list)


def find_plan(dir_or_plan: str | Path) -> Path:
    """The .plan file itself, or the only *.plan file in a folder."""
    path = Path(dir_or_plan)
    if path.is_dir():
        plans = sorted(path.glob("*.plan"))
        if len(plans) != 1:
            found = ", ".join(p.name for p in plans) if plans else "none"
            raise PlanError(f"folder {path} must hold exactly one .plan file (found {found})")
        return plans[0]
    if not path.exists():
        raise PlanError(f"plan {path} does not exist")
    if path.suffix != ".plan":
        raise PlanError(f"{path} is not a .plan file (QGroundControl plan expected)")
    return path


def read_plan(dir_or_plan: str | Path) -> Plan:
    """Parse a .plan (or the one in a folder) into item lists, checking every coordinate."""
    path = find_plan(dir_or_plan)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise PlanError(f"plan {path} cannot be read: {err}") from None
    except json.JSONDecodeError as err:
        raise PlanError(f"plan {path} is not JSON (line {err.lineno}: {err.msg})") from None
    try:
        return _plan_from(doc)
    except PlanError as err:
        raise PlanError(f"plan {path}: {err}") from None


def _plan_from(doc: Any) -> Plan:
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError('not a QGroundControl plan (no "fileType": "Plan")')
    for section in ("mission", "geoFence", "rallyPoints"):
        if not isinstance(doc.get(section), dict):
            raise PlanError(f'the "{section}" section is missing')
    return Plan(_mission(doc["mission"]), _fence(doc["geoFence"]), _rally(doc["rallyPoints"]))


def _number(value: Any, what: str, allow_null: bool = False) -> float:
    if value is None and allow_null:
        return math.nan  # QGroundControl writes NaN params as null
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanError(f"{what} must be a number, got {json.dumps(value)}")
    return float(value)


def _position(values: Any, what: str, with_alt: bool) -> tuple[float, float, float]:
    size = 3 if with_alt else 2
    if not isinstance(values, list) or len(values) != size:
        raise PlanError(f"{what} must be [lat, lon{', alt' if with_alt else ''}], got {json.dumps(values)}")
    lat = _number(values[0], f"{what} lat")
    lon = _number(values[1], f"{what} lon")
    alt = _number(values[2], f"{what} alt") if with_alt else 0.0
    _check_lat_lon(lat, lon, what)
    return lat, lon, alt


def _check_lat_lon(lat: float, lon: float, what: str) -> None:
    if not -90.0 <= lat <= 90.0:
        raise PlanError(f"{what} lat {lat:g} is outside -90..90 degrees")
    if not -180.0 <= lon <= 180.0:
        raise PlanError(f"{what} lon {lon:g} is outside -180..180 degrees")


def _mission(section: dict) -> list[MissionItem]:
    lat, lon, alt = _position(section.get("plannedHomePosition"), "planned home position", with_alt=True)
    items = [MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=lat, lon=lon, alt=alt)]
    raw_items = section.get("items")
    if not isinstance(raw_items, list):
        raise PlanError('mission "items" must be a list')
    for number, raw in enumerate(raw_items, start=1):
        what = f"mission item {number}"
        if not isinstance(raw, dict) or raw.get("type") != "SimpleItem":
            kind = raw.get("complexItemType", raw.get("type")) if isinstance(raw, dict) else raw
            raise PlanError(f"{what} is {json.dumps(kind)}; only SimpleItem is supported (flatten it in QGC)")
        params = raw.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise PlanError(f"{what} params must be 7 values (p1..p4, lat, lon, alt)")
        command, frame = raw.get("command"), raw.get("frame")
        if not isinstance(command, int) or not 0 <= command <= 65535:
            raise PlanError(f"{what} command must be a MAV_CMD number, got {json.dumps(command)}")
        if not isinstance(frame, int) or not 0 <= frame <= 255:
            raise PlanError(f"{what} frame must be a MAV_FRAME number, got {json.dumps(frame)}")
        p1, p2, p3, p4 = (
            _number(v, f"{what} param{i}", allow_null=True) for i, v in enumerate(params[:4], 1)
        )
        # Items without a position (DO_ commands) have null lat / lon / alt: sent as 0, as QGC does.
        lat, lon, alt = (
            0.0 if v is None else _number(v, f"{what} {name}")
            for v, name in zip(params[4:], LLA, strict=True)
        )
        _check_lat_lon(lat, lon, what)
        auto = bool(raw.get("autoContinue", True))
        items.append(MissionItem(command, frame, (p1, p2, p3, p4), lat, lon, alt, auto))
    return items


def _fence(section: dict) -> list[MissionItem]:
    items: list[MissionItem] = []
    polygons, circles = section.get("polygons", []), section.get("circles", [])
    if not isinstance(polygons, list) or not isinstance(circles, list):
        raise PlanError('geoFence "polygons" and "circles" must be lists')
    for number, polygon in enumerate(polygons, start=1):
        vertices = polygon.get("polygon") if isinstance(polygon, dict) else None
        if not isinstance(vertices, list) or len(vertices) < 3:
            raise PlanError(f"fence polygon {number} needs at least 3 vertices")
        inclusion = polygon.get("inclusion", True)
        command = Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION if inclusion else FENCE_POLYGON_EXCLUSION
        for corner, vertex in enumerate(vertices, start=1):
            lat, lon, _ = _position(vertex, f"fence polygon {number} vertex {corner}", with_alt=False)
            items.append(MissionItem(command, Frame.GLOBAL, (float(len(vertices)), 0.0, 0.0, 0.0), lat, lon))
    for number, circle in enumerate(circles, start=1):
        body = circle.get("circle") if isinstance(circle, dict) else None
        if not isinstance(body, dict):
            raise PlanError(f"fence circle {number} has no circle")
        lat, lon, _ = _position(body.get("center"), f"fence circle {number} center", with_alt=False)
        radius = _number(body.get("radius"), f"fence circle {number} radius")
        if radius <= 0:
            raise PlanError(f"fence circle {number} radius must be positive, got {radius:g} m")
        command = FENCE_CIRCLE_INCLUSION if circle.get("inclusion", True) else FENCE_CIRCLE_EXCLUSION
        items.append(MissionItem(command, Frame.GLOBAL, (radius, 0.0, 0.0, 0.0), lat, lon))
    return items


def _rally(section: dict) -> list[MissionItem]:
    points = section.get("points", [])
    if not isinstance(points, list):
        raise PlanError('rally "points" must be a list')
    items = []
    for number, point in enumerate(points, start=1):
        lat, lon, alt = _position(point, f"rally point {number}", with_alt=True)
        items.append(
            MissionItem(Command.NAV_RALLY_POINT, Frame.GLOBAL_RELATIVE_ALT, lat=lat, lon=lon, alt=alt)
        )
    return items
