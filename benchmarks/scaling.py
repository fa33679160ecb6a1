"""--scaling: seconds per frame against the hair count. The standard case's shot built again at each
count (same guides, same motion), PrimResolver(prim) and points(frame) timed in this process, the counts
alternated."""

import gc
import sys
import time

from pxr import Usd

from benchmarks.common import median, timed
from benchmarks.shot import HAIR_PATH, build_stage

FLAG = "scaling"
DEFAULT_COUNTS = (12_500, 25_000, 50_000, 100_000)


def add_argument(p):
    p.add_argument("--scaling", metavar="N,N,...", nargs="?", const=",".join(map(str, DEFAULT_COUNTS)),
                   help="also time points(frame) at these hair counts (bare --scaling: "
                        f"{','.join(map(str, DEFAULT_COUNTS))}); docs/benchmarks.md plots it")


def counts(args):
    return [int(n) for n in args.scaling.split(",")] if args.scaling else []


def run(args, stage_path, folder):
    """-> {"hairs": [...], "points_median": [...], "setup": [...]}, one entry per count. Every count's
    resolver is made first and their points(frame) calls alternate (count after count, frame after frame),
    so a change of the machine's speed during the run falls on every count alike."""
    from usdhair.resolver import PrimResolver

    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    out = {"hairs": [], "points_median": [], "setup": [], "cvs_per_hair": args.hair_cvs, "guides": args.guides,
           "interleaved": True}
    stages, resolvers = [], []
    for n in counts(args):
        path = folder / f"scaling_{n}.usdc"
        build_stage(path, n, args.hair_cvs, args.guides, args.guide_cvs, args.stage_frames)
        stages.append(Usd.Stage.Open(str(path)))
        setup, r = timed(PrimResolver, stages[-1].GetPrimAtPath(HAIR_PATH))
        r.points(frames[0])  # warm-up, not counted
        resolvers.append(r)
        out["hairs"].append(n)
        out["setup"].append(setup)
    times, cpu = [[] for _ in resolvers], [[] for _ in resolvers]
    for _ in range(args.repeat):
        for f in frames:
            for i, r in enumerate(resolvers):
                c = time.process_time()  # CPU seconds of every thread: the work, whatever else runs
                times[i].append(timed(r.points, f)[0])
                cpu[i].append(time.process_time() - c)
    out["points_median"], out["points_cpu_median"] = [median(t) for t in times], [median(c) for c in cpu]
    for n, t, c, setup in zip(out["hairs"], out["points_median"], out["points_cpu_median"], out["setup"]):
        print(f"scaling: {n:,} hairs: points(frame) {t:.3f} s ({c:.3f} s CPU), setup {setup:.2f} s")
    sys.stdout.flush()
    del resolvers, stages
    gc.collect()
    return out


def rows(res):
    s = res["scaling"]
    cpu = s.get("points_cpu_median") or [None] * len(s["hairs"])
    said = "median (CPU, all threads) / setup" if s.get("points_cpu_median") else "median / setup"
    return [(f"scaling: {n:,} hairs x {s['cvs_per_hair']} CVs: points(frame), {said}",
             f"{t:.3f} s/frame" + ("" if c is None else f" ({c:.3f} s CPU)") + f" / {setup:.2f} s", "", "")
            for n, t, c, setup in zip(s["hairs"], s["points_median"], cpu, s["setup"])]
