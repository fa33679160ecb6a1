"""Resolve: from a shot stage to the render hair points of every frame.

Connectivity and binding are computed once per render prim, at rest; each frame
then builds the guide table (origins and frames along the guides), runs the
weight pipeline and transfers the guides' motion to the render CVs.
"""

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom

from . import stage as io
from . import tokens
from .errors import UsdHairError
from .kernels import binding, connectivity, curves, interpolation, weights
from .output import OutputLayer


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
        hair_guides, bary = self._binding(rest[curves.offsets(self.counts)[:-1]], guide_roots)
        self.transfer = interpolation.Transfer(guide_rest, self.guide_counts, rest, self.counts,
                                               self.triangles, hair_guides)

        dominant = np.repeat(weights.dominant_slot(bary), self.counts)
        mask = self._clump_mask(dominant)
        blend = self._clump_blend()
        self.weights = weights.combine(weights.per_cv(bary, self.counts), dominant, mask, blend)

        widths = UsdGeom.Curves(render).GetWidthsAttr().Get(Usd.TimeCode.Default())
        self.pad = 0.5 * float(np.max(widths)) if widths else 0.0

    def _binding(self, roots, guide_roots):
        sizes = {UsdGeom.Tokens.uniform: len(self.counts)}
        g = io.read_primvar(self.render, tokens.BINDING_GUIDES, sizes, np.int64)
        w = io.read_primvar(self.render, tokens.BINDING_WEIGHTS, sizes, np.float64)
        if g is None and w is None:
            return binding.bind(roots, guide_roots, self.triangles)
        if g is None or w is None:
            missing = tokens.BINDING_WEIGHTS if w is None else tokens.BINDING_GUIDES
            raise UsdHairError(f"{self.path}.{missing}: not authored; author both binding primvars or neither")
        g, w = g[0].reshape(-1, 3), w[0].reshape(-1, 3)
        if g.min() < 0 or g.max() >= len(guide_roots):
            raise UsdHairError(f"{self.path}.{tokens.BINDING_GUIDES}: guide index out of range [0, {len(guide_roots)})")
        if (w < 0).any() or not np.allclose(w.sum(axis=1), 1.0, atol=1e-4):
            raise UsdHairError(f"{self.path}.{tokens.BINDING_WEIGHTS}: weights must be non-negative and sum to 1")
        return g.astype(np.int32), w.astype(np.float32)

    def _clump_mask(self, dominant):
        found = io.read_primvar(self.guides, tokens.CLUMP_ID, io.curve_sizes(self.guide_counts), np.int64)
        if found is None or found[1] == UsdGeom.Tokens.constant:
            return None
        ids, interp = found
        t = self.transfer
        if interp == UsdGeom.Tokens.uniform:
            ids_cv = ids[t.guides_cv]
        else:
            ids_cv = weights.vertex_ids_at_cvs(ids, t.guide_u, self.guide_counts, t.guides_cv, t.render_u)
        return weights.same_clump(ids_cv, dominant)

    def _clump_blend(self):
        found = io.read_primvar(self.render, tokens.CLUMP_BLEND, io.curve_sizes(self.counts), np.float32)
        if found is None:
            return None
        values, interp = found
        if interp == UsdGeom.Tokens.constant:
            return np.full(int(self.counts.sum()), values[0], dtype=np.float32)
        return np.repeat(values, self.counts) if interp == UsdGeom.Tokens.uniform else values

    def frame_range(self, stage, frames_arg):
        return io.frame_range(stage, self.guides, frames_arg)

    def guide_points(self, frame):
        """(Pg, 3) the guides at `frame`, in the render prim's space."""
        t = Usd.TimeCode(frame)
        points = io.read_points(self.guides, t, self.guide_counts)
        return io.apply_transform(points, io.local_to(self.guides, self.render, t))

    def points(self, frame):
        """(N, 3) float32 render CV positions at `frame`."""
        return self.transfer.points(self.guide_points(frame), self.weights)


@dataclass
class Report:
    """What a resolve wrote."""

    output: Path
    prims: list
    frames: list
    points_per_frame: int
    seconds: float


class Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total, label, enabled=True, width=30):
        self.total, self.label, self.enabled, self.width = total, label, enabled, width
        self.start = time.perf_counter()

    def update(self, done):
        if not self.enabled:
            return
        filled = int(self.width * done / max(self.total, 1))
        elapsed = time.perf_counter() - self.start
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {done}/{self.total} "
                         f"frames {elapsed:.1f}s")
        if done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def resolve(stage_path, output, frames=None, prims=(), progress=False):
    """Resolve render hairs and write the output layer.

    stage_path: the shot; output: the layer to write (.usdc by default); frames: (start, end)
    inclusive, default the stage's start-end time codes; prims: render prim paths, default
    every BasisCurves with HairInterpolationAPI; progress: draw a bar on stderr.
    Returns a Report. Raises UsdHairError on bad input; the output path is then untouched.
    """
    began = time.perf_counter()
    stage = io.open_stage(stage_path)
    resolvers = [PrimResolver(p) for p in io.render_prims(stage, prims)]
    frame_list = resolvers[0].frame_range(stage, frames)
    for r in resolvers[1:]:
        r.frame_range(stage, (frame_list[0], frame_list[-1]))
    bar = Progress(len(frame_list), f"resolving {len(resolvers)} prim(s)", progress)
    with OutputLayer(output, stage, frame_list, [r.path for r in resolvers]) as out:
        for i, frame in enumerate(frame_list):
            for r in resolvers:
                out.write(r.path, frame, r.points(frame), r.pad)
            out.save()
            bar.update(i + 1)
    return Report(out.path, [str(r.path) for r in resolvers], frame_list,
                  sum(int(r.counts.sum()) for r in resolvers), time.perf_counter() - began)
