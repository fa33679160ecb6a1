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
from numba import njit, prange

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
    cells = np.array(tri, dtype=np.int32)  # T * M fits int32
    cells *= np.int32(grid_size)
    cells += np.asarray(index, dtype=np.int32)
    return cells


def at_cvs(per_triangle, cells, frac=None):
    """A (T, M) per-(triangle, grid sample) table at render CVs.

    per_triangle (T, M), cells (n,) from grid_cells, frac (n,) float32 toward the next grid
    sample or None (on the grid) -> (n,) float32.
    """
    flat = np.ascontiguousarray(per_triangle, dtype=np.float32).ravel()
    cells = np.ascontiguousarray(cells, dtype=np.int32)
    out = np.empty(len(cells), dtype=np.float32)
    _at_cvs(flat, cells, np.zeros(0, np.float32) if frac is None else np.ascontiguousarray(frac, np.float32), out)
    return out


@njit(cache=True, nogil=True, inline="always")
def grid_at_cv(flat, cells, frac, n, has_frac):
    """The flat (T * M,) per-(triangle, grid sample) table at CV n (see at_cvs), float32."""
    c = cells[n]
    v = flat[c]
    if has_frac:
        v = v + frac[n] * (flat[c + 1] - v)
    return v


@njit(cache=True, nogil=True)
def _at_cvs(flat, cells, frac, out):
    has_frac = len(frac) == len(cells)
    for n in range(len(cells)):
        out[n] = grid_at_cv(flat, cells, frac, n, has_frac)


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
    """spread (N,), break distances lo < hi (scalars, or (N,) arrays) -> (N,) float32: 0 below lo, 1 above
    hi, between them smootherstep (6x^5 - 15x^4 + 10x^3). Its first and second derivatives vanish at
    both ends, so a CV's acceleration stays continuous as its guides cross a threshold (smoothstep's
    second derivative jumps there: a pop in acceleration that grows with the frame rate)."""
    spread = np.ascontiguousarray(spread, dtype=np.float32)
    if np.ndim(lo) == 0 and np.ndim(hi) == 0:
        lo_ = np.full(1, lo, dtype=np.float32)
        inv = np.full(1, 1.0 / (hi - lo), dtype=np.float32)
    else:
        lo_ = np.ascontiguousarray(np.broadcast_to(np.asarray(lo, dtype=np.float32), spread.shape)).ravel()
        hi_ = np.ascontiguousarray(np.broadcast_to(np.asarray(hi, dtype=np.float32), spread.shape)).ravel()
        inv = np.float32(1.0) / (hi_ - lo_)
    out = np.empty(spread.size, dtype=np.float32)
    _break_amount(spread.ravel(), lo_, inv, out)
    return out.reshape(spread.shape)


@njit(cache=True, nogil=True, inline="always")
def smootherstep(s, lo, inv):
    """float32 spread s, lo, inv = 1 / (hi - lo) -> float32 amount in [0, 1] (see break_amount)."""
    x = (s - lo) * inv
    x = min(max(x, np.float32(0.0)), np.float32(1.0))
    y = x * np.float32(6.0)
    y -= np.float32(15.0)
    y *= x
    y += np.float32(10.0)
    y *= x
    y *= x
    y *= x
    return y


@njit(cache=True, nogil=True)
def _break_amount(spread, lo, inv, out):
    one = len(lo) == 1
    for n in range(len(spread)):
        i = 0 if one else n
        out[n] = smootherstep(spread[n], lo[i], inv[i])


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
    one = np.float32(1.0)
    return one - (one - np.asarray(a, dtype=np.float32)) * (one - np.asarray(b, dtype=np.float32))


@njit(cache=True, nogil=True, inline="always")
def either_f32(a, b):
    """either() on float32 scalars."""
    one = np.float32(1.0)
    return one - (one - a) * (one - b)


@njit(cache=True, nogil=True, inline="always")
def finish_cv(w0, w1, w2, d0, d1, d2, renormalize, blend):
    """Steps 4 and 5 of the pipeline at one CV, in float32.

    w0..w2 the product of steps 1-3, d0..d2 the one-hot of the dominant slot, renormalize: the
    product had a mask or multipliers, blend: the clipped amount, or a negative value for none
    -> (w0, w1, w2)."""
    if renormalize:
        total = w0 + w1
        total += w2
        if total <= np.float32(0.0):
            w0, w1, w2 = d0, d1, d2
        else:
            w0 /= total
            w1 /= total
            w2 /= total
    if blend >= np.float32(0.0):
        b = min(blend, np.float32(1.0))
        w0 += (d0 - w0) * b
        w1 += (d1 - w1) * b
        w2 += (d2 - w2) * b
    return w0, w1, w2


@njit(cache=True, nogil=True, parallel=True)
def _combine(bary, dominant, mask, multipliers, blend, out):
    n = bary.shape[1]
    has_mask, has_mult, has_blend = mask.shape[1] == n, multipliers.shape[1] == n, blend.shape[0] == n
    for i in prange(n):
        w0, w1, w2 = bary[0, i], bary[1, i], bary[2, i]
        if has_mask:
            w0 *= np.float32(mask[0, i])
            w1 *= np.float32(mask[1, i])
            w2 *= np.float32(mask[2, i])
        if has_mult:
            w0 *= multipliers[0, i]
            w1 *= multipliers[1, i]
            w2 *= multipliers[2, i]
        b = max(blend[i], np.float32(0.0)) if has_blend else np.float32(-1.0)
        d = dominant[i]
        one, zero = np.float32(1.0), np.float32(0.0)
        w0, w1, w2 = finish_cv(w0, w1, w2, one if d == 0 else zero, one if d == 1 else zero, one if d == 2 else zero,
                               has_mask or has_mult, b)
        out[0, i], out[1, i], out[2, i] = w0, w1, w2


def combine(bary, dominant, mask=None, multipliers=None, blend=None):
    """Run the pipeline (on all CVs or any slice of them).

    bary (3, n) float32 barycentric weights, dominant (n,) int the dominant slot (or (3, n) its
    one-hot, see onehot), mask (3, n) bool or None, multipliers (3, n) non-negative or None,
    blend (n,) in [0, 1] or None -> weights (3, n) float32. The same per-CV code as the
    frame engine (kernels.engine) runs, compiled.
    """
    bary = np.ascontiguousarray(bary, dtype=np.float32)
    n = bary.shape[1]
    f32 = np.float32
    out = np.empty((3, n), dtype=f32)
    dominant = np.asarray(dominant)
    slots = np.ascontiguousarray(dominant if dominant.ndim == 1 else np.argmax(dominant, axis=0), dtype=np.int8)
    _combine(bary, slots,
             np.ascontiguousarray(mask, dtype=np.bool_) if mask is not None else np.zeros((3, 0), np.bool_),
             np.ascontiguousarray(multipliers, dtype=f32) if multipliers is not None else np.zeros((3, 0), f32),
             np.ascontiguousarray(blend, dtype=f32).ravel() if blend is not None else np.zeros(0, f32), out)
    return out
