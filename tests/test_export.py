"""export-onnx: one self-contained file, metadata the edge reads back, outputs that match torch."""

import contextlib
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from tiny_models import tiny_checkpoint

from headland.edge.inference import FORMAT_VERSION, ModelInfo, WaypointModel
from headland.export.graph import mish_one_pass_fewer, spatial_gate_space_to_depth
from headland.export.onnx_export import OPSET, CheckFailed, export_onnx, main
from headland.export.parity import ParityCheck, compare
from headland.export.wrapper import WaypointNetOnnx
from headland.models.network import ExpMish, WaypointNet

DATA = Path(__file__).parents[2] / "shared" / "data"
INFO = {"train_data": "no training: random weights", "generator_version": "1", "step": 0}


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> tuple[Path, Path, str]:
    """(checkpoint, model, stdout) of one run of the console script."""
    folder = tmp_path_factory.mktemp("export")
    checkpoint = tiny_checkpoint(folder / "tiny.pt", INFO)
    out = folder / "models" / "tiny.onnx"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main([str(checkpoint), "--out", str(out), "--check-data", str(DATA)]) == 0
    return checkpoint, out, printed.getvalue()


def test_prints_the_sha256_of_one_self_contained_file(exported):
    checkpoint, out, printed = exported
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    assert printed.strip().splitlines()[-1] == f"{digest}  {out}"
    assert [p.name for p in out.parent.iterdir()] == ["tiny.onnx"]  # no .data file, no .part left
    model = onnx.load(str(out), load_external_data=False)
    assert not any(onnx.external_data_helper.uses_external_data(t) for t in model.graph.initializer)


def test_metadata_round_trip(exported):
    checkpoint, out, _ = exported
    info = WaypointModel(out).info
    assert info == ModelInfo.from_metadata(info.to_metadata(), out)
    assert info.format_version == FORMAT_VERSION
    assert (info.cell_px, info.input_multiple, info.t_p, info.t_sup_px, info.embedding_dim) == (
        8,
        16,
        0.4,
        8.0,
        3,
    )
    assert info.checkpoint_sha256 == hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    assert info.model_version == f"tiny-{info.checkpoint_sha256[:12]}"
    assert info.training_data == "no training: random weights (field generator v1)"
    assert json.loads(info.checkpoint_info) == INFO
    assert json.loads(info.output_layout)["estimation"]["channels"] == ["probability", "dx", "dy"]


def test_graph_pins_the_opset_and_leaves_height_and_width_open(exported):
    _, out, _ = exported
    model = onnx.load(str(out))
    assert [op.version for op in model.opset_import if op.domain in ("", "ai.onnx")] == [OPSET]
    ops = {node.op_type for node in model.graph.node}
    assert "Exp" in ops and not ops & {"Mish", "Softplus"}
    dims = model.graph.input[0].type.tensor_type.shape.dim
    assert [d.dim_value for d in dims[:2]] == [1, 1] and all(d.dim_param for d in dims[2:])


def test_mish_op_flag_keeps_the_onnx_mish_op_for_openvino(exported, tmp_path):
    checkpoint, default, _ = exported
    out = tmp_path / "mish-op.onnx"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([str(checkpoint), "--out", str(out), "--mish-op", "--check-data", str(DATA)]) == 0
    ops = {node.op_type for node in onnx.load(str(out)).graph.node}
    assert "Mish" in ops and "Exp" not in ops
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta["mish"].startswith("ONNX Mish op")
    assert {p.key: p.value for p in onnx.load(str(default)).metadata_props}["mish"].startswith("exp form")


def test_onnx_agrees_with_torch_and_the_check_can_fail(exported):
    checkpoint, out, _ = exported
    session = WaypointModel(out).session
    reference, _ = WaypointNetOnnx.from_checkpoint(checkpoint, exp_mish=False)
    check = ParityCheck(sizes=((336, 528),), data_root=DATA, real_masks=1, synthetic_masks=1)
    report = compare(session, reference.net, check)
    assert report.ok and report.compared == (2 if DATA.is_dir() else 1)  # real masks need ../shared
    assert max(report.max_abs.values()) < check.atol
    with torch.no_grad():
        reference.net.estimation_head.bias[1] += 1e-2  # an x offset drifting by 0.04 px
    drifted = compare(session, reference.net, check)
    assert not drifted.ok and all("estimation" in f for f in drifted.failures)


def test_a_failed_check_publishes_nothing(tmp_path):
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt", INFO)
    out = tmp_path / "tiny.onnx"
    impossible = ParityCheck(sizes=((64, 64),), data_root=None, synthetic_masks=1, atol=-1.0, rtol=0.0)
    with pytest.raises(CheckFailed, match="disagree"):
        export_onnx(checkpoint, out, check=impossible)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.pt"]


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    resume_state = tmp_path / "last.pt"
    torch.save({"model": WaypointNet().state_dict(), "step": 3}, resume_state)
    cases = [(tmp_path / "missing.pt", "not found"), (junk, "not a torch checkpoint"),
             (resume_state, "not a headland weights checkpoint")]  # fmt: skip
    for path, message in cases:
        assert main([str(path), "--out", str(tmp_path / "x.onnx")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    assert main([str(junk)]) == 2  # --out is required
    assert not (tmp_path / "x.onnx").exists()


def test_wrapper_keeps_the_checkpoint_outputs(tmp_path):
    checkpoint = tiny_checkpoint(tmp_path / "tiny.pt", INFO)
    fast, _ = WaypointNetOnnx.from_checkpoint(checkpoint)
    plain, _ = WaypointNetOnnx.from_checkpoint(checkpoint, exp_mish=False)
    x = torch.from_numpy((np.random.default_rng(0).random((1, 1, 64, 96)) < 0.1).astype(np.float32))
    with torch.no_grad():
        for a, b in zip(fast(x), plain(x), strict=True):
            assert a.shape[2:] == (8, 12)
            torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def test_mish_op_export_takes_the_channel_mean_as_a_convolution_and_splits_the_gate_concat(
    exported, tmp_path
):
    """The OpenVINO form: CBAM's per-pixel channel mean is a 1x1 Conv (weight 1/C), the pooled mean
    of the channel gate stays a ReduceMean, the spatial gates of modules 1 and 2 read the mean and
    max without a Concat; the default export keeps every ReduceMean and Concat."""
    checkpoint, default, _ = exported
    out = tmp_path / "mish-op.onnx"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([str(checkpoint), "--out", str(out), "--mish-op", "--check-data", str(DATA)]) == 0
    model = onnx.load(str(out))
    means = [n for n in model.graph.node if n.op_type == "ReduceMean"]
    weights = {i.name: onnx.numpy_helper.to_array(i) for i in model.graph.initializer}
    mean_convs = [
        n for n in model.graph.node if n.op_type == "Conv" and n.input[1].endswith("_channel_mean_weight")
    ]
    assert len(mean_convs) == 3 and len(means) == 3  # one of each per residual module
    for node in mean_convs:
        assert weights[node.input[1]].shape == (1, 16, 1, 1) and np.all(weights[node.input[1]] == 1 / 16)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["graph_rewrites"].startswith("CBAM channel mean")
    # Modules 1 and 2: the gate's mean and max each on its own space-to-depth, no Concat between.
    ops = [n.op_type for n in model.graph.node]
    assert ops.count("SpaceToDepth") == 4 and ops.count("DepthToSpace") == 2
    assert "(2 gates, its mean and max convolved apart and added)" in meta["graph_rewrites"]
    default_model = onnx.load(str(default))
    assert sum(n.op_type == "ReduceMean" for n in default_model.graph.node) == 6
    assert ops.count("Concat") == [n.op_type for n in default_model.graph.node].count("Concat") - 2
    assert "channel mean" not in {p.key: p.value for p in default_model.metadata_props}["graph_rewrites"]


def test_default_export_rewrites_mish_and_the_spatial_gates_and_no_rewrites_keeps_the_trace(
    exported, tmp_path
):
    """The onnxruntime form: every Mish in six nodes without a Clip, the spatial gates of modules 1
    and 2 on a 4x4 space-to-depth (module 3's side is a multiple of 2 only); --no-rewrites keeps
    the graph as traced. Both agree with torch (the export's parity check passed for each)."""
    checkpoint, default, _ = exported
    model = onnx.load(str(default))
    ops = [n.op_type for n in model.graph.node]
    assert "Clip" not in ops and ops.count("Exp") == 14 and ops.count("Div") == 28
    assert ops.count("SpaceToDepth") == ops.count("DepthToSpace") == 2
    meta = {p.key: p.value for p in model.metadata_props}
    assert "Mish as x / (1 + 2 / n)" in meta["graph_rewrites"] and "(2 gates)" in meta["graph_rewrites"]
    assert meta["mish"].startswith("exp form (x / (1 + 2 / n)")
    plain = tmp_path / "plain.onnx"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([str(checkpoint), "--out", str(plain), "--no-rewrites", "--check-data", str(DATA)]) == 0
    traced = onnx.load(str(plain))
    ops = [n.op_type for n in traced.graph.node]
    assert ops.count("Clip") == 14 and "SpaceToDepth" not in ops
    assert {p.key: p.value for p in traced.metadata_props}["graph_rewrites"] == "none"
    mask = (np.random.default_rng(3).random((1, 1, 208, 144)) < 0.1).astype(np.float32)
    rewritten = WaypointModel(default).session.run(None, {"mask": mask})
    for a, b in zip(rewritten, WaypointModel(plain).session.run(None, {"mask": mask}), strict=True):
        np.testing.assert_allclose(a, b, atol=2e-6, rtol=1e-5)


def test_mish_rewrite_keeps_the_far_ends(tmp_path):
    """x / (1 + 2 / n) where exp overflows (n = inf: x) and underflows (n = 0: -0), as Mish does."""
    x = torch.tensor(
        [-1e4, -100.0, -88.0, -30.0, -3.0, -1e-3, 0.0, 1e-3, 0.5, 3.0, 15.0, 30.0, 88.0, 100.0, 1e4]
    )
    path = tmp_path / "mish.onnx"
    torch.onnx.export(
        ExpMish().eval(), (x.reshape(1, 1, 3, 5),), str(path), dynamo=True, opset_version=OPSET, verbose=False
    )
    model = onnx.load(str(path))
    assert mish_one_pass_fewer(model) == 1 and "Clip" not in {n.op_type for n in model.graph.node}
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    (got,) = session.run(None, {session.get_inputs()[0].name: x.reshape(1, 1, 3, 5).numpy()})
    want = torch.nn.functional.mish(x.double()).numpy()
    np.testing.assert_allclose(got.ravel(), want, rtol=2e-7, atol=1e-30)
    assert not np.isnan(got).any()


def _run(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, {"x": x})[0]


def test_space_to_depth_gate_can_leave_out_the_concat_of_mean_and_max():
    """CBAM's gate input Concat(mean, max) split: each part on its own space-to-depth and its own
    share of the weight, the two convolutions added; the same gate, and a Concat read by another
    node is kept."""
    rng = np.random.default_rng(5)
    weight = rng.standard_normal((1, 2, 7, 7)).astype(np.float32)
    nodes = [
        onnx.helper.make_node("ReduceMean", ["x", "axis"], ["mean"], keepdims=1),
        onnx.helper.make_node("ReduceMax", ["x", "axis"], ["max"], keepdims=1),
        onnx.helper.make_node("Concat", ["mean", "max"], ["pooled"], axis=1),
        onnx.helper.make_node("Conv", ["pooled", "w"], ["c"], kernel_shape=[7, 7], pads=[3] * 4),
        onnx.helper.make_node("Sigmoid", ["c"], ["y"]),
    ]
    initializers = [
        onnx.numpy_helper.from_array(weight, "w"),
        onnx.numpy_helper.from_array(np.array([1], np.int64), "axis"),
    ]
    x_info = onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1, 16, "h", "w"])
    y_info = onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 1, "h", "w"])
    model = onnx.helper.make_model(
        onnx.helper.make_graph(nodes, "gate", [x_info], [y_info], initializers),
        opset_imports=[onnx.helper.make_opsetid("", OPSET)],
    )
    rewritten = onnx.ModelProto()
    rewritten.CopyFrom(model)
    assert spatial_gate_space_to_depth(rewritten, input_multiple=4, split_concat=True) == 1
    ops = [n.op_type for n in rewritten.graph.node]
    assert ops == [
        "ReduceMean", "ReduceMax", "SpaceToDepth", "Conv", "SpaceToDepth", "Conv", "Add", "Sigmoid",
        "DepthToSpace",
    ]  # fmt: skip
    onnx.checker.check_model(rewritten, full_check=True)
    x = rng.standard_normal((1, 16, 24, 40)).astype(np.float32)
    np.testing.assert_allclose(_run(rewritten, x), _run(model, x), atol=1e-6, rtol=1e-5)

    model.graph.node.append(onnx.helper.make_node("Identity", ["pooled"], ["seen"]))
    model.graph.output.append(onnx.helper.make_tensor_value_info("seen", onnx.TensorProto.FLOAT, None))
    assert spatial_gate_space_to_depth(model, input_multiple=4, split_concat=True) == 1
    assert [n.op_type for n in model.graph.node].count("Concat") == 1  # read beyond the gate: kept


@pytest.mark.parametrize(
    "channels, k, shape", [(2, 7, (1, 2, 32, 48)), (2, 7, (1, 2, 4, 4)), (3, 5, (1, 3, 8, 12))]
)
def test_space_to_depth_gate_computes_the_same_convolution(channels, k, shape):
    rng = np.random.default_rng(k)
    weight = rng.standard_normal((1, channels, k, k)).astype(np.float32)
    graph = onnx.helper.make_graph(
        [
            onnx.helper.make_node("Conv", ["x", "w"], ["c"], kernel_shape=[k, k], pads=[k // 2] * 4),
            onnx.helper.make_node("Sigmoid", ["c"], ["y"]),
        ],
        "gate",
        [onnx.helper.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [1, channels, "h", "w"])],
        [onnx.helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 1, "h", "w"])],
        [onnx.numpy_helper.from_array(weight, "w")],
    )
    model = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", OPSET)])
    rewritten = onnx.ModelProto()
    rewritten.CopyFrom(model)
    assert spatial_gate_space_to_depth(rewritten, input_multiple=4) == 1
    assert [n.op_type for n in rewritten.graph.node] == ["SpaceToDepth", "Conv", "Sigmoid", "DepthToSpace"]
    onnx.checker.check_model(rewritten, full_check=True)
    x = rng.standard_normal(shape).astype(np.float32)
    runs = [
        ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]
        for m in (model, rewritten)
    ]
    np.testing.assert_allclose(runs[1], runs[0], atol=1e-6, rtol=1e-5)
    assert spatial_gate_space_to_depth(model, input_multiple=2) == 0  # a side of 2: no 4x4 blocks
