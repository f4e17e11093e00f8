"""Lanes -> a full-coverage route: every lane once, A-B-B-A, with drivable headland turns.

The route is planned in mask pixels with the rover's sizes converted by the ground sampling
distance, against the rows as the rover meets them (``clearance.RowOutline``), then checked: every
lane covered once, no waypoint at the mouth of a lane the rows did not give, every lane at least as
wide as the rover (each narrower one named with its free width), no leg within half the rover's
width of a row edge, every turn within the turning radius, the whole route inside the fence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from headland.mission.clearance import CENTRED_RESIDUAL_PX, EDGE_PRECISION_PX, RowOutline
from headland.mission.dubins import dubins_paths
from headland.mission.headland_path import HeadlandGrid, headland_way
from headland.mission.lane_path import (
    densify,
    densify_at,
    end_direction,
    polyline_length,
    rows_beside,
    simplify,
    smooth,
    threaded,
)
from headland.mission.lanes import STRIP_SPACINGS, FieldRows, LanePairing, lane_order, lanes_to_skip
from headland.mission.rover import RoverConfig

# Legs are checked at points this far apart: the distance to the smoothed rows dips less than
# a tenth of a pixel between them.
CHECK_STEP_PX = 1.0


@dataclass
class Leg:
    """One stretch of the route: "lane" (implement on), "exit"/"entry" (straight out of / into a
    lane, across the headland) or "turn" (a Dubins path in the headland)."""

    kind: str
    points_px: np.ndarray  # (N, 2)
    lane: int | None = None
    least_px: float | None = None  # least clearance of the points, where planning measured it


@dataclass
class Check:
    passed: bool
    detail: str


@dataclass
class Route:
    legs: list[Leg]
    order: list[int]  # lane indices in driving order
    lane_jump: int  # 1 = next lane, k = skip pattern of k
    fence_px: np.ndarray  # (M, 2) inclusion polygon
    m_per_px: float
    checks: dict[str, Check] = field(default_factory=dict)
    # Least room between the rover's side and a row edge, m: per lane (by index) and per turn.
    lane_clearance_m: dict[int, float] = field(default_factory=dict)
    lane_width_m: dict[int, float] = field(default_factory=dict)  # least free width between the rows
    turn_clearance_m: list[float] = field(default_factory=list)

    def length_m(self, kinds: tuple[str, ...] = ("lane", "exit", "entry", "turn")) -> float:
        return sum(polyline_length(leg.points_px) for leg in self.legs if leg.kind in kinds) * self.m_per_px

    @property
    def start_px(self) -> np.ndarray:
        return self.legs[0].points_px[0]

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks.values())

    def beyond_mask(self, shape: tuple[int, int]) -> tuple[float, list[int]]:
        """How far (m) the route runs past the edge of the mask (``shape``: its height, width), and
        the lanes whose ways or turns do: where rows run to the image border, the rover turns on
        ground the mask does not show, as far as the fence allows."""
        h, w = shape
        furthest, lanes = 0.0, set()
        for k, leg in enumerate(self.legs):
            p = np.asarray(leg.points_px, float)
            past = np.max(
                np.maximum.reduce([-0.5 - p[:, 0], -0.5 - p[:, 1], p[:, 0] - (w - 0.5), p[:, 1] - (h - 0.5)])
            )
            if past > 0:
                furthest = max(furthest, float(past))
                # A turn is the way into the next lane.
                lane = leg.lane if leg.lane is not None else self.legs[k + 1].lane
                lanes.add(int(lane))
        return round(furthest * self.m_per_px, 2), sorted(lanes)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


class _Field:
    """The rows as the rover meets them (``RowOutline``) and the raw row pixels, for the headlands."""

    def __init__(self, rows: np.ndarray, outline: RowOutline, half_width_px: float, fence: np.ndarray):
        self.rows = rows
        self.outline = outline
        self.half_width_px = half_width_px
        self.fence = fence
        self.sides = _sides(fence)

    @cached_property
    def headland(self) -> HeadlandGrid:
        """The free ground of the headlands, for the turns no Dubins path fits (built on first use)."""
        return HeadlandGrid(self.outline.coarse_px, self.outline.origin_px, self.half_width_px, self.fence)

    def reach_between(self, a: np.ndarray, b: np.ndarray, outward: np.ndarray) -> float:
        """How far along ``outward`` the rows between the lines through ``a`` and ``b`` (both along
        ``outward``) stick out: where a turn from one lane to the other clears them all."""
        across = np.array([-outward[1], outward[0]])
        lo, hi = sorted((float(a @ across), float(b @ across)))
        edge = self.outline.edge_px  # the rows' outlines: far fewer points than their pixels
        offset = edge @ across
        between = (offset > lo + 1.0) & (offset < hi - 1.0)
        return float(np.max(edge[between] @ outward)) if between.any() else -math.inf

    def drive_out(self, start, heading, spacing_px, extra_px, max_px, radius_px):
        """The way from a lane end out of the rows, and the heading there.

        A lane that ends at the shorter of its rows, deep in a ragged or curved headland, opens
        into the wider strip between the rows around it; straight on would cut into one of them.
        The rover drives on in steps, each turning no more than its turning radius allows, the way
        that keeps most room from the rows a half spacing ahead, until no row is within a spacing
        on either side (past ``max_px``, until one side is open); then ``extra_px`` further,
        straight. Where straight on keeps the rover near the middle, it goes straight on. It stops
        short of the fence by a turning radius and ``extra_px``, room left to turn."""
        step = 2.0
        turn = min(step / max(radius_px, 1e-9), np.radians(20))
        fan = np.linspace(-turn, turn, 5)
        cos, sin = np.cos(fan), np.sin(fan)
        p, h = np.asarray(start, float), _unit(np.asarray(heading, float))
        points, travelled = [p], 0.0
        while travelled < STRIP_SPACINGS * spacing_px:
            normal = np.array([-h[1], h[0]])
            left, right = rows_beside(self.rows, p, np.array([normal, -normal]), spacing_px)
            # Past ``max_px`` only between two rows: a lane that ends deep inside the field, at a
            # row shorter than those around it, opens into a strip that leads out to a headland.
            if not (left or right) or (travelled >= max_px and not (left and right)):
                break
            # Beside one long row out to the fence (a wide orchard's outer lane): turn here.
            if _room_within(self.sides, p, h) < radius_px + extra_px + step:
                break
            options = np.stack([cos * h[0] - sin * h[1], sin * h[0] + cos * h[1]], 1)
            room = self.outline.coarse_clearance(p + 0.5 * spacing_px * options)
            straight = len(fan) // 2
            # Straight on while that keeps the rover near the middle; else the roomiest way.
            keep = room[straight] >= min(room.max(), 0.4 * spacing_px)
            best = options[straight if keep else int(np.argmax(room))]
            p, h = p + step * best, best
            points.append(p)
            travelled += step
        points.append(p + extra_px * h)
        return np.array(points), h

    def simplified(
        self, points_px: np.ndarray, tolerance_px: float, near_px: np.ndarray | None = None
    ) -> tuple[np.ndarray, float | None]:
        """The path with fewest vertices within ``tolerance_px``, the tolerance tightened where
        cutting a curve would take the rover closer to a row than the path itself goes (or than
        half its width, where the path keeps further off); and that path's least clearance,
        where telling how close it comes took it. ``near_px``: the path's points'
        ``clearance_below`` ``self.near_px(tolerance_px)``, where the caller has it already."""
        # Every point of a Douglas-Peucker cut lies within the tolerance of the path it cuts, and
        # every point of that path within half a check step of a point looked at: a path that
        # keeps half a rover and both off the rows needs no look at the cut. (Whether a path
        # comes closer than a distance needs an exact look only near that distance: far cheaper
        # than its least clearance, which only a path closer than half a rover needs.)
        below = self.near_px(tolerance_px)
        points, own = densify_at(points_px, CHECK_STEP_PX)
        if near_px is None:
            near = self.outline.clearance_below(points, below)
        else:  # only the points put in between the path's own need a look
            near = np.full(len(points), np.inf)
            near[own] = near_px
            between = np.ones(len(points), bool)
            between[own] = False
            near[between] = self.outline.clearance_below(points[between], below)
        if not np.any(near < below):
            return simplify(points_px, tolerance_px), None
        floor = self.half_width_px - 0.01
        if np.any(near < self.half_width_px):
            floor = float(near.min()) - 0.01
        while True:
            out = simplify(points_px, tolerance_px)
            if tolerance_px < 0.05:
                return out, None
            # Whether the cut comes closer than the floor: from its least clearance (the checks'
            # figure) unless the drawn outline alone shows it does.
            dense = densify(out, CHECK_STEP_PX)
            if not self.outline.touches_surely(dense, floor):
                least = self.outline.least_clearance(dense)
                if least >= floor:
                    return out, least
            tolerance_px /= 2

    def near_px(self, tolerance_px: float) -> float:
        """How near to a row a path's points must come for ``simplified`` to look at its cuts."""
        return self.half_width_px + tolerance_px + CHECK_STEP_PX / 2

    def touches(self, points_px: np.ndarray) -> bool:
        """Whether the polyline comes closer to a row than half the rover width."""
        points = np.asarray(points_px, float)
        # Its vertices first: most turns tried in a crowded headland cut a row there already.
        if self.outline.touches_surely(points, self.half_width_px):
            return True
        return self.outline.touches(densify(points, CHECK_STEP_PX), self.half_width_px)


def field_fence(rows: np.ndarray, margin_px: float, tolerance_px: float) -> np.ndarray:
    """Inclusion polygon: the convex hull of the rows grown by ``margin_px``, with few vertices.

    The grown hull is the hull of a circle of the margin around every hull vertex (a Minkowski sum);
    its vertices are then thinned so that the polygon moves by no more than ``tolerance_px``.
    """
    # The outer boundary of the rows has the same hull as all their pixels, from far fewer points.
    contours, _ = cv2.findContours(np.asarray(rows, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    points = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float32)
    hull = cv2.convexHull(points).reshape(-1, 2).astype(float)
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    circle = margin_px * np.stack([np.cos(angles), np.sin(angles)], 1)
    grown = cv2.convexHull((hull[:, None, :] + circle[None]).reshape(-1, 2).astype(np.float32))
    polygon = cv2.approxPolyDP(grown, tolerance_px, True).reshape(-1, 2).astype(float)
    # Thinning cuts corners inwards by up to the tolerance: push every vertex out by as much.
    centre = polygon.mean(axis=0)
    return polygon + tolerance_px * np.array([_unit(p - centre) for p in polygon])


def _inside(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Which points lie inside the convex polygon (the fence is convex by construction)."""
    nxt = np.roll(polygon, -1, axis=0)
    winding = np.sign(np.sum(polygon[:, 0] * nxt[:, 1] - nxt[:, 0] * polygon[:, 1]))
    edges = nxt - polygon
    # On the fence is inside, to rounding: a turn that drives out as far as the fence allows
    # starts on it (a micro-pixel either way).
    slack = -1e-6 * np.linalg.norm(edges, axis=1)
    x, y = np.asarray(points, float).reshape(-1, 2).T
    # x and y apart, the points-by-sides arrays are plain 2-D ones: cheap for a turn's few points
    # and for a whole route's (50,000 points against 28 sides: 5 ms, against 19 ms with (x, y)
    # pairs broadcast in a third axis).
    cross = edges[:, 0] * (y[:, None] - polygon[:, 1]) - edges[:, 1] * (x[:, None] - polygon[:, 0])
    return np.all(winding * cross >= slack, axis=1)


def _choose_start(pairing: LanePairing, order: list[int], rover: RoverConfig, home_px, shape):
    """Which way round to drive: the order or its mirror, entering the first lane from side 0 or 1."""
    n = len(pairing.lanes)
    options = []
    for mirrored in (False, True):
        seq = [n - 1 - i for i in order] if mirrored else list(order)
        for side in (0, 1):
            lane = pairing.lanes[seq[0]]
            entry = lane.start_px if side == 0 else lane.end_px
            options.append((seq, side, entry))
    if rover.start == "home" and home_px is not None:
        target = np.asarray(home_px, float)
    else:
        h, w = shape
        corner = rover.start if rover.start != "home" else "nw"
        target = np.array([0.0 if corner[1] == "w" else w, 0.0 if corner[0] == "n" else h])
    seq, side, _ = min(options, key=lambda o: float(np.linalg.norm(o[2] - target)))
    return seq, side


def row_outline(
    rows: np.ndarray, found: FieldRows | LanePairing, m_per_px: float, rover: RoverConfig
) -> RowOutline:
    """The outline of the rows ``found`` in ``rows`` (bool mask, True = crop row), drawn out past
    the mask over the headlands as far as the fence may lie: what ``plan_route`` drives round."""
    margin_px = rover.fence_margin_m * (1.0 / m_per_px)
    return RowOutline(found.rows, rows, found.row_width_px, found.spacing_px, pad_px=int(margin_px) + 4)


def plan_route(
    rows: np.ndarray,
    pairing: LanePairing,
    m_per_px: float,
    rover: RoverConfig,
    home_px=None,
    outline: RowOutline | None = None,
) -> Route:
    """The coverage route over the paired lanes of ``rows`` (bool mask, True = crop row);
    ``outline``: ``row_outline`` of the rows the pairing was found from, when already drawn."""
    px = 1.0 / m_per_px
    radius_px = rover.turning_radius_m * px
    half_width_px = rover.width_m / 2 * px
    spacing_px = pairing.spacing_px
    jump = lanes_to_skip(spacing_px * m_per_px, rover.turning_radius_m)
    order, side = _choose_start(pairing, lane_order(len(pairing.lanes), jump), rover, home_px, rows.shape)

    margin_px = rover.fence_margin_m * px
    reach_px = 2 * radius_px + 2 * spacing_px
    fence = field_fence(rows, margin_px, tolerance_px=max(0.25 * px, 1.0))
    outline = row_outline(rows, pairing, m_per_px, rover) if outline is None else outline
    grid = _Field(rows, outline, half_width_px, fence)
    extra_px = 0.5 * px  # past the last row end, so the turn starts with the whole rover out

    traces = []
    for k, index in enumerate(order):
        path = pairing.lanes[index].path_px
        traces.append(path if (side + k) % 2 == 0 else path[::-1])

    # Per lane, in driving order: the lane path and where the rover leaves / rejoins the headland.
    lanes = []
    lane_free_px: dict[int, float] = {}  # the narrowest free width between each lane's rows, down the lane
    for index, trace in zip(order, traces, strict=True):
        between = pairing.lanes[index].rows
        traced, free = outline.centred(
            densify(smooth(trace, spacing_px), CHECK_STEP_PX), between, spacing_px / 4
        )
        lane_free_px[index] = float(free.min())
        # Near a row end the middle is not defined (the cap is all round): off the cap instead.
        traced, traced_near = outline.kept_off(
            traced, half_width_px, grid.near_px(rover.path_tolerance_m * px)
        )
        entry, exit_ = traced[0], traced[-1]  # the lane's ends, in the middle of the strip too
        inward = end_direction(traced, True, spacing_px)
        outward = end_direction(traced, False, spacing_px)
        way_in, heading_in = grid.drive_out(entry, -inward, spacing_px, extra_px, reach_px, radius_px)
        way_out, heading_out = grid.drive_out(exit_, outward, spacing_px, extra_px, reach_px, radius_px)
        # Where the way out still runs between the lane's two rows, it keeps to the middle too
        # (from the lane's end on: that is where the lane leg ends, exactly).
        way_in = np.concatenate(
            [way_in[:1], outline.centred(way_in[1:-1], between, spacing_px / 4)[0], way_in[-1:]]
        )
        way_out = np.concatenate(
            [way_out[:1], outline.centred(way_out[1:-1], between, spacing_px / 4)[0], way_out[-1:]]
        )
        # Past the rows' ends, off a row end's round cap by the rover's half width.
        way_in = np.concatenate([way_in[:1], outline.kept_off(way_in[1:], half_width_px)[0]])
        way_out = np.concatenate([way_out[:1], outline.kept_off(way_out[1:], half_width_px)[0]])
        path, least = grid.simplified(traced, rover.path_tolerance_m * px, traced_near)
        way_in = grid.simplified(way_in[::-1], rover.path_tolerance_m * px)[0]
        way_out = grid.simplified(way_out, rover.path_tolerance_m * px)[0]
        # Where the lane's rows touch (no rover fits; rover_fits_lanes says so), the lane leg and
        # the ways in and out are led where they cross the fewest row pixels, through the gap the
        # rows leave where there is one: they show where the lane is rather than run over a row.
        if lane_free_px[index] < 2 * half_width_px:
            led = threaded(rows, path, spacing_px / 4)
            if led is not path:  # it ran over a row: how close it comes is looked at again
                path, least = led, None
            way_in, way_out = (threaded(rows, way, spacing_px / 4) for way in (way_in, way_out))
        lanes.append((index, Leg("lane", path, index, least), -heading_in, heading_out, way_in, way_out))

    legs: list[Leg] = []
    turn_failures = []
    exit_leg = None
    for k, (index, lane_leg, inward, _, way_in, way_out) in enumerate(lanes):
        entry_points = way_in
        if k > 0:
            _, _, _, prev_outward, _, prev_way_out = lanes[k - 1]
            turn, out_point, entry_point, ok = _turn(
                (prev_way_out[-1], prev_outward),
                (way_in[0], inward),
                radius_px,
                rover.turn_step_m * px,
                grid,
                fence,
            )
            # The turn may start further out than the way out of the lane: straight on to it.
            if np.linalg.norm(out_point - exit_leg.points_px[-1]) > 1e-9:
                exit_leg.points_px = np.concatenate([exit_leg.points_px, [out_point]])
            if np.linalg.norm(entry_point - way_in[0]) > 1e-9:
                entry_points = np.concatenate([[entry_point], way_in])
            legs.append(Leg("turn", turn))
            if not ok:
                turn_failures.append(index)
        legs.append(Leg("entry", entry_points, index))
        legs.append(lane_leg)
        exit_leg = Leg("exit", way_out, index)
        legs.append(exit_leg)

    route = Route(legs, order, jump, fence, m_per_px)
    route.checks = _checks(route, pairing, grid, lane_free_px, radius_px, turn_failures)
    return route


def _turn(exit_pose, entry_pose, radius_px, step_px, grid: _Field, fence):
    """The shortest Dubins turn that stays off the rows and inside the fence.

    Where the headland is a staircase of row ends, the direct turn clips a row end between the two
    lanes; the rover then drives further out of the lane first, past a row that sticks out between
    the two lanes if need be, as far as the fence allows. Returns the turn, the two points where it
    leaves and rejoins the lane lines, and whether it fits (else the shortest direct turn).
    """
    (p0, h0), (p1, h1) = exit_pose, entry_pose
    a0, a1 = math.atan2(h0[1], h0[0]), math.atan2(h1[1], h1[0])

    def starts():  # how far out each side drives before the turn; the costly look last
        yield 0.0, 0.0
        # Bring the nearer lane end level with the further one (a slanted headland).
        yield max(0.0, float((p1 - p0) @ h0)), max(0.0, float((p0 - p1) @ -h1))
        # Level with the furthest row end between the lanes (a lane deep in a notch, a longer row).
        yield (
            max(0.0, grid.reach_between(p0, p1, h0) - float(p0 @ h0)),
            max(0.0, grid.reach_between(p0, p1, -h1) - float(p1 @ -h1)),
        )

    further = np.arange(0.0, 6.01, 0.5) * radius_px
    room0, room1 = _room_within(grid.sides, p0, h0), _room_within(grid.sides, p1, -h1)
    for base0, base1 in starts():
        for extra in further:
            out0, out1 = base0 + extra, base1 + extra
            if out0 > room0 and out1 > room1:
                break
            # Where the fence stops one side, the other goes on out: a row that sticks out beside
            # one lane is passed on that side.
            q0, q1 = p0 + min(out0, room0) * h0, p1 - min(out1, room1) * h1
            # The straight runs out to the turn and back in from it are the rover's too; one that
            # meets a row meets it further out as well.
            if grid.touches(np.array([p0, q0])) or grid.touches(np.array([q1, p1])):
                break
            for path in dubins_paths((q0[0], q0[1], a0), (q1[0], q1[1], a1), radius_px):
                points = path.sample(step_px)[:, :2]
                if not grid.touches(points) and _inside(fence, points).all():
                    return points, q0, q1, True
    # A lane opening sideways onto the edge of the field or into a notch: around through the headland.
    way = headland_way(
        grid.headland,
        exit_pose,
        entry_pose,
        radius_px,
        step_px,
        lambda w: grid.touches(w) or not _inside(fence, w).all(),
    )
    if way is not None:
        return way, p0, p1, True
    shortest = dubins_paths((p0[0], p0[1], a0), (p1[0], p1[1], a1), radius_px)[0]
    return shortest.sample(step_px)[:, :2], p0, p1, False


def _sides(fence: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The fence's vertices, its sides as vectors, and which way round it runs (+1 / -1)."""
    nxt = np.roll(fence, -1, axis=0)
    return fence, nxt - fence, float(np.sign(np.sum(fence[:, 0] * nxt[:, 1] - nxt[:, 0] * fence[:, 1])))


def _room_within(sides, point: np.ndarray, heading: np.ndarray) -> float:
    """How far the rover can drive from ``point`` along ``heading`` and still be inside the fence
    (its ``_sides``): where the ray leaves the convex polygon first (0 from outside it)."""
    fence, edges, winding = sides
    rel = np.asarray(point, float) - fence
    now = winding * (edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0])  # >= 0 on the inner side
    rate = winding * (edges[:, 0] * heading[1] - edges[:, 1] * heading[0])
    if np.any(now < 0):
        return 0.0
    leaving = rate < 0
    return float(np.min(now[leaving] / -rate[leaving])) if leaving.any() else math.inf


def _checks(
    route: Route,
    pairing: LanePairing,
    grid: _Field,
    lane_free_px: dict[int, float],
    radius_px: float,
    turn_failures,
) -> dict:
    driven = [leg.lane for leg in route.legs if leg.kind == "lane"]
    n = len(pairing.lanes)
    covered = sorted(driven) == list(range(n))
    checks = {
        "lanes_covered_once": Check(covered, f"{len(set(driven))} of {n} lanes driven, {len(driven)} passes"),
        "no_lane_missed": Check(
            len(pairing.unpaired_px) == 0,
            f"{len(pairing.unpaired_px)} waypoint(s) at a row end mark no lane end of the mask; "
            f"{pairing.completed} lane(s) with an end no waypoint marks; "
            f"{len(pairing.stray_px)} waypoint(s) near no row end ignored",
        ),
    }
    rover_px = 2 * grid.half_width_px
    # What the mask cannot tell apart is not a failure: an edge is known to EDGE_PRECISION_PX.
    # (The planner itself keeps the full half width off the rows.)
    touching_px = grid.half_width_px - EDGE_PRECISION_PX
    narrow = {}
    ways = {}
    for leg in route.legs:
        if leg.kind in ("entry", "exit"):
            ways.setdefault(leg.lane, []).append(densify(leg.points_px, CHECK_STEP_PX))
    for lane in pairing.lanes:
        # Between the two rows' edges, measured from points down the lane (as the lane path was
        # centred) and along the ways in and out as far as they still run between its rows (the
        # mouth, between the row ends).
        free = np.array([lane_free_px[lane.index]])
        for way in ways.get(lane.index, []):
            # Past the lane's rows, a way out may still pass between other rows.
            gap = grid.outline.gap_width(way, 2 * grid.half_width_px)
            free = np.concatenate([free, grid.outline.free_width(way, lane.rows), gap])
        # Where the rows' outlines overlap they touch: no width, not a negative one.
        route.lane_width_m[lane.index] = round(max(float(free.min()), 0.0) * route.m_per_px, 3)
        # A lane path is in the middle to within CENTRED_RESIDUAL_PX: a lane just as wide as
        # the rover needs that much more, or its own path is seen to touch.
        if free.min() < 2 * (touching_px + CENTRED_RESIDUAL_PX):
            narrow[lane.index] = route.lane_width_m[lane.index]
    checks["rover_fits_lanes"] = Check(
        not narrow,
        "the rover fits every lane"
        if not narrow
        else f"narrower than the rover ({rover_px * route.m_per_px:.2f} m): "
        + ", ".join(f"lane {k} ({w:.2f} m free)" for k, w in sorted(narrow.items())),
    )
    bad = []
    for i, leg in enumerate(route.legs):
        # Closer to a row edge than half the rover width is a crossing.
        least = leg.least_px
        if least is None:
            least = grid.outline.least_clearance(densify(leg.points_px, CHECK_STEP_PX))
        room_m = round((least - grid.half_width_px) * route.m_per_px, 3)
        if leg.kind == "lane":
            route.lane_clearance_m[leg.lane] = room_m
        elif leg.kind == "turn":
            route.turn_clearance_m.append(room_m)
        # In a lane narrower than the rover every leg touches; rover_fits_lanes says so already.
        if leg.lane not in narrow and least < touching_px:
            bad.append((i, leg.kind))
    detail = "no leg over a row"
    if bad:
        detail = f"{len(bad)} leg(s) over a row, first: leg {bad[0][0]} ({bad[0][1]})"
    checks["no_row_crossing"] = Check(not bad, detail)
    tightest = min(
        (_tightest_radius(leg.points_px) for leg in route.legs if leg.kind == "turn"), default=math.inf
    )
    checks["turn_radius"] = Check(
        tightest >= radius_px * 0.98,
        f"tightest turn {tightest * route.m_per_px:.2f} m against {radius_px * route.m_per_px:.2f} m",
    )
    points = np.concatenate([leg.points_px for leg in route.legs])
    outside = int(np.count_nonzero(~_inside(route.fence_px, points)))
    checks["inside_fence"] = Check(outside == 0, f"{outside} route point(s) outside the fence")
    if turn_failures:
        checks["turns_fit_headland"] = Check(
            False, f"no turn into lane(s) {turn_failures} stays off rows and in fence"
        )
    return checks


def _tightest_radius(points: np.ndarray) -> float:
    """Smallest circumscribed-circle radius over consecutive point triples of a polyline."""
    if len(points) < 3:
        return math.inf
    a, b, c = points[:-2], points[1:-1], points[2:]
    ab, bc, ca = (np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1))
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ab * bc * ca / (2 * cross)
    r = r[np.isfinite(r) & (ab > 1e-6) & (bc > 1e-6)]
    return float(r.min()) if len(r) else math.inf
