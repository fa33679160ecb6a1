"""Authoring commands: `usdhair connect` (connectivity mesh) and `usdhair clump` (clump curves and ids)."""

import hashlib
import os

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from conftest import Groom, grid_roots, matrix, random_rigid, read_output, write_stage
from pxr import Sdf, Usd, UsdGeom
from usdhair import UsdHairError, authoring, cli, resolve, sample, tokens
from usdhair.kernels import binding, clumps, connectivity
from usdhair.resolver import PrimResolver

PREVIOUS = b"previous output: must survive a failed run byte for byte\n"


def sha(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def layered(tmp_path, layer, shot, name="top.usda"):
    """A root layer with `layer` sublayered over `shot`; returns its path."""
    top = Sdf.Layer.CreateNew(str(tmp_path / name))
    top.subLayerPaths.append(str(layer))
    top.subLayerPaths.append(str(shot))
    top.Save()
    return tmp_path / name


def shot(tmp_path, moved_guides=False, **kw):
    """A small shot; moved_guides puts a rigid default-time transform on /World/Sim, so the
    guides' own space differs from the render prim's."""
    g = Groom(nx=6, ny=5, hairs=40)
    path = write_stage(tmp_path / "shot.usda", g, frames={1: g.guide_rest, 2: g.guide_rest, 3: g.guide_rest}, **kw)
    if moved_guides:
        stage = Usd.Stage.Open(str(path))
        R, t = random_rigid(5)
        UsdGeom.Xformable(stage.GetPrimAtPath("/World/Sim")).AddTransformOp().Set(matrix(R, t))
        stage.GetRootLayer().Save()
    return path, g


def mesh_graph(roots, triangles):
    e = connectivity.edges_of(np.asarray(triangles))
    w = np.linalg.norm(roots[e[:, 0]] - roots[e[:, 1]], axis=1)
    return coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(roots), len(roots))).tocsr(), e


# --- kernels ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("count", [2, 4, 9, 16, 25])
def test_farthest_point_sampling_spreads_and_is_deterministic(count):
    roots = grid_roots(20, 20)
    extent = 19.0
    chosen = clumps.farthest_point_sample(roots, count)
    assert len(np.unique(chosen)) == count
    np.testing.assert_array_equal(chosen, clumps.farthest_point_sample(roots, count))
    d = np.linalg.norm(roots[chosen][:, None] - roots[chosen][None], axis=2)
    assert d[np.triu_indices(count, 1)].min() >= extent / np.sqrt(count) / 2


def test_farthest_point_sampling_starts_near_the_centroid_and_takes_every_root():
    roots = grid_roots(5, 5)
    assert clumps.farthest_point_sample(roots, 1)[0] == 12  # the middle of the grid
    assert sorted(clumps.farthest_point_sample(roots, 25)) == list(range(25))
    doubled = np.concatenate([roots, roots])  # coincident roots: still distinct indices
    assert len(np.unique(clumps.farthest_point_sample(doubled, 50))) == 50
    for bad in (0, 26):
        with pytest.raises(ValueError):
            clumps.farthest_point_sample(roots, bad)


def test_assignment_is_the_nearest_center_along_the_mesh_and_clumps_are_connected():
    rng = np.random.default_rng(4)
    roots = grid_roots(15, 12) + np.column_stack([rng.uniform(-0.2, 0.2, (180, 2)), np.zeros(180)])
    tris = connectivity.triangulate_roots(roots)
    centers = clumps.farthest_point_sample(roots, 7)
    ids = clumps.assign_to_nearest(roots, tris, centers)
    np.testing.assert_array_equal(ids[centers], np.arange(7))  # a clump curve has its own id
    graph, e = mesh_graph(roots, tris)
    dist = dijkstra(graph, directed=False, indices=centers)  # (C, G)
    assert np.isfinite(dist).all()
    np.testing.assert_allclose(dist[ids, np.arange(len(roots))], dist.min(axis=0), rtol=1e-12)
    for k in range(7):
        inside = e[(ids[e[:, 0]] == k) & (ids[e[:, 1]] == k)]
        sub = coo_matrix((np.ones(len(inside)), (inside[:, 0], inside[:, 1])), shape=graph.shape)
        _, labels = connected_components(sub, directed=False)
        assert len(np.unique(labels[ids == k])) == 1, f"clump {k} is not contiguous"


def test_assignment_respects_a_parting_and_falls_back_to_straight_lines():
    a = grid_roots(6, 6)                          # x 0..5
    b = grid_roots(6, 6) + [5.5, 0.0, 0.0]         # x 5.5..10.5: half a spacing away, across a parting
    c = grid_roots(3, 3) + [0.0, 8.0, 0.0]         # a patch without a center
    roots = np.concatenate([a, b, c])
    tris = np.concatenate([connectivity.triangulate_roots(p) + off for p, off in ((a, 0), (b, 36), (c, 72))])
    assert not ((tris < 36).any(axis=1) & (tris >= 36).any(axis=1)).any()  # no triangle across the parting
    centers = np.array([2, 36 + 14])  # a's left edge (0, 2); b near the parting (7.5, 2)
    ids = clumps.assign_to_nearest(roots, tris, centers)
    # a's right half is nearer b's center in a straight line, yet stays with a's center.
    straight_a = np.argmin(np.linalg.norm(a[:, None] - roots[centers][None], axis=2), axis=1)
    assert (straight_a == 1).sum() >= 12
    assert (ids[:36] == 0).all() and (ids[36:72] == 1).all()
    straight = np.argmin(np.linalg.norm(roots[72:, None] - roots[centers][None], axis=2), axis=1)
    np.testing.assert_array_equal(ids[72:], straight)
    # A guide in no triangle falls back the same way; no triangles at all is straight lines throughout.
    np.testing.assert_array_equal(clumps.assign_to_nearest(roots, np.zeros((0, 3), int), centers),
                                  np.argmin(np.linalg.norm(roots[:, None] - roots[centers][None], axis=2), axis=1))


# --- connect ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("moved_guides", [False, True], ids=["same space", "guides moved"])
def test_connect_writes_the_resolvers_triangles_and_changes_no_result(tmp_path, capsys, moved_guides):
    path, g = shot(tmp_path, moved_guides=moved_guides)
    before = sha(path)
    assert cli.main(["connect", str(path), "-o", str(tmp_path / "conn.usda")]) == 0
    out = capsys.readouterr().out
    assert "/World/Sim/Guides" in out and "wrote" in out
    assert sha(path) == before

    top = layered(tmp_path, tmp_path / "conn.usda", path)
    stage = Usd.Stage.Open(str(top))
    guides = stage.GetPrimAtPath("/World/Sim/Guides")
    assert list(guides.GetRelationship(tokens.CONNECTIVITY).GetTargets()) == ["/World/Sim/Guides_connectivity"]
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Sim/Guides_connectivity"))
    assert mesh and mesh.GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}
    np.testing.assert_allclose(np.asarray(mesh.GetPointsAttr().Get()), g.guide_roots, atol=1e-6)  # guides' space
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)

    plain = Usd.Stage.Open(str(path))  # kept referenced: a prim outlives its stage only as an expired handle
    with_mesh = PrimResolver(stage.GetPrimAtPath("/World/Groom/Hair"))
    without = PrimResolver(plain.GetPrimAtPath("/World/Groom/Hair"))
    np.testing.assert_array_equal(with_mesh.triangles, faces)
    np.testing.assert_array_equal(with_mesh.triangles, without.triangles)
    resolve(path, tmp_path / "a.usdc")
    resolve(top, tmp_path / "b.usdc")
    a, b = read_output(tmp_path / "a.usdc"), read_output(tmp_path / "b.usdc")
    assert sorted(a) == sorted(b) == [1, 2, 3]
    assert all(np.array_equal(a[f], b[f]) for f in a)


def test_connect_layer_holds_only_overs_on_the_guides(tmp_path):
    path, _ = shot(tmp_path)
    assert authoring.connect(path, tmp_path / "conn.usdc") == [("/World/Sim/Guides", len(Groom(nx=6, ny=5).triangles))]
    layer = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "conn.usdc"))
    specs = {}
    layer.Traverse("/", lambda p: specs.setdefault(str(p), layer.GetObjectAtPath(p)) if p.IsPrimPath() else None)
    assert set(specs) == {"/World", "/World/Sim", "/World/Sim/Guides", "/World/Sim/Guides_connectivity"}
    assert all(s.specifier == Sdf.SpecifierOver for p, s in specs.items() if not p.endswith("_connectivity"))
    assert set(specs["/World/Sim/Guides"].properties.keys()) == {tokens.CONNECTIVITY}
    assert not (layer.HasTimeCodesPerSecond() or layer.HasFramesPerSecond() or layer.HasStartTimeCode()
                or layer.HasEndTimeCode())
    assert not layer.ListAllTimeSamples()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_connect_uses_the_scalp_uvs_like_the_resolver(tmp_path):
    path = sample.build(tmp_path / "s", hairs=1500, guides=120)
    assert cli.main(["connect", str(path), "-o", str(tmp_path / "conn.usda"), "--quiet"]) == 0
    top = layered(tmp_path, tmp_path / "conn.usda", path)
    hair = "/Shot/Char/Head/Hair"
    stages = Usd.Stage.Open(str(top)), Usd.Stage.Open(str(path))
    with_mesh, without = (PrimResolver(s.GetPrimAtPath(hair)) for s in stages)
    np.testing.assert_array_equal(with_mesh.triangles, without.triangles)
    resolve(path, tmp_path / "a.usdc", frames=(12, 13))
    resolve(top, tmp_path / "b.usdc", frames=(12, 13))
    a, b = read_output(tmp_path / "a.usdc", hair), read_output(tmp_path / "b.usdc", hair)
    assert all(np.array_equal(a[f], b[f]) for f in (12, 13))


def test_connect_refuses_guides_that_are_connected_already(tmp_path, capsys):
    path, _ = shot(tmp_path)
    assert cli.main(["connect", str(path), "-o", str(tmp_path / "conn.usda"), "--quiet"]) == 0
    top = layered(tmp_path, tmp_path / "conn.usda", path)
    before = sorted(os.listdir(tmp_path))
    assert cli.main(["connect", str(top), "-o", str(tmp_path / "again.usda")]) == 1
    err = capsys.readouterr().err
    assert "/World/Sim/Guides.hair:connectivity: already authored" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == before


# --- clump -----------------------------------------------------------------------------------------------

def test_clump_writes_a_layer_whose_composition_shows_the_clumps(tmp_path, capsys):
    # The shot authors vertex clump ids: the layer's uniform ids (and interpolation) must win.
    g = Groom(nx=6, ny=5, hairs=40)
    path = write_stage(tmp_path / "shot.usda", g, clump_id=np.zeros(int(g.guide_counts.sum()), int),
                       clump_interp="vertex")
    before = sha(path)
    out = tmp_path / "clumps.usda"
    assert cli.main(["clump", str(path), "-o", str(out), "--count", "5", "--value", "0.75", "--falloff", "2"]) == 0
    assert "5 clump(s)" in capsys.readouterr().out
    assert sha(path) == before

    stage = Usd.Stage.Open(str(layered(tmp_path, out, path)))
    guides = stage.GetPrimAtPath("/World/Sim/Guides")
    curves = np.asarray(guides.GetAttribute(tokens.CLUMP_CURVES).Get())
    roots = g.guide_roots
    np.testing.assert_array_equal(curves, clumps.farthest_point_sample(roots, 5))
    ids_pv = UsdGeom.Primvar(guides.GetAttribute(tokens.CLUMP_ID))
    assert ids_pv.GetInterpolation() == UsdGeom.Tokens.uniform
    ids = np.asarray(ids_pv.ComputeFlattened())
    np.testing.assert_array_equal(ids, clumps.assign_to_nearest(roots, connectivity.triangulate_roots(roots), curves))
    np.testing.assert_array_equal(ids[curves], np.arange(5))
    for name, value in ((tokens.CLUMP_VALUE, 0.75), (tokens.CLUMP_FALLOFF, 2.0)):
        pv = UsdGeom.Primvar(guides.GetAttribute(name))
        assert pv.GetInterpolation() == UsdGeom.Tokens.constant and list(pv.Get()) == [value]
    # The resolver takes the composed clumps.
    assert resolve(layered(tmp_path, out, path, "top2.usda"), tmp_path / "hair.usdc").frames == [1, 2]


def test_clump_curves_keep_their_order_and_unflagged_controls_are_not_written(tmp_path):
    path, _ = shot(tmp_path)
    done = authoring.clump(path, tmp_path / "c.usdc", curves=[7, 0, 29])
    np.testing.assert_array_equal(done[0].curves, [7, 0, 29])
    np.testing.assert_array_equal(done[0].ids[[7, 0, 29]], [0, 1, 2])
    layer = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "c.usdc"))
    spec = layer.GetPrimAtPath("/World/Sim/Guides")
    assert set(spec.properties.keys()) == {tokens.CLUMP_CURVES, tokens.CLUMP_ID}
    assert list(spec.properties[tokens.CLUMP_CURVES].default) == [7, 0, 29]
    assert not layer.HasTimeCodesPerSecond() and not layer.ListAllTimeSamples()


def test_clump_blocks_stale_indices_of_an_indexed_clump_id(tmp_path):
    path, _ = shot(tmp_path)
    stage = Usd.Stage.Open(str(path))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Sim/Guides")).CreatePrimvar(
        tokens.CLUMP_ID.removeprefix("primvars:"), Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform)
    pv.Set([4, 5])
    pv.SetIndices([0, 1] * 15)
    stage.GetRootLayer().Save()
    done = authoring.clump(path, tmp_path / "c.usda", count=3)
    composed = Usd.Stage.Open(str(layered(tmp_path, tmp_path / "c.usda", path)))
    ids = UsdGeom.Primvar(composed.GetPrimAtPath("/World/Sim/Guides").GetAttribute(tokens.CLUMP_ID))
    np.testing.assert_array_equal(ids.ComputeFlattened(), done[0].ids)


BAD_FLAGS = {
    "count zero": (["--count", "0"], "/World/Sim/Guides.hair:clumpCurves: --count 0"),
    "count above guides": (["--count", "31"], "take 1 to 6 clump curves"),
    "count whose clumps leave a curve alone": (["--count", "30"], "take 1 to 6 clump curves"),
    "a clump of its curve alone": (["--curves", ",".join(map(str, range(30)))], "gets no other guide"),
    "count not a number": (["--count", "four"], "--count 'four'"),
    "curve out of range": (["--curves", "3,30"], "--curves index 30"),
    "negative curve": (["--curves=-1,2"], "--curves index -1"),
    "curve twice": (["--curves", "4,1,4"], "guide 4 more than once"),
    "curves not numbers": (["--curves", "1,x"], "--curves '1,x'"),
    "neither count nor curves": ([], "--count N or --curves"),
    "both count and curves": (["--count", "2", "--curves", "1,2"], "--count N or --curves"),
    "value above one": (["--count", "2", "--value", "1.5"], "primvars:hair:clumpValue: --value 1.5"),
    "value nan": (["--count", "2", "--value", "nan"], "--value nan"),
    "negative falloff": (["--count", "2", "--falloff", "-1"], "primvars:hair:clumpFalloff: --falloff -1"),
    "prim is not guides": (["--count", "2", "--prim", "/World/Groom/Hair"], "/World/Groom/Hair: not a BasisCurves"),
    "output is the input": (["--count", "2", "-o", "SHOT"], "is a layer of the input stage"),
}


@pytest.mark.parametrize("case", list(BAD_FLAGS), ids=list(BAD_FLAGS))
def test_clump_bad_flags_are_one_line_errors_and_leave_no_file(tmp_path, capsys, case):
    flags, needle = BAD_FLAGS[case]
    path, _ = shot(tmp_path)
    shot_sha = sha(path)
    out = tmp_path / "clumps.usda"
    out.write_bytes(PREVIOUS)
    before = sorted(os.listdir(tmp_path))
    flags = [str(path) if f == "SHOT" else f for f in flags]
    argv = ["clump", str(path), *flags] if "-o" in flags else ["clump", str(path), "-o", str(out), *flags]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("usdhair: error: ")
    assert sorted(os.listdir(tmp_path)) == before
    assert out.read_bytes() == PREVIOUS and sha(path) == shot_sha


def test_guides_without_render_prims_are_triangulated_in_their_own_space(tmp_path, capsys):
    path, g = shot(tmp_path, moved_guides=True, guides_target=None)  # no render prim targets the guides
    stage = Usd.Stage.Open(str(path))
    assert authoring.render_of(stage.GetPrimAtPath("/World/Sim/Guides")) is None
    done = authoring.connect(path, tmp_path / "conn.usda", prims=["/World/Sim/Guides", "/World/Sim/Guides"])
    assert done == [("/World/Sim/Guides", len(connectivity.triangulate_roots(g.guide_roots)))]
    layer = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "conn.usda"))
    faces = layer.GetAttributeAtPath("/World/Sim/Guides_connectivity.faceVertexIndices").default
    np.testing.assert_array_equal(np.reshape(faces, (-1, 3)), connectivity.triangulate_roots(g.guide_roots))
    assert cli.main(["connect", str(path), "-o", str(tmp_path / "x.usda"), "--prim", "/World/Groom/Hair"]) == 1
    assert "/World/Groom/Hair: not a BasisCurves prim with HairGuidesAPI" in capsys.readouterr().err
    assert not (tmp_path / "x.usda").exists()


def test_bind_persists_a_binding_the_resolver_uses_as_is(tmp_path, capsys, monkeypatch):
    g = Groom(nx=6, ny=5, hairs=40)
    moved = (g.guides + [0.4, 0.1, 0.0] * np.linspace(0, 1, g.guides.shape[1])[None, :, None] ** 2).reshape(-1, 3)
    path = write_stage(tmp_path / "shot.usda", g, frames={1: g.guide_rest, 2: moved})
    before = sha(path)
    assert cli.main(["bind", str(path), "-o", str(tmp_path / "bind.usda"), "--export-unreal"]) == 0
    assert "40 hairs bound" in capsys.readouterr().out
    assert sha(path) == before
    top = layered(tmp_path, tmp_path / "bind.usda", path)
    stage = Usd.Stage.Open(str(top))
    hair = stage.GetPrimAtPath("/World/Groom/Hair")
    pv = UsdGeom.PrimvarsAPI(hair)
    for name in (tokens.BINDING_GUIDES, tokens.BINDING_WEIGHTS, authoring.UNREAL_GUIDES, authoring.UNREAL_WEIGHTS):
        assert pv.GetPrimvar(name.removeprefix("primvars:")).GetInterpolation() == UsdGeom.Tokens.uniform
    guides = np.asarray(hair.GetAttribute(tokens.BINDING_GUIDES).Get())
    weights_ = np.asarray(hair.GetAttribute(tokens.BINDING_WEIGHTS).Get())
    np.testing.assert_array_equal(np.asarray(hair.GetAttribute(authoring.UNREAL_GUIDES).Get()), guides)
    np.testing.assert_array_equal(np.asarray(hair.GetAttribute(authoring.UNREAL_WEIGHTS).Get()), weights_)
    # The same binding as computing it (up to the order of a triangle's corners).
    order = np.argsort(guides, axis=1)
    expected_order = np.argsort(g.hair_guides, axis=1)
    rows = np.arange(len(guides))[:, None]
    np.testing.assert_array_equal(guides[rows, order], g.hair_guides[rows, expected_order])
    np.testing.assert_allclose(weights_[rows, order], g.bary[rows, expected_order], atol=1e-6)
    assert stage.GetPrimAtPath("/World/Sim/Guides_connectivity").IsA(UsdGeom.Mesh)
    # The resolver binds nothing when the binding is authored, and the results equal computing it.
    resolve(path, tmp_path / "a.usdc")
    def no_binding(*args, **kw):
        raise AssertionError("the resolver bound hairs although the binding is authored")
    monkeypatch.setattr(binding, "bind", no_binding)
    resolve(top, tmp_path / "b.usdc")
    a, b = read_output(tmp_path / "a.usdc"), read_output(tmp_path / "b.usdc")
    for f in (1, 2):
        np.testing.assert_allclose(a[f], b[f], atol=1e-6)


def test_an_authored_binding_off_the_connectivity_is_a_clear_error(tmp_path):
    g = Groom(nx=4, ny=3, hairs=10)
    path = write_stage(tmp_path / "shot.usda", g)
    stage = Usd.Stage.Open(str(path))
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Groom/Hair"))
    pv.CreatePrimvar(tokens.BINDING_GUIDES.removeprefix("primvars:"), Sdf.ValueTypeNames.Int3Array,
                     UsdGeom.Tokens.uniform).Set([(0, 5, 11)] * 10)  # three guides that form no triangle
    pv.CreatePrimvar(tokens.BINDING_WEIGHTS.removeprefix("primvars:"), Sdf.ValueTypeNames.Float3Array,
                     UsdGeom.Tokens.uniform).Set([(0.5, 0.25, 0.25)] * 10)
    stage.GetRootLayer().Save()
    with pytest.raises(UsdHairError, match="form no connectivity triangle"):
        resolve(path, tmp_path / "out.usdc")



def test_clump_count_at_the_stated_maximum_is_accepted(tmp_path, capsys):
    path, _ = shot(tmp_path)
    assert cli.main(["clump", str(path), "-o", str(tmp_path / "big.usda"), "--count", "31"]) == 1
    most = int(capsys.readouterr().err.split("take 1 to ")[1].split()[0])
    assert cli.main(["clump", str(path), "-o", str(tmp_path / "most.usda"), "--count", str(most)]) == 0
    assert (tmp_path / "most.usda").exists()
