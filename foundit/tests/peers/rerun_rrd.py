"""Reads a .rrd with the rerun-sdk package's own reader (rerun.experimental.RrdReader, rerun-sdk
0.36.3) and prints one JSON line:

- "version": rr.__version__; "application_ids": of every recording store in the file;
- "footer": whether the file ends with the footer/manifest that a finished recording has (the
  reader's random-access `store()` opens it; a cut-off file only streams), "chunks" (chunks
  streamed) and "manifest_chunks" (chunks the manifest lists, 0 without a footer);
- "entities": per entity path of the first recording, "static" (all its chunks static), "rows"
  (rows over all its chunks) and, per component column (e.g. "Points3D:positions"), the latest
  row's value summarised as {"count": instances} plus, where the value allows it:
  "lengths" (points per strip, for LineStrips3D:strips), "sum" (component-wise sum of fixed-size
  float vectors, e.g. positions, centres, half sizes, quaternions) and "labels" (text lists).

Nothing is interpreted here: the Rust test compares these numbers with the scene graph.
"""
import json
import math
import sys

import rerun as rr
from rerun.experimental import RrdReader


def is_vec(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, (int, float)) for x in v)


def summarise(value) -> dict:
    if value is None:
        return {"count": 0}
    if not isinstance(value, list):
        return {"count": 1}
    out = {"count": len(value)}
    if value and all(isinstance(v, str) for v in value):
        out["labels"] = value
    elif value and all(is_vec(v) for v in value) and len({len(v) for v in value}) == 1:
        out["sum"] = [math.fsum(v[i] for v in value) for i in range(len(value[0]))]
    elif value and all(isinstance(v, list) and all(is_vec(p) for p in v) for v in value):
        out["lengths"] = [len(v) for v in value]
        out["sum"] = [math.fsum(p[i] for v in value for p in v) for i in range(3)]
    return out


def main() -> None:
    reader = RrdReader(sys.argv[1])
    recordings = reader.recordings()
    try:
        manifest_chunks = len(reader.store())
    except (ValueError, RuntimeError):
        manifest_chunks = None
    chunks = reader.stream().to_chunks()
    entities = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        e = entities.setdefault(
            str(chunk.entity_path), {"static": True, "rows": 0, "columns": {}}
        )
        e["static"] = e["static"] and bool(chunk.is_static)
        e["rows"] += batch.num_rows
        for name in batch.schema.names:
            if name.startswith("rerun.controls"):
                continue
            rows = batch.column(name).to_pylist()
            if rows:
                e["columns"][name] = summarise(rows[-1])
    print(
        json.dumps(
            {
                "version": rr.__version__,
                "application_ids": [str(s.application_id) for s in recordings],
                "footer": manifest_chunks is not None,
                "chunks": len(chunks),
                "manifest_chunks": manifest_chunks or 0,
                "entities": entities,
            }
        )
    )


if __name__ == "__main__":
    main()
