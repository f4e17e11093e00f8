"""Fixtures more than one test module shares: the shipped model and the bundled example planned with it."""

import pytest
from gdal_masks import EXAMPLE, planned_field

from headland.edge.inference import WaypointModel
from headland.edge.plan import DEFAULT_MODEL, model_detector, plan_mask


@pytest.fixture(scope="session")
def detect():
    """The shipped model, one thread, as ``headland plan`` runs it."""
    return model_detector(WaypointModel(DEFAULT_MODEL, threads=1))


@pytest.fixture(scope="session")
def original(detect, tmp_path_factory):
    """The bundled example planned with the shipped model: the plan and the field read from its files."""
    out = tmp_path_factory.mktemp("original") / "vineyard"
    result = plan_mask(EXAMPLE, out, detect)
    return result, planned_field(out)
