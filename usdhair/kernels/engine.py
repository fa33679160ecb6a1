"""The frame engine: one render prim's weight pipeline, transfer and extent, one compiled pass a frame.

Prepared once at rest from arrays (Engine.__init__: the transfer's rest precompute, the
pipeline's constant steps folded, buffers allocated), then `evaluate` turns this frame's
guide points and controls into render points: per chunk of CVs (numba threads, no GIL)
each CV's weights (barycentrics x clump mask x manual weights, renormalized, blended toward
the dominant guide by either(clumpBlend, break amount)) are computed and used at once to
carry it by its three guides, and the chunk's bounds are kept for the extent. Each CV is
read and written once. When every hair has the same CV count on the guides' own parameter grid
(Lookup.frac None: the usual groom), CV j of a hair reads table column j of each of its guides:
the pass then goes hair by hair (`_frame_grid`), the table unpacked (12, G*M) and the offsets and
weights component-major (folded weights per hair), so the carry reads every array at unit stride
and LLVM vectorizes it (8 CVs per instruction); otherwise CV by CV from the packed table (`_frame`).
The semantics are those of kernels.weights and kernels.interpolation (docs/controls.md): the per-CV
code is theirs (weights.finish_cv; the carry is interpolation.carry_cv's arithmetic in its order, so
both passes give the same bits).
"""

import functools

import llvmlite.binding as llvm
import numpy as np
from numba import njit, prange

from . import curves, spread, weights
from .interpolation import CHUNK

BREAK_OFF, BREAK_GRID, BREAK_PER_CV = 0, 1, 2  # break amount: none / per (triangle, grid sample) / per CV
HAIRS = 512  # hairs per block of the on-grid kernel's parallel loop
CONSTANT = object()  # Engine._weights after a pass whose weights are the constant ones

# The on-grid kernel's inner loop (one hair's CVs) reads 48 rows (36 of the table, 9 of offsets, 3 of
# weights) and writes one: LLVM's loop vectorizer proves them apart with runtime checks, and above its
# default number of checks it gives up ("too many memory checks needed"; C code would use a pragma, which
# numba cannot attach): the loop then stays scalar. Raising the limit only lets LLVM vectorize loops it
# would otherwise leave scalar (the checks keep them correct). It must be set before the kernels compile
# (a cached kernel keeps the code it was compiled to); it applies to everything LLVM compiles in the process.
llvm.set_option("usdhair", "-vectorize-memory-check-threshold=1024")


class Engine:
    """One render prim's per-frame evaluation.

    transfer: interpolation.Transfer; bary (3, N) float32 barycentric weights per CV (when folded, (3, H)
    per hair is accepted too: on the grid the pass then reads them per hair, 12 bytes a CV less to stream
    and to keep);
    dominant (N,) int dominant slot; triangles (T, 3) connectivity; tri (N,) int each CV's
    triangle (or (H,) each hair's); mask (3, N) bool clump mask or None; multipliers (3, N) float32 static manual
    weights at the CVs or None; blend (N,) float32 clumpBlend or None; manual_grid (rows, t)
    from weights.manual_grid when hair:weights are animated, else None; folded: bary is already
    the folded base (bary x mask x multipliers, renormalized), kept without a copy.
    After evaluate: `table` (12, G*M) float32 this frame's guide table, `weights` (3, N)
    float32 the pipeline's weights (None unless asked for or constant), `extent` (2, 3)
    float32 the points' bounds. `base` and `constant` are (3, N) per CV (made from the per-hair
    weights on demand, when those are what is kept).
    """

    def __init__(self, transfer, bary, dominant, triangles, tri, mask=None, multipliers=None, blend=None,
                 manual_grid=None, folded=False):
        t = self.transfer = transfer
        self.dominant = np.ascontiguousarray(dominant, dtype=np.int8)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.on_grid = t.grid_frac is None  # every hair's CV j at grid sample j (interpolation.parameter_grid)
        self.N = int(t.counts.sum())
        tri = np.asarray(tri, dtype=np.int32)
        self._tri_hair = tri if len(tri) == len(t.counts) else tri[np.cumsum(t.counts) - t.counts]  # (H,) per hair
        self.frac = (np.zeros(0, np.float32) if t.grid_frac is None
                     else np.ascontiguousarray(t.grid_frac, dtype=np.float32))
        self.blend = None if blend is None else np.ascontiguousarray(blend, dtype=np.float32)
        self.manual_grid = manual_grid
        # The steps that do not change per frame, folded once.
        # folded: bary already holds mask x multipliers x bary renormalized (mask and multipliers None); kept as is.
        self._base = bary if folded else weights.combine(bary, self.dominant, mask, multipliers)
        self.masked = None
        if manual_grid is not None:  # per frame: (bary x mask) x this frame's multipliers
            self.masked = np.ascontiguousarray(bary if mask is None else bary * mask, dtype=np.float32)
        self._constant = None  # the weights, when no control changes them per frame (set_constant), as _base
        self._constant_cv = None  # ... per CV, made when asked for (collision, debug)
        # Both passes go hair by hair and read the (12, G*M) table as it is.
        self._hair_rows = np.ascontiguousarray(t.hair_guides, dtype=np.int64) * t.grid_size  # (H, 3)
        if self.on_grid:
            self._hair_cells = self._tri_hair.astype(np.int64) * t.grid_size  # (H,) cell of each hair's grid sample 0
        else:
            self._starts = curves.offsets(t.counts)  # (H + 1,) each hair's first CV
            self._index = np.ascontiguousarray(t.grid_index, dtype=np.int32)  # (N,) each CV's grid sample
        self._bounds = np.empty(((len(t.counts) + HAIRS - 1) // HAIRS, 6), dtype=np.float32)
        self._grid = np.empty(len(self.triangles) * t.grid_size, dtype=np.float32)
        self._empty = np.zeros(0, np.float32)
        self._empty3 = np.zeros((3, 0), np.float32)
        self._no_cells = np.zeros(0, np.int32)
        self._w = None  # the weights buffer, allocated on first use
        self.table, self._weights, self.extent = None, None, None

    @functools.cached_property
    def cells(self):
        """(N,) int32 each CV's cell of a per-(triangle, grid sample) table (weights.grid_cells), made on
        first use: only the per-CV pass reads it (break distances, animated hair:weights; on the grid the
        pass reads each hair's cell of grid sample 0 instead)."""
        t = self.transfer
        return weights.grid_cells(np.repeat(self._tri_hair, t.counts), t.grid_index, t.grid_size)

    def _per_cv(self, w):
        return w if w.shape[1] == self.N else weights.per_cv(w.T, self.transfer.counts)

    @property
    def weights(self):
        """(3, N) float32 the last pass's weights (None unless asked for or constant; constant: `constant`)."""
        return self.constant if self._weights is CONSTANT else self._weights

    @property
    def base(self):
        """(3, N) float32 bary x clump mask x static manual weights, renormalized (per CV; made on demand when
        kept per hair)."""
        return self._per_cv(self._base)

    @property
    def constant(self):
        """(3, N) float32 the weights when no control changes them per frame (after set_constant), else None."""
        if self._constant is not None and self._constant_cv is None:
            self._constant_cv = self._per_cv(self._constant)
        return self._constant_cv

    @property
    def onehot(self):
        """(3, N) float32 1 at each CV's dominant slot (made on demand from `dominant`)."""
        return weights.onehot(self.dominant)

    def set_constant(self):
        """Declare that neither manual weights nor break distances vary: fold clumpBlend in once."""
        self._constant = (self._base if self.blend is None
                          else weights.combine(self.base, self.dominant, blend=self.blend))
        self._constant_cv = None

    def evaluate(self, guide_points, manual=None, distances=None, out=None, keep_weights=False, frame_points=None,
                 root_frames=None):
        """guide_points (Pg, 3) this frame (after the clump pull), manual (T*K, 3) this frame's
        hair:weights or None (static ones are folded at rest), distances (lo, hi) break distances
        (scalars, or (N,) per CV) or None -> points (N, 3) float32 (into out when given).
        keep_weights: also fill `weights` (3, N) with this frame's pipeline weights. frame_points (the
        unpulled guides) and root_frames (the skin's): as interpolation.Transfer.table."""
        self.table = self.transfer.table(guide_points, frame_points=frame_points, root_frames=root_frames)
        return self.run(self.table, manual, distances, out, keep_weights, True)

    def weights_at(self, table, manual=None, distances=None):
        """(3, N) float32 the pipeline's weights for this frame's guide table, without the transfer."""
        self.run(table, manual, distances, None, True, False, fresh=True)
        return self.weights

    def run(self, table, manual, distances, out, keep_weights, carry, fresh=False):
        """The pass behind evaluate/weights_at; `weights` reuses one buffer across frames unless fresh."""
        N, f32 = self.N, np.float32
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
        constant = self._constant is not None and mode == BREAK_OFF and masked is self._empty3
        base = self._constant if constant else self._base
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
        # computed: some step changes the weights per CV this frame, or they are asked for (else `base` is
        # read as it is)
        computed = mode != BREAK_OFF or masked is not self._empty3 or len(blend) == N or w_out.shape[1] == N
        flat = out.reshape(-1)  # (N * 3,) a view (out is C-contiguous)
        table = np.ascontiguousarray(table, dtype=f32)
        if self.on_grid:
            _frame_grid(table, self._hair_rows, int(self.transfer.counts[0]),
                        self.transfer.offsets, base, self.dominant, masked, multipliers, self._hair_cells, blend,
                        self._grid,
                        mode, lo, hi, computed, carry, flat, w_out, self._bounds)
        else:
            cells = self.cells if (mode != BREAK_OFF or masked is not self._empty3) else self._no_cells
            _frame(table, self._hair_rows, self._starts, self._index, self.frac, self.transfer.offsets, base,
                   self.dominant, masked, multipliers, cells, blend, self._grid, mode, lo, hi, computed, carry, flat,
                   w_out, self._bounds)
        self._weights = CONSTANT if constant else (w_out if keep_weights else None)
        if carry:
            b = self._bounds
            self.extent = np.stack([b[:, :3].min(axis=0), b[:, 3:].max(axis=0)])
        return out


@njit(cache=True, nogil=True, inline="always")
def _cv_weights(n, nb, base, dominant, masked, multipliers, cells, frac, has_frac, manual, blend, has_blend, grid, mode,
                lo, hi):
    """The weight pipeline at CV n, base read at column nb (n, or n's hair) (see Engine; inputs of steps that are
    off are zero-length) -> (w0, w1, w2)."""
    one, zero = np.float32(1.0), np.float32(0.0)
    dom = dominant[n]
    d0 = one if dom == 0 else zero
    d1 = one if dom == 1 else zero
    d2 = one if dom == 2 else zero
    if manual:
        w0 = masked[0, n] * weights.grid_at_cv(multipliers[0], cells, frac, n, has_frac)
        w1 = masked[1, n] * weights.grid_at_cv(multipliers[1], cells, frac, n, has_frac)
        w2 = masked[2, n] * weights.grid_at_cv(multipliers[2], cells, frac, n, has_frac)
    else:
        w0, w1, w2 = base[0, nb], base[1, nb], base[2, nb]
    b = blend[n] if has_blend else np.float32(-1.0)
    if mode != BREAK_OFF:
        a = weights.grid_at_cv(grid, cells, frac, n, has_frac)
        if mode == BREAK_PER_CV:
            a = weights.smootherstep(a, lo[n], one / (hi[n] - lo[n])) if hi[n] > lo[n] else zero
        b = a if b < zero else weights.either_f32(b, a)
    if b >= zero or manual:
        w0, w1, w2 = weights.finish_cv(w0, w1, w2, d0, d1, d2, manual, b)
    return w0, w1, w2


@njit(cache=True, nogil=True, inline="always")
def _lerp_at(table, i, r, f):
    """Row i of a (12, R) table at column r moved fraction f toward column r + 1 (interpolation._at's arithmetic)."""
    v = table[i, r]
    v += f * (table[i, r + 1] - v)
    return v


@njit(cache=True, nogil=True, inline="always")
def _slot_axis(table, axis, r, f, o0, o1, o2, w):
    """One guide slot's weighted carry along one axis: (rest offset in the slot's frame + origin) x weight,
    with table rows axis (origin), 3 + axis, 6 + axis, 9 + axis (the frame's axes) at column r moved f."""
    c = _lerp_at(table, 3 + axis, r, f) * o0
    c += _lerp_at(table, 6 + axis, r, f) * o1
    c += _lerp_at(table, 9 + axis, r, f) * o2
    c += _lerp_at(table, axis, r, f)
    c *= w
    return c


@njit(cache=True, nogil=True, inline="always")
def _carry_hair_frac(table, p0, p1, p2, index, frac, offsets, s, K, w, ws, out):
    """Carry the K CVs of one hair between grid samples (CV s+j at table column p_k + index[s+j] of its slot-k
    guide, moved frac[s+j] toward the next) and sum them with weights w[:, ws + j] into out[3 s : 3 (s + K)].

    carry_cv's arithmetic in its order (float32, no fastmath; x starts at 0 and adds each slot's term, as there):
    the same bits. Every read but the table's is a unit-stride slice, so LLVM vectorizes the loop over j (the
    table by gathers)."""
    zero = np.float32(0.0)
    ix, fr = index[s:s + K], frac[s:s + K]
    a0, a1, a2 = offsets[0, 0, s:s + K], offsets[0, 1, s:s + K], offsets[0, 2, s:s + K]
    b0, b1, b2 = offsets[1, 0, s:s + K], offsets[1, 1, s:s + K], offsets[1, 2, s:s + K]
    c0, c1, c2 = offsets[2, 0, s:s + K], offsets[2, 1, s:s + K], offsets[2, 2, s:s + K]
    w0, w1, w2 = w[0, ws:ws + K], w[1, ws:ws + K], w[2, ws:ws + K]
    o = out[3 * s:3 * (s + K)]
    for j in range(K):
        f = fr[j]
        r0, r1, r2 = p0 + ix[j], p1 + ix[j], p2 + ix[j]
        x = zero + _slot_axis(table, 0, r0, f, a0[j], a1[j], a2[j], w0[j])
        y = zero + _slot_axis(table, 1, r0, f, a0[j], a1[j], a2[j], w0[j])
        z = zero + _slot_axis(table, 2, r0, f, a0[j], a1[j], a2[j], w0[j])
        x += _slot_axis(table, 0, r1, f, b0[j], b1[j], b2[j], w1[j])
        y += _slot_axis(table, 1, r1, f, b0[j], b1[j], b2[j], w1[j])
        z += _slot_axis(table, 2, r1, f, b0[j], b1[j], b2[j], w1[j])
        x += _slot_axis(table, 0, r2, f, c0[j], c1[j], c2[j], w2[j])
        y += _slot_axis(table, 1, r2, f, c0[j], c1[j], c2[j], w2[j])
        z += _slot_axis(table, 2, r2, f, c0[j], c1[j], c2[j], w2[j])
        o[3 * j] = x
        o[3 * j + 1] = y
        o[3 * j + 2] = z


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _frame(table, hair_rows, starts, index, frac, offsets, base, dominant, masked, multipliers, cells, blend, grid,
           mode, lo, hi, computed, carry, out, weights_out, bounds):
    """The fused pass between grid samples, over blocks of HAIRS hairs (see Engine): table (12, G*M), hair_rows
    (H, 3) int64 table column of grid sample 0 of each hair's guide per slot, starts (H + 1,) int64 each hair's
    first CV, index (N,) int32 each CV's grid sample, frac (N,) float32 its fraction toward the next, offsets
    (3, 3, N), base (3, N) per CV or (3, H) per hair, cells (N,) (weights.grid_cells; empty unless a step reads
    a per-(triangle, grid sample) table), out (N * 3,) the points flat. Inputs of steps that are off are
    zero-length. computed: run the weight pipeline (_cv_weights, per CV, into weights_out when it has N
    columns, else a block's scratch), else carry by `base` as it is. Per block: each hair's weights, its carry
    (_carry_hair_frac), then the block's bounds from the points just written.

    error_model "numpy" (here and in _frame_grid): no zero-division checks (raising branches in the weight
    pipeline's loop, measurably slower); every division in it is guarded (finish_cv, _cv_weights)."""
    H = hair_rows.shape[0]
    N = index.shape[0]
    manual = masked.shape[1] == N
    has_blend = blend.shape[0] == N
    keep = weights_out.shape[1] == N
    hair_base = base.shape[1] != N  # per hair
    longest = 0
    for h in range(H):
        longest = max(longest, starts[h + 1] - starts[h])
    blocks = (H + HAIRS - 1) // HAIRS
    for b in prange(blocks):
        scratch = np.empty((3, longest), np.float32)
        for h in range(b * HAIRS, min(H, (b + 1) * HAIRS)):
            s, K = starts[h], starts[h + 1] - starts[h]
            src, at = base, s
            if computed:
                dst, off = (weights_out, s) if keep else (scratch, 0)
                for j in range(K):
                    w0, w1, w2 = _cv_weights(s + j, h if hair_base else s + j, base, dominant, masked, multipliers,
                                             cells, frac, True, manual, blend, has_blend, grid, mode, lo, hi)
                    dst[0, off + j], dst[1, off + j], dst[2, off + j] = w0, w1, w2
                src, at = dst, off
            elif hair_base:  # the hair's weights for each of its CVs (in cache: the carry then reads them per CV)
                for j in range(K):
                    scratch[0, j], scratch[1, j], scratch[2, j] = base[0, h], base[1, h], base[2, h]
                src, at = scratch, 0
            if carry:
                _carry_hair_frac(table, hair_rows[h, 0], hair_rows[h, 1], hair_rows[h, 2], index, frac, offsets, s, K,
                                 src, at, out)
        if carry:
            x0 = y0 = z0 = np.float32(np.inf)
            x1 = y1 = z1 = np.float32(-np.inf)
            for q in range(3 * starts[b * HAIRS], 3 * starts[min(H, (b + 1) * HAIRS)], 3):
                x, y, z = out[q], out[q + 1], out[q + 2]
                x0, y0, z0 = min(x0, x), min(y0, y), min(z0, z)
                x1, y1, z1 = max(x1, x), max(y1, y), max(z1, z)
            bounds[b, 0], bounds[b, 1], bounds[b, 2] = x0, y0, z0
            bounds[b, 3], bounds[b, 4], bounds[b, 5] = x1, y1, z1


@njit(cache=True, nogil=True, inline="always")
def _carry_hair(tab, p0, p1, p2, K, offsets, s, w, ws, out):
    """Carry the K CVs of one hair on the grid (CVs s..s+K-1, CV s+j at table column p_k + j of its slot-k
    guide) and sum them with weights w[:, ws + j] into out[3 s : 3 (s + K)].

    Every read is a unit-stride slice, so LLVM vectorizes the loop over j; the arithmetic is carry_cv's,
    in its order (float32, no fastmath): the same bits."""
    t00, t01, t02 = tab[0, p0:p0 + K], tab[1, p0:p0 + K], tab[2, p0:p0 + K]
    t03, t04, t05 = tab[3, p0:p0 + K], tab[4, p0:p0 + K], tab[5, p0:p0 + K]
    t06, t07, t08 = tab[6, p0:p0 + K], tab[7, p0:p0 + K], tab[8, p0:p0 + K]
    t09, t10, t11 = tab[9, p0:p0 + K], tab[10, p0:p0 + K], tab[11, p0:p0 + K]
    u00, u01, u02 = tab[0, p1:p1 + K], tab[1, p1:p1 + K], tab[2, p1:p1 + K]
    u03, u04, u05 = tab[3, p1:p1 + K], tab[4, p1:p1 + K], tab[5, p1:p1 + K]
    u06, u07, u08 = tab[6, p1:p1 + K], tab[7, p1:p1 + K], tab[8, p1:p1 + K]
    u09, u10, u11 = tab[9, p1:p1 + K], tab[10, p1:p1 + K], tab[11, p1:p1 + K]
    v00, v01, v02 = tab[0, p2:p2 + K], tab[1, p2:p2 + K], tab[2, p2:p2 + K]
    v03, v04, v05 = tab[3, p2:p2 + K], tab[4, p2:p2 + K], tab[5, p2:p2 + K]
    v06, v07, v08 = tab[6, p2:p2 + K], tab[7, p2:p2 + K], tab[8, p2:p2 + K]
    v09, v10, v11 = tab[9, p2:p2 + K], tab[10, p2:p2 + K], tab[11, p2:p2 + K]
    a0, a1, a2 = offsets[0, 0, s:s + K], offsets[0, 1, s:s + K], offsets[0, 2, s:s + K]
    b0, b1, b2 = offsets[1, 0, s:s + K], offsets[1, 1, s:s + K], offsets[1, 2, s:s + K]
    c0, c1, c2 = offsets[2, 0, s:s + K], offsets[2, 1, s:s + K], offsets[2, 2, s:s + K]
    w0, w1, w2 = w[0, ws:ws + K], w[1, ws:ws + K], w[2, ws:ws + K]
    o = out[3 * s:3 * (s + K)]
    for j in range(K):
        x = t03[j] * a0[j]
        x += t06[j] * a1[j]
        x += t09[j] * a2[j]
        x += t00[j]
        x *= w0[j]
        y = t04[j] * a0[j]
        y += t07[j] * a1[j]
        y += t10[j] * a2[j]
        y += t01[j]
        y *= w0[j]
        z = t05[j] * a0[j]
        z += t08[j] * a1[j]
        z += t11[j] * a2[j]
        z += t02[j]
        z *= w0[j]
        c = u03[j] * b0[j]
        c += u06[j] * b1[j]
        c += u09[j] * b2[j]
        c += u00[j]
        x += c * w1[j]
        c = u04[j] * b0[j]
        c += u07[j] * b1[j]
        c += u10[j] * b2[j]
        c += u01[j]
        y += c * w1[j]
        c = u05[j] * b0[j]
        c += u08[j] * b1[j]
        c += u11[j] * b2[j]
        c += u02[j]
        z += c * w1[j]
        c = v03[j] * c0[j]
        c += v06[j] * c1[j]
        c += v09[j] * c2[j]
        c += v00[j]
        x += c * w2[j]
        c = v04[j] * c0[j]
        c += v07[j] * c1[j]
        c += v10[j] * c2[j]
        c += v01[j]
        y += c * w2[j]
        c = v05[j] * c0[j]
        c += v08[j] * c1[j]
        c += v11[j] * c2[j]
        c += v02[j]
        z += c * w2[j]
        o[3 * j] = x
        o[3 * j + 1] = y
        o[3 * j + 2] = z


@njit(cache=True, nogil=True, inline="always")
def _weights_hair(s, h, K, cell, base, hair_base, dominant, masked, multipliers, manual, blend, has_blend, grid, mode,
                  lo, hi, dst, off):
    """The weight pipeline for the K CVs of hair h on the grid (CVs s..s+K-1, CV s+j in cell `cell` + j of the
    per-(triangle, grid sample) tables) into dst[:, off:off + K]: _cv_weights's steps and arithmetic, in its
    order (the same bits), every read a unit-stride slice (or the hair's own base), so LLVM vectorizes it."""
    one, zero = np.float32(1.0), np.float32(0.0)
    dom = dominant[s:s + K]
    has_grid = mode != BREAK_OFF
    per_cv = mode == BREAK_PER_CV
    a_row = grid[cell:cell + K] if has_grid else grid[0:0]
    lo_row = lo[s:s + K] if per_cv else lo[0:0]
    hi_row = hi[s:s + K] if per_cv else hi[0:0]
    bl = blend[s:s + K] if has_blend else blend[0:0]
    if manual:
        m0, m1, m2 = masked[0, s:s + K], masked[1, s:s + K], masked[2, s:s + K]
        x0, x1, x2 = multipliers[0, cell:cell + K], multipliers[1, cell:cell + K], multipliers[2, cell:cell + K]
    else:
        m0 = m1 = m2 = x0 = x1 = x2 = masked[0, 0:0]
    if hair_base:
        h0, h1, h2 = base[0, h], base[1, h], base[2, h]
        b0 = b1 = b2 = base[0, 0:0]
    else:
        h0 = h1 = h2 = zero
        b0, b1, b2 = base[0, s:s + K], base[1, s:s + K], base[2, s:s + K]
    d0_out, d1_out, d2_out = dst[0, off:off + K], dst[1, off:off + K], dst[2, off:off + K]
    if mode == BREAK_GRID and not manual and not has_blend and not hair_base:  # the usual case, its own loop
        for j in range(K):  # (the general loop below with these steps on and the others off: the same bits)
            d = dom[j]
            w0, w1, w2 = weights.finish_cv(b0[j], b1[j], b2[j], one if d == 0 else zero, one if d == 1 else zero,
                                           one if d == 2 else zero, False, a_row[j])
            d0_out[j], d1_out[j], d2_out[j] = w0, w1, w2
        return
    for j in range(K):
        d = dom[j]
        d0 = one if d == 0 else zero
        d1 = one if d == 1 else zero
        d2 = one if d == 2 else zero
        if manual:
            w0, w1, w2 = m0[j] * x0[j], m1[j] * x1[j], m2[j] * x2[j]
        elif hair_base:
            w0, w1, w2 = h0, h1, h2
        else:
            w0, w1, w2 = b0[j], b1[j], b2[j]
        b = bl[j] if has_blend else np.float32(-1.0)
        if has_grid:
            a = a_row[j]
            if per_cv:
                a = weights.smootherstep(a, lo_row[j], one / (hi_row[j] - lo_row[j])) if hi_row[j] > lo_row[j] else zero
            b = a if b < zero else weights.either_f32(b, a)
        if b >= zero or manual:
            w0, w1, w2 = weights.finish_cv(w0, w1, w2, d0, d1, d2, manual, b)
        d0_out[j], d1_out[j], d2_out[j] = w0, w1, w2


@njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def _frame_grid(tab, hair_rows, K, offsets, base, dominant, masked, multipliers, hair_cells, blend, grid, mode, lo,
                hi, computed, carry, out, weights_out, bounds):
    """The fused pass over blocks of HAIRS hairs, all with K CVs on the grid (see Engine): tab (12, G*M) table,
    hair_rows (H, 3) int64 table column of grid sample 0 of each hair's guide per slot, offsets (3, 3, N),
    out (N * 3,) the points flat, base (3, N) per CV or (3, H) per hair, hair_cells (H,) int64 each hair's
    triangle x K (its cell of grid sample 0 in the per-(triangle, grid sample) tables; M = K on the grid).
    computed: run the weight pipeline (_weights_hair, into weights_out when it has N columns, else a block's
    scratch), else carry by `base` as it is. Per block: the weights of each hair, its carry (vectorized,
    _carry_hair), then the block's bounds from the points just written (still in cache)."""
    H = hair_rows.shape[0]
    N = H * K
    manual = masked.shape[1] == N
    has_blend = blend.shape[0] == N
    keep = weights_out.shape[1] == N
    hair_base = base.shape[1] != N  # per hair
    blocks = (H + HAIRS - 1) // HAIRS
    for b in prange(blocks):
        scratch = np.empty((3, K), np.float32)
        for h in range(b * HAIRS, min(H, (b + 1) * HAIRS)):
            s = h * K
            src, at = base, s
            if computed:
                dst, off = (weights_out, s) if keep else (scratch, 0)
                _weights_hair(s, h, K, hair_cells[h], base, hair_base, dominant, masked, multipliers, manual, blend,
                              has_blend, grid, mode, lo, hi, dst, off)
                src, at = dst, off
            elif hair_base:  # the hair's weights for each of its CVs (in cache: the carry then reads them per CV)
                for j in range(K):
                    scratch[0, j], scratch[1, j], scratch[2, j] = base[0, h], base[1, h], base[2, h]
                src, at = scratch, 0
            if carry:
                _carry_hair(tab, hair_rows[h, 0], hair_rows[h, 1], hair_rows[h, 2], K, offsets, s, src, at, out)
        if carry:
            x0 = y0 = z0 = np.float32(np.inf)
            x1 = y1 = z1 = np.float32(-np.inf)
            for q in range(3 * b * HAIRS * K, 3 * min(H, (b + 1) * HAIRS) * K, 3):
                x, y, z = out[q], out[q + 1], out[q + 2]
                x0, y0, z0 = min(x0, x), min(y0, y), min(z0, z)
                x1, y1, z1 = max(x1, x), max(y1, y), max(z1, z)
            bounds[b, 0], bounds[b, 1], bounds[b, 2] = x0, y0, z0
            bounds[b, 3], bounds[b, 4], bounds[b, 5] = x1, y1, z1


@njit(cache=True, nogil=True, parallel=True)
def _bounds(points, out):
    N = points.shape[0]
    chunks = (N + CHUNK - 1) // CHUNK
    for c in prange(chunks):
        x0 = y0 = z0 = np.float32(np.inf)  # scalars: kept in registers
        x1 = y1 = z1 = np.float32(-np.inf)
        for n in range(c * CHUNK, min(N, (c + 1) * CHUNK)):
            x, y, z = points[n, 0], points[n, 1], points[n, 2]
            x0, x1 = min(x0, x), max(x1, x)
            y0, y1 = min(y0, y), max(y1, y)
            z0, z1 = min(z0, z), max(z1, z)
        out[c, 0], out[c, 1], out[c, 2], out[c, 3], out[c, 4], out[c, 5] = x0, y0, z0, x1, y1, z1


def bounds(points):
    """points (N, 3) float32, N > 0 -> (2, 3) float32 (lo, hi), compiled (for points changed after evaluate)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    out = np.empty(((len(points) + CHUNK - 1) // CHUNK, 6), dtype=np.float32)
    _bounds(points, out)
    return np.stack([out[:, :3].min(axis=0), out[:, 3:].max(axis=0)])
