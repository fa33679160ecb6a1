"""Pops (DESIGN.md, "Temporal stability") on both bundled samples, the head turn and the shoulders
(manual weights, which neither authors, added on a copy): every frame resolved with all controls on and,
in lockstep, with each control blocked as `preview --compare` does. Per control: the largest render CV
acceleration over the guides' 99.9th percentile, and the pop points of kernels/temporal.py."""

import sys
import time

import numpy as np
from pxr import Sdf, Usd

from usdhair import tokens

from benchmarks.shot import GUIDES_PATH, HAIR_PATH_SAMPLE, all_of, author_connectivity, author_weights

FLAG = "pops"
HELP = ("also measure pops on both bundled samples: per control (clump pull, breaking, manual weights, collision), "
        "max render acceleration / guides' p99.9 and pop points against that control off "
        "(default on; --no-pops skips)")
DEFAULT = True

# Each control the pop table switches off, and what blocking it means: (label, guide-prim properties,
# render-prim properties, render-prim relationships emptied). DESIGN.md, "Temporal stability".
POP_CONTROLS = (
    ("clump pull", (tokens.CLUMP_CURVES,), (), ()),
    ("breaking", (), (tokens.BREAK_MIN, tokens.BREAK_MAX), ()),
    ("manual weights", (tokens.WEIGHTS,), (), ()),
    ("collision", (), (), (tokens.COLLIDERS,)),
)


def author_pop_weights(stage_path, out_path, seed=5):
    """A copy of the sample with manual weights on (neither sample has them): its resolver's own
    connectivity authored, and static hair:weights in [0.5, 1.5] per (triangle, guide CV)."""
    from usdhair.resolver import PrimResolver

    stage = Usd.Stage.Open(str(stage_path))
    r = PrimResolver(stage.GetPrimAtPath(HAIR_PATH_SAMPLE))
    triangles, roots = np.asarray(r.triangles), r.guide_points(1)[r.transfer.guide_roots_index]
    n_triples = len(triangles) * int(r.guide_counts[0])
    layer = Sdf.Layer.CreateNew(str(out_path))
    layer.subLayerPaths.append(str(stage_path))
    edit = Usd.Stage.Open(layer)
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"):
        setattr(layer, key, getattr(stage.GetRootLayer(), key))
    all_of(author_connectivity(triangles, roots), author_weights(n_triples, np.random.default_rng(seed)))(edit)
    layer.Save()
    return out_path


def control_off(stage_path, out_path, control):
    """A layer over stage_path with one POP_CONTROLS entry blocked, as preview --compare does; None when
    the sample does not author that control."""
    _, guide_props, render_props, rels = control
    stage = Usd.Stage.Open(str(stage_path))
    hair = stage.GetPrimAtPath(HAIR_PATH_SAMPLE)
    guides = stage.GetPrimAtPath(GUIDES_PATH)
    todo = [(guides, n) for n in guide_props] + [(hair, n) for n in render_props]
    todo = [(p, n) for p, n in todo if p.GetAttribute(n) and p.GetAttribute(n).HasAuthoredValue()]
    rels = [n for n in rels if hair.GetRelationship(n) and hair.GetRelationship(n).HasAuthoredTargets()]
    if not todo and not rels:
        return None
    layer = Sdf.Layer.CreateNew(str(out_path))
    layer.subLayerPaths.append(str(stage_path))
    for key in ("timeCodesPerSecond", "framesPerSecond", "startTimeCode", "endTimeCode"):
        setattr(layer, key, getattr(stage.GetRootLayer(), key))
    edit = Usd.Stage.Open(layer)
    for prim, name in todo:
        edit.GetPrimAtPath(prim.GetPath()).GetAttribute(name).Block()
    for name in rels:
        edit.GetPrimAtPath(hair.GetPath()).GetRelationship(name).SetTargets([])
    layer.Save()
    return out_path


def pops_of_sample(name, stage_path, folder):
    """Resolve every frame of the sample (manual weights added) with all its controls on and, in
    lockstep, with each control off; -> {control: pop_report (or "not authored")}."""
    from usdhair import stage as io
    from usdhair.kernels import temporal
    from usdhair.resolver import PrimResolver

    on_path = author_pop_weights(stage_path, folder / f"{name}_on.usda")
    variants = {}
    for control in POP_CONTROLS:
        off = control_off(on_path, folder / f"{name}_off_{control[0].replace(' ', '_')}.usda", control)
        variants[control[0]] = off
    stages = {"on": Usd.Stage.Open(str(on_path))}
    stages.update({k: Usd.Stage.Open(str(p)) for k, p in variants.items() if p is not None})
    resolvers = {k: PrimResolver(s.GetPrimAtPath(HAIR_PATH_SAMPLE)) for k, s in stages.items()}
    on = resolvers["on"]
    start, end = int(stages["on"].GetStartTimeCode()), int(stages["on"].GetEndTimeCode())
    guides = []
    for f in range(start, end + 1):  # the simulated guides (before the pull), in the render prim's space
        t = Usd.TimeCode(f)
        guides.append(io.apply_transform(io.read_points(on.guides, t, on.guide_counts),
                                         io.local_to(on.guides, on.render, t)))
    streams = {k: temporal.PopStream(np.array(guides)) for k in resolvers if k != "on"}
    for f in range(start, end + 1):
        p = on.points(f)
        for k, s in streams.items():
            s.add(p, resolvers[k].points(f))
    out = {k: ("not authored" if p is None else streams[k].report()) for k, p in variants.items()}
    return {"frames": [start, end], "cvs": int(on.counts.sum()), "controls": out}


def run(args, stage_path, folder):
    """DESIGN.md "Temporal stability" on both bundled samples: per control, the largest render CV
    acceleration over the guides' 99.9th percentile, and the pop points against that control off."""
    from usdhair import sample

    out = {}
    for name, build in (("head turn", sample.build), ("shoulders", sample.build_shoulders)):
        try:
            t = time.perf_counter()
            path = build(folder / f"pops_{name.replace(' ', '_')}")
            out[name] = pops_of_sample(name.replace(" ", "_"), path, folder)
            out[name]["seconds"] = time.perf_counter() - t
        except Exception as exc:  # a benchmark reports, it does not fail
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"pops ({name}): FAILED: {out[name]['error']}")
        sys.stdout.flush()
    return out


def rows(res):
    """Rows of the report table for the pop section."""
    p = res["pops"]
    rows = []
    for name, s in p.items():
        if "error" in s:
            rows.append((f"pops, {name} sample", "FAILED", "0 pop points", "MISS"))
            continue
        rows.append((f"pops, {name} sample ({s['cvs']:,} render CVs, frames {s['frames'][0]}-{s['frames'][1]}): "
                     "max acceleration / guides' p99.9; pop points (CVs)", "", "", ""))
        for control, r in s["controls"].items():
            if r == "not authored":
                rows.append((f"  {control}", "not authored", "", ""))
                continue
            frames = ",".join(map(str, r["pop_frames"][:8])) + ("..." if len(r["pop_frames"]) > 8 else "")
            rows.append((f"  {control}" + (f" (pops at sequence frames {frames})" if r["pops"] else ""),
                         f"{r['ratio']:.2f}; {r['pops']:,} ({r['pop_cvs']:,})", "0 pop points",
                         "PASS" if r["pops"] == 0 else "MISS"))
    return rows

