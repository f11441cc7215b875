"""Independent MiniLM-L6 reference: tokenization from vocab.txt (BERT basic + WordPiece, written here)
and a numpy forward pass from the same model.safetensors (header parsed by hand), mean pooling over
the attention mask of a 128-padded batch, L2 normalization.

usage: minilm_numpy.py MODEL_DIR "sentence 1" "sentence 2" ...  -> JSON {"ids": [...], "embeddings": [...]}
"""
import json
import math
import struct
import sys
import unicodedata

import numpy as np


def load_safetensors(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        base = 8 + n
        out = {}
        for k, v in header.items():
            if k == "__metadata__":
                continue
            dt = {"F32": np.float32, "I64": np.int64, "F16": np.float16}[v["dtype"]]
            s, e = v["data_offsets"]
            f.seek(base + s)
            out[k] = np.frombuffer(f.read(e - s), dtype=dt).reshape(v["shape"])
    return out


def basic_tokens(text):
    text = "".join(" " if c.isspace() else c for c in text if not (c == "\x00" or c == "\ufffd" or (unicodedata.category(c).startswith("C") and c not in "\t\n\r")))
    text = text.lower()
    text = "".join(c for c in unicodedata.normalize("NFD", text) if unicodedata.category(c) != "Mn")
    out = []
    for word in text.split():
        cur = ""
        for c in word:
            cp = ord(c)
            punct = (33 <= cp <= 47) or (58 <= cp <= 64) or (91 <= cp <= 96) or (123 <= cp <= 126) or unicodedata.category(c).startswith("P")
            if punct:
                if cur:
                    out.append(cur)
                    cur = ""
                out.append(c)
            else:
                cur += c
        if cur:
            out.append(cur)
    return out


def wordpiece(word, vocab):
    if len(word) > 100:
        return [vocab["[UNK]"]]
    ids, start = [], 0
    while start < len(word):
        end, found = len(word), None
        while start < end:
            s = word[start:end]
            if start > 0:
                s = "##" + s
            if s in vocab:
                found = vocab[s]
                break
            end -= 1
        if found is None:
            return [vocab["[UNK]"]]
        ids.append(found)
        start = end
    return ids


def layer_norm(x, g, b, eps=1e-12):
    m = x.mean(-1, keepdims=True)
    v = ((x - m) ** 2).mean(-1, keepdims=True)
    return (x - m) / np.sqrt(v + eps) * g + b


def gelu(x):
    erf = np.vectorize(math.erf)
    return 0.5 * x * (1.0 + erf(x / math.sqrt(2.0)))


def main():
    d = sys.argv[1]
    texts = sys.argv[2:]
    vocab = {}
    with open(f"{d}/vocab.txt", encoding="utf-8") as f:
        for i, line in enumerate(f):
            vocab[line.rstrip("\n")] = i
    w = {k: v.astype(np.float64) for k, v in load_safetensors(f"{d}/model.safetensors").items() if v.dtype != np.int64}
    L = 128
    all_ids, embs = [], []
    for t in texts:
        ids = [vocab["[CLS]"]]
        for tok in basic_tokens(t):
            ids += wordpiece(tok, vocab)
        ids = ids[: L - 1] + [vocab["[SEP]"]]
        all_ids.append(ids)
        n = len(ids)
        padded = np.array(ids + [0] * (L - n))
        mask = np.array([1.0] * n + [0.0] * (L - n))
        x = w["embeddings.word_embeddings.weight"][padded] + w["embeddings.position_embeddings.weight"][:L] + w["embeddings.token_type_embeddings.weight"][0]
        x = layer_norm(x, w["embeddings.LayerNorm.weight"], w["embeddings.LayerNorm.bias"])
        bias = (1.0 - mask)[None, None, :] * -1e9
        for l in range(6):
            p = f"encoder.layer.{l}."
            lin = lambda h, name: h @ w[p + name + ".weight"].T + w[p + name + ".bias"]
            q = lin(x, "attention.self.query").reshape(L, 12, 32).transpose(1, 0, 2)
            k = lin(x, "attention.self.key").reshape(L, 12, 32).transpose(1, 0, 2)
            v = lin(x, "attention.self.value").reshape(L, 12, 32).transpose(1, 0, 2)
            s = q @ k.transpose(0, 2, 1) / math.sqrt(32) + bias
            s = np.exp(s - s.max(-1, keepdims=True))
            s /= s.sum(-1, keepdims=True)
            ctx = (s @ v).transpose(1, 0, 2).reshape(L, 384)
            x = layer_norm(lin(ctx, "attention.output.dense") + x, w[p + "attention.output.LayerNorm.weight"], w[p + "attention.output.LayerNorm.bias"])
            hdn = gelu(lin(x, "intermediate.dense"))
            x = layer_norm(lin(hdn, "output.dense") + x, w[p + "output.LayerNorm.weight"], w[p + "output.LayerNorm.bias"])
        e = (x * mask[:, None]).sum(0) / mask.sum()
        embs.append((e / np.linalg.norm(e)).tolist())
    print(json.dumps({"ids": all_ids, "embeddings": embs}))


if __name__ == "__main__":
    main()
