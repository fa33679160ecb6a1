"""The benchmark's shot: the standard case of DESIGN.md, "Performance budget", and the authoring that
the measurements put on copies of it (controls, collider, manual weights).

A head-like cap of guides swaying about the vertical axis with a lag along the hair, render hairs
with HairInterpolationAPI -> guides, uniform-arc-length CVs, written as one .usdc.
"""

import os

import numpy as np

import usdhair  # noqa: F401  registers the schema plugin: before any other pxr use
from usdhair import tokens

from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: E402  (after usdhair, on purpose)

RADIUS = 10.0          # head radius
CAP = 0.35             # roots where the unit normal's y > -CAP
LENGTH = 14.0          # hair length
TCPS = 24.0
GUIDES_PATH = "/Shot/Sim/Guides"
HAIR_PATH = "/Shot/Head/Hair"
HAIR_PATH_SAMPLE = "/Shot/Char/Head/Hair"  # the bundled samples' render hair (usdhair.sample)


def cap_directions(n, cap=CAP):
    """n unit vectors evenly spread over the cap y > -cap (Fibonacci lattice)."""
    golden = np.pi * (3.0 - np.sqrt(5.0))
    i = np.arange(n) + 0.5
    y = 1.0 - i / n * (1.0 + cap)
    r = np.sqrt(np.maximum(1.0 - y * y, 0.0))
    a = golden * i
    return np.stack([r * np.cos(a), y, r * np.sin(a)], axis=1)


def arc_hairs(dirs, cvs, length, bend):
    """Hairs growing out along the normal and bending down (and back): circular arcs.

    dirs (n, 3) unit root normals, cvs, length (n,), bend (n,) total bend angle in radians
    -> (n, cvs, 3) float64. CVs are at uniform angle on a circle, so at uniform arc length.
    The bend direction is perpendicular to the normal, so a hair never enters the head.
    """
    down = np.array([0.0, -1.0, -0.35])
    down /= np.linalg.norm(down)
    side = down - (dirs @ down)[:, None] * dirs
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    theta = np.linspace(0.0, 1.0, cvs)[None, :] * bend[:, None]          # (n, cvs)
    rc = (length / bend)[:, None, None]
    return (RADIUS * dirs[:, None, :]
            + rc * (np.sin(theta)[..., None] * dirs[:, None, :]
                    + (1.0 - np.cos(theta))[..., None] * side[:, None, :]))


def sway_rotations(frame, u, start):
    """(K, 3, 3) column-vector rotations of each guide CV at `frame`: a head turn about the
    vertical axis plus a small nod, both lagging along the hair (u = normalized length)."""
    lag = 6.0 * u
    yaw = np.radians(25.0) * np.sin(2.0 * np.pi * (frame - start - lag) / 40.0)
    nod = np.radians(6.0) * np.sin(2.0 * np.pi * (frame - start - lag) / 23.0)
    cy, sy, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(nod), np.sin(nod)
    one, zero = np.ones_like(u), np.zeros_like(u)
    ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1),
                   np.stack([-sy, zero, cy], -1)], -2)
    rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cx, -sx], -1),
                   np.stack([zero, sx, cx], -1)], -2)
    return rx @ ry


def build_stage(path, hairs, hair_cvs, guides, guide_cvs, stage_frames, clumps=24, seed=7):
    """Write the benchmark shot to `path` (.usdc). Returns a dict of facts about it."""
    rng = np.random.default_rng(seed)
    start, end = 1, stage_frames

    gdirs = cap_directions(guides)
    grest = arc_hairs(gdirs, guide_cvs, np.full(guides, LENGTH), np.full(guides, 2.0))
    hdirs = cap_directions(hairs)
    hrest = arc_hairs(hdirs, hair_cvs, LENGTH * rng.uniform(0.9, 1.05, hairs), rng.uniform(1.8, 2.2, hairs))
    centers = gdirs[rng.choice(guides, min(clumps, guides), replace=False)]
    clump_id = np.argmax(gdirs @ centers.T, axis=1).astype(np.int32)

    layer = Sdf.Layer.CreateNew(str(path))
    stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetTimeCodesPerSecond(TCPS)
    stage.SetFramesPerSecond(TCPS)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    root = UsdGeom.Xform.Define(stage, "/Shot")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Xform.Define(stage, "/Shot/Head")
    UsdGeom.Scope.Define(stage, "/Shot/Sim")

    g = UsdGeom.BasisCurves.Define(stage, GUIDES_PATH)
    g.CreateTypeAttr(UsdGeom.Tokens.linear)
    g.CreatePurposeAttr(UsdGeom.Tokens.guide)
    g.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(guides, guide_cvs, dtype=np.int32)))
    g.CreateWidthsAttr(Vt.FloatArray([0.08]))
    g.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    gpoints = g.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(grest.reshape(-1, 3).astype(np.float32)))
    u = np.linspace(0.0, 1.0, guide_cvs)
    for f in range(start, end + 1):
        moved = np.einsum("kij,gkj->gki", sway_rotations(f, u, start), grest)
        gpoints.Set(Vt.Vec3fArray.FromNumpy(moved.reshape(-1, 3).astype(np.float32)), Usd.TimeCode(f))
    gprim = g.GetPrim()
    gprim.ApplyAPI(tokens.GUIDES_API)
    UsdGeom.PrimvarsAPI(gprim).CreatePrimvar(
        tokens.CLUMP_ID.removeprefix("primvars:"), Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform
    ).Set(Vt.IntArray.FromNumpy(clump_id))

    h = UsdGeom.BasisCurves.Define(stage, HAIR_PATH)
    h.CreateTypeAttr(UsdGeom.Tokens.linear)
    h.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(hairs, hair_cvs, dtype=np.int32)))
    h.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(hrest.reshape(-1, 3).astype(np.float32)))
    h.CreateWidthsAttr(Vt.FloatArray([0.02]))
    h.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    hprim = h.GetPrim()
    hprim.ApplyAPI(tokens.INTERPOLATION_API)
    hprim.CreateRelationship(tokens.GUIDES).SetTargets([gprim.GetPath()])
    layer.Save()
    return {"stage_frames": [start, end], "clumps": int(len(np.unique(clump_id))),
            "stage_bytes": os.path.getsize(path)}


def write_variant(base_path, path, author):
    """Copy the base shot to `path` and author the controls on it (the base stays as it is)."""
    import shutil

    shutil.copyfile(base_path, path)
    stage = Usd.Stage.Open(str(path))
    author(stage)
    stage.GetRootLayer().Save()
    return os.path.getsize(path)


def author_breaks(lo, hi):
    def author(stage):
        prim = stage.GetPrimAtPath(HAIR_PATH)
        prim.CreateAttribute(tokens.BREAK_MIN, Sdf.ValueTypeNames.Float).Set(float(lo))
        prim.CreateAttribute(tokens.BREAK_MAX, Sdf.ValueTypeNames.Float).Set(float(hi))
    return author


def author_connectivity(triangles, roots):
    """hair:connectivity: a Mesh of the resolver's own triangles (faceVertexIndices = guide indices)."""
    def author(stage):
        mesh = UsdGeom.Mesh.Define(stage, "/Shot/Sim/GuideConnectivity")
        mesh.CreatePurposeAttr(UsdGeom.Tokens.guide)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(roots, dtype=np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(triangles), 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(triangles, dtype=np.int32).ravel()))
        stage.GetPrimAtPath(GUIDES_PATH).CreateRelationship(tokens.CONNECTIVITY).SetTargets([mesh.GetPath()])
    return author


def author_weights(n_triples, rng, frames=None):
    """hair:weights, random in [0.5, 1.5] per triple: one static array, or one per frame in `frames`."""
    def author(stage):
        attr = stage.GetPrimAtPath(GUIDES_PATH).CreateAttribute(tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array)
        for f in ([None] if frames is None else frames):
            w = Vt.Vec3fArray.FromNumpy(rng.uniform(0.5, 1.5, (n_triples, 3)).astype(np.float32))
            attr.Set(w) if f is None else attr.Set(w, Usd.TimeCode(f))
    return author


def author_clumps(curves_, ids, value=0.5, falloff=1.0):
    def author(stage):
        prim = stage.GetPrimAtPath(GUIDES_PATH)
        prim.CreateAttribute(tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray).Set(
            Vt.IntArray.FromNumpy(np.asarray(curves_, dtype=np.int32)))
        pv = UsdGeom.PrimvarsAPI(prim)
        pv.CreatePrimvar(tokens.CLUMP_ID.removeprefix("primvars:"), Sdf.ValueTypeNames.IntArray,
                         UsdGeom.Tokens.uniform).Set(Vt.IntArray.FromNumpy(np.asarray(ids, dtype=np.int32)))
        for name, v in ((tokens.CLUMP_VALUE, value), (tokens.CLUMP_FALLOFF, falloff)):
            pv.CreatePrimvar(name.removeprefix("primvars:"), Sdf.ValueTypeNames.FloatArray,
                             UsdGeom.Tokens.constant).Set(Vt.FloatArray([v]))
    return author


def all_of(*authors):
    def author(stage):
        for a in authors:
            a(stage)
    return author

