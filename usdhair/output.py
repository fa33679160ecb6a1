"""USD edge, output side: the resolved hair layer, written streaming and atomically.

The layer holds `over` specs at the render prims' paths with `points` and `extent`
time samples. It is written into a temporary file beside the final path (paths.temp_beside),
saved whenever enough samples are pending (memory stays bounded, the file stays compact),
and renamed into place only on success.
"""

import os
from pathlib import Path

import numpy as np
from pxr import Sdf, UsdGeom, Vt

from . import paths
from .errors import UsdHairError
from .kernels import debug
from .kernels.geometry import bounds


class AtomicLayer:
    """Context manager for a new layer at `path`, written into a temporary file beside it.

    `with AtomicLayer(path) as out:` author into `out.layer`; on a clean exit it is saved
    and renamed over `path`; on any exception (in the block or while setting up, including
    paths.Terminated from SIGTERM/SIGHUP and KeyboardInterrupt) the temporary file is removed
    and `path` is untouched. Check `path` with paths.plan_outputs first (before any work).
    """

    def __init__(self, path):
        self.path = Path(path).absolute()
        self.temp = None
        self.layer = None

    def __enter__(self):
        self.temp = paths.temp_beside(self.path)
        try:
            with paths.usd_errors(self.path, "creating the output layer", "output"):
                self.layer = Sdf.Layer.CreateNew(str(self.temp))
            self._author()
        except BaseException:
            self._discard()
            raise
        return self

    def _author(self):
        """What a subclass authors into the new layer before the block runs."""

    def save(self):
        """Flush what is written so far to the temporary file."""
        with paths.usd_errors(self.path, "saving the output layer", "output"):
            if not self.layer.Save():
                raise UsdHairError(f"{self.path}: saving the output layer failed (the previous output is untouched)")

    def _discard(self):
        self.layer = None
        paths.discard(self.temp)

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                AtomicLayer.save(self)
                with paths.usd_errors(self.path, "renaming the finished layer onto", "output"):
                    os.replace(self.temp, self.path)
                paths.release(self.temp)
        finally:
            self._discard()
        return False


class OutputLayer(AtomicLayer):
    """The resolve output: `with OutputLayer(path, stage, frames, prim_paths) as out: out.write(...); out.save()`.

    save() after each frame flushes to disk only once SAVE_BYTES of samples are pending: each
    save of a crate file leaves its previous table of contents behind as dead bytes, so
    saving every frame grows the file with the square of the frame count, while this keeps
    memory bounded (by about SAVE_BYTES) and the dead bytes a small fraction of the file.
    """

    SAVE_BYTES = 64 << 20
    DEBUG_CLUMP_ID = "primvars:hair:debug:clumpId"
    DEBUG_BLEND = "primvars:hair:debug:clumpBlend"
    DEBUG_COLLISION_WEIGHT = "primvars:hair:debug:collisionWeight"
    DISPLAY_COLOR = "primvars:displayColor"

    def __init__(self, path, stage, frames, prim_paths):
        super().__init__(path)
        self.stage = stage
        self.frames = frames
        self.prim_paths = list(dict.fromkeys(prim_paths))  # a prim named twice is written once
        self.pending = 0  # bytes of samples set since the last save

    def save(self):
        """Call after each frame: saves once SAVE_BYTES of samples are pending (the exit saves the rest)."""
        if self.pending >= self.SAVE_BYTES:
            super().save()
            self.pending = 0

    def _author(self):
        layer, stage = self.layer, self.stage
        layer.timeCodesPerSecond = stage.GetTimeCodesPerSecond()
        layer.framesPerSecond = stage.GetFramesPerSecond()
        layer.startTimeCode = self.frames[0]
        layer.endTimeCode = self.frames[-1]
        layer.documentation = f"usdhair resolve of {stage.GetRootLayer().identifier}"
        self.attrs = {}
        for path in self.prim_paths:
            spec = Sdf.CreatePrimInLayer(layer, path)
            spec.specifier = Sdf.SpecifierOver
            points = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
            extent = Sdf.AttributeSpec(spec, "extent", Sdf.ValueTypeNames.Float3Array)
            self.attrs[str(path)] = (points.path, extent.path)
        self.debug = {}

    def _vertex_primvar(self, prim_path, name, type_name):
        spec = self.layer.GetPrimAtPath(prim_path)
        attr = spec.attributes.get(name) or Sdf.AttributeSpec(spec, name, type_name)
        attr.SetInfo("interpolation", "vertex")
        return attr

    def write_debug(self, prim_path, frame, clump_id, blend, collision_weight=None):
        """Debug primvars for usdview, per CV: clump_id (P,) the dominant guide's clump id (written
        once), blend (P,) the effective clump blend and collision_weight (P,) or None, per frame;
        and an indexed displayColor: a hue per clump, darker the more clumped."""
        types = Sdf.ValueTypeNames
        key = str(prim_path)
        if key not in self.debug:
            ids, index = np.unique(clump_id, return_inverse=True)
            self._vertex_primvar(prim_path, self.DEBUG_CLUMP_ID, types.IntArray).default = Vt.IntArray.FromNumpy(
                np.ascontiguousarray(clump_id, dtype=np.int32))
            color = self._vertex_primvar(prim_path, self.DISPLAY_COLOR, types.Color3fArray)
            color.default = Vt.Vec3fArray.FromNumpy(debug.palette(ids))
            indices = Sdf.AttributeSpec(self.layer.GetPrimAtPath(prim_path), self.DISPLAY_COLOR + ":indices",
                                        types.IntArray)
            self.debug[key] = (index, indices.path)
        index, indices_path = self.debug[key]
        self.pending += 8 * len(index)  # blend and colour indices, 4 bytes each per CV
        blend_attr = self._vertex_primvar(prim_path, self.DEBUG_BLEND, types.FloatArray)
        self.layer.SetTimeSample(blend_attr.path, frame, Vt.FloatArray.FromNumpy(np.ascontiguousarray(blend)))
        self.layer.SetTimeSample(indices_path, frame, Vt.IntArray.FromNumpy(debug.color_indices(index, blend)))
        if collision_weight is not None:
            attr = self._vertex_primvar(prim_path, self.DEBUG_COLLISION_WEIGHT, types.FloatArray)
            value = Vt.FloatArray.FromNumpy(np.ascontiguousarray(collision_weight, dtype=np.float32))
            self.pending += 4 * len(value)
            self.layer.SetTimeSample(attr.path, frame, value)

    def write(self, prim_path, frame, points, pad=0.0):
        """points (P, 3) float32 at `frame`; extent is their bounds grown by `pad` (half the widest width)."""
        points = np.ascontiguousarray(points, dtype=np.float32)
        lo, hi = bounds(points)
        lo, hi = lo - pad, hi + pad
        points_path, extent_path = self.attrs[str(prim_path)]
        self.pending += points.nbytes
        self.layer.SetTimeSample(points_path, frame, Vt.Vec3fArray.FromNumpy(points))
        self.layer.SetTimeSample(extent_path, frame, Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))


def write_layered_root(path, output, shot):
    """Write at `path` a root layer that sublayers `output` above `shot` (a Usd.Stage).

    It carries the shot's timeCodesPerSecond, framesPerSecond, start/end time codes,
    defaultPrim, upAxis and metersPerUnit, so opening it shows the shot with the resolved
    hair. Sublayer paths are relative to `path`'s folder. Written atomically.
    """
    path = Path(path).absolute()
    root = shot.GetRootLayer()
    with AtomicLayer(path) as out:
        layer = out.layer
        for sub in (output, root.realPath or root.identifier):
            layer.subLayerPaths.append(os.path.relpath(Path(sub).absolute(), path.parent))
        layer.timeCodesPerSecond = shot.GetTimeCodesPerSecond()
        layer.framesPerSecond = shot.GetFramesPerSecond()
        if shot.HasAuthoredTimeCodeRange():
            layer.startTimeCode, layer.endTimeCode = shot.GetStartTimeCode(), shot.GetEndTimeCode()
        if root.defaultPrim:
            layer.defaultPrim = root.defaultPrim
        layer.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(shot))
        layer.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(shot))
        layer.documentation = f"{Path(output).name} layered onto {root.identifier} by usdhair"
    return path
