"""The peer (--peer): Blender 5.0's Interpolate Curves node on the benchmark's counts and guide motion,
in a bpy interpreter (peer_blender.py, USDHAIR_BPY_PYTHON), and every figure as a ratio to its frame."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchmarks.common import median
from benchmarks.e2e import TARGET_RSS_RATIO
from benchmarks.shot import LENGTH, RADIUS, arc_hairs, cap_directions, sway_rotations

FLAG = "peer"
HELP = ("also time Blender 5.0's Interpolate Curves node on the same counts (needs bpy, here or in "
        "USDHAIR_BPY_PYTHON) and print every figure as a ratio to its frame")
DEFAULT = False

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


def run(args, stage_path, folder):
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


def rows(res):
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

