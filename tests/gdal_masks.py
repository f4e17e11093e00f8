"""The bundled example re-written by GDAL (rasterio) the ways GIS and photogrammetry tools write
GeoTIFFs (issue 17) and at other pixel sizes (issue 18), and a comparison of a variant's plan with
the original's.

Used by tests/test_mask_variants.py, tests/test_working_resolution.py (the thresholds) and
bench/mask_formats.py, bench/resolution.py (the tables).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
import rasterio.shutil
from pyproj import Transformer
from rasterio.enums import ColorInterp, Resampling
from rasterio.warp import calculate_default_transform, reproject
from rasterio.windows import Window

from headland.edge.ground import utm_zone

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vineyard.tif"
WARP_NODATA = 128  # neither of the mask's levels (0 rows, 255 ground)
_STRIP_PX = 512  # rows written at a time by write_scaled
ALPHA_FRAME_PX = 40  # grey + alpha: a frame this wide is transparent (the example has no rows there)


def _copy(src: Path, out: Path, **options: str) -> Path:
    rasterio.shutil.copy(src, out, driver="GTiff", **options)
    return out


def _lzw_tiled_overviews(src: Path, out: Path) -> Path:
    _copy(src, out, COMPRESS="LZW", TILED="YES", BLOCKXSIZE="256", BLOCKYSIZE="256")
    with rasterio.open(out, "r+") as dst:
        dst.build_overviews([2, 4, 8], Resampling.nearest)  # internal overviews, as gdaladdo
    return out


def _bands(src: Path, out: Path, alpha: bool) -> Path:
    """Grey in three equal bands (RGB), or grey + an alpha band transparent on a frame."""
    with rasterio.open(src) as s:
        grey = s.read(1)
        profile = s.profile
    if alpha:
        transparent = np.zeros_like(grey)
        f = ALPHA_FRAME_PX
        transparent[f:-f, f:-f] = 255
        bands, interp = [grey, transparent], [ColorInterp.gray, ColorInterp.alpha]
        profile.update(count=2, photometric="MINISBLACK", alpha="YES")
    else:
        bands, interp = [grey] * 3, [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
        profile.update(count=3, photometric="RGB")
    with rasterio.open(out, "w", **profile) as dst:
        dst.write(np.stack(bands))
        dst.colorinterp = interp
    return out


def _warp(src: Path, out: Path, crs: str, outside: str) -> Path:
    """Reprojected as gdalwarp does: a north-up grid with square pixels in the new CRS, nearest
    neighbour; the corners outside the original are nodata (-dstnodata) or transparent (-dstalpha)."""
    with rasterio.open(src) as s:
        transform, width, height = calculate_default_transform(s.crs, crs, s.width, s.height, *s.bounds)
        profile = s.profile | dict(crs=crs, transform=transform, width=width, height=height)
        grid = dict(src_transform=s.transform, src_crs=s.crs, dst_transform=transform, dst_crs=crs)
        grey = np.zeros((height, width), np.uint8)
        reproject(s.read(1), grey, resampling=Resampling.nearest, dst_nodata=WARP_NODATA, **grid)
    if outside == "nodata":
        with rasterio.open(out, "w", **profile | dict(nodata=WARP_NODATA)) as dst:
            dst.write(grey, 1)
        return out
    alpha = grey != WARP_NODATA
    with rasterio.open(out, "w", **profile | dict(count=2, photometric="MINISBLACK", alpha="YES")) as dst:
        dst.write(np.stack([np.where(alpha, grey, 0), np.where(alpha, 255, 0)]).astype(np.uint8))
        dst.colorinterp = [ColorInterp.gray, ColorInterp.alpha]
    return out


def _png_world_file(src: Path, out: Path) -> Path:
    """GDAL's PNG with its world file (.wld turned .pgw) and the CRS as WKT in a .prj."""
    png = out.with_suffix(".png")
    with rasterio.Env(GDAL_PAM_ENABLED="NO"):
        rasterio.shutil.copy(src, png, driver="PNG", WORLDFILE="YES")
    with rasterio.open(src) as s:
        png.with_suffix(".prj").write_text(s.crs.to_wkt())
    return png


def _png_sidecar(src: Path, out: Path) -> Path:
    png = out.with_suffix(".png")
    with rasterio.Env(GDAL_PAM_ENABLED="NO"):
        rasterio.shutil.copy(src, png, driver="PNG")
    with rasterio.open(src) as s:
        doc = {"crs": f"EPSG:{s.crs.to_epsg()}", "affine": list(s.transform)[:6]}
    png.with_suffix(".json").write_text(json.dumps(doc))
    return png


VARIANTS: dict[str, Callable[[Path, Path], Path]] = {
    "deflate-predictor-2": lambda s, o: _copy(s, o, COMPRESS="DEFLATE", PREDICTOR="2"),
    "bigtiff": lambda s, o: _copy(s, o, COMPRESS="DEFLATE", BIGTIFF="YES"),
    "lzw-tiled-256-overviews": _lzw_tiled_overviews,
    "zstd": lambda s, o: _copy(s, o, COMPRESS="ZSTD"),
    "grey-as-rgb": lambda s, o: _bands(s, o, alpha=False),
    "grey-alpha": lambda s, o: _bands(s, o, alpha=True),
    "wgs84": lambda s, o: _warp(s, o, "EPSG:4326", outside="alpha"),
    "web-mercator": lambda s, o: _warp(s, o, "EPSG:3857", outside="nodata"),
    "png-world-file-prj": _png_world_file,
    "png-json-sidecar": _png_sidecar,
}


def write_variant(name: str, folder: Path, src: Path = EXAMPLE) -> Path:
    """The example written as variant ``name`` into ``folder``; returns the mask's path."""
    folder.mkdir(parents=True, exist_ok=True)
    return VARIANTS[name](src, folder / f"{name}.tif")


def write_scaled(scale: float, out: Path, src: Path = EXAMPLE) -> Path:
    """The example with pixels ``scale`` times finer (> 1: repeated) or coarser (< 1: averaged)."""
    with rasterio.open(src) as s:
        grey, transform, crs = s.read(1), s.transform, s.crs
    rows = grey < 128
    height, width = rows.shape
    new_w, new_h = round(width * scale), round(height * scale)
    step_x, step_y = width / new_w, height / new_h
    profile = dict(
        driver="GTiff", width=new_w, height=new_h, count=1, dtype="uint8", crs=crs, tiled=True,
        blockxsize=512, blockysize=512, compress="deflate", bigtiff="if_safer",
        transform=rasterio.Affine(transform.a * step_x, 0, transform.c, 0, transform.e * step_y, transform.f),
    )  # fmt: skip
    coarse = None
    if new_w <= width:
        share = cv2.resize(rows.astype(np.float32), (new_w, new_h), interpolation=cv2.INTER_AREA)
        coarse = np.where(share >= 0.5, 0, 255).astype(np.uint8)
    with rasterio.open(out, "w", **profile) as dst:
        for top in range(0, new_h, _STRIP_PX):
            h = min(_STRIP_PX, new_h - top)
            if coarse is not None:
                strip = coarse[top : top + h]
            else:  # file pixel (r, c) repeats the example's (r * step_y, c * step_x): r // k for k x
                source = (np.arange(top, top + h) * step_y + 1e-9).astype(int)
                cols = (np.arange(new_w) * step_x + 1e-9).astype(int)
                strip = grey[np.ix_(source, cols)]
            dst.write(strip, 1, window=Window(0, top, new_w, h))
    return out


@dataclass(frozen=True)
class PlannedField:
    """What a plan's GeoJSON and report say about the field on the ground, in UTM metres."""

    lanes: list[np.ndarray]  # (N, 2) per lane leg
    start: np.ndarray  # (2,)
    length_m: float
    planned_in: str


def planned_field(out_dir: Path) -> PlannedField:
    report = json.loads((out_dir / "report.json").read_text())
    features = json.loads(next(out_dir.glob("*.geojson")).read_text())["features"]
    lanes = [np.array(f["geometry"]["coordinates"]) for f in features if f["properties"]["kind"] == "lane"]
    start = next(
        np.array(f["geometry"]["coordinates"]) for f in features if f["properties"]["kind"] == "start"
    )
    to_utm = Transformer.from_crs("EPSG:4326", utm_zone(*start), always_xy=True)

    def utm(lonlat: np.ndarray) -> np.ndarray:
        return np.column_stack(to_utm.transform(lonlat[..., 0], lonlat[..., 1]))

    return PlannedField(
        [utm(lane) for lane in lanes],
        utm(start)[0],
        report["route"]["length_m"],
        report["georeference"]["planned_in"],
    )


def _distance_to_polyline(point: np.ndarray, line: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    t = np.clip(np.einsum("ij,ij->i", point - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
    return float(np.hypot(*(a + t[:, None] * (b - a) - point).T).min())


@dataclass(frozen=True)
class Comparison:
    lanes: int
    same_lanes: int  # variant lanes whose middle lies within a metre of a distinct original lane
    length_m: float
    length_ratio: float  # variant / original
    start_offset_m: float


def compare(original: PlannedField, variant: PlannedField) -> Comparison:
    """The variant's plan against the original's: lanes 2.8 m apart, so a metre tells them apart."""
    unmatched = list(range(len(original.lanes)))
    same = 0
    for lane in variant.lanes:
        middle = lane[len(lane) // 2]
        d = [_distance_to_polyline(middle, original.lanes[i]) for i in unmatched]
        if d and min(d) < 1.0:
            same += 1
            unmatched.pop(int(np.argmin(d)))
    return Comparison(
        len(variant.lanes),
        same,
        variant.length_m,
        variant.length_m / original.length_m,
        float(np.hypot(*(variant.start - original.start))),
    )
