"""Builds a small ONNX model set for foundit's `--format images` tests with the `onnx` package.

The models have the contracts of real exports (gfm's manifests) and known outputs:
- floor_gfm.onnx (family vggt): for every frame the same geometry, a camera 1.2 m above a floor
  looking horizontally at a wall 6 m away (depth [S,H,W,1] in metres, confidence 3 everywhere),
  the identity pose with the fields of view of a 518 x 294 camera with fx = fy = F, and two
  token layers [S, 5 + P, 4]: channel 0 of layer 1 is +1 on patches whose centre row sees the
  floor nearer than the wall, -1 elsewhere (layer 0 carries nothing).
- clip_image.onnx / clip_text.onnx (dim 8): mean colour and token-embedding means.
- seg.onnx (family sam): one instance for every prompt, score 0.9, mask = rows 230 and below (floor only).

usage: make_onnx_set.py OUT_DIR   -> *.onnx, *.toml manifests, truth.json (F, H_CAM, WALL, rows)
"""
import json
import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
W, H, PATCH, C = 518, 294, 14, 4
F = (W / 2) / math.tan(math.radians(75) / 2)
H_CAM, WALL = 1.2, 6.0


def const(name, arr):
    return numpy_helper.from_array(np.asarray(arr), name)


def save(graph, path):
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    m.ir_version = 10
    onnx.checker.check_model(m)
    onnx.save(m, path)


def floor_depth():
    v = np.arange(H, dtype=np.float64) + 0.5
    y = (v - H / 2) / F
    z = np.where(y > 1e-9, H_CAM / np.maximum(y, 1e-9), WALL)
    z = np.minimum(z, WALL)
    return np.repeat(z[:, None], W, axis=1).astype(np.float32)


def batch_of(nodes, inits, name, arr):
    """Expands constant `arr` [1, ...] to [S, ...] with S from the input images."""
    inits.append(const(name + "_c", arr))
    nodes.append(helper.make_node("Shape", ["images"], [name + "_s"], start=0, end=1))
    inits.append(const(name + "_rest", np.array(arr.shape[1:], dtype=np.int64)))
    nodes.append(helper.make_node("Concat", [name + "_s", name + "_rest"], [name + "_t"], axis=0))
    nodes.append(helper.make_node("Expand", [name + "_c", name + "_t"], [name]))


def floor_gfm(out):
    nodes, inits = [], []
    depth = floor_depth()
    batch_of(nodes, inits, "depth", depth[None, :, :, None])
    batch_of(nodes, inits, "depth_conf", np.full((1, H, W), 3.0, dtype=np.float32))
    fov_h = 2 * math.atan((H / 2) / F)
    fov_w = 2 * math.atan((W / 2) / F)
    batch_of(nodes, inits, "pose_enc",
             np.array([[0, 0, 0, 0, 0, 0, 1, fov_h, fov_w]], dtype=np.float32))
    gh, gw = H // PATCH, W // PATCH
    rows = []
    tok1 = np.zeros((1, 5 + gh * gw, C), dtype=np.float32)
    tok1[0, :, 1] = 0.3
    for r in range(gh):
        v = r * PATCH + PATCH / 2
        ground = v - H / 2 > H_CAM * F / WALL
        rows.append(bool(ground))
        tok1[0, 5 + r * gw:5 + (r + 1) * gw, 0] = 1.0 if ground else -1.0
    batch_of(nodes, inits, "tokens_0", np.zeros((1, 5 + gh * gw, C), dtype=np.float32))
    batch_of(nodes, inits, "tokens_1", tok1)
    outs = [("depth", [None, H, W, 1]), ("depth_conf", [None, H, W]), ("pose_enc", [None, 9]),
            ("tokens_0", [None, 5 + gh * gw, C]), ("tokens_1", [None, 5 + gh * gw, C])]
    graph = helper.make_graph(
        nodes, "floor_gfm",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, ["S", 3, "H", "W"])],
        [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["S"] + s[1:]) for n, s in outs],
        inits)
    save(graph, os.path.join(out, "floor_gfm.onnx"))
    with open(os.path.join(out, "floor_gfm.toml"), "w") as f:
        f.write(f"""family = "vggt"
name = "floor-gfm"
patch_size = {PATCH}
layer_count = 2
layer_outputs = "tokens_{{layer}}"
special_tokens = 5
token_dim = {C}

[[inputs]]
name = "images"
shape = ["S", 3, "H", "W"]

[[outputs]]
name = "depth"
shape = ["S", "H", "W", 1]

[[outputs]]
name = "depth_conf"
shape = ["S", "H", "W"]

[[outputs]]
name = "pose_enc"
shape = ["S", 9]
""")
    return rows


def clip(out, d=8, vocab=49408, ctx=77):
    rng = np.random.default_rng(3)
    nodes, inits = [], []
    nodes.append(helper.make_node("ReduceMean", ["pixel_values"], ["m"], axes=[2, 3], keepdims=0))
    inits.append(const("wi", rng.standard_normal((3, d)).astype(np.float32)))
    nodes.append(helper.make_node("MatMul", ["m", "wi"], ["image_embeds"]))
    g = helper.make_graph(nodes, "clip_image",
                          [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["B", 3, 224, 224])],
                          [helper.make_tensor_value_info("image_embeds", TensorProto.FLOAT, ["B", d])], inits)
    save(g, os.path.join(out, "clip_image.onnx"))
    with open(os.path.join(out, "clip_image.toml"), "w") as f:
        f.write(f"""family = "clip-image"
[[inputs]]
name = "pixel_values"
shape = ["B", 3, 224, 224]
mean = [0.48145466, 0.4578275, 0.40821073]
std = [0.26862954, 0.26130258, 0.27577711]
[[outputs]]
name = "image_embeds"
shape = ["B", {d}]
role = "embedding"
""")
    nodes, inits = [], []
    inits.append(const("emb", rng.standard_normal((vocab, d)).astype(np.float32)))
    nodes.append(helper.make_node("Gather", ["emb", "input_ids"], ["e"], axis=0))
    nodes.append(helper.make_node("ReduceMean", ["e"], ["text_embeds"], axes=[1], keepdims=0))
    g = helper.make_graph(nodes, "clip_text",
                          [helper.make_tensor_value_info("input_ids", TensorProto.INT64, ["B", ctx])],
                          [helper.make_tensor_value_info("text_embeds", TensorProto.FLOAT, ["B", d])], inits)
    save(g, os.path.join(out, "clip_text.onnx"))
    with open(os.path.join(out, "clip_text.toml"), "w") as f:
        f.write(f"""family = "clip-text"
[[inputs]]
name = "input_ids"
shape = ["B", {ctx}]
dtype = "i64"
[[outputs]]
name = "text_embeds"
shape = ["B", {d}]
role = "embedding"
""")


def segmenter(out, ctx=32):
    """image [1,3,H,W] + ids [1,T] -> masks [1,H,W] logits (+4 on rows >= 230, -4 above),
    boxes [1,4], scores [1] = 0.9."""
    nodes, inits = [], []
    mask = np.full((1, H, W), -4.0, dtype=np.float32)
    mask[0, 230:, :] = 4.0
    inits.append(const("mask_c", mask))
    # masks = mask_c + 0 * mean(image): keeps the image input used
    nodes.append(helper.make_node("ReduceMean", ["image"], ["im"], axes=[1, 2, 3], keepdims=0))
    inits.append(const("zero", np.array(0.0, dtype=np.float32)))
    nodes.append(helper.make_node("Mul", ["im", "zero"], ["im0"]))
    nodes.append(helper.make_node("Add", ["mask_c", "im0"], ["masks"]))
    inits.append(const("boxes_c", np.array([[0, 230, W, H]], dtype=np.float32)))
    nodes.append(helper.make_node("Identity", ["boxes_c"], ["boxes"]))
    inits.append(const("scores_c", np.array([0.9], dtype=np.float32)))
    nodes.append(helper.make_node("Identity", ["scores_c"], ["scores"]))
    g = helper.make_graph(nodes, "seg",
                          [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, H, W]),
                           helper.make_tensor_value_info("input_ids", TensorProto.INT64, [1, ctx])],
                          [helper.make_tensor_value_info("masks", TensorProto.FLOAT, [1, H, W]),
                           helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [1, 4]),
                           helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1])], inits)
    save(g, os.path.join(out, "seg.onnx"))
    with open(os.path.join(out, "seg.toml"), "w") as f:
        f.write(f"""family = "sam"
[[inputs]]
name = "image"
shape = [1, 3, {H}, {W}]
mean = [0.5, 0.5, 0.5]
std = [0.5, 0.5, 0.5]
[[inputs]]
name = "input_ids"
shape = [1, {ctx}]
dtype = "i64"
[[outputs]]
name = "masks"
shape = ["N", "H", "W"]
[[outputs]]
name = "boxes"
shape = ["N", 4]
[[outputs]]
name = "scores"
shape = ["N"]
""")


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    rows = floor_gfm(out)
    clip(out)
    segmenter(out)
    with open(os.path.join(out, "truth.json"), "w") as f:
        json.dump({"f": F, "camera_height": H_CAM, "wall": WALL, "ground_rows": rows,
                   "width": W, "height": H, "patch": PATCH, "channels": C}, f)


if __name__ == "__main__":
    main()
