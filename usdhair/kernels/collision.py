"""Collision resolution: move render CVs out of colliders, easing in and out over a band of clearance.

The distance is a field: each collider gets a narrow band (``Collider.band``: a lattice of exact
signed distances around its surface, once per shape) and reads it through its interpolating quadratic
B-spline (``_field_at``: C1 in the point, its gradient the way out; the exact depth, from a BVH over
the triangles, only farther inside than the band measures). Each render CV near a collider, each
segment midpoint and, on long segments, more points between (``_samples``) gets a **target
clearance** from its field distance ``d``: ``d`` itself from ``offset + band``
on, eased below it (``_target``: C1 in ``d``, never below ``offset + CLEARANCE band``), and no higher than
its root's clearance plus ROOT_RISE times the arc length from it. What falls short is moved, in order:

1. toward the hair's **guides**, dominant first, then the other two by barycentric weight, each
   from where the last left the hair (``_guide_kernel``): per sample the blend a straight-line
   step and one correction give, used fully where the way rises from the surface at least as
   steeply as EFFICIENCY; per hair the share its predecessors left times a smooth product of how
   clear its carries are; spread along the hair by a smooth max faded both ways over ``falloff``,
   never moving a CV farther than the sample it spreads from moves itself;
2. out along the field's gradient by the eased fix of where the blended hair now is, in a few
   rounds (``_push_kernel``).

No step is a choice or a loop until something holds, and every cap or clip at zero is rounded
off, so the fix is a smooth function of this frame's geometry; roots never move.

The cost follows the hairs near the surface: a first test (``candidates``, one compiled pass over
the CVs, trilinear reads of the band) picks the windows of the hairs that may want a fix; the two
steps above are each one compiled pass over those windows, hair by hair. Exact queries (embree rays
for inside and crossing, the BVH for closest points) count what collides before and after, and only
for the CVs and segments the field puts near contact.

The collider itself (rays, exact distances, the field) is ``collider.Collider``. Curves are flat, as USD
stores them: ``points (N, 3)`` with ``counts (H,)`` CVs per hair.
"""

import numpy as np
from numba import njit, prange

from .collider import (BAND_PAD, _PARALLEL, _Threads, _bound_at, _box_gap, _estimate, _field_at, _move, _near_kernel,
                       motion_args, to_rest)
from .curves import offsets

CLEARANCE = 1.0 / 16.0  # x band: every fixed sample ends at least this far above offset (the eased target's floor)
GUIDE_EASE = 0.25  # every cap or clip is rounded off over this much of its scale: x band (a clearance), x 1 (a blend)
ROOT_RISE = 0.5  # sin 30 degrees: no hair is asked to rise from its root more steeply than this above the surface
EFFICIENCY = 0.6  # sin 37 degrees: a guide's way that rises from the surface at least this steeply is used fully
SUBDIVISIONS = 6  # a segment holds at most 2^6 samples (its CV's included): how deep the samples' arrays are sized
SMOOTH_MAX_P = 8  # the p-norm for a max (which kinks): n equal values read n^(1/8) of one; _pth, _root hard-code 8
MIN_BAND = 1e-3  # x the collider's size: the band used when none is given
GAP_HALVINGS = 3  # the counts split a segment into at most 2^3 pieces, one band read each, before asking a ray
POINT, SEGMENT, ASK_POINT, ASK_SEGMENT = 1, 2, 4, 8  # what the counts' first pass says of a CV (_contacts_kernel)


@njit(cache=True, nogil=True)
def _soft(a, b, k):
    """min(a, b) rounded off over k > 0 (C1; never above the min): how every cap and clip here is rounded."""
    g = max(k - abs(a - b), 0.0) / k
    return min(a, b) - g * g * k / 4.0


@njit(cache=True, nogil=True)
def _pth(x):
    """x^SMOOTH_MAX_P (x >= 0): three squarings."""
    x *= x
    x *= x
    return x * x


@njit(cache=True, nogil=True)
def _root(x):
    """x^(1 / SMOOTH_MAX_P) (x >= 0): three square roots."""
    return np.sqrt(np.sqrt(np.sqrt(x)))


@njit(cache=True, nogil=True)
def _smooth(x):
    """smoothstep on [0, 1]."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@njit(cache=True, nogil=True)
def _target(sd, offset, band):
    """clearance_target for one finite sd (band > 0)."""
    t = (sd - offset) / band
    if t >= 1.0:
        return sd
    tc = min(max(t, 2.0 * CLEARANCE - 1.0), 1.0)  # the quadratic's slope reaches 0 there, at offset + CLEARANCE band
    return offset + band * (tc + (1.0 - tc) ** 2 / (4.0 * (1.0 - CLEARANCE)))


@njit(cache=True, nogil=True, inline="always")
def _wants(e, root, s, offset, band, knee, pad):
    """A sample at estimated clearance e, arc length s from a root at estimated clearance root: may its target
    (_target, capped at the root as _aims does) lie above e, within pad?"""
    if e >= offset + band + pad:
        return False
    a, b = _target(e, offset, band), root + ROOT_RISE * s
    g = max(knee - abs(a - b), 0.0) / knee
    return min(a, b) - g * g * knee / 4.0 - e > -pad


@njit(cache=True, nogil=True, inline="always")
def _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr, px, py, pz):
    """A lower bound of the clearance at (px, py, pz): the band's coarse bound (_bound_at, from cache; off the
    lattice the distance to the collider's box) where that is thr or more, else the band's trilinear distance
    (_estimate; quick where its nearest lattice point is clamped, far beyond it), never below the coarse bound."""
    e = _bound_at(bound, lo, scale, off, px, py, pz)
    if e == off:
        e = max(e, _box_gap(box_lo, box_hi, px, py, pz))
    if e >= thr:
        return e
    return max(e, _estimate(grid, lo, ih, px, py, pz, far, far, quick))


@njit(cache=True, nogil=True, inline="always")
def _least(e0, e1, length, pad):
    """A lower bound of the band's distance along a segment (length) whose ends read e0, e1 (each trusted within
    pad of the exact distance): the surface lies outside the balls of radius e0 - pad and e1 - pad about the ends,
    so along the segment it is no nearer than the radius of the circle where their spheres meet (or, where one ball
    holds the other, than the larger's radius less the length) -> that, less pad; the Lipschitz bound
    (e0 + e1 - length) / 2 - 2 pad where it is larger (always, when the balls leave a gap)."""
    least = 0.5 * (e0 + e1 - length) - 2.0 * pad
    a, b = e0 - pad, e1 - pad
    if a <= 0.0 or b <= 0.0 or a + b <= length or length <= 0.0:
        return least
    if b >= a + length:
        return max(least, b - length - pad)
    if a >= b + length:
        return max(least, a - length - pad)
    f = (a * a - b * b + length * length) / (2.0 * length)  # from the first end to the circle's plane
    return max(least, np.sqrt(max(a * a - f * f, 0.0)) - pad)


@njit(cache=True, nogil=True, inline="always")
def _middle(e0, e1, length, pad):
    """A lower bound of the band's distance at the midpoint of a segment (length) whose ends read e0, e1 (each
    trusted within pad): a surface point s outside the balls of radius a = e0 - pad and b = e1 - pad about the ends
    is no nearer the midpoint m than |s - m|^2 = (|s - a|^2 + |s - b|^2) / 2 - length^2 / 4 (Apollonius) allows
    -> that, less pad; the nearer end's Lipschitz bound where it is larger."""
    least = max(e0, e1) - 0.5 * length - 2.0 * pad
    a, b = e0 - pad, e1 - pad
    if a <= 0.0 or b <= 0.0:
        return least
    return max(least, np.sqrt(max(0.5 * (a * a + b * b) - 0.25 * length * length, 0.0)) - pad)


@njit(cache=True, nogil=True, inline="always")
def _piece_wants(x0, y0, z0, dx, dy, dz, length, e0, e1, arc, root, capped, bound, scale, lo, ih, off, box_lo,
                 box_hi, grid, far, quick, thr, offset, band, knee, pad, stack):
    """Does a sample inside the segment (x0, y0, z0) -> + (dx, dy, dz) (in the band's frame; length; its ends'
    clearances bounded by e0, e1; arc from the root to its start) want a fix (_wants)? Its samples are the
    midpoints of its pieces, as the fix's _samples make them: the segment's own, then, down to SUBDIVISIONS levels,
    its halves', their halves'... of the pieces longer than 2 band (the guides' samples, _aims) or, where the
    segment's midpoint may lie within offset + band / 2, longer than band / 2 (the push's finer ones). A piece
    whose ends leave no room for a fix (its least clearance: _least), or none below what the root lets its samples
    aim at when capped, is skipped with its samples; else its midpoint is read (_clearance). stack (SUBDIVISIONS +
    1, 4) scratch."""
    sp = 1
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = 0.0, 1.0, e0, e1
    finest = 2.0 * band  # the shortest piece with a sample inside: the push's band / 2 once the midpoint is near
    while sp > 0:
        sp -= 1
        t0, t1, a0, a1 = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
        piece = (t1 - t0) * length
        if t1 - t0 < 1.0 and (piece <= finest or t1 - t0 < 0.99 / 2 ** (SUBDIVISIONS - 1)):
            continue  # no sample inside
        least = _least(a0, a1, piece, pad)
        if least >= thr or (capped and least >= root + ROOT_RISE * (arc + t1 * length) + pad):
            continue  # too far for a fix, or above what the root lets its samples aim at
        tm = 0.5 * (t0 + t1)
        em = _middle(a0, a1, piece, pad)  # the midpoint's own bound, from the ends: read only if that leaves room
        if em < thr and not (capped and em >= root + ROOT_RISE * (arc + tm * length) + pad):
            em = max(em, _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr,
                                    x0 + tm * dx, y0 + tm * dy, z0 + tm * dz))
            if em < thr and _wants(em, root, arc + tm * length, offset, band, knee, pad):
                return True
        if t1 - t0 == 1.0 and em < offset + 0.5 * band + pad:
            finest = 0.5 * band
        stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = tm, t1, em, a1
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2], stack[sp + 1, 3] = t0, tm, a0, em
        sp += 2
    return False


@njit(cache=True, nogil=True, inline="always")
def _at(points, i, rigid, rt):
    """points[i] where the band reads it: rt[:3] @ points[i] + rt[3] when rigid (a rotation and translation into
    the collider's frame), else itself."""
    x, y, z = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
    if not rigid:
        return x, y, z
    return (rt[0, 0] * x + rt[0, 1] * y + rt[0, 2] * z + rt[3, 0],
            rt[1, 0] * x + rt[1, 1] * y + rt[1, 2] * z + rt[3, 1],
            rt[2, 0] * x + rt[2, 1] * y + rt[2, 2] * z + rt[3, 2])


@njit(cache=True, nogil=True, inline="always")
def _arcs_to(points, s0, arcs, known, j):
    """arcs[m] the arc length from the hair's root points[s0] to its CV m, summed for m up to j (from known on)
    -> the last summed."""
    while known < j:
        i = s0 + known
        dx, dy, dz = points[i + 1, 0] - points[i, 0], points[i + 1, 1] - points[i, 1], points[i + 1, 2] - points[i, 2]
        arcs[known + 1] = arcs[known] + np.sqrt(dx * dx + dy * dy + dz * dz)
        known += 1
    return max(known, j)


@njit(cache=True, nogil=True, parallel=True)
def _candidates_kernel(points, starts, counts, u, falloff, rigid, rt, bound, lo, scale, off, box_lo, box_hi, grid, h,
                       far, offset, band, knee, pad, first, last, inner, near):
    """The first test per hair, of the samples _samples makes (every CV, every segment's midpoint and, on long
    segments, the points between: _piece_wants) -> first[h], last[h] the CVs (offsets within the hair) of the
    window the exact pass must see: from falloff (in u) and one CV before the first CV or segment with a sample
    that may want a fix (_wants; a root that may collide counts) to as far after the last; -1 when none does;
    inner[h] the CVs of the first and last of those before the falloff is added; near[h] the first and last CV
    outside of which the test proved every CV and segment clear (the band's distance at least thr all along,
    from its ends' bounds alone: the counts need ask nothing there), inner's when that is all of them.

    Each CV reads the band's coarse lower bound first (_bound_at: bound, lo, scale, off; in cache) and the band
    itself (grid, trilinear, each value trusted within pad; far beyond it) only where that bound leaves room for a
    fix (box_lo, box_hi: the collider's box, whose distance bounds points off the lattice). A segment whose ends
    are bounded by e0, e1 is skipped when (e0 + e1 - length) / 2 - 2 pad, the least clearance along it, leaves no
    room for a fix. The hair is looked at from its root to the first sample that may want a fix, then from its tip
    back to the last: the CVs between are never read. rigid: the band lives in another frame, where a point p of
    points reads at rt[:3] @ p + rt[3] (_at: each CV moved as it is read; lengths are the same in both frames)."""
    reach = offset + band
    thr = reach + pad  # a sample may want a fix only below this
    quick = far - 0.5 * np.sqrt(3.0) * h - pad  # a point whose nearest lattice point is clamped is at least this far
    ih = 1.0 / h
    most = 1
    for hh in range(len(counts)):
        most = max(most, counts[hh])
    chunks = min(len(counts), 64)
    for chunk in prange(chunks):
        stack = np.empty((SUBDIVISIONS + 1, 4))  # pieces of a segment left to look at: t0, t1, e0, e1
        arcs = np.empty(most)  # arc length from the root to each CV
        for hh in range(chunk * len(counts) // chunks, (chunk + 1) * len(counts) // chunks):
            s0, n = starts[hh], counts[hh]
            lo_cv, hi_cv = -1, -1
            if n > 0:
                # The root caps what its hair's samples may want; a lower bound of it caps nothing when it is
                # thr + knee or more (no sample that may want a fix aims that high), else its value is read.
                x0, y0, z0 = _at(points, s0, rigid, rt)
                root = _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr + knee, x0, y0, z0)
                capped = root < thr + knee  # else arc lengths do not matter
                arcs[0] = 0.0
                known = 0  # arcs[:known + 1] are summed (only where a sample is looked at)
                u0, u1 = n, -1  # the first segment from the root, the last from the tip, not proved clear
                if root < offset + pad:
                    lo_cv, hi_cv = 0, 0
                # From the root: the first sample that may want a fix (segment j's inside, then CV j + 1).
                e0 = root
                j = 0
                while lo_cv < 0 and j < n - 1:
                    px, py, pz = _at(points, s0 + j + 1, rigid, rt)
                    dx, dy, dz = px - x0, py - y0, pz - z0
                    sq = dx * dx + dy * dy + dz * dz
                    e1 = _bound_at(bound, lo, scale, off, px, py, pz)  # the fast path: one read from cache
                    if e1 < thr:
                        e1 = max(e1, _estimate(grid, lo, ih, px, py, pz, far, far, quick))
                    room = e0 + e1 - 2.0 * (thr + 2.0 * pad)  # the segment is skipped when its length is at most this
                    if not (room > 0.0 and sq <= room * room):
                        if e1 == off:
                            e1 = max(e1, _box_gap(box_lo, box_hi, px, py, pz))
                        if e0 == off:
                            e0 = max(e0, _box_gap(box_lo, box_hi, x0, y0, z0))
                        length = np.sqrt(sq)
                        known = _arcs_to(points, s0, arcs, known, j if capped else 0)
                        arc = arcs[j] if capped else 0.0
                        inside = False  # a sample inside the segment may want a fix
                        if _least(e0, e1, length, pad) < thr:
                            u0 = min(u0, j)
                            inside = _piece_wants(x0, y0, z0, dx, dy, dz, length, e0, e1, arc, root, capped, bound,
                                                  scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr, offset,
                                                  band, knee, pad, stack)
                        if inside:
                            lo_cv, hi_cv = j, j + 1
                        elif e1 < thr and _wants(e1, root, arc + length, offset, band, knee, pad):
                            lo_cv, hi_cv = j + 1, j + 1
                    e0 = e1
                    x0, y0, z0 = px, py, pz
                    j += 1
                # From the tip back: the last (CV j + 1, then segment j's inside), no farther than the first.
                if lo_cv >= 0:
                    qx, qy, qz = _at(points, s0 + n - 1, rigid, rt)
                    e1 = _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr, qx, qy, qz)
                    j = n - 2
                    while j >= hi_cv:
                        px, py, pz = _at(points, s0 + j, rigid, rt)
                        dx, dy, dz = qx - px, qy - py, qz - pz
                        sq = dx * dx + dy * dy + dz * dz
                        e0 = root if j == 0 else _bound_at(bound, lo, scale, off, px, py, pz)
                        if j > 0 and e0 < thr:
                            e0 = max(e0, _estimate(grid, lo, ih, px, py, pz, far, far, quick))
                        room = e0 + e1 - 2.0 * (thr + 2.0 * pad)
                        if not (room > 0.0 and sq <= room * room):
                            if e1 == off:
                                e1 = max(e1, _box_gap(box_lo, box_hi, qx, qy, qz))
                            if e0 == off:
                                e0 = max(e0, _box_gap(box_lo, box_hi, px, py, pz))
                            length = np.sqrt(sq)
                            known = _arcs_to(points, s0, arcs, known, j if capped else 0)
                            arc = arcs[j] if capped else 0.0
                            inside = False
                            if _least(e0, e1, length, pad) < thr:
                                u1 = max(u1, j + 1)
                                inside = (e1 < thr and _wants(e1, root, arc + length, offset, band, knee, pad)) or (
                                    _piece_wants(px, py, pz, dx, dy, dz, length, e0, e1, arc, root, capped, bound,
                                                 scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr, offset,
                                                 band, knee, pad, stack))
                            elif e1 < thr:
                                inside = _wants(e1, root, arc + length, offset, band, knee, pad)
                            if inside:
                                hi_cv = j + 1
                                break
                        e1 = e0
                        qx, qy, qz = px, py, pz
                        j -= 1
                inner[hh, 0], inner[hh, 1] = lo_cv, hi_cv
                near[hh, 0], near[hh, 1] = min(u0, lo_cv), max(u1, hi_cv)
                if lo_cv >= 0:
                    a, b = u[s0 + lo_cv] - falloff, u[s0 + hi_cv] + falloff
                    while lo_cv > 0 and u[s0 + lo_cv] > a:
                        lo_cv -= 1
                    while hi_cv < n - 1 and u[s0 + hi_cv] < b:
                        hi_cv += 1
                    lo_cv, hi_cv = max(lo_cv - 1, 0), min(hi_cv + 1, n - 1)
            first[hh], last[hh] = lo_cv, hi_cv


# --------------------------------------------------------------------------- detection

def near(points, counts, collider, offset):
    """points (N, 3), counts (H,) -> (H,) bool: the hair's box, grown by offset, meets some part's bounds.

    A hair that is not near cannot collide: every CV and segment lies in its box. Compiled, one
    pass over the CVs.
    """
    points = np.ascontiguousarray(points)
    counts = np.asarray(counts, dtype=np.int64)
    out = np.empty(len(counts), dtype=bool)
    if len(counts):
        _near_kernel(points, offsets(counts)[:-1], counts, collider.part_lo, collider.part_hi, float(offset), out)
    return out


def candidates(points, counts, u, collider, offset, band, falloff, to_band=None):
    """The first test of the collision pass, per hair: points (N, 3), counts (H,), u (N,) normalized arc length,
    offset, band > 0, falloff -> (hairs (h,) int64 whose samples (see _samples) may want a fix: within
    offset + band of the surface past what their root allows (_aims), or a root that may collide;
    first, count (h,) int64 each one's window: the CVs first .. first + count - 1 (offsets within the hair) that
    hold those samples and falloff beyond them, the only ones the fix can move; inner (h, 2) int64 the first and
    last CV (offsets within the window) of the CVs and segments that hold those samples: the only ones whose
    samples the fix reads; near (h, 2) int64 the first and last CV (offsets within the window) outside of which
    the test proved every CV and segment of the window farther than offset + band from the surface: what the
    counts (_contacts) must look at).

    One compiled pass per hair (_candidates_kernel): the collider's coarse bounds (Collider.bound) first, its narrow
    band (Collider.band: trilinear distances, trusted within BAND_PAD lattice steps) only near the surface, from the
    root to the first sample that may want a fix and from the tip back to the last; the windows go on to the fix.

    to_band: None when points and the collider share a frame, else (R (3, 3), t (3,)): the collider (its band and
    bounds) lives where a point p of points sits at R @ p + t (a collider that only moved rigidly keeps its band,
    and the points are read into its rest frame; no moved copy of them is made)."""
    points = np.ascontiguousarray(points)
    counts = np.asarray(counts, dtype=np.int64)
    g, lo, h, nb = collider.band(offset + band)
    first, last = np.empty(len(counts), dtype=np.int64), np.empty(len(counts), dtype=np.int64)
    inner, near = np.empty((len(counts), 2), dtype=np.int64), np.empty((len(counts), 2), dtype=np.int64)
    if len(counts):
        rt = np.zeros((4, 3))
        if to_band is not None:
            rt[:3], rt[3] = np.asarray(to_band[0], dtype=np.float64), np.asarray(to_band[1], dtype=np.float64)
        _candidates_kernel(points, offsets(counts)[:-1], counts, np.ascontiguousarray(u), float(falloff),
                           to_band is not None, rt, *collider.bound(offset + band), g, h, nb, float(offset),
                           float(band), GUIDE_EASE * band, BAND_PAD * h, first, last, inner, near)
    hairs = np.flatnonzero(first >= 0)
    first, count = first[hairs], last[hairs] - first[hairs] + 1
    near = np.minimum(np.maximum(near[hairs] - first[:, None], 0), count[:, None] - 1)
    return hairs, first, count, inner[hairs] - first[:, None], near


@njit(cache=True, nogil=True, inline="always")
def _gap(x, i, e0, e1, read0, read1, bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, slack, stack):
    """A lower bound of the exact distance along the segment x[i - 1] -> x[i] whose ends' clearances are bounded by
    e0, e1 (read0, read1: the band's own values, else a coarse bound): _least from those, then from the band's
    values at the ends, then, while some piece's bound is not above 0 (no crossing) and neither of its ends may
    touch, from its halves (one read at its midpoint), down to 2^GAP_HALVINGS pieces -> (that bound: the least of
    the pieces', or the first piece's that stays not above 0; e1 and whether it is now the band's value). A segment
    whose ends both read inside is bounded the same way by the depths (the band's values are trusted within slack
    either side of the surface). stack (GAP_HALVINGS + 1, 4) scratch."""
    dx, dy, dz = x[i, 0] - x[i - 1, 0], x[i, 1] - x[i - 1, 1], x[i, 2] - x[i - 1, 2]
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    gap = _least(e0, e1, length, slack) + slack
    if gap > 0.0:
        return gap, e1, read1
    if not read0:
        e0 = max(e0, _estimate(grid, lo, ih, x[i - 1, 0], x[i - 1, 1], x[i - 1, 2], far, far, quick))
    if not read1:
        e1 = max(e1, _estimate(grid, lo, ih, x[i, 0], x[i, 1], x[i, 2], far, far, quick))
    gap = max(gap, _least(e0, e1, length, slack) + slack)
    if gap > 0.0:
        return gap, e1, True
    side = -1.0 if e0 <= -2.0 * slack and e1 <= -2.0 * slack else 1.0  # depths, for a segment whose ends are inside
    least = np.inf
    sp = 1
    stack[0, 0], stack[0, 1], stack[0, 2], stack[0, 3] = 0.0, 1.0, side * e0, side * e1
    while sp > 0:
        sp -= 1
        t0, t1, a0, a1 = stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3]
        piece = (t1 - t0) * length
        g = _least(a0, a1, piece, slack) + slack
        if not g > 0.0:
            if min(a0, a1) <= 2.0 * slack or t1 - t0 < 1.5 / 2 ** GAP_HALVINGS:
                return g, e1, True  # an end may touch, or the pieces are as small as they get: ask
            tm = 0.5 * (t0 + t1)
            em = side * _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, np.inf,
                                   x[i - 1, 0] + tm * dx, x[i - 1, 1] + tm * dy, x[i - 1, 2] + tm * dz)
            stack[sp, 0], stack[sp, 1], stack[sp, 2], stack[sp, 3] = tm, t1, em, a1
            stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2], stack[sp + 1, 3] = t0, tm, a0, em
            sp += 2
            continue
        least = min(least, g)
    return least, e1, True


@njit(cache=True, nogil=True, parallel=True)
def _contacts_kernel(x, starts, counts, before, was, near, reach, bound, lo, scale, off, box_lo, box_hi, grid, h, far,
                     offset, slack, deep, clear, gap, code):
    """Which CVs and segments of the windows x[starts[i]:starts[i] + counts[i]] (x (n, 3)) the exact counts must
    ask -> code (n,) uint8: ASK_POINT, the CV may lie inside or within offset (clear[j], a lower bound of its exact
    distance, is below offset + slack); ASK_SEGMENT, the segment arriving at CV j (not a window's first) may cross
    the surface (gap[j], a lower bound of the exact distance along it (_gap), is not above 0); POINT, SEGMENT: known
    to collide, without asking: a CV whose band value is deep or less (-slack on a closed collider: inside by the
    band's side, within its trust; -inf: none).

    before (0, 3): every CV and segment, clear and gap written; near (h, 2) the first and last CV of each window
    the first test did not prove farther than reach (candidates), or (0, 2): none proved so. Else the CVs when clear and gap were written and
    was (n,) what that call answered (POINT, SEGMENT): only the CVs that moved since and the segments that end at
    one are asked, and only where the old bound less the move leaves room for contact (the distance is
    1-Lipschitz); the rest keep what was says."""
    thr = offset + slack
    quick = far - 0.5 * np.sqrt(3.0) * h - slack
    ih = 1.0 / h
    fresh = before.shape[0] == 0
    chunks = min(len(counts), 64)
    for chunk in prange(chunks):
        stack = np.empty((GAP_HALVINGS + 1, 4))  # pieces of a segment left to look at: t0, t1, e0, e1
        for hh in range(chunk * len(counts) // chunks, (chunk + 1) * len(counts) // chunks):
            s, k = starts[hh], counts[hh]
            e0, read0 = 0.0, False
            if fresh:
                n0, n1 = (0, k - 1) if near.shape[0] == 0 else (near[hh, 0], near[hh, 1])
                for j in range(k):
                    i = s + j
                    if j < n0 or j > n1:  # proved farther than reach, and so is the segment arriving here
                        code[i], clear[i], gap[i] = 0, reach, reach if j > 0 else -np.inf
                        e0, read0 = reach, False
                        continue
                    e1 = _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr, x[i, 0], x[i, 1],
                                    x[i, 2])
                    read1 = e1 < thr
                    c = (POINT if e1 <= deep else ASK_POINT) if read1 else 0
                    gap[i] = -np.inf
                    if j > 0:
                        gap[i], e1, read1 = _gap(x, i, e0, e1, read0, read1, bound, scale, lo, ih, off, box_lo, box_hi,
                                                 grid, far, quick, slack, stack)
                        if not gap[i] > 0.0:
                            c |= ASK_SEGMENT
                    code[i] = c
                    clear[i] = e1
                    e0, read0 = e1, read1
                continue
            m0, m1 = 0.0, _moved(x, before, s)  # how far CVs j - 1 and j moved
            for j in range(k):
                i = s + j
                m2 = _moved(x, before, i + 1) if j + 1 < k else 0.0
                c = 0
                if m1 == 0.0:
                    c = was[i] & POINT
                ask_cv = m1 > 0.0 and clear[i] - m1 < thr
                if j > 0 and m0 == 0.0 and m1 == 0.0:
                    c |= was[i] & SEGMENT
                ask_in = j > 0 and _moved_near(m0, m1, gap[i])
                if ask_cv or ask_in or (j + 1 < k and _moved_near(m1, m2, gap[i + 1])):
                    e1 = _clearance(bound, scale, lo, ih, off, box_lo, box_hi, grid, far, quick, thr, x[i, 0], x[i, 1],
                                    x[i, 2])
                    read1 = e1 < thr
                    if ask_cv and read1:
                        c |= ASK_POINT
                    if ask_in:
                        g, e1, read1 = _gap(x, i, e0, e1, read0, read1, bound, scale, lo, ih, off, box_lo, box_hi, grid,
                                            far, quick, slack, stack)
                        if not g > 0.0:
                            c |= ASK_SEGMENT
                    e0, read0 = e1, read1
                code[i] = c
                m0, m1 = m1, m2


@njit(cache=True, nogil=True, inline="always")
def _moved(x, before, i):
    """How far CV i moved from before[i] to x[i]."""
    return np.sqrt((x[i, 0] - before[i, 0]) ** 2 + (x[i, 1] - before[i, 1]) ** 2 + (x[i, 2] - before[i, 2]) ** 2)


@njit(cache=True, nogil=True, inline="always")
def _moved_near(m0, m1, gap):
    """Did a segment whose ends moved by m0, m1 move by as much as its bound gap left it clear?"""
    shift = max(m0, m1)
    return shift > 0.0 and not gap - shift > 0.0


def _contacts(collider, x, starts, counts, offset, reach, since=None, near=None):
    """x (n, 3) float64 the CVs of windows starts, counts (a window's first CV: a root, or one the fix never moves)
    -> (point (n,) bool: inside or within offset; segment (n,) bool: the segment arriving at the CV crosses the
    surface; bounds for a later call), exactly as colliding() says, asked only of the CVs and segments the band
    puts near contact (_contacts_kernel, reach the band's; on a closed collider a CV the band puts inside by more
    than its trust is inside without a ray). since: the CVs and bounds of an earlier call on the same windows ->
    only the CVs that moved since and the segments that end at one are asked again (by rays), where their move
    could have brought them into contact; the others keep what that call said. near (h, 2): the first and last CV
    of each window the first test did not prove farther than reach from the surface (candidates), the only ones a
    call without since looks at."""
    n = len(x)
    if n == 0:
        return np.zeros(0, dtype=bool), np.zeros(0, dtype=bool), None
    g, lo, h, nb = collider.band(reach)
    code = np.empty(n, dtype=np.uint8)
    if since is None:
        before, was, clear, gap = np.zeros((0, 3)), code, np.empty(n), np.empty(n)
    else:
        before, (clear, gap), was = since
    with _Threads(n, _PARALLEL):
        _contacts_kernel(x, starts, counts, before, was, np.zeros((0, 2), dtype=np.int64) if near is None else near,
                         float(reach), *collider.bound(reach), g, h, nb, float(offset), BAND_PAD * h,
                         -BAND_PAD * h if since is None and collider.closed() else -np.inf, clear, gap, code)
    point, segment = (code & POINT).view(bool), (code >> 1 & 1).view(bool)
    ask = np.flatnonzero(code & ASK_POINT)
    if len(ask):
        point[ask] = _point_bad(x[ask], collider, offset)
    ask = np.flatnonzero(code & ASK_SEGMENT)
    if len(ask):
        segment[ask] = collider.crossing(x[ask - 1], x[ask])
    return point, segment, (x, (clear, gap), point.view(np.uint8) | segment.view(np.uint8) << 1)


def _ranges(starts, counts):
    """starts (h,), counts (h,) -> flat indices of all CVs of those hairs, hair by hair (one compiled pass)."""
    return _ranges_kernel(np.asarray(starts, dtype=np.int64), np.asarray(counts, dtype=np.int64))


@njit(cache=True, nogil=True)
def _ranges_kernel(starts, counts):
    out = np.empty(max(counts.sum(), 0), dtype=np.int64)
    q = 0
    for hh in range(len(counts)):
        for k in range(counts[hh]):
            out[q] = starts[hh] + k
            q += 1
    return out


def _point_bad(points, collider, offset):
    """points (n, 3) -> (n,) bool: inside or within offset (distances only for the points outside)."""
    bad = collider.inside(points)
    if offset > 0:
        out = np.flatnonzero(~bad)
        bad[out] = collider.within(points[out], offset)
    return bad


def _arriving_crossings(points, is_root, collider):
    """points (n, 3) of whole hairs, is_root (n,) -> (n,) bool: the segment arriving at the CV crosses."""
    crossing = np.zeros(len(points), dtype=bool)
    if len(points) > 1:
        crossing[1:] = collider.crossing(points[:-1], points[1:])
        crossing &= ~is_root
    return crossing


def colliding(points, counts, collider, offset, near_hairs=None):
    """Which CVs collide.

    points (N, 3) float32, counts (H,), collider Collider, offset float, near_hairs (H,) bool
    from ``near`` (computed here when None) -> (N,) bool: the CV is inside the collider, closer
    than offset to its surface, or the segment arriving at it from the previous CV of its hair
    crosses the surface. Only hairs near the collider are tested.
    """
    points = np.asarray(points)
    counts = np.asarray(counts, dtype=np.int64)
    out = np.zeros(len(points), dtype=bool)
    if near_hairs is None:
        near_hairs = near(points, counts, collider, offset)
    hairs = np.flatnonzero(near_hairs)
    if len(hairs) == 0:
        return out
    cv = _ranges(offsets(counts)[:-1][hairs], counts[hairs])
    is_root = np.zeros(len(cv), dtype=bool)
    is_root[np.cumsum(counts[hairs]) - counts[hairs]] = True
    pts = points[cv]
    out[cv] = _point_bad(pts, collider, offset) | _arriving_crossings(pts, is_root, collider)
    return out


# --------------------------------------------------------------------------- resolution

def clearance_target(sd, offset, band):
    """sd (n,) signed distance of a point -> (n,) the clearance the point is moved to.

    With t = (sd - offset) / band: sd itself for t >= 1 (no fix), offset + CLEARANCE band for
    t <= 2 CLEARANCE - 1, and in between the quadratic that joins them with matching slopes, so the
    target and the fix (target - sd) are C1 in sd: the fix starts at zero with zero slope before
    contact and grows smoothly. band 0: max(sd, offset) (a kink at contact). sd inf (unmeasured,
    far): inf.
    """
    sd = np.asarray(sd, dtype=np.float64)
    if not band > 0:
        return np.maximum(sd, offset)
    return np.array([_target(v, offset, band) if np.isfinite(v) else v for v in sd.ravel()]).reshape(sd.shape)


@njit(cache=True, nogil=True)
def _spread_hair(sources, u, travel, s, k, falloff, out):
    """_spread on the hair sources[s:s + k] (travel empty: no limit) -> out[:k], scattered from the sources that
    are not 0 (a CV no source reaches gets 0)."""
    out[:k] = 0.0
    for i in range(k):
        t = sources[s + i]
        if not t > 0.0:
            continue
        out[i] += _pth(t)
        if falloff > 0.0:
            for step in (-1, 1):  # the CVs rootward, then tipward of the source
                j = i + step
                while 0 <= j < k:
                    x = abs(u[s + i] - u[s + j]) / falloff
                    if x >= 1.0:
                        break  # u grows along a hair: the rest is farther
                    r = 1.0  # no farther than the source itself moves: min(1, ratio), rounded off
                    if len(travel):
                        r = _soft(travel[s + i] / travel[s + j] if travel[s + j] > 0.0 else 2.0, 1.0, GUIDE_EASE)
                    out[j] += _pth(t * r * (1.0 - x * x * (3.0 - 2.0 * x)))
                    j += step
    for j in range(k):
        if out[j] > 0.0:
            out[j] = _root(out[j])


@njit(cache=True, nogil=True, parallel=True)
def _spread_kernel(sources, u, travel, starts, counts, falloff, out):
    """Smooth spread along hairs; see _spread. sources, u, travel (n,) float64, starts/counts (h,) -> out (n,)."""
    for h in prange(len(counts)):
        _spread_hair(sources, u, travel, starts[h], counts[h], falloff, out[starts[h]:])


def _spread(sources, u, starts, counts, falloff, travel=None):
    """Spread blends along their hairs, smoothly, never moving a CV farther than its source moves.

    sources (n,) float64 blend wanted per CV (0: none), u (n,) normalized arc length, travel (n,)
    how far a blend of 1 moves each CV (default: no such limit), flat over whole hairs given by starts
    (h,) positions in those arrays and counts (h,) -> (n,) float64: at CV j the p-norm
    (p = SMOOTH_MAX_P) over sources i of sources_i * reach_ij * fade(|u_i - u_j| / falloff), with
    reach_ij = min(1, travel_i / travel_j) rounded off over +-GUIDE_EASE (C1; 1 for i = j, and
    everywhere when travel is None): a smooth stand-in for their max (never below it) that fades
    out both ways along the hair over the falloff, and moves CV j at most as far as source i moves
    itself (a source whose carry is next to it does not swing the CVs beside it, whose ways may be
    long). Compiled.
    """
    out = np.zeros(len(sources))
    travel = np.zeros(0) if travel is None else travel
    if len(counts):
        _spread_kernel(np.ascontiguousarray(sources, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
                       np.ascontiguousarray(travel, dtype=np.float64), np.asarray(starts, dtype=np.int64),
                       np.asarray(counts, dtype=np.int64), float(falloff), out)
    return out


@njit(cache=True, nogil=True)
def _samples(x, s, k, j0, j1, long, far, finer, cv, t, fade):
    """One hair's samples on its CVs x[s:s + k]: every CV, the midpoint of every segment, and on a segment of
    length L more points between, so that none lies farther from the next than about `long` / 2: level 2, 3, ...
    adds the points at odd multiples of 1 / 2^level, fading in (smoothstep) as L grows from 2^(level-2) to
    2^(level-1) times `long` (so that none appears with a fix), up to SUBDIVISIONS levels -> their count m;
    cv[:m] the CV each lies after (offset in the hair), t[:m] how far toward the next, fade[:m] how much its fix
    counts. Only those of CVs j0 .. j1 and the segments between them, and none inside a segment j with far[j] (one
    too far from the surface for any point of it to want a fix: _far)."""
    m = 0
    for j in range(j0, j1 + 1):
        cv[m], t[m], fade[m] = j, 0.0, 1.0
        m += 1
    for j in range(j0, j1):
        if not far[j]:
            cv[m], t[m], fade[m] = j, 0.5, 1.0
            m += 1
    for j in range(j0, j1):
        if far[j]:
            continue
        length = np.sqrt((x[s + j + 1, 0] - x[s + j, 0]) ** 2 + (x[s + j + 1, 1] - x[s + j, 1]) ** 2
                         + (x[s + j + 1, 2] - x[s + j, 2]) ** 2)
        for level in range(2, SUBDIVISIONS + 1):
            f = _smooth(length / (long * 2.0 ** (level - 2)) - 1.0) * finer[j]
            if f <= 0.0:
                break
            k2 = 2 ** (level - 1)
            for i in range(k2):
                cv[m], t[m], fade[m] = j, (2.0 * i + 1.0) / (2.0 * k2), f
                m += 1
    return m


@njit(cache=True, nogil=True, inline="always")
def _far(x, s, j, e0, e1, reach, limit, pad):
    """Is every point of segment j of the hair x[s:] (its ends at field clearances e0, e1; inf: beyond the limit)
    farther than reach from the surface? The distance is 1-Lipschitz: no point of it is closer than
    (e0 + e1 - length) / 2, the field's two errors (pad) aside. Such a segment's points want no fix."""
    length = np.sqrt((x[s + j + 1, 0] - x[s + j, 0]) ** 2 + (x[s + j + 1, 1] - x[s + j, 1]) ** 2
                     + (x[s + j + 1, 2] - x[s + j, 2]) ** 2)
    return 0.5 * (min(e0, limit) + min(e1, limit) - length) - pad >= reach


@njit(cache=True, nogil=True, parallel=True)
def _push_kernel(xs, ws, starts, counts, go, inner, at_root, rounds, offset, band, knee, late, pad, full,
                 grid, coef, lo, h, limit, deep, boxes, right, first, count, corners, iterations, surface):
    """The surface push on the windows xs[starts[i]:starts[i] + counts[i]] with go[i] (float64, moved in place; a
    window's first CV stays), ws (n,) the guides' blend of each CV (the collision weight: the push's move over full
    is added, up to 1), inner (h, 2) as candidates gives it, at_root (h,) windows that start at their hair's root ->
    iterations (h,) the rounds each window took, surface (h,) the CVs it moved.

    Every sample (_samples, re-made in the first three rounds: a push can stretch a segment past its samples; none
    on a segment outside inner whose CVs the guides left where they were: the first test found nothing to fix
    there) aims at the eased target (_target, capped by its root as _aims does) of the field's distance where it
    was when the push started, faded as its fix counts. Each round moves each CV along the field's way out by
    its samples' shortfalls (its own, the segments either side), averaged with weights shortfall^4 (near their
    max); the first round's shortfall is the fix itself, later rounds' count only beyond `late` (a quarter of the
    target's floor above offset), rounded off over `late` (C1); a window stops when nothing is left."""
    most = 1
    for hh in range(len(counts)):
        most = max(most, counts[hh])
    cap = most + (most - 1) * (2 ** SUBDIVISIONS - 1)
    per = 2 ** SUBDIVISIONS  # samples a segment can have, its CV's included
    chunks = min(len(counts), 64)
    for chunk in prange(chunks):  # scratch per chunk of hairs
        cv, t, fade = np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(cap)
        pushed, start, along = np.empty((most, 3)), np.empty((most, 3)), np.empty(most)
        aim, sd, out = np.empty(cap), np.empty(cap), np.empty((cap, 3))
        num, den = np.empty((most, 3)), np.empty(most)
        known = np.empty(per * most, dtype=np.bool_)  # the field at start, per sample: at per (j + t) (t dyadic)
        at_start = np.empty((per * most, 4))
        now = np.empty((per * most, 4))  # the field where each sample is now, valid unless one of its CVs moved since
        read = np.empty(per * most, dtype=np.uint8)  # now[slot]: 0 not read, 1 its value, 2 and its way out
        stale, ever = np.empty(most, dtype=np.bool_), np.empty(most, dtype=np.bool_)  # moved last round, at all
        far, finer = np.empty(most, dtype=np.bool_), np.empty(most)
        for hh in range(chunk * len(counts) // chunks, (chunk + 1) * len(counts) // chunks):
            iterations[hh], surface[hh] = 0, 0
            if not go[hh]:
                continue
            s, k = starts[hh], counts[hh]
            pushed[:k] = 0.0
            start[:k] = xs[s:s + k]
            along[0] = 0.0
            known[:per * k] = False
            read[:per * k] = 0
            stale[:k] = False
            ever[:k] = False
            finer[:k] = 0.0  # points beyond the midpoint fade in as the midpoint goes from half the band to offset
            for j in range(1, k):
                along[j] = along[j - 1] + np.sqrt((start[j, 0] - start[j - 1, 0]) ** 2
                                                  + (start[j, 1] - start[j - 1, 1]) ** 2
                                                  + (start[j, 2] - start[j - 1, 2]) ** 2)
            for j in range(k - 1):  # outside inner and left where they were by the guides: nothing to fix
                far[j] = not inner[hh, 0] <= j < inner[hh, 1] and ws[s + j] == 0.0 and ws[s + j + 1] == 0.0
            for j in range(k):
                slot = per * j
                known[slot] = True
                if (j and ws[s + j] == 0.0 and not inner[hh, 0] <= j <= inner[hh, 1] and far[j - 1]
                        and (j == k - 1 or far[j])):
                    at_start[slot, 0] = np.inf  # wants no fix (the first test), and no sample moves it: not read
                    continue
                at_start[slot, 0], at_start[slot, 1], at_start[slot, 2], at_start[slot, 3] = _field_at(
                    start[j, 0], start[j, 1], start[j, 2], grid, coef, lo, h, limit, deep, boxes, right, first, count,
                    corners)
                if j and not far[j - 1]:
                    far[j - 1] = _far(start, 0, j - 1, at_start[slot - per, 0], at_start[slot, 0], offset + band,
                                      limit, pad)
            root = at_start[0, 0] if at_root[hh] else np.inf
            for j in range(k - 1):
                if not far[j]:
                    slot = per * j + per // 2
                    known[slot] = True
                    at_start[slot, 0], at_start[slot, 1], at_start[slot, 2], at_start[slot, 3] = _field_at(
                        0.5 * (start[j, 0] + start[j + 1, 0]), 0.5 * (start[j, 1] + start[j + 1, 1]),
                        0.5 * (start[j, 2] + start[j + 1, 2]), grid, coef, lo, h, limit, deep, boxes, right, first,
                        count, corners)
                    finer[j] = _smooth((offset + 0.5 * band - min(at_start[slot, 0], limit)) / (0.5 * band))
            m = 0
            done = 0
            for it in range(rounds):
                if it < 3:
                    m = _samples(xs, s, k, 0, k - 1, band, far, finer, cv, t, fade)
                    for q in range(m):
                        j, tt = cv[q], t[q]
                        j1 = j + 1 if tt > 0.0 else j
                        slot = per * j + int(per * tt)
                        if not known[slot]:
                            known[slot] = True
                            at_start[slot, 0], at_start[slot, 1], at_start[slot, 2], at_start[slot, 3] = _field_at(
                                (1.0 - tt) * start[j, 0] + tt * start[j1, 0],
                                (1.0 - tt) * start[j, 1] + tt * start[j1, 1],
                                (1.0 - tt) * start[j, 2] + tt * start[j1, 2], grid, coef, lo, h, limit, deep, boxes,
                                right, first, count, corners)
                        v, ox, oy, oz = at_start[slot, 0], at_start[slot, 1], at_start[slot, 2], at_start[slot, 3]
                        if v == np.inf or (j == 0 and tt == 0.0):
                            aim[q] = -np.inf  # aims at nothing
                            continue
                        goal = _target(v, offset, band)
                        if root != np.inf:
                            c = root + ROOT_RISE * ((1.0 - tt) * along[j] + tt * along[j1])
                            g = max(knee - abs(goal - c), 0.0) / knee
                            goal = min(goal, c) - g * g * knee / 4.0
                        aim[q] = v + (goal - v) * fade[q]
                        sd[q], out[q, 0], out[q, 1], out[q, 2] = v, ox, oy, oz
                num[:k] = 0.0
                den[:k] = 0.0
                moved = False
                for q in range(m):
                    if aim[q] == -np.inf:
                        continue
                    j, tt = cv[q], t[q]
                    j1 = j + 1 if tt > 0.0 else j
                    v, ox, oy, oz = sd[q], out[q, 0], out[q, 1], out[q, 2]
                    if it:
                        slot = per * j + int(per * tt)
                        sx = (1.0 - tt) * xs[s + j, 0] + tt * xs[s + j1, 0]
                        sy = (1.0 - tt) * xs[s + j, 1] + tt * xs[s + j1, 1]
                        sz = (1.0 - tt) * xs[s + j, 2] + tt * xs[s + j1, 2]
                        if read[slot] == 0 and not (ever[j] or ever[j1]):  # still where it started
                            read[slot] = 2
                            now[slot, 0], now[slot, 1], now[slot, 2], now[slot, 3] = v, ox, oy, oz
                        elif stale[j] or stale[j1] or read[slot] == 0:
                            read[slot] = 1  # the value alone first: most samples read here are settled
                            now[slot, 0] = _field_at(sx, sy, sz, grid, coef, lo, h, limit, deep, boxes, right, first,
                                                     count, corners)[0]
                        v = now[slot, 0]
                    short = aim[q] - v
                    if it:  # a later round leaves up to late short (rounded off: C1), so the rounds come to rest
                        short -= late
                    if not short > 0.0:
                        continue
                    if it:
                        short = short * short / (4.0 * late) if short < 2.0 * late else short - late
                        if read[slot] == 1:  # and its way out only for one that moves
                            read[slot] = 2
                            now[slot, 0], now[slot, 1], now[slot, 2], now[slot, 3] = _field_at(
                                sx, sy, sz, grid, coef, lo, h, limit, deep, boxes, right, first, count, corners)
                        ox, oy, oz = now[slot, 1], now[slot, 2], now[slot, 3]
                    moved = True
                    w = short ** 4
                    for jj in range(j, j1 + 1):
                        num[jj, 0] += w * short * ox
                        num[jj, 1] += w * short * oy
                        num[jj, 2] += w * short * oz
                        den[jj] += w
                if not moved:
                    break
                done += 1
                for j in range(1, k):
                    stale[j] = den[j] > 0.0
                    ever[j] |= stale[j]
                    if den[j] > 0.0:
                        for c in range(3):
                            step = num[j, c] / den[j]
                            xs[s + j, c] += step
                            pushed[j, c] += step
            iterations[hh] = done
            for j in range(1, k):
                move = np.sqrt(pushed[j, 0] ** 2 + pushed[j, 1] ** 2 + pushed[j, 2] ** 2)
                if move > 0.0:
                    surface[hh] += 1
                    ws[s + j] = min(ws[s + j] + min(move / full, 1.0), 1.0)


@njit(cache=True, nogil=True)
def _aims(x, s, k, j0, j1, at_root, offset, band, knee, pad, grid, coef, lo, h, limit, deep, boxes, right, first, count,
          corners, cv, t, fade, along, sd, aim, far, ones):
    """One window's samples (_samples, on CVs j0 .. j1 of its CVs x[s:s + k], CVs and midpoints up to 2 bands long;
    none inside a segment the field puts, within pad, beyond the band: _far) and what each aims at -> their count
    m; sd[:m] the field's distance at each, aim[:m] its eased target (_target, capped at the root's clearance plus
    ROOT_RISE times the arc length when the window starts at the root, faded as the sample's fix counts), -inf where
    the sample wants no fix (beyond limit, the window's first CV, or the target not above sd)."""
    for j in range(j0, j1 + 1):
        sd[j - j0] = _field_at(x[s + j, 0], x[s + j, 1], x[s + j, 2], grid, coef, lo, h, limit, deep, boxes, right,
                               first, count, corners)[0]
        if j > j0:
            far[j - 1] = _far(x, s, j - 1, sd[j - j0 - 1], sd[j - j0], offset + band, limit, pad)
    m = _samples(x, s, k, j0, j1, 4.0 * band, far, ones, cv, t, fade)  # CVs first: sd[:j1 - j0 + 1] theirs
    along[0] = 0.0
    for j in range(1, k):
        along[j] = along[j - 1] + np.sqrt((x[s + j, 0] - x[s + j - 1, 0]) ** 2 + (x[s + j, 1] - x[s + j - 1, 1]) ** 2
                                          + (x[s + j, 2] - x[s + j - 1, 2]) ** 2)
    for q in range(j1 - j0 + 1, m):
        j, tt = cv[q], t[q]
        j1 = j + 1 if tt > 0.0 else j
        sd[q] = _field_at((1.0 - tt) * x[s + j, 0] + tt * x[s + j1, 0], (1.0 - tt) * x[s + j, 1] + tt * x[s + j1, 1],
                          (1.0 - tt) * x[s + j, 2] + tt * x[s + j1, 2], grid, coef, lo, h, limit, deep, boxes, right,
                          first, count, corners)[0]
    root = np.inf
    if at_root:
        root = _field_at(x[s, 0], x[s, 1], x[s, 2], grid, coef, lo, h, limit, deep, boxes, right, first, count,
                         corners)[0]
    for q in range(m):
        aim[q] = -np.inf
        v = sd[q]
        if (cv[q] == 0 and t[q] == 0.0) or v == np.inf:
            continue
        goal = _target(v, offset, band)
        if root != np.inf:
            j, tt = cv[q], t[q]
            goal = _soft(goal, root + ROOT_RISE * ((1.0 - tt) * along[j] + tt * along[min(j + 1, k - 1)]), knee)
        d = (goal - v) * fade[q]
        if d > 0.0:
            aim[q] = v + d
    return m


@njit(cache=True, nogil=True, parallel=True)
def _guide_kernel(a, x, w, carry, u, starts, counts, inner, at_root, go, rest, rank, offset, band, falloff, knee, ease,
                  tiny, pad, grid, coef, lo, h, limit, deep, boxes, right, first, count, corners, eased, moved, short):
    """One guide's blend on the windows a[starts[i]:starts[i] + counts[i]] (the CVs as interpolated) of the hairs
    with go[i]: x (n, 3) where the guides before left them and w (n,) their blend so far (both updated in place),
    carry (n, 3) this guide's carry of each CV, rest (h,) the part of each hair's fix the guides before left
    (updated) -> eased (h,) the samples that want a fix (rank 0), moved (h,) CVs blended, short (h,) whether some
    sample is still short of its aim (the next guide's go).

    Per sample short of its aim (the field's distance now, capped at limit and rounded off over knee): the carry's
    clearance sg. The hair's share: rest times a product over those samples of 1 - relevance (1 - helps), where
    relevance grows with the shortfall over ease and helps with the carry's clearance above offset (clear from
    (1 - CLEARANCE) band inside to the target's floor outside). Per sample a blend c toward the carry: a
    straight-line step toward the aim and one more from where it lands, each the shortfall over the way's clearance
    gain, saturated (rank 0's first
    step not rounded off: its aim is already eased), times the way's efficiency (clearance gained per EFFICIENCY
    of travel). Per CV its samples' blends (a p-norm; a segment's counts at each end no farther than the sample
    itself moves), spread along the hair over falloff (_spread_hair), saturated, times the share."""
    most = 1
    for hh in range(len(counts)):
        most = max(most, counts[hh])
    cap = most + (most - 1) * (2 ** SUBDIVISIONS - 1)
    chunks = min(len(counts), 64)
    for chunk in prange(chunks):  # scratch per chunk of hairs
        cv, t, fade = np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(cap)
        along, sd, aim, now, sg = np.empty(most), np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
        act = np.empty(cap, dtype=np.bool_)  # short of its aim as this guide starts
        far, ones = np.empty(most, dtype=np.bool_), np.ones(most)
        way, source, blend = np.empty(most), np.empty(most), np.empty(most)
        blended = np.empty(most, dtype=np.bool_)  # the CVs this guide moved
        for hh in range(chunk * len(counts) // chunks, (chunk + 1) * len(counts) // chunks):
            moved[hh] = 0
            short[hh] = False
            if not go[hh]:
                continue
            s, k = starts[hh], counts[hh]
            m = _aims(a, s, k, inner[hh, 0], inner[hh, 1], at_root[hh], offset, band, knee, pad, grid, coef, lo, h,
                      limit, deep, boxes, right, first, count, corners, cv, t, fade, along, sd, aim, far, ones)
            blended[:k] = False
            act[:m] = False
            if rank == 0:
                wanted = 0
                for q in range(m):
                    wanted += aim[q] > -np.inf
                eased[hh] = wanted
            log_q, any_short = 0.0, False
            for q in range(m):
                if aim[q] == -np.inf:
                    continue
                j, tt = cv[q], t[q]
                j1 = j + 1 if tt > 0.0 else j
                now[q] = sd[q]
                if rank:
                    now[q] = _soft(_field_at((1.0 - tt) * x[s + j, 0] + tt * x[s + j1, 0],
                                             (1.0 - tt) * x[s + j, 1] + tt * x[s + j1, 1],
                                             (1.0 - tt) * x[s + j, 2] + tt * x[s + j1, 2], grid, coef, lo, h, limit,
                                             deep, boxes, right, first, count, corners)[0], limit - knee, knee)
                if not now[q] < aim[q]:
                    continue
                act[q] = any_short = True
                sg[q] = _soft(_field_at((1.0 - tt) * carry[s + j, 0] + tt * carry[s + j1, 0],
                                        (1.0 - tt) * carry[s + j, 1] + tt * carry[s + j1, 1],
                                        (1.0 - tt) * carry[s + j, 2] + tt * carry[s + j1, 2], grid, coef, lo, h, limit,
                                        deep, boxes, right, first, count, corners)[0], limit - knee, knee)
                relevance = _smooth((aim[q] - now[q]) / ease)
                helps = _smooth((sg[q] - offset) / max(band, ease) + 1.0 - CLEARANCE)
                log_q += np.log(max(1.0 - relevance * (1.0 - helps), 1e-300))
            if not any_short:
                continue
            share = np.exp(log_q)
            omega = rest[hh] * share
            rest[hh] *= 1.0 - share
            if omega > 0.0:
                for j in range(k):
                    way[j] = np.sqrt((carry[s + j, 0] - x[s + j, 0]) ** 2 + (carry[s + j, 1] - x[s + j, 1]) ** 2
                                     + (carry[s + j, 2] - x[s + j, 2]) ** 2)
                source[:k] = 0.0
                for q in range(m):
                    if not act[q]:
                        continue
                    j, tt = cv[q], t[q]
                    j1 = j + 1 if tt > 0.0 else j
                    ax = (1.0 - tt) * x[s + j, 0] + tt * x[s + j1, 0]
                    ay = (1.0 - tt) * x[s + j, 1] + tt * x[s + j1, 1]
                    az = (1.0 - tt) * x[s + j, 2] + tt * x[s + j1, 2]
                    dx = (1.0 - tt) * carry[s + j, 0] + tt * carry[s + j1, 0] - ax
                    dy = (1.0 - tt) * carry[s + j, 1] + tt * carry[s + j1, 1] - ay
                    dz = (1.0 - tt) * carry[s + j, 2] + tt * carry[s + j1, 2] - az
                    travel = np.sqrt(dx * dx + dy * dy + dz * dz)
                    gain = _smooth((sg[q] - now[q]) / max(EFFICIENCY * travel, tiny))
                    if not gain > 0.0:
                        continue
                    c, v = 0.0, now[q]
                    for step in range(2):  # a straight-line step toward the aim, then one more from where it lands
                        if step:
                            v = _soft(_field_at(ax + c * dx, ay + c * dy, az + c * dz, grid, coef, lo, h, limit, deep,
                                                boxes, right, first, count, corners)[0], limit - knee, knee)
                        need = aim[q] - v
                        if rank or step:  # rounded off where it reaches 0
                            need = (0.0 if need <= 0.0 else need * need / (4.0 * knee) if need < 2.0 * knee
                                    else need - knee)
                        need = max(need, 0.0)
                        c += (1.0 - c) * _soft(need / max(sg[q] - v, 1e-300), 1.0, GUIDE_EASE)
                    c = gain * min(c, 1.0)
                    if j1 == j:
                        source[j] += _pth(c)
                    else:
                        source[j] += _pth(c * _soft(travel / max(way[j], 1e-300), 1.0, GUIDE_EASE))
                        source[j1] += _pth(c * _soft(travel / max(way[j1], 1e-300), 1.0, GUIDE_EASE))
                for j in range(k):
                    if source[j] > 0.0:
                        source[j] = _root(source[j])
                _spread_hair(source, u[s:s + k], way, 0, k, falloff, blend)
                for j in range(1, k):  # a window's first CV stays (a root, or falloff from every fix)
                    b = omega * _soft(blend[j], 1.0, GUIDE_EASE) if blend[j] > 0.0 else 0.0
                    if b > 0.0:
                        moved[hh] += 1
                        blended[j] = True
                        for c3 in range(3):
                            x[s + j, c3] += b * (carry[s + j, c3] - x[s + j, c3])
                        w[s + j] += b * (1.0 - w[s + j])
            if rank < 2 and rest[hh] > 1e-9:  # is some sample still short, for the next guide?
                for q in range(m):
                    if aim[q] == -np.inf:
                        continue
                    j, tt = cv[q], t[q]
                    j1 = j + 1 if tt > 0.0 else j
                    if blended[j] or blended[j1]:
                        v = _soft(_field_at((1.0 - tt) * x[s + j, 0] + tt * x[s + j1, 0],
                                            (1.0 - tt) * x[s + j, 1] + tt * x[s + j1, 1],
                                            (1.0 - tt) * x[s + j, 2] + tt * x[s + j1, 2], grid, coef, lo, h, limit,
                                            deep, boxes, right, first, count, corners)[0], limit - knee, knee)
                    else:  # where this guide found it
                        v = now[q] if rank else _soft(now[q], limit - knee, knee)
                    if v < aim[q]:
                        short[hh] = True
                        break


def resolve(interp, carry, counts, u, collider, offset=0.0, band=0.5, falloff=0.25, max_iterations=8):
    """Move render CVs out of the collider, easing in over a band of clearance.

    interp (N, 3) interpolated CVs of whole hairs, carry: callable (rank, rows (m,) int64 indices
    into interp) -> (m, 3) those CVs carried by their hair's rank-th guide alone (rank 0 the
    dominant guide, 1 and 2 the others by barycentric weight), counts (H,), u (N,) normalized arc
    length per CV, collider Collider, offset float clearance kept, band float width of the
    clearance band above offset over which fixes ease in, falloff fraction of the length over
    which a guide blend fades along the hair, max_iterations rounds of the surface push
    -> (points (N, 3) float32, weight (N,) float32 in [0, 1]: how much of the CV the fix moved
        (its guide blends plus the surface push over the band; 0 untouched),
        stats dict: before / after CVs colliding (inside, within offset, or arriving by a crossing
        segment) as interpolated and in the output; unresolved, of after, root CVs (never moved);
        hairs_colliding; eased samples (CVs and segment midpoints) within offset + band; dominant /
        other_guides CVs blended toward each; surface CVs pushed; iterations of the surface push; rays).

    Only the hairs `candidates` names are fixed (every other one comes out bit-identical, with
    weight 0). Every step is a smooth function of this frame's geometry (no choice is a
    step, no loop runs until something holds), so the fix is C1 in the collider's position where
    the distance to the surface is, and needs no state from other frames.
    """
    points = np.array(interp, dtype=np.float32)
    weight = np.zeros(len(points), dtype=np.float32)
    stats = resolve_into(points, weight, carry, counts, u, collider, offset, band, falloff, max_iterations)
    return points, weight, stats


def resolve_into(points, weight, carry, counts, u, collider, offset=0.0, band=0.5, falloff=0.25, max_iterations=8):
    """resolve, in place: points (N, 3) float32 the interpolated CVs, fixed where the pass moves them; weight (N,)
    float32, zeros on entry, the collision weight written where it moves them -> the stats dict. Arrays of the
    candidate hairs' size only (plus the first test's (H,) flags)."""
    counts = np.asarray(counts, dtype=np.int64)
    collider, motion = collider.rest, collider.motion  # the pass runs in the collider's rest frame (to_rest)
    offset = float(offset)
    band = max(float(band), MIN_BAND * collider._scale)  # 0: as small as clears float32 noise
    stats = {"before": 0, "after": 0, "unresolved": 0, "hairs_near": 0, "hairs_colliding": 0, "eased": 0,
             "dominant": 0, "other_guides": 0, "surface": 0, "iterations": 0, "rays": 0}
    rays0 = collider.rays
    reach = offset + band
    ease = GUIDE_EASE * band
    limit = reach + ease  # every distance query measures this far
    knee = ease  # where a quantity is capped or clipped at zero, it is rounded off over this
    late = CLEARANCE / 4.0 * band  # a quarter of the eased target's floor above offset
    hairs, win0, hc, inner, near = candidates(points, counts, u, collider, offset, band, falloff, to_band=motion)
    stats["hairs_near"] = int(len(hairs))
    if len(hairs) == 0:
        return stats
    cv = _ranges(offsets(counts)[:-1][hairs] + win0, hc)  # the candidates' windows' CVs, hair by hair
    a, uc = _gather(points, np.asarray(u), cv, *motion_args(motion))  # in the collider's rest frame

    def rested(p):  # points (m, 3) in the collider's rest frame (as they are when it does not move): to_rest
        return np.asarray(p) if motion is None else to_rest(p, motion)

    n, H = len(cv), len(hairs)
    starts = np.cumsum(hc) - hc
    from_root = win0 == 0  # windows that start at the hair's root
    field = collider.field_args(reach, limit)
    pad = 2.0 * BAND_PAD * field[3]  # two of the band's errors: how far a segment's least clearance is trusted

    on_cv, on_seg, then = _contacts(collider, a, starts, hc, offset, reach, near=near)  # as interpolated
    hard = on_cv | on_seg
    stats["before"] = int(hard.sum())
    stats["hairs_colliding"] = int(np.count_nonzero(np.add.reduceat(hard, starts))) if n else 0

    # The guides, dominant first, each from where the ones before left the hair (_guide_kernel).
    x, w = a.copy(), np.zeros(n)
    rest = np.ones(H)
    go = np.ones(H, dtype=bool)
    eased, moved, short = np.zeros(H, dtype=np.int64), np.zeros(H, dtype=np.int64), np.zeros(H, dtype=bool)
    for rank in range(3):
        if rank == 0:
            rows, g = None, rested(carry(0, cv))  # every candidate asks its dominant guide
        else:
            rows = _ranges(starts[go], hc[go])
            if len(rows) == 0:
                break
            more = rested(carry(rank, cv[rows]))
            g = np.zeros((n, 3), dtype=more.dtype)
            g[rows] = more
        with _Threads(n if rows is None else len(rows), _PARALLEL // 8):  # a CV's samples cost about 8 points' queries
            _guide_kernel(a, x, w, g, uc, starts, hc, inner, from_root, go, rest, rank, offset, band, falloff, knee,
                          ease, 1e-12 * collider._scale, pad, *field,
                          eased if rank == 0 else np.zeros(H, dtype=np.int64), moved, short)
        stats["dominant" if rank == 0 else "other_guides"] += int(moved.sum())
        go = short.copy()
    stats["eased"] = int(eased.sum())

    # The surface push: whatever the guides left within the band goes out along the surface (_push_kernel).
    iterations, surface = np.zeros(H, dtype=np.int64), np.zeros(H, dtype=np.int64)
    with _Threads(int(hc[eased > 0].sum()), _PARALLEL // 8):
        _push_kernel(x, w, starts, hc, eased > 0, inner, from_root, max(int(max_iterations), 1), offset, band, knee,
                     late, pad, max(band, ease), *field, iterations,
                     surface)
    stats["iterations"], stats["surface"] = int(iterations.max()), int(surface.sum())

    # What still collides: asked again only where the fix moved a CV far enough to matter.
    changed = np.add.reduceat(w, starts) > 0
    bad = hard
    if changed.any():
        bad = np.logical_or(*_contacts(collider, x, starts, hc, offset, reach, then)[:2])
    stats["after"] = int(bad.sum())
    stats["unresolved"] = int(bad[starts[from_root]].sum())  # roots: a window's first CV stays where it is
    stats["rays"] = collider.rays - rays0
    _write_back(points, weight, cv, x, w, starts, hc, changed, *motion_args(motion))  # the windows the fix moved
    return stats


@njit(cache=True, nogil=True)
def _gather(points, u, cv, rigid, R, t):
    """points (N, 3), u (N,) at the CVs cv (n,) -> (a (n, 3), uc (n,)) float64, a moved to the rest frame (R p + t)
    when rigid."""
    a, uc = np.empty((len(cv), 3)), np.empty(len(cv))
    for q in range(len(cv)):
        i = cv[q]
        x, y, z = np.float64(points[i, 0]), np.float64(points[i, 1]), np.float64(points[i, 2])
        if rigid:
            x, y, z = _move(R, t, x, y, z, False)
        a[q, 0], a[q, 1], a[q, 2], uc[q] = x, y, z, u[i]
    return a, uc


@njit(cache=True, nogil=True)
def _write_back(points, weight, cv, x, w, starts, counts, changed, rigid, R, t):
    """points[cv] = x (moved back from the rest frame, R^T (x - t), when rigid) and weight[cv] = w (as float32) on the
    windows starts, counts with changed."""
    for hh in range(len(counts)):
        if changed[hh]:
            for q in range(starts[hh], starts[hh] + counts[hh]):
                i = cv[q]
                px, py, pz = x[q, 0], x[q, 1], x[q, 2]
                if rigid:
                    px, py, pz = _move(R, t, px, py, pz, True)
                points[i, 0], points[i, 1], points[i, 2] = px, py, pz
                weight[i] = w[q]
