"""Debug views of the weight pipeline, for usdview: arrays in, arrays out."""

import numpy as np

BLEND_LEVELS = 4  # displayColor shades per clump: interpolated ... fully clumped


def effective_blend(weights, bary, dominant):
    """How far each CV's weights moved from barycentric toward its dominant guide.

    weights, bary, dominant (3, N) float32 (dominant one-hot) -> (N,) float32 in [0, 1]:
    (w_dom - b_dom) / (1 - b_dom), 1 where the barycentric weight is already all on it.
    """
    w_dom = (weights * dominant).sum(axis=0)
    b_dom = (bary * dominant).sum(axis=0)
    room = 1.0 - b_dom
    out = np.where(room > 1e-6, (w_dom - b_dom) / np.maximum(room, 1e-6), 1.0)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def palette(ids, levels=BLEND_LEVELS):
    """ids (C,) distinct clump ids -> (C * levels, 3) float32 colours: a hue per clump (golden-angle
    spaced), each in `levels` shades from light (interpolated) to saturated and dark (clumped)."""
    hue = (np.arange(len(ids)) * 0.618034) % 1.0
    shade = np.linspace(0.0, 1.0, levels)
    h = np.repeat(hue, levels)
    s = np.tile(0.25 + 0.7 * shade, len(ids))
    v = np.tile(1.0 - 0.45 * shade, len(ids))
    k = (np.array([5.0, 3.0, 1.0])[None, :] + h[:, None] * 6.0) % 6.0  # HSV -> RGB
    rgb = v[:, None] - v[:, None] * s[:, None] * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return rgb.astype(np.float32)


def color_indices(id_index, blend, levels=BLEND_LEVELS):
    """id_index (N,) index of each CV's clump in palette's ids, blend (N,) in [0, 1] -> (N,) int32 palette row."""
    level = np.minimum((np.asarray(blend) * levels).astype(np.int64), levels - 1)
    return (np.asarray(id_index, dtype=np.int64) * levels + level).astype(np.int32)
