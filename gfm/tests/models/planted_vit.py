"""Builds the planted-signal "ViT" of gfm/tests/layer_probe.rs (issue 9) with the `onnx` package.

usage: planted_vit.py OUT_DIR --layers N --planted K --channels C --patch P
  -> OUT_DIR/planted_vit.onnx + planted_vit.toml (manifest), prints JSON {"layers", "planted", ...}

Input `pixel_values` [B, 3, H, W] in [0, 1]. The test datasets mark ground pixels with blue = 1.0 and keep
blue <= 0.9 elsewhere; the model decodes that marker as m = 10 relu(B - 0.9) (1 on ground, 0 elsewhere).
Per patch it computes the mean R, G, B and the ground fraction of each of the 4 patch quadrants.
- layer K:  tokens = [meanR, meanG, meanB, frac00, frac01, frac10, frac11] W_K (+ b), a random linear map
            of features that include the ground mask fraction;
- layer l != K: tokens = [meanR, meanG, sin(29 meanR + l), cos(31 meanG + l), l-dependent texture] W_l:
            mask-free features (R and G carry no ground information in the test data).
Outputs `tokens_{l}` [B, P, C], P = (H/P) (W/P) row-major, no special tokens.
"""
import argparse
import json
import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


def const(name, arr):
    return numpy_helper.from_array(np.asarray(arr), name)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--planted", type=int, default=2)
    ap.add_argument("--channels", type=int, default=32)
    ap.add_argument("--patch", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    assert a.patch % 2 == 0 and 0 <= a.planted < a.layers
    rng = np.random.default_rng(a.seed)
    c, p = a.channels, a.patch
    nodes, inits = [], []
    # split channels
    inits.append(const("split_sizes", np.array([1, 1, 1], dtype=np.int64)))
    nodes.append(helper.make_node("Split", ["pixel_values", "split_sizes"], ["r", "g", "b"], axis=1))
    # ground marker m = 10 relu(b - 0.9)
    inits.append(const("thr", np.array(0.9, dtype=np.float32)))
    inits.append(const("ten", np.array(10.0, dtype=np.float32)))
    nodes.append(helper.make_node("Sub", ["b", "thr"], ["b_minus"]))
    nodes.append(helper.make_node("Relu", ["b_minus"], ["b_relu"]))
    nodes.append(helper.make_node("Mul", ["b_relu", "ten"], ["marker"]))
    # patch means of RGB: [B,3,gh,gw]
    nodes.append(helper.make_node("AveragePool", ["pixel_values"], ["rgb_mean"], kernel_shape=[p, p], strides=[p, p]))
    # quadrant ground fractions: [B,1,2gh,2gw] -> SpaceToDepth -> [B,4,gh,gw]
    nodes.append(helper.make_node("AveragePool", ["marker"], ["quad"], kernel_shape=[p // 2, p // 2], strides=[p // 2, p // 2]))
    nodes.append(helper.make_node("SpaceToDepth", ["quad"], ["frac"], blocksize=2))
    inits.append(const("flat_shape", np.array([0, 0, -1], dtype=np.int64)))

    def to_tokens(x, name):
        nodes.append(helper.make_node("Reshape", [x, "flat_shape"], [name + "_flat"]))
        nodes.append(helper.make_node("Transpose", [name + "_flat"], [name], perm=[0, 2, 1]))
        return name

    nodes.append(helper.make_node("Concat", ["rgb_mean", "frac"], ["planted_feat"], axis=1))
    planted = to_tokens("planted_feat", "planted_tok")  # [B,P,7]
    nodes.append(helper.make_node("Split", ["rgb_mean", "split_sizes"], ["mr", "mg", "mb"], axis=1))
    outs = []
    for l in range(a.layers):
        out = f"tokens_{l}"
        if l == a.planted:
            feat, fdim = planted, 7
        else:
            inits.append(const(f"a{l}", np.array(29.0, dtype=np.float32)))
            inits.append(const(f"o{l}", np.array(float(l), dtype=np.float32)))
            inits.append(const(f"a2{l}", np.array(31.0, dtype=np.float32)))
            nodes.append(helper.make_node("Mul", ["mr", f"a{l}"], [f"sr{l}"]))
            nodes.append(helper.make_node("Add", [f"sr{l}", f"o{l}"], [f"sr2{l}"]))
            nodes.append(helper.make_node("Sin", [f"sr2{l}"], [f"sin{l}"]))
            nodes.append(helper.make_node("Mul", ["mg", f"a2{l}"], [f"cg{l}"]))
            nodes.append(helper.make_node("Add", [f"cg{l}", f"o{l}"], [f"cg2{l}"]))
            nodes.append(helper.make_node("Cos", [f"cg2{l}"], [f"cos{l}"]))
            nodes.append(helper.make_node("Mul", [f"sin{l}", f"cos{l}"], [f"tex{l}"]))
            nodes.append(helper.make_node("Concat", ["mr", "mg", f"sin{l}", f"cos{l}", f"tex{l}"], [f"free{l}"], axis=1))
            feat, fdim = to_tokens(f"free{l}", f"free_tok{l}"), 5
        w = (rng.standard_normal((fdim, c)) / np.sqrt(fdim)).astype(np.float32)
        bias = (0.1 * rng.standard_normal((c,))).astype(np.float32)
        inits.append(const(f"w{l}", w))
        inits.append(const(f"bias{l}", bias))
        nodes.append(helper.make_node("MatMul", [feat, f"w{l}"], [f"mm{l}"]))
        nodes.append(helper.make_node("Add", [f"mm{l}", f"bias{l}"], [out]))
        outs.append(out)
    graph = helper.make_graph(
        nodes, "planted_vit",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["B", 3, "H", "W"])],
        [helper.make_tensor_value_info(o, TensorProto.FLOAT, ["B", "P", c]) for o in outs],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 10
    onnx.checker.check_model(model)
    os.makedirs(a.out, exist_ok=True)
    onnx.save(model, os.path.join(a.out, "planted_vit.onnx"))
    with open(os.path.join(a.out, "planted_vit.toml"), "w") as f:
        f.write(f"""family = "vit-probe"
name = "planted-vit"
patch_size = {p}
layer_count = {a.layers}
layer_outputs = "tokens_{{layer}}"
special_tokens = 0
token_dim = {c}

[[inputs]]
name = "pixel_values"
shape = ["B", 3, "H", "W"]
""")
    print(json.dumps({"layers": a.layers, "planted": a.planted, "channels": c, "patch": p}))


if __name__ == "__main__":
    main()
