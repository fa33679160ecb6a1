"""--scaling: seconds per frame against the hair count. The standard case's shot built again at each
count (same guides, same motion), PrimResolver(prim) and points(frame) timed in this process."""

import gc
import sys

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
    """-> {"hairs": [...], "points_median": [...], "setup": [...]}, one entry per count."""
    from usdhair.resolver import PrimResolver

    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    out = {"hairs": [], "points_median": [], "setup": [], "cvs_per_hair": args.hair_cvs, "guides": args.guides}
    for n in counts(args):
        path = folder / f"scaling_{n}.usdc"
        build_stage(path, n, args.hair_cvs, args.guides, args.guide_cvs, args.stage_frames)
        stage = Usd.Stage.Open(str(path))
        setup, r = timed(PrimResolver, stage.GetPrimAtPath(HAIR_PATH))
        r.points(frames[0])  # warm-up, not counted
        times = [timed(r.points, f)[0] for _ in range(args.repeat) for f in frames]
        out["hairs"].append(n)
        out["points_median"].append(median(times))
        out["setup"].append(setup)
        print(f"scaling: {n:,} hairs: points(frame) {median(times):.3f} s, setup {setup:.2f} s")
        sys.stdout.flush()
        del r, stage
        gc.collect()
        path.unlink()
    return out


def rows(res):
    s = res["scaling"]
    return [(f"scaling: {n:,} hairs x {s['cvs_per_hair']} CVs: points(frame), median / setup",
             f"{t:.3f} s/frame / {setup:.2f} s", "", "")
            for n, t, setup in zip(s["hairs"], s["points_median"], s["setup"])]
