"""Rewrites of the traced ONNX graph that keep what it computes and change how an engine runs it.

``channel_mean_as_conv``: CBAM's spatial gate takes the mean over the channels of every pixel
(``ReduceMean`` over axis 1). The same mean is a 1x1 convolution with every weight 1/C, which
OpenVINO runs in its convolution kernels on the channel-blocked layout instead of a separate
reduction: measured 0.95x of the forward time at 1 thread (process CPU time, 800x800), outputs
within 1e-6 of the ReduceMean graph. onnxruntime gains nothing from it (0.97-1.02x, noise), so it is
applied to the ``--mish-op`` (OpenVINO) export only.

``mish_one_pass_fewer``: the exp-form Mish as torch traces it (``Clip(x, max=20)``, ``e = Exp``,
``n = e (e + 2)``, ``x * n / (n + 2)``: seven nodes, each one memory pass on onnxruntime) becomes
``x / (1 + 2 / n)``: six nodes (Exp, Add, Mul, Div, Add, Div) and no Clip. The same function: where
exp overflows, n = inf gives x; where it underflows, n = 0 gives x / inf = -0, as before. Measured
on onnxruntime 1.32 (800x800, 1 thread, alternated): forward 0.95x; outputs within 1 % of the export
tolerance of the seven-node graph. Applied to the default (onnxruntime) export.

``spatial_gate_space_to_depth``: CBAM's spatial gate is a 7x7 convolution from 2 channels (the
channel mean and max) to 1. Both engines run convolutions on channel blocks of 16 (onnxruntime's
NCHWc, OpenVINO's nChw16c) and pad the one output channel to 16: 16 times the work, the single
costliest layer after module 1's 5x5 convolution (5.4 of 85 ms on onnxruntime). The same
convolution on the 4x4 space-to-depth of its input (``SpaceToDepth`` 4: 32 channels at a quarter
of the side) is a 3x3 convolution from 32 channels to 16, the 16 phases of the one output, put back
in place by ``DepthToSpace`` (DCR) after the sigmoid; each output sums the same 98 products (the other
taps of the 3x3 blocks have weight 0). Measured at 800x800, 1 thread, alternated: onnxruntime forward
0.90x, OpenVINO 0.93-0.95x; outputs within 1.1 % of the export tolerance. Applied where the gate's
input side is a multiple of 4 for every input size (modules 1 and 2; module 3 is at a 1/8 of the
input, a multiple of 2 only), to both exports.

With ``split_concat`` the gate's input, ``Concat`` of the channel mean and max, is not built: each
of the two is space-to-depth'd alone and convolved with its own share of the weight, and the two
convolutions are added (the same sum of products, grouped in two). OpenVINO runs that Concat in a
reference kernel (1.4 of 46 ms at 800x800, 1 thread) and fuses the Add into the second
convolution: detect 0.94-0.98x (three alternated runs), forward against TF's pass by pass
(``bench/tf_clusterway.py --openvino``) 0.884-0.890 -> 0.852-0.855. onnxruntime gains nothing
(0.996x), so it is applied to the ``--mish-op`` (OpenVINO) export only.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper, numpy_helper, shape_inference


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


def mish_one_pass_fewer(model: onnx.ModelProto) -> int:
    """Rewrite every traced exp-form Mish (see the module docstring) as ``x / (1 + 2 / n)``, in
    place; returns how many were rewritten. A pattern that differs in any node or constant is left."""
    graph = model.graph
    constants = {init.name: numpy_helper.to_array(init) for init in graph.initializer}
    users: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            users.setdefault(name, []).append(node)
    outputs = {o.name for o in graph.output}

    def only(name: str, op: str, count: int = 1) -> list[onnx.NodeProto] | None:
        found = users.get(name, [])
        if name in outputs or len(found) != count or found[0].op_type != op:
            return None
        return found

    def is_constant(name: str, value: float) -> bool:
        array = constants.get(name)
        return array is not None and array.size == 1 and float(array.reshape(())) == value

    two, one = "mish_rewrite_two", "mish_rewrite_one"
    replaced: dict[int, list[onnx.NodeProto]] = {}
    dropped: set[int] = set()
    for clip in graph.node:
        capped_above = len(clip.input) == 3 and not clip.input[1] and is_constant(clip.input[2], 20.0)
        if clip.op_type != "Clip" or not capped_above:
            continue
        x = clip.input[0]
        exp = only(clip.output[0], "Exp")
        if exp is None:
            continue
        e = exp[0].output[0]
        e_users = users.get(e, [])
        add_e = [n for n in e_users if n.op_type == "Add"]
        if len(e_users) != 2 or len(add_e) != 1 or not is_constant(_other(add_e[0], e), 2.0):
            continue
        mul_n = [n for n in e_users if n.op_type == "Mul" and set(n.input) == {e, add_e[0].output[0]}]
        if len(mul_n) != 1 or e in outputs or add_e[0].output[0] in outputs:
            continue
        n = mul_n[0].output[0]
        n_users = users.get(n, [])
        mul_x = [u for u in n_users if u.op_type == "Mul" and set(u.input) == {x, n}]
        add_n = [u for u in n_users if u.op_type == "Add" and is_constant(_other(u, n), 2.0)]
        if len(n_users) != 2 or len(mul_x) != 1 or len(add_n) != 1 or n in outputs:
            continue
        div = only(mul_x[0].output[0], "Div")
        if div is None or list(div[0].input) != [mul_x[0].output[0], add_n[0].output[0]]:
            continue
        if len(users.get(add_n[0].output[0], [])) != 1 or add_n[0].output[0] in outputs:
            continue
        group = (clip, exp[0], add_e[0], mul_n[0], mul_x[0], add_n[0], div[0])
        dropped |= {id(node) for node in group}
        p = f"{clip.name or clip.output[0]}_mish"
        replaced[id(clip)] = [
            helper.make_node("Exp", [x], [f"{p}_e"], name=f"{p}_exp"),
            helper.make_node("Add", [f"{p}_e", two], [f"{p}_e2"], name=f"{p}_add_two"),
            helper.make_node("Mul", [f"{p}_e", f"{p}_e2"], [f"{p}_n"], name=f"{p}_n"),
            helper.make_node("Div", [two, f"{p}_n"], [f"{p}_r"], name=f"{p}_two_over_n"),
            helper.make_node("Add", [f"{p}_r", one], [f"{p}_d"], name=f"{p}_add_one"),
            helper.make_node("Div", [x, f"{p}_d"], list(div[0].output), name=f"{p}_div"),
        ]
    if not replaced:
        return 0
    for name, value in ((two, 2.0), (one, 1.0)):
        graph.initializer.append(numpy_helper.from_array(np.array(value, np.float32), name))
    _splice(model, replaced, dropped)
    return len(replaced)


def _other(node: onnx.NodeProto, name: str) -> str:
    """The input of a two-input node that is not ``name`` ('' when both are)."""
    rest = [i for i in node.input if i != name]
    return rest[0] if len(rest) == 1 else ""


def _splice(model: onnx.ModelProto, replaced: dict[int, list], dropped: set[int]) -> None:
    """The graph's nodes in order, each node keyed (by id) in ``replaced`` swapped for its new
    nodes and the ``dropped`` ones left out; initializers no node reads any more removed."""
    nodes = []
    for node in model.graph.node:
        if id(node) in replaced:
            nodes.extend(replaced[id(node)])
        elif id(node) not in dropped:
            nodes.append(node)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    _drop_unused_initializers(model)


def _drop_unused_initializers(model: onnx.ModelProto) -> None:
    used = {name for node in model.graph.node for name in node.input}
    kept = [init for init in model.graph.initializer if init.name in used]
    del model.graph.initializer[:]
    model.graph.initializer.extend(kept)


def spatial_gate_space_to_depth(
    model: onnx.ModelProto, input_multiple: int, block: int = 4, split_concat: bool = False
) -> int:
    """Rewrite every bias-free ``Conv`` from C channels to 1 with an odd k x k kernel (k > 1), stride 1 and
    "same" padding, whose input side is a multiple of ``block`` for every input side that is a
    multiple of ``input_multiple``, as SpaceToDepth -> Conv -> DepthToSpace (a ``Sigmoid`` that
    alone reads its output goes before the DepthToSpace); in place, returns how many.
    ``split_concat``: where the input is a channel ``Concat`` of C one-channel tensors that only this
    Conv reads, SpaceToDepth -> Conv each of them (weight channel c for part c) and Add the C."""
    graph = model.graph
    smallest = _smallest_spatial_shapes(model, input_multiple)
    constants = {init.name: init for init in graph.initializer}
    users: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            users.setdefault(name, []).append(node)
    producers = {name: node for node in graph.node for name in node.output}
    outputs = {o.name for o in graph.output}
    replaced: dict[int, list[onnx.NodeProto]] = {}
    dropped: set[int] = set()
    for node in graph.node:
        if node.op_type != "Conv" or len(node.input) != 2 or node.input[1] not in constants:
            continue
        weight = numpy_helper.to_array(constants[node.input[1]])
        side = smallest.get(node.input[0])
        if weight.ndim != 4 or weight.shape[0] != 1 or weight.shape[2] != weight.shape[3] or side is None:
            continue
        k = weight.shape[2]
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        same = (
            k % 2 == 1
            and k > 1  # a 1x1 (the channel mean as a Conv) has no neighbourhood to share
            and list(attrs.get("strides", [1, 1])) == [1, 1]
            and list(attrs.get("dilations", [1, 1])) == [1, 1]
            and attrs.get("group", 1) == 1
            and attrs.get("auto_pad", b"NOTSET") in (b"NOTSET", "NOTSET")
            and list(attrs.get("pads", [0] * 4)) == [k // 2] * 4
        )
        if not same or side[0] % block or side[1] % block:
            continue
        after = users.get(node.output[0], [])
        sigmoid = after[0] if len(after) == 1 and after[0].op_type == "Sigmoid" else None
        if node.output[0] in outputs:
            sigmoid = None
        p = f"{node.name or node.output[0]}_s2d"
        concat = (
            _one_channel_concat(node, producers, users, outputs, weight.shape[1]) if split_concat else None
        )
        if concat is None:
            parts = [(node.input[0], weight, "")]
        else:
            parts = [(name, weight[:, c : c + 1], f"_{c}") for c, name in enumerate(concat.input)]
            dropped.add(id(concat))
        nodes, sums = [], []
        for source, part_weight, tag in parts:
            blocks, reach = _space_to_depth_weight(part_weight, block)
            graph.initializer.append(numpy_helper.from_array(blocks, f"{p}_weight{tag}"))
            nodes += [
                helper.make_node(
                    "SpaceToDepth", [source], [f"{p}_in{tag}"], name=f"{p}_in{tag}", blocksize=block
                ),
                helper.make_node(
                    "Conv",
                    [f"{p}_in{tag}", f"{p}_weight{tag}"],
                    [f"{p}_conv{tag}"],
                    name=f"{p}_conv{tag}",
                    kernel_shape=list(blocks.shape[2:]),
                    pads=[reach] * 4,
                ),
            ]
            sums.append(f"{p}_conv{tag}")
        last = sums[0]
        for c, term in enumerate(sums[1:], start=1):
            nodes.append(helper.make_node("Add", [last, term], [f"{p}_sum_{c}"], name=f"{p}_sum_{c}"))
            last = f"{p}_sum_{c}"
        if sigmoid is not None:
            nodes.append(helper.make_node("Sigmoid", [last], [f"{p}_sigmoid"], name=f"{p}_sigmoid"))
            last = f"{p}_sigmoid"
            dropped.add(id(sigmoid))
        final = (sigmoid or node).output[0]
        nodes.append(
            helper.make_node("DepthToSpace", [last], [final], name=f"{p}_out", blocksize=block, mode="DCR")
        )
        replaced[id(node)] = nodes
    if not replaced:
        return 0
    _splice(model, replaced, dropped)
    return len(replaced)


def _one_channel_concat(
    conv: onnx.NodeProto,
    producers: dict[str, onnx.NodeProto],
    users: dict[str, list[onnx.NodeProto]],
    outputs: set[str],
    channels: int,
) -> onnx.NodeProto | None:
    """The ``Concat`` over axis 1 of ``channels`` tensors (so one channel each) that makes the input
    of ``conv`` and is read by nothing else; None when the input is anything else."""
    concat = producers.get(conv.input[0])
    if concat is None or concat.op_type != "Concat" or len(concat.input) != channels:
        return None
    axis = {a.name: helper.get_attribute_value(a) for a in concat.attribute}.get("axis")
    if axis not in (1, -3) or len(users.get(concat.output[0], [])) != 1 or concat.output[0] in outputs:
        return None
    return concat


def _space_to_depth_weight(weight: np.ndarray, block: int) -> tuple[np.ndarray, int]:
    """The (b*b, C*b*b, n, n) weight that computes the (1, C, k, k) "same" convolution on the
    b x b space-to-depth of its input, and its padding in blocks. Input channel (qy*b + qx)*C + c
    is phase (qy, qx) of channel c (ONNX SpaceToDepth); output channel py*b + px is phase (py, px)
    of the one output (DepthToSpace, DCR). A tap of block offset (ay, ax) from phase q to phase p
    is the kernel's tap at (b*ay + qy - py, b*ax + qx - px) from the centre, zero beyond it."""
    _, channels, k, _ = weight.shape
    r = k // 2
    reach = -(-r // block)  # blocks on either side
    n = 2 * reach + 1
    out = np.zeros((block * block, channels * block * block, n, n), np.float32)
    for py in range(block):
        for px in range(block):
            for qy in range(block):
                for qx in range(block):
                    for ay in range(-reach, reach + 1):
                        for ax in range(-reach, reach + 1):
                            dy, dx = block * ay + qy - py, block * ax + qx - px
                            if abs(dy) <= r and abs(dx) <= r:
                                rows = (qy * block + qx) * channels + np.arange(channels)
                                out[py * block + px, rows, ay + reach, ax + reach] = weight[
                                    0, :, dy + r, dx + r
                                ]
    return out, reach


def _smallest_spatial_shapes(model: onnx.ModelProto, input_multiple: int) -> dict[str, tuple[int, int]]:
    """(H, W) of every 4-D tensor for the smallest input the model takes, input_multiple a side:
    every other input is a whole multiple of it, and so (the network halving and doubling sides
    exactly) is every tensor's side."""
    fixed = onnx.ModelProto()
    fixed.CopyFrom(model)
    for dim in fixed.graph.input[0].type.tensor_type.shape.dim[2:]:
        dim.Clear()
        dim.dim_value = input_multiple
    inferred = shape_inference.infer_shapes(fixed)
    shapes = {}
    for value in [*inferred.graph.value_info, *inferred.graph.input]:
        dims = value.type.tensor_type.shape.dim
        if len(dims) == 4 and all(d.HasField("dim_value") for d in dims[2:]):
            shapes[value.name] = (dims[2].dim_value, dims[3].dim_value)
    return shapes
