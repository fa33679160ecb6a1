"""Authoring commands (USD edge): guide controls written into a layer of their own.

`connect` writes the connectivity mesh the resolver would compute, `clump` writes
clump curves and clump ids. Each reads the shot, leaves the math to the kernels
and writes `over` specs on the guides prims (plus the connectivity Mesh beside
them) into a new layer through AtomicLayer: a temporary file renamed into place
on success. The input is never modified; layer the output over the shot (a
sublayer stronger than the shot's own layers) to use it. The layer holds no time
samples, so it carries no time metadata.
"""

from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from . import paths
from . import stage as io
from . import tokens
from .errors import UsdHairError
from .kernels import clumps as clump_kernels
from .kernels import curves
from .kernels.geometry import bounds
from .output import AtomicLayer
from .resolver import connectivity_of, guides_rest_in

CONNECTIVITY_SUFFIX = "_connectivity"  # `connect` writes the Mesh <guides>_connectivity beside each guides prim


def connectivity_mesh_path(guides):
    """Where `connect` and `bind` author the connectivity Mesh of a guides prim: its sibling
    `<guides name>_connectivity` (a Gprim may not live under the BasisCurves; USD reports a nested Gprim)."""
    return guides.GetPath().GetParentPath().AppendChild(guides.GetName() + CONNECTIVITY_SUFFIX)


def guides_prims(stage, paths=()):
    """The BasisCurves prims with HairGuidesAPI, or the ones named by `paths` (in order, once each)."""
    if paths:
        prims = []
        for p in dict.fromkeys(paths):
            prim = stage.GetPrimAtPath(p) if Sdf.Path.IsValidPathString(p) else None
            if not prim:
                raise UsdHairError(f"{p}: no such prim on the stage")
            if not prim.IsA(UsdGeom.BasisCurves) or not prim.HasAPI(tokens.GUIDES_API):
                raise UsdHairError(f"{p}: not a BasisCurves prim with {tokens.GUIDES_API}; pass the guides prim")
            prims.append(prim)
    else:
        prims = [p for p in stage.Traverse(Usd.TraverseInstanceProxies())
                 if p.IsA(UsdGeom.BasisCurves) and p.HasAPI(tokens.GUIDES_API)]
        if not prims:
            raise UsdHairError(f"{stage.GetRootLayer().identifier}: no BasisCurves prim has {tokens.GUIDES_API}")
    for prim in prims:
        io.refuse_instance_proxy(prim)
    return prims


def render_of(guides):
    """The first BasisCurves with HairInterpolationAPI whose hair:guides targets `guides`, or None."""
    for prim in guides.GetStage().Traverse():
        if prim.IsA(UsdGeom.BasisCurves) and prim.HasAPI(tokens.INTERPOLATION_API):
            rel = prim.GetRelationship(tokens.GUIDES)
            if rel and list(rel.GetForwardedTargets()) == [guides.GetPath()]:
                return prim
    return None


@dataclass
class _Rest:
    """A guides prim at rest, as the resolver sees it."""

    counts: np.ndarray      # (G,) CVs per guide
    mesh_points: np.ndarray  # (G, 3) roots in the space of the guides' parent, where the connectivity mesh lives
    roots: np.ndarray       # (G, 3) roots in the space the resolver triangulates in (its render prim's)
    triangles: np.ndarray   # (T, 3) the connectivity the resolver uses
    render: object          # the render prim whose scalp UVs and space are used, or None


def _rest(guides):
    """Everything `connect` and `clump` need from one guides prim, computed exactly as the resolver does.

    The resolver triangulates the roots in its render prim's space (and finds their scalp UVs
    there), so with a render prim the roots are taken in that space too (rounding included:
    a grid's Delaunay diagonals can flip under a rotation); without one, in the guides' own.
    """
    counts = io.read_counts(guides)
    first = curves.offsets(counts)[:-1]
    rest_time = io.guides_rest_time(guides)
    local = io.read_points(guides, rest_time, counts)  # as authored: no a @ inv(a) round-off
    render = render_of(guides)
    roots = local[first] if render is None else guides_rest_in(guides, render, counts)[0][first]
    triangles = connectivity_of(guides, roots, render, rest_time)
    mesh_points = local[first]
    xformable = UsdGeom.Xformable(guides)
    if xformable.GetOrderedXformOps() or xformable.GetResetXformStack():  # the mesh is the guides' sibling
        mesh_points = io.apply_transform(mesh_points, io.local_to(guides, guides.GetParent(), rest_time))
    return _Rest(counts, mesh_points, roots, np.asarray(triangles, dtype=np.int64), render)


def _over(layer, path):
    """The `over` spec at `path` (ancestors as overs too)."""
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierOver
    return spec


def _attr(spec, name, type_name, value, uniform=False):
    variability = Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
    attr = Sdf.AttributeSpec(spec, name, type_name, variability)
    attr.default = value
    return attr


def _primvar(guides, spec, name, type_name, value, interpolation):
    """Author primvar `name` with its interpolation, blocking stale `:indices` the stage may author."""
    attr = _attr(spec, name, type_name, value)
    attr.SetInfo(UsdGeom.Tokens.interpolation, interpolation)
    indices = guides.GetAttribute(f"{name}:indices")
    if indices and indices.HasAuthoredValue():
        _attr(spec, f"{name}:indices", Sdf.ValueTypeNames.IntArray, Sdf.ValueBlock())


def _write_connectivity(layer, guides, mesh_path, rest):
    """Author the Mesh at `mesh_path` (rest.triangles; points = the roots at rest, for display) and
    the guides' hair:connectivity targeting it."""
    spec = _over(layer, guides.GetPath())
    mesh = Sdf.CreatePrimInLayer(layer, mesh_path)
    mesh.specifier, mesh.typeName = Sdf.SpecifierDef, "Mesh"
    points = rest.mesh_points.astype(np.float32)
    lo, hi = bounds(points)
    types = Sdf.ValueTypeNames
    _attr(mesh, "points", types.Point3fArray, Vt.Vec3fArray.FromNumpy(points))
    _attr(mesh, "extent", types.Float3Array, Vt.Vec3fArray.FromNumpy(np.stack([lo, hi])))
    _attr(mesh, "faceVertexCounts", types.IntArray, Vt.IntArray.FromNumpy(
        np.full(len(rest.triangles), 3, dtype=np.int32)))
    _attr(mesh, "faceVertexIndices", types.IntArray, Vt.IntArray.FromNumpy(
        rest.triangles.reshape(-1).astype(np.int32)))
    _attr(mesh, "subdivisionScheme", types.Token, UsdGeom.Tokens.none, uniform=True)
    _attr(mesh, "purpose", types.Token, UsdGeom.Tokens.guide, uniform=True)
    _attr(mesh, "doubleSided", types.Bool, True, uniform=True)
    rel_spec = Sdf.RelationshipSpec(spec, tokens.CONNECTIVITY, custom=False)
    rel_spec.targetPathList.explicitItems = [mesh_path]


def connect(stage_path, output, prims=()):
    """Write each guides prim's connectivity mesh and its hair:connectivity relationship into `output`.

    stage_path: the shot; output: the layer to write (never one of the shot's); prims: guides
    prim paths, default every BasisCurves with HairGuidesAPI. The mesh is the guides' sibling
    `<guides>_connectivity` (purpose guide, points = the guide roots at rest, for display), its triangles exactly those the
    resolver computes: so layering the output changes no resolve result, only makes the mesh
    inspectable and fixed. Guides that already author hair:connectivity are an error.
    Returns [(guides path, triangle count)]. Raises UsdHairError; `output` is then untouched.
    """
    stage = io.open_stage(stage_path)
    output = paths.plan_outputs([stage], {"output layer": output})["output layer"]
    found = []
    for guides in guides_prims(stage, prims):
        rel = guides.GetRelationship(tokens.CONNECTIVITY)
        if rel and rel.GetTargets():
            raise UsdHairError(f"{guides.GetPath()}.{tokens.CONNECTIVITY}: already authored (-> "
                               f"{', '.join(map(str, rel.GetTargets()))}); the guides are connected already, "
                               "leave them out with --prim")
        mesh_path = connectivity_mesh_path(guides)
        if stage.GetPrimAtPath(mesh_path):
            raise UsdHairError(f"{mesh_path}: a prim already exists where the connectivity mesh goes; "
                               "rename or remove it")
        found.append((guides, mesh_path, _rest(guides)))

    with AtomicLayer(output) as out:
        out.layer.documentation = f"usdhair connect of {stage.GetRootLayer().identifier}"
        for guides, mesh_path, rest in found:
            _write_connectivity(out.layer, guides, mesh_path, rest)
    return [(str(guides.GetPath()), len(rest.triangles)) for guides, _, rest in found]


@dataclass
class Clumps:
    """What `clump` wrote for one guides prim."""

    guides: str         # guides prim path
    curves: np.ndarray  # (C,) clump curve (guide) indices; clump id k is curves[k]'s
    ids: np.ndarray     # (G,) clump id of every guide

    @property
    def sizes(self):
        """(C,) number of guides in each clump."""
        return np.bincount(self.ids, minlength=len(self.curves))


def _check_float(name, flag, value, low, high):
    """value as a float in [low, high], or None when not given."""
    if value is None:
        return None
    value = float(value)
    if not np.isfinite(value) or not low <= value <= high:
        span = f"in [{low:g}, {high:g}]" if np.isfinite(high) else f">= {low:g}"
        raise UsdHairError(f"{name}: {flag} {value:g} is out of range; it takes a number {span}")
    return value


def _clumps_of(rest, count):
    """(clump curves, whether every clump gets another guide) of --count `count`."""
    centers = clump_kernels.farthest_point_sample(rest.roots, count)
    sizes = np.bincount(clump_kernels.assign_to_nearest(rest.roots, rest.triangles, centers), minlength=count)
    return centers, bool((sizes >= 2).all())


def _most_clumps(rest):
    """The largest --count whose clumps all get another guide (searched by halving, then checked)."""
    low, high = 1, max(1, len(rest.counts) // 2)
    while low < high:
        mid = (low + high + 1) // 2
        low, high = (mid, high) if _clumps_of(rest, mid)[1] else (low, mid - 1)
    while low > 1 and not _clumps_of(rest, low)[1]:
        low -= 1
    return low


def clump(stage_path, output, count=None, curves=None, value=None, falloff=None, prims=()):
    """Pick clump curves and assign every guide to the nearest one over the scalp, into `output`.

    count: pick that many clump curves by farthest-point sampling over the roots; or curves:
    the clump curves' guide indices (exactly one of the two). Every guide gets the clump id
    of its nearest clump curve along the connectivity mesh (so clumps never cross a parting).
    Writes, as overs on each guides prim: hair:clumpCurves (clump curve indices in id order),
    primvars:hair:clumpId (uniform, id k for clump curve k) and, only when given,
    primvars:hair:clumpValue (value in [0, 1]) and primvars:hair:clumpFalloff (falloff >= 0),
    constant. prims: guides prim paths, default every BasisCurves with HairGuidesAPI.
    Every clump must hold a guide besides its clump curve (as the resolver requires), else an error.
    Returns [Clumps]. Raises UsdHairError; `output` is then untouched.
    """
    if (count is None) == (curves is None):
        raise UsdHairError("clump: give either --count N or --curves I,J,K (exactly one)")
    value = _check_float(tokens.CLUMP_VALUE, "--value", value, 0.0, 1.0)
    falloff = _check_float(tokens.CLUMP_FALLOFF, "--falloff", falloff, 0.0, np.inf)
    stage = io.open_stage(stage_path)
    output = paths.plan_outputs([stage], {"output layer": output})["output layer"]
    results = []
    for guides in guides_prims(stage, prims):
        where = str(guides.GetPath())
        rest = _rest(guides)
        n = len(rest.counts)
        if count is not None:
            if not 1 <= int(count) <= n or not _clumps_of(rest, int(count))[1]:
                raise UsdHairError(f"{where}.{tokens.CLUMP_CURVES}: --count {count} is out of range; these guides "
                                   f"take 1 to {_most_clumps(rest)} clump curves (each clump needs a guide "
                                   "besides its curve)")
            centers = clump_kernels.farthest_point_sample(rest.roots, int(count))
        else:
            centers = np.asarray(list(curves), dtype=np.int64)
            bad = (centers < 0) | (centers >= n)
            if len(centers) == 0 or bad.any():
                which = f"index {centers[bad][0]} is" if len(centers) else "no index is given, which is"
                raise UsdHairError(f"{where}.{tokens.CLUMP_CURVES}: --curves {which} out of range; "
                                   f"guide indices run 0 to {n - 1}")
            unique, seen = np.unique(centers, return_counts=True)
            if (seen > 1).any():
                raise UsdHairError(f"{where}.{tokens.CLUMP_CURVES}: --curves names guide {unique[seen > 1][0]} "
                                   "more than once; each clump curve once")
        found = Clumps(where, centers, clump_kernels.assign_to_nearest(rest.roots, rest.triangles, centers))
        lonely = np.flatnonzero(found.sizes < 2)
        if len(lonely):  # the resolver refuses a clump curve that leads no guide (controls.clump_pull)
            raise UsdHairError(f"{where}.{tokens.CLUMP_CURVES}: clump curve {centers[lonely[0]]} gets no other "
                               f"guide ({len(lonely)} such); pick fewer or farther-apart clump curves")
        results.append((guides, found))

    with AtomicLayer(output) as out:
        out.layer.documentation = f"usdhair clump of {stage.GetRootLayer().identifier}"
        types = Sdf.ValueTypeNames
        for guides, c in results:
            spec = _over(out.layer, guides.GetPath())
            _attr(spec, tokens.CLUMP_CURVES, types.IntArray, Vt.IntArray.FromNumpy(c.curves.astype(np.int32)))
            _primvar(guides, spec, tokens.CLUMP_ID, types.IntArray, Vt.IntArray.FromNumpy(c.ids.astype(np.int32)),
                     UsdGeom.Tokens.uniform)
            if value is not None:
                _primvar(guides, spec, tokens.CLUMP_VALUE, types.FloatArray, Vt.FloatArray([value]),
                         UsdGeom.Tokens.constant)
            if falloff is not None:
                _primvar(guides, spec, tokens.CLUMP_FALLOFF, types.FloatArray, Vt.FloatArray([falloff]),
                         UsdGeom.Tokens.constant)
    return [c for _, c in results]


UNREAL_GUIDES = "primvars:groom_closest_guides"  # the names Unreal Engine's groom importer reads
UNREAL_WEIGHTS = "primvars:groom_guide_weights"


def bind(stage_path, output, prims=(), unreal=False):
    """Persist the binding of each render prim into `output`, so farm workers never recompute it.

    Writes, as overs: primvars:hair:binding:guides (int3[], uniform) and
    primvars:hair:binding:weights (float3[], uniform) on every render prim (or the `prims`
    named), freshly bound from the rest roots; and for guides without an authored
    hair:connectivity, the connectivity mesh and relationship as `connect` does, so the
    triangulation stays fixed when guides are edited later. unreal: also
    primvars:groom_closest_guides / primvars:groom_guide_weights (int3[] / float3[],
    uniform), Unreal Engine's names for imported interpolation. When a render prim's hair:scalp is
    animated, also primvars:hair:binding:scalpVertices / scalpWeights (int3[] / float3[], uniform):
    each root's point of the skin, on the render prim and on its guides prim (for the guides' roots;
    not when render prims sharing those guides name different animated scalps: the resolve then binds
    the guides to each one). Resolving with the layer gives the same points as without it.
    Returns [(render path, hairs bound)].
    """
    from .resolver import binding_of, scalp_binding_of

    stage = io.open_stage(stage_path)
    output = paths.plan_outputs([stage], {"output layer": output})["output layer"]
    meshes, plans, guides_on_scalp = {}, [], {}  # guides_on_scalp: guides path -> (scalp path, guides, binding)
    for render in io.render_prims(stage, prims):
        guides = io.guides_of(render)
        key = str(guides.GetPath())
        if key not in meshes:
            authored = io.single_target(guides, tokens.CONNECTIVITY, required=False) is not None
            if not authored:  # bind writes the guides' connectivity too
                io.refuse_instance_proxy(guides)
            meshes[key] = None if authored else (guides, connectivity_mesh_path(guides), _rest(guides))
            if not authored and stage.GetPrimAtPath(meshes[key][1]):
                raise UsdHairError(f"{meshes[key][1]}: a prim already exists where the connectivity mesh goes; "
                                   "rename or remove it")
        counts = io.read_counts(render)
        rest = io.read_points(render, Usd.TimeCode.Default(), counts, "rest points (the groom)")
        guide_counts = io.read_counts(guides)
        guide_rest, rest_time = guides_rest_in(guides, render, guide_counts)
        roots = guide_rest[curves.offsets(guide_counts)[:-1]]
        triangles = meshes[key][2].triangles if meshes[key] else connectivity_of(guides, roots, render, rest_time)
        hair_guides, weights, _ = binding_of(render, counts, rest, roots, triangles, use_authored=False)
        scalp = io.animated_scalp(render)
        on_scalp = None
        if scalp is not None:  # and each root's point of the deforming skin
            vertices, scalp_triangles, _ = io.read_scalp(render, render, io.guides_rest_time(scalp))
            on_scalp = scalp_binding_of(render, counts, rest[curves.offsets(counts)[:-1]], vertices, scalp_triangles,
                                        use_authored=False)
            if key not in guides_on_scalp:
                io.refuse_instance_proxy(guides)
                guides_on_scalp[key] = (scalp.GetPath(), guides, scalp_binding_of(
                    guides, guide_counts, roots, vertices, scalp_triangles, use_authored=False))
            elif guides_on_scalp[key] is not None and guides_on_scalp[key][0] != scalp.GetPath():
                guides_on_scalp[key] = None  # shared by render prims on different skins: bound at each resolve
        plans.append((render, hair_guides, weights, on_scalp))

    types = Sdf.ValueTypeNames
    with AtomicLayer(output) as out:
        out.layer.documentation = f"usdhair bind of {stage.GetRootLayer().identifier}"
        for mesh in meshes.values():
            if mesh is not None:
                _write_connectivity(out.layer, *mesh)
        for found in guides_on_scalp.values():
            if found is not None:
                _, guides, (index, w) = found
                spec = _over(out.layer, guides.GetPath())
                _primvar(guides, spec, tokens.BINDING_SCALP_VERTICES, types.Int3Array, Vt.Vec3iArray.FromNumpy(index),
                         UsdGeom.Tokens.uniform)
                _primvar(guides, spec, tokens.BINDING_SCALP_WEIGHTS, types.Float3Array, Vt.Vec3fArray.FromNumpy(w),
                         UsdGeom.Tokens.uniform)
        for render, hair_guides, weights, on_scalp in plans:
            spec = _over(out.layer, render.GetPath())
            names = [(tokens.BINDING_GUIDES, tokens.BINDING_WEIGHTS, hair_guides, weights)]
            if unreal:
                names.append((UNREAL_GUIDES, UNREAL_WEIGHTS, hair_guides, weights))
            if on_scalp is not None:
                names.append((tokens.BINDING_SCALP_VERTICES, tokens.BINDING_SCALP_WEIGHTS, *on_scalp))
            for index_name, weights_name, index, w in names:
                _primvar(render, spec, index_name, types.Int3Array, Vt.Vec3iArray.FromNumpy(index),
                         UsdGeom.Tokens.uniform)
                _primvar(render, spec, weights_name, types.Float3Array, Vt.Vec3fArray.FromNumpy(w),
                         UsdGeom.Tokens.uniform)
    return [(str(render.GetPath()), len(hair_guides)) for render, hair_guides, *_ in plans]
