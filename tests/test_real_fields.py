"""Lanes on the hardest real dev masks: every labelled lane found once, none invented.

These are the fields where pairing the two headlands' waypoints went wrong even with the labelled
ends: rows bent through 90 degrees (img104, img108), staggered row ends deep inside the field
(img112, img145), wide strips where a row is missing (img100, img104), tight rows (img126), lanes
that open onto the side of another block or a notch (img108, img114, img145).
Skipped where ../shared/data is not beside the project.
"""

import functools
import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from headland.edge.labelled import read_mask_png, read_waypoints
from headland.edge.plan import plan_mask
from headland.mission.lane_path import densify
from headland.mission.lane_score import labelled_lanes, match_lanes, pixel_width_px, score_route, tolerance_px
from headland.mission.lanes import find_lanes

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real-curved-dev"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"{DATA} is not here (../shared/data)")
HARDEST = ["img100", "img104", "img108", "img112", "img126", "img145"]


@pytest.fixture(scope="module")
def truth():
    return read_waypoints(DATA)


@pytest.mark.parametrize("name", HARDEST)
def test_every_labelled_lane_is_found_once_and_none_invented(truth, name):
    xy, labels = truth[name]
    mask = read_mask_png(DATA / f"{name}.png")
    labelled = labelled_lanes(xy, labels)
    tol = tolerance_px(labelled)
    pairing = find_lanes(mask, xy, labels)
    ends = np.array([[lane.start_px, lane.end_px] for lane in pairing.lanes])
    matched = match_lanes(ends, labelled, tol)
    invented = [pairing.lanes[i].rows for i in np.flatnonzero(matched < 0)]
    assert not invented, f"{name}: lanes between rows {invented} match no labelled lane"
    hits = np.bincount(matched, minlength=len(labelled))
    assert np.all(hits == 1), f"{name}: labelled lanes found {hits.tolist()} times"
    # The labelled ends mark every lane end: none is left inferred, none unexplained.
    assert pairing.completed == 0 and len(pairing.unpaired_px) == 0


def _matched(mask: np.ndarray, xy, labels, waypoints=None) -> tuple[np.ndarray, int]:
    """For each lane found in ``mask`` (from the labelled ends, or from ``waypoints``: xy, labels),
    the labelled lane its two ends match (-1: none); and how many labelled lanes there are."""
    labelled = labelled_lanes(xy, labels)
    pairing = find_lanes(mask, *(waypoints if waypoints is not None else (xy, labels)))
    ends = np.array([[lane.start_px, lane.end_px] for lane in pairing.lanes])
    return match_lanes(ends, labelled, tolerance_px(labelled)), len(labelled)


def _vines_missing(mask: np.ndarray, count: int, seed: int) -> np.ndarray:
    """The mask with ``count`` vines gone: discs 7 px (1 m) across at random row pixels, most of
    them off the middle of the row, so the row is cut at a slant."""
    rng = np.random.default_rng(seed)
    out = mask.astype(np.uint8)
    ys, xs = np.nonzero(mask)
    for k in rng.choice(len(xs), count, replace=False):
        cv2.circle(out, (int(xs[k]), int(ys[k])), 3, 0, -1)
    return out.astype(bool)


@pytest.mark.parametrize("name", ["img100", "img108", "img137"])
def test_vines_missing_from_the_rows_open_no_lane_and_end_none_short(truth, name):
    # Before rows were joined across slanted cuts, past a vine left between two gaps and on to a
    # row's last vine beyond a missing one, 22 of 27, 25 of 32 and 3 of 7 lanes were found whole.
    xy, labels = truth[name]
    mask = _vines_missing(read_mask_png(DATA / f"{name}.png"), 40, int(name[3:]))
    matched, labelled = _matched(mask, xy, labels)
    assert np.all(matched >= 0) and np.all(np.bincount(matched, minlength=labelled) == 1)


@pytest.mark.parametrize("name", ["img13", "img44"])
def test_a_rows_last_vine_beyond_a_slanted_cut_is_where_its_lane_ends(name):
    # At 80 missing vines, the skeleton of one row bent into a slanted cut near its end, and the
    # row was drawn on the way it bent, past its last vine: the lane ended 17 px (img13) and 10 px
    # (img44) short of its labelled end, and the plan said every check passed.
    folder = DATA.parent / "real-straight-dev"
    xy, labels = read_waypoints(folder)[name]
    mask = _vines_missing(read_mask_png(folder / f"{name}.png"), 80, int(name[3:]))
    matched, labelled = _matched(mask, xy, labels)
    assert np.all(matched >= 0) and np.all(np.bincount(matched, minlength=labelled) == 1)


def test_a_scrap_of_row_that_points_at_a_row_end_across_other_rows_is_not_joined_to_it():
    # img59 with 40 vines missing: a scrap of a few pixels, left of a row end, happens to point at
    # the end of a row two rows over, 125 px away and off that row's line by 62 px. The two were
    # joined (across two rows), and three labelled lanes were not found.
    folder = DATA.parent / "real-straight-dev"
    xy, labels = read_waypoints(folder)["img59"]
    mask = _vines_missing(read_mask_png(folder / "img59.png"), 40, 59)
    matched, labelled = _matched(mask, xy, labels)
    assert np.all(matched >= 0) and np.all(np.bincount(matched, minlength=labelled) == 1)


def test_lanes_whose_rows_break_up_towards_their_ends_run_on_to_their_waypoints(truth):
    # img142 with every row thinned by a pixel a side (a segmenter that draws canopies thinner):
    # towards the top headland the rows are dotted lines, the rows found end 2-4 m short, and
    # 24 of the 30 labelled lanes were found whole. Lanes 25 and 26, where the rows are broken
    # up over more than three spacings, still end short.
    xy, labels = truth["img142"]
    cross = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    mask = cv2.erode(read_mask_png(DATA / "img142.png").astype(np.uint8), cross).astype(bool)
    matched, labelled = _matched(mask, xy, labels)
    hits = np.bincount(matched[matched >= 0], minlength=labelled)
    assert np.all(np.delete(hits, [25, 26]) == 1), hits.tolist()


def test_a_lane_is_not_drawn_on_into_the_wider_strip_beyond_a_short_row(truth, detect):
    # img104 with 40 missing vines, the shipped model's waypoints: one marks the wide strip between
    # two long rows beyond a short row's end, 2.6 spacings past a lane's end there. With rows
    # looked for 0.75 of a spacing either side, the lane was drawn on into that strip (the rows a
    # spacing and a half apart), and the plan said every check passed.
    xy, labels = truth["img104"]
    mask = _vines_missing(read_mask_png(DATA / "img104.png"), 40, 104)
    matched, labelled = _matched(mask, xy, labels, detect(mask))
    assert np.all(matched >= 0) and np.all(np.bincount(matched, minlength=labelled) == 1)


def _specks(mask: np.ndarray, count: int, seed: int) -> np.ndarray:
    """The mask with ``count`` specks of row (discs 3 px, 0.45 m, across) on free ground at least
    7 px (1 m) from any row pixel: a segmenter's noise, a bush, a post."""
    rng = np.random.default_rng(seed)
    free = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    ys, xs = np.nonzero(free > 1 / 0.15 + 1)
    out = mask.astype(np.uint8)
    for k in rng.choice(len(xs), count, replace=False):
        cv2.circle(out, (int(xs[k]), int(ys[k])), 1, 1, -1)
    return out.astype(bool)


def test_a_lane_is_not_drawn_on_to_a_waypoint_less_than_a_spacing_past_its_end(truth, detect):
    # img148 with 40 specks, the shipped model's waypoints: one stands 0.8 of a spacing past the
    # first lane's end, a speck beside it. Drawn on to waypoints from a quarter of a spacing on,
    # the lane overshot its labelled end by 10 px.
    xy, labels = truth["img148"]
    mask = _specks(read_mask_png(DATA / "img148.png"), 40, 148)
    matched, labelled = _matched(mask, xy, labels, detect(mask))
    assert np.all(matched >= 0) and np.all(np.bincount(matched, minlength=labelled) == 1)


def test_the_headlands_follow_the_labels(truth):
    """Each lane starts at its class-0 end: the waypoints' votes turn the whole field."""
    xy, labels = truth["img104"]
    pairing = find_lanes(read_mask_png(DATA / "img104.png"), xy, labels)
    starts = xy[labels == 0]
    for lane in pairing.lanes:
        assert np.min(np.linalg.norm(starts - lane.start_px, axis=1)) <= tolerance_px(
            labelled_lanes(xy, labels)
        )


def test_a_staggered_curved_field_drives_every_labelled_lane_once(truth, tmp_path):
    """img112: lanes that end at the shorter row deep inside the field, their ways out curved."""
    xy, labels = truth["img112"]
    result = plan_mask(DATA / "img112.png", tmp_path / "img112", lambda _: (xy, labels), gsd_m=0.15)
    score = score_route(result.route.legs, read_mask_png(DATA / "img112.png"), xy, labels)
    assert score.driven == score.labelled and score.invented == 0
    # Rows 2.8 m apart (median) and 0.47 m wide leave 2.3 m: a 1 m rover has at most
    # (2.3 - 1) / 2 = 0.66 m on its nearer side, however it drives; narrower lanes leave less.
    room = result.report["clearance_cm"]["lanes"]
    assert len(room) == score.labelled
    assert max(room.values()) <= 70, room
    turns = sum(leg.kind == "turn" for leg in result.route.legs)
    assert len(result.report["clearance_cm"]["turns"]) == turns


@pytest.mark.parametrize("name", ["img108", "img114", "img145"])
def test_lanes_opening_onto_a_notch_or_the_field_edge_are_reached_through_the_headland(truth, name, tmp_path):
    """img108, img114, img145: lanes that end against the side of another block or in a notch,
    where no Dubins turn fits: the way there goes round through the headland, over no row."""
    xy, labels = truth[name]
    result = plan_mask(DATA / f"{name}.png", tmp_path / name, lambda _: (xy, labels), gsd_m=0.15)
    score = score_route(result.route.legs, read_mask_png(DATA / f"{name}.png"), xy, labels)
    assert score.driven == score.labelled and score.invented == 0
    assert score.over_row == 0, f"{name}: {score.over_row} leg(s) over a row"
    assert "turns_fit_headland" not in result.route.checks
    # img145: the way into lane 4 passes 7 cm too close to a row end, between the ends of the
    # lane's two rows, where they leave 0.88 m: the lane's mouth is narrower than the rover and
    # rover_fits_lanes says so; that is no leg over a row.
    assert result.route.checks["no_row_crossing"].passed, result.route.checks["no_row_crossing"].detail


@functools.cache
def _img99_lanes():
    """img99's lanes found with its labels, its labelled lanes, and which labelled lane each matches."""
    folder = DATA.parent / "real-straight-dev"
    xy, labels = read_waypoints(folder)["img99"]
    labelled = labelled_lanes(xy, labels)
    pairing = find_lanes(read_mask_png(folder / "img99.png"), xy, labels)
    ends = np.array([[lane.start_px, lane.end_px] for lane in pairing.lanes])
    return pairing, labelled, match_lanes(ends, labelled, tolerance_px(labelled))


def test_lanes_run_to_where_the_rows_end_where_the_drawing_runs_the_row_ends_together():
    """img99 (straight, rows 7.9 px apart): at the notch the drawn ends of neighbouring rows run
    together; the rows' skeletons stop at the junction, 12-20 px short, and so did lanes 28-30."""
    _, labelled, matched = _img99_lanes()
    hits = np.bincount(matched[matched >= 0], minlength=len(labelled))
    assert hits[28:31].tolist() == [1, 1, 1]


def test_lanes_run_through_the_point_of_a_v_notch():
    """img99 (straight): lanes 26 and 27 run past the point of a V-shaped notch, where their rows
    have gaps of 3-6 spacings open to the notch on one side; the labeller drives them through.
    Each gap has a row running beside it all along on one side (a row bridged first counts)."""
    pairing, labelled, matched = _img99_lanes()
    assert np.all(matched >= 0), (
        f"lanes between rows {[pairing.lanes[i].rows for i in np.flatnonzero(matched < 0)]}"
    )
    hits = np.bincount(matched, minlength=len(labelled))
    assert hits[26:28].tolist() == [1, 1] and np.all(hits == 1), hits.tolist()


def test_a_lane_deep_in_the_field_leaves_through_the_strip_beyond_its_short_row(truth, tmp_path):
    """img108: labelled lanes 12 and 13 end at a short row deep inside the field, where the strip
    between the rows around it leads on 30 m to the headland. The ways out follow that strip to
    the open headland, so that the turn there is one the rover can drive (it was a 1.1 m hairpin
    turned inside the strip). Where that strip passes the end of a bent row it leaves 0.9 m: the
    check names the two lanes and that width, and the mask's own pixels agree."""
    xy, labels = truth["img108"]
    mask = read_mask_png(DATA / "img108.png")
    result = plan_mask(DATA / "img108.png", tmp_path / "img108", lambda _: (xy, labels), gsd_m=0.15)
    assert score_route(result.route.legs, mask, xy, labels).right
    failed = {k for k, c in result.route.checks.items() if not c.passed}
    assert failed == {"rover_fits_lanes"}, {k: result.route.checks[k].detail for k in failed}
    narrow = [int(k) for k in re.findall(r"lane (\d+)", result.route.checks["rover_fits_lanes"].detail)]
    assert narrow == [18, 19]
    for lane in narrow:
        ways = [
            leg.points_px for leg in result.route.legs if leg.lane == lane and leg.kind in ("entry", "exit")
        ]
        pixels_m = min(pixel_width_px(mask, densify(w, 1.0), 20.0) for w in ways) * 0.15
        assert pixels_m < 1.0  # the rover (1.0 m) truly does not pass
        assert abs(result.route.lane_width_m[lane] - pixels_m) < 0.1


def test_a_way_out_along_the_last_row_stops_where_the_turn_fits(truth, tmp_path):
    """img107: the outermost lanes open onto a wide headland with one row beside the way out. The
    way out goes on past its usual reach only between two rows: on while any row is beside it, it
    ran 60 m along the last row and ended in a 0.4 m turn. Every check passes."""
    xy, labels = truth["img107"]
    result = plan_mask(DATA / "img107.png", tmp_path / "img107", lambda _: (xy, labels), gsd_m=0.15)
    assert score_route(result.route.legs, read_mask_png(DATA / "img107.png"), xy, labels).right
    assert result.route.passed, {k: c.detail for k, c in result.route.checks.items() if not c.passed}


def test_a_detection_at_the_far_mouth_of_a_strip_leading_to_lanes_is_no_missed_lane(truth, detect, tmp_path):
    """img112 mirrored, the shipped model's waypoints: the model marks a strip beyond a short row
    where it opens onto the headland, 25 m from the two lanes' ends at the short row. That
    waypoint marks those lanes' way out, not a lane the rows did not give: no_lane_missed passes."""
    xy, labels = truth["img112"]
    mask = read_mask_png(DATA / "img112.png")[:, ::-1]
    xy = np.stack([mask.shape[1] - 1 - xy[:, 0], xy[:, 1]], 1)
    path = tmp_path / "img112_mirrored.png"
    cv2.imwrite(str(path), np.where(mask, 0, 255).astype(np.uint8))  # rows stored as 0, as in the set
    result = plan_mask(path, tmp_path / "plan", detect, gsd_m=0.15)
    assert score_route(result.route.legs, mask, xy, labels).right
    assert result.route.checks["no_lane_missed"].passed, result.route.checks["no_lane_missed"].detail


def test_rows_cut_by_the_image_border_turn_past_it_and_the_plan_says_so(tmp_path):
    """img40 (straight) cut at x = 600 px: its rows run to the image border, so no headland on that
    side is in the mask. The turns there go as far as the fence allows, on ground the mask does not
    show; the report and ``headland plan`` say how far and for which lanes."""
    folder = DATA.parent / "real-straight-dev"
    rows = read_mask_png(folder / "img40.png")
    path = tmp_path / "img40_cut.png"
    cv2.imwrite(str(path), np.where(rows[:, :600], 0, 255).astype(np.uint8))
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "headland.edge.cli",
            "plan",
            str(path),
            "--gsd",
            "0.15",
            "--out",
            str(tmp_path / "cut"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    report = json.loads((tmp_path / "cut" / "report.json").read_text())
    beyond = report["beyond_mask"]
    assert beyond["m"] > 2.0 and len(beyond["lanes"]) >= report["counts"]["lanes"] // 2, beyond
    assert f"runs up to {beyond['m']:.1f} m past the mask's edge" in run.stdout
    # The field as given keeps within a metre or two of its edge (its rows end 15-30 px in).
    whole = plan_mask(
        folder / "img40.png", tmp_path / "whole", lambda _: read_waypoints(folder)["img40"], gsd_m=0.15
    )
    assert whole.report["beyond_mask"]["m"] < 1.0


def test_a_lane_whose_rows_touch_but_for_a_pixel_wide_gap_is_driven_through_the_gap(tmp_path):
    """img99 (straight, 89 lanes): the rows of one lane touch along 25 px but for a gap one or two
    pixels wide (0.15-0.3 m). No rover fits there, and the plan says so; its lane leg threads that
    gap rather than running over the row (2 px over it before)."""
    folder = DATA.parent / "real-straight-dev"
    xy, labels = read_waypoints(folder)["img99"]
    result = plan_mask(folder / "img99.png", tmp_path, lambda _: (xy, labels), gsd_m=0.15)
    score = score_route(result.legs_in_file_px(), read_mask_png(folder / "img99.png"), xy, labels)
    assert score.right, score
    fits = result.route.checks["rover_fits_lanes"]
    assert not fits.passed and "(0.00 m free)" in fits.detail


def test_where_two_rows_outlines_overlap_over_free_ground_the_lane_is_named_with_that_grounds_width(
    tmp_path,
):
    """img99's rows stand 0.4-0.6 m apart and their canopies nearly meet: the smoothed outlines of
    two neighbouring rows overlap in places over ground the mask shows free. Each lane is named
    narrower than the rover with the width of the free ground between its rows (12 lanes read
    0.00 m free before, where the pixels show 0.15-0.45 m)."""
    folder = DATA.parent / "real-straight-dev"
    xy, labels = read_waypoints(folder)["img99"]
    rows = read_mask_png(folder / "img99.png")
    result = plan_mask(folder / "img99.png", tmp_path, lambda _: (xy, labels), gsd_m=0.15)
    named = [int(k) for k in re.findall(r"lane (\d+)", result.route.checks["rover_fits_lanes"].detail)]
    assert len(named) == len(result.route.lane_width_m)  # every lane of this field is too narrow
    reach = result.report["row_spacing"]["px"]
    for lane in named:
        legs = [leg.points_px for leg in result.route.legs if leg.lane == lane]
        pixels_m = min(pixel_width_px(rows, densify(p, 1.0), reach) for p in legs) * 0.15
        reported_m = result.route.lane_width_m[lane]
        assert reported_m > 0.0 or pixels_m <= 0.15, (lane, reported_m, pixels_m)
        assert abs(reported_m - pixels_m) <= 0.4, (lane, reported_m, pixels_m)


def test_the_ways_in_and_out_of_a_lane_whose_rows_touch_are_threaded_through_the_gap_too(tmp_path):
    # img114 with 80 vines missing: where lane 1 opens between its rows, they nearly touch, and
    # the way out ran over a row where the lane leg, threaded, did not.
    xy, labels = read_waypoints(DATA)["img114"]
    mask = _vines_missing(read_mask_png(DATA / "img114.png"), 80, 114)
    path = tmp_path / "img114.png"
    cv2.imwrite(str(path), np.where(mask, 0, 255).astype(np.uint8))
    result = plan_mask(path, tmp_path / "plan", lambda _: (xy, labels), gsd_m=0.15)
    score = score_route(result.legs_in_file_px(), mask, xy, labels)
    assert score.right, score
