#!/usr/bin/env python3
"""Counts the matrix-multiply FLOPs of an ONNX graph at batch 1, from the graph itself.

FLOPs = 2*M*N*K for every MatMul and Gemm, with shapes from ONNX shape inference after every
symbolic (dynamic) dimension is fixed to 1. Elementwise ops, Softmax and LayerNormalization are
not counted (the usual convention for transformer FLOP figures).

    python3 tools/onnx_flops.py MODEL.onnx            # print the count
    python3 tools/onnx_flops.py MODEL.onnx --stamp    # also store it in the model's metadata

The count is stored as metadata_props["covis.matmul_flops_per_item"], which `covis-infer bench`
reads. For a pose model one item is one (x_i, x_j) pair.
"""
import argparse
import sys

import onnx
from onnx import shape_inference

METADATA_KEY = "covis.matmul_flops_per_item"


def _fix_dynamic_dims(model):
    m = onnx.ModelProto()
    m.CopyFrom(model)
    for vi in list(m.graph.input) + list(m.graph.output):
        for d in vi.type.tensor_type.shape.dim:
            if not d.HasField("dim_value"):
                d.Clear()
                d.dim_value = 1
    return m


def _shape_of(vi):
    dims = vi.type.tensor_type.shape.dim
    if any(not d.HasField("dim_value") for d in dims):
        return None
    return [d.dim_value for d in dims]


def _count_graph(graph, shapes):
    total = 0
    for node in graph.node:
        for attr in node.attribute:
            if attr.type == onnx.AttributeProto.GRAPH:
                # Subgraphs (Loop, If) are counted once per appearance; trip counts are not
                # known statically. The test models keep their MatMuls outside loops, except
                # the deliberately slow one, which is not benchmarked.
                total += _count_graph(attr.g, shapes)
        if node.op_type not in ("MatMul", "Gemm"):
            continue
        a, b = shapes.get(node.input[0]), shapes.get(node.input[1])
        out = shapes.get(node.output[0])
        if a is None or b is None or out is None:
            raise ValueError(f"shape unknown around {node.op_type} node {node.name or node.output[0]}")
        if node.op_type == "MatMul":
            k = a[-1]
        else:
            trans_a = next((x.i for x in node.attribute if x.name == "transA"), 0)
            k = a[0] if trans_a else a[1]
        n_out = 1
        for d in out:
            n_out *= d
        total += 2 * n_out * k
    return total


def matmul_flops(model):
    """MatMul/Gemm FLOPs of one run at batch 1."""
    fixed = shape_inference.infer_shapes(_fix_dynamic_dims(model), strict_mode=True)
    shapes = {}
    for vi in list(fixed.graph.input) + list(fixed.graph.value_info) + list(fixed.graph.output):
        s = _shape_of(vi)
        if s is not None:
            shapes[vi.name] = s
    for init in fixed.graph.initializer:
        shapes[init.name] = list(init.dims)
    return _count_graph(fixed.graph, shapes)


def stamp(model):
    """Stores the count in the model's metadata and returns it."""
    flops = matmul_flops(model)
    for p in list(model.metadata_props):
        if p.key == METADATA_KEY:
            model.metadata_props.remove(p)
    model.metadata_props.add(key=METADATA_KEY, value=str(flops))
    return flops


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--stamp", action="store_true", help="write the count into the model's metadata")
    args = ap.parse_args()
    model = onnx.load(args.model)
    if args.stamp:
        flops = stamp(model)
        onnx.save(model, args.model)
    else:
        flops = matmul_flops(model)
    print(f"{flops} matmul FLOPs per item ({flops / 1e9:.3f} GFLOP)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
