"""End to end, in fresh processes: usdhair.resolve(stage, out, frames) timed step by step (open, setup,
points, write, save), peak RSS for a short and a long run, RSS after each save, and the output's size.

The child is `bench.py --child STAGE OUT START END` (child_main), one JSON line on stdout."""

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import usdhair

from benchmarks.common import median

TARGET_E2E = 0.3       # s/frame
TARGET_RSS_RATIO = 1.10
BENCH = Path(__file__).resolve().with_name("bench.py")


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
    cmd = [sys.executable, str(BENCH), "--child", str(stage_path), str(out_path), str(start), str(end)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"child resolve {start}-{end} failed ({proc.returncode}):\n{proc.stderr.strip()}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(args, stage_path, folder):
    """-> {"e2e": ..., "rss": ...}."""
    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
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
    res = {}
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
    return res


def e2e_rows(res):
    """Rows of the report table for the end-to-end resolve and its memory."""
    e, m = res["e2e"], res["rss"]
    n, rep = res["config"]["frames"], res["config"]["repeat"]

    def verdict(value, target):
        return "PASS" if value <= target else "MISS"

    return [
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
