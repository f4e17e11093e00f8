"""Plans on the authors' synthetic dev masks that went wrong with their labelled lane ends replayed:
every labelled lane driven once, none invented, no leg over a row, and every check passed.

Skipped where ../shared/data is not beside the project.
"""

from pathlib import Path

import pytest

from headland.edge.labelled import read_mask_png, read_waypoints
from headland.edge.plan import plan_mask, surveyed
from headland.mission.lane_score import score_route

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"{DATA} is not here (../shared/data)")


def _plan(folder: str, name: str, tmp_path: Path):
    xy, labels = read_waypoints(DATA / folder)[name]
    result = plan_mask(DATA / folder / f"{name}.png", tmp_path / name, surveyed(xy, labels), gsd_m=0.15)
    score = score_route(result.legs_in_file_px(), read_mask_png(DATA / folder / f"{name}.png"), xy, labels)
    return result, score


def test_a_wide_orchard_planned_on_a_coarser_grid_turns_inside_its_fence(tmp_path):
    """curved img18: rows 40 px (6 m) apart, planned on a grid 1.11x coarser than the file. The
    outer lanes' ways out ran on beside the longer row, 2 radii + 2 spacings, through the fence,
    and no turn could come back inside (4 more such fields of the 200)."""
    result, score = _plan("synth-curved-dev", "img18", tmp_path)
    assert result.report["working_resolution"]["coarser_than_file"] > 1.0
    assert result.passed, {k: c.detail for k, c in result.route.checks.items() if not c.passed}
    assert score.right, score


def test_the_lane_beside_a_row_whose_end_hooks_round_is_a_lane(tmp_path):
    """curved img514: the last row's end curls toward the row beside it, so the line square to the
    row there cut across that row, and every ray from it counted as passing the hooked row's end.
    The lane between them was seen from one row only and dropped, and no check said so."""
    result, score = _plan("synth-curved-dev", "img514", tmp_path)
    assert score.driven == score.labelled and score.right, score
    assert result.passed


def test_a_row_broken_round_a_vine_or_two_is_one_row(tmp_path):
    """straight img824: a row with a gap on either side of a 5 px piece. The piece's own direction
    (20 degrees off) stopped it joining the row below, the row came out as two, and both lanes
    beside it were split in two there (4 invented lanes, 2 not driven), every check passed."""
    result, score = _plan("synth-straight-dev", "img824", tmp_path)
    assert score.right, score
    assert result.passed


def test_a_short_end_row_gives_a_lane_where_waypoints_mark_both_its_ends(tmp_path):
    """curved img517: the last row is 1.5 spacings long and the lane beside it 1.3; stretches that
    short are row ends passing, unless a waypoint of each headland marks one of its ends. It was
    left out and no check said so."""
    result, score = _plan("synth-curved-dev", "img517", tmp_path)
    assert score.right, score
    assert result.passed
