"""Peer for regions::gmm: scikit-learn GaussianMixture(n_components=2) on 1-D data.

stdin: JSON {"data": [...], "init": {"means": [..], "variances": [..], "weights": [..]} | null,
             "tol": float, "max_iter": int, "reg_covar": float}
stdout: JSON {"means", "variances", "weights", "lower_bound", "n_iter", "converged"} sorted by mean.
With "init" the EM starts from those parameters (means_init, weights_init, precisions_init);
without it scikit-learn's own k-means init (random_state=0) is used.
"""
import json
import sys

import numpy as np
from sklearn.mixture import GaussianMixture

req = json.load(sys.stdin)
x = np.asarray(req["data"], dtype=np.float64).reshape(-1, 1)
kw = dict(n_components=2, covariance_type="full", tol=req["tol"], max_iter=req["max_iter"],
          reg_covar=req["reg_covar"], random_state=0)
init = req.get("init")
if init is not None:
    kw.update(means_init=np.asarray(init["means"]).reshape(2, 1),
              weights_init=np.asarray(init["weights"]),
              precisions_init=(1.0 / np.asarray(init["variances"])).reshape(2, 1, 1))
gm = GaussianMixture(**kw).fit(x)
order = np.argsort(gm.means_.ravel())
print(json.dumps({
    "means": gm.means_.ravel()[order].tolist(),
    "variances": gm.covariances_.ravel()[order].tolist(),
    "weights": gm.weights_[order].tolist(),
    "lower_bound": float(gm.lower_bound_),
    "n_iter": int(gm.n_iter_),
    "converged": bool(gm.converged_),
}))
