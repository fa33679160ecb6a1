"""The bundled sample shots: a head turn with lagging guides over a groomed cap, and long hair
on shrugging shoulders for collision resolution.

`build(folder)` writes, in centimetres, Y up, 24 fps, frames 1-48:
- shot.usda: the root layer (metadata, prim hierarchy) sublayering shot_geo.usdc;
- shot_geo.usdc: /Shot/Char/Head (animated rotateY) holding the Scalp mesh (with
  st) and the groom /Shot/Char/Head/Hair (20,000 curly render hairs x 12 CVs, in
  head space), and the simulated guides /Shot/Sim/Guides (324 curves x 16 CVs,
  world space, swaying behind the head, each guide with its own lag so neighbours
  part during the turn and come back together after it);
- the controls: 24 art-directed clumps (clump ids, one clump curve each, clumpValue
  0.5, falloff 1.5), break distances 3-9 cm on the hair (clumps part where the
  guides spread), and a clumpBlend of 0.7 on 15% of the hairs (stray clumped hairs);
- shot_hair.usda: the shot with hair.usdc (the resolve output) layered on top.

`build_shoulders(folder)` writes the same three files for a second shot: long hair
(20,000 x 24 CVs, 324 guides x 24 CVs) parted in the middle and draped over a closed
capsule mesh of shoulders, /Shot/Char/Body/Shoulders, that shrugs 3.5 cm and back. The
guides stay clear of the shoulders on every frame, the hairs interpolated between
guides that fall either side of the shoulder line cut into them (up to ~1 cm deep, up
to ~2,300 render CVs a frame), and the hair's hair:colliders targets /Shot/Char/Body,
so `usdhair resolve` moves them back out (see docs/howto/collision.md).
"""

from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from . import tokens
from .kernels import binding
from .resolver import connectivity_of

RADIUS = 10.0       # head radius, cm
CAP = 0.35          # roots where the unit normal's y > -CAP
FRAMES = (1, 48)
CLUMP_VALUE, CLUMP_FALLOFF = 0.5, 1.5   # art-directed clumps: tips pulled halfway onto the clump curve
BREAK_DISTANCE = (3.0, 9.0)           # cm: interpolation breaks as a triangle's guides part by 3-9 cm
# (a band this wide keeps the break gradual: at 5-8 cm the fastest guides cross it in 2-3 frames)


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


HEAD_TURN = 35.0    # degrees the head turns to each side


def head_angle(frame):
    """Head rotateY in degrees at a (fractional) frame: a turn to one side (+HEAD_TURN at frame
    16.7), across to the other (-HEAD_TURN at frame 32.3) and back to 0.

    sin(2 pi t) sin^2(pi t), normalized: C-infinity inside the shot, and its value, velocity and
    acceleration all vanish at both ends (it grows like t^3), so it stays C2 where it is clamped
    (the guides sample it at frames before the first, lagging). Fastest at mid-shot, crossing 0
    between frames 24 and 25 at 7.2 degrees a frame.
    """
    t = np.clip((np.asarray(frame, dtype=np.float64) - FRAMES[0]) / (FRAMES[1] - FRAMES[0]), 0.0, 1.0)
    peak = 0.75 * np.sqrt(0.75)  # the largest value of sin(2 pi t) sin^2(pi t), at t = 1/3
    return HEAD_TURN * np.sin(2 * np.pi * t) * np.sin(np.pi * t) ** 2 / peak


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
    return _write_layers(folder, stage)



# --------------------------------------------------------------------------- the shoulders shot

BODY_Y = -24.0        # the shoulder line (capsule axis) below the head centre, at rest
BODY_RADIUS = 7.5     # shoulder capsule radius
BODY_HALF = 13.0      # half the length of its straight part (along x)
SHRUG = 3.5           # cm the shoulders rise at the top of the shrug
HAIR_LENGTH = 36.0    # long hair: over the head, down to the shoulders and over them
GUIDE_CLEARANCE = 0.6  # the guides' drape keeps this far from the body (the "sim")
LENGTH_JITTER = 0.03  # render hairs are 97-100% of the guides' length
HAIR_CLEARANCE = (0.3, 0.9)  # the groom lies this far from the body at rest
PART_LEAN = 0.6       # how steeply hair is combed away from the parting over the top of the head


def capsule(radius=BODY_RADIUS, half=BODY_HALF, around=64, cap_rings=16, side_rings=24):
    """A closed capsule along x centred at the origin, outward-wound (rightHanded).

    -> (points (V, 3), faceVertexCounts, faceVertexIndices): quads, and triangle fans at the
    two poles; 2 * around * (2 * cap_rings + side_rings - 1) triangles once triangulated
    (7,040 by default). Its vertices lie on the capsule, its faces just inside it.
    """
    a = np.linspace(-np.pi / 2, 0.0, cap_rings + 1)[1:]
    left = np.stack([-half + radius * np.sin(a), radius * np.cos(a)], axis=1)  # (x, ring radius), pole excluded
    side = np.stack([np.linspace(-half, half, side_rings + 1)[1:-1], np.full(side_rings - 1, radius)], axis=1)
    right = left[::-1] * [-1.0, 1.0]
    profile = np.concatenate([left, side, right])
    phi = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    rings = np.stack([np.repeat(profile[:, 0], around), np.outer(profile[:, 1], np.cos(phi)).ravel(),
                      np.outer(profile[:, 1], np.sin(phi)).ravel()], axis=1)
    points = np.vstack([[-half - radius, 0.0, 0.0], rings, [half + radius, 0.0, 0.0]])
    n, j = len(profile), np.arange(around)

    def at(i, jj):
        return 1 + i * around + jj % around

    first = np.stack([np.zeros(around, dtype=np.int64), at(0, j + 1), at(0, j)], axis=1)
    quads = np.concatenate([np.stack([at(i, j), at(i, j + 1), at(i + 1, j + 1), at(i + 1, j)], axis=1)
                            for i in range(n - 1)])
    last = np.stack([np.full(around, len(points) - 1), at(n - 1, j), at(n - 1, j + 1)], axis=1)
    counts = np.concatenate([np.full(around, 3), np.full(len(quads), 4), np.full(around, 3)])
    indices = np.concatenate([first.ravel(), quads.ravel(), last.ravel()])
    return points, counts, indices


def shoulder_lift(frame):
    """How far (cm) the shoulders have risen at `frame`: one shrug, up and back down over the shot."""
    t = np.clip((np.asarray(frame, dtype=np.float64) - FRAMES[0]) / (FRAMES[1] - FRAMES[0]), 0.0, 1.0)
    return SHRUG * np.sin(np.pi * t) ** 2


def leaves_head(dirs, part=None):
    """Where hair combed away from a middle parting leaves the head: (n, 3) unit directions on its
    equator (y = 0), or the root's own direction for roots below it. dirs (n, 3) unit root
    directions; part (n,) +1 / -1 the side of the parting (x = 0), default the sign of the root's x."""
    n = len(dirs)
    part = np.where(dirs[:, 0] >= 0, 1.0, -1.0) if part is None else np.broadcast_to(np.asarray(part, float), (n,))
    e = np.stack([part * (np.abs(dirs[:, 0]) + PART_LEAN * np.maximum(dirs[:, 1], 0.0)), np.zeros(n), dirs[:, 2]], 1)
    return np.where(dirs[:, 1:2] > 0, e / np.linalg.norm(e, axis=1, keepdims=True), dirs)


def drape(dirs, lengths, cvs, lift=0.0, head_clearance=0.3, body_clearance=GUIDE_CLEARANCE, part=None, side=None):
    """Long hair parted in the middle, lying over the head and draped over the shoulders: a cheap
    stand-in for a sim.

    dirs (n, 3) unit root directions on the scalp, lengths (n,), lift: the shoulders' rise, the
    clearances (scalars or (n,)) kept from the head and the body -> (n, cvs, 3) points at uniform
    arc length. Each hair leaves the scalp along its normal onto a shell head_clearance out and
    runs over it, away from the parting (x = 0), down to the head's equator; from there it falls
    in the vertical plane of that point like a taut rope: straight down, or, where the shoulders
    are under it, straight to its tangent on the shoulder capsule grown by body_clearance, around
    it and down. part (n,) +1 / -1: the side of the parting the hair is combed to (default the
    sign of its root's x); side (n,) +1 (front, +z) / -1 (back): the side of the shoulder line it
    falls to (default the sign of its z where it leaves the head). Both are discontinuous by
    nature; everything else moves continuously with the root and `lift`.
    """
    n = len(dirs)
    lengths = np.broadcast_to(np.asarray(lengths, dtype=np.float64), (n,))
    ch = np.broadcast_to(np.asarray(head_clearance, dtype=np.float64), (n,))
    cb = np.broadcast_to(np.asarray(body_clearance, dtype=np.float64), (n,))
    shell = RADIUS + ch
    # Over the head: from the root direction d to the equator point e along a great circle.
    e = leaves_head(dirs, part)
    angle = np.arccos(np.clip((dirs * e).sum(axis=1), -1.0, 1.0))
    w = e - (dirs * e).sum(axis=1, keepdims=True) * dirs
    w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-12)
    hang = shell[:, None] * e
    # Below it: the shoulder capsule's cross-section in the plane x = hang_x, a circle grown by cb.
    dx = np.maximum(np.abs(hang[:, 0]) - BODY_HALF, 0.0)
    rho = np.sqrt(np.maximum((BODY_RADIUS + cb) ** 2 - dx ** 2, 0.0))
    yb = BODY_Y + lift
    hy, hz = hang[:, 1] - yb, hang[:, 2]
    touch = np.abs(hz) < rho
    side = np.where(hz >= 0, 1.0, -1.0) if side is None else np.broadcast_to(np.asarray(side, dtype=np.float64), (n,))
    dist = np.hypot(hy, hz)
    psi = np.arctan2(hz, hy)  # from +y toward +z
    tangent = psi + side * np.arccos(np.clip(rho / np.maximum(dist, 1e-12), -1.0, 1.0))
    tip = np.stack([hang[:, 0], yb + rho * np.cos(tangent), rho * np.sin(tangent)], axis=1)
    straight = np.where(touch, np.linalg.norm(tip - hang, axis=1), np.inf)
    ray = np.where(touch[:, None], (tip - hang) / np.maximum(straight, 1e-12)[:, None], [0.0, -1.0, 0.0])
    wrap = np.where(touch, rho * (np.pi / 2 - np.abs(tangent)), 0.0)
    pieces = np.stack([ch, shell * angle, straight, wrap], axis=1)
    ends = np.cumsum(pieces, axis=1)  # (n, 4): where each piece ends, in arc length

    s = np.linspace(0.0, 1.0, cvs)[None, :] * lengths[:, None]  # (n, cvs)
    which = (s[:, :, None] > ends[:, None, :]).sum(axis=2)    # 0 out of the scalp .. 4 hanging below
    t = s - np.concatenate([np.zeros((n, 1)), ends], axis=1)[np.arange(n)[:, None], which]
    col = lambda a: a[:, None, :]  # noqa: E731  (n, 3) -> (n, 1, 3)
    root = RADIUS * col(dirs) + t[..., None] * col(dirs)
    th = (t / shell[:, None])[..., None]
    head = shell[:, None, None] * (np.cos(th) * col(dirs) + np.sin(th) * col(w))
    fall = col(hang) + t[..., None] * col(ray)
    phi = tangent[:, None] + side[:, None] * t / np.maximum(rho[:, None], 1e-12)
    around = np.stack([np.broadcast_to(hang[:, None, 0], phi.shape), yb + rho[:, None] * np.cos(phi),
                       rho[:, None] * np.sin(phi)], axis=-1)
    below = np.stack([hang[:, 0], np.full(n, yb), side * rho], axis=1)
    down = col(below) - t[..., None] * np.array([0.0, 1.0, 0.0])
    return np.select([which[..., None] == k for k in range(4)], [root, head, fall, around], down)


def _write_layers(folder, geo_stage):
    """Save shot_geo.usdc; write shot.usda (sublayering it) and shot_hair.usda (hair.usdc over the shot)."""
    geo_stage.GetRootLayer().Save()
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


SAMPLE_FILES = ("shot.usda", "shot_geo.usdc", "shot_hair.usda")
STAMP = ".usdhair_sample.json"  # written last by reuse_or_build: which usdhair built the folder


def _builder_stamp():
    """What identifies the sample a build writes: the package version and this module's source."""
    import hashlib
    from importlib import metadata

    try:
        version = metadata.version("usdhair")
    except metadata.PackageNotFoundError:
        version = "unknown"
    return {"usdhair": version, "builder": hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]}


def reuse_or_build(folder, say=None):
    """The sample shot in `folder`: reused when it is complete and was built by this usdhair
    (same version, same sample builder), else built (say(line), if given, tells which first).
    -> shot.usda's path."""
    import json

    folder = Path(folder)
    stamp_file = folder / STAMP
    try:
        stamp = json.loads(stamp_file.read_text())
    except (OSError, ValueError):
        stamp = None
    complete = all((folder / name).is_file() for name in SAMPLE_FILES)
    if stamp == _builder_stamp() and complete:
        if say:
            say(f"reusing the bundled sample in {folder} (built by this usdhair; delete the folder to rebuild it)")
        return folder / "shot.usda"
    why = " (the one there was built by another usdhair)" if complete else " (the one there is incomplete)" \
        if folder.exists() else ""
    if say:
        say(f"building the bundled sample in {folder}{why}")
    stamp_file.unlink(missing_ok=True)
    shot = build(folder)
    stamp_file.write_text(json.dumps(_builder_stamp()) + "\n")
    return shot


def _mesh(stage, path, points, counts, indices, color):
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, dtype=np.int32)))
    mesh.CreateSubdivisionSchemeAttr("none")
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDisplayColorAttr([color])
    return mesh


def _curves(stage, path, points, width, color):
    curves = UsdGeom.BasisCurves.Define(stage, path)
    curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([points.shape[1]] * len(points)))
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.reshape(-1, 3).astype(np.float32)))
    curves.CreateWidthsAttr(Vt.FloatArray([width]))
    curves.CreateDisplayColorAttr([color])
    return curves


def build_shoulders(folder, hairs=20000, hair_cvs=24, guides=324, guide_cvs=24, seed=11):
    """Write the shoulders shot into `folder`; returns the path of shot.usda.

    Long hair lies over the shoulders, a closed capsule mesh (/Shot/Char/Body/Shoulders, 7,040
    triangles) under /Shot/Char/Body, which shrugs (an animated translate) by SHRUG cm and back
    over frames 1-48. The guides (/Shot/Sim/Guides, 324 x 24 CVs) are draped over the shoulders
    every frame clear of them (`drape`, GUIDE_CLEARANCE); the groom (/Shot/Char/Head/Hair, 20,000
    x 24 CVs) is draped the same way at rest, clear of them too, and targets /Shot/Char/Body with
    hair:colliders. Where a connectivity triangle's guides fall either side of the shoulder line,
    the hairs interpolated between them cut into the shoulders as the shrug reshapes the drape;
    the resolver's collision pass moves them back toward their dominant guide.
    Same files as `build`: shot.usda, shot_geo.usdc, shot_hair.usda.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    guide_dirs = _cap_directions(guides)
    guide_lengths = np.full(guides, HAIR_LENGTH)
    hair_dirs = _cap_directions(hairs) + rng.normal(scale=0.004, size=(hairs, 3))
    hair_dirs /= np.linalg.norm(hair_dirs, axis=1, keepdims=True)
    guide_part = np.where(guide_dirs[:, 0] >= 0, 1.0, -1.0)
    guide_side = np.where(leaves_head(guide_dirs)[:, 2] >= 0, 1.0, -1.0)
    guide_rest = drape(guide_dirs, guide_lengths, guide_cvs, part=guide_part, side=guide_side)

    stage = Usd.Stage.Open(Sdf.Layer.CreateNew(str(folder / "shot_geo.usdc")))
    UsdGeom.Xform.Define(stage, "/Shot")
    UsdGeom.Xform.Define(stage, "/Shot/Char")
    UsdGeom.Xform.Define(stage, "/Shot/Char/Head")
    spts, sfc, sfvi, sst = _scalp()
    scalp = _mesh(stage, "/Shot/Char/Head/Scalp", spts, sfc, sfvi, (0.85, 0.68, 0.6))
    UsdGeom.PrimvarsAPI(scalp).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        Vt.Vec2fArray.FromNumpy(sst.astype(np.float32)))
    body = UsdGeom.Xform.Define(stage, "/Shot/Char/Body")
    lift = body.AddTranslateOp()
    for f in range(FRAMES[0], FRAMES[1] + 1):
        lift.Set((0.0, BODY_Y + float(shoulder_lift(f)), 0.0), f)
    _mesh(stage, "/Shot/Char/Body/Shoulders", *capsule(), (0.75, 0.6, 0.55))

    UsdGeom.Scope.Define(stage, "/Shot/Sim")
    gcurves = _curves(stage, "/Shot/Sim/Guides", guide_rest, 0.08, (0.9, 0.3, 0.1))
    gcurves.CreatePurposeAttr(UsdGeom.Tokens.guide)
    gpts = gcurves.GetPointsAttr()
    for f in range(FRAMES[0], FRAMES[1] + 1):
        moved = drape(guide_dirs, guide_lengths, guide_cvs, lift=float(shoulder_lift(f)), part=guide_part,
                      side=guide_side)
        gpts.Set(Vt.Vec3fArray.FromNumpy(moved.reshape(-1, 3).astype(np.float32)), f)
    gcurves.GetPrim().ApplyAPI(tokens.GUIDES_API)

    hair = _curves(stage, "/Shot/Char/Head/Hair", np.zeros((hairs, hair_cvs, 3)), 0.02, (0.35, 0.22, 0.12))
    hprim = hair.GetPrim()
    hprim.ApplyAPI(tokens.INTERPOLATION_API)
    hprim.CreateRelationship(tokens.GUIDES).SetTargets([gcurves.GetPath()])
    hprim.CreateRelationship(tokens.SCALP).SetTargets([scalp.GetPath()])
    hprim.CreateRelationship(tokens.COLLIDERS).SetTargets([body.GetPath()])
    # The groom parts where the guides do: each hair falls to the side its dominant guide falls to,
    # the guide the resolver's binding gives it the largest weight (so that guide alone carries it
    # clear of the shoulders; its neighbours on the other side are what pull it into them).
    guide_roots = guide_rest[:, 0]
    triangles = connectivity_of(gcurves.GetPrim(), guide_roots, hprim, Usd.TimeCode.Default())
    bound, bary = binding.bind(RADIUS * hair_dirs, guide_roots, triangles)
    dominant = bound[np.arange(hairs), np.argmax(bary, axis=1)]
    hair_rest = drape(hair_dirs, HAIR_LENGTH * rng.uniform(1.0 - LENGTH_JITTER, 1.0, hairs), hair_cvs,
                      head_clearance=rng.uniform(0.1, 0.6, hairs), body_clearance=rng.uniform(*HAIR_CLEARANCE, hairs),
                      part=guide_part[dominant], side=guide_side[dominant])
    hair.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(hair_rest.reshape(-1, 3).astype(np.float32)))
    return _write_layers(folder, stage)
