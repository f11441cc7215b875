"""Peer for regions::louvain: networkx louvain_communities and modularity.

argv[1]: "karate" (networkx's karate club, unweighted) or "places:SIDE:ROOM:WALLS:SEED" (the
places-like graph of fixtures.py, weight = 1/distance). argv[2]: resolution. argv[3]: seeds (comma list).
stdout: JSON {"nodes", "edges": [[i, j, w]...] (karate only), "n_edges", "modularity": [per seed]}.
"""
import json
import os
import sys

import networkx as nx

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fixtures  # noqa: E402

spec, resolution = sys.argv[1], float(sys.argv[2])
seeds = [int(s) for s in sys.argv[3].split(",")]
out = {}
if spec == "karate":
    g = nx.karate_club_graph()
    for u, v in g.edges():
        g[u][v]["weight"] = 1.0
    out["edges"] = [[u, v, 1.0] for u, v in g.edges()]
else:
    _, side, room, walls, seed = spec.split(":")
    pos, edges, _ = fixtures.places_like_graph(int(side), int(room), walls == "1", int(seed))
    g = nx.Graph()
    g.add_nodes_from(range(len(pos)))
    g.add_weighted_edges_from(edges)
out["nodes"] = g.number_of_nodes()
out["n_edges"] = g.number_of_edges()
out["edge_weight_sum"] = sum(w for _, _, w in g.edges(data="weight"))
mods = []
for s in seeds:
    comms = nx.community.louvain_communities(g, weight="weight", resolution=resolution, seed=s)
    mods.append(nx.community.modularity(g, comms, weight="weight", resolution=resolution))
out["modularity"] = mods
print(json.dumps(out))
