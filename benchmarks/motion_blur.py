"""Motion-blur row of the benchmark: the standard case resolved plain and with
``--shutter=-0.25,0.25 --velocities`` (DESIGN.md "Motion blur"), alternated in one process.

    python -m benchmarks.motion_blur [--hairs 100000 --frames 10 --repeat 3]   (builds the shot)
    python benchmarks/bench.py --motion-blur ...                             (on bench's shot)

Both resolves reuse one prepared setup (``resolve(prepared=...)``), so the figures are the
marginal frame: end-to-end per frame (compute, velocities, write usdc), output bytes per frame,
and the resolver evaluations a frame asks for. The shutter's three samples a frame need four
evaluations with velocities (f-0.5 ... f+0.5, f+0.5 being the next frame's f-0.5), not six.
"""

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

SHUTTER = (-0.25, 0.25)
SETTINGS = {"plain": {}, "blur": {"shutter": SHUTTER, "velocities": True}, "shutter_only": {"shutter": SHUTTER}}


def bench(stage_path, folder, frames, repeat=3, hair_path="/Shot/Head/Hair"):
    """-> dict of figures: per setting (plain, shutter and velocities, shutter alone) the median seconds per
    frame and bytes per frame, and the ratios to the plain frame.

    frames: (first, last), with a frame of the stage's animation on either side (the shutter's
    velocities read half a frame beyond)."""
    import usdhair
    from usdhair import stage as io
    from usdhair.motion import Motion
    from usdhair.resolver import PrimResolver

    stage = io.open_stage(stage_path)
    prepared = (stage, [PrimResolver(stage.GetPrimAtPath(hair_path))])
    n = frames[1] - frames[0] + 1
    usdhair.resolve(stage_path, Path(folder) / "warm.usdc", frames=(frames[0], frames[0]), prepared=prepared,
                    shutter=SHUTTER, velocities=True)  # compile and warm, not counted
    seconds = {k: [] for k in SETTINGS}
    size = {}
    for _ in range(repeat):
        for name, kw in SETTINGS.items():  # A, B, A, B...
            out = Path(folder) / f"mb_{name}.usdc"
            began = time.perf_counter()
            usdhair.resolve(stage_path, out, frames=frames, prepared=prepared, **kw)
            seconds[name].append((time.perf_counter() - began) / n)
            size[name] = os.path.getsize(out) / n
            out.unlink()
    plain, blur, shutter = (statistics.median(seconds[k]) for k in ("plain", "blur", "shutter_only"))
    motion = Motion.of(SHUTTER, velocities=True)
    span = range(frames[0], frames[1] + 1)
    return {"frames": list(frames), "repeat": repeat, "shutter": list(SHUTTER),
            "plain_s_per_frame": plain, "blur_s_per_frame": blur, "time_ratio": blur / plain,
            "plain_bytes_per_frame": size["plain"], "blur_bytes_per_frame": size["blur"],
            "size_ratio": size["blur"] / size["plain"],
            "shutter_only_s_per_frame": shutter, "shutter_only_bytes_per_frame": size["shutter_only"],
            "samples_per_frame": len(motion.times(span)) / n,
            "evaluations_per_frame": len(motion.evaluations(span)) / n,
            "all_s_per_frame": seconds}


FLAG = "motion_blur"


def add_argument(p):
    p.add_argument("--motion-blur", action="store_true", help="also time --shutter=-0.25,0.25 --velocities against "
                   "the plain frame, and their bytes per frame (benchmarks/motion_blur.py)")


def run(args, stage_path, folder):
    """bench.py's measurement: the standard shot, frames 2 .. 1 + --frames (a frame of handles each side)."""
    from benchmarks.shot import HAIR_PATH

    res = bench(stage_path, folder, (2, 1 + args.frames), args.repeat, HAIR_PATH)
    show(res)
    return res


def rows(res):
    """(figure, measured, target, verdict) lines for a table."""
    m = res["motion_blur"] if "motion_blur" in res else res
    return [("motion blur --shutter=-0.25,0.25 --velocities: s/frame (plain)",
             f"{m['blur_s_per_frame']:.3f} s ({m['plain_s_per_frame']:.3f} s)", "", ""),
            ("  time vs the plain frame", f"{m['time_ratio']:.2f}x", "", ""),
            ("  --shutter=-0.25,0.25 alone: s/frame, MiB/frame",
             f"{m['shutter_only_s_per_frame']:.3f} s, {m['shutter_only_bytes_per_frame'] / 2**20:.1f}", "", ""),
            ("  MiB/frame (plain)",
             f"{m['blur_bytes_per_frame'] / 2**20:.1f} ({m['plain_bytes_per_frame'] / 2**20:.1f})", "", ""),
            ("  size vs the plain frame", f"{m['size_ratio']:.2f}x", "", ""),
            ("  samples / resolver evaluations a frame",
             f"{m['samples_per_frame']:.1f} / {m['evaluations_per_frame']:.1f}", "", "")]


def show(res):
    width = max(len(r[0]) for r in rows(res))
    for r in rows(res):
        print(f"{r[0]:<{width}}  {r[1]}")
    sys.stdout.flush()


def main(argv=None):
    from benchmarks.shot import build_stage

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hairs", type=int, default=100_000)
    p.add_argument("--hair-cvs", type=int, default=32)
    p.add_argument("--guides", type=int, default=1_000)
    p.add_argument("--guide-cvs", type=int, default=32)
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", metavar="PATH")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="usdhair-mb-") as folder:
        stage_path = Path(folder) / "shot.usdc"
        build_stage(stage_path, args.hairs, args.hair_cvs, args.guides, args.guide_cvs, args.frames + 2)
        res = bench(stage_path, folder, (2, args.frames + 1), args.repeat)
    show(res)
    if args.json:
        import json
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
