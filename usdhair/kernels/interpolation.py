"""Frame-based deformation transfer from guides to render hairs.

Each render CV is carried by each of its three guides: its rest offset from the
guide's point at the same normalized arc length, expressed in that guide's rest
frame, is re-expressed in the guide's current frame. The render CV is the
weighted sum of the three carried positions. At rest every carried position is
the rest point itself, so any weights reproduce the groom.
"""

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from . import curves, frames
from .geometry import normalize

CHUNK = 32768  # CVs per block: keeps the temporaries in cache
THREADS = min(2, os.cpu_count() or 1)
GRID_TOLERANCE = 1e-4  # render hairs whose parameters agree this well share one grid


@dataclass(frozen=True)
class Lookup:
    """Where each render CV reads the guide table.

    rows (3, N) int32: table column (guide * M + grid sample) per guide slot;
    frac (N,) float32 or None: fraction toward the next grid sample (None: on the grid).
    """

    rows: np.ndarray
    frac: np.ndarray | None


def parameter_grid(u, counts):
    """Choose the guide sampling grid for a render prim.

    u (N,) render CV normalized arc length, counts (H,) -> (grid (M,), index (N,) int64,
    frac (N,) float or None). When every hair has the same CV count and the same
    parameters (the usual groom), the grid is those parameters and no interpolation
    is needed; otherwise a uniform grid of twice the longest hair's CV count.
    """
    counts = np.asarray(counts)
    K = int(counts[0])
    if (counts == K).all():
        per_hair = u.reshape(-1, K)
        if np.abs(per_hair - per_hair[0]).max(initial=0.0) <= GRID_TOLERANCE:
            return per_hair[0].copy(), np.tile(np.arange(K), len(counts)), None
    M = max(2 * int(counts.max()), 8)
    f = np.clip(u, 0.0, 1.0) * (M - 1)
    index = np.minimum(np.floor(f).astype(np.int64), M - 2)
    return np.linspace(0.0, 1.0, M), index, f - index


def make_lookup(guides, index, frac, grid_size):
    """guides (3, N) int guide per slot, index (N,) grid sample, frac (N,) or None, grid_size M -> Lookup."""
    rows = (np.asarray(guides, dtype=np.int64) * grid_size + index).astype(np.int32)
    return Lookup(np.ascontiguousarray(rows), None if frac is None else np.asarray(frac, np.float32))


def _sample(table, lookup, slot, s, e):
    """table (12, G*M) -> (12, e - s) the table at CVs s:e for one guide slot."""
    rows = lookup.rows[slot, s:e]
    out = np.take(table, rows, axis=1)
    if lookup.frac is not None:
        out += lookup.frac[s:e] * (np.take(table, rows + 1, axis=1) - out)
    return out


def rest_offsets(rest_table, lookup, rest_points):
    """rest_table (12, G*M) float64, lookup, rest_points (N, 3) -> offsets (3, 3, N) float32.

    offsets[k, :, n]: rest CV n relative to guide slot k's origin, in that guide's rest
    frame (tangent, normal, binormal). Between grid samples the frame is interpolated,
    so it is inverted rather than transposed: transfer() then reproduces rest exactly.
    """
    rest_points = np.asarray(rest_points, dtype=np.float64)
    N = len(rest_points)
    out = np.empty((3, 3, N), dtype=np.float32)
    for s in range(0, N, CHUNK):
        e = min(N, s + CHUNK)
        for k in range(3):
            t = _sample(rest_table, lookup, k, s, e)
            rel = rest_points[s:e] - t[0:3].T
            if lookup.frac is None:  # orthonormal frames: the inverse is the transpose
                for a in range(3):
                    axis = t[3 + 3 * a: 6 + 3 * a]
                    out[k, a, s:e] = axis[0] * rel[:, 0] + axis[1] * rel[:, 1] + axis[2] * rel[:, 2]
            else:
                frame = t[3:].T.reshape(-1, 3, 3).transpose(0, 2, 1)  # (c, 3 xyz, 3 axes)
                out[k, :, s:e] = np.linalg.solve(frame, rel[..., None])[..., 0].T
    return out


def _transfer_chunk(table, lookup, offsets, weights, out, s, e):
    if callable(weights):
        weights, s0 = weights(s, e), s
    else:
        s0 = 0
    acc = np.zeros((3, e - s), dtype=np.float32)
    y = np.empty(e - s, dtype=np.float32)
    for k in range(3):
        t = _sample(table, lookup, k, s, e)
        d0, d1, d2 = offsets[k, 0, s:e], offsets[k, 1, s:e], offsets[k, 2, s:e]
        w = weights[k, s - s0:e - s0]
        for i in range(3):
            np.multiply(t[3 + i], d0, out=y)
            y += t[6 + i] * d1
            y += t[9 + i] * d2
            y += t[i]
            y *= w
            acc[i] += y
    out[s:e] = acc.T


def transfer(table, lookup, offsets, weights):
    """Render CV positions for this frame.

    table (12, G*M) float32 this frame's guide table, lookup, offsets (3, 3, N) from
    rest_offsets, weights (3, N) float32 per guide slot (sum 1), or a function (s, e) -> the
    weights (3, e - s) of CVs s:e, computed chunk by chunk -> points (N, 3) float32.
    Chunks run on THREADS threads (numpy releases the GIL in its loops).
    """
    table = np.ascontiguousarray(table, dtype=np.float32)
    N = offsets.shape[2]
    out = np.empty((N, 3), dtype=np.float32)
    starts = range(0, N, CHUNK)
    with ThreadPoolExecutor(THREADS) as pool:
        list(pool.map(lambda s: _transfer_chunk(table, lookup, offsets, weights, out, s, min(N, s + CHUNK)), starts))
    return out


class Transfer:
    """The rest-time precompute of one render prim, then its points per frame.

    guide_rest (Pg, 3) and guide_counts (G,): the guides at rest; render_rest (N, 3)
    and counts (H,): the groom; triangles (T, 3): connectivity (guide indices);
    hair_guides (H, 3) int: each hair's bound triangle. All in one space.
    """

    def __init__(self, guide_rest, guide_counts, render_rest, counts, triangles, hair_guides):
        self.guide_counts = np.asarray(guide_counts, dtype=np.int64)
        self.counts = np.asarray(counts, dtype=np.int64)
        self.guide_roots_index = curves.offsets(self.guide_counts)[:-1]
        self.guide_u = curves.arc_length_params(guide_rest, self.guide_counts)
        self.render_u = curves.arc_length_params(render_rest, self.counts)
        grid, index, frac = parameter_grid(self.render_u, self.counts)
        self.grid_size = G_M = len(grid)
        G = len(self.guide_counts)
        self.sample_i0, self.sample_t = curves.lerp_indices(
            self.guide_u, self.guide_counts, np.repeat(np.arange(G), G_M), np.tile(grid, G))
        guide_rest = np.asarray(guide_rest, dtype=np.float64)
        roots = guide_rest[self.guide_roots_index]
        self.neighbors = frames.scalp_neighbors(roots, triangles)
        i = self.guide_roots_index
        rest_tangents = normalize(guide_rest[i + 1] - guide_rest[i])
        self.root_local = frames.rest_root_frames(rest_tangents, frames.scalp_frames(roots, self.neighbors))
        self.guides_cv = np.ascontiguousarray(np.repeat(np.asarray(hair_guides), self.counts, axis=0).T)
        self.grid, self.grid_index, self.grid_frac = grid, index, frac
        self.lookup = make_lookup(self.guides_cv, index, frac, G_M)
        rest_samples = curves.lerp(guide_rest, self.sample_i0, self.sample_t).reshape(G, G_M, 3)
        self.rest_frames = frames.RestFrames(rest_samples, frames.scalp_frames(roots, self.neighbors) @ self.root_local)
        self.offsets = rest_offsets(self.table(guide_rest, np.float64), self.lookup, render_rest)

    def table(self, guide_points, dtype=np.float32):
        """guide_points (Pg, 3) this frame -> (12, G*M) guide table."""
        guide_points = np.asarray(guide_points, dtype=np.float64)
        samples = curves.lerp(guide_points, self.sample_i0, self.sample_t).reshape(-1, self.grid_size, 3)
        scalp = frames.scalp_frames(guide_points[self.guide_roots_index], self.neighbors)
        return frames.guide_table(samples, scalp @ self.root_local, self.rest_frames).astype(dtype)

    def points(self, guide_points, weights):
        """guide_points (Pg, 3), weights (3, N) -> render points (N, 3) float32."""
        return transfer(self.table(guide_points), self.lookup, self.offsets, weights)
