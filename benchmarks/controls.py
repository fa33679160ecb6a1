"""The dynamic controls on copies of the standard case: (a) break distances, (b) static and (c)
time-sampled manual weights, (d) everything on (40 clump curves + (a) + (b)). Per variant:
points(frame) and its split, the bind, how many CVs the blend reaches, and the change against the base."""

import gc
import sys

import numpy as np
from pxr import Usd

from benchmarks.common import median, profile_points, timed
from benchmarks.frame import TARGET_BIND, FrameSplit, time_points
from benchmarks.shot import (HAIR_PATH, all_of, author_breaks, author_clumps, author_connectivity, author_weights,
                             write_variant)

FLAG = "controls"
HELP = ("also time the dynamic controls: break distances, manual weights (static and time-sampled), everything on "
        "(default on; --no-controls skips)")
DEFAULT = True
TARGET_CONTROLS = 0.15  # s/frame, per-frame interpolation with the dynamic controls on


def farthest_points(x, k):
    """k indices into x (n, 3) by farthest-point sampling, starting from point 0."""
    chosen = [0]
    d = np.linalg.norm(x - x[0], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(x - x[i], axis=1))
    return np.array(chosen, dtype=np.int64)


def clump_layout(guide_roots, n_curves):
    """(clump curves (C,), uniform clump ids (G,)): farthest-point-sampled clump curves, every guide in
    the clump of its nearest clump-curve root. Curves whose clump no other guide joins are dropped."""
    curves_ = farthest_points(guide_roots, max(1, min(n_curves, len(guide_roots) // 2)))
    ids = np.argmin(np.linalg.norm(guide_roots[:, None, :] - guide_roots[curves_][None, :, :], axis=2), axis=1)
    keep = np.bincount(ids, minlength=len(curves_)) >= 2
    return curves_[keep], ids.astype(np.int32)


def cv_spread_at(r, frame):
    """(N,) the spread at every render CV at `frame`, computed as the resolver's break does
    (the table's origins per connectivity triangle, looked up per CV)."""
    from usdhair.kernels import spread, weights

    t = r.transfer
    table = t.table(r.guide_points(frame))
    per_tri = spread.triangle_spread(table[0:3].reshape(3, -1, t.grid_size), r.triangles)
    frac = None if t.grid_frac is None else t.grid_frac.astype(np.float32)
    return weights.at_cvs(per_tri, weights.grid_cells(r.tri_cv, t.grid_index, t.grid_size), frac)


def blend_fractions(r, frame):
    """From PrimResolver.frame_weights, relative to the pre-blend weights (bary x clump mask x manual):
    (fraction of render CVs where a blend shows at all, i.e. the dominant guide does not already have
    all the weight; of those, the fractions blended strictly in (0, 1) and fully, at 1)."""
    from usdhair.kernels import weights

    w = r.frame_weights(frame, r.transfer.table(r.guide_points(frame)))
    pre = r.base if r.blend is None else weights.combine(r.base, r.onehot, blend=r.blend)
    cols = np.arange(w.shape[1])
    dom = np.argmax(r.onehot, axis=0)
    pd, wd = pre[dom, cols].astype(np.float64), w[dom, cols].astype(np.float64)
    ok = pd < 1.0 - 1e-4  # where the dominant guide already has everything, the blend is invisible
    b = np.where(ok, (wd - pd) / np.maximum(1.0 - pd, 1e-12), 0.0)
    eps, n = 1e-4, max(int(ok.sum()), 1)
    return (float(ok.mean()), float((ok & (b > eps) & (b < 1.0 - eps)).sum() / n),
            float((ok & (b >= 1.0 - eps)).sum() / n))


def run(args, base_path, folder):
    """The standard case with the dynamic controls on: per-frame points(frame), its split, bind."""
    from usdhair.resolver import PrimResolver

    frames = list(range(args.stage_frames_start, args.stage_frames_start + args.frames))
    mid = frames[len(frames) // 2]
    rng = np.random.default_rng(11)
    out = {"target": TARGET_CONTROLS, "frames": frames, "variants": {}}

    stage = Usd.Stage.Open(str(base_path))
    r0 = PrimResolver(stage.GetPrimAtPath(HAIR_PATH))
    triangles, K = np.asarray(r0.triangles), int(r0.guide_counts[0])
    guide_roots = r0.guide_points(args.stage_frames_start)[r0.transfer.guide_roots_index]  # no pull on the base
    s = cv_spread_at(r0, mid)
    lo, hi = (float(x) for x in np.percentile(s, [25.0, 75.0]))
    base_mid = r0.points(mid)
    out["break"] = {"min": lo, "max": hi, "frame": mid, "spread_percentiles": [25, 75],
                    "spread_range": [float(s.min()), float(s.max())],
                    "between_fraction_mid": float(np.mean((s > lo) & (s < hi)))}
    out["triangles"], out["guide_cvs"] = int(len(triangles)), K
    curves_, ids = clump_layout(guide_roots, 40)
    out["clump_curves"] = int(len(curves_))
    del r0, stage, s
    gc.collect()
    print(f"controls: break distances min {lo:.4g} / max {hi:.4g} (25th / 75th percentile of the per-CV spread at "
          f"frame {mid}); manual weights {len(triangles)} triangles x {K} CVs = {len(triangles) * K:,} triples; "
          f"{len(curves_)} clump curves (farthest points), value 0.5, falloff 1")
    sys.stdout.flush()

    connect = author_connectivity(triangles, guide_roots)
    n_triples = len(triangles) * K
    stage_frames = range(args.stage_frames_start, args.stage_frames_start + args.stage_frames)
    variants = [
        ("a", "break distances on", author_breaks(lo, hi)),
        ("b", "manual weights, static (+ connectivity)", all_of(connect, author_weights(n_triples, rng))),
        ("c", "manual weights, time-sampled (+ connectivity)",
         all_of(connect, author_weights(n_triples, rng, stage_frames))),
        ("d", f"all on: {len(curves_)} clump curves + break + static manual weights",
         all_of(connect, author_weights(n_triples, rng), author_breaks(lo, hi), author_clumps(curves_, ids))),
    ]
    for key, label, author in variants:
        v = {"label": label}
        out["variants"][key] = v
        try:
            path = folder / f"shot_{key}.usdc"
            t, v["stage_bytes"] = timed(write_variant, base_path, path, author)
            v["author_seconds"] = t
            stage = Usd.Stage.Open(str(path))
            prim = stage.GetPrimAtPath(HAIR_PATH)
            bind, r = [], None
            for _ in range(args.repeat):
                r = None
                gc.collect()
                t, r = timed(PrimResolver, prim)
                bind.append(t)
            v["bind_median"], v["bind_all"] = median(bind), bind
            v["static_weights"] = r.engine.constant is not None
            split = FrameSplit(r)
            pts, v["split_median"] = time_points(r, split, frames, args.repeat)
            v["points_median"], v["points_min"], v["calls"] = median(pts), min(pts), len(pts)
            p = r.points(mid)
            v["finite"] = bool(np.isfinite(p).all())
            v["mean_change_vs_base_mid"] = float(np.linalg.norm(p - base_mid, axis=1).mean())
            if r.breaks.authored:
                s = cv_spread_at(r, mid)
                v["spread_between_fraction_mid"] = float(np.mean((s > lo) & (s < hi)))
                (v["blend_visible_fraction_mid"], v["blend_between_fraction_mid"],
                 v["blend_one_fraction_mid"]) = blend_fractions(r, mid)
            if args.profile:
                profile_points(r, mid, f"variant ({key}) {label}")
            del r, split, stage, prim, p
            gc.collect()
            path.unlink()
        except Exception as exc:  # a benchmark reports, it does not fail
            v["error"] = f"{type(exc).__name__}: {exc}"
            print(f"controls ({key}) {label}: FAILED: {v['error']}")
        sys.stdout.flush()
    return out


def rows(res):
    """Rows of the report table for the controls section."""
    c, rep = res["controls"], res["config"]["repeat"]

    def verdict(value):
        return "PASS" if value <= TARGET_CONTROLS else "MISS"

    b = c["break"]
    rows = [(f"controls: break min / max (spread p25 / p75, frame {b['frame']})", f"{b['min']:.4g} / {b['max']:.4g}",
             "", ""),
            ("  base: CVs with spread strictly between", f"{100 * b['between_fraction_mid']:.1f} %", "", "")]
    for key, v in c["variants"].items():
        if "error" in v:
            rows.append((f"({key}) {v['label']}", "FAILED", "<= 0.15 s", "MISS"))
            continue
        rows += [
            (f"({key}) {v['label']}: points(frame), median of {v['calls']}", f"{v['points_median']:.3f} s/frame",
             "<= 0.15 s", verdict(v["points_median"])),
            *[(f"  {name}, median", f"{x:.3f} s/frame", "", "") for name, x in v["split_median"].items()],
            (f"  bind: PrimResolver(prim), median of {rep}", f"{v['bind_median']:.3f} s", "<= 2 s",
             "PASS" if v["bind_median"] <= TARGET_BIND else "MISS"),
        ]
        if "blend_between_fraction_mid" in v:
            rows.append((f"  CVs with spread strictly between min and max, frame {b['frame']}",
                         f"{100 * v['spread_between_fraction_mid']:.1f} %", "", ""))
            rows.append(("  blend (frame_weights vs pre-blend): shows on / of those in (0, 1) / at 1",
                         f"{100 * v['blend_visible_fraction_mid']:.1f} / {100 * v['blend_between_fraction_mid']:.1f}"
                         f" / {100 * v['blend_one_fraction_mid']:.1f} %", "", ""))
        rows.append((f"  mean |points - base points| at frame {b['frame']}{'' if v['finite'] else ' (NON-FINITE!)'}",
                     f"{v['mean_change_vs_base_mid']:.4f}", "", ""))
    return rows

