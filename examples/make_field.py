"""Write the bundled example field: a synthetic curved vineyard, georeferenced near Barolo (Langhe).

    python examples/make_field.py      # -> examples/vineyard.tif

The mask is field 10 of the generator's series 2026 (curved, 18 rows), scaled so that its rows lie
2.8 m apart, in UTM zone 32N (EPSG:32632). It is the project's own synthetic mask: no dev data.
"""

from pathlib import Path

from headland.edge.georef import Georef, write_geotiff
from headland.models.fields import generate_field

SERIES, INDEX = 2026, 10
ROW_SPACING_M = 2.8
UPPER_LEFT_UTM = (423_000.0, 4_941_500.0)  # easting, northing: hills west of Barolo, Piedmont


def main() -> None:
    field = generate_field(SERIES, INDEX, "curved")
    gsd = ROW_SPACING_M / field.spacing
    georef = Georef((gsd, 0.0, UPPER_LEFT_UTM[0], 0.0, -gsd, UPPER_LEFT_UTM[1]), "EPSG:32632")
    out = Path(__file__).with_name("vineyard.tif")
    write_geotiff(out, field.mask, georef)
    print(f"{out}: {field.mask.shape[1]}x{field.mask.shape[0]} px at {gsd:.4f} m/px, {len(field.rows)} rows")


if __name__ == "__main__":
    main()
