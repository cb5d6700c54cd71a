"""An independent statement of the chance clearance radius for the horizon planners' tests
(test_horizon, test_convex_lifted): written out with SciPy, not with models.clearance."""

import numpy as np


def chance_radius_m(request, positions_m, d_min_m, confidence):
    """The chance radius d_min + z sigma_n written out here: z from SciPy's normal
    quantile, sigma_n the predicted position standard deviation along each planned
    position's line to its stage's predicted target F^(j+1) x_{k|k}."""
    from scipy.stats import norm

    x, centres = request.posterior.x, []
    for _ in range(len(positions_m)):
        x = request.cost.F @ x
        centres.append(x[[0, 2]])
    offset = positions_m - np.array(centres)[:, None, :]
    n = offset / np.linalg.norm(offset, axis=-1, keepdims=True)
    block = request.predicted.P[np.ix_([0, 2], [0, 2])]
    sigma = np.sqrt(np.einsum("...i,ij,...j->...", n, block, n))
    return d_min_m + norm.ppf(confidence) * sigma, np.linalg.norm(offset, axis=-1)
