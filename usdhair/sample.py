"""The bundled sample shot: a head turn with lagging guides over a groomed cap.

`build(folder)` writes, in centimetres, Y up, 24 fps, frames 1-48:
- shot.usda: the root layer (metadata, prim hierarchy) sublayering shot_geo.usdc;
- shot_geo.usdc: /Shot/Char/Head (animated rotateY) holding the Scalp mesh (with
  st) and the groom /Shot/Char/Head/Hair (20,000 curly render hairs x 12 CVs, in
  head space), and the simulated guides /Shot/Sim/Guides (324 curves x 16 CVs,
  world space, swaying behind the head, each guide with its own lag so neighbours
  part during the turn and come back together after it);
- the controls: 24 art-directed clumps (clump ids, one clump curve each, clumpValue
  0.5, falloff 1.5), break distances 5-8 cm on the hair (clumps part where the
  guides spread), and a clumpBlend of 0.7 on 15% of the hairs (stray clumped hairs);
- shot_hair.usda: the shot with hair.usdc (the resolve output) layered on top.
"""

from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from . import tokens

RADIUS = 10.0       # head radius, cm
CAP = 0.35          # roots where the unit normal's y > -CAP
FRAMES = (1, 48)
CLUMP_VALUE, CLUMP_FALLOFF = 0.5, 1.5   # art-directed clumps: tips pulled halfway onto the clump curve
BREAK_DISTANCE = (5.0, 8.0)           # cm: interpolation breaks as a triangle's guides part by 5-8 cm


def _cap_directions(n, cap=CAP):
    """n unit vectors on the cap y > -cap, evenly spread (Fibonacci lattice)."""
    golden = np.pi * (3.0 - np.sqrt(5.0))
    i = np.arange(n) + 0.5
    y = 1.0 - i / n * (1.0 + cap)
    r = np.sqrt(1.0 - y * y)
    a = golden * i
    return np.stack([r * np.cos(a), y, r * np.sin(a)], axis=1)


def _groom_shape(dirs, cvs, length, curl=0.0, phase=None):
    """Hairs grow out along the normal, then fall back and down: (n, cvs, 3) points."""
    s = np.linspace(0.0, 1.0, cvs)[None, :, None]
    roots = RADIUS * dirs[:, None, :]
    out = dirs.copy()
    out[:, 1] = np.maximum(out[:, 1], 0.0)
    down = np.array([0.0, -1.0, -0.35])
    fall = s ** 1.6
    path = roots + length * (s * (1.0 - 0.6 * fall) * out[:, None, :] + 0.7 * fall * s * down)
    # Keep the hair outside the head: push points that dip inside back onto a shell.
    r = np.linalg.norm(path, axis=2, keepdims=True)
    shell = RADIUS + 0.6 * s * length * 0.1 + 1e-3
    path = np.where(r < shell, path / r * shell, path)
    if curl:
        tangent = np.gradient(path, axis=1)
        side = np.cross(tangent, dirs[:, None, :])
        side /= np.maximum(np.linalg.norm(side, axis=2, keepdims=True), 1e-9)
        up = np.cross(side, tangent)
        up /= np.maximum(np.linalg.norm(up, axis=2, keepdims=True), 1e-9)
        ang = 2.0 * np.pi * 3.0 * s[..., 0] + phase[:, None]
        amp = curl * s[..., 0]
        path = path + amp[..., None] * (np.cos(ang)[..., None] * side + np.sin(ang)[..., None] * up)
    return path


def head_angle(frame):
    """Head rotateY in degrees at a (fractional) frame: a turn to one side and back."""
    t = np.clip((np.asarray(frame, dtype=np.float64) - FRAMES[0]) / (FRAMES[1] - FRAMES[0]), 0.0, 1.0)
    return 35.0 * np.sin(np.pi * t) ** 2 * np.sign(np.sin(2 * np.pi * t) + 1e-9)


def _scalp(n_lat=24, n_lon=48):
    """A UV-mapped cap mesh: (points (V, 3), faceVertexCounts, faceVertexIndices, st (V, 2))."""
    lat = np.linspace(np.pi / 2, -np.arcsin(CAP + 0.05), n_lat)
    lon = np.linspace(0.0, 2 * np.pi, n_lon + 1)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    pts = RADIUS * np.stack([np.cos(la) * np.cos(lo), np.sin(la), np.cos(la) * np.sin(lo)], axis=-1).reshape(-1, 3)
    # Azimuthal UVs (a disc): continuous over the whole cap, no seam.
    rho = (np.pi / 2 - la) / (np.pi / 2 + np.arcsin(CAP + 0.05)) * 0.5
    st = np.stack([0.5 + rho * np.cos(lo), 0.5 + rho * np.sin(lo)], axis=-1).reshape(-1, 2)
    idx = np.arange((n_lat) * (n_lon + 1)).reshape(n_lat, n_lon + 1)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return pts, np.full(len(quads), 4), quads.reshape(-1), st


def build(folder, hairs=20000, hair_cvs=12, guides=324, guide_cvs=16, clumps=24, seed=7):
    """Write the sample shot into `folder`; returns the path of shot.usda."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    length = 14.0

    guide_dirs = _cap_directions(guides)
    guide_rest = _groom_shape(guide_dirs, guide_cvs, length)
    hair_dirs = _cap_directions(hairs) + rng.normal(scale=0.004, size=(hairs, 3))
    hair_dirs /= np.linalg.norm(hair_dirs, axis=1, keepdims=True)
    hair_rest = _groom_shape(hair_dirs, hair_cvs, length * rng.uniform(0.9, 1.05, (hairs, 1, 1)),
                             curl=0.35, phase=rng.uniform(0, 2 * np.pi, hairs))
    clump_curves = rng.choice(guides, clumps, replace=False)  # each clump's curve is its centre guide
    clump_id = np.argmax(guide_dirs @ guide_dirs[clump_curves].T, axis=1)
    lag = 6.0 * rng.uniform(0.2, 2.5, (guides, 1))  # guides lag differently: neighbours part during the turn

    geo = Sdf.Layer.CreateNew(str(folder / "shot_geo.usdc"))
    stage = Usd.Stage.Open(geo)
    UsdGeom.Xform.Define(stage, "/Shot")
    UsdGeom.Xform.Define(stage, "/Shot/Char")
    head = UsdGeom.Xform.Define(stage, "/Shot/Char/Head")
    rot = head.AddRotateYOp()
    for f in range(FRAMES[0], FRAMES[1] + 1):
        rot.Set(float(head_angle(f)), f)

    scalp = UsdGeom.Mesh.Define(stage, "/Shot/Char/Head/Scalp")
    spts, sfc, sfvi, sst = _scalp()
    scalp.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(spts.astype(np.float32)))
    scalp.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(sfc.astype(np.int32)))
    scalp.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(sfvi.astype(np.int32)))
    scalp.CreateSubdivisionSchemeAttr("none")
    scalp.CreateDisplayColorAttr([(0.85, 0.68, 0.6)])
    UsdGeom.PrimvarsAPI(scalp).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray.FromNumpy(sst.astype(np.float32)))

    UsdGeom.Scope.Define(stage, "/Shot/Sim")
    gcurves = UsdGeom.BasisCurves.Define(stage, "/Shot/Sim/Guides")
    gcurves.CreateTypeAttr(UsdGeom.Tokens.linear)
    gcurves.CreatePurposeAttr(UsdGeom.Tokens.guide)
    gcurves.CreateCurveVertexCountsAttr(Vt.IntArray([guide_cvs] * guides))
    gcurves.CreateWidthsAttr(Vt.FloatArray([0.08]))
    gcurves.CreateDisplayColorAttr([(0.9, 0.3, 0.1)])
    gpts = gcurves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(guide_rest.reshape(-1, 3).astype(np.float32)))
    u = np.linspace(0.0, 1.0, guide_cvs)
    for f in range(FRAMES[0], FRAMES[1] + 1):
        # Each CV follows the head with a lag growing toward the tip: a sway behind the turn.
        # The root segments are pinned to the scalp, as in a hair sim.
        a = np.radians(head_angle(f - lag * np.clip((u - 0.15) / 0.85, 0.0, 1.0)))
        x, y, z = guide_rest[..., 0], guide_rest[..., 1], guide_rest[..., 2]
        moved = np.stack([np.cos(a) * x + np.sin(a) * z, y, -np.sin(a) * x + np.cos(a) * z], axis=-1)
        gpts.Set(Vt.Vec3fArray.FromNumpy(moved.reshape(-1, 3).astype(np.float32)), f)
    gprim = gcurves.GetPrim()
    gprim.ApplyAPI(tokens.GUIDES_API)
    UsdGeom.PrimvarsAPI(gprim).CreatePrimvar(tokens.CLUMP_ID.removeprefix("primvars:"), Sdf.ValueTypeNames.IntArray,
                                             UsdGeom.Tokens.uniform).Set(Vt.IntArray.FromNumpy(clump_id.astype(np.int32)))
    gprim.CreateAttribute(tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray).Set(
        Vt.IntArray.FromNumpy(clump_curves.astype(np.int32)))
    for name, value in ((tokens.CLUMP_VALUE, CLUMP_VALUE), (tokens.CLUMP_FALLOFF, CLUMP_FALLOFF)):
        UsdGeom.PrimvarsAPI(gprim).CreatePrimvar(name.removeprefix("primvars:"), Sdf.ValueTypeNames.FloatArray,
                                                 UsdGeom.Tokens.constant).Set(Vt.FloatArray([value]))

    hair = UsdGeom.BasisCurves.Define(stage, "/Shot/Char/Head/Hair")
    hair.CreateTypeAttr(UsdGeom.Tokens.linear)
    hair.CreateCurveVertexCountsAttr(Vt.IntArray([hair_cvs] * hairs))
    hair.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(hair_rest.reshape(-1, 3).astype(np.float32)))
    hair.CreateWidthsAttr(Vt.FloatArray([0.02]))
    hair.CreateDisplayColorAttr([(0.35, 0.22, 0.12)])
    hprim = hair.GetPrim()
    hprim.ApplyAPI(tokens.INTERPOLATION_API)
    hprim.CreateRelationship(tokens.GUIDES).SetTargets([gprim.GetPath()])
    hprim.CreateRelationship(tokens.SCALP).SetTargets([scalp.GetPath()])
    hprim.CreateAttribute(tokens.BREAK_MIN, Sdf.ValueTypeNames.Float).Set(BREAK_DISTANCE[0])
    hprim.CreateAttribute(tokens.BREAK_MAX, Sdf.ValueTypeNames.Float).Set(BREAK_DISTANCE[1])
    UsdGeom.PrimvarsAPI(hprim).CreatePrimvar(tokens.CLUMP_BLEND.removeprefix("primvars:"), Sdf.ValueTypeNames.FloatArray,
                                             UsdGeom.Tokens.uniform).Set(
        Vt.FloatArray.FromNumpy((rng.random(hairs) < 0.15).astype(np.float32) * 0.7))
    stage.GetRootLayer().Save()

    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths.append("shot_geo.usdc")
    top = Sdf.Layer.CreateNew(str(folder / "shot_hair.usda"))
    top.subLayerPaths.append("hair.usdc")
    top.subLayerPaths.append("shot.usda")
    for layer in (shot, top):
        layer.timeCodesPerSecond = layer.framesPerSecond = 24
        layer.startTimeCode, layer.endTimeCode = FRAMES
        layer.defaultPrim = "Shot"
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y)
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 0.01)
        layer.Save()
    return folder / "shot.usda"

