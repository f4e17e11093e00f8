"""The main job: one mask file -> the mission files of its field, checked, in one output folder.

Stages (each timed in report.json): read the mask and its georeference at the field's working
resolution (:mod:`headland.edge.working`: decimated when the file's pixels are much finer than the
rows need) and bring it to ground metres (:mod:`headland.edge.ground`), bring it to the trained
scale, find and cluster the waypoints, pair them into lanes, plan the route, convert it to WGS84,
build the mission and fence items, write the files. The folder appears whole or not at all.

Every pixel coordinate of the plan (the preview, ``row_spacing.px``) is on the working grid;
``report.json`` ``working_resolution`` says which it is. Map and GNSS output convert from the
working grid's Georef, the file's with larger steps: no position is rounded to a working pixel.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from headland.edge.georef import Georef, GeorefError, GeoTransformer, pixel_to_map
from headland.edge.inference import WaypointModel
from headland.edge.mask_io import DEFAULT_LIMITS, MaskLimits, read_header
from headland.edge.scale import prepare
from headland.edge.working import WorkingResolutionError, read_probe, read_working
from headland.mission import files
from headland.mission.clearance import RowOutline
from headland.mission.headland_split import split_on_lanes
from headland.mission.lane_mouths import refine_positions
from headland.mission.lanes import FieldRows, field_rows, find_lanes
from headland.mission.mission_items import fence_items, mission_items
from headland.mission.preview import render_preview, write_preview
from headland.mission.route import Leg, Route, plan_route, row_outline
from headland.mission.rover import RoverConfig

# The shipped model lies beside the training code; locating the file imports nothing from there.
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "clusterway.onnx"


# A 200-row field has 400 lane ends; thousands mean noise, and pairing them would take minutes.
MAX_WAYPOINTS = 2000
# Up to this many pixels the rows are found beside the network's pass, a larger field's after it:
# what the rows job frees, interleaved with the network's memory, stays with the process. Peak
# memory in turn / beside: 2.6 Mpx 488 / 533 MB, 5.8 Mpx 889 / 999 MB, 10.2 Mpx 1429 / 1578 MB,
# past the daemon's MemoryMax (systemd/headland-edge.service), for 10-15 % of the plan's time.
ROWS_BESIDE_NETWORK_PX = 4_000_000


class PlanError(ValueError):
    """The mask cannot be planned: the message names the file and says why (exit code 2)."""


@dataclass
class PlanResult:
    out_dir: Path
    route: Route
    report: dict
    timings_s: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.route.passed

    def legs_in_file_px(self) -> list[Leg]:
        """The route's legs in the mask file's pixels (those of its labels): a field whose rows
        lie far apart is planned on a coarser working grid that covers the file's extent exactly."""
        grid = self.report["working_resolution"]
        scale = np.divide(grid["file_shape_px"], grid["shape_px"])  # file pixels per working pixel, x, y
        return [replace(leg, points_px=(leg.points_px + 0.5) * scale - 0.5) for leg in self.route.legs]


@contextmanager
def _stage(timings: dict, name: str):
    start = time.perf_counter()
    yield
    timings[name] = round(time.perf_counter() - start, 4)


# Waypoints (x, y px, in the pixels of the rows it is given) and headland labels of a mask. A
# detector with ``in_file_pixels = True`` gives them in the mask FILE's pixels instead (surveyed lane
# ends, see :func:`surveyed`): it is called ``detect(rows, file_shape=(height, width))`` and its
# waypoints are mapped onto the working grid.
Detector = Callable[..., tuple[np.ndarray, np.ndarray]]


def surveyed(xy_file_px: np.ndarray, labels: np.ndarray) -> Detector:
    """A detector that gives these waypoints, known in the mask file's pixels, at any working grid."""

    def detect(_rows: np.ndarray, file_shape: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(xy_file_px, float).copy(), np.asarray(labels).copy()

    detect.in_file_pixels = True
    return detect


def model_detector(model: WaypointModel) -> Detector:
    """Waypoints (x, y px) and headland labels of a mask, via the trained scale and the network."""

    def detect(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        model_input = prepare(rows)
        found = model.detect(model_input.rows)
        strong = np.flatnonzero(found.label >= 0)
        strong = strong[np.argsort(-found.confidence[strong], kind="stable")]  # strongest first
        return model_input.to_original(found.xy[strong]), found.label[strong]

    return detect


def plan_mask(
    mask_path: Path,
    out_dir: Path,
    detect: Detector,
    rover: RoverConfig = RoverConfig(),
    gsd_m: float | None = None,
    limits: MaskLimits = DEFAULT_LIMITS,
    source: dict | None = None,
) -> PlanResult:
    """Plan the field of ``mask_path`` into ``out_dir``; raises PlanError / MaskError on bad input."""
    mask_path, out_dir = Path(mask_path), Path(out_dir)
    timings: dict[str, float] = {}
    with _stage(timings, "read_mask"):
        header = read_header(mask_path, limits)
        georef = header.georef
        if georef is None:
            if gsd_m is None:
                read_probe(mask_path, header, limits)  # a file that is no mask is told as such first
                raise PlanError(
                    f"{mask_path}: no georeference (GeoTIFF, world file + .prj or JSON sidecar): "
                    "give --gsd to plan in metres without GNSS output"
                )
            georef = Georef.from_gsd(gsd_m)
        try:
            working = read_working(mask_path, header, georef, rover, limits)
        except GeorefError as err:
            raise PlanError(f"{mask_path}: {err}") from None
        except WorkingResolutionError as err:
            raise PlanError(f"{mask_path}: too large to plan: {err}") from None
    ground = working.ground
    rows, georef, m_per_px = ground.rows, ground.georef, ground.m_per_px

    # The rows and the lanes between them come from the mask alone: they are found on a second
    # core while the network runs (its pass lets go of the interpreter), and named by the
    # waypoints after. Each job's own time is in the report beside the stages.
    in_parallel: dict[str, float] = {}
    with _stage(timings, "rows_and_waypoints"), ThreadPoolExecutor(1) as helper:
        rows_job = partial(_timed, in_parallel, "rows", _rows_and_outline, rows, m_per_px, rover)
        beside = helper.submit(rows_job) if rows.size <= ROWS_BESIDE_NETWORK_PX else None
        with _stage(in_parallel, "waypoints"):
            if getattr(detect, "in_file_pixels", False):
                xy, labels = detect(rows, file_shape=working.file_shape)
                xy = working.to_working(xy) if len(xy) else np.zeros((0, 2))
            else:
                xy, labels = detect(rows)
        seen, outline = beside.result() if beside else rows_job()
    if len(xy) > MAX_WAYPOINTS:
        raise PlanError(
            f"{mask_path}: {len(xy)} waypoints found, more than {MAX_WAYPOINTS}: "
            "this does not look like a crop-row mask at the trained scale"
        )
    with _stage(timings, "lanes"):
        pairing = find_lanes(rows, xy, labels, seen)
        # Each waypoint's headland made consistent with the lanes, the waypoint at each lane end
        # put on its mouth: what ``headland evaluate`` scores as method "lanes". The detectors
        # give their strongest waypoints first, which is the one a lane end keeps.
        labels = split_on_lanes(pairing, xy, labels, np.ones(len(xy))).labels
        xy = refine_positions(pairing, xy, -np.arange(len(xy), dtype=float))
    if len(pairing.lanes) < 2:
        raise PlanError(
            f"{mask_path}: {len(pairing.lanes)} lane(s) found ({len(xy)} waypoints): "
            "a field needs at least three rows to plan"
        )
    if len(pairing.inferred_px) == 2 * len(pairing.lanes):
        # The mask has lanes, but the network sees none of their ends: not the field it knows.
        raise PlanError(
            f"{mask_path}: {len(pairing.lanes)} lane(s) found in the mask, but none of the "
            f"{len(xy)} waypoints marks a lane end: wrong model, or not a crop-row mask at its scale"
        )
    with _stage(timings, "route"):
        route = plan_route(rows, pairing, m_per_px, rover, outline=outline)
    del outline  # its rasters, the plan's largest arrays, are not kept through the writing

    geodetic = georef.crs is not None
    with _stage(timings, "geodesy"):
        to_lonlat = GeoTransformer(georef).pixel_to_lonlat if geodetic else None
    with _stage(timings, "mission"):
        mission = mission_items(route, to_lonlat, rover) if geodetic else []
        fence = fence_items(to_lonlat(route.fence_px)) if geodetic else []

    report = {
        "input": str(mask_path),
        "passed": route.passed,
        "checks": {k: asdict(c) for k, c in route.checks.items()},
        "georeference": {
            "crs": georef.crs.to_string() if geodetic else None,  # GNSS output converts from here
            "planned_in": ground.planned_in,  # the metric frame of every length
            "pixel_size_m": working.file_m_per_px,  # the file's pixels on the ground
            "fit_residual_m": round(ground.fit_residual_m, 4),
            # the file's (width, height) when planned on other pixels (decimated, made square), or None
            "resampled_from_px": _resampled_from(working),
            "gnss_output": geodetic,
        },
        "working_resolution": working.report(),  # the grid of every "px" below, and why
        "row_spacing": {"px": pairing.spacing_px, "m": pairing.spacing_px * m_per_px},
        "counts": {
            "waypoints": len(xy),
            "lanes": len(pairing.lanes),
            "unpaired_waypoints": len(pairing.unpaired_px),
            "stray_waypoints": len(pairing.stray_px),
            "completed_lanes": pairing.completed,
            "turns": sum(leg.kind == "turn" for leg in route.legs),
            "mission_items": len(mission),
            "fence_vertices": len(fence),
        },
        "route": {
            "length_m": round(route.length_m(), 2),
            "lane_length_m": round(route.length_m(("lane",)), 2),
            "turn_overhead": round(route.length_m() / max(route.length_m(("lane",)), 1e-9) - 1, 4),
            "lane_jump": route.lane_jump,
            "lane_order": route.order,
        },
        # Where rows run to the image border the turns there are on ground the mask does not show.
        "beyond_mask": dict(zip(("m", "lanes"), route.beyond_mask(rows.shape), strict=True)),
        "clearance_cm": {
            "lanes": {str(k): round(v * 100, 1) for k, v in sorted(route.lane_clearance_m.items())},
            "turns": [round(v * 100, 1) for v in route.turn_clearance_m],
        },
        # Least width between the two rows' edges along each lane: the rover needs its own width.
        "free_width_cm": {str(k): round(v * 100, 1) for k, v in sorted(route.lane_width_m.items())},
        "rover": asdict(rover),
        "source": source or {},
        "timings_s": timings,  # one after the other: their sum is the plan's time
        "in_parallel_s": in_parallel,  # rows_and_waypoints' two jobs (in turn above ROWS_BESIDE_NETWORK_PX)
    }
    _write_outputs(
        out_dir,
        rows,
        xy,
        labels,
        pairing.inferred_px,
        route,
        mission,
        fence,
        to_lonlat,
        georef,
        report,
        rover,
    )
    timings["write"] = report["timings_s"]["write"]
    return PlanResult(out_dir, route, report, timings)


def _timed(timings: dict, name: str, job: Callable, *args):
    with _stage(timings, name):
        return job(*args)


def _rows_and_outline(
    rows: np.ndarray, m_per_px: float, rover: RoverConfig
) -> tuple[FieldRows, RowOutline | None]:
    """The mask's rows and unnamed lanes, and the rows' outline the route drives round (None
    where no two rows stand side by side: nothing to plan)."""
    seen = field_rows(rows)
    return seen, row_outline(rows, seen, m_per_px, rover) if np.isfinite(seen.spacing_px) else None


def _resampled_from(working) -> list[int] | None:
    if working.ground.rows.shape == working.file_shape and working.ground.resampled_from is None:
        return None
    return [working.file_shape[1], working.file_shape[0]]


def _write_outputs(
    out_dir, rows, xy, labels, inferred_px, route, mission, fence, to_lonlat, georef, report, rover
) -> None:
    """Everything into a temporary sibling folder, then one rename: readers never see half a plan."""
    start = time.perf_counter()
    tmp = out_dir.parent / f".{out_dir.name}.part"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    stem = Path(report["input"]).stem
    write_preview(tmp / "preview.png", render_preview(rows, xy, labels, route, inferred_px))
    legs = [(leg.kind, leg.lane, leg.points_px) for leg in route.legs]
    if to_lonlat is not None:
        (tmp / f"{stem}.plan").write_text(files.dumps(files.plan_json(mission, fence, rover.lane_speed_m_s)))
        (tmp / f"{stem}.waypoints").write_text(files.waypoints_text(mission))
        # One conversion for every leg's points: the transformer's cost is per call, not per point.
        lonlat = np.split(
            to_lonlat(np.concatenate([p for _, _, p in legs])), np.cumsum([len(p) for *_, p in legs])[:-1]
        )
        lonlat_legs = [(k, lane, ll) for (k, lane, _), ll in zip(legs, lonlat, strict=True)]
        collection = files.geojson(
            lonlat_legs,
            to_lonlat(xy),
            labels,
            to_lonlat(route.fence_px),
            to_lonlat(route.start_px[None])[0],
            to_lonlat(inferred_px) if len(inferred_px) else None,
        )
        (tmp / f"{stem}.geojson").write_text(files.dumps(collection))
    else:  # metres in the mask's own frame: x east, y north from the upper-left corner
        local = {
            "frame": "local metres from the mask's upper-left corner (no georeference)",
            "legs": [
                {"kind": k, "lane": lane, "xy_m": pixel_to_map(georef, p).round(3).tolist()}
                for k, lane, p in legs
            ],
        }
        (tmp / "route_local.json").write_text(json.dumps(local, indent=1))
    report["timings_s"] = {**report["timings_s"], "write": round(time.perf_counter() - start, 4)}
    (tmp / "report.json").write_text(json.dumps(report, indent=1))
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
