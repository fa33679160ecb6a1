"""Small vectorized geometry helpers shared by the kernels."""

import numpy as np


def normalize(v, eps=1e-12):
    """v (..., 3) -> unit vectors (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def plane_barycentrics(p, a, b, c):
    """Barycentrics of p's projection onto the plane of triangle (a, b, c), unclamped.

    p, a, b, c (..., 3) -> (bary (..., 3), distance to the plane (...,)). Degenerate
    triangles get bary -1 (never inside) and infinite distance.
    """
    ab, ac, ap = b - a, c - a, p - a
    d00 = np.einsum("...i,...i", ab, ab)
    d01 = np.einsum("...i,...i", ab, ac)
    d11 = np.einsum("...i,...i", ac, ac)
    d20 = np.einsum("...i,...i", ap, ab)
    d21 = np.einsum("...i,...i", ap, ac)
    den = d00 * d11 - d01 * d01
    ok = np.abs(den) > 1e-30 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / safe, -1.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / safe, -1.0)
    off = ap - v[..., None] * ab - w[..., None] * ac
    dist = np.where(ok, np.sqrt(np.einsum("...i,...i", off, off)), np.inf)
    return np.stack([1.0 - v - w, v, w], axis=-1), dist


def closest_point_barycentrics(p, a, b, c):
    """Barycentric weights of the point of triangle (a, b, c) closest to p.

    p, a, b, c (..., 3) -> (bary (..., 3) non-negative, summing to 1; distance (...,)).
    Degenerate triangles fall back to their closest edge.
    """
    shape = np.broadcast_shapes(p.shape, a.shape, b.shape, c.shape)[:-1]
    bary, plane_dist = plane_barycentrics(p, a, b, c)
    inside = (bary >= 0.0).all(axis=-1)
    # Outside (or degenerate): the closest point lies on one of the three edges.
    best_bary = np.zeros(shape + (3,))
    best_dist = np.full(shape, np.inf)
    corners = (a, b, c)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        e = corners[j] - corners[i]
        ee = np.einsum("...i,...i", e, e)
        t = np.clip(np.einsum("...i,...i", p - corners[i], e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        q = corners[i] + t[..., None] * e - p
        dist = np.sqrt(np.einsum("...i,...i", q, q))
        better = dist < best_dist
        best_bary[..., i] = np.where(better, 1.0 - t, best_bary[..., i])
        best_bary[..., j] = np.where(better, t, best_bary[..., j])
        best_bary[..., 3 - i - j] = np.where(better, 0.0, best_bary[..., 3 - i - j])
        best_dist = np.where(better, dist, best_dist)
    return np.where(inside[..., None], bary, best_bary), np.where(inside, plane_dist, best_dist)


def fan_triangulate(face_counts):
    """face_counts (F,) -> (T, 3) int64 positions in faceVertexIndices of each fan triangle."""
    face_counts = np.asarray(face_counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(face_counts)[:-1]])
    ntri = np.maximum(face_counts - 2, 0)
    first = np.repeat(starts, ntri)
    local = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    return np.stack([first, first + local + 1, first + local + 2], axis=1)



def bounds(points, block=64):
    """points (N, 3) -> (lo (3,), hi (3,)). Reduces blocks of rows first: numpy reduces axis 0 of (N, 3) slowly."""
    points = np.asarray(points)
    m = len(points) // block * block
    if m == 0:
        return points.min(axis=0), points.max(axis=0)
    head = points[:m].reshape(-1, 3 * block)
    lo = np.concatenate([head.min(axis=0).reshape(-1, 3), points[m:]]).min(axis=0)
    hi = np.concatenate([head.max(axis=0).reshape(-1, 3), points[m:]]).max(axis=0)
    return lo, hi
