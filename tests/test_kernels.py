"""Kernel behaviour on synthetic data: curves, connectivity, binding, weights."""

import numpy as np
from scipy.spatial import Delaunay

from conftest import grid_roots
from usdhair.kernels import binding, connectivity, curves, weights


def test_arc_length_params_follow_length_not_index():
    pts = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0], [0, 0, 0], [0, 0, 2]], float)
    u = curves.arc_length_params(pts, np.array([4, 2]))
    np.testing.assert_allclose(u, [0, 0.25, 0.75, 1, 0, 1])


def test_lerp_indices_find_points_by_arc_length():
    pts = np.array([[0, 0, 0], [1, 0, 0], [3, 0, 0], [0, 5, 0], [0, 6, 0]], float)
    counts = np.array([3, 2])
    u = curves.arc_length_params(pts, counts)
    i0, t = curves.lerp_indices(u, counts, np.array([0, 0, 0, 1]), np.array([0.0, 0.5, 1.0, 0.5]))
    np.testing.assert_allclose(curves.lerp(pts, i0, t), [[0, 0, 0], [1.5, 0, 0], [3, 0, 0], [0, 5.5, 0]])


def jittered(n=12, jitter=0.2, seed=0):
    rng = np.random.default_rng(seed)
    return grid_roots(n, n) + np.column_stack([rng.uniform(-jitter, jitter, (n * n, 2)), np.zeros(n * n)])


def test_flat_patch_keeps_the_delaunay_interior():
    roots = jittered()
    tris = connectivity.triangulate_roots(roots)
    full = Delaunay(roots[:, :2]).simplices
    assert len(tris) >= 0.93 * len(full)
    # Every interior point of the patch is covered: the kept triangles' area is nearly the hull's.
    def area(t):
        p = roots[t]
        return 0.5 * np.abs(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2]).sum()
    assert area(tris) >= 0.97 * area(full)


def test_parting_is_not_bridged():
    roots = grid_roots(12, 10)
    roots = roots[(roots[:, 0] < 4.5) | (roots[:, 0] > 6.5)]  # two empty columns: a 3-spacing parting
    tris = connectivity.triangulate_roots(roots)
    side = roots[:, 0] < 5.0
    assert len(tris) == 2 * 2 * 4 * 9  # both 5 x 10 sides fully triangulated
    assert not (side[tris].any(axis=1) & ~side[tris].all(axis=1)).any()


def test_separate_patches_are_not_bridged():
    a = jittered(6, seed=1)
    b = jittered(6, seed=2) + [9.0, 2.0, 0.0]
    roots = np.concatenate([a, b])
    tris = connectivity.triangulate_roots(roots)
    first = np.arange(len(roots)) < len(a)
    assert not (first[tris].any(axis=1) & ~first[tris].all(axis=1)).any()
    assert first[tris].all(axis=1).sum() > 40 and (~first[tris]).all(axis=1).sum() > 40


def cap(n=400, below=0.4):
    """Fibonacci points on the unit sphere with y > -below: past the equator, like a head."""
    i = np.arange(n) + 0.5
    y = 1 - i / n * (1 + below)
    r = np.sqrt(1 - y * y)
    a = np.pi * (3 - np.sqrt(5)) * i
    return np.column_stack([r * np.cos(a), y, r * np.sin(a)])


def test_head_cap_without_uvs_triangulates_the_surface():
    roots = cap() * 10.0 + [1.0, 2.0, 3.0]
    tris = connectivity.triangulate_roots(roots)
    p = roots[tris]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    radial = p.mean(axis=1) - [1.0, 2.0, 3.0]
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    # Triangles lie on the surface (normals radial, one orientation) and tile it (Euler: ~2n).
    assert (np.abs((normal * radial).sum(axis=1)) > 0.95).all()
    assert len(tris) > 1.9 * len(roots) - 80
    signs = np.sign((normal * radial).sum(axis=1))
    assert (signs == signs[0]).all()
    # A plain x,y Delaunay folds the cap over itself past the equator: that is what this avoids.
    naive = Delaunay(roots[:, [0, 2]]).simplices
    q = roots[naive]
    n2 = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    r2 = q.mean(axis=1) - [1.0, 2.0, 3.0]
    r2 /= np.linalg.norm(r2, axis=1, keepdims=True)
    assert (np.abs((n2 * r2).sum(axis=1)) < 0.5).any()


def test_uvs_drive_the_triangulation_when_given():
    # A cylinder patch: unfolded by its UVs, not by a sphere fit.
    theta, h = np.meshgrid(np.linspace(0, 1.5 * np.pi, 16), np.linspace(0, 3, 6), indexing="ij")
    roots = np.column_stack([np.cos(theta.ravel()), np.sin(theta.ravel()), h.ravel()])
    uv = np.column_stack([theta.ravel(), h.ravel()])
    tris = connectivity.triangulate_roots(roots, uv)
    assert len(tris) == 2 * 15 * 5


def test_binding_reproduces_inside_roots_and_clamps_outside():
    guide_roots = jittered(6)
    tris = connectivity.triangulate_roots(guide_roots)
    rng = np.random.default_rng(4)
    inside = np.column_stack([rng.uniform(0.5, 4.5, (200, 2)), np.zeros(200)])
    g, w = binding.bind(inside, guide_roots, tris)
    np.testing.assert_allclose((w[:, :, None] * guide_roots[g]).sum(axis=1), inside, atol=1e-5)
    outside = np.array([[-3.0, 2.0, 0.5], [2.0, 9.0, -1.0]])
    g, w = binding.bind(outside, guide_roots, tris)
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-6)
    assert (guide_roots[g][:, :, 0].mean(axis=1)[0] < 1.0) and (guide_roots[g][:, :, 1].mean(axis=1)[1] > 3.5)


def test_weights_pipeline_stays_a_partition_of_unity():
    rng = np.random.default_rng(0)
    bary = rng.dirichlet([1, 1, 1], 1000).T.astype(np.float32)
    dom = np.argmax(bary, axis=0).astype(np.int8)
    ids = rng.integers(0, 3, (3, 1000))
    mask = weights.same_clump(ids, dom)
    blend = rng.random(1000).astype(np.float32)
    w = weights.combine(bary, weights.onehot(dom), mask, blend=blend)
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-6)
    assert (w[~mask] == 0).all()
    full = weights.combine(bary, weights.onehot(dom), mask, blend=np.ones(1000, np.float32))
    np.testing.assert_array_equal(full, np.eye(3, dtype=np.float32)[dom].T)
    np.testing.assert_array_equal(weights.combine(bary, weights.onehot(dom), None, blend=np.zeros(1000, np.float32)), bary)


def test_guide_table_turns_with_the_guide_and_keeps_the_direction_over_a_zero_length_segment():
    """Straight guide up z (normal x) turned 90 degrees about x: tangent -y, normal x, binormal z;
    a repeated sample (zero-length segment) keeps the previous tangent."""
    from usdhair.kernels import frames

    rest = np.zeros((1, 4, 3))
    rest[0, :, 2] = [0.0, 1.0, 2.0, 2.0]
    root = np.array([[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]])  # columns z, x, y
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # z -> -y, y -> z
    at_rest = frames.guide_table(rest, root, frames.RestFrames(rest, root))
    np.testing.assert_allclose(at_rest[3:].T, np.tile([0, 0, 1, 1, 0, 0, 0, 1, 0], (4, 1)), atol=1e-12)
    now = frames.guide_table(rest @ turn.T + 5.0, turn @ root, frames.RestFrames(rest, root), out_dtype=np.float32)
    assert now.dtype == np.float32 and now.shape == (12, 4)
    np.testing.assert_allclose(now[:3].T, rest[0] @ turn.T + 5.0, atol=1e-6)
    np.testing.assert_allclose(now[3:].T, np.tile([0, -1, 0, 1, 0, 0, 0, 0, 1], (4, 1)), atol=1e-6)


def test_scalp_frames_times_a_local_frame_and_identity_without_neighbours():
    from usdhair.kernels import frames

    rng = np.random.default_rng(3)
    points = rng.normal(size=(12, 3))
    index = np.array([0, 4, 8])
    neighbors = np.array([[1, 2], [2, 0], [-1, -1]])
    local = np.linalg.qr(rng.normal(size=(3, 3, 3)))[0]
    scalp = frames.scalp_frames(points[index], neighbors)
    np.testing.assert_allclose(np.einsum("gia,gja->gij", scalp, scalp), np.broadcast_to(np.eye(3), (3, 3, 3)),
                               atol=1e-12)
    e1 = points[4] - points[0]
    np.testing.assert_allclose(scalp[0, :, 0], e1 / np.linalg.norm(e1), atol=1e-12)
    np.testing.assert_allclose(scalp[0, :, 2] @ (points[8] - points[0]), 0.0, atol=1e-12)  # normal to the triangle
    np.testing.assert_array_equal(scalp[2], np.eye(3))
    np.testing.assert_allclose(frames.scalp_frames(points, neighbors, local, index), scalp @ local, atol=1e-12)
