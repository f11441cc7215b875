"""Reference values from gtsam.SL4 for sl4-graph's peer test (prints one JSON object).

For random tangent vectors (seeded): Expmap, Logmap (near and far from the identity), retract,
localCoordinates, AdjointMap, and the Hat basis.
"""
import json

import gtsam
import numpy as np

rng = np.random.default_rng(7)
cases = []
for k in range(12):
    scale = [0.05, 0.3, 0.8, 1.5][k % 4]
    xi = rng.normal(size=15) * scale / np.sqrt(15) * 3
    eta = rng.normal(size=15) * 0.3
    v = rng.normal(size=15) * 0.1
    a = gtsam.SL4.Expmap(xi)
    b = gtsam.SL4.Expmap(eta)
    cases.append({
        "xi": xi.tolist(),
        "eta": eta.tolist(),
        "v": v.tolist(),
        "exp_xi": a.matrix().reshape(-1).tolist(),
        "log_exp_xi": gtsam.SL4.Logmap(a).tolist(),
        "local_a_b": a.localCoordinates(b).tolist(),
        "retract_a_v": a.retract(v).matrix().reshape(-1).tolist(),
        "adjoint_a": a.AdjointMap().reshape(-1).tolist(),
        "between_a_b": a.between(b).matrix().reshape(-1).tolist(),
    })
hat = [gtsam.SL4.Hat(np.eye(15)[k]).reshape(-1).tolist() for k in range(15)]
m = rng.normal(size=(4, 4))
print(json.dumps({"cases": cases, "hat": hat, "m": m.reshape(-1).tolist(), "vee_m": gtsam.SL4.Vee(m).tolist(),
                  "normalized": gtsam.SL4(m @ m.T + np.eye(4)).matrix().reshape(-1).tolist(),
                  "normalize_input": (m @ m.T + np.eye(4)).reshape(-1).tolist()}))
