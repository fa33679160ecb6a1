"""Binding: which connectivity triangle each render hair root lies in, and where."""

import numpy as np
from scipy.spatial import cKDTree

from .geometry import closest_point_barycentrics, plane_barycentrics

CANDIDATES = 12  # nearest triangles (by centroid) searched per point


def centroid_tree(vertices, triangles):
    """A KD-tree of the triangles' centroids, for nearest_triangle's repeated queries."""
    return cKDTree(np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)].mean(axis=1))


def nearest_triangle(points, vertices, triangles, chunk=16384, tree=None):
    """The triangle closest to each point and the barycentrics of the closest point on it.

    points (Q, 3), vertices (V, 3), triangles (T, 3) int, tree from centroid_tree (built
    here when None) -> (tri (Q,) int64, bary (Q, 3) float64 non-negative, summing to 1).
    Inside a triangle the barycentrics are those of the point's projection; outside they
    are clamped.
    """
    points = np.asarray(points, dtype=np.float64)
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)]  # (T, 3, 3)
    k = min(CANDIDATES, len(corners))
    tree = centroid_tree(vertices, triangles) if tree is None else tree
    _, cand = tree.query(points, k=k)
    cand = cand.reshape(len(points), k)
    tri = np.empty(len(points), dtype=np.int64)
    bary = np.empty((len(points), 3))
    for s in range(0, len(points), chunk):
        e = min(len(points), s + chunk)
        p, c = points[s:e, None, :], corners[cand[s:e]]  # (n, 1, 3), (n, k, 3, 3)
        b, dist = plane_barycentrics(p, c[:, :, 0], c[:, :, 1], c[:, :, 2])
        dist = np.where((b >= 0.0).all(axis=2), dist, np.inf)  # projections inside a candidate
        outside = ~np.isfinite(dist).any(axis=1)
        if outside.any():  # only these need the clamped closest point
            ob, od = closest_point_barycentrics(p[outside], c[outside, :, 0], c[outside, :, 1], c[outside, :, 2])
            b[outside], dist[outside] = ob, od
        best = np.argmin(dist, axis=1)
        rows = np.arange(e - s)
        tri[s:e] = cand[s:e][rows, best]
        bary[s:e] = b[rows, best]
    return tri, bary / bary.sum(axis=1, keepdims=True)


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
