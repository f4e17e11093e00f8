"""The exported ClusterWay network on the companion computer: onnxruntime and numpy, no torch.

``export-onnx`` writes one self-contained .onnx file whose metadata says how to read it (format
version, grid cell, input multiple, default thresholds, provenance). ``WaypointModel`` refuses a file
without that metadata, pads each mask to the input multiple, runs it, crops the outputs back to the
cells that cover the mask, decodes (``edge.grid``) and splits the waypoints into the two headlands.

Coordinates are those of ``edge.grid``: x = column, y = row, in the pixels of the mask given.

Two engines run the file. ``onnxruntime`` (the default, on every platform onnxruntime has a wheel
for, x86 and aarch64) wants the exp-form Mish that ``export-onnx`` writes by default.
``openvino`` (optional: ``pip install openvino``) wants a file exported with ``--mish-op``: it fuses
the ONNX Mish op into the convolutions (oneDNN post-ops on x86, its Arm plugin elsewhere), which
onnxruntime cannot, and ran the forward pass in about 0.6x of onnxruntime's time
(``bench/infer.py``). Either engine reads either file; the pairing is only about speed.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import onnxruntime as ort
from onnxruntime.capi.onnxruntime_pybind11_state import Fail, InvalidGraph, InvalidProtobuf

from headland.edge.clustering import split_by_embedding, split_by_lanes, split_by_position
from headland.edge.grid import CELL, NO_CLUSTER, decode

FORMAT_VERSION = "1"
INPUT_NAME = "mask"
OUTPUT_NAMES = ("estimation", "embedding")
# Channel order of the estimation output; edge.grid decodes PROB, DX, DY = 0, 1, 2.
ESTIMATION_CHANNELS = ("probability", "dx", "dy")
OUTPUT_LAYOUT = json.dumps(
    {
        "estimation": {
            "shape": "(1, 3, H/8, W/8)",
            "channels": list(ESTIMATION_CHANNELS),
            "meaning": "sigmoid waypoint probability; tanh x, y offset from the cell centre in half cells",
        },
        "embedding": {"shape": "(1, D, H/8, W/8)", "meaning": "linear clustering embedding, L2-normalise"},
    },
    sort_keys=True,
)

# method name -> labels 0 / 1 from (positions (N, 2), embeddings (N, D), mask (H, W))
Splitter = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
METHODS: dict[str, Splitter] = {
    "lanes": split_by_lanes,  # the network's split made consistent with the mask's lanes
    "contrastive": lambda xy, embedding, mask: split_by_embedding(embedding),
    "kmeans": lambda xy, embedding, mask: split_by_position(xy),
    "dbscan": lambda xy, embedding, mask: _deepway_split(xy, mask),
}


def _deepway_split(xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    # Imported when asked for: the baseline needs sklearn (DBSCAN), whose import costs ~1 s of the
    # start-up of `headland plan`, which never runs it.
    from headland.edge.baselines import deepway_split

    return deepway_split(xy, mask)


# Field annotations are strings under "from __future__ import annotations"; these parse the values.
_CASTS: dict[str, Callable[[str], object]] = {"int": int, "float": float, "str": str}


class ModelFormatError(ValueError):
    """A file that is not a waypoint model this edge can run; the message names the file."""


@dataclass(frozen=True)
class ModelInfo:
    """What ``export-onnx`` writes into the model's metadata (all values travel as strings)."""

    format_version: str
    model_version: str
    cell_px: int
    input_multiple: int
    t_p: float  # default detection / clustering threshold
    t_sup_px: float  # default suppression radius
    embedding_dim: int
    training_data: str
    checkpoint_sha256: str
    checkpoint_info: str  # JSON of the checkpoint's "info" entry
    output_layout: str = OUTPUT_LAYOUT

    def to_metadata(self) -> dict[str, str]:
        return {key: str(value) for key, value in asdict(self).items()}

    @classmethod
    def from_metadata(cls, meta: Mapping[str, str], source: Path | str) -> ModelInfo:
        """Parse and check the metadata of ``source``; anything this edge cannot honour is refused."""
        if "format_version" not in meta:
            raise ModelFormatError(
                f"{source}: no headland metadata in this ONNX file; export it with export-onnx"
            )
        if meta["format_version"] != FORMAT_VERSION:
            raise ModelFormatError(
                f"{source}: model format {meta['format_version']!r}, this edge reads {FORMAT_VERSION!r}"
            )
        missing = [f.name for f in fields(cls) if f.name not in meta]
        if missing:
            raise ModelFormatError(f"{source}: metadata lacks {', '.join(missing)}")
        try:
            info = cls(**{f.name: _CASTS[f.type](meta[f.name]) for f in fields(cls)})
        except ValueError as err:
            raise ModelFormatError(f"{source}: unreadable metadata ({err})") from None
        if info.cell_px != CELL:
            raise ModelFormatError(
                f"{source}: grid cell of {info.cell_px} px, this edge decodes {CELL} px cells"
            )
        if info.output_layout != OUTPUT_LAYOUT:
            raise ModelFormatError(f"{source}: output layout differs from the one this edge decodes")
        return info


@dataclass(frozen=True)
class GridOutputs:
    """The network's outputs for one mask, cropped to the cells that cover the mask."""

    estimation: np.ndarray  # (3, ceil(H/8), ceil(W/8)): probability, x offset, y offset
    embedding: np.ndarray  # (D, ceil(H/8), ceil(W/8))
    shape: tuple[int, int]  # (H, W) of the mask, px


@dataclass(frozen=True)
class Waypoints:
    """Lane-end waypoints of one mask, strongest first, split into the two headlands.

    ``label`` is 0 / 1 for every waypoint at or above the clustering threshold and ``NO_CLUSTER``
    for weaker ones (present only when detection ran below that threshold, as for AP curves).
    ``reason`` says why the split is missing or trivial (no rows, no waypoint, a single one).
    """

    xy: np.ndarray  # (N, 2) float px
    confidence: np.ndarray  # (N,)
    embedding: np.ndarray  # (N, D), unit length
    label: np.ndarray  # (N,) int
    method: str
    reason: str | None = None

    def __len__(self) -> int:
        return len(self.xy)


def session_options(threads: int) -> ort.SessionOptions:
    """Options for a small CPU shared with the rest of the companion computer's work."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Idle workers sleep instead of spinning: spinning steals the core from the mission planner.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    # With dynamic H and W the memory pattern, planned after a first run, is allocated beside the
    # arena: measured at 3200x3200, the second run took the peak RSS from 1.06 to 1.94 GB, no faster.
    options.enable_mem_pattern = False
    return options


ENGINES = ("onnxruntime", "openvino")


class _OpenVinoSession:
    """The slice of ``ort.InferenceSession`` that ``WaypointModel`` uses, on OpenVINO's CPU plugin.

    The graph is compiled for each input size it meets (the last ``SHAPES_KEPT`` stay compiled):
    with H and W fixed, OpenVINO ran 800x800 in 0.84x of the time its dynamic-shape graph took, for
    a compilation of about 0.13 s per new size.
    """

    SHAPES_KEPT = 4

    def __init__(self, path: Path, threads: int):
        try:
            import openvino as ov
        except ImportError:
            raise ModelFormatError(
                f"{path}: engine 'openvino' asked for, but openvino is not installed (pip install openvino)"
            ) from None
        self._core = ov.Core()
        try:
            self._model = self._core.read_model(str(path))
        except RuntimeError as err:
            raise ModelFormatError(
                f"{path}: not a loadable ONNX model ({str(err).splitlines()[0]})"
            ) from None
        # The ONNX file's metadata_props, as OpenVINO's ONNX reader keeps them.
        model = self._model
        framework = model.get_rt_info()["framework"] if model.has_rt_info("framework") else {}
        self.metadata = {key: model.get_rt_info(["framework", key]).astype(str) for key in framework}
        self.input_names = [i.get_any_name() for i in model.inputs]
        self.output_names = tuple(o.get_any_name() for o in model.outputs)
        self._config = {
            "INFERENCE_NUM_THREADS": threads,
            "NUM_STREAMS": 1,
            "PERFORMANCE_HINT": "LATENCY",
            "INFERENCE_PRECISION_HINT": "f32",  # no bf16 / fp16 on CPUs that have it: outputs as exported
        }
        self._compiled: OrderedDict[tuple[int, ...], tuple[object, object]] = OrderedDict()

    def _request(self, shape: tuple[int, ...]):
        if shape in self._compiled:
            self._compiled.move_to_end(shape)
        else:
            sized = self._model.clone()
            sized.reshape({self.input_names[0]: list(shape)})
            compiled = self._core.compile_model(sized, "CPU", self._config)
            self._compiled[shape] = compiled, compiled.create_infer_request()
            while len(self._compiled) > self.SHAPES_KEPT:
                self._compiled.popitem(last=False)
        return self._compiled[shape]

    def run(self, _names, feed: dict[str, np.ndarray]) -> list[np.ndarray]:
        (array,) = feed.values()
        compiled, request = self._request(array.shape)
        results = request.infer(feed)
        return [np.array(results[compiled.output(name)]) for name in self.output_names]


def _splitter(method: str) -> Splitter:
    if method not in METHODS:
        raise ValueError(f"unknown clustering method {method!r} (choose {', '.join(METHODS)})")
    return METHODS[method]


def pad_to_multiple(mask: np.ndarray, multiple: int) -> np.ndarray:
    """A (1, 1, H', W') float32 input, H' and W' rounded up to ``multiple``, zero (ground) padding."""
    h, w = mask.shape
    padded = np.zeros((1, 1, -(-h // multiple) * multiple, -(-w // multiple) * multiple), np.float32)
    padded[0, 0, :h, :w] = mask
    return padded


class WaypointModel:
    """An exported waypoint network, ready to turn masks into clustered waypoints."""

    def __init__(self, path: Path | str, threads: int = 1, engine: str = "onnxruntime"):
        self.path = Path(path)
        if engine not in ENGINES:
            raise ValueError(f"unknown engine {engine!r} (choose {', '.join(ENGINES)})")
        self.engine = engine
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such model file")
        if engine == "openvino":
            self.session = _OpenVinoSession(self.path, threads)
            self.info = ModelInfo.from_metadata(self.session.metadata, self.path)
            inputs, outputs = self.session.input_names, self.session.output_names
            if inputs != [INPUT_NAME] or outputs != OUTPUT_NAMES:
                raise ModelFormatError(
                    f"{self.path}: inputs {inputs} / outputs {list(outputs)} are not the expected ones"
                )
            return
        try:
            self.session = ort.InferenceSession(
                str(self.path), session_options(threads), providers=["CPUExecutionProvider"]
            )
        except (Fail, InvalidGraph, InvalidProtobuf) as err:
            raise ModelFormatError(
                f"{self.path}: not a loadable ONNX model ({str(err).splitlines()[0]})"
            ) from None
        self.info = ModelInfo.from_metadata(self.session.get_modelmeta().custom_metadata_map, self.path)
        inputs = [i.name for i in self.session.get_inputs()]
        outputs = tuple(o.name for o in self.session.get_outputs())
        if inputs != [INPUT_NAME] or outputs != OUTPUT_NAMES:
            raise ModelFormatError(
                f"{self.path}: inputs {inputs} / outputs {list(outputs)} are not the expected ones"
            )

    def forward(self, mask: np.ndarray) -> GridOutputs:
        """Run the network on one mask (H, W) of any size; True / nonzero = crop row."""
        mask = np.asarray(mask)
        if mask.ndim != 2 or 0 in mask.shape:
            raise ValueError(f"a mask is a non-empty 2-D array, got shape {mask.shape}")
        h, w = mask.shape
        estimation, embedding = self.session.run(
            None, {INPUT_NAME: pad_to_multiple(mask != 0, self.info.input_multiple)}
        )
        rows, cols = -(-h // CELL), -(-w // CELL)
        return GridOutputs(estimation[0, :, :rows, :cols], embedding[0, :, :rows, :cols], (h, w))

    def waypoints(
        self,
        outputs: GridOutputs,
        mask: np.ndarray,
        method: str = "contrastive",
        min_confidence: float | None = None,
    ) -> Waypoints:
        """Decode, suppress and split; detections from ``min_confidence`` (default t_p) are returned,
        those at or above t_p are split by ``method`` (see ``METHODS``)."""
        split = _splitter(method)
        t_p = self.info.t_p
        found = decode(
            outputs.estimation, t_p if min_confidence is None else min_confidence, self.info.t_sup_px
        )
        h, w = outputs.shape
        # A waypoint decoded in the padding of a partial edge cell is pulled back onto the mask.
        xy = np.clip(found.xy, 0.0, (w - 1, h - 1))
        vectors = outputs.embedding[:, found.cells[:, 0], found.cells[:, 1]].T.astype(np.float64)
        unit = vectors / np.maximum(np.linalg.norm(vectors, axis=1, keepdims=True), 1e-12)
        label = np.full(len(xy), NO_CLUSTER, np.int64)
        strong = found.confidence >= t_p
        label[strong] = split(xy[strong], unit[strong], np.asarray(mask) != 0)
        count = int(strong.sum())
        reason = None
        if count == 0:
            reason = f"no waypoint reaches t_p {t_p:g}"
        elif count == 1:
            reason = f"a single waypoint reaches t_p {t_p:g}: nothing to split into two headlands"
        return Waypoints(xy, found.confidence, unit, label, method, reason)

    def detect(
        self, mask: np.ndarray, method: str = "contrastive", min_confidence: float | None = None
    ) -> Waypoints:
        """Waypoints of one mask: ``forward`` then ``waypoints``."""
        mask = np.asarray(mask)
        _splitter(method)  # an unknown method is refused even for an empty mask
        if mask.ndim == 2 and not mask.any():
            # Nothing to find: skip the network, whose bias alone could fire on an empty field.
            dim = self.info.embedding_dim
            return Waypoints(
                np.zeros((0, 2)), np.zeros(0), np.zeros((0, dim)), np.zeros(0, np.int64), method,
                "the mask holds no crop-row pixels",
            )  # fmt: skip
        return self.waypoints(self.forward(mask), mask, method, min_confidence)
