"""Connectivity: triangulate the guide roots into the interpolation mesh."""

import numpy as np

from .geometry import normalize

FLATNESS = 0.05         # thinnest/widest spread below which the roots count as a flat patch
BRIDGE_SECOND_EDGE = 1.7  # a triangle whose 2nd-longest edge exceeds this x local spacing bridges a gap
BRIDGE_LONGEST_EDGE = 2.0  # ... or whose longest edge exceeds this x local spacing (boundary slivers)


def triangulate_roots(roots, uv=None):
    """Triangulate guide roots over the scalp.

    roots (G, 3) float, uv (G, 2) float or None (the roots' scalp UVs)
    -> triangles (T, 3) int32 of guide indices, counter-clockwise in the 2D
    parameterization used. Without UVs the roots are unfolded: a flat patch by
    its best-fit plane, a cap (head, hemisphere) by stereographic projection of
    its best-fit sphere, which keeps the Delaunay property of the surface.
    Triangles bridging gaps wider than the local guide spacing (partings, separate
    patches) and boundary slivers are dropped.
    """
    from scipy.spatial import Delaunay  # here: ~0.3 s to import, and a shot with hair:connectivity never needs it

    roots = np.asarray(roots, dtype=np.float64)
    if len(roots) < 3:
        return np.zeros((0, 3), dtype=np.int32)
    flat = np.asarray(uv, dtype=np.float64) if uv is not None else unfold(roots)
    try:
        tris = Delaunay(flat).simplices
    except Exception:  # all roots collinear in the parameterization (QhullError)
        return np.zeros((0, 3), dtype=np.int32)
    p = flat[tris]
    area = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    tris = np.where((area < 0)[:, None], tris[:, [0, 2, 1]], tris)
    return drop_bridges(roots, tris).astype(np.int32)


def unfold(roots):
    """roots (G, 3) -> (G, 2) a planar parameterization of the root surface."""
    centered = roots - roots.mean(axis=0)
    _, s, vt = np.linalg.svd(centered, full_matrices=False)
    if s[2] <= FLATNESS * s[0]:
        return centered @ vt[:2].T
    # Best-fit sphere: |p|^2 = 2 c.p + k, linear least squares in (c, k).
    A = np.hstack([2.0 * centered, np.ones((len(roots), 1))])
    sol, *_ = np.linalg.lstsq(A, (centered ** 2).sum(axis=1), rcond=None)
    center = sol[:3]
    dirs = normalize(centered - center)
    pole = dirs.mean(axis=0)
    if np.linalg.norm(pole) < 1e-3:  # roots all around the sphere: no cap to unfold
        return centered @ vt[:2].T
    pole = normalize(pole)
    e1 = normalize(np.cross(pole, vt[2] if abs(vt[2] @ pole) < 0.9 else vt[0]))
    e2 = np.cross(pole, e1)
    z = dirs @ pole
    return np.stack([dirs @ e1, dirs @ e2], axis=1) / np.maximum(1.0 + z, 1e-6)[:, None]


def drop_bridges(roots, tris):
    """roots (G, 3), tris (T, 3) -> the triangles that bridge no gap (edge lengths vs local spacing)."""
    from scipy.spatial import cKDTree

    k = min(7, len(roots))
    dist, _ = cKDTree(roots).query(roots, k=k)
    spacing = np.median(dist[:, 1:], axis=1)  # median distance to the 6 nearest neighbours
    p = roots[tris]
    edges = np.sort(np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2), axis=1)
    local = spacing[tris].mean(axis=1)
    keep = (edges[:, 1] <= BRIDGE_SECOND_EDGE * local) & (edges[:, 2] <= BRIDGE_LONGEST_EDGE * local)
    return tris[keep]


def edges_of(triangles):
    """triangles (T, 3) -> unique undirected edges (E, 2) int, smaller index first."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)
