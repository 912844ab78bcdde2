"""TFLite -> ONNX for the BlazePose detector and landmark networks (our own converter).

Only what these two networks use is converted. Constant-only ops are folded here:
DEQUANTIZE (fp16 weights -> fp32) and DENSIFY (block-sparse weights -> dense). The rest
maps to ONNX: CONV_2D, DEPTHWISE_CONV_2D (grouped Conv), ADD, PAD, MAX_POOL_2D,
RESIZE_BILINEAR (Resize), DEPTH_TO_SPACE (DCR mode, as TensorFlow's), RESHAPE,
CONCATENATION, LOGISTIC (Sigmoid), each with its fused activation (Relu, Clip 0..6).

Layouts: the ONNX graph takes and gives the TFLite layouts (NHWC input, NHWC 4-D
outputs) so outputs compare one to one; inside, 4-D activations are NCHW (one Transpose
after the input and before each 4-D output, or around a RESHAPE of a 4-D tensor).
TFLite's SAME padding is made explicit from the static shapes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

_TFL_DTYPES = {0: np.float32, 1: np.float16, 2: np.int32, 3: np.uint8, 4: np.int64, 9: np.int8}
_ACT_NONE, _ACT_RELU, _ACT_RELU6 = 0, 1, 3
_PAD_SAME = 0


class ConversionError(Exception):
    """A step of the conversion failed; the message says which operator and why."""


@dataclass
class _Graph:
    nodes: list[Any] = field(default_factory=list)
    inits: list[Any] = field(default_factory=list)
    consts: dict[int, NDArray[Any]] = field(default_factory=dict)
    """TFLite tensor index -> constant value (folded)."""
    nchw: set[int] = field(default_factory=set)
    """TFLite tensor indices whose ONNX value is the NCHW transpose of the TFLite one."""
    counter: int = 0

    def name(self, base: str) -> str:
        self.counter += 1
        return f"{base}__{self.counter}"


def _tensor_name(g: Any, i: int) -> str:
    raw = str(g.Tensors(i).Name().decode())
    return f"t{i}_" + raw.replace("/", "_").replace(";", "_")[:60]


def _buffer(model: Any, g: Any, i: int) -> NDArray[Any] | None:
    t = g.Tensors(i)
    buf = model.Buffers(t.Buffer())
    if buf is None or buf.DataLength() == 0:
        return None
    dtype = _TFL_DTYPES.get(t.Type())
    if dtype is None:
        raise ConversionError(f"tensor {t.Name().decode()}: unsupported type {t.Type()}")
    raw = buf.DataAsNumpy().tobytes()
    shape = tuple(int(s) for s in t.ShapeAsNumpy()) if t.ShapeLength() else ()
    data = np.frombuffer(raw, dtype=dtype)
    if t.Sparsity() is None:
        return data.reshape(shape)
    return data  # flat sparse values, densified by DENSIFY


def densify(values: NDArray[Any], sparsity: Any, shape: tuple[int, ...]) -> NDArray[Any]:
    """TFLite's sparse tensor format (traversal order, block map, dense/CSR dims) -> dense."""
    order = [int(x) for x in sparsity.TraversalOrderAsNumpy()]
    block_map = [int(x) for x in sparsity.BlockMapAsNumpy()] if sparsity.BlockMapLength() else []
    n_orig = len(shape)
    dims: list[tuple[str, int, NDArray[np.int64] | None, NDArray[np.int64] | None]] = []
    for k in range(sparsity.DimMetadataLength()):
        dm = sparsity.DimMetadata(k)
        if dm.Format() == 0:  # DENSE
            dims.append(("dense", int(dm.DenseSize()), None, None))
        else:
            dims.append(
                (
                    "csr",
                    0,
                    _index_vector(dm.ArraySegments(), dm.ArraySegmentsType()),
                    _index_vector(dm.ArrayIndices(), dm.ArrayIndicesType()),
                )
            )
    # block sizes of the original dims that are blocked
    block_size = {}
    for b, orig in enumerate(block_map):
        k = n_orig + b  # traversal dims beyond the original ones are the block dims
        pos = order.index(k)
        block_size[orig] = dims[pos][1]
    out = np.zeros(shape, dtype=values.dtype)
    coords = [0] * len(order)
    it = iter(values)

    def walk(level: int, parent: int) -> None:
        kind, size, segs, idx = dims[level]
        if kind == "dense":
            children = [(c, parent * size + c) for c in range(size)]
        else:
            assert segs is not None
            assert idx is not None
            lo, hi = int(segs[parent]), int(segs[parent + 1])
            children = [(int(idx[p]), p) for p in range(lo, hi)]
        for coord, pos in children:
            coords[order[level]] = coord
            if level + 1 == len(order):
                full = []
                for d in range(n_orig):
                    c = coords[d]
                    if d in block_size:
                        c = c * block_size[d] + coords[n_orig + block_map.index(d)]
                    full.append(c)
                out[tuple(full)] = next(it)
            else:
                walk(level + 1, pos)

    walk(0, 0)
    return out


def _index_vector(table: Any, kind: int) -> NDArray[np.int64]:
    import tflite

    cls = {1: tflite.Int32Vector, 2: tflite.Uint16Vector, 3: tflite.Uint8Vector}[kind]
    v = cls()
    v.Init(table.Bytes, table.Pos)
    return np.asarray(v.ValuesAsNumpy(), dtype=np.int64)


def convert(tflite_bytes: bytes, progress: Callable[[int, int], None] | None = None) -> Any:
    """A TFLite flatbuffer -> an ``onnx.ModelProto`` (opset 17)."""
    import onnx
    import tflite
    from onnx import TensorProto, helper, numpy_helper

    model = tflite.Model.GetRootAsModel(tflite_bytes, 0)
    g = model.Subgraphs(0)
    ops = {v: k for k, v in tflite.BuiltinOperator.__dict__.items() if not k.startswith("_")}
    G = _Graph()

    def name(i: int) -> str:
        return _tensor_name(g, i)

    def const(i: int) -> NDArray[Any] | None:
        if i in G.consts:
            return G.consts[i]
        v = _buffer(model, g, i)
        if v is not None:
            G.consts[i] = v
        return v

    def init(value: NDArray[Any], base: str) -> str:
        n = G.name(base)
        G.inits.append(numpy_helper.from_array(np.ascontiguousarray(value), n))
        return n

    def shape(i: int) -> list[int]:
        return [int(s) for s in g.Tensors(i).ShapeAsNumpy()]

    def act(out: str, fused: int, final: str) -> None:
        if fused == _ACT_NONE:
            G.nodes.append(helper.make_node("Identity", [out], [final]))
        elif fused == _ACT_RELU:
            G.nodes.append(helper.make_node("Relu", [out], [final]))
        elif fused == _ACT_RELU6:
            lo, hi = init(np.array(0, np.float32), "zero"), init(np.array(6, np.float32), "six")
            G.nodes.append(helper.make_node("Clip", [out, lo, hi], [final]))
        else:
            raise ConversionError(f"fused activation {fused} is not supported")

    def same_pads(in_hw: list[int], k: list[int], s: list[int], d: list[int]) -> list[int]:
        pads_b, pads_e = [], []
        for n, kk, ss, dd in zip(in_hw, k, s, d, strict=True):
            eff = (kk - 1) * dd + 1
            out = -(-n // ss)
            total = max((out - 1) * ss + eff - n, 0)
            pads_b.append(total // 2)
            pads_e.append(total - total // 2)
        return pads_b + pads_e

    def value(i: int, want_nchw: bool) -> str:
        """The ONNX name of tensor i in the wanted layout (transposing when needed)."""
        c = const(i)
        if c is not None:
            if want_nchw and c.ndim == 4:
                return init(c.astype(np.float32).transpose(0, 3, 1, 2), "const")
            return init(c, "const")
        have = i in G.nchw
        if have == want_nchw or len(shape(i)) != 4:
            return name(i)
        out = G.name(name(i) + ("_nchw" if want_nchw else "_nhwc"))
        perm = [0, 3, 1, 2] if want_nchw else [0, 2, 3, 1]
        G.nodes.append(helper.make_node("Transpose", [name(i)], [out], perm=perm))
        return out

    n_ops = g.OperatorsLength()
    for k in range(n_ops):
        op = g.Operators(k)
        code = model.OperatorCodes(op.OpcodeIndex())
        kind = ops.get(max(code.BuiltinCode(), code.DeprecatedBuiltinCode()), "?")
        ins = [int(x) for x in op.InputsAsNumpy()]
        outs = [int(x) for x in op.OutputsAsNumpy()]
        o = outs[0]
        try:
            _convert_op(kind, op, ins, o, G, g, const, init, value, shape, name, act, same_pads)
        except ConversionError:
            raise
        except Exception as e:
            raise ConversionError(f"operator {k} ({kind}): {type(e).__name__}: {e}") from e
        if progress is not None:
            progress(k + 1, n_ops)

    inputs, outputs = [], []
    for j in range(g.InputsLength()):
        i = int(g.Inputs(j))
        inputs.append(helper.make_tensor_value_info(name(i), TensorProto.FLOAT, shape(i)))
    for j in range(g.OutputsLength()):
        i = int(g.Outputs(j))
        out_name = g.Tensors(i).Name().decode()
        G.nodes.append(helper.make_node("Identity", [value(i, False)], [out_name]))
        outputs.append(helper.make_tensor_value_info(out_name, TensorProto.FLOAT, shape(i)))
    graph = helper.make_graph(G.nodes, "blazepose", inputs, outputs, G.inits)
    m = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="skelfuse.pose.convert"
    )
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def _convert_op(
    kind: str,
    op: Any,
    ins: list[int],
    o: int,
    G: _Graph,
    g: Any,
    const: Any,
    init: Any,
    value: Any,
    shape: Any,
    name: Any,
    act: Any,
    same_pads: Any,
) -> None:
    import tflite
    from onnx import helper

    opts = op.BuiltinOptions()

    def options(cls: Any) -> Any:
        x = cls()
        x.Init(opts.Bytes, opts.Pos)
        return x

    if kind == "DEQUANTIZE":
        src = const(ins[0])
        if src is None:
            raise ConversionError("DEQUANTIZE of a non-constant tensor")
        G.consts[o] = src.astype(np.float32)
        return
    if kind == "DENSIFY":
        t = g.Tensors(ins[0])
        vals = _raw_values(const, ins[0])
        G.consts[o] = densify(
            vals, t.Sparsity(), tuple(int(s) for s in g.Tensors(o).ShapeAsNumpy())
        )
        return
    if kind in ("CONV_2D", "DEPTHWISE_CONV_2D"):
        w = const(ins[1])
        if w is None:
            raise ConversionError(f"{kind}: the weights must be constant")
        w = w.astype(np.float32)
        b = const(ins[2]) if len(ins) > 2 and ins[2] >= 0 else None
        if kind == "CONV_2D":
            o2 = options(tflite.Conv2DOptions)
            weights = w.transpose(0, 3, 1, 2)  # OHWI -> OIHW
            group = 1
        else:
            o2 = options(tflite.DepthwiseConv2DOptions)
            weights = w.transpose(3, 0, 1, 2)  # 1HWO -> O1HW
            group = weights.shape[0]
        kh, kw = weights.shape[2], weights.shape[3]
        st = [o2.StrideH(), o2.StrideW()]
        dil = [o2.DilationHFactor(), o2.DilationWFactor()]
        in_hw = shape(ins[0])[1:3]
        pads = same_pads(in_hw, [kh, kw], st, dil) if o2.Padding() == _PAD_SAME else [0, 0, 0, 0]
        conv_in = [value(ins[0], True), init(weights, "w")]
        if b is not None:
            conv_in.append(init(b.astype(np.float32), "b"))
        tmp = G.name(name(o) + "_conv")
        G.nodes.append(
            helper.make_node(
                "Conv",
                conv_in,
                [tmp],
                kernel_shape=[kh, kw],
                strides=st,
                dilations=dil,
                pads=pads,
                group=group,
            )
        )
        act(tmp, o2.FusedActivationFunction(), name(o))
        G.nchw.add(o)
        return
    if kind == "ADD":
        o2 = options(tflite.AddOptions)
        four = len(shape(o)) == 4
        a_in = [value(i, four) for i in ins]
        for pos, i in enumerate(ins):  # a per-channel constant in NHWC broadcasts over C
            c = const(i)
            if four and c is not None and c.ndim < 4:
                a_in[pos] = init(c.astype(np.float32).reshape(1, -1, 1, 1), "bias")
        tmp = G.name(name(o) + "_add")
        G.nodes.append(helper.make_node("Add", a_in, [tmp]))
        act(tmp, o2.FusedActivationFunction(), name(o))
        if four:
            G.nchw.add(o)
        return
    if kind == "PAD":
        p = const(ins[1])
        if p is None:
            raise ConversionError("PAD: the paddings must be constant")
        p = np.asarray(p, dtype=np.int64).reshape(-1, 2)
        if len(p) == 4:
            p = p[[0, 3, 1, 2]]
        pads = init(np.concatenate([p[:, 0], p[:, 1]]).astype(np.int64), "pads")
        G.nodes.append(
            helper.make_node("Pad", [value(ins[0], len(p) == 4), pads], [name(o)], mode="constant")
        )
        if len(p) == 4:
            G.nchw.add(o)
        return
    if kind == "MAX_POOL_2D":
        o2 = options(tflite.Pool2DOptions)
        k = [o2.FilterHeight(), o2.FilterWidth()]
        st = [o2.StrideH(), o2.StrideW()]
        pads = (
            same_pads(shape(ins[0])[1:3], k, st, [1, 1])
            if o2.Padding() == _PAD_SAME
            else [0, 0, 0, 0]
        )
        tmp = G.name(name(o) + "_pool")
        G.nodes.append(
            helper.make_node(
                "MaxPool", [value(ins[0], True)], [tmp], kernel_shape=k, strides=st, pads=pads
            )
        )
        act(tmp, o2.FusedActivationFunction(), name(o))
        G.nchw.add(o)
        return
    if kind == "RESIZE_BILINEAR":
        o2 = options(tflite.ResizeBilinearOptions)
        out_shape = shape(o)
        mode = (
            "align_corners"
            if o2.AlignCorners()
            else "half_pixel"
            if o2.HalfPixelCenters()
            else "asymmetric"
        )
        sizes = init(
            np.array([out_shape[0], out_shape[3], out_shape[1], out_shape[2]], np.int64), "sizes"
        )
        G.nodes.append(
            helper.make_node(
                "Resize",
                [value(ins[0], True), "", "", sizes],
                [name(o)],
                mode="linear",
                coordinate_transformation_mode=mode,
            )
        )
        G.nchw.add(o)
        return
    if kind == "DEPTH_TO_SPACE":
        o2 = options(tflite.DepthToSpaceOptions)
        G.nodes.append(
            helper.make_node(
                "DepthToSpace",
                [value(ins[0], True)],
                [name(o)],
                blocksize=o2.BlockSize(),
                mode="DCR",
            )
        )
        G.nchw.add(o)
        return
    if kind == "RESHAPE":
        target = init(np.array(shape(o), np.int64), "shape")
        G.nodes.append(helper.make_node("Reshape", [value(ins[0], False), target], [name(o)]))
        return  # stays in the TFLite layout
    if kind == "CONCATENATION":
        o2 = options(tflite.ConcatenationOptions)
        rank = len(shape(o))
        axis = o2.Axis() % rank
        four = rank == 4
        if four:
            axis = [0, 2, 3, 1][axis]
        tmp = G.name(name(o) + "_cat")
        G.nodes.append(helper.make_node("Concat", [value(i, four) for i in ins], [tmp], axis=axis))
        act(tmp, o2.FusedActivationFunction(), name(o))
        if four:
            G.nchw.add(o)
        return
    if kind == "LOGISTIC":
        four = len(shape(o)) == 4
        G.nodes.append(helper.make_node("Sigmoid", [value(ins[0], four)], [name(o)]))
        if four:
            G.nchw.add(o)
        return
    raise ConversionError(f"operator {kind} is not supported by this converter")


def _raw_values(const: Any, i: int) -> NDArray[Any]:
    v = const(i)
    if v is None:
        raise ConversionError("DENSIFY of a tensor without data")
    return np.asarray(v).ravel()
