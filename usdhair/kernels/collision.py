"""Collision resolution: shift render CVs toward their dominant guide until they clear a collider.

The render CV is ``x(c) = interp + c * (clumped - interp)``: ``clumped`` is the CV as carried by
its dominant guide alone, so the collision blend ``c`` in [0, 1] moves the CV's interpolation
weights toward that (collision-free) guide. ``resolve`` finds, per colliding CV, about the
smallest c that clears the collider, spreads it along the hair (kept tipward, faded rootward
over ``falloff`` of the length) and repeats until no CV or segment penetrates.

Ray casting is embree (through embreex), in float32: each ``Collider`` maps its mesh and every
query into a unit box around the mesh first, so float32 keeps its precision however far from
the origin the mesh sits. Curves are flat, as USD stores them: ``points (N, 3)`` with
``counts (H,)`` CVs per hair.
"""

import numpy as np
from embreex import mesh_construction, rtcore_scene
from scipy.spatial import cKDTree

from .binding import centroid_tree, nearest_triangle
from .curves import offsets
from .geometry import bounds, normalize

# Fixed, not axis-aligned: rays along it rarely graze the edges of axis-aligned (box) meshes.
INSIDE_DIRECTION = normalize(np.array([0.5377, 0.6229, 0.5681]))
BISECTION_STEPS = 12  # c to 2**-12 of its range: far below a visible step, ~1 ray batch each
_FAR = 1e30  # "no tfar" in the collider's unit frame, finite in float32


class Collider:
    """A triangle mesh for ray casts and distance queries, in world units.

    vertices (V, 3) float64, triangles (T, 3) int.
    flip: False for meshes wound counter-clockwise seen from outside (USD ``rightHanded``
        with outward normals); True for the opposite winding (USD ``leftHanded``).
    reach: a point counts as inside only if the surface it is behind lies within this
        distance along the inside ray; default the diagonal of the mesh's bounds.
    Several meshes make one Collider by concatenating them (reverse the triangles,
    ``triangles[:, ::-1]``, of those wound the other way).
    """

    def __init__(self, vertices, triangles, flip=False, reach=None):
        self.vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if len(self.triangles) == 0:
            raise ValueError("a Collider needs at least one triangle")
        self.flip = bool(flip)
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
        corners = self.vertices[self.triangles]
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
        """(lo (3,), hi (3,)) float64 world-space bounds of the mesh."""
        return self._lo.copy(), self._hi.copy()

    def _in_box(self, points, pad):
        """points (n, 3) -> (n,) bool: inside the mesh bounds grown by pad."""
        return ((points >= self._lo - pad) & (points <= self._hi + pad)).all(axis=1)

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
        shoulder surface open at the bottom wants; points outside the mesh's bounds are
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

    def distance(self, points):
        """points (n, 3) -> (n,) float64 distance to the surface (closest point on the mesh)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0 or len(self.triangles) == 0:
            return np.full(len(points), np.inf)
        if self._centroid_tree is None:
            self._centroid_tree = centroid_tree(self.vertices, self.triangles)
        tri, bary = nearest_triangle(points, self.vertices, self.triangles, tree=self._centroid_tree)
        closest = np.einsum("qk,qkj->qj", bary, self.vertices[self.triangles[tri]])
        return np.sqrt(((points - closest) ** 2).sum(axis=1))

    def within(self, points, offset):
        """points (n, 3), offset float -> (n,) bool: distance to the surface < offset.

        Only points near some vertex (within offset + the longest edge) are measured.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(points), dtype=bool)
        if not offset > 0:
            return out
        cand = np.flatnonzero(self._in_box(points, offset))
        if len(cand):
            near_vertex, _ = self._vertex_tree.query(points[cand], distance_upper_bound=offset + self._edge)
            cand = cand[np.isfinite(near_vertex)]
        if len(cand):
            out[cand] = self.distance(points[cand]) < offset
        return out

    def crossing(self, a, b):
        """a (n, 3), b (n, 3) -> (n,) bool: the segment a -> b crosses the surface.

        Zero-length segments and segments whose box misses the mesh's bounds don't cross.
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(a), dtype=bool)
        d = b - a
        length = np.sqrt((d * d).sum(axis=1))
        cast = (length > 0) & (np.minimum(a, b) <= self._hi).all(axis=1) & (np.maximum(a, b) >= self._lo).all(axis=1)
        if cast.any():
            rows = np.flatnonzero(cast)
            sent, occluded = self._cast(a[rows], d[rows] / length[rows, None], length[rows], "OCCLUDED")
            out[rows[sent]] = occluded >= 0
        return out


def _hair_boxes(lo, hi, counts):
    """lo, hi (N, 3), counts (H,) -> (lo (H, 3), hi (H, 3)) per hair; empty hairs get an empty box."""
    counts = np.asarray(counts, dtype=np.int64)
    H = len(counts)
    blo, bhi = np.full((H, 3), np.inf), np.full((H, 3), -np.inf)
    some = counts > 0
    if some.any():
        starts = offsets(counts)[:-1][some]
        blo[some] = np.minimum.reduceat(lo, starts, axis=0)
        bhi[some] = np.maximum.reduceat(hi, starts, axis=0)
    return blo, bhi


def _near_boxes(blo, bhi, collider, offset):
    lo, hi = collider.bounds
    return ((blo <= hi + offset) & (bhi >= lo - offset)).all(axis=1)


def near(points, counts, collider, offset):
    """points (N, 3), counts (H,) -> (H,) bool: the hair's box, grown by offset, meets the collider's bounds.

    A hair that is not near cannot collide: every CV and segment lies in its box.
    """
    points = np.asarray(points)
    blo, bhi = _hair_boxes(points, points, counts)
    return _near_boxes(blo, bhi, collider, offset)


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


def _tests(points, is_root, collider, offset):
    """points (n, 3) of whole hairs, is_root (n,) -> (point_bad (n,), crossing (n,)) bool.

    point_bad: inside or within offset. crossing: the segment arriving at the CV crosses (roots False).
    """
    point_bad = _point_bad(points, collider, offset)
    crossing = np.zeros(len(points), dtype=bool)
    if len(points) > 1:
        crossing[1:] = collider.crossing(points[:-1], points[1:])
        crossing &= ~is_root
    return point_bad, crossing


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
    starts = offsets(counts)[:-1]
    cv = _ranges(starts[hairs], counts[hairs])
    is_root = np.zeros(len(cv), dtype=bool)
    is_root[np.cumsum(counts[hairs]) - counts[hairs]] = True
    point_bad, crossing = _tests(points[cv], is_root, collider, offset)
    out[cv] = point_bad | crossing
    return out


def _blend(interp, clumped, c):
    """interp, clumped (n, 3), c (n,) -> (n, 3) float32 render CVs x(c)."""
    return (interp + c[:, None] * (clumped - interp)).astype(np.float32)


def _bisect(bad, lo, steps):
    """Smallest-ish c in [lo, 1] with bad(c) False, for each entry, given bad(lo) is True.

    bad: callable (c (m,) float64, rows (m,) int) -> (m,) bool, tested on the given rows only.
    lo (m,) -> (c (m,) float64 known clear, or 1 where bad(1) too; stuck (m,) bool: bad at 1).
    Non-monotone cases (the CV path leaves and re-enters) get some clearing c, not the smallest.
    """
    m = len(lo)
    stuck = bad(np.ones(m), np.arange(m))
    lo = lo.copy()
    hi = np.ones(m)
    rows = np.flatnonzero(~stuck)
    for _ in range(steps):
        if len(rows) == 0:
            break
        mid = 0.5 * (lo[rows] + hi[rows])
        b = bad(mid, rows)
        lo[rows] = np.where(b, mid, lo[rows])
        hi[rows] = np.where(b, hi[rows], mid)
    return hi, stuck


def _fade(x):
    """x (...) >= 0 -> 1 - smoothstep(x): 1 at 0, 0 from 1 on, smooth."""
    x = np.clip(x, 0.0, 1.0)
    return 1.0 - x * x * (3.0 - 2.0 * x)


def _spread(targets, u, starts, counts, falloff):
    """Spread required blends along their hairs.

    targets (n,) float64 required c per CV (0: none), u (n,) normalized arc length, flat over
    whole hairs given by starts (h,) positions in those arrays and counts (h,) ->
    (n,) float64: c_j = max over sources i of targets_i (j at or tipward of i) or
    targets_i * fade((u_i - u_j) / falloff) (j rootward of i). Non-decreasing tipward.
    """
    K = int(counts.max(initial=0))
    col = np.arange(K)
    valid = col[None, :] < counts[:, None]
    idx = np.where(valid, starts[:, None] + col[None, :], 0)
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


def resolve(interp, clumped, counts, u, collider, offset=0.0, falloff=0.25, max_iterations=8,
            steps=BISECTION_STEPS):
    """Shift colliding render CVs toward their dominant guide until they clear the collider.

    interp (N, 3) interpolated CVs, clumped (N, 3) the same CVs carried by the dominant guide
    alone, counts (H,), u (N,) normalized arc length per CV, collider Collider, offset float
    clearance, falloff float fraction of the length over which a shift fades rootward,
    max_iterations int, steps int bisection steps per fix
    -> (points (N, 3) float32 = interp + weight * (clumped - interp),
        weight (N,) float32 collision blend in [0, 1], non-decreasing tipward along a hair,
        stats dict: before / after CVs colliding before and after, unresolved CVs colliding at
        weight 1 (their dominant guide penetrates there), iterations, rays cast).

    Per iteration: each CV inside (or within offset) gets, by bisection on its own path,
    about the smallest blend that clears it; a segment crossing the collider between two
    clear CVs gets both its ends moved the same fraction of their way to the guide (its
    tipward end alone after a root), by bisection on the crossing. The required increments
    are kept tipward and faded rootward, and the changed hairs are tested again. Hairs
    with no colliding CV come out bit-identical to interp, with weight 0. The result
    depends on this frame's geometry only and moves with it continuously (up to the
    bisection's 2**-steps), so a slowly moving collider gives no pops. Where the dominant
    guide itself penetrates, the CV is left on the guide (weight 1) and counted unresolved.
    """
    interp = np.asarray(interp)
    clumped = np.asarray(clumped)
    counts = np.asarray(counts, dtype=np.int64)
    u = np.asarray(u, dtype=np.float64)
    N = len(interp)
    points = np.array(interp, dtype=np.float32)
    weight = np.zeros(N, dtype=np.float32)
    stats = {"before": 0, "after": 0, "unresolved": 0, "iterations": 0, "rays": 0}
    rays0 = collider.rays

    # x(c) stays within the box of interp and clumped, so one box test covers every blend.
    blo, bhi = _hair_boxes(np.minimum(interp, clumped), np.maximum(interp, clumped), counts)
    hairs = np.flatnonzero(_near_boxes(blo, bhi, collider, offset))
    if len(hairs) == 0:
        return points, weight, stats
    hc = counts[hairs]
    cv = _ranges(offsets(counts)[:-1][hairs], hc)  # the near hairs' CVs, hair by hair
    n = len(cv)
    a = interp[cv].astype(np.float64)
    b = clumped[cv].astype(np.float64)
    uc = u[cv]
    hair_of = np.repeat(np.arange(len(hairs)), hc)
    first = np.cumsum(hc) - hc  # each near hair's root in the local arrays
    is_root = np.zeros(n, dtype=bool)
    is_root[first] = True
    c = np.zeros(n)
    x = a.astype(np.float32)
    point_bad = np.zeros(n, dtype=bool)
    crossing = np.zeros(n, dtype=bool)

    def evaluate(sel):
        """Test the whole hairs sel (local hair indices), store their state."""
        rows = _ranges(first[sel], hc[sel])
        x[rows] = _blend(a[rows], b[rows], c[rows])
        root = np.zeros(len(rows), dtype=bool)
        root[np.cumsum(hc[sel]) - hc[sel]] = True
        point_bad[rows], crossing[rows] = _tests(x[rows], root, collider, offset)

    def point_test(rows):
        return lambda cc, k: _point_bad(_blend(a[rows[k]], b[rows[k]], cc), collider, offset)

    evaluate(np.arange(len(hairs)))
    stats["before"] = int((point_bad | crossing).sum())
    for _ in range(max_iterations):
        targets = np.zeros(n)
        rows = np.flatnonzero(point_bad & (c < 1.0))
        if len(rows):
            targets[rows], _ = _bisect(point_test(rows), c[rows], steps)
        # Crossings between two clear CVs: a thin part of the collider between them, or a chord
        # of a convex part. Both ends move by the same fraction s of their way to the guide
        # (the far end alone when the near end is a root): moving the far end alone pivots the
        # chord on its near end, which the point fix left on the surface, where the answer
        # hinges on the facet under it and pops from frame to frame.
        far = np.flatnonzero(crossing & ~point_bad & ~np.roll(point_bad, 1))
        movable = (c[far] < 1.0) | (~is_root[far - 1] & (c[far - 1] < 1.0))
        far = far[movable]
        move_near = ~is_root[far - 1]
        if len(far):

            def ends(s, k):
                cn = np.where(move_near[k], c[far[k] - 1] + s * (1.0 - c[far[k] - 1]), c[far[k] - 1])
                cf = c[far[k]] + s * (1.0 - c[far[k]])
                return cn, cf

            def segment_test(s, k):
                cn, cf = ends(s, k)
                return collider.crossing(_blend(a[far[k] - 1], b[far[k] - 1], cn), _blend(a[far[k]], b[far[k]], cf))

            s_clear, _ = _bisect(segment_test, np.zeros(len(far)), steps)
            cn, cf = ends(s_clear, np.arange(len(far)))
            targets[far - 1] = np.maximum(targets[far - 1], cn)
            targets[far] = np.maximum(targets[far], cf)
        if not targets.any():
            break
        changed_hairs = np.unique(hair_of[targets > c])
        if len(changed_hairs) == 0:
            break
        rows = _ranges(first[changed_hairs], hc[changed_hairs])
        # Spread the increments, not the targets: a CV that needs a little more than the blend
        # it already has from a neighbour's fade must add a little, not restart the fade from
        # itself at full height (that would pop as the collider moves).
        increment = np.maximum(targets[rows] - c[rows], 0.0)
        starts = np.cumsum(hc[changed_hairs]) - hc[changed_hairs]
        spread = _spread(increment, uc[rows], starts, hc[changed_hairs], falloff)
        raised = c[rows] + spread
        raised[raised > 1.0 - 1e-12] = 1.0  # c + (1 - c) may round just below 1: the guide is 1 exactly
        c[rows] = raised
        stats["iterations"] += 1
        evaluate(changed_hairs)

    bad = point_bad | crossing
    stats["after"] = int(bad.sum())
    stats["unresolved"] = int((bad & (c >= 1.0)).sum())
    stats["rays"] = collider.rays - rays0
    touched = np.flatnonzero(np.bincount(hair_of, weights=c, minlength=len(hairs)) > 0)
    rows = _ranges(first[touched], hc[touched])
    points[cv[rows]] = x[rows]
    weight[cv[rows]] = c[rows].astype(np.float32)
    return points, weight, stats
