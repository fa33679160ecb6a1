"""The frame engine: one render prim's weight pipeline, transfer and extent, one compiled pass a frame.

Prepared once at rest from arrays (Engine.__init__: the transfer's rest precompute, the
pipeline's constant steps folded, buffers allocated), then `evaluate` turns this frame's
guide points and controls into render points: per chunk of CVs (numba threads, no GIL)
each CV's weights (barycentrics x clump mask x manual weights, renormalized, blended toward
the dominant guide by either(clumpBlend, break amount)) are computed and used at once to
carry it by its three guides, and the chunk's bounds are kept for the extent. Each CV is
read and written once. The semantics are those of kernels.weights and kernels.interpolation
(docs/controls.md): the per-CV code is theirs (weights.finish_cv, interpolation.carry_cv).
"""

import numpy as np
from numba import njit, prange

from . import spread, weights
from .interpolation import CHUNK, TABLE_STRIDE, carry_cv, pack_table

BREAK_OFF, BREAK_GRID, BREAK_PER_CV = 0, 1, 2  # break amount: none / per (triangle, grid sample) / per CV


class Engine:
    """One render prim's per-frame evaluation.

    transfer: interpolation.Transfer; bary (3, N) float32 barycentric weights per CV;
    dominant (N,) int dominant slot; triangles (T, 3) connectivity; tri (N,) int each CV's
    triangle; mask (3, N) bool clump mask or None; multipliers (3, N) float32 static manual
    weights at the CVs or None; blend (N,) float32 clumpBlend or None; manual_grid (rows, t)
    from weights.manual_grid when hair:weights are animated, else None; folded: bary is already
    the folded base (bary x mask x multipliers, renormalized), kept without a copy.
    After evaluate: `table` (12, G*M) float32 this frame's guide table, `weights` (3, N)
    float32 the pipeline's weights (None unless asked for or constant), `extent` (2, 3)
    float32 the points' bounds.
    """

    def __init__(self, transfer, bary, dominant, triangles, tri, mask=None, multipliers=None, blend=None,
                 manual_grid=None, folded=False):
        t = self.transfer = transfer
        self.N = N = bary.shape[1]
        self.dominant = np.ascontiguousarray(dominant, dtype=np.int8)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.cells = weights.grid_cells(tri, t.grid_index, t.grid_size)
        self.frac = (np.zeros(0, np.float32) if t.grid_frac is None
                     else np.ascontiguousarray(t.grid_frac, dtype=np.float32))
        self.rows = np.ascontiguousarray(t.lookup.rows.T)  # (N, 3): no copy for Transfer's own lookup
        self.blend = None if blend is None else np.ascontiguousarray(blend, dtype=np.float32)
        self.manual_grid = manual_grid
        # The steps that do not change per frame, folded once.
        # folded: bary already holds mask x multipliers x bary renormalized (mask and multipliers None); kept as is.
        self.base = bary if folded else weights.combine(bary, self.dominant, mask, multipliers)
        self.masked = None
        if manual_grid is not None:  # per frame: (bary x mask) x this frame's multipliers
            self.masked = np.ascontiguousarray(bary if mask is None else bary * mask, dtype=np.float32)
        self.constant = None  # the weights, when no control changes them per frame (set_constant)
        self._tab = np.zeros((t.grid_size * len(t.guide_counts), TABLE_STRIDE), dtype=np.float32)
        self._grid = np.empty(len(self.triangles) * t.grid_size, dtype=np.float32)
        self._bounds = np.empty(((N + CHUNK - 1) // CHUNK, 6), dtype=np.float32)
        self._empty = np.zeros(0, np.float32)
        self._empty3 = np.zeros((3, 0), np.float32)
        self._w = None  # the weights buffer, allocated on first use
        self.table, self.weights, self.extent = None, None, None

    @property
    def onehot(self):
        """(3, N) float32 1 at each CV's dominant slot (made on demand from `dominant`)."""
        return weights.onehot(self.dominant)

    def set_constant(self):
        """Declare that neither manual weights nor break distances vary: fold clumpBlend in once."""
        self.constant = (self.base if self.blend is None
                         else weights.combine(self.base, self.dominant, blend=self.blend))

    def evaluate(self, guide_points, manual=None, distances=None, out=None, keep_weights=False):
        """guide_points (Pg, 3) this frame (after the clump pull), manual (T*K, 3) this frame's
        hair:weights or None (static ones are folded at rest), distances (lo, hi) break distances
        (scalars, or (N,) per CV) or None -> points (N, 3) float32 (into out when given).
        keep_weights: also fill `weights` (3, N) with this frame's pipeline weights."""
        self.table = self.transfer.table(guide_points)
        return self.run(self.table, manual, distances, out, keep_weights, True)

    def weights_at(self, table, manual=None, distances=None):
        """(3, N) float32 the pipeline's weights for this frame's guide table, without the transfer."""
        self.run(table, manual, distances, None, True, False, fresh=True)
        return self.weights

    def run(self, table, manual, distances, out, keep_weights, carry, fresh=False):
        """The pass behind evaluate/weights_at; `weights` reuses one buffer across frames unless fresh."""
        N, f32 = self.N, np.float32
        pack_table(table, self._tab)
        multipliers, masked = self._empty3, self._empty3
        if manual is not None and self.manual_grid is not None:
            on_grid = weights.manual_on_grid(manual, *self.manual_grid)
            multipliers = np.ascontiguousarray(on_grid.reshape(3, -1))
            masked = self.masked
        mode, lo, hi = BREAK_OFF, self._empty, self._empty
        if distances is not None:
            spread.triangle_spread(table[0:3].reshape(3, -1, self.transfer.grid_size), self.triangles, self._grid)
            if np.ndim(distances[0]) == 0:  # one (lo, hi) for all: the amount per (triangle, grid sample)
                self._grid[:] = weights.break_amount(self._grid, *distances)
                mode = BREAK_GRID
            else:
                mode = BREAK_PER_CV
                lo = np.ascontiguousarray(distances[0], dtype=f32)
                hi = np.ascontiguousarray(distances[1], dtype=f32)
        constant = self.constant is not None and mode == BREAK_OFF and masked is self._empty3
        base = self.constant if constant else self.base
        blend = self._empty if (constant or self.blend is None) else self.blend
        if keep_weights and not constant:
            if self._w is None or fresh:
                w_out = np.empty((3, N), f32)
                if not fresh:
                    self._w = w_out
            else:
                w_out = self._w
        else:
            w_out = self._empty3
        if out is None:
            out = np.empty((N, 3), f32) if carry else np.zeros((0, 3), f32)
        _frame(self._tab, self.rows, self.frac, self.transfer.offsets_cv, base, self.dominant, masked, multipliers,
               self.cells, blend, self._grid, mode, lo, hi, carry, out, w_out, self._bounds)
        self.weights = self.constant if constant else (w_out if keep_weights else None)
        if carry:
            b = self._bounds
            self.extent = np.stack([b[:, :3].min(axis=0), b[:, 3:].max(axis=0)])
        return out


@njit(cache=True, nogil=True, parallel=True)
def _frame(tab, rows, frac, offsets, base, dominant, masked, multipliers, cells, blend, grid, mode, lo, hi, carry,
           out, weights_out, bounds):
    """The fused pass over CV chunks (see Engine). Inputs of steps that are off are zero-length."""
    N = rows.shape[0]
    has_frac = frac.shape[0] == N
    manual = masked.shape[1] == N
    has_blend = blend.shape[0] == N
    keep = weights_out.shape[1] == N
    one, zero = np.float32(1.0), np.float32(0.0)
    chunks = (N + CHUNK - 1) // CHUNK
    for c in prange(chunks):
        x0 = y0 = z0 = np.float32(np.inf)
        x1 = y1 = z1 = np.float32(-np.inf)
        for n in range(c * CHUNK, min(N, (c + 1) * CHUNK)):
            dom = dominant[n]
            d0 = one if dom == 0 else zero
            d1 = one if dom == 1 else zero
            d2 = one if dom == 2 else zero
            if manual:
                w0 = masked[0, n] * weights.grid_at_cv(multipliers[0], cells, frac, n, has_frac)
                w1 = masked[1, n] * weights.grid_at_cv(multipliers[1], cells, frac, n, has_frac)
                w2 = masked[2, n] * weights.grid_at_cv(multipliers[2], cells, frac, n, has_frac)
            else:
                w0, w1, w2 = base[0, n], base[1, n], base[2, n]
            b = blend[n] if has_blend else np.float32(-1.0)
            if mode != BREAK_OFF:
                a = weights.grid_at_cv(grid, cells, frac, n, has_frac)
                if mode == BREAK_PER_CV:
                    a = weights.smootherstep(a, lo[n], one / (hi[n] - lo[n])) if hi[n] > lo[n] else zero
                b = a if b < zero else weights.either_f32(b, a)
            if b >= zero or manual:
                w0, w1, w2 = weights.finish_cv(w0, w1, w2, d0, d1, d2, manual, b)
            if keep:
                weights_out[0, n], weights_out[1, n], weights_out[2, n] = w0, w1, w2
            if carry:
                x, y, z = carry_cv(tab, rows, frac, offsets, n, w0, w1, w2, has_frac)
                out[n, 0], out[n, 1], out[n, 2] = x, y, z
                x0, y0, z0 = min(x0, x), min(y0, y), min(z0, z)
                x1, y1, z1 = max(x1, x), max(y1, y), max(z1, z)
        bounds[c, 0], bounds[c, 1], bounds[c, 2] = x0, y0, z0
        bounds[c, 3], bounds[c, 4], bounds[c, 5] = x1, y1, z1


@njit(cache=True, nogil=True, parallel=True)
def _bounds(points, out):
    N = points.shape[0]
    chunks = (N + CHUNK - 1) // CHUNK
    for c in prange(chunks):
        lo = np.full(3, np.inf, dtype=np.float32)
        hi = np.full(3, -np.inf, dtype=np.float32)
        for n in range(c * CHUNK, min(N, (c + 1) * CHUNK)):
            for i in range(3):
                lo[i] = min(lo[i], points[n, i])
                hi[i] = max(hi[i], points[n, i])
        out[c, :3] = lo
        out[c, 3:] = hi


def bounds(points):
    """points (N, 3) float32, N > 0 -> (2, 3) float32 (lo, hi), compiled (for points changed after evaluate)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    out = np.empty(((len(points) + CHUNK - 1) // CHUNK, 6), dtype=np.float32)
    _bounds(points, out)
    return np.stack([out[:, :3].min(axis=0), out[:, 3:].max(axis=0)])
