"""Collision resolution through USD: hairs interpolated between guides that pass either side of a sphere."""

import json

import numpy as np
import pytest

from conftest import edit, read_output
from pxr import Gf, Sdf, Usd, UsdGeom, Vt
import usdhair
from usdhair import cli, tokens
from usdhair.kernels import temporal
from usdhair.resolver import PrimResolver

HAIR = "/World/Groom/Hair"
K = 24  # CVs per hair and per guide


def uv_sphere(radius=1.0, rings=24, segments=48):
    """(points (V, 3), faceVertexCounts, faceVertexIndices): quads and pole triangles, outward (rightHanded)."""
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    pts = radius * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    pts = np.vstack([[0, 0, radius], pts, [0, 0, -radius]])
    ring = lambda i, j: 1 + i * segments + (j % segments)  # noqa: E731
    counts, idx = [], []
    for j in range(segments):
        counts.append(3), idx.extend([0, ring(0, j), ring(0, j + 1)])
        counts.append(3), idx.extend([len(pts) - 1, ring(rings - 2, j + 1), ring(rings - 2, j)])
    for i in range(rings - 2):
        for j in range(segments):
            counts.append(4), idx.extend([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1), ring(i, j + 1)])
    return pts, counts, idx


CENTRE = np.array([0.0, 0.0, -3.0])  # the sphere (radius 1), below the groom's roots


def strands(xy, top=1.5, bottom=-4.5):
    """(n, K, 3) straight strands hanging down -z from (x, y, top)."""
    z = np.linspace(top, bottom, K)
    out = np.zeros((len(xy), K, 3))
    out[..., 0], out[..., 1], out[..., 2] = xy[:, None, 0], xy[:, None, 1], z[None, :]
    return out


def wrapped(guides, amplitude):
    """The guides bent out sideways (away from x = 0) around the sphere's height: a shoulder."""
    out = guides.copy()
    z = guides[..., 2]
    out[..., 0] += np.sign(guides[..., 0]) * amplitude * np.exp(-((z - CENTRE[2]) / 1.2) ** 2)
    return out


def author_groom(stage, guides, hairs, tris):
    """Guides (G, K, 3) with their connectivity triangles and render hairs (H, K, 3) at rest, on
    stage -> (guides BasisCurves, render BasisCurves)."""
    g = UsdGeom.BasisCurves.Define(stage, "/World/Guides")
    g.CreateCurveVertexCountsAttr([guides.shape[1]] * len(guides))
    g.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(guides.reshape(-1, 3).astype(np.float32)))
    g.GetPrim().ApplyAPI(tokens.GUIDES_API)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Connectivity")
    mesh.CreateFaceVertexCountsAttr([3] * len(tris))
    mesh.CreateFaceVertexIndicesAttr([i for t in tris for i in t])
    g.GetPrim().CreateRelationship(tokens.CONNECTIVITY).SetTargets([mesh.GetPath()])
    h = UsdGeom.BasisCurves.Define(stage, HAIR)
    h.CreateCurveVertexCountsAttr([hairs.shape[1]] * len(hairs))
    h.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(hairs.reshape(-1, 3).astype(np.float32)))
    h.GetPrim().ApplyAPI(tokens.INTERPOLATION_API)
    h.GetPrim().CreateRelationship(tokens.GUIDES).SetTargets([g.GetPath()])
    return g, h


def shot(tmp_path, colliders=True, sphere_frames=None, xform_frames=None, offset=None, amplitude=1.7,
         name="shot.usda", band=None):
    """Two columns of guides at x = +-0.3 and render hairs between them, straight at rest. Every frame the
    guides wrap around a unit sphere below the roots, clear of it; the hairs interpolated between them
    cut straight through it. sphere_frames / xform_frames: {frame: shift of the sphere}."""
    ys = np.linspace(-1.5, 1.5, 7)
    guide_xy = np.array([(x, y) for x in (-0.3, 0.3) for y in ys])
    guides = strands(guide_xy)
    rng = np.random.default_rng(0)
    hair_xy = np.column_stack([rng.uniform(-0.25, 0.25, 400), rng.uniform(-1.45, 1.45, 400)])
    hairs = strands(hair_xy)
    n = len(ys)
    tris = [t for i in range(n - 1) for t in ((i, n + i, n + i + 1), (i, n + i + 1, i + 1))]

    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    g, h = author_groom(stage, guides, hairs, tris)
    for f in (1, 2, 3):
        g.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(wrapped(guides, amplitude).reshape(-1, 3).astype(np.float32)), f)
    pts, counts, idx = uv_sphere()
    pts = pts + CENTRE
    body = UsdGeom.Xform.Define(stage, "/World/Body")
    sphere = UsdGeom.Mesh.Define(stage, "/World/Body/Sphere")
    sphere.CreateFaceVertexCountsAttr(counts)
    sphere.CreateFaceVertexIndicesAttr(idx)
    sphere.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    for f, shift in (sphere_frames or {}).items():
        sphere.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((pts + shift).astype(np.float32)), f)
    if xform_frames:
        op = body.AddTranslateOp()
        for f, shift in xform_frames.items():
            op.Set(Gf.Vec3d(*shift), f)
    if colliders:
        h.GetPrim().CreateRelationship(tokens.COLLIDERS).SetTargets([body.GetPath()])
    if offset is not None:
        h.GetPrim().CreateAttribute(tokens.COLLISION_OFFSET, Sdf.ValueTypeNames.Float).Set(offset)
    if band is not None:
        h.GetPrim().CreateAttribute(tokens.COLLISION_BAND, Sdf.ValueTypeNames.Float).Set(band)
    stage.GetRootLayer().Save()
    return tmp_path / name, hairs.reshape(-1, 3)


def inside(points, shift=(0, 0, 0), radius=1.0, tol=0.02):
    """Points deeper than tol inside the sphere (tol covers the tessellation's inscribed faces)."""
    return np.linalg.norm(points - CENTRE - np.asarray(shift), axis=1) < radius - tol


def crossing(points, shift=(0, 0, 0), radius=1.0, tol=0.02):
    """Per hair segment: does it pass deeper than tol inside the sphere?"""
    p = points.reshape(-1, K, 3) - CENTRE - np.asarray(shift)
    a, b = p[:, :-1].reshape(-1, 3), p[:, 1:].reshape(-1, 3)
    d = b - a
    t = np.clip(-(a * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-30), 0, 1)
    return np.linalg.norm(a + t[:, None] * d, axis=1) < radius - tol


def test_resolution_clears_the_collider_and_leaves_far_hairs_alone(tmp_path):
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    plain, rest = shot(tmp_path / "a", colliders=False)
    fixed, _ = shot(tmp_path / "b", band=0.2)
    usdhair.resolve(plain, tmp_path / "plain.usdc")
    report = usdhair.resolve(fixed, tmp_path / "fixed.usdc")
    before, after = read_output(tmp_path / "plain.usdc")[2], read_output(tmp_path / "fixed.usdc")[2]
    assert inside(before).sum() > 500 and crossing(before).sum() > 500
    assert inside(after).sum() == 0 and crossing(after).sum() == 0
    # Hairs that pass beside the sphere farther than offset + band (0.2) from it are untouched.
    far = np.repeat(np.abs(rest.reshape(-1, K, 3)[:, 0, 1]) > 1.25, K)
    assert far.sum() > 0
    np.testing.assert_array_equal(after[far], before[far])
    stats = [c for c in report.collisions if c["frame"] == 2][0]
    assert stats["before"] > 0 and stats["after"] == 0 and stats["unresolved"] == 0


def test_correction_follows_a_slowly_moving_collider_smoothly(tmp_path):
    frames = {f: (0.02 * (f - 1), 0.0, 0.0) for f in (1, 2, 3)}
    path, _ = shot(tmp_path, sphere_frames=frames)
    stage = Usd.Stage.Open(str(path))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    weights = []
    for f in (1, 2, 3):
        pts = r.points(f)
        assert inside(pts, frames[f]).sum() == 0
        weights.append(r.collision_weight.copy())
    step = max(np.abs(weights[1] - weights[0]).max(), np.abs(weights[2] - weights[1]).max())
    assert step < MAX_WEIGHT_STEP, step


MAX_WEIGHT_STEP = 0.15  # per-CV change of the collision blend for a 0.02 move (1% of the diameter); measured 0.085


def test_an_animated_xform_collides_like_baked_points(tmp_path):
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    shift = {1: (0, 0, 0), 2: (0.1, 0.05, -0.05), 3: (0.15, 0.0, 0.05)}
    baked, _ = shot(tmp_path / "a", sphere_frames=shift)
    moved, _ = shot(tmp_path / "b", xform_frames=shift)
    usdhair.resolve(baked, tmp_path / "baked.usdc")
    usdhair.resolve(moved, tmp_path / "moved.usdc")
    a, b = read_output(tmp_path / "baked.usdc"), read_output(tmp_path / "moved.usdc")
    for f in (1, 2, 3):
        # Equal up to the float32 rounding of the baked points, which the bisection may resolve differently.
        np.testing.assert_allclose(a[f], b[f], atol=1e-4)
        assert inside(b[f], shift[f]).sum() == 0


def test_a_turning_collider_is_built_once_and_collides_like_baked_points(tmp_path):
    # The body turns about the sphere's own axis (z, through its centre) as it drifts: every vertex moves, rigidly.
    motion = {1: ((0, 0, 0), 0.0), 2: ((0.1, 0.05, 0.0), 25.0), 3: ((0.15, 0.0, 0.05), 50.0)}

    def turned(points, f):
        (shift, degrees), a = motion[f], np.radians(motion[f][1])
        c, s = np.cos(a), np.sin(a)
        return points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + shift

    outputs = []
    for name, bake in (("baked", True), ("xform", False)):
        (tmp_path / name).mkdir()
        path, _ = shot(tmp_path / name)
        stage = Usd.Stage.Open(str(path))
        if bake:
            points = UsdGeom.Mesh.Get(stage, "/World/Body/Sphere").GetPointsAttr()
            rest = np.asarray(points.Get(), dtype=np.float64)
            for f in motion:
                points.Set(Vt.Vec3fArray.FromNumpy(turned(rest, f).astype(np.float32)), f)
        else:
            body = UsdGeom.Xform.Get(stage, "/World/Body")
            move, spin = body.AddTranslateOp(), body.AddRotateZOp()
            for f, (shift, degrees) in motion.items():
                move.Set(Gf.Vec3d(*shift), f)
                spin.Set(degrees, f)
        stage.GetRootLayer().Save()
        r = PrimResolver(stage.GetPrimAtPath(HAIR))
        out = {}
        for f in motion:
            out[f] = r.points(f).copy()
            assert r.collisions["before"] > 0 and r.collisions["after"] == 0
            assert inside(out[f], motion[f][0]).sum() == 0 and crossing(out[f], motion[f][0]).sum() == 0
        assert r.colliders.builds == 1  # frames 2 and 3 reuse frame 1's collider, turned
        outputs.append(out)
    for f in motion:  # equal up to the float32 rounding of the baked points
        np.testing.assert_allclose(outputs[0][f], outputs[1][f], atol=1e-4)


def test_a_moving_colliders_frames_do_not_depend_on_which_frames_ran_before(tmp_path):
    # Frame chunks on different machines must agree bit for bit: a resolve that starts at frame 3 reads the same
    # rest collider (the earliest time sample's pose) as one that ran frames 1 and 2 first, turned or deformed.
    path, _ = shot(tmp_path)
    stage = Usd.Stage.Open(str(path))
    body = UsdGeom.Xform.Get(stage, "/World/Body")
    spin = body.AddRotateZOp()
    points = UsdGeom.Mesh.Get(stage, "/World/Body/Sphere").GetPointsAttr()
    rest = np.asarray(points.Get(), dtype=np.float64)
    for f, degrees in {1: 0.0, 2: 20.0, 3: 45.0, 4: 60.0}.items():
        spin.Set(degrees, f)
    for f, k in {1: 1.0, 3: 1.0, 4: 1.04}.items():  # still until frame 3 (it turns rigidly), breathing at 4
        points.Set(Vt.Vec3fArray.FromNumpy((CENTRE + (rest - CENTRE) * k).astype(np.float32)), f)
    stage.GetRootLayer().Save()
    whole = PrimResolver(stage.GetPrimAtPath(HAIR))
    ran = {f: whole.points(f).copy() for f in (1, 2, 3, 4)}
    assert whole.colliders.at(3).rest is whole.colliders.at(1).rest  # frames 1-3: one collider, turned
    for start in (3, 4):
        chunk = PrimResolver(stage.GetPrimAtPath(HAIR))
        assert chunk.points(start).tobytes() == ran[start].tobytes()
        assert chunk.collisions["before"] > 0 and chunk.collisions["after"] == 0


def test_a_deforming_collider_is_rebuilt_each_frame_keeping_its_topology(tmp_path):
    path, _ = shot(tmp_path)
    stage = Usd.Stage.Open(str(path))
    points = UsdGeom.Mesh.Get(stage, "/World/Body/Sphere").GetPointsAttr()
    rest = np.asarray(points.Get(), dtype=np.float64)
    scale = {1: 1.0, 2: 1.03, 3: 0.98}  # breathing: every vertex moves, and not rigidly
    for f, k in scale.items():
        points.Set(Vt.Vec3fArray.FromNumpy((CENTRE + (rest - CENTRE) * k).astype(np.float32)), f)
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    built = []
    for f, k in scale.items():
        out = r.points(f)
        built.append(r.colliders.at(f))
        assert r.collisions["before"] > 0 and r.collisions["after"] == 0 and inside(out, radius=k).sum() == 0
    assert r.colliders.builds == 3 and len({id(c) for c in built}) == 3
    assert all(c._topology is built[0]._topology for c in built)  # closed(), the edges' pairing: found once


def test_offset_keeps_clearance(tmp_path):
    path, _ = shot(tmp_path, offset=0.1)
    usdhair.resolve(path, tmp_path / "out.usdc")
    out = read_output(tmp_path / "out.usdc")[2]
    assert inside(out, radius=1.1, tol=0.03).sum() == 0


def test_penetrating_guides_are_resolved_by_the_other_guides_and_the_surface(tmp_path):
    path, _ = shot(tmp_path, amplitude=0.2)  # the guides themselves pass through the sphere
    report = usdhair.resolve(path, tmp_path / "out.usdc")
    assert all(c["before"] > 0 and c["after"] == 0 and c["unresolved"] == 0 for c in report.collisions)
    assert all(c["surface"] > 0 for c in report.collisions)
    out = read_output(tmp_path / "out.usdc")
    for f in (1, 2, 3):
        assert inside(out[f]).sum() == 0 and crossing(out[f]).sum() == 0


def test_roots_inside_the_collider_are_reported(tmp_path, capsys):
    # The sphere sits on the roots (z = 1.5): those never move, and are counted unresolved.
    path, _ = shot(tmp_path, sphere_frames={f: (0.0, 0.0, 4.5) for f in (1, 2, 3)})
    assert cli.main(["resolve", str(path), "-o", str(tmp_path / "out.usdc"), "--quiet",
                     "--stats", str(tmp_path / "stats.json"), "--debug-primvars"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "roots inside the collider" in err
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert all(c["unresolved"] > 0 and c["after"] >= c["unresolved"] for c in stats["collisions"])
    layer = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "out.usdc"))
    hair = Sdf.Path(HAIR)
    weight = np.asarray(layer.QueryTimeSample(hair.AppendProperty("primvars:hair:debug:collisionWeight"), 2))
    assert weight.shape == (400 * K,) and weight.max() > 0.5 and weight.min() == 0.0
    points = np.asarray(layer.QueryTimeSample(hair.AppendProperty("points"), 2)).reshape(-1, K, 3)
    rest = read_output(tmp_path / "out.usdc")[2].reshape(-1, K, 3)
    np.testing.assert_array_equal(points[:, 0], rest[:, 0])
    plain, _ = shot(tmp_path, colliders=False, name="plain.usda")
    usdhair.resolve(plain, tmp_path / "plain.usdc")
    np.testing.assert_array_equal(read_output(tmp_path / "plain.usdc")[2].reshape(-1, K, 3)[:, 0], points[:, 0])


SHEET_K = 16  # CVs per hair and guide in the moving-sphere shot


def moving_sphere_shot(path, frames, hairs=120):
    """A sheet of hairs between two columns of guides, and a sphere that moves along the sheet
    from well outside it (y = -4) to its middle and back out, C2 in time (sin^2) over `frames`
    frames. The guides bend out around the sphere wherever it is, clear of it; the hairs
    interpolated between them cut through it."""
    z = np.linspace(1.5, -4.5, SHEET_K)
    ys = np.linspace(-1.5, 1.5, 7)
    guide_xy = np.array([(x, y) for x in (-0.3, 0.3) for y in ys])
    rng = np.random.default_rng(1)
    hair_xy = np.column_stack([rng.uniform(-0.25, 0.25, hairs), rng.uniform(-1.45, 1.45, hairs)])

    def lines(xy):
        out = np.zeros((len(xy), SHEET_K, 3))
        out[..., 0], out[..., 1], out[..., 2] = xy[:, None, 0], xy[:, None, 1], z[None, :]
        return out

    guides, rest = lines(guide_xy), lines(hair_xy)
    n = len(ys)
    tris = [t for i in range(n - 1) for t in ((i, n + i, n + i + 1), (i, n + i + 1, i + 1))]
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    g, h = author_groom(stage, guides, rest, tris)
    pts, counts, idx = uv_sphere()
    sphere = UsdGeom.Mesh.Define(stage, "/World/Body/Sphere")
    sphere.CreateFaceVertexCountsAttr(counts)
    sphere.CreateFaceVertexIndicesAttr(idx)
    sphere.CreatePointsAttr(Vt.Vec3fArray.FromNumpy((pts + CENTRE).astype(np.float32)))
    h.GetPrim().CreateRelationship(tokens.COLLIDERS).SetTargets(["/World/Body"])
    for f in range(1, frames + 1):
        y = -4.0 + 4.0 * np.sin(np.pi * (f - 1) / (frames - 1)) ** 2
        c = CENTRE + [0.0, y, 0.0]
        sphere.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((pts + c).astype(np.float32)), f)
        bent = guides.copy()
        bent[..., 0] += (np.sign(guides[..., 0]) * 2.2 * np.exp(-((guides[..., 2] - c[2]) / 1.2) ** 2)
                         * np.exp(-((guides[..., 1] - y) / 1.2) ** 2))
        g.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(bent.reshape(-1, 3).astype(np.float32)), f)
    stage.GetRootLayer().Save()
    return path


def sequences(path, frames):
    """(points with collision, points with collision off, guides, collision stats) over every frame."""
    stage = Usd.Stage.Open(str(path))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    colliders, off = r.colliders, type("NoColliders", (), {"active": False})()
    on, plain, guides, stats, weights = [], [], [], [], []
    for f in range(1, frames + 1):
        r.colliders = off
        plain.append(r.points(f))
        r.colliders = colliders
        on.append(r.points(f))
        stats.append(r.collisions)
        weights.append(r.collision_weight.copy())
        guides.append(r.guide_points(f))
    return np.array(on), np.array(plain), np.array(guides), stats, np.array(weights)


def sheet_pops(tmp_path, fps):
    """Pop reports (against the guides, against collision off) of the moving-sphere shot at `fps`."""
    frames = 2 * fps + 1  # two seconds: in, out
    path = moving_sphere_shot(tmp_path / f"shot{fps}.usda", frames)
    on, plain, guides, stats, weights = sequences(path, frames)
    centre = [[0.0, -4.0 + 4.0 * np.sin(np.pi * (f - 1) / (frames - 1)) ** 2, 0.0] for f in range(1, frames + 1)]
    assert all(inside(g, c, tol=0.0).sum() == 0 for g, c in zip(guides, centre))  # the guides stay clear
    assert max(c["before"] for c in stats) > 100 and all(c["after"] == 0 for c in stats)
    # Onset and release inside the range: untouched at both ends, moved in the middle.
    assert (weights[0] == 0).all() and (weights[-1] == 0).all() and weights[frames // 2].max() > 0.5
    return temporal.pop_report(on, guides), temporal.pop_report(on, guides, plain)


def test_a_sphere_moving_into_a_sheet_of_hairs_gives_no_pops_at_24_fps(tmp_path):
    against_guides, against_off = sheet_pops(tmp_path, 24)
    assert against_guides["pops"] == 0, against_guides
    assert against_off["pops"] == 0, against_off


def test_a_sphere_moving_into_a_sheet_of_hairs_gives_no_pops_at_96_fps(tmp_path):
    against_guides, against_off = sheet_pops(tmp_path, 96)
    assert against_guides["pops"] == 0, against_guides
    assert against_off["pops"] == 0, against_off


def test_the_sheet_ratio_does_not_grow_with_frame_rate(tmp_path):
    at24, _ = sheet_pops(tmp_path, 24)
    at96, _ = sheet_pops(tmp_path, 96)
    # A kink in the fix (a step in velocity) shows as a ratio growing ~4x from 24 to 96 fps.
    assert at96["ratio"] < 1.5 * at24["ratio"], (at24["ratio"], at96["ratio"])


def no_mesh_target(stage):
    UsdGeom.Xform.Define(stage, "/World/Empty")
    stage.GetPrimAtPath(HAIR).GetRelationship(tokens.COLLIDERS).SetTargets(["/World/Empty"])


def no_faces(stage):
    UsdGeom.Mesh.Get(stage, "/World/Body/Sphere").GetFaceVertexCountsAttr().Set([])


def nan_points(stage):
    attr = UsdGeom.Mesh.Get(stage, "/World/Body/Sphere").GetPointsAttr()
    pts = np.asarray(attr.Get()).copy()
    pts[3] = np.nan
    attr.Set(Vt.Vec3fArray.FromNumpy(pts))


def negative_offset(stage):
    stage.GetPrimAtPath(HAIR).CreateAttribute(tokens.COLLISION_OFFSET, Sdf.ValueTypeNames.Float).Set(-0.1)


@pytest.mark.parametrize("change, needle", [
    (no_mesh_target, "/World/Empty, which is not a Mesh and has no Mesh under it"),
    (no_faces, "/World/Body/Sphere.faceVertexCounts: the collider has no faces"),
    (nan_points, "/World/Body/Sphere.points: NaN"),
    (negative_offset, f"{HAIR}.{tokens.COLLISION_OFFSET}"),
], ids=["not a mesh", "no faces", "nan", "negative offset"])
def test_bad_colliders_are_clear_errors(tmp_path, change, needle):
    path, _ = shot(tmp_path)
    edit(path, change)
    with pytest.raises(usdhair.UsdHairError, match=needle.replace(".", r"\.")):
        usdhair.resolve(path, tmp_path / "out.usdc")
    assert not (tmp_path / "out.usdc").exists()
