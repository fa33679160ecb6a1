"""USD edge: the interpolation controls read from the schema and checked.

Each reader returns arrays for the kernels (or None when the control is off) and raises
UsdHairError naming the prim and property for bad values.
"""

import numpy as np
from pxr import Usd, UsdGeom

from . import stage as io
from . import tokens
from .errors import UsdHairError
from .kernels import pull


def _where(prim, prop):
    return f"{prim.GetPath()}.{prop}"


def per_cv(values, interp, counts):
    """A curves primvar (constant, uniform or vertex) expanded to one value per CV."""
    if interp == UsdGeom.Tokens.constant:
        return np.full(int(counts.sum()), values[0], dtype=values.dtype)
    return np.repeat(values, counts) if interp == UsdGeom.Tokens.uniform else values


def clump_ids(guides, counts):
    """(primvars:hair:clumpId per guide CV (Pg,) int64, interpolation), or None when unauthored."""
    found = io.read_primvar(guides, tokens.CLUMP_ID, io.curve_sizes(counts), np.int64)
    if found is None:
        return None
    return per_cv(found[0], found[1], counts), found[1]


def clump_blend(render, counts, painted=None):
    """primvars:hair:clumpBlend per render CV (N,) float32 in [0, 1], or None when unauthored.

    painted (H,) in [0, 1]: hair:map:clumpBlend at each hair's root, multiplying the blend; with
    clumpBlend unauthored the map is the blend."""
    found = io.read_primvar(render, tokens.CLUMP_BLEND, io.curve_sizes(counts), np.float32)
    if found is None:
        return None if painted is None else np.repeat(np.asarray(painted, dtype=np.float32), counts)
    if (found[0] < 0).any() or (found[0] > 1).any():
        raise UsdHairError(f"{_where(render, tokens.CLUMP_BLEND)}: values must lie in [0, 1]")
    blend = per_cv(found[0], found[1], counts)
    if painted is not None:
        blend = blend * np.repeat(np.asarray(painted, dtype=np.float32), counts)
    return blend


def clump_pull(guides, counts, guide_u, painted=None):
    """The art-directed clump pull as (cvs, i0, t, amount) for kernels.pull.pull, or None when off.

    painted (G,) in [0, 1]: hair:map:clumpValue at each guide's root, multiplying clumpValue; with
    clumpValue unauthored the map is the value."""
    attr = guides.GetAttribute(tokens.CLUMP_CURVES)
    curves_ = attr.Get() if attr and attr.HasAuthoredValue() else None
    if curves_ is None or len(curves_) == 0:
        return None
    curves_ = np.asarray(curves_, dtype=np.int64)
    G = len(counts)
    where = _where(guides, tokens.CLUMP_CURVES)
    if curves_.min() < 0 or curves_.max() >= G:
        raise UsdHairError(f"{where}: index {int(curves_[(curves_ < 0) | (curves_ >= G)][0])} is not a guide "
                           f"(there are {G}, indices 0..{G - 1})")
    if len(np.unique(curves_)) != len(curves_):
        raise UsdHairError(f"{where}: lists a guide twice")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ids = clump_ids(guides, counts)
    id_cv = ids[0] if ids is not None else np.zeros(int(counts.sum()), dtype=np.int64)
    curve_ids = id_cv[starts[curves_]]  # a clump curve's id is the id at its root
    guide_of_cv = np.repeat(np.arange(G), counts)
    is_curve = np.zeros(G, bool)
    is_curve[curves_] = True
    for c, i in zip(curves_, curve_ids):
        if (curve_ids == i).sum() > 1:
            raise UsdHairError(f"{where}: guides {', '.join(str(int(x)) for x in curves_[curve_ids == i])} are all "
                               f"clump curves of clump id {int(i)}; keep one clump curve per id")
        if not ((id_cv == i) & ~is_curve[guide_of_cv]).any():
            raise UsdHairError(f"{where}: clump curve {int(c)} has clump id {int(i)}, which no other guide shares; "
                               f"author {tokens.CLUMP_ID} so guides join its clump")
    order = np.argsort(curve_ids)
    pos = np.clip(np.searchsorted(curve_ids[order], id_cv), 0, len(order) - 1)
    target = np.where(curve_ids[order][pos] == id_cv, curves_[order][pos], -1)
    target[is_curve[guide_of_cv]] = -1

    value = io.read_primvar(guides, tokens.CLUMP_VALUE, io.curve_sizes(counts), np.float64)
    if value is None and painted is None:
        return None  # fallback clumpValue 0: no pull
    if value is None:
        value = np.ones(int(counts.sum()))
    else:
        value = per_cv(value[0], value[1], counts)
        if (value < 0).any() or (value > 1).any():
            raise UsdHairError(f"{_where(guides, tokens.CLUMP_VALUE)}: values must lie in [0, 1]")
    if painted is not None:
        value = value * np.repeat(np.asarray(painted, dtype=np.float64), counts)
    sizes = io.curve_sizes(counts)
    sizes.pop(UsdGeom.Tokens.vertex)
    falloff = io.read_primvar(guides, tokens.CLUMP_FALLOFF, sizes, np.float64)
    falloff = per_cv(falloff[0], falloff[1], counts) if falloff is not None else np.ones(len(value))
    if (falloff < 0).any():
        raise UsdHairError(f"{_where(guides, tokens.CLUMP_FALLOFF)}: values must be >= 0")
    cvs, i0, t = pull.targets(target, guide_u, counts)
    return cvs, i0, t, pull.amounts(value[cvs], falloff[cvs], guide_u[cvs])


class ManualWeights:
    """hair:weights on the guides: `.static` (T*K, 3) when not animated, else `.at(frame)`."""

    def __init__(self, guides, counts, n_triangles, connectivity_authored):
        self.attr = guides.GetAttribute(tokens.WEIGHTS)
        self.where = _where(guides, tokens.WEIGHTS)
        self.guide_cvs = int(counts[0])
        self.size = n_triangles * self.guide_cvs
        if not connectivity_authored:
            raise UsdHairError(f"{self.where}: manual weights need a stable triangulation; author "
                               f"{tokens.CONNECTIVITY} first (usdhair connect)")
        if (counts != counts[0]).any():
            raise UsdHairError(f"{self.where}: manual weights need every guide to have the same CV count")
        self.static = None if self.attr.GetNumTimeSamples() > 0 else self.at(Usd.TimeCode.Default())

    @staticmethod
    def authored(guides):
        attr = guides.GetAttribute(tokens.WEIGHTS)
        return bool(attr) and attr.HasAuthoredValue()

    def at(self, time):
        value = self.attr.Get(time)
        w = np.asarray(value if value is not None else [], dtype=np.float32).reshape(-1, 3)
        if len(w) != self.size:
            raise UsdHairError(f"{self.where}: {len(w)} triples but triangles x guide CVs = {self.size // self.guide_cvs}"
                               f" x {self.guide_cvs} = {self.size}; one triple per (triangle, guide CV)")
        if not np.isfinite(w).all() or (w < 0).any():
            raise UsdHairError(f"{self.where}: weights must be finite and non-negative")
        return w


class BreakDistances:
    """hair:breakDistance:min/max on a render prim; `.at(frame)` -> (min, max) or None when off.

    scale (N,) float32 >= 0 per render CV (hair:map:breakDistance at the hair's root, repeated
    per CV) or None: with it, min and max come back as (N,) float32 arrays, scalar x scale; CVs
    whose scaled max <= min (scale 0) are off, as are all when the scalar distances are."""

    def __init__(self, render, scale=None):
        self.render = render
        self.scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        self.lo = render.GetAttribute(tokens.BREAK_MIN)
        self.hi = render.GetAttribute(tokens.BREAK_MAX)

    @property
    def authored(self):
        return any(a and a.HasAuthoredValue() for a in (self.lo, self.hi))

    def at(self, time):
        lo = float(self.lo.Get(time) or 0.0) if self.lo else 0.0
        hi = float(self.hi.Get(time) or 0.0) if self.hi else 0.0
        for name, v in ((tokens.BREAK_MIN, lo), (tokens.BREAK_MAX, hi)):
            if not np.isfinite(v) or v < 0:
                raise UsdHairError(f"{_where(self.render, name)}: {v:g} at frame {time}; distances must be >= 0")
        if lo > hi:
            raise UsdHairError(f"{_where(self.render, tokens.BREAK_MIN)}: {lo:g} is greater than "
                               f"{tokens.BREAK_MAX} {hi:g} at frame {time}")
        if hi == lo:
            return None
        if self.scale is None:
            return lo, hi
        return np.float32(lo) * self.scale, np.float32(hi) * self.scale
