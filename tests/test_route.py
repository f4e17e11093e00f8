"""Lanes and route on generated fields with ground-truth waypoints: coverage, clearance, turns."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from headland.edge.spacing import row_width_px
from headland.mission.dubins import dubins_paths
from headland.mission.lane_completion import complete_lanes
from headland.mission.lanes import lane_order, lanes_between_rows, lanes_to_skip, pair_lanes
from headland.mission.route import _tightest_radius, plan_route
from headland.mission.rover import RoverConfig
from headland.models.fields import FieldConfig, generate_field

ROW_SPACING_M = 3.0
# Completion guesses a missed lane's ends from its neighbours', which a notched headland defeats
# (bench/complete_lanes.py measures how often); its tests use fields with even headlands.
EVEN_HEADLANDS = FieldConfig(ragged_prob=0.0)


def _narrowest_gap_px(rows):
    return min(cKDTree(b).query(a)[0].min() for a, b in zip(rows[:-1], rows[1:], strict=True))


def _field_and_route(kind, index, **rover):
    field = generate_field(77, index, kind)
    m_per_px = ROW_SPACING_M / field.spacing
    row_px = row_width_px(field.mask)
    # A rover half as wide as the narrowest free strip: any contact with a row is the planner's fault.
    width_m = 0.5 * (_narrowest_gap_px(field.rows) - row_px) * m_per_px
    cfg = RoverConfig(width_m=width_m, **rover)
    route = plan_route(field.mask, pair_lanes(field.waypoints, field.labels), m_per_px, cfg)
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


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_curved_lane_path_keeps_to_the_middle(index):
    field, route, m_per_px, row_px = _field_and_route("curved", index)
    trees = [cKDTree(r) for r in field.rows]
    margin_px = row_px / 2 + 0.1 / m_per_px
    for leg in route.legs:
        if leg.kind != "lane":
            continue
        a, b = trees[leg.lane], trees[leg.lane + 1]
        # Sample the drivable path between its ends (the lane mouths sit at the row ends).
        pts = np.concatenate(
            [np.linspace(p, q, 20) for p, q in zip(leg.points_px[:-1], leg.points_px[1:], strict=True)]
        )
        da, db = a.query(pts)[0], b.query(pts)[0]
        middle = (da + db) / 2  # the local half spacing between the two centrelines
        inner = (da < 1.5 * middle) & (db < 1.5 * middle)
        assert np.all(np.minimum(da, db)[inner] >= middle[inner] - margin_px)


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


def test_pairing_survives_a_missed_lane_end():
    field = generate_field(5, 1, "straight")
    xy, labels = field.waypoints, field.labels
    drop = 2 * 5  # the headland-0 end of lane 5
    kept = np.ones(len(xy), bool)
    kept[drop] = False
    pairing = pair_lanes(xy[kept], labels[kept])
    assert len(pairing.lanes) == len(field.rows) - 2
    assert len(pairing.unpaired_px) == 1
    truth = {
        tuple(np.round(xy[2 * k + 1], 3)): tuple(np.round(xy[2 * k], 3)) for k in range(len(field.rows) - 1)
    }
    for lane in pairing.lanes:
        assert truth[tuple(np.round(lane.end_px, 3))] == tuple(np.round(lane.start_px, 3))


def test_dubins_paths_end_at_the_goal_pose():
    rng = np.random.default_rng(0)
    for _ in range(200):
        start, goal = rng.uniform(-10, 10, 3), rng.uniform(-10, 10, 3)
        for path in dubins_paths(start, goal, 1.5):
            x, y, h = path.pose_at(path.length)
            assert math.hypot(x - goal[0], y - goal[1]) < 1e-9
            assert abs(math.remainder(h - goal[2], 2 * math.pi)) < 1e-9


def test_only_lanes_with_rows_on_both_sides_are_kept():
    for kind in ("straight", "curved"):
        field = generate_field(77, 1, kind)
        pairing = pair_lanes(field.waypoints, field.labels)
        assert len(lanes_between_rows(pairing, field.mask).lanes) == len(pairing.lanes)
    # Detections along both sides of a lone row look like two lanes but have one row only.
    rows = np.zeros((200, 400), bool)
    rows[99:102, 50:350] = True
    xy = np.array([[50, 90], [350, 90], [50, 110], [350, 110]], float)
    pairing = pair_lanes(xy, np.array([0, 1, 0, 1]))
    assert len(pairing.lanes) == 2
    kept = lanes_between_rows(pairing, rows)
    assert kept.lanes == [] and len(kept.unpaired_px) == 4


@pytest.mark.parametrize("kind, index", [("straight", 0), ("straight", 1), ("curved", 0), ("curved", 1)])
def test_lanes_the_detector_missed_are_completed_from_their_neighbours(kind, index):
    field = generate_field(77, index, kind, EVEN_HEADLANDS)
    n = len(field.rows) - 1
    missed = {0, n // 2, n // 2 + 1}  # the outermost lane, and two side by side inside the field
    kept = np.ones(len(field.waypoints), bool)
    for lane in missed:
        kept[[2 * lane, 2 * lane + 1]] = False
    pairing = lanes_between_rows(pair_lanes(field.waypoints[kept], field.labels[kept]), field.mask)
    assert len(pairing.lanes) == n - len(missed)

    completed = complete_lanes(pairing, field.mask)
    assert len(completed.lanes) == n and completed.completed == len(missed) and completed.gaps_left == 0
    starts, ends = field.waypoints[0::2], field.waypoints[1::2]
    matched = []
    for lane in completed.lanes:  # each lane's ends near those of one ground-truth lane
        distance = np.maximum(
            np.linalg.norm(starts - lane.start_px, axis=1), np.linalg.norm(ends - lane.end_px, axis=1)
        )
        matched.append(int(np.argmin(distance)))
        assert distance.min() < 0.5 * pairing.spacing_px
    assert sorted(matched) == list(range(n))
    assert np.all(np.abs(np.diff(matched)) == 1)  # still in order across the field


def test_a_wide_strip_where_a_row_is_missing_gets_no_invented_lane():
    rows = np.zeros((300, 240), bool)
    centres = [20, 40, 60, 80, 100, 140, 160, 180, 200]  # no row at 120: one lane 40 px wide
    for x in centres:
        rows[30:270, x - 1 : x + 2] = True
    middles = [(a + b) / 2 for a, b in zip(centres[:-1], centres[1:], strict=True)]
    xy = np.array([(x, y) for x in middles for y in (30.0, 269.0)])
    labels = np.tile([0, 1], len(middles))
    completed = complete_lanes(lanes_between_rows(pair_lanes(xy, labels), rows), rows)
    assert len(completed.lanes) == len(middles) and completed.completed == 0 and completed.gaps_left == 0


@pytest.mark.parametrize("kind", ["straight", "curved"])
def test_complete_ground_truth_gets_no_invented_lane(kind):
    for index in range(8):
        field = generate_field(300, index, kind, EVEN_HEADLANDS)
        pairing = lanes_between_rows(pair_lanes(field.waypoints, field.labels), field.mask)
        completed = complete_lanes(pairing, field.mask)
        assert len(completed.lanes) == len(field.rows) - 1, (kind, index)
        assert completed.gaps_left == 0


def test_a_strip_narrower_than_the_rover_is_named_in_the_crossing_check():
    field = generate_field(77, 0, "straight")
    m_per_px = ROW_SPACING_M / field.spacing
    free_m = (field.spacing - row_width_px(field.mask)) * m_per_px
    route = plan_route(
        field.mask, pair_lanes(field.waypoints, field.labels), m_per_px, RoverConfig(width_m=1.2 * free_m)
    )
    check = route.checks["no_row_crossing"]
    assert not check.passed and "narrower than the rover" in check.detail
    _, fits, _, _ = _field_and_route("straight", 0)
    assert "narrower" not in fits.checks["no_row_crossing"].detail
