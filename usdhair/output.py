"""USD edge, output side: the resolved hair layer, written streaming and atomically.

The layer holds `over` specs at the render prims' paths with `points` and `extent`
time samples. It is written into a temporary file beside the final path (paths.temp_beside),
saved whenever enough samples are pending (memory stays bounded, the file stays compact),
and renamed into place only on success.
"""

import ctypes
import os
from pathlib import Path

import numpy as np
from pxr import Sdf, UsdGeom, Vt

from . import paths
from .errors import UsdHairError
from .kernels import debug
from .kernels.geometry import bounds
from .motion import LAYER_KEY


M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters


def reuse_heap_for(nbytes):
    """Have glibc serve allocations of up to `nbytes` (and a little more) from its heap, and keep freed
    heap memory up to twice that, rather than map fresh pages for each and unmap them when freed.

    glibc maps every allocation above its mmap threshold (at most 32 MB by default) anew and unmaps it on
    free: a frame's 38 MB points array then costs ~9,000 fresh zero pages (page faults, ~45 ms a frame here,
    more than the kernel pass). From the heap, each frame's array reuses the previous frame's freed one
    (~10 ms: Vt's zero fill). Only raises the thresholds (never lowers them); a no-op without glibc."""
    global _heap_bytes
    if nbytes <= _heap_bytes:
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        threshold = int(nbytes) + (1 << 20)
        if libc.mallopt(M_MMAP_THRESHOLD, threshold) and libc.mallopt(M_TRIM_THRESHOLD, 2 * threshold):
            _heap_bytes = int(nbytes)
    except (OSError, AttributeError):
        pass


_heap_bytes = 0  # the largest allocation reuse_heap_for has arranged for


IDENTITY = ("shot", "points", "rest")  # its keys naming the resolve (resolver.identity); others may follow


def set_usdhair_data(layer, entries):
    """Merge `entries` into layer.customLayerData["usdhair"] (other keys there are kept)."""
    data = dict(layer.customLayerData)
    data[LAYER_KEY] = {**dict(data.get(LAYER_KEY, {})), **entries}
    layer.customLayerData = data


def usdhair_data(layer):
    """layer.customLayerData["usdhair"] as a dict ({} when absent)."""
    value = layer.customLayerData.get(LAYER_KEY)
    return dict(value) if isinstance(value, dict) else {}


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

    def _finish(self):
        """The last save before the rename."""
        AtomicLayer.save(self)

    def _discard(self):
        self.layer = None
        paths.discard(self.temp)

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._finish()
                with paths.usd_errors(self.path, "renaming the finished layer onto", "output"):
                    os.replace(self.temp, self.path)
                paths.release(self.temp)
        finally:
            self._discard()
        return False


class OutputLayer(AtomicLayer):
    """The resolve output: `with OutputLayer(path, stage, frames, prim_paths) as out: out.write(...); out.save()`.

    save() after each frame flushes to the temporary file only when enough is pending: each
    save of a crate file rewrites its tables (the time-sample index, growing with the frames
    written) and leaves the previous ones behind as dead bytes, so saving every frame grows
    the file with the square of the frame count. A save happens once SAVE_BYTES of samples
    are pending and they outweigh the tables it rewrites SAVE_RATIO times (so the dead bytes
    stay near 1/SAVE_RATIO of the file), or at MAX_PENDING (memory stays bounded). Should the
    dead bytes still exceed COMPACT_ABOVE of the file at the end, it is rewritten compactly.
    """

    SAVE_BYTES = 32 << 20      # sample bytes pending before a save is worth it
    SAVE_RATIO = 50            # ... and at least this many times the tables that save rewrites
    MAX_PENDING = 512 << 20    # save by then whatever the ratio: the memory bound
    TABLE_BYTES = 16           # tables rewritten per time sample written so far (measured: ~13 B)
    COMPACT_ABOVE = 0.02       # dead fraction above which the finished file is rewritten
    DEBUG_CLUMP_ID = "primvars:hair:debug:clumpId"
    DEBUG_BLEND = "primvars:hair:debug:clumpBlend"
    DEBUG_COLLISION_WEIGHT = "primvars:hair:debug:collisionWeight"
    DISPLAY_COLOR = "primvars:displayColor"

    def __init__(self, path, stage, frames, prim_paths, identity=None, motion=None):
        super().__init__(path)
        self.stage = stage
        self.identity = identity  # resolver.identity: written into customLayerData["usdhair"]
        self.frames = frames
        self.motion = motion  # motion.Motion or None: velocities attributes and the settings in customLayerData
        self.prim_paths = list(dict.fromkeys(prim_paths))  # a prim named twice is written once
        self.pending = 0  # bytes of samples set since the last save
        self.frames_done = 0
        self.tables = 0  # estimated bytes of the tables in the temporary file (dead at the next save)
        self.dead = 0    # estimated dead bytes in the temporary file
        self.saves = 0

    def _tables_now(self):
        return self.TABLE_BYTES * self.frames_done * (sum(map(len, self.attrs.values())) + 3 * len(self.debug))

    def _flush(self):
        super().save()
        self.dead += self.tables
        self.tables = self._tables_now()
        self.pending = 0
        self.saves += 1

    def save(self):
        """Call after each sample time written: saves when enough is pending (see the class); the exit saves the rest."""
        self.frames_done += 1
        if self.pending >= self.MAX_PENDING or (
                self.pending >= self.SAVE_BYTES and self.pending >= self.SAVE_RATIO * self._tables_now()):
            self._flush()

    def _finish(self):
        self._flush()
        if self.saves > 1 and self.dead > self.COMPACT_ABOVE * os.path.getsize(self.temp):
            compact = paths.temp_beside(self.path, "compact")
            try:
                with paths.usd_errors(self.path, "compacting the output layer", "output"):
                    self.layer.Export(str(compact))
                    os.replace(compact, self.temp)
            finally:
                paths.discard(compact)

    def _author(self):
        layer, stage = self.layer, self.stage
        layer.timeCodesPerSecond = stage.GetTimeCodesPerSecond()
        layer.framesPerSecond = stage.GetFramesPerSecond()
        layer.startTimeCode = self.frames[0]
        layer.endTimeCode = self.frames[-1]
        layer.documentation = f"usdhair resolve of {stage.GetRootLayer().identifier}"
        velocities = self.motion is not None and self.motion.velocities
        entries = dict(self.identity or {})
        if self.motion is not None and self.motion.active:
            entries.update({k: Vt.DoubleArray(v) if isinstance(v, list) else v
                            for k, v in self.motion.layer_data().items()})
        if entries:
            set_usdhair_data(layer, entries)
        self.attrs = {}
        for path in self.prim_paths:
            spec = Sdf.CreatePrimInLayer(layer, path)
            spec.specifier = Sdf.SpecifierOver
            points = Sdf.AttributeSpec(spec, "points", Sdf.ValueTypeNames.Point3fArray)
            extent = Sdf.AttributeSpec(spec, "extent", Sdf.ValueTypeNames.Float3Array)
            self.attrs[str(path)] = (points.path, extent.path)
            if velocities:
                self.attrs[str(path)] += (Sdf.AttributeSpec(spec, "velocities", Sdf.ValueTypeNames.Vector3fArray).path,)
        self.debug = {}
        self._buffers = {}  # id -> (Vt.Vec3fArray, its numpy view) made by points_buffer, until written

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

    def points_buffer(self, count):
        """A writable (count, 3) float32 array that is the storage of a new Vt.Vec3fArray, so that
        write() stores it without a copy (Vt.Vec3fArray.FromNumpy copies element by element, the
        slowest step of the write). Fill it, pass it to write() once, and never touch it after:
        the layer shares the storage from then on."""
        reuse_heap_for(12 * count)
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
        held = self._buffers.pop(id(points), None)
        if held is not None and held[1] is points:
            value = held[0]
        else:
            points = np.ascontiguousarray(points, dtype=np.float32)
            value = Vt.Vec3fArray.FromNumpy(points)
        lo, hi = bounds(points) if extent is None else extent
        lo, hi = lo - pad, hi + pad
        points_path, extent_path = self.attrs[str(prim_path)][:2]
        self.pending += points.nbytes
        self.layer.SetTimeSample(points_path, frame, value)
        self.layer.SetTimeSample(extent_path, frame, Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))

    def write_velocities(self, prim_path, time, velocities):
        """velocities (P, 3) float32 at `time`, from points_buffer (stored without a copy)."""
        value = self._buffers.pop(id(velocities))[0]
        self.pending += velocities.nbytes
        self.layer.SetTimeSample(self.attrs[str(prim_path)][2], time, value)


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
