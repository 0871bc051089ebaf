#!/usr/bin/env python3
"""Exports an upstream CoViS-Net checkpoint to the ONNX files covis-inference runs
(contract and conventions: docs/models.md).

    python tools/export_upstream_onnx.py --upstream PATH/TO/CoViS-Net \\
        --checkpoint PATH/TO/epoch=18-step=452067.ckpt --out models/ [--input-dtype f16] [--check]

writes pose.onnx, bev.onnx, bevdec.onnx and enc.onnx into --out, each with a dynamic batch axis.

NOT RUN IN CI, AND NEVER RUN HERE: it needs torch, torchvision, torch_geometric and roma
(upstream's environment.yml), an upstream checkout, a trained checkpoint and the DINOv2
ViT-S/14 hub code (torch.hub "facebookresearch/dinov2", from its cache or the network), none of
which this project's machines can install. It was written by reading upstream's
train/models/model_bev_pose.py, train/train.py and evaluation/export_model_torchscript.py; the
convention adapter it applies is shared with tools/make_test_models.py and tested there (see
tools/covis_convention.py and inference/tests/oracle.rs).

What it does, module by module:
  pose    covis pose(x_i = own, x_j = peer) = sign * upstream_msg(sink = peer, source = own), where
          upstream_msg(a, b) = Linear(LeakyReLU(Pyramid(cat[a, b] + pos_embedding)[:, 0])) exactly
          as upstream's PoseEdgeConv + pose_gnn_decoder_post, and `sign` is
          covis_convention.UPSTREAM_TO_COVIS_RAW_SIGN (negates the position and conjugates the
          quaternion, see that file for the derivation from upstream's training labels).
  bev     upstream's BEVEdgeConv message for (x_i = own = sink, x_j = peer = source). Upstream
          trained it with edge_attr = upstream_msg(own, peer) (the raw of the edge whose sink
          aggregates the BEV), and with edge_attr = 0 for the self loop. covis's raw for
          (own, peer) is upstream_msg(peer, own) adapted, a different evaluation, so the export
          recomputes upstream's edge attribute inside bev.onnx, and uses zeros when the raw input
          is all zeros (the self-loop call bev(x_i, x_i, 0)). Cost: one extra f_pose per
          neighbour, only when BEV is on.
  bevdec  upstream's MultiUp decoder on the summed feature, centre-cropped to 60 x 60.
  enc     DINOv2 ViT-S/14 with ImageNet normalisation inside, the position embedding interpolated
          to 224 x 224 once at export time with DINOv2's own (bicubic) interpolation and baked in
          as a constant, then upstream's enc_post pyramid, first S tokens.
Inputs are cast to f32 inside (weights and compute stay f32, which ONNX Runtime's CPU kernels
cover); with --input-dtype f16 the embeddings in and out are f16, the wire format.
"""
import argparse
import os
import sys

TOOLS = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, TOOLS)
import covis_convention  # noqa: E402


def build_modules(torch, upstream_model, rows, dtype):
    nn = torch.nn
    m = upstream_model

    class Pose(nn.Module):
        def __init__(self):
            super().__init__()
            self.pos_embedding = m.pose_gnn.pos_embedding
            self.aggregator = m.pose_gnn.aggregator
            self.post = m.pose_gnn_decoder_post
            self.register_buffer("sign", torch.tensor(covis_convention.UPSTREAM_TO_COVIS_RAW_SIGN))

        def upstream_msg(self, sink, source):
            x = torch.cat([sink, source], dim=1) + self.pos_embedding
            return self.post(self.aggregator(x)[:, 0])

        def forward(self, x_i, x_j):
            # Upstream's first argument is the sink: the peer's pose relative to us comes from
            # msg(peer, own), adapted (tools/covis_convention.py).
            return self.upstream_msg(x_j.float(), x_i.float()) * self.sign

    pose = Pose()

    class Bev(nn.Module):
        def __init__(self):
            super().__init__()
            self.pose = pose
            self.gnn = m.bev_gnn

        def forward(self, x_i, x_j, raw):
            x_i, x_j, raw = x_i.float(), x_j.float(), raw.float()
            edge_attr = self.pose.upstream_msg(x_i, x_j)
            self_loop = raw.abs().amax(dim=1, keepdim=True) == 0
            edge_attr = torch.where(self_loop, torch.zeros_like(edge_attr), edge_attr)
            x = torch.cat([x_i, x_j], dim=1) + self.gnn.pos_embedding
            p = self.gnn.pose_embedding(edge_attr).unsqueeze(1).repeat(1, x.shape[1], 1)
            return self.gnn.aggregator(torch.cat([x, p], dim=2))[:, 0]

    class BevDec(nn.Module):
        def __init__(self):
            super().__init__()
            self.decoder = m.bev_decoder

        def forward(self, bev):
            dec = self.decoder(bev.float().unsqueeze(2).unsqueeze(3))
            rows, cols = dec.shape[-2], dec.shape[-1]
            top, left = int(rows / 2 - 30), int(cols / 2 - 30)
            return dec[:, :, top : top + 60, left : left + 60]

    class Enc(nn.Module):
        def __init__(self):
            super().__init__()
            self.dino = m.encoder
            self.post = m.enc_post
            if getattr(self.dino, "num_register_tokens", 0):
                raise SystemExit("DINOv2 with register tokens is not what upstream used")
            self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1))
            self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1))
            n_patch = (224 // self.dino.patch_size) ** 2
            with torch.no_grad():
                dummy = torch.zeros(1, n_patch + 1, self.dino.embed_dim)
                self.register_buffer("pos", self.dino.interpolate_pos_encoding(dummy, 224, 224).clone())

        def forward(self, image):
            x = self.dino.patch_embed((image.float() - self.mean) / self.std)
            x = torch.cat((self.dino.cls_token.expand(x.shape[0], -1, -1), x), dim=1) + self.pos
            for blk in self.dino.blocks:
                x = blk(x)
            x = self.dino.norm(x)[:, 1:]
            return self.post(x)[:, :rows].to(dtype)

    return {"pose": pose.eval(), "bev": Bev().eval(), "bevdec": BevDec().eval(), "enc": Enc().eval()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--upstream", required=True, help="checkout of proroklab/CoViS-Net")
    ap.add_argument("--checkpoint", required=True, help="Lightning checkpoint (.ckpt) of BEVGNNModel")
    ap.add_argument("--out", required=True)
    ap.add_argument("--rows", type=int, default=128, help="S, rows (upstream: gnn_in_seq_len)")
    ap.add_argument("--features", type=int, default=24, help="F (gnn_in_channels)")
    ap.add_argument("--width", type=int, default=384, help="pose/bev GNN output channels")
    ap.add_argument("--input-dtype", choices=["f16", "f32"], default="f16")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--check", action="store_true",
                    help="compare ONNX Runtime (python package onnxruntime) with torch, and the "
                         "exported pose with upstream's own full-graph forward pass")
    args = ap.parse_args()

    sys.path.insert(0, os.path.abspath(args.upstream))
    import torch
    from train.models.model_bev_pose import BEVGNNModel

    model = BEVGNNModel(
        comm_range=1000.0,
        gnn_in_channels=args.features,
        gnn_in_seq_len=args.rows,
        pose_gnn_out_channels=args.width,
        bev_gnn_out_channels=args.width,
        dec_out_channels=1,
    )
    state = torch.load(args.checkpoint, map_location="cpu")["state_dict"]
    # Lightning keeps BEVGNNModel as TrainerModuleLocalize.model: take those entries, strip the
    # prefix, and load strictly so that any architecture mismatch is an error.
    model.load_state_dict({k[len("model."):]: v for k, v in state.items() if k.startswith("model.")})
    model.eval()

    dtype = torch.float16 if args.input_dtype == "f16" else torch.float32
    mods = build_modules(torch, model, args.rows, dtype)
    gen = torch.Generator().manual_seed(0)
    emb = lambda b: torch.randn(b, args.rows, args.features, generator=gen).to(dtype)  # noqa: E731
    with torch.no_grad():
        x_i, x_j = emb(2), emb(2)
        raw = mods["pose"](x_i, x_j)
        examples = {
            "pose": ((x_i, x_j), ["x_i", "x_j"], ["raw"]),
            "bev": ((x_i, x_j, raw), ["x_i", "x_j", "raw"], ["bev"]),
            "bevdec": ((mods["bev"](x_i, x_j, raw),), ["bev"], ["logits"]),
            "enc": ((torch.rand(2, 3, 224, 224, generator=gen),), ["image"], ["embedding"]),
        }
    os.makedirs(args.out, exist_ok=True)
    for name, (inputs, in_names, out_names) in examples.items():
        path = os.path.join(args.out, f"{name}.onnx")
        kwargs = dict(
            input_names=in_names,
            output_names=out_names,
            dynamic_axes={n: {0: "batch"} for n in in_names + out_names},
            opset_version=args.opset,
        )
        try:
            torch.onnx.export(mods[name], inputs, path, dynamo=False, **kwargs)
        except TypeError:  # torch older than 2.5 has no `dynamo` argument
            torch.onnx.export(mods[name], inputs, path, **kwargs)
        print(f"wrote {path}")
        if name == "pose":
            try:
                import onnx
                import onnx_flops
            except ImportError:
                print("onnx not installed: pose.onnx not stamped with its FLOPs (run tools/onnx_flops.py --stamp)")
            else:
                m = onnx.load(path)
                print(f"pose: {onnx_flops.stamp(m) / 1e9:.3f} GFLOP per pair (matmul)")
                onnx.save(m, path)
        if args.check:
            check_onnx(torch, mods[name], inputs, in_names, path)
    if args.check:
        check_against_full_model(torch, model, mods["pose"], args.rows, dtype)
    return 0


def check_onnx(torch, module, inputs, in_names, path):
    import numpy as np
    import onnxruntime as ort

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    feed = {n: t.numpy() for n, t in zip(in_names, inputs)}
    got = sess.run(None, feed)[0].astype(np.float32)
    with torch.no_grad():
        want = module(*inputs).float().numpy()
    err = float(np.abs(got - want).max())
    print(f"{os.path.basename(path)}: max |onnxruntime - torch| = {err:.3g}")
    if not err < 1e-3 * max(1.0, float(np.abs(want).max())):
        raise SystemExit(f"{path}: ONNX Runtime disagrees with torch")


def check_against_full_model(torch, model, pose, rows, dtype):
    """Upstream's own forward pass on a 2-robot graph predicts, for the edge source -> sink,
    msg(sink, source); covis's pose(own = source, peer = sink) must equal it adapted."""
    gen = torch.Generator().manual_seed(1)
    data = {
        "img_norm": torch.randn(1, 2, 3, 224, 224, generator=gen),
        "pos": torch.rand(1, 2, 3, generator=gen) * 4,
        "rot_quat": torch.nn.functional.normalize(torch.rand(1, 2, 4, generator=gen), dim=-1),
    }
    with torch.no_grad():
        x = model.enc_post(model.encoder.forward_features(data["img_norm"].flatten(0, 1))["x_norm_patchtokens"])
        x = x[:, :rows]
        (edge_preds, _), (edge_index, _) = model(data)
        sign = torch.tensor(covis_convention.UPSTREAM_TO_COVIS_RAW_SIGN)
        for e in range(edge_index.shape[1]):
            source, sink = int(edge_index[0, e]), int(edge_index[1, e])
            ours = pose(x[source : source + 1].to(dtype), x[sink : sink + 1].to(dtype))[0]
            err = float((ours[:3] * sign[:3] - edge_preds["pos"][e]).abs().max())
            print(f"edge {source}->{sink}: |pose(own={source}, peer={sink}) adapted back - upstream| = {err:.3g}")
            if not err < 1e-2:
                raise SystemExit("exported pose disagrees with upstream's full model")


if __name__ == "__main__":
    sys.exit(main())
