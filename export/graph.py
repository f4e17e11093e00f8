"""Rewrites of the traced ONNX graph that keep what it computes and change how an engine runs it.

``channel_mean_as_conv``: CBAM's spatial gate takes the mean over the channels of every pixel
(``ReduceMean`` over axis 1). The same mean is a 1x1 convolution with every weight 1/C, which
OpenVINO runs in its convolution kernels on the channel-blocked layout instead of a separate
reduction: measured 0.95x of the forward time at 1 thread (process CPU time, 800x800), outputs
within 1e-6 of the ReduceMean graph. onnxruntime gains nothing from it (0.97-1.02x, noise), so it is
applied to the ``--mish-op`` (OpenVINO) export only.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper, numpy_helper


def channel_mean_as_conv(model: onnx.ModelProto) -> int:
    """Replace every ReduceMean over axis 1 (keepdims) of a 4-D tensor with known channels by a 1x1
    Conv of weight 1/C, in place; returns how many were replaced."""
    inferred = onnx.shape_inference.infer_shapes(model)
    channels = {}
    for value in [*inferred.graph.value_info, *inferred.graph.input]:
        dims = value.type.tensor_type.shape.dim
        if len(dims) == 4 and dims[1].HasField("dim_value"):
            channels[value.name] = dims[1].dim_value
    constants = {init.name: numpy_helper.to_array(init) for init in model.graph.initializer}
    nodes, replaced = [], 0
    for node in model.graph.node:
        if (
            node.op_type == "ReduceMean"
            and _over_channels_kept(node, constants)
            and node.input[0] in channels
        ):
            c = channels[node.input[0]]
            weight = f"{node.name}_channel_mean_weight"
            model.graph.initializer.append(
                numpy_helper.from_array(np.full((1, c, 1, 1), 1 / c, np.float32), weight)
            )
            nodes.append(
                helper.make_node(
                    "Conv", [node.input[0], weight], list(node.output), name=node.name, kernel_shape=[1, 1]
                )
            )
            replaced += 1
        else:
            nodes.append(node)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    return replaced


def _over_channels_kept(node: onnx.NodeProto, constants: dict[str, np.ndarray]) -> bool:
    attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
    if attrs.get("keepdims", 1) != 1 or len(node.input) < 2 or node.input[1] not in constants:
        return False
    return constants[node.input[1]].tolist() in ([1], [-3])
