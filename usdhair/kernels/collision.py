"""Collision resolution: move render CVs out of colliders, easing in and out over a band of clearance.

The distance is a field: each collider gets a narrow band (``Collider.band``: a lattice of exact
signed distances around its surface, once per shape) and reads it through its interpolating cubic
B-spline (``_field_at``: C2 in the point, its gradient the way out; the exact depth, from a BVH over
the triangles, only farther inside than the band measures). Each render CV near a collider, each
segment midpoint and, on long segments, more points between (``_samples``) gets a **target
clearance** from its field distance ``d``: ``d`` itself from ``offset + band`` on, eased below it
(``_target``: C1 in ``d``, never below ``offset + band / 16``), and no higher than its root's
clearance plus ROOT_RISE times the arc length from it. What falls short is moved, in order:

1. toward the hair's **guides**, dominant first, then the other two by barycentric weight, each
   from where the last left the hair (``_guide_kernel``): per sample the blend two straight-line
   steps give, scaled by the way's efficiency (clearance gained per unit of travel); per hair the
   share its predecessors left times a smooth product of how clear its carries are; spread along
   the hair by a smooth max faded both ways over ``falloff``, never moving a CV farther than the
   sample it spreads from moves itself;
2. out along the field's gradient by the eased fix of where the blended hair now is, in a few
   rounds (``_push_kernel``).

No step is a choice or a loop until something holds, and every cap or clip at zero is rounded
off, so the fix is a smooth function of this frame's geometry; roots never move.

The cost follows the hairs near the surface: a first test (``candidates``, one compiled pass over
the CVs, trilinear reads of the band) picks the windows of the hairs that may want a fix; the two
steps above are each one compiled pass over those windows, hair by hair. Exact queries (embree rays
for inside and crossing, the BVH for closest points) count what collides before and after, and only
for the CVs and segments the field puts near contact.

Ray casting is embree (through embreex), in float32: each ``Collider`` maps its mesh and every
query into a unit box around the mesh first, so float32 keeps its precision however far from
the origin the mesh sits. Curves are flat, as USD stores them: ``points (N, 3)`` with ``counts (H,)``
CVs per hair.
"""

import copy

import numpy as np
from embreex import mesh_construction, rtcore_scene
from numba import get_num_threads, njit, prange, set_num_threads

from .curves import offsets
from .geometry import bounds, normalize

# Fixed, not axis-aligned: rays along it rarely graze the edges of axis-aligned (box) meshes.
INSIDE_DIRECTION = normalize(np.array([0.5377, 0.6229, 0.5681]))
EASE_FLOOR = -0.875  # the eased target is constant below offset + EASE_FLOOR * band, at offset + (1 + EASE_FLOOR) / 2 * band
GUIDE_EASE = 0.25  # x band: how far a guide's carry must clear a target for the guide to take it fully
SMOOTH_MAX_P = 8  # p of the p-norm that stands in for a max (which would kink where its argument changes)
EFFICIENCY = 0.6  # a way to a carry that gains clearance at this fraction of its length (or more) is used fully
APPROACH_STEPS = 2  # forward straight-line steps of a guide blend toward its target clearance
SATURATE = 0.2  # blends reach 1 over this much beyond it, smoothly
MIN_BAND = 1e-3  # x the collider's size: the band used when none is given
SETTLED = 1e-2  # x the guide ease: a later round's push this small counts as none
SUBDIVISIONS = 6  # most levels of samples on a long segment (64ths, from 16 bands long on)
BVH_LEAF = 4  # most triangles in a leaf of a collider's bounding-volume hierarchy
_FAR = 1e30  # "no tfar" in the collider's unit frame, finite in float32
BAND_POINTS = 1 << 23  # most lattice points of a collider's narrow band (32 MB of float32, as much again for its spline)
BAND_PAD = 1.0 / 8.0  # x the band's lattice step: how far its trilinear distances are trusted (a smooth surface's error is far less)
ROOT_RISE = 0.5  # the fix asks no hair to rise from its root more steeply than this (sin 30 degrees) above the surface


# --------------------------------------------------------------------------- compiled kernels

@njit(cache=True, nogil=True, parallel=True)
def _near_kernel(points, starts, counts, lo, hi, pad, out):
    """points (N, 3), starts/counts (H,), lo/hi (P, 3) part boxes, pad -> out (H,) bool: hair box meets a box."""
    for h in prange(len(counts)):
        n = counts[h]
        hit = False
        if n > 0:
            s = starts[h]
            x0 = x1 = points[s, 0]
            y0 = y1 = points[s, 1]
            z0 = z1 = points[s, 2]
            for i in range(s + 1, s + n):
                x, y, z = points[i, 0], points[i, 1], points[i, 2]
                x0, x1 = min(x0, x), max(x1, x)
                y0, y1 = min(y0, y), max(y1, y)
                z0, z1 = min(z0, z), max(z1, z)
            for p in range(lo.shape[0]):
                if (x0 <= hi[p, 0] + pad and x1 >= lo[p, 0] - pad and y0 <= hi[p, 1] + pad and y1 >= lo[p, 1] - pad
                        and z0 <= hi[p, 2] + pad and z1 >= lo[p, 2] - pad):
                    hit = True
                    break
        out[h] = hit


@njit(cache=True, nogil=True)
def _in_boxes_kernel(points, lo, hi, pad, out):
    """points (n, 3), lo/hi (P, 3), pad -> out (n,) bool: the point lies in some part box grown by pad."""
    for i in range(points.shape[0]):
        hit = False
        for p in range(lo.shape[0]):
            if (lo[p, 0] - pad <= points[i, 0] <= hi[p, 0] + pad and lo[p, 1] - pad <= points[i, 1] <= hi[p, 1] + pad
                    and lo[p, 2] - pad <= points[i, 2] <= hi[p, 2] + pad):
                hit = True
                break
        out[i] = hit


@njit(cache=True, nogil=True)
def _closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point to (px, py, pz) on the triangle with corners a, b, c -> (x, y, z), scalars only
    (Ericson, Real-Time Collision Detection 5.1.5)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz)
    total = va + vb + vc
    if total == 0.0:  # degenerate: a point
        return ax, ay, az
    v, w = vb / total, vc / total
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@njit(cache=True, nogil=True)
def _select(order, keys, s, e, k):
    """Reorder order[s:e] so that keys[order[k]] is the k-th smallest, none before it larger and
    none after it smaller (Wirth's selection: linear on average, in place)."""
    lo, hi = s, e - 1
    while lo < hi:
        pivot = keys[order[k]]
        i, j = lo, hi
        while i <= j:
            while keys[order[i]] < pivot:
                i += 1
            while pivot < keys[order[j]]:
                j -= 1
            if i <= j:
                order[i], order[j] = order[j], order[i]
                i += 1
                j -= 1
        if j < k:
            lo = i
        if k < i:
            hi = j


@njit(cache=True, nogil=True)
def _bvh_build(corners, leaf):
    """A bounding-volume hierarchy over triangles: corners (T, 3, 3), leaf int (most triangles a leaf holds)
    -> (order (T,) int64: the triangles in leaf order; boxes (M, 6) float64: each node's (lo, hi);
    right (M,) int64: an inner node's second child (its first is the next node), -1 at leaves;
    first, count (M,) int64: a leaf's triangles are order[first:first + count], count 0 at inner nodes).

    Depth first; each inner node splits its triangles at the median centroid along the centroids'
    longest extent (a linear-time selection, so the build is O(T log T))."""
    T = corners.shape[0]
    tlo = np.empty((T, 3))
    thi = np.empty((T, 3))
    cen = np.empty((3, T))
    for t in range(T):
        for a in range(3):
            x0 = min(corners[t, 0, a], corners[t, 1, a], corners[t, 2, a])
            x1 = max(corners[t, 0, a], corners[t, 1, a], corners[t, 2, a])
            tlo[t, a], thi[t, a] = x0, x1
            cen[a, t] = 0.5 * (x0 + x1)
    order = np.arange(T)
    size = 2 * T  # a binary tree with at most T leaves has fewer than 2T nodes
    boxes = np.empty((size, 6))
    right = np.full(size, -1, dtype=np.int64)
    first = np.zeros(size, dtype=np.int64)
    count = np.zeros(size, dtype=np.int64)
    stack = np.empty((128, 3), dtype=np.int64)  # (start, end, parent waiting for its second child)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, T, -1
    sp, n = 1, 0
    while sp > 0:
        sp -= 1
        s, e, parent = stack[sp, 0], stack[sp, 1], stack[sp, 2]
        node = n
        n += 1
        if parent >= 0:
            right[parent] = node
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        clo = np.full(3, np.inf)
        chi = np.full(3, -np.inf)
        for i in range(s, e):
            t = order[i]
            for a in range(3):
                lo[a] = min(lo[a], tlo[t, a])
                hi[a] = max(hi[a], thi[t, a])
                clo[a] = min(clo[a], cen[a, t])
                chi[a] = max(chi[a], cen[a, t])
        for a in range(3):
            boxes[node, a], boxes[node, 3 + a] = lo[a], hi[a]
        if e - s <= leaf:
            first[node], count[node] = s, e - s
            continue
        axis = 0
        for a in range(1, 3):
            if chi[a] - clo[a] > chi[axis] - clo[axis]:
                axis = a
        m = (s + e) // 2
        _select(order, cen[axis], s, e, m)
        stack[sp, 0], stack[sp, 1], stack[sp, 2] = m, e, node  # second child: numbered after the first's subtree
        stack[sp + 1, 0], stack[sp + 1, 1], stack[sp + 1, 2] = s, m, -1  # first child: the next node
        sp += 2
    return order, boxes[:n].copy(), right[:n].copy(), first[:n].copy(), count[:n].copy()


@njit(cache=True, nogil=True)
def _box_d2(px, py, pz, x0, y0, z0, x1, y1, z1):
    """Squared distance from (px, py, pz) to the box (x0, y0, z0)-(x1, y1, z1) (0 inside it)."""
    dx = max(x0 - px, 0.0, px - x1)
    dy = max(y0 - py, 0.0, py - y1)
    dz = max(z0 - pz, 0.0, pz - z1)
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, nogil=True)
def _bvh_query(points, s, e, inside, cap_in, cap_out, boxes, right, first, count, corners, best, tri, near):
    """The closest points to points[s:e] (points (n, 3)) on the BVH's triangles (from _bvh_build; corners
    (T, 3, 3) in its leaf order) closer than the cap: cap_in for points with inside[i] (inside (n,) bool,
    or empty: none), else cap_out (inf: none) -> best[i] squared distance (cap² if none is closer),
    tri[i] triangle in leaf order (-1 if none), near[i] (3,) the closest point (zeros if none).

    Nearest box first; boxes no nearer than the best so far are skipped. One call per block of
    points: the scalar work per point passes no arrays."""
    stack = np.empty(128, dtype=np.int64)  # deeper than any tree _bvh_build makes (its depth is log2(T))
    stack_d = np.empty(128)
    for i in range(s, e):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        cap = cap_in if inside.shape[0] > 0 and inside[i] else cap_out
        b = cap * cap if cap > 0.0 else 0.0  # nothing is closer than 0
        bt = -1
        bx = by = bz = 0.0
        node = 0 if _box_d2(px, py, pz, boxes[0, 0], boxes[0, 1], boxes[0, 2], boxes[0, 3], boxes[0, 4],
                            boxes[0, 5]) < b else -1
        sp = 0
        while node >= 0:
            if count[node] > 0:
                for t in range(first[node], first[node] + count[node]):
                    qx, qy, qz = _closest_on_triangle(px, py, pz, corners[t, 0, 0], corners[t, 0, 1], corners[t, 0, 2],
                                                      corners[t, 1, 0], corners[t, 1, 1], corners[t, 1, 2],
                                                      corners[t, 2, 0], corners[t, 2, 1], corners[t, 2, 2])
                    d = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
                    if d < b:
                        b, bt, bx, by, bz = d, t, qx, qy, qz
                node = -1
            else:
                l, r = node + 1, right[node]
                dl = _box_d2(px, py, pz, boxes[l, 0], boxes[l, 1], boxes[l, 2], boxes[l, 3], boxes[l, 4], boxes[l, 5])
                dr = _box_d2(px, py, pz, boxes[r, 0], boxes[r, 1], boxes[r, 2], boxes[r, 3], boxes[r, 4], boxes[r, 5])
                if dr < dl:
                    l, r, dl, dr = r, l, dr, dl
                node = -1
                if dl < b:
                    node = l
                    if dr < b:
                        stack[sp], stack_d[sp] = r, dr
                        sp += 1
            while node < 0 and sp > 0:
                sp -= 1
                if stack_d[sp] < b:
                    node = stack[sp]
        best[i], tri[i] = b, bt
        near[i, 0], near[i, 1], near[i, 2] = bx, by, bz


_BLOCK = 256  # points per parallel task of the BVH queries
_PARALLEL = 8 * _BLOCK  # points: a query on fewer runs on the calling thread alone (waking the others costs more)


class _Threads:
    """with _Threads(n, least): numba kernels run on the calling thread alone when n < least."""

    def __init__(self, n, least):
        self.serial = n < least

    def __enter__(self):
        if self.serial:
            self.threads = get_num_threads()
            set_num_threads(1)

    def __exit__(self, *exc):
        if self.serial:
            set_num_threads(self.threads)


@njit(cache=True, nogil=True, parallel=True)
def _closest_kernel(points, cap, boxes, right, first, count, corners, order, dist, closest, tri):
    """Closest points through the BVH (from _bvh_build; corners (T, 3, 3) in its leaf order, order (T,)):
    points (n, 3), cap float (inf: none) -> dist (n,), closest (n, 3), tri (n,) triangle index; points
    no closer than cap to every triangle get dist inf, zeros and tri -1."""
    n = points.shape[0]
    none = np.zeros(0, dtype=np.bool_)
    for block in prange((n + _BLOCK - 1) // _BLOCK):
        s, e = block * _BLOCK, min(n, (block + 1) * _BLOCK)
        _bvh_query(points, s, e, none, cap, cap, boxes, right, first, count, corners, dist, tri, closest)
        for i in range(s, e):
            if tri[i] < 0:
                dist[i] = np.inf
            else:
                dist[i], tri[i] = np.sqrt(dist[i]), order[tri[i]]


@njit(cache=True, nogil=True, parallel=True)
def _signed_kernel(points, inside, limit, boxes, right, first, count, corners, order, normals, tiny, floor, sd,
                   closest, outward):
    """Collider.signed_distance's answers through the BVH: points (n, 3), inside (n,) bool from the ray
    test, limit float (inf: none), normals (T, 3) outward face normals, tiny (no direction away from the
    closest point is taken where the point is this close to it), floor (least |sd| inside) -> sd (n,),
    closest (n, 3), outward (n, 3): the way out (away from the closest point outside, toward it inside;
    the facet's normal on the surface); outside points no closer than limit get sd inf and zeros.
    A point the ray takes for inside whose closest point lies inside a facet, on its outer side, is
    outside (the ray grazed an edge)."""
    n = points.shape[0]
    tri = np.empty(n, dtype=np.int64)
    for block in prange((n + _BLOCK - 1) // _BLOCK):
        s, e = block * _BLOCK, min(n, (block + 1) * _BLOCK)
        _bvh_query(points, s, e, inside, np.inf, limit, boxes, right, first, count, corners, sd, tri, closest)
        for i in range(s, e):
            dist = np.sqrt(sd[i])
            t = tri[i]
            inner = inside[i]
            k, ax, ay, az, length = 0, 0.0, 0.0, 0.0, 0.0
            if t >= 0:
                k = order[t]
                ax, ay, az = points[i, 0] - closest[i, 0], points[i, 1] - closest[i, 1], points[i, 2] - closest[i, 2]
                length = np.sqrt(ax * ax + ay * ay + az * az)
                if inner and ax * normals[k, 0] + ay * normals[k, 1] + az * normals[k, 2] > 0.999 * length:
                    inner = False
            if t < 0 or (not inner and dist >= limit):
                sd[i] = np.inf
                closest[i, 0] = closest[i, 1] = closest[i, 2] = 0.0
                outward[i, 0] = outward[i, 1] = outward[i, 2] = 0.0
                continue
            sd[i] = -max(dist, floor) if inner else dist
            if length > tiny:
                sign = -1.0 if inner else 1.0
                outward[i, 0], outward[i, 1], outward[i, 2] = sign * ax / length, sign * ay / length, sign * az / length
            else:
                outward[i, 0], outward[i, 1], outward[i, 2] = normals[k, 0], normals[k, 1], normals[k, 2]


# --------------------------------------------------------------------------- the narrow band

@njit(cache=True, nogil=True, parallel=True)
def _band_kernel(corners, lo, h, nb, dist):
    """Unsigned distances from the lattice lo + h (i, j, k) to the triangles corners (T, 3, 3), for the
    lattice points within nb of some triangle -> dist (nx, ny, nz) float32 (nb on entry; left nb elsewhere)."""
    T = corners.shape[0]
    nx, ny, nz = dist.shape
    dims = (nx, ny, nz)
    tlo = np.empty((T, 3), dtype=np.int64)
    thi = np.empty((T, 3), dtype=np.int64)
    for t in range(T):
        for a in range(3):
            mn = min(corners[t, 0, a], corners[t, 1, a], corners[t, 2, a]) - nb
            mx = max(corners[t, 0, a], corners[t, 1, a], corners[t, 2, a]) + nb
            tlo[t, a] = max(int(np.ceil((mn - lo[a]) / h)), 0)
            thi[t, a] = min(int(np.floor((mx - lo[a]) / h)), dims[a] - 1)
    for k in prange(nz):  # one z-slice per task: no two tasks write the same lattice point
        pz = lo[2] + k * h
        for t in range(T):
            if k < tlo[t, 2] or k > thi[t, 2]:
                continue
            for i in range(tlo[t, 0], thi[t, 0] + 1):
                px = lo[0] + i * h
                for j in range(tlo[t, 1], thi[t, 1] + 1):
                    py = lo[1] + j * h
                    qx, qy, qz = _closest_on_triangle(px, py, pz, corners[t, 0, 0], corners[t, 0, 1], corners[t, 0, 2],
                                                      corners[t, 1, 0], corners[t, 1, 1], corners[t, 1, 2],
                                                      corners[t, 2, 0], corners[t, 2, 1], corners[t, 2, 2])
                    d = np.sqrt((qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2)
                    if d < dist[i, j, k]:
                        dist[i, j, k] = d


@njit(cache=True, nogil=True)
def _flood_outside(dist, nb, outside):
    """outside (nx, ny, nz) bool (False on entry) -> True at the lattice points with dist >= nb reached from the
    lattice's boundary through such points: two neighbours no closer than nb (> h / 2) to the surface have no
    surface between them, so these are all outside a closed mesh whose bounds the lattice contains."""
    nx, ny, nz = dist.shape
    queue = np.empty(nx * ny * nz, dtype=np.int32)
    tail = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if (i == 0 or j == 0 or k == 0 or i == nx - 1 or j == ny - 1 or k == nz - 1) and dist[i, j, k] >= nb:
                    outside[i, j, k] = True
                    queue[tail] = (i * ny + j) * nz + k
                    tail += 1
    head = 0
    while head < tail:
        q = queue[head]
        head += 1
        i, r = q // (ny * nz), q % (ny * nz)
        j, k = r // nz, r % nz
        for di, dj, dk in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)):
            a, b, c = i + di, j + dj, k + dk
            if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz and not outside[a, b, c] and dist[a, b, c] >= nb:
                outside[a, b, c] = True
                queue[tail] = (a * ny + b) * nz + c
                tail += 1


@njit(cache=True, nogil=True)
def _trilinear(grid, lo, h, px, py, pz, far):
    """grid (nx, ny, nz) values at lo + h (i, j, k), trilinear at (px, py, pz); far outside the lattice."""
    nx, ny, nz = grid.shape
    fx, fy, fz = (px - lo[0]) / h, (py - lo[1]) / h, (pz - lo[2]) / h
    if not (0.0 <= fx < nx - 1 and 0.0 <= fy < ny - 1 and 0.0 <= fz < nz - 1):
        return far
    i, j, k = int(fx), int(fy), int(fz)
    x, y, z = fx - i, fy - j, fz - k
    c00 = grid[i, j, k] * (1.0 - x) + grid[i + 1, j, k] * x
    c10 = grid[i, j + 1, k] * (1.0 - x) + grid[i + 1, j + 1, k] * x
    c01 = grid[i, j, k + 1] * (1.0 - x) + grid[i + 1, j, k + 1] * x
    c11 = grid[i, j + 1, k + 1] * (1.0 - x) + grid[i + 1, j + 1, k + 1] * x
    return (c00 * (1.0 - y) + c10 * y) * (1.0 - z) + (c01 * (1.0 - y) + c11 * y) * z


@njit(cache=True, nogil=True)
def _estimate(grid, lo, h, px, py, pz, far, clamp, quick):
    """_trilinear, except that a point whose nearest lattice point reads clamp (as far out as the band measures)
    gets quick, a lower bound of its distance, from that one read."""
    nx, ny, nz = grid.shape
    fx, fy, fz = (px - lo[0]) / h, (py - lo[1]) / h, (pz - lo[2]) / h
    if not (0.0 <= fx < nx - 1 and 0.0 <= fy < ny - 1 and 0.0 <= fz < nz - 1):
        return far
    if grid[int(fx + 0.5), int(fy + 0.5), int(fz + 0.5)] >= clamp:
        return quick
    return _trilinear(grid, lo, h, px, py, pz, far)


_POLE = np.sqrt(3.0) - 2.0  # the cubic B-spline's interpolating filter has this one pole


@njit(cache=True, nogil=True, parallel=True)
def _prefilter_kernel(grid, axis, coef):
    """The interpolating cubic B-spline's coefficients along one axis (0, 1, 2) of grid (nx, ny, nz) -> coef
    (same shape; may be grid itself): the causal and anticausal recursions (Unser 1999), mirrored ends."""
    dims = grid.shape
    n = dims[axis]
    a, b = (1, 2) if axis == 0 else (0, 2) if axis == 1 else (0, 1)
    z = _POLE
    horizon = min(n, 32)  # z^32 < 1e-18
    for q in prange(dims[a] * dims[b]):
        ia, ib = q // dims[b], q % dims[b]
        line = np.empty(n)
        for k in range(n):
            idx = (k, ia, ib) if axis == 0 else (ia, k, ib) if axis == 1 else (ia, ib, k)
            line[k] = 6.0 * grid[idx]
        if n > 1:
            s, zk = line[0], z
            for k in range(1, horizon):
                s += zk * line[k]
                zk *= z
            line[0] = s
            for k in range(1, n):
                line[k] += z * line[k - 1]
            line[n - 1] = z / (z * z - 1.0) * (line[n - 1] + z * line[n - 2])
            for k in range(n - 2, -1, -1):
                line[k] = z * (line[k + 1] - line[k])
        else:
            line[0] /= 6.0
        for k in range(n):
            idx = (k, ia, ib) if axis == 0 else (ia, k, ib) if axis == 1 else (ia, ib, k)
            coef[idx] = line[k]


@njit(cache=True, nogil=True)
def _cubic(t):
    """The cubic B-spline's four weights at fraction t in [0, 1) and their derivatives in t."""
    s = 1.0 - t
    return ((s * s * s / 6.0, (3.0 * t * t * t - 6.0 * t * t + 4.0) / 6.0,
             (-3.0 * t * t * t + 3.0 * t * t + 3.0 * t + 1.0) / 6.0, t * t * t / 6.0),
            (-0.5 * s * s, 0.5 * (3.0 * t * t - 4.0 * t), 0.5 * (-3.0 * t * t + 2.0 * t + 1.0), 0.5 * t * t))


@njit(cache=True, nogil=True)
def _field_at(px, py, pz, grid, coef, lo, h, limit, deep, boxes, right, first, count, corners):
    """The collider's smooth signed distance at (px, py, pz) and its unit gradient, the way out -> (sd, x, y, z);
    (inf, 0, 0, 0) from limit on or off the lattice. The band's interpolating cubic B-spline (coef, lo, h: C2 in
    the point; a point whose nearest lattice point of grid reads limit + h or more is farther than limit, from that
    one read); below deep (farther inside than the band measures) it turns, over one lattice step, into the exact
    depth (the BVH's closest point: boxes .. corners as _bvh_query takes them) and the way to that point."""
    nx, ny, nz = coef.shape
    fx, fy, fz = (px - lo[0]) / h, (py - lo[1]) / h, (pz - lo[2]) / h
    if not (1.0 <= fx < nx - 2 and 1.0 <= fy < ny - 2 and 1.0 <= fz < nz - 2):
        return np.inf, 0.0, 0.0, 0.0
    if grid[int(fx + 0.5), int(fy + 0.5), int(fz + 0.5)] >= limit + h:  # sqrt(3) / 2 h away, at most
        return np.inf, 0.0, 0.0, 0.0
    ix, iy, iz = int(fx), int(fy), int(fz)
    wx, dx = _cubic(fx - ix)
    wy, dy = _cubic(fy - iy)
    wz, dz = _cubic(fz - iz)
    v = gx = gy = gz = 0.0
    for a in range(4):
        for b in range(4):
            vz = gzz = 0.0
            for c in range(4):
                k = coef[ix - 1 + a, iy - 1 + b, iz - 1 + c]
                vz += wz[c] * k
                gzz += dz[c] * k
            v += wx[a] * wy[b] * vz
            gx += dx[a] * wy[b] * vz
            gy += wx[a] * dy[b] * vz
            gz += wx[a] * wy[b] * gzz
    if v >= limit:
        return np.inf, 0.0, 0.0, 0.0
    if v < deep:
        one = np.empty((1, 3))
        one[0, 0], one[0, 1], one[0, 2] = px, py, pz
        best, tri, near = np.empty(1), np.empty(1, dtype=np.int64), np.empty((1, 3))
        _bvh_query(one, 0, 1, np.zeros(0, dtype=np.bool_), np.inf, np.inf, boxes, right, first, count, corners, best,
                   tri, near)
        d = np.sqrt(best[0])
        w = min((deep - v) / h, 1.0)
        w = w * w * (3.0 - 2.0 * w)
        v = (1.0 - w) * v - w * d
        m = np.sqrt(gx * gx + gy * gy + gz * gz)
        if m > 0.0:
            gx, gy, gz = gx / m, gy / m, gz / m
        if d > 0.0:
            gx = (1.0 - w) * gx + w * (near[0, 0] - px) / d
            gy = (1.0 - w) * gy + w * (near[0, 1] - py) / d
            gz = (1.0 - w) * gz + w * (near[0, 2] - pz) / d
    m = np.sqrt(gx * gx + gy * gy + gz * gz)
    if m == 0.0:
        return v, 0.0, 0.0, 0.0
    return v, gx / m, gy / m, gz / m


@njit(cache=True, nogil=True, parallel=True)
def _field_kernel(points, grid, coef, lo, h, limit, deep, boxes, right, first, count, corners, sd, outward):
    """_field_at at points (n, 3) -> sd (n,), outward (n, 3)."""
    n = points.shape[0]
    for block in prange((n + _BLOCK - 1) // _BLOCK):
        for i in range(block * _BLOCK, min(n, (block + 1) * _BLOCK)):
            sd[i], outward[i, 0], outward[i, 1], outward[i, 2] = _field_at(
                points[i, 0], points[i, 1], points[i, 2], grid, coef, lo, h, limit, deep, boxes, right, first, count,
                corners)


@njit(cache=True, nogil=True)
def _soft(a, b, k):
    """min(a, b) rounded off over k > 0 (C1; never above the min): how every cap and clip here is rounded."""
    g = max(k - abs(a - b), 0.0) / k
    return min(a, b) - g * g * k / 4.0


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
    tc = min(max(t, EASE_FLOOR), 1.0)
    return offset + band * (tc + (1.0 - tc) ** 2 / (2.0 * (1.0 - EASE_FLOOR)))


@njit(cache=True, nogil=True)
def _wants(e, root, s, offset, band, knee, pad):
    """A sample at estimated clearance e, arc length s from a root at estimated clearance root: may its target
    (_target, capped at the root as _aims does) lie above e, within pad?"""
    if e >= offset + band + pad:
        return False
    a, b = _target(e, offset, band), root + ROOT_RISE * s
    g = max(knee - abs(a - b), 0.0) / knee
    return min(a, b) - g * g * knee / 4.0 - e > -pad


@njit(cache=True, nogil=True, parallel=True)
def _candidates_kernel(points, starts, counts, u, falloff, grid, lo, h, far, offset, band, knee, pad, first, last,
                       inner):
    """The first test per hair, on the narrow band's trilinear distances (grid, lo, h; far beyond it), of the samples
    _samples makes (every CV, every segment's midpoint and, on long segments, the points between; long = band): ->
    first[h], last[h] the CVs (offsets within the hair) of the window the exact pass must see: from falloff (in u)
    and one CV before the first CV or segment with a sample that may want a fix (_wants; a root that may collide
    counts) to as far after the last; -1 when none does; inner[h] the CVs of the first and last of
    those before the falloff is added. A segment whose ends read clearances e0, e1 (each trusted
    within pad; _estimate's lower bound where the band is clamped) is skipped when (e0 + e1 - length) / 2 - 2 pad,
    the least clearance along it, leaves no room for a fix."""
    quick = far - 0.5 * np.sqrt(3.0) * h - pad  # a point whose nearest lattice point is clamped is at least this far
    for hh in prange(len(counts)):
        s0, n = starts[hh], counts[hh]
        lo_cv, hi_cv = -1, -1
        if n > 0:
            root = _estimate(grid, lo, h, points[s0, 0], points[s0, 1], points[s0, 2], far, far, quick)
            if root < offset + pad:
                lo_cv, hi_cv = 0, 0
            arc = 0.0
            e0 = root
            for j in range(n):
                i = s0 + j
                if j > 0 and _wants(e0, root, arc, offset, band, knee, pad):
                    if lo_cv < 0:
                        lo_cv = j
                    hi_cv = j
                if j == n - 1:
                    break
                dx, dy, dz = points[i + 1, 0] - points[i, 0], points[i + 1, 1] - points[i, 1], points[i + 1, 2] - points[i, 2]
                length = np.sqrt(dx * dx + dy * dy + dz * dz)
                e1 = _estimate(grid, lo, h, points[i + 1, 0], points[i + 1, 1], points[i + 1, 2], far, far, quick)
                if 0.5 * (e0 + e1 - length) - 2.0 * pad < offset + band + pad:
                    hit = False
                    level, k = 1, 1  # level 1: the midpoint; level L >= 2: 2^(L-1) points at odd multiples of 1 / 2^L
                    while level <= SUBDIVISIONS and not hit:
                        if level >= 2 and length <= band * 2.0 ** (level - 2):
                            break  # this level has not faded in yet
                        for m in range(k):
                            t = (2.0 * m + 1.0) / (2.0 * k)
                            e = _estimate(grid, lo, h, points[i, 0] + t * dx, points[i, 1] + t * dy,
                                          points[i, 2] + t * dz, far, far, quick)
                            if _wants(e, root, arc + t * length, offset, band, knee, pad):
                                hit = True
                                break
                        level += 1
                        k *= 2
                    if hit:
                        if lo_cv < 0:
                            lo_cv = j
                        hi_cv = j + 1
                arc += length
                e0 = e1
            inner[hh, 0], inner[hh, 1] = lo_cv, hi_cv
            if lo_cv >= 0:
                a, b = u[s0 + lo_cv] - falloff, u[s0 + hi_cv] + falloff
                while lo_cv > 0 and u[s0 + lo_cv] > a:
                    lo_cv -= 1
                while hi_cv < n - 1 and u[s0 + hi_cv] < b:
                    hi_cv += 1
                lo_cv, hi_cv = max(lo_cv - 1, 0), min(hi_cv + 1, n - 1)
        first[hh], last[hh] = lo_cv, hi_cv


# --------------------------------------------------------------------------- the collider

class Collider:
    """A triangle mesh for ray casts and distance queries, in world units.

    vertices (V, 3) float64, triangles (T, 3) int.
    flip: False for meshes wound counter-clockwise seen from outside (USD ``rightHanded``
        with outward normals); True for the opposite winding (USD ``leftHanded``).
    reach: a point counts as inside only if the surface it is behind lies within this
        distance along the inside ray; default the diagonal of the mesh's bounds.
    parts: (P,) triangle counts of the meshes concatenated into this one, in order (default one
        part): each part gets its own bounds, so far-apart meshes do not make the space between
        them "near". Reverse the triangles (``triangles[:, ::-1]``) of meshes wound the other way.
    """

    def __init__(self, vertices, triangles, flip=False, reach=None, parts=None):
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if len(self.triangles) == 0:
            raise ValueError("a Collider needs at least one triangle")
        self.flip = bool(flip)
        parts = np.array([len(self.triangles)] if parts is None else parts, dtype=np.int64)
        if parts.sum() != len(self.triangles) or (parts <= 0).any():
            raise ValueError("parts must be positive triangle counts summing to the number of triangles")
        corners = self.vertices[self.triangles]  # (T, 3, 3)
        ends = offsets(parts)
        self.part_lo = np.stack([corners[s:e].reshape(-1, 3).min(axis=0) for s, e in zip(ends[:-1], ends[1:])])
        self.part_hi = np.stack([corners[s:e].reshape(-1, 3).max(axis=0) for s, e in zip(ends[:-1], ends[1:])])
        self._lo, self._hi = (np.asarray(b, dtype=np.float64) for b in bounds(self.vertices))
        self._centre = 0.5 * (self._lo + self._hi)
        extent = float((self._hi - self._lo).max())
        self._scale = extent if extent > 0 else 1.0
        diagonal = float(np.sqrt(((self._hi - self._lo) ** 2).sum()))
        self.reach = diagonal if reach is None else float(reach)
        self.rays = 0  # rays cast so far: a cost counter for callers and stats
        self._scene = rtcore_scene.EmbreeScene(robust=True)
        # Kept as attributes: the scene refers to the mesh's buffers.
        self._local_vertices = self._to_local(self.vertices)
        self._mesh = mesh_construction.TriangleMesh(
            self._scene, self._local_vertices, np.ascontiguousarray(self.triangles, dtype=np.int32))
        self._corners = np.ascontiguousarray(corners)
        face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        self._normals = np.ascontiguousarray(normalize(face) * (-1.0 if self.flip else 1.0))  # outward
        self._bvh_tree = None  # built on the first distance query
        self._closed = None  # closed() on first use
        self._bands = {}  # reach -> band(reach), built on first use
        self._coefs = {}  # reach -> the band's cubic B-spline coefficients (field), built on first use

    def _to_local(self, points):
        return np.ascontiguousarray((np.asarray(points, dtype=np.float64) - self._centre) / self._scale,
                                    dtype=np.float32)

    @property
    def bounds(self):
        """(lo (3,), hi (3,)) float64 world-space bounds of the mesh (all parts)."""
        return self._lo.copy(), self._hi.copy()

    def _in_box(self, points, pad):
        """points (n, 3) -> (n,) bool: inside some part's bounds grown by pad."""
        out = np.empty(len(points), dtype=bool)
        if len(points):
            _in_boxes_kernel(np.ascontiguousarray(points, dtype=np.float64), self.part_lo, self.part_hi, float(pad),
                             out)
        return out

    def _cast(self, origins, dirs, tfar, query):
        """Cast rays with tfar > 0 (others miss) -> (cast (n,) bool, embree's answer for those)."""
        n = len(origins)
        tfar = np.broadcast_to(np.asarray(tfar, dtype=np.float64), (n,))
        cast = tfar > 0
        if not cast.all():
            origins, dirs, tfar = origins[cast], np.asarray(dirs)[cast], tfar[cast]
        self.rays += len(origins)
        dists = np.minimum(tfar / self._scale, _FAR).astype(np.float32)
        dirs = np.ascontiguousarray(np.broadcast_to(dirs, origins.shape), dtype=np.float32)
        if query == "OCCLUDED":
            return cast, self._scene.run(self._to_local(origins), dirs, dists=dists, query="OCCLUDED")
        return cast, self._scene.run(self._to_local(origins), dirs, dists=dists, output=1)

    def inside(self, points):
        """points (n, 3) -> (n,) bool: inside the mesh.

        One ray per point along INSIDE_DIRECTION: inside when the first hit, within
        ``reach``, is a back face (its outward normal faces along the ray). Exact for
        closed, consistently wound meshes. For an open mesh a point behind a one-sided
        surface (within reach of it along the ray) counts as inside, which is what a
        shoulder surface open at the bottom wants; points outside every part's bounds are
        never inside, and those farther than ``reach`` from the surface behind them aren't.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(points), dtype=bool)
        box = np.flatnonzero(self._in_box(points, 0.0))
        if len(box):
            cast, hits = self._cast(points[box], INSIDE_DIRECTION, self.reach, "INTERSECT")
            facing = hits["Ng"] @ INSIDE_DIRECTION.astype(np.float32)
            out[box[cast]] = (hits["geomID"] >= 0) & ((facing < 0) if self.flip else (facing > 0))
        return out

    def translated(self, vertices):
        """This collider moved to `vertices` (V, 3), when that is a translation of its own (to 1e-9 of its size),
        sharing its ray-tracing scene, hierarchy and narrow band (moved along); else None."""
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        if vertices.shape != self.vertices.shape:
            return None
        delta = vertices[0] - self.vertices[0]
        if np.abs(vertices - self.vertices - delta).max(initial=0.0) > 1e-9 * self._scale:
            return None
        new = copy.copy(self)
        new.vertices = vertices
        new.part_lo, new.part_hi = self.part_lo + delta, self.part_hi + delta
        new._lo, new._hi, new._centre = self._lo + delta, self._hi + delta, self._centre + delta
        new._corners = self._corners + delta
        if self._bvh_tree is not None:
            boxes, right, first, count, corners, order = self._bvh_tree
            new._bvh_tree = (boxes + np.concatenate([delta, delta]), right, first, count, corners + delta, order)
        new._bands = {k: None if b is None else (b[0], b[1] + delta, b[2], b[3]) for k, b in self._bands.items()}
        new._coefs = dict(self._coefs)
        return new

    def closed(self):
        """True when every edge is shared by exactly two triangles, once each way (a closed, consistently
        wound surface: what the narrow band's inside-outside fill needs)."""
        if self._closed is None:
            t = self.triangles
            edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
            key = edges[:, 0] * (len(self.vertices) + 1) + edges[:, 1]
            back = edges[:, 1] * (len(self.vertices) + 1) + edges[:, 0]
            self._closed = bool(len(np.unique(key)) == len(key) and np.isin(back, key).all())
        return self._closed

    def band(self, reach):
        """The narrow band around the surface, what the collision pass reads distances from: (grid (nx, ny, nz)
        float32 signed distances at lo + h (i, j, k), clamped to +-nb; lo (3,); h; nb). Inside is what
        ``inside`` says: a closed mesh's far lattice points take their side from a fill from the lattice's
        boundary, an open mesh's from their inside rays. h = reach / 2 (coarser if the lattice would pass
        BAND_POINTS points); the lattice covers the bounds grown by nb + h, nb = reach + 3 h, so every point
        within reach + h of the surface reads a trilinear distance from exact values, and one whose nearest
        lattice point is clamped is farther than reach + 2 h. Built on first use per reach."""
        reach = float(reach)
        if reach not in self._bands:
            self._bands[reach] = self._build_band(reach)
        return self._bands[reach]

    def _build_band(self, reach):
        size = self._hi - self._lo
        h = max(reach, 1e-6 * self._scale) / 2.0
        while np.prod(np.floor((size + 2.0 * (reach + 4.0 * h)) / h) + 2.0) > BAND_POINTS:
            h *= 1.25
        nb = float(np.float32(reach + 3.0 * h))  # as the lattice stores it: a clamped value reads == nb
        lo = self._lo - (nb + h)
        dims = tuple(int(d) for d in np.floor((size + 2.0 * (nb + h)) / h) + 2)
        dist = np.full(dims, nb, dtype=np.float32)
        _band_kernel(self._corners, lo, h, nb, dist)
        flat = dist.reshape(-1)
        rays = self.rays  # the band is the collider's own setup, not a query's cost
        closed = self.closed()
        ask = np.flatnonzero(flat < nb) if closed else np.arange(len(flat))
        inside = self.inside(lo + h * np.stack(np.unravel_index(ask, dims), axis=1))
        if closed:
            outside = np.zeros(dims, dtype=np.bool_)
            _flood_outside(dist, np.float32(nb), outside)
            dist[(dist >= nb) & ~outside] = -nb
        flat[ask[inside]] = -flat[ask[inside]]
        self.rays = rays
        return dist, lo, h, nb

    def field(self, points, reach, limit):
        """The smooth signed distance the collision pass works with, and its way out: points (n, 3), the band's
        reach, limit -> (sd (n,), outward (n, 3) unit), sd inf and zeros where the distance is limit or more
        (_field_at: the band's interpolating cubic B-spline, C2 in the point, its gradient the way out; the exact
        depth farther inside than reach)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        sd, outward = np.empty(n), np.empty((n, 3))
        if n:
            _field_kernel(points, *self.field_args(reach, limit), sd, outward)
        return sd, outward

    def field_args(self, reach, limit):
        """What _field_at takes after the point: (grid, coef, lo, h, limit, deep, boxes, right, first, count,
        corners)."""
        reach = float(reach)
        grid, lo, h, nb = self.band(reach)
        if reach not in self._coefs:
            coef = np.empty(grid.shape, dtype=np.float32)
            for axis in range(3):
                _prefilter_kernel(grid if axis == 0 else coef, axis, coef)
            self._coefs[reach] = coef
        boxes, right, first, count, corners, _ = self._bvh()
        return grid, self._coefs[reach], lo, h, float(limit), -reach, boxes, right, first, count, corners

    def _bvh(self):
        """(boxes, right, first, count, corners in leaf order, order): the BVH over the triangles
        (``_bvh_build``), built on first use."""
        if self._bvh_tree is None:
            order, boxes, right, first, count = _bvh_build(self._corners, BVH_LEAF)
            self._bvh_tree = (boxes, right, first, count, np.ascontiguousarray(self._corners[order]), order)
        return self._bvh_tree

    def closest(self, points):
        """points (n, 3) -> (distance (n,) float64, closest point (n, 3) float64, triangle (n,) int64).

        The exact closest point on the mesh (compiled, through a bounding-volume hierarchy)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        dist, closest, tri = np.empty(n), np.empty((n, 3)), np.empty(n, dtype=np.int64)
        if n:
            _closest_kernel(points, np.inf, *self._bvh(), dist, closest, tri)
        return dist, closest, tri

    def distance(self, points):
        """points (n, 3) -> (n,) float64 distance to the surface (closest point on the mesh)."""
        return self.closest(points)[0]

    def signed_distance(self, points, limit=np.inf):
        """The exact signed distance to the surface, with the closest point and the way out.

        points (n, 3), limit float -> (sd (n,) float64, negative inside; closest (n, 3) float64;
        outward (n, 3) float64 unit: away from the closest point outside, toward it inside, the
        facet's normal on the surface). Points outside that are no closer than limit to the surface get
        sd = inf and zeros, unmeasured (the BVH query stops there). A point the inside ray takes for inside whose
        closest point lies inside a facet, on that facet's outer side, is outside (a graze).

        Points outside every part's box whose distance to the mesh's box is at least limit get sd = inf
        without a ray or a query.
        """
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        sd, closest, outward = np.full(n, np.inf), np.zeros((n, 3)), np.zeros((n, 3))
        limit = float(limit)
        boxes, right, first, count, corners, order = self._bvh()
        gap = np.maximum(np.maximum(boxes[0, :3] - points, points - boxes[0, 3:]), 0.0)
        near = self._in_box(points, 0.0)
        if limit > 0:
            near |= (gap ** 2).sum(axis=1) < limit ** 2
        rows = np.flatnonzero(near)
        if len(rows) == 0:
            return sd, closest, outward
        sub = points[rows]
        m = len(rows)
        qsd, qclosest, qoutward = np.empty(m), np.empty((m, 3)), np.empty((m, 3))
        with _Threads(m, _PARALLEL):
            _signed_kernel(sub, self.inside(sub), limit, boxes, right, first, count, corners, order, self._normals,
                           1e-9 * self._scale, 1e-12 * self._scale, qsd, qclosest, qoutward)
        sd[rows], closest[rows], outward[rows] = qsd, qclosest, qoutward
        return sd, closest, outward

    def within(self, points, offset):
        """points (n, 3), offset float -> (n,) bool: distance to the surface < offset (either side)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if not offset > 0:
            return np.zeros(len(points), dtype=bool)
        sd, _, _ = self.signed_distance(points, offset)
        return np.abs(sd) < offset

    def crossing(self, a, b):
        """a (n, 3), b (n, 3) -> (n,) bool: the segment a -> b crosses the surface.

        Zero-length segments and segments whose box misses the mesh's bounds don't cross.
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(a), dtype=bool)
        d = b - a
        length = np.sqrt((d * d).sum(axis=1))
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        box = ((lo[:, None, :] <= self.part_hi[None]) & (hi[:, None, :] >= self.part_lo[None])).all(axis=2).any(axis=1)
        cast = (length > 0) & box
        if cast.any():
            rows = np.flatnonzero(cast)
            sent, occluded = self._cast(a[rows], d[rows] / length[rows, None], length[rows], "OCCLUDED")
            out[rows[sent]] = occluded >= 0
        return out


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


def candidates(points, counts, u, collider, offset, band, falloff):
    """The first test of the collision pass, per hair: points (N, 3), counts (H,), u (N,) normalized arc length,
    offset, band > 0, falloff -> (hairs (h,) int64 whose samples (see _samples) may want a fix: within
    offset + band of the surface past what their root allows (_aims), or a root that may collide;
    first, count (h,) int64 each one's window: the CVs first .. first + count - 1 (offsets within the hair) that
    hold those samples and falloff beyond them, the only ones the fix can move; inner (h, 2) int64 the first and
    last CV (offsets within the window) of the CVs and segments that hold those samples: the only ones whose
    samples the fix reads).

    One compiled pass over the CVs reading the collider's narrow band (Collider.band: trilinear distances,
    trusted within BAND_PAD lattice steps); the windows go on to the fix."""
    points = np.ascontiguousarray(points)
    counts = np.asarray(counts, dtype=np.int64)
    g, lo, h, nb = collider.band(offset + band)
    first, last = np.empty(len(counts), dtype=np.int64), np.empty(len(counts), dtype=np.int64)
    inner = np.empty((len(counts), 2), dtype=np.int64)
    if len(counts):
        _candidates_kernel(points, offsets(counts)[:-1], counts, np.ascontiguousarray(u), float(falloff), g, lo, h,
                           nb, float(offset), float(band), GUIDE_EASE * band, BAND_PAD * h, first, last, inner)
    hairs = np.flatnonzero(first >= 0)
    return hairs, first[hairs], last[hairs] - first[hairs] + 1, inner[hairs] - first[hairs, None]


@njit(cache=True, nogil=True, parallel=True)
def _estimate_kernel(points, grid, lo, h, far, out):
    """_estimate at points (n, 3) -> out (n,): the band's trilinear distance (a lower bound where it is clamped)."""
    quick = far - 0.5 * np.sqrt(3.0) * h
    for i in prange(points.shape[0]):
        out[i] = _estimate(grid, lo, h, points[i, 0], points[i, 1], points[i, 2], far, far, quick)


def _ranges(starts, counts):
    """starts (h,), counts (h,) -> flat indices of all CVs of those hairs, hair by hair."""
    counts = np.asarray(counts, dtype=np.int64)
    first = np.cumsum(counts) - counts
    return np.repeat(np.asarray(starts, dtype=np.int64) - first, counts) + np.arange(counts.sum())


def _colliding_cvs(collider, x, is_root, offset, e, mid, limit, slack):
    """x (n, 3) CVs of whole hairs or windows (is_root (n,): a window's first CV), e (n,) their clearances and
    mid (n - 1,) those of the segments' midpoints (each within slack; at least limit where more)
    -> (n,) bool, exactly as colliding: the CV is inside, within
    offset, or the segment arriving at it crosses the surface. Only the CVs and segments the field puts within
    slack of that are asked (a segment's half from a point at clearance e0 to one at e1, length l, comes no
    closer than (e0 + e1 - l) / 2)."""
    bad = np.zeros(len(x), dtype=bool)
    e = np.minimum(e, limit)
    close = np.flatnonzero(e < offset + slack)
    if len(close):
        bad[close] = _point_bad(x[close], collider, offset)
    if len(x) > 1:
        half = 0.5 * np.sqrt(((x[1:] - x[:-1]) ** 2).sum(axis=1))
        mid = np.minimum(mid, limit)
        near = np.minimum(e[1:], e[:-1]) + mid - half < 2.0 * slack
        seg = np.flatnonzero(near & ~is_root[1:])
        if len(seg):
            bad[seg + 1] |= collider.crossing(x[seg], x[seg + 1])
    return bad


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

    With t = (sd - offset) / band: sd itself for t >= 1 (no fix), offset + band / 16 for
    t <= EASE_FLOOR, and in between the quadratic that joins them with matching slopes, so the
    target and the fix (target - sd) are C1 in sd: the fix starts at zero with zero slope before
    contact and grows smoothly. band 0: max(sd, offset) (a kink at contact). sd inf (unmeasured,
    far): inf.
    """
    sd = np.asarray(sd, dtype=np.float64)
    if not band > 0:
        return np.maximum(sd, offset)
    return np.array([_target(v, offset, band) if np.isfinite(v) else v for v in sd.ravel()]).reshape(sd.shape)


@njit(cache=True, nogil=True)
def _spread_at(sources, u, travel, s, k, j, falloff, p):
    """_spread's value at CV j of the hair sources[s:s + k] (travel empty: no limit)."""
    total = sources[s + j] ** p
    if falloff > 0.0:
        for step in (-1, 1):  # rootward, then tipward sources
            i = j + step
            while 0 <= i < k:
                x = abs(u[s + i] - u[s + j]) / falloff
                if x >= 1.0:
                    break  # u grows along a hair: the rest is farther
                t = sources[s + i]
                if t > 0.0:
                    r = 1.0  # no farther than the source itself moves: min(1, ratio), rounded off
                    if len(travel):
                        r = _soft(travel[s + i] / travel[s + j] if travel[s + j] > 0.0 else 2.0, 1.0, SATURATE)
                    total += (t * r * (1.0 - x * x * (3.0 - 2.0 * x))) ** p
                i += step
    return total ** (1.0 / p)


@njit(cache=True, nogil=True, parallel=True)
def _spread_kernel(sources, u, travel, starts, counts, falloff, p, out):
    """Smooth spread along hairs; see _spread. sources, u, travel (n,) float64, starts/counts (h,) -> out (n,)."""
    for h in prange(len(counts)):
        for j in range(counts[h]):
            out[starts[h] + j] = _spread_at(sources, u, travel, starts[h], counts[h], j, falloff, p)


def _spread(sources, u, starts, counts, falloff, travel=None):
    """Spread blends along their hairs, smoothly, never moving a CV farther than its source moves.

    sources (n,) float64 blend wanted per CV (0: none), u (n,) normalized arc length, travel (n,)
    how far a blend of 1 moves each CV (default: no such limit), flat over whole hairs given by starts
    (h,) positions in those arrays and counts (h,) -> (n,) float64: at CV j the p-norm
    (p = SMOOTH_MAX_P) over sources i of sources_i * reach_ij * fade(|u_i - u_j| / falloff), with
    reach_ij = min(1, travel_i / travel_j) rounded off over +-SATURATE (C1; 1 for i = j, and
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
                       np.asarray(counts, dtype=np.int64), float(falloff), float(SMOOTH_MAX_P), out)
    return out


@njit(cache=True, nogil=True)
def _samples(x, s, k, j0, j1, long, cv, t, fade):
    """One hair's samples on its CVs x[s:s + k]: every CV, the midpoint of every segment, and on a segment of
    length L more points between, so that none lies farther from the next than about `long` / 2: level 2, 3, ...
    adds the points at odd multiples of 1 / 2^level, fading in (smoothstep) as L grows from 2^(level-2) to
    2^(level-1) times `long` (so that none appears with a fix), up to SUBDIVISIONS levels -> their count m;
    cv[:m] the CV each lies after (offset in the hair), t[:m] how far toward the next, fade[:m] how much its fix
    counts. Only those of CVs j0 .. j1 and the segments between them."""
    m = 0
    for j in range(j0, j1 + 1):
        cv[m], t[m], fade[m] = j, 0.0, 1.0
        m += 1
    for j in range(j0, j1):
        cv[m], t[m], fade[m] = j, 0.5, 1.0
        m += 1
    for j in range(j0, j1):
        length = np.sqrt((x[s + j + 1, 0] - x[s + j, 0]) ** 2 + (x[s + j + 1, 1] - x[s + j, 1]) ** 2
                         + (x[s + j + 1, 2] - x[s + j, 2]) ** 2)
        for level in range(2, SUBDIVISIONS + 1):
            f = length / (long * 2.0 ** (level - 2)) - 1.0
            if f <= 0.0:
                break
            f = min(f, 1.0)
            k2 = 2 ** (level - 1)
            for i in range(k2):
                cv[m], t[m], fade[m] = j, (2.0 * i + 1.0) / (2.0 * k2), f * f * (3.0 - 2.0 * f)
                m += 1
    return m


@njit(cache=True, nogil=True, parallel=True)
def _push_kernel(xs, starts, counts, at_root, rounds, offset, band, knee, late, settled, grid, coef, lo, h,
                 limit, deep, boxes, right, first, count, corners, pushed, iterations):
    """The surface push on windows xs[starts[i]:starts[i] + counts[i]] (float64, moved in place; a window's
    first CV stays), at_root (h,) windows that start at their hair's root -> pushed (r, 3) each CV's move,
    iterations (h,) the rounds each window took.

    Every sample (_samples, re-made in the first three rounds: a push can stretch a segment past its samples)
    aims at the eased target (_target, capped by its root as _aims does) of the field's distance where it
    was when the push started, faded as its fix counts. Each round moves each CV along the field's way out by
    its samples' shortfalls (its own, the segments either side), averaged with weights shortfall^4 (near their
    max); the first round's shortfall is the fix itself, later rounds' are rounded off over `late` where the aim
    is met and count as none below `settled`; a window stops when nothing is left."""
    for hh in prange(len(counts)):
        s, k = starts[hh], counts[hh]
        cap = k + (k - 1) * (2 ** SUBDIVISIONS - 1)
        cv, t, fade = np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(cap)
        aim, sd, out = np.empty(cap), np.empty(cap), np.empty((cap, 3))
        start = xs[s:s + k].copy()
        along = np.zeros(k)
        for j in range(1, k):
            along[j] = along[j - 1] + np.sqrt((start[j, 0] - start[j - 1, 0]) ** 2
                                              + (start[j, 1] - start[j - 1, 1]) ** 2
                                              + (start[j, 2] - start[j - 1, 2]) ** 2)
        root = np.inf
        if at_root[hh]:
            root = _field_at(start[0, 0], start[0, 1], start[0, 2], grid, coef, lo, h, limit, deep, boxes, right, first,
                             count, corners)[0]
        num, den = np.zeros((k, 3)), np.zeros(k)
        per = 2 ** SUBDIVISIONS  # samples a segment can have, its CV's included
        known = np.zeros(per * k, dtype=np.bool_)  # the field at start, per sample: at per (j + t) (t dyadic)
        at_start = np.empty((per * k, 4))
        m = 0
        done = 0
        for it in range(rounds):
            if it < 3:
                m = _samples(xs, s, k, 0, k - 1, band, cv, t, fade)
                for q in range(m):
                    j, tt = cv[q], t[q]
                    j1 = j + 1 if tt > 0.0 else j
                    slot = per * j + int(per * tt)
                    if not known[slot]:
                        known[slot] = True
                        at_start[slot, 0], at_start[slot, 1], at_start[slot, 2], at_start[slot, 3] = _field_at(
                            (1.0 - tt) * start[j, 0] + tt * start[j1, 0], (1.0 - tt) * start[j, 1] + tt * start[j1, 1],
                            (1.0 - tt) * start[j, 2] + tt * start[j1, 2], grid, coef, lo, h, limit, deep, boxes, right,
                            first, count, corners)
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
            num[:] = 0.0
            den[:] = 0.0
            moved = False
            for q in range(m):
                if aim[q] == -np.inf:
                    continue
                j, tt = cv[q], t[q]
                j1 = j + 1 if tt > 0.0 else j
                v, ox, oy, oz = sd[q], out[q, 0], out[q, 1], out[q, 2]
                if it:
                    v, ox, oy, oz = _field_at((1.0 - tt) * xs[s + j, 0] + tt * xs[s + j1, 0],
                                              (1.0 - tt) * xs[s + j, 1] + tt * xs[s + j1, 1],
                                              (1.0 - tt) * xs[s + j, 2] + tt * xs[s + j1, 2],
                                              grid, coef, lo, h, limit, deep, boxes, right, first, count, corners)
                short = aim[q] - v
                if not short > 0.0:
                    continue
                if it:
                    short = short * short / (4.0 * late) if short < 2.0 * late else short - late
                    if short < settled:
                        continue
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
                if den[j] > 0.0:
                    for c in range(3):
                        step = num[j, c] / den[j]
                        xs[s + j, c] += step
                        pushed[s + j, c] += step
        iterations[hh] = done


@njit(cache=True, nogil=True)
def _aims(x, s, k, j0, j1, at_root, offset, band, knee, grid, coef, lo, h, limit, deep, boxes, right, first, count,
          corners, cv, t, fade, along, sd, aim):
    """One window's samples (_samples, on CVs j0 .. j1 of its CVs x[s:s + k]) and what each aims at -> their count
    m; sd[:m] the field's distance at each, aim[:m] its eased target (_target, capped at the root's clearance plus
    ROOT_RISE times the arc length when the window starts at the root, faded as the sample's fix counts), -inf where
    the sample wants no fix (beyond limit, the window's first CV, or the target not above sd)."""
    m = _samples(x, s, k, j0, j1, band, cv, t, fade)
    along[0] = 0.0
    for j in range(1, k):
        along[j] = along[j - 1] + np.sqrt((x[s + j, 0] - x[s + j - 1, 0]) ** 2 + (x[s + j, 1] - x[s + j - 1, 1]) ** 2
                                          + (x[s + j, 2] - x[s + j - 1, 2]) ** 2)
    for q in range(m):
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
                  tiny, grid, coef, lo, h, limit, deep, boxes, right, first, count, corners, eased, moved, short):
    """One guide's blend on the windows a[starts[i]:starts[i] + counts[i]] (the CVs as interpolated) of the hairs
    with go[i]: x (n, 3) where the guides before left them and w (n,) their blend so far (both updated in place),
    carry (n, 3) this guide's carry of each CV, rest (h,) the part of each hair's fix the guides before left
    (updated) -> eased (h,) the samples that want a fix (rank 0), moved (h,) CVs blended, short (h,) whether some
    sample is still short of its aim (the next guide's go).

    Per sample short of its aim (the field's distance now, capped at limit and rounded off over knee): the carry's
    clearance sg. The hair's share: rest times a product over those samples of 1 - relevance (1 - helps), where
    relevance grows with the shortfall over ease and helps with the carry's clearance above offset (clear from
    15/16 band inside to the target's floor outside). Per sample a blend c toward the carry: two forward
    straight-line steps toward the aim, each the shortfall over the way's clearance gain, saturated (rank 0's first
    step not rounded off: its aim is already eased), times the way's efficiency (clearance gained per EFFICIENCY
    of travel). Per CV its samples' blends (a p-norm; a segment's counts at each end no farther than the sample
    itself moves), spread along the hair over falloff (_spread_at), saturated, times the share."""
    p = float(SMOOTH_MAX_P)
    for hh in prange(len(counts)):
        moved[hh] = 0
        short[hh] = False
        if not go[hh]:
            continue
        s, k = starts[hh], counts[hh]
        cap = k + (k - 1) * (2 ** SUBDIVISIONS - 1)
        cv, t, fade = np.empty(cap, dtype=np.int64), np.empty(cap), np.empty(cap)
        along, sd, aim, now, sg = np.empty(k), np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
        act = np.zeros(cap, dtype=np.bool_)  # short of its aim as this guide starts
        m = _aims(a, s, k, inner[hh, 0], inner[hh, 1], at_root[hh], offset, band, knee, grid, coef, lo, h, limit, deep,
                  boxes, right, first, count, corners, cv, t, fade, along, sd, aim)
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
                                         (1.0 - tt) * x[s + j, 2] + tt * x[s + j1, 2], grid, coef, lo, h, limit, deep,
                                         boxes, right, first, count, corners)[0], limit - knee, knee)
            if not now[q] < aim[q]:
                continue
            act[q] = any_short = True
            sg[q] = _soft(_field_at((1.0 - tt) * carry[s + j, 0] + tt * carry[s + j1, 0],
                                    (1.0 - tt) * carry[s + j, 1] + tt * carry[s + j1, 1],
                                    (1.0 - tt) * carry[s + j, 2] + tt * carry[s + j1, 2], grid, coef, lo, h, limit,
                                    deep, boxes, right, first, count, corners)[0], limit - knee, knee)
            relevance = _smooth((aim[q] - now[q]) / ease)
            helps = _smooth((sg[q] - offset) / max(band, ease) + (1.0 - EASE_FLOOR) / 2.0)
            log_q += np.log(max(1.0 - relevance * (1.0 - helps), 1e-300))
        if not any_short:
            continue
        share = np.exp(log_q)
        omega = rest[hh] * share
        rest[hh] *= 1.0 - share
        if omega > 0.0:
            way = np.empty(k)
            for j in range(k):
                way[j] = np.sqrt((carry[s + j, 0] - x[s + j, 0]) ** 2 + (carry[s + j, 1] - x[s + j, 1]) ** 2
                                 + (carry[s + j, 2] - x[s + j, 2]) ** 2)
            source = np.zeros(k)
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
                for step in range(APPROACH_STEPS):
                    if step:
                        v = _soft(_field_at(ax + c * dx, ay + c * dy, az + c * dz, grid, coef, lo, h, limit, deep,
                                            boxes, right, first, count, corners)[0], limit - knee, knee)
                    need = aim[q] - v
                    if rank or step:  # rounded off where it reaches 0
                        need = 0.0 if need <= 0.0 else need * need / (4.0 * knee) if need < 2.0 * knee else need - knee
                    need = max(need, 0.0)
                    c += (1.0 - c) * _soft(need / max(sg[q] - v, 1e-300), 1.0, SATURATE)
                c = gain * min(c, 1.0)
                if j1 == j:
                    source[j] += c ** p
                else:
                    source[j] += (c * _soft(travel / max(way[j], 1e-300), 1.0, SATURATE)) ** p
                    source[j1] += (c * _soft(travel / max(way[j1], 1e-300), 1.0, SATURATE)) ** p
            for j in range(k):
                source[j] = source[j] ** (1.0 / p)
            blend = np.empty(k)
            blend[0] = 0.0  # a window's first CV stays (a root, or falloff from every fix)
            for j in range(1, k):
                blend[j] = omega * _soft(_spread_at(source, u[s:s + k], way, 0, k, j, falloff, p), 1.0, SATURATE)
            for j in range(1, k):
                b = blend[j]
                if b > 0.0:
                    moved[hh] += 1
                    for c3 in range(3):
                        x[s + j, c3] += b * (carry[s + j, c3] - x[s + j, c3])
                    w[s + j] += b * (1.0 - w[s + j])
        if rest[hh] > 1e-9:  # is some sample still short, for the next guide?
            for q in range(m):
                if aim[q] == -np.inf:
                    continue
                j, tt = cv[q], t[q]
                j1 = j + 1 if tt > 0.0 else j
                v = _soft(_field_at((1.0 - tt) * x[s + j, 0] + tt * x[s + j1, 0],
                                    (1.0 - tt) * x[s + j, 1] + tt * x[s + j1, 1],
                                    (1.0 - tt) * x[s + j, 2] + tt * x[s + j1, 2], grid, coef, lo, h, limit, deep,
                                    boxes, right, first, count, corners)[0], limit - knee, knee)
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
    offset = float(offset)
    band = max(float(band), MIN_BAND * collider._scale)  # 0: as small as clears float32 noise
    stats = {"before": 0, "after": 0, "unresolved": 0, "hairs_near": 0, "hairs_colliding": 0, "eased": 0,
             "dominant": 0, "other_guides": 0, "surface": 0, "iterations": 0, "rays": 0}
    rays0 = collider.rays
    reach = offset + band
    ease = GUIDE_EASE * band
    limit = reach + ease  # every distance query measures this far
    knee = ease  # where a quantity is capped or clipped at zero, it is rounded off over this
    late = (1.0 + EASE_FLOOR) / 8.0 * band  # a quarter of the eased target's floor above offset
    hairs, win0, hc, inner = candidates(points, counts, u, collider, offset, band, falloff)
    stats["hairs_near"] = int(len(hairs))
    if len(hairs) == 0:
        return stats
    cv = _ranges(offsets(counts)[:-1][hairs] + win0, hc)  # the candidates' windows' CVs, hair by hair
    a = points[cv].astype(np.float64)
    uc = np.asarray(u)[cv].astype(np.float64)
    n, H = len(cv), len(hairs)
    starts = np.cumsum(hc) - hc
    is_root = np.zeros(n, dtype=bool)
    is_root[starts] = True  # a window's first CV stays where it is (a root, or falloff from every fix)
    from_root = win0 == 0  # windows that start at the hair's root
    field = collider.field_args(reach, limit)
    slack = BAND_PAD * field[3]  # how far the band's distances are trusted

    def estimate(p):  # the band's trilinear distances: what the exact counts are asked for
        out = np.empty(len(p))
        with _Threads(len(p), _PARALLEL):
            _estimate_kernel(np.ascontiguousarray(p), field[0], field[2], field[3], float(collider.band(reach)[3]), out)
        return out

    hard = _colliding_cvs(collider, a, is_root, offset, estimate(a), estimate(0.5 * (a[1:] + a[:-1])), limit, slack)
    stats["before"] = int(hard.sum())
    stats["hairs_colliding"] = int(np.count_nonzero(np.add.reduceat(hard, starts))) if n else 0

    # The guides, dominant first, each from where the ones before left the hair (_guide_kernel).
    x, w = a.copy(), np.zeros(n)
    rest = np.ones(H)
    go = np.ones(H, dtype=bool)
    eased, moved, short = np.zeros(H, dtype=np.int64), np.zeros(H, dtype=np.int64), np.zeros(H, dtype=bool)
    for rank in range(3):
        rows = _ranges(starts[go], hc[go])
        if len(rows) == 0:
            break
        g = np.zeros((n, 3))
        g[rows] = carry(rank, cv[rows])
        with _Threads(len(rows), _PARALLEL // 8):  # a CV's samples cost about what 8 points' queries do
            _guide_kernel(a, x, w, g, uc, starts, hc, inner, from_root, go, rest, rank, offset, band, falloff, knee,
                          ease, 1e-12 * collider._scale, *field, eased if rank == 0 else np.zeros(H, dtype=np.int64),
                          moved, short)
        stats["dominant" if rank == 0 else "other_guides"] += int(moved.sum())
        go = short.copy()
    stats["eased"] = int(eased.sum())

    # The surface push: whatever the guides left within the band goes out along the surface (_push_kernel).
    touched = np.flatnonzero(eased > 0)
    pushed = np.zeros((n, 3))
    if len(touched):
        rows = _ranges(starts[touched], hc[touched])
        xs, shift = np.ascontiguousarray(x[rows]), np.zeros((len(rows), 3))
        rounds = np.zeros(len(touched), dtype=np.int64)
        with _Threads(len(rows), _PARALLEL // 8):
            _push_kernel(xs, np.cumsum(hc[touched]) - hc[touched], hc[touched], from_root[touched],
                         max(int(max_iterations), 1), offset, band, knee, late, SETTLED * ease, *field, shift, rounds)
        x[rows], pushed[rows] = xs, shift
        stats["iterations"] = int(rounds.max())
        stats["surface"] = int((np.abs(pushed).sum(axis=1) > 0).sum())
    w = np.minimum(w + np.minimum(np.sqrt((pushed ** 2).sum(axis=1)) / max(band, ease), 1.0), 1.0)

    # What still collides, on the hairs the fix changed (the others are as they were).
    changed = np.flatnonzero(np.add.reduceat(w, starts) > 0)
    rows = _ranges(starts[changed], hc[changed])
    bad = hard.copy()
    if len(rows):
        bad[rows] = _colliding_cvs(collider, x[rows], is_root[rows], offset, estimate(x[rows]),
                                   estimate(0.5 * (x[rows][1:] + x[rows][:-1])), limit, slack)
    stats["after"] = int(bad.sum())
    stats["unresolved"] = int((bad & is_root & np.repeat(from_root, hc)).sum())
    stats["rays"] = collider.rays - rays0
    points[cv[rows]] = x[rows].astype(np.float32)
    weight[cv[rows]] = w[rows].astype(np.float32)
    return stats
