"""Colliders as the collision pass reads them: a triangle mesh for rays, exact distances and a smooth field.

``Collider`` maps its mesh and every query into a unit box around the mesh first, so float32 (embree, through
embreex) keeps its precision however far from the origin the mesh sits. It answers:
- inside / crossing: embree rays (one along INSIDE_DIRECTION: inside when the first hit is a back face);
- the exact signed distance and closest point: a bounding-volume hierarchy over the triangles (``_bvh_query``);
- the **field** (``Collider.band``, ``_field_at``): a lattice of exact signed distances in a narrow band around the
  surface, once per shape, read through its interpolating quadratic B-spline: C1 in the point (27 coefficients a
  read), its gradient the way out, the exact depth from the hierarchy only farther inside than the band measures.
"""

import numpy as np
from embreex import mesh_construction, rtcore_scene
from numba import get_num_threads, njit, prange, set_num_threads

from .curves import offsets
from .geometry import bounds, normalize

# Fixed, not axis-aligned: rays along it rarely graze the edges of axis-aligned (box) meshes.
INSIDE_DIRECTION = normalize(np.array([0.5377, 0.6229, 0.5681]))
BVH_LEAF = 4  # most triangles in a leaf of a collider's bounding-volume hierarchy
REFIT_GROWTH = 2.0  # a refitted hierarchy whose boxes' summed surface area (against its root's) passes this x its
# origin's is built anew: a query costs about that area, and a skin deformed this far from its first pose is rare
_FAR = 1e30  # "no tfar" in the collider's unit frame, finite in float32
BAND_POINTS = 1 << 23  # most lattice points of a collider's narrow band (32 MB of float32, as much again for its spline)
BAND_PAD = 1.0 / 8.0  # x the band's lattice step: how far its trilinear distances are trusted (a smooth surface's error is far less)
BOUND_BLOCK = 4  # lattice cells a side of a block of the band's coarse lower bounds (Collider.bound)
BOUND_REACH = 4  # blocks: how far the coarse bounds look for the surface (farther reads as this far)
BAND_SLACK = 1e-3  # x the band's lattice step: added to each triangle's reach in the scatter (rounding of its walls)
_SCAN_SLAB = 8  # x-planes of the lattice per task of the band's scan (_band_kernel)
CONE_TOLERANCE = 1e-9  # a unit direction whose dot with a constraint is below this is taken as meeting it (cone reach)
# x the collider's size: the largest residual of a rigid fit (rigid_motion) that still reuses the rest collider, plus
# FLOAT32_ROUNDINGS float32 roundings of the points' largest coordinate. Points stored as float32 carry up to 2^-24
# (6e-8) of their coordinates in rounding, in the rest points and the new ones both; embree's scene is float32 in the
# unit box (6e-8 of the size); the band is trusted to BAND_PAD lattice steps (about 1e-3 of a head's size). A residual
# within both is float noise to all of them, however far from the origin the collider is stored.
RIGID_TOLERANCE = 1e-6
FLOAT32_ROUNDINGS = 4.0 * 2.0 ** -24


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
def _closest_feature(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point to (px, py, pz) on the triangle with corners a, b, c -> (x, y, z, feature), scalars only
    (Ericson, Real-Time Collision Detection 5.1.5); feature says where on the triangle it lies: 0, 1, 2 the corner
    a, b, c; 3, 4, 5 the edge ab, bc, ca; 6 inside the face."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az, 0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz, 1
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz, 3
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz, 2
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz, 5
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + w * (cx - bx), by + w * (cy - by), bz + w * (cz - bz), 4
    total = va + vb + vc
    if total == 0.0:  # degenerate: a point
        return ax, ay, az, 0
    v, w = vb / total, vc / total
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w, 6


@njit(cache=True, nogil=True)
def _closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point to (px, py, pz) on the triangle with corners a, b, c -> (x, y, z) (_closest_feature's point)."""
    x, y, z, _ = _closest_feature(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    return x, y, z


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
def _faces_kernel(vertices, triangles, sign, ends, corners, normals, part_lo, part_hi):
    """A collider's triangles: vertices (V, 3), triangles (T, 3), sign (1, or -1 for the other winding), ends (P + 1,)
    the parts' first triangles -> corners (T, 3, 3), normals (T, 3) the unit normals of (b - a) x (c - a) times sign
    (zero for a degenerate triangle), part_lo, part_hi (P, 3) each part's corners' bounds."""
    T = triangles.shape[0]
    for t in range(T):
        for c in range(3):
            for a in range(3):
                corners[t, c, a] = vertices[triangles[t, c], a]
        ux, uy, uz = (corners[t, 1, 0] - corners[t, 0, 0], corners[t, 1, 1] - corners[t, 0, 1],
                      corners[t, 1, 2] - corners[t, 0, 2])
        vx, vy, vz = (corners[t, 2, 0] - corners[t, 0, 0], corners[t, 2, 1] - corners[t, 0, 1],
                      corners[t, 2, 2] - corners[t, 0, 2])
        x, y, z = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        m = max(np.sqrt(x * x + y * y + z * z), 1e-12)
        normals[t, 0], normals[t, 1], normals[t, 2] = x / m * sign, y / m * sign, z / m * sign
    for p in range(ends.shape[0] - 1):
        for a in range(3):
            lo, hi = np.inf, -np.inf
            for t in range(ends[p], ends[p + 1]):
                for c in range(3):
                    lo, hi = min(lo, corners[t, c, a]), max(hi, corners[t, c, a])
            part_lo[p, a], part_hi[p, a] = lo, hi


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
def _bvh_refit(corners, right, first, count, boxes):
    """A hierarchy's boxes for new triangles: corners (T, 3, 3) in its leaf order, right, first, count as _bvh_build
    gave them -> boxes (M, 6) each node's (lo, hi), children before parents (a node's children come after it)."""
    for node in range(len(right) - 1, -1, -1):
        if count[node] > 0:
            for a in range(3):
                lo, hi = np.inf, -np.inf
                for t in range(first[node], first[node] + count[node]):
                    for c in range(3):
                        lo, hi = min(lo, corners[t, c, a]), max(hi, corners[t, c, a])
                boxes[node, a], boxes[node, 3 + a] = lo, hi
        else:
            for a in range(3):
                boxes[node, a] = min(boxes[node + 1, a], boxes[right[node], a])
                boxes[node, 3 + a] = max(boxes[node + 1, 3 + a], boxes[right[node], 3 + a])


@njit(cache=True, nogil=True)
def _box_area(boxes):
    """A hierarchy's boxes (M, 6) -> their summed surface area over the root's (boxes[0]): about what a query
    through it costs."""
    total = 0.0
    for n in range(boxes.shape[0]):
        x, y, z = boxes[n, 3] - boxes[n, 0], boxes[n, 4] - boxes[n, 1], boxes[n, 5] - boxes[n, 2]
        total += x * y + y * z + z * x
    x, y, z = boxes[0, 3] - boxes[0, 0], boxes[0, 4] - boxes[0, 1], boxes[0, 5] - boxes[0, 2]
    return total / max(x * y + y * z + z * x, 1e-300)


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

@njit(cache=True, nogil=True)
def _extreme_rays(dirs, nd, cand, nc, tol, rays, flat):
    """The candidates cand[:nc] (unit) that lie in the polar cone {m: m . d <= 0 for d in dirs[:nd] (unit)}, within
    tol -> their count, copied to rays with flat[r]: the cone holds the line through it (every dot 0), and is that line
    (dirs positively span the plane across it: _spans); -1 when the cone holds a line but reaches past it. The
    candidates must hold the cone's extreme rays (the crosses of pairs of dirs do)."""
    nv = 0
    for c in range(nc):
        cx, cy, cz = cand[c, 0], cand[c, 1], cand[c, 2]
        ok, line = True, True
        for d in range(nd):
            dot = cx * dirs[d, 0] + cy * dirs[d, 1] + cz * dirs[d, 2]
            if dot > tol:
                ok = False
                break
            if dot < -tol:
                line = False
        if not ok:
            continue
        if line and not _spans(dirs, nd, cx, cy, cz):
            return -1
        rays[nv, 0], rays[nv, 1], rays[nv, 2] = cx, cy, cz
        flat[nv] = line
        nv += 1
    return nv


@njit(cache=True, nogil=True, inline="always")
def _widest(rays, flat, nv, n, tol):
    """The largest sine of the angle between the line n (unit) and a direction of the cone whose extreme rays are
    rays[:nv] (_extreme_rays): 0 when the cone is {0}, 1 when it reaches across the plane of n (or nv is -1)."""
    if nv < 0:
        return 1.0
    worst, lowest, pos, neg, found = 0.0, 2.0, False, False, False
    for r in range(nv):
        dot = rays[r, 0] * n[0] + rays[r, 1] * n[1] + rays[r, 2] * n[2]
        if flat[r]:  # the cone is the line through it
            worst = max(worst, np.sqrt(max(1.0 - dot * dot, 0.0)))
            continue
        found = True
        if dot > tol:
            pos = True
        elif dot < -tol:
            neg = True
        else:
            return 1.0
        lowest = min(lowest, abs(dot))
    if found:
        if pos and neg:
            return 1.0
        worst = max(worst, np.sqrt(max(1.0 - lowest * lowest, 0.0)))
    return worst


@njit(cache=True, nogil=True)
def _spans(dirs, nd, rx, ry, rz):
    """Do dirs[:nd], projected on the plane across (rx, ry, rz) (unit), positively span it? Not when some one of them
    has all the others on one side of its line (then they all lie in a half-plane)."""
    ax, ay, az = (1.0, 0.0, 0.0) if abs(rx) < 0.9 else (0.0, 1.0, 0.0)
    d = ax * rx + ay * ry + az * rz
    ax, ay, az = ax - d * rx, ay - d * ry, az - d * rz
    m = np.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax / m, ay / m, az / m
    bx, by, bz = ry * az - rz * ay, rz * ax - rx * az, rx * ay - ry * ax
    seen = 0
    for i in range(nd):
        ui = dirs[i, 0] * ax + dirs[i, 1] * ay + dirs[i, 2] * az
        vi = dirs[i, 0] * bx + dirs[i, 1] * by + dirs[i, 2] * bz
        li = np.sqrt(ui * ui + vi * vi)
        if li < 1e-9:
            continue
        seen += 1
        left = right = False
        for j in range(nd):
            uj = dirs[j, 0] * ax + dirs[j, 1] * ay + dirs[j, 2] * az
            vj = dirs[j, 0] * bx + dirs[j, 1] * by + dirs[j, 2] * bz
            cross = (ui * vj - vi * uj) / li
            if cross > 1e-9:
                left = True
            elif cross < -1e-9:
                right = True
        if not (left and right):
            return False
    return seen >= 3


@njit(cache=True, nogil=True)
def _fan_rays(vertices, triangles, v, vstart, vtri, vcorner, dirs, other, nd, nxt, cand, tol, rays, flat):
    """_corner_reach_kernel's convex corner: vertex v's edges dirs[:nd] (unit, to the vertices other[:nd]) -> the
    extreme rays of their polar cone in rays (_extreme_rays' count), when its triangles (vstart, vtri, vcorner) close
    one consistently wound fan around it and each one's plane has every edge on one side; else -2 (ask every pair)."""
    nf = vstart[v + 1] - vstart[v]
    if nd != nf or nd < 3:
        return -2
    for e in range(nd):
        nxt[e] = -1
    for q in range(vstart[v], vstart[v + 1]):  # each triangle leads from one edge to the next around the fan
        f, c = vtri[q], vcorner[q]
        a_, b_ = triangles[f, (c + 1) % 3], triangles[f, (c + 2) % 3]
        i = j = -1
        for e in range(nd):
            if other[e] == a_:
                i = e
            if other[e] == b_:
                j = e
        if i < 0 or j < 0 or nxt[i] >= 0:
            return -2
        nxt[i] = j
    e, steps = 0, 0
    while True:  # one cycle through every edge
        e = nxt[e]
        steps += 1
        if e < 0 or steps > nd:
            return -2
        if e == 0:
            break
    if steps != nd:
        return -2
    nc = 0
    for i in range(nd):
        j = nxt[i]
        i0, j0 = min(i, j), max(i, j)  # as _corner_reach_kernel's every pair makes it
        x = dirs[i0, 1] * dirs[j0, 2] - dirs[i0, 2] * dirs[j0, 1]
        y = dirs[i0, 2] * dirs[j0, 0] - dirs[i0, 0] * dirs[j0, 2]
        z = dirs[i0, 0] * dirs[j0, 1] - dirs[i0, 1] * dirs[j0, 0]
        m = np.sqrt(x * x + y * y + z * z)
        if not m > 1e-12:
            return -2
        cand[nc, 0], cand[nc, 1], cand[nc, 2] = x / m, y / m, z / m
        cand[nc + 1, 0], cand[nc + 1, 1], cand[nc + 1, 2] = -x / m, -y / m, -z / m
        nc += 2
    nv = _extreme_rays(dirs, nd, cand, nc, tol, rays, flat)
    if nv != nd:  # some plane has edges on both sides (or every edge on it: the cone holds a line)
        return -2
    for r in range(nv):
        if flat[r]:
            return -2
    # rays[i] is the triangle's from edge i to nxt[i] (one of each pair). Across edge j, between the triangles into
    # and out of it, the directions into no face there are those between their rays, so that its cone lies in the
    # corner's: then in the plane across the edge the rays' angle and the faces' (u, w) add up to pi. Not so where
    # the two fold onto one side of each other (a fin): ask every pair.
    for i in range(nd):
        j = nxt[i]
        k = nxt[j]
        d = dirs[i, 0] * dirs[j, 0] + dirs[i, 1] * dirs[j, 1] + dirs[i, 2] * dirs[j, 2]
        ux, uy, uz = dirs[i, 0] - d * dirs[j, 0], dirs[i, 1] - d * dirs[j, 1], dirs[i, 2] - d * dirs[j, 2]
        d = dirs[k, 0] * dirs[j, 0] + dirs[k, 1] * dirs[j, 1] + dirs[k, 2] * dirs[j, 2]
        wx, wy, wz = dirs[k, 0] - d * dirs[j, 0], dirs[k, 1] - d * dirs[j, 1], dirs[k, 2] - d * dirs[j, 2]
        m = np.sqrt((ux * ux + uy * uy + uz * uz) * (wx * wx + wy * wy + wz * wz))
        if not m > 0.0:
            return -2
        faces = (ux * wx + uy * wy + uz * wz) / m
        if abs(faces + rays[i, 0] * rays[j, 0] + rays[i, 1] * rays[j, 1] + rays[i, 2] * rays[j, 2]) > 0.5:
            return -2
    return nv


@njit(cache=True, nogil=True, parallel=True)
def _corner_reach_kernel(vertices, triangles, normals, sq, vstart, vtri, vcorner, tol, out, convex):
    """out (T, 3): per corner of each triangle, _widest of the corner's polar cone (the directions from the vertex
    along which no edge from it rises: m . e <= 0; its extreme rays among the crosses of two edges) against the
    triangle's normal; 1 next to a degenerate triangle (sq, its normal's squared length, below 1/2).

    A vertex whose triangles close one fan around it, each one's plane with every edge on one side (a convex corner,
    any valence): the edges lie in convex position and are taken in the fan's order, so the cone's extreme rays are
    the crosses of the fan's neighbouring edges, its triangles' (nd candidates, not nd^2), and convex (V,) says so. Any
    other vertex asks every pair."""
    V = vstart.shape[0] - 1
    most = 1
    for v in range(V):
        most = max(most, vstart[v + 1] - vstart[v])
    chunks = min(V, 64)
    for chunk in prange(chunks):
        dirs = np.empty((2 * most, 3))
        other = np.empty(2 * most, dtype=np.int64)
        cand = np.empty((2 * most * (2 * most - 1), 3))
        rays = np.empty((2 * most * (2 * most - 1), 3))
        flat = np.empty(2 * most * (2 * most - 1), dtype=np.bool_)
        nxt = np.empty(2 * most, dtype=np.int64)
        for v in range(chunk * V // chunks, (chunk + 1) * V // chunks):
            nd = 0
            bad = False
            for q in range(vstart[v], vstart[v + 1]):
                f = vtri[q]
                if sq[f] < 0.5:
                    bad = True
                for cc in range(3):
                    o = triangles[f, cc]
                    if o == v:
                        continue
                    dup = False
                    for e in range(nd):
                        if other[e] == o:
                            dup = True
                            break
                    if dup:
                        continue
                    ex = vertices[o, 0] - vertices[v, 0]
                    ey = vertices[o, 1] - vertices[v, 1]
                    ez = vertices[o, 2] - vertices[v, 2]
                    m = np.sqrt(ex * ex + ey * ey + ez * ez)
                    if m == 0.0:
                        bad = True
                        continue
                    dirs[nd, 0], dirs[nd, 1], dirs[nd, 2] = ex / m, ey / m, ez / m
                    other[nd] = o
                    nd += 1
            convex[v] = False
            if bad:
                for q in range(vstart[v], vstart[v + 1]):
                    out[vtri[q], vcorner[q]] = 1.0
                continue
            nv = _fan_rays(vertices, triangles, v, vstart, vtri, vcorner, dirs, other, nd, nxt, cand, tol, rays, flat)
            if nv != -2:
                convex[v] = True
                for q in range(vstart[v], vstart[v + 1]):
                    out[vtri[q], vcorner[q]] = _widest(rays, flat, nv, normals[vtri[q]], tol)
                continue
            nc = 0
            for i in range(nd):
                for j in range(i + 1, nd):
                    x = dirs[i, 1] * dirs[j, 2] - dirs[i, 2] * dirs[j, 1]
                    y = dirs[i, 2] * dirs[j, 0] - dirs[i, 0] * dirs[j, 2]
                    z = dirs[i, 0] * dirs[j, 1] - dirs[i, 1] * dirs[j, 0]
                    m = np.sqrt(x * x + y * y + z * z)
                    if m > 1e-12:
                        cand[nc, 0], cand[nc, 1], cand[nc, 2] = x / m, y / m, z / m
                        cand[nc + 1, 0], cand[nc + 1, 1], cand[nc + 1, 2] = -x / m, -y / m, -z / m
                        nc += 2
            nv = _extreme_rays(dirs, nd, cand, nc, tol, rays, flat)
            for q in range(vstart[v], vstart[v + 1]):
                out[vtri[q], vcorner[q]] = _widest(rays, flat, nv, normals[vtri[q]], tol)


@njit(cache=True, nogil=True, parallel=True)
def _edge_reach_kernel(vertices, triangles, normals, estart, eface, ecorner, tol, corner, convex, out):
    """out (T,): per triangle the largest of corner (T, 3) and, per edge, _widest of the edge's polar cone (across
    the edge, the directions into no face on it) against its normal, at most 1. Edge by edge (estart, eface, ecorner:
    the faces on each edge and the corner it starts at in them): its cone once, read against each of its faces.
    An edge from a convex corner (convex (V,), _corner_reach_kernel) is skipped: the corner's triangles' planes have
    every edge from it on one side, so the edge is convex too and its cone, the directions between its faces'
    normals, lies in the corner's, which reaches as far already."""
    E = estart.shape[0] - 1
    T = triangles.shape[0]
    most = 1
    for e in range(E):
        most = max(most, estart[e + 1] - estart[e])
    edge = np.empty((T, 3))
    chunks = min(E, 64)
    for chunk in prange(chunks):
        dirs = np.empty((most + 2, 3))
        cand = np.empty((2 * most, 3))
        rays = np.empty((2 * most, 3))
        flat = np.empty(2 * most, dtype=np.bool_)
        for e in range(chunk * E // chunks, (chunk + 1) * E // chunks):
            f0, c0 = eface[estart[e]], ecorner[estart[e]]
            v, w = triangles[f0, c0], triangles[f0, (c0 + 1) % 3]
            if convex[v] or convex[w]:
                for q in range(estart[e], estart[e + 1]):
                    edge[eface[q], ecorner[q]] = 0.0
                continue
            ex, ey, ez = (vertices[w, 0] - vertices[v, 0], vertices[w, 1] - vertices[v, 1],
                          vertices[w, 2] - vertices[v, 2])
            m = np.sqrt(ex * ex + ey * ey + ez * ez)
            if m == 0.0:  # a degenerate triangle's: its corners reach 1 already
                for q in range(estart[e], estart[e + 1]):
                    edge[eface[q], ecorner[q]] = 1.0
                continue
            ex, ey, ez = ex / m, ey / m, ez / m
            dirs[0, 0], dirs[0, 1], dirs[0, 2] = ex, ey, ez
            dirs[1, 0], dirs[1, 1], dirs[1, 2] = -ex, -ey, -ez
            nd, nc = 2, 0
            for q in range(estart[e], estart[e + 1]):
                f = eface[q]
                o = triangles[f, (ecorner[q] + 2) % 3]
                if o == v or o == w:
                    continue
                ux, uy, uz = (vertices[o, 0] - vertices[v, 0], vertices[o, 1] - vertices[v, 1],
                              vertices[o, 2] - vertices[v, 2])
                d = ux * ex + uy * ey + uz * ez
                ux, uy, uz = ux - d * ex, uy - d * ey, uz - d * ez
                m = np.sqrt(ux * ux + uy * uy + uz * uz)
                dirs[nd, 0], dirs[nd, 1], dirs[nd, 2] = ux / m, uy / m, uz / m
                nd += 1
                for sg in (1.0, -1.0):
                    for a in range(3):
                        cand[nc, a] = sg * normals[f, a]
                    nc += 1
            nv = _extreme_rays(dirs, nd, cand, nc, tol, rays, flat)
            for q in range(estart[e], estart[e + 1]):
                edge[eface[q], ecorner[q]] = _widest(rays, flat, nv, normals[eface[q]], tol)
    for t in range(T):
        out[t] = min(max(corner[t, 0], corner[t, 1], corner[t, 2], edge[t, 0], edge[t, 1], edge[t, 2]), 1.0)


@njit(cache=True, nogil=True)
def _pseudonormals_kernel(triangles, corners, faces, which, V, edges, verts):
    """The band's pseudonormals (Collider._pseudonormals): triangles (T, 3), corners (T, 3, 3), faces (T, 3) their
    outward unit normals, which (T, 3) their edges ab, bc, ca numbered, V vertices -> edges (T, 3, 3) each edge's
    sum of its faces' normals, verts (T, 3, 3) each corner's sum of its faces' normals weighted by their angles
    there, summed triangle by triangle, corner by corner."""
    T = triangles.shape[0]
    vert = np.zeros((V, 3))
    edge = np.zeros((which.max() + 1, 3))
    u = np.empty((3, 3))
    for f in range(T):
        for a in range(3):  # along ab, bc, ca (zero for a zero edge)
            b = (a + 1) % 3
            dx = corners[f, b, 0] - corners[f, a, 0]
            dy = corners[f, b, 1] - corners[f, a, 1]
            dz = corners[f, b, 2] - corners[f, a, 2]
            m = max(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-12)
            u[a, 0], u[a, 1], u[a, 2] = dx / m, dy / m, dz / m
        for a in range(3):
            p = (a + 2) % 3  # at a: ab against ca reversed
            angle = np.arccos(min(max(-(u[a, 0] * u[p, 0] + u[a, 1] * u[p, 1] + u[a, 2] * u[p, 2]), -1.0), 1.0))
            v, e = triangles[f, a], which[f, a]
            for x in range(3):
                vert[v, x] += angle * faces[f, x]
                edge[e, x] += faces[f, x]
    for f in range(T):
        for a in range(3):
            for x in range(3):
                edges[f, a, x] = edge[which[f, a], x]
                verts[f, a, x] = vert[triangles[f, a], x]


@njit(cache=True, nogil=True, parallel=True)
def _band_kernel(corners, normals, edges, verts, grow, lo, h, nb, dist, tri):
    """Unsigned distances from the lattice lo + h (i, j, k) to the triangles corners (T, 3, 3) (normals (T, 3) their
    unit normals; shorter for degenerate ones), for the lattice points within nb of some triangle -> dist (nx, ny, nz)
    float32 (nb elsewhere), tri (nx, ny, nz) int32 the nearest triangle t, or -2 - t when the point lies behind it
    (-1 where dist is nb).

    Behind is behind the angle-weighted pseudonormal of the feature of t that its closest point lies on (Baerentzen
    & Aanaes 2005; normals the faces', edges (T, 3, 3) the edges ab, bc, ca's: the sum of their faces' normals, verts
    (T, 3, 3) the corners': the sum of their faces' normals weighted by their angles): exact for a closed mesh, the
    side of the skin for an open one.

    A characteristic scan (after Mauch's closest point transform): triangle t visits only its prism, the lattice
    points within nb of its plane that project onto it or within grow[t] of it (_band_grow), one row interval per
    lattice line along the axis nearest its normal (the slab's long way: few rows) from the slab and the three walls.
    A point whose nearest surface point q lies on t is at its distance d along a direction in the polar cone of q's
    feature (the face's normal; across an edge or from a corner, a direction along which no face there comes
    nearer), so it projects within d times the sine of that direction's angle to t's normal of t: inside the prism.
    Every band point is so visited by its nearest triangle, and its value is that triangle's exact distance, as a
    scan of every triangle's whole neighbourhood finds it; a point another triangle visits first keeps the lower of
    the two (of equals, the lower-numbered triangle's). A degenerate triangle visits its box grown by nb. One slab of
    _SCAN_SLAB x-planes per task, visiting the triangles whose box meets it in order: no two tasks write the same
    lattice point."""
    T = corners.shape[0]
    nx, ny, nz = dist.shape
    dims = (nx, ny, nz)
    ih = 1.0 / h
    box = np.empty((T, 2, 3), dtype=np.int64)
    walls = np.empty((T, 3, 4))  # per edge the inward unit normal in the plane and its offset (grown by grow)
    off = np.empty(T)
    row = np.empty(T, dtype=np.int64)  # the axis t's rows run along
    for t in range(T):
        nx_, ny_, nz_ = normals[t, 0], normals[t, 1], normals[t, 2]
        g = grow[t]
        off[t] = nx_ * corners[t, 0, 0] + ny_ * corners[t, 0, 1] + nz_ * corners[t, 0, 2]
        flat = nx_ * nx_ + ny_ * ny_ + nz_ * nz_ < 0.5  # degenerate: no plane
        r = 1
        if not flat:
            r = 0 if abs(nx_) >= max(abs(ny_), abs(nz_)) else 1 if abs(ny_) >= abs(nz_) else 2
        row[t] = r
        for a in range(3):
            mn = min(corners[t, 0, a], corners[t, 1, a], corners[t, 2, a])
            mx = max(corners[t, 0, a], corners[t, 1, a], corners[t, 2, a])
            pad = nb if flat else g * np.sqrt(max(1.0 - normals[t, a] ** 2, 0.0)) + nb * abs(normals[t, a])
            box[t, 0, a] = max(int(np.ceil((mn - pad - lo[a]) * ih)), 0)
            box[t, 1, a] = min(int(np.floor((mx + pad - lo[a]) * ih)), dims[a] - 1)
        for e in range(3):
            a, b, c = e, (e + 1) % 3, (e + 2) % 3
            ex = corners[t, b, 0] - corners[t, a, 0]
            ey = corners[t, b, 1] - corners[t, a, 1]
            ez = corners[t, b, 2] - corners[t, a, 2]
            wx, wy, wz = ny_ * ez - nz_ * ey, nz_ * ex - nx_ * ez, nx_ * ey - ny_ * ex
            m = np.sqrt(wx * wx + wy * wy + wz * wz)
            if flat or m == 0.0:
                walls[t, e, 0] = walls[t, e, 1] = walls[t, e, 2] = 0.0
                walls[t, e, 3] = 1.0
                continue
            wx, wy, wz = wx / m, wy / m, wz / m
            if wx * (corners[t, c, 0] - corners[t, a, 0]) + wy * (corners[t, c, 1] - corners[t, a, 1]) + wz * (
                    corners[t, c, 2] - corners[t, a, 2]) < 0.0:
                wx, wy, wz = -wx, -wy, -wz
            walls[t, e, 0], walls[t, e, 1], walls[t, e, 2] = wx, wy, wz
            walls[t, e, 3] = g - (wx * corners[t, a, 0] + wy * corners[t, a, 1] + wz * corners[t, a, 2])
    # The triangles whose box meets each slab, in order (counted, then placed).
    slabs = (nx + _SCAN_SLAB - 1) // _SCAN_SLAB
    start = np.zeros(slabs + 1, dtype=np.int64)
    for t in range(T):
        if box[t, 0, 0] <= box[t, 1, 0] and box[t, 0, 1] <= box[t, 1, 1] and box[t, 0, 2] <= box[t, 1, 2]:
            for s in range(box[t, 0, 0] // _SCAN_SLAB, box[t, 1, 0] // _SCAN_SLAB + 1):
                start[s + 1] += 1
    for s in range(slabs):
        start[s + 1] += start[s]
    members = np.empty(start[slabs], dtype=np.int64)
    fill = start[:slabs].copy()
    for t in range(T):
        if box[t, 0, 0] <= box[t, 1, 0] and box[t, 0, 1] <= box[t, 1, 1] and box[t, 0, 2] <= box[t, 1, 2]:
            for s in range(box[t, 0, 0] // _SCAN_SLAB, box[t, 1, 0] // _SCAN_SLAB + 1):
                members[fill[s]] = t
                fill[s] += 1
    flat_dist, flat_tri = dist.reshape(-1), tri.reshape(-1)
    strides = (ny * nz, nz, 1)
    for s in prange(slabs):
        x0, x1 = s * _SCAN_SLAB, min((s + 1) * _SCAN_SLAB, nx) - 1
        dist[x0:x1 + 1] = nb
        tri[x0:x1 + 1] = -1
        p = np.empty(3)
        b0, b1 = np.empty(3, dtype=np.int64), np.empty(3, dtype=np.int64)
        for m_ in range(start[s], start[s + 1]):
            t = members[m_]
            r = row[t]
            u, w = (1, 2) if r == 0 else (0, 2) if r == 1 else (0, 1)
            for a in range(3):
                b0[a], b1[a] = box[t, 0, a], box[t, 1, a]
            b0[0], b1[0] = max(b0[0], x0), min(b1[0], x1)
            nr, nu, nw = normals[t, r], normals[t, u], normals[t, w]
            flat = nr * nr + nu * nu + nw * nw < 0.5
            ax, ay, az = corners[t, 0, 0], corners[t, 0, 1], corners[t, 0, 2]
            bx, by, bz = corners[t, 1, 0], corners[t, 1, 1], corners[t, 1, 2]
            cx, cy, cz = corners[t, 2, 0], corners[t, 2, 1], corners[t, 2, 2]
            for iu in range(b0[u], b1[u] + 1):
                p[u] = lo[u] + iu * h
                for iw in range(b0[w], b1[w] + 1):
                    p[w] = lo[w] + iw * h
                    y0, y1 = -np.inf, np.inf
                    # the slab |n . p - off| <= nb, and the three walls w . p + c >= 0: intervals along the row
                    base = nu * p[u] + nw * p[w] - off[t]
                    empty = False
                    if not flat:
                        s0, s1 = (-nb - base) / nr, (nb - base) / nr
                        y0, y1 = max(y0, min(s0, s1)), min(y1, max(s0, s1))
                        for e in range(3):
                            wr = walls[t, e, r]
                            c = walls[t, e, u] * p[u] + walls[t, e, w] * p[w] + walls[t, e, 3]
                            if wr > 1e-12:
                                y0 = max(y0, -c / wr)
                            elif wr < -1e-12:
                                y1 = min(y1, -c / wr)
                            elif c < 0.0:
                                empty = True
                    if empty:
                        continue
                    j0, j1 = b0[r], b1[r]
                    if y0 > -np.inf:
                        j0 = max(j0, int(np.ceil((y0 - lo[r]) * ih)))
                    if y1 < np.inf:
                        j1 = min(j1, int(np.floor((y1 - lo[r]) * ih)))
                    at = iu * strides[u] + iw * strides[w]
                    for j in range(j0, j1 + 1):
                        p[r] = lo[r] + j * h
                        cur = flat_dist[at + j * strides[r]]
                        if abs(base + nr * p[r]) >= cur:
                            continue
                        qx, qy, qz, f = _closest_feature(p[0], p[1], p[2], ax, ay, az, bx, by, bz, cx, cy, cz)
                        d = np.sqrt((qx - p[0]) ** 2 + (qy - p[1]) ** 2 + (qz - p[2]) ** 2)
                        if d < cur:
                            if f == 6:
                                mx, my, mz = normals[t, 0], normals[t, 1], normals[t, 2]
                            elif f >= 3:
                                mx, my, mz = edges[t, f - 3, 0], edges[t, f - 3, 1], edges[t, f - 3, 2]
                            else:
                                mx, my, mz = verts[t, f, 0], verts[t, f, 1], verts[t, f, 2]
                            behind = (p[0] - qx) * mx + (p[1] - qy) * my + (p[2] - qz) * mz < 0.0
                            flat_dist[at + j * strides[r]] = d
                            flat_tri[at + j * strides[r]] = -2 - t if behind else t


@njit(cache=True, nogil=True, parallel=True)
def _band_sign_kernel(lo, h, nb, part_lo, part_hi, tri, dist):
    """The band's sides: dist (nx, ny, nz) float32 unsigned distances and tri their nearest triangles (_band_kernel:
    -2 - t behind t) -> dist the signed distances, in place: negative behind. The others (farther than nb from every
    triangle) take, along their row in z, the side of the band points that bound their run: no point between two
    neighbours is nearer than nb - h to the surface, so for a closed mesh both ends agree and the lattice's edge is
    outside. For an open mesh a run is inside when one of its ends is and the point lies in some part's box (part_lo,
    part_hi (P, 3))."""
    nx, ny, nz = dist.shape
    for i in prange(nx):
        px = lo[0] + i * h
        for j in range(ny):
            py = lo[1] + j * h
            last = 1.0  # the side of the band point before the run: the lattice's edge is outside
            start = 0
            for k in range(nz + 1):
                side = 1.0
                if k < nz:
                    t = tri[i, j, k]
                    if t == -1:
                        continue
                    if t < -1:
                        side = -1.0
                        dist[i, j, k] = -dist[i, j, k]
                if min(last, side) < 0.0:  # the run start .. k - 1 of points the band does not reach
                    for c in range(start, k):
                        pz = lo[2] + c * h
                        for p in range(part_lo.shape[0]):
                            if (part_lo[p, 0] <= px <= part_hi[p, 0] and part_lo[p, 1] <= py <= part_hi[p, 1]
                                    and part_lo[p, 2] <= pz <= part_hi[p, 2]):
                                dist[i, j, c] = -nb
                                break
                last, start = side, k + 1


@njit(cache=True, nogil=True, inline="always")
def _trilinear(grid, lo, ih, px, py, pz, far):
    """grid (nx, ny, nz) values at lo + h (i, j, k), ih = 1 / h, trilinear at (px, py, pz); far outside the
    lattice."""
    nx, ny, nz = grid.shape
    fx, fy, fz = (px - lo[0]) * ih, (py - lo[1]) * ih, (pz - lo[2]) * ih
    if not (0.0 <= fx < nx - 1 and 0.0 <= fy < ny - 1 and 0.0 <= fz < nz - 1):
        return far
    i, j, k = int(fx), int(fy), int(fz)
    x, y, z = fx - i, fy - j, fz - k
    c00 = grid[i, j, k] * (1.0 - x) + grid[i + 1, j, k] * x
    c10 = grid[i, j + 1, k] * (1.0 - x) + grid[i + 1, j + 1, k] * x
    c01 = grid[i, j, k + 1] * (1.0 - x) + grid[i + 1, j, k + 1] * x
    c11 = grid[i, j + 1, k + 1] * (1.0 - x) + grid[i + 1, j + 1, k + 1] * x
    return (c00 * (1.0 - y) + c10 * y) * (1.0 - z) + (c01 * (1.0 - y) + c11 * y) * z


@njit(cache=True, nogil=True, inline="always")
def _estimate(grid, lo, ih, px, py, pz, far, clamp, quick):
    """_trilinear (ih = 1 / h), except that a point whose nearest lattice point reads clamp (as far out as the band
    measures) gets quick, a lower bound of its distance, from that one read."""
    nx, ny, nz = grid.shape
    fx, fy, fz = (px - lo[0]) * ih, (py - lo[1]) * ih, (pz - lo[2]) * ih
    if not (0.0 <= fx < nx - 1 and 0.0 <= fy < ny - 1 and 0.0 <= fz < nz - 1):
        return far
    i, j, k = int(fx), int(fy), int(fz)
    x, y, z = fx - i, fy - j, fz - k
    if grid[i + (x >= 0.5), j + (y >= 0.5), k + (z >= 0.5)] >= clamp:
        return quick
    c00 = grid[i, j, k] * (1.0 - x) + grid[i + 1, j, k] * x
    c10 = grid[i, j + 1, k] * (1.0 - x) + grid[i + 1, j + 1, k] * x
    c01 = grid[i, j, k + 1] * (1.0 - x) + grid[i + 1, j, k + 1] * x
    c11 = grid[i, j + 1, k + 1] * (1.0 - x) + grid[i + 1, j + 1, k + 1] * x
    return (c00 * (1.0 - y) + c10 * y) * (1.0 - z) + (c01 * (1.0 - y) + c11 * y) * z


@njit(cache=True, nogil=True)
def _bound_kernel(grid, h, block, reach, pad, out):
    """The band's coarse lower bounds: grid (nx, ny, nz) the band, block lattice cells a side, reach (in lattice
    blocks) how far the bound looks for the surface, pad -> out (bx, by, bz) float32, per block of block^3 cells (its
    (block + 1)^3 lattice points) the larger of two lower bounds of the distance at its every point: the least of its
    lattice values (no trilinear read in the block is lower) and, where all of them are outside, the distance from
    the block to the nearest block holding a lattice point within sqrt(3) / 2 h of the surface (every surface point
    has one), less that and pad (the band is trusted within pad): so a point far from the surface reads about its
    distance (up to reach blocks), not the band's clamp."""
    nx, ny, nz = grid.shape
    bx, by, bz = out.shape
    near = 0.5 * np.sqrt(3.0) * h
    # The least lattice value and the least |value| of each block, one axis at a time (a block's points along an axis
    # are i block .. (i + 1) block, the last block's up to the lattice's end).
    m1, a1 = np.full((bx, ny, nz), np.inf, dtype=np.float32), np.full((bx, ny, nz), np.inf, dtype=np.float32)
    for i in range(bx):
        for a in range(i * block, min((i + 1) * block, nx - 1) + 1):
            for b in range(ny):
                for c in range(nz):
                    v = grid[a, b, c]
                    m1[i, b, c] = min(m1[i, b, c], v)
                    a1[i, b, c] = min(a1[i, b, c], abs(v))
    m2, a2 = np.full((bx, by, nz), np.inf, dtype=np.float32), np.full((bx, by, nz), np.inf, dtype=np.float32)
    for i in range(bx):
        for j in range(by):
            for b in range(j * block, min((j + 1) * block, ny - 1) + 1):
                for c in range(nz):
                    m2[i, j, c] = min(m2[i, j, c], m1[i, b, c])
                    a2[i, j, c] = min(a2[i, j, c], a1[i, b, c])
    gap = np.empty((bx, by, bz))  # squared blocks to the nearest block holding a lattice point next to the surface
    for i in range(bx):
        for j in range(by):
            for k in range(bz):
                m, least = np.float32(np.inf), np.float32(np.inf)
                for c in range(k * block, min((k + 1) * block, nz - 1) + 1):
                    m, least = min(m, m2[i, j, c]), min(least, a2[i, j, c])
                out[i, j, k] = m
                gap[i, j, k] = 0.0 if least <= near else np.inf
    # Separable: the gap between blocks i and i' along an axis is max(|i - i'| - 1, 0) blocks; squared, summed.
    cap = float(reach * reach)  # farther than reach blocks along an axis: at least that far
    for axis in range(3):
        n = gap.shape[axis]
        line, res = np.empty(n), np.empty(n)
        na, nb_ = (by, bz) if axis == 0 else (bx, bz) if axis == 1 else (bx, by)
        for p in range(na):
            for q in range(nb_):
                for t in range(n):
                    line[t] = gap[t, p, q] if axis == 0 else gap[p, t, q] if axis == 1 else gap[p, q, t]
                for t in range(n):
                    best = cap
                    for d in range(max(-reach, -t), min(reach, n - 1 - t) + 1):
                        g = max(abs(d) - 1, 0)
                        best = min(best, g * g + line[t + d])
                    res[t] = best
                for t in range(n):
                    if axis == 0:
                        gap[t, p, q] = res[t]
                    elif axis == 1:
                        gap[p, t, q] = res[t]
                    else:
                        gap[p, q, t] = res[t]
    size = block * h
    for i in range(bx):
        for j in range(by):
            for k in range(bz):
                if out[i, j, k] > 0.0:
                    out[i, j, k] = max(out[i, j, k], np.sqrt(gap[i, j, k]) * size - near - pad)


@njit(cache=True, nogil=True, inline="always")
def _bound_at(bound, lo, scale, off, px, py, pz):
    """A lower bound of the band's trilinear distance at (px, py, pz) and of the exact one there less BAND_PAD h,
    from one read of the coarse bounds (_bound_kernel; bound, the band's lo, scale = 1 / (block h)); off beyond them
    (the lattice holds the collider's box grown by off: _box_gap is the better bound there)."""
    fx, fy, fz = (px - lo[0]) * scale, (py - lo[1]) * scale, (pz - lo[2]) * scale
    if 0.0 <= fx < bound.shape[0] and 0.0 <= fy < bound.shape[1] and 0.0 <= fz < bound.shape[2]:
        return bound[int(fx), int(fy), int(fz)]
    return off


@njit(cache=True, nogil=True, inline="always")
def _box_gap(box_lo, box_hi, px, py, pz):
    """The distance from (px, py, pz) to the box box_lo .. box_hi (0 inside)."""
    dx = max(box_lo[0] - px, 0.0, px - box_hi[0])
    dy = max(box_lo[1] - py, 0.0, py - box_hi[1])
    dz = max(box_lo[2] - pz, 0.0, pz - box_hi[2])
    return np.sqrt(dx * dx + dy * dy + dz * dz)


_POLE = 2.0 * np.sqrt(2.0) - 3.0  # the quadratic B-spline's interpolating filter has this one pole


@njit(cache=True, nogil=True, inline="always")
def _recursions(line, n, zp, horizon, z):
    """The interpolating quadratic B-spline's causal and anticausal recursions (Unser 1999, mirrored ends) on
    line (n, m) float64 (8 x the values: the basis reads 1/8, 3/4, 1/8 at the lattice points), in place, along its
    first axis, m lines at once; zp (horizon,) the pole's powers."""
    m = line.shape[1]
    if n == 1:
        for c in range(m):
            line[0, c] /= 8.0
        return
    for c in range(m):
        s = line[0, c]
        for k in range(1, horizon):
            s += zp[k] * line[k, c]
        line[0, c] = s
    for k in range(1, n):
        for c in range(m):
            line[k, c] += z * line[k - 1, c]
    end = z / (z * z - 1.0)
    for c in range(m):
        line[n - 1, c] = end * (line[n - 1, c] + z * line[n - 2, c])
    for k in range(n - 2, -1, -1):
        for c in range(m):
            line[k, c] = z * (line[k + 1, c] - line[k, c])


@njit(cache=True, nogil=True, parallel=True)
def _prefilter_kernel(grid, coef):
    """The interpolating quadratic B-spline's coefficients of grid (nx, ny, nz) -> coef (same shape, float32): the
    recursions (_recursions) along x, then y, then z, each pass's result rounded to float32. Along x a task takes one
    y (its (nx, nz) lines side by side), along y and z one x (its (ny, nz) slab, which stays in cache between the
    two)."""
    nx, ny, nz = grid.shape
    z = _POLE
    horizon = 24  # |z|^24 < 1e-18
    zp = np.empty(horizon)
    zk = 1.0
    for k in range(horizon):
        zp[k] = zk
        zk *= z
    for j in prange(ny):
        line = np.empty((nx, nz))
        for i in range(nx):
            for k in range(nz):
                line[i, k] = 8.0 * grid[i, j, k]
        _recursions(line, nx, zp, min(nx, horizon), z)
        for i in range(nx):
            for k in range(nz):
                coef[i, j, k] = line[i, k]
    for i in prange(nx):
        slab = np.empty((ny, nz))
        for j in range(ny):
            for k in range(nz):
                slab[j, k] = 8.0 * coef[i, j, k]
        _recursions(slab, ny, zp, min(ny, horizon), z)
        row = np.empty((nz, 1))
        for j in range(ny):
            for k in range(nz):
                row[k, 0] = 8.0 * np.float32(slab[j, k])
            _recursions(row, nz, zp, min(nz, horizon), z)
            for k in range(nz):
                coef[i, j, k] = row[k, 0]


@njit(cache=True, nogil=True)
def _quadratic(t):
    """The quadratic B-spline's three weights at t in [-1/2, 1/2] from the nearest lattice point and their
    derivatives in t."""
    a, b = 0.5 - t, 0.5 + t
    return (0.5 * a * a, 0.75 - t * t, 0.5 * b * b), (-a, -2.0 * t, b)


@njit(cache=True, nogil=True)
def _deep_at(px, py, pz, v, gx, gy, gz, h, deep, boxes, right, first, count, corners):
    """_field_at's value v and gradient (gx, gy, gz) below deep (farther inside than the band measures) turned, over
    one lattice step h, into the exact depth (the BVH's closest point) and the unit way to that point. Out of line:
    the read's fast path stays small."""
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
    return v, gx, gy, gz


@njit(cache=True, nogil=True)
def _field_at(px, py, pz, grid, coef, lo, h, limit, deep, boxes, right, first, count, corners):
    """The collider's smooth signed distance at (px, py, pz) and its unit gradient, the way out -> (sd, x, y, z);
    (inf, 0, 0, 0) from limit on or off the lattice. The band's interpolating quadratic B-spline (coef, lo, h: C1 in
    the point, 27 coefficients a read; a point whose nearest lattice point of grid reads limit + h or more is farther
    than limit, from that one read); below deep (farther inside than the band measures) the exact depth (_deep_at).
    Not inline="always": numba 0.68's IR inliner, pasting its loops at the push's several call sites, gave a push
    whose later rounds read wrong values in some compile orders; an ordinary call does not."""
    nx, ny, nz = coef.shape
    ih = 1.0 / h
    fx, fy, fz = (px - lo[0]) * ih, (py - lo[1]) * ih, (pz - lo[2]) * ih
    if not (1.0 <= fx < nx - 2 and 1.0 <= fy < ny - 2 and 1.0 <= fz < nz - 2):
        return np.inf, 0.0, 0.0, 0.0
    # Unsigned indices (all >= 1 here): numba then does no negative-index wraparound on each of the 28 reads.
    ix, iy, iz = np.uint64(fx + 0.5), np.uint64(fy + 0.5), np.uint64(fz + 0.5)
    if grid[ix, iy, iz] >= limit + h:  # sqrt(3) / 2 h away, at most
        return np.inf, 0.0, 0.0, 0.0
    wx, dx = _quadratic(fx - ix)
    wy, dy = _quadratic(fy - iy)
    wz, dz = _quadratic(fz - iz)
    v = gx = gy = gz = 0.0
    one = np.uint64(1)
    for a in range(3):  # separable: along z, then y, then x
        vy = gyy = gzy = 0.0
        for b in range(3):
            vz = gzz = 0.0
            for c in range(3):
                k = coef[ix - one + np.uint64(a), iy - one + np.uint64(b), iz - one + np.uint64(c)]
                vz += wz[c] * k
                gzz += dz[c] * k
            vy += wy[b] * vz
            gyy += dy[b] * vz
            gzy += wy[b] * gzz
        v += wx[a] * vy
        gx += dx[a] * vy
        gy += wx[a] * gyy
        gz += wx[a] * gzy
    if v >= limit:
        return np.inf, 0.0, 0.0, 0.0
    if v < deep:
        v, gx, gy, gz = _deep_at(px, py, pz, v, gx, gy, gz, h, deep, boxes, right, first, count, corners)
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

    def __init__(self, vertices, triangles, flip=False, reach=None, parts=None, topology=None):
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if len(self.triangles) == 0:
            raise ValueError("a Collider needs at least one triangle")
        self.flip = bool(flip)
        parts = np.array([len(self.triangles)] if parts is None else parts, dtype=np.int64)
        if parts.sum() != len(self.triangles) or (parts <= 0).any():
            raise ValueError("parts must be positive triangle counts summing to the number of triangles")
        self.parts = parts
        T = len(self.triangles)
        if self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices):
            raise ValueError("triangles must index the vertices")
        self._corners, self._normals = np.empty((T, 3, 3)), np.empty((T, 3))  # outward unit normals
        self.part_lo, self.part_hi = np.empty((len(parts), 3)), np.empty((len(parts), 3))
        _faces_kernel(self.vertices, self.triangles, -1.0 if self.flip else 1.0, offsets(parts), self._corners,
                      self._normals, self.part_lo, self.part_hi)
        self._lo, self._hi = (np.asarray(b, dtype=np.float64) for b in bounds(self.vertices))
        self._centre = 0.5 * (self._lo + self._hi)
        extent = float((self._hi - self._lo).max())
        self._scale = extent if extent > 0 else 1.0
        diagonal = float(np.sqrt(((self._hi - self._lo) ** 2).sum()))
        self._reach_given = reach
        self.reach = diagonal if reach is None else float(reach)
        self._topology = {} if topology is None else topology  # what depends on the triangles alone, built on use
        self.rays = 0  # rays cast so far: a cost counter for callers and stats
        self._scene = None  # the ray-tracing scene, built on the first ray (_tracer)
        self._bvh_tree = None  # built on the first distance query
        self._bvh_origin = None  # the collider whose hierarchy this one refits (deformed)
        self._bands = {}  # reach -> band(reach), built on first use
        self._coefs = {}  # reach -> the band's quadratic B-spline coefficients (field), built on first use
        self._bounds = {}  # reach -> the band's coarse lower bounds (bound), built on first use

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
            return cast, self._tracer().run(self._to_local(origins), dirs, dists=dists, query="OCCLUDED")
        return cast, self._tracer().run(self._to_local(origins), dirs, dists=dists, output=1)

    def _tracer(self):
        """The embree scene of the mesh in its unit box, built on first use (a frame that casts no ray builds none)."""
        if self._scene is None:
            self._scene = rtcore_scene.EmbreeScene(robust=True)
            # Kept as attributes: the scene refers to the mesh's buffers.
            self._local_vertices = self._to_local(self.vertices)
            self._mesh = mesh_construction.TriangleMesh(
                self._scene, self._local_vertices, np.ascontiguousarray(self.triangles, dtype=np.int32))
        return self._scene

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

    bands_built = 0  # narrow bands built by every collider in this process (a cost counter for benchmarks)
    rest = property(lambda self: self, doc="The collider whose frame the collision pass runs in: itself.")
    motion = None  # world -> rest frame: none (Moved colliders carry one)

    def moved(self, vertices):
        """This collider moved to `vertices` (V, 3), when that is a rigid motion of its own (rigid_motion: a fit
        whose residual is within RIGID_TOLERANCE of its size and FLOAT32_ROUNDINGS of its coordinates) -> a Moved
        collider sharing its ray-tracing scene, hierarchy, narrow band and everything built from it (this one itself
        when nothing moved); else None."""
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        if vertices.shape != self.vertices.shape:
            return None
        if np.array_equal(vertices, self.vertices):
            return self
        largest = max(np.abs(vertices).max(), np.abs(self._lo).max(), np.abs(self._hi).max())
        tolerance = RIGID_TOLERANCE * self._scale + FLOAT32_ROUNDINGS * largest
        # A fit within tolerance keeps each vertex's distance to another within two tolerances: a pose (a skin's)
        # that changes one by more is no rigid motion, and no fit is tried (each vertex against the one halfway on).
        span = lambda v: np.sqrt(((v - np.roll(v, len(v) // 2, axis=0)) ** 2).sum(axis=1))  # noqa: E731
        if np.abs(span(vertices) - span(self.vertices)).max() > 2.0 * tolerance + 1e-9 * largest:
            return None
        motion = rigid_motion(vertices, self.vertices, tolerance)
        return None if motion is None else Moved(self, vertices, *motion)

    def deformed(self, vertices):
        """The same mesh (triangles, parts, winding) at new vertices (V, 3): a new collider, sharing what depends on
        the triangles alone (closed(), the pairing of edges and the triangles around each vertex: _topology); its
        hierarchy, when asked for, is the hierarchy of the collider first built for this mesh (this one, or the one
        this one was deformed from) refitted to the new triangles (_bvh_refit), not built anew, unless refitting
        grows its boxes past REFIT_GROWTH (_bvh). Either way a function of the new vertices and the first collider."""
        new = Collider(vertices, self.triangles, self.flip, self._reach_given, self.parts, topology=self._topology)
        new._bvh_origin = self if self._bvh_origin is None else self._bvh_origin
        return new

    def _topology_of(self, key):
        """What depends on the triangles alone, built once per mesh and shared by its deformed colliders: "closed"
        (closed()), "part vertices" (the vertices each part's triangles use: Moved's boxes), "edges" (each triangle's
        edges ab, bc, ca numbered, (T, 3): _pseudonormals), "edge faces" (estart (E + 1,), eface, ecorner (3T,): the
        triangles on each edge and the corner it starts at in them: the edges' cones), "around" (vstart (V + 1,), vtri,
        vcorner (3T,): the triangles at each vertex and its corner in them: the corners' cones)."""
        top = self._topology
        if key not in top:
            t, V = self.triangles, len(self.vertices)
            if key == "closed":
                edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
                fwd = edges[:, 0] * (V + 1) + edges[:, 1]
                back = edges[:, 1] * (V + 1) + edges[:, 0]
                top[key] = bool(len(np.unique(fwd)) == len(fwd) and np.isin(back, fwd).all())
            elif key == "part vertices":
                ends = offsets(self.parts)
                top[key] = [np.unique(t[s:e]) for s, e in zip(ends[:-1], ends[1:])]
            elif key == "edges":
                b = t[:, [1, 2, 0]]
                _, which = np.unique((np.minimum(t, b) * V + np.maximum(t, b)).reshape(-1), return_inverse=True)
                top[key] = which.reshape(-1, 3)
            elif key == "edge faces":
                which = self._topology_of("edges").reshape(-1)
                order = np.argsort(which, kind="stable")
                estart = np.concatenate([[0], np.cumsum(np.bincount(which))])
                top[key] = (estart, order // 3, order % 3)
            else:
                order = np.argsort(t.reshape(-1), kind="stable")
                vstart = np.concatenate([[0], np.cumsum(np.bincount(t.reshape(-1), minlength=V))])
                top[key] = (vstart, order // 3, order % 3)
        return top[key]

    def closed(self):
        """True when every edge is shared by exactly two triangles, once each way (a closed, consistently
        wound surface: what the narrow band's inside-outside fill needs)."""
        return self._topology_of("closed")

    def band(self, reach):
        """The narrow band around the surface, what the collision pass reads distances from: (grid (nx, ny, nz)
        float32 signed distances at lo + h (i, j, k), clamped to +-nb; lo (3,); h; nb), built with no rays
        (_band_kernel, _band_sign_kernel): inside is behind the pseudonormal at the closest point, what ``inside``
        says for a closed mesh and the side of the skin for an open one. h = reach / 2 (coarser if the lattice would pass
        BAND_POINTS points); the lattice covers the bounds grown by nb + h, nb = reach + 3 h, so every point
        within reach + h of the surface reads a trilinear distance from exact values, and one whose nearest
        lattice point is clamped is farther than reach + 2 h. Built on first use per reach."""
        reach = float(reach)
        if reach not in self._bands:
            self._bands[reach] = self._build_band(reach)
            Collider.bands_built += 1
        return self._bands[reach]

    def _build_band(self, reach):
        size = self._hi - self._lo
        h = max(reach, 1e-6 * self._scale) / 2.0
        while np.prod(np.floor((size + 2.0 * (reach + 4.0 * h)) / h) + 2.0) > BAND_POINTS:
            h *= 1.25
        nb = float(np.float32(reach + 3.0 * h))  # as the lattice stores it: a clamped value reads == nb
        lo = self._lo - (nb + h)
        dims = tuple(int(d) for d in np.floor((size + 2.0 * (nb + h)) / h) + 2)
        dist, tri = np.empty(dims, dtype=np.float32), np.empty(dims, dtype=np.int32)
        faces, edges, verts = self._pseudonormals()
        _band_kernel(self._corners, faces, edges, verts, self._band_grow(nb, h), lo, h, nb, dist, tri)
        _band_sign_kernel(lo, h, nb, self.part_lo, self.part_hi, tri, dist)
        return dist, lo, h, nb

    def _band_grow(self, nb, h):
        """(T,) how far past its prism each triangle's scan must look (_band_kernel): nb times the largest sine
        between its normal and a direction of its corners' and edges' polar cones (_corner_reach_kernel,
        _edge_reach_kernel: about the angle to its neighbours on a smooth mesh, 1 at right angles and open edges),
        plus BAND_SLACK h for rounding."""
        vstart, vtri, vcorner = self._topology_of("around")
        faces = self._normals
        corner, spread = np.empty((len(faces), 3)), np.empty(len(faces))
        convex = np.empty(len(self.vertices), dtype=np.bool_)
        _corner_reach_kernel(self.vertices, self.triangles, faces, (faces * faces).sum(axis=1), vstart, vtri, vcorner,
                             CONE_TOLERANCE, corner, convex)
        _edge_reach_kernel(self.vertices, self.triangles, faces, *self._topology_of("edge faces"), CONE_TOLERANCE,
                           corner, convex, spread)
        return nb * spread + BAND_SLACK * h

    def _pseudonormals(self):
        """(faces (T, 3) outward unit normals, edges (T, 3, 3) the edges ab, bc, ca's pseudonormals (the sum of their
        faces' normals), verts (T, 3, 3) the corners' (the sum of their faces' normals weighted by their angles)), for
        the band's sides (_band_sign_kernel)."""
        T = len(self.triangles)
        edges, verts = np.empty((T, 3, 3)), np.empty((T, 3, 3))
        _pseudonormals_kernel(self.triangles, self._corners, self._normals, self._topology_of("edges"),
                              len(self.vertices), edges, verts)
        return self._normals, edges, verts

    def bound(self, reach):
        """The band's coarse lower bounds, what the collision pass's first test reads before the band itself:
        (bound (bx, by, bz) float32, lo, scale, off; box_lo, box_hi) for _bound_at and _box_gap. One value per
        block of BOUND_BLOCK^3 lattice cells, a lower bound of the band's trilinear distance and of the exact distance
        less BAND_PAD h at every point of the block (far from the surface, about the distance to the nearest block the
        band measures); off the lattice at least off = nb + h, and the distance to the collider's box (which holds the
        whole surface). Small (1/64 of the band) so its reads stay in cache; built on first use per reach."""
        reach = float(reach)
        grid, lo, h, nb = self.band(reach)
        if reach not in self._bounds:
            dims = tuple(-(-(n - 1) // BOUND_BLOCK) for n in grid.shape)
            out = np.empty(dims, dtype=np.float32)
            _bound_kernel(grid, h, BOUND_BLOCK, BOUND_REACH, BAND_PAD * h, out)
            self._bounds[reach] = out
        return self._bounds[reach], lo, 1.0 / (BOUND_BLOCK * h), nb + h, self._lo, self._hi

    def field(self, points, reach, limit):
        """The smooth signed distance the collision pass works with, and its way out: points (n, 3), the band's
        reach, limit -> (sd (n,), outward (n, 3) unit), sd inf and zeros where the distance is limit or more
        (_field_at: the band's interpolating quadratic B-spline, C1 in the point, its gradient the way out; the exact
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
            _prefilter_kernel(grid, coef)
            self._coefs[reach] = coef
        boxes, right, first, count, corners, _ = self._bvh()
        return grid, self._coefs[reach], lo, h, float(limit), -reach, boxes, right, first, count, corners

    def _bvh(self):
        """(boxes, right, first, count, corners in leaf order, order): the BVH over the triangles
        (``_bvh_build``; a deformed collider's origin's refitted, ``_bvh_refit``, unless that grows the boxes' summed
        surface area, against the root box's, past REFIT_GROWTH times the origin's), built on first use."""
        if self._bvh_tree is None:
            tree = None
            if self._bvh_origin is not None:
                rest = self._bvh_origin._bvh()
                right, first, count, order = rest[1], rest[2], rest[3], rest[5]
                leaves = np.ascontiguousarray(self._corners[order])
                boxes = np.empty((len(right), 6))
                _bvh_refit(leaves, right, first, count, boxes)
                if _box_area(boxes) <= REFIT_GROWTH * _box_area(rest[0]):
                    tree = (boxes, right, first, count, leaves, order)
            if tree is None:
                order, boxes, right, first, count = _bvh_build(self._corners, BVH_LEAF)
                tree = (boxes, right, first, count, np.ascontiguousarray(self._corners[order]), order)
            self._bvh_tree = tree
        return self._bvh_tree

    def closest(self, points):
        """points (n, 3) -> (distance (n,) float64, closest point (n, 3) float64, triangle (n,) int64).

        The exact closest point on the mesh and its triangle (compiled, through the bounding-volume hierarchy).
        The pass itself asks signed_distance and the field; this is what the tests check the hierarchy against
        (the triangle it names, the unsigned distance with no inside ray)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        dist, closest, tri = np.empty(n), np.empty((n, 3)), np.empty(n, dtype=np.int64)
        if n:
            _closest_kernel(points, np.inf, *self._bvh(), dist, closest, tri)
        return dist, closest, tri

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


# --------------------------------------------------------------------------- a collider moved rigidly

def rigid_motion(points, rest, tolerance):
    """points (V, 3), rest (V, 3) float64 -> (R (3, 3), t (3,)) the proper rigid motion that takes points to rest
    (R p + t; the Kabsch fit: least squares, no reflection), or None when some point lands farther than tolerance
    from its rest point."""
    cp, cr = points.mean(axis=0), rest.mean(axis=0)
    u, _, vt = np.linalg.svd((points - cp).T @ (rest - cr))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = cr - R @ cp
    if np.sqrt(((points @ R.T + t - rest) ** 2).sum(axis=1)).max(initial=0.0) > tolerance:
        return None
    return R, t


@njit(cache=True, nogil=True)
def _move(R, t, x, y, z, back):
    """One point (x, y, z) float64 -> R p + t, or R^T (p - t) when back (float64)."""
    if back:
        x, y, z = x - t[0], y - t[1], z - t[2]
        return (R[0, 0] * x + R[1, 0] * y + R[2, 0] * z, R[0, 1] * x + R[1, 1] * y + R[2, 1] * z,
                R[0, 2] * x + R[1, 2] * y + R[2, 2] * z)
    return (R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0], R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1],
            R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2])


@njit(cache=True, nogil=True)
def _rigid(p, R, t, back):
    """p (m, 3) float64 -> (m, 3) float64: R p + t, or R^T (p - t) when back (_move)."""
    out = np.empty((p.shape[0], 3))
    for q in range(p.shape[0]):
        out[q, 0], out[q, 1], out[q, 2] = _move(R, t, p[q, 0], p[q, 1], p[q, 2], back)
    return out


def motion_args(motion):
    """motion (R, t) or None -> (rigid, R (3, 3), t (3,)) float64 as compiled passes take it (_move: rigid False for
    none)."""
    if motion is None:
        return False, np.eye(3), np.zeros(3)
    return True, np.ascontiguousarray(motion[0], dtype=np.float64), np.ascontiguousarray(motion[1], dtype=np.float64)


def to_rest(points, motion):
    """points (n, 3) -> float64 points in the rest frame of motion (R, t): R p + t (a copy; motion None: none)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return points.copy() if motion is None else _rigid(points, *motion, False)


def from_rest(points, motion):
    """to_rest undone: rest-frame points (n, 3) -> R^T (p - t) (float64)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return points.copy() if motion is None else _rigid(points, *motion, True)


class Moved:
    """A Collider moved rigidly (Collider.moved): its rest collider ``rest`` and ``motion`` = (R, t), world -> rest
    (a world point p is the rest point R p + t).

    Nothing is rebuilt: every world-space question (inside, crossing, signed_distance, closest, field, within) is
    asked of the rest collider at R p + t and its closest points and directions are turned back. The collision pass
    runs in the rest frame itself (kernels.collision.resolve_into moves its CVs there and back), so it reads the rest
    collider's band, coarse bounds, field and hierarchy as they are: a moved collider's results are the rigid motion
    of the rest one's. It has no band of its own (band, bound, field_args are the rest's, in the rest frame)."""

    def __init__(self, rest, vertices, R, t):
        self.rest, self.motion = rest, (R, t)
        self.vertices, self.triangles, self.parts = vertices, rest.triangles, rest.parts
        self.flip, self.reach, self._scale = rest.flip, rest.reach, rest._scale
        used = rest._topology_of("part vertices")
        self.part_lo = np.stack([vertices[v].min(axis=0) for v in used])
        self.part_hi = np.stack([vertices[v].max(axis=0) for v in used])
        self._lo, self._hi = self.part_lo.min(axis=0), self.part_hi.max(axis=0)

    @property
    def rays(self):
        """Rays cast so far, by the rest collider's scene."""
        return self.rest.rays

    @property
    def bounds(self):
        """(lo (3,), hi (3,)) float64 world-space bounds of the mesh (all parts)."""
        return self._lo.copy(), self._hi.copy()

    def moved(self, vertices):
        """The rest collider moved to `vertices` (Collider.moved: the fit is always to the rest, so no error builds
        up from frame to frame)."""
        return self.rest.moved(vertices)

    def closed(self):
        return self.rest.closed()

    def _turned(self, directions):
        return np.asarray(directions, dtype=np.float64) @ self.motion[0]

    def _back(self, points, keep):
        """Rest-frame points (n, 3) -> world, zeros where keep is False (what the rest collider left unmeasured)."""
        return np.where(keep[:, None], from_rest(points, self.motion), 0.0)

    def inside(self, points):
        return self.rest.inside(to_rest(points, self.motion))

    def crossing(self, a, b):
        return self.rest.crossing(to_rest(a, self.motion), to_rest(b, self.motion))

    def within(self, points, offset):
        return self.rest.within(to_rest(points, self.motion), offset)

    def closest(self, points):
        dist, closest, tri = self.rest.closest(to_rest(points, self.motion))
        return dist, from_rest(closest, self.motion), tri

    def signed_distance(self, points, limit=np.inf):
        sd, closest, outward = self.rest.signed_distance(to_rest(points, self.motion), limit)
        return sd, self._back(closest, np.isfinite(sd)), self._turned(outward)

    def field(self, points, reach, limit):
        sd, outward = self.rest.field(to_rest(points, self.motion), reach, limit)
        return sd, self._turned(outward)
