"""The weight pipeline: per render CV, how much each of its three guides counts.

Weights are slot-major, (3, N): row k is guide slot k of every render CV. The
pipeline, in order (each step keeps weights non-negative and summing to 1):
1. barycentric weights of the hair's root in its connectivity triangle;
2. clump-id mask: only guides whose clump id equals the dominant guide's, renormalized;
3. blend toward the dominant guide (weight 1 on it) by the per-CV blend amount.
"""

import numpy as np

from . import curves


def per_cv(per_hair, counts):
    """per_hair (H, 3), counts (H,) -> (3, N) the hair's value at each of its CVs."""
    return np.ascontiguousarray(np.repeat(np.asarray(per_hair), counts, axis=0).T)


def dominant_slot(bary):
    """bary (H, 3) -> (H,) int8: the slot of the guide with the largest barycentric weight."""
    return np.argmax(bary, axis=1).astype(np.int8)


def vertex_ids_at_cvs(ids, guide_u, guide_counts, guides_cv, render_u):
    """Per-guide-CV ids sampled at each render CV's normalized arc length (nearest guide CV).

    ids (Pg,) int, guide_u (Pg,), guide_counts (G,), guides_cv (3, N), render_u (N,) -> (3, N) int.
    """
    out = np.empty(guides_cv.shape, dtype=np.asarray(ids).dtype)
    for k in range(3):
        i0, t = curves.lerp_indices(guide_u, guide_counts, guides_cv[k], render_u)
        out[k] = ids[i0 + (t >= 0.5)]
    return out


def same_clump(ids, dominant):
    """ids (3, N) clump id of each slot's guide at the CV, dominant (N,) slot -> (3, N) bool."""
    dom_id = np.take_along_axis(ids, dominant[None, :].astype(np.int64), axis=0)
    return ids == dom_id


def combine(bary, dominant, mask=None, blend=None):
    """Run the pipeline.

    bary (3, N) float32 barycentric weights, dominant (N,) slot, mask (3, N) bool or None,
    blend (N,) float32 in [0, 1] or None -> weights (3, N) float32.
    """
    w = np.array(bary, dtype=np.float32)
    if mask is not None:
        w *= mask
        w /= w.sum(axis=0)  # the dominant slot is always in the mask, so the sum is > 0
    if blend is not None:
        b = np.clip(np.asarray(blend, dtype=np.float32), 0.0, 1.0)
        w *= 1.0 - b
        w[dominant, np.arange(w.shape[1])] += b
    return w
