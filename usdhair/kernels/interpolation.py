"""Frame-based deformation transfer from guides to render hairs.

Each render CV is carried by each of its three guides: its rest offset from the
guide's point at the same normalized arc length, expressed in that guide's rest
frame, is re-expressed in the guide's current frame. The render CV is the
weighted sum of the three carried positions. At rest every carried position is
the rest point itself, so any weights reproduce the groom.
"""

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from . import curves, frames
from .geometry import normalize

CHUNK = 16384  # CVs per block of the compiled kernels' parallel loops
TABLE_STRIDE = 16  # floats per packed guide-table row (12 used): 64-byte rows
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

    u (N,) render CV normalized arc length, counts (H,) -> (grid (M,), index (N,) int32,
    frac (N,) float32 or None). When every hair has the same CV count and the same
    parameters (the usual groom), the grid is those parameters and no interpolation
    is needed; otherwise a uniform grid of twice the longest hair's CV count.
    """
    counts = np.asarray(counts)
    K = int(counts[0])
    if (counts == K).all():
        per_hair = u.reshape(-1, K)  # max |u - u[hair 0]|, by column reductions (no (N,) temporaries; NaN stays NaN)
        spread = np.maximum(per_hair.max(axis=0, initial=-np.inf) - per_hair[0],
                            per_hair[0] - per_hair.min(axis=0, initial=np.inf)).max(initial=0.0)
        if spread <= GRID_TOLERANCE:
            return per_hair[0].copy(), np.tile(np.arange(K, dtype=np.int32), len(counts)), None
    M = max(2 * int(counts.max()), 8)
    f = np.clip(u, 0.0, 1.0) * (M - 1)
    index = np.minimum(np.floor(f).astype(np.int32), M - 2)
    f -= index
    return np.linspace(0.0, 1.0, M), index, f.astype(np.float32)


def make_lookup(hair_guides, counts, index, frac, grid_size):
    """hair_guides (H, 3) int guide per slot, counts (H,), index (N,) grid sample, frac (N,) or None,
    grid_size M -> Lookup (rows int32: G * M must fit)."""
    rows = np.repeat(np.asarray(hair_guides, dtype=np.int32), counts, axis=0)  # (N, 3)
    rows *= np.int32(grid_size)
    rows += np.asarray(index, dtype=np.int32)[:, None]
    # Stored per CV ((N, 3), what the compiled kernels read); rows is its (3, N) view.
    return Lookup(rows.T, None if frac is None else np.asarray(frac, np.float32))


@njit(cache=True, nogil=True)
def _lerp(points, i0, t, out):
    """out[q] = points[i0[q]] + t[q] * (points[i0[q] + 1] - points[i0[q]]) (as curves.lerp)."""
    for q in range(len(i0)):
        for i in range(3):
            a = points[i0[q], i]
            out[q, i] = a + t[q] * (points[i0[q] + 1, i] - a)


def pack_table(table, out=None):
    """table (12, R) -> (R, 16) float32 rows (64 bytes: origin, tangent, normal, binormal, 4 spare),
    the layout the compiled kernels gather from."""
    table = np.asarray(table)
    if out is None:
        out = np.zeros((table.shape[1], TABLE_STRIDE), dtype=np.float32)
    _pack(table, out)
    return out


@njit(cache=True, nogil=True)
def _pack(table, out):
    for r in range(table.shape[1]):
        for i in range(12):
            out[r, i] = table[i, r]


@njit(cache=True, nogil=True, inline="always")
def _at(tab, r, i, f, has_frac):
    """Row r of a packed table, column i, moved fraction f toward row r + 1 (float32, as numpy would)."""
    v = tab[r, i]
    if has_frac:
        v += f * (tab[r + 1, i] - v)
    return v


@njit(cache=True, nogil=True, inline="always")
def _at_rows(table, r, i, f, has_frac):
    """_at on an unpacked (12, R) table: row i, column r, moved fraction f toward column r + 1."""
    v = table[i, r]
    if has_frac:
        v += f * (table[i, r + 1] - v)
    return v


@njit(cache=True, nogil=True, inline="always")
def _carried(tab, rows, offsets, n, k, f, has_frac):
    """Render CV n carried by its guide slot k alone -> (x, y, z) float32 (tab, rows, offsets as carry_cv's)."""
    r = rows[n, k]
    d0, d1, d2 = offsets[k, 0, n], offsets[k, 1, n], offsets[k, 2, n]
    x = _at(tab, r, 3, f, has_frac) * d0 + _at(tab, r, 6, f, has_frac) * d1 + _at(tab, r, 9, f, has_frac) * d2
    y = _at(tab, r, 4, f, has_frac) * d0 + _at(tab, r, 7, f, has_frac) * d1 + _at(tab, r, 10, f, has_frac) * d2
    z = _at(tab, r, 5, f, has_frac) * d0 + _at(tab, r, 8, f, has_frac) * d1 + _at(tab, r, 11, f, has_frac) * d2
    return x + _at(tab, r, 0, f, has_frac), y + _at(tab, r, 1, f, has_frac), z + _at(tab, r, 2, f, has_frac)


@njit(cache=True, nogil=True, inline="always")
def carry_cv(tab, rows, frac, offsets, n, w0, w1, w2, has_frac):
    """Render CV n carried by its three guides and summed with weights w0..w2 -> (x, y, z) float32.

    tab (R, 16) packed table, rows (N, 3) int32, frac (N,) float32, offsets (3, 3, N) float32."""
    f = frac[n] if has_frac else np.float32(0.0)
    x = np.float32(0.0)
    y = np.float32(0.0)
    z = np.float32(0.0)
    for k in range(3):
        w = w0 if k == 0 else (w1 if k == 1 else w2)
        cx, cy, cz = _carried(tab, rows, offsets, n, k, f, has_frac)
        x += cx * w
        y += cy * w
        z += cz * w
    return x, y, z


@njit(cache=True, nogil=True, parallel=True)
def _transfer(tab, rows, frac, offsets, weights, out):
    n_cv = rows.shape[0]
    has_frac = frac.shape[0] == n_cv
    chunks = (n_cv + CHUNK - 1) // CHUNK
    for c in prange(chunks):
        for n in range(c * CHUNK, min(n_cv, (c + 1) * CHUNK)):
            out[n, 0], out[n, 1], out[n, 2] = carry_cv(tab, rows, frac, offsets, n, weights[0, n], weights[1, n],
                                                       weights[2, n], has_frac)


@njit(cache=True, nogil=True, parallel=True)
def _rest_offsets(table, rows, frac, rest, out):
    n_cv = rows.shape[0]
    has_frac = frac.shape[0] == n_cv
    chunks = (n_cv + CHUNK - 1) // CHUNK
    for c in prange(chunks):
        m = np.empty((3, 3))
        col = np.empty((3, 3))
        rel = np.empty(3)
        for n in range(c * CHUNK, min(n_cv, (c + 1) * CHUNK)):
            f = frac[n] if has_frac else 0.0
            for k in range(3):
                r = rows[n, k]
                for i in range(3):
                    rel[i] = rest[n, i] - _at_rows(table, r, i, f, has_frac)
                    for a in range(3):  # m[i, a]: component i of axis a
                        m[i, a] = _at_rows(table, r, 3 + 3 * a + i, f, has_frac)
                if not has_frac:  # orthonormal frames: the inverse is the transpose
                    for a in range(3):
                        out[k, a, n] = m[0, a] * rel[0] + m[1, a] * rel[1] + m[2, a] * rel[2]
                else:  # interpolated frames are not orthonormal: solve m x = rel (Cramer)
                    det = (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
                           - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
                           + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))
                    for a in range(3):
                        for i in range(3):
                            for b in range(3):
                                col[i, b] = rel[i] if b == a else m[i, b]
                        out[k, a, n] = (col[0, 0] * (col[1, 1] * col[2, 2] - col[1, 2] * col[2, 1])
                                        - col[0, 1] * (col[1, 0] * col[2, 2] - col[1, 2] * col[2, 0])
                                        + col[0, 2] * (col[1, 0] * col[2, 1] - col[1, 1] * col[2, 0])) / det


def rest_offsets(rest_table, lookup, rest_points):
    """rest_table (12, G*M) float64, lookup, rest_points (N, 3) -> offsets (3, 3, N) float32, component-major
    (offsets[k, :, n]: rest CV n relative to guide slot k's origin, in that guide's rest frame:
    tangent, normal, binormal; each of the 9 components contiguous over the CVs, what the vectorized
    frame kernel streams). Between grid samples the frame is interpolated, so it is
    inverted rather than transposed: transfer() then reproduces rest exactly.
    """
    table = np.ascontiguousarray(rest_table, dtype=np.float64)
    rows = np.ascontiguousarray(np.asarray(lookup.rows).T)
    frac = np.zeros(0) if lookup.frac is None else np.asarray(lookup.frac, dtype=np.float64)
    out = np.empty((3, 3, len(rows)), dtype=np.float32)
    _rest_offsets(table, rows, frac, np.ascontiguousarray(rest_points), out)  # float32 rest read as float64
    return out


def transfer(table, lookup, offsets, weights, out=None):
    """Render CV positions for this frame.

    table (12, G*M) float32 this frame's guide table (or (G*M, 16) packed by pack_table), lookup,
    offsets (3, 3, N) as Transfer.offsets, weights (3, N) float32 per guide slot (sum 1)
    -> points (N, 3) float32 (into out when given). Works on any subset of CVs (a Lookup and
    offsets of those CVs). Compiled, in chunks on numba's threads, without the GIL.
    """
    tab = table if table.shape[-1] == TABLE_STRIDE and table.shape[0] != 12 else pack_table(table)
    rows = np.ascontiguousarray(np.asarray(lookup.rows, dtype=np.int32).T)
    N = rows.shape[0]
    frac = np.zeros(0, np.float32) if lookup.frac is None else np.ascontiguousarray(lookup.frac, dtype=np.float32)
    if out is None:
        out = np.empty((N, 3), dtype=np.float32)
    _transfer(tab, rows, frac, np.ascontiguousarray(offsets, dtype=np.float32),
              np.ascontiguousarray(weights, dtype=np.float32), out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _carry_rows(tab, rows, frac, offsets, starts, slots, rank, cv, out):
    has_frac = frac.shape[0] == rows.shape[0]
    for c in prange((len(cv) + CHUNK - 1) // CHUNK):
        lo_h = 0
        for q in range(c * CHUNK, min(len(cv), (c + 1) * CHUNK)):
            n = cv[q]
            if q == c * CHUNK or not starts[lo_h] <= n < starts[lo_h + 1]:  # else the last CV's hair (CVs come by hair)
                lo_h, hi_h = 0, len(starts) - 1  # the hair of CV n: starts[hair] <= n < starts[hair + 1]
                while hi_h - lo_h > 1:
                    mid = (lo_h + hi_h) // 2
                    if starts[mid] <= n:
                        lo_h = mid
                    else:
                        hi_h = mid
            f = frac[n] if has_frac else np.float32(0.0)
            out[q, 0], out[q, 1], out[q, 2] = _carried(tab, rows, offsets, n, slots[lo_h, rank], f, has_frac)


def carry_rows(table, lookup, offsets, starts, slots, rank, cv):
    """Render CVs cv (m,) int64 carried by one guide of their hair alone: table as transfer's, lookup and offsets
    of all N CVs, starts (H + 1,) the hairs' first CVs (curves.offsets), slots (H, 3) each hair's guide slots in
    the order asked for, rank which of them -> (m, 3) float32. Compiled, one gather per CV."""
    tab = table if table.shape[-1] == TABLE_STRIDE and table.shape[0] != 12 else pack_table(table)
    rows = np.asarray(lookup.rows).T  # (N, 3) view: copying all N rows would cost more than the few CVs asked
    frac = np.zeros(0, np.float32) if lookup.frac is None else np.ascontiguousarray(lookup.frac, dtype=np.float32)
    out = np.empty((len(cv), 3), dtype=np.float32)
    _carry_rows(tab, rows, frac, np.ascontiguousarray(offsets, dtype=np.float32), np.asarray(starts, dtype=np.int64),
                np.ascontiguousarray(slots, dtype=np.int64), int(rank), np.asarray(cv, dtype=np.int64), out)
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
        render_u = curves.arc_length_params(render_rest, self.counts)
        grid, index, frac = parameter_grid(render_u, self.counts)
        self.render_u = render_u.astype(np.float32)  # (N,) kept for collision and per-CV lookups
        del render_u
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
        self.hair_guides = np.asarray(hair_guides)
        self.lookup = make_lookup(self.hair_guides, self.counts, index, frac, G_M)
        self.grid, self.grid_frac = grid, self.lookup.frac
        rest_samples = curves.lerp(guide_rest, self.sample_i0, self.sample_t).reshape(G, G_M, 3)
        self.rest_frames = frames.RestFrames(rest_samples, frames.scalp_frames(roots, self.neighbors) @ self.root_local)
        # (3, 3, N) float32 rest offsets, offsets[k, a, n] (rest_offsets)
        self.offsets = rest_offsets(self.table(guide_rest, np.float64), self.lookup, render_rest)

    @property
    def grid_index(self):
        """(N,) int32 each render CV's grid sample (made on demand from the lookup)."""
        return self.lookup.rows[0] % np.int32(self.grid_size)

    @property
    def guides_cv(self):
        """(3, N) each render CV's guide per slot (made on demand: only the rest precompute needs it)."""
        return np.repeat(self.hair_guides, self.counts, axis=0).T

    def samples(self, guide_points):
        """guide_points (Pg, 3) -> (G, M, 3) float64 the guides at the parameter grid (compiled lerp)."""
        guide_points = np.ascontiguousarray(guide_points, dtype=np.float64)
        samples = np.empty((len(self.sample_i0), 3))
        _lerp(guide_points, self.sample_i0, self.sample_t, samples)  # curves.lerp at the grid, compiled
        return samples.reshape(-1, self.grid_size, 3)

    def table(self, guide_points, dtype=np.float32, frame_points=None, root_frames=None):
        """guide_points (Pg, 3) this frame -> (12, G*M) guide table.

        frame_points (Pg, 3) or None: the guides the frames are carried along, when they differ from
        the origins' (the clump pull is a displacement: its guides give the origins, the unpulled ones
        the rotations, so a pull that folds a guide back on itself turns no frame). root_frames
        (G, 3, 3) or None: this frame's root frames (the skin's, kernels.skin), else from the scalp
        neighbours' roots of frame_points (or guide_points)."""
        guide_points = np.ascontiguousarray(guide_points, dtype=np.float64)
        carried = guide_points if frame_points is None else np.ascontiguousarray(frame_points, dtype=np.float64)
        samples = self.samples(carried)
        if root_frames is None:
            root_frames = frames.scalp_frames(carried, self.neighbors, self.root_local, self.guide_roots_index)
        table = frames.guide_table(samples, root_frames, self.rest_frames, out_dtype=dtype)
        if frame_points is not None:
            table[0:3] = self.samples(guide_points).reshape(-1, 3).T
        return table

    def points(self, guide_points, weights):
        """guide_points (Pg, 3), weights (3, N) -> render points (N, 3) float32."""
        return transfer(self.table(guide_points), self.lookup, self.offsets, weights)
