"""--engine: the engine's rows. Process start to first frame written (fresh processes; the standard shot,
and with `usdhair bind`'s layer over it and over its curly copy), off-grid against on-grid points(frame) in
one process, and a 48-frame shot in chunks of 8 as a farm runs them (a fresh process each): the share of
each chunk's time spent before its first frame.

    python benchmarks/bench.py --engine [--no-controls --no-collision --no-pops]
    python benchmarks/engine_rows.py [--hairs 100000 --repeat 3 --before FOLDER --json PATH]

The second times another usdhair package beside this one, alternated (FOLDER holds its `usdhair/`, e.g.
from `git archive main usdhair`). `curl_stage` turns the benchmark's shot into one whose render hairs are
curly (bench.py --curly): a helix around each hair whose radius grows from the root, with a per-hair number
of turns and phase, so every hair's arc-length parameters differ (interpolation.parameter_grid puts them off
the guides' grid and the engine runs its between-grid-samples pass).
"""

import numpy as np

FLAG = "engine"
DEFAULT = False
HELP = ("also time the engine's rows: first frame written per fresh process, off-grid / on-grid points(frame), "
        "a 48-frame shot in fresh-process chunks of 8")
TARGET_FIRST = 1.5  # s, process start to first frame written, warm cache (DESIGN.md)
TARGET_OFF_GRID = 1.2  # off-grid points(frame) / on-grid

CURL_TURNS = (3.0, 6.0)    # turns per hair, uniform in this range
CURL_RADIUS = (0.25, 0.5)  # helix radius at the tip, uniform in this range (hair length 14)


def curl_stage(src, dst, hair_path=None, seed=11):
    """Copy the shot `src` to `dst` with the render hairs at `hair_path` (default the benchmark's) curled
    (see the module) -> dst."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    from benchmarks.shot import HAIR_PATH

    hair_path = HAIR_PATH if hair_path is None else hair_path
    layer = Sdf.Layer.FindOrOpen(str(src))
    out = Sdf.Layer.CreateNew(str(dst))
    out.TransferContent(layer)
    stage = Usd.Stage.Open(out)
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(hair_path))
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get())
    points = np.asarray(curves.GetPointsAttr().Get(), dtype=np.float64)
    curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(curl(points, counts, seed).astype(np.float32)))
    out.Save()
    return dst


def curl(points, counts, seed=11):
    """points (N, 3), counts (H,) all equal -> (N, 3) the hairs curled about their root-to-tip line."""
    rng = np.random.default_rng(seed)
    K = int(counts[0])
    p = points.reshape(-1, K, 3)
    H = len(p)
    axis = p[:, -1] - p[:, 0]
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    e1 = np.cross(axis, np.where(np.abs(axis[:, 1:2]) < 0.9, [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]))
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axis, e1)
    u = np.linspace(0.0, 1.0, K)[None, :]
    turns = rng.uniform(*CURL_TURNS, H)[:, None]
    phase = rng.uniform(0.0, 2.0 * np.pi, H)[:, None]
    radius = rng.uniform(*CURL_RADIUS, H)[:, None] * u  # grows from 0 at the root
    angle = 2.0 * np.pi * turns * u + phase
    offset = radius[..., None] * (np.cos(angle)[..., None] * e1[:, None] + np.sin(angle)[..., None] * e2[:, None])
    return (p + offset).reshape(-1, 3)


CHILD = r"""
import json, os, sys, time
began = time.time()
sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]
import usdhair
from usdhair import cli, resolver
first = []
points = resolver.PrimResolver.points
def timed(self, *a, **k):
    if not first:
        first.append(time.time())
    return points(self, *a, **k)
resolver.PrimResolver.points = timed
code = cli.main(sys.argv[2:])
print("CHILD" + json.dumps({"started": float(sys.argv[1]), "imported": began, "first_frame": first[0],
                            "done": time.time(), "package": usdhair.__file__}))
sys.exit(code)
"""


def run_resolve(stage, out, frames, package=None, env=None):
    """`usdhair resolve STAGE -o OUT --frames A-B --quiet` in a fresh process (package: a folder holding another
    usdhair to run instead, e.g. main's, put first on PYTHONPATH) -> {"before_first": s from the process start
    to its first PrimResolver.points call, "total": s to its end, "cpu": user + sys s, "package": its usdhair}."""
    import json
    import os
    import resource
    import subprocess
    import sys
    import tempfile
    import time
    from pathlib import Path

    env = {**os.environ, **(env or {})}
    package = Path(__file__).resolve().parent.parent if package is None else package  # this checkout's by default
    env["PYTHONPATH"] = os.pathsep.join([str(package), env.get("PYTHONPATH", "")])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.time()
    with tempfile.TemporaryDirectory() as cwd:  # not a checkout: python -c puts the working folder first
        done = subprocess.run([sys.executable, "-c", CHILD, repr(started), "resolve", str(Path(stage).absolute()),
                               "-o", str(Path(out).absolute()),
                               "--frames", f"{frames[0]}-{frames[1]}", "--quiet"], env=env, cwd=cwd,
                              capture_output=True, text=True)
    end = time.time()
    if done.returncode != 0:
        raise RuntimeError(f"resolve {frames} failed:\n{done.stderr.strip()}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = json.loads([ln for ln in done.stdout.splitlines() if ln.startswith("CHILD")][-1][5:])
    return {"before_first": r["first_frame"] - started, "imports_done": r["imported"] - started, "total": end - started,
            "cpu": after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime, "package": r["package"]}


def first_frame(stage, out, repeat=3, packages=(None,), frame=1):
    """Process start to first frame written, one frame, fresh processes, the packages alternated ->
    {package: {"total": median s, "before_first": median s, "cpu": median s, "totals": [...]}}."""
    import statistics

    runs = {str(p): [] for p in packages}
    for _ in range(repeat):
        for p in packages:
            runs[str(p)].append(run_resolve(stage, out, (frame, frame), p))
    return {p: {"total": statistics.median(r["total"] for r in rs),
                "before_first": statistics.median(r["before_first"] for r in rs),
                "cpu": statistics.median(r["cpu"] for r in rs), "totals": [r["total"] for r in rs]}
            for p, rs in runs.items()}


def farm_chunks(stage, folder, frames=(1, 48), chunk=8, packages=(None,)):
    """A shot's frames in chunks of `chunk`, each a fresh process (as `usdhair plan` writes them for a farm),
    the packages alternated chunk by chunk -> {package: {"share": median share of a chunk's time spent before
    its first frame, "shares": [...], "chunk": median s a chunk, "before_first": median s}}."""
    import statistics

    starts = range(frames[0], frames[1] + 1, chunk)
    runs = {str(p): [] for p in packages}
    for a in starts:
        for i, p in enumerate(packages):
            b = min(a + chunk - 1, frames[1])
            runs[str(p)].append(run_resolve(stage, f"{folder}/chunk{i}_{a}.usdc", (a, b), p))
    return {p: {"share": statistics.median(r["before_first"] / r["total"] for r in rs),
                "shares": [round(r["before_first"] / r["total"], 3) for r in rs],
                "chunk": statistics.median(r["total"] for r in rs),
                "before_first": statistics.median(r["before_first"] for r in rs)} for p, rs in runs.items()}


def points_ratio(grid_stage, curly_stage, frames=(1, 2, 3, 4, 5), repeat=3):
    """points(frame) of the on-grid and the curly shot in one process, interleaved -> {"grid": median s,
    "curly": median s, "ratio": curly / grid, "on_grid": [bool, bool]}."""
    import statistics
    import time

    from usdhair import resolver
    from usdhair import stage as io

    stages = [io.open_stage(str(s)) for s in (grid_stage, curly_stage)]  # kept open: the prims live in them
    prims = [resolver.PrimResolver(next(iter(io.render_prims(s, [])))) for s in stages]
    out = [None, None]
    times = [[], []]
    for _ in range(repeat):
        for f in frames:
            for i, r in enumerate(prims):
                t = time.perf_counter()
                out[i] = r.points(float(f), out[i])
                times[i].append(time.perf_counter() - t)
    grid, curly = statistics.median(times[0]), statistics.median(times[1])
    return {"grid": grid, "curly": curly, "ratio": curly / grid, "on_grid": [r.engine.on_grid for r in prims]}


def bound(shot):
    """`usdhair bind` SHOT into SHOT.bind.usdc and a root layer over both -> the root's path."""
    import subprocess
    import sys

    subprocess.run([sys.executable, "-m", "usdhair", "bind", str(shot), "-o", str(shot.with_suffix(".bind.usdc")),
                    "--quiet"], check=True)
    root = shot.with_suffix(".bound.usda")
    root.write_text(f"#usda 1.0\n(\n    subLayers = [@./{shot.stem}.bind.usdc@, @./{shot.name}@]\n)\n")
    return root


def run(args, stage_path, folder, packages=(None,), skip=()):
    """The engine's figures on the standard shot `stage_path` (and its curly copy) -> dict; packages: other
    usdhair packages' folders to time beside this one (None: this one)."""
    from pathlib import Path

    folder = Path(folder)
    grid = Path(stage_path)
    curly = curl_stage(grid, folder / "engine_curly.usdc")
    name = {str(p): ("this" if p is None else "before") for p in packages}
    for p in packages:  # warm each package's cache first: these rows time warm starts
        run_resolve(grid, folder / "warm.usdc", (1, 1), p)
        run_resolve(curly, folder / "warm.usdc", (1, 1), p)
    res = {"packages": list(name.values())}
    if "first" not in skip:
        res["first_frame"] = {}
        for label, shot in (("standard", grid), ("standard, bound", bound(grid)), ("curly, bound", bound(curly))):
            r = first_frame(shot, folder / "first.usdc", args.repeat, packages)
            res["first_frame"][label] = {name[k]: v for k, v in r.items()}
    if "ratio" not in skip:
        res["points_ratio"] = points_ratio(grid, curly, repeat=args.repeat)
    if "farm" not in skip:
        res["farm"] = {name[k]: v for k, v in farm_chunks(grid, folder, (1, 48), 8, packages).items()}
    return res


def rows(res):
    e = res["engine"]
    out = []
    for label, by in e.get("first_frame", {}).items():
        for who, v in by.items():
            out.append((f"process start to first frame written, {label} ({who}): median / CPU",
                        f"{v['total']:.2f} / {v['cpu']:.2f} s", f"<= {TARGET_FIRST} s",
                        "PASS" if v["total"] <= TARGET_FIRST else "MISS"))
    if "points_ratio" in e:
        r = e["points_ratio"]
        out.append(("points(frame) curly (off the grid) / on the grid, one process",
                    f"{r['curly']:.3f} / {r['grid']:.3f} s = {r['ratio']:.2f}x", f"<= {TARGET_OFF_GRID}x",
                    "PASS" if r["ratio"] <= TARGET_OFF_GRID else "MISS"))
    for who, v in e.get("farm", {}).items():
        out.append((f"48 frames in fresh-process chunks of 8 ({who}): share of a chunk before its first frame",
                    f"{v['share']:.0%} of {v['chunk']:.1f} s", "", ""))
    return out


def main(argv=None):
    """Build the standard shot, then print the rows (this package, and --before's beside it)."""
    import argparse
    import json
    import sys
    import tempfile
    from pathlib import Path

    if __package__ in (None, ""):  # `python benchmarks/engine_rows.py`: the package from the repository root
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from benchmarks.common import print_table
    from benchmarks.shot import build_stage

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hairs", type=int, default=100_000)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--before", metavar="FOLDER", help="a folder holding another usdhair package to time beside "
                                                      "this one, alternated")
    p.add_argument("--tmpdir")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--skip", default="", help="comma-separated rows to skip: first,ratio,farm")
    args = p.parse_args(argv)
    tmp = tempfile.TemporaryDirectory(prefix="usdhair-engine-", dir=args.tmpdir)
    folder = Path(tmp.name)
    build_stage(folder / "shot.usdc", args.hairs, 32, 1000, 32, 48)
    packages = (None,) if args.before is None else (args.before, None)
    res = {"engine": run(args, folder / "shot.usdc", folder, packages, set(args.skip.split(",")))}
    print_table(rows(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return res


if __name__ == "__main__":
    main()
