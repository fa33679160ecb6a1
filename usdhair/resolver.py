"""Resolve: from a shot stage to the render hair points of every frame.

Connectivity and binding are computed once per render prim, at rest, and the frame
engine (kernels.engine) is prepared from them; each frame the resolver reads the guides
and the animated controls, the engine computes the render points (guide table, then the
weight pipeline, transfer and extent in one compiled pass) straight into the output
layer's buffer, and the resolver writes them.
"""

import ctypes
import functools
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom

from . import paths
from . import stage as io
from . import tokens
from .errors import UsdHairError
from . import controls
from . import maps
from .colliders import Colliders
from .motion import Motion, code
from .kernels import (binding, collision, connectivity, curves, debug, engine, geometry, interpolation, pull, skin,
                      temporal, weights)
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
    authored = authored_binding(render, counts, tokens.BINDING_GUIDES, tokens.BINDING_WEIGHTS, len(guide_roots),
                                "guide") if use_authored else None
    if authored is None:
        hair_guides, bary = binding.bind(np.asarray(rest[curves.offsets(counts)[:-1]], dtype=np.float64), guide_roots,
                                         triangles)
    else:
        hair_guides, bary = authored
    path = render.GetPath()
    tri, order = binding.triangle_of(hair_guides, triangles)
    if (tri < 0).any():
        raise UsdHairError(f"{path}.{tokens.BINDING_GUIDES}: hair {int(np.argmax(tri < 0))} is bound to guides that "
                           "form no connectivity triangle; rebind with usdhair bind, or remove the binding")
    rows = np.arange(len(tri))[:, None]
    return (np.asarray(hair_guides)[rows, order].astype(np.int32), np.asarray(bary)[rows, order].astype(np.float32),
            tri)


def authored_binding(render, counts, index_name, weights_name, targets, what):
    """A binding authored as a pair of uniform primvars (three indices and three weights per hair), checked:
    -> (index (H, 3) int64, weights (H, 3) float64), or None when neither is authored. targets: how many
    there are to index (`what`s)."""
    path = render.GetPath()
    sizes = {UsdGeom.Tokens.uniform: len(counts)}
    i = io.read_primvar(render, index_name, sizes, np.int64)
    w = io.read_primvar(render, weights_name, sizes, np.float64)
    if i is None and w is None:
        return None
    if i is None or w is None:
        missing = weights_name if w is None else index_name
        raise UsdHairError(f"{path}.{missing}: not authored; author both {index_name} and {weights_name} or neither")
    index, weights = i[0].reshape(-1, 3), w[0].reshape(-1, 3)
    if index.min() < 0 or index.max() >= targets:
        raise UsdHairError(f"{path}.{index_name}: {what} index out of range [0, {targets})")
    if (weights < 0).any() or not np.allclose(weights.sum(axis=1), 1.0, atol=1e-4):
        raise UsdHairError(f"{path}.{weights_name}: weights must be non-negative and sum to 1")
    return index, weights


def scalp_binding_of(prim, counts, roots, vertices, triangles, use_authored=True):
    """Each root's point of the (animated) scalp, for a render prim's or a guides prim's curves: the
    authored primvars:hair:binding:scalp* (checked, unless use_authored is False), else bound here from
    the rest roots (kernels.skin.bind).

    roots (H, 3) the rest roots, vertices (V, 3) and triangles (T, 3) the scalp at rest
    -> (corners (H, 3) int32 scalp vertex indices, bary (H, 3) float32)."""
    authored = authored_binding(prim, counts, tokens.BINDING_SCALP_VERTICES, tokens.BINDING_SCALP_WEIGHTS,
                                len(vertices), "scalp vertex") if use_authored else None
    if authored is None:
        return skin.bind(roots, vertices, triangles)
    return authored[0].astype(np.int32), authored[1].astype(np.float32)


def skin_of(render, counts, roots, first, guides, guide_counts, guide_roots, transfer, bary):
    """(the animated hair:scalp prim, its kernels.skin.Skin), or (None, None) when the scalp is not animated.
    roots, first (H, 3): the rest roots and first segments; the guides prim, its counts and rest roots."""
    scalp = io.animated_scalp(render)
    if scalp is None:
        return None, None
    vertices, triangles, _ = io.read_scalp(render, render, io.guides_rest_time(scalp))
    corners, scalp_bary = scalp_binding_of(render, counts, roots, vertices, triangles)
    guide_corners, guide_bary = scalp_binding_of(guides, guide_counts, guide_roots, vertices, triangles)
    return scalp, skin.Skin(vertices, triangles, corners, scalp_bary, roots, first, guide_corners, guide_bary,
                            transfer.rest_frames.frames[:, 0], transfer.hair_guides, bary)


def release_freed_memory():
    """Return the heap pages freed by setup's temporaries to the OS (glibc malloc_trim; a no-op elsewhere).

    glibc serves arrays below its (growing, up to 32 MB) mmap threshold from the heap and keeps the
    pages after they are freed: without this the setup's per-CV temporaries stay in the peak RSS."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class PrimResolver:
    """Everything one render prim needs per frame, prepared at rest."""

    def __init__(self, render):
        self.render = render
        self.path = render.GetPath()
        self.counts = io.read_counts(render)
        rest = io.read_points(render, Usd.TimeCode.Default(), self.counts, "rest points (the groom)", np.float32)
        self.guides = io.guides_of(render)
        self.guide_counts = io.read_counts(self.guides)
        guide_rest, rest_time = guides_rest_in(self.guides, render, self.guide_counts)
        # What the rest precompute starts from: chunks of one resolve agree on it (farm.stitch checks).
        self.fingerprint = hashlib.sha1(b"".join(np.ascontiguousarray(a).tobytes() for a in (
            self.counts, rest, self.guide_counts, guide_rest))).hexdigest()[:16]
        guide_roots = guide_rest[curves.offsets(self.guide_counts)[:-1]]
        self.triangles = connectivity_of(self.guides, guide_roots, render, rest_time)
        hair_guides, bary, tri = binding_of(render, self.counts, rest, guide_roots, self.triangles)
        self.transfer = t = interpolation.Transfer(guide_rest, self.guide_counts, rest, self.counts,
                                                   self.triangles, hair_guides)
        starts = curves.offsets(self.counts)[:-1]
        roots = rest[starts].astype(np.float64)
        first = rest[starts + (self.counts > 1)] - roots  # (0 for a one-CV hair)
        del rest  # the groom: only its roots and first segments from here on
        self.scalp, self.skin = skin_of(render, self.counts, roots, first, self.guides, self.guide_counts,
                                        guide_roots, t, bary)
        del first
        self._tri, self._bary_hair = tri.astype(np.int32), bary  # per hair; per CV on demand (tri_cv, bary)
        dominant = np.repeat(weights.dominant_slot(bary), self.counts)
        ids, per_hair = self._clump_ids()
        mask_hair = weights.same_clump(ids.T, weights.dominant_slot(bary)).T if per_hair else None
        mask = None if per_hair or ids is None else weights.same_clump(ids, dominant)
        del ids
        # Painted maps (hair:map:*), sampled once at the rest roots' UVs on the scalp.
        scalp_uv = maps.ScalpUV(render, rest_time)
        painted_blend = maps.at_points(render, tokens.MAP_CLUMP_BLEND, scalp_uv, roots)
        painted_break = maps.at_points(render, tokens.MAP_BREAK_DISTANCE, scalp_uv, roots, hi=None)
        painted_value = maps.at_points(self.guides, tokens.MAP_CLUMP_VALUE, scalp_uv, guide_roots)
        self.blend = controls.clump_blend(render, self.counts, painted_blend)
        self.pull = controls.clump_pull(self.guides, self.guide_counts, t.guide_u, painted_value)

        self.manual, manual_grid, multipliers = None, None, None
        if controls.ManualWeights.authored(self.guides):
            connected = io.single_target(self.guides, tokens.CONNECTIVITY, required=False) is not None
            self.manual = controls.ManualWeights(self.guides, self.guide_counts, len(self.triangles), connected)
            manual_grid = weights.manual_grid(self.triangles, t.guide_u, self.guide_counts, t.grid)
            if self.manual.static is not None:  # per (triangle, grid sample), then at the CVs
                on_grid = weights.manual_on_grid(self.manual.static, *manual_grid)
                cells = weights.grid_cells(self.tri_cv, t.grid_index, t.grid_size)
                frac = None if t.grid_frac is None else t.grid_frac.astype(np.float32)
                multipliers = np.stack([weights.at_cvs(on_grid[k], cells, frac) for k in range(3)])
                manual_grid = None
        self.manual_animated = manual_grid is not None
        self.breaks = controls.BreakDistances(
            render, None if painted_break is None else np.repeat(painted_break, self.counts))
        release_freed_memory()  # the setup temporaries, before the engine's per-CV arrays
        folded = mask is None and multipliers is None and manual_grid is None
        if folded:  # bary x (per-hair) clump mask, renormalized, is per hair: fold it, and keep it per hair
            on_hair = bary if mask_hair is None else weights.combine(bary.T, weights.dominant_slot(bary), mask_hair.T).T
            bary_cv = np.ascontiguousarray(on_hair.T, dtype=np.float32)  # (3, H): the engine goes per CV if it must
        else:
            bary_cv = weights.per_cv(bary, self.counts)
            if mask_hair is not None:
                mask = weights.per_cv(mask_hair, self.counts)
        self.engine = e = engine.Engine(t, bary_cv, dominant, self.triangles, self._tri, mask, multipliers,
                                        self.blend, manual_grid, folded=folded)
        del bary_cv, dominant, mask, mask_hair, multipliers
        if not self.manual_animated and not self.breaks.authored:
            e.set_constant()
        self.weights, self.extent = None, None  # after points(frame): this frame's (3, N) weights, (2, 3) bounds

        self.colliders = Colliders(render)
        self.collisions, self.collision_weight = None, None
        self._moved = False  # whether this frame's collision pass moved CVs
        self.debug = None

        widths = UsdGeom.Curves(render).GetWidthsAttr().Get(Usd.TimeCode.Default())
        self.pad = 0.5 * float(np.max(widths)) if widths else 0.0
        release_freed_memory()  # and the engine's own setup temporaries

    @property
    def base(self):
        """(3, N) float32 bary x clump mask x static manual weights, renormalized (made on demand)."""
        return self.engine.base

    @property
    def tri_cv(self):
        """(N,) int32 each CV's bound triangle (made on demand)."""
        return np.repeat(self._tri, self.counts)

    @functools.cached_property
    def bary(self):
        """(3, N) float32 each CV's barycentric weights (made on first use: collision and debug need it)."""
        return weights.per_cv(self._bary_hair, self.counts)

    @functools.cached_property
    def _slots(self):
        """(H, 3) int64 each hair's guide slots by barycentric weight, dominant first (the collision pass's ranks)."""
        return np.argsort(-self._bary_hair, axis=1, kind="stable")

    @property
    def onehot(self):
        """(3, N) float32 1 at each CV's dominant slot (made on demand)."""
        return self.engine.onehot

    def _clump_ids(self):
        """The clump id of each slot's guide: ((H, 3) int32 per hair, True) for uniform hair:clump:id,
        ((3, N) int32 per CV, False) for vertex ones, (None, False) without."""
        t = self.transfer
        ids = controls.clump_ids(self.guides, self.guide_counts)
        if ids is not None and ids[1] == UsdGeom.Tokens.uniform:  # USD int[]: int32 holds every id
            return ids[0].astype(np.int32)[curves.offsets(self.guide_counts)[:-1]][t.hair_guides], True
        if ids is not None and ids[1] == UsdGeom.Tokens.vertex:
            lookup = weights.guide_cv_lookup(t.guide_u, self.guide_counts, t.guides_cv, t.render_u)
            return weights.vertex_ids_at_cvs(ids[0], *lookup).astype(np.int32), False
        return None, False

    def _clump_id(self):
        """(N,) int32 each CV's clump: its dominant guide's id (debug primvars); 0 when unauthored or constant."""
        ids, per_hair = self._clump_ids()
        if ids is None:
            return np.zeros(self.engine.N, dtype=np.int32)
        if per_hair:
            dom = weights.dominant_slot(self._bary_hair).astype(np.int64)
            return np.repeat(ids[np.arange(len(ids)), dom], self.counts)
        return np.take_along_axis(ids, self.engine.dominant[None, :].astype(np.int64), axis=0)[0]

    def _controls(self, frame):
        """This frame's animated hair:weights (or None) and break distances (or None) for the engine."""
        manual = self.manual.at(frame) if self.manual_animated else None
        distances = self.breaks.at(frame) if self.breaks.authored else None
        return manual, distances

    def frame_weights(self, frame, table):
        """(3, N) weights at `frame` given this frame's guide table (its origins give the spread)."""
        return self.engine.weights_at(table, *self._controls(frame))

    def frame_range(self, stage, frames_arg):
        """The frames to resolve (io.frame_range), with the render and guides topology fixed over them."""
        frames = io.frame_range(stage, self.guides, frames_arg)
        io.fixed_counts(self.render, self.counts, (frames[0], frames[-1]))
        io.fixed_counts(self.guides, self.guide_counts, (frames[0], frames[-1]))
        return frames

    def guide_points(self, frame):
        """(Pg, 3) the guides at `frame`, in the render prim's space, pulled toward their clump curves."""
        return self._guides_at(frame)[0]

    def _guides_at(self, frame):
        """(pulled (Pg, 3), unpulled (Pg, 3) or None without a pull): the guides at `frame` in the render
        prim's space; the engine carries the frames along the unpulled ones."""
        t = Usd.TimeCode(frame)
        points = io.read_points(self.guides, t, self.guide_counts)
        points = io.apply_transform(points, io.local_to(self.guides, self.render, t))
        return (pull.pull(points, *self.pull), points) if self.pull is not None else (points, None)

    def points(self, frame, out=None):
        """(N, 3) float32 render CV positions at `frame` (into out (N, 3) float32 when given); after
        it, `extent` holds their bounds (2, 3), `weights` the pipeline's (3, N) weights when debug
        needs them (overwritten next frame), `collisions` this frame's collision stats (None
        without colliders) and `collision_weight` (N,) the collision blend. With an animated hair:scalp
        the guides' root frames come from the skin and the render roots are put on it (kernels.skin),
        before the collision pass."""
        e = self.engine
        keep = self.debug is not None
        pulled, unpulled = self._guides_at(frame)
        guide_frames = None
        if self.skin is not None:  # the skin this frame: the guides' root frames, the render roots
            scalp = io.scalp_points(self.scalp, self.render, Usd.TimeCode(frame), self.skin.n_vertices)
            normals = skin.vertex_normals(scalp, self.skin.triangles)
            raw = pulled if unpulled is None else unpulled
            i = self.transfer.guide_roots_index
            guide_frames = self.skin.guide_frames(scalp, normals, geometry.normalize(raw[i + 1] - raw[i]))
        points = e.evaluate(pulled, *self._controls(frame), out=out, keep_weights=keep, frame_points=unpulled,
                            root_frames=guide_frames)
        self.weights, self.extent = (e.weights if keep else None), e.extent
        if self.skin is not None:
            self.skin.attach(points, self.counts, self.transfer.render_u, scalp, normals,
                             self.skin.deformation(scalp), guide_frames)
            if not self.colliders.active:  # (else after the collision pass)
                self.extent = engine.bounds(points)
        self.collisions, self.collision_weight = None, None
        if self.colliders.active:
            points = self._collide(frame, e.table, points)
            if self._moved or self.skin is not None:  # the pass moved CVs, or the skin did
                self.extent = engine.bounds(points)
        if self.debug is not None:
            self.debug["blend"] = debug.effective_blend(e.weights, self.bary, self.onehot)
        return points

    def enable_debug(self):
        """Make points() also fill self.debug: per CV "clump_id" (N,) and, each frame, "blend" (N,)."""
        self.debug = {"clump_id": self._clump_id().astype(np.int32)}

    def _collide(self, frame, table, points):
        """Move colliding render CVs out of the colliders (kernels.collision), in place.

        The kernel's first test picks the hairs that may need a fix; it asks for carries by a hair's
        guides (dominant first) on the CVs of those alone."""
        c, t = self.colliders, self.transfer
        collider = c.at(frame)
        self.collision_weight = np.zeros(len(points), dtype=np.float32)
        starts = curves.offsets(self.counts)

        def carry(rank, rows):
            return interpolation.carry_rows(table, t.lookup, t.offsets, starts, self._slots, rank, rows)

        stats = collision.resolve_into(points, self.collision_weight, carry, self.counts, t.render_u, collider,
                                       c.offset, c.band, c.falloff, c.max_iterations)
        self.collisions = {"frame": frame, "prim": str(self.path), **{k: int(v) for k, v in stats.items()}}
        self._moved = any(stats[k] for k in ("dominant", "other_guides", "surface"))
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
    samples: int = 0  # time samples written per prim (the frames, or with a shutter the frames' subframe samples)
    warnings: list = field(default_factory=list)  # one line each, e.g. shutter times outside the guides' samples
    setup: float = 0.0      # seconds before the first frame (stage open, binding, rest precompute), compiling excluded
    compiling: float = 0.0  # seconds numba spent compiling kernels in this run (0 when all came from its cache)

    @property
    def per_frame(self):
        """Seconds a frame, without the setup and the compiling."""
        return max(self.seconds - self.setup - self.compiling, 0.0) / max(len(self.frames), 1)


class CompileTimer:
    """Seconds numba spends compiling kernels while installed (numba's "numba:compile" event, which
    fires only when a kernel is compiled, not when it is loaded from the cache)."""

    def __init__(self):
        from numba.core import event

        self._event, self._listener = event, event.TimingListener()

    @property
    def seconds(self):
        return self._listener.duration if self._listener.done else 0.0

    def __enter__(self):
        self._event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc):
        self._event.unregister("numba:compile", self._listener)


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
        if tty:
            from tqdm import tqdm  # here: a log or a pipe never draws a bar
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


def identity(stage, resolvers):
    """What names the resolve a layer came from (output.IDENTITY's keys): the shot's root layer,
    the render points and a fingerprint of the rest pose the precompute read."""
    root = stage.GetRootLayer()
    return {"shot": str(Path(root.realPath).resolve()) if root.realPath else root.identifier,
            "points": sum(int(r.counts.sum()) for r in resolvers),
            "rest": hashlib.sha1(" ".join(f"{r.path}={r.fingerprint}" for r in resolvers).encode()).hexdigest()[:16]}


def layered_root_path(output, shot_path):
    """Where --layer-onto writes its root layer: SHOTNAME_hair.usda beside the output."""
    return Path(output).absolute().parent / f"{Path(shot_path).stem}_hair.usda"


def resolve(stage_path, output, frames=None, prims=(), progress=False, debug_primvars=False, layer_onto=None,
            stats=None, prepared=None, shutter=None, motion_samples=None, velocities=False):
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
    shutter: (open, close) in frames relative to each frame: also write N = motion_samples
    (default 2) samples evenly spread from f+open to f+close; velocities: also write
    `velocities` at every written sample (usdhair.motion: the times and the step).
    Every path written is checked (paths.plan_outputs) before any frame is computed.
    Returns a Report. Raises UsdHairError on bad input; the output path is then untouched.
    """
    motion = Motion.of(shutter, motion_samples, velocities)  # a bad setting is refused before anything is read
    with CompileTimer() as compiling:
        return _resolve(stage_path, output, frames, prims, progress, debug_primvars, layer_onto, stats, prepared,
                        motion, compiling)


def _resolve(stage_path, output, frames, prims, progress, debug_primvars, layer_onto, stats, prepared, motion,
             compiling):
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
    warnings = held_beyond(resolvers, motion.span(frame_list))
    step = motion.step if motion.velocities else None
    per_second = motion.per_second(stage.GetTimeCodesPerSecond()) if step is not None else None
    kept = {r.path: {} for r in resolvers}  # with velocities: time -> sample, while a velocity needs its points
    collisions, n_written = [], 0
    setup, setup_compiling = time.perf_counter() - began, compiling.seconds
    with OutputLayer(output, stage, frame_list, [r.path for r in resolvers], identity(stage, resolvers),
                     motion) as out, \
            Progress(len(frame_list), f"resolving {len(resolvers)} prim(s)", progress) as bar:
        for t, shown in motion.schedule(frame_list):
            at = code(t)
            n_written += shown
            for r in resolvers:  # the points are computed straight into a new Vt array's storage
                buffer = out.points_buffer(r.engine.N) if shown else np.empty((r.engine.N, 3), np.float32)
                sample = (at, r.points(at, buffer), None, None, None)
                if shown:
                    sample = (at, sample[1], r.extent.copy(), r.debug["blend"] if debug_primvars else None,
                              r.collision_weight)
                    if r.collisions is not None:
                        collisions.append(r.collisions)
                if step is None:
                    _write(out, r, sample)
                    continue
                keep = kept[r.path]
                keep[t] = sample
                if motion.is_written(t - step, frame_list):  # its velocity: the points step before it are kept
                    v = out.points_buffer(r.engine.N)
                    temporal.central_difference(sample[1], keep[t - 2 * step][1], per_second, v)
                    out.write_velocities(r.path, code(t - step), v)
                for x in [x for x in keep if x + 2 * step <= t]:  # no velocity needs it any more
                    _write(out, r, keep.pop(x))
            out.save()
            bar.update(min(len(frame_list), max(0, math.floor(t - motion.offsets[-1]) - frame_list[0] + 1)))
        for r in resolvers:
            for x in sorted(kept[r.path]):
                _write(out, r, kept[r.path].pop(x))
    if shot is not None:
        write_layered_root(layered, out.path, shot)
    if stats is not None:
        paths.write_text(stats, json.dumps({"output": str(out.path), "frames": frame_list, "collisions": collisions},
                                           indent=1) + "\n", "--stats file")
    return Report(out.path, [str(r.path) for r in resolvers], frame_list,
                  sum(int(r.counts.sum()) for r in resolvers), time.perf_counter() - began, collisions, layered,
                  n_written, warnings, setup - setup_compiling, compiling.seconds)


def _write(out, r, sample):
    """One computed sample (time, points, extent, debug blend, collision weight) into the output; an
    evaluation only velocities needed (extent None) is not written."""
    at, points, extent, blend, collision_weight = sample
    if extent is None:
        return
    out.write(r.path, at, points, r.pad, extent)
    if blend is not None:
        out.write_debug(r.path, at, r.debug["clump_id"], blend, collision_weight)


def held_beyond(resolvers, times):
    """Warnings for the (earliest, latest) exact times computed that lie outside a prim's guide animation,
    where USD holds the guides still."""
    found = []
    for r in resolvers:
        samples = io.points_sample_range(r.guides)
        if samples is None:
            continue
        out = [t for t in (times[0], times[-1]) if not samples[0] <= t <= samples[1]]
        if out:
            found.append(f"{r.guides.GetPath()}.points: time(s) {', '.join(f'{float(t):g}' for t in out)} of the "
                         f"shutter or its velocities lie outside the guides' time samples {samples[0]:g}-"
                         f"{samples[1]:g}; USD holds the guides still there, so the blur flattens at that end "
                         "(give the simulation a frame of handles)")
    return found
