"""The ClusterWay network as a TF/Keras build, timed: the authors' engine, for bench/infer.py.

    PYTHON_WITH_TENSORFLOW bench/tf_clusterway.py --threads 1 --size 800 --repeats 20

Standalone on purpose (numpy and tensorflow only, no headland import): it runs in a separate
environment that has TensorFlow, which the project does not install. The layer stack is the one of
``../shared/reference/model.md`` (72,818 parameters, checked), in NHWC as Keras builds it, with
random weights (speed only); the forward pass runs under ``tf.function`` with the threads pinned.
Prints one JSON line: ms per forward pass (median and least wall time, median process CPU time),
the parameter count, the multiply-accumulates of one pass (counted from the layers' shapes as
bench/infer.py counts ours) and the TF version. ``--layers`` prints each convolution and dense
layer first (kernel, stride, padding, output shape, MACs): the audit that the build is ours.

``--openvino FILE.onnx`` (needs ``pip install openvino`` in the same environment) also runs that
file on OpenVINO's CPU plugin, configured as ``edge.inference`` does (the threads, one stream,
LATENCY, f32), on the same mask, one TF pass and one OpenVINO pass in turn: on a machine shared
with other work both see the same load, which process-by-process rounds do not give (their
ratio moved by 0.08 from one run of bench/infer.py to the next). The JSON line gains
``openvino_ms``, ``openvino_min_ms``, ``openvino_cpu_ms`` and the per-pass ratio's median.

    PYTHON_WITH_TENSORFLOW bench/tf_clusterway.py --mask MASK.npy --openvino models/clusterway-openvino.onnx
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

EXPECTED_PARAMETERS = 72_818


def build(tf, size: int):
    layers = tf.keras.layers

    def mish(x):
        return layers.Activation(lambda t: t * tf.math.tanh(tf.math.softplus(t)))(x)

    def conv(x, filters, kernel, stride=1, bias=True):
        return layers.Conv2D(filters, kernel, strides=stride, padding="same", use_bias=bias)(x)

    def module(x):
        y = mish(conv(x, 16, 5))
        hidden, out = layers.Dense(2, activation="relu"), layers.Dense(16)  # the shared MLP
        avg = layers.GlobalAveragePooling2D()(y)
        peak = layers.GlobalMaxPooling2D()(y)
        gate = layers.Activation("sigmoid")(layers.Add()([out(hidden(avg)), out(hidden(peak))]))
        y = layers.Multiply()([y, layers.Reshape((1, 1, 16))(gate)])
        pooled = layers.Concatenate()([
            layers.Lambda(lambda t: tf.reduce_mean(t, axis=-1, keepdims=True))(y),
            layers.Lambda(lambda t: tf.reduce_max(t, axis=-1, keepdims=True))(y),
        ])  # fmt: skip
        y = layers.Multiply()([y, layers.Activation("sigmoid")(conv(pooled, 1, 7, bias=False))])
        y = layers.Add()([y, x])
        return layers.Add()([mish(conv(y, 16, 5, 2)), mish(conv(y, 16, 1, 2))])

    mask = tf.keras.Input((size, size, 1))
    skip = module(module(mish(conv(mask, 16, 7, 2))))
    up = mish(layers.Conv2DTranspose(16, 5, strides=2, padding="same")(module(skip)))
    shared = mish(conv(layers.Concatenate()([up, skip]), 16, 5))
    raw = conv(shared, 3, 1)
    estimation = layers.Concatenate()([
        layers.Activation("sigmoid")(raw[..., :1]), layers.Activation("tanh")(raw[..., 1:])
    ])  # fmt: skip
    embedding = conv(mish(conv(mish(conv(shared, 16, 5)), 16, 5)), 3, 1)
    return tf.keras.Model(mask, [estimation, embedding])


def layer_table(tf, model) -> tuple[list[dict], int]:
    """Every Conv2D, Conv2DTranspose and Dense call of ``model``: its shapes and multiply-accumulates
    (a transposed convolution scatters a full kernel from every input pixel; a dense layer counts
    once per call, the CBAM MLP twice per module)."""
    layers, rows, total = tf.keras.layers, [], 0
    for layer in model.layers:
        if not isinstance(layer, layers.Conv2D | layers.Conv2DTranspose | layers.Dense):
            continue
        kernel = tuple(layer.kernel.shape)
        for node in layer._inbound_nodes:
            # Keras 3 lists a call's inputs; Keras 2 (TF 2.15 and older) gives the tensor itself.
            inp, out = tf.nest.flatten(node.input_tensors)[0], tf.nest.flatten(node.outputs)[0]
            if isinstance(layer, layers.Conv2DTranspose):
                macs = _count(inp.shape) * kernel[0] * kernel[1] * kernel[2]
            elif isinstance(layer, layers.Conv2D):
                macs = _count(out.shape) * kernel[0] * kernel[1] * kernel[2]
            else:
                macs = _count(out.shape) * kernel[0]
            total += macs
            rows.append({
                "layer": type(layer).__name__, "kernel": kernel, "strides": getattr(layer, "strides", None),
                "padding": getattr(layer, "padding", None), "bias": layer.use_bias,
                "output": tuple(out.shape[1:]), "macs": macs,
            })  # fmt: skip
    return rows, total


def _count(shape) -> int:
    n = 1
    for d in shape[1:]:
        n *= int(d)
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--size", type=int, default=800)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--mask", default=None, help=".npy (H, W) mask to run (default: random rows)")
    parser.add_argument("--layers", action="store_true", help="print every conv / dense layer first")
    parser.add_argument("--openvino", default=None, help="an .onnx file to time on OpenVINO, pass by pass")
    args = parser.parse_args()
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    import numpy as np
    import tensorflow as tf

    tf.config.threading.set_intra_op_parallelism_threads(args.threads)
    tf.config.threading.set_inter_op_parallelism_threads(1)
    model = build(tf, args.size)
    rows, macs = layer_table(tf, model)
    if args.layers:
        for row in rows:
            print(json.dumps(row))
    if args.mask:
        x = np.load(args.mask).astype(np.float32).reshape(1, args.size, args.size, 1)
    else:
        x = (np.random.default_rng(0).random((1, args.size, args.size, 1)) < 0.1).astype(np.float32)
    x = tf.constant(x)
    forward = tf.function(lambda t: model(t, training=False))
    runs = {"": lambda: [o.numpy() for o in forward(x)]}
    if args.openvino:
        runs["openvino_"] = openvino_pass(args.openvino, np.transpose(x.numpy(), (0, 3, 1, 2)), args.threads)
    for run in runs.values():
        for _ in range(3):
            run()
    times: dict[str, list[float]] = {key: [] for key in runs}
    cpu: dict[str, list[float]] = {key: [] for key in runs}
    for _ in range(args.repeats):
        for key, run in runs.items():
            started, started_cpu = time.perf_counter(), time.process_time()
            run()
            cpu[key].append((time.process_time() - started_cpu) * 1000)
            times[key].append((time.perf_counter() - started) * 1000)
    figures = {}
    for key in runs:
        figures |= {
            f"{key}ms": statistics.median(times[key]),
            f"{key}min_ms": min(times[key]),
            f"{key}cpu_ms": statistics.median(cpu[key]),
        }
    if args.openvino:
        ratios = [ov / tf_ms for ov, tf_ms in zip(times["openvino_"], times[""], strict=True)]
        figures["openvino_over_tf_per_pass"] = statistics.median(ratios)
    print(json.dumps({
        **figures, "parameters": int(model.count_params()), "macs": macs,
        "expected_parameters": EXPECTED_PARAMETERS, "tensorflow": tf.__version__, "threads": args.threads,
    }))  # fmt: skip


def openvino_pass(path: str, x_nchw, threads: int):
    """One forward pass of ``path`` on OpenVINO's CPU plugin, compiled for the shape of ``x_nchw``."""
    import openvino as ov

    core = ov.Core()
    model = core.read_model(path)
    model.reshape({model.inputs[0].get_any_name(): list(x_nchw.shape)})
    config = {"INFERENCE_NUM_THREADS": threads, "NUM_STREAMS": 1, "PERFORMANCE_HINT": "LATENCY",
              "INFERENCE_PRECISION_HINT": "f32"}  # fmt: skip
    request = core.compile_model(model, "CPU", config).create_infer_request()
    return lambda: request.infer({0: x_nchw})


if __name__ == "__main__":
    main()
