"""Write the bundled example field: a synthetic curved vineyard, georeferenced near Barolo (Langhe).

    python examples/make_field.py      # -> examples/vineyard.tif, examples/waypoints.csv

The mask is field 10 of the generator's series 2026 (curved), scaled so that its rows lie 2.8 m
apart, in UTM zone 32N (EPSG:32632); ``waypoints.csv`` holds its ground-truth lane ends in the
format of ``shared/data`` (image name "vineyard"). It is the project's own synthetic mask: no dev
data. The committed pair was written by generator version 3 (18 rows, 17 lanes); the tests read
that pair, so a later generator, which draws another field 10, changes them only when this script
is run again on purpose.
"""

from pathlib import Path

from headland.edge.georef import Georef, write_geotiff
from headland.edge.labelled import write_waypoints
from headland.models.fields import GENERATOR_VERSION, generate_field

SERIES, INDEX = 2026, 10
ROW_SPACING_M = 2.8
UPPER_LEFT_UTM = (423_000.0, 4_941_500.0)  # easting, northing: hills west of Barolo, Piedmont


def main() -> None:
    field = generate_field(SERIES, INDEX, "curved")
    gsd = ROW_SPACING_M / field.spacing
    georef = Georef((gsd, 0.0, UPPER_LEFT_UTM[0], 0.0, -gsd, UPPER_LEFT_UTM[1]), "EPSG:32632")
    out = Path(__file__).with_name("vineyard.tif")
    write_geotiff(out, field.mask, georef)
    write_waypoints(out.with_name("waypoints.csv"), [("vineyard", field.waypoints, field.labels)])
    print(
        f"{out}: {field.mask.shape[1]}x{field.mask.shape[0]} px at {gsd:.4f} m/px, {len(field.rows)} rows "
        f"(generator v{GENERATOR_VERSION})"
    )


if __name__ == "__main__":
    main()
