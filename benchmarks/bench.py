"""usdhair benchmark: the standard case of DESIGN.md, "Performance budget".

    python benchmarks/bench.py [--hairs 100000 --hair-cvs 32 --guides 1000 --guide-cvs 32
                                --frames 10 --repeat 5 --json PATH --profile
                                --no-controls --no-collision --no-pops]

Builds a shot in a temporary folder (one .usdc: animated guides with HairGuidesAPI and a
uniform clump id, render hairs with HairInterpolationAPI -> guides, on a head-like cap),
then times binding, per-frame interpolation, end-to-end resolve and peak memory (and, on
copies of the shot, the dynamic controls and collision resolution), and prints them next to
the DESIGN targets. With --pops (default) it also resolves every frame of both bundled samples
(usdhair.sample: the head turn, the shoulders; manual weights authored on copies) with each control
on and off, and prints the pop table of DESIGN.md "Temporal stability" (kernels/temporal.py). A benchmark, never a test: it always exits 0
(unless the arguments are bad or the run itself crashes).
"""

import argparse
import gc
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import usdhair  # registers the schema plugin: before any other pxr use
from usdhair import tokens

from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: E402  (after usdhair, on purpose)

RADIUS = 10.0          # head radius
CAP = 0.35             # roots where the unit normal's y > -CAP
LENGTH = 14.0          # hair length
TCPS = 24.0
GUIDES_PATH = "/Shot/Sim/Guides"
HAIR_PATH = "/Shot/Head/Hair"
HAIR_PATH_SAMPLE = "/Shot/Char/Head/Hair"  # the bundled samples' render hair (usdhair.sample)

# DESIGN.md, "Performance budget"
TARGET_INTERP = 0.1    # s/frame, aiming at 0.04
TARGET_BIND = 2.0      # s, once
TARGET_E2E = 0.3       # s/frame
TARGET_RSS_RATIO = 1.10
TARGET_CONTROLS = 0.15  # s/frame, per-frame interpolation with the dynamic controls on (the issue)
TARGET_COLLISION = 0.2  # s/frame that collision resolution adds to points(frame) (the collision issue)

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


# --------------------------------------------------------------------------- the shot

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


# --------------------------------------------------------------------------- helpers

def median(xs):
    return float(statistics.median(xs))


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t, out


def environment():
    env = {"python": platform.python_version(), "numpy": np.__version__,
           "usd": ".".join(map(str, Usd.GetVersion())), "cpus": os.cpu_count(),
           "platform": platform.platform()}
    try:
        import scipy
        env["scipy"] = scipy.__version__
    except ImportError:
        pass
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        env["numpy_blas"] = f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except Exception:  # older numpy: no dict mode
        pass
    try:
        import threadpoolctl
        env["threadpools"] = [{k: p.get(k) for k in ("internal_api", "version", "num_threads")}
                              for p in threadpoolctl.threadpool_info()]
    except ImportError:
        env["threadpools"] = "threadpoolctl not installed"
    try:
        here = Path(__file__).resolve().parent.parent
        git = ["git", "-C", str(here)]
        head = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(git + ["status", "--porcelain", "--", "usdhair"], capture_output=True,
                               text=True).stdout.strip()
        env["commit"] = head + (" (usdhair/ modified)" if dirty else "") if head else "?"
    except OSError:
        env["commit"] = "?"
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        if var in os.environ:
            env[var] = os.environ[var]
    return env


# --------------------------------------------------------------------------- child: one resolve

def child_main(stage_path, out_path, start, end):
    """Run usdhair.resolve in this (fresh) process; print one JSON line of timings and peak RSS.

    Timers wrap the package's functions in this process only (nothing on disk changes)."""
    from usdhair import output, resolver
    from usdhair import stage as io

    acc = {"open": 0.0, "bind": 0.0, "points": 0.0, "write": 0.0, "save": 0.0}
    rss = {"peak_after_setup_mb": 0.0, "loop_rss_mb": []}

    def wrap(fn, key):
        def inner(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[key] += time.perf_counter() - t
                if key == "bind":
                    rss["peak_after_setup_mb"] = peak_rss_mb()
                elif key == "save":
                    rss["loop_rss_mb"].append(current_rss_mb())
        return inner

    orig_cls = resolver.PrimResolver
    io.open_stage = wrap(io.open_stage, "open")
    resolver.PrimResolver = wrap(orig_cls, "bind")
    orig_cls.points = wrap(orig_cls.points, "points")
    output.OutputLayer.write = wrap(output.OutputLayer.write, "write")
    output.OutputLayer.save = wrap(output.OutputLayer.save, "save")

    baseline = current_rss_mb()
    t = time.perf_counter()
    report = usdhair.resolve(stage_path, out_path, frames=(start, end))
    total = time.perf_counter() - t
    print(json.dumps({"total": total, "frames": len(report.frames), "baseline_rss_mb": baseline,
                      "peak_rss_mb": peak_rss_mb(), "bytes": os.path.getsize(out_path), **acc, **rss}))


def peak_rss_mb():
    """This process's peak RSS: VmHWM, the high-water mark of its own address space. (ru_maxrss is
    not: Linux carries the parent's RSS at fork into the child's ru_maxrss across exec, so a child
    started by this benchmark, which holds a resolver, reported the parent's ~950 MiB.)"""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def current_rss_mb():
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return float("nan")


def run_child(stage_path, out_path, start, end):
    cmd = [sys.executable, os.path.abspath(__file__), "--child", str(stage_path), str(out_path), str(start), str(end)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"child resolve {start}-{end} failed ({proc.returncode}):\n{proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- the benchmark

def profile(prim, frame, top=30):
    """cProfile PrimResolver.__init__ and PrimResolver.points(frame); print the top entries."""
    import cProfile
    import io as _io
    import pstats

    from usdhair.resolver import PrimResolver

    for label, code in (("PrimResolver.__init__", lambda: PrimResolver(prim)),):
        pr = cProfile.Profile()
        pr.enable()
        r = code()
        pr.disable()
        _print_profile(label, pr, top, pstats, _io)
    r.points(frame)  # warm
    pr = cProfile.Profile()
    pr.enable()
    r.points(frame)
    pr.disable()
    _print_profile(f"PrimResolver.points({frame})", pr, top, pstats, _io)


def _print_profile(label, pr, top, pstats, _io):
    s = _io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("cumulative").print_stats(top)
    print(f"\n===== cProfile: {label} (sorted by cumulative time) =====")
    print(s.getvalue().rstrip())


def bench(args):
    from usdhair import stage as io
    from usdhair.kernels import binding, connectivity, curves
    from usdhair.resolver import PrimResolver

    res = {"config": {k: getattr(args, k) for k in ("hairs", "hair_cvs", "guides", "guide_cvs", "frames",
                                                     "repeat", "stage_frames")},
           "env": environment()}
    env = res["env"]
    print(f"usdhair benchmark: {args.hairs:,} hairs x {args.hair_cvs} CVs "
          f"({args.hairs * args.hair_cvs / 1e6:.1f}M points/frame), {args.guides:,} guides x {args.guide_cvs} CVs, "
          f"stage frames 1-{args.stage_frames}, repeat {args.repeat}")
    print(f"python {env['python']}, numpy {env['numpy']} ({env.get('numpy_blas', '?')}), "
          f"scipy {env.get('scipy', '?')}, usd {env['usd']}, {env['cpus']} cpus, commit {env['commit']}; "
          f"threadpools: {env['threadpools']}")
    sys.stdout.flush()

    tmp = tempfile.TemporaryDirectory(prefix="usdhair-bench-", dir=args.tmpdir)
    folder = Path(tmp.name)
    stage_path = folder / "shot.usdc"
    t, facts = timed(build_stage, stage_path, args.hairs, args.hair_cvs, args.guides, args.guide_cvs,
                     args.stage_frames)
    if args.curly:  # the render hairs curled: off the guides' parameter grid (engine_rows.curl_stage)
        import engine_rows
        engine_rows.curl_stage(stage_path, folder / "curly.usdc", HAIR_PATH)
        stage_path = folder / "curly.usdc"
    res["build"] = {"seconds": t, **facts}
    print(f"built {stage_path.name} in {t:.1f} s ({facts['stage_bytes'] / 2**20:.0f} MiB, {facts['clumps']} clumps)")
    sys.stdout.flush()

    # ---- in-process: bind and per-frame interpolation
    stage = Usd.Stage.Open(str(stage_path))
    prim = stage.GetPrimAtPath(HAIR_PATH)
    bind_times = []
    r = None
    for _ in range(args.repeat):
        r = None
        gc.collect()
        t, r = timed(PrimResolver, prim)
        bind_times.append(t)

    # connectivity and binding alone, on the arrays the resolver uses
    guides = io.guides_of(prim)
    guide_counts = io.read_counts(guides)
    counts = io.read_counts(prim)
    rest_time = io.guides_rest_time(guides)
    guide_rest = io.apply_transform(io.read_points(guides, rest_time, guide_counts),
                                    io.local_to(guides, prim, rest_time))
    guide_roots = guide_rest[curves.offsets(guide_counts)[:-1]]
    rest = io.read_points(prim, Usd.TimeCode.Default(), counts)
    roots = rest[curves.offsets(counts)[:-1]]
    conn_times, bind_only = [], []
    for _ in range(args.repeat):
        t, tris = timed(connectivity.triangulate_roots, guide_roots, None)
        conn_times.append(t)
        t, _ = timed(binding.bind, roots, guide_roots, tris)
        bind_only.append(t)
    res["bind"] = {"resolver_init_median": median(bind_times), "resolver_init_all": bind_times,
                   "connectivity_median": median(conn_times), "binding_median": median(bind_only),
                   "triangles": int(len(tris))}

    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    split = FrameSplit(r)
    r.points(frames[0])  # warm-up, not counted
    pts_times = []
    for _ in range(args.repeat):
        for f in frames:
            t, _ = timed(r.points, f)
            pts_times.append(t)
    parts = {}
    for _ in range(args.repeat):
        for f in frames:
            for name, seconds in split.run(f):
                parts.setdefault(name, []).append(seconds)
    res["interp"] = {"points_median": median(pts_times), "points_min": min(pts_times),
                     "calls": len(pts_times),
                     "split_median": {name: median(v) for name, v in parts.items()}}

    # sanity: at rest the output reproduces the groom (DESIGN, "Interpolation semantics")
    try:
        res["interp"]["rest_max_error"] = float(np.abs(split.rest_points(guide_rest) - rest).max())
    except Exception as exc:  # informational only
        res["interp"]["rest_max_error"] = f"n/a ({type(exc).__name__}: {exc})"

    if args.profile:
        profile(prim, frames[0])

    del r, split, stage, prim, guides, rest, roots
    gc.collect()

    # ---- fresh subprocesses: end-to-end resolve and peak RSS
    e2e = []
    for i in range(args.repeat):
        out = folder / f"out10_{i}.usdc"
        e2e.append(run_child(stage_path, out, frames[0], frames[-1]))
        size10 = e2e[-1]["bytes"]
        out.unlink()
    long_frames = max(40, args.frames)
    out = folder / "out40.usdc"
    long = run_child(stage_path, out, frames[0], frames[0] + long_frames - 1)
    out.unlink()
    n = args.frames
    res["e2e"] = {
        "runs": e2e,
        "per_frame_median": median([x["total"] / n for x in e2e]),
        "per_frame_excl_setup_median": median([(x["total"] - x["open"] - x["bind"]) / n for x in e2e]),
        "setup_median": median([x["open"] + x["bind"] for x in e2e]),
        "open_median": median([x["open"] for x in e2e]),
        "bind_median": median([x["bind"] for x in e2e]),
        "points_per_frame_median": median([x["points"] / n for x in e2e]),
        "write_per_frame_median": median([x["write"] / n for x in e2e]),
        "save_per_frame_median": median([x["save"] / n for x in e2e]),
        "output_bytes_10": size10,
        "long": long,
        "long_per_frame": long["total"] / long["frames"],
        "long_per_frame_excl_setup": (long["total"] - long["open"] - long["bind"]) / long["frames"],
    }
    rss10 = median([x["peak_rss_mb"] for x in e2e])
    res["rss"] = {"peak_10_mb": rss10, "peak_10_all_mb": [x["peak_rss_mb"] for x in e2e],
                  "peak_long_mb": long["peak_rss_mb"], "long_frames": long_frames,
                  "ratio": long["peak_rss_mb"] / rss10, "baseline_mb": e2e[0]["baseline_rss_mb"],
                  "peak_after_setup_10_mb": median([x["peak_after_setup_mb"] for x in e2e]),
                  "loop_max_10_mb": median([max(x["loop_rss_mb"]) for x in e2e]),
                  "loop_max_long_mb": max(long["loop_rss_mb"]),
                  "loop_first_long_mb": long["loop_rss_mb"][0], "loop_last_long_mb": long["loop_rss_mb"][-1]}
    if args.controls:
        res["controls"] = controls_bench(args, stage_path, folder)
    if args.collision:
        res["collision"] = collision_bench(args, stage_path, folder)
    if args.pops:
        res["pops"] = pops_bench(args, folder)
    if args.peer:
        res["peer"] = peer_bench(args, folder)
    tmp.cleanup()
    report(res, args)
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=float) + "\n")
        print(f"figures written to {args.json}")


class FrameSplit:
    """PrimResolver.points(frame), step by step (the engine's parts)."""

    def __init__(self, r):
        self.r = r

    def run(self, frame):
        """-> [(step, seconds)]; all but the last add up to points(frame)."""
        r, e, out = self.r, self.r.engine, []
        t, pts = timed(r.guide_points, frame)
        out.append(("read guides (guide_points, incl. clump pull)", t))
        t, table = timed(e.transfer.table, pts)
        out.append(("guide table (Transfer.table)", t))
        controls = r._controls(frame)
        t, _ = timed(e.run, table, *controls, None, False, True)
        out.append(("weights + transfer + extent (engine, one compiled pass)", t))
        t, _ = timed(r.frame_weights, frame, table)
        out.append(("  of which the weight pipeline, run alone (frame_weights)", t))
        return out

    def rest_points(self, guide_rest):
        """The output for the guides at rest."""
        return self.r.transfer.points(guide_rest, self.r.frame_weights(1, self.r.transfer.table(guide_rest)))


# --------------------------------------------------------------------------- dynamic controls

def farthest_points(x, k):
    """k indices into x (n, 3) by farthest-point sampling, starting from point 0."""
    chosen = [0]
    d = np.linalg.norm(x - x[0], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(x - x[i], axis=1))
    return np.array(chosen, dtype=np.int64)


def clump_layout(guide_roots, n_curves):
    """(clump curves (C,), uniform clump ids (G,)): farthest-point-sampled clump curves, every guide in
    the clump of its nearest clump-curve root. Curves whose clump no other guide joins are dropped."""
    curves_ = farthest_points(guide_roots, max(1, min(n_curves, len(guide_roots) // 2)))
    ids = np.argmin(np.linalg.norm(guide_roots[:, None, :] - guide_roots[curves_][None, :, :], axis=2), axis=1)
    keep = np.bincount(ids, minlength=len(curves_)) >= 2
    return curves_[keep], ids.astype(np.int32)


def cv_spread_at(r, frame):
    """(N,) the spread at every render CV at `frame`, computed as the resolver's break does
    (the table's origins per connectivity triangle, looked up per CV)."""
    from usdhair.kernels import spread, weights

    t = r.transfer
    table = t.table(r.guide_points(frame))
    per_tri = spread.triangle_spread(table[0:3].reshape(3, -1, t.grid_size), r.triangles)
    frac = None if t.grid_frac is None else t.grid_frac.astype(np.float32)
    return weights.at_cvs(per_tri, weights.grid_cells(r.tri_cv, t.grid_index, t.grid_size), frac)


def blend_fractions(r, frame):
    """From PrimResolver.frame_weights, relative to the pre-blend weights (bary x clump mask x manual):
    (fraction of render CVs where a blend shows at all, i.e. the dominant guide does not already have
    all the weight; of those, the fractions blended strictly in (0, 1) and fully, at 1)."""
    from usdhair.kernels import weights

    w = r.frame_weights(frame, r.transfer.table(r.guide_points(frame)))
    pre = r.base if r.blend is None else weights.combine(r.base, r.onehot, blend=r.blend)
    cols = np.arange(w.shape[1])
    dom = np.argmax(r.onehot, axis=0)
    pd, wd = pre[dom, cols].astype(np.float64), w[dom, cols].astype(np.float64)
    ok = pd < 1.0 - 1e-4  # where the dominant guide already has everything, the blend is invisible
    b = np.where(ok, (wd - pd) / np.maximum(1.0 - pd, 1e-12), 0.0)
    eps, n = 1e-4, max(int(ok.sum()), 1)
    return (float(ok.mean()), float((ok & (b > eps) & (b < 1.0 - eps)).sum() / n),
            float((ok & (b >= 1.0 - eps)).sum() / n))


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


def controls_bench(args, base_path, folder):
    """The standard case with the dynamic controls on: per-frame points(frame), its split, bind."""
    from usdhair.resolver import PrimResolver

    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    mid = frames[len(frames) // 2]
    rng = np.random.default_rng(11)
    out = {"target": TARGET_CONTROLS, "frames": frames, "variants": {}}

    stage = Usd.Stage.Open(str(base_path))
    r0 = PrimResolver(stage.GetPrimAtPath(HAIR_PATH))
    triangles, K = np.asarray(r0.triangles), int(r0.guide_counts[0])
    guide_roots = r0.guide_points(args.stage_frames_start)[r0.transfer.guide_roots_index]  # no pull on the base
    s = cv_spread_at(r0, mid)
    lo, hi = (float(x) for x in np.percentile(s, [25.0, 75.0]))
    base_mid = r0.points(mid)
    out["break"] = {"min": lo, "max": hi, "frame": mid, "spread_percentiles": [25, 75],
                    "spread_range": [float(s.min()), float(s.max())],
                    "between_fraction_mid": float(np.mean((s > lo) & (s < hi)))}
    out["triangles"], out["guide_cvs"] = int(len(triangles)), K
    curves_, ids = clump_layout(guide_roots, 40)
    out["clump_curves"] = int(len(curves_))
    del r0, stage, s
    gc.collect()
    print(f"controls: break distances min {lo:.4g} / max {hi:.4g} (25th / 75th percentile of the per-CV spread at "
          f"frame {mid}); manual weights {len(triangles)} triangles x {K} CVs = {len(triangles) * K:,} triples; "
          f"{len(curves_)} clump curves (farthest points), value 0.5, falloff 1")
    sys.stdout.flush()

    connect = author_connectivity(triangles, guide_roots)
    n_triples = len(triangles) * K
    stage_frames = range(args.stage_frames_start, args.stage_frames_start + args.stage_frames)
    variants = [
        ("a", "break distances on", author_breaks(lo, hi)),
        ("b", "manual weights, static (+ connectivity)", all_of(connect, author_weights(n_triples, rng))),
        ("c", "manual weights, time-sampled (+ connectivity)",
         all_of(connect, author_weights(n_triples, rng, stage_frames))),
        ("d", f"all on: {len(curves_)} clump curves + break + static manual weights",
         all_of(connect, author_weights(n_triples, rng), author_breaks(lo, hi), author_clumps(curves_, ids))),
    ]
    for key, label, author in variants:
        v = {"label": label}
        out["variants"][key] = v
        try:
            path = folder / f"shot_{key}.usdc"
            t, v["stage_bytes"] = timed(write_variant, base_path, path, author)
            v["author_seconds"] = t
            stage = Usd.Stage.Open(str(path))
            prim = stage.GetPrimAtPath(HAIR_PATH)
            bind, r = [], None
            for _ in range(args.repeat):
                r = None
                gc.collect()
                t, r = timed(PrimResolver, prim)
                bind.append(t)
            v["bind_median"], v["bind_all"] = median(bind), bind
            v["static_weights"] = r.engine.constant is not None
            split = FrameSplit(r)
            r.points(frames[0])  # warm-up, not counted
            pts = []
            for _ in range(args.repeat):
                for f in frames:
                    t, _ = timed(r.points, f)
                    pts.append(t)
            parts = {}
            for _ in range(args.repeat):
                for f in frames:
                    for name, seconds in split.run(f):
                        parts.setdefault(name, []).append(seconds)
            v["points_median"], v["points_min"], v["calls"] = median(pts), min(pts), len(pts)
            v["split_median"] = {name: median(x) for name, x in parts.items()}
            p = r.points(mid)
            v["finite"] = bool(np.isfinite(p).all())
            v["mean_change_vs_base_mid"] = float(np.linalg.norm(p - base_mid, axis=1).mean())
            if r.breaks.authored:
                s = cv_spread_at(r, mid)
                v["spread_between_fraction_mid"] = float(np.mean((s > lo) & (s < hi)))
                (v["blend_visible_fraction_mid"], v["blend_between_fraction_mid"],
                 v["blend_one_fraction_mid"]) = blend_fractions(r, mid)
            if args.profile:
                profile_points(r, mid, f"variant ({key}) {label}")
            del r, split, stage, prim, p
            gc.collect()
            path.unlink()
        except Exception as exc:  # a benchmark reports, it does not fail
            v["error"] = f"{type(exc).__name__}: {exc}"
            print(f"controls ({key}) {label}: FAILED: {v['error']}")
        sys.stdout.flush()
    return out


# --------------------------------------------------------------------------- collision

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
        from usdhair.kernels import collision, interpolation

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
        dt, _ = timed(r._collide, frame, table, points.copy())
        out.append(("the pass: _collide (bound check, signed distances, carries on demand, fixes, safety push)", dt))
        return out, dict(r.collisions), detect_rays


def collision_bench(args, base_path, folder):
    """The standard case with a 20k-triangle collider near ~10% of the hairs: per-frame points(frame)
    with and without the collision pass, rays per frame, the detection / resolution split."""
    from usdhair.kernels import collision, curves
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
        build = [timed(collision.Collider, vertices, triangles)[0] for _ in range(args.repeat)]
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
    sys.stdout.flush()
    return out


def collision_rows(c, rep):
    """Rows of the report table for the collision section."""
    if "error" in c:
        return [("collision", "FAILED", "<= 0.2 s", "MISS")]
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
        (f"  embree scene build (collision.Collider), median of {rep}; per frame only if the collider moves",
         f"{c['scene_build_median']:.3f} s", "", ""),
    ]
    return rows


def profile_points(r, frame, label, top=25):
    """cProfile one PrimResolver.points(frame) (already warm), sorted by internal time."""
    import cProfile
    import io as _io
    import pstats

    pr = cProfile.Profile()
    pr.enable()
    r.points(frame)
    pr.disable()
    s = _io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    print(f"\n===== cProfile: {label}: PrimResolver.points({frame}) (sorted by internal time) =====")
    print(s.getvalue().rstrip())


def controls_rows(c, rep):
    """Rows of the report table for the controls section."""
    def verdict(value):
        return "PASS" if value <= TARGET_CONTROLS else "MISS"

    b = c["break"]
    rows = [(f"controls: break min / max (spread p25 / p75, frame {b['frame']})", f"{b['min']:.4g} / {b['max']:.4g}",
             "", ""),
            ("  base: CVs with spread strictly between", f"{100 * b['between_fraction_mid']:.1f} %", "", "")]
    for key, v in c["variants"].items():
        if "error" in v:
            rows.append((f"({key}) {v['label']}", "FAILED", "<= 0.15 s", "MISS"))
            continue
        rows += [
            (f"({key}) {v['label']}: points(frame), median of {v['calls']}", f"{v['points_median']:.3f} s/frame",
             "<= 0.15 s", verdict(v["points_median"])),
            *[(f"  {name}, median", f"{x:.3f} s/frame", "", "") for name, x in v["split_median"].items()],
            (f"  bind: PrimResolver(prim), median of {rep}", f"{v['bind_median']:.3f} s", "<= 2 s",
             "PASS" if v["bind_median"] <= TARGET_BIND else "MISS"),
        ]
        if "blend_between_fraction_mid" in v:
            rows.append((f"  CVs with spread strictly between min and max, frame {b['frame']}",
                         f"{100 * v['spread_between_fraction_mid']:.1f} %", "", ""))
            rows.append(("  blend (frame_weights vs pre-blend): shows on / of those in (0, 1) / at 1",
                         f"{100 * v['blend_visible_fraction_mid']:.1f} / {100 * v['blend_between_fraction_mid']:.1f}"
                         f" / {100 * v['blend_one_fraction_mid']:.1f} %", "", ""))
        rows.append((f"  mean |points - base points| at frame {b['frame']}{'' if v['finite'] else ' (NON-FINITE!)'}",
                     f"{v['mean_change_vs_base_mid']:.4f}", "", ""))
    return rows


def report(res, args):
    b, i, e, m = res["bind"], res["interp"], res["e2e"], res["rss"]
    n, rep = args.frames, args.repeat

    def verdict(value, target):
        return "PASS" if value <= target else "MISS"

    rows = [
        (f"bind: PrimResolver(prim), median of {rep}", f"{b['resolver_init_median']:.3f} s", "<= 2 s",
         verdict(b["resolver_init_median"], TARGET_BIND)),
        ("  connectivity.triangulate_roots, median", f"{b['connectivity_median']:.3f} s", "", ""),
        ("  binding.bind, median", f"{b['binding_median']:.3f} s", "", ""),
        (f"interpolation: points(frame), median of {i['calls']}", f"{i['points_median']:.3f} s/frame",
         "<= 0.1 s (aim 0.04)", verdict(i["points_median"], TARGET_INTERP)),
        *[(f"  {name}, median", f"{v:.3f} s/frame", "", "") for name, v in i["split_median"].items()],
        (f"end-to-end: resolve {n} frames / {n}, median of {rep}", f"{e['per_frame_median']:.3f} s/frame",
         "<= 0.3 s/frame", verdict(e["per_frame_median"], TARGET_E2E)),
        ("  same, excluding open + setup", f"{e['per_frame_excl_setup_median']:.3f} s/frame", "<= 0.3 s/frame",
         verdict(e["per_frame_excl_setup_median"], TARGET_E2E)),
        ("  setup (stage open + PrimResolver)", f"{e['setup_median']:.3f} s", "", ""),
        ("  in loop: points / write / save per frame",
         f"{e['points_per_frame_median']:.3f} / {e['write_per_frame_median']:.3f} / "
         f"{e['save_per_frame_median']:.3f} s", "", ""),
        (f"  resolve {m['long_frames']} frames, per frame (incl. / excl. setup)",
         f"{e['long_per_frame']:.3f} / {e['long_per_frame_excl_setup']:.3f} s", "", ""),
        (f"peak RSS, resolve {n} frames (fresh process, median)", f"{m['peak_10_mb']:.0f} MiB", "", ""),
        (f"peak RSS, resolve {m['long_frames']} frames (fresh process)", f"{m['peak_long_mb']:.0f} MiB", "", ""),
        (f"  RSS ratio {m['long_frames']}/{n}", f"{m['ratio']:.3f}", "<= 1.10",
         verdict(m["ratio"], TARGET_RSS_RATIO)),
        (f"  of which peak reached by end of setup ({n} frames)", f"{m['peak_after_setup_10_mb']:.0f} MiB", "", ""),
        (f"  RSS in frame loop (after each save), max {n} / {m['long_frames']}",
         f"{m['loop_max_10_mb']:.0f} / {m['loop_max_long_mb']:.0f} MiB", "", ""),
        (f"  RSS in frame loop, {m['long_frames']} frames: first / last save",
         f"{m['loop_first_long_mb']:.0f} / {m['loop_last_long_mb']:.0f} MiB", "", ""),
        (f"output file, {n} frames", f"{e['output_bytes_10'] / 2**20:.1f} MiB", "", ""),
    ]
    rest_err = i.get("rest_max_error")
    if rest_err is not None:
        rows.append(("rest reproduction, max |points - groom|",
                     f"{rest_err:.2e}" if isinstance(rest_err, float) else str(rest_err), "", ""))
    print_table(rows)
    if "controls" in res:
        print_table(controls_rows(res["controls"], rep))
    if "collision" in res:
        print_table(collision_rows(res["collision"], rep))
        if "per_frame" in res["collision"]:
            print("collision per frame, before/after/unresolved render CVs: " + " ".join(
                f"{p['frame']}:{p['before']}/{p['after']}/{p['unresolved']}" for p in res["collision"]["per_frame"]))
    if "pops" in res:
        print_table(pops_rows(res["pops"]))
    if "peer" in res:
        print_table(peer_rows(res))
    print("(medians are over the repeats/frames named; the machine is shared, so expect noise)")


# --------------------------------------------------------------------------- --farm: frame chunks on Dask

FARM_SINGLE = """
import json, sys, time
t = time.perf_counter()
from usdhair import farm
imported = time.perf_counter() - t
r = farm.resolve_chunk(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
print(json.dumps({**r, "import": imported}))
"""


def _children_cpu():
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _self_cpu():
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def farm_bench(args):
    """1 process vs a local Dask cluster of 2 workers on the standard case: wall, CPU, per-chunk setup.

    The single run is a fresh `python` resolving frames 1-F into one layer (2 threads); the farm
    run is usdhair.farm.resolve_chunked with chunks of F/2 frames on 2 spawned worker processes
    (1 thread each), stitched, and again as 4 chunks of F/4 (each worker keeps its setup for its
    second chunk). CPU counts every process (this one, the workers, the child)."""
    from usdhair import farm

    n = args.farm_frames
    chunk = max(1, n // 2)
    tmp = tempfile.TemporaryDirectory(prefix="usdhair-farm-", dir=args.tmpdir)
    folder = Path(tmp.name)
    stage_path = folder / "shot.usdc"
    t, facts = timed(build_stage, stage_path, args.hairs, args.hair_cvs, args.guides, args.guide_cvs,
                     max(args.stage_frames, n))
    print(f"farm benchmark: {args.hairs:,} hairs x {args.hair_cvs} CVs, {args.guides:,} guides; frames 1-{n}, "
          f"chunks of {chunk}; built the shot in {t:.1f} s; repeat {args.repeat}, commit {environment()['commit']}")
    single, farmed = [], []
    for rep in range(args.repeat):
        cpu0, t0 = _children_cpu(), time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", FARM_SINGLE, str(stage_path), str(folder / "single.usdc"),
                               "1", str(n)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"single resolve failed:\n{proc.stderr.strip()}")
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        r.update(wall=time.perf_counter() - t0, cpu_all=_children_cpu() - cpu0)
        single.append(r)
        cpu0, self0, t0 = _children_cpu(), _self_cpu(), time.perf_counter()
        report = farm.resolve_chunked(stage_path, folder / "farm.usda", chunk, frames=(1, n), workers=2)
        wall = time.perf_counter() - t0
        farmed.append({"wall": wall, "cpu_all": _children_cpu() - cpu0 + _self_cpu() - self0,
                       "chunks": report.chunks})
        cpu0, self0, t0 = _children_cpu(), _self_cpu(), time.perf_counter()
        quarter = farm.resolve_chunked(stage_path, folder / "farm4.usda", max(1, n // 4), frames=(1, n), workers=2)
        farmed[-1]["four"] = {"wall": time.perf_counter() - t0, "cpu_all": _children_cpu() - cpu0 + _self_cpu() - self0,
                              "chunks": quarter.chunks}
        setups = ", ".join(f"{x['setup']:.1f}" for x in report.chunks)
        cpus = ", ".join(f"{x['cpu']:.1f}" for x in report.chunks)
        print(f"  run {rep + 1}: 1 process {r['wall']:.1f} s wall, {r['cpu_all']:.1f} s CPU (setup {r['setup']:.1f} s); "
              f"2 workers {wall:.1f} s wall, {farmed[-1]['cpu_all']:.1f} s CPU (chunk setups {setups} s, "
              f"chunk CPU {cpus} s); 4 chunks on 2 workers {farmed[-1]['four']['wall']:.1f} s wall, "
              f"{farmed[-1]['four']['cpu_all']:.1f} s CPU, {sum(x['reused'] for x in quarter.chunks)} setups reused")
        sys.stdout.flush()
    chunks = [x for f in farmed for x in f["chunks"]]

    def frames_in(x):
        return x["frames"][1] - x["frames"][0] + 1

    res = {"frames": n, "chunk_size": chunk,
           "single": {"wall": median([r["wall"] for r in single]), "cpu": median([r["cpu_all"] for r in single]),
                      "setup": median([r["setup"] for r in single]), "setup_cpu": median([r["setup_cpu"] for r in single]),
                      "import": median([r["import"] for r in single]),
                      "frame": median([(r["seconds"] - r["setup"]) / n for r in single]),
                      "frame_cpu": median([(r["cpu"] - r["setup_cpu"]) / n for r in single])},
           "two_workers": {"wall": median([f["wall"] for f in farmed]), "cpu": median([f["cpu_all"] for f in farmed]),
                           "setup": median([x["setup"] for x in chunks]),
                           "setup_cpu": median([x["setup_cpu"] for x in chunks]),
                           "frame": median([(x["seconds"] - x["setup"]) / frames_in(x) for x in chunks]),
                           "frame_cpu": median([(x["cpu"] - x["setup_cpu"]) / frames_in(x) for x in chunks])}}
    s1, w2 = res["single"], res["two_workers"]
    rows = [("1 process (2 threads): wall / CPU, all processes", f"{s1['wall']:.1f} / {s1['cpu']:.1f} s", "", ""),
            ("  setup wall / CPU", f"{s1['setup']:.2f} / {s1['setup_cpu']:.2f} s", "", ""),
            ("  marginal per frame wall / CPU", f"{s1['frame']:.3f} / {s1['frame_cpu']:.3f} s", "", ""),
            ("2 workers (1 thread each): wall / CPU, all processes", f"{w2['wall']:.1f} / {w2['cpu']:.1f} s", "", ""),
            ("  per-chunk setup wall / CPU", f"{w2['setup']:.2f} / {w2['setup_cpu']:.2f} s", "", ""),
            ("  marginal per frame and worker wall / CPU", f"{w2['frame']:.3f} / {w2['frame_cpu']:.3f} s", "", ""),
            ("4 chunks on 2 workers (each keeps its setup): wall / CPU",
             f"{median([f['four']['wall'] for f in farmed]):.1f} / {median([f['four']['cpu_all'] for f in farmed]):.1f} s",
             "", ""),
            ("wall, 1 process / 2 workers", f"{s1['wall'] / w2['wall']:.2f}x", "", ""),
            ("CPU, 2 workers / 1 process", f"{w2['cpu'] / s1['cpu']:.2f}x", "", "")]
    print_table(rows)
    print(f"\n240-frame shot on M dedicated 2-core machines, 2 workers each, one chunk of 240/(2M) frames per worker, "
          f"from the workers' CPU figures (setup {w2['setup_cpu']:.2f} s + frames x {w2['frame_cpu']:.3f} s):")
    for m in (1, 2, 4, 8, 12, 24):
        frames = 240 / (2 * m)
        print(f"  M={m:>2}: {frames:5.1f} frames per worker, {w2['setup_cpu'] + frames * w2['frame_cpu']:6.1f} s, "
              f"setup {w2['setup_cpu'] / (w2['setup_cpu'] + frames * w2['frame_cpu']):.0%} of it")
    if args.json:
        Path(args.json).write_text(json.dumps({"farm": res, "runs": {"single": single, "two_workers": farmed}},
                                              indent=1) + "\n")


def print_table(rows):
    w0, w1, w2 = (max(len(r[k]) for r in rows) for k in range(3))
    print()
    print(f"{'figure':<{w0}}  {'measured':>{w1}}  {'target':<{w2}}  result")
    print("-" * (w0 + w1 + w2 + 12))
    for a, v, t, ok in rows:
        print(f"{a:<{w0}}  {v:>{w1}}  {t:<{w2}}  {ok}".rstrip())



# --------------------------------------------------------------------------- temporal stability (pops)

# Each control the pop table switches off, and what blocking it means: (label, guide-prim properties,
# render-prim properties, render-prim relationships emptied). DESIGN.md, "Temporal stability".
POP_CONTROLS = (
    ("clump pull", (tokens.CLUMP_CURVES,), (), ()),
    ("breaking", (), (tokens.BREAK_MIN, tokens.BREAK_MAX), ()),
    ("manual weights", (tokens.WEIGHTS,), (), ()),
    ("collision", (), (), (tokens.COLLIDERS,)),
)


def author_pop_weights(stage_path, out_path, seed=5):
    """A copy of the sample with manual weights on (neither sample has them): its resolver's own
    connectivity authored, and static hair:weights in [0.5, 1.5] per (triangle, guide CV)."""
    from usdhair.resolver import PrimResolver

    stage = Usd.Stage.Open(str(stage_path))
    r = PrimResolver(stage.GetPrimAtPath(HAIR_PATH_SAMPLE))
    triangles, roots = np.asarray(r.triangles), r.guide_points(1)[r.transfer.guide_roots_index]
    n_triples = len(triangles) * int(r.guide_counts[0])
    layer = Sdf.Layer.CreateNew(str(out_path))
    layer.subLayerPaths.append(str(stage_path))
    edit = Usd.Stage.Open(layer)
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"):
        setattr(layer, key, getattr(stage.GetRootLayer(), key))
    all_of(author_connectivity(triangles, roots), author_weights(n_triples, np.random.default_rng(seed)))(edit)
    layer.Save()
    return out_path


def control_off(stage_path, out_path, control):
    """A layer over stage_path with one POP_CONTROLS entry blocked, as preview --compare does; None when
    the sample does not author that control."""
    _, guide_props, render_props, rels = control
    stage = Usd.Stage.Open(str(stage_path))
    hair = stage.GetPrimAtPath(HAIR_PATH_SAMPLE)
    guides = stage.GetPrimAtPath(GUIDES_PATH)
    todo = [(guides, n) for n in guide_props] + [(hair, n) for n in render_props]
    todo = [(p, n) for p, n in todo if p.GetAttribute(n) and p.GetAttribute(n).HasAuthoredValue()]
    rels = [n for n in rels if hair.GetRelationship(n) and hair.GetRelationship(n).HasAuthoredTargets()]
    if not todo and not rels:
        return None
    layer = Sdf.Layer.CreateNew(str(out_path))
    layer.subLayerPaths.append(str(stage_path))
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"):
        setattr(layer, key, getattr(stage.GetRootLayer(), key))
    edit = Usd.Stage.Open(layer)
    for prim, name in todo:
        edit.GetPrimAtPath(prim.GetPath()).GetAttribute(name).Block()
    for name in rels:
        edit.GetPrimAtPath(hair.GetPath()).GetRelationship(name).SetTargets([])
    layer.Save()
    return out_path


def pops_of_sample(name, stage_path, folder):
    """Resolve every frame of the sample (manual weights added) with all its controls on and, in
    lockstep, with each control off; -> {control: pop_report (or "not authored")}."""
    from usdhair import stage as io
    from usdhair.kernels import temporal
    from usdhair.resolver import PrimResolver

    on_path = author_pop_weights(stage_path, folder / f"{name}_on.usda")
    variants = {}
    for control in POP_CONTROLS:
        off = control_off(on_path, folder / f"{name}_off_{control[0].replace(' ', '_')}.usda", control)
        variants[control[0]] = off
    stages = {"on": Usd.Stage.Open(str(on_path))}
    stages.update({k: Usd.Stage.Open(str(p)) for k, p in variants.items() if p is not None})
    resolvers = {k: PrimResolver(s.GetPrimAtPath(HAIR_PATH_SAMPLE)) for k, s in stages.items()}
    on = resolvers["on"]
    start, end = int(stages["on"].GetStartTimeCode()), int(stages["on"].GetEndTimeCode())
    guides = []
    for f in range(start, end + 1):  # the simulated guides (before the pull), in the render prim's space
        t = Usd.TimeCode(f)
        guides.append(io.apply_transform(io.read_points(on.guides, t, on.guide_counts),
                                         io.local_to(on.guides, on.render, t)))
    streams = {k: temporal.PopStream(np.array(guides)) for k in resolvers if k != "on"}
    for f in range(start, end + 1):
        p = on.points(f)
        for k, s in streams.items():
            s.add(p, resolvers[k].points(f))
    out = {k: ("not authored" if p is None else streams[k].report()) for k, p in variants.items()}
    return {"frames": [start, end], "cvs": int(on.counts.sum()), "controls": out}


def pops_bench(args, folder):
    """DESIGN.md "Temporal stability" on both bundled samples: per control, the largest render CV
    acceleration over the guides' 99.9th percentile, and the pop points against that control off."""
    from usdhair import sample

    out = {}
    for name, build in (("head turn", sample.build), ("shoulders", sample.build_shoulders)):
        try:
            t = time.perf_counter()
            path = build(folder / f"pops_{name.replace(' ', '_')}")
            out[name] = pops_of_sample(name.replace(" ", "_"), path, folder)
            out[name]["seconds"] = time.perf_counter() - t
        except Exception as exc:  # a benchmark reports, it does not fail
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"pops ({name}): FAILED: {out[name]['error']}")
        sys.stdout.flush()
    return out


def pops_rows(p):
    """Rows of the report table for the pop section."""
    rows = []
    for name, s in p.items():
        if "error" in s:
            rows.append((f"pops, {name} sample", "FAILED", "0 pop points", "MISS"))
            continue
        rows.append((f"pops, {name} sample ({s['cvs']:,} render CVs, frames {s['frames'][0]}-{s['frames'][1]}): "
                     "max acceleration / guides' p99.9; pop points (CVs)", "", "", ""))
        for control, r in s["controls"].items():
            if r == "not authored":
                rows.append((f"  {control}", "not authored", "", ""))
                continue
            frames = ",".join(map(str, r["pop_frames"][:8])) + ("..." if len(r["pop_frames"]) > 8 else "")
            rows.append((f"  {control}" + (f" (pops at sequence frames {frames})" if r["pops"] else ""),
                         f"{r['ratio']:.2f}; {r['pops']:,} ({r['pop_cvs']:,})", "0 pop points",
                         "PASS" if r["pops"] == 0 else "MISS"))
    return rows


# --------------------------------------------------------------------------- the peer: Blender (--peer)

TARGET_PEER = {  # DESIGN.md, "Performance budget": ratios against Blender's Interpolate Curves frame
    "points_all_on": 10.0,    # Blender frame / points(frame) with every control on: >= 10x
    "e2e_marginal": 4.0,      # Blender frame / end-to-end marginal per frame: >= 4x
    "setup": 3.0,             # setup / Blender frame: <= 3 frames
    "collision": 0.25,        # collision added / Blender frame: <= 0.25
}
TARGET_PEAK_MB = 600.0


def bpy_python():
    """An interpreter that imports bpy: USDHAIR_BPY_PYTHON, else this one; None without bpy."""
    for python in filter(None, (os.environ.get("USDHAIR_BPY_PYTHON"), sys.executable)):
        if subprocess.run([python, "-c", "import bpy"], capture_output=True).returncode == 0:
            return python
    return None


def peer_bench(args, folder):
    """Blender 5.0's Interpolate Curves node on the benchmark's counts and guide motion, in a
    subprocess of a bpy interpreter (peer_blender.py): seconds per evaluated frame."""
    out = {}
    python = bpy_python()
    if python is None:
        out["error"] = "bpy not importable (set USDHAIR_BPY_PYTHON to a Python with bpy==5.0.1)"
        print(f"peer: skipped: {out['error']}")
        return out
    gdirs = cap_directions(args.guides)
    grest = arc_hairs(gdirs, args.guide_cvs, np.full(args.guides, LENGTH), np.full(args.guides, 2.0))
    u = np.linspace(0.0, 1.0, args.guide_cvs)
    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    guides = [grest] + [np.einsum("kij,gkj->gki", sway_rotations(f, u, args.stage_frames_start), grest) for f in frames]
    arrays = folder / "peer.npz"
    np.savez(arrays, guides=np.stack(guides).astype(np.float32),
             roots=(RADIUS * cap_directions(args.hairs)).astype(np.float32))
    script = Path(__file__).resolve().parent / "peer_blender.py"
    timed_frames = list(range(1, len(guides))) * args.repeat
    proc = subprocess.run([python, str(script), str(arrays), json.dumps(timed_frames)], capture_output=True, text=True)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    arrays.unlink()
    if proc.returncode != 0 or not line:
        out["error"] = f"Blender run failed ({proc.returncode}): {(proc.stderr or proc.stdout).strip()[-500:]}"
        print(f"peer: FAILED: {out['error']}")
        return out
    out.update(json.loads(line[0][len("RESULT"):]))
    out["frame_median"] = median(out["seconds"])
    print(f"peer: Blender {out['blender']} Interpolate Curves, {out['curves']:,} curves / {out['points']:,} points: "
          f"{out['frame_median']:.3f} s/frame (median of {len(out['seconds'])})")
    sys.stdout.flush()
    return out


def peer_rows(res):
    """Every figure as a ratio to Blender's frame (measured in the same run)."""
    p = res["peer"]
    if "error" in p:
        return [("peer: Blender Interpolate Curves", "n/a", p["error"], "")]
    B = p["frame_median"]
    e, m, i = res["e2e"], res["rss"], res["interp"]
    short, long = e["runs"], e["long"]
    n_short = short[0]["frames"]
    marginal = (long["total"] - median([x["total"] for x in short])) / (long["frames"] - n_short)
    rows = [(f"Blender {p['blender']} Interpolate Curves frame (compute only), median of {len(p['seconds'])}",
             f"{B:.3f} s", "= 1 Blender frame (B)", "")]

    def faster(label, seconds, target):
        ratio = B / seconds
        rows.append((label, f"{seconds:.3f} s = B / {ratio:.1f}", f">= {target:g}x faster",
                     "PASS" if ratio >= target else "MISS"))

    def fraction(label, seconds, target):
        ratio = seconds / B
        rows.append((label, f"{seconds:.3f} s = {ratio:.2f} B", f"<= {target:g} B", "PASS" if ratio <= target else "MISS"))

    faster("points(frame), base shot (clumpId only)", i["points_median"], TARGET_PEER["points_all_on"])
    d = res.get("controls", {}).get("variants", {}).get("d", {})
    if "points_median" in d:
        faster("points(frame), every control on (variant d)", d["points_median"], TARGET_PEER["points_all_on"])
    faster(f"end-to-end marginal per frame ((resolve {long['frames']} - resolve {n_short}) / "
           f"{long['frames'] - n_short})", marginal, TARGET_PEER["e2e_marginal"])
    fraction("setup (stage open + PrimResolver), end-to-end child", e["setup_median"], TARGET_PEER["setup"])
    rows.append(("peak RSS, resolve of the standard case", f"{m['peak_long_mb']:.0f} MiB",
                 f"<= {TARGET_PEAK_MB:.0f} MiB", "PASS" if m["peak_long_mb"] <= TARGET_PEAK_MB else "MISS"))
    rows.append((f"  flat in frames: peak {long['frames']} / {n_short} frames", f"{m['ratio']:.3f}", "<= 1.10",
                 "PASS" if m["ratio"] <= TARGET_RSS_RATIO else "MISS"))
    c = res.get("collision", {})
    if "added_median" in c:
        fraction("collision adds (rod case), per frame", c["added_median"], TARGET_PEER["collision"])
    return rows


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        _, stage_path, out_path, start, end = argv
        child_main(stage_path, out_path, int(start), int(end))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hairs", type=int, default=100_000)
    p.add_argument("--hair-cvs", type=int, default=32)
    p.add_argument("--guides", type=int, default=1_000)
    p.add_argument("--guide-cvs", type=int, default=32)
    p.add_argument("--frames", type=int, default=10, help="frames for per-frame timing and the end-to-end run")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--stage-frames", type=int, default=48, help="animated frames on the stage (at least 40)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.add_argument("--profile", action="store_true", help="print cProfile of PrimResolver.__init__ and points()")
    p.add_argument("--controls", action=argparse.BooleanOptionalAction, default=True,
                   help="also time the dynamic controls: break distances, manual weights (static and "
                        "time-sampled), everything on (default on; --no-controls skips)")
    p.add_argument("--collision", action=argparse.BooleanOptionalAction, default=True,
                   help="also time collision resolution against a 20k-triangle collider near ~10%% of the hairs "
                        "(default on; --no-collision skips)")
    p.add_argument("--pops", action=argparse.BooleanOptionalAction, default=True,
                   help="also measure pops on both bundled samples: per control (clump pull, breaking, manual "
                        "weights, collision), max render acceleration / guides' p99.9 and pop points against "
                        "that control off (default on; --no-pops skips)")
    p.add_argument("--peer", action="store_true",
                   help="also time Blender 5.0's Interpolate Curves node on the same counts (needs bpy, here or in "
                        "USDHAIR_BPY_PYTHON) and print every figure as a ratio to its frame")
    p.add_argument("--tmpdir", help="where to build the shot (default: the system temp folder)")
    p.add_argument("--farm", action="store_true",
                   help="only the farm figures: 1 process vs a local Dask cluster of 2 workers (wall, CPU, "
                        "per-chunk setup) over --farm-frames frames in 2 chunks")
    p.add_argument("--farm-frames", type=int, default=12, help="frames for --farm (default 12)")
    p.add_argument("--curly", action="store_true", help="curl the render hairs (off the guides' parameter grid: "
                                                        "the engine's between-grid-samples pass)")
    p.add_argument("--engine", action="store_true", help="only the engine rows (benchmarks/engine_rows.py: first "
                                                         "frame, off-grid / on-grid points(frame), farm chunks)")
    args = p.parse_args(argv)
    args.stage_frames = max(args.stage_frames, 40, args.frames)
    args.stage_frames_start = 1
    if min(args.hairs, args.guides, args.repeat, args.frames) < 1 or min(args.hair_cvs, args.guide_cvs) < 2:
        p.error("counts must be positive and CV counts at least 2")
    if args.farm:
        farm_bench(args)
        return 0
    if args.engine:
        import engine_rows
        engine_rows.main(["--hairs", str(args.hairs), "--repeat", str(args.repeat)] + (["--json", args.json] if args.json else []))
        return 0
    bench(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
