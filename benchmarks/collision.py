"""Collision on a copy of the standard case: a rod through the back of the hair (a closed capsule of
19,712 triangles whose bounds about 10% of the hairs' boxes reach) and every guide pushed around it,
to one side, 1.5 clear, on every frame (what a sim leaves): the hairs interpolated between guides that
pass either side cut through it. points(frame) with and without the pass, per frame, its split, rays.
Then the head case (benchmarks/collision_head.py) on the same standard case with its head static, turning (a rigid
motion: the collider and its band are kept) and breathing (a deforming collider: rebuilt each frame), the frame with
and without the collider and the narrow bands built per frame (moving_heads)."""

import gc
import sys

import numpy as np
from pxr import Usd, UsdGeom, Vt

from usdhair import tokens

from benchmarks.common import median, profile_points, timed
from benchmarks.shot import GUIDES_PATH, HAIR_PATH, write_variant

FLAG = "collision"
HELP = ("also time collision resolution against a 20k-triangle collider near ~10%% of the hairs "
        "(default on; --no-collision skips)")
DEFAULT = True
TARGET_COLLISION = 0.2  # s/frame that collision resolution adds to points(frame)

# The collision section's collider: a rod through the back of the hair (an arm, a hand), a closed
# capsule along x of 19,712 triangles whose bounds about 10% of the hairs' boxes reach. Every
# frame each guide is pushed around it, to one side, with a clearance (as a sim would leave it):
# neighbouring guides that pass either side of it part, and the hairs interpolated between them
# cut through it.
COLLIDER_PATH = "/Shot/Body/Arm"
COLLIDER_CENTRE = (0.0, 6.0, -13.5)
COLLIDER_RADIUS = 1.5
COLLIDER_HALF = 9.0     # half the length of the straight part
COLLIDER_CLEARANCE = 1.5


def collider_mesh():
    """(points (V, 3), faceVertexCounts, faceVertexIndices) of the collider: 19,712 triangles once triangulated."""
    from usdhair.sample import capsule

    points, counts, indices = capsule(COLLIDER_RADIUS, COLLIDER_HALF, around=128, cap_rings=24, side_rings=30)
    return points + np.asarray(COLLIDER_CENTRE), counts, indices


def push_out(guides, clearance=None):
    """guides (G, K, 3) -> the same pushed around the collider: a sim's collision response.

    Each guide keeps to the side of the capsule's axis it passes on (at its CV closest to the
    axis, across its direction there): CVs closer than radius + clearance to the axis segment
    are mirrored onto that side if need be and moved out to radius + clearance. Continuous
    along the guide (the mirror is the identity where it switches) and over frames, unless a
    guide crosses the axis itself.
    """
    c = np.asarray(COLLIDER_CENTRE)
    axis = np.broadcast_to(c, guides.shape).copy()
    axis[..., 0] += np.clip(guides[..., 0] - c[0], -COLLIDER_HALF, COLLIDER_HALF)
    d = guides - axis
    dist = np.sqrt((d * d).sum(axis=-1))
    g = np.arange(len(guides))
    k = np.argmin(dist, axis=1)
    K = guides.shape[1]
    u = guides[g, np.minimum(k + 1, K - 1)] - guides[g, np.maximum(k - 1, 0)]
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    n = d[g, k] - (d[g, k] * u).sum(axis=1, keepdims=True) * u  # from the axis to the guide, across it
    n[:, 0] = 0.0  # across the axis, so mirroring keeps the distance to it
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    want = COLLIDER_RADIUS + (COLLIDER_CLEARANCE if clearance is None else clearance)
    close = dist < want
    side = (d * n[:, None, :]).sum(axis=-1)
    d = np.where((close & (side < 0))[..., None], d - 2.0 * side[..., None] * n[:, None, :], d)
    out = guides.copy()
    out[close] = axis[close] + d[close] / np.maximum(dist[close], 1e-12)[:, None] * want
    return out


def author_collider(stage_frames):
    """The collider Mesh under /Shot/Body, hair:colliders -> /Shot/Body, and the guides pushed around it on
    every stage frame."""
    def author(stage):
        UsdGeom.Xform.Define(stage, "/Shot/Body")
        mesh = UsdGeom.Mesh.Define(stage, COLLIDER_PATH)
        points, counts, indices = collider_mesh()
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
        mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
        stage.GetPrimAtPath(HAIR_PATH).CreateRelationship(tokens.COLLIDERS).SetTargets(["/Shot/Body"])
        curves_ = UsdGeom.BasisCurves.Get(stage, GUIDES_PATH)
        attr, counts = curves_.GetPointsAttr(), curves_.GetCurveVertexCountsAttr().Get()
        for f in stage_frames:
            pts = np.asarray(attr.Get(Usd.TimeCode(f)), dtype=np.float64).reshape(len(counts), counts[0], 3)
            attr.Set(Vt.Vec3fArray.FromNumpy(push_out(pts).reshape(-1, 3).astype(np.float32)), Usd.TimeCode(f))
    return author


class CollisionSplit:
    """PrimResolver._collide(frame), step by step, on the interpolated points of this frame."""

    def __init__(self, r):
        self.r = r

    def run(self, frame):
        """-> ([(step, seconds)], stats of the pass, rays of the bound check and detection alone)."""
        from usdhair.kernels import collision, curves, interpolation

        r, t, out = self.r, self.r.transfer, []
        table = t.table(r.guide_points(frame))
        points = interpolation.transfer(table, t.lookup, t.offsets, r.frame_weights(frame, table))
        c = r.colliders
        dt, collider = timed(c.at, frame)
        out.append(("colliders.at (read the mesh, compare, reuse the scene)", dt))
        dt, near = timed(collision.near, points, r.counts, collider, c.offset + c.band)
        out.append(("near (compiled: hair boxes vs each collider's bounds, grown by offset + band)", dt))
        rays = collider.rays
        dt, _ = timed(collision.colliding, points, r.counts, collider, c.offset, near)
        detect_rays = collider.rays - rays
        out.append(("  detection alone: collision.colliding on the near hairs (not part of the pass)", dt))
        band = max(c.band, collision.MIN_BAND * collider._scale)  # as resolve_into takes it
        dt, (hairs, first, count, _, near_cvs) = timed(collision.candidates, points, r.counts, t.render_u, collider,
                                                       c.offset, band, c.falloff)
        out.append(("  the pass's first test alone: collision.candidates (coarse bounds, the band near the surface)",
                    dt))
        cv = collision._ranges(curves.offsets(r.counts)[:-1][hairs] + first, count)
        dt, _ = timed(collision._contacts, collider, points[cv].astype(np.float64), np.cumsum(count) - count, count,
                      c.offset, c.offset + band, None, near_cvs)
        out.append(("  the pass's count before the fix alone: collision._contacts on the windows", dt))
        dt, _ = timed(r._collide, frame, table, points.copy())
        out.append(("the pass: _collide (first test, guide and push passes over the windows, exact counts)", dt))
        return out, dict(r.collisions), detect_rays


def run(args, base_path, folder):
    """The standard case with a 20k-triangle collider near ~10% of the hairs: per-frame points(frame)
    with and without the collision pass, rays per frame, the detection / resolution split."""
    from usdhair.kernels import collision, curves
    from usdhair.kernels.collider import Collider
    from usdhair.resolver import PrimResolver

    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    out = {"target": TARGET_COLLISION, "frames": frames, "centre": COLLIDER_CENTRE, "radius": COLLIDER_RADIUS,
           "half": COLLIDER_HALF, "clearance": COLLIDER_CLEARANCE}
    try:
        path = folder / "shot_collision.usdc"
        stage_frames = range(args.stage_frames_start, args.stage_frames_start + args.stage_frames)
        out["author_seconds"], out["stage_bytes"] = timed(write_variant, base_path, path, author_collider(stage_frames))
        stage = Usd.Stage.Open(str(path))
        prim = stage.GetPrimAtPath(HAIR_PATH)
        out["bind_seconds"], r = timed(PrimResolver, prim)
        vertices, triangles = r.colliders.geometry(frames[0])
        out["triangles"], out["vertices"] = int(len(triangles)), int(len(vertices))
        build = [timed(Collider, vertices, triangles)[0] for _ in range(args.repeat)]
        out["scene_build_median"], out["scene_build_all"] = median(build), build
        print(f"collision: {len(triangles):,}-triangle capsule at {COLLIDER_CENTRE} (radius {COLLIDER_RADIUS}, "
              f"straight part {2 * COLLIDER_HALF}), guides pushed around it {COLLIDER_CLEARANCE} clear every frame; "
              f"embree scene build {out['scene_build_median']:.3f} s")
        sys.stdout.flush()

        # With and without the collision pass: the same resolver, its colliders switched off for the latter.
        colliders, off = r.colliders, type("NoColliders", (), {"active": False})()
        r.points(frames[0])  # warm-up, not counted
        with_times, without_times, per_frame = [], [], {}
        for _ in range(args.repeat):
            for f in frames:
                r.colliders = off
                without_times.append(timed(r.points, f)[0])
                r.colliders = colliders
                dt, pts = timed(r.points, f)
                with_times.append(dt)
                per_frame[f] = dict(r.collisions)
        out["points_with_median"], out["points_without_median"] = median(with_times), median(without_times)
        out["points_with_all"], out["points_without_all"] = with_times, without_times
        out["added_median"] = median([a - b for a, b in zip(with_times, without_times)])
        out["per_frame"] = [per_frame[f] for f in frames]
        added = {}  # the per-call differences by frame (calls go frame by frame, repeat after repeat)
        for k, (a, b) in enumerate(zip(with_times, without_times)):
            added.setdefault(frames[k % len(frames)], []).append(a - b)
        out["added_per_frame"] = [median(added[f]) for f in frames]
        hairs = len(r.counts)
        for key in ("hairs_near", "before", "after", "unresolved", "iterations", "rays", "dominant", "other_guides",
                    "surface"):
            out[f"{key}_median"] = median([c[key] for c in out["per_frame"]])
        out["hairs"], out["near_fraction"] = hairs, out["hairs_near_median"] / hairs
        # The CVs the pass moves, and that every CV it wrote is clear, at the middle frame.
        mid = frames[len(frames) // 2]
        pts = r.points(mid)
        out["moved_cvs_mid"] = int((r.collision_weight > 0).sum())
        out["moved_hairs_mid"] = int((np.add.reduceat(r.collision_weight, curves.offsets(r.counts)[:-1]) > 0).sum())
        out["colliding_after_mid"] = int(collision.colliding(pts, r.counts, colliders.at(mid), colliders.offset).sum())

        split, parts, detect_rays = CollisionSplit(r), {}, []
        for _ in range(args.repeat):
            for f in frames:
                steps, _, rays = split.run(f)
                detect_rays.append(rays)
                for name, seconds in steps:
                    parts.setdefault(name, []).append(seconds)
        out["split_median"] = {name: median(x) for name, x in parts.items()}
        out["detect_rays_median"] = median(detect_rays)
        if args.profile:
            profile_points(r, mid, "collision")
        del r, stage, prim
        gc.collect()
        path.unlink()
    except Exception as exc:  # a benchmark reports, it does not fail
        out["error"] = f"{type(exc).__name__}: {exc}"
        print(f"collision: FAILED: {out['error']}")
    try:  # the head case with its head static, turning and breathing, on this run's standard case
        out["moving"] = moving_heads(args.hairs, min(args.frames, 5), min(args.repeat, 2), folder,
                                     None if getattr(args, "curly", False) else base_path)
    except Exception as exc:
        out["moving"] = {"error": f"{type(exc).__name__}: {exc}"}
        print(f"collision, moving heads: FAILED: {out['moving']['error']}")
    sys.stdout.flush()
    return out


def rows(res):
    """Rows of the report table for the collision section."""
    c, rep = res["collision"], res["config"]["repeat"]
    moving = c.get("moving")
    moving = ([("collision: moving heads", "FAILED", "", "MISS")] if "error" in moving else moving_rows(moving)) \
        if moving else []
    if "error" in c:
        return [("collision", "FAILED", "<= 0.2 s", "MISS")] + moving
    n = len(c["frames"])
    verdict = "PASS" if c["added_median"] <= TARGET_COLLISION else "MISS"
    rows = [
        (f"collision: {c['triangles']:,}-triangle collider; hairs whose box reaches its bounds, median",
         f"{c['hairs_near_median']:,.0f} ({100 * c['near_fraction']:.1f} %)", "~10 %", ""),
        ("  render CVs colliding before / after / unresolved (roots), median per frame",
         f"{c['before_median']:,.0f} / {c['after_median']:,.0f} / {c['unresolved_median']:,.0f}", "", ""),
        ("  of those eased in the band: by the dominant guide / other guides / surface push, median",
         f"{c['dominant_median']:,.0f} / {c['other_guides_median']:,.0f} / {c['surface_median']:,.0f}", "", ""),
        (f"  moved by the pass at frame {c['frames'][n // 2]}: CVs / hairs; CVs colliding in the output",
         f"{c['moved_cvs_mid']:,} / {c['moved_hairs_mid']:,}; {c['colliding_after_mid']}", "", ""),
        (f"points(frame) with the collider, median of {len(c['points_with_all'])}", f"{c['points_with_median']:.3f} s/frame",
         "", ""),
        ("points(frame), same resolver, collision pass off", f"{c['points_without_median']:.3f} s/frame", "", ""),
        ("  collision adds (median of the per-call differences)", f"{c['added_median']:.3f} s/frame", "<= 0.2 s",
         verdict),
        ("  rays cast per frame (stats['rays']: detection + resolution), median; of which detection",
         f"{c['rays_median']:,.0f}; {c['detect_rays_median']:,.0f}", "", ""),
        ("  safety-push rounds per frame, median", f"{c['iterations_median']:.0f}", "", ""),
        *[(f"  {name}, median", f"{x:.3f} s/frame", "", "") for name, x in c["split_median"].items()],
        (f"  embree scene build (collider.Collider), median of {rep}; per frame only if the collider moves",
         f"{c['scene_build_median']:.3f} s", "", ""),
        ("  per frame, before / after / unresolved render CVs",
         " ".join(f"{p['frame']}:{p['before']}/{p['after']}/{p['unresolved']}" for p in c["per_frame"]), "", ""),
    ]
    return rows + moving



# A moving head: the head case (benchmarks/collision_head.py), its head turning (a rigid motion: Colliders.at reuses
# the collider built at its earliest time sample, its band and all, and runs the pass in its rest frame) or breathing
# (its radius scaled by 1 + BREATH sin(frame) about its centre: every vertex moves and not rigidly, so the collider and
# its band are rebuilt every frame, what a skinned head or body costs).
BREATH = 0.002
TURN = (8.0, 35.0)  # degrees: the head nods by up to the first about x and turns by up to the second about y


def breathe(stage_path, path):
    """The head case's stage at stage_path with its head breathing on every stage frame -> path."""
    from benchmarks.collision_head import HEAD_PATH

    def author(stage):
        mesh = UsdGeom.Mesh.Get(stage, HEAD_PATH)
        rest = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)
        centre = 0.5 * (rest.min(axis=0) + rest.max(axis=0))
        for f in range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1):
            points = centre + (rest - centre) * (1.0 + BREATH * np.sin(f))
            mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)), f)

    write_variant(stage_path, path, author)
    return path


def turn(stage_path, path):
    """The head case's stage at stage_path with its head nodding and turning (an animated rotateXYZ on the head mesh,
    about its centre) on every stage frame -> path."""
    from benchmarks.collision_head import HEAD_PATH

    def author(stage):
        op = UsdGeom.Xformable(stage.GetPrimAtPath(HEAD_PATH)).AddRotateXYZOp()
        for f in range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1):
            op.Set((TURN[0] * np.sin(f / 5.0), TURN[1] * np.sin(f / 8.0), 0.0), f)

    write_variant(stage_path, path, author)
    return path


def moving_heads(hairs=20_000, frames=5, repeat=2, folder=None, base=None):
    """The head case static, turning and breathing, in one run: collision_head.case's figures for each plus the narrow
    bands built per frame with the collider -> dict {"static": ..., "turning": ..., "breathing": ...}. base: the
    standard case's stage to put the head on (bench.py's), else one of `hairs` is built."""
    import tempfile
    from pathlib import Path

    from benchmarks import collision_head as head
    from usdhair.kernels.collider import Collider

    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        tmp = Path(tmp)
        if base is None:
            static = head.build_head(tmp, hairs)
        else:
            static = tmp / "head.usdc"
            write_variant(base, static, head.author_head)
        picks = [int(f) for f in np.linspace(8, 40, frames).round()]
        out = {}
        for name, path in (("static", static), ("turning", turn(static, tmp / "head_turning.usdc")),
                           ("breathing", breathe(static, tmp / "head_breathing.usdc"))):
            bands = Collider.bands_built
            out[name] = c = head.case(f"head case ({hairs:,} hairs x 32, head sphere, {name})", path, HAIR_PATH,
                                      picks, repeat, False, False)
            c["band_builds_per_frame"] = (Collider.bands_built - bands) / (1 + repeat * frames)  # and the warm-up
            head.print_rows(c)
            print(f"  narrow bands built per frame with the collider: {c['band_builds_per_frame']:.2f}")
    return out


def moving_rows(m):
    """Rows of the report table for the moving heads (moving_heads' figures)."""
    rows = []
    for name in ("static", "turning", "breathing"):
        c = m[name]
        rows += [(f"{c['name']}: points(frame) without / with the collider, median",
                  f"{c['without_median']:.3f} / {c['with_median']:.3f} s", "", ""),
                 ("  ratio; narrow bands built per frame", f"{c['ratio']:.2f}; {c['band_builds_per_frame']:.2f}",
                  "<= 2", "PASS" if c["ratio"] <= 2.0 else "MISS"),
                 ("  CVs colliding before / after", f"{c['before']:,} / {c['after']:,}", "0 after",
                  "PASS" if c["after"] == 0 else "MISS")]
    return rows
