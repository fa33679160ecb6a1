"""USD edge: the project's checks as UsdValidation validators (keyword "usdhair").

``register()`` (idempotent) registers them with ``UsdValidation.ValidationRegistry``
explicitly from Python; after it, any validation run that selects the keyword
``usdhair`` (``UsdValidation.ValidationContext(["usdhair"])``) runs them. Each validator
reuses the resolver's own readers (``stage``, ``controls``, ``colliders``), so a finding
says what the resolver would fail on, naming the prim and property.

``check(stage)`` runs them together with the stock USD validators and returns
``Finding``s; ``usdhair check`` is its front end (see docs/reference/validation.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdValidation

from . import colliders as colliders_
from . import controls
from . import stage as io
from . import tokens
from .errors import UsdHairError
from .motion import Motion, code

KEYWORD = tokens.VALIDATION_KEYWORD
OUTPUT_DOC_PREFIX = "usdhair resolve of "  # output.OutputLayer's layer documentation
STITCH_DOC_PREFIX = "usdhair stitch of "  # farm.stitch's clip set: its samples come through value clips

_Error = UsdValidation.ValidationErrorType.Error
_Warn = UsdValidation.ValidationErrorType.Warn


def _site(prim, prop=None):
    path = prim.GetPath() if prop is None else prim.GetPath().AppendProperty(prop)
    return UsdValidation.ValidationErrorSite(prim.GetStage(), path)


def _error(name, prim, message, prop=None, kind=_Error):
    return UsdValidation.ValidationError(name, kind, [_site(prim, prop)], message)


def _is_render(prim):
    return prim.HasAPI(tokens.INTERPOLATION_API)


def _is_guides(prim):
    return prim.HasAPI(tokens.GUIDES_API)


def _guarded(name, prim, fn):
    """Run fn(); a UsdHairError becomes one validation error (its message names prim.property)."""
    try:
        fn()
    except UsdHairError as exc:
        return [_error(name, prim, str(exc))]
    return []


def _counts(prim):
    return io.read_counts(prim)


def _attr_times(prim, *names):
    """Default time plus every time sample of the named attributes."""
    times = {Usd.TimeCode.Default()}
    for n in names:
        attr = prim.GetAttribute(n)
        if attr:
            times.update(Usd.TimeCode(t) for t in attr.GetTimeSamples())
    return sorted(times, key=lambda t: (not t.IsDefault(), t.GetValue() if not t.IsDefault() else 0))


# ---- prim validators -----------------------------------------------------------------------------

def guides_relationship(prim, time_range=None):
    """hair:guides on a HairInterpolationAPI prim resolves to one BasisCurves with HairGuidesAPI."""
    if not _is_render(prim):
        return []
    if not prim.IsA(UsdGeom.BasisCurves):
        return [_error("NotBasisCurves", prim, f"{prim.GetPath()}: has {tokens.INTERPOLATION_API} but is a "
                       f"{prim.GetTypeName() or 'typeless prim'}, not BasisCurves")]
    return _guarded("GuidesRelationship", prim, lambda: io.guides_of(prim))


def _stage_range(stage):
    """(start, end) time codes of the stage, or None when it authors none."""
    return (stage.GetStartTimeCode(), stage.GetEndTimeCode()) if stage.HasAuthoredTimeCodeRange() else None


def curve_vertex_counts(prim, time_range=None):
    """curveVertexCounts of guides and render prims: authored, >= 2 CVs a curve, the same on every
    frame of the stage's range (on every time sample when the stage has no range)."""
    if not prim.IsA(UsdGeom.BasisCurves) or not (_is_render(prim) or _is_guides(prim)):
        return []
    try:
        io.fixed_counts(prim, _counts(prim), _stage_range(prim.GetStage()))
    except UsdHairError as exc:
        return [_error("CurveVertexCounts", prim, str(exc), "curveVertexCounts")]
    return []


def instance_proxy(prim, time_range=None):
    """A render prim inside an instance: the output layer's overs at its path would never compose."""
    if not _is_render(prim) or not prim.IsInstanceProxy():
        return []
    try:
        io.refuse_instance_proxy(prim, "the output's overs")
    except UsdHairError as exc:
        return [_error("InstanceProxy", prim, str(exc))]
    return []


def primvar_lengths(prim, time_range=None):
    """clumpId, clumpValue, clumpFalloff (guides), clumpBlend and the binding (render), the skin binding (both):
    length fits interpolation."""
    errors = []
    if not prim.IsA(UsdGeom.BasisCurves) or not (_is_render(prim) or _is_guides(prim)):
        return errors
    try:
        counts = _counts(prim)
    except UsdHairError:
        return errors  # curve_vertex_counts reports it
    sizes = io.curve_sizes(counts)
    no_vertex = {k: v for k, v in sizes.items() if k != UsdGeom.Tokens.vertex}
    checks = []
    uniform = {UsdGeom.Tokens.uniform: len(counts)}
    skin_binding = [(tokens.BINDING_SCALP_VERTICES, uniform, np.int64), (tokens.BINDING_SCALP_WEIGHTS, uniform, np.float64)]
    if _is_guides(prim):
        checks += [(tokens.CLUMP_ID, sizes, np.int64), (tokens.CLUMP_VALUE, sizes, np.float64),
                   (tokens.CLUMP_FALLOFF, no_vertex, np.float64)] + skin_binding
    if _is_render(prim):
        checks += [(tokens.CLUMP_BLEND, sizes, np.float64)]
        checks += [(tokens.BINDING_GUIDES, uniform, np.int64), (tokens.BINDING_WEIGHTS, uniform, np.float64)]
        checks += [] if _is_guides(prim) else skin_binding
    for name, expected, dtype in checks:
        try:
            found = io.read_primvar(prim, name, expected, dtype)
            if found is not None and name in (tokens.CLUMP_VALUE, tokens.CLUMP_BLEND):
                if (found[0] < 0).any() or (found[0] > 1).any():
                    raise UsdHairError(f"{prim.GetPath()}.{name}: values must lie in [0, 1]")
            if found is not None and name == tokens.CLUMP_FALLOFF and (found[0] < 0).any():
                raise UsdHairError(f"{prim.GetPath()}.{name}: values must be >= 0")
        except UsdHairError as exc:
            errors.append(_error("PrimvarLength", prim, str(exc), name))
    return errors


def clump_curves(prim, time_range=None):
    """hair:clumpCurves: indices in range, no duplicates, each clump curve's id shared by some other guide."""
    if not _is_guides(prim) or not prim.IsA(UsdGeom.BasisCurves):
        return []
    attr = prim.GetAttribute(tokens.CLUMP_CURVES)
    if not attr or not attr.HasAuthoredValue():
        return []

    def run():
        counts = _counts(prim)
        # normalized CV index stands in for arc length: only the checks matter here
        guide_u = np.concatenate([np.linspace(0.0, 1.0, int(c)) for c in counts])
        controls.clump_pull(prim, counts, guide_u)

    return [_error("ClumpCurves", prim, e.GetMessage(), tokens.CLUMP_CURVES)
            for e in _guarded("ClumpCurves", prim, run)]


def break_distances(prim, time_range=None):
    """hair:breakDistance:min/max: >= 0 and min <= max, at default time and at every time sample."""
    if not _is_render(prim):
        return []
    bd = controls.BreakDistances(prim)
    if not bd.authored:
        return []
    for t in _attr_times(prim, tokens.BREAK_MIN, tokens.BREAK_MAX):
        try:
            bd.at(t)
        except UsdHairError as exc:
            return [_error("BreakDistances", prim, str(exc), tokens.BREAK_MIN)]
    return []


def manual_weights(prim, time_range=None):
    """hair:weights: one triple per (connectivity triangle, guide CV), finite and >= 0, at every time sample."""
    if not _is_guides(prim) or not controls.ManualWeights.authored(prim):
        return []

    def run():
        counts = _counts(prim)
        tris = io.read_connectivity(prim, len(counts))
        w = controls.ManualWeights(prim, counts, 0 if tris is None else len(tris), tris is not None)
        for t in prim.GetAttribute(tokens.WEIGHTS).GetTimeSamples():
            w.at(Usd.TimeCode(t))

    return [_error("Weights", prim, e.GetMessage(), tokens.WEIGHTS) for e in _guarded("Weights", prim, run)]


def colliders(prim, time_range=None):
    """hair:colliders resolve to Meshes (or prims with Meshes under them) that have faces and finite points."""
    if not _is_render(prim):
        return []
    rel = prim.GetRelationship(tokens.COLLIDERS)
    if not rel or not rel.GetForwardedTargets():
        return []

    def run():
        c = colliders_.Colliders(prim)
        stage = prim.GetStage()
        c.geometry(stage.GetStartTimeCode() if stage.HasAuthoredTimeCodeRange() else Usd.TimeCode.Default().GetValue())

    return [_error("Colliders", prim, e.GetMessage(), tokens.COLLIDERS) for e in _guarded("Colliders", prim, run)]


def connectivity(prim, time_range=None):
    """hair:connectivity targets a triangles-only Mesh whose faceVertexIndices are guide indices."""
    if not _is_guides(prim):
        return []
    rel = prim.GetRelationship(tokens.CONNECTIVITY)
    if not rel or not rel.GetForwardedTargets():
        return []

    def run():
        io.read_connectivity(prim, len(_counts(prim)))

    return [_error("Connectivity", prim, e.GetMessage(), tokens.CONNECTIVITY)
            for e in _guarded("Connectivity", prim, run)]


def finite_points(prim, time_range=None):
    """Render and guide points: one per CV and finite, at default time and at every time sample."""
    if not prim.IsA(UsdGeom.BasisCurves) or not (_is_render(prim) or _is_guides(prim)):
        return []
    try:
        counts = _counts(prim)
    except UsdHairError:
        return []  # primvar_lengths reports it
    attr = UsdGeom.PointBased(prim).GetPointsAttr()
    times = ([Usd.TimeCode.Default()] if attr.Get(Usd.TimeCode.Default()) is not None else [])
    times += [Usd.TimeCode(t) for t in attr.GetTimeSamples()]
    if not times:
        return [_error("FinitePoints", prim, f"{prim.GetPath()}.points: not authored", "points")]
    for t in times:
        try:
            io.read_points(prim, t, counts)
        except UsdHairError as exc:
            return [_error("FinitePoints", prim, str(exc), "points")]
    return []


# ---- stage validators ----------------------------------------------------------------------------

def sublayers(stage, time_range=None):
    """Every sublayer of the root layer (and of its sublayers) opens: USD only warns and skips a
    missing one, and the composed stage silently lacks its data."""
    errors = []
    for identifier, path in io.missing_sublayers(stage.GetRootLayer()):
        layer = Sdf.Layer.Find(identifier)
        site = UsdValidation.ValidationErrorSite(stage, Sdf.Path.absoluteRootPath, layer)
        errors.append(UsdValidation.ValidationError(
            "Sublayers", _Error, [site], f"{identifier}: sublayer @{path}@ is missing or does not open; fix the "
            "path or remove it from subLayers"))
    return errors


# ---- a resolved output layered onto its shot ----------------------------------

def _output_layers(stage):
    """The usdhair output layers among the root layer's sublayers (by their documentation)."""
    found = []
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        if layer.documentation.startswith((OUTPUT_DOC_PREFIX, STITCH_DOC_PREFIX)):
            found.append(layer)
    return found


def resolved_output(stage, time_range=None):
    """A usdhair output layer: its time metadata matches the shot's; points and extent sampled on every frame."""
    errors = []
    for layer in _output_layers(stage):
        def err(message, path=None, kind=_Error):
            path = Sdf.Path.absoluteRootPath if path is None else path
            site = UsdValidation.ValidationErrorSite(stage, path, layer)
            errors.append(UsdValidation.ValidationError("ResolvedOutput", kind, [site], f"{layer.identifier}: {message}"))

        for key, ours in (("timeCodesPerSecond", stage.GetTimeCodesPerSecond()),
                          ("framesPerSecond", stage.GetFramesPerSecond())):
            theirs = getattr(layer, key)
            if not layer.pseudoRoot.HasInfo(key) or theirs != ours:
                err(f"{key} {theirs:g} but the shot's is {ours:g}; USD rescales the hair's time samples "
                    "(resolve again against this shot)")
        if not (layer.HasStartTimeCode() and layer.HasEndTimeCode()):
            err("no startTimeCode/endTimeCode; a resolved output records its frame range")
            continue
        start, end = layer.startTimeCode, layer.endTimeCode
        if stage.HasAuthoredTimeCodeRange() and (start < stage.GetStartTimeCode() or end > stage.GetEndTimeCode()):
            err(f"frames {start:g}-{end:g} reach outside the shot's {stage.GetStartTimeCode():g}-"
                f"{stage.GetEndTimeCode():g}", kind=_Warn)
        motion = Motion.from_layer(layer)
        frames = {code(t) for t in motion.times(range(int(np.ceil(start)), int(np.floor(end)) + 1))}
        stitched = layer.documentation.startswith(STITCH_DOC_PREFIX)
        specs = Sdf.Layer.FindOrOpenRelativeToLayer(layer, layer.subLayerPaths[0]) if stitched else layer
        overs = []
        specs.Traverse(Sdf.Path.absoluteRootPath,
                       lambda p: overs.append(p) if p.IsPrimPropertyPath() and p.name == "points" else None)
        if not overs:
            err("no points; not a resolved output")
        for points_path in overs:
            prim_path = points_path.GetPrimPath()
            extent_path = prim_path.AppendProperty("extent")
            if stitched:  # the clips' samples, as composed
                p_times, e_times = (set(stage.GetAttributeAtPath(p).GetTimeSamples()) if stage.GetAttributeAtPath(p)
                                    else set() for p in (points_path, extent_path))
            else:
                p_times = set(layer.ListTimeSamplesForPath(points_path))
                e_times = set(layer.ListTimeSamplesForPath(extent_path))
            missing = sorted(frames - p_times)
            if missing:
                err(f"{points_path}: no time sample at frame(s) {', '.join(f'{f:g}' for f in missing[:5])}"
                    f"{' ...' if len(missing) > 5 else ''} of {start:g}-{end:g}", prim_path)
            no_extent = sorted(p_times - e_times)
            if no_extent:
                err(f"{extent_path}: no extent at frame(s) {', '.join(f'{f:g}' for f in no_extent[:5])}"
                    f"{' ...' if len(no_extent) > 5 else ''}; every points sample needs its extent", prim_path)
            velocities_path = prim_path.AppendProperty("velocities")
            if motion.velocities or specs.GetAttributeAtPath(velocities_path) is not None:
                _check_velocities(stage, layer, points_path, velocities_path, sorted(p_times), stitched, err)
            prim = stage.GetPrimAtPath(prim_path)
            if layer == stage.GetRootLayer():
                continue  # checked alone: nothing to compose onto (use --shot or the layered root)
            if not prim or not prim.IsA(UsdGeom.BasisCurves):
                err(f"{prim_path}: the output's over composes onto no BasisCurves in the shot", prim_path)
        _check_cameras(stage, motion, err)
    return errors


def _check_velocities(stage, layer, points_path, velocities_path, times, stitched, err):
    """velocities at every points sample, one per point, finite."""
    attrs = {p: stage.GetAttributeAtPath(p) for p in (points_path, velocities_path)} if stitched else {}
    have = {p: set(attrs[p].GetTimeSamples() if attrs.get(p) else []) if stitched else
            set(layer.ListTimeSamplesForPath(p)) for p in (points_path, velocities_path)}

    def sample(path, t):
        if t not in have[path]:
            return None
        return attrs[path].Get(t) if stitched else layer.QueryTimeSample(path, t)

    prim_path = points_path.GetPrimPath()
    for t in times:
        v = sample(velocities_path, t)
        if v is None:
            err(f"{velocities_path}: no sample at time {t:g}; every points sample needs its velocities "
                "(resolve again with --velocities)", prim_path)
            return
        p = sample(points_path, t)
        if len(v) != len(p):
            err(f"{velocities_path}: {len(v)} velocities at time {t:g} but {len(p)} points; one velocity per point "
                "(resolve again)", prim_path)
            return
        if not np.isfinite(np.asarray(v)).all():
            err(f"{velocities_path}: NaN or inf at time {t:g} (resolve again)", prim_path)
            return


def _check_cameras(stage, motion, err):
    """A camera whose shutter (UsdGeomCamera shutter:open/close, frames) is wider than the samples written:
    the renderer blurs the hair over times the output has no samples for."""
    lo, hi = motion.shutter or (0.0, 0.0)
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Camera):
            continue
        camera = UsdGeom.Camera(prim)
        opens, closes = camera.GetShutterOpenAttr().Get() or 0.0, camera.GetShutterCloseAttr().Get() or 0.0
        if opens >= lo and closes <= hi:
            continue
        written = f"--shutter={lo:g},{hi:g}" if motion.shutter else "no --shutter (samples at whole frames only)"
        fix = f"resolve again with --shutter={min(opens, lo):g},{max(closes, hi):g}"
        if motion.velocities:
            err(f"{prim.GetPath()}: shutter {opens:g} to {closes:g} is wider than the hair's samples "
                f"({written}); a renderer that blurs from velocities extrapolates the rest, one that blurs "
                f"from samples does not ({fix})", prim.GetPath(), kind=UsdValidation.ValidationErrorType.Info)
        else:
            err(f"{prim.GetPath()}: shutter {opens:g} to {closes:g} is wider than the hair's samples ({written}): "
                f"the hair is not blurred over the rest ({fix}, or add --velocities)", prim.GetPath(), kind=_Warn)


# ---- registration --------------------------------------------------------------------------------

PRIM_VALIDATORS = {
    "GuidesRelationship": guides_relationship,
    "CurveVertexCounts": curve_vertex_counts,
    "InstanceProxy": instance_proxy,
    "PrimvarLengths": primvar_lengths,
    "ClumpCurves": clump_curves,
    "BreakDistances": break_distances,
    "Weights": manual_weights,
    "Colliders": colliders,
    "Connectivity": connectivity,
    "FinitePoints": finite_points,
}
STAGE_VALIDATORS = {"Sublayers": sublayers, "ResolvedOutput": resolved_output}

NAMES = tuple(f"{KEYWORD}:{n}" for n in (*PRIM_VALIDATORS, *STAGE_VALIDATORS))


def _safe(fn):
    """A task function never raises into USD: an unexpected exception becomes one error finding."""
    def task(obj, time_range=None):
        try:
            return fn(obj, time_range)
        except UsdHairError as exc:
            kind = obj if isinstance(obj, Usd.Prim) else obj.GetPseudoRoot()
            return [_error(fn.__name__, kind, str(exc))]
        except Exception as exc:  # noqa: BLE001 - reported, not swallowed
            kind = obj if isinstance(obj, Usd.Prim) else obj.GetPseudoRoot()
            return [_error("InternalError", kind, f"{fn.__name__} failed: {type(exc).__name__}: {exc}")]
    task.__name__ = fn.__name__
    return task


def register():
    """Register the usdhair validators with UsdValidation (idempotent); returns their names."""
    registry = UsdValidation.ValidationRegistry()
    for table, explicit, from_plugin in (
            (PRIM_VALIDATORS, registry.RegisterPrimValidator, registry.RegisterPluginPrimValidator),
            (STAGE_VALIDATORS, registry.RegisterStageValidator, registry.RegisterPluginStageValidator)):
        for short, fn in table.items():
            name = f"{KEYWORD}:{short}"
            if registry.HasValidator(name):
                continue
            if registry.GetValidatorMetadata(name) is not None:
                # declared in a plugInfo.json "Validators" entry: metadata is already known
                from_plugin(name, _safe(fn))
            else:
                doc = tokens.VALIDATORS[short]
                meta = UsdValidation.ValidatorMetadata(name=name, keywords=[KEYWORD], doc=doc)
                explicit(meta, _safe(fn))
    return NAMES


register()  # importing this module registers the validators (usdhair/__init__.py relies on it)


# ---- running -------------------------------------------------------------------------------------

@dataclass
class Finding:
    severity: str  # "error", "warning" or "info"
    validator: str
    path: str  # prim (or property) path, "/" for the stage
    message: str
    stage: str

    def line(self):
        """`STAGE: SEVERITY: PATH: MESSAGE [VALIDATOR]`, saying each thing once: PATH is left out when
        the message starts with it (usdhair's messages name prim.property, or their layer, first)."""
        message = self.message.removeprefix(f"{self.stage}: ")
        prim = self.path.split(".")[0]
        if prim == "/":
            named = self.validator.startswith(f"{KEYWORD}:")
        else:
            named = message.startswith(prim) and message[len(prim):len(prim) + 1] in ("", ".", ":")
        where = "" if named else f"{self.path}: "
        return f"{self.stage}: {self.severity}: {where}{message} [{self.validator}]"

    def as_dict(self):
        return asdict(self)


_SEVERITY = {_Error: "error", _Warn: "warning", UsdValidation.ValidationErrorType.Info: "info"}


def _finding(error, stage_label):
    sites = error.GetSites()
    path = "/"
    for site in sites:
        if site.IsProperty():
            path = str(site.GetProperty().GetPath())
            break
        if site.IsPrim():
            path = str(site.GetPrim().GetPath())
            break
        if site.GetPrimSpec():
            path = str(site.GetPrimSpec().path)
            break
    validator = error.GetValidator()
    name = validator.GetMetadata().name if validator else ""
    short = name.rpartition(":")[2]
    validator = f"{name}.{error.GetName()}" if name and error.GetName() != short else name or error.GetName()
    return Finding(_SEVERITY.get(error.GetType(), "info"), validator, path, error.GetMessage(), stage_label)


def validators(stock=True):
    """The validators `check` runs: the usdhair ones and, with stock, every other registered validator."""
    register()
    registry = UsdValidation.ValidationRegistry()
    names = list(NAMES)
    if stock:
        names += [m.name for m in registry.GetAllValidatorMetadata()
                  if not m.isSuite and m.name not in NAMES and not str(m.name).startswith(f"{KEYWORD}:")
                  and "usdz" not in str(m.name).lower() and "Package" not in str(m.name)]
    return registry.GetOrLoadValidatorsByName(sorted(set(names)))


def check(stage, label=None, stock=True):
    """Run the validators on a Usd.Stage; returns a list of Findings (errors first)."""
    label = label or stage.GetRootLayer().identifier
    context = UsdValidation.ValidationContext(validators(stock))
    findings = [_finding(e, label) for e in context.Validate(stage) if not e.HasNoError()]
    order = {"error": 0, "warning": 1, "info": 2}
    return sorted(findings, key=lambda f: (order[f.severity], f.path, f.validator))


def output_shot(path):
    """When `path` is a usdhair output layer (a resolve output, a stitched clip set): the shot a resolve
    output names in its documentation when that file exists, else "" (a clip set names none); None for
    any other file, or one that does not open as a layer (open_for_check then says why)."""
    try:
        layer = Sdf.Layer.FindOrOpen(str(Path(path).absolute()))
    except Tf.ErrorException:
        return None
    if layer is None or not layer.documentation.startswith((OUTPUT_DOC_PREFIX, STITCH_DOC_PREFIX)):
        return None
    named = layer.documentation.removeprefix(OUTPUT_DOC_PREFIX)
    return named if layer.documentation.startswith(OUTPUT_DOC_PREFIX) and Path(named).is_file() else ""


def open_for_check(path, shot=None):
    """A stage to check: `path` alone, or with `shot` an in-memory root sublayering the output over the shot."""
    if shot is None:
        return io.open_stage(path, sublayers=False)  # a missing sublayer is a finding of its own
    shot_stage = io.open_stage(shot)
    out = io.layer_stack(path)[0]  # a file that is no USD layer (or lost a sublayer): one line naming it
    if not out.documentation.startswith((OUTPUT_DOC_PREFIX, STITCH_DOC_PREFIX)):
        raise UsdHairError(f"{path}: not a usdhair resolve output (its documentation does not start with "
                           f"'{OUTPUT_DOC_PREFIX.strip()}'); --shot takes the output of usdhair resolve")
    root = Sdf.Layer.CreateAnonymous("usdhair_check.usda")
    root.subLayerPaths.append(out.identifier)
    root.subLayerPaths.append(shot_stage.GetRootLayer().identifier)
    root.timeCodesPerSecond = shot_stage.GetTimeCodesPerSecond()
    root.framesPerSecond = shot_stage.GetFramesPerSecond()
    if shot_stage.HasAuthoredTimeCodeRange():
        root.startTimeCode, root.endTimeCode = shot_stage.GetStartTimeCode(), shot_stage.GetEndTimeCode()
    root.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(shot_stage))
    root.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(shot_stage))
    if shot_stage.GetRootLayer().defaultPrim:
        root.defaultPrim = shot_stage.GetRootLayer().defaultPrim
    return Usd.Stage.Open(root)
