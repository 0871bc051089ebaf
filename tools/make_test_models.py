#!/usr/bin/env python3
"""Writes the ONNX test models of covis-inference (contract: docs/models.md).

Uses only onnx and numpy (pinned by tools/setup-inference.sh); weights are seeded random, so
every run writes the same files. Models, all with a dynamic batch axis:

  pose_upstream_f32.onnx, pose_upstream_f16.onnx
      f_pose with upstream's architecture (8-stage pyramid transformer, described in
      docs/models.md), x_i/x_j [B,128,24] f32 or f16 -> raw [B,17] f32.
      The f16 variant takes f16 inputs (the wire format) and computes in f32.
  pose_tiny.onnx        a 2-stage pyramid, same contract, for fast tests (also _f16: f16 inputs,
                        and _batch2: the same weights with the batch axis fixed at 2)
  oracle_f16.onnx, oracle_f32.onnx
      exact relative pose from poses encoded in the embeddings (encoding below)
  oracle_upstream.onnx, oracle_upstream_adapted.onnx
      the oracle in upstream's training convention, raw and through the export adapter
  pose_slow.onnx        tiny pose plus a Loop of MatMuls: takes a few hundred ms per run
  pose_failing.onnx     tiny pose that fails at run time when x_i[b,0,0] > 100 for any b
  enc_tiny.onnx         image [B,3,224,224] -> [B,128,24]
  bev_tiny.onnx         x_i, x_j, raw [B,17] -> [B,384]
  bevdec_tiny.onnx      [B,384] -> [B,1,60,60]
  bev_slow.onnx         tiny bev plus the slow Loop of pose_slow.onnx
  bev_upstream.onnx     bev at upstream's sizes (f_pose again, then a second f_pose pyramid to 384),
                        f16 inputs: for the BEV benchmark
  bev_oracle.onnx, bevdec_oracle.onnx
      the oracle BEV pair: paints the view points encoded in x_j (rows 1.., below) into a coarse
      occupancy grid in x_i's frame through raw's relative pose; bevdec upsamples it to 60 x 60
  matmul_peak.onnx      one large MatMul, for the machine's attainable FLOP rate
  contract/*.onnx       deliberately wrong pose models for the contract-check tests

Oracle encoding (kept in sync with inference/src/oracle.rs): a robot's planar pose
(x, z, heading) in the world frame (Habitat: Y up, camera along -Z; heading = rotation about +Y,
radians) sits in token 0, features 0..9 of its embedding, each value as the sum of three f16
terms (hi + mid + lo, each the f16 rounding of what is left), in the order
x_hi x_mid x_lo z_hi z_mid z_lo h_hi h_mid h_lo. Every other feature is ignored.
The oracle outputs raw[0:3] = p_ij = R_i^-1 (p_j - p_i), raw[6:16] = the lower triangle of
I - q q^T (q = XYZW quaternion of R_ij = R_i^-1 R_j, column by column), raw[3:6] = log pos_var,
raw[16] = log rot_var with
  sigma_pos = 0.05 + 0.02 d, sigma_rot = 0.01 + 0.002 d  (d = |p_ij| in metres),
  var = sigma^2 * (1 + 99 (1 - overlap)),  overlap = clip((cos(dheading) + 0.5) / 1.5, 0, 1),
so the variance grows with distance and is 100 times larger once the two 120-degree fields of
view share no direction (|dheading| >= 120 degrees).

Oracle view encoding (kept in sync with inference/src/oracle.rs): rows 1..S of an embedding hold
what the robot's camera sees, as points (x, z) in its own frame (metres, f16 values), F // 2
points per row, point k of a row in features 2k, 2k+1; unused points sit at (1000, 1000), outside
every grid. bev_oracle moves each point of x_j into x_i's frame with the relative pose in raw
(position raw[0], raw[2]; cos = raw[10] - raw[15], sin = -2 raw[12], the oracle's rotation; all
zeros, the self loop, is the identity), and marks the coarse cell it falls in: 20 x 20 cells of
0.3 m over [-3, 3) m in x (columns) and z (rows), the 2 x 2 cells at each corner left out, which
leaves the 384 features in row-major order. A feature is 1 where any point fell, else 0, so the
worker's sum over neighbours counts the robots that saw the cell. bevdec_oracle gives each of the
60 x 60 cells of 0.1 m the count of its coarse cell (3 x 3 fine cells each), as the logit
10 count - 5: occupied (> 0) where any robot saw something.
"""
import argparse
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper as oh, numpy_helper as nh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import covis_convention  # noqa: E402
import onnx_flops  # noqa: E402

OPSET = 20
IR_VERSION = 10
S, F = 128, 24
RAW = 17
BEV_DIM = 384
BEV_CELLS = 60
ORACLE_COARSE = 20        # coarse cells per side, 0.3 m each
UPSTREAM_WIDTHS = (24, 96, 144, 192, 240, 288, 336, 384)
UPSTREAM_TOKENS = (256, 256, 256, 256, 256, 176, 96, 8)
UPSTREAM_HEADS = 12
FAIL_THRESHOLD = 100.0

DTYPES = {"f32": TensorProto.FLOAT, "f16": TensorProto.FLOAT16, "f64": TensorProto.DOUBLE}


class Graph:
    """A small ONNX graph builder with seeded weights."""

    def __init__(self, seed):
        self.nodes, self.inits = [], []
        self.inputs, self.outputs = [], []
        self.count = 0
        self.rng = np.random.default_rng(seed)

    def _name(self, prefix):
        self.count += 1
        return f"{prefix}_{self.count}"

    def input(self, name, dtype, shape):
        self.inputs.append(oh.make_tensor_value_info(name, dtype, shape))
        return name

    def output(self, value, name, dtype, shape):
        self.nodes.append(oh.make_node("Identity", [value], [name]))
        self.outputs.append(oh.make_tensor_value_info(name, dtype, shape))

    def const(self, array, prefix="c"):
        name = self._name(prefix)
        self.inits.append(nh.from_array(np.asarray(array), name))
        return name

    def f(self, value):
        return self.const(np.array(value, dtype=np.float32))

    def i64(self, values):
        return self.const(np.array(values, dtype=np.int64))

    def op(self, op_type, inputs, n_out=1, **attrs):
        outs = [self._name(op_type.lower()) for _ in range(n_out)]
        self.nodes.append(oh.make_node(op_type, inputs, outs, **attrs))
        return outs[0] if n_out == 1 else outs

    def to_f32(self, x, dtype):
        return x if dtype == TensorProto.FLOAT else self.op("Cast", [x], to=TensorProto.FLOAT)

    def linear(self, x, d_in, d_out, std=None):
        std = 1.0 / np.sqrt(d_in) if std is None else std
        w = self.const(self.rng.normal(0.0, std, (d_in, d_out)).astype(np.float32), "w")
        b = self.const(np.zeros(d_out, dtype=np.float32), "b")
        return self.op("Add", [self.op("MatMul", [x, w]), b])

    def layer_norm(self, x, width, eps):
        scale = self.const(np.ones(width, dtype=np.float32), "ln_scale")
        bias = self.const(np.zeros(width, dtype=np.float32), "ln_bias")
        return self.op("LayerNormalization", [x, scale, bias], axis=-1, epsilon=eps)

    def model(self, doc, metadata=None):
        graph = oh.make_graph(self.nodes, "covis_test_model", self.inputs, self.outputs, self.inits)
        model = oh.make_model(graph, opset_imports=[oh.make_opsetid("", OPSET)], ir_version=IR_VERSION)
        model.doc_string = doc
        model.producer_name = "covis tools/make_test_models.py"
        for k, v in (metadata or {}).items():
            model.metadata_props.add(key=k, value=str(v))
        onnx.checker.check_model(model, full_check=True)
        return model


def pose_inputs(g, dtype, s=S, f=F, batch="batch"):
    xi = g.input("x_i", dtype, [batch, s, f])
    xj = g.input("x_j", dtype, [batch, s, f])
    return g.to_f32(xi, dtype), g.to_f32(xj, dtype)


def transformer_block(g, x, width, heads):
    """Pre-norm block: x + Attn(LN(x)), then x + MLP(LN(x)); MLP ratio 4, GELU."""
    d = width // heads
    h = g.layer_norm(x, width, 1e-5)
    qkv = g.linear(h, width, 3 * width, std=0.02)
    qkv = g.op("Reshape", [qkv, g.i64([0, 0, 3, heads, d])])
    qkv = g.op("Transpose", [qkv], perm=[2, 0, 3, 1, 4])  # [3, B, heads, n, d]
    q, k, v = (g.op("Squeeze", [t, g.i64([0])]) for t in g.op("Split", [qkv], n_out=3, axis=0, num_outputs=3))
    att = g.op("MatMul", [q, g.op("Transpose", [k], perm=[0, 1, 3, 2])])
    att = g.op("Softmax", [g.op("Mul", [att, g.f(1.0 / np.sqrt(d))])], axis=-1)
    o = g.op("Transpose", [g.op("MatMul", [att, v])], perm=[0, 2, 1, 3])
    o = g.linear(g.op("Reshape", [o, g.i64([0, 0, width])]), width, width, std=0.02)
    x = g.op("Add", [x, o])
    h = g.linear(g.layer_norm(x, width, 1e-5), width, 4 * width, std=0.02)
    h = g.linear(g.op("Gelu", [h]), 4 * width, width, std=0.02)
    return g.op("Add", [x, h])


def pyramid_pose(g, xi, xj, widths, tokens, heads, s=S, f=F, extra_embedding=None):
    """f_pose: concat along the sequence, position embedding, pyramid, token 0, LeakyReLU, Linear."""
    t0, width = pyramid_token0(g, xi, xj, widths, tokens, heads, s, f, extra_embedding)
    return g.linear(g.op("LeakyRelu", [t0], alpha=0.01), width, RAW)


def pyramid_token0(g, xi, xj, widths, tokens, heads, s=S, f=F, extra_embedding=None):
    """The pyramid of f_pose up to token 0 of its last stage ([B, widths[-1]]); `extra_embedding`
    ([B, 1, F]) is added to every token with the position embedding."""
    x = g.op("Concat", [xi, xj], axis=1)  # [B, 2S, F]
    x = g.op("Add", [x, g.const(g.rng.normal(0.0, 0.02, (1, 2 * s, f)).astype(np.float32), "pos_emb")])
    if extra_embedding is not None:
        x = g.op("Add", [x, extra_embedding])
    width, n = f, 2 * s
    for w, keep in zip(widths, tokens):
        if keep < n:
            x = g.op("Slice", [x, g.i64([0]), g.i64([keep]), g.i64([1])])
            n = keep
        if w != width:
            x = g.linear(x, width, w)
            width = w
        x = g.layer_norm(transformer_block(g, x, width, heads), width, 1e-6)
    return g.op("Gather", [x, g.const(np.array(0, dtype=np.int64))], axis=1), width  # [B, width]


def raw_output(g, raw, batch="batch"):
    g.output(raw, "raw", TensorProto.FLOAT, [batch, RAW])


def make_pose(dtype, widths, tokens, heads, seed, doc, extra=None, batch="batch"):
    g = Graph(seed)
    xi, xj = pose_inputs(g, dtype, batch=batch)
    raw = pyramid_pose(g, xi, xj, widths, tokens, heads)
    if extra is not None:
        raw = extra(g, xi, raw)
    raw_output(g, raw, batch)
    return g.model(doc)


def slow_extra(iterations):
    """Adds a Loop of 128x128 MatMuls whose result is multiplied by 0 into raw."""

    def extra(g, xi, raw):
        body_nodes = [
            oh.make_node("Identity", ["cond_in"], ["cond_out"]),
            oh.make_node("MatMul", ["v_in", "loop_w"], ["mm"]),
            # The bias keeps the state away from denormals, which would make the time erratic.
            oh.make_node("Add", ["mm", "loop_b"], ["mmb"]),
            oh.make_node("Tanh", ["mmb"], ["v_out"]),
        ]
        w = np.random.default_rng(7).normal(0.0, 1.0 / np.sqrt(128), (128, 128)).astype(np.float32)
        body = oh.make_graph(
            body_nodes,
            "slow_body",
            [
                oh.make_tensor_value_info("i", TensorProto.INT64, []),
                oh.make_tensor_value_info("cond_in", TensorProto.BOOL, []),
                oh.make_tensor_value_info("v_in", TensorProto.FLOAT, [128, 128]),
            ],
            [
                oh.make_tensor_value_info("cond_out", TensorProto.BOOL, []),
                oh.make_tensor_value_info("v_out", TensorProto.FLOAT, [128, 128]),
            ],
            [nh.from_array(w, "loop_w"), nh.from_array(np.full(128, 0.5, np.float32), "loop_b")],
        )
        # The loop state depends on the input, so it cannot be folded away at load time.
        v0 = g.op("Add", [g.const(np.zeros((128, 128), np.float32)), g.op("ReduceMean", [xi], keepdims=0)])
        trip = g.const(np.array(iterations, dtype=np.int64))
        cond = g.const(np.array(True))
        v = g.op("Loop", [trip, cond, v0], body=body)
        zero = g.op("Mul", [g.op("ReduceSum", [v], keepdims=0), g.f(0.0)])
        return g.op("Add", [raw, zero])

    return extra


def failing_extra(g, xi, raw):
    """raw unchanged, unless some x_i[b,0,0] > FAIL_THRESHOLD: then a Gather index runs out of range."""
    first = g.op("Slice", [xi, g.i64([0, 0]), g.i64([1, 1]), g.i64([1, 2])])
    bad = g.op("Cast", [g.op("Greater", [g.op("ReduceMax", [first], keepdims=0), g.f(FAIL_THRESHOLD)])],
               to=TensorProto.INT64)
    idx = g.op("Add", [g.i64(list(range(RAW))), g.op("Mul", [bad, g.const(np.array(1000, dtype=np.int64))])])
    return g.op("Gather", [raw, idx], axis=1)


def make_oracle(dtype, convention="covis"):
    """The oracle in one of three conventions, from the same planar-pose primitives:
    covis             pose(x_i, x_j) = (R_i^-1 (p_j - p_i), R_i^-1 R_j)
    upstream          upstream's training labels for msg(x_i = sink a, x_j = source b):
                      (R_b^-1 (p_b - p_a), R_b R_a^-1), written straight from train/train.py
    upstream_adapted  covis inputs fed to the upstream-convention oracle through the adapter of
                      tools/covis_convention.py (arguments swapped, raw multiplied by the sign
                      vector), as tools/export_upstream_onnx.py wraps the real model
    """
    g = Graph(0)
    xi, xj = pose_inputs(g, dtype)

    def planar(x):
        enc = g.op("Slice", [x, g.i64([0, 0]), g.i64([1, 9]), g.i64([1, 2])])  # [B,1,9]
        pose = g.op("ReduceSum", [g.op("Reshape", [enc, g.i64([-1, 3, 3])]), g.i64([2])], keepdims=0)
        return [g.op("Gather", [pose, g.const(np.array(k, dtype=np.int64))], axis=1) for k in range(3)]

    first, second = planar(xi), planar(xj)
    if convention == "covis":
        frame, to, frm, plus, minus = first, second, first, second, first
    elif convention == "upstream":
        frame, to, frm, plus, minus = second, second, first, second, first
    elif convention == "upstream_adapted":
        # upstream(a = x_j, b = x_i): the sink is the peer, the source is the own robot.
        a, b = second, first
        frame, to, frm, plus, minus = b, b, a, b, a
    else:
        raise ValueError(convention)
    raw = oracle_raw(g, frame, to, frm, plus, minus)
    if convention == "upstream_adapted":
        raw = g.op("Mul", [raw, g.const(np.array(covis_convention.UPSTREAM_TO_COVIS_RAW_SIGN, np.float32))])
    raw_output(g, raw)
    return g.model(f"oracle relative-pose model, {convention} convention; encoding in docs/models.md")


def oracle_raw(g, frame, to, frm, plus, minus):
    """17 raw outputs for position R_frame^-1 (p_to - p_from) and rotation about +Y by
    heading_plus - heading_minus, with the documented uncertainty."""
    mul, add, sub = (lambda a, b: g.op("Mul", [a, b])), (lambda a, b: g.op("Add", [a, b])), \
        (lambda a, b: g.op("Sub", [a, b]))
    dx, dz = sub(to[0], frm[0]), sub(to[1], frm[1])
    c, s = g.op("Cos", [frame[2]]), g.op("Sin", [frame[2]])
    # R_y(h)^-1 d, with R_y(h) = [[c, 0, s], [0, 1, 0], [-s, 0, c]].
    px = sub(mul(c, dx), mul(s, dz))
    pz = add(mul(s, dx), mul(c, dz))
    zero = mul(px, g.f(0.0))
    one = add(zero, g.f(1.0))
    dh = sub(plus[2], minus[2])
    cd, sd = g.op("Cos", [dh]), g.op("Sin", [dh])
    # q = (0, sin(dh/2), 0, cos(dh/2)); I - q q^T has (1+cos)/2 at [1,1], -sin/2 at [3,1], (1-cos)/2 at [3,3].
    a11 = mul(add(one, cd), g.f(0.5))
    a31 = mul(sd, g.f(-0.5))
    a33 = mul(sub(one, cd), g.f(0.5))
    dist = g.op("Sqrt", [add(mul(px, px), mul(pz, pz))])
    overlap = g.op("Clip", [mul(add(cd, g.f(0.5)), g.f(1.0 / 1.5)), g.f(0.0), g.f(1.0)])
    growth = add(g.f(1.0), mul(g.f(99.0), sub(g.f(1.0), overlap)))
    sig_p = add(g.f(0.05), mul(dist, g.f(0.02)))
    sig_r = add(g.f(0.01), mul(dist, g.f(0.002)))
    log_pv = g.op("Log", [mul(mul(sig_p, sig_p), growth)])
    log_rv = g.op("Log", [mul(mul(sig_r, sig_r), growth)])
    cols = [px, zero, pz, log_pv, log_pv, log_pv, one, zero, zero, zero, a11, zero, a31, one, zero, a33, log_rv]
    return g.op("Concat", [g.op("Unsqueeze", [col, g.i64([1])]) for col in cols], axis=1)


def make_enc():
    g = Graph(3)
    img = g.input("image", TensorProto.FLOAT, ["batch", 3, 224, 224])
    pooled = g.op("AveragePool", [img], kernel_shape=[14, 14], strides=[14, 14])  # [B,3,16,16]
    tokens = g.op("Reshape", [pooled, g.i64([-1, S, 3 * 16 * 16 // S])])
    g.output(g.linear(tokens, 3 * 16 * 16 // S, F), "embedding", TensorProto.FLOAT, ["batch", S, F])
    return g.model("tiny enc: image -> embedding")


def make_bev(extra=None, doc="tiny bev: (x_i, x_j, raw) -> per-neighbour BEV feature"):
    g = Graph(4)
    xi, xj = pose_inputs(g, TensorProto.FLOAT)
    raw = g.input("raw", TensorProto.FLOAT, ["batch", RAW])
    feats = g.op("Concat", [g.op("ReduceMean", [xi, g.i64([1])], keepdims=0),
                            g.op("ReduceMean", [xj, g.i64([1])], keepdims=0), raw], axis=1)
    bev = g.op("Tanh", [g.linear(feats, 2 * F + RAW, BEV_DIM)])
    if extra is not None:
        bev = extra(g, xi, bev)
    g.output(bev, "bev", TensorProto.FLOAT, ["batch", BEV_DIM])
    return g.model(doc)


def make_bev_upstream():
    """bev at upstream's sizes, as tools/export_upstream_onnx.py exports it: f_pose once more
    (upstream's edge attribute msg(own, peer)), its raw embedded and added to every token, then
    a second pyramid of f_pose's architecture whose token 0 (width 384) is the BEV feature."""
    g = Graph(10)
    xi, xj = pose_inputs(g, TensorProto.FLOAT16)
    g.input("raw", TensorProto.FLOAT, ["batch", RAW])  # replaced by the recomputed edge attribute
    edge = pyramid_pose(g, xi, xj, UPSTREAM_WIDTHS, UPSTREAM_TOKENS, UPSTREAM_HEADS)
    embedded = g.op("Unsqueeze", [g.linear(edge, RAW, F), g.i64([1])])  # [B, 1, F]
    t0, width = pyramid_token0(g, xi, xj, UPSTREAM_WIDTHS, UPSTREAM_TOKENS, UPSTREAM_HEADS,
                               extra_embedding=embedded)
    assert width == BEV_DIM
    g.output(t0, "bev", TensorProto.FLOAT, ["batch", BEV_DIM])
    return g.model("bev at upstream's sizes: f_pose again, then f_pose's pyramid to a 384 feature")


def oracle_kept_cells():
    """The coarse cells the oracle's 384 features stand for: all but the 2 x 2 at each corner."""
    n, corner = ORACLE_COARSE, 2
    def in_corner(i):
        return i < corner or i >= n - corner
    kept = [r * n + c for r in range(n) for c in range(n) if not (in_corner(r) and in_corner(c))]
    assert len(kept) == BEV_DIM
    return kept


def make_bev_oracle():
    g = Graph(0)
    xi, xj = pose_inputs(g, TensorProto.FLOAT)
    raw = g.input("raw", TensorProto.FLOAT, ["batch", RAW])
    mul, add, sub = (lambda a, b: g.op("Mul", [a, b])), (lambda a, b: g.op("Add", [a, b])), \
        (lambda a, b: g.op("Sub", [a, b]))
    per_row = 2 * (F // 2)
    pts = g.op("Reshape", [g.op("Slice", [xj, g.i64([1, 0]), g.i64([S, per_row]), g.i64([1, 2])]),
                           g.i64([0, -1, 2])])  # [B, N, 2]
    x, z = (g.op("Gather", [pts, g.const(np.array(k, dtype=np.int64))], axis=2) for k in range(2))  # [B, N]
    col = lambda k: g.op("Gather", [raw, g.const(np.array([k], dtype=np.int64))], axis=1)  # noqa: E731  [B, 1]
    cos, sin = sub(col(10), col(15)), mul(col(12), g.f(-2.0))
    # All-zero raw (the self loop) has cos = sin = 0: make it the identity; a rotation is unchanged.
    cos = add(cos, sub(g.f(1.0), add(mul(cos, cos), mul(sin, sin))))
    # R_y(theta) = [[c, 0, s], [0, 1, 0], [-s, 0, c]] takes the peer's frame to the own one.
    xo = add(add(mul(cos, x), mul(sin, z)), col(0))
    zo = add(sub(mul(cos, z), mul(sin, x)), col(2))
    half = g.f(ORACLE_COARSE * 0.3 / 2)
    cx = g.op("Floor", [g.op("Div", [add(xo, half), g.f(0.3)])])
    cz = g.op("Floor", [g.op("Div", [add(zo, half), g.f(0.3)])])
    inside = lambda v: g.op("And", [g.op("GreaterOrEqual", [v, g.f(0.0)]),  # noqa: E731
                                    g.op("Less", [v, g.f(float(ORACLE_COARSE))])])
    valid = g.op("And", [inside(cx), inside(cz)])
    n_cells = ORACLE_COARSE * ORACLE_COARSE
    # Points outside the grid go to one extra cell, dropped below.
    index = g.op("Where", [valid, add(mul(cz, g.f(float(ORACLE_COARSE))), cx), g.f(float(n_cells))])
    index = g.op("Cast", [index], to=TensorProto.INT64)  # [B, N]
    ones = add(mul(x, g.f(0.0)), g.f(1.0))
    empty = g.op("Expand", [g.f(0.0), g.op("Concat", [g.op("Slice", [g.op("Shape", [x]), g.i64([0]), g.i64([1])]),
                                                      g.i64([n_cells + 1])], axis=0)])  # [B, cells + 1]
    seen = g.op("ScatterElements", [empty, index, ones], axis=1, reduction="max")
    seen = g.op("Slice", [seen, g.i64([0]), g.i64([n_cells]), g.i64([1])])  # [B, 400]
    kept = g.op("Gather", [seen, g.const(np.array(oracle_kept_cells(), dtype=np.int64))], axis=1)
    g.output(kept, "bev", TensorProto.FLOAT, ["batch", BEV_DIM])
    return g.model("oracle bev: x_j's view points in x_i's frame, one 0/1 feature per coarse cell")


def make_bevdec_oracle():
    g = Graph(0)
    feat = g.input("bev", TensorProto.FLOAT, ["batch", BEV_DIM])
    up = np.zeros((BEV_DIM, BEV_CELLS * BEV_CELLS), dtype=np.float32)
    scale = BEV_CELLS // ORACLE_COARSE
    for k, cell in enumerate(oracle_kept_cells()):
        r, c = divmod(cell, ORACLE_COARSE)
        for dr in range(scale):
            for dc in range(scale):
                up[k, (r * scale + dr) * BEV_CELLS + c * scale + dc] = 1.0
    count = g.op("MatMul", [feat, g.const(up, "upsample")])
    logits = g.op("Sub", [g.op("Mul", [count, g.f(10.0)]), g.f(5.0)])
    g.output(g.op("Reshape", [logits, g.i64([-1, 1, BEV_CELLS, BEV_CELLS])]), "logits", TensorProto.FLOAT,
             ["batch", 1, BEV_CELLS, BEV_CELLS])
    return g.model("oracle bevdec: coarse counts upsampled to 60 x 60, logit 10 count - 5")


def make_bevdec():
    g = Graph(5)
    feat = g.input("bev", TensorProto.FLOAT, ["batch", BEV_DIM])
    grid = g.op("Reshape", [g.linear(feat, BEV_DIM, BEV_CELLS * BEV_CELLS), g.i64([-1, 1, BEV_CELLS, BEV_CELLS])])
    g.output(grid, "logits", TensorProto.FLOAT, ["batch", 1, BEV_CELLS, BEV_CELLS])
    return g.model("tiny bevdec: BEV feature -> 60x60 logits")


def make_peak(n):
    g = Graph(6)
    a = g.input("a", TensorProto.FLOAT, [n, n])
    w = g.const(g.rng.normal(0.0, 1.0, (n, n)).astype(np.float32), "w")
    g.output(g.op("MatMul", [a, w]), "c", TensorProto.FLOAT, [n, n])
    return g.model(f"{n}x{n}x{n} MatMul: the machine's attainable FLOP rate")


def make_contract_case(in_names=("x_i", "x_j"), dtype=TensorProto.FLOAT, in_shape=("batch", S, F),
                       out_name="raw", out_dim=RAW):
    """A trivially computed pose-like model whose inputs/outputs can be made wrong on purpose."""
    g = Graph(8)
    xs = [g.to_f32(g.input(n, dtype, list(in_shape)), dtype) for n in in_names]
    pooled = [g.op("ReduceMean", [x, g.i64(list(range(1, len(in_shape))))], keepdims=1) for x in xs]
    feat = g.op("Reshape", [g.op("Concat", pooled, axis=-1), g.i64([-1, len(xs)])])
    g.output(g.linear(feat, len(xs), out_dim), out_name, TensorProto.FLOAT, ["batch", out_dim])
    return g.model("deliberately wrong pose contract")


CONTRACT_CASES = {
    "ok": {},
    "wrong_features": {"in_shape": ("batch", S, 48)},
    "wrong_rank": {"in_shape": ("batch", S * F)},
    "wrong_dtype": {"dtype": TensorProto.DOUBLE},
    "missing_input": {"in_names": ("x_i",)},
    "renamed_input": {"in_names": ("x_i", "x_k")},
    "wrong_output_dim": {"out_dim": 16},
    "renamed_output": {"out_name": "pose"},
}


def save(model, path, stamp_flops=False):
    if stamp_flops:
        onnx_flops.stamp(model)
    onnx.save(model, path)
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder (e.g. .cache/models)")
    ap.add_argument("--slow-iterations", type=int, default=8000, help="Loop trip count of pose_slow.onnx")
    ap.add_argument("--peak-size", type=int, default=1024, help="N of the NxNxN matmul_peak.onnx")
    args = ap.parse_args()
    os.makedirs(os.path.join(args.out, "contract"), exist_ok=True)
    out = lambda name: os.path.join(args.out, name)  # noqa: E731

    for tag in ("f32", "f16"):
        save(make_pose(DTYPES[tag], UPSTREAM_WIDTHS, UPSTREAM_TOKENS, UPSTREAM_HEADS, 1,
                       f"f_pose, upstream architecture, seeded random weights, {tag} inputs"),
             out(f"pose_upstream_{tag}.onnx"), stamp_flops=True)
        save(make_oracle(DTYPES[tag]), out(f"oracle_{tag}.onnx"))
    for convention in ("upstream", "upstream_adapted"):
        save(make_oracle(TensorProto.FLOAT, convention), out(f"oracle_{convention}.onnx"))
    tiny = (UPSTREAM_WIDTHS[:1] + (32,), (2 * S, 8), 4)
    save(make_pose(TensorProto.FLOAT, *tiny, 2, "tiny f_pose"), out("pose_tiny.onnx"), stamp_flops=True)
    save(make_pose(TensorProto.FLOAT16, *tiny, 2, "tiny f_pose, f16 inputs"), out("pose_tiny_f16.onnx"), stamp_flops=True)
    save(make_pose(TensorProto.FLOAT, *tiny, 2, "tiny f_pose, batch axis fixed at 2", batch=2),
         out("pose_tiny_batch2.onnx"))
    save(make_pose(TensorProto.FLOAT, *tiny, 2, "tiny f_pose plus a slow Loop",
                   extra=slow_extra(args.slow_iterations)), out("pose_slow.onnx"))
    save(make_pose(TensorProto.FLOAT, *tiny, 2, f"tiny f_pose that fails when x_i[b,0,0] > {FAIL_THRESHOLD}",
                   extra=failing_extra), out("pose_failing.onnx"))
    save(make_enc(), out("enc_tiny.onnx"))
    save(make_bev(), out("bev_tiny.onnx"))
    save(make_bevdec(), out("bevdec_tiny.onnx"))
    save(make_bev(slow_extra(args.slow_iterations), "tiny bev plus a slow Loop"), out("bev_slow.onnx"))
    save(make_bev_oracle(), out("bev_oracle.onnx"))
    save(make_bev_upstream(), out("bev_upstream.onnx"), stamp_flops=True)
    save(make_bevdec_oracle(), out("bevdec_oracle.onnx"))
    save(make_peak(args.peak_size), out("matmul_peak.onnx"), stamp_flops=True)
    for name, kwargs in CONTRACT_CASES.items():
        save(make_contract_case(**kwargs), out(f"contract/{name}.onnx"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
