"""--farm: frame chunks on Dask against one process, on the standard case (wall, CPU of every process,
per-chunk setup), and what that predicts for a 240-frame shot on M machines."""

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import environment, median, print_table, timed
from benchmarks.shot import build_stage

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


def run(args):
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

