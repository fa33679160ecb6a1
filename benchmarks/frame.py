"""Setup and per-frame interpolation in this process: PrimResolver(prim) (bind), connectivity and binding
alone, PrimResolver.points(frame) and its split into the engine's steps, and the rest reproduction."""

import gc

import numpy as np
from pxr import Usd

from benchmarks.common import median, profile, timed
from benchmarks.shot import HAIR_PATH

TARGET_INTERP = 0.1    # s/frame, aiming at 0.04
TARGET_BIND = 2.0      # s, once


def run(args, stage_path, folder):
    """-> {"bind": ..., "interp": ...}: the figures of the untouched standard case."""
    from usdhair import stage as io
    from usdhair.kernels import binding, connectivity, curves
    from usdhair.resolver import PrimResolver

    res = {}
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
    pts_times, split_median = time_points(r, split, frames, args.repeat)
    res["interp"] = {"points_median": median(pts_times), "points_min": min(pts_times),
                     "calls": len(pts_times), "split_median": split_median}

    # sanity: at rest the output reproduces the groom (DESIGN, "Interpolation semantics")
    try:
        res["interp"]["rest_max_error"] = float(np.abs(split.rest_points(guide_rest) - rest).max())
    except Exception as exc:  # informational only
        res["interp"]["rest_max_error"] = f"n/a ({type(exc).__name__}: {exc})"

    if args.profile:
        profile(prim, frames[0])

    del r, split, stage, prim, guides, rest, roots
    gc.collect()
    return res


def time_points(r, split, frames, repeat):
    """-> (seconds of every r.points(f) call over frames x repeat, after one warm-up call;
    {step: median seconds} of split.run over the same calls)."""
    r.points(frames[0])  # warm-up, not counted
    times = [timed(r.points, f)[0] for _ in range(repeat) for f in frames]
    parts = {}
    for _ in range(repeat):
        for f in frames:
            for name, seconds in split.run(f):
                parts.setdefault(name, []).append(seconds)
    return times, {name: median(v) for name, v in parts.items()}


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


def frame_rows(res):
    """Rows of the report table for bind and per-frame interpolation."""
    b, i, rep = res["bind"], res["interp"], res["config"]["repeat"]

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
    ]
    rest_err = i.get("rest_max_error")
    if rest_err is not None:
        rows.append(("rest reproduction, max |points - groom|",
                     f"{rest_err:.2e}" if isinstance(rest_err, float) else str(rest_err), "", ""))
    return rows
