"""Collision kernel on synthetic meshes built here (no pxr): spheres, boxes, straight hairs."""

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

from usdhair.kernels import collider, collision
from usdhair.kernels.collider import Collider
from usdhair.kernels.collision import colliding, near, resolve

CENTRE = np.array([100.0, 50.0, -30.0])  # away from the origin: exercises the collider's shift and scale


def outward(vertices, triangles, centre):
    """Reorder each triangle of a star-shaped mesh so it winds counter-clockwise seen from outside."""
    p = vertices[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = (n * (p.mean(axis=1) - centre)).sum(axis=1) < 0
    triangles = triangles.copy()
    triangles[flip] = triangles[flip][:, ::-1]
    return triangles


def icosphere(level=4, radius=1.0, centre=CENTRE):
    """(V, 3) float64, (20 * 4**level, 3) int64 outward-wound sphere."""
    t = (1.0 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(level):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = len(v) + inv.reshape(3, -1).T  # (F, 3) midpoints of edges 01, 12, 20
        v = np.concatenate([v, 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])])
        a, b, c = f.T
        ab, bc, ca = mid.T
        f = np.concatenate([np.stack(s, axis=1) for s in ((a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca))])
    v = centre + radius * v / np.linalg.norm(v, axis=1, keepdims=True)
    return v, outward(v, f, centre)


def box(lo, hi):
    """(8, 3), (12, 3) outward-wound box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    f = np.array([t for q in quads for t in ([q[0], q[1], q[2]], [q[0], q[2], q[3]])])
    return v, outward(v, f, 0.5 * (lo + hi))


def inradius(vertices, triangles, centre=CENTRE):
    """Smallest distance from the centre to a face plane: the tessellation's deepest cut into the sphere."""
    p = vertices[triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return ((p[:, 0] - centre) * n).sum(axis=1).min()


def random_points(n, rmin, rmax, seed=0, centre=CENTRE):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(rmin, rmax, n)
    return centre + d * r[:, None], r


@pytest.fixture(scope="module")
def sphere():
    return icosphere()


def test_inside_closed_sphere_far_from_origin(sphere):
    v, f = sphere
    col = Collider(v, f)
    lo, hi = col.bounds
    np.testing.assert_allclose(lo, CENTRE - 1, atol=1e-12)
    np.testing.assert_allclose(hi, CENTRE + 1, atol=1e-12)
    tess = 1.0 - inradius(v, f)
    assert tess < 2e-3
    p, r = random_points(4000, 0.0, 3.0)
    p = np.concatenate([p, CENTRE[None], [[0.0, 0.0, 0.0]], CENTRE + [[0.0, 0.0, 50.0]]])
    r = np.concatenate([r, [0.0, 1e9, 50.0]])
    sure = (r < 1 - tess - 1e-5) | (r > 1 + 1e-5)
    ins = col.inside(p)
    np.testing.assert_array_equal(ins[sure], r[sure] < 1)
    # Inward-wound mesh with flip=True: same answer; without flip: the inside out.
    inward = f[:, ::-1]
    np.testing.assert_array_equal(Collider(v, inward, flip=True).inside(p), ins)
    assert not Collider(v, inward).inside(p)[sure & (r < 1)].any()  # wrong winding: inside reads outside


def test_inside_open_mesh_counts_behind_the_surface_within_reach():
    # A unit box with its bottom face removed: a shoulder surface open at the bottom.
    v, f = box([0, 0, 0], [1, 1, 1])
    p = v[f]
    bottom = (p[:, :, 2] == 0).all(axis=1)
    col = Collider(v, f[~bottom], reach=0.5)
    pts = np.array([[0.5, 0.5, 0.9], [0.5, 0.5, 0.1], [0.5, 0.5, 1.5]])
    # The inside ray of the point near the top reaches a back face within 0.5; the other's doesn't.
    first_face = ((1 - pts) / collider.INSIDE_DIRECTION).min(axis=1)
    assert first_face[0] < 0.5 < first_face[1]
    np.testing.assert_array_equal(col.inside(pts), [True, False, False])
    np.testing.assert_array_equal(Collider(v, f[~bottom]).inside(pts), [True, True, False])


def test_crossing_thin_box():
    v, f = box([10, 10, 5], [12, 12, 5.02])
    col = Collider(v, f)
    a = np.array([[11, 11, 6], [13, 11, 6], [11, 11, 6], [11, 11, 4], [11, 11, 6]], float)
    b = np.array([[11, 11, 4], [13, 11, 4], [11, 11, 5.1], [11.5, 11.2, 6], [11, 11, 6]], float)
    # piercing, beside it, stopping short, piercing upward at a slant, zero length
    np.testing.assert_array_equal(col.crossing(a, b), [True, False, False, True, False])


def test_the_fields_way_out_inside_a_coarse_sphere_turns_smoothly_across_facet_edges():
    # Just inside a coarse sphere the closest point jumps from facet to facet; the push direction (the
    # field's gradient) must not: along a path under the surface it turns by small steps, not by the facet angle.
    v, f = icosphere(level=1)
    col = Collider(v, f)
    t = np.linspace(0.0, np.pi / 2, 2001)
    ring = np.stack([np.cos(t), np.sin(t), 0.2 * np.ones_like(t)], axis=1)
    path = CENTRE + (inradius(v, f) - 0.02) * ring / np.linalg.norm(ring, axis=1, keepdims=True)
    sd, out = col.field(path, 0.1, 0.2)
    assert (sd < 0).all() and (col.signed_distance(path)[0] < 0).all()
    turn = np.degrees(np.arccos(np.clip((out[1:] * out[:-1]).sum(axis=1), -1, 1)))
    tri = col.closest(path)[2]
    facet = np.cross(v[f[tri, 1]] - v[f[tri, 0]], v[f[tri, 2]] - v[f[tri, 0]])
    facet /= np.linalg.norm(facet, axis=1, keepdims=True)
    jump = np.degrees(np.arccos(np.clip((facet[1:] * facet[:-1]).sum(axis=1), -1, 1)))
    assert jump.max() > 10 and turn.max() < 2.0, (jump.max(), turn.max())


def test_points_outside_over_a_vertex_are_never_inside(sphere):
    # The inside ray of a point straight over a vertex meets the surface at that vertex: a graze
    # must not make the point inside (a one-frame sign flip would push it by twice its distance).
    v, f = icosphere(level=2)
    col = Collider(v, f)
    entering = (v - CENTRE) @ collider.INSIDE_DIRECTION < 0
    points = v[entering] - 0.05 * collider.INSIDE_DIRECTION
    exact = np.linalg.norm(points - CENTRE, axis=1) > 1.0  # outside the sphere through the vertices
    sd, _, _ = col.signed_distance(points)
    assert exact.sum() > 10 and (sd[exact] > 0).all()


def test_within_matches_distance_to_the_sphere(sphere, monkeypatch):
    v, f = sphere
    col = Collider(v, f)
    tess = 1.0 - inradius(v, f)
    p, r = random_points(3000, 0.5, 1.6, seed=1)
    dist = np.abs(r - 1.0)
    np.testing.assert_allclose(col.closest(p)[0], dist, atol=tess + 1e-9)
    offset = 0.2
    w = col.within(p, offset)
    sure = np.abs(dist - offset) > tess
    np.testing.assert_array_equal(w[sure], dist[sure] < offset)
    assert w.any() and not w.all()

    def no_query(*args, **kwargs):
        raise AssertionError("offset 0 must not query")

    monkeypatch.setattr(collider, "_closest_kernel", no_query)
    monkeypatch.setattr(collider, "_signed_kernel", no_query)
    rays = col.rays
    assert not col.within(p, 0.0).any()
    assert col.rays == rays


def brute_distance(points, corners):
    """Distance from each point to the nearest of all triangles, by numpy and its own geometry (projection
    onto the plane when it falls inside, else the nearest edge): points (n, 3), corners (T, 3, 3) -> (n,)."""
    p = points[:, None, :]
    a, b, c = corners[None, :, 0], corners[None, :, 1], corners[None, :, 2]
    best = np.full(len(points), np.inf)
    for s, e in ((a, b), (b, c), (c, a)):
        d = e - s
        t = np.clip(((p - s) * d).sum(axis=2) / np.maximum((d * d).sum(axis=2), 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(p - (s + t[..., None] * d), axis=2).min(axis=1))
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=2)
    n = n / np.maximum(area, 1e-300)[..., None]
    h = ((p - a) * n).sum(axis=2)
    q = p - h[..., None] * n
    over = (area > 0) & np.all([(np.cross(e - s, q - s) * n).sum(axis=2) >= 0 for s, e in ((a, b), (b, c), (c, a))],
                               axis=0)
    return np.minimum(best, np.where(over, np.abs(h), np.inf).min(axis=1))


def soup(n, centre, seed):
    """n random triangles around centre, of sizes from 1e-3 to 5 (log-uniform), a third of them slivers
    (a corner near the middle of the opposite edge), one of them 50 long: (3n, 3), (n, 3)."""
    rng = np.random.default_rng(seed)
    a = centre + rng.uniform(-3, 3, (n, 3))
    size = np.exp(rng.uniform(np.log(1e-3), np.log(5.0), n))[:, None]
    b, c = a + size * rng.normal(size=(n, 3)), a + size * rng.normal(size=(n, 3))
    sliver = rng.random(n) < 1 / 3
    c[sliver] = 0.5 * (a[sliver] + b[sliver]) + 1e-4 * size[sliver] * rng.normal(size=(sliver.sum(), 3))
    b[0] = a[0] + [50.0, 0.5, 0.0]
    v = np.stack([a, b, c], axis=1).reshape(-1, 3)
    return v, np.arange(3 * n).reshape(-1, 3)


def meshes():
    return {"sphere": icosphere(2), "thin box": box([0, 0, 0], [10, 0.05, 3]),
            "soup far from the origin": soup(300, np.array([1e5, -2e5, 3e4]), seed=3), "soup": soup(200, CENTRE, seed=4),
            "one triangle": (np.array([[0.0, 0, 0], [2, 0, 0], [0, 1.5, 0.5]]), np.array([[0, 1, 2]]))}


@pytest.fixture(params=list(meshes()))
def mesh_case(request):
    """(vertices, collider, corners (T, 3, 3), bounds lo, hi, distance tolerance) of each mesh of meshes()."""
    v, f = meshes()[request.param]
    col = Collider(v, f)
    return v, col, v[f], *col.bounds, 1e-12 * np.abs(v).max() + 1e-13


def test_closest_is_the_nearest_of_all_triangles(mesh_case):
    v, col, corners, lo, hi, tol = mesh_case
    rng = np.random.default_rng(5)
    on = corners[rng.integers(0, len(corners), 400)].mean(axis=1) + 1e-3 * rng.normal(size=(400, 3))  # near the surface
    p = np.concatenate([rng.uniform(lo - 2, hi + 2, (1200, 3)), on, v[:50]])
    dist, cp, tri = col.closest(p)
    ref = brute_distance(p, corners)
    np.testing.assert_allclose(dist, ref, rtol=1e-9, atol=tol)
    np.testing.assert_allclose(np.linalg.norm(p - cp, axis=1), dist, rtol=1e-9, atol=tol)
    # The closest point lies on the triangle it names.
    on_tri = np.array([brute_distance(cp[i:i + 1], corners[tri[i]:tri[i] + 1])[0] for i in range(0, len(p), 7)])
    assert on_tri.max() <= 10 * tol


def test_signed_distance_measures_within_the_limit_exactly(mesh_case):
    v, col, corners, lo, hi, tol = mesh_case
    p = np.random.default_rng(6).uniform(lo - 1.5, hi + 1.5, (2000, 3))
    ref = brute_distance(p, corners)
    _, cp_all, tri = col.closest(p)
    facing = ((p - cp_all) * col._normals[tri]).sum(axis=1)
    ins = col.inside(p) & ~(facing > 0.999 * np.linalg.norm(p - cp_all, axis=1))  # the ray, but for grazes
    for limit in (0.3, 1.0, np.inf):
        sd, cp, out = col.signed_distance(p, limit)
        measured = np.isfinite(sd)
        clear = np.abs(ref - limit) > tol
        np.testing.assert_array_equal(measured[clear], (ins | (ref < limit))[clear])
        np.testing.assert_allclose(sd[measured], np.where(ins, -ref, ref)[measured], rtol=1e-9, atol=tol)
        np.testing.assert_allclose(np.linalg.norm(p - cp, axis=1)[measured], ref[measured], rtol=1e-9, atol=tol)
        np.testing.assert_allclose(np.linalg.norm(out[measured], axis=1), 1.0, rtol=1e-9)
        assert not cp[~measured].any() and not out[~measured].any()  # unmeasured: zeros
        # outward is the way out: from the surface to the outside point, from the inside point to the surface
        away = (p - cp)[measured] * np.where(ins[measured], -1.0, 1.0)[:, None]
        way = away / np.maximum(np.linalg.norm(away, axis=1), 1e-300)[:, None]
        off = ref[measured] > 1e-6
        np.testing.assert_allclose(out[measured][off], way[off], atol=1e-9)
        if limit == np.inf:
            assert measured.all()
        else:
            assert (~measured).any() and (measured & ~ins).any()


def test_the_field_is_the_signed_distance_and_its_gradient_the_way_out(sphere):
    # Within the band the field reads the exact signed distance to within the band's trust and its way out is
    # radial on a sphere to within 1.5 degrees, on the surface too, where facets differ more; beyond the limit it
    # reads nothing; deeper than the band it reads the exact depth.
    v, f = sphere
    col = Collider(v, f)
    reach, limit = 0.1, 0.125
    h = col.band(reach)[2]
    p, r = random_points(3000, 0.5, 1.5, seed=8)
    _, on, tri = col.closest(p[:300])
    p = np.concatenate([p, on])
    sd, out = col.field(p, reach, limit)
    exact = col.signed_distance(p)[0]
    band = np.abs(exact) < reach
    assert band.sum() > 500
    np.testing.assert_allclose(sd[band], exact[band], atol=collider.BAND_PAD * h)
    radial = (p - CENTRE) / np.linalg.norm(p - CENTRE, axis=1, keepdims=True)
    assert ((out[band] * radial[band]).sum(axis=1) > np.cos(np.radians(1.5))).all()
    assert ((col._normals[tri] * radial[-300:]).sum(axis=1) < np.cos(np.radians(2.5))).any()  # facets differ more
    assert np.isinf(sd[exact > limit + h]).all() and not out[exact > limit + h].any()
    deep = exact < -reach - h
    assert deep.sum() > 100
    np.testing.assert_allclose(sd[deep], exact[deep], atol=1e-9)


def test_signed_distance_non_positive_limit_measures_only_inside(sphere):
    col = Collider(*sphere)
    p, r = random_points(500, 0.0, 2.0, seed=7)
    for limit in (0.0, -1.0):
        sd, _, _ = col.signed_distance(p, limit)
        ins = col.inside(p)
        assert np.isfinite(sd[ins]).all() and (sd[ins] < 0).all() and np.isinf(sd[~ins]).all()


def unculled(col, p, limit):
    """signed_distance as one query over all points, with no box cull: (sd, closest, outward)."""
    boxes, right, first, count, corners, order = col._bvh()
    n = len(p)
    sd, cp, out = np.empty(n), np.empty((n, 3)), np.empty((n, 3))
    collider._signed_kernel(p, col.inside(p), float(limit), boxes, right, first, count, corners, order, col._normals,
                             1e-9 * col._scale, 1e-12 * col._scale, sd, cp, out)
    return sd, cp, out


def bits(arrays):
    return [np.ascontiguousarray(a).view(np.uint64) for a in arrays]


def test_signed_distance_answers_each_point_alone_bit_for_bit(mesh_case):
    # However the points come (culled far from the boxes, in other batches, twice in one call, under
    # other limits), each answer is the one query gives that point alone.
    v, col, corners, lo, hi, tol = mesh_case
    rng = np.random.default_rng(9)
    size = (hi - lo).max()
    on = corners[rng.integers(0, len(corners), 600)].mean(axis=1) + 1e-2 * size * rng.normal(size=(600, 3))
    p = np.concatenate([rng.uniform(lo - 0.5 * size, hi + 0.5 * size, (3000, 3)), on, v[:20]])
    limits = (0.05 * size, 0.3 * size, np.inf, 0.0, -1.0)
    ref = {limit: unculled(col, p, limit) for limit in limits}
    for limit in limits:
        assert np.isfinite(ref[limit][0]).any() or limit <= 0
    for limit in limits:
        for step in range(3):
            rows = rng.choice(len(p), int(rng.integers(1, 6000)))  # repeats within a call too
            got = col.signed_distance(p[rows], limit)
            for a, b in zip(bits(got), bits(r[rows] for r in ref[limit])):
                np.testing.assert_array_equal(a, b)


def test_signed_distance_far_points_cost_no_ray_or_query(sphere, monkeypatch):
    col = Collider(*sphere)
    p, r = random_points(2000, 2.0, 5.0, seed=10)
    far = p[(np.abs(p - CENTRE) > 1.5).any(axis=1)]  # outside the box grown by the limit
    assert len(far) > 1000

    def no_query(*args, **kwargs):
        raise AssertionError("points this far must not be queried")

    monkeypatch.setattr(collider, "_signed_kernel", no_query)
    rays = col.rays
    sd, cp, out = col.signed_distance(far, 0.5)
    assert np.isinf(sd).all() and not cp.any() and not out.any() and col.rays == rays


def test_colliding_never_flags_a_root_by_crossing(sphere):
    col = Collider(*sphere)
    # Hair 0 ends above the sphere, hair 1 starts below it: the flat layout puts a segment
    # through the sphere between them that belongs to no hair.
    h0 = CENTRE + np.array([[0, 0, 3.0], [0, 0, 2.0]])
    h1 = CENTRE + np.array([[0, 0, -2.0], [0, 0, -3.0]])
    pts = np.concatenate([h0, h1]).astype(np.float32)
    assert not colliding(pts, np.array([2, 2]), col, 0.0).any()
    # One hair straight through: the CV past the sphere is flagged by its arriving segment.
    np.testing.assert_array_equal(colliding(pts, np.array([4]), col, 0.0), [False, False, True, False])


def hairs_over_sphere(x0, y0, cvs=32, top=2.0, bottom=-2.0, around=1.3, centre=CENTRE):
    """Straight vertical hairs from above the sphere down past it, and the same hairs bent around it.

    x0, y0 (H,) positions relative to the centre -> (interp (H*cvs, 3), clumped (H*cvs, 3),
    counts (H,), u (H*cvs,)). clumped keeps each CV's height and y and moves it along +x to at
    least radius `around`: the path from a CV to its clumped point is a horizontal line.
    """
    H = len(x0)
    dz = np.linspace(top, bottom, cvs)
    x = np.repeat(x0[:, None], cvs, axis=1)
    y = np.repeat(y0[:, None], cvs, axis=1)
    z = np.repeat(dz[None, :], H, axis=0)
    xc = np.maximum(x, np.sqrt(np.maximum(around ** 2 - y ** 2 - z ** 2, 0.0)))
    interp = centre + np.stack([x, y, z], axis=-1).reshape(-1, 3)
    clumped = centre + np.stack([xc, y, z], axis=-1).reshape(-1, 3)
    u = np.tile(np.linspace(0.0, 1.0, cvs), H)
    return interp.astype(np.float32), clumped.astype(np.float32), np.full(H, cvs), u


def segments_cross(col, points, counts):
    starts = np.cumsum(counts) - counts
    seg = np.ones(len(points), dtype=bool)
    seg[starts] = False
    cross = np.zeros(len(points), dtype=bool)
    cross[1:] = col.crossing(points[:-1], points[1:])
    return cross & seg


def guides(clumped, *others):
    """A carry callable for resolve: rank 0 -> clumped, ranks 1, 2 -> others (default: no help, interp)."""
    def carry(rank, rows):
        if rank == 0:
            return clumped[rows]
        return others[rank - 1][rows] if rank - 1 < len(others) else carry.interp[rows]
    return carry


def run(interp, clumped, counts, u, col, *others, **kwargs):
    carry = guides(clumped, *others)
    carry.interp = interp
    return resolve(interp, carry, counts, u, col, **kwargs)


def test_resolve_pushes_hairs_around_the_sphere(sphere):
    v, f = sphere
    col = Collider(v, f)
    rng = np.random.default_rng(3)
    hit_x, hit_y = rng.uniform(0.05, 0.75, 40), rng.uniform(-0.5, 0.5, 40)
    # beside the sphere but inside its bounds, and far away
    x0 = np.concatenate([hit_x, [1.15, -1.2, 6.0, 40.0]])
    y0 = np.concatenate([hit_y, [0.0, 0.3, 0.0, -20.0]])
    interp, clumped, counts, u = hairs_over_sphere(x0, y0)
    clumped[-128:] += 0.5  # away hairs differ from their guide too, and still must not move
    falloff, band = 0.25, 0.1
    before = colliding(interp, counts, col, 0.0).reshape(len(x0), -1)
    assert before[:40].any(axis=1).all() and not before[40:].any()

    pts, w, stats = run(interp, clumped, counts, u, col, offset=0.0, band=band, falloff=falloff)
    assert pts.dtype == np.float32 and w.dtype == np.float32
    assert stats["before"] == before.sum() and stats["after"] == 0 and stats["unresolved"] == 0
    assert stats["dominant"] > 0 and stats["other_guides"] == 0  # the dominant guide's carry clears them all
    assert not col.inside(pts).any()
    r = np.linalg.norm(pts.astype(np.float64) - CENTRE, axis=1)
    assert r.min() > inradius(v, f) - 1e-4
    assert not segments_cross(col, pts, counts).any()
    assert not colliding(pts, counts, col, 0.0).any()
    W = w.reshape(len(x0), -1)
    U = u.reshape(len(x0), -1)
    assert (W >= 0).all() and (W <= 1).all()
    # Next to nothing beyond the falloff rootward of the first CV within the band (or with the
    # segment tipward of it within the band at its midpoint); faded, not cut, and rising toward it.
    sd = col.signed_distance(interp.astype(np.float64))[0].reshape(len(x0), -1)
    mid = interp.astype(np.float64).reshape(len(x0), -1, 3)
    sd_mid = col.signed_distance(0.5 * (mid[:, 1:] + mid[:, :-1]).reshape(-1, 3))[0].reshape(len(x0), -1)
    eased_cv = sd < band
    eased = eased_cv.copy()
    eased[:, :-1] |= sd_mid < band
    eased[:, 0] = eased_cv[:, 0] = False
    first = np.argmax(eased[:40], axis=1)
    for hair, k in enumerate(first):
        assert (np.diff(W[hair, :k + 1]) >= 0).all()
    uf = U[np.arange(40), first][:, None]
    # (The guide blends stop there; the surface push may still nudge a CV the blend brought near.)
    assert (W[:40][U[:40] <= uf - falloff] < 1e-3).all()
    ucv = U[np.arange(40), np.argmax(eased_cv[:40], axis=1)][:, None]
    assert (W[:40][(U[:40] > ucv - falloff + 1e-6) & (U[:40] < ucv)] > 0).all()
    assert (W[:40][:, 0] == 0).all()  # roots never move

    # Hairs farther than the band come out bit-identical, weight exactly 0.
    assert (pts[40 * 32:] == interp[40 * 32:]).all() and (w[40 * 32:] == 0).all()


def test_spread_fades_both_ways_and_is_never_below_the_max():
    u = np.linspace(0.0, 1.0, 11)
    targets = np.zeros(11)
    targets[6] = 0.8
    c = collision._spread(np.tile(targets, 2), np.tile(u, 2), np.array([0, 11]), np.array([11, 11]), 0.3)
    x = np.clip(np.abs(u[6] - u) / 0.3, 0, 1)
    np.testing.assert_allclose(c, np.tile(0.8 * (1 - x * x * (3 - 2 * x)), 2), atol=1e-12)
    assert (c[:4] == 0).all() and (c[4:9] > 0).all() and (c[9:11] == 0).all()  # u[3], u[9] = u[6] -+ falloff
    none = collision._spread(np.tile(targets, 2), np.tile(u, 2), np.array([0, 11]), np.array([11, 11]), 0.0)
    np.testing.assert_array_equal(none, np.tile(targets, 2))
    # Several sources: at least their faded max everywhere, at most the p-norm's excess over it.
    many = np.random.default_rng(0).uniform(0, 1, 11) * (np.arange(11) % 3 == 0)
    c = collision._spread(many, u, np.array([0]), np.array([11]), 0.3)
    faded = many[None, :] * (1 - (lambda z: z * z * (3 - 2 * z))(np.clip(np.abs(u[:, None] - u[None, :]) / 0.3, 0, 1)))
    assert (c >= faded.max(axis=1) - 1e-12).all()
    assert (c <= faded.max(axis=1) * 11 ** (1 / collision.SMOOTH_MAX_P) + 1e-12).all()


def test_spread_never_moves_a_cv_farther_than_its_source_moves():
    # One source whose carry is next to it (a blend of 1 moves it 0.01) between CVs whose carries
    # are far (1.0): they must not swing by the source's full blend.
    u = np.linspace(0.0, 1.0, 11)
    sources = np.zeros(11)
    sources[5] = 1.0
    travel = np.ones(11)
    travel[5] = 0.01
    c = collision._spread(sources, u, np.array([0]), np.array([11]), 0.5, travel)
    assert c[5] == 1.0
    moved = c * travel
    assert (moved[np.arange(11) != 5] <= 0.01 + 1e-12).all() and moved[4] > 0
    # Where the neighbours' ways are as short or shorter, the spread is the plain one (to the rounding).
    c = collision._spread(sources, u, np.array([0]), np.array([11]), 0.5, np.full(11, 0.01) * np.where(u < 0.5, 0.5, 1))
    plain = collision._spread(sources, u, np.array([0]), np.array([11]), 0.5)
    np.testing.assert_allclose(c[:5], plain[:5], atol=1e-12)
    assert (c[6:] <= plain[6:]).all() and (c[6:] >= 0.9 * plain[6:]).all()


def test_clearance_target_eases_in_c1():
    offset, band = 0.1, 0.4
    d = np.linspace(-1.0, 1.5, 20001)
    s = collision.clearance_target(d, offset, band)
    floor = collision.CLEARANCE * band  # the quadratic's value where its slope reaches 0
    assert floor > 0  # deep points go strictly beyond offset
    assert (s >= d - 1e-12).all() and (s >= offset + floor - 1e-12).all()
    np.testing.assert_array_equal(s[d >= offset + band], d[d >= offset + band])  # no fix outside the band
    slope = np.diff(s) / np.diff(d)
    assert np.abs(np.diff(slope)).max() < 1e-3  # no jump in the slope anywhere: C1
    assert (s[d < offset + (2.0 * collision.CLEARANCE - 1.0) * band] == offset + floor).all()
    np.testing.assert_array_equal(collision.clearance_target(d, offset, 0.0), np.maximum(d, offset))


def test_resolve_hairs_of_different_lengths(sphere):
    col = Collider(*sphere)
    parts = [hairs_over_sphere(np.array([0.3]), np.array([0.1]), cvs=k) for k in (32, 9, 1, 17)]
    parts.insert(2, hairs_over_sphere(np.array([5.0]), np.array([0.0]), cvs=5))  # far away
    interp, clumped, counts, u = (np.concatenate([p[i] for p in parts]) for i in range(4))
    counts = np.concatenate([counts[:2], [0], counts[2:]])  # and an empty hair
    pts, w, stats = run(interp, clumped, counts, u, col, falloff=0.25)
    assert stats["before"] > 0 and stats["after"] == 0
    assert not colliding(pts, counts, col, 0.0).any()
    far = slice(32 + 9, 32 + 9 + 5)
    assert (pts[far] == interp[far]).all() and (w[far] == 0).all()


def test_resolve_offset_keeps_clearance(sphere):
    col = Collider(*sphere)
    rng = np.random.default_rng(4)
    interp, clumped, counts, u = hairs_over_sphere(rng.uniform(0.05, 0.6, 20), rng.uniform(-0.4, 0.4, 20),
                                                   around=1.5)
    pts, w, stats = run(interp, clumped, counts, u, col, offset=0.1, band=0.2, falloff=0.2)
    assert stats["after"] == 0 and stats["unresolved"] == 0
    assert col.closest(pts)[0].min() >= 0.1 - 1e-4 and not col.inside(pts).any()


def thin_plate():
    """A thin plate every hair's segment pierces between two CVs, with neither CV touching it, and guides that go
    around its edge: (collider, interp, clumped (float32), counts, u)."""
    v, f = box([-1, -1, -0.01], [1, 1, 0.01])
    x0 = np.linspace(-0.5, 0.4, 5)
    z = np.array([1.0, 0.5, -0.5, -1.0])
    interp = CENTRE + np.stack(np.broadcast_arrays(x0[:, None], 0.0, z[None, :]), axis=-1).reshape(-1, 3)
    clumped = interp.copy().reshape(5, 4, 3)
    clumped[:, 1:, 0] = CENTRE[0] + 1.5  # the guide goes around the plate's edge
    return (Collider(v + CENTRE, f), interp.astype(np.float32), clumped.reshape(-1, 3).astype(np.float32),
            np.full(5, 4), np.tile(np.linspace(0, 1, 4), 5))


@pytest.mark.xfail(strict=True, reason="known since the smooth collision pass (docs/collision.md): the guide blend "
                   "takes straight-line steps, which stall on a way that stays inside a thin plate; the surface push "
                   "moves both ends of a chord the same way, so the chord still crosses")
def test_resolve_thin_collider_between_cvs():
    col, interp, clumped, counts, u = thin_plate()
    assert segments_cross(col, interp, counts).sum() == 5
    pts, w, stats = run(interp, clumped, counts, u, col, falloff=0.0, band=0.2)
    assert stats["before"] == 5 and stats["after"] == 0 and stats["unresolved"] == 0
    assert not segments_cross(col, pts, counts).any()


def test_a_penetrating_dominant_guide_falls_back_to_other_guides_then_the_surface(sphere):
    col = Collider(*sphere)
    interp, clumped, counts, u = hairs_over_sphere(np.array([0.2, 0.4, 3.0]), np.array([0.0, 0.1, 0.0]))
    clumped[:64] = interp[:64]  # the first two hairs' dominant guide goes straight through as well
    # Their second guide: clear for hair 0 (around the sphere along -y), through it for hair 1.
    _, second, _, _ = hairs_over_sphere(np.array([0.2, 0.4, 3.0]), np.array([0.0, 0.1, 0.0]), around=1.4)
    second = second.copy()
    second[32:64] = interp[32:64]
    for band in (0.0, 0.2):
        pts, w, stats = run(interp, clumped, counts, u, col, second, falloff=0.25, band=band)
        assert stats["before"] > 0 and stats["after"] == 0 and stats["unresolved"] == 0
        assert stats["other_guides"] > 0 and stats["surface"] > 0
        assert not colliding(pts, counts, col, 0.0).any()
        assert (w[:64].reshape(2, 32)[:, 0] == 0).all() and (pts[[0, 32]] == interp[[0, 32]]).all()
        assert (pts[64:] == interp[64:]).all()


def test_roots_stay_put_when_the_falloff_reaches_them(sphere):
    col = Collider(*sphere)
    # Short hairs starting just above the sphere and cutting through it: falloff 1 reaches every root.
    interp, clumped, counts, u = hairs_over_sphere(np.linspace(0.1, 0.6, 6), np.zeros(6), cvs=12, top=1.2,
                                                   bottom=-1.5)
    pts, w, stats = run(interp, clumped, counts, u, col, falloff=1.0, band=0.3)
    roots = np.arange(6) * 12
    assert stats["after"] == 0 and (w.reshape(6, 12)[:, 1:] > 0).all()
    np.testing.assert_array_equal(pts[roots], interp[roots])
    assert (w[roots] == 0).all()
    # A root inside the collider stays too, and is reported.
    inside_root, clumped2, counts2, u2 = hairs_over_sphere(np.array([0.1]), np.array([0.0]), cvs=8, top=0.5)
    pts, w, stats = run(inside_root, clumped2, counts2, u2, col, falloff=1.0)
    assert (pts[0] == inside_root[0]).all() and stats["unresolved"] == 1 and stats["after"] >= 1


def test_far_apart_colliders_leave_the_space_between_them_alone():
    a_v, a_f = icosphere(level=2, centre=CENTRE + [-10.0, 0, 0])
    b_v, b_f = icosphere(level=2, centre=CENTRE + [10.0, 0, 0])
    col = Collider(np.concatenate([a_v, b_v]), np.concatenate([a_f, b_f + len(a_v)]), parts=[len(a_f), len(b_f)])
    lo, hi = col.bounds
    # Hairs between the two spheres, well inside the box around both.
    interp, clumped, counts, u = hairs_over_sphere(np.linspace(-6.0, 6.0, 9), np.zeros(9), top=0.9, bottom=-0.9)
    assert ((interp >= lo) & (interp <= hi)).all()
    assert not near(interp, counts, col, 0.5).any()
    rays = col.rays
    pts, w, stats = run(interp, clumped, counts, u, col)
    assert col.rays == rays and (pts == interp).all() and (w == 0).all()
    # Hairs through each sphere are near, and get resolved.
    interp, clumped, counts, u = hairs_over_sphere(np.array([-9.8, 10.2]), np.zeros(2))
    np.testing.assert_array_equal(near(interp, counts, col, 0.0), [True, True])
    pts, w, stats = run(interp, clumped, counts, u, col)
    assert stats["before"] > 0 and stats["after"] == 0


def test_the_push_compiled_first_in_a_fresh_process_runs_as_interpreted(monkeypatch, tmp_path):
    # numba compiled a wrong push in some compile orders (its later rounds found nothing short, so it stopped after
    # one): here the push is the first kernel a fresh process compiles, with no cache, and must do what its
    # interpreted code does on the same input.
    calls, push = [], collision._push_kernel

    def interpreted(*args):
        calls.append([a.copy() if isinstance(a, np.ndarray) else a for a in args])
        push.py_func(*args)
        calls[-1] = (calls[-1], [a.copy() if isinstance(a, np.ndarray) else a for a in args])

    monkeypatch.setattr(collision, "_push_kernel", interpreted)
    a_v, a_f = icosphere(level=2, centre=CENTRE + [-10.0, 0, 0])
    b_v, b_f = icosphere(level=2, centre=CENTRE + [10.0, 0, 0])
    col = Collider(np.concatenate([a_v, b_v]), np.concatenate([a_f, b_f + len(a_v)]), parts=[len(a_f), len(b_f)])
    interp, clumped, counts, u = hairs_over_sphere(np.array([-9.8, 10.2]), np.zeros(2))
    run(interp, clumped, counts, u, col)
    (before, after), = calls
    assert after[25].max() > 1  # some window takes more than one round
    with open(tmp_path / "push.pkl", "wb") as fh:
        pickle.dump((before, after), fh)
    script = ("import pickle, sys, numpy as np\n"
              "from usdhair.kernels import collision\n"
              "before, after = pickle.load(open(sys.argv[1], 'rb'))\n"
              "collision._push_kernel(*before)\n"
              "np.testing.assert_array_equal(before[25], after[25])\n"  # the rounds each window took
              "np.testing.assert_allclose(before[0], after[0], rtol=0, atol=1e-9)\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "push.pkl")], env=env, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr[-2000:]


def test_near_excludes_far_hairs(sphere):
    col = Collider(*sphere)
    interp, _, counts, _ = hairs_over_sphere(np.array([0.2, 0.99, 1.5, 40.0]), np.array([0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(near(interp, counts, col, 0.0), [True, True, False, False])
    np.testing.assert_array_equal(near(interp, counts, col, 0.6), [True, True, True, False])
    rays = col.rays
    colliding(interp[-32:], counts[-1:], col, 0.0)
    assert col.rays == rays  # a far hair costs no rays


def hairs_out_of_sphere(n, radius=1.0, lift=0.02, length=0.6, cvs=12, seed=4):
    """n straight hairs rooted lift above a sphere of radius `radius` (at CENTRE), growing along its normal:
    (points (n*cvs, 3) float32, counts, u)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = np.linspace(0.0, length, cvs)
    pts = CENTRE + d[:, None, :] * (radius + lift + s[None, :, None])
    return pts.reshape(-1, 3).astype(np.float32), np.full(n, cvs), np.tile(s / length, n)


def test_hairs_rising_from_a_scalp_inside_the_band_are_left_alone(sphere):
    # The head as collider: every root sits inside the band, every hair box touches the sphere. Hairs that
    # rise from their roots are no candidates (no ray, no query) and come out bit-identical.
    col = Collider(*sphere)
    interp, counts, u = hairs_out_of_sphere(200)
    rays = col.rays
    pts, w, stats = run(interp, interp + 0.3, counts, u, col, offset=0.0, band=0.1)
    assert stats["hairs_near"] == 0 and col.rays == rays
    assert (pts == interp).all() and (w == 0).all() and stats["before"] == 0


def test_the_first_test_keeps_every_hair_the_exact_pass_would_fix(sphere, monkeypatch):
    # Hairs around the sphere, some cutting into it, some rising from roots in the band, some far: the pass
    # with the narrow band's first test gives what it gives with every hair near the sphere treated whole.
    col = Collider(*sphere)
    rng = np.random.default_rng(5)
    x0, y0 = rng.uniform(-1.3, 1.3, 120), rng.uniform(-1.3, 1.3, 120)
    interp, clumped, counts, u = hairs_over_sphere(x0, y0)
    rising, rcounts, ru = hairs_out_of_sphere(60, cvs=32)
    interp, clumped = np.concatenate([interp, rising]), np.concatenate([clumped, rising + 0.2])
    counts, u = np.concatenate([counts, rcounts]), np.concatenate([u, ru])
    pts, w, stats = run(interp, clumped, counts, u, col, offset=0.0, band=0.1)
    assert stats["before"] > 0 and stats["after"] == 0

    def whole(points, counts, u, collider, offset, band, falloff, to_band=None):  # every hair near the sphere, whole
        hairs = np.flatnonzero(near(points, counts, collider, offset + band))
        n = np.asarray(counts)[hairs]
        whole_ = np.stack([np.zeros_like(n), n - 1], axis=1)
        return hairs, np.zeros(len(hairs), dtype=np.int64), n, whole_, whole_

    monkeypatch.setattr(collision, "candidates", whole)
    ref, wref, sref = run(interp, clumped, counts, u, Collider(*sphere), offset=0.0, band=0.1)
    assert sref["hairs_near"] > stats["hairs_near"]
    for key in ("before", "after", "unresolved", "hairs_colliding"):
        assert stats[key] == sref[key]
    np.testing.assert_allclose(pts, ref, atol=1e-6)
    np.testing.assert_allclose(w, wref, atol=1e-6)


def test_the_narrow_band_reads_the_signed_distance(sphere):
    col = Collider(*sphere)
    grid, lo, h, nb = col.band(0.1)
    p, r = random_points(2000, 0.5, 1.5)
    exact = col.signed_distance(p)[0]
    est = np.array([collider._trilinear(grid, lo, 1.0 / h, *q, nb) for q in p])
    inner = np.abs(exact) < 0.1 + h
    assert inner.sum() > 100
    np.testing.assert_allclose(est[inner], exact[inner], atol=collider.BAND_PAD * h)
    assert (est[~inner & (exact > 0)] > 0.1).all() and (est[~inner & (exact < 0)] < -0.1).all()
    # An open mesh (a box open at x = 1) has a band too: within it a lattice point is on the side of the skin its
    # closest point's facet faces (also where an inside ray leaves through the opening); beyond it, inside when in
    # the box, outside off its bounds.
    v, f = box([0, 0, 0], [1, 1, 1])
    open_box = Collider(v, np.delete(f, [2, 3], axis=0))
    g, lo, h, nb = open_box.band(0.1)
    p = lo + h * np.argwhere(np.ones(g.shape, dtype=bool))
    g = g.reshape(-1)
    dist, near, tri = open_box.closest(p)
    np.testing.assert_allclose(np.abs(g), np.minimum(dist, nb), atol=1e-6)
    face = open_box._normals[tri]
    side = ((p - near) * face).sum(axis=1)
    facet = (np.abs(g) < nb) & (np.abs(side) > 0.999 * dist) & (dist > 1e-3)  # closest point inside a facet
    assert facet.sum() > 1000 and ((side[facet] < 0) & (open_box.inside(p[facet]) == 0)).sum() > 100
    np.testing.assert_array_equal(g[facet] < 0, side[facet] < 0)
    far = dist > nb + 1e-6
    in_box, off = (p > 1e-9).all(axis=1) & (p < 1 - 1e-9).all(axis=1), ((p < -1e-9) | (p > 1 + 1e-9)).any(axis=1)
    assert (far & in_box).sum() > 100 and (g[far & in_box] == -nb).all() and (g[far & off] == nb).all()


def grid_mesh(height, n=10, size=2.0):
    """An open n x n grid of quads (two triangles each) over [0, size]^2 at z = height(x, y): (V, 3), (T, 3)."""
    x, y = np.meshgrid(np.linspace(0, size, n + 1), np.linspace(0, size, n + 1), indexing="ij")
    v = np.stack([x, y, height(x, y)], axis=-1).reshape(-1, 3)
    at = lambda i, j: i * (n + 1) + j  # noqa: E731
    f = [t for i in range(n) for j in range(n)
         for t in ((at(i, j), at(i + 1, j), at(i + 1, j + 1)), (at(i, j), at(i + 1, j + 1), at(i, j + 1)))]
    return CENTRE + v, np.array(f)


def scatter_meshes():
    v, f = box([0, 0, 0], [1, 1, 1])
    fin_v = CENTRE + np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, 0.9, 0.3], [0.5, 0.2, -1.0]])
    return {
        "flat grid": grid_mesh(lambda x, y: 0 * x),
        "saddle": grid_mesh(lambda x, y: 0.4 * ((x - 1) ** 2 - (y - 1) ** 2)),
        "folds": grid_mesh(lambda x, y: 0.6 * np.abs(np.sin(3 * x)) - 0.5 * (y > 1) * (y - 1), n=8),
        "coarse sphere": icosphere(level=1),
        "box": box([0, 0, 0], [2, 1, 0.5]),
        "open box": (v, f[2:]),
        "three faces on an edge": (fin_v, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])),
        "soup": soup(60, CENTRE, seed=3),
    }


@pytest.mark.parametrize("name", list(scatter_meshes()))
def test_the_band_scatter_finds_every_lattice_points_nearest_triangle(name):
    # Each triangle visits only its prism widened by how far its corners' and edges' cones reach (_band_grow): every
    # lattice point of the band still gets its exact distance (that of the nearest triangle, found by the BVH).
    v, f = scatter_meshes()[name]
    col = Collider(v, f)
    for reach in (0.1, 0.4):
        g, lo, h, nb = col.band(reach)
        p = lo + h * np.argwhere(np.ones(g.shape, dtype=bool))
        dist, _, _ = col.closest(p)
        assert (dist < nb).sum() > 500
        np.testing.assert_allclose(np.abs(g.reshape(-1)), np.minimum(dist, nb), rtol=0, atol=1e-6)
        grow = col._band_grow(nb, h)
        slack = collider.BAND_SLACK * h
        assert (grow >= slack).all() and (grow <= nb + slack + 1e-12).all()
    spread = (grow - slack) / nb
    rim = ((v[f] - CENTRE)[..., :2] % 2.0 == 0).any(axis=(1, 2))  # a grid's triangles with a corner on its open edge
    if name == "flat grid":  # a plane: the points nearest an inner triangle lie over it; past an open edge, anywhere
        assert spread[~rim].max() < 1e-6 and spread[rim].min() == 1.0
    if name in ("coarse sphere", "saddle"):  # smooth: each reaches past its prism by about its neighbours' angle
        inner = spread if name == "coarse sphere" else spread[~rim]
        assert 0.05 < inner.min() and inner.max() < 0.9
    if name in ("box", "open box", "three faces on an edge"):  # right angles, open edges, a fin: as far as nb
        assert spread.max() == pytest.approx(1.0)


def fan(k, height):
    """A ring of k triangles around the vertex 0 at the origin, the ring's vertex j at angle 2 pi j / k, radius 1,
    height height(angle): (V, 3), (k, 3) wound counter-clockwise seen from +z."""
    a = 2 * np.pi * np.arange(k) / k
    v = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(a), np.sin(a), height(a)], axis=1)])
    return CENTRE + v, np.array([[0, 1 + j, 1 + (j + 1) % k] for j in range(k)])


def every_pair_reach(v, f, normals, tol=collider.CONE_TOLERANCE):
    """_corner_reach_kernel's answer from every pair of a vertex's edges (numpy): (T, 3)."""
    out = np.zeros((len(f), 3))
    for w in range(len(v)):
        at = np.argwhere(f == w)
        ends = np.unique(f[at[:, 0]])
        e = v[ends[ends != w]] - v[w]
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        c = np.cross(e[:, None], e[None]).reshape(-1, 3)
        c = c[np.linalg.norm(c, axis=1) > 1e-12]
        c = np.concatenate([c, -c]) / np.linalg.norm(np.concatenate([c, -c]), axis=1, keepdims=True)
        rays = c[(c @ e.T).max(axis=1) <= tol]
        for t, corner in at:
            d = rays @ normals[t]
            out[t, corner] = 1.0 if ((np.abs(d) <= tol).any() or ((d > 0).any() and (d < 0).any())) else \
                np.sqrt(max(1.0 - np.abs(d).min() ** 2, 0.0)) if len(d) else 0.0
    return out


def test_a_convex_corner_of_any_valence_reaches_from_its_fan_what_every_pair_of_its_edges_says():
    # A convex corner's cone is read from its fan alone (_fan_rays: each triangle's two edges there), at any valence
    # (a cone's apex with 96 triangles: a UV sphere's pole; a tilted one); a saddle's corner is not convex and asks
    # every pair.
    # Either way each corner reaches as far as the crosses of every pair of its edges say.
    for v, f, convex in (fan(96, lambda a: -0.3 + 0 * a) + (True,), fan(7, lambda a: -0.3 - 0.2 * np.cos(a)) + (True,),
                         fan(12, lambda a: 0.5 * np.cos(3 * a)) + (False,)):
        col = Collider(v, f)
        vstart, vtri, vcorner = col._topology_of("around")
        nd = len(f)
        dirs = (v[1:] - v[0]) / np.linalg.norm(v[1:] - v[0], axis=1, keepdims=True)
        other = np.arange(1, nd + 1)
        cand, rays = np.empty((2 * nd, 3)), np.empty((2 * nd, 3))
        got = collider._fan_rays(col.vertices, col.triangles, 0, vstart, vtri, vcorner, dirs, other, nd,
                                 np.empty(nd, dtype=np.int64), cand, collider.CONE_TOLERANCE, rays,
                                 np.empty(2 * nd, dtype=bool))
        assert got == (nd if convex else -2)
        corner = np.empty((len(f), 3))
        faces = col._normals
        convex_ = np.empty(len(v), dtype=bool)
        collider._corner_reach_kernel(col.vertices, col.triangles, faces, (faces * faces).sum(axis=1), vstart, vtri,
                                      vcorner, collider.CONE_TOLERANCE, corner, convex_)
        assert convex_[0] == convex
        np.testing.assert_allclose(corner, every_pair_reach(col.vertices, col.triangles, faces), rtol=0, atol=1e-12)
        if convex:  # about the angle between the apex's faces
            assert corner[:, 0].min() > 0.05
        else:  # its edges rise and fall all around: no point is nearest it (the cone is {0})
            assert (corner[:, 0] == 0).all()


def test_a_deformed_collider_keeps_its_topology_and_answers_as_one_built_anew(sphere):
    v, f = sphere
    col = Collider(v, f)
    assert col.closed()
    col.band(0.2)
    col.closest(CENTRE[None])  # builds the hierarchy (and casts no ray)
    assert col._scene is None  # no ray cast yet: no ray-tracing scene built
    wobble = CENTRE + (v - CENTRE) * (1.0 + 0.2 * np.sin(3 * v[:, :1]))
    moved = col.deformed(wobble)
    fresh = Collider(wobble, f)
    assert moved._topology is col._topology and {"closed", "edges", "edge faces", "around"} <= set(col._topology)
    assert moved.closed() and moved.moved(wobble) is moved
    a, b = moved.band(0.2), fresh.band(0.2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    for x, y in zip(moved._pseudonormals(), fresh._pseudonormals()):
        np.testing.assert_array_equal(x, y)
    # Its hierarchy is the first one's refitted, and finds the same closest points as one built for the new shape.
    p, _ = random_points(500, 0.5, 1.5)
    for x, y in zip(moved.signed_distance(p), fresh.signed_distance(p)):
        np.testing.assert_allclose(x, y, atol=1e-12)
    assert moved._bvh_tree[5] is col._bvh_tree[5] and fresh._bvh_tree[5] is not col._bvh_tree[5]


def test_a_deformed_collider_refits_its_first_colliders_hierarchy_unless_that_grows_its_boxes_too_far(sphere):
    # Every pose of a skin refits the hierarchy of the collider first built for it (built for that one when first
    # asked: a function of the pose and the first collider alone, whichever frames ran before), also one deformed
    # from a deformed one; a pose that scrambles the triangles (whose refitted boxes would grow past REFIT_GROWTH)
    # gets one built anew. Each answers as a collider built at its pose.
    v, f = sphere
    rest = Collider(v, f)
    wobble = CENTRE + (v - CENTRE) * (1.0 + 0.2 * np.sin(3 * v[:, :1]))
    first = rest.deformed(wobble)
    again = first.deformed(CENTRE + (v - CENTRE) * 1.1)
    scrambled = CENTRE + (v[np.random.default_rng(0).permutation(len(v))] - CENTRE) * 0.5
    mixed = again.deformed(scrambled)
    p, _ = random_points(400, 0.0, 1.5)
    for col, pose in ((again, CENTRE + (v - CENTRE) * 1.1), (first, wobble), (mixed, scrambled)):
        fresh = Collider(pose, f)
        d, q, _ = col.closest(p)
        e, r, _ = fresh.closest(p)
        np.testing.assert_array_equal(d, e)
        np.testing.assert_array_equal(q, r)
    assert rest._bvh_tree is not None  # built for the first collider when its first pose asked
    assert first._bvh_tree[5] is rest._bvh_tree[5] and again._bvh_tree[5] is rest._bvh_tree[5]
    boxes, right, first_, count, _, order = rest._bvh()
    refit = np.empty_like(boxes)
    collider._bvh_refit(np.ascontiguousarray(mixed._corners[order]), right, first_, count, refit)
    assert collider._box_area(refit) > collider.REFIT_GROWTH * collider._box_area(boxes)
    assert mixed._bvh_tree[5] is not rest._bvh_tree[5]


def turn(degrees, axis=(1.0, 2.0, 0.5), about=CENTRE, shift=(0.3, -0.2, 0.1)):
    """A rigid motion: the rotation by degrees about axis through about, then shift -> points (n, 3) -> moved."""
    k = np.asarray(axis) / np.linalg.norm(axis)
    K_ = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(degrees)
    Q = np.eye(3) + np.sin(a) * K_ + (1 - np.cos(a)) * K_ @ K_
    return lambda p: (np.asarray(p, dtype=np.float64) - about) @ Q.T + about + np.asarray(shift)


def test_a_moved_collider_answers_as_one_built_there(sphere):
    v, f = sphere
    col = Collider(v, f)
    p, _ = random_points(500, 0.8, 1.3)
    col.signed_distance(p, 0.2)
    col.bound(0.2)
    for motion in (turn(0.0), turn(40.0)):  # a translation, and a turn with one
        moved = col.moved(motion(v))
        assert isinstance(moved, collider.Moved) and moved.rest is col
        fresh = Collider(motion(v), f)
        q = motion(p)
        for a, b in zip(moved.signed_distance(q, 0.2), fresh.signed_distance(q, 0.2)):
            np.testing.assert_allclose(a, b, atol=1e-9)
        np.testing.assert_allclose(moved.closest(q)[1], fresh.closest(q)[1], atol=1e-9)
        np.testing.assert_array_equal(moved.inside(q), fresh.inside(q))
        np.testing.assert_array_equal(moved.crossing(q[:-1], q[1:]), fresh.crossing(q[:-1], q[1:]))
        for a, b in zip(moved.bounds, fresh.bounds):
            np.testing.assert_allclose(a, b, atol=1e-12)
        # The field is the rest one's, read where the point sits in the rest frame (its direction turned along).
        sd, out = moved.field(q, 0.2, 0.3)
        sd0, out0 = col.field(p, 0.2, 0.3)
        np.testing.assert_allclose(sd, sd0, atol=1e-9)
        np.testing.assert_allclose(out, motion(CENTRE + out0) - motion(CENTRE), atol=1e-9)
        # Moved again: fitted to the rest collider, not to the last motion.
        assert moved.moved(turn(10.0)(v)).rest is col
    assert col.moved(v.copy()) is col
    noise = v + 1e-8 * np.random.default_rng(1).normal(size=v.shape)  # float noise: still rigid
    assert col.moved(turn(25.0)(noise)).rest is col
    # Stored as float32 far from the origin (coordinates 1e4 times the size), a turn is still a turn.
    far = Collider(v.astype(np.float32).astype(np.float64) + 1e4, f)
    turned = turn(25.0, about=CENTRE + 1e4)(far.vertices).astype(np.float32)
    assert far.moved(turned).rest is far and far.moved(turned + np.float32(0.01) * (np.arange(len(v)) == 0)[:, None]) is None
    bent = v.copy()
    bent[0] += 0.01
    assert col.moved(bent) is None and col.moved(turn(25.0)(bent)) is None
    mirrored = v.copy()
    mirrored[:, 0] = 2 * CENTRE[0] - mirrored[:, 0]  # the same sphere, mirrored: not a proper motion of its vertices
    assert col.moved(mirrored) is None


def test_a_pose_that_changes_a_vertexs_distance_to_another_is_no_motion_and_costs_no_fit(sphere, monkeypatch):
    # A skin breathing by a part in a thousand changes distances between its vertices far past two tolerances: moved
    # answers None with no fit; a turn, a bent vertex (within the distances' reach of a fit) and a mirror still fit.
    fits = []
    fit = collider.rigid_motion
    monkeypatch.setattr(collider, "rigid_motion", lambda *a: fits.append(1) or fit(*a))
    v, f = sphere
    col = Collider(v, f)
    assert col.moved(CENTRE + (v - CENTRE) * 1.001) is None and not fits
    assert col.moved(turn(25.0)(v)).rest is col and len(fits) == 1
    mirrored = v.copy()
    mirrored[:, 0] = 2 * CENTRE[0] - mirrored[:, 0]
    assert col.moved(mirrored) is None and len(fits) == 2


def test_a_turning_collider_fixes_hairs_as_the_static_one_turned(sphere, monkeypatch):
    builds = []
    build = Collider._build_band
    monkeypatch.setattr(Collider, "_build_band", lambda self, reach: builds.append(reach) or build(self, reach))
    v, f = sphere
    col = Collider(v, f)
    rng = np.random.default_rng(3)
    interp, clumped, counts, u = hairs_over_sphere(rng.uniform(0.05, 0.75, 30), rng.uniform(-0.5, 0.5, 30))
    _, second, _, _ = hairs_over_sphere(rng.uniform(0.05, 0.75, 30), rng.uniform(-0.5, 0.5, 30), around=1.4)
    clumped[:200] = interp[:200]  # some dominant guides go through too: the other guides and the push work as well
    pts0, w0, stats0 = run(interp, clumped, counts, u, col, second, band=0.2, falloff=0.25)
    assert stats0["before"] > 0 and stats0["after"] == 0 and stats0["surface"] > 0 and stats0["other_guides"] > 0
    for degrees in (0.0, 35.0, 120.0):
        motion = turn(degrees)
        moved = col.moved(motion(v))
        pts, w, stats = run(*(motion(x).astype(np.float32) for x in (interp, clumped)), counts, u, moved,
                            motion(second).astype(np.float32), band=0.2, falloff=0.25)
        assert stats["after"] == 0 and abs(stats["before"] - stats0["before"]) <= 2
        # The turned hairs' fix is the static fix turned, to float32 rounding (4 ulp of coordinates about 100; a
        # collider built at the turned pose, its lattice turned against the hairs, differs by about 2e-4).
        np.testing.assert_allclose(pts, motion(pts0), atol=3e-5)
        np.testing.assert_allclose(w, w0, atol=3e-5)
    assert builds == [0.2]  # one band, built for the static pass and read by every turned one


def bound_meshes():
    v, f = box([0, 0, 0], [1, 1, 1])
    return {"sphere": icosphere(3), "box": box([0, 0, 0], [2, 1, 0.5]), "open box": (v, f[2:]),
            "soup": soup(120, CENTRE, seed=8)}


@pytest.mark.parametrize("name", list(bound_meshes()))
@pytest.mark.parametrize("reach", [0.1, 0.3])
def test_the_coarse_bounds_are_lower_bounds_and_read_far_points_far(name, reach):
    # Collider.bound: one value per block of lattice cells, read before the band itself. It is never above the
    # band's trilinear distance where the band measures, nor above the exact distance less the band's trust (the
    # clamp at -nb deep inside); off the lattice the box's distance bounds it; and far from the surface it reads
    # far, so that a CV or a segment there costs one read.
    v, f = bound_meshes()[name]
    col = Collider(v, f)
    grid, lo, h, nb = col.band(reach)
    bound, blo, scale, off, box_lo, box_hi = col.bound(reach)
    assert (blo == lo).all() and bound.nbytes * 32 <= grid.nbytes + 64
    rng = np.random.default_rng(11)
    b_lo, b_hi = col.bounds
    corners = v[f]
    on = corners[rng.integers(0, len(f), 1500)].mean(axis=1) + 0.3 * reach * rng.normal(size=(1500, 3))
    p = np.concatenate([rng.uniform(b_lo - 3.0, b_hi + 3.0, (6000, 3)), on])
    lb = np.array([collider._bound_at(bound, lo, scale, off, *q) for q in p])
    gap = np.array([collider._box_gap(box_lo, box_hi, *q) for q in p])
    lb = np.where(lb == off, np.maximum(lb, gap), lb)
    sd = np.maximum(col.signed_distance(p)[0], -nb)
    pad = collider.BAND_PAD * h
    e = np.array([collider._trilinear(grid, lo, 1.0 / h, *q, np.inf) for q in p])
    measured = np.abs(e) < nb - 1e-6  # not clamped
    assert measured.sum() > 500
    assert (lb[measured] <= e[measured] + 1e-6).all()
    # As far as the band is trusted (a soup's slivers, thinner than a lattice step, are blurred), and always where
    # it is clamped on the side the inside rays take (an open soup's far points take the side of the skin of the
    # band points next to them, which its rays need not agree with).
    trusted = (~measured & ((e < 0) == (sd < 0))) | (np.abs(e - sd) <= pad)
    assert trusted.mean() > 0.8 and (lb[trusted] - pad <= sd[trusted] + 1e-9).all()
    far = sd > nb + 2 * collider.BOUND_BLOCK * h
    assert far.sum() > 1000 and (lb[far] > nb).mean() > 0.9  # the band's clamp alone would read nb - h there


def test_a_segment_is_no_closer_than_its_least(sphere):
    # _least: where the balls the ends clear meet bounds the distance along a segment, tighter than Lipschitz
    # ((e0 + e1 - length) / 2) for one that runs along the surface.
    col = Collider(*sphere)
    grid, lo, h, nb = col.band(0.3)
    pad = collider.BAND_PAD * h
    rng = np.random.default_rng(12)
    a, _ = random_points(400, 1.05, 1.6, seed=13)
    b = a + rng.normal(size=(400, 3)) * rng.uniform(0.05, 1.2, (400, 1))
    t = np.linspace(0.0, 1.0, 65)
    along = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    e = np.array([[collider._trilinear(grid, lo, 1.0 / h, *q, nb) for q in seg] for seg in along])
    exact = col.signed_distance(along.reshape(-1, 3))[0].reshape(e.shape)
    inband = (np.abs(e) < nb - h).all(axis=1)
    assert inband.sum() > 100
    length = np.linalg.norm(b - a, axis=1)
    least = np.array([collision._least(x[0], x[-1], l, pad) for x, l in zip(e, length)])
    assert (least[inband] <= e[inband].min(axis=1) + 1e-9).all()
    assert (least[inband] + pad <= exact[inband].min(axis=1) + 1e-9).all()
    # Along the surface, 0.25 above it: the ends' balls meet well above the surface.
    p0, p1 = (CENTRE + 1.25 * np.array([0.0, s * np.sin(0.15), np.cos(0.15)]) for s in (1.0, -1.0))
    e0, e1 = (collider._trilinear(grid, lo, 1.0 / h, *q, nb) for q in (p0, p1))
    length = np.linalg.norm(p1 - p0)
    assert 0.5 * (e0 + e1 - length) - 2 * pad < 0.1 < collision._least(e0, e1, length, pad)


def reference_windows(points, counts, u, col, offset, band, falloff):
    """The first test by its definition, sample by sample: every CV, every segment's midpoint, and the levels of
    points _samples fades in on long segments (level L >= 2 once the segment is longer than 4 band 2^(L - 2), the
    guides' samples, or than band 2^(L - 2) where its midpoint reads within offset + band / 2, the push's), each
    read from the band (_estimate) and asked _wants -> (first, last, inner) per hair as candidates names them."""
    reach = offset + band
    grid, lo, h, nb = col.band(reach)
    pad, knee = collider.BAND_PAD * h, collision.GUIDE_EASE * band
    quick = nb - 0.5 * np.sqrt(3.0) * h - pad
    est = lambda q: collider._estimate(grid, lo, 1.0 / h, *q, nb, nb, quick)  # noqa: E731
    starts = np.cumsum(counts) - counts
    out = {}
    for hh, (s0, n) in enumerate(zip(starts, counts)):
        x = points[s0:s0 + n].astype(np.float64)
        root = est(x[0])
        hits = [0] if root < offset + pad else []
        arc = 0.0
        for j in range(1, n):
            length = float(np.linalg.norm(x[j] - x[j - 1]))
            fine = est(0.5 * (x[j - 1] + x[j])) < offset + 0.5 * band + pad  # the push samples finer
            level, k = 1, 1
            while level <= collision.SUBDIVISIONS:
                if level >= 2 and length <= (1.0 if fine else 4.0) * band * 2.0 ** (level - 2):
                    break
                for m in range(k):
                    t = (2.0 * m + 1.0) / (2.0 * k)
                    if collision._wants(est(x[j - 1] + t * (x[j] - x[j - 1])), root, arc + t * length, offset, band,
                                        knee, pad):
                        hits += [j - 1, j]
                level, k = level + 1, 2 * k
            arc += length
            if collision._wants(est(x[j]), root, arc, offset, band, knee, pad):
                hits.append(j)
        if hits:
            a, b = min(hits), max(hits)
            f, l = a, b
            while f > 0 and u[s0 + f] > u[s0 + a] - falloff:
                f -= 1
            while l < n - 1 and u[s0 + l] < u[s0 + b] + falloff:
                l += 1
            out[hh] = (max(f - 1, 0), min(l + 1, n - 1), a, b)
    return out


def first_test_hairs(sphere, case):
    """The collider (vertices, triangles) and hairs (points float32, counts, u) of the first test's cases: hairs of
    long segments (up to 6 levels of samples between CVs) over and through the collider, two whose only contact is
    inside a segment (at t = 1/2 and 1/4: the 42nd and 41st from last), 40 rising from roots in the band (last)."""
    v, f = sphere if case == "sphere" else box(CENTRE - [1.0, 1.0, 0.6], CENTRE + [1.0, 1.0, 0.6])
    rng = np.random.default_rng(14)
    hairs, counts = [], []
    for _ in range(150):
        n = rng.integers(2, 9)
        start = CENTRE + rng.normal(size=3) * 1.4
        steps = rng.normal(size=(n - 1, 3)) * rng.choice([0.05, 0.3, 1.0, 3.0])
        hairs.append(np.concatenate([[start], start + np.cumsum(steps, axis=0)]))
        counts.append(n)
    # Segments whose only contact is inside them: the chord passes 0.05 into the collider at t = 1/2 and t = 1/4.
    top = 0.95 if case == "sphere" else 0.55
    for t in (0.5, 0.25):
        a, b = CENTRE + [-2.0, 0.0, top], CENTRE + [2.0, 0.0, top]
        shift = (b - a) * (0.5 - t)
        hairs.append(np.array([a + shift - [0, 0, -2.0], a + shift, b + shift]))
        counts.append(3)
    rising, rcounts, ru = hairs_out_of_sphere(40, cvs=8, length=1.0)
    points = np.concatenate([np.concatenate(hairs), rising]).astype(np.float32)
    counts = np.concatenate([counts, rcounts])
    u = np.concatenate([np.concatenate([np.linspace(0, 1, c) for c in counts[:-40]]), ru])
    return (v, f), points, counts, u


@pytest.mark.parametrize("case", ["sphere", "box"])
def test_the_first_test_names_every_hair_and_window_its_samples_ask_for(sphere, case):
    # The first test, pruned by its bounds, names exactly the hairs and windows that asking every sample names.
    mesh, points, counts, u = first_test_hairs(sphere, case)
    col = Collider(*mesh)
    for offset, band in ((0.0, 0.1), (0.05, 0.3)):
        ref = reference_windows(points, counts, u, col, offset, band, 0.25)
        hairs_, first, count, inner, _ = collision.candidates(points, counts, u, col, offset, band, 0.25)
        got = {int(hh): (int(a), int(a + c - 1), int(a + i0), int(a + i1))
               for hh, a, c, (i0, i1) in zip(hairs_, first, count, inner)}
        assert got == ref
        assert len(ref) > 20 and len(counts) - 40 - 2 in ref and len(counts) - 40 - 1 in ref
        if offset == 0.0 and case == "sphere":
            assert not any(hh >= len(counts) - 40 for hh in ref)  # rising from the scalp: no candidate


def test_the_first_test_reads_a_rigidly_moved_collider_in_its_rest_frame(sphere):
    # A collider that only turned and moved keeps its band: candidates on the hairs where they are now, read through
    # to_band (R, t) into the collider's rest frame, names the same hairs and windows as the hairs moved back to the
    # rest frame against the collider there; without to_band, the rest-frame collider names other hairs.
    mesh, points, counts, u = first_test_hairs(sphere, "box")
    col = Collider(*mesh)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    q = np.eye(3) + np.sin(0.7) * k + (1.0 - np.cos(0.7)) * k @ k  # 40 degrees about axis
    shift = np.array([0.4, -0.3, 0.2])
    now = ((points.astype(np.float64) - CENTRE) @ q.T + CENTRE + shift).astype(np.float32)
    rest = ((now.astype(np.float64) - CENTRE - shift) @ q + CENTRE).astype(np.float32)  # R = q^T, t below
    to_band = (q.T, CENTRE - q.T @ (CENTRE + shift))
    for offset, band in ((0.0, 0.1), (0.05, 0.3)):
        want = collision.candidates(rest, counts, u, col, offset, band, 0.25)
        got = collision.candidates(now, counts, u, col, offset, band, 0.25, to_band=to_band)
        assert len(want[0]) > 20
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
        plain = collision.candidates(now, counts, u, col, offset, band, 0.25)
        assert not np.array_equal(plain[0], want[0])


@pytest.mark.parametrize("case", ["sphere", "box"])
def test_the_first_test_proves_clear_what_lies_outside_near_and_the_counts_skip_it(sphere, case):
    # Outside its windows' near CVs, every CV and every point of every segment is farther than offset + band from the
    # surface (exact distances, 64 points a segment); the counts given near (which ask nothing there) say exactly
    # what colliding says of the windows, and near leaves out CVs of some windows.
    mesh, points, counts, u = first_test_hairs(sphere, case)
    col = Collider(*mesh)
    starts_all = np.cumsum(counts) - counts
    for offset, band in ((0.0, 0.1), (0.05, 0.3)):
        hairs_, first, count, inner, near_ = collision.candidates(points, counts, u, col, offset, band, 0.25)
        assert ((near_[:, 0] <= inner[:, 0]) & (inner[:, 1] <= near_[:, 1])).all()
        assert ((near_[:, 0] >= 0) & (near_[:, 1] < count)).all()
        t = np.linspace(0.0, 1.0, 64)[:, None]
        proved = 0
        for hh, a, c, (n0, n1) in zip(hairs_, first, count, near_):
            x = points[starts_all[hh] + a:starts_all[hh] + a + c].astype(np.float64)
            for j in [j for j in range(c) if j < n0 or j > n1]:
                proved += 1
                p = x[[j]] if j == 0 else x[j - 1] + t * (x[j] - x[j - 1])  # CV j and the segment arriving at it
                assert (np.abs(col.signed_distance(p)[0]) >= offset + band).all()
        assert proved >= 10
        cv = collision._ranges(starts_all[hairs_] + first, count)
        x = points[cv].astype(np.float64)
        starts = np.cumsum(count) - count
        point, segment, _ = collision._contacts(col, x, starts, count, offset, offset + band, near=near_)
        np.testing.assert_array_equal(point | segment, colliding(points[cv], count, col, offset))


def test_the_pass_counts_exactly_what_colliding_says(sphere):
    # before and after are exact (rays and the BVH) though asked only near contact, and after again only where
    # the fix moved a CV far enough to matter: a root inside the sphere (unresolved) and a thin plate's chords
    # (which the fix leaves crossing) keep after above 0.
    col = Collider(*sphere)
    rng = np.random.default_rng(15)
    interp, clumped, counts, u = hairs_over_sphere(rng.uniform(-1.2, 1.2, 60), rng.uniform(-1.2, 1.2, 60), cvs=16)
    inside, clumped2, counts2, u2 = hairs_over_sphere(np.array([0.1, -0.2]), np.array([0.0, 0.3]), cvs=8, top=0.5)
    interp, clumped = np.concatenate([interp, inside]), np.concatenate([clumped, clumped2])
    counts, u = np.concatenate([counts, counts2]), np.concatenate([u, u2])
    for offset, band in ((0.0, 0.1), (0.05, 0.2)):
        pts, w, stats = run(interp, clumped, counts, u, col, offset=offset, band=band)
        assert stats["before"] == colliding(interp, counts, col, offset).sum() > 0
        assert stats["after"] == colliding(pts, counts, col, offset).sum() >= 2 and stats["unresolved"] == 2
    plate, interp, clumped, counts, u = thin_plate()
    pts, w, stats = run(interp, clumped, counts, u, plate, falloff=0.0, band=0.2)
    assert stats["before"] == colliding(interp, counts, plate, 0.0).sum() == 5
    assert stats["after"] == colliding(pts, counts, plate, 0.0).sum() > 0


def test_the_counts_ask_again_only_what_moved_and_still_answer_exactly(sphere):
    # _contacts on CVs moved since an earlier call (some into the sphere, some a little, most not at all) answers
    # exactly what colliding says of them, CV by CV, though it asks only the moved CVs whose move could matter.
    col = Collider(*sphere)
    rng = np.random.default_rng(16)
    interp, _, counts, _ = hairs_over_sphere(rng.uniform(-1.5, 1.5, 80), rng.uniform(-1.5, 1.5, 80), cvs=12,
                                             top=1.6, bottom=-1.6)
    a = interp.astype(np.float64)
    starts = np.cumsum(counts) - counts
    for offset in (0.0, 0.05):
        point, segment, then = collision._contacts(col, a, starts, counts, offset, offset + 0.2)
        np.testing.assert_array_equal(point | segment, colliding(interp, counts, col, offset))
        x = a.copy()
        moved = rng.random(len(x)) < 0.3
        moved[starts] = False
        x[moved] += rng.normal(size=(moved.sum(), 3)) * rng.choice([1e-3, 0.05, 0.5], (moved.sum(), 1))
        rays = col.rays
        point, segment, _ = collision._contacts(col, x, starts, counts, offset, offset + 0.2, then)
        asked = col.rays - rays
        np.testing.assert_array_equal(point | segment, colliding(x, counts, col, offset))
        assert (point | segment)[moved].any() and asked < 2 * moved.sum()


def test_the_counts_ask_no_ray_of_long_segments_that_run_clear_along_the_surface(sphere):
    # Chords 0.8 long between CVs 0.2 above the sphere sag to about 0.13 above it: no bound from the ends or the
    # midpoint proves them clear, their halves' halves do; a chord cut through the sphere is still asked, and found.
    col = Collider(*sphere)
    angle = 2.0 * np.arcsin(0.4 / 1.2)
    turn = np.arange(6) * angle
    hairs = [CENTRE + 1.2 * np.stack([np.cos(turn + a), np.sin(turn + a), np.zeros(6)], axis=1)
             for a in np.linspace(0.0, 2.0 * np.pi, 7)[:-1]]
    x = np.concatenate(hairs)
    counts = np.full(len(hairs), 6)
    starts = np.cumsum(counts) - counts
    rays = col.rays
    point, segment, _ = collision._contacts(col, x, starts, counts, 0.0, 0.2)
    assert col.rays == rays and not (point | segment).any()
    assert not colliding(x.astype(np.float32), counts, col, 0.0).any()
    x[2] = CENTRE + 0.9 * (x[2] - CENTRE) / 1.2  # into the sphere: its point and both chords collide
    point, segment, _ = collision._contacts(col, x, starts, counts, 0.0, 0.2)
    np.testing.assert_array_equal(point | segment, colliding(x.astype(np.float32), counts, col, 0.0))
    assert (point | segment)[1:4].tolist() == [False, True, True] and col.rays > rays


def test_the_counts_take_cvs_and_chords_deep_inside_a_closed_collider_without_a_ray(sphere):
    # Hairs deep inside the sphere (its band puts every CV and every chord far more than its trust inside): every CV
    # collides and no chord crosses, as colliding says, at no ray; the same hair half out is still asked.
    col = Collider(*sphere)
    turn = np.linspace(0.0, 2.0, 8)
    x = np.concatenate([CENTRE + r * np.stack([np.cos(turn), np.sin(turn), np.full(8, 0.1)], axis=1)
                        for r in (0.5, 0.7)])
    counts = np.array([8, 8])
    starts = np.array([0, 8])
    rays = col.rays
    point, segment, _ = collision._contacts(col, x, starts, counts, 0.0, 0.2)
    assert col.rays == rays and point.all() and not segment.any()
    np.testing.assert_array_equal(point | segment, colliding(x.astype(np.float32), counts, col, 0.0))
    x[4:8] = CENTRE + (x[4:8] - CENTRE) * 2.5  # out through the surface
    point, segment, _ = collision._contacts(col, x, starts, counts, 0.0, 0.2)
    assert col.rays > rays and segment[4]
    np.testing.assert_array_equal(point | segment, colliding(x.astype(np.float32), counts, col, 0.0))
