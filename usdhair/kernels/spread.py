"""Distance-based dynamic clumping: how far apart a render CV's three guides are.

The spread at a render CV is the largest distance between its triangle's three guide
points at the CV's normalized arc length, this frame. It is computed per (triangle,
grid sample); weights.at_cvs looks such per-triangle tables up per CV.
"""

import numpy as np


def triangle_spread(origins, triangles):
    """origins (3, G, M) guide points on the parameter grid, triangles (T, 3) -> (T, M) float32."""
    p = [origins[:, triangles[:, k], :] for k in range(3)]  # each (3, T, M)
    d = [np.sqrt(((p[a] - p[b]) ** 2).sum(axis=0)) for a, b in ((0, 1), (1, 2), (2, 0))]
    return np.maximum(np.maximum(d[0], d[1]), d[2]).astype(np.float32)
