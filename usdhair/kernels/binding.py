"""Binding: which connectivity triangle each render hair root lies in, and where."""

import numpy as np
from scipy.spatial import cKDTree

from .geometry import closest_point_barycentrics

CANDIDATES = 12  # nearest triangles (by centroid) searched per point


def nearest_triangle(points, vertices, triangles):
    """The triangle closest to each point and the barycentrics of the closest point on it.

    points (Q, 3), vertices (V, 3), triangles (T, 3) int -> (tri (Q,) int64,
    bary (Q, 3) float64 non-negative, summing to 1). Inside a triangle the
    barycentrics are those of the point's projection; outside they are clamped.
    """
    points = np.asarray(points, dtype=np.float64)
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(triangles)]  # (T, 3, 3)
    k = min(CANDIDATES, len(corners))
    _, cand = cKDTree(corners.mean(axis=1)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    c = corners[cand]  # (Q, k, 3, 3)
    bary, dist = closest_point_barycentrics(points[:, None, :], c[:, :, 0], c[:, :, 1], c[:, :, 2])
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(points))
    bary = bary[rows, best]
    return cand[rows, best], bary / bary.sum(axis=1, keepdims=True)


def bind(roots, guide_roots, triangles):
    """Bind render roots to connectivity triangles.

    roots (R, 3), guide_roots (G, 3), triangles (T, 3) int guide indices
    -> (guides (R, 3) int32 the bound triangle's guides,
        weights (R, 3) float32 barycentric, non-negative, summing to 1).
    A root outside the triangulation binds to the nearest triangle, clamped.
    """
    tri, bary = nearest_triangle(roots, guide_roots, triangles)
    return np.asarray(triangles)[tri].astype(np.int32), bary.astype(np.float32)
