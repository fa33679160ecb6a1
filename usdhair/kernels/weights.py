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


def manual_indices(tri, guide_cvs, local_i0):
    """Rows of hair:weights each render CV reads.

    tri (N,) each CV's connectivity triangle, guide_cvs K, local_i0 (3, N) guide CV index
    (0..K-2) from guide_cv_lookup -> (3, N) int32 row (triangle * K + guide CV) of the segment start.
    """
    return (np.asarray(tri, dtype=np.int64) * guide_cvs + local_i0).astype(np.int32)


def manual_multipliers(weights_by_slot, rows, t):
    """Manual weights at render CVs.

    weights_by_slot (3, T * K) float32 (hair:weights transposed: component k of every triple),
    rows (3, n) from manual_indices, t (3, n) float32 fraction toward the next guide CV -> (3, n) float32.
    """
    out = np.empty(rows.shape, dtype=np.float32)
    for k in range(3):
        a = weights_by_slot[k][rows[k]]
        out[k] = a + t[k] * (weights_by_slot[k][rows[k] + 1] - a)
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
