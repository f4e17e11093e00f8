"""Issue 18: a field is planned at a working resolution set by its rows and the rover, not by the
file's pixels; drone masks are read decimated, and plan like the original."""

import json
import math

import numpy as np
import pytest
import rasterio
from gdal_masks import EXAMPLE, planned_field, write_scaled

from headland.edge import mask_io
from headland.edge.daemon.waypoints import WaypointSource
from headland.edge.georef import Georef, pixel_to_map, write_geotiff
from headland.edge.labelled import read_waypoints, write_waypoints
from headland.edge.mask_io import MaskError, MaskLimits, read_header, read_mask
from headland.edge.plan import plan_mask, surveyed
from headland.edge.working import WorkingResolutionError, working_shape
from headland.mission.rover import RoverConfig

ROVER = RoverConfig()  # 1 m wide
pytestmark = pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")


# --- the choice -------------------------------------------------------------------------------------


def test_a_mask_with_rows_up_to_40_px_apart_is_planned_at_its_own_pixels():
    shape, why = working_shape((800, 800), 0.0873, 2.8, ROVER, 25_000_000)  # the example: 32 px
    assert shape == (800, 800) and "32.1 px apart" in why


def test_a_drone_mask_is_planned_with_rows_20_px_apart():
    # 2 cm pixels, rows 2.8 m apart: 140 px in the file, 20 px (14 cm) on the working grid
    shape, why = working_shape((16_000, 16_000), 0.02, 2.8, ROVER, 25_000_000)
    assert shape == (2286, 2286) and "20 px here" in why


def test_the_rover_half_width_spans_three_working_pixels():
    # rows 6 m apart would be 30 cm px at 20 px; the 0.5 m half width needs 16.7 cm or finer
    shape, why = working_shape((10_000, 10_000), 0.02, 6.0, ROVER, 25_000_000)
    assert shape == (1200, 1200) and "half width" in why
    wide = RoverConfig(width_m=2.0)  # 33 cm by its half width: the spacing sets it (30 cm)
    assert working_shape((10_000, 10_000), 0.02, 6.0, wide, 25_000_000)[0] == (667, 667)


def test_never_finer_than_the_file():
    # 20 cm pixels, rows 2.8 m apart (14 px): planned as they are
    assert working_shape((500, 500), 0.2, 2.8, ROVER, 25_000_000)[0] == (500, 500)
    # the same, over the limit: no coarser grid the planner is tuned for
    with pytest.raises(WorkingResolutionError, match="500 x 500 px, the limit is 1,000"):
        working_shape((500, 500), 0.2, 2.8, ROVER, 1_000)


def test_no_rows_found_leaves_the_mask_alone_unless_it_is_too_large():
    assert working_shape((1000, 1000), 0.02, math.nan, ROVER, 25_000_000)[0] == (1000, 1000)
    shape, why = working_shape((8000, 8000), 0.02, math.nan, ROVER, 25_000_000)
    assert shape == (960, 960) and why.startswith("the rover's half width 3 px")


def test_a_field_too_large_even_at_its_working_resolution_is_refused():
    with pytest.raises(WorkingResolutionError, match=r"at its working resolution \(14.0 cm/px\)"):
        working_shape((100_000, 100_000), 0.02, 2.8, ROVER, 25_000_000)


# --- decimated reads ----------------------------------------------------------------------------------


def _no_full_decode(monkeypatch):
    """Make every full-size decode of a band fail: only windows and decimated reads are allowed."""
    band = mask_io._band

    def partial_only(src, index, **read):
        assert "window" in read or "out_shape" in read, "a full-size decode"
        return band(src, index, **read)

    monkeypatch.setattr(mask_io, "_band", partial_only)


def test_a_decimated_read_averages_the_file_and_keeps_its_extent(monkeypatch):
    full = read_mask(EXAMPLE)
    _no_full_decode(monkeypatch)
    small = read_mask(EXAMPLE, shape=(400, 400))
    assert small.decimated and small.rows.shape == (400, 400) and small.file_shape == (800, 800)
    assert small.polarity == full.polarity == "dark-rows"
    # the share of rows is kept by the average (8.0 % of the pixels)
    assert small.row_share.mean() == pytest.approx(full.rows.mean(), abs=1e-3)
    # one decimated pixel is 2 x 2 file pixels: its share is their mean
    blocks = full.rows.reshape(400, 2, 400, 2).mean(axis=(1, 3))
    assert np.abs(small.row_share - blocks).max() < 0.01
    # the same extent: the corners lie where the file's do
    corners_small = pixel_to_map(small.georef, [[-0.5, -0.5], [399.5, 399.5]])
    corners_full = pixel_to_map(full.georef, [[-0.5, -0.5], [799.5, 799.5]])
    assert np.allclose(corners_small, corners_full, atol=1e-6)


def test_a_decimated_read_still_refuses_a_photo_and_colours(tmp_path):
    rng = np.random.default_rng(3)
    photo = rng.integers(0, 256, (600, 600), dtype=np.uint8)
    profile = dict(driver="GTiff", width=600, height=600, dtype="uint8")
    with rasterio.open(tmp_path / "photo.tif", "w", count=1, **profile) as dst:
        dst.write(photo, 1)
    with pytest.raises(MaskError, match="not a two-level mask"):
        read_mask(tmp_path / "photo.tif", shape=(100, 100))
    colours = rng.integers(0, 2, (3, 600, 600), dtype=np.uint8) * 255
    with rasterio.open(tmp_path / "rgb.tif", "w", count=3, photometric="RGB", **profile) as dst:
        dst.write(colours)
    with pytest.raises(MaskError, match="3 bands .* that differ"):
        read_mask(tmp_path / "rgb.tif", shape=(100, 100))


def test_a_16000_px_mask_passes_the_default_limits_but_is_not_decoded_whole(tmp_path):
    profile = dict(driver="GTiff", width=16_000, height=16_000, count=1, dtype="uint8", tiled=True)
    with rasterio.open(tmp_path / "big.tif", "w", **profile, compress="deflate", sparse_ok=True):
        pass
    header = read_header(tmp_path / "big.tif")
    assert (header.width, header.height) == (16_000, 16_000)
    with pytest.raises(MaskError, match=r"too many pixels to decode: 16000 x 16000 = 256,000,000"):
        read_mask(tmp_path / "big.tif")
    with pytest.raises(MaskError, match="too many pixels: 60 x 40"):  # the file's limit, as before
        read_header(_small_tif(tmp_path), MaskLimits(max_pixels=2000))


def _small_tif(tmp_path):
    path = tmp_path / "small.tif"
    rows = np.zeros((40, 60), bool)
    rows[:, ::10] = True
    write_geotiff(path, rows, Georef((0.1, 0, 400000.0, 0, -0.1, 5000000.0), "EPSG:32632"))
    return path


# --- plans ------------------------------------------------------------------------------------------


def _lanes_in_order(original, variant) -> int:
    """Lanes of the variant whose middle lies within 1 m of the original's lane at the same place in
    the route (lanes are 2.8 m apart)."""
    same = 0
    for lane, reference in zip(variant.lanes, original.lanes, strict=False):
        middle = lane[len(lane) // 2]
        a, b = reference[:-1], reference[1:]
        t = np.clip(np.einsum("ij,ij->i", middle - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
        same += float(np.hypot(*(a + t[:, None] * (b - a) - middle).T).min()) < 1.0
    return same


@pytest.mark.parametrize("scale", [0.6, 2, 5])
def test_the_example_at_other_pixel_sizes_plans_like_the_original(detect, original, tmp_path, scale):
    original_result, original_field = original
    mask = write_scaled(scale, tmp_path / f"x{scale}.tif")
    result = plan_mask(mask, tmp_path / "out", detect)
    variant = planned_field(tmp_path / "out")
    assert len(variant.lanes) == len(original_field.lanes) == 17
    assert _lanes_in_order(original_field, variant) == 17  # same lanes, same order
    assert variant.length_m / original_field.length_m == pytest.approx(1.0, abs=0.02)
    assert float(np.hypot(*(variant.start - original_field.start))) < 0.5
    checks = {k: c.passed for k, c in result.route.checks.items()}
    assert checks == {k: c.passed for k, c in original_result.route.checks.items()}
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    working = report["working_resolution"]
    assert working["decimated_read"] is (scale > 1)
    assert working["file_shape_px"] == [round(800 * scale)] * 2
    if scale > 1:  # rows 20 px apart on the working grid: about 14 cm
        assert working["pixel_size_m"] == pytest.approx(0.14, abs=0.005)
        assert report["georeference"]["resampled_from_px"] == working["file_shape_px"]
        assert report["row_spacing"]["px"] == pytest.approx(20, abs=1.5)
    assert report["georeference"]["pixel_size_m"] == pytest.approx(0.0873 / scale, rel=1e-3)
    assert report["row_spacing"]["m"] == pytest.approx(2.8, abs=0.15)


def test_surveyed_waypoints_in_the_files_pixels_land_on_the_working_grid(tmp_path):
    xy, labels = read_waypoints(EXAMPLE.parent)["vineyard"]
    mask = write_scaled(4, tmp_path / "x4.tif")
    xy4 = (xy + 0.5) * 4 - 0.5  # the same points in the 4x file's pixels
    result = plan_mask(mask, tmp_path / "out", surveyed(xy4, labels))
    report = result.report
    assert report["working_resolution"]["decimated_read"]
    assert report["counts"]["lanes"] == len(xy) // 2 and report["counts"]["unpaired_waypoints"] == 0
    assert report["counts"]["completed_lanes"] == 0 and result.passed

    # the daemon's replay: the CSV holds the file's pixels too
    write_waypoints(tmp_path / "waypoints.csv", [("x4", xy4, labels)])
    replay, origin = WaypointSource(None, 1, tmp_path / "waypoints.csv").detector("x4")
    again = plan_mask(mask, tmp_path / "again", replay)
    assert origin == "surveyed" and again.report["counts"] == report["counts"]


def test_a_decimated_read_averages_an_overview_at_most_half_its_pixel(tmp_path):
    # Overviews built (nearest, gdaladdo's default), then the file's own pixels wiped: whatever shows
    # rows was read from an overview.
    mask = write_scaled(4, tmp_path / "x4.tif")
    with rasterio.open(mask, "r+") as dst:
        dst.build_overviews([2, 4], rasterio.enums.Resampling.nearest)
    with rasterio.open(mask, "r+") as dst:
        dst.write(np.full((3200, 3200), 255, np.uint8), 1)
    through_overview = read_mask(mask, shape=(400, 400))  # 8 file px a pixel: the 4x overview
    assert through_overview.row_share.mean() == pytest.approx(read_mask(EXAMPLE).rows.mean(), abs=0.005)
    with pytest.raises(MaskError, match="every pixel has the value 255"):
        read_mask(mask, shape=(2400, 2400))  # 1.33 file px a pixel: no overview is fine enough
