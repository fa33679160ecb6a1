"""USD edge, input side: read shot stages into arrays and check them.

Every problem a user can cause raises UsdHairError naming the prim and property.
"""

from pathlib import Path

import numpy as np
from pxr import Ar, Sdf, Tf, Usd, UsdGeom

from . import paths, tokens
from .errors import UsdHairError
from .kernels.geometry import fan_triangulate


def _unreadable(path, exc):
    """The one-line reason a layer file that exists does not open: not USD, or truncated/corrupt."""
    with open(path, "rb") as f:
        head = f.read(8)
    detail = paths.describe(exc)[1]
    if not head:
        return f"{path}: is empty, not a USD file"
    if head.startswith(b"PXR-USDC"):
        return f"{path}: truncated or corrupt usdc file ({detail}); restore it or write it again"
    if head.startswith(b"#usda"):
        return f"{path}: corrupt usda file ({detail}); fix it or write it again"
    return f"{path}: not a USD file (it starts with neither '#usda' nor 'PXR-USDC')"


def _open_layer(path, sublayer_of=None):
    """Sdf.Layer at `path` (a file path), or UsdHairError naming it and what is wrong."""
    where = f"{path}" if sublayer_of is None else f"{sublayer_of}: its sublayer {path}"
    file = Path(path)
    if not file.exists():
        raise UsdHairError(f"{where}: no such file" if sublayer_of is None else
                           f"{where} does not exist; fix the subLayers path or restore the file")
    if file.is_dir():
        raise UsdHairError(f"{where}: is a folder, not a USD file")
    if Sdf.FileFormat.FindByExtension(file.suffix.lstrip(".") or "none") is None:
        raise UsdHairError(f"{where}: not a USD file extension (.usd, .usda, .usdc, .usdz)")
    try:
        layer = Sdf.Layer.FindOrOpen(str(file))
    except Tf.ErrorException as exc:
        why = _unreadable(file, exc)
        raise UsdHairError(why if sublayer_of is None else f"{sublayer_of}: sublayer {why}") from None
    except OSError as exc:
        raise UsdHairError(f"{where}: cannot read it ({exc.strerror})") from None
    if layer is None:
        raise UsdHairError(f"{where}: cannot open it as a USD layer")
    return layer


def layer_stack(path):
    """Every layer of the layer stack rooted at `path` (root first), opened; raises UsdHairError
    naming the layer when a sublayer is missing, unreadable or a cycle (USD only warns and
    goes on without it, so the result would silently miss data)."""
    opened = []

    def walk(layer, chain):
        opened.append(layer)
        for sub in layer.subLayerPaths:
            target = Sdf.ComputeAssetPathRelativeToLayer(layer, sub)
            resolved = Ar.GetResolver().Resolve(target)
            if not resolved and "://" not in target:
                seen = f" ({target})" if target != sub else ""
                raise UsdHairError(f"{layer.realPath or layer.identifier}: its sublayer @{sub}@ does not exist{seen}; "
                                   "fix the subLayers path or restore the file")
            child = _open_layer(str(resolved) or target, layer.realPath or layer.identifier)
            key = child.realPath or child.identifier
            if key in chain:
                raise UsdHairError(f"{layer.realPath or layer.identifier}: its sublayer @{sub}@ sublayers it again "
                                   "(a sublayer cycle); remove one of the two subLayers entries")
            walk(child, chain | {key})

    root = _open_layer(Path(path).absolute())
    walk(root, {root.realPath or root.identifier})
    return opened


def open_stage(path, sublayers=True):
    """Open a stage read-only in spirit: nothing here ever saves it.

    A missing file, a folder, a file that is not USD, a truncated or corrupt one, and (with
    `sublayers`) a missing, unreadable or cyclic sublayer are each a one-line UsdHairError
    naming the file. `check` passes sublayers=False: it reports those as findings."""
    # Kept alive: Stage.Open finds them in the layer registry.
    layers = layer_stack(path) if sublayers else [_open_layer(Path(path).absolute())]
    with paths.usd_errors(path, "opening the stage"):
        stage = Usd.Stage.Open(layers[0])
    if stage is None:
        raise UsdHairError(f"{path}: cannot open stage")
    return stage


def missing_sublayers(layer):
    """[(layer identifier, sublayer path as authored)] for every sublayer in `layer`'s sublayer tree
    (depth first, in order) that does not open: missing, unreadable or not a layer. Cycles are walked once."""
    missing, seen = [], set()

    def walk(current):
        seen.add(current.identifier)
        for path in current.subLayerPaths:
            try:
                sub = Sdf.Layer.FindOrOpenRelativeToLayer(current, path)
            except Tf.ErrorException:
                sub = None
            if sub is None:
                missing.append((current.identifier, path))
            elif sub.identifier not in seen:
                walk(sub)

    walk(layer)
    return missing


def refuse_instance_proxy(prim, what="a layer's overs"):
    """Refuse a prim inside an instance (an instance proxy): overs at its path never compose."""
    if not prim.IsInstanceProxy():
        return
    instance = prim.GetParent()
    while instance and not instance.IsInstance():
        instance = instance.GetParent()
    raise UsdHairError(f"{prim.GetPath()}: inside the instance {instance.GetPath()}, where {what} cannot reach; "
                       f"make {instance.GetPath()} non-instanceable (instanceable = false), or resolve the "
                       "prototype's source on its own")


def render_prims(stage, paths=()):
    """The BasisCurves prims with HairInterpolationAPI, or the ones named by `paths`.

    Render prims inside an instance are refused, named ones and found ones alike (the
    traversal looks inside instances to find them): the output's overs could not reach them.
    """
    if paths:
        prims = []
        for p in dict.fromkeys(paths):  # a prim named twice is resolved once
            prim = stage.GetPrimAtPath(p) if Sdf.Path.IsValidPathString(p) else None
            if not p:
                raise UsdHairError("--prim '': an empty prim path; give one like /World/Groom/Hair")
            if not prim:
                raise UsdHairError(f"{p}: no such prim on the stage")
            if not prim.HasAPI(tokens.INTERPOLATION_API):
                raise UsdHairError(f"{p}: has no {tokens.INTERPOLATION_API}; apply it to resolve this prim")
            prims.append(prim)
    else:
        prims = [p for p in stage.Traverse(Usd.TraverseInstanceProxies())
                 if p.IsA(UsdGeom.BasisCurves) and p.HasAPI(tokens.INTERPOLATION_API)]
        if not prims:
            raise UsdHairError(f"{stage.GetRootLayer().identifier}: no BasisCurves prim has {tokens.INTERPOLATION_API}")
    for prim in prims:
        refuse_instance_proxy(prim, "the output's overs")
    return prims


def _where(prim, prop):
    return f"{prim.GetPath()}.{prop}"


def read_counts(prim):
    """prim BasisCurves -> curveVertexCounts (C,) int64 at rest (the default value, else the earliest
    time sample), each at least 2. `fixed_counts` checks that they stay the same over frames."""
    attr = UsdGeom.BasisCurves(prim).GetCurveVertexCountsAttr()
    counts = attr.Get(Usd.TimeCode.Default())
    if counts is None and attr.GetNumTimeSamples():
        counts = attr.Get(Usd.TimeCode.EarliestTime())
    if counts is None:
        raise UsdHairError(f"{_where(prim, 'curveVertexCounts')}: not authored; a curves prim needs its CV counts")
    if len(counts) == 0:
        raise UsdHairError(f"{_where(prim, 'curveVertexCounts')}: empty (no curves: zero hairs); give the prim "
                           "its curves or leave it out (--prim)")
    counts = np.asarray(counts, dtype=np.int64)
    if (counts < 2).any():
        raise UsdHairError(f"{_where(prim, 'curveVertexCounts')}: curve {int(np.argmax(counts < 2))} has fewer than 2 CVs")
    return counts


def fixed_counts(prim, counts, frames=None):
    """Refuse time-sampled curveVertexCounts whose value on a frame differs from `counts` (the rest
    counts, from read_counts): the resolver keeps one topology. frames: (first, last) frame, or
    None for every time sample."""
    attr = UsdGeom.BasisCurves(prim).GetCurveVertexCountsAttr()
    times = attr.GetTimeSamples()
    if not times:
        return
    if frames is None:
        check = times
    else:  # the value held on the first frame, and every sample within the range
        check = [frames[0], *(t for t in times if frames[0] < t <= frames[1])]
    for t in check:
        value = np.asarray(attr.Get(t), dtype=np.int64)
        if np.array_equal(value, counts):
            continue
        if len(value) != len(counts):
            change = f"{len(value)} curves at frame {t:g}, {len(counts)} at rest"
        else:
            i = int(np.argmax(value != counts))
            change = f"curve {i} has {value[i]} CVs at frame {t:g}, {counts[i]} at rest"
        raise UsdHairError(f"{_where(prim, 'curveVertexCounts')}: time-sampled and changing ({change}); usdhair "
                           "keeps one topology over the frames: author the counts once, without changing time samples")


def read_points(prim, time, counts, what="points", dtype=np.float64):
    """prim's points at `time` as (P, 3) float64 (or dtype: float32 holds USD's points exactly),
    checked against counts and for NaN/inf."""
    value = UsdGeom.PointBased(prim).GetPointsAttr().Get(time)
    label = "default time" if time == Usd.TimeCode.Default() else f"frame {time.GetValue():g}"
    if value is None:
        raise UsdHairError(f"{_where(prim, 'points')}: no {what} at {label}")
    points = np.asarray(value, dtype=dtype).reshape(-1, 3)
    if len(points) != counts.sum():
        raise UsdHairError(
            f"{_where(prim, 'points')}: {len(points)} points at {label} but curveVertexCounts sums to "
            f"{int(counts.sum())}; author one point per CV")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise UsdHairError(f"{_where(prim, 'points')}: point {int(np.argmax(bad))} is not finite (NaN or inf) at {label}")
    return points


def points_sample_range(prim):
    """(first, last) time sample of the prim's points, or None when not animated."""
    times = UsdGeom.PointBased(prim).GetPointsAttr().GetTimeSamples()
    return (times[0], times[-1]) if times else None


def guides_rest_time(guides):
    """Default time if the guides author default points, else their earliest time sample."""
    attr = UsdGeom.PointBased(guides).GetPointsAttr()
    if attr.Get(Usd.TimeCode.Default()) is not None:
        return Usd.TimeCode.Default()
    times = attr.GetTimeSamples()
    if not times:
        raise UsdHairError(f"{_where(guides, 'points')}: not authored; the guides need points")
    return Usd.TimeCode(times[0])


def single_target(prim, rel_name, required):
    """The one prim a relationship targets, or None when unauthored and not required."""
    rel = prim.GetRelationship(rel_name)
    targets = rel.GetForwardedTargets() if rel else []
    if not targets:
        if required:
            raise UsdHairError(f"{_where(prim, rel_name)}: not authored; target the prim it needs")
        return None
    if len(targets) > 1:
        raise UsdHairError(f"{_where(prim, rel_name)}: {len(targets)} targets; it takes exactly one")
    target = prim.GetStage().GetPrimAtPath(targets[0])
    if not target:
        raise UsdHairError(f"{_where(prim, rel_name)}: targets {targets[0]}, which does not exist on the stage")
    return target


def guides_of(render):
    """The guides prim of a render prim: a BasisCurves with HairGuidesAPI."""
    guides = single_target(render, tokens.GUIDES, required=True)
    if not guides.IsA(UsdGeom.BasisCurves):
        raise UsdHairError(f"{_where(render, tokens.GUIDES)}: targets {guides.GetPath()}, which is a "
                           f"{guides.GetTypeName() or 'typeless prim'}, not BasisCurves")
    if not guides.HasAPI(tokens.GUIDES_API):
        raise UsdHairError(f"{_where(render, tokens.GUIDES)}: targets {guides.GetPath()}, which has no "
                           f"{tokens.GUIDES_API}; apply it to the guides prim")
    return guides


def read_primvar(prim, name, sizes, dtype):
    """An authored primvar flattened, with its interpolation, or None when unauthored.

    sizes: {interpolation: expected element count}; other interpolations are an error.
    """
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return None
    primvar = UsdGeom.Primvar(attr)
    value = primvar.ComputeFlattened(Usd.TimeCode.Default())
    if value is None:
        return None
    interp = primvar.GetInterpolation()
    if interp == UsdGeom.Tokens.varying:
        interp = UsdGeom.Tokens.vertex
    if interp not in sizes:
        raise UsdHairError(f"{_where(prim, name)}: interpolation '{interp}' is not supported; use one of "
                           f"{', '.join(sizes)}")
    array = np.asarray(value, dtype=dtype)
    if len(array) != sizes[interp]:
        raise UsdHairError(f"{_where(prim, name)}: {len(array)} values but {interp} interpolation on this prim "
                           f"needs {sizes[interp]}")
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise UsdHairError(f"{_where(prim, name)}: contains NaN or inf")
    return array, interp


def curve_sizes(counts):
    """Expected primvar lengths per interpolation on a curves prim with these counts."""
    return {UsdGeom.Tokens.constant: 1, UsdGeom.Tokens.uniform: len(counts), UsdGeom.Tokens.vertex: int(counts.sum())}


def local_to(prim_from, prim_to, time):
    """4x4 float64 (row-vector convention) taking prim_from's local space to prim_to's."""
    cache = UsdGeom.XformCache(time)
    a = np.array(cache.GetLocalToWorldTransform(prim_from))
    b = np.array(cache.GetLocalToWorldTransform(prim_to))
    return a @ np.linalg.inv(b)


def apply_transform(points, matrix):
    """points (P, 3), matrix 4x4 row-vector convention -> (P, 3)."""
    return points @ matrix[:3, :3] + matrix[3, :3]


def _mesh_target(prim, rel_name):
    """(UsdGeom.Mesh, 'prim.rel -> target' for messages) of an optional relationship to a Mesh, or None."""
    target = single_target(prim, rel_name, required=False)
    if target is None:
        return None
    where = f"{_where(prim, rel_name)} -> {target.GetPath()}"
    if not target.IsA(UsdGeom.Mesh):
        raise UsdHairError(f"{where}: not a Mesh")
    return UsdGeom.Mesh(target), where


def read_connectivity(guides, n_guides):
    """An authored hair:connectivity mesh as (T, 3) guide indices, or None."""
    found = _mesh_target(guides, tokens.CONNECTIVITY)
    if found is None:
        return None
    mesh, where = found
    fc = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], dtype=np.int64)
    fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], dtype=np.int64)
    if len(fc) == 0 or (fc != 3).any() or len(fvi) != 3 * len(fc):
        raise UsdHairError(f"{where}.faceVertexCounts: the connectivity mesh must be triangles only")
    if fvi.min() < 0 or fvi.max() >= n_guides:
        raise UsdHairError(f"{where}.faceVertexIndices: indices must be guide indices in [0, {n_guides})")
    return fvi.reshape(-1, 3)


def read_scalp(render, to_prim, time):
    """The hair:scalp mesh in to_prim's space as (vertices (V, 3), triangles (T, 3), tri_uv (T, 3, 2) or None), or None."""
    found = _mesh_target(render, tokens.SCALP)
    if found is None:
        return None
    mesh, where = found
    scalp = mesh.GetPrim()
    pts = mesh.GetPointsAttr().Get(time)
    fc = mesh.GetFaceVertexCountsAttr().Get()
    fvi = mesh.GetFaceVertexIndicesAttr().Get()
    if not pts or not fc or not fvi:
        raise UsdHairError(f"{where}: the scalp mesh needs points, faceVertexCounts and faceVertexIndices")
    vertices = apply_transform(np.asarray(pts, dtype=np.float64), local_to(scalp, to_prim, time))
    fvi = np.asarray(fvi, dtype=np.int64)
    corners = fan_triangulate(fc)  # positions in faceVertexIndices
    triangles = fvi[corners]
    st = UsdGeom.PrimvarsAPI(scalp).GetPrimvar("st")
    tri_uv = None
    if st and st.HasAuthoredValue():
        uv = np.asarray(st.ComputeFlattened(Usd.TimeCode.Default()), dtype=np.float64)
        interp = st.GetInterpolation()
        if interp == UsdGeom.Tokens.faceVarying and len(uv) == len(fvi):
            tri_uv = uv[corners]
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(uv) == len(vertices):
            tri_uv = uv[triangles]
        else:
            raise UsdHairError(f"{where}.primvars:st: {len(uv)} values with {interp} interpolation do not fit the mesh")
    return vertices, triangles, tri_uv


def animated_scalp(render):
    """render's hair:scalp Mesh prim when its points are time-sampled (more than one sample: a deforming
    skin the roots stay on), else None."""
    found = _mesh_target(render, tokens.SCALP)
    if found is None or found[0].GetPointsAttr().GetNumTimeSamples() < 2:
        return None
    return found[0].GetPrim()


def scalp_points(scalp, to_prim, time, n_vertices):
    """The scalp Mesh prim's points at `time` in to_prim's space, (V, 3) float64, checked: the rest
    count, finite."""
    value = UsdGeom.Mesh(scalp).GetPointsAttr().Get(time)
    points = np.asarray(value if value is not None else [], dtype=np.float64).reshape(-1, 3)
    label = f"frame {time.GetValue():g}"
    if len(points) != n_vertices:
        raise UsdHairError(f"{_where(scalp, 'points')}: {len(points)} points at {label} but {n_vertices} at rest; "
                           "the skin's topology must not change over the shot")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise UsdHairError(f"{_where(scalp, 'points')}: point {int(np.argmax(bad))} is not finite (NaN or inf) at {label}")
    return apply_transform(points, local_to(scalp, to_prim, time))


def frame_range(stage, guides, frames):
    """Integer frames to resolve: `frames` (start, end) checked against the data, or the stage's range."""
    samples = points_sample_range(guides)
    if frames is None:
        if stage.HasAuthoredTimeCodeRange():
            frames = (stage.GetStartTimeCode(), stage.GetEndTimeCode())
        elif samples:
            frames = samples
        else:
            raise UsdHairError(f"{stage.GetRootLayer().identifier}: no startTimeCode/endTimeCode and no animated "
                               "guides; pass --frames START-END")
    start, end = int(np.ceil(frames[0])), int(np.floor(frames[1]))
    if end < start:
        raise UsdHairError(f"frames {frames[0]:g}-{frames[1]:g}: empty range")
    if samples and (start < samples[0] or end > samples[1]):
        raise UsdHairError(f"{_where(guides, 'points')}: frames {start}-{end} are outside the data, which has "
                           f"time samples for {samples[0]:g}-{samples[1]:g}")
    return list(range(start, end + 1))
