"""Resolve: from a shot stage to the render hair points of every frame.

Connectivity and binding are computed once per render prim, at rest; each frame
then builds the guide table (origins and frames along the guides), runs the
weight pipeline and transfers the guides' motion to the render CVs.
"""

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom
from tqdm import tqdm

from . import paths
from . import stage as io
from . import tokens
from .errors import UsdHairError
from . import controls
from . import maps
from .colliders import Colliders
from .kernels import binding, collision, connectivity, curves, debug, interpolation, pull, spread, weights
from .output import OutputLayer, write_layered_root


def guides_rest_in(guides, space, counts):
    """The guides' rest points (Pg, 3) in `space` prim's local space, and the rest time code."""
    rest_time = io.guides_rest_time(guides)
    points = io.read_points(guides, rest_time, counts)
    return io.apply_transform(points, io.local_to(guides, space, rest_time)), rest_time


def connectivity_of(guides, guide_roots, render, rest_time):
    """(T, 3) guide triangles: the authored hair:connectivity, else triangulated from the roots
    (over the UVs of render's hair:scalp when it has them; render may be None)."""
    authored = io.read_connectivity(guides, len(guide_roots))
    if authored is not None:
        return authored
    uv = None
    scalp = io.read_scalp(render, render, rest_time) if render is not None else None
    if scalp is not None and scalp[2] is not None:
        vertices, tris, tri_uv = scalp
        tri, bary = binding.nearest_triangle(guide_roots, vertices, tris)
        uv = np.einsum("gk,gkc->gc", bary, tri_uv[tri])
    triangles = connectivity.triangulate_roots(guide_roots, uv)
    if len(triangles) == 0:
        raise UsdHairError(f"{guides.GetPath()}.points: the guide roots do not triangulate (fewer than 3 "
                           f"guides, or all in a line); author {tokens.CONNECTIVITY} or add guides")
    return triangles


def binding_of(render, counts, rest, guide_roots, triangles, use_authored=True):
    """Each render hair's triangle: the authored primvars:hair:binding:* (checked, unless
    use_authored is False), else bound here from the rest roots.

    -> (guides (H, 3) int32, weights (H, 3) float32, tri (H,) int64), slots in the order of the
    triangle's vertices (which hair:weights components follow).
    """
    path = render.GetPath()
    sizes = {UsdGeom.Tokens.uniform: len(counts)}
    g = io.read_primvar(render, tokens.BINDING_GUIDES, sizes, np.int64) if use_authored else None
    w = io.read_primvar(render, tokens.BINDING_WEIGHTS, sizes, np.float64) if use_authored else None
    if g is None and w is None:
        hair_guides, bary = binding.bind(rest[curves.offsets(counts)[:-1]], guide_roots, triangles)
    elif g is None or w is None:
        missing = tokens.BINDING_WEIGHTS if w is None else tokens.BINDING_GUIDES
        raise UsdHairError(f"{path}.{missing}: not authored; author both binding primvars or neither")
    else:
        hair_guides, bary = g[0].reshape(-1, 3), w[0].reshape(-1, 3)
        if hair_guides.min() < 0 or hair_guides.max() >= len(guide_roots):
            raise UsdHairError(f"{path}.{tokens.BINDING_GUIDES}: guide index out of range [0, {len(guide_roots)})")
        if (bary < 0).any() or not np.allclose(bary.sum(axis=1), 1.0, atol=1e-4):
            raise UsdHairError(f"{path}.{tokens.BINDING_WEIGHTS}: weights must be non-negative and sum to 1")
    tri, order = binding.triangle_of(hair_guides, triangles)
    if (tri < 0).any():
        raise UsdHairError(f"{path}.{tokens.BINDING_GUIDES}: hair {int(np.argmax(tri < 0))} is bound to guides that "
                           "form no connectivity triangle; rebind with usdhair bind, or remove the binding")
    rows = np.arange(len(tri))[:, None]
    return (np.asarray(hair_guides)[rows, order].astype(np.int32), np.asarray(bary)[rows, order].astype(np.float32),
            tri)


class PrimResolver:
    """Everything one render prim needs per frame, prepared at rest."""

    def __init__(self, render):
        self.render = render
        self.path = render.GetPath()
        self.counts = io.read_counts(render)
        rest = io.read_points(render, Usd.TimeCode.Default(), self.counts, "rest points (the groom)")
        self.guides = io.guides_of(render)
        self.guide_counts = io.read_counts(self.guides)
        guide_rest, rest_time = guides_rest_in(self.guides, render, self.guide_counts)
        guide_roots = guide_rest[curves.offsets(self.guide_counts)[:-1]]
        self.triangles = connectivity_of(self.guides, guide_roots, render, rest_time)
        hair_guides, bary, tri = binding_of(render, self.counts, rest, guide_roots, self.triangles)
        self.transfer = t = interpolation.Transfer(guide_rest, self.guide_counts, rest, self.counts,
                                                   self.triangles, hair_guides)
        self.tri_cv = np.repeat(tri, self.counts)

        self.bary = weights.per_cv(bary, self.counts)
        dominant = np.repeat(weights.dominant_slot(bary), self.counts)
        self.onehot = weights.onehot(dominant)
        ids = controls.clump_ids(self.guides, self.guide_counts)
        self.mask, ids_cv = None, None
        if ids is not None and ids[1] == UsdGeom.Tokens.uniform:
            ids_cv = ids[0][curves.offsets(self.guide_counts)[:-1]][t.guides_cv]
        elif ids is not None and ids[1] == UsdGeom.Tokens.vertex:
            lookup = weights.guide_cv_lookup(t.guide_u, self.guide_counts, t.guides_cv, t.render_u)
            ids_cv = weights.vertex_ids_at_cvs(ids[0], *lookup)
        if ids_cv is not None:
            self.mask = weights.same_clump(ids_cv, dominant)
        # Each CV's clump: its dominant guide's id (debug primvars); 0 when unauthored or constant.
        self.clump_id = (np.take_along_axis(ids_cv, dominant[None, :].astype(np.int64), axis=0)[0]
                         if ids_cv is not None else np.zeros(len(dominant), dtype=np.int64))
        self.bary_masked = self.bary if self.mask is None else self.bary * self.mask
        # Painted maps (hair:map:*), sampled once at the rest roots' UVs on the scalp.
        scalp_uv = maps.ScalpUV(render, rest_time)
        roots = rest[curves.offsets(self.counts)[:-1]]
        painted_blend = maps.at_points(render, tokens.MAP_CLUMP_BLEND, scalp_uv, roots)
        painted_break = maps.at_points(render, tokens.MAP_BREAK_DISTANCE, scalp_uv, roots, hi=None)
        painted_value = maps.at_points(self.guides, tokens.MAP_CLUMP_VALUE, scalp_uv, guide_roots)
        self.blend = controls.clump_blend(render, self.counts, painted_blend)
        self.pull = controls.clump_pull(self.guides, self.guide_counts, t.guide_u, painted_value)
        # Per-(triangle, grid sample) tables (spread, manual weights) are read at these cells.
        self.cells = weights.grid_cells(self.tri_cv, t.grid_index, t.grid_size)
        self.frac = None if t.grid_frac is None else t.grid_frac.astype(np.float32)

        self.manual = None
        multipliers = None
        if controls.ManualWeights.authored(self.guides):
            connected = io.single_target(self.guides, tokens.CONNECTIVITY, required=False) is not None
            self.manual = controls.ManualWeights(self.guides, self.guide_counts, len(self.triangles), connected)
            self.manual_grid = weights.manual_grid(self.triangles, t.guide_u, self.guide_counts, t.grid)
            if self.manual.static is not None:
                multipliers = self._multipliers(self.manual.static, 0, len(self.cells))
        self.manual_animated = self.manual is not None and self.manual.static is None
        self.breaks = controls.BreakDistances(
            render, None if painted_break is None else np.repeat(painted_break, self.counts))
        # The steps that do not change per frame, folded once.
        self.base = weights.combine(self.bary, self.onehot, self.mask, multipliers)
        self.weights = None  # when constant over frames
        if not self.manual_animated and not self.breaks.authored:
            self.weights = weights.combine(self.base, self.onehot, blend=self.blend) if self.blend is not None else self.base

        self.colliders = Colliders(render)
        self.collisions, self.collision_weight = None, None
        self.debug = None

        widths = UsdGeom.Curves(render).GetWidthsAttr().Get(Usd.TimeCode.Default())
        self.pad = 0.5 * float(np.max(widths)) if widths else 0.0

    def _multipliers(self, on_grid, s, e):
        """(3, e - s) manual multipliers of CVs s:e; on_grid (3, T, M) from manual_on_grid, or raw (T*K, 3)."""
        if on_grid.ndim == 2:
            on_grid = weights.manual_on_grid(on_grid, *self.manual_grid)
        frac = None if self.frac is None else self.frac[s:e]
        return np.stack([weights.at_cvs(on_grid[k], self.cells[s:e], frac) for k in range(3)])

    def _frame_weights(self, frame, table):
        """The weights at `frame`: a (3, N) array, or a function (s, e) -> weights of CVs s:e
        that the transfer calls chunk by chunk (on its threads, while the data is in cache)."""
        if self.weights is not None:
            return self.weights
        manual = weights.manual_on_grid(self.manual.at(frame), *self.manual_grid) if self.manual_animated else None
        distances = self.breaks.at(frame) if self.breaks.authored else None
        per_cv_distances = distances is not None and np.ndim(distances[0]) > 0  # a breakDistance map
        if distances is not None:
            per_tri = spread.triangle_spread(table[0:3].reshape(3, -1, self.transfer.grid_size), self.triangles)
            if not per_cv_distances:  # one (lo, hi) for all: the amount per (triangle, grid sample)
                amount_grid = weights.break_amount(per_tri, *distances)

        def break_amount(s, e):
            frac = None if self.frac is None else self.frac[s:e]
            if not per_cv_distances:
                return weights.at_cvs(amount_grid, self.cells[s:e], frac)
            lo, hi = distances[0][s:e], distances[1][s:e]
            on = hi > lo  # a map value 0 makes both 0: off at that hair
            amount = weights.break_amount(weights.at_cvs(per_tri, self.cells[s:e], frac), lo, np.where(on, hi, lo + 1))
            amount[~on] = 0.0
            return amount

        def chunk(s, e):
            onehot = self.onehot[:, s:e]
            w = self.base[:, s:e]
            if manual is not None:
                w = weights.combine(self.bary_masked[:, s:e], onehot, None, self._multipliers(manual, s, e))
            blend = None if self.blend is None else self.blend[s:e]
            if distances is not None:
                amount = break_amount(s, e)
                blend = amount if blend is None else weights.either(blend, amount)
            return w if blend is None else weights.combine(w, onehot, blend=blend)
        return chunk

    def frame_weights(self, frame, table):
        """(3, N) weights at `frame` given this frame's guide table (its origins give the spread)."""
        w = self._frame_weights(frame, table)
        return w(0, self.bary.shape[1]) if callable(w) else w

    def frame_range(self, stage, frames_arg):
        """The frames to resolve (io.frame_range), with the render and guides topology fixed over them."""
        frames = io.frame_range(stage, self.guides, frames_arg)
        io.fixed_counts(self.render, self.counts, (frames[0], frames[-1]))
        io.fixed_counts(self.guides, self.guide_counts, (frames[0], frames[-1]))
        return frames

    def guide_points(self, frame):
        """(Pg, 3) the guides at `frame`, in the render prim's space, pulled toward their clump curves."""
        t = Usd.TimeCode(frame)
        points = io.read_points(self.guides, t, self.guide_counts)
        points = io.apply_transform(points, io.local_to(self.guides, self.render, t))
        return pull.pull(points, *self.pull) if self.pull is not None else points

    def points(self, frame):
        """(N, 3) float32 render CV positions at `frame`; after it, `collisions` holds this frame's
        collision stats (None without colliders) and `collision_weight` (N,) the collision blend."""
        table = self.transfer.table(self.guide_points(frame))
        t = self.transfer
        points = interpolation.transfer(table, t.lookup, t.offsets, self._frame_weights(frame, table))
        self.collisions, self.collision_weight = None, None
        if self.colliders.active:
            points = self._collide(frame, table, points)
        if self.debug is not None:
            self.debug["blend"] = debug.effective_blend(self.frame_weights(frame, table), self.bary, self.onehot)
        return points

    def enable_debug(self):
        """Make points() also fill self.debug: per CV "clump_id" (N,) and, each frame, "blend" (N,)."""
        self.debug = {"clump_id": self.clump_id.astype(np.int32)}

    def _collide(self, frame, table, points):
        """Shift colliding render CVs toward their dominant guide (kernels.collision), in place.

        Detection runs on the interpolated hairs first; only hairs with a colliding CV get their
        dominant-guide carry computed and go through the resolution."""
        c, t = self.colliders, self.transfer
        collider = c.at(frame)
        self.collision_weight = np.zeros(len(points), dtype=np.float32)
        rays = collider.rays
        near = collision.near(points, self.counts, collider, c.offset)
        self.collisions = {"frame": frame, "prim": str(self.path), "hairs_near": int(near.sum()), "hairs_colliding": 0,
                           "before": 0, "after": 0, "unresolved": 0, "iterations": 0, "rays": 0}
        hits = collision.colliding(points, self.counts, collider, c.offset, near) if near.any() else near[:0]
        hairs = np.logical_or.reduceat(hits, curves.offsets(self.counts)[:-1]) if hits.any() else None
        if hairs is None:
            self.collisions["rays"] = collider.rays - rays
            return points
        cvs = np.flatnonzero(np.repeat(hairs, self.counts))
        frac = None if t.lookup.frac is None else t.lookup.frac[cvs]
        sub = interpolation.Lookup(np.ascontiguousarray(t.lookup.rows[:, cvs]), frac)
        clumped = interpolation.transfer(table, sub, np.ascontiguousarray(t.offsets[:, :, cvs]),
                                         np.ascontiguousarray(self.onehot[:, cvs]))
        fixed, weight, stats = collision.resolve(points[cvs], clumped, self.counts[hairs], t.render_u[cvs], collider,
                                                 c.offset, c.falloff, c.max_iterations)
        points[cvs] = fixed
        self.collision_weight[cvs] = weight
        self.collisions.update({k: int(v) for k, v in stats.items()})
        self.collisions["hairs_colliding"] = int(hairs.sum())
        self.collisions["rays"] = collider.rays - rays
        return points


@dataclass
class Report:
    """What a resolve wrote."""

    output: Path
    prims: list
    frames: list
    points_per_frame: int
    seconds: float
    collisions: list  # per frame and prim with colliders: {"frame", "prim", "before", "after", "unresolved", ...}
    layered: Path | None = None  # the --layer-onto root layer, when asked for


class Progress:
    """Progress of a multi-frame run on stderr: a tqdm bar on a terminal; else (a log, a pipe)
    one plain line at every tenth of the frames and at the end; nothing when not enabled.

    Use it as a context manager: leaving it, also on an error or an interrupt, ends the bar's
    line, so whatever is printed next (``usdhair: error: ...``) starts a line of its own.
    """

    def __init__(self, total, label, enabled=True, stream=None):
        self.total, self.label = max(int(total), 1), label
        self.stream = sys.stderr if stream is None else stream
        tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.bar = tqdm(total=total, desc=label, unit="frame", file=self.stream, leave=True,
                        dynamic_ncols=True) if tty else None
        self.plain = enabled and not tty
        self.start = time.perf_counter()
        self.shown = 0

    def update(self, done):
        """`done` of `total` frames are finished."""
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
        elif self.plain and (done == self.total or 10 * done // self.total > 10 * self.shown // self.total):
            self.shown = done
            self.stream.write(f"{self.label}: {done}/{self.total} frames, {time.perf_counter() - self.start:.1f} s\n")
            self.stream.flush()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def layered_root_path(output, shot_path):
    """Where --layer-onto writes its root layer: SHOTNAME_hair.usda beside the output."""
    return Path(output).absolute().parent / f"{Path(shot_path).stem}_hair.usda"


def resolve(stage_path, output, frames=None, prims=(), progress=False, debug_primvars=False, layer_onto=None,
            stats=None, prepared=None):
    """Resolve render hairs and write the output layer.

    stage_path: the shot; output: the layer to write (.usdc by default); frames: (start, end)
    inclusive, default the stage's start-end time codes; prims: render prim paths, default
    every BasisCurves with HairInterpolationAPI; progress: draw a bar on stderr;
    debug_primvars: also write, per render CV, the effective clump blend, the dominant guide's
    clump id, an indexed displayColor showing both, and (with colliders) the collision blend;
    layer_onto: a shot layer: also write, beside the output, SHOTNAME_hair.usda sublayering
    the output above that shot (Report.layered), never over the shot itself; stats: also
    write the per-frame collision counts as JSON to this file; prepared: (stage,
    [PrimResolver]) of stage_path's prims from an earlier call, to skip the setup (frames
    depend on nothing else; usdhair.farm's workers keep it between chunks).
    Every path written is checked (paths.plan_outputs) before any frame is computed.
    Returns a Report. Raises UsdHairError on bad input; the output path is then untouched.
    """
    began = time.perf_counter()
    stage = io.open_stage(stage_path) if prepared is None else prepared[0]
    shot = io.open_stage(layer_onto) if layer_onto is not None else None
    planned = paths.plan_outputs(
        [stage, shot], {"output layer": output, "--stats file": stats,
                        "--layer-onto root": None if shot is None else layered_root_path(output, layer_onto)},
        files=("--stats file",))
    output, stats, layered = (planned.get(k) for k in ("output layer", "--stats file", "--layer-onto root"))
    resolvers = [PrimResolver(p) for p in io.render_prims(stage, prims)] if prepared is None else prepared[1]
    frame_list = resolvers[0].frame_range(stage, frames)
    for r in resolvers[1:]:
        r.frame_range(stage, (frame_list[0], frame_list[-1]))
    if debug_primvars:
        for r in resolvers:
            r.enable_debug()
    collisions = []
    with OutputLayer(output, stage, frame_list, [r.path for r in resolvers]) as out, \
            Progress(len(frame_list), f"resolving {len(resolvers)} prim(s)", progress) as bar:
        for i, frame in enumerate(frame_list):
            for r in resolvers:
                out.write(r.path, frame, r.points(frame), r.pad)
                if r.collisions is not None:
                    collisions.append(r.collisions)
                if debug_primvars:
                    out.write_debug(r.path, frame, r.debug["clump_id"], r.debug["blend"], r.collision_weight)
            out.save()
            bar.update(i + 1)
    if shot is not None:
        write_layered_root(layered, out.path, shot)
    if stats is not None:
        paths.write_text(stats, json.dumps({"output": str(out.path), "frames": frame_list, "collisions": collisions},
                                           indent=1) + "\n", "--stats file")
    return Report(out.path, [str(r.path) for r in resolvers], frame_list,
                  sum(int(r.counts.sum()) for r in resolvers), time.perf_counter() - began, collisions, layered)
