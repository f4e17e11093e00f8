"""int8 for the OpenVINO engine: how much faster, and what it does to the paper's tables.

    python bench/int8.py [--fields 16] [--calibration MinMax] [--nodes all] [--runs 60]
                         [--sets real-curved-dev real-straight-dev ...] [--keep FILE.onnx]

The shipped ``clusterway-openvino.onnx`` quantized by onnxruntime's static QDQ tool (int8
weights per output channel, uint8 activations per tensor; OpenVINO runs the QuantizeLinear /
DequantizeLinear pairs as int8 convolutions), calibrated on ``--fields`` GENERATED fields of a seed
no training or dev set uses: never on the labelled dev masks, which are test data. ``--nodes``:
``all`` convolutions, or a comma list of Conv node names (``node_conv2d_1`` is module 1's 5x5
convolution, half of the multiply-accumulates). Then, on one real 800x800 dev mask, ``detect`` of
the float and the int8 file alternated run by run in one process (median and least ms, at 1 and 2
threads), and the tables of ``bench/evaluate_dev.py`` (methods lanes and contrastive) for both
files with the largest difference per column. Needs openvino (``pip install -e '.[openvino]'``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

from headland.edge.evaluate import score_methods
from headland.edge.inference import WaypointModel
from headland.edge.labelled import iter_folder, read_mask_png
from headland.edge.metrics import TABLE_COLUMNS, evaluate, format_table
from headland.models.fields import generate_field

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
SETS = ("synth-straight-dev", "synth-curved-dev", "real-straight-dev", "real-curved-dev")
CALIBRATION_SEED = 9001  # training uses seeds 1 (train) and 2 (validation), the parity check 7
METHODS = ("lanes", "contrastive")


class GeneratedFields(CalibrationDataReader):
    """Model inputs of ``count`` generated 800x800 fields, one a call."""

    def __init__(self, count: int):
        self._index, self._count = 0, count

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self._index == self._count:
            return None
        mask = generate_field(CALIBRATION_SEED, self._index).mask
        self._index += 1
        return {"mask": mask.astype(np.float32)[None, None]}


def quantize(source: Path, target: Path, fields: int, calibration: str, nodes: list[str] | None) -> None:
    prepared = target.with_suffix(".prepared.onnx")
    quant_pre_process(str(source), str(prepared), skip_symbolic_shape=True)
    quantize_static(
        str(prepared),
        str(target),
        GeneratedFields(fields),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        op_types_to_quantize=["Conv", "ConvTranspose"],
        nodes_to_quantize=nodes,
        calibrate_method=CalibrationMethod[calibration],
        extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
    )


def alternated_ms(models: dict[str, WaypointModel], mask: np.ndarray, runs: int) -> dict[str, list[float]]:
    for model in models.values():
        model.detect(mask), model.detect(mask)  # warm-up
    times: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(runs):
        for name, model in models.items():
            started = time.perf_counter()
            model.detect(mask)
            times[name].append((time.perf_counter() - started) * 1000)
    return times


def tables(model: WaypointModel, sets: list[str]) -> dict[str, dict[str, float]]:
    rows = {}
    for name in sets:
        results: dict[str, list] = {method: [] for method in METHODS}
        for item in iter_folder(SHARED / name):
            for method, result in score_methods(model, item, list(METHODS)).items():
                results[method].append(result)
        for method in METHODS:
            rows[f"{name} [{method}]"] = evaluate([r.image for r in results[method]], model.info.t_p)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=ROOT / "models" / "clusterway-openvino.onnx")
    parser.add_argument("--fields", type=int, default=16, help="generated fields to calibrate on")
    parser.add_argument("--calibration", choices=["MinMax", "Percentile", "Entropy"], default="MinMax")
    parser.add_argument("--nodes", default="all", help="'all' convolutions or a comma list of Conv names")
    parser.add_argument(
        "--runs", type=int, default=60, help="alternated detect runs per file and thread count"
    )
    parser.add_argument("--sets", nargs="+", choices=SETS, default=list(SETS))
    parser.add_argument("--keep", type=Path, default=None, help="also save the int8 file here")
    args = parser.parse_args()
    nodes = None if args.nodes == "all" else args.nodes.split(",")
    with tempfile.TemporaryDirectory(prefix="bench-int8-") as work:
        int8 = Path(work) / "int8.onnx"
        quantize(args.model, int8, args.fields, args.calibration, nodes)
        if args.keep:
            args.keep.write_bytes(int8.read_bytes())
        print(f"{args.model.name} -> int8 ({args.nodes}, {args.calibration}, {args.fields} generated fields)")
        mask = read_mask_png(sorted((SHARED / "real-curved-dev").glob("*.png"))[0])
        for threads in (1, 2):
            models = {
                f: WaypointModel(p, threads, "openvino") for f, p in (("float", args.model), ("int8", int8))
            }
            times = alternated_ms(models, mask, args.runs)
            float_ms = statistics.median(times["float"])
            load = os.getloadavg()[0]
            for name, ms in times.items():
                median = statistics.median(ms)
                print(
                    f"  {threads} thread(s) {name:<5} detect median {median:5.1f} ms, least {min(ms):5.1f},"
                    f" {median / float_ms:.2f}x float (load {load:.2f})"
                )
        scores = {
            name: tables(WaypointModel(path, 1, "openvino"), args.sets)
            for name, path in (("float", args.model), ("int8", int8))
        }
    for name, rows in scores.items():
        print(f"\n{name}:")
        print(format_table({row: [values] for row, values in rows.items()}))
    print("\nlargest |int8 - float| per column, over the rows above:")
    for column in TABLE_COLUMNS:
        worst = max(
            abs(scores["int8"][row][column] - scores["float"][row][column]) for row in scores["float"]
        )
        print(f"  {column:<10} {worst:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
