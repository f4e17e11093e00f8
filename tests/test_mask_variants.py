"""Issue 17: the bundled example as GDAL writes it for QGIS, OpenDroneMap and web maps plans like the
original (same lanes, route length within 3 %, start within 2 m), with the shipped model."""

import json

import pytest
from gdal_masks import VARIANTS, compare, planned_field, write_variant

from headland.edge.plan import plan_mask


@pytest.mark.parametrize("name", list(VARIANTS))
def test_a_variant_plans_like_the_original(detect, original, tmp_path, name):
    _, original = original  # the field read back from the plan's files
    path = write_variant(name, tmp_path / "in")
    result = plan_mask(path, tmp_path / "out", detect)
    failed = [name for name, check in result.route.checks.items() if not check.passed]
    # GDAL's default warp into degrees coarsens north-south to 10.7 cm px (from 8.7): the network then
    # takes one row break of the example for a lane end (35 waypoints against 33). Since the planner
    # tells a waypoint at no free strip's mouth from a missed lane (a stray, counted apart), no check
    # fails on it. The lanes, the route and the start stay those of the original.
    assert failed == []
    variant = planned_field(tmp_path / "out")
    c = compare(original, variant)
    assert c.lanes == len(original.lanes) == c.same_lanes == 17
    assert c.length_ratio == pytest.approx(1.0, abs=0.03)
    assert c.start_offset_m < 2.0
    georeference = json.loads((tmp_path / "out" / "report.json").read_text())["georeference"]
    assert georeference["planned_in"] == "EPSG:32632"
    # Degrees are narrower east-west: only they are resampled to square pixels.
    assert (georeference["resampled_from_px"] is not None) == (name == "wgs84")
    expected_crs = {"wgs84": "EPSG:4326", "web-mercator": "EPSG:3857"}.get(name, "EPSG:32632")
    assert georeference["crs"] == expected_crs
