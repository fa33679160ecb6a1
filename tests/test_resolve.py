"""The resolver through USD: controls read from the schema, transforms, the output layer."""

import hashlib

import numpy as np
import pytest

from conftest import Groom, matrix, random_rigid, read_output, wave, write_stage
from pxr import Sdf, Usd
import usdhair
from usdhair import sample
from usdhair.kernels import weights
from usdhair.kernels.interpolation import Transfer


def two_clump_groom():
    g = Groom(nx=6, ny=4, hairs=150, seed=3)
    left = g.guide_roots[:, 0] < 2.5
    return g, left


def resolved(tmp_path, g, frames, **kw):
    """Write a shot with these guide frames into a new folder under tmp_path, resolve it, read it back."""
    folder = tmp_path / f"run{len(list(tmp_path.glob('run*')))}"
    folder.mkdir()
    stage = write_stage(folder / "shot.usda", g, frames=frames, **kw)
    usdhair.resolve(stage, folder / "hair.usdc")
    return read_output(folder / "hair.usdc")


def expected(g, guide_points, w):
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    return t.points(guide_points, w)


def test_uniform_clump_ids_isolate_clumps(tmp_path):
    g, left = two_clump_groom()
    moved = wave(g.guides, amount=0.8)
    far = moved.copy()
    far[~left, 1:] += [4.0, -3.0, 1.0]  # the right clump flies off; its roots stay
    out = resolved(tmp_path, g, {1: moved.reshape(-1, 3), 2: far.reshape(-1, 3)}, clump_id=(~left).astype(int))
    dom = g.hair_guides[np.arange(len(g.bary)), np.argmax(g.bary, axis=1)]
    left_hairs = np.repeat(left[dom], g.counts)
    # Hairs dominated by the left clump ignore the right clump entirely...
    np.testing.assert_allclose(out[2][left_hairs], out[1][left_hairs], atol=1e-5)
    # ...and match the masked weights computed by hand.
    bary = weights.per_cv(g.bary, g.counts)
    ids = (~left).astype(int)[weights.per_cv(g.hair_guides, g.counts)]
    domcv = np.repeat(weights.dominant_slot(g.bary), g.counts)
    w = weights.combine(bary, weights.onehot(domcv), weights.same_clump(ids, domcv))
    np.testing.assert_allclose(out[2], expected(g, far.reshape(-1, 3), w), atol=1e-5)
    # Without ids the right clump's flight drags the left hairs along.
    plain = resolved(tmp_path, g, {1: moved.reshape(-1, 3), 2: far.reshape(-1, 3)})
    assert np.abs(plain[2][left_hairs] - plain[1][left_hairs]).max() > 0.1


def test_vertex_clump_ids_isolate_per_cv(tmp_path):
    g, left = two_clump_groom()
    K = g.guides.shape[1]
    ids = np.zeros((len(g.guides), K), int)
    ids[~left, K // 2:] = 1  # the right guides belong to another clump only on their outer half
    far = wave(g.guides, amount=0.8)
    far[~left, 1:] += [4.0, -3.0, 1.0]
    out = resolved(tmp_path, g, {1: g.guide_rest, 2: far.reshape(-1, 3)}, clump_id=ids.ravel(), clump_interp="vertex")
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    ids_cv = weights.vertex_ids_at_cvs(ids.ravel(), *weights.guide_cv_lookup(t.guide_u, g.guide_counts, t.guides_cv, t.render_u))
    domcv = np.repeat(weights.dominant_slot(g.bary), g.counts)
    w = weights.combine(weights.per_cv(g.bary, g.counts), weights.onehot(domcv), weights.same_clump(ids_cv, domcv))
    np.testing.assert_allclose(out[2], t.points(far.reshape(-1, 3), w), atol=1e-5)
    np.testing.assert_allclose(out[1], g.rest, atol=2e-5)
    # The mask acts on the outer half only: left-dominated hairs mix with right guides near the root.
    mixed = ~weights.same_clump(ids_cv, domcv)
    assert mixed.any() and (t.render_u[mixed.any(axis=0)] > 0.4).all()


@pytest.mark.parametrize("interp", ["constant", "uniform", "vertex"])
def test_clump_blend_one_follows_the_dominant_guide_zero_interpolates(tmp_path, interp):
    g = Groom(hairs=40)
    moved = wave(g.guides, amount=0.8).reshape(-1, 3)
    n = {"constant": 1, "uniform": len(g.counts), "vertex": len(g.rest)}[interp]
    domcv = np.repeat(weights.dominant_slot(g.bary), g.counts)
    bary = weights.per_cv(g.bary, g.counts)
    for value in (0.0, 1.0):
        out = resolved(tmp_path, g, {1: g.guide_rest, 2: moved}, clump_blend=np.full(n, value), blend_interp=interp)
        w = weights.combine(bary, weights.onehot(domcv), blend=np.full(len(g.rest), value, np.float32))
        np.testing.assert_allclose(out[2], expected(g, moved, w), atol=1e-5)
        if value == 1.0:
            assert not np.allclose(out[2], expected(g, moved, bary), atol=1e-3)


def test_transforms_bring_guides_into_the_render_prims_space(tmp_path):
    g = Groom(hairs=30)
    R, t = random_rigid(seed=11)
    moved = wave(g.guides, amount=0.5).reshape(-1, 3)
    # The same world-space motion, once baked into points and once as an Xform over the sim.
    xf = {1: matrix(np.eye(3), np.zeros(3)), 2: matrix(R, t)}
    out_xf = resolved(tmp_path, g, {1: g.guide_rest, 2: moved}, guides_xform=xf)
    baked = resolved(tmp_path, g, {1: g.guide_rest, 2: moved @ R.T + t})
    np.testing.assert_allclose(out_xf[2], baked[2], atol=2e-4)
    np.testing.assert_allclose(out_xf[2], expected(g, moved, weights.per_cv(g.bary, g.counts)) @ R.T + t, atol=2e-4)
    # A groom under the same animated Xform as the guides sees no relative motion: rest.
    both = resolved(tmp_path, g, {1: g.guide_rest, 2: g.guide_rest}, guides_xform=xf, render_xform=xf)
    np.testing.assert_allclose(both[2], g.rest, atol=2e-4)


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def sample_output(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sample")
    shot = sample.build(folder)
    inputs = {p.name: sha(p) for p in folder.iterdir()}
    report = usdhair.resolve(shot, folder / "hair.usdc")
    return folder, shot, report, inputs


def test_sample_shot_is_what_the_issue_asks_for(sample_output):
    folder, shot, _, _ = sample_output
    stage = Usd.Stage.Open(str(shot))
    guides = stage.GetPrimAtPath("/Shot/Sim/Guides")
    hair = stage.GetPrimAtPath("/Shot/Char/Head/Hair")
    assert len(guides.GetAttribute("curveVertexCounts").Get()) >= 200
    assert len(hair.GetAttribute("curveVertexCounts").Get()) >= 20000
    assert stage.GetEndTimeCode() - stage.GetStartTimeCode() + 1 >= 24
    assert guides.GetAttribute("primvars:hair:clumpId").Get() is not None
    assert guides.GetAttribute("purpose").Get() == "guide"
    assert sum(p.stat().st_size for p in folder.glob("shot*")) < 10e6


def test_sample_resolves_into_a_proper_output_layer(sample_output):
    folder, shot, report, inputs = sample_output
    layer = Sdf.Layer.FindOrOpen(str(folder / "hair.usdc"))
    stage = Usd.Stage.Open(str(shot))
    assert report.frames == list(range(1, 49))
    assert (layer.timeCodesPerSecond, layer.framesPerSecond) == (stage.GetTimeCodesPerSecond(), stage.GetFramesPerSecond())
    assert (layer.startTimeCode, layer.endTimeCode) == (1, 48)
    # Only overs, only at the render prim (and its ancestors), only points and extent.
    specs = []
    layer.Traverse(layer.pseudoRoot.path, lambda p: specs.append(p))
    prims = [p for p in specs if p.IsPrimPath()]
    assert {str(p) for p in prims} == {"/Shot", "/Shot/Char", "/Shot/Char/Head", "/Shot/Char/Head/Hair"}
    assert all(layer.GetPrimAtPath(p).specifier == Sdf.SpecifierOver for p in prims)
    hair = layer.GetPrimAtPath("/Shot/Char/Head/Hair")
    assert set(hair.attributes.keys()) == {"points", "extent"}
    for name in ("points", "extent"):
        assert layer.ListTimeSamplesForPath(hair.path.AppendProperty(name)) == list(range(1, 49))
    # Values: at frame 1 (the head has not turned yet) only the clumps move the hair, roots stay on
    # the scalp at every frame, the tips sway, and every extent bounds its points.
    rest = np.asarray(stage.GetPrimAtPath("/Shot/Char/Head/Hair").GetAttribute("points").Get())
    out = read_output(folder / "hair.usdc", "/Shot/Char/Head/Hair")
    assert 0.1 < np.linalg.norm(out[1] - rest, axis=1).max() < 14.0  # pulled toward clump curves, within a hair length
    roots = np.arange(0, len(rest), 12)
    for f in (12, 24, 36):
        np.testing.assert_allclose(out[f][roots], rest[roots], atol=1e-3)
        assert np.linalg.norm(out[f] - rest, axis=1).max() > 1.0
        ext = np.asarray(layer.QueryTimeSample(hair.path.AppendProperty("extent"), f))
        assert (ext[0] <= out[f].min(axis=0)).all() and (ext[1] >= out[f].max(axis=0)).all()
    # The inputs are untouched, and the layered root shows the hair.
    assert {p: sha(folder / p) for p in inputs} == inputs
    top = Usd.Stage.Open(str(folder / "shot_hair.usda"))
    composed = np.asarray(top.GetPrimAtPath("/Shot/Char/Head/Hair").GetAttribute("points").Get(24))
    np.testing.assert_allclose(composed, out[24])


def test_sample_without_its_controls_reproduces_the_groom_at_rest(sample_output):
    from usdhair import tokens
    from usdhair.resolver import PrimResolver
    _, shot, _, _ = sample_output
    stage = Usd.Stage.Open(str(shot))
    with Usd.EditContext(stage, stage.GetSessionLayer()):  # switch the controls off, files untouched
        guides = stage.GetPrimAtPath("/Shot/Sim/Guides")
        guides.GetAttribute(tokens.CLUMP_VALUE).Set([0.0])
        stage.GetPrimAtPath("/Shot/Char/Head/Hair").GetAttribute(tokens.BREAK_MAX).Set(0.0)
        stage.GetPrimAtPath("/Shot/Char/Head/Hair").GetAttribute(tokens.BREAK_MIN).Set(0.0)
        stage.GetPrimAtPath("/Shot/Char/Head/Hair").GetAttribute(tokens.CLUMP_BLEND).Set([0.0] * 20000)
    r = PrimResolver(stage.GetPrimAtPath("/Shot/Char/Head/Hair"))
    rest = np.asarray(stage.GetPrimAtPath("/Shot/Char/Head/Hair").GetAttribute("points").Get())
    np.testing.assert_allclose(r.points(1), rest, atol=1e-4)


def author_connectivity(stage_path, counts, indices):
    from pxr import UsdGeom, Vt
    stage = Usd.Stage.Open(str(stage_path))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Sim/Guides/Connectivity")
    mesh.CreatePurposeAttr("guide")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(indices))
    stage.GetPrimAtPath("/World/Sim/Guides").CreateRelationship("hair:connectivity").SetTargets([mesh.GetPath()])
    stage.GetRootLayer().Save()


def test_authored_connectivity_is_used_as_is(tmp_path):
    from usdhair.resolver import PrimResolver
    g = Groom(nx=3, ny=3, hairs=30)
    path = write_stage(tmp_path / "shot.usda", g)
    # The grid's squares split along the other diagonal than Delaunay might choose, on purpose.
    tris = [[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [3, 4, 7], [3, 7, 6], [4, 5, 8], [4, 8, 7]]
    author_connectivity(path, [3] * len(tris), [i for t in tris for i in t])
    stage = Usd.Stage.Open(str(path))
    r = PrimResolver(stage.GetPrimAtPath("/World/Groom/Hair"))
    np.testing.assert_array_equal(r.triangles, tris)
    np.testing.assert_allclose(r.points(1), g.rest, atol=2e-5)


def test_authored_connectivity_must_be_guide_triangles(tmp_path):
    g = Groom(nx=3, ny=3, hairs=10)
    for i, (counts, indices) in enumerate([([4], [0, 1, 4, 3]), ([3], [0, 1, 99])]):
        path = write_stage(tmp_path / f"shot{i}.usda", g)
        author_connectivity(path, counts, indices)
        with pytest.raises(usdhair.UsdHairError, match="hair:connectivity"):
            usdhair.resolve(path, tmp_path / f"out{i}.usdc")
        assert not (tmp_path / f"out{i}.usdc").exists()


def test_debug_primvars_show_clumps_and_blend(tmp_path):
    from pxr import UsdGeom
    g, left = two_clump_groom()
    ids = (~left).astype(int)
    path = write_stage(tmp_path / "shot.usda", g, clump_id=ids, clump_blend=[0.5])
    usdhair.resolve(path, tmp_path / "out.usdc", debug_primvars=True)
    top = Sdf.Layer.CreateAnonymous(".usda")
    top.subLayerPaths.append(str(tmp_path / "out.usdc"))
    top.subLayerPaths.append(str(path))
    stage = Usd.Stage.Open(top)
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Groom/Hair"))
    dom = g.hair_guides[np.arange(len(g.bary)), np.argmax(g.bary, axis=1)]
    np.testing.assert_array_equal(np.asarray(pv.GetPrimvar("hair:debug:clumpId").Get()), np.repeat(ids[dom], g.counts))
    blend = np.asarray(pv.GetPrimvar("hair:debug:clumpBlend").Get(2))
    movable = np.repeat(g.bary.max(axis=1) < 0.999, g.counts) & np.repeat(
        (ids[g.hair_guides] == ids[dom][:, None]).all(axis=1), g.counts)  # no clump mask at play
    np.testing.assert_allclose(blend[movable], 0.5, atol=1e-5)
    color = pv.GetPrimvar("displayColor")
    assert color.IsIndexed() and color.GetInterpolation() == UsdGeom.Tokens.vertex
    flat = np.asarray(color.ComputeFlattened(2))
    assert flat.shape == (len(g.rest), 3)
    per_clump = [flat[np.repeat(ids[dom] == k, g.counts)] for k in (0, 1)]
    assert not np.isin(per_clump[0][:, 0], per_clump[1][:, 0]).all()  # the two clumps get different hues
