"""Loads a Spark-DSG JSON with spark_dsg's own loader and prints what it holds as one JSON line.

Usage: spark_dsg_load.py FILE.json
Output: per layer (objects 2, places 3, rooms 4) the node count and intralayer edge count; interlayer
edges by (layer, layer) pair; places with more than one room parent; and the first object's
name, position and bounding box as spark_dsg parsed them.
"""
import json
import sys

import spark_dsg as dsg


def main() -> None:
    g = dsg.DynamicSceneGraph.load(sys.argv[1])
    layers = {}
    for name, lid in [("objects", dsg.DsgLayers.OBJECTS), ("places", dsg.DsgLayers.PLACES),
                      ("rooms", dsg.DsgLayers.ROOMS)]:
        layer = g.get_layer(lid)
        layers[name] = {"nodes": layer.num_nodes(), "edges": layer.num_edges()}
    inter = {}
    for e in g.interlayer_edges:
        a = g.get_node(e.source).layer
        b = g.get_node(e.target).layer
        la = getattr(a, "layer", a)
        lb = getattr(b, "layer", b)
        key = "-".join(str(x) for x in sorted([int(la), int(lb)]))
        inter[key] = inter.get(key, 0) + 1
    objects = []
    for node in g.get_layer(dsg.DsgLayers.OBJECTS).nodes:
        a = node.attributes
        bb = a.bounding_box
        objects.append({
            "name": a.name,
            "position": [float(x) for x in a.position],
            "dimensions": [float(x) for x in bb.dimensions],
            "center": [float(x) for x in bb.world_P_center],
            "bbox_type": str(bb.type),
            "metadata": json.loads(json.dumps(dict(a.metadata.get()), default=list)),
        })
    rooms = sorted(node.attributes.name for node in g.get_layer(dsg.DsgLayers.ROOMS).nodes)
    print(json.dumps({
        "num_nodes": g.num_nodes(),
        "num_edges": g.num_edges(),
        "layers": layers,
        "interlayer": inter,
        "objects": sorted(objects, key=lambda o: o["name"]),
        "rooms": rooms,
    }))


if __name__ == "__main__":
    main()
