"""Mission files that ground stations and GIS tools load: QGC .plan, QGC WPL 110, GeoJSON."""

from __future__ import annotations

import json
import math

import numpy as np

from headland.mission.items import Command, MissionItem

GROUND_STATION = "headland"
QGC_ARDUPILOT, QGC_ROVER = 3, 10
ALTITUDE_RELATIVE = 1


def _json_number(v: float):
    return None if isinstance(v, float) and math.isnan(v) else v


def plan_json(mission: list[MissionItem], fence: list[MissionItem], cruise_speed: float) -> dict:
    """A QGroundControl .plan: mission (item 0 = home goes to plannedHomePosition), fence, rally."""
    home, body = mission[0], mission[1:]
    items = []
    for seq, it in enumerate(body, start=1):
        params = [*it.params, it.lat, it.lon, it.alt]
        items.append(
            {
                "type": "SimpleItem",
                "autoContinue": bool(it.autocontinue),
                "command": int(it.command),
                "doJumpId": seq,
                "frame": int(it.frame),
                "params": [_json_number(float(p)) for p in params],
                "Altitude": it.alt,
                "AltitudeMode": ALTITUDE_RELATIVE,
                "AMSLAltAboveTerrain": None,
            }
        )
    polygon = [[it.lat, it.lon] for it in fence if it.command == Command.NAV_FENCE_POLYGON_VERTEX_INCLUSION]
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": GROUND_STATION,
        "mission": {
            "version": 2,
            "firmwareType": QGC_ARDUPILOT,
            "vehicleType": QGC_ROVER,
            "cruiseSpeed": cruise_speed,
            "hoverSpeed": cruise_speed,
            "globalPlanAltitudeMode": ALTITUDE_RELATIVE,
            "plannedHomePosition": [home.lat, home.lon, home.alt],
            "items": items,
        },
        "geoFence": {
            "version": 2,
            "polygons": [{"inclusion": True, "polygon": polygon, "version": 1}] if polygon else [],
            "circles": [],
        },
        "rallyPoints": {"version": 2, "points": []},
    }


def waypoints_text(mission: list[MissionItem]) -> str:
    """Mission Planner / MAVProxy ``QGC WPL 110``: line 0 is home; 8 decimals (about 1 mm)."""
    lines = ["QGC WPL 110"]
    for seq, it in enumerate(mission):
        p = "\t".join(f"{v:.8g}" for v in it.params)
        lines.append(
            f"{seq}\t{int(seq == 0)}\t{int(it.frame)}\t{int(it.command)}\t{p}\t"
            f"{it.lat:.8f}\t{it.lon:.8f}\t{it.alt:.3f}\t{int(it.autocontinue)}"
        )
    return "\n".join(lines) + "\n"


def _line(lonlat: np.ndarray) -> list[list[float]]:
    return [[round(x, 9), round(y, 9)] for x, y in np.asarray(lonlat, float).tolist()]


def geojson(
    route_legs: list[tuple[str, int | None, np.ndarray]],
    waypoints_lonlat: np.ndarray,
    labels: np.ndarray,
    fence_lonlat: np.ndarray,
    start_lonlat: np.ndarray,
    inferred_lonlat: np.ndarray | None = None,
) -> dict:
    """RFC 7946 FeatureCollection, WGS84 [lon, lat]: route, lanes, turns, waypoints, fence, start,
    and the lane ends the planner inferred where the network missed a lane."""
    features = []
    whole = np.concatenate([pts for _, _, pts in route_legs])
    features.append(
        {
            "type": "Feature",
            "properties": {"kind": "route"},
            "geometry": {"type": "LineString", "coordinates": _line(whole)},
        }
    )
    for order, (kind, lane, pts) in enumerate(route_legs):
        props = {"kind": kind, "leg": order} | ({"lane": lane} if lane is not None else {})
        features.append(
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "LineString", "coordinates": _line(pts)},
            }
        )
    for p, c in zip(waypoints_lonlat, labels, strict=True):
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": "waypoint", "headland": int(c)},
                "geometry": {"type": "Point", "coordinates": _line(p[None])[0]},
            }
        )
    for p in np.zeros((0, 2)) if inferred_lonlat is None else inferred_lonlat:
        features.append(
            {
                "type": "Feature",
                "properties": {"kind": "inferred_lane_end"},
                "geometry": {"type": "Point", "coordinates": _line(p[None])[0]},
            }
        )
    ring = _line(np.concatenate([fence_lonlat, fence_lonlat[:1]]))
    # RFC 7946: exterior rings counter-clockwise.
    area2 = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(ring[:-1], ring[1:], strict=True))
    if area2 < 0:
        ring = ring[::-1]
    features.append(
        {
            "type": "Feature",
            "properties": {"kind": "fence", "inclusion": True},
            "geometry": {"type": "Polygon", "coordinates": [ring]},
        }
    )
    features.append(
        {
            "type": "Feature",
            "properties": {"kind": "start"},
            "geometry": {"type": "Point", "coordinates": _line(start_lonlat[None])[0]},
        }
    )
    return {"type": "FeatureCollection", "features": features}


# Nesting levels laid out one entry a line; anything deeper is one compact line (a mission item, a
# GeoJSON feature). Python's C encoder writes only unindented JSON: indenting every level took the
# pure-Python encoder 25 ms for the example's .plan and GeoJSON, this takes about 2 ms.
INDENTED_LEVELS = 3


def dumps(obj: dict, levels: int = INDENTED_LEVELS) -> str:
    """JSON text, NaN refused: the outer ``levels`` indented by one space a level, the rest compact."""
    return _dumps(obj, levels, "")


def _dumps(obj, levels: int, indent: str) -> str:
    if (
        levels <= 0
        or not isinstance(obj, (dict, list))
        or not obj
        or (isinstance(obj, dict) and not all(isinstance(k, str) for k in obj))
    ):
        return json.dumps(obj, allow_nan=False)
    inner = indent + " "
    if isinstance(obj, dict):
        entries = [f"{json.dumps(k)}: {_dumps(v, levels - 1, inner)}" for k, v in obj.items()]
        brackets = "{}"
    else:
        entries = [_dumps(v, levels - 1, inner) for v in obj]
        brackets = "[]"
    body = f",\n{inner}".join(entries)
    return f"{brackets[0]}\n{inner}{body}\n{indent}{brackets[1]}"
