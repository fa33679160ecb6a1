"""Engine rows of the benchmark: the off-grid (curly) groom, the start-up path, the farm's per-chunk setup.

    python benchmarks/engine_rows.py [--hairs 100000 --frames 10 --tmpdir DIR --json PATH]

`curl_stage` turns the benchmark's shot into one whose render hairs are curly: a helix around each
hair whose radius grows from the root, with a per-hair number of turns and phase, so every hair's
arc-length parameters differ (interpolation.parameter_grid puts them off the guides' grid and the
engine runs its between-grid-samples pass). Wired into bench.py by `--engine`.
"""

import numpy as np

CURL_TURNS = (3.0, 6.0)    # turns per hair, uniform in this range
CURL_RADIUS = (0.25, 0.5)  # helix radius at the tip, uniform in this range (hair length 14)


def curl_stage(src, dst, hair_path, seed=11):
    """Copy the shot `src` to `dst` with the render hairs at `hair_path` curled (see the module)."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    layer = Sdf.Layer.FindOrOpen(str(src))
    out = Sdf.Layer.CreateNew(str(dst))
    out.TransferContent(layer)
    stage = Usd.Stage.Open(out)
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(hair_path))
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get())
    points = np.asarray(curves.GetPointsAttr().Get(), dtype=np.float64)
    curves.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(curl(points, counts, seed).astype(np.float32)))
    out.Save()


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


def first_frame(stage, out, repeat=3, env=None, frame=1):
    """Process start to first frame written: `usdhair resolve STAGE -o OUT --frames FRAME` in a fresh
    process, `repeat` times -> {"wall": median s, "cpu": median user+sys s, "walls": [...]}.

    CPU time is the figure that compares across a shared machine's load (the wall time waits for the cores)."""
    import os
    import resource
    import statistics
    import subprocess
    import sys
    import time

    walls, cpus = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "usdhair", "resolve", str(stage), "-o", str(out), "--frames",
                        str(frame), "--quiet"], check=True, env={**os.environ, **(env or {})})
        walls.append(time.perf_counter() - t)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return {"wall": statistics.median(walls), "cpu": statistics.median(cpus), "walls": walls}
