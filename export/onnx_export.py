"""``export-onnx CHECKPOINT --out FILE.onnx``: a trained checkpoint -> the edge's ONNX model.

One self-contained file (no external data), opset pinned, H and W dynamic (multiples of 16),
metadata the edge validates (``edge.inference.ModelInfo``), ``onnx.checker`` passed, and outputs
compared with torch on real and synthetic masks at several sizes before the file is published by an
atomic rename. Exit codes: 0 written, 1 the exported model failed a check, 2 bad input.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import pickle
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import onnx
import onnxruntime as ort
import torch

from headland.edge.grid import CELL
from headland.edge.inference import FORMAT_VERSION, INPUT_NAME, OUTPUT_NAMES, ModelInfo, session_options
from headland.export.graph import channel_mean_as_conv, mish_one_pass_fewer, spatial_gate_space_to_depth
from headland.export.parity import ParityCheck, ParityReport, compare
from headland.export.wrapper import WaypointNetOnnx
from headland.models.evaluate import CLUSTER_MIN_CONFIDENCE, SUPPRESSION_PX
from headland.models.network import INPUT_MULTIPLE

OPSET = 18
EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
SLOW_OPS = {"Mish", "Softplus"}  # what the exp-form Mish is there to avoid
DEFAULT_CHECK = ParityCheck()
# The "mish" metadata entry: which form the file holds, and which engine runs it fast.
MISH_FORMS = {
    True: "exp form (x * n / (n + 2), n = e (e + 2)): for onnxruntime",
    False: "ONNX Mish op: for OpenVINO, which fuses it into the convolutions (onnxruntime runs it slowly)",
}
MISH_REWRITE = "exp-form Mish as x / (1 + 2 / n), n = e (e + 2): six nodes, no Clip (export.graph)"
MISH_REWRITTEN = "exp form (x / (1 + 2 / n), n = e (e + 2)): for onnxruntime"


class BadInput(Exception):
    """A checkpoint or path the user gave that cannot be exported: one line, exit code 2."""


class CheckFailed(Exception):
    """The exported graph or its outputs are not what the checkpoint computes: exit code 1."""


@dataclass(frozen=True)
class ExportResult:
    """The published file and the evidence that it matches the checkpoint."""

    path: Path
    sha256: str
    info: ModelInfo
    parity: ParityReport


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _one_line(err: Exception, limit: int = 200) -> str:
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_checkpoint(path: Path) -> None:
    """Refuse anything but ``models.train.save_weights`` output before building a network from it."""
    if not path.is_file():
        raise BadInput(f"checkpoint {path} not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, KeyError, ValueError) as err:
        raise BadInput(f"{path} is not a torch checkpoint ({type(err).__name__})") from None
    if not isinstance(blob, dict) or not {"model", "network"} <= blob.keys():
        found = sorted(blob) if isinstance(blob, dict) else type(blob).__name__
        raise BadInput(
            f"{path} is not a headland weights checkpoint (needs 'model' and 'network', found {found})"
        )


def _trace(wrapper: WaypointNetOnnx) -> onnx.ModelProto:
    exporter_log = logging.getLogger("torch.onnx")
    level = exporter_log.level
    exporter_log.setLevel(logging.ERROR)  # "torchvision is not installed" and the like: not about this model
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                wrapper,
                (wrapper.example_input(),),
                dynamo=True,
                opset_version=OPSET,
                external_data=False,
                input_names=[INPUT_NAME],
                output_names=list(OUTPUT_NAMES),
                dynamic_shapes=wrapper.dynamic_shapes(),
                verbose=False,
            )
    finally:
        exporter_log.setLevel(level)
    proto = program.model_proto
    for node in proto.graph.node:
        # Per-node stack traces name files of the build machine and make up a third of the file.
        del node.metadata_props[:]
    return proto


def model_info(
    checkpoint: Path, digest: str, info: dict, embedding_dim: int, version: str | None
) -> ModelInfo:
    training = info.get("train_data", "not recorded in the checkpoint")
    if "generator_version" in info:
        training += f" (field generator v{info['generator_version']})"
    return ModelInfo(
        format_version=FORMAT_VERSION,
        model_version=version or f"{checkpoint.stem}-{digest[:12]}",
        cell_px=CELL,
        input_multiple=INPUT_MULTIPLE,
        t_p=CLUSTER_MIN_CONFIDENCE,
        t_sup_px=SUPPRESSION_PX,
        embedding_dim=embedding_dim,
        training_data=training,
        checkpoint_sha256=digest,
        checkpoint_info=json.dumps(info, sort_keys=True, default=str),
    )


def export_onnx(
    checkpoint: Path,
    out: Path,
    model_version: str | None = None,
    exp_mish: bool = True,
    check: ParityCheck = DEFAULT_CHECK,
    rewrite: bool = True,
) -> ExportResult:
    """Export, check and publish ``checkpoint`` as ``out``; raises BadInput or CheckFailed.

    ``rewrite``: apply the graph rewrites of :mod:`headland.export.graph` that suit the form
    (``exp_mish``: Mish one pass fewer; the Mish op: the channel mean as a convolution and the
    spatial gate's Concat split; both: the spatial gate on a space-to-depth); False
    publishes the graph as torch traced it (the parity check is the same either way)."""
    checkpoint, out = Path(checkpoint), Path(out)
    _check_checkpoint(checkpoint)
    try:
        wrapper, info = WaypointNetOnnx.from_checkpoint(checkpoint, exp_mish=exp_mish)
        reference, _ = WaypointNetOnnx.from_checkpoint(checkpoint, exp_mish=False)
    except (RuntimeError, TypeError) as err:
        raise BadInput(f"{checkpoint} does not fit the waypoint network ({_one_line(err)})") from None
    digest = sha256_of(checkpoint)
    meta = model_info(checkpoint, digest, info, wrapper.embedding_dim, model_version)

    proto = _trace(wrapper)
    slow = SLOW_OPS & {node.op_type for node in proto.graph.node}
    if exp_mish and slow:
        raise CheckFailed(f"the exp-form Mish did not reach the graph: it still holds {sorted(slow)}")
    done = []  # export.graph says why each rewrite is there
    if rewrite and exp_mish and mish_one_pass_fewer(proto):  # the onnxruntime form
        done.append(MISH_REWRITE)
    if rewrite and not exp_mish and channel_mean_as_conv(proto):  # the OpenVINO form
        done.append("CBAM channel mean as a 1x1 convolution of weight 1/C")
    # Both forms; the OpenVINO form also without the Concat of the gate's input.
    if rewrite and (count := spatial_gate_space_to_depth(proto, INPUT_MULTIPLE, split_concat=not exp_mish)):
        split = "" if exp_mish else ", its mean and max convolved apart and added"
        done.append(f"CBAM spatial gate convolution on a 4x4 space-to-depth ({count} gates{split})")
    rewrites = "; ".join(done) or "none"
    extras = {
        "opset": str(OPSET),
        "exporter": f"torch {torch.__version__}, onnx {onnx.__version__}",
        "input": f"{INPUT_NAME}: float32 (1, 1, H, W), 1 = crop row; H, W multiples of {INPUT_MULTIPLE}",
        "mish": MISH_REWRITTEN if MISH_REWRITE in done else MISH_FORMS[exp_mish],
        "graph_rewrites": rewrites,
    }
    onnx.helper.set_model_props(proto, {**meta.to_metadata(), **extras})
    try:
        onnx.checker.check_model(proto, full_check=True)
    except onnx.checker.ValidationError as err:
        raise CheckFailed(f"onnx.checker rejects the exported model: {_one_line(err)}") from None

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.part")
    try:
        with tmp.open("wb") as f:
            f.write(proto.SerializeToString())
            f.flush()
            os.fsync(f.fileno())
        session = ort.InferenceSession(str(tmp), session_options(2), providers=["CPUExecutionProvider"])
        report = compare(session, reference.net, check)
        if not report.ok:
            detail = "; ".join(report.failures[:3]) or "no masks to compare"
            raise CheckFailed(f"onnxruntime and torch disagree, {out} not written: {detail}")
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return ExportResult(out, sha256_of(out), meta, report)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line: the message names what is wrong
        raise BadInput(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="export-onnx", description="export a trained checkpoint to the edge's ONNX model")
    parser.add_argument("checkpoint", type=Path, help="weights checkpoint (models.train.save_weights)")
    parser.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    parser.add_argument(
        "--model-version", default=None, help="version string (default: checkpoint name + hash)"
    )
    parser.add_argument(
        "--mish-op",
        action="store_true",
        help="keep the ONNX Mish op (for the edge's 'openvino' engine) instead of the exp form",
    )
    parser.add_argument(
        "--no-rewrites",
        action="store_true",
        help="publish the graph as torch traced it, without export.graph's rewrites (for comparison)",
    )
    parser.add_argument(
        "--check-data",
        type=Path,
        default=Path("../shared/data"),
        help="labelled dev folders whose masks join the torch comparison (default: ../shared/data)",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        result = export_onnx(
            args.checkpoint,
            args.out,
            args.model_version,
            exp_mish=not args.mish_op,
            check=ParityCheck(data_root=args.check_data),
            rewrite=not args.no_rewrites,
        )
    except BadInput as err:
        print(f"export-onnx: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except CheckFailed as err:
        print(f"export-onnx: FAILED: {err}", file=sys.stderr)
        return EXIT_CHECK_FAILED
    except OSError as err:  # an output folder that cannot be written, a checkpoint that cannot be read
        print(f"export-onnx: {err.filename}: {err.strerror}", file=sys.stderr)
        return EXIT_BAD_INPUT
    size_kb = result.path.stat().st_size / 1024
    info = result.info
    print(f"model {info.model_version}, opset {OPSET}, {size_kb:.0f} kB, trained on {info.training_data}")
    print(f"parity: {result.parity.summary()}")
    print(f"{result.sha256}  {result.path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
