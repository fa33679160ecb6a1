"""Guide frames: a rotation-minimizing frame at every sample along every guide.

The frame at a guide's root takes its tangent from the guide and its second axis
from the edge to a connectivity neighbour's root, so it sees rotation about the
guide's own axis; it is carried along the guide by parallel transport (double
reflection). Everything is built from differences and dot products, so a rigid
motion of the groom moves every frame by that same motion.
"""

import numpy as np

from .connectivity import edges_of
from .geometry import normalize

TABLE_ROWS = 12  # origin (3), tangent (3), normal (3), binormal (3)


def root_neighbors(roots, tangents, triangles):
    """Choose, per guide, the neighbour whose root edge is most orthogonal to the root tangent.

    roots (G, 3), tangents (G, 3) unit, triangles (T, 3) -> (G,) int64, -1 where a guide has none.
    """
    out = np.full(len(roots), -1, dtype=np.int64)
    if len(triangles) == 0:
        return out
    e = edges_of(np.asarray(triangles))
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    vec = normalize(roots[dst] - roots[src])
    t = tangents[src]
    score = np.linalg.norm(vec - (vec * t).sum(axis=1, keepdims=True) * t, axis=1)
    order = np.lexsort((score, src))
    last = np.r_[src[order][1:] != src[order][:-1], True]
    out[src[order][last]] = dst[order][last]
    return out


def fallback_axes(tangents):
    """tangents (G, 3) -> (G, 3) the world axis least aligned with each tangent (guides without neighbours)."""
    axes = np.eye(3)[np.argmin(np.abs(tangents), axis=1)]
    return axes


def root_references(roots, neighbors, fallback):
    """roots (G, 3), neighbors (G,) from root_neighbors, fallback (G, 3) -> (G, 3) root reference vectors."""
    has = neighbors >= 0
    ref = fallback.astype(np.float64).copy()
    ref[has] = roots[neighbors[has]] - roots[has]
    return ref


def tangents_of(samples):
    """samples (G, M, 3) -> (G, M, 3) unit tangents (central differences, one-sided at the ends)."""
    tan = np.empty_like(samples)
    tan[:, 1:-1] = samples[:, 2:] - samples[:, :-2]
    tan[:, 0] = samples[:, 1] - samples[:, 0]
    tan[:, -1] = samples[:, -1] - samples[:, -2]
    return normalize(tan)


def guide_table(samples, reference, root_tangent):
    """Origins and parallel-transported frames along the guides.

    samples (G, M, 3) guide points at the parameter grid, reference (G, 3) root reference
    vectors, root_tangent (G, 3) the direction of each guide's first segment (the
    orientation at its root, independent of the grid) -> table (12, G * M) float64: rows 0-2 origin, 3-5 tangent, 6-8 normal,
    9-11 binormal; column g * M + j is guide g at grid sample j.
    """
    samples = np.asarray(samples, dtype=np.float64)
    G, M, _ = samples.shape
    tan = tangents_of(samples)
    tan[:, 0] = normalize(root_tangent)
    nrm = np.empty_like(samples)
    r = reference - (reference * tan[:, 0]).sum(axis=1, keepdims=True) * tan[:, 0]
    nrm[:, 0] = normalize(r)
    for j in range(M - 1):
        v1 = samples[:, j + 1] - samples[:, j]
        c1 = (v1 * v1).sum(axis=1, keepdims=True)
        c1 = np.where(c1 > 0, c1, 1.0)
        rl = nrm[:, j] - (2.0 / c1) * (v1 * nrm[:, j]).sum(axis=1, keepdims=True) * v1
        tl = tan[:, j] - (2.0 / c1) * (v1 * tan[:, j]).sum(axis=1, keepdims=True) * v1
        v2 = tan[:, j + 1] - tl
        c2 = (v2 * v2).sum(axis=1, keepdims=True)
        r = np.where(c2 > 1e-20, rl - (2.0 / np.where(c2 > 1e-20, c2, 1.0)) * (v2 * rl).sum(axis=1, keepdims=True) * v2, rl)
        t = tan[:, j + 1]
        nrm[:, j + 1] = normalize(r - (r * t).sum(axis=1, keepdims=True) * t)
    bin_ = np.cross(tan, nrm)
    table = np.concatenate([samples, tan, nrm, bin_], axis=2)  # (G, M, 12)
    return np.ascontiguousarray(table.reshape(G * M, TABLE_ROWS).T)
