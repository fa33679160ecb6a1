"""`usdhair warmup`: compile every kernel into numba's cache, so no later process compiles.

numba compiles a kernel at its first call and caches the machine code on disk (``cache=True``): a
process on a fresh machine (an empty cache: a new farm node, a container, CI) compiles every kernel
it calls, about a minute for a resolve; every later process loads them in a fraction of a second.
`warm` builds small shots that take every path of the resolver (on and between the guides' grid
samples, clumps, breaking, clumpBlend, a scalp, a collider, debug primvars, a preview picture)
in a temporary folder, resolves them and renders one, and returns which kernels it compiled.

The cache goes where numba puts it: ``NUMBA_CACHE_DIR`` when set (read when numba is first
imported: set it before), else ``__pycache__`` beside the kernels' sources when that is writable,
else numba's per-user cache (``~/.cache/numba``). An entry is valid for the same source files
(path, size and modification time) and the same CPU model, so warm each installed image, or warm
a shared cache from a node of each CPU type that mounts the same installation (docs/howto/warmup.md).
"""

import importlib
import pkgutil
import tempfile
from pathlib import Path

import numpy as np

SAMPLE = {"hairs": 300, "guides": 64, "clumps": 8}  # small shots: the compile time does not depend on the size


def kernels():
    """{"module.name": numba dispatcher} of every compiled kernel in usdhair.kernels."""
    from numba.core.registry import CPUDispatcher

    from . import kernels as package

    found = {}
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__:
                found[f"{info.name}.{name}"] = value
    return found


def _straighten(geo):
    """Make the render hairs of the head-turn sample's geometry layer `geo` straight, their CVs evenly spaced:
    every hair on the guides' parameter grid (interpolation.parameter_grid), so the on-grid pass compiles too."""
    from pxr import Usd, UsdGeom, Vt

    stage = Usd.Stage.Open(str(geo))
    hair = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Shot/Char/Head/Hair"))
    counts = np.asarray(hair.GetCurveVertexCountsAttr().Get())
    points = np.asarray(hair.GetPointsAttr().Get(), dtype=np.float64).reshape(len(counts), -1, 3)
    roots = points[:, :1]
    direction = points[:, -1:] - roots
    s = np.linspace(0.0, 1.0, points.shape[1])[None, :, None]
    hair.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((roots + s * direction).reshape(-1, 3).astype(np.float32)))
    stage.GetRootLayer().Save()


def _with_weights(shot, animated):
    """A root layer over `shot`: its guides connected (authoring.connect) and hair:weights authored (one
    triple per (triangle, guide CV), static, or at frames 1 and 2) -> its path."""
    from pxr import Sdf, Usd

    from . import authoring, tokens

    folder = Path(shot).parent
    done = authoring.connect(shot, folder / "connect.usda")
    root = Sdf.Layer.CreateNew(str(folder / "weighted.usda"))
    root.subLayerPaths.append("connect.usda")
    root.subLayerPaths.append(Path(shot).name)
    root.Save()
    stage = Usd.Stage.Open(root)
    rng = np.random.default_rng(3)
    for guides_path, triangles in done:
        guides = stage.GetPrimAtPath(guides_path)
        attr = guides.CreateAttribute(tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array)
        size = triangles * int(guides.GetAttribute("curveVertexCounts").Get()[0])
        for frame in ((1.0, 2.0) if animated else (Usd.TimeCode.Default(),)):
            attr.Set(rng.uniform(0.5, 1.5, (size, 3)).astype(np.float32), frame)
    root.Save()
    return folder / "weighted.usda"


def warm(say=None):
    """Compile (or load from the cache) every kernel the resolver and the preview call.

    -> {"compiled": [names compiled here], "loaded": [names found in the cache], "unused": [kernels no path
    of the shots called], "cache": [cache folders]}. say: a callable for progress lines, or None."""
    from . import character, preview, resolver, sample

    say = say or (lambda line: None)
    with tempfile.TemporaryDirectory(prefix="usdhair-warmup-") as tmp:
        tmp = Path(tmp)
        shots = {
            "head turn (between grid samples, clumps, breaking, clumpBlend)": sample.build(tmp / "head", **SAMPLE),
            "shoulders (a collider)": sample.build_shoulders(tmp / "shoulders", hairs=SAMPLE["hairs"],
                                                             guides=SAMPLE["guides"]),
            "character (scalp UVs, parting)": character.build(tmp / "character", hairs=SAMPLE["hairs"]),
        }
        grid = sample.build(tmp / "grid", **SAMPLE)
        _straighten(Path(grid).with_name("shot_geo.usdc"))
        shots["straight hairs (on the grid)"] = grid
        shots["head turn, animated hair:weights"] = _with_weights(shots[next(iter(shots))], animated=True)
        shots["straight hairs, static hair:weights"] = _with_weights(grid, animated=False)
        for i, (label, shot) in enumerate(shots.items()):
            say(f"resolving {label}")
            resolver.resolve(shot, tmp / f"out{i}.usdc", frames=(1, 2), debug_primvars=True)
        say("rendering a preview")
        preview.preview(shots[next(iter(shots))], tmp / "frame.png", 2.0, output_layer=tmp / "out0.usdc", size=(64, 64),
                        color_by="clump")
    found = kernels()
    report = {"compiled": [], "loaded": [], "unused": [], "cache": set()}
    for name, f in sorted(found.items()):
        if f.targetoptions.get("inline") == "always":
            continue  # compiled into the kernels that call it
        if f.stats.cache_misses:
            report["compiled"].append(name)
        elif f.stats.cache_hits:
            report["loaded"].append(name)
        else:
            report["unused"].append(name)
        cache = getattr(f, "_cache", None)
        if cache is not None and (f.stats.cache_misses or f.stats.cache_hits):
            report["cache"].add(str(cache.cache_path))
    report["cache"] = sorted(report["cache"])
    return report
