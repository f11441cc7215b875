"""Reads a .rrd with the rerun-sdk package (rerun.experimental.RrdReader) and prints, as one JSON
line, the SDK version, the recordings' application ids and, per entity path of the first
recording, its static flag, its component columns and the instance count of each column (the
length of the last row's list)."""
import json
import sys

import rerun as rr
from rerun.experimental import RrdReader


def main() -> None:
    reader = RrdReader(sys.argv[1])
    recordings = reader.recordings()
    entities = {}
    for chunk in reader.stream().to_chunks():
        batch = chunk.to_record_batch()
        e = entities.setdefault(str(chunk.entity_path), {"static": True, "columns": {}})
        e["static"] = e["static"] and bool(chunk.is_static)
        for name in batch.schema.names:
            if name.startswith("rerun.controls"):
                continue
            rows = batch.column(name).to_pylist()
            last = rows[-1] if rows else None
            e["columns"][name] = len(last) if isinstance(last, list) else (0 if last is None else 1)
    print(json.dumps({
        "version": rr.__version__,
        "application_ids": [str(s.application_id) for s in recordings],
        "entities": entities,
    }))


if __name__ == "__main__":
    main()
