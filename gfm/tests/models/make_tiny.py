"""Builds the tiny ONNX models of gfm's tests with the `onnx` package and runs them with Python
onnxruntime on deterministic inputs (the reference values the Rust side must reproduce to 1e-5).

usage: make_tiny.py OUT_DIR   -> writes *.onnx, *.toml manifests, reference.json
"""
import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper
import onnxruntime as ort

OPSET = 17
IR = 10


def det(shape, seed):
    """Deterministic input: sin(0.37 i + seed) in float32 (the Rust test builds the same)."""
    n = int(np.prod(shape))
    i = np.arange(n, dtype=np.float64)
    return np.sin(0.37 * i + seed).astype(np.float32).reshape(shape)


def const(name, arr):
    return numpy_helper.from_array(np.asarray(arr), name)


def rng_w(shape, seed, scale):
    r = np.random.default_rng(seed)
    return (r.standard_normal(shape) * scale).astype(np.float32)


def patch_embed(nodes, inits, inp, c, patch, prefix, seed):
    """images [S,3,H,W] -> tokens [S,P,C] (Conv stride patch, flatten, transpose)."""
    inits.append(const(prefix + "conv_w", rng_w((c, 3, patch, patch), seed, 0.05)))
    inits.append(const(prefix + "conv_b", rng_w((c,), seed + 1, 0.1)))
    inits.append(const(prefix + "shape_scp", np.array([0, c, -1], dtype=np.int64)))
    nodes.append(helper.make_node("Conv", [inp, prefix + "conv_w", prefix + "conv_b"], [prefix + "feat"],
                                  kernel_shape=[patch, patch], strides=[patch, patch]))
    nodes.append(helper.make_node("Reshape", [prefix + "feat", prefix + "shape_scp"], [prefix + "flat"]))
    nodes.append(helper.make_node("Transpose", [prefix + "flat"], [prefix + "patches"], perm=[0, 2, 1]))
    return prefix + "patches"


def layers(nodes, inits, x, c, n, prefix, seed, out_pattern):
    """n residual blocks x <- x + tanh(x W + b); each block's output is a graph output."""
    names = []
    for l in range(n):
        w, b = f"{prefix}w{l}", f"{prefix}b{l}"
        inits.append(const(w, rng_w((c, c), seed + 10 * l, 0.3)))
        inits.append(const(b, rng_w((c,), seed + 10 * l + 1, 0.1)))
        nodes.append(helper.make_node("MatMul", [x, w], [f"{prefix}mm{l}"]))
        nodes.append(helper.make_node("Add", [f"{prefix}mm{l}", b], [f"{prefix}pre{l}"]))
        nodes.append(helper.make_node("Tanh", [f"{prefix}pre{l}"], [f"{prefix}act{l}"]))
        out = out_pattern.format(layer=l)
        nodes.append(helper.make_node("Add", [x, f"{prefix}act{l}"], [out]))
        names.append(out)
        x = out
    return names


def save(model, path):
    model.ir_version = IR
    onnx.checker.check_model(model)
    onnx.save(model, path)


def tiny_vit(out):
    c, patch, n = 8, 14, 3
    nodes, inits = [], []
    patches = patch_embed(nodes, inits, "pixel_values", c, patch, "pe_", 1)
    # one class token in front
    inits.append(const("cls", rng_w((1, 1, c), 5, 0.5)))
    nodes.append(helper.make_node("Shape", ["pixel_values"], ["in_shape"], start=0, end=1))
    inits.append(const("one_c", np.array([1, c], dtype=np.int64)))
    nodes.append(helper.make_node("Concat", ["in_shape", "one_c"], ["cls_target"], axis=0))
    nodes.append(helper.make_node("Expand", ["cls", "cls_target"], ["cls_b"]))
    nodes.append(helper.make_node("Concat", ["cls_b", patches], ["x0"], axis=1))
    outs = layers(nodes, inits, "x0", c, n, "vit_", 100, "hidden_{layer}")
    graph = helper.make_graph(
        nodes, "tiny_vit",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["B", 3, "H", "W"])],
        [helper.make_tensor_value_info(o, TensorProto.FLOAT, ["B", "T", c]) for o in outs],
        inits)
    save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)]), os.path.join(out, "tiny_vit.onnx"))
    with open(os.path.join(out, "tiny_vit.toml"), "w") as f:
        f.write(f"""family = "vit-probe"
name = "tiny-vit"
patch_size = {patch}
layer_count = {n}
layer_outputs = "hidden_{{layer}}"
special_tokens = 1
token_dim = {c}

[[inputs]]
name = "pixel_values"
shape = ["B", 3, "H", "W"]
""")
    return {"c": c, "layers": n, "outputs": outs}


def tiny_gfm(out, c=16, n=4):
    """A tiny 'GFM' with VGGT's output names and shapes:
    images [S,3,H,W] -> depth [S,H,W,1], depth_conf [S,H,W], pose_enc [S,9], world_points [S,H,W,3],
    tokens_l [S, 5 + P, C] for l < n."""
    patch = 14
    nodes, inits = [], []
    patches = patch_embed(nodes, inits, "images", c, patch, "pe_", 2)
    inits.append(const("special", rng_w((1, 5, c), 7, 0.5)))
    nodes.append(helper.make_node("Shape", ["images"], ["in_shape"], start=0, end=1))
    inits.append(const("five_c", np.array([5, c], dtype=np.int64)))
    nodes.append(helper.make_node("Concat", ["in_shape", "five_c"], ["sp_target"], axis=0))
    nodes.append(helper.make_node("Expand", ["special", "sp_target"], ["special_b"]))
    nodes.append(helper.make_node("Concat", ["special_b", patches], ["x0"], axis=1))
    outs = layers(nodes, inits, "x0", c, n, "agg_", 200, "tokens_{layer}")
    last = outs[-1]
    # pose_enc from the camera token: [S, C] @ [C, 9] + bias (bias keeps quaternion ~ identity and fov ~ 1 rad)
    inits.append(const("cam_idx", np.array(0, dtype=np.int64)))
    nodes.append(helper.make_node("Gather", [last, "cam_idx"], ["cam_tok"], axis=1))
    inits.append(const("pose_w", rng_w((c, 9), 300, 0.02)))
    inits.append(const("pose_b", np.array([0.1, -0.05, 0.2, 0.0, 0.0, 0.0, 1.0, 1.0, 1.2], dtype=np.float32)))
    nodes.append(helper.make_node("MatMul", ["cam_tok", "pose_w"], ["pose_mm"]))
    nodes.append(helper.make_node("Add", ["pose_mm", "pose_b"], ["pose_enc"]))
    # depth: 1 + sigmoid(mean over channels), [S,1,H,W] -> [S,H,W,1]
    nodes.append(helper.make_node("ReduceMean", ["images"], ["img_mean"], axes=[1], keepdims=1))
    nodes.append(helper.make_node("Sigmoid", ["img_mean"], ["img_sig"]))
    inits.append(const("one", np.array(1.0, dtype=np.float32)))
    nodes.append(helper.make_node("Add", ["img_sig", "one"], ["depth_nchw"]))
    nodes.append(helper.make_node("Transpose", ["depth_nchw"], ["depth"], perm=[0, 2, 3, 1]))
    # depth_conf: 1 + exp(-mean), [S,H,W]
    nodes.append(helper.make_node("Neg", ["img_mean"], ["neg_mean"]))
    nodes.append(helper.make_node("Exp", ["neg_mean"], ["exp_mean"]))
    nodes.append(helper.make_node("Add", ["exp_mean", "one"], ["conf4"]))
    inits.append(const("ax1", np.array([1], dtype=np.int64)))
    nodes.append(helper.make_node("Squeeze", ["conf4", "ax1"], ["depth_conf"]))
    # world_points: images * depth, [S,3,H,W] -> [S,H,W,3]
    nodes.append(helper.make_node("Mul", ["images", "depth_nchw"], ["wp_nchw"]))
    nodes.append(helper.make_node("Transpose", ["wp_nchw"], ["world_points"], perm=[0, 2, 3, 1]))
    graph = helper.make_graph(
        nodes, "tiny_gfm",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, ["S", 3, "H", "W"])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["S", "H", "W", 1]),
         helper.make_tensor_value_info("depth_conf", TensorProto.FLOAT, ["S", "H", "W"]),
         helper.make_tensor_value_info("pose_enc", TensorProto.FLOAT, ["S", 9]),
         helper.make_tensor_value_info("world_points", TensorProto.FLOAT, ["S", "H", "W", 3])]
        + [helper.make_tensor_value_info(o, TensorProto.FLOAT, ["S", "T", c]) for o in outs],
        inits)
    save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)]), os.path.join(out, "tiny_gfm.onnx"))
    with open(os.path.join(out, "tiny_gfm.toml"), "w") as f:
        f.write(f"""family = "vggt"
name = "tiny-gfm"
patch_size = {patch}
layer_count = {n}
layer_outputs = "tokens_{{layer}}"
special_tokens = 5
token_dim = {c}

[[inputs]]
name = "images"
shape = ["S", 3, "H", "W"]
mean = [0.485, 0.456, 0.406]
std = [0.229, 0.224, 0.225]

[[outputs]]
name = "depth"
shape = ["S", "H", "W", 1]

[[outputs]]
name = "depth_conf"
shape = ["S", "H", "W"]

[[outputs]]
name = "pose_enc"
shape = ["S", 9]

[[outputs]]
name = "world_points"
shape = ["S", "H", "W", 3]
optional = true
""")
    return {"c": c, "layers": n}


def tiny_clip(out, d=8, vocab=49408, ctx=77):
    # image tower: mean over H, W -> [B,3] @ [3,d]
    nodes, inits = [], []
    nodes.append(helper.make_node("ReduceMean", ["pixel_values"], ["m"], axes=[2, 3], keepdims=0))
    inits.append(const("wi", rng_w((3, d), 400, 1.0)))
    nodes.append(helper.make_node("MatMul", ["m", "wi"], ["image_embeds"]))
    g = helper.make_graph(nodes, "tiny_clip_image",
                          [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, ["B", 3, 224, 224])],
                          [helper.make_tensor_value_info("image_embeds", TensorProto.FLOAT, ["B", d])], inits)
    save(helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)]), os.path.join(out, "tiny_clip_image.onnx"))
    with open(os.path.join(out, "tiny_clip_image.toml"), "w") as f:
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
    # text tower: gather -> mean over tokens
    nodes, inits = [], []
    inits.append(const("emb", rng_w((vocab, d), 401, 1.0)))
    nodes.append(helper.make_node("Gather", ["emb", "input_ids"], ["e"], axis=0))
    nodes.append(helper.make_node("ReduceMean", ["e"], ["text_embeds"], axes=[1], keepdims=0))
    g = helper.make_graph(nodes, "tiny_clip_text",
                          [helper.make_tensor_value_info("input_ids", TensorProto.INT64, ["B", ctx])],
                          [helper.make_tensor_value_info("text_embeds", TensorProto.FLOAT, ["B", d])], inits)
    save(helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)]), os.path.join(out, "tiny_clip_text.onnx"))
    with open(os.path.join(out, "tiny_clip_text.toml"), "w") as f:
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


def tiny_sam(out, n=4, d=8, vocab=49408, ctx=32):
    """image [1,3,H,W] + input_ids [1,T] -> masks [N,H,W] (logits), boxes [N,4] (xyxy px), scores [N]."""
    nodes, inits = [], []
    inits.append(const("emb", rng_w((vocab, d), 500, 1.0)))
    nodes.append(helper.make_node("Gather", ["emb", "input_ids"], ["e"], axis=0))
    nodes.append(helper.make_node("ReduceMean", ["e"], ["t"], axes=[1], keepdims=0))  # [1,d]
    nodes.append(helper.make_node("ReduceMean", ["image"], ["im"], axes=[2, 3], keepdims=0))  # [1,3]
    inits.append(const("wi", rng_w((3, d), 501, 1.0)))
    nodes.append(helper.make_node("MatMul", ["im", "wi"], ["imf"]))
    nodes.append(helper.make_node("Add", ["t", "imf"], ["f"]))  # [1,d]
    inits.append(const("q", rng_w((n, d), 502, 1.0)))
    nodes.append(helper.make_node("Transpose", ["f"], ["ft"], perm=[1, 0]))
    nodes.append(helper.make_node("MatMul", ["q", "ft"], ["logit"]))  # [n,1]
    inits.append(const("ax1", np.array([1], dtype=np.int64)))
    nodes.append(helper.make_node("Squeeze", ["logit", "ax1"], ["logit1"]))
    nodes.append(helper.make_node("Sigmoid", ["logit1"], ["scores"]))
    # masks: channel mean [1,1,H,W] -> [1,H,W] * a[n,1,1] + b[n,1,1]
    nodes.append(helper.make_node("ReduceMean", ["image"], ["cm"], axes=[1], keepdims=0))  # [1,H,W]
    inits.append(const("ma", rng_w((n, 1, 1), 503, 3.0)))
    inits.append(const("mb", rng_w((n, 1, 1), 504, 1.0)))
    nodes.append(helper.make_node("Mul", ["cm", "ma"], ["mm"]))
    nodes.append(helper.make_node("Add", ["mm", "mb"], ["masks"]))
    inits.append(const("boxes_c", np.array([[1, 2, 10, 12], [0, 0, 5, 5], [3, 1, 9, 7], [2, 2, 4, 8]], dtype=np.float32)[:n]))
    nodes.append(helper.make_node("Identity", ["boxes_c"], ["boxes"]))
    g = helper.make_graph(nodes, "tiny_sam",
                          [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "H", "W"]),
                           helper.make_tensor_value_info("input_ids", TensorProto.INT64, [1, ctx])],
                          [helper.make_tensor_value_info("masks", TensorProto.FLOAT, [n, "H", "W"]),
                           helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [n, 4]),
                           helper.make_tensor_value_info("scores", TensorProto.FLOAT, [n])], inits)
    save(helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)]), os.path.join(out, "tiny_sam.onnx"))
    with open(os.path.join(out, "tiny_sam.toml"), "w") as f:
        f.write(f"""family = "sam"
[[inputs]]
name = "image"
shape = [1, 3, "H", "W"]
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


def run(path, feeds):
    s = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    names = [o.name for o in s.get_outputs()]
    vals = s.run(names, feeds)
    return {n: {"shape": list(v.shape), "data": v.astype(np.float64).ravel().tolist()} for n, v in zip(names, vals)}


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    tiny_vit(out)
    tiny_gfm(out)
    tiny_clip(out)
    tiny_sam(out)
    ref = {
        "tiny_vit": run(os.path.join(out, "tiny_vit.onnx"), {"pixel_values": det((2, 3, 28, 42), 0.5)}),
        "tiny_gfm": run(os.path.join(out, "tiny_gfm.onnx"), {"images": det((3, 3, 28, 56), 1.5)}),
    }
    with open(os.path.join(out, "reference.json"), "w") as f:
        json.dump(ref, f)
    print(json.dumps({"ok": True, "dir": out}))


if __name__ == "__main__":
    main()
