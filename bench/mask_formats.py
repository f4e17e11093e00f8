"""The bundled example as GIS and photogrammetry tools write it (GDAL), each planned with the shipped
model and compared with the original's plan (issue 17):

    python bench/mask_formats.py

Per variant: lanes (matched to the original's), route length and its ratio, start offset, the CRS
it was planned in, the affine fit's worst misfit, whether the pixels were resampled, and the route
checks that failed.
"""

import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the variant writers, shared with the tests

from gdal_masks import EXAMPLE, VARIANTS, compare, planned_field, write_variant  # noqa: E402

from headland.edge.inference import WaypointModel  # noqa: E402
from headland.edge.plan import DEFAULT_MODEL, PlanError, model_detector, plan_mask  # noqa: E402


def main() -> None:
    detect = model_detector(WaypointModel(DEFAULT_MODEL, threads=1))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        plan_mask(EXAMPLE, out / "original", detect)
        original = planned_field(out / "original")
        print(f"original: {len(original.lanes)} lanes, route {original.length_m:.1f} m")
        head = f"{'variant':26} {'lanes':>9} {'route m':>9} {'ratio':>7} {'start m':>8}"
        print(f"{head}  planned in, fit misfit, resampled from; failed checks")
        for name in VARIANTS:
            path = write_variant(name, out / "in")
            try:
                result = plan_mask(path, out / name, detect)
            except (PlanError, ValueError) as err:
                print(f"{name:26} refused: {err}")
                continue
            c = compare(original, planned_field(out / name))
            geo = json.loads((out / name / "report.json").read_text())["georeference"]
            failed = ", ".join(k for k, check in result.route.checks.items() if not check.passed)
            print(
                f"{name:26} {c.same_lanes:>3} of {c.lanes:<3} {c.length_m:>9.1f} {c.length_ratio:>7.3f} "
                f"{c.start_offset_m:>8.2f}  {geo['planned_in']}, {geo['fit_residual_m'] * 1000:.1f} mm, "
                f"{geo['resampled_from_px'] or 'no'}; {failed or 'none'}"
            )


if __name__ == "__main__":
    main()
