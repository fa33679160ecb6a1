"""Small vectorized geometry helpers shared by the kernels."""

import numpy as np


def normalize(v, eps=1e-12):
    """v (..., 3) -> unit vectors (zero vectors stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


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
