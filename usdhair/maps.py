"""USD edge: painted control maps (hair:map:*) read through OpenImageIO and sampled at root UVs.

A map is an asset-valued property naming a texture (EXR, TIFF, PNG, anything OpenImageIO
reads; mipmapped or not) painted over the scalp's ``primvars:st``. Its first channel is
sampled at each hair's root UV (the scalp's st interpolated at the root's closest point on
the scalp) and multiplies the corresponding control.

Sampling: OpenImageIO's TextureSystem has no batch call in its Python bindings (one
``texture()`` call per point; 0.16 s per 100k hairs here, a Python loop per hair), so the
top mip level is read once with ``ImageBuf`` into numpy and sampled bilinearly there
(pixel centres at (i + 0.5) / width, clamped at the edges, vectorized over hairs).
Integer formats (PNG, 8/16-bit TIFF) read normalized to [0, 1], values as stored (no
colour conversion). USD's st has t up; image rows go top-down, so row = (1 - t) * height.
"""

import numpy as np
from pxr import Sdf

from . import stage as io
from . import tokens
from .errors import UsdHairError
from .kernels import binding


def _where(prim, prop):
    return f"{prim.GetPath()}.{prop}"


def authored(prim, prop):
    """True when prim has an authored (non-empty) asset value for the map property."""
    attr = prim.GetAttribute(prop)
    if not attr or not attr.HasAuthoredValue():
        return False
    value = attr.Get()
    return isinstance(value, Sdf.AssetPath) and bool(value.path)


def resolved_path(prim, prop):
    """The file the map property names, resolved by USD's asset resolver relative to the layer
    that authors it; None when unauthored. Raises UsdHairError when it does not resolve."""
    if not authored(prim, prop):
        return None
    value = prim.GetAttribute(prop).Get()
    if not value.resolvedPath:
        raise UsdHairError(f"{_where(prim, prop)}: map @{value.path}@ not found (asset paths resolve relative to "
                           "the layer that authors them); fix the path or remove the property")
    return value.resolvedPath


def read_image(path, where):
    """(height, width) float32: the first channel of the image's top mip level."""
    import OpenImageIO as oiio  # here: only a shot with painted maps needs it

    buf = oiio.ImageBuf(path, 0, 0)
    if buf.has_error or not buf.initialized:
        raise UsdHairError(f"{where}: OpenImageIO cannot read map {path}: {buf.geterror() or 'unknown error'}")
    roi = buf.roi
    pixels = buf.get_pixels(oiio.FLOAT, oiio.ROI(roi.xbegin, roi.xend, roi.ybegin, roi.yend, roi.zbegin,
                                                   roi.zbegin + 1, 0, 1))
    if buf.has_error or pixels is None:
        raise UsdHairError(f"{where}: OpenImageIO cannot read map {path}: {buf.geterror() or 'unknown error'}")
    return np.ascontiguousarray(np.asarray(pixels, dtype=np.float32).reshape(roi.height, roi.width))


def sample(image, uv):
    """image (H, W) float32, uv (Q, 2) USD st (t up) -> (Q,) float32, bilinear, clamped at the edges."""
    h, w = image.shape
    uv = np.asarray(uv, dtype=np.float64)
    x = np.clip(uv[:, 0] * w - 0.5, 0.0, w - 1)
    y = np.clip((1.0 - uv[:, 1]) * h - 0.5, 0.0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    top = image[y0, x0] + fx * (image[y0, x1] - image[y0, x0])
    bottom = image[y1, x0] + fx * (image[y1, x1] - image[y1, x0])
    return top + fy * (bottom - top)


class ScalpUV:
    """Root UVs on render's hair:scalp, computed on first use (only when some map is authored)."""

    def __init__(self, render, time):
        self.render, self.time = render, time
        self._scalp = None

    def uv(self, points, where):
        """(Q, 2) st at the scalp points closest to points (Q, 3) in render's space; `where`
        (prim.property of the map) leads the error when the scalp or its st is missing."""
        if self._scalp is None:
            scalp = io.read_scalp(self.render, self.render, self.time)
            if scalp is None:
                raise UsdHairError(f"{where}: a painted map needs a scalp with UVs; author hair:scalp on "
                                   f"{self.render.GetPath()} (a Mesh with primvars:st)")
            if scalp[2] is None:
                target = self.render.GetRelationship(tokens.SCALP).GetTargets()
                raise UsdHairError(f"{where}: the scalp {target[0] if target else ''} has no "
                                   "primvars:st; maps are sampled at the roots' UVs")
            self._scalp = scalp
        vertices, tris, tri_uv = self._scalp
        tri, bary = binding.nearest_triangle(points, vertices, tris)
        return np.einsum("qk,qkc->qc", bary, tri_uv[tri])


def at_points(prim, prop, scalp_uv, points, lo=0.0, hi=1.0):
    """The map prim.prop sampled at points (Q, 3) -> (Q,) float32, or None when unauthored.

    Values must be finite and within [lo, hi] (hi None: no upper bound)."""
    path = resolved_path(prim, prop)
    if path is None:
        return None
    where = _where(prim, prop)
    values = sample(read_image(path, where), scalp_uv.uv(points, where))
    bad = ~np.isfinite(values) | (values < lo)
    if hi is not None:
        bad |= values > hi
    if bad.any():
        bound = f"[{lo:g}, {hi:g}]" if hi is not None else f">= {lo:g}"
        raise UsdHairError(f"{where}: map {path} has value {float(values[bad][0]):g} at a root; values must be "
                           f"{bound}")
    return values
