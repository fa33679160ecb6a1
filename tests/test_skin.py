"""DESIGN.md "Skin attachment": render roots on a deforming hair:scalp, root frames from the skin.

A flat patch groom (conftest.Groom) grows from a fine grid mesh, the scalp; the skin bends round
the y axis beyond x = BEND_FROM (an isometric roll, so each skin point moves rigidly and the
right answer is known: a hair skinned with its root is rotated by the roll's angle there), and
the guides ride the skin rigidly with their roots.
"""

import numpy as np
import pytest

from conftest import Groom, edit, random_rigid, write_stage
from pxr import Sdf, Usd, UsdGeom, Vt
from usdhair import authoring, tokens
from usdhair.kernels import skin
from usdhair.resolver import PrimResolver

HAIR = "/World/Groom/Hair"
GUIDES = "/World/Sim/Guides"
SCALP = "/World/Groom/Scalp"
STEP = 0.25  # scalp grid spacing
BEND_FROM, RADIUS = 1.5, 2.0  # the skin rolls round the y axis from x = BEND_FROM, radius RADIUS at full bend
FRAMES = 5


def scalp_grid(nx=5, ny=4, margin=0.5):
    """(points (V, 3), faceVertexCounts, faceVertexIndices, (columns, rows)) a quad grid on z = 0 covering the
    guide grid of Groom(nx, ny)."""
    xs = np.arange(-margin, nx - 1 + margin + 1e-9, STEP)
    ys = np.arange(-margin, ny - 1 + margin + 1e-9, STEP)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(len(xs) - 1), np.arange(len(ys) - 1), indexing="ij")
    a = i * len(ys) + j
    quads = np.stack([a, a + len(ys), a + len(ys) + 1, a + 1], axis=-1).reshape(-1, 4)
    return pts, np.full(len(quads), 4), quads.ravel(), (len(xs), len(ys))


def rotation(amount, x):
    """(3, 3) the skin's rotation at x under roll(amount): about -y by the angle rolled up to x."""
    phi = amount / RADIUS * max(x - BEND_FROM, 0.0)
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def roll(points, amount, rigid_from=None):
    """The skin's deformation: beyond x = BEND_FROM the sheet z = 0 rolls up round the y axis (curvature
    amount / RADIUS, lengths kept). points (..., 3); each moves with the skin point below it, or, given
    rigid_from (..., 3) (roots on the sheet), by the rigid motion the roll gives the skin there (a hair or
    a guide skinned with its root)."""
    points = np.asarray(points, dtype=np.float64)
    at = points if rigid_from is None else np.asarray(rigid_from, dtype=np.float64)
    k = amount / RADIUS
    s = np.maximum(at[..., 0] - BEND_FROM, 0.0)
    phi = k * s
    c, sn = np.cos(phi), np.sin(phi)
    bx = BEND_FROM + (np.sin(phi) / k if k > 0 else s)
    bz = (1.0 - np.cos(phi)) / k if k > 0 else np.zeros_like(s)
    rolled = at[..., 0] > BEND_FROM
    base = np.stack([np.where(rolled, bx, at[..., 0]), at[..., 1], np.where(rolled, bz, 0.0)], axis=-1)
    d = points - np.stack([at[..., 0], at[..., 1], np.zeros_like(s)], axis=-1)
    rx = c * d[..., 0] - sn * d[..., 2]
    rz = sn * d[..., 0] + c * d[..., 2]
    return base + np.stack([rx, d[..., 1], rz], axis=-1)


def skinned_stage(path, g, amounts, scalp_motion=None, guide_motion=None):
    """A shot of groom g with the scalp grid under it: frame f + 1 rolls the skin by amounts[f] (or
    moves it by scalp_motion(points, f)), the guides ride it with their roots (or guide_motion(points, f))."""
    spts, fc, fvi, _ = scalp_grid()
    G, K = g.guides.shape[:2]
    roots = np.repeat(g.guide_roots, K, axis=0)
    frames = {}
    for f, a in enumerate(amounts):
        frames[f + 1] = (guide_motion(g.guide_rest, f) if guide_motion else roll(g.guide_rest, a, rigid_from=roots))
    write_stage(path, g, frames=frames)

    def author(stage):
        mesh = UsdGeom.Mesh.Define(stage, SCALP)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(spts.astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([int(c) for c in fc]))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in fvi]))
        for f, a in enumerate(amounts):
            moved = scalp_motion(spts, f) if scalp_motion else roll(spts, a)
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(moved.astype(np.float32)), f + 1)
        stage.GetPrimAtPath(HAIR).CreateRelationship(tokens.SCALP).SetTargets([mesh.GetPath()])

    edit(path, author)
    return path


def on_grid_skin(roots, moved):
    """Where each root's point of the scalp grid is in the moved grid (the point's bilinear... its triangle's
    barycentric mix of the fan-triangulated quad it lies in, computed here from the grid's layout)."""
    spts, _, fvi, (nxv, nyv) = scalp_grid()
    quads = fvi.reshape(-1, 4)
    qi = np.floor((roots[:, 0] - spts[0, 0]) / STEP).astype(int)
    qj = np.floor((roots[:, 1] - spts[0, 1]) / STEP).astype(int)
    quad = quads[qi * (nyv - 1) + qj]  # corners a (x, y), b (x+1, y), c (x+1, y+1), d (x, y+1)
    fx = (roots[:, 0] - spts[quad[:, 0], 0]) / STEP
    fy = (roots[:, 1] - spts[quad[:, 0], 1]) / STEP
    lower = fx >= fy  # triangle (a, b, c) else (a, c, d)
    w_a = np.where(lower, 1.0 - fx, 1.0 - fy)
    w_b = np.where(lower, fx - fy, 0.0)
    w_c = np.where(lower, fy, fx)
    w_d = np.where(lower, 0.0, fy - fx)
    m = moved[quad]
    return w_a[:, None] * m[:, 0] + w_b[:, None] * m[:, 1] + w_c[:, None] * m[:, 2] + w_d[:, None] * m[:, 3]


def resolve(path, frames=FRAMES):
    stage = Usd.Stage.Open(str(path))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    r.stage = stage  # kept open while the resolver is used
    return r, np.array([r.points(f) for f in range(1, frames + 1)])


AMOUNTS = np.linspace(0.0, 1.0, FRAMES)


@pytest.fixture
def groom():
    return Groom(nx=5, ny=4, guide_cvs=10, hair_cvs=8, hairs=150, curl=0.1)


def test_roots_sit_on_the_deformed_skin_and_leave_it_along_the_skins_frame(tmp_path, groom):
    """Rolled by up to 0.75 rad under the hairs, the roots sit on their rest point of the deformed scalp to float precision
    (the guides' carry alone left them up to 0.14 away), and each hair leaves the skin in the direction the
    skin turned its rest first segment to (within 3 degrees: 1.9 here; 9.2 from the guides' carry alone)."""
    path = skinned_stage(tmp_path / "shot.usda", groom, AMOUNTS)
    r, out = resolve(path)
    assert r.skin is not None
    starts = np.concatenate([[0], np.cumsum(groom.counts)[:-1]])
    spts = scalp_grid()[0]
    rest_first = groom.rest[starts + 1] - groom.rest[starts]
    for f, a in enumerate(AMOUNTS):
        expected = on_grid_skin(groom.hair_roots, roll(spts, a))
        np.testing.assert_allclose(out[f][starts], expected, atol=2e-6)
        want = np.einsum("hij,hj->hi", np.array([rotation(a, x) for x in groom.hair_roots[:, 0]]), rest_first)
        got = out[f][starts + 1] - out[f][starts]
        cos = (want * got).sum(1) / np.linalg.norm(want, axis=1) / np.linalg.norm(got, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 3.0, f


def test_rigid_scalp_motion_moves_the_hair_rigidly(tmp_path, groom):
    """The skin and the guides moved by one rigid motion (any rotation, any translation) move every
    render CV by it: the skin's correction is then the identity."""
    R, shift = random_rigid()

    def motion(pts, f):
        return pts if f == 0 else pts @ R.T + shift * f

    path = skinned_stage(tmp_path / "shot.usda", groom, AMOUNTS, scalp_motion=motion, guide_motion=motion)
    r, out = resolve(path)
    assert r.skin is not None
    for f in range(FRAMES):
        np.testing.assert_allclose(out[f], motion(groom.rest, f), atol=2e-4)


def test_a_guide_next_to_bending_neighbours_does_not_turn(tmp_path, groom):
    """The guides at x = 1 sit on flat skin, their neighbours at x = 2 on skin that rolls: their root
    frames stay their rest frames (from neighbouring roots, they turned with the roll)."""
    path = skinned_stage(tmp_path / "shot.usda", groom, AMOUNTS)
    r, _ = resolve(path, 1)
    M = r.transfer.grid_size
    flat = np.flatnonzero(groom.guide_roots[:, 0] == 1.0)
    rest = r.transfer.rest_frames.frames[flat, 0]
    r.points(FRAMES)
    table = r.engine.table.astype(np.float64)
    frames = table[3:12, flat * M].T.reshape(-1, 3, 3).transpose(0, 2, 1)
    np.testing.assert_allclose(frames, rest, atol=1e-6)


def test_without_an_animated_scalp_nothing_changes(tmp_path, groom):
    """A scalp whose points are not time-sampled is the rest-time scalp of today: no skin, same points."""
    path = skinned_stage(tmp_path / "shot.usda", groom, AMOUNTS)
    _, skinned = resolve(path)

    def static(stage):
        stage.GetPrimAtPath(SCALP).GetAttribute("points").Clear()
        stage.GetPrimAtPath(SCALP).GetAttribute("points").Set(Vt.Vec3fArray.FromNumpy(
            scalp_grid()[0].astype(np.float32)))

    edit(path, static)
    r, out = resolve(path)
    assert r.skin is None
    edit(path, lambda stage: stage.GetPrimAtPath(HAIR).GetRelationship(tokens.SCALP).ClearTargets(True))
    _, bare = resolve(path)
    assert np.array_equal(out, bare)
    assert np.abs(out - skinned).max() > 1e-3


def bind_over(tmp_path, path):
    """`usdhair bind` the shot at path -> (the bind layer, kept open; top.usda: that layer over the shot)."""
    layer = tmp_path / "bind.usda"
    authoring.bind(path, layer)
    bound = Sdf.Layer.FindOrOpen(str(layer))
    bound.Reload()
    top = tmp_path / "top.usda"
    if not top.exists():
        root = Sdf.Layer.CreateNew(str(top))
        root.subLayerPaths.append(str(layer))
        root.subLayerPaths.append(str(path))
        root.Save()
    return bound, top


def skin_binding(layer, prim):
    """The skin binding `bind` wrote on prim: (vertices (n, 3), weights (n, 3)), checked to be uniform."""
    spec = layer.GetPrimAtPath(prim)
    vertices = spec.properties[tokens.BINDING_SCALP_VERTICES]
    assert vertices.GetInfo(UsdGeom.Tokens.interpolation) == UsdGeom.Tokens.uniform
    return np.asarray(vertices.default), np.asarray(spec.properties[tokens.BINDING_SCALP_WEIGHTS].default)


def set_skin_binding(stage, prim, vertices, weights):
    """Author prim's skin binding on the stage's current edit target."""
    api = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(prim))
    api.GetPrimvar(tokens.BINDING_SCALP_VERTICES.removeprefix("primvars:")).Set(
        Vt.Vec3iArray.FromNumpy(np.asarray(vertices, dtype=np.int32)))
    api.GetPrimvar(tokens.BINDING_SCALP_WEIGHTS.removeprefix("primvars:")).Set(
        Vt.Vec3fArray.FromNumpy(np.asarray(weights, dtype=np.float32)))


def test_bind_persists_the_skin_binding_and_resolves_the_same(tmp_path, groom):
    """`usdhair bind` writes each render root's and each guide root's scalp vertices and weights (on the
    render and the guides prim); the resolve with them layered on gives the same points bit for bit, and
    a binding authored by hand is what the resolve uses. Render prims sharing the guides on different
    skins get no guides' binding: each resolve binds the guides to its own skin."""
    path = skinned_stage(tmp_path / "shot.usda", groom, AMOUNTS)
    _, before = resolve(path)
    bound, top = bind_over(tmp_path, path)
    spts = scalp_grid()[0]
    persisted = {}
    for prim, roots in ((HAIR, groom.hair_roots), (GUIDES, groom.guide_roots)):
        corners, weights = persisted[prim] = skin_binding(bound, prim)
        assert corners.shape == (len(roots), 3) and np.allclose(weights.sum(axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose((spts[corners] * weights[:, :, None]).sum(axis=1), roots, atol=1e-6)
    _, after = resolve(top)
    assert np.array_equal(after, before)
    # a hand-authored binding (every root moved to the first root's skin point) is the one used
    for prim, (corners, weights) in persisted.items():
        stage = Usd.Stage.Open(str(top))
        stage.SetEditTarget(stage.GetSessionLayer())
        n = len(corners)
        set_skin_binding(stage, prim, np.repeat(corners[:1], n, axis=0), np.repeat(weights[:1], n, axis=0))
        r = PrimResolver(stage.GetPrimAtPath(HAIR))
        assert np.array_equal(r.skin.corners if prim == HAIR else r.skin.guide_corners,
                              np.repeat(corners[:1], n, axis=0))
        moved = r.points(FRAMES)
        assert np.abs(moved - after[-1]).max() > 1e-3
        if prim == HAIR:  # the roots went to that point of the skin
            starts = np.concatenate([[0], np.cumsum(groom.counts)[:-1]])
            skin_point = on_grid_skin(groom.hair_roots[:1], roll(spts, AMOUNTS[-1]))[0]
            offset = groom.rest[starts] - groom.rest[0]  # each root's rest offset from it, turned by the skin
            R = rotation(AMOUNTS[-1], groom.hair_roots[0, 0])  # (the smooth normals turn within ~1e-3 of it)
            np.testing.assert_allclose(moved[starts], skin_point + offset @ R.T, atol=5e-3)
            assert np.abs(moved[starts] - after[-1][starts]).max() > 0.5  # not where their own binding puts them

    def second_skin(stage):  # a second render prim on the same guides, on a skin of its own
        layer = stage.GetRootLayer()
        for src in (HAIR, SCALP):
            Sdf.CopySpec(layer, src, layer, src + "2")
        stage.GetPrimAtPath(HAIR + "2").GetRelationship(tokens.SCALP).SetTargets([SCALP + "2"])

    edit(path, second_skin)
    bound, _ = bind_over(tmp_path, path)
    assert tokens.BINDING_SCALP_VERTICES not in bound.GetPrimAtPath(GUIDES).properties
    assert tokens.BINDING_SCALP_VERTICES in bound.GetPrimAtPath(HAIR + "2").properties


@pytest.mark.parametrize("prim", [HAIR, GUIDES], ids=["render roots", "guide roots"])
def test_a_bad_skin_binding_is_refused_naming_prim_and_property(tmp_path, groom, prim):
    from usdhair.errors import UsdHairError

    path = skinned_stage(tmp_path / "shot.usda", groom, AMOUNTS)
    n = len(groom.counts) if prim == HAIR else len(groom.guide_counts)

    def bad(stage):
        hair = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(prim))
        hair.CreatePrimvar(tokens.BINDING_SCALP_VERTICES.removeprefix("primvars:"), Sdf.ValueTypeNames.Int3Array,
                           UsdGeom.Tokens.uniform).Set(Vt.Vec3iArray.FromNumpy(np.full((n, 3), 10 ** 6, np.int32)))
        hair.CreatePrimvar(tokens.BINDING_SCALP_WEIGHTS.removeprefix("primvars:"), Sdf.ValueTypeNames.Float3Array,
                           UsdGeom.Tokens.uniform).Set(Vt.Vec3fArray.FromNumpy(np.full((n, 3), 1 / 3, np.float32)))

    edit(path, bad)
    with pytest.raises(UsdHairError, match=f"{prim}.{tokens.BINDING_SCALP_VERTICES}"):
        resolve(path, 1)


def test_skin_frames_are_rigidly_covariant():
    """kernels.skin on its own: a rigid motion of the scalp turns every skin frame by its rotation."""
    spts, _, fvi, _ = scalp_grid()
    quads = fvi.reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    bent = roll(spts, 0.8)
    pts = np.random.default_rng(1).uniform([0, 0, 0], [4, 3, 0], (50, 3))
    corners, bary = skin.bind(pts, spts, triangles)
    bary = bary / bary.sum(axis=1, keepdims=True, dtype=np.float64)
    R, shift = random_rigid()
    p0, f0 = skin.surface(bent, skin.vertex_normals(bent, triangles), corners, bary)
    moved = bent @ R.T + shift
    p1, f1 = skin.surface(moved, skin.vertex_normals(moved, triangles), corners, bary)
    np.testing.assert_allclose(p1, p0 @ R.T + shift, atol=1e-9)
    np.testing.assert_allclose(f1, R @ f0, atol=1e-9)


def leaning(roots, cvs, lean=np.radians(60.0), length=2.0):
    """(n, cvs, 3) straight strands from roots on z = 0, leaning `lean` from the normal toward +x."""
    u = np.linspace(0.0, 1.0, cvs)[None, :, None]
    return roots[:, None, :] + length * u * np.array([np.sin(lean), 0.0, np.cos(lean)])


def stretched(amount):
    """(3, 3) an in-plane stretch and shear of the sheet z = 0, its normal kept: the thin-shell deformation
    gradient of the skin map x -> stretched(amount) @ x."""
    return np.eye(3) + amount * np.array([[0.3, 0.5, 0.0], [0.2, -0.2, 0.0], [0.0, 0.0, 0.0]])


def test_the_hair_leaves_a_stretching_and_shearing_skin_along_its_deformation(tmp_path):
    """The skin stretches and shears in its plane (L = stretched(amount)), the guides follow the same map,
    fur leaning 60 degrees: each hair leaves the skin along L d, d its rest first segment (the skinned rest
    hair), within 1 degree (turned by the skin's rotation alone, the smooth normal and a carried tangent,
    they were up to 22 degrees off)."""
    g = Groom(nx=5, ny=4, guide_cvs=10, hair_cvs=8, hairs=150)
    g.guides = leaning(g.guide_roots, 10)
    g.rest = leaning(g.hair_roots, 8).reshape(-1, 3)
    motion = (lambda pts, f: np.asarray(pts) @ stretched(AMOUNTS[f]).T)
    path = skinned_stage(tmp_path / "shot.usda", g, AMOUNTS, scalp_motion=motion, guide_motion=motion)
    r, out = resolve(path)
    assert r.skin is not None
    starts = np.concatenate([[0], np.cumsum(g.counts)[:-1]])
    rest_first = g.rest[starts + 1] - g.rest[starts]
    worst = 0.0
    for f, a in enumerate(AMOUNTS):
        np.testing.assert_allclose(out[f][starts], motion(g.hair_roots, f), atol=2e-6)
        want = rest_first @ stretched(a).T
        got = out[f][starts + 1] - out[f][starts]
        cos = (want * got).sum(1) / np.linalg.norm(want, axis=1) / np.linalg.norm(got, axis=1)
        worst = max(worst, np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
    assert worst < 1.0, worst


def test_the_skins_deformation_gradient_is_exact_for_affine_and_rigid_motion():
    """kernels.skin.deformation on its own: a flat sheet mapped by an in-plane affine map gives that map on
    its plane and its normal to the unit normal, at every vertex; a rigid motion of a bent sheet gives its
    rotation; the rest pose gives the identity."""
    spts, _, fvi, _ = scalp_grid()
    quads = fvi.reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    basis = skin.rest_basis(spts, triangles)
    L = stretched(0.8)
    np.testing.assert_allclose(skin.deformation(spts @ L.T + [0.3, -1.0, 2.0], triangles, *basis),
                               np.broadcast_to(L, (len(spts), 3, 3)), atol=1e-12)
    np.testing.assert_allclose(skin.deformation(spts, triangles, *basis), np.broadcast_to(np.eye(3), (len(spts), 3, 3)),
                               atol=1e-12)
    bent = roll(spts, 0.8)
    R, shift = random_rigid()
    bent_basis = skin.rest_basis(bent, triangles)
    np.testing.assert_allclose(skin.deformation(bent @ R.T + shift, triangles, *bent_basis),
                               np.broadcast_to(R, (len(spts), 3, 3)), atol=1e-9)
