"""Binding: which connectivity triangle each render hair root lies in, and where."""

import numpy as np
from numba import njit, prange

CANDIDATES = 12  # nearest triangles (by centroid) searched per point


def centroid_tree(vertices, triangles):
    """A KD-tree of the triangles' centroids, for nearest_triangle's repeated queries."""
    from scipy.spatial import cKDTree  # here: scipy.spatial takes ~0.3 s to import, and a bound shot never needs it

    return cKDTree(np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)].mean(axis=1))


def nearest_triangle(points, vertices, triangles, chunk=None, tree=None):
    """The triangle closest to each point and the barycentrics of the closest point on it.

    points (Q, 3), vertices (V, 3), triangles (T, 3) int, tree from centroid_tree (built
    here when None) -> (tri (Q,) int64, bary (Q, 3) float64 non-negative, summing to 1).
    Among the CANDIDATES triangles nearest by centroid: the nearest one the point projects
    into (barycentrics of the projection), else, when it projects into none, the one with the
    nearest clamped closest point. Degenerate triangles fall back to their closest edge.
    (chunk is ignored: the candidate tests are compiled and run per point.)
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    triangles = np.ascontiguousarray(triangles, dtype=np.int64)
    k = min(CANDIDATES, len(triangles))
    tree = centroid_tree(vertices, triangles) if tree is None else tree
    _, cand = tree.query(points, k=k, workers=-1)
    cand = np.ascontiguousarray(np.asarray(cand, dtype=np.int64).reshape(len(points), k))
    tri = np.empty(len(points), dtype=np.int64)
    bary = np.empty((len(points), 3))
    _nearest(points, vertices, triangles, cand, tri, bary)
    return tri, bary


@njit(cache=True, nogil=True, inline="always")
def _plane(p, a, b, c):
    """Barycentrics (u, v, w) of p's projection on the plane of (a, b, c) and its distance; degenerate:
    (-1, -1, -1), inf."""
    ab0, ab1, ab2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    ac0, ac1, ac2 = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    ap0, ap1, ap2 = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    d00 = ab0 * ab0 + ab1 * ab1 + ab2 * ab2
    d01 = ab0 * ac0 + ab1 * ac1 + ab2 * ac2
    d11 = ac0 * ac0 + ac1 * ac1 + ac2 * ac2
    d20 = ap0 * ab0 + ap1 * ab1 + ap2 * ab2
    d21 = ap0 * ac0 + ap1 * ac1 + ap2 * ac2
    den = d00 * d11 - d01 * d01
    if not abs(den) > 1e-30 * max(d00 * d11, 1e-300):
        return -1.0, -1.0, -1.0, np.inf
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    o0, o1, o2 = ap0 - v * ab0 - w * ac0, ap1 - v * ab1 - w * ac1, ap2 - v * ab2 - w * ac2
    return 1.0 - v - w, v, w, np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)


@njit(cache=True, nogil=True, inline="always")
def _closest_on_edges(p, corners):
    """The clamped closest point on the triangle's edges: barycentrics and distance."""
    best = np.inf
    bu = bv = bw = 0.0
    for i in range(3):
        j = (i + 1) % 3
        e0, e1, e2 = corners[j, 0] - corners[i, 0], corners[j, 1] - corners[i, 1], corners[j, 2] - corners[i, 2]
        ee = e0 * e0 + e1 * e1 + e2 * e2
        t = ((p[0] - corners[i, 0]) * e0 + (p[1] - corners[i, 1]) * e1 + (p[2] - corners[i, 2]) * e2) / (
            ee if ee > 0 else 1.0)
        t = min(max(t, 0.0), 1.0)
        q0 = corners[i, 0] + t * e0 - p[0]
        q1 = corners[i, 1] + t * e1 - p[1]
        q2 = corners[i, 2] + t * e2 - p[2]
        d = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        if d < best:
            best = d
            x = np.zeros(3)
            x[i], x[j] = 1.0 - t, t
            bu, bv, bw = x[0], x[1], x[2]
    return bu, bv, bw, best


@njit(cache=True, nogil=True, parallel=True)
def _nearest(points, vertices, triangles, cand, tri, bary):
    Q, k = cand.shape
    for q in prange(Q):
        p = points[q]
        corners = np.empty((3, 3))
        best, bu, bv, bw, bt = np.inf, 0.0, 0.0, 0.0, cand[q, 0]
        for pass_ in range(2):  # 0: projections inside a candidate; 1 (none inside): clamped closest points
            for c in range(k):
                t = cand[q, c]
                for i in range(3):
                    corners[i] = vertices[triangles[t, i]]
                u, v, w, d = _plane(p, corners[0], corners[1], corners[2])
                inside = u >= 0.0 and v >= 0.0 and w >= 0.0
                if pass_ == 1 and not inside:
                    u, v, w, d = _closest_on_edges(p, corners)
                elif not inside:
                    continue
                if d < best:
                    best, bu, bv, bw, bt = d, u, v, w, t
            if best < np.inf:
                break
        s = bu + bv + bw
        tri[q] = bt
        bary[q, 0], bary[q, 1], bary[q, 2] = bu / s, bv / s, bw / s


def bind(roots, guide_roots, triangles):
    """Bind render roots to connectivity triangles.

    roots (R, 3), guide_roots (G, 3), triangles (T, 3) int guide indices
    -> (guides (R, 3) int32 the bound triangle's guides,
        weights (R, 3) float32 barycentric, non-negative, summing to 1).
    A root outside the triangulation binds to the nearest triangle, clamped.
    """
    tri, bary = nearest_triangle(roots, guide_roots, triangles)
    return np.asarray(triangles)[tri].astype(np.int32), bary.astype(np.float32)


def triangle_of(hair_guides, triangles):
    """Match each hair's guide triple to its connectivity triangle.

    hair_guides (H, 3) int, triangles (T, 3) int -> (tri (H,) int64, order (H, 3) int64) with
    triangles[tri][h, k] == hair_guides[h, order[h, k]]; tri is -1 where no triangle matches.
    """
    hair_guides = np.asarray(hair_guides, dtype=np.int64)
    triangles = np.asarray(triangles, dtype=np.int64)
    n = max(int(hair_guides.max(initial=0)), int(triangles.max(initial=0))) + 1
    def key(t):
        s = np.sort(t, axis=1)
        return (s[:, 0] * n + s[:, 1]) * n + s[:, 2]
    tkeys = key(triangles)
    sorter = np.argsort(tkeys)
    pos = np.clip(np.searchsorted(tkeys, key(hair_guides), sorter=sorter), 0, len(tkeys) - 1)
    tri = sorter[pos]
    tri = np.where(tkeys[tri] == key(hair_guides), tri, -1)
    corners = triangles[np.maximum(tri, 0)]
    order = np.argmax(corners[:, :, None] == hair_guides[:, None, :], axis=2)
    return tri, order
