"""USD edge, output side: the resolved hair layer, written streaming and atomically.

The layer holds `over` specs at the render prims' paths with `points` and `extent`
time samples. It is written into a temporary file beside the final path, saved
after every frame (memory stays flat), and renamed into place only on success.
"""

import ctypes
import os
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, UsdGeom, Vt

from .errors import UsdHairError
from .kernels import debug
from .kernels.geometry import bounds


class AtomicLayer:
    """Context manager for a new layer at `path`, written into a temporary file beside it.

    `with AtomicLayer(path) as out:` author into `out.layer`; on a clean exit it is saved
    and renamed over `path`; on an error the temporary file is removed and `path` is untouched.
    """

    def __init__(self, path):
        self.path = Path(path).absolute()
        folder = self.path.parent
        if not folder.is_dir():
            raise UsdHairError(f"{self.path}: output folder {folder} does not exist")
        if not os.access(folder, os.W_OK):
            raise UsdHairError(f"{self.path}: output folder {folder} is not writable")
        if self.path.exists() and not os.access(self.path, os.W_OK):
            raise UsdHairError(f"{self.path}: output file exists and is not writable")
        if Sdf.FileFormat.FindByExtension(self.path.suffix.lstrip(".") or "none") is None:
            raise UsdHairError(f"{self.path}: not a USD file extension; use .usdc, .usda or .usd")
        self.temp = folder / f".{self.path.stem}.{os.getpid()}.tmp{self.path.suffix}"
        self.layer = None

    def __enter__(self):
        try:
            self.layer = Sdf.Layer.CreateNew(str(self.temp))
        except Tf.ErrorException as exc:
            raise UsdHairError(f"{self.path}: cannot create the output layer ({exc})") from None
        return self

    def save(self):
        """Flush what is written so far to the temporary file."""
        if not self.layer.Save():
            raise UsdHairError(f"{self.path}: saving the output layer failed")

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self.save()
                os.replace(self.temp, self.path)
        finally:
            self.layer = None
            if self.temp.exists():
                self.temp.unlink()
        return False


class OutputLayer(AtomicLayer):
    """The resolve output: `with OutputLayer(path, stage, frames, prim_paths) as out: out.write(...); out.save()`."""

    DEBUG_CLUMP_ID = "primvars:hair:debug:clumpId"
    DEBUG_BLEND = "primvars:hair:debug:clumpBlend"
    DEBUG_COLLISION_WEIGHT = "primvars:hair:debug:collisionWeight"
    DISPLAY_COLOR = "primvars:displayColor"

    def __init__(self, path, stage, frames, prim_paths):
        super().__init__(path)
        self.stage = stage
        self.frames = frames
        self.prim_paths = prim_paths

    def __enter__(self):
        super().__enter__()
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
        self._buffers = {}  # id -> (Vt.Vec3fArray, its numpy view) made by points_buffer, until written
        return self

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
        blend_attr = self._vertex_primvar(prim_path, self.DEBUG_BLEND, types.FloatArray)
        self.layer.SetTimeSample(blend_attr.path, frame, Vt.FloatArray.FromNumpy(np.ascontiguousarray(blend)))
        self.layer.SetTimeSample(indices_path, frame, Vt.IntArray.FromNumpy(debug.color_indices(index, blend)))
        if collision_weight is not None:
            attr = self._vertex_primvar(prim_path, self.DEBUG_COLLISION_WEIGHT, types.FloatArray)
            value = Vt.FloatArray.FromNumpy(np.ascontiguousarray(collision_weight, dtype=np.float32))
            self.layer.SetTimeSample(attr.path, frame, value)

    def points_buffer(self, count):
        """A writable (count, 3) float32 array that is the storage of a new Vt.Vec3fArray, so that
        write() stores it without a copy (Vt.Vec3fArray.FromNumpy copies element by element, the
        slowest step of the write). Fill it, pass it to write() once, and never touch it after:
        the layer shares the storage from then on."""
        value = Vt.Vec3fArray(count)
        if count == 0:
            return np.empty((0, 3), dtype=np.float32)
        # The new array is unshared: writing its storage before anything else refers to it is safe.
        address = np.asarray(value).__array_interface__["data"][0]
        view = np.ctypeslib.as_array((ctypes.c_float * (3 * count)).from_address(address)).reshape(count, 3)
        self._buffers[id(view)] = (value, view)
        return view

    def write(self, prim_path, frame, points, pad=0.0, extent=None):
        """points (P, 3) float32 at `frame` (stored without a copy when from points_buffer); extent is
        their bounds ((2, 3), computed here when None) grown by `pad` (half the widest width)."""
        held = getattr(self, "_buffers", {}).pop(id(points), None)
        if held is not None and held[1] is points:
            value = held[0]
        else:
            points = np.ascontiguousarray(points, dtype=np.float32)
            value = Vt.Vec3fArray.FromNumpy(points)
        lo, hi = bounds(points) if extent is None else extent
        lo, hi = lo - pad, hi + pad
        points_path, extent_path = self.attrs[str(prim_path)]
        self.layer.SetTimeSample(points_path, frame, value)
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
