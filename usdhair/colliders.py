"""USD edge: the collision geometry of a render prim (hair:colliders), per frame.

Every Mesh targeted by hair:colliders, or under a targeted prim, is brought into the
render prim's space each frame (animated points and animated transforms alike),
fan-triangulated, and handed to the collision kernel as one collider with one bound box
per mesh. One collider is built at rest: the colliders as they stand at their earliest time sample, whatever
frames are resolved, so a frame's result never depends on which frames ran before it (frame chunks agree bit for
bit). While the colliders only move rigidly from that pose (a head that turns) the rest collider is reused, moved
(Collider.moved: its embree scene, hierarchy and narrow band kept); a deforming one (a skin) is built anew at each
frame's pose, keeping what its topology alone decides (Collider.deformed).
"""

import numpy as np
from pxr import Usd, UsdGeom

from . import stage as io
from . import tokens
from .errors import UsdHairError
from .kernels.collider import Collider
from .kernels.geometry import fan_triangulate


def _where(prim, prop):
    return f"{prim.GetPath()}.{prop}"


class Colliders:
    """The colliders of one render prim and its collision settings; `.at(frame)` -> kernel Collider."""

    def __init__(self, render):
        self.render = render
        rel = render.GetRelationship(tokens.COLLIDERS)
        targets = rel.GetForwardedTargets() if rel else []
        self.meshes = []
        for path in targets:
            prim = render.GetStage().GetPrimAtPath(path)
            if not prim:
                raise UsdHairError(f"{_where(render, tokens.COLLIDERS)}: targets {path}, which does not exist")
            found = [p for p in Usd.PrimRange(prim) if p.IsA(UsdGeom.Mesh)]
            if not found:
                raise UsdHairError(f"{_where(render, tokens.COLLIDERS)}: targets {path}, which is not a Mesh and "
                                   "has no Mesh under it")
            self.meshes += [m for m in found if m not in self.meshes]
        self.topology = [self._topology(m) for m in self.meshes]
        self.parts = [len(tris) for tris, _ in self.topology]  # triangles per mesh: one bound box each
        self.offset = self._setting(tokens.COLLISION_OFFSET, 0.0, lambda v: v >= 0, "must be >= 0")
        self.band = self._setting(tokens.COLLISION_BAND, 0.5, lambda v: v >= 0, "must be >= 0")
        self.falloff = self._setting(tokens.COLLISION_FALLOFF, 0.25, lambda v: 0 <= v <= 1, "must lie in [0, 1]")
        self.max_iterations = int(self._setting(tokens.COLLISION_MAX_ITERATIONS, 8, lambda v: v >= 0, "must be >= 0"))
        self._key = None
        self._collider = None
        self._rest = None  # the collider at the earliest time sample (rest()), built on first use
        self.builds = 0  # colliders built (each builds its narrow band once, when the pass first reads it)

    @property
    def active(self):
        return bool(self.meshes)

    def _setting(self, name, fallback, ok, rule):
        attr = self.render.GetAttribute(name)
        value = attr.Get() if attr else None
        value = fallback if value is None else value
        if not np.isfinite(value) or not ok(value):
            raise UsdHairError(f"{_where(self.render, name)}: {value:g} {rule}")
        return float(value)

    def _topology(self, prim):
        """(triangles (T, 3) int64, the largest vertex index) of a collider Mesh; its topology checked."""
        mesh = UsdGeom.Mesh(prim)
        fc = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
        fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
        where, what = _where(prim, "faceVertexIndices"), f"this collider of {self.render.GetPath()}"
        if len(fc) and len(fvi) != fc.sum():
            raise UsdHairError(f"{where}: {len(fvi)} entries but faceVertexCounts sums to {int(fc.sum())}; "
                               f"{what} needs one index per face corner")
        if (fvi < 0).any():
            i = int(np.argmax(fvi < 0))
            raise UsdHairError(f"{where}: entry {i} is {int(fvi[i])}; {what} needs point indices >= 0")
        points = mesh.GetPointsAttr().Get(Usd.TimeCode.EarliestTime())  # default, else the first sample
        if points is not None and len(fvi) and fvi.max() >= len(points):
            i = int(np.argmax(fvi >= len(points)))
            raise UsdHairError(f"{where}: entry {i} is {int(fvi[i])}, but {what} has {len(points)} points "
                               f"(indices 0 to {len(points) - 1})")
        tris = fvi[fan_triangulate(fc)] if len(fc) else np.zeros((0, 3), np.int64)
        if len(tris) == 0:
            raise UsdHairError(f"{_where(prim, 'faceVertexCounts')}: the collider has no faces")
        flip = mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
        return (tris[:, [0, 2, 1]] if flip else tris), int(fvi.max())

    def geometry(self, frame):
        """(vertices (V, 3) float64, triangles (T, 3)) of all colliders at `frame` (None: their earliest time
        sample), in the render prim's space, mesh after mesh (`parts` triangles each)."""
        time = Usd.TimeCode.EarliestTime() if frame is None else Usd.TimeCode(frame)
        when = "their earliest time" if frame is None else f"frame {frame:g}"
        vertices, triangles, start = [], [], 0
        for prim, (tris, top) in zip(self.meshes, self.topology):
            pts = UsdGeom.Mesh(prim).GetPointsAttr().Get(time)
            pts = np.asarray(pts if pts is not None else [], dtype=np.float64).reshape(-1, 3)
            if len(pts) <= top:
                raise UsdHairError(f"{_where(prim, 'points')}: {len(pts)} points at {when}, but "
                                   f"faceVertexIndices use index {top}")
            if not np.isfinite(pts).all():
                raise UsdHairError(f"{_where(prim, 'points')}: NaN or inf at {when}")
            vertices.append(io.apply_transform(pts, io.local_to(prim, self.render, time)))
            triangles.append(tris + start)
            start += len(pts)
        return np.concatenate(vertices), np.concatenate(triangles)

    def rest(self):
        """The kernel Collider at rest: the colliders at their earliest time sample (the same on every machine and
        for every frame range), built once."""
        if self._rest is None:
            self._rest = Collider(*self.geometry(None), parts=self.parts)
            self.builds += 1
        return self._rest

    def at(self, frame):
        """The kernel Collider at `frame`: the rest collider, moved (Collider.moved: its band and all kept) when the
        colliders stand at a rigid motion of their rest pose; else one built at this pose, sharing the rest one's
        topology (Collider.deformed). The previous frame's when nothing changed."""
        vertices, triangles = self.geometry(frame)
        key = vertices.tobytes()
        if key != self._key:
            rest = self.rest()
            collider = rest.moved(vertices)
            if collider is None:  # a new shape (a new point count: no topology to share)
                same = rest.vertices.shape == vertices.shape
                collider = rest.deformed(vertices) if same else Collider(vertices, triangles, parts=self.parts)
                self.builds += 1
            self._key, self._collider = key, collider
        return self._collider
