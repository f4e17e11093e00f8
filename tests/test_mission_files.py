"""Mission files of a planned field: QGC .plan, QGC WPL 110, GeoJSON, report, preview."""

import json
import math
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from pymavlink import mavwp

from headland.edge import plan as edge_plan
from headland.edge.georef import GeoTransformer
from headland.edge.labelled import LabelledMask, read_waypoints
from headland.edge.mask_io import read_mask
from headland.edge.plan import PlanError, plan_mask
from headland.mission import files
from headland.mission.items import Command
from headland.mission.lane_mouths import refine_positions
from headland.mission.lanes import find_lanes
from headland.mission.preview import render_preview
from headland.mission.route import plan_route
from headland.mission.rover import RoverConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vineyard.tif"


def _example() -> LabelledMask:
    """The bundled example's mask and its ground-truth lane ends (examples/make_field.py)."""
    xy, cls = read_waypoints(EXAMPLE.parent)["vineyard"]
    return LabelledMask("vineyard", read_mask(EXAMPLE).rows, xy, cls)


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """The bundled example planned from its ground-truth waypoints (no model)."""
    field = _example()
    out = tmp_path_factory.mktemp("plan") / "vineyard"
    rover = RoverConfig(implement="servo")
    result = plan_mask(EXAMPLE, out, lambda rows: (field.waypoints, field.labels), rover)
    return result, field, rover


def test_the_plan_passes_its_checks_and_reports_them(planned):
    result, field, _ = planned
    report = json.loads((result.out_dir / "report.json").read_text())
    assert report["passed"] is True
    assert set(report["checks"]) >= {"lanes_covered_once", "no_row_crossing", "turn_radius", "inside_fence"}
    assert report["counts"]["lanes"] == len(field.waypoints) // 2
    assert report["route"]["length_m"] > report["route"]["lane_length_m"] > 0
    assert abs(report["row_spacing"]["m"] - 2.8) < 0.15
    assert {"read_mask", "rows_and_waypoints", "lanes", "route", "geodesy", "mission", "write"} <= set(
        report["timings_s"]
    )
    assert set(report["in_parallel_s"]) == {"rows", "waypoints"}
    preview = cv2.imread(str(result.out_dir / "preview.png"))
    assert preview is not None and preview.shape[0] > 400


def test_the_rows_found_beside_the_network_give_the_plan_of_one_step_after_the_other(planned):
    """``plan_mask`` finds the rows, their lanes and their outline on a second thread while the
    network runs: the lanes and the route are those of finding everything in turn."""
    result, field, rover = planned
    pairing = find_lanes(field.mask, field.waypoints, field.labels)
    route = plan_route(field.mask, pairing, result.route.m_per_px, rover)
    assert [leg.kind for leg in result.route.legs] == [leg.kind for leg in route.legs]
    assert all(
        np.array_equal(a.points_px, b.points_px) for a, b in zip(result.route.legs, route.legs, strict=True)
    )
    assert result.route.lane_width_m == route.lane_width_m
    assert {k: c.detail for k, c in result.route.checks.items()} == {
        k: c.detail for k, c in route.checks.items()
    }


@pytest.mark.parametrize("beside_up_to_px", [0, 10**9])
def test_the_rows_are_found_beside_the_network_up_to_a_size_and_after_it_above_the_same(
    planned, tmp_path, monkeypatch, beside_up_to_px
):
    """Up to ROWS_BESIDE_NETWORK_PX the rows are found on a second thread while the network runs;
    above it after the network's pass, on the plan's own thread (the two jobs' memory at once
    would pass the daemon's limit). Either way the same plan."""
    result, field, rover = planned
    monkeypatch.setattr(edge_plan, "ROWS_BESIDE_NETWORK_PX", beside_up_to_px)
    found_on = []
    rows_and_outline = edge_plan._rows_and_outline
    monkeypatch.setattr(
        edge_plan,
        "_rows_and_outline",
        lambda *a: found_on.append(threading.current_thread()) or rows_and_outline(*a),
    )
    again = plan_mask(EXAMPLE, tmp_path / "vineyard", lambda rows: (field.waypoints, field.labels), rover)
    assert (found_on == [threading.main_thread()]) == (beside_up_to_px == 0)
    assert [leg.kind for leg in again.route.legs] == [leg.kind for leg in result.route.legs]
    assert all(
        np.array_equal(a.points_px, b.points_px)
        for a, b in zip(again.route.legs, result.route.legs, strict=True)
    )
    assert set(again.report["in_parallel_s"]) == {"rows", "waypoints"}


def test_the_preview_is_drawn_at_the_masks_pixels_never_larger(planned):
    """Canvas = the mask and what the route and fence reach beyond it, plus a margin, one canvas
    pixel a mask pixel; a mask wider than max_side is drawn smaller."""
    result, field, _ = planned
    rows = read_mask(EXAMPLE).rows
    route = result.route
    reach = np.concatenate(
        [[[0, 0], rows.shape[::-1]], *(leg.points_px for leg in route.legs), route.fence_px]
    )
    extent = np.ceil(reach.max(axis=0)) - np.floor(reach.min(axis=0)) + 20
    image = render_preview(rows, field.waypoints, field.labels, route)
    assert image.shape[1::-1] == tuple(extent.astype(int))
    small = render_preview(rows, field.waypoints, field.labels, route, max_side=400)
    assert max(small.shape[:2]) == 400


def test_plan_file_has_the_fields_qgroundcontrol_reads(planned):
    result, _, rover = planned
    plan = json.loads((result.out_dir / "vineyard.plan").read_text())
    assert plan["fileType"] == "Plan" and plan["version"] == 1 and isinstance(plan["groundStation"], str)
    mission = plan["mission"]
    assert mission["version"] == 2 and mission["firmwareType"] == 3 and mission["vehicleType"] == 10
    assert mission["globalPlanAltitudeMode"] == 1
    assert len(mission["plannedHomePosition"]) == 3
    for key in ("cruiseSpeed", "hoverSpeed"):
        assert isinstance(mission[key], (int, float))
    for seq, item in enumerate(mission["items"], start=1):
        assert item["type"] == "SimpleItem" and item["doJumpId"] == seq and item["autoContinue"] is True
        assert isinstance(item["command"], int) and isinstance(item["frame"], int)
        assert len(item["params"]) == 7
        assert item["AltitudeMode"] == 1 and "Altitude" in item and item["AMSLAltAboveTerrain"] is None
    commands = [it["command"] for it in mission["items"]]
    lanes = json.loads((result.out_dir / "report.json").read_text())["counts"]["lanes"]
    servo = [it for it in mission["items"] if it["command"] == Command.DO_SET_SERVO]
    assert [it["params"][1] for it in servo] == [rover.implement_pwm_on, rover.implement_pwm_off] * lanes
    assert commands.count(Command.DO_CHANGE_SPEED) == 2 * lanes + 1
    fence = plan["geoFence"]
    assert fence["version"] == 2 and fence["circles"] == []
    (polygon,) = fence["polygons"]
    assert polygon["inclusion"] is True and polygon["version"] == 1 and len(polygon["polygon"]) >= 3
    assert plan["rallyPoints"] == {"version": 2, "points": []}
    lat, lon = mission["items"][1]["params"][4:6]
    assert 44.0 < lat < 45.5 and 7.0 < lon < 8.5  # UTM 32N near Barolo


def test_waypoints_file_loads_in_pymavlink_and_matches_the_plan(planned):
    result, _, _ = planned
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(result.out_dir / "vineyard.waypoints"))
    plan = json.loads((result.out_dir / "vineyard.plan").read_text())
    items = plan["mission"]["items"]
    assert count == len(items) + 1  # plus home at seq 0
    home = loader.wp(0)
    assert home.x == pytest.approx(plan["mission"]["plannedHomePosition"][0], abs=1e-7)
    for seq, item in enumerate(items, start=1):
        wp = loader.wp(seq)
        assert wp.seq == seq and wp.command == item["command"] and wp.frame == item["frame"]
        assert [wp.param1, wp.param2, wp.param3, wp.param4] == pytest.approx(item["params"][:4])
        assert wp.x == pytest.approx(item["params"][4], abs=1e-7)  # 1e-7 deg: about 1 cm
        assert wp.y == pytest.approx(item["params"][5], abs=1e-7)


def test_geojson_is_wgs84_lon_lat_and_closes_the_fence(planned):
    result, field, _ = planned
    collection = json.loads((result.out_dir / "vineyard.geojson").read_text())
    assert collection["type"] == "FeatureCollection"
    kinds = [f["properties"]["kind"] for f in collection["features"]]
    assert kinds.count("waypoint") == len(field.waypoints) and kinds.count("fence") == 1
    assert {"route", "lane", "turn", "start"} <= set(kinds)
    for f in collection["features"]:
        geometry = f["geometry"]
        coords = np.array(
            geometry["coordinates"][0] if geometry["type"] == "Polygon" else geometry["coordinates"]
        )
        coords = coords.reshape(-1, 2)
        assert np.all((coords[:, 0] > 7.0) & (coords[:, 0] < 8.5))  # longitude first
        assert np.all((coords[:, 1] > 44.0) & (coords[:, 1] < 45.5))
        if geometry["type"] == "Polygon":
            ring = geometry["coordinates"][0]
            assert ring[0] == ring[-1] and len(ring) >= 4
            area2 = sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(ring[:-1], ring[1:], strict=True))
            assert area2 > 0  # counter-clockwise exterior ring (RFC 7946)


def test_waypoints_land_where_the_mask_says(planned):
    result, field, _ = planned
    collection = json.loads((result.out_dir / "vineyard.geojson").read_text())
    lonlat = np.array(
        [
            f["geometry"]["coordinates"]
            for f in collection["features"]
            if f["properties"]["kind"] == "waypoint"
        ]
    )
    from headland.edge.mask_io import read_mask

    # The planner puts the waypoint at each lane end on the lane's mouth (mission.lane_mouths).
    pairing = find_lanes(field.mask, field.waypoints, field.labels)
    placed = refine_positions(pairing, field.waypoints, -np.arange(len(field.waypoints), dtype=float))
    back = GeoTransformer(read_mask(EXAMPLE).georef).lonlat_to_pixel(lonlat)
    assert np.max(np.linalg.norm(back - placed, axis=1)) < 0.01


def test_a_mask_without_georeference_plans_in_metres_only(tmp_path):
    field = _example()
    png = tmp_path / "field.png"
    cv2.imwrite(str(png), np.where(field.mask, 0, 255).astype(np.uint8))
    detect = lambda rows: (field.waypoints, field.labels)  # noqa: E731
    with pytest.raises(PlanError, match="no georeference"):
        plan_mask(png, tmp_path / "out", detect)
    result = plan_mask(png, tmp_path / "out", detect, gsd_m=0.0873)
    assert (result.out_dir / "route_local.json").is_file()
    assert not list(result.out_dir.glob("*.plan"))
    assert result.report["georeference"]["gnss_output"] is False
    assert math.isclose(result.report["row_spacing"]["m"], 2.8, rel_tol=0.05)


def test_a_lane_the_detector_missed_is_planned_and_marked_inferred(tmp_path):
    field = _example()
    kept = np.ones(len(field.waypoints), bool)
    kept[[16, 17]] = False  # both ends of lane 8 of 17
    detect = lambda rows: (field.waypoints[kept], field.labels[kept])  # noqa: E731
    result = plan_mask(EXAMPLE, tmp_path / "vineyard", detect)
    report = json.loads((result.out_dir / "report.json").read_text())
    assert report["passed"], {k: c["detail"] for k, c in report["checks"].items() if not c["passed"]}
    assert report["counts"]["lanes"] == len(field.waypoints) // 2 and report["counts"]["completed_lanes"] == 1
    collection = json.loads((result.out_dir / "vineyard.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in collection["features"]]
    assert kinds.count("inferred_lane_end") == 2 and kinds.count("waypoint") == len(field.waypoints) - 2


def test_plan_and_geojson_text_one_mission_item_and_one_feature_a_line(planned):
    result, _, _ = planned
    plan_text = (result.out_dir / "vineyard.plan").read_text()
    plan = json.loads(plan_text)
    items = plan["mission"]["items"]
    item_lines = [line for line in plan_text.splitlines() if '"type": "SimpleItem"' in line]
    assert len(item_lines) == len(items) > 0
    assert [json.loads(line.strip().rstrip(",")) for line in item_lines] == items
    geojson_text = (result.out_dir / "vineyard.geojson").read_text()
    features = json.loads(geojson_text)["features"]
    geometry_lines = [line for line in geojson_text.splitlines() if line.lstrip().startswith('"geometry"')]
    assert len(geometry_lines) == len(features)


def test_dumps_round_trips_and_refuses_nan():
    obj = {"a": [1, {"b": [2.5, None, "x"]}, []], "c": {}, "d": {"e": {"f": [True]}}, "g": 1e-9}
    for levels in (0, 1, 2, 3, 6):
        assert json.loads(files.dumps(obj, levels)) == obj
    with pytest.raises(ValueError):
        files.dumps({"a": [{"b": math.nan}]})
