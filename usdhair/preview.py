"""`usdhair preview`: render one frame of the composed stage (shot + output layer) to an image.

USD edge: reads the stage into arrays and hands them to ``kernels.render``; writes the image
with OpenImageIO (format by extension). The stage read is the shot with the output layer
sublayered on top, in memory (an anonymous root layer: sublayers [OUTPUT, STAGE]); nothing is
written but the image.
"""

import tempfile
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from . import tokens
from .errors import UsdHairError
from .kernels import render as rk
from .stage import open_stage

EXTENSIONS = {".png", ".exr", ".jpg", ".jpeg"}
DEBUG_CLUMP_ID = "primvars:hair:debug:clumpId"
DEBUG_BLEND = "primvars:hair:debug:clumpBlend"
COLOR_BY = ("none", "clump", "blend")
# What --compare's "off" side blocks: every interpolation control, so it is the plain
# barycentric interpolation of the guides (binding and connectivity are kept).
OFF_GUIDES = (tokens.CLUMP_ID, tokens.CLUMP_CURVES, tokens.CLUMP_VALUE, tokens.WEIGHTS)
OFF_RENDER = (tokens.CLUMP_BLEND, tokens.BREAK_MIN, tokens.BREAK_MAX)
OFF_RENDER_RELS = (tokens.COLLIDERS,)


def parse_size(text):
    """'WxH' -> (W, H) positive ints; UsdHairError otherwise."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsdHairError(f"--size '{text}': not WIDTHxHEIGHT (e.g. 512x512)") from None
    if w <= 0 or h <= 0 or w * h > 16384 * 16384:
        raise UsdHairError(f"--size '{text}': width and height must be positive (and not huge)")
    return w, h


def check_image_path(path):
    ext = Path(path).suffix.lower()
    if ext not in EXTENSIONS:
        raise UsdHairError(f"{path}: unknown image format '{ext or '(none)'}'; use .png, .exr or .jpg")
    if not Path(path).absolute().parent.is_dir():
        raise UsdHairError(f"{path}: folder {Path(path).absolute().parent} does not exist")


def composed(stage_path, output_layer=None):
    """The shot with output_layer (if any) sublayered on top, in an anonymous root layer."""
    shot = open_stage(stage_path)
    if output_layer is None:
        return shot
    if not Path(output_layer).is_file():
        raise UsdHairError(f"{output_layer}: --output-layer does not exist (run usdhair resolve first)")
    root = Sdf.Layer.CreateAnonymous("preview.usda")
    shot_root = shot.GetRootLayer()
    root.timeCodesPerSecond = shot.GetTimeCodesPerSecond()
    root.framesPerSecond = shot.GetFramesPerSecond()
    if shot_root.HasStartTimeCode():
        root.startTimeCode = shot_root.startTimeCode
    if shot_root.HasEndTimeCode():
        root.endTimeCode = shot_root.endTimeCode
    root.subLayerPaths = [str(Path(output_layer).absolute()), shot_root.identifier]
    stage = Usd.Stage.Open(root)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(shot))
    return stage


def _render_prims(stage):
    return [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)
            and tokens.INTERPOLATION_API in p.GetAppliedSchemas()]


def _check_frame(stage, prims, frame, output_layer):
    if output_layer is not None:
        layer = Sdf.Layer.FindOrOpen(str(Path(output_layer).absolute()))
        for p in prims:
            attr = layer.GetAttributeAtPath(p.GetPath().AppendProperty("points"))
            if attr is None:
                continue
            times = layer.ListTimeSamplesForPath(attr.path)
            if frame not in times:
                lo, hi = (min(times), max(times)) if times else (None, None)
                raise UsdHairError(f"{output_layer}: {p.GetPath()}.points has no time sample at frame {frame:g} "
                                   f"(it holds frames {lo:g}-{hi:g}); resolve that frame first"
                                   if times else f"{output_layer}: {p.GetPath()}.points has no time samples")
        return
    lo, hi = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    if stage.HasAuthoredTimeCodeRange() and not lo <= frame <= hi:
        raise UsdHairError(f"frame {frame:g} is outside the stage's time codes {lo:g}-{hi:g}")


def _world_points(prim, frame, xcache):
    pts = np.asarray(UsdGeom.PointBased(prim).GetPointsAttr().Get(frame), dtype=np.float64).reshape(-1, 3)
    m = np.asarray(xcache.GetLocalToWorldTransform(prim), dtype=np.float64)
    return pts @ m[:3, :3] + m[3, :3], m


def gather(stage, frame, color_by="none"):
    """-> (hair list, mesh list, (lo, hi) hair bounds) for kernels.render at `frame`."""
    xcache = UsdGeom.XformCache(frame)
    hair, meshes = [], []
    for prim in _render_prims(stage):
        if UsdGeom.Imageable(prim).ComputeVisibility(frame) == UsdGeom.Tokens.invisible:
            continue
        curves = UsdGeom.BasisCurves(prim)
        counts = np.asarray(curves.GetCurveVertexCountsAttr().Get(frame) or [], dtype=np.int64)
        pts, m = _world_points(prim, frame, xcache)
        if len(pts) != counts.sum():
            raise UsdHairError(f"{prim.GetPath()}.points: {len(pts)} points but curveVertexCounts sum to "
                               f"{counts.sum()} at frame {frame:g}")
        widths = curves.GetWidthsAttr().Get(frame)
        scale = float(np.cbrt(abs(np.linalg.det(m[:3, :3])))) or 1.0
        if widths is not None and len(widths) in (1, len(pts)):
            widths = np.broadcast_to(np.asarray(widths, dtype=np.float64) * scale, (len(pts),))
        elif widths is not None and len(widths) == len(counts):
            widths = np.repeat(np.asarray(widths, dtype=np.float64), counts) * scale
        else:
            widths = None
        colors = None
        if color_by != "none":
            name = DEBUG_CLUMP_ID if color_by == "clump" else DEBUG_BLEND
            attr = prim.GetAttribute(name)
            value = attr.Get(frame) if attr else None
            if value is None or len(value) != len(pts):
                raise UsdHairError(f"{prim.GetPath()}.{name}: not authored for frame {frame:g} (--color-by "
                                   f"{color_by} needs it); resolve with --debug-primvars and pass that "
                                   "output as --output-layer")
            value = np.asarray(value)
            colors = rk.hue_colors(value) if color_by == "clump" else rk.blend_colors(value)
        hair.append((pts, counts, widths, colors))
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        img = UsdGeom.Imageable(prim)
        if img.ComputePurpose() == UsdGeom.Tokens.guide or img.ComputeVisibility(frame) == UsdGeom.Tokens.invisible:
            continue
        mesh = UsdGeom.Mesh(prim)
        fvc = np.asarray(mesh.GetFaceVertexCountsAttr().Get(frame) or [], dtype=np.int64)
        fvi = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(frame) or [], dtype=np.int64)
        if not len(fvc) or fvc.sum() != len(fvi):
            continue
        pts, _ = _world_points(prim, frame, xcache)
        # Fan-triangulate every face: (first, j, j + 1) for j in 1 .. count - 2.
        starts = np.concatenate([[0], np.cumsum(fvc)[:-1]])
        n_tri = np.maximum(fvc - 2, 0)
        face = np.repeat(np.arange(len(fvc)), n_tri)
        j = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
        tri = np.stack([fvi[starts[face]], fvi[starts[face] + j], fvi[starts[face] + j + 1]], axis=1)
        if len(tri) and tri.max() < len(pts):
            meshes.append((pts, tri))
    if hair:
        allp = np.concatenate([h[0] for h in hair])
    elif meshes:
        allp = np.concatenate([m[0] for m in meshes])
    else:
        raise UsdHairError("nothing to render: no render hairs (HairInterpolationAPI) and no meshes on the stage")
    return hair, meshes, (allp.min(axis=0), allp.max(axis=0))


def camera_for(stage, camera_path, frame, size, bounds):
    width, height = size
    if camera_path is None:
        return rk.Camera.framing(*bounds, aspect=width / height, up_axis=UsdGeom.GetStageUpAxis(stage))
    prim = stage.GetPrimAtPath(camera_path)
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise UsdHairError(f"--camera {camera_path}: no UsdGeom.Camera prim at that path")
    gf = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(frame))
    if gf.projection != gf.Perspective:
        raise UsdHairError(f"--camera {camera_path}: only perspective cameras are supported")
    tan_x = 0.5 * gf.horizontalAperture / gf.focalLength
    tan_y = 0.5 * gf.verticalAperture / gf.focalLength
    # Fit the aperture into the image like a renderer does (fill horizontally, keep pixels square).
    tan_y = tan_x * height / width
    return rk.Camera.from_matrix(np.asarray(gf.transform), tan_x, tan_y)


def render_stage(stage_path, frame, size, output_layer=None, camera=None, color_by="none", supersample=2,
                 bounds=None):
    """-> ((H, W, 3) float32 image, the hair bounds used for framing)."""
    if color_by not in COLOR_BY:
        raise UsdHairError(f"--color-by {color_by}: use one of {', '.join(COLOR_BY)}")
    stage = composed(stage_path, output_layer)
    prims = _render_prims(stage)
    _check_frame(stage, prims, frame, output_layer)
    hair, meshes, own_bounds = gather(stage, frame, color_by)
    bounds = own_bounds if bounds is None else bounds
    cam = camera_for(stage, camera, frame, size, bounds)
    return rk.render(cam, size[0], size[1], hair, meshes, supersample=supersample), bounds


def _controls_off(stage_path, folder):
    """Write folder/off.usda: the shot with every interpolation control blocked (see OFF_*)."""
    shot = open_stage(stage_path)
    layer = Sdf.Layer.CreateNew(str(Path(folder) / "off.usda"))
    layer.subLayerPaths = [shot.GetRootLayer().identifier]
    layer.timeCodesPerSecond = shot.GetTimeCodesPerSecond()
    layer.framesPerSecond = shot.GetFramesPerSecond()
    if shot.HasAuthoredTimeCodeRange():
        layer.startTimeCode, layer.endTimeCode = shot.GetStartTimeCode(), shot.GetEndTimeCode()
    edit = Usd.Stage.Open(layer)
    edit.SetEditTarget(layer)
    for prim in shot.Traverse():
        schemas = prim.GetAppliedSchemas()
        names = OFF_GUIDES if tokens.GUIDES_API in schemas else OFF_RENDER if tokens.INTERPOLATION_API in schemas else ()
        for name in names:
            attr = edit.GetPrimAtPath(prim.GetPath()).GetAttribute(name)
            if attr and attr.HasAuthoredValue():
                attr.Block()
        if tokens.INTERPOLATION_API in schemas:
            for name in OFF_RENDER_RELS:
                rel = edit.GetPrimAtPath(prim.GetPath()).GetRelationship(name)
                if rel and rel.HasAuthoredTargets():
                    rel.SetTargets([])  # an explicit empty list: no colliders
    layer.Save()
    return layer.realPath


def preview(stage_path, image, frame, output_layer=None, camera=None, size=(512, 512), color_by="none",
            compare=False, supersample=2):
    """Render `frame` to `image` (.png/.exr/.jpg). compare: controls off (left) vs on (right), each
    `size`, side by side; "on" is output_layer, or a fresh resolve of that frame when not given.
    Returns the (H, W, 3) image written."""
    check_image_path(image)
    frame = float(frame)
    if not compare:
        pixels, _ = render_stage(stage_path, frame, size, output_layer, camera, color_by, supersample)
    else:
        from .resolver import resolve

        with tempfile.TemporaryDirectory(prefix="usdhair_preview_") as tmp:
            debug = color_by != "none"
            off = _controls_off(stage_path, tmp)
            off_out = Path(tmp) / "off.usdc"
            resolve(off, off_out, frames=(frame, frame), debug_primvars=debug)
            on_out = output_layer
            if on_out is None:
                on_out = Path(tmp) / "on.usdc"
                resolve(stage_path, on_out, frames=(frame, frame), debug_primvars=debug)
            right, bounds = render_stage(stage_path, frame, size, on_out, camera, color_by, supersample)
            left, _ = render_stage(off, frame, size, off_out, camera, color_by, supersample, bounds=bounds)
        gap = np.broadcast_to(np.float32(0.05), (size[1], max(2, size[0] // 128), 3))
        pixels = np.concatenate([left, gap, right], axis=1)
    write_image(image, pixels)
    return pixels


def write_image(path, pixels):
    """pixels (H, W, 3) float32 in [0, 1] -> path through OpenImageIO (8-bit for PNG/JPEG, half for EXR).
    The shading is display-referred (no colour management): the values are written as they are."""
    import OpenImageIO as oiio

    h, w, _ = pixels.shape
    ext = Path(path).suffix.lower()
    if ext == ".exr":
        spec = oiio.ImageSpec(w, h, 3, oiio.HALF)
        data = np.ascontiguousarray(pixels, dtype=np.float32)
    else:
        spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
        data = np.ascontiguousarray(np.clip(pixels * 255.0 + 0.5, 0, 255).astype(np.uint8))
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise UsdHairError(f"{path}: OpenImageIO cannot write this format ({oiio.geterror()})")
    try:
        if not out.open(str(path), spec) or not out.write_image(data):
            raise UsdHairError(f"{path}: cannot write image ({out.geterror()})")
    finally:
        out.close()
