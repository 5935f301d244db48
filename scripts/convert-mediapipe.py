#!/usr/bin/env python3
"""Converts MediaPipe's face detector and face-landmark models to ONNX for src/frontend.

What it does, in order:
1. gets the `mediapipe==0.10.21` wheel (manylinux_2_28_x86_64, CPython 3.11) with
   `pip download` (or takes the one named by --wheel) and checks its sha256;
2. extracts the three TFLite models below (two face detectors, the face mesh with attention)
   and checks their sha256;
3. writes each one as an ONNX graph (opset 13, NCHW) directly with `onnx.helper`, from the
   flatbuffer as parsed by the `tflite` package: the fp16 weights behind DEQUANTIZE ops are
   expanded to f32, the sparse weights behind DENSIFY ops (full-range detector) are expanded
   to dense, and every other op maps to one or a few ONNX ops (the networks use only CONV_2D,
   DEPTHWISE_CONV_2D, ADD, RELU, PRELU, MAX_POOL_2D, PAD, RESHAPE, CONCATENATION,
   RESIZE_BILINEAR and DEPTH_TO_SPACE); PRELU becomes Relu(x) + alpha * Min(x, 0), its exact
   value in ops that tract runs faster than its PRelu;
   the face mesh is written as two graphs around its three MediaPipe custom ops (see
   ATTENTION), whose settings go to a JSON file beside them for src/frontend/refine.rs;
4. unless --no-verify, runs the TFLite reference (ai-edge-litert) and the ONNX file
   (onnxruntime) on fixed random inputs and fails if they differ by more than 1e-4 (absolute,
   on every output); prints the largest difference (the detectors: the reference interpreter
   has no MediaPipe custom ops, so it cannot run the face mesh);
5. prints the sha256 of every file read and written.

The ONNX graphs take an NCHW float input ([1, 3, H, W], RGB) where the TFLite ones take NHWC;
their outputs have the TFLite outputs' shapes and names. The output is byte-for-byte the same
on every run (no time stamps; fixed producer fields).

Usage: python3 scripts/convert-mediapipe.py [--out models/frontend] [--wheel FILE]
       [--download-dir DIR] [--no-verify]
Needs the packages pinned in scripts/requirements-convert.txt.
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import zipfile

import numpy as np
import onnx
import tflite
from onnx import TensorProto, helper, numpy_helper
from tflite.BuiltinOperator import BuiltinOperator
from tflite.TensorType import TensorType

WHEEL = "mediapipe-0.10.21-cp311-cp311-manylinux_2_28_x86_64.whl"
WHEEL_SHA256 = "05dc4a9e593655a79558d05d6227d31018c2537a4bd3362b51e230cf22aecfe3"

# (path inside the wheel, sha256 of that file, ONNX file written)
MODELS = [
    (
        "mediapipe/modules/face_detection/face_detection_short_range.tflite",
        "bbff11cebd1eb27a1e004cae0b0e63ec8c551cbf34a4451148b4908b8db3eca8",
        "face_detection_short_range.onnx",
    ),
    (
        "mediapipe/modules/face_detection/face_detection_full_range_sparse.tflite",
        "2c3728e6da56f21e21a320433396fb06d40d9088f2247c05e5635a688d45dfe1",
        "face_detection_full_range.onnx",
    ),
]

# The face-landmark model with attention (refined lips and eyes), in two parts around its
# three MediaPipe custom ops (Landmarks2TransformMatrix, TransformTensorBilinear,
# TransformLandmarks), which src/frontend computes itself: the backbone (crop -> mesh, face
# flag and the 48x48 feature map the refinement crops from), and the refinement (the three
# 16x16 feature crops -> lips, eye and iris points in crop units). TFLite tensor names:
# (path, sha256, [(ONNX file, graph inputs or None for the model's own, graph outputs)]).
ATTENTION = (
    "mediapipe/modules/face_landmark/face_landmark_with_attention.tflite",
    "e06a804e0144f9929eda782122916b35d60c697c3c9344013ca2bbe76a6ce2b4",
    [
        ("face_landmark_attention_mesh.onnx", None,
         ["output_mesh", "conv_faceflag", "p_re_lu_3"]),
        ("face_landmark_attention_refine.onnx",
         ["transform_tensor_bilinear_v2", "transform_tensor_bilinear_v2_1",
          "transform_tensor_bilinear_v2_2"],
         ["conv_lips", "conv_left_eye", "conv_left_iris", "conv_right_eye",
          "conv_right_iris"]),
    ],
)

OPSET = 13
TOLERANCE = 1e-4

OP_NAMES = {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}
NP_TYPES = {
    TensorType.FLOAT32: np.float32,
    TensorType.FLOAT16: np.float16,
    TensorType.INT32: np.int32,
    TensorType.INT64: np.int64,
    TensorType.UINT8: np.uint8,
    TensorType.INT8: np.int8,
}
# TFLite ActivationFunctionType
ACT_NONE, ACT_RELU, ACT_RELU_N1_TO_1, ACT_RELU6 = 0, 1, 2, 3
# TFLite Padding
PAD_SAME, PAD_VALID = 0, 1
# NHWC axis -> NCHW axis
NHWC_TO_NCHW_AXIS = [0, 2, 3, 1]


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def options(op, cls):
    table = op.BuiltinOptions()
    o = cls()
    if table is not None:
        o.Init(table.Bytes, table.Pos)
    return o


def densify(values, shape, sparsity):
    """Expands a TFLite sparse tensor (traversal order, block map, CSR dims) to dense; follows
    tensorflow/lite/kernels/internal/utils/sparsity_format_converter.cc (SparseToDense)."""
    rank = len(shape)
    order = [sparsity.TraversalOrder(i) for i in range(sparsity.TraversalOrderLength())]
    block_map = [sparsity.BlockMap(i) for i in range(sparsity.BlockMapLength())]
    levels = []
    for i in range(sparsity.DimMetadataLength()):
        d = sparsity.DimMetadata(i)
        if d.Format() == 0:  # DENSE
            levels.append(("dense", d.DenseSize(), None, None))
        else:
            seg, idx = (sparse_index_vector(d.ArraySegmentsType(), d.ArraySegments()),
                        sparse_index_vector(d.ArrayIndicesType(), d.ArrayIndices()))
            levels.append(("csr", None, seg, idx))
    block_size = [levels[rank + b][1] for b in range(len(block_map))]
    dense = np.zeros(int(np.prod(shape)), dtype=values.dtype)
    strides = [int(np.prod(shape[i + 1:])) for i in range(rank)]
    src = iter(values.tolist())
    indices = [0] * len(levels)

    def place():
        orig = [0] * rank
        for i in range(rank):
            orig[order[i]] = indices[i]
        for i in range(rank, len(levels)):
            b = order[i] - rank
            d = block_map[b]
            orig[d] = orig[d] * block_size[b] + indices[i]
        dense[sum(o * s for o, s in zip(orig, strides))] = next(src)

    def populate(level, prev):
        if level == len(levels):
            place()
            return
        kind, size, seg, idx = levels[level]
        if kind == "dense":
            for i in range(size):
                indices[level] = i
                populate(level + 1, prev * size + i)
        elif prev + 1 < len(seg):
            for i in range(seg[prev], seg[prev + 1]):
                indices[level] = idx[i]
                populate(level + 1, i)

    populate(0, 0)
    rest = list(src)
    if rest:
        raise ValueError(f"densify: {len(rest)} values left over")
    return dense.reshape(shape)


def sparse_index_vector(kind, table):
    from tflite.Int32Vector import Int32Vector
    from tflite.Uint16Vector import Uint16Vector
    from tflite.Uint8Vector import Uint8Vector

    cls = {1: Int32Vector, 2: Uint16Vector, 3: Uint8Vector}[kind]
    v = cls()
    v.Init(table.Bytes, table.Pos)
    return [int(x) for x in v.ValuesAsNumpy()]


# The custom ops' settings, read from the attention model, for src/frontend.
ATTENTION_PARAMS = "face_landmark_attention.json"


def attention_params(buf, crops):
    """For each feature crop the refinement takes (`crops`, in its input order): the settings
    of the Landmarks2TransformMatrix op that places it, and the factor the mesh is scaled by
    before it (mesh pixels to feature-map pixels)."""
    from flatbuffers import flexbuffers

    model = tflite.Model.GetRootAsModel(buf, 0)
    g = model.Subgraphs(0)
    producer = {}
    for k in range(g.OperatorsLength()):
        op = g.Operators(k)
        for j in range(op.OutputsLength()):
            producer[op.Outputs(j)] = op
    by_name = {g.Tensors(i).Name().decode(): i for i in range(g.TensorsLength())}

    def const_value(i):
        t = g.Tensors(i)
        b = model.Buffers(t.Buffer())
        if b is not None and b.DataLength() > 0:
            return np.frombuffer(b.DataAsNumpy().tobytes(), dtype=NP_TYPES[t.Type()])
        return const_value(producer[i].Inputs(0))  # behind a DEQUANTIZE

    def custom(op):
        oc = model.OperatorCodes(op.OpcodeIndex())
        return oc.CustomCode().decode() if oc.CustomCode() else None

    out = []
    for name in crops:
        bilinear = producer[by_name[name]]
        assert custom(bilinear) == "TransformTensorBilinear"
        size = flexbuffers.Loads(bytes(bilinear.CustomOptionsAsNumpy()))
        matrix = producer[bilinear.Inputs(1)]
        assert custom(matrix) == "Landmarks2TransformMatrix"
        o = flexbuffers.Loads(bytes(matrix.CustomOptionsAsNumpy()))
        mul = producer[matrix.Inputs(0)]
        assert OP_NAMES[max(model.OperatorCodes(mul.OpcodeIndex()).BuiltinCode(),
                            model.OperatorCodes(mul.OpcodeIndex()).DeprecatedBuiltinCode())] == "MUL"
        factor = float(const_value(mul.Inputs(1)).astype(np.float32)[0])
        out.append({
            "crop": name,
            "mesh_scale": factor,
            "left_rotation_idx": o["left_rotation_idx"],
            "right_rotation_idx": o["right_rotation_idx"],
            "target_rotation_radians": o["target_rotation_radians"],
            "subset_idxs": o["subset_idxs"],
            "output_width": o["output_width"],
            "output_height": o["output_height"],
            "scale_x": o["scale_x"],
            "scale_y": o["scale_y"],
            "crop_width": size["output_width"],
            "crop_height": size["output_height"],
        })
    return out


class Converter:
    """`inputs` / `outputs`: TFLite tensor names to take as the graph's inputs (4-D, NCHW) and
    outputs instead of the model's own; ops that do not depend on the inputs alone (and the
    custom ops) are then left out."""

    def __init__(self, buf, inputs=None, outputs=None):
        self.cut_inputs = inputs
        self.cut_outputs = outputs
        self.model = tflite.Model.GetRootAsModel(buf, 0)
        if self.model.SubgraphsLength() != 1:
            raise ValueError("expected one subgraph")
        self.g = self.model.Subgraphs(0)
        self.nodes = []
        self.inits = []
        # tflite tensor index -> ("const", np.ndarray in TFLite layout) or
        # ("act", onnx name, layout) with layout "nchw" (a 4-D NHWC tensor stored as NCHW)
        # or "plain" (same shape as in TFLite)
        self.values = {}
        self.counter = 0

    def fresh(self, base):
        self.counter += 1
        return f"{base}__{self.counter}"

    def tensor(self, i):
        return self.g.Tensors(i)

    def tname(self, i):
        return self.tensor(i).Name().decode()

    def shape(self, i):
        return [int(x) for x in self.tensor(i).ShapeAsNumpy()]

    def buffer_data(self, i):
        t = self.tensor(i)
        b = self.model.Buffers(t.Buffer())
        if b is None or b.DataLength() == 0:
            return None
        raw = b.DataAsNumpy().tobytes()
        return np.frombuffer(raw, dtype=NP_TYPES[t.Type()]).copy()

    def const(self, i):
        v = self.values.get(i)
        if v is None:
            data = self.buffer_data(i)
            if data is None:
                raise ValueError(f"tensor {self.tname(i)} is neither computed nor constant")
            if self.tensor(i).Sparsity() is None:
                data = data.reshape(self.shape(i))
            v = ("const", data)
            self.values[i] = v
        if v[0] != "const":
            raise ValueError(f"tensor {self.tname(i)} is not constant")
        return v[1]

    def is_const(self, i):
        v = self.values.get(i)
        if v is not None:
            return v[0] == "const"
        return self.buffer_data(i) is not None

    def act(self, i):
        v = self.values[i]
        if v[0] != "act":
            raise ValueError(f"tensor {self.tname(i)} is not an activation")
        return v[1], v[2]

    def init(self, base, array):
        name = self.fresh(base)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def node(self, op, inputs, base, **attrs):
        out = self.fresh(base)
        self.nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    def activation(self, x, fused, base):
        if fused == ACT_NONE:
            return x
        if fused == ACT_RELU:
            return self.node("Relu", [x], base + "_relu")
        if fused == ACT_RELU6:
            return self.node("Clip", [x, self.init("zero", np.float32(0)),
                                      self.init("six", np.float32(6))], base + "_relu6")
        if fused == ACT_RELU_N1_TO_1:
            return self.node("Clip", [x, self.init("m1", np.float32(-1)),
                                      self.init("p1", np.float32(1))], base + "_relun1")
        raise ValueError(f"fused activation {fused}")

    @staticmethod
    def same_pads(in_hw, k_hw, s_hw, d_hw, padding):
        if padding == PAD_VALID:
            return [0, 0, 0, 0]
        begin, end = [], []
        for n, k, s, d in zip(in_hw, k_hw, s_hw, d_hw):
            out = (n + s - 1) // s
            total = max((out - 1) * s + (k - 1) * d + 1 - n, 0)
            begin.append(total // 2)
            end.append(total - total // 2)
        return begin + end

    def tensor_index(self, name):
        for i in range(self.g.TensorsLength()):
            if self.tname(i) == name:
                return i
        raise ValueError(f"no tensor {name}")

    def available(self, op):
        """Whether every input of `op` is computed or constant (for a cut graph)."""
        for j in range(op.InputsLength()):
            i = op.Inputs(j)
            if i >= 0 and i not in self.values and not self.is_const(i):
                return False
        oc = self.model.OperatorCodes(op.OpcodeIndex())
        return max(oc.BuiltinCode(), oc.DeprecatedBuiltinCode()) != BuiltinOperator.CUSTOM

    def convert(self):
        g = self.g
        inputs, outputs = [], []
        if self.cut_inputs is None:
            in_ids = [g.Inputs(k) for k in range(g.InputsLength())]
        else:
            in_ids = [self.tensor_index(n) for n in self.cut_inputs]
        for i in in_ids:
            n, h, w, c = self.shape(i)
            name = self.tname(i)
            inputs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, [n, c, h, w]))
            self.values[i] = ("act", name, "nchw")
        if self.cut_outputs is None:
            out_ids = [g.Outputs(k) for k in range(g.OutputsLength())]
        else:
            out_ids = [self.tensor_index(n) for n in self.cut_outputs]
        # A cut graph keeps the ops its outputs depend on, and only those.
        needed = set(out_ids)
        keep = [True] * g.OperatorsLength()
        if self.cut_outputs is not None:
            for k in reversed(range(g.OperatorsLength())):
                op = g.Operators(k)
                outs = {op.Outputs(j) for j in range(op.OutputsLength())}
                keep[k] = bool(outs & needed)
                if keep[k]:
                    needed |= {op.Inputs(j) for j in range(op.InputsLength())}
        for k in range(g.OperatorsLength()):
            op = g.Operators(k)
            cut = self.cut_inputs is not None or self.cut_outputs is not None
            if keep[k] and (not cut or self.available(op)):
                self.op(op)
        for i in out_ids:
            x, layout = self.act(i)
            want = self.tname(i)
            if layout == "nchw":
                x = self.node("Transpose", [x], want + "_nhwc", perm=[0, 2, 3, 1])
            self.nodes.append(helper.make_node("Identity", [x], [want], name=want))
            outputs.append(helper.make_tensor_value_info(want, TensorProto.FLOAT, self.shape(i)))
        graph = helper.make_graph(self.nodes, "mediapipe", inputs, outputs, self.inits)
        model = helper.make_model(
            graph,
            opset_imports=[helper.make_opsetid("", OPSET)],
            producer_name="facetrack scripts/convert-mediapipe.py",
            producer_version="1",
        )
        model.ir_version = 8
        onnx.checker.check_model(model)
        return model

    def op(self, op):
        oc = self.model.OperatorCodes(op.OpcodeIndex())
        code = max(oc.BuiltinCode(), oc.DeprecatedBuiltinCode())
        kind = OP_NAMES.get(code, str(code))
        ins = [op.Inputs(j) for j in range(op.InputsLength())]
        outs = [op.Outputs(j) for j in range(op.OutputsLength())]
        out = outs[0]
        base = self.tname(out).replace("/", "_").replace(";", "_")[:60]

        if kind == "DEQUANTIZE":
            src = ins[0]
            data = self.const(src)
            if self.tensor(src).Sparsity() is not None:
                raise ValueError("DEQUANTIZE of a sparse tensor")
            if data.dtype != np.float16:
                raise ValueError(f"DEQUANTIZE of {data.dtype}")
            self.values[out] = ("const", data.astype(np.float32))
        elif kind == "DENSIFY":
            src = ins[0]
            t = self.tensor(src)
            data = self.buffer_data(src)
            dense = densify(data, self.shape(out), t.Sparsity())
            self.values[out] = ("const", dense)
        elif kind in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            x, layout = self.act(ins[0])
            assert layout == "nchw"
            w = self.const(ins[1]).astype(np.float32)
            b = self.const(ins[2]).astype(np.float32) if len(ins) > 2 and ins[2] >= 0 else None
            _, h, wd, c = self.shape(ins[0])
            if kind == "CONV_2D":
                o = options(op, tflite.Conv2DOptions)
                weight = w.transpose(0, 3, 1, 2)  # OHWI -> OIHW
                group = 1
            else:
                o = options(op, tflite.DepthwiseConv2DOptions)
                weight = w.transpose(3, 0, 1, 2)  # 1HW(C*M) -> (C*M)1HW
                group = c
            kh, kw = weight.shape[2], weight.shape[3]
            strides = [o.StrideH(), o.StrideW()]
            dil = [o.DilationHFactor(), o.DilationWFactor()]
            pads = self.same_pads([h, wd], [kh, kw], strides, dil, o.Padding())
            args = [x, self.init(base + "_w", weight)]
            if b is not None:
                args.append(self.init(base + "_b", b))
            y = self.node("Conv", args, base, kernel_shape=[kh, kw], strides=strides,
                          dilations=dil, pads=pads, group=group)
            y = self.activation(y, o.FusedActivationFunction(), base)
            self.values[out] = ("act", y, "nchw")
        elif kind == "ADD":
            o = options(op, tflite.AddOptions)
            a, la = self.act(ins[0])
            b, lb = self.act(ins[1])
            assert la == lb
            y = self.node("Add", [a, b], base)
            y = self.activation(y, o.FusedActivationFunction(), base)
            self.values[out] = ("act", y, la)
        elif kind == "RELU":
            x, layout = self.act(ins[0])
            self.values[out] = ("act", self.node("Relu", [x], base), layout)
        elif kind == "PRELU":
            x, layout = self.act(ins[0])
            assert layout == "nchw"
            alpha = self.const(ins[1]).astype(np.float32)
            alpha = alpha.reshape([1] * (4 - alpha.ndim) + list(alpha.shape))
            alpha = alpha.transpose(0, 3, 1, 2)  # [1, C, 1, 1] (or broadcastable)
            # relu(x) + alpha * min(x, 0): PRelu's value exactly, in ops that tract runs as
            # vectorised kernels (its PRelu is a compare and a select, 2-3 times slower here).
            # The constants have x's rank: tract gives a constant that it has to broadcast up a
            # rank strides that it then takes for a strided view, and evaluates the product
            # element by element (the network took 1.5 times as long).
            pos = self.node("Relu", [x], base + "_pos")
            neg = self.node("Min", [x, self.init(base + "_zero", np.zeros((1, 1, 1, 1), np.float32))],
                            base + "_neg")
            scaled = self.node("Mul", [neg, self.init(base + "_alpha", alpha)], base + "_scaled")
            y = self.node("Add", [pos, scaled], base)
            self.values[out] = ("act", y, layout)
        elif kind == "MAX_POOL_2D":
            o = options(op, tflite.Pool2DOptions)
            x, layout = self.act(ins[0])
            assert layout == "nchw"
            _, h, wd, _ = self.shape(ins[0])
            k = [o.FilterHeight(), o.FilterWidth()]
            s = [o.StrideH(), o.StrideW()]
            pads = self.same_pads([h, wd], k, s, [1, 1], o.Padding())
            y = self.node("MaxPool", [x], base, kernel_shape=k, strides=s, pads=pads)
            y = self.activation(y, o.FusedActivationFunction(), base)
            self.values[out] = ("act", y, "nchw")
        elif kind == "PAD":
            x, layout = self.act(ins[0])
            p = self.const(ins[1]).astype(np.int64).reshape(-1, 2)
            if layout == "nchw":
                p = p[[0, 3, 1, 2]]
            pads = np.concatenate([p[:, 0], p[:, 1]]).astype(np.int64)
            y = self.node("Pad", [x, self.init(base + "_pads", pads)], base, mode="constant")
            self.values[out] = ("act", y, layout)
        elif kind == "RESHAPE":
            x, layout = self.act(ins[0])
            if layout == "nchw":
                x = self.node("Transpose", [x], base + "_nhwc", perm=[0, 2, 3, 1])
            shape = np.array(self.shape(out), dtype=np.int64)
            y = self.node("Reshape", [x, self.init(base + "_shape", shape)], base)
            self.values[out] = ("act", y, "plain")
        elif kind == "CONCATENATION":
            o = options(op, tflite.ConcatenationOptions)
            xs = [self.act(i) for i in ins]
            layouts = {la for _, la in xs}
            assert len(layouts) == 1
            layout = layouts.pop()
            rank = len(self.shape(out))
            axis = o.Axis() % rank
            if layout == "nchw":
                axis = NHWC_TO_NCHW_AXIS[axis]
            y = self.node("Concat", [x for x, _ in xs], base, axis=axis)
            y = self.activation(y, o.FusedActivationFunction(), base)
            self.values[out] = ("act", y, layout)
        elif kind == "RESIZE_BILINEAR":
            o = options(op, tflite.ResizeBilinearOptions)
            x, layout = self.act(ins[0])
            assert layout == "nchw"
            n, _, _, c = self.shape(ins[0])
            oh, ow = (int(v) for v in self.const(ins[1]))
            if o.AlignCorners():
                mode = "align_corners"
            elif o.HalfPixelCenters():
                mode = "half_pixel"
            else:
                mode = "asymmetric"
            sizes = np.array([n, c, oh, ow], dtype=np.int64)
            y = self.node("Resize", [x, "", "", self.init(base + "_sizes", sizes)], base,
                          mode="linear", coordinate_transformation_mode=mode)
            self.values[out] = ("act", y, "nchw")
        elif kind == "DEPTH_TO_SPACE":
            o = options(op, tflite.DepthToSpaceOptions)
            x, layout = self.act(ins[0])
            assert layout == "nchw"
            y = self.node("DepthToSpace", [x], base, blocksize=o.BlockSize(), mode="DCR")
            self.values[out] = ("act", y, "nchw")
        elif kind == "LOGISTIC":
            x, layout = self.act(ins[0])
            self.values[out] = ("act", self.node("Sigmoid", [x], base), layout)
        else:
            raise ValueError(f"unsupported TFLite op {kind}")


def get_wheel(args):
    if args.wheel:
        path = args.wheel
    else:
        os.makedirs(args.download_dir, exist_ok=True)
        path = os.path.join(args.download_dir, WHEEL)
        if not os.path.exists(path):
            subprocess.run(
                [sys.executable, "-m", "pip", "download", "mediapipe==0.10.21", "--no-deps",
                 "--only-binary=:all:", "--python-version", "3.11", "--implementation", "cp",
                 "--platform", "manylinux_2_28_x86_64", "-d", args.download_dir],
                check=True,
            )
    digest = sha256(path)
    if digest != WHEEL_SHA256:
        sys.exit(f"{path}: sha256 {digest}, expected {WHEEL_SHA256} ({WHEEL})")
    print(f"wheel {os.path.basename(path)} sha256 {digest}")
    return path


def verify(tfl_bytes, onnx_path, seed):
    from ai_edge_litert.interpreter import Interpreter
    import onnxruntime as ort

    interp = Interpreter(model_content=tfl_bytes, num_threads=1)
    interp.allocate_tensors()
    ins = interp.get_input_details()
    outs = interp.get_output_details()
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, opts, providers=["CPUExecutionProvider"])
    onnx_in = sess.get_inputs()[0].name
    onnx_outs = [o.name for o in sess.get_outputs()]
    rng = np.random.default_rng(seed)
    worst = {}
    for trial in range(4):
        shape = ins[0]["shape"]
        # [-1, 1] (detectors) and [0, 1] (landmarks) are both inside this range
        x = rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)
        interp.set_tensor(ins[0]["index"], x)
        interp.invoke()
        ref = {o["name"]: interp.get_tensor(o["index"]) for o in outs}
        got = sess.run(onnx_outs, {onnx_in: x.transpose(0, 3, 1, 2).copy()})
        for name, y in zip(onnx_outs, got):
            r = ref[name]
            if r.shape != y.shape:
                raise ValueError(f"{name}: shape {y.shape}, reference {r.shape}")
            d = float(np.max(np.abs(r - y)))
            scale = float(np.max(np.abs(r)))
            worst[name] = max(worst.get(name, (0.0, 0.0)), (d, scale))
    return worst


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--out", default=os.path.join(here, "..", "models", "frontend"))
    ap.add_argument("--wheel", help="the mediapipe 0.10.21 wheel, if already downloaded")
    ap.add_argument("--download-dir", default=os.path.join(tempfile.gettempdir(),
                                                           "facetrack-mediapipe-wheel"))
    ap.add_argument("--no-verify", action="store_true",
                    help="skip the comparison with the TFLite reference")
    args = ap.parse_args()

    wheel = get_wheel(args)
    os.makedirs(args.out, exist_ok=True)
    failed = False
    with zipfile.ZipFile(wheel) as z:
        for member, want_sha, onnx_name in MODELS:
            buf = z.read(member)
            digest = hashlib.sha256(buf).hexdigest()
            if digest != want_sha:
                sys.exit(f"{member}: sha256 {digest}, expected {want_sha}")
            model = Converter(buf).convert()
            path = os.path.join(args.out, onnx_name)
            with open(path, "wb") as f:
                f.write(model.SerializeToString())
            print(f"{member}\n  tflite sha256 {digest} ({len(buf)} bytes)")
            print(f"  -> {onnx_name} sha256 {sha256(path)} ({os.path.getsize(path)} bytes)")
            if not args.no_verify:
                for name, (d, scale) in verify(buf, path, seed=20250131).items():
                    print(f"  {name}: max |onnx - tflite| = {d:.3g} (max |tflite| = {scale:.3g})")
                    if not d <= TOLERANCE * max(1.0, scale):
                        failed = True
        member, want_sha, parts = ATTENTION
        buf = z.read(member)
        digest = hashlib.sha256(buf).hexdigest()
        if digest != want_sha:
            sys.exit(f"{member}: sha256 {digest}, expected {want_sha}")
        print(f"{member}\n  tflite sha256 {digest} ({len(buf)} bytes)")
        for onnx_name, ins, outs in parts:
            model = Converter(buf, ins, outs).convert()
            path = os.path.join(args.out, onnx_name)
            with open(path, "wb") as f:
                f.write(model.SerializeToString())
            print(f"  -> {onnx_name} sha256 {sha256(path)} ({os.path.getsize(path)} bytes)")
        path = os.path.join(args.out, ATTENTION_PARAMS)
        with open(path, "w") as f:
            json.dump(attention_params(buf, parts[1][1]), f, indent=1, sort_keys=True)
            f.write("\n")
        print(f"  -> {ATTENTION_PARAMS} sha256 {sha256(path)}")
        # The TFLite reference interpreter has no MediaPipe custom ops, so these parts are not
        # compared with it here; src/frontend's tests compare the whole with MediaPipe's points.
    if failed:
        sys.exit("the ONNX outputs differ from the TFLite reference beyond the tolerance")


if __name__ == "__main__":
    main()
