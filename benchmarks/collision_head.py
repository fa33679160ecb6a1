"""Collision cost on the production case: the character's own head as the collider.

    python benchmarks/collision_head.py [--hairs 100000] [--frames 5] [--repeat 2] [--no-shoulders]
                                        [--pops] [--no-rss] [--profile] [--json PATH] [--tmpdir DIR]

The head case is bench.py's standard case (1,000 guides x 32 CVs, 100,000 render hairs x 32 CVs on
a head-like cap of radius 10, the guides swaying), the render hairs given a curl, with the head
as collider: a closed UV sphere (16,128 triangles) 0.1 under the roots, so every hair's box
touches it and every root sits inside the band. The shoulders case is the bundled sample
(usdhair.sample.build_shoulders: 20,000 x 24 CVs over a shrugging 7,040-triangle capsule).

For each, in one process and alternating frame by frame: PrimResolver.points(frame) with the
collider and with the collision pass switched off (the same resolver), medians, their ratio, and
the pass's own counts (CVs colliding before / after, unresolved, CVs the pass moved); in a fresh
subprocess each, the peak RSS of setup plus those frames with and without the collider.
--pops adds the shoulders' pop report over frames 1-48 (kernels/temporal.py, collision on
against collision off). `measure_all(...)` returns the figures as a dict; bench.py --collision-head
runs it (FLAG, run, rows: the benchmark package's protocol). A benchmark, never a test: it exits 0
unless its arguments are bad or a run crashes.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # `python benchmarks/collision_head.py`: the package from the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import environment, median, timed  # noqa: E402
from benchmarks.e2e import peak_rss_mb  # noqa: E402
from benchmarks.engine_rows import curl  # noqa: E402
from benchmarks.shot import HAIR_PATH, HAIR_PATH_SAMPLE, RADIUS, build_stage, write_variant  # noqa: E402
from pxr import Usd, UsdGeom, Vt  # noqa: E402
from usdhair import tokens  # noqa: E402

FLAG = "collision_head"
HELP = ("also the collision pass on the production case: the head as collider (and the shoulders), the frame with "
        "and without, ratio, peak RSS (benchmarks/collision_head.py; off by default)")
DEFAULT = False


def add_argument(parser):
    parser.add_argument("--collision-head", dest=FLAG, action="store_true", help=HELP)

HEAD_PATH = "/Shot/Head/Skull"
HEAD_RADIUS = RADIUS - 0.1   # just under the roots (radius 10)
HEAD_AROUND, HEAD_RINGS = 128, 64  # 16,128 triangles
TARGET_RATIO = 2.0           # DESIGN.md: the frame with the head as collider at most 2x the frame without
TARGET_RSS_MB = 1024.0       # and within 1 GB


def sphere(radius, around, rings):
    """(points (V, 3), faceVertexCounts, faceVertexIndices) of a closed UV sphere wound counter-clockwise
    seen from outside (quads, triangles at the poles)."""
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2.0 * np.pi, around, endpoint=False)
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi), np.cos(theta)[:, None] * np.ones_like(phi),
                     np.sin(theta)[:, None] * np.sin(phi)], axis=-1).reshape(-1, 3)
    points = radius * np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    top, bottom = 0, len(points) - 1
    at = lambda r, j: 1 + r * around + j % around  # noqa: E731
    faces = [[top, at(0, j + 1), at(0, j)] for j in range(around)]
    faces += [[at(r, j), at(r, j + 1), at(r + 1, j + 1), at(r + 1, j)] for r in range(rings - 2) for j in range(around)]
    faces += [[at(rings - 2, j), at(rings - 2, j + 1), bottom] for j in range(around)]
    counts = np.array([len(f) for f in faces], dtype=np.int32)
    return points, counts, np.concatenate(faces).astype(np.int32)


def author_head(stage):
    """The head sphere as the render hair's only collider, and the render hairs curled (engine_rows.curl)."""
    mesh = UsdGeom.Mesh.Define(stage, HEAD_PATH)
    points, counts, indices = sphere(HEAD_RADIUS, HEAD_AROUND, HEAD_RINGS)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices))
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    hair = UsdGeom.BasisCurves.Get(stage, HAIR_PATH)
    counts = np.asarray(hair.GetCurveVertexCountsAttr().Get())
    rest = np.asarray(hair.GetPointsAttr().Get(), dtype=np.float64)
    hair.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(curl(rest, counts).astype(np.float32)))
    hair.GetPrim().CreateRelationship(tokens.COLLIDERS).SetTargets([HEAD_PATH])


def build_head(folder, hairs, stage_frames=48):
    """The head case's stage in folder -> its path."""
    base = Path(folder) / f"head_base_{hairs}.usdc"
    path = Path(folder) / f"head_{hairs}.usdc"
    build_stage(base, hairs, 32, 1000, 32, stage_frames)
    write_variant(base, path, author_head)
    base.unlink()
    return path


class _Off:
    active = False


def measure(stage_path, prim_path, frames, repeat=2, profile=False):
    """points(frame) with and without the collider, alternated in this process -> dict of figures."""
    from usdhair.resolver import PrimResolver

    stage = Usd.Stage.Open(str(stage_path))
    r = PrimResolver(stage.GetPrimAtPath(prim_path))
    on, off = r.colliders, _Off()
    r.points(frames[0])  # warm-up (JIT, first pages), not counted
    r.colliders = off
    r.points(frames[0])
    with_s, without_s, per_frame = [], [], {}
    for _ in range(repeat):
        for f in frames:
            r.colliders = off
            without_s.append(timed(r.points, f)[0])
            base = r.points(f).copy() if f not in per_frame else None
            r.colliders = on
            dt, pts = timed(r.points, f)
            with_s.append(dt)
            if base is not None:
                moved = np.sqrt(((pts.astype(np.float64) - base) ** 2).sum(axis=1))
                per_frame[f] = dict(r.collisions, moved_cvs=int((moved > 0).sum()), largest_move=float(moved.max()))
    out = {"frames": list(frames), "cvs": int(r.counts.sum()), "hairs": int(len(r.counts)),
           "with_median": median(with_s), "without_median": median(without_s),
           "with_all": with_s, "without_all": without_s}
    out["ratio"] = out["with_median"] / out["without_median"]
    stats = [per_frame[f] for f in frames]
    for key in ("before", "after", "unresolved", "hairs_near", "hairs_colliding", "eased", "moved_cvs"):
        out[key] = int(sum(s.get(key, 0) for s in stats))
    out["largest_move"] = max(s["largest_move"] for s in stats)
    out["per_frame"] = stats
    if profile:
        import cProfile
        import pstats

        pr = cProfile.Profile()
        pr.enable()
        r.points(frames[len(frames) // 2])
        pr.disable()
        print(f"\n===== cProfile: points({frames[len(frames) // 2]}) with the collider, {stage_path.name} =====")
        pstats.Stats(pr, stream=sys.stdout).sort_stats("tottime").print_stats(25)
    return out


def child_rss(stage_path, prim_path, frames, collide):
    """In this (fresh) process: setup and points() on frames, with or without the collider -> peak RSS MB."""
    from usdhair.resolver import PrimResolver

    stage = Usd.Stage.Open(str(stage_path))
    r = PrimResolver(stage.GetPrimAtPath(prim_path))
    if not collide:
        r.colliders = _Off()
    for f in frames:
        r.points(f)
    return peak_rss_mb()


def peak_rss(stage_path, prim_path, frames, collide):
    cmd = [sys.executable, os.path.abspath(__file__), "--child-rss", str(stage_path), prim_path,
           ",".join(map(str, frames)), "1" if collide else "0"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"peak-RSS child failed ({proc.returncode}):\n{proc.stderr.strip()[-2000:]}")
    return float(proc.stdout.strip().splitlines()[-1])


def shoulder_pops(stage_path):
    """The shoulders' pops over every frame: collision on against collision off (one resolver, alternated)."""
    from usdhair import stage as io
    from usdhair.kernels import temporal
    from usdhair.resolver import PrimResolver

    stage = Usd.Stage.Open(str(stage_path))
    r = PrimResolver(stage.GetPrimAtPath(HAIR_PATH_SAMPLE))
    on, off = r.colliders, _Off()
    start, end = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
    guides = [io.apply_transform(io.read_points(r.guides, Usd.TimeCode(f), r.guide_counts),
                                 io.local_to(r.guides, r.render, Usd.TimeCode(f))) for f in range(start, end + 1)]
    stream = temporal.PopStream(np.array(guides))
    for f in range(start, end + 1):
        r.colliders = off
        ref = r.points(f).copy()
        r.colliders = on
        stream.add(r.points(f), ref)
    rep = stream.report()
    return {"frames": [start, end], "ratio": rep["ratio"], "pops": rep["pops"], "pop_cvs": rep["pop_cvs"],
            "pop_frames": rep["pop_frames"]}


def case(name, stage_path, prim_path, frames, repeat, rss, profile):
    t = time.perf_counter()
    out = {"name": name, **measure(stage_path, prim_path, frames, repeat, profile)}
    if rss:
        out["peak_rss_with_mb"] = peak_rss(stage_path, prim_path, frames, True)
        out["peak_rss_without_mb"] = peak_rss(stage_path, prim_path, frames, False)
    out["seconds"] = time.perf_counter() - t
    return out


def run(args, stage_path, folder):
    """The benchmark package's entry (bench.py --collision-head): the head case at args.hairs, the shoulders,
    their pops when args.pops."""
    return measure_all(args.hairs, pops=getattr(args, "pops", False), folder=folder)


def rows(res):
    """Rows of the report table: per case, the frame without / with the collider, ratio, peak RSS, counts."""
    out = []
    for key in ("head", "shoulders"):
        c = res[FLAG].get(key)
        if c is None:
            continue
        out += [(f"{c['name']}: points(frame) without / with the collider, median",
                 f"{c['without_median']:.3f} / {c['with_median']:.3f} s", "", ""),
                ("  ratio", f"{c['ratio']:.2f}", f"<= {TARGET_RATIO:g}", "PASS" if c["ratio"] <= TARGET_RATIO else "MISS"),
                ("  CVs colliding before / after; CVs moved, largest move",
                 f"{c['before']:,} / {c['after']:,}; {c['moved_cvs']:,}, {c['largest_move']:.3f}", "0 after",
                 "PASS" if c["after"] == 0 else "MISS")]
        if "peak_rss_with_mb" in c:
            out.append(("  peak RSS with / without the collider", f"{c['peak_rss_with_mb']:.0f} / "
                        f"{c['peak_rss_without_mb']:.0f} MB", f"<= {TARGET_RSS_MB:.0f} MB",
                        "PASS" if c["peak_rss_with_mb"] <= TARGET_RSS_MB else "MISS"))
    p = res[FLAG].get("shoulders_pops")
    if p is not None:
        out.append(("  shoulders pops (collision on vs off): pop points (CVs), ratio", f"{p['pops']} ({p['pop_cvs']}), "
                    f"{p['ratio']:.2f}", "0 pop points", "PASS" if p["pops"] == 0 else "MISS"))
    return out


def measure_all(hairs=100_000, frames=5, repeat=2, shoulders=True, pops=False, rss=True, profile=False, folder=None,
                head=True):
    """The collision-cost figures (see the module docstring) -> dict; prints a short table."""
    from usdhair import sample

    res = {"hairs": hairs}
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        tmp = Path(tmp)
        if head:
            picks = [int(f) for f in np.linspace(8, 40, frames).round()]
            res["head"] = case(f"head case ({hairs:,} hairs x 32, head sphere)", build_head(tmp, hairs), HAIR_PATH,
                               picks, repeat, rss, profile)
            print_rows(res["head"])
        if shoulders or pops:
            sh = sample.build_shoulders(tmp / "shoulders")
        if shoulders:
            res["shoulders"] = case("shoulders sample (20,000 x 24)", sh, HAIR_PATH_SAMPLE,
                                    [int(f) for f in np.linspace(16, 32, frames).round()], repeat, rss, profile)
            print_rows(res["shoulders"])
        if pops:
            res["shoulders_pops"] = p = shoulder_pops(sh)
            print(f"  shoulders pops, frames {p['frames'][0]}-{p['frames'][1]}, collision on vs off: "
                  f"{p['pops']} pop points ({p['pop_cvs']} CVs), max acceleration / guides' p99.9 {p['ratio']:.2f}")
    return res


def print_rows(c):
    rss = (f"; peak RSS {c['peak_rss_with_mb']:.0f} MB with, {c['peak_rss_without_mb']:.0f} without"
           if "peak_rss_with_mb" in c else "")
    print(f"{c['name']}: frames {c['frames']}\n"
          f"  points(frame) without / with collider: {c['without_median']:.3f} / {c['with_median']:.3f} s, "
          f"ratio {c['ratio']:.2f} (target <= {TARGET_RATIO:g}){rss}\n"
          f"  over those frames: CVs colliding before {c['before']:,}, after {c['after']:,} (unresolved "
          f"{c['unresolved']:,}); CVs moved {c['moved_cvs']:,}, largest move {c['largest_move']:.3f}; "
          f"hairs near {c['hairs_near']:,}")
    sys.stdout.flush()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child-rss"]:
        _, stage_path, prim, frames, collide = argv
        print(child_rss(stage_path, prim, [int(f) for f in frames.split(",")], collide == "1"))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hairs", type=int, default=100_000, help="render hairs of the head case (default 100,000)")
    p.add_argument("--frames", type=int, default=5, help="frames timed per case (default 5)")
    p.add_argument("--repeat", type=int, default=2, help="times each frame is timed (default 2)")
    p.add_argument("--head", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--shoulders", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--pops", action="store_true", help="also the shoulders' pops over frames 1-48")
    p.add_argument("--rss", action=argparse.BooleanOptionalAction, default=True,
                   help="peak RSS in a subprocess per case, with and without the collider (default on)")
    p.add_argument("--profile", action="store_true", help="cProfile one frame with the collider per case")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--tmpdir")
    p.add_argument("--breathing", action="store_true",
                   help="only the head case, static, turning and breathing (a moving collider: benchmarks.collision)")
    args = p.parse_args(argv)
    if min(args.hairs, args.frames, args.repeat) < 1:
        p.error("--hairs, --frames and --repeat must be positive")
    if args.breathing:
        from benchmarks.collision import moving_heads

        moving_heads(args.hairs, args.frames, args.repeat, args.tmpdir)
        return 0
    res = measure_all(args.hairs, args.frames, args.repeat, args.shoulders, args.pops, args.rss, args.profile,
                      args.tmpdir, args.head)
    res["environment"] = environment()
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
