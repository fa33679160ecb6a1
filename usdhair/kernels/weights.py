"""The weight pipeline: per render CV, how much each of its three guides counts.

Weights are slot-major, (3, N): row k is guide slot k of every render CV. The
pipeline, in order (the result is non-negative and sums to 1):
1. barycentric weights of the hair's root in its connectivity triangle;
2. clump-id mask: only guides whose clump id equals the dominant guide's;
3. manual multipliers (hair:weights), per triangle and guide CV;
4. renormalize; a CV whose product is all zero falls back to its dominant guide;
5. blend toward the dominant guide (weight 1 on it) by the per-CV blend amount,
   either(clumpBlend, break amount of distance-based dynamic clumping) = 1 - (1 - a)(1 - b).
"""

import numpy as np

from . import curves


def per_cv(per_hair, counts):
    """per_hair (H, 3), counts (H,) -> (3, N) the hair's value at each of its CVs."""
    return np.ascontiguousarray(np.repeat(np.asarray(per_hair), counts, axis=0).T)


def dominant_slot(bary):
    """bary (H, 3) -> (H,) int8: the slot of the guide with the largest barycentric weight."""
    return np.argmax(bary, axis=1).astype(np.int8)


def guide_cv_lookup(guide_u, guide_counts, guides_cv, render_u):
    """Where each render CV falls on each of its guides, by normalized arc length.

    guide_u (Pg,), guide_counts (G,), guides_cv (3, N), render_u (N,) -> (i0 (3, N) int64 flat
    guide-CV index of the segment start, t (3, N) float64 fraction along the segment).
    """
    i0 = np.empty(guides_cv.shape, dtype=np.int64)
    t = np.empty(guides_cv.shape)
    for k in range(3):
        i0[k], t[k] = curves.lerp_indices(guide_u, guide_counts, guides_cv[k], render_u)
    return i0, t


def vertex_ids_at_cvs(ids, i0, t):
    """ids (Pg,) per guide CV, (i0, t) from guide_cv_lookup -> (3, N) the id of the nearest guide CV."""
    return np.asarray(ids)[i0 + (t >= 0.5)]


def grid_cells(tri, index, grid_size):
    """tri (N,) triangle of each CV, index (N,) grid sample -> (N,) int32 cell of a (T, M) per-triangle table."""
    return (np.asarray(tri, dtype=np.int64) * grid_size + index).astype(np.int32)


def at_cvs(per_triangle, cells, frac=None):
    """A (T, M) per-(triangle, grid sample) table at render CVs.

    per_triangle (T, M), cells (n,) from grid_cells, frac (n,) float32 toward the next grid
    sample or None (on the grid) -> (n,) float32.
    """
    flat = per_triangle.ravel()
    v = flat[cells]
    if frac is not None:
        v = v + frac * (flat[cells + 1] - v)
    return v


def manual_grid(triangles, guide_u, guide_counts, grid):
    """Where each triangle's vertex guides are, in guide CVs, at each grid parameter.

    triangles (T, 3), guide_u (Pg,), guide_counts (G,) all equal to K, grid (M,) ->
    (rows (3, T, M) int32 row (triangle * K + guide CV) of hair:weights, t (3, T, M) float32).
    """
    T, M = len(triangles), len(grid)
    K = int(guide_counts[0])
    rows = np.empty((3, T, M), dtype=np.int32)
    t = np.empty((3, T, M), dtype=np.float32)
    for k in range(3):
        guides = np.repeat(np.asarray(triangles)[:, k], M)
        i0, frac = curves.lerp_indices(guide_u, guide_counts, guides, np.tile(grid, T))
        rows[k] = (np.repeat(np.arange(T), M) * K + i0 - guides * K).reshape(T, M)
        t[k] = frac.reshape(T, M)
    return rows, t


def manual_on_grid(weights, rows, t):
    """weights (T * K, 3) hair:weights, rows/t from manual_grid -> (3, T, M) float32 multipliers.

    Component k multiplies the weight of the triangle's k-th vertex guide.
    """
    w = np.asarray(weights, dtype=np.float32)
    out = np.empty(rows.shape, dtype=np.float32)
    for k in range(3):
        a = w[rows[k], k]
        out[k] = a + t[k] * (w[rows[k] + 1, k] - a)
    return out


def break_amount(spread, lo, hi):
    """spread (N,), break distances lo < hi -> (N,) float32: 0 below lo, 1 above hi, between them
    smootherstep (6x^5 - 15x^4 + 10x^3). Its first and second derivatives vanish at both ends,
    so a CV's acceleration stays continuous as its guides cross a threshold (smoothstep's
    second derivative jumps there: a pop in acceleration that grows with the frame rate)."""
    x = np.subtract(spread, np.float32(lo), dtype=np.float32)
    x *= np.float32(1.0 / (hi - lo))
    np.clip(x, 0.0, 1.0, out=x)
    y = x * np.float32(6.0)  # x^3 (x (6x - 15) + 10), in place
    y -= np.float32(15.0)
    y *= x
    y += np.float32(10.0)
    y *= x
    y *= x
    y *= x
    return y


def onehot(dominant):
    """dominant (N,) slot -> (3, N) float32 with 1 at each CV's dominant slot."""
    return (np.arange(3)[:, None] == np.asarray(dominant)[None, :]).astype(np.float32)


def same_clump(ids, dominant):
    """ids (3, N) clump id of each slot's guide at the CV, dominant (N,) slot -> (3, N) bool."""
    dom_id = np.take_along_axis(ids, dominant[None, :].astype(np.int64), axis=0)
    return ids == dom_id


def either(a, b):
    """Blend amounts a, b (N,) in [0, 1] -> 1 - (1 - a)(1 - b): a where b is 0, b where a is 0, 1 where
    either is 1, and smooth in both (max(a, b) would put a kink in the motion where they cross)."""
    return 1.0 - (1.0 - a) * (1.0 - b)


def combine(bary, dominant, mask=None, multipliers=None, blend=None):
    """Run the pipeline (on all CVs or any slice of them).

    bary (3, n) float32 barycentric weights, dominant (3, n) float32 one-hot of the dominant
    slot (see onehot), mask (3, n) bool or None, multipliers (3, n) non-negative or None,
    blend (n,) in [0, 1] or None -> weights (3, n) float32.
    """
    w = np.array(bary, dtype=np.float32)
    if mask is not None:
        w *= mask
    if multipliers is not None:
        w *= multipliers
    if mask is not None or multipliers is not None:
        total = w.sum(axis=0)
        dead = total <= 0.0
        w /= np.where(dead, np.float32(1.0), total)
        if dead.any():
            w[:, dead] = dominant[:, dead]
    if blend is not None:
        toward = dominant - w
        toward *= np.clip(np.asarray(blend, dtype=np.float32), 0.0, 1.0)
        w += toward
    return w
