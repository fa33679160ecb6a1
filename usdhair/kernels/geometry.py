"""Small vectorized geometry helpers shared by the kernels."""

import numpy as np


def normalize(v, eps=1e-12):
    """v (..., 3) -> unit vectors (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def closest_point_barycentrics(p, a, b, c):
    """Barycentric weights of the point of triangle (a, b, c) closest to p.

    p, a, b, c (..., 3) -> (bary (..., 3) non-negative, summing to 1; distance (...,)).
    Degenerate triangles fall back to their closest edge.
    """
    shape = np.broadcast_shapes(p.shape, a.shape, b.shape, c.shape)[:-1]
    ab, ac, ap = b - a, c - a, p - a
    d00 = np.einsum("...i,...i", ab, ab)
    d01 = np.einsum("...i,...i", ab, ac)
    d11 = np.einsum("...i,...i", ac, ac)
    d20 = np.einsum("...i,...i", ap, ab)
    d21 = np.einsum("...i,...i", ap, ac)
    den = d00 * d11 - d01 * d01
    ok = np.abs(den) > 1e-30 * np.maximum(d00 * d11, 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(ok, (d11 * d20 - d01 * d21) / np.where(ok, den, 1.0), -1.0)
        w = np.where(ok, (d00 * d21 - d01 * d20) / np.where(ok, den, 1.0), -1.0)
    bary = np.stack([1.0 - v - w, v, w], axis=-1)
    inside = ok & (bary >= 0.0).all(axis=-1)

    # Outside (or degenerate): the closest point lies on one of the three edges.
    best_bary = bary.copy()
    best_dist = np.full(shape, np.inf)
    corners = (a, b, c)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        e = corners[j] - corners[i]
        ee = np.einsum("...i,...i", e, e)
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.clip(np.einsum("...i,...i", p - corners[i], e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        q = corners[i] + t[..., None] * e
        dist = np.linalg.norm(p - q, axis=-1)
        better = dist < best_dist
        edge_bary = np.zeros(shape + (3,))
        edge_bary[..., i] = 1.0 - t
        edge_bary[..., j] = t
        best_bary = np.where(better[..., None], edge_bary, best_bary)
        best_dist = np.where(better, dist, best_dist)
    plane_point = a + bary[..., 1:2] * ab + bary[..., 2:3] * ac
    inside_dist = np.linalg.norm(p - plane_point, axis=-1)
    bary = np.where(inside[..., None], bary, best_bary)
    dist = np.where(inside, inside_dist, best_dist)
    return bary, dist


def fan_triangulate(face_counts):
    """face_counts (F,) -> (T, 3) int64 positions in faceVertexIndices of each fan triangle."""
    face_counts = np.asarray(face_counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(face_counts)[:-1]])
    ntri = np.maximum(face_counts - 2, 0)
    first = np.repeat(starts, ntri)
    local = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    return np.stack([first, first + local + 1, first + local + 2], axis=1)
