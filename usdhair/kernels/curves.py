"""Curve layout and arc-length resampling.

Curves are stored flat, as USD stores them: ``points (P, 3)`` and ``counts (C,)``
with curve ``c`` owning ``points[offsets[c]:offsets[c + 1]]``.
"""

import numpy as np
from numba import njit, prange


def offsets(counts):
    """counts (C,) int -> (C + 1,) int64 start index of each curve, then P."""
    out = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=out[1:])
    return out


def curve_index(counts):
    """counts (C,) -> (P,) int64: the curve each point belongs to."""
    return np.repeat(np.arange(len(counts)), counts)


def arc_length_params(points, counts):
    """Normalized arc length of every CV along its curve.

    points (P, 3) (any float dtype; the sums are float64), counts (C,) -> u (P,) float64 in
    [0, 1], 0 at the root, 1 at the tip. A curve of zero length is parameterized by CV index.
    Compiled (numba, parallel over curves): no temporaries beyond u.
    """
    points = np.ascontiguousarray(points)
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    u = np.empty(len(points))
    _arc_length(points, offsets(counts), u)
    return u


@njit(cache=True, nogil=True, parallel=True)
def _arc_length(points, starts, u):
    for c in prange(len(starts) - 1):
        a, b = starts[c], starts[c + 1]
        if b <= a:
            continue
        u[a] = 0.0
        for p in range(a + 1, b):
            dx = np.float64(points[p, 0]) - np.float64(points[p - 1, 0])
            dy = np.float64(points[p, 1]) - np.float64(points[p - 1, 1])
            dz = np.float64(points[p, 2]) - np.float64(points[p - 1, 2])
            u[p] = u[p - 1] + np.sqrt(dx * dx + dy * dy + dz * dz)
        total = u[b - 1]
        for p in range(a, b):
            u[p] = u[p] / total if total > 0 else (p - a) / max(b - a - 1, 1)


def lerp_indices(u, counts, curves, queries):
    """Where each query parameter falls on its curve, as a segment and a fraction.

    u (P,) nondecreasing per curve (see arc_length_params), counts (C,),
    curves (Q,) int curve to query, queries (Q,) parameters in [0, 1]
    -> i0 (Q,) int64 flat index of the segment's first CV, t (Q,) float64 in [0, 1].
    Every curve needs at least 2 CVs.
    """
    starts = offsets(counts)
    # Shift each curve's parameters by 2 * curve so one sorted key covers all curves.
    key = u + 2.0 * curve_index(counts)
    q = np.clip(queries, 0.0, 1.0) + 2.0 * curves
    i0 = np.searchsorted(key, q, side="right") - 1
    i0 = np.clip(i0, starts[curves], starts[curves + 1] - 2)
    du = u[i0 + 1] - u[i0]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(du > 0, (np.clip(queries, 0.0, 1.0) - u[i0]) / np.where(du > 0, du, 1.0), 0.0)
    return i0, np.clip(t, 0.0, 1.0)


def lerp(points, i0, t):
    """points (P, 3), i0 (...,) int, t (...,) -> (..., 3) points[i0] + t * (points[i0+1] - points[i0])."""
    a = points[i0]
    return a + t[..., None] * (points[i0 + 1] - a)
