"""The skinned-limb sample: fur on an arm bending 100 degrees at the elbow (DESIGN.md, "Skin attachment").

`build_limb(folder)` writes, in centimetres, Y up, 24 fps, frames 1-48 (the same three files as
usdhair.sample.build: shot.usda, shot_geo.usdc, shot_hair.usda):
- /Shot/Char/Arm/Skin: a cylinder of radius RADIUS along +X (LENGTH long, AROUND vertices round,
  a ring every RING cm), linear-blend skinned (`skinned`): the forearm (x > ELBOW) turns about the
  Z axis through the elbow by bend(frame) (0 -> BEND degrees and back, sin^2), the weights blending
  over ELBOW_BLEND cm. Its points are time-sampled (a deforming skin), default time = rest.
- /Shot/Sim/Guides: 12 guides round (1.57 cm apart) x 9 along (3.3 cm apart), FUR_LENGTH cm x 8 CVs,
  leaning down the arm, skinned with it (every CV with the weight at its root), a time sample a frame;
  their hair:connectivity, /Shot/Sim/Guides_connectivity, is their grid wrapped round the arm.
- /Shot/Char/Arm/Fur: 20,000 render hairs x 8 CVs rooted on the skin mesh between the guides,
  hair:scalp -> the skin.

`drift(stage, points, frame)` measures how far the resolved roots are from the skin and how far their
first segments turn from the rest hair deformed by the skin, from the skin's frame and from the rest hair
linear-blend skinned two ways (docs/howto/skin.md, docs/explanation/skin.md).
"""

from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from . import tokens
from .kernels import skin
from .sample import FRAMES, _curves, _mesh, _write_layers

RADIUS, LENGTH, ELBOW = 3.0, 30.0, 15.0  # cm
AROUND, RING = 48, 0.5  # skin vertices round, cm between rings
ELBOW_BLEND = 12.0  # cm over which the skin weights go from upper arm to forearm (the inside of the elbow
# compresses to 7 % of its length at 100 degrees, and does not fold)
BEND = 100.0  # degrees at the elbow, at the middle of the shot
GUIDES_AROUND, GUIDE_STEP = 12, 3.3  # guides round the arm, cm between guide rings
FUR_LENGTH, CVS = 1.5, 8


def bend(frame):
    """The elbow's angle (degrees) at a (fractional) frame: 0 at frames 1 and 48, BEND halfway."""
    return BEND * np.sin(np.pi * (np.asarray(frame, dtype=np.float64) - FRAMES[0]) / (FRAMES[1] - FRAMES[0])) ** 2


def weight(x):
    """The forearm's skin weight at x (cm along the arm): smoothstep over ELBOW_BLEND about the elbow."""
    t = np.clip((np.asarray(x) - (ELBOW - 0.5 * ELBOW_BLEND)) / ELBOW_BLEND, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def skinned(points, weights, frame):
    """Linear-blend skinning: points (..., 3) with forearm weights (...) -> (..., 3) at `frame`."""
    a = np.radians(bend(frame))
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    e = np.array([ELBOW, 0.0, 0.0])
    fore = (points - e) @ R.T + e
    w = np.asarray(weights)[..., None]
    return (1.0 - w) * points + w * fore


def cylinder():
    """The skin at rest: (points (V, 3), faceVertexCounts, faceVertexIndices) of quads."""
    rings = int(round(LENGTH / RING)) + 1
    x = np.linspace(0.0, LENGTH, rings)
    phi = 2.0 * np.pi * np.arange(AROUND) / AROUND
    pts = np.stack([np.repeat(x, AROUND), RADIUS * np.tile(np.cos(phi), rings), RADIUS * np.tile(np.sin(phi), rings)],
                   axis=1)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(AROUND), indexing="ij")
    a, b = i * AROUND + j, i * AROUND + (j + 1) % AROUND
    quads = np.stack([a, b, b + AROUND, a + AROUND], axis=-1).reshape(-1, 4)
    return pts, np.full(len(quads), 4), quads.ravel()


def on_skin(x, phi):
    """Points (n, 3) of the polygonal cylinder (exactly on its flat faces) at x and angle phi (n,)."""
    step = 2.0 * np.pi / AROUND
    centre = (np.floor(phi / step) + 0.5) * step
    r = RADIUS * np.cos(0.5 * step) / np.cos(phi - centre)
    return np.stack([x, r * np.cos(phi), r * np.sin(phi)], axis=1)


def fur(roots, length, cvs=CVS):
    """(n, cvs, 3) strands from roots on the arm: out along the normal, lying over down the arm (+X)."""
    u = np.linspace(0.0, 1.0, cvs)[None, :, None]
    normal = roots * [0.0, 1.0, 1.0]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    length = np.asarray(length, dtype=np.float64).reshape(-1, 1, 1)
    return roots[:, None, :] + length * (0.55 * u * normal[:, None, :] + 0.75 * u ** 2 * np.array([1.0, 0.0, 0.0]))


def build_limb(folder, hairs=20000, seed=5, subframes=1):
    """Write the skinned-limb shot into `folder`; returns the path of shot.usda. subframes: time samples
    per frame (k > 1 adds samples at every 1/k frame: the same motion seen at k x 24 fps)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    spts, sfc, sfvi = cylinder()
    sw = weight(spts[:, 0])
    rings = np.arange(GUIDE_STEP / 2, LENGTH, GUIDE_STEP)[:9]
    gphi = 2.0 * np.pi * (np.arange(GUIDES_AROUND) + 0.5) / GUIDES_AROUND
    groots = on_skin(np.repeat(rings, GUIDES_AROUND), np.tile(gphi, len(rings)))
    guides = fur(groots, FUR_LENGTH)
    gw = weight(groots[:, 0])[:, None]
    hroots = on_skin(rng.uniform(rings[0], rings[-1], hairs), rng.uniform(0.0, 2.0 * np.pi, hairs))
    hair_rest = fur(hroots, FUR_LENGTH * rng.uniform(0.85, 1.0, hairs))

    stage = Usd.Stage.Open(Sdf.Layer.CreateNew(str(folder / "shot_geo.usdc")))
    UsdGeom.Xform.Define(stage, "/Shot")
    UsdGeom.Xform.Define(stage, "/Shot/Char")
    UsdGeom.Xform.Define(stage, "/Shot/Char/Arm")
    mesh = _mesh(stage, "/Shot/Char/Arm/Skin", spts, sfc, sfvi, (0.85, 0.68, 0.6))
    UsdGeom.Scope.Define(stage, "/Shot/Sim")
    gcurves = _curves(stage, "/Shot/Sim/Guides", guides, 0.03, (0.9, 0.3, 0.1))
    gcurves.CreatePurposeAttr(UsdGeom.Tokens.guide)
    gcurves.GetPrim().ApplyAPI(tokens.GUIDES_API)
    for f in FRAMES[0] + np.arange((FRAMES[1] - FRAMES[0]) * subframes + 1) / subframes:
        f = float(f)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(skinned(spts, sw, f).astype(np.float32)), f)
        gcurves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(
            skinned(guides, gw, f).reshape(-1, 3).astype(np.float32)), f)
    # The guides' connectivity: their grid wrapped round the arm (triangulated from the roots as they are,
    # the resolver would span the arm's inside).
    i, j = np.meshgrid(np.arange(len(rings) - 1), np.arange(GUIDES_AROUND), indexing="ij")
    a, b = i * GUIDES_AROUND + j, i * GUIDES_AROUND + (j + 1) % GUIDES_AROUND
    triangles = np.concatenate([np.stack([a, b, b + GUIDES_AROUND], -1), np.stack([a, b + GUIDES_AROUND,
                                                                                   a + GUIDES_AROUND], -1)])
    connectivity = _mesh(stage, "/Shot/Sim/Guides_connectivity", groots, np.full(triangles.size // 3, 3),
                         triangles.ravel(), (0.2, 0.9, 0.8))
    connectivity.CreatePurposeAttr(UsdGeom.Tokens.guide)
    gcurves.GetPrim().CreateRelationship(tokens.CONNECTIVITY).SetTargets([connectivity.GetPath()])
    hair = _curves(stage, "/Shot/Char/Arm/Fur", hair_rest, 0.01, (0.35, 0.22, 0.12))
    hprim = hair.GetPrim()
    hprim.ApplyAPI(tokens.INTERPOLATION_API)
    hprim.CreateRelationship(tokens.GUIDES).SetTargets([gcurves.GetPath()])
    hprim.CreateRelationship(tokens.SCALP).SetTargets([mesh.GetPath()])
    return _write_layers(folder, stage)


def drift(stage, points, frame, prim="/Shot/Char/Arm/Fur"):
    """How well resolved fur follows the skin at `frame`.

    stage: the limb shot (open), points (N, 3) the fur's resolved points at `frame` -> dict (max and 99th
    percentile over the hairs of):
    root_*: distance (cm) of each root from its rest point of the skin (its nearest point at rest,
      carried by the deformed mesh);
    shell_angle_*: angle (degrees) between each hair's first segment and the rest one deformed by the skin
      at the root, F d (F: kernels.skin.deformation, the skin's stretch and shear with its normal kept
      normal): the skinned rest hair of DESIGN.md's contract (docs/explanation/skin.md);
    angle_*: the same against the rest one turned by the skin's rotation at the root only (the skin's
      frame: smooth normal and the bound triangle's first edge);
    lbs_angle_*: against the rest hair linear-blend skinned with its root's weight (as the guides are);
    lbs_cv_angle_*: against the rest hair linear-blend skinned CV by CV, each with the weight at its own
      rest position (what skinning the fur with the body gives);
    skin_lbs_angle_*, shell_lbs_cv_angle_*: the skin frame's own angle from the first, F d's from the
      second (what linear-blend skinning's shear and volume loss at the elbow put between a skinned hair
      and the skin it grows from: a floor no frame made from the skin can go below).
    """
    fur_prim = UsdGeom.BasisCurves(stage.GetPrimAtPath(prim))
    counts = np.asarray(fur_prim.GetCurveVertexCountsAttr().Get())
    rest = np.asarray(fur_prim.GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Shot/Char/Arm/Skin"))
    spts = np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode.Default()), dtype=np.float64)
    quads = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    corners, bary = skin.bind(rest[starts], spts, triangles)
    now = np.asarray(mesh.GetPointsAttr().Get(frame), dtype=np.float64)
    at_rest, rest_frames = skin.surface(spts, skin.vertex_normals(spts, triangles), corners, bary)
    on_skin_now, frames = skin.surface(now, skin.vertex_normals(now, triangles), corners, bary)
    points = np.asarray(points, dtype=np.float64)
    first = points[starts + 1] - points[starts]
    rest_first = rest[starts + 1] - rest[starts]
    turned = np.einsum("hij,hkj,hk->hi", frames, rest_frames, rest_first)
    gradient = skin.deformation(now, triangles, *skin.rest_basis(spts, triangles))
    shell = np.einsum("hk,hkij,hj->hi", bary.astype(np.float64), gradient[corners], rest_first)
    w = weight(rest[starts, 0])
    lbs = skinned(rest[starts + 1], w, frame) - skinned(rest[starts], w, frame)
    lbs_cv = skinned(rest[starts + 1], weight(rest[starts + 1, 0]), frame) - skinned(rest[starts], w, frame)
    out = {}
    for name, value in (("root", np.linalg.norm(points[starts] - on_skin_now, axis=1)),
                        ("shell_angle", _angle(first, shell)), ("angle", _angle(first, turned)),
                        ("lbs_angle", _angle(first, lbs)), ("lbs_cv_angle", _angle(first, lbs_cv)),
                        ("skin_lbs_angle", _angle(turned, lbs)), ("shell_lbs_cv_angle", _angle(shell, lbs_cv))):
        out[f"{name}_max"], out[f"{name}_p99"] = float(value.max()), float(np.percentile(value, 99))
    return out


def _angle(a, b):
    """(n,) degrees between rows of a and b (n, 3)."""
    cos = (a * b).sum(axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
