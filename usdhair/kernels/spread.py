"""Distance-based dynamic clumping: how far apart a render CV's three guides are.

The spread at a render CV is the largest distance between its triangle's three guide
points at the CV's normalized arc length, this frame. It is computed per (triangle,
grid sample); weights.at_cvs looks such per-triangle tables up per CV.
"""

import numpy as np
from numba import njit, prange


def triangle_spread(origins, triangles, out=None):
    """origins (3, G, M) guide points on the parameter grid, triangles (T, 3) -> (T, M) float32
    (into out (T * M,) float32 when given)."""
    origins = np.asarray(origins, dtype=np.float32)
    M = origins.shape[2]
    flat = np.ascontiguousarray(origins.reshape(3, -1))
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    if out is None:
        out = np.empty(len(triangles) * M, dtype=np.float32)
    _triangle_spread(flat, triangles, M, out)
    return out.reshape(len(triangles), M)


@njit(cache=True, nogil=True, parallel=True)
def _triangle_spread(origins, triangles, M, out):
    """origins (3, G * M) float32, triangles (T, 3) int64 -> out (T * M,) float32, in float32 arithmetic."""
    for t in prange(len(triangles)):
        for j in range(M):
            best = np.float32(0.0)
            for a, b in ((0, 1), (1, 2), (2, 0)):
                ca = triangles[t, a] * M + j
                cb = triangles[t, b] * M + j
                dx = origins[0, ca] - origins[0, cb]
                dy = origins[1, ca] - origins[1, cb]
                dz = origins[2, ca] - origins[2, cb]
                d = np.sqrt(dx * dx + dy * dy + dz * dz)
                best = d if a == 0 else max(best, d)
            out[t * M + j] = best
