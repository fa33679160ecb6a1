"""Collision resolution: move render CVs out of colliders, easing in and out over a band of clearance.

Each render CV near a collider, each segment midpoint and (on long segments) quarter point,
gets a **target clearance** from its signed distance ``d`` to the surface (negative inside):
``d`` itself from ``offset + band`` on, eased below it (``clearance_target``: C1 in ``d``, never
below ``offset + band / 4``). What falls short is moved, in order:

1. toward the hair's **guides**, dominant first, then the other two by barycentric weight, each
   from where the last left the hair: per sample the blend two straight-line steps give
   (``_approach``), scaled by the way's efficiency (clearance gained per unit of travel); per
   hair the share its predecessors left times a smooth product of how clear its carries are;
   spread along the hair by a smooth max faded both ways over ``falloff``;
2. out along the **surface** by the eased fix of where the blended hair now is, in a few rounds.

No step is a choice or a loop until something holds, so the fix is a smooth function of this
frame's geometry (C1 where the distance to the surface is); roots never move.

Ray casting is embree (through embreex), in float32: each ``Collider`` maps its mesh and every
query into a unit box around the mesh first, so float32 keeps its precision however far from
the origin the mesh sits. Closest points and bound checks are compiled (numba). Curves are flat,
as USD stores them: ``points (N, 3)`` with ``counts (H,)`` CVs per hair.
"""

import numpy as np
from embreex import mesh_construction, rtcore_scene
from numba import njit, prange
from scipy.spatial import cKDTree

from .binding import CANDIDATES, centroid_tree
from .curves import offsets
from .geometry import bounds, normalize

# Fixed, not axis-aligned: rays along it rarely graze the edges of axis-aligned (box) meshes.
INSIDE_DIRECTION = normalize(np.array([0.5377, 0.6229, 0.5681]))
EASE_FLOOR = -0.5  # the eased target is constant below offset + EASE_FLOOR * band (at offset + band / 4)
GUIDE_EASE = 0.25  # x band: how far a guide's carry must clear a target for the guide to take it fully
SMOOTH_MAX_P = 8  # p of the p-norm that stands in for a max (which would kink where its argument changes)
EFFICIENCY = 0.5  # a way to a carry that gains clearance at this fraction of its length (or more) is used fully
APPROACH_STEPS = 2  # forward straight-line steps of a guide blend toward its target clearance
SATURATE = 0.2  # blends reach 1 over this much beyond it, smoothly
MIN_BAND = 1e-3  # x the collider's size: the band used when none is given
SETTLED = 1e-2  # x the guide ease: a later round's push this small counts as none
KNEE = 1.0  # x the guide ease: where a quantity is capped or clipped at zero, it is rounded off over this
GRID_ENTRIES = 4e6  # most (triangle, cell) pairs a distance grid may list
_FAR = 1e30  # "no tfar" in the collider's unit frame, finite in float32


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
def _closest_on_triangle(px, py, pz, corners, t):
    """Closest point to (px, py, pz) on triangle corners[t] (corners (T, 3, 3)) -> (x, y, z), scalars only
    (Ericson, Real-Time Collision Detection 5.1.5)."""
    ax, ay, az = corners[t, 0, 0], corners[t, 0, 1], corners[t, 0, 2]
    abx, aby, abz = corners[t, 1, 0] - ax, corners[t, 1, 1] - ay, corners[t, 1, 2] - az
    acx, acy, acz = corners[t, 2, 0] - ax, corners[t, 2, 1] - ay, corners[t, 2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - corners[t, 1, 0], py - corners[t, 1, 1], pz - corners[t, 1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return corners[t, 1, 0], corners[t, 1, 1], corners[t, 1, 2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - corners[t, 2, 0], py - corners[t, 2, 1], pz - corners[t, 2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return corners[t, 2, 0], corners[t, 2, 1], corners[t, 2, 2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (corners[t, 1, 0] + w * (corners[t, 2, 0] - corners[t, 1, 0]), corners[t, 1, 1] + w * (corners[t, 2, 1] - corners[t, 1, 1]),
                corners[t, 1, 2] + w * (corners[t, 2, 2] - corners[t, 1, 2]))
    total = va + vb + vc
    if total == 0.0:  # degenerate: a point
        return ax, ay, az
    v, w = vb / total, vc / total
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@njit(cache=True, nogil=True)
def _closest_kernel(points, corners, cand, dist, closest, tri):
    """points (n, 3), corners (T, 3, 3), cand (n, k) candidate triangles -> dist (n,), closest (n, 3), tri (n,)."""
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        best, bt = np.inf, -1
        bx = by = bz = 0.0
        for j in range(cand.shape[1]):
            t = cand[i, j]
            if t < 0 or t >= corners.shape[0]:
                continue
            qx, qy, qz = _closest_on_triangle(px, py, pz, corners, t)
            d = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
            if d < best:
                best, bt, bx, by, bz = d, t, qx, qy, qz
        dist[i] = np.sqrt(best)
        closest[i, 0], closest[i, 1], closest[i, 2] = bx, by, bz
        tri[i] = bt


@njit(cache=True, nogil=True)
def _grid_count(lo_cells, hi_cells, dims, counts):
    """Per cell, how many triangles' grown boxes (cell ranges lo_cells..hi_cells (T, 3)) cover it."""
    for t in range(lo_cells.shape[0]):
        for i in range(lo_cells[t, 0], hi_cells[t, 0] + 1):
            for j in range(lo_cells[t, 1], hi_cells[t, 1] + 1):
                for k in range(lo_cells[t, 2], hi_cells[t, 2] + 1):
                    counts[(i * dims[1] + j) * dims[2] + k + 1] += 1


@njit(cache=True, nogil=True)
def _grid_fill(lo_cells, hi_cells, dims, starts, fill, items):
    for t in range(lo_cells.shape[0]):
        for i in range(lo_cells[t, 0], hi_cells[t, 0] + 1):
            for j in range(lo_cells[t, 1], hi_cells[t, 1] + 1):
                for k in range(lo_cells[t, 2], hi_cells[t, 2] + 1):
                    c = (i * dims[1] + j) * dims[2] + k
                    items[starts[c] + fill[c]] = t
                    fill[c] += 1


@njit(cache=True, nogil=True, parallel=True)
def _grid_closest(points, corners, spheres, origin, cell, dims, starts, items, bound, limit, dist, closest, tri):
    """Closest points within limit through the grid: points outside it, or farther than limit from
    every triangle listed in their cell, get dist inf and tri -1. spheres (T, 4): each triangle's
    bounding sphere (centre, radius), to skip triangles that cannot be closer than the best so far;
    bound (entries,): per listed triangle a lower bound of its distance from any point of the cell,
    ascending within each cell."""
    for n in prange(points.shape[0]):
        px, py, pz = points[n, 0], points[n, 1], points[n, 2]
        dist[n], tri[n] = np.inf, -1
        i = int(np.floor((px - origin[0]) / cell))
        j = int(np.floor((py - origin[1]) / cell))
        k = int(np.floor((pz - origin[2]) / cell))
        if i < 0 or j < 0 or k < 0 or i >= dims[0] or j >= dims[1] or k >= dims[2]:
            continue
        c = (i * dims[1] + j) * dims[2] + k
        best, reach, bt = limit * limit, limit, -1
        bx = by = bz = 0.0
        for m in range(starts[c], starts[c + 1]):  # the centroids are on their triangles: a first bound
            if bound[m] >= reach:
                break
            t = items[m]
            d = np.sqrt((px - spheres[t, 0]) ** 2 + (py - spheres[t, 1]) ** 2 + (pz - spheres[t, 2]) ** 2)
            reach = min(reach, d)
        reach = min(reach * (1.0 + 1e-9), limit)
        for m in range(starts[c], starts[c + 1]):
            if bound[m] >= reach:
                break
            t = items[m]
            sx, sy, sz = px - spheres[t, 0], py - spheres[t, 1], pz - spheres[t, 2]
            r = reach + spheres[t, 3]
            if sx * sx + sy * sy + sz * sz >= r * r:
                continue
            qx, qy, qz = _closest_on_triangle(px, py, pz, corners, t)
            d = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
            if d < best:
                best, bt, bx, by, bz = d, t, qx, qy, qz
                reach = np.sqrt(d)
        if bt >= 0:
            dist[n] = np.sqrt(best)
            closest[n, 0], closest[n, 1], closest[n, 2] = bx, by, bz
            tri[n] = bt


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
        centres = corners.mean(axis=1)
        self._spheres = np.ascontiguousarray(np.column_stack(
            [centres, np.sqrt(((corners - centres[:, None]) ** 2).sum(axis=2)).max(axis=1) * (1 + 1e-9)]))
        face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        self._normals = normalize(face) * (-1.0 if self.flip else 1.0)  # outward
        edges = corners - np.roll(corners, 1, axis=1)
        # Any surface point lies within the longest edge of some vertex: a safe search radius.
        self._edge = float(np.sqrt((edges ** 2).sum(axis=2)).max(initial=0.0))
        self._vertex_tree = cKDTree(self.vertices)
        self._centroid_tree = None  # built on the first distance query
        self._vertex_normals = None  # built on the first signed distance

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

    def first_hits(self, origins, dirs, tfar):
        """First surface hit along each ray within tfar.

        origins (n, 3), dirs (n, 3) unit, tfar (n,) or scalar world units (inf: unbounded)
        -> (hit (n,) bool, t (n,) float64 world distance (inf where no hit),
            normal (n, 3) float64 unit geometric normal, outward for the winding convention).
        """
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        n = len(origins)
        hit = np.zeros(n, dtype=bool)
        t = np.full(n, np.inf)
        normal = np.zeros((n, 3))
        cast, out = self._cast(origins, dirs, tfar, "INTERSECT")
        h = out["geomID"] >= 0
        rows = np.flatnonzero(cast)[h]
        hit[rows] = True
        t[rows] = out["tfar"][h].astype(np.float64) * self._scale
        normal[rows] = normalize(out["Ng"][h].astype(np.float64)) * (-1.0 if self.flip else 1.0)
        return hit, t, normal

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

    def closest(self, points):
        """points (n, 3) -> (distance (n,) float64, closest point (n, 3) float64, triangle (n,) int64).

        The closest point over the CANDIDATES triangles with the nearest centroids (compiled)."""
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        dist, closest, tri = np.full(n, np.inf), np.zeros((n, 3)), np.full(n, -1, dtype=np.int64)
        if n == 0:
            return dist, closest, tri
        if self._centroid_tree is None:
            self._centroid_tree = centroid_tree(self.vertices, self.triangles)
        k = min(CANDIDATES, len(self.triangles))
        _, cand = self._centroid_tree.query(points, k=k)
        _closest_kernel(points, self._corners, np.ascontiguousarray(cand.reshape(n, k), dtype=np.int64),
                        dist, closest, tri)
        return dist, closest, tri

    def _grid_for(self, limit):
        """A uniform grid listing, per cell, the triangles within `limit` of it (built once per limit).

        Cells are as small as GRID_ENTRIES (triangle-cell pairs) allows, down to limit / 2: a query
        looks at its own cell's list only."""
        if getattr(self, "_grid_limit", None) == limit:
            return self._grid
        tlo = self._corners.min(axis=1) - limit
        thi = self._corners.max(axis=1) + limit
        span = thi - tlo
        cell = max(0.5 * limit, 1e-9 * self._scale)
        while np.prod(span / cell + 1.0, axis=1).sum() > GRID_ENTRIES:
            cell *= 1.5
        origin = self._lo - limit - cell
        dims = (np.floor((self._hi + limit + cell - origin) / cell).astype(np.int64) + 1)
        if np.prod(dims.astype(np.float64)) > 8e6:  # too fine for this mesh: no grid
            self._grid_limit, self._grid = limit, None
            return None
        lo_cells = np.floor((tlo - origin) / cell).astype(np.int64)
        hi_cells = np.floor((thi - origin) / cell).astype(np.int64)
        counts = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
        _grid_count(lo_cells, hi_cells, dims, counts)
        starts = np.cumsum(counts)
        items = np.empty(int(starts[-1]), dtype=np.int32)
        _grid_fill(lo_cells, hi_cells, dims, starts, np.zeros(len(starts) - 1, dtype=np.int64), items)
        # Each cell's triangles nearest first (by a lower bound of their distance from the cell), so
        # that a query can stop at the first one that cannot beat its best.
        cell_of = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
        ijk = np.stack(np.unravel_index(cell_of, tuple(dims)), axis=1)
        centre = origin + (ijk + 0.5) * cell
        near_bound = (np.sqrt(((self._spheres[items, :3] - centre) ** 2).sum(axis=1)) - self._spheres[items, 3]
                      - 0.5 * np.sqrt(3.0) * cell)
        order = np.lexsort((near_bound, cell_of))
        items, near_bound = items[order], near_bound[order]
        self._grid_limit, self._grid = limit, (origin, float(cell), dims, starts, items, near_bound)
        return self._grid

    def distance(self, points):
        """points (n, 3) -> (n,) float64 distance to the surface (closest point on the mesh)."""
        return self.closest(points)[0]

    def signed_distance(self, points, limit=np.inf):
        """Signed distance to the surface, with the closest point and the outward direction there.

        points (n, 3), limit float -> (sd (n,) float64, negative inside; closest (n, 3) float64;
        outward (n, 3) float64 unit: from the closest point away from the inside). Points outside
        that are provably farther than limit (beyond every part's bounds grown by limit, or farther
        than limit + the longest edge from every vertex) get sd = inf and zeros, unmeasured.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(points)
        sd, closest, outward = np.full(n, np.inf), np.zeros((n, 3)), np.zeros((n, 3))
        ins = self.inside(points)
        grid = self._grid_for(float(limit)) if np.isfinite(limit) and limit > 0 else None
        if grid is not None:  # outside points: the grid's triangles within limit (compiled)
            rows = np.flatnonzero(~ins & self._in_box(points, limit))
            dist, cp, tri = np.full(len(rows), np.inf), np.zeros((len(rows), 3)), np.full(len(rows), -1)
            if len(rows):
                _grid_closest(np.ascontiguousarray(points[rows]), self._corners, self._spheres, grid[0], grid[1], grid[2], grid[3],
                              grid[4], grid[5], float(limit), dist, cp, tri)
            hit = tri >= 0
            inner = np.flatnonzero(ins)
            d_in, cp_in, tri_in = self.closest(points[inner])
            rows = np.concatenate([rows[hit], inner])
            dist, cp, tri = (np.concatenate([dist[hit], d_in]), np.concatenate([cp[hit], cp_in]),
                             np.concatenate([tri[hit], tri_in]))
        elif np.isfinite(limit):
            rows = np.flatnonzero(ins | self._in_box(points, limit))
            out = ~ins[rows]
            if out.any():
                near_vertex, _ = self._vertex_tree.query(points[rows[out]], distance_upper_bound=limit + self._edge)
                keep = np.ones(len(rows), dtype=bool)
                keep[out] = np.isfinite(near_vertex)
                rows = rows[keep]
            dist, cp, tri = self.closest(points[rows])
        else:
            rows = np.arange(n)
            dist, cp, tri = self.closest(points[rows])
        if len(rows) == 0:
            return sd, closest, outward
        inside = ins[rows]
        away = points[rows] - cp
        length = np.sqrt((away * away).sum(axis=1))
        # One ray can take a point just outside for inside where it grazes an edge: a point whose
        # closest point lies inside a facet, on that facet's outer side, is outside whatever the ray says.
        facing = (away * self._normals[tri]).sum(axis=1)
        inside &= ~(facing > 0.999 * length)
        # Outward: the surface's smooth (vertex-interpolated) normal at the closest point on and inside
        # the surface, turning to the direction away from the closest point over the first longest edge
        # outside it. Inside, and on, a faceted surface the closest point jumps between facets, which
        # would kink a push along the facet normals.
        smooth = self._smooth_normal(cp, tri)
        turn = _smoothstep(np.where(inside, 0.0, length / max(self._edge, 1e-12 * self._scale)))[:, None]
        direction = normalize((1.0 - turn) * smooth + turn * away / np.maximum(length, 1e-300)[:, None])
        sd[rows] = np.where(inside, -np.maximum(dist, 1e-12 * self._scale), dist)
        closest[rows], outward[rows] = cp, direction
        if np.isfinite(limit):
            far = ~inside & (dist >= limit)
            sd[rows[far]] = np.inf
        return sd, closest, outward

    def _smooth_normal(self, points, tri):
        """points (n, 3) on triangles tri (n,) -> (n, 3) unit outward normals interpolated from the
        vertex normals (area-weighted face normals) by the points' barycentric coordinates."""
        if self._vertex_normals is None:
            face = np.cross(self._corners[:, 1] - self._corners[:, 0], self._corners[:, 2] - self._corners[:, 0])
            face *= -1.0 if self.flip else 1.0
            idx = self.triangles.ravel()
            self._vertex_normals = normalize(np.stack(
                [np.bincount(idx, weights=np.repeat(face[:, k], 3), minlength=len(self.vertices)) for k in range(3)],
                axis=1))
        a = self._corners[tri, 0]
        e1, e2, d = self._corners[tri, 1] - a, self._corners[tri, 2] - a, points - a
        d11, d12, d22 = (e1 * e1).sum(axis=1), (e1 * e2).sum(axis=1), (e2 * e2).sum(axis=1)
        p1, p2 = (d * e1).sum(axis=1), (d * e2).sum(axis=1)
        det = np.maximum(d11 * d22 - d12 * d12, 1e-300)
        v = np.clip((d22 * p1 - d12 * p2) / det, 0.0, 1.0)
        w = np.clip((d11 * p2 - d12 * p1) / det, 0.0, 1.0 - v)
        vn = self._vertex_normals[self.triangles[tri]]  # (n, 3 corners, 3)
        n = (1.0 - v - w)[:, None] * vn[:, 0] + v[:, None] * vn[:, 1] + w[:, None] * vn[:, 2]
        return np.where((np.abs(n).sum(axis=1) > 0)[:, None], normalize(n), self._normals[tri])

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


def _ranges(starts, counts):
    """starts (h,), counts (h,) -> flat indices of all CVs of those hairs, hair by hair."""
    counts = np.asarray(counts, dtype=np.int64)
    first = np.cumsum(counts) - counts
    return np.repeat(np.asarray(starts, dtype=np.int64) - first, counts) + np.arange(counts.sum())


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

    With t = (sd - offset) / band: sd itself for t >= 1 (no fix), offset + band / 4 for
    t <= EASE_FLOOR, and in between the quadratic that joins them with matching slopes, so the
    target and the fix (target - sd) are C1 in sd: the fix starts at zero with zero slope before
    contact and grows smoothly. band 0: max(sd, offset) (a kink at contact). sd inf (unmeasured,
    far): inf.
    """
    sd = np.asarray(sd, dtype=np.float64)
    if not band > 0:
        return np.maximum(sd, offset)
    t = (sd - offset) / band
    tc = np.clip(t, EASE_FLOOR, 1.0)
    return np.where(t >= 1.0, sd, offset + band * (tc + (1.0 - tc) ** 2 / (2.0 * (1.0 - EASE_FLOOR))))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _softmin(a, b, k):
    """a, b (n,), k >= 0 -> (n,) min(a, b) rounded off over k (C1; never above the min)."""
    if not k > 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k / 4.0


def _ramp(x, k):
    """x (n,), k > 0 -> (n,) max(x, 0) rounded off over [0, 2k] (C1): 0 up to 0, x^2 / 4k, then x - k."""
    return np.where(x <= 0.0, 0.0, np.where(x < 2.0 * k, x * x / (4.0 * k), x - k))


def _capped(sd, limit, k):
    """sd (n,) signed distances measured up to limit (inf beyond) -> (n,) min(sd, limit - k) rounded
    off over +-k (C1): the same value for every point at or beyond limit."""
    return _softmin(sd, limit - k, k)


def _saturate(x):
    """x (n,) >= 0 -> (n,) min(x, 1) rounded off over +-SATURATE (C1, 0 at 0, 1 from 1 + SATURATE on)."""
    return _softmin(x, 1.0, SATURATE)


def _approach(collider, a, g, s, sd_a, sg, limit, knee, eased, steps=APPROACH_STEPS):
    """How far to blend each point toward its carry to reach clearance s.

    a, g (m, 3) the points and their carries, s (m,) targets, sd_a, sg (m,) their clearances
    (capped by _capped(., limit, knee)), eased: s - sd_a is already C1 where it reaches 0 (else
    every step's shortfall is rounded off over the knee) -> (m,) float64 blend c in [0, 1] of
    a + c (g - a). Forward steps from c = 0, each taking the straight-line estimate from where the last one left (the first is the
    straight-line estimate from a), never stepping back: the blend grows from zero with the fix
    and is continuous in every input, where a root solve would jump across a dip in the way.
    """
    c = np.zeros(len(s))
    now = np.asarray(sd_a, dtype=np.float64)
    d = g - a
    for step in range(steps):
        if step:
            now = _capped(collider.signed_distance(a + c[:, None] * d, limit)[0], limit, knee)
        need = np.maximum(s - now, 0.0) if eased and not step else _ramp(s - now, knee)
        c += (1.0 - c) * _saturate(need / np.maximum(sg - now, 1e-300))
    return np.minimum(c, 1.0)


@njit(cache=True, nogil=True, parallel=True)
def _spread_kernel(sources, u, travel, starts, counts, falloff, p, out):
    """Smooth spread along hairs; see _spread. sources, u, travel (n,) float64, starts/counts (h,) -> out (n,)."""
    for h in prange(len(counts)):
        s, k = starts[h], counts[h]
        for j in range(k):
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
                            # No farther than the source itself moves: min(1, ratio), rounded off over
                            # +-SATURATE (C1) as _saturate does.
                            r = 1.0
                            if len(travel):
                                r = travel[s + i] / travel[s + j] if travel[s + j] > 0.0 else 2.0
                                g = max(SATURATE - abs(r - 1.0), 0.0) / SATURATE
                                r = min(r, 1.0) - g * g * SATURATE / 4.0
                            total += (t * r * (1.0 - x * x * (3.0 - 2.0 * x))) ** p
                        i += step
            out[s + j] = total ** (1.0 / p)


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


class _Hairs:
    """The near hairs' CVs and their samples: every CV, the midpoint of every segment, and on long
    segments the points at a quarter and three quarters of the way.

    counts (h,), x (n, 3) the CVs -> first (h,), is_root (n,), and per sample (m,): `ends` (2, m)
    the CVs it lies between (the same CV twice for a CV sample), `t` (m,) how far from the first,
    `weight` (m,) in [0, 1] how much its fix counts (quarter points fade in as their segment grows
    from `long` to twice that, so that none appears with a fix), `hair` (m,), `root` (m,) a root CV.
    """

    def __init__(self, counts, x, long):
        self.counts = counts
        self.n = n = int(counts.sum())
        self.first = np.cumsum(counts) - counts
        self.hair_of = np.repeat(np.arange(len(counts)), counts)
        self.is_root = np.zeros(n, dtype=bool)
        self.is_root[self.first] = True
        last = np.zeros(n, dtype=bool)
        last[self.first + counts - 1] = True
        mids = np.flatnonzero(~last)
        length = np.sqrt(((x[mids + 1] - x[mids]) ** 2).sum(axis=1))
        fade = _smoothstep(length / long - 1.0) if long > 0 else np.ones(len(mids))
        quarter = mids[fade > 0]
        cvs = np.arange(n)
        self.ends = np.stack([np.concatenate([cvs, mids, quarter, quarter]),
                              np.concatenate([cvs, mids + 1, quarter + 1, quarter + 1])])
        self.t = np.concatenate([np.zeros(n), np.full(len(mids), 0.5), np.full(len(quarter), 0.25),
                                 np.full(len(quarter), 0.75)])
        self.weight = np.concatenate([np.ones(n + len(mids)), fade[fade > 0], fade[fade > 0]])
        self.hair = self.hair_of[self.ends[0]]
        self.root = np.concatenate([self.is_root, np.zeros(len(self.t) - n, dtype=bool)])

    def points(self, x, rows=None):
        """x (n, 3) values at the CVs -> (m, 3) at the samples (those of `rows` only when given)."""
        e, t = (self.ends, self.t) if rows is None else (self.ends[:, rows], self.t[rows])
        return (1.0 - t)[:, None] * x[e[0]] + t[:, None] * x[e[1]]

    def to_cvs(self, values, rows, power, reach=None):
        """values (r,) >= 0 at samples `rows` -> (n,) per CV the p-norm over its samples (a CV's own,
        those on the segments either side) of values ** power summed, then the 1/power root.
        reach (2, r): per sample the factor its value counts with at its first and second CV
        (default 1)."""
        e = self.ends[:, rows]
        v0, v1 = (values, values) if reach is None else (values * reach[0], values * reach[1])
        total = (np.bincount(e[0], weights=v0 ** power, minlength=self.n)
                 + np.bincount(e[1], weights=np.where(e[0] != e[1], v1 ** power, 0.0), minlength=self.n))
        return total ** (1.0 / power)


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

    Hairs whose box misses every collider part grown by offset + band come out bit-identical,
    with weight 0. Every step is a smooth function of this frame's geometry (no choice is a
    step, no loop runs until something holds), so the fix is C1 in the collider's position where
    the distance to the surface is, and needs no state from other frames.
    """
    interp = np.asarray(interp)
    counts = np.asarray(counts, dtype=np.int64)
    u = np.asarray(u, dtype=np.float64)
    offset = float(offset)
    band = max(float(band), MIN_BAND * collider._scale)  # 0: as small as clears float32 noise
    N = len(interp)
    points = np.array(interp, dtype=np.float32)
    weight = np.zeros(N, dtype=np.float32)
    stats = {"before": 0, "after": 0, "unresolved": 0, "hairs_colliding": 0, "eased": 0, "dominant": 0,
             "other_guides": 0, "surface": 0, "iterations": 0, "rays": 0}
    rays0 = collider.rays
    reach = offset + band
    ease = GUIDE_EASE * band
    limit = reach + ease  # every distance query measures this far (one grid per collider)
    knee = KNEE * ease
    hairs = np.flatnonzero(near(interp, counts, collider, reach))
    if len(hairs) == 0:
        return points, weight, stats
    hc = counts[hairs]
    cv = _ranges(offsets(counts)[:-1][hairs], hc)  # the near hairs' CVs, hair by hair
    a = interp[cv].astype(np.float64)
    uc = u[cv]
    hs = _Hairs(hc, a, band)
    n, H = hs.n, len(hairs)

    sd, _, _ = collider.signed_distance(hs.points(a), limit)
    cross = _arriving_crossings(a, hs.is_root, collider)
    hard = (sd[:n] < offset) | cross
    stats["before"] = int(hard.sum())
    stats["hairs_colliding"] = int(len(np.unique(hs.hair_of[hard])))
    measured = np.isfinite(sd)
    target = np.where(measured, clearance_target(np.where(measured, sd, 0.0), offset, band), np.inf)
    deficit = np.where(measured, target - np.where(measured, sd, 0.0), 0.0) * hs.weight
    target = np.where(measured, sd + deficit, target)
    wanted = np.flatnonzero((deficit > 0) & ~hs.root)
    stats["eased"] = int(len(wanted))

    # The guides, dominant first: each takes the part of a hair's fix the ones before left, as
    # much as its carry clears the hair's targets (a smooth product over the samples to fix).
    carried = {}

    def carries(rank, rows):
        g = carried.setdefault(rank, np.full((n, 3), np.nan))
        missing = rows[np.isnan(g[rows, 0])]
        if len(missing):
            g[missing] = carry(rank, cv[missing])
        return g[rows]

    # The guides, dominant first, each from where the ones before left the hair: a guide takes the
    # hair's part its predecessors left (`rest`) times how clear its carry is over the samples to
    # fix (a smooth product), and moves each sample toward its carry until the sample reaches its
    # target or the carry's own clearance, whichever is less.
    x = a.copy()
    w = np.zeros(n)
    rest = np.ones(H)
    now = sd  # the samples' clearance where the hair is now
    for rank in range(3):
        rows = wanted[(rest[hs.hair[wanted]] > 1e-9) & (now[wanted] < target[wanted])]
        if len(rows) == 0:
            break
        e0, e1 = hs.ends[:, rows]
        t = hs.t[rows, None]
        g = (1.0 - t) * carries(rank, e0) + t * carries(rank, e1)
        sg = _capped(collider.signed_distance(g, limit)[0], limit, knee)  # unmeasured: at least limit clear
        short = target[rows] - now[rows]
        relevance = _smoothstep(short / ease)
        start = hs.points(x, rows)
        # The carry is outside: from half a band inside to half a band outside (a narrower window makes
        # the hair's choice of guide swing with small changes in the carry).
        helps = _smoothstep((sg - offset) / max(band, ease) + 0.5)
        q = np.exp(np.bincount(hs.hair[rows], weights=np.log(np.maximum(1.0 - relevance * (1.0 - helps), 1e-300)),
                               minlength=H))
        omega = rest * q
        rest = rest * (1.0 - q)
        # Per sample the share its way to the carry is worth: clearance gained per unit of travel (a
        # carry on the far side of the collider moves the sample far, across it, for little).
        travel = np.sqrt(((g - start) ** 2).sum(axis=1))
        gain = _smoothstep((sg - now[rows]) / np.maximum(EFFICIENCY * travel, 1e-12 * collider._scale))
        c = np.zeros(len(rows))
        go = np.flatnonzero((gain > 0) & (omega[hs.hair[rows]] > 0))
        if len(go):
            k = rows[go]
            c[go] = gain[go] * _approach(collider, start[go], g[go], target[k], now[k], sg[go], limit, knee,
                                           eased=rank == 0)
        # Per CV its own and its segments' blends, each no farther than the sample itself moves.
        both = np.concatenate([e0, e1])
        ways = np.sqrt(((carries(rank, both) - x[both]) ** 2).sum(axis=1)).reshape(2, -1)
        reach = np.where(e0 == e1, 1.0, _saturate(travel / np.maximum(ways, 1e-300)))
        source = hs.to_cvs(c, rows, SMOOTH_MAX_P, reach)
        moving = np.flatnonzero(omega > 0)
        if len(moving) == 0:
            continue
        sel = _ranges(hs.first[moving], hc[moving])
        starts = np.cumsum(hc[moving]) - hc[moving]
        way = np.sqrt(((carries(rank, sel) - x[sel]) ** 2).sum(axis=1))
        b = omega[hs.hair_of[sel]] * _saturate(_spread(source[sel], uc[sel], starts, hc[moving], falloff, way))
        b[hs.is_root[sel]] = 0.0  # roots stay on the scalp
        sel, b = sel[b > 0], b[b > 0]
        if len(sel):
            x[sel] += b[:, None] * (carries(rank, sel) - x[sel])
            w[sel] = w[sel] + b * (1.0 - w[sel])
            stats["dominant" if rank == 0 else "other_guides"] += int(len(sel))
            now = now.copy()
            now[wanted] = _capped(collider.signed_distance(hs.points(x, wanted), limit)[0], limit, knee)

    # The surface push: whatever the guides left within the band goes out along the surface, by
    # the eased fix of where it now is; further rounds only finish that aim.
    touched = np.unique(hs.hair[wanted])
    pushed = np.zeros((n, 3))
    if len(touched):
        rows = _ranges(hs.first[touched], hc[touched])
        xs = x[rows]
        sub = _Hairs(hc[touched], xs, band)
        sdx, _, outward = collider.signed_distance(sub.points(xs), limit)
        live = np.flatnonzero(np.isfinite(sdx) & ~sub.root)  # samples beyond limit have nothing to aim at
        aim = sdx[live] + (clearance_target(sdx[live], offset, band) - sdx[live]) * sub.weight[live]
        sdx, outward = sdx[live], outward[live]
        e0, e1 = sub.ends[:, live]
        two = e0 != e1
        for it in range(max(int(max_iterations), 1)):
            if it:
                sdx, _, outward = collider.signed_distance(sub.points(xs, live), limit)
            # The first round's is the eased fix itself; later rounds' round off where the aim is met.
            push = _ramp(aim - sdx, knee) if it else np.maximum(aim - sdx, 0.0)  # sdx inf: nothing
            if it:
                push[push < SETTLED * ease] = 0.0  # a step, but too small to see: rounds stop when nothing is left
            if not (push > 0).any():
                break
            stats["iterations"] += 1
            # Per CV its samples' pushes (its own, the segments either side), averaged with weights push^4 (near their max).
            wgt = push ** 4
            vec = (wgt * push)[:, None] * outward
            num = np.stack([np.bincount(e0, weights=vec[:, k], minlength=sub.n)
                            + np.bincount(e1, weights=np.where(two, vec[:, k], 0.0), minlength=sub.n)
                            for k in range(3)], axis=1)
            den = np.bincount(e0, weights=wgt, minlength=sub.n) + np.bincount(e1, weights=np.where(two, wgt, 0.0),
                                                                             minlength=sub.n)
            step = num / np.where(den > 0, den, 1.0)[:, None]
            step[sub.is_root] = 0.0
            xs += step
            pushed[rows] += step
        x[rows] = xs
        stats["surface"] = int((np.abs(pushed).sum(axis=1) > 0).sum())
    w = np.minimum(w + np.minimum(np.sqrt((pushed ** 2).sum(axis=1)) / max(band, ease), 1.0), 1.0)

    # What still collides, on the hairs the fix changed (the others are as they were).
    bad = hard.copy()
    if len(touched):
        rows = _ranges(hs.first[touched], hc[touched])
        sdx, _, _ = collider.signed_distance(x[rows], limit)
        bad[rows] = (sdx < offset) | _arriving_crossings(x[rows], hs.is_root[rows], collider)
    stats["after"] = int(bad.sum())
    stats["unresolved"] = int((bad & hs.is_root).sum())
    stats["rays"] = collider.rays - rays0
    changed = np.flatnonzero(np.bincount(hs.hair_of, weights=w, minlength=H) > 0)
    rows = _ranges(hs.first[changed], hc[changed])
    points[cv[rows]] = x[rows].astype(np.float32)
    weight[cv[rows]] = w[rows].astype(np.float32)
    return points, weight, stats
