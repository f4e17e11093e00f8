"""The edge inference engine: metadata checks, padding, empty fields, the three headland splits,
and the same evaluation table as the torch path."""

import argparse
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from tiny_models import tiny_checkpoint

from headland.edge import baselines
from headland.edge.evaluate import AP_MIN_CONFIDENCE, run_evaluate, score_mask
from headland.edge.grid import NO_CLUSTER
from headland.edge.inference import METHODS, GridOutputs, ModelFormatError, WaypointModel
from headland.edge.labelled import iter_folder, write_mask_png, write_waypoints
from headland.edge.metrics import ImageEval, evaluate, format_table
from headland.export.onnx_export import export_onnx
from headland.export.parity import ParityCheck
from headland.models.evaluate import predict
from headland.models.fields import generate_field
from headland.models.train import load_weights

DATA = Path(__file__).parents[2] / "shared" / "data"

RANDOM_INFO = {"train_data": "no training: random weights"}


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("edge")
    checkpoint = tiny_checkpoint(folder / "tiny.pt", RANDOM_INFO)
    quick = ParityCheck(sizes=((160, 160),), data_root=None, synthetic_masks=1)
    return checkpoint, export_onnx(checkpoint, folder / "tiny.onnx", check=quick).path


@pytest.fixture(scope="module")
def model(exported) -> WaypointModel:
    return WaypointModel(exported[1], threads=1)


@pytest.fixture(scope="module")
def field():
    return generate_field(11, 0, "straight")


def _partition(labels: np.ndarray) -> set[frozenset[int]]:
    return {frozenset(np.flatnonzero(labels == k).tolist()) for k in np.unique(labels)}


def _rewrite(source: Path, target: Path, **changes: str | None) -> Path:
    proto = onnx.load(str(source))
    props = {p.key: p.value for p in proto.metadata_props}
    props.update(changes)
    del proto.metadata_props[:]
    onnx.helper.set_model_props(proto, {k: v for k, v in props.items() if v is not None})
    onnx.save(proto, str(target))
    return target


def test_session_is_set_up_for_a_shared_small_cpu(exported):
    options = WaypointModel(exported[1], threads=2).session.get_session_options()
    assert options.intra_op_num_threads == 2
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert options.execution_mode.name == "ORT_SEQUENTIAL" and not options.enable_mem_pattern


def test_refuses_models_without_our_metadata(exported, tmp_path):
    bare = onnx.load(str(exported[1]))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(ModelFormatError, match=r"bare\.onnx: no headland metadata"):
        WaypointModel(tmp_path / "bare.onnx")
    with pytest.raises(ModelFormatError, match=r"future\.onnx: model format '2'"):
        WaypointModel(_rewrite(exported[1], tmp_path / "future.onnx", format_version="2"))
    with pytest.raises(ModelFormatError, match=r"coarse\.onnx: grid cell of 16 px"):
        WaypointModel(_rewrite(exported[1], tmp_path / "coarse.onnx", cell_px="16"))
    with pytest.raises(ModelFormatError, match=r"partial\.onnx: metadata lacks t_p"):
        WaypointModel(_rewrite(exported[1], tmp_path / "partial.onnx", t_p=None))
    (tmp_path / "weights.onnx").write_bytes(exported[0].read_bytes())
    with pytest.raises(ModelFormatError, match=r"weights\.onnx: not a loadable ONNX model"):
        WaypointModel(tmp_path / "weights.onnx")


def test_odd_sizes_are_padded_and_answer_in_mask_pixels(model, field):
    mask = np.zeros((801, 777), bool)
    mask[:800] = field.mask[:, :777]
    outputs = model.forward(mask)
    assert outputs.estimation.shape == (3, 101, 98) and outputs.embedding.shape == (3, 101, 98)
    found = model.detect(mask)
    assert len(found) > 0
    assert found.xy.min() >= 0 and (found.xy.max(axis=0) <= (776, 800)).all()
    # Given already padded to 816x784, the network sees the same input: the waypoints away from the
    # padding must come back the same, so none was rescaled or shifted. (A larger canvas would not
    # do: the attention gates pool over the whole input.)
    canvas = np.zeros((816, 784), bool)
    canvas[:801, :777] = mask
    inside = model.detect(canvas)
    near_edge = (inside.xy[:, 0] > 776 - 16) | (inside.xy[:, 1] > 800 - 16)
    ours = found.xy[(found.xy[:, 0] <= 776 - 16) & (found.xy[:, 1] <= 800 - 16)]
    np.testing.assert_allclose(ours, inside.xy[~near_edge], atol=1e-4)


def test_no_rows_or_no_waypoint_is_a_result_with_a_reason(model, field):
    empty = model.detect(np.zeros((480, 640), bool))
    assert len(empty) == 0 and empty.embedding.shape == (0, 3) and "no crop-row pixels" in empty.reason
    silent = model.waypoints(model.forward(field.mask), field.mask, min_confidence=1.01)
    assert len(silent) == 0 and "no waypoint reaches t_p" in silent.reason
    estimation = np.zeros((3, 10, 10), np.float32)
    estimation[0, 4, 6] = 0.9
    single = model.waypoints(
        GridOutputs(estimation, np.ones((3, 10, 10), np.float32), (80, 80)), np.ones((80, 80))
    )
    assert single.xy.tolist() == [[51.5, 35.5]] and single.label.tolist() == [0] and "single" in single.reason
    assert np.allclose(np.linalg.norm(single.embedding, axis=1), 1.0)
    assert model.detect(field.mask).reason is None


def test_three_methods_split_the_same_waypoints(model, field):
    results = {
        method: model.detect(field.mask, method, min_confidence=AP_MIN_CONFIDENCE) for method in METHODS
    }
    reference = results["contrastive"]
    strong = reference.confidence >= model.info.t_p
    assert 2 <= strong.sum() < len(reference)
    for found in results.values():
        np.testing.assert_array_equal(found.xy, reference.xy)
        np.testing.assert_array_equal(found.confidence, reference.confidence)
        assert set(found.label[strong]) == {0, 1} and (found.label[~strong] == NO_CLUSTER).all()
    with pytest.raises(ValueError, match="unknown clustering method 'spectral'"):
        model.detect(np.zeros((16, 16)), "spectral")


def test_splits_do_not_depend_on_which_headland_is_called_0(field):
    """A known partition: each method must find it, also with the waypoints listed in reverse."""
    xy, truth = field.waypoints, field.labels
    rng = np.random.default_rng(0)
    embedding = np.where(truth[:, None] == 0, [1.0, 0.2, 0.0], [-0.3, 1.0, 0.1]) + rng.normal(
        0, 0.05, (len(xy), 3)
    )
    reverse = np.arange(len(xy))[::-1]
    for method, split in METHODS.items():
        forward = split(xy, embedding, field.mask)
        backward = np.empty_like(forward)
        backward[reverse] = split(xy[reverse], embedding[reverse], field.mask)
        assert _partition(forward) == _partition(backward) == _partition(truth), method


def test_deepway_pieces(field):
    rows = np.zeros((200, 200), bool)
    rows[20:180:20, 30:170] = True
    assert baselines.row_angle(rows) == pytest.approx(0.0, abs=0.02)
    assert baselines.row_angle(rows.T) == pytest.approx(np.pi / 2, abs=0.02)
    assert baselines.row_angle(np.zeros((50, 50), bool)) is None
    # Waypoints 60 px apart along each headland: DBSCAN at 40 px fragments them, so eps must grow.
    ends = np.array([[x, y] for x in (0.0, 500.0) for y in np.arange(0, 600, 60)])
    labels = baselines.adaptive_dbscan(ends)
    assert len(np.unique(labels)) == 2
    assert _partition(baselines.deepway_split(ends, np.zeros((600, 600), bool))) == _partition(ends[:, 0] > 0)


def test_onnx_and_torch_give_the_same_table(exported, model):
    folder = DATA / "synth-curved-dev"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent: the shared dev data is not checked out beside the project")
    torch_model, _ = load_weights(exported[0])
    ours, theirs = [], []
    for item in iter_folder(folder, sorted(p.stem for p in folder.glob("*.png"))[:4]):
        ours.append(score_mask(model, item, "contrastive").image)
        xy, conf, labels = predict(torch_model, item.mask)
        theirs.append(ImageEval(item.waypoints, item.labels, xy, conf, labels))
    table = format_table({"model": [evaluate(ours)]})
    assert table == format_table({"model": [evaluate(theirs)]})
    assert (
        evaluate(ours)["AP_8"] > 0 and evaluate(ours)["adj_acc"] > 0
    )  # a table of zeros would prove nothing


def test_evaluate_command_writes_table_csv_and_worst_png(exported, tmp_path, capsys):
    data = tmp_path / "fields"
    data.mkdir()
    entries = []
    for index in range(3):
        f = generate_field(5, index, "curved")
        write_mask_png(data / f"f{index}.png", f.mask)
        entries.append((f"f{index}", f.waypoints, f.labels))
    write_waypoints(data / "waypoints.csv", entries)
    args = argparse.Namespace(model=exported[1], data=data, method="dbscan", out=tmp_path / "out", threads=1)
    assert run_evaluate(args) == 0
    printed = capsys.readouterr().out
    assert "AP_2" in printed and "dbscan" in printed and "worst masks" in printed
    lines = (tmp_path / "out" / "images.csv").read_text().splitlines()
    assert lines[0].startswith("image,gt,") and sorted(line.split(",")[0] for line in lines[1:]) == [
        "f0",
        "f1",
        "f2",
    ]
    table = (tmp_path / "out" / "table.txt").read_text().splitlines()
    assert table[0].split() == ["AP_2", "AP_3", "AP_4", "AP_6", "AP_8", "adj_acc", "clust_err"]
    assert table[2].split()[1] == "dbscan"
    picture = cv2.imread(str(tmp_path / "out" / "worst.png"))
    assert picture.shape == (3 * 424, 3 * 400, 3)
    bad = [
        ({"data": tmp_path}, "no waypoints.csv"),
        ({"model": tmp_path / "no.onnx"}, "no such model"),
        ({"model": exported[0]}, "not a loadable ONNX model"),
    ]
    for change, message in bad:
        assert run_evaluate(argparse.Namespace(**{**vars(args), **change})) == 2
        err = capsys.readouterr().err
        assert err.startswith("headland evaluate: ") and message in err and err.count("\n") == 1


def test_edge_modules_do_not_import_torch():
    code = (
        "import sys, headland.edge.inference, headland.edge.evaluate, headland.edge.baselines\n"
        "bad = [m for m in sys.modules if m.split('.')[0] == 'torch' or m.startswith('headland.models')]\n"
        "print(sorted(bad)[:5])\n"
        "sys.exit(1 if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_openvino_engine_matches_onnxruntime(exported, field, tmp_path):
    """The optional engine on a --mish-op export: the same metadata, outputs and waypoints as onnxruntime
    on the default export, at an odd size too (OpenVINO reshapes per input size)."""
    pytest.importorskip("openvino")
    checkpoint, default = exported
    quick = ParityCheck(sizes=((160, 160),), data_root=None, synthetic_masks=1)
    mish_op = export_onnx(checkpoint, tmp_path / "mish-op.onnx", exp_mish=False, check=quick).path
    assert "Mish" in {node.op_type for node in onnx.load(str(mish_op)).graph.node}
    ours, theirs = WaypointModel(default), WaypointModel(mish_op, threads=2, engine="openvino")
    assert theirs.info == ours.info
    for mask in (field.mask, field.mask[: 801 - 24, :777]):
        a, b = ours.forward(mask), theirs.forward(mask)
        assert b.estimation.shape == a.estimation.shape
        assert np.abs(a.estimation - b.estimation).max() < 1e-4
        assert np.abs(a.embedding - b.embedding).max() < 1e-4
        # Random weights tie many confidences: compare the waypoints as sets, in position order.
        found, seen = ours.detect(mask), theirs.detect(mask)
        order_a, order_b = np.lexsort(found.xy.T), np.lexsort(seen.xy.T)
        np.testing.assert_allclose(seen.xy[order_b], found.xy[order_a], atol=1e-3)
        assert _partition(seen.label[order_b]) == _partition(found.label[order_a])


def test_engine_is_checked(exported, tmp_path):
    with pytest.raises(ValueError, match="unknown engine 'tensorrt'"):
        WaypointModel(exported[1], engine="tensorrt")
    (tmp_path / "weights.onnx").write_bytes(exported[0].read_bytes())
    pytest.importorskip("openvino")
    with pytest.raises(ModelFormatError, match=r"weights\.onnx: not a loadable ONNX model"):
        WaypointModel(tmp_path / "weights.onnx", engine="openvino")
    bare = onnx.load(str(exported[1]))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(ModelFormatError, match=r"bare\.onnx: no headland metadata"):
        WaypointModel(tmp_path / "bare.onnx", engine="openvino")
