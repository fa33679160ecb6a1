"""Collision resolution: move render CVs out of colliders, easing in and out over a band of clearance.

Each render CV near a collider gets a **target clearance** from its interpolated position's signed
distance ``d`` to the surface (negative inside): ``d`` itself from ``offset + band`` on, eased
below it (``clearance_target``: C1 in ``d``, never below ``offset + band / 4``). A CV whose
clearance is under its target is moved to it, by, in order of preference:

1. its **dominant guide**: the blend ``c`` in [0, 1] of ``x(c) = interp + c (carried - interp)``,
   ``carried`` the CV as that guide alone carries it, that reaches the target;
2. the hair's **other guides** (by barycentric weight), the same way, for the part the guides
   before could not take;
3. the **surface**: the closest point on the collider plus the target clearance along its normal.

How much each candidate takes is a smooth function of how clear its carry is (``_smoothstep``
over ``band / 4``), so the choice between them changes gradually, never as a step. The amounts
are spread along the hair (guide blends kept tipward and faded rootward over ``falloff`` of the
length, the surface push faded both ways), roots never move, and a short safety loop pushes out
whatever still penetrates. Everything depends on this frame's geometry only.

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
BISECTION_STEPS = 12  # bisection steps of the safety push on a segment across a thin part
RELEVANT = 1e-3  # fixes this small (relative to GUIDE_EASE * band) use the straight-line blend alone
PATH_STEPS = 6  # regula falsi (Illinois) steps solving a guide blend for its target clearance
EASE_FLOOR = -0.5  # the eased target is constant below offset + EASE_FLOOR * band (at offset + band / 4)
EFFICIENCY = 0.5  # a guide's path that gains clearance at this fraction of its length (or more) is used fully
GUIDE_EASE = 0.25  # x band: how far a guide's carry must clear a CV's target for the guide to take it fully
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
def _closest_on_triangle(px, py, pz, tri):
    """Closest point to (px, py, pz) on triangle tri (3, 3) -> (x, y, z), scalars only
    (Ericson, Real-Time Collision Detection 5.1.5)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    abx, aby, abz = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    acx, acy, acz = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx, bpy, bpz = px - tri[1, 0], py - tri[1, 1], pz - tri[1, 2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return tri[1, 0], tri[1, 1], tri[1, 2]
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return ax + v * abx, ay + v * aby, az + v * abz
    cpx, cpy, cpz = px - tri[2, 0], py - tri[2, 1], pz - tri[2, 2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return tri[2, 0], tri[2, 1], tri[2, 2]
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return ax + w * acx, ay + w * acy, az + w * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return (tri[1, 0] + w * (tri[2, 0] - tri[1, 0]), tri[1, 1] + w * (tri[2, 1] - tri[1, 1]),
                tri[1, 2] + w * (tri[2, 2] - tri[1, 2]))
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
            qx, qy, qz = _closest_on_triangle(px, py, pz, corners[t])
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


@njit(cache=True, nogil=True)
def _grid_closest(points, corners, origin, cell, dims, starts, items, limit, dist, closest, tri):
    """Closest points within limit through the grid: points outside it, or farther than limit from
    every triangle listed in their cell, get dist inf and tri -1."""
    for n in range(points.shape[0]):
        px, py, pz = points[n, 0], points[n, 1], points[n, 2]
        dist[n], tri[n] = np.inf, -1
        i = int(np.floor((px - origin[0]) / cell))
        j = int(np.floor((py - origin[1]) / cell))
        k = int(np.floor((pz - origin[2]) / cell))
        if i < 0 or j < 0 or k < 0 or i >= dims[0] or j >= dims[1] or k >= dims[2]:
            continue
        c = (i * dims[1] + j) * dims[2] + k
        best, bt = limit * limit, -1
        bx = by = bz = 0.0
        for m in range(starts[c], starts[c + 1]):
            t = items[m]
            qx, qy, qz = _closest_on_triangle(px, py, pz, corners[t])
            d = (qx - px) ** 2 + (qy - py) ** 2 + (qz - pz) ** 2
            if d < best:
                best, bt, bx, by, bz = d, t, qx, qy, qz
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
        face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        self._normals = normalize(face) * (-1.0 if self.flip else 1.0)  # outward
        edges = corners - np.roll(corners, 1, axis=1)
        # Any surface point lies within the longest edge of some vertex: a safe search radius.
        self._edge = float(np.sqrt((edges ** 2).sum(axis=2)).max(initial=0.0))
        self._vertex_tree = cKDTree(self.vertices)
        self._centroid_tree = None  # built on the first distance query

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
        """A uniform grid listing, per cell, the triangles within `limit` of it (built once per limit)."""
        if getattr(self, "_grid_limit", None) == limit:
            return self._grid
        cell = max(limit, self._edge, 1e-9 * self._scale)
        origin = self._lo - limit - cell
        tlo = self._corners.min(axis=1) - limit
        thi = self._corners.max(axis=1) + limit
        dims = (np.floor((self._hi + limit + cell - origin) / cell).astype(np.int64) + 1)
        if np.prod(dims.astype(np.float64)) > 8e6:  # too fine for this mesh: no grid
            self._grid_limit, self._grid = limit, None
            return None
        lo_cells = np.floor((tlo - origin) / cell).astype(np.int64)
        hi_cells = np.floor((thi - origin) / cell).astype(np.int64)
        counts = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
        _grid_count(lo_cells, hi_cells, dims, counts)
        starts = np.cumsum(counts)
        items = np.empty(int(starts[-1]), dtype=np.int64)
        _grid_fill(lo_cells, hi_cells, dims, starts, np.zeros(len(starts) - 1, dtype=np.int64), items)
        self._grid_limit, self._grid = limit, (origin, float(cell), dims, starts, items)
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
                _grid_closest(np.ascontiguousarray(points[rows]), self._corners, grid[0], grid[1], grid[2], grid[3],
                              grid[4], float(limit), dist, cp, tri)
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
        tiny = length <= 1e-9 * self._scale
        direction = np.where(tiny[:, None], self._normals[tri], away / np.where(tiny, 1.0, length)[:, None]
                             * np.where(inside, -1.0, 1.0)[:, None])
        sd[rows] = np.where(inside, -np.maximum(dist, 1e-12 * self._scale), dist)
        closest[rows], outward[rows] = cp, direction
        if np.isfinite(limit):
            far = ~inside & (dist >= limit)
            sd[rows[far]] = np.inf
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
    """sd (n,) signed distance of the interpolated CV -> (n,) the clearance the CV is moved to.

    With t = (sd - offset) / band: sd itself for t >= 1 (no fix), offset + band / 4 for
    t <= EASE_FLOOR, and in between the quadratic that joins them with matching slopes, so the
    target and the fix (target - sd) are C1 in sd: the fix starts at zero with zero slope before
    contact and grows smoothly. band 0: max(sd, offset) (a kink at contact).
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


def _fade(x):
    """x (...) >= 0 -> 1 - smoothstep(x): 1 at 0, 0 from 1 on, smooth."""
    return 1.0 - _smoothstep(x)


def _solve_path(collider, a, g, s, f0, f1, steps=PATH_STEPS):
    """The blend c in (0, 1] at which x(c) = a + c (g - a) has signed distance s.

    a, g (m, 3), s (m,), f0 (m,) = sd(a) - s < 0, f1 (m,) = sd(g) - s >= 0 -> (m,) float64.
    Regula falsi with the Illinois modification on [0, 1], a fixed number of steps, then the
    secant through the final bracket: continuous in its inputs, accurate to float precision where
    the distance along the path is smooth. (A path that leaves and re-enters gives some root.)
    """
    m = len(s)
    lo, hi = np.zeros(m), np.ones(m)
    flo, fhi = np.array(f0, dtype=np.float64), np.array(f1, dtype=np.float64)
    kept = np.zeros(m, dtype=np.int8)  # +1: hi was kept last step, -1: lo was
    d = g - a
    for _ in range(steps):
        c = np.clip((lo * fhi - hi * flo) / np.maximum(fhi - flo, 1e-300), lo, hi)
        f = collider.signed_distance(a + c[:, None] * d, np.inf)[0] - s
        left = f < 0
        fhi = np.where(left & (kept == 1), 0.5 * fhi, fhi)
        flo = np.where(~left & (kept == -1), 0.5 * flo, flo)
        lo, flo = np.where(left, c, lo), np.where(left, f, flo)
        hi, fhi = np.where(left, hi, c), np.where(left, fhi, f)
        kept = np.where(left, 1, -1).astype(np.int8)
    return np.clip((lo * fhi - hi * flo) / np.maximum(fhi - flo, 1e-300), lo, hi)


def _padded(starts, counts):
    """starts (h,), counts (h,) -> (idx (h, K) positions in the flat arrays, valid (h, K) bool)."""
    K = int(counts.max(initial=0))
    col = np.arange(K)
    valid = col[None, :] < counts[:, None]
    return np.where(valid, starts[:, None] + col[None, :], 0), valid


def _spread(targets, u, starts, counts, falloff):
    """Spread required blends along their hairs.

    targets (n,) float64 required c per CV (0: none), u (n,) normalized arc length, flat over
    whole hairs given by starts (h,) positions in those arrays and counts (h,) ->
    (n,) float64: c_j = max over sources i of targets_i (j at or tipward of i) or
    targets_i * fade((u_i - u_j) / falloff) (j rootward of i). Non-decreasing tipward.
    """
    idx, valid = _padded(starts, counts)
    K = idx.shape[1]
    t = np.where(valid, targets[idx], 0.0)
    c = np.maximum.accumulate(t, axis=1)
    if falloff > 0:
        uu = u[idx]
        for k in range(1, K):
            du = uu[:, k:] - uu[:, :K - k]
            if not (du[valid[:, k:]] < falloff).any():
                break  # u grows along a hair: farther CVs are beyond the falloff too
            np.maximum(c[:, :K - k], t[:, k:] * _fade(du / falloff), out=c[:, :K - k])
    out = np.zeros(len(targets))
    out[idx[valid]] = c[valid]
    return out


def _spread_push(push, u, starts, counts, falloff):
    """Spread surface pushes along their hairs, faded both ways.

    push (n, 3) displacement per CV (0: none), u, starts, counts as in _spread -> (n, 3): at each CV
    the largest faded source length, max_i |push_i| fade(|u_i - u_j| / falloff), along the faded
    sum of the sources' directions (so it turns gradually where the sources' normals differ).
    """
    idx, valid = _padded(starts, counts)
    K = idx.shape[1]
    p = np.where(valid[..., None], push[idx], 0.0)
    length = np.sqrt((p * p).sum(axis=2))
    mag, vec = length.copy(), p.copy()
    if falloff > 0:
        uu = u[idx]
        for k in range(1, K):
            du = uu[:, k:] - uu[:, :K - k]
            if not (du[valid[:, k:]] < falloff).any():
                break
            w = np.where(valid[:, k:], _fade(du / falloff), 0.0)
            np.maximum(mag[:, :K - k], length[:, k:] * w, out=mag[:, :K - k])  # tipward source, rootward CV
            np.maximum(mag[:, k:], length[:, :K - k] * w, out=mag[:, k:])  # rootward source, tipward CV
            vec[:, :K - k] += p[:, k:] * w[..., None]
            vec[:, k:] += p[:, :K - k] * w[..., None]
    out = np.zeros((len(push), 3))
    out[idx[valid]] = (normalize(vec) * mag[..., None])[valid]
    return out


def _fix_crossings(collider, x, moved, near_end, far_end, near_is_root, dominant, lift, steps=BISECTION_STEPS):
    """Clear segments near_end -> far_end (rows of x) that cross the collider with both ends clear, in place.

    Ends on the same side (a chord across a curved part): both (not a root) go out along the
    outward direction at the segment's midpoint, by the midpoint's shortfall from lift (twice it,
    and a quarter of lift more, so that a few rounds converge). Ends on opposite sides (a thin
    part between them): both move the same fraction s of their way to their dominant guide's
    carry (the far end alone after a root), s by bisection on the crossing test, where the
    carries are clear by lift and their chord does not cross. moved (n,) bool is set where a CV moves.
    """
    xn, xf = x[near_end].copy(), x[far_end].copy()
    midpoint = 0.5 * (xn + xf)
    smid, _, nmid = collider.signed_distance(midpoint, np.inf)
    shift = nmid * (2.0 * (lift - np.minimum(smid, lift)) + 0.25 * lift)[:, None]
    pn, pf = xn + shift, xf + shift
    _, _, on = collider.signed_distance(xn, np.inf)
    _, _, of = collider.signed_distance(xf, np.inf)
    thin = np.flatnonzero((on * of).sum(axis=1) < 0)
    if len(thin):
        gn, gf = dominant(near_end[thin]), dominant(far_end[thin])
        gn[near_is_root[thin]] = xn[thin][near_is_root[thin]]
        an, af = xn[thin], xf[thin]

        def at(t):
            return an + t[:, None] * (gn - an), af + t[:, None] * (gf - af)

        m = len(thin)
        ok = ~collider.crossing(*at(np.ones(m)))
        ok &= (collider.signed_distance(gn, lift)[0] >= lift) & (collider.signed_distance(gf, lift)[0] >= lift)
        lo, hi = np.zeros(m), np.ones(m)
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            crosses = collider.crossing(*at(mid))
            lo, hi = np.where(crosses, mid, lo), np.where(crosses, hi, mid)
        tn, tf = at(hi)
        pn[thin[ok]], pf[thin[ok]] = tn[ok], tf[ok]
    movable = ~near_is_root
    x[near_end[movable]] = pn[movable]
    x[far_end] = pf
    moved[near_end[movable]] = True
    moved[far_end] = True


def resolve(interp, carry, counts, u, collider, offset=0.0, band=0.5, falloff=0.25, max_iterations=8):
    """Move render CVs out of the collider, easing in over a band of clearance.

    interp (N, 3) interpolated CVs of whole hairs, carry: callable (rank, rows (m,) int64 indices
    into interp) -> (m, 3) those CVs carried by their hair's rank-th guide alone (rank 0 the
    dominant guide, 1 and 2 the others by barycentric weight), counts (H,), u (N,) normalized arc
    length per CV, collider Collider, offset float clearance kept, band float width of the
    clearance band above offset over which fixes ease in, falloff fraction of the length over
    which a fix fades along the hair, max_iterations rounds of the final safety push
    -> (points (N, 3) float32, weight (N,) float32 in [0, 1]: how much of the CV the eased fix
        moved (its guide blends plus its share of surface push; 0 untouched; the safety push
        does not change it),
        stats dict: before / after CVs colliding (inside, within offset, or arriving by a crossing
        segment) as interpolated and in the output; unresolved, of after, root CVs (never moved);
        hairs_colliding; eased CVs given a target (within offset + band); dominant / other_guides
        / surface CVs whose fix used each candidate; iterations of the safety push; rays).

    Hairs whose box misses every collider part grown by offset + band come out bit-identical,
    with weight 0. The result is a function of this frame's geometry alone and moves with it
    continuously; with band > 0 the fix is C1 in the collider's position (up to the safety
    push, which only acts where the eased fix still leaves a CV or segment colliding).
    """
    interp = np.asarray(interp)
    counts = np.asarray(counts, dtype=np.int64)
    u = np.asarray(u, dtype=np.float64)
    offset, band = float(offset), max(float(band), 0.0)
    N = len(interp)
    points = np.array(interp, dtype=np.float32)
    weight = np.zeros(N, dtype=np.float32)
    stats = {"before": 0, "after": 0, "unresolved": 0, "hairs_colliding": 0, "eased": 0, "dominant": 0,
             "other_guides": 0, "surface": 0, "iterations": 0, "rays": 0}
    rays0 = collider.rays
    reach = offset + band
    hairs = np.flatnonzero(near(interp, counts, collider, reach))
    if len(hairs) == 0:
        return points, weight, stats
    hc = counts[hairs]
    cv = _ranges(offsets(counts)[:-1][hairs], hc)  # the near hairs' CVs, hair by hair
    n = len(cv)
    a = interp[cv].astype(np.float64)
    uc = u[cv]
    hair_of = np.repeat(np.arange(len(hairs)), hc)
    first = np.cumsum(hc) - hc
    is_root = np.zeros(n, dtype=bool)
    is_root[first] = True

    sd, cp, normal = collider.signed_distance(a, reach)
    cross = _arriving_crossings(a, is_root, collider)
    hard = (sd < offset) | cross
    stats["before"] = int(hard.sum())
    stats["hairs_colliding"] = int(len(np.unique(hair_of[hard])))
    need = ((sd < reach) if band > 0 else (sd < offset)) & ~is_root
    rows_need = np.flatnonzero(need)
    stats["eased"] = int(len(rows_need))

    # The candidates' carries, computed on demand and kept (NaN: not computed yet).
    carried = {}

    def carries(rank, rows):
        g = carried.setdefault(rank, np.full((n, 3), np.nan))
        missing = rows[np.isnan(g[rows, 0])]
        if len(missing):
            g[missing] = carry(rank, cv[missing])
        return g[rows]

    blends = np.zeros((3, n))  # per candidate guide, per CV
    push = np.zeros((n, 3))  # surface push
    share = np.zeros(n)  # the surface's share, for the weight
    if len(rows_need):
        # One choice per hair, not per CV: neighbouring CVs fixed by guides on opposite sides of
        # the collider would leave the segment between them through it.
        s = np.zeros(n)
        s[rows_need] = clearance_target(sd[rows_need], offset, band)
        rest = np.ones(len(hairs))  # per hair: the part of its fix no candidate has taken yet
        omega = np.zeros((3, len(hairs)))
        solved = np.zeros((3, n))
        fraction = np.zeros((3, n))  # per CV: the share of its guide's blend it takes
        taken = np.zeros(n)  # per CV: the part of its fix the guides took
        floor = offset + band * (1.0 + EASE_FLOOR) / 2.0  # the smallest target
        ease = GUIDE_EASE * band
        for rank in range(3):
            r = rows_need[rest[hair_of[rows_need]] > 0]
            if len(r) == 0:
                break
            g = carries(rank, r)
            sg = collider.signed_distance(g, np.inf)[0]
            # A guide takes a hair when its carry clears the smallest target at every CV to fix,
            # fully from `ease` beyond it; CVs with a small fix (deficit) count less.
            relevance = _smoothstep((s[r] - sd[r]) / ease) if band > 0 else np.ones(len(r))
            worst = np.full(len(hairs), np.inf)
            np.minimum.at(worst, hair_of[r], sg - floor + ease * (1.0 - relevance))
            q = _smoothstep(worst / ease) if band > 0 else (worst >= 0).astype(np.float64)
            q[~np.isfinite(worst)] = 0.0  # hairs with nothing to fix, or already taken
            # Each CV goes as far as its target, or its carry's clearance where that is less (a CV
            # high in the band whose carry is barely clearer), joined smoothly; and not at all where
            # the carry is no clearer than the CV (the blend that would help tends to 1 there).
            want = _softmin(s[r], sg, ease)
            # Per CV the guide takes the share its path's efficiency allows: clearance gained per unit
            # of travel (a guide passing on the other side of the collider moves the CV far, across
            # its surface, for little clearance: there the surface push does better).
            travel = np.sqrt(((g - a[r]) ** 2).sum(axis=1))
            gain = (_smoothstep((sg - sd[r]) / np.maximum(EFFICIENCY * travel, 1e-300)) if band > 0
                    else np.ones(len(r)))
            ok = (q[hair_of[r]] > 0) & (want > sd[r]) & (gain > 0)
            if ok.any():
                ro = r[ok]
                # The blend at which the path's clearance reaches the target, and for small fixes the
                # blend a straight-line estimate of the clearance along the path gives: where the path
                # leaves tangentially the former grows like the square root of the fix (a kink at
                # onset), the latter linearly. Joined by how large the fix is.
                linear = np.clip((want[ok] - sd[ro]) / np.maximum(sg[ok] - sd[ro], 1e-300), 0.0, 1.0)
                big = np.flatnonzero(relevance[ok] > RELEVANT)  # the path solve only where it matters
                exact = linear.copy()
                if len(big):
                    k = np.flatnonzero(ok)[big]
                    exact[big] = _solve_path(collider, a[r[k]], g[k], want[k], sd[r[k]] - want[k], sg[k] - want[k])
                solved[rank, ro] = linear + relevance[ok] * (exact - linear)
                taken[ro] += q[hair_of[ro]] * rest[hair_of[ro]] * gain[ok]
                fraction[rank, ro] = gain[ok]
                stats["dominant" if rank == 0 else "other_guides"] += int(ok.sum())
            omega[rank] = rest * q
            rest *= 1.0 - q
        left = (1.0 - taken[rows_need]) > 1e-12
        r = rows_need[left]
        push[r] = cp[r] + normal[r] * s[r, None] - a[r]
        stats["surface"] = int(len(r))

        changed = np.unique(hair_of[rows_need])
        rows = _ranges(first[changed], hc[changed])
        starts = np.cumsum(hc[changed]) - hc[changed]
        h = hair_of[rows]
        for rank in range(3):
            if omega[rank].any():
                blends[rank, rows] = omega[rank, h] * _spread(fraction[rank, rows] * solved[rank, rows], uc[rows],
                                                              starts, hc[changed], falloff)
        if len(r):
            left = np.zeros(n)
            left[r] = 1.0 - taken[r]
            push[rows] = _spread_push(left[rows, None] * push[rows], uc[rows], starts, hc[changed], falloff)
            # Its part of the weight: the push's length over the band (the share alone would jump
            # from 0 to 1 with a vanishing fix).
            share[rows] = np.minimum(np.sqrt((push[rows] ** 2).sum(axis=1)) / max(band, 1e-3 * collider._scale), 1.0)
        blends[:, is_root], push[is_root], share[is_root] = 0.0, 0.0, 0.0  # roots stay on the scalp

    x = a + push
    for rank in range(3):
        moved = np.flatnonzero(blends[rank] > 0)
        if len(moved):
            x[moved] += blends[rank, moved, None] * (carries(rank, moved) - a[moved])
    w = np.minimum(blends.sum(axis=0) + share, 1.0)

    # Safety push: whatever still collides (a CV short of offset, a chord across the collider)
    # goes out along the surface normal to offset + a quarter of the band.
    lift = offset + max(0.25 * band, 1e-3 * collider._scale)
    test = np.unique(hair_of[need | hard])
    bad = np.zeros(n, dtype=bool)
    moved = np.zeros(n, dtype=bool)  # by the safety push (the weight stays the eased fix's)
    for it in range(max_iterations + 1):
        rows = _ranges(first[test], hc[test])
        root = is_root[rows]
        sdx, cpx, nx = collider.signed_distance(x[rows], lift)
        point_bad = sdx < offset
        crossing = _arriving_crossings(x[rows], root, collider)
        bad[rows] = point_bad | crossing
        fix_pt = point_bad & ~root
        fix_seg = np.flatnonzero(crossing & ~point_bad & ~np.roll(point_bad, 1))
        if it == max_iterations or not (fix_pt.any() or len(fix_seg)):
            break
        stats["iterations"] += 1
        x[rows[fix_pt]] = cpx[fix_pt] + nx[fix_pt] * lift
        moved[rows[fix_pt]] = True
        if len(fix_seg):
            _fix_crossings(collider, x, moved, rows[fix_seg - 1], rows[fix_seg], root[fix_seg - 1],
                           lambda r: carries(0, r), lift)
        test = np.unique(hair_of[rows[fix_pt | np.isin(np.arange(len(rows)), np.concatenate([fix_seg, fix_seg - 1]))]])

    stats["after"] = int(bad.sum())
    stats["unresolved"] = int((bad & is_root).sum())
    stats["rays"] = collider.rays - rays0
    touched = np.flatnonzero(np.bincount(hair_of, weights=w + moved, minlength=len(hairs)) > 0)
    rows = _ranges(first[touched], hc[touched])
    points[cv[rows]] = x[rows].astype(np.float32)
    weight[cv[rows]] = w[rows].astype(np.float32)
    return points, weight, stats
