"""Lanes and route on generated fields with ground-truth waypoints: coverage, clearance, turns."""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from headland.edge.spacing import row_width_px
from headland.mission.clearance import RowOutline
from headland.mission.dubins import dubins_paths
from headland.mission.lane_path import densify, densify_at, draw_polyline, threaded
from headland.mission.lane_score import OVER_ROW_PX, match_lanes, px_over_rows, tolerance_px
from headland.mission.lanes import _marks_a_lane_not_found, find_lanes, lane_order, lanes_to_skip
from headland.mission.route import _inside, _room_within, _sides, _tightest_radius, plan_route
from headland.mission.rover import RoverConfig
from headland.mission.rows import RowPieces, find_rows, row_pieces
from headland.models.fields import FieldConfig, generate_field

ROW_SPACING_M = 3.0


def _narrowest_gap_px(rows):
    return min(cKDTree(b).query(a)[0].min() for a, b in zip(rows[:-1], rows[1:], strict=True))


def _field_and_route(kind, index, **rover):
    field = generate_field(77, index, kind)
    m_per_px = ROW_SPACING_M / field.spacing
    row_px = row_width_px(field.mask)
    # A rover half as wide as the narrowest free strip: any contact with a row is the planner's fault.
    width_m = 0.5 * (_narrowest_gap_px(field.rows) - row_px) * m_per_px
    cfg = RoverConfig(width_m=width_m, **rover)
    route = plan_route(field.mask, find_lanes(field.mask, field.waypoints, field.labels), m_per_px, cfg)
    return field, route, m_per_px, row_px


@pytest.mark.parametrize(
    "kind, index",
    [(k, i) for k in ("straight", "curved") for i in range(4)],
)
def test_every_lane_once_no_row_crossed_turns_within_radius(kind, index):
    field, route, m_per_px, _ = _field_and_route(kind, index)
    lanes = [leg.lane for leg in route.legs if leg.kind == "lane"]
    assert sorted(lanes) == list(range(len(field.rows) - 1))
    assert route.checks["lanes_covered_once"].passed
    assert route.checks["no_row_crossing"].passed, route.checks["no_row_crossing"].detail
    assert route.checks["turn_radius"].passed, route.checks["turn_radius"].detail
    assert route.checks["inside_fence"].passed, route.checks["inside_fence"].detail
    radius_px = RoverConfig().turning_radius_m / m_per_px
    for leg in route.legs:
        if leg.kind == "turn":
            assert _tightest_radius(leg.points_px) >= 0.98 * radius_px


def test_a_lane_just_as_wide_as_the_rover_keeps_off_the_round_end_of_its_shorter_row():
    """bench/plan.py's 50-row field: lane 2 leaves 0.98 m for the 1 m rover, and where its upper row
    ends the middle of the lane is not defined; the path used to pass 7 cm too close to that row's end."""
    cfg = FieldConfig(size=800, border=40, rows=(50, 50), quad_border_prob=0.0)
    field = next(f for f in (generate_field(7, i, "straight", cfg) for i in range(50)) if len(f.rows) == 50)
    pairing = find_lanes(field.mask, field.waypoints, field.labels)
    route = plan_route(field.mask, pairing, 2.8 / field.spacing, RoverConfig())
    assert route.checks["no_row_crossing"].passed, route.checks["no_row_crossing"].detail


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_curved_lane_path_keeps_to_the_middle(index):
    field, route, m_per_px, row_px = _field_and_route("curved", index)
    trees = [cKDTree(r) for r in field.rows]
    margin_px = row_px / 2 + 0.1 / m_per_px
    for leg in route.legs:
        if leg.kind != "lane":
            continue
        pts = np.concatenate(
            [np.linspace(p, q, 20) for p, q in zip(leg.points_px[:-1], leg.points_px[1:], strict=True)]
        )
        # The two rows nearest each point are the lane's own: the path keeps to their middle.
        d = np.sort(np.stack([t.query(pts)[0] for t in trees], 1), axis=1)
        da, db = d[:, 0], d[:, 1]
        middle = (da + db) / 2
        inner = db < 1.5 * middle
        assert np.all(da[inner] >= middle[inner] - margin_px)


def test_lane_order_moves_at_least_the_jump_and_covers_all():
    for n in (3, 10, 17, 40, 101):
        for jump in (1, 2, 3, 4):
            order = lane_order(n, jump)
            assert sorted(order) == list(range(n))
            if n >= 2 * jump:
                assert min(abs(a - b) for a, b in zip(order, order[1:], strict=False)) >= jump


def test_skip_pattern_follows_from_turning_radius_and_spacing():
    assert lanes_to_skip(spacing_m=3.0, turning_radius_m=1.5) == 1
    assert lanes_to_skip(spacing_m=2.5, turning_radius_m=1.5) == 2
    assert lanes_to_skip(spacing_m=1.0, turning_radius_m=1.6) == 4
    _, route, _, _ = _field_and_route("straight", 0, turning_radius_m=2.0)
    assert route.lane_jump == lanes_to_skip(ROW_SPACING_M, 2.0) == 2


def _matched(field, pairing):
    """Index of the ground-truth lane each found lane matches (both ends within the tolerance)."""
    truth = field.waypoints.reshape(-1, 2, 2)
    ends = np.array([[lane.start_px, lane.end_px] for lane in pairing.lanes])
    return match_lanes(ends, truth, tolerance_px(truth)).tolist()


def test_a_lane_whose_waypoints_the_detector_missed_comes_from_the_mask():
    field = generate_field(5, 1, "straight")
    n = len(field.rows) - 1
    missed = [0, n // 2, n // 2 + 1]  # the outermost lane, and two side by side inside the field
    kept = np.ones(len(field.waypoints), bool)
    for lane in missed:
        kept[[2 * lane, 2 * lane + 1]] = False
    pairing = find_lanes(field.mask, field.waypoints[kept], field.labels[kept])
    assert sorted(_matched(field, pairing)) == list(range(n))
    assert pairing.completed == len(missed) and len(pairing.inferred_px) == 2 * len(missed)
    assert len(pairing.unpaired_px) == 0


def test_dubins_paths_end_at_the_goal_pose():
    rng = np.random.default_rng(0)
    for _ in range(200):
        start, goal = rng.uniform(-10, 10, 3), rng.uniform(-10, 10, 3)
        for path in dubins_paths(start, goal, 1.5):
            x, y, h = path.pose_at(path.length)
            assert math.hypot(x - goal[0], y - goal[1]) < 1e-9
            assert abs(math.remainder(h - goal[2], 2 * math.pi)) < 1e-9


def test_waypoints_beside_a_lone_row_make_no_lane():
    rows = np.zeros((200, 400), bool)
    rows[99:102, 50:350] = True
    xy = np.array([[50, 90], [350, 90], [50, 110], [350, 110]], float)
    pairing = find_lanes(rows, xy, np.array([0, 1, 0, 1]))
    assert pairing.lanes == [] and len(pairing.unpaired_px) == 4


def _straight_rows(centres, height=300, gap=None):
    rows = np.zeros((height, 240), bool)
    for x in centres:
        rows[30:270, x - 1 : x + 2] = True
    if gap is not None:
        x, y0, y1 = gap
        rows[y0:y1, x - 1 : x + 2] = False
    return rows


def test_a_wide_strip_where_a_row_is_missing_is_one_lane():
    centres = [20, 40, 60, 80, 100, 140, 160, 180, 200]  # no row at 120: one lane 40 px wide
    pairing = find_lanes(_straight_rows(centres), np.zeros((0, 2)), np.zeros(0, int))
    middles = sorted(float(np.median(lane.path_px[:, 0])) for lane in pairing.lanes)
    assert np.allclose(middles, [(a + b) / 2 for a, b in zip(centres[:-1], centres[1:], strict=True)], atol=1)


def test_a_gap_in_a_row_opens_no_lane_into_the_next():
    centres = [20, 40, 60, 80, 100, 120]
    rows = _straight_rows(centres, gap=(60, 120, 150))  # 30 px of missing vines in the middle row
    pairing = find_lanes(rows, np.zeros((0, 2)), np.zeros(0, int))
    assert len(pairing.lanes) == len(centres) - 1
    for lane in pairing.lanes:  # each lane keeps to its own strip from end to end
        x = lane.path_px[:, 0]
        assert x.max() - x.min() < 3 and lane.path_px[:, 1].min() < 35 and lane.path_px[:, 1].max() > 265


@pytest.mark.parametrize("across_px", [4, 6])
def test_rows_at_45_degrees_drawn_as_pixel_staircases_are_found_end_to_end(across_px):
    # Zhang-Suen thinning wipes out such a band's whole skeleton: no row, no lane at all.
    y, x = np.mgrid[:300, :300]
    rows = np.zeros((300, 300), bool)
    for k in range(6):  # 14 px apart, 141 px long
        rows |= (x + y >= 200 + 20 * k) & (x + y < 200 + 20 * k + across_px) & (np.abs(x - y) <= 100)
    pairing = find_lanes(rows, np.zeros((0, 2)), np.zeros(0, int))
    assert len(pairing.lanes) == 5
    for lane in pairing.lanes:
        along = lane.path_px[:, 0] - lane.path_px[:, 1]
        assert along.min() < -94 and along.max() > 94


def test_a_wide_row_cut_apart_at_a_junction_is_one_row():
    # Cutting out a junction of a 6 px wide row's skeleton (a row seen at 1.5x) leaves its two
    # pieces 4.7 px apart and offset 2.5 px across: further apart than a thin row's junction.
    before = np.stack([np.arange(10.0, 101.0), np.full(91, 50.0)], 1)
    after = np.stack([np.arange(104.0, 201.0), np.full(97, 52.5)], 1)
    mask = np.zeros((100, 220), bool)
    mask[47:56, 8:203] = True
    rows = find_rows(RowPieces([before, after], 6.0, mask), spacing_px=20.0)
    assert len(rows) == 1 and rows[0].length_px > 190


@pytest.mark.parametrize("crack_px", [1, 3, 8])
def test_a_bush_drawn_just_apart_from_the_end_of_its_row_is_where_the_row_ends(crack_px):
    # Its own skeleton is too short to be a piece: without it the lanes beside end 10 px short.
    # (8 px: the last vine of a row beyond a missing one, rows 20 px apart.)
    rows = _straight_rows([20, 40, 60, 80])  # rows 3 px wide
    bush = np.zeros(rows.shape, np.uint8)
    cv2.circle(bush, (60, 275), 4, 1, -1)
    rows |= bush.astype(bool)
    rows[270 - crack_px + 1 : 271, 55:66] = False
    ends = {round(r.points_px[0, 0]): r.points_px[:, 1].max() for r in find_rows(row_pieces(rows), 20.0)}
    assert ends[60] >= 278 and ends[40] < 271


def test_a_row_end_is_not_drawn_on_across_a_gap_onto_another_row():
    # A missing vine's gap is drawn across to the row's last vine, not to a row that passes just
    # beyond the end (rows that converge, a headland row square to the others).
    rows = _straight_rows([20, 40, 60, 80])  # rows 3 px wide, ending at y = 269
    rows[278:281, 10:230] = True  # 8 px beyond the ends
    found = find_rows(row_pieces(rows), 20.0)
    ends = [r.points_px[:, 1].max() for r in found if np.ptp(r.points_px[:, 0]) < 3]  # the four rows
    assert len(ends) == 4 and max(ends) < 272


def test_a_speck_at_the_mouth_of_a_lane_does_not_end_the_lane_as_headland():
    # The rays near the lane's end meet it before the row beyond: taken for a row that stands
    # between, it made the whole lane the strip past a staggered headland.
    centres = [20, 40, 60, 80, 100]
    rows = _straight_rows(centres)
    rows[262:269, 46:48] = True  # a bush or a weed, 7 px long, in the lane between 40 and 60
    pairing = find_lanes(rows, np.zeros((0, 2)), np.zeros(0, int))
    middles = sorted(float(np.median(lane.path_px[:, 0])) for lane in pairing.lanes)
    assert np.allclose(middles, [30, 50, 70, 90], atol=1.5)
    assert all(lane.path_px[:, 1].min() < 35 and lane.path_px[:, 1].max() > 255 for lane in pairing.lanes)


def test_a_long_gap_between_rows_that_run_on_is_a_bay_of_dead_vines_not_two_blocks():
    centres = [20, 40, 60, 80, 100, 120]
    rows = _straight_rows(centres, gap=(60, 100, 200))  # 5 spacings of vines missing in one row
    pairing = find_lanes(rows, np.zeros((0, 2)), np.zeros(0, int))
    assert len(pairing.lanes) == len(centres) - 1
    assert all(lane.path_px[:, 1].min() < 35 and lane.path_px[:, 1].max() > 265 for lane in pairing.lanes)


def test_a_track_across_every_row_splits_the_field_into_two_blocks():
    centres = [20, 40, 60, 80, 100, 120]
    rows = _straight_rows(centres)
    rows[120:180] = False  # a 3-spacing headland square to the rows between two blocks
    pairing = find_lanes(rows, np.zeros((0, 2)), np.zeros(0, int))
    assert len(pairing.lanes) == 2 * (len(centres) - 1)
    assert all(lane.path_px[:, 1].max() < 125 or lane.path_px[:, 1].min() > 175 for lane in pairing.lanes)


@pytest.mark.parametrize("kind", ["straight", "curved"])
def test_every_lane_of_generated_fields_is_found_none_invented(kind):
    for index in range(8):  # ragged headlands included: lanes that end deep inside the field
        field = generate_field(300, index, kind)
        matched = _matched(field, find_lanes(field.mask, field.waypoints, field.labels))
        assert sorted(matched) == list(range(len(field.rows) - 1)), (kind, index)


def _drawn_rows(spacing_px: int, width_px: int, count: int = 8):
    """Straight rows drawn exactly: ``width_px`` rows of pixels every ``spacing_px``, x 100..700,
    with a waypoint at both ends of every lane."""
    mask = np.zeros((400, 800), bool)
    top = 60
    for k in range(count):
        y = top + k * spacing_px
        mask[y : y + width_px, 100:700] = True
    lanes = [top + k * spacing_px + width_px + (spacing_px - width_px) / 2 for k in range(count - 1)]
    xy = np.array([p for y in lanes for p in ((100.0, y), (700.0, y))])
    return mask, xy, np.tile([0, 1], len(lanes))


def test_a_lane_narrower_than_the_rover_is_named_with_its_free_width():
    mask, xy, labels = _drawn_rows(spacing_px=12, width_px=4)  # 8 px between the rows' edges
    m_per_px = 0.15
    route = plan_route(mask, find_lanes(mask, xy, labels), m_per_px, RoverConfig(width_m=10 * m_per_px))
    check = route.checks["rover_fits_lanes"]
    assert not check.passed
    assert len(route.lane_width_m) == 7
    for lane, width_m in route.lane_width_m.items():
        assert width_m == pytest.approx(8 * m_per_px, abs=0.5 * m_per_px)
        assert f"lane {lane} ({width_m:.2f} m free)" in check.detail
    fits = plan_route(mask, find_lanes(mask, xy, labels), m_per_px, RoverConfig(width_m=6 * m_per_px))
    assert fits.checks["rover_fits_lanes"].passed


def test_a_path_over_rows_that_touch_is_led_where_it_crosses_the_fewest_row_pixels():
    # Two rows run together from x = 10 to 30, leaving only a diagonal chain of free pixels.
    ys, xs = np.mgrid[:40, :40]
    rows = (xs >= 10) & (xs <= 30) & (ys != xs)
    path = np.array([[2.0, 3.0], [37.0, 38.0]])  # a pixel off the chain: over the rows all along it
    assert px_over_rows(rows, path) > 20
    led = threaded(rows, path, corridor_px=3.0)
    assert px_over_rows(rows, led) == 0.0
    assert np.array_equal(led[[0, -1]], path)  # where it meets the legs before and after
    rows[20, 20] = True  # the gap closed by one pixel: the way crosses that pixel alone (diagonally)
    assert 0.0 < px_over_rows(rows, threaded(rows, path, corridor_px=3.0)) <= 2.0
    rows[18:23, 18:23] = True  # closed along 5 px of the chain: across those alone, diagonally
    assert 5.0 <= px_over_rows(rows, threaded(rows, path, corridor_px=3.0)) <= 5 * math.sqrt(2) + 1.0
    assert np.array_equal(threaded(rows, led, corridor_px=3.0), led)  # over no row: as it was


def test_a_way_on_past_the_masks_edge_is_led_through_the_gap_and_reads_no_row_beyond_the_edge():
    """Where rows run to the mask's edge, a way out of a lane goes on beyond it. Past the edge no row
    is known: the way there is free ground, not the edge's row pixels read again (which led the way
    to a pixel outside the search's box: an IndexError, or a chain wrapped round to the other side)."""
    rows = np.zeros((40, 60), bool)
    rows[10:16, :25] = rows[17:23, :25] = True  # two rows on to the left edge, a pixel-wide gap between
    way = np.array([[20.0, 15.4], [-12.0, 15.4]])  # on the first row's edge, then out past the mask
    assert px_over_rows(rows, way) > 20
    led = threaded(rows, way, corridor_px=2.0)
    assert np.array_equal(led[[0, -1]], way)
    assert px_over_rows(rows, led) <= 2.0  # through the gap, off the rows but where it starts on one
    rows[13:19, :3] = True  # the rows touch at the edge, across the way's line: crossed, no crash
    assert np.array_equal(threaded(rows, way, corridor_px=2.0)[[0, -1]], way)


def test_the_free_width_between_two_rows_is_their_edges_gap_and_none_past_their_ends():
    rows, xy, labels = _drawn_rows(spacing_px=14, width_px=4, count=3)
    pairing = find_lanes(rows, xy, labels)
    outline = RowOutline(pairing.rows, rows, pairing.row_width_px, pairing.spacing_px, pad_px=10)
    lane = pairing.lanes[0]
    middle = lane.path_px[len(lane.path_px) // 2]
    beyond = lane.end_px + 20 * (lane.end_px - lane.start_px) / np.linalg.norm(lane.end_px - lane.start_px)
    free = outline.free_width(np.array([middle, beyond]), lane.rows)
    assert abs(free[0] - 10.0) <= 0.5 and np.isinf(free[1])
    # A point a pixel inside one of the rows (a path that scrapes its canopy) reads the same gap.
    across = outline.clearance(middle[None], row=lane.rows[0])[0]
    toward = outline._nearest_edge(middle[None], lane.rows[0])[1][0] - middle
    inside = middle + (across + 1.0) * toward / np.linalg.norm(toward)
    assert outline.clearance(inside[None])[0] < 0
    _, width = outline.centred(np.array([middle, inside]), lane.rows, pairing.spacing_px / 4)
    assert abs(width[1] - width[0]) <= 0.1, width


def test_a_waypoint_in_the_open_headland_is_a_stray_one_at_a_lane_mouth_is_a_missed_lane():
    mask, xy, labels = _drawn_rows(spacing_px=16, width_px=4)
    stray = np.array([[40.0, 150.0]])  # 60 px out from the row ends, in the open headland
    pairing = find_lanes(mask, np.concatenate([xy, stray]), np.concatenate([labels, [0]]))
    assert len(pairing.lanes) == 7
    assert len(pairing.unpaired_px) == 0 and np.allclose(pairing.stray_px, stray)
    route = plan_route(mask, pairing, 0.15, RoverConfig(width_m=0.6))
    assert route.checks["no_lane_missed"].passed and "1 waypoint(s) near no row end ignored" in (
        route.checks["no_lane_missed"].detail
    )
    # The same lane mouth, once the lane that starts there is taken away: a lane the rows did not give.
    mouth = xy[2]
    there = min(pairing.lanes, key=lambda lane: np.linalg.norm(lane.path_px - mouth, axis=1).min())
    others = [lane for lane in pairing.lanes if lane is not there]
    paths = cKDTree(np.concatenate([lane.path_px for lane in others]))
    ends = cKDTree([e for lane in others for e in (lane.start_px, lane.end_px)])
    assert _marks_a_lane_not_found(mask, mouth, pairing.rows, paths, ends, pairing.spacing_px)
    all_paths = cKDTree(np.concatenate([lane.path_px for lane in pairing.lanes]))
    assert not _marks_a_lane_not_found(mask, mouth, pairing.rows, all_paths, ends, pairing.spacing_px)


def test_a_turn_driven_out_as_far_as_the_fence_allows_is_inside_it():
    """A turn starts as far out as the fence allows: that point lies on the fence, which counts as
    inside (it came out a micro-pixel beyond in 45 % of random cases, and a right plan of img145,
    enlarged 1.5x, said a route point was outside the fence)."""
    rng = np.random.default_rng(0)
    for _ in range(100):
        fence = cv2.convexHull(rng.uniform(0, 800, (12, 2)).astype(np.float32)).reshape(-1, 2).astype(float)
        centre = fence.mean(axis=0)
        for angle in rng.uniform(0, 2 * np.pi, 10):
            heading = np.array([np.cos(angle), np.sin(angle)])
            edge = centre + _room_within(_sides(fence), centre, heading) * heading
            assert _inside(fence, edge[None])[0]
            assert not _inside(fence, (edge + 0.01 * heading)[None])[0]


def test_row_pixels_no_row_accounts_for_are_seen_by_the_checks_and_kept_off():
    """A bush (or a row's end the skeleton lost) in the headland, where the first turn went: no row
    is found there, yet the rover would meet it. Before, the outline had only the rows found: the
    plan drove over it and every check passed."""
    mask, xy, labels = _drawn_rows(spacing_px=16, width_px=4)
    m_per_px, rover = 0.15, RoverConfig(width_m=0.6)
    clean = plan_route(mask, find_lanes(mask, xy, labels), m_per_px, rover)
    turn = next(leg for leg in clean.legs if leg.kind == "turn")
    bush = turn.points_px[len(turn.points_px) // 2]
    cv2.circle(mask.view(np.uint8), tuple(int(v) for v in np.rint(bush)), 3, 1, -1)
    pairing = find_lanes(mask, xy, labels)
    outline = RowOutline(pairing.rows, mask, pairing.row_width_px, pairing.spacing_px, pad_px=10)
    assert outline.clearance(bush[None])[0] < 0  # inside it
    route = plan_route(mask, pairing, m_per_px, rover)
    over = [px_over_rows(mask, leg.points_px) for leg in route.legs]
    assert max(over) < OVER_ROW_PX or not route.checks["no_row_crossing"].passed
    assert route.passed  # the headland has room to turn round it


@pytest.mark.parametrize("index", [0, 1])
def test_what_the_planner_measures_once_and_reuses_is_what_looking_again_gives(index):
    """A lane's free width comes from centring its path, a lane path's clearance from keeping it off
    the rows, and a lane leg's least clearance from simplifying it; the simplifying and the checks
    reuse them instead of looking again. A
    rover nearly as wide as the narrowest lane, so that lane paths come near their rows."""
    field = generate_field(77, index, "curved")
    m_per_px = ROW_SPACING_M / field.spacing
    row_px = row_width_px(field.mask)
    rover = RoverConfig(width_m=0.9 * (_narrowest_gap_px(field.rows) - row_px) * m_per_px)
    pairing = find_lanes(field.mask, field.waypoints, field.labels)
    half_px, below_px = rover.width_m / 2 / m_per_px, (rover.width_m / 2 + rover.path_tolerance_m) / m_per_px
    pad_px = int(rover.fence_margin_m / m_per_px) + 4
    outline = RowOutline(pairing.rows, field.mask, pairing.row_width_px, pairing.spacing_px, pad_px=pad_px)
    for lane in pairing.lanes:
        middle = densify(lane.path_px, 1.0)
        path, width = outline.centred(middle, lane.rows, pairing.spacing_px / 4)
        clear = [outline.clearance(middle, row=row) for row in lane.rows]
        off_rows = (clear[0] > 0) & (clear[1] > 0)
        assert np.array_equal(width[off_rows], clear[0][off_rows] + clear[1][off_rows])
        kept, clear = outline.kept_off(path, half_px, below_px)
        assert np.array_equal(clear, outline.clearance_below(kept, below_px))
        dense, at = densify_at(kept, 0.5)
        assert np.array_equal(dense[at], kept) and len(dense) > len(kept)
    route = plan_route(field.mask, pairing, m_per_px, rover)
    measured = [leg for leg in route.legs if leg.kind == "lane" and leg.least_px is not None]
    assert measured  # the lanes narrowest for the rover
    for leg in measured:
        assert leg.least_px == outline.least_clearance(densify(leg.points_px, 1.0))


def test_the_drawn_outline_gives_the_true_distances_to_the_last_bit():
    """Every distance of the drawing is the root of a whole number of px², rounded once. OpenCV's
    exact transform, on one thread (as on a companion computer told to keep a core free), was off
    by a last bit at about a third of the pixels, and not the same third from one call to the
    next: the same mask planned after others could turn out of a lane the other way (a tie
    between two headings, in the 200-row field)."""
    field = generate_field(77, 0, "curved")
    pairing = find_lanes(field.mask, field.waypoints, field.labels)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        args = (pairing.rows, field.mask, pairing.row_width_px, pairing.spacing_px)
        drawn = [RowOutline(*args, pad_px=20).coarse_px for _ in range(2)]
    finally:
        cv2.setNumThreads(threads)
    for coarse in drawn:
        distance = coarse + np.float32(0.5)
        assert distance.dtype == np.float32 and distance.max() > 20
        true = np.sqrt(np.rint(distance.astype(np.float64) ** 2)).astype(np.float32)
        assert np.array_equal(distance, true)


@pytest.mark.parametrize("thickness", [1, 3, 9])
def test_a_polyline_drawn_through_its_turns_only_covers_the_pixels_of_every_vertex(thickness):
    """The rows' rasters are drawn through only the vertices where a chain turns: the pixels are
    those of a pen through every vertex, for skeleton chains (unit steps, long straight runs) and
    for row centrelines (steps of about 2 px, half-pixel ties in the rounding)."""
    field = generate_field(5, 0, "curved")
    chains = row_pieces(field.mask).chains
    rows = find_lanes(field.mask, field.waypoints, field.labels).rows
    lines = (
        chains
        + [row.points_px for row in rows]
        + [np.array([[3.5, 2.5], [4.5, 2.5], [5.5, 2.5], [9.0, 7.0]])]
    )
    assert sum(len(c) for c in chains) > 2000
    fewer = 0
    for offset in (0, 1):
        every, turns = (np.zeros((field.mask.shape[0] + 2, field.mask.shape[1] + 2), np.int32) for _ in "ab")
        for k, line in enumerate(lines):
            pixels = (np.rint(line).astype(np.int32) + offset).reshape(-1, 1, 2)
            cv2.polylines(every, [pixels], False, k + 1, thickness)
            draw_polyline(turns, line, k + 1, thickness, offset=offset)
            step = np.diff(pixels.reshape(-1, 2), axis=0)
            fewer += int(np.count_nonzero(np.all(step[1:] == step[:-1], axis=1)))
        assert np.array_equal(every, turns)
    assert fewer > 1000  # vertices left out: the test drew what it means to
