"""`usdhair preview`: render frames of the composed stage (shot + output layer) to images.

USD edge: reads the stage into arrays and hands them to ``kernels.render``; writes images with
OpenImageIO (format by extension). The stage read is the shot with the output layer sublayered
on top, in memory (an anonymous root layer: sublayers [OUTPUT, STAGE]), or the shot alone with
the render points computed in memory by the resolver's PrimResolver (`--compare` does this for
both sides: the "off" side is the shot under an anonymous layer that blocks one control).
Nothing is written but the images; every path is checked before any work starts.
"""

import os
import re
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from . import paths, tokens
from .errors import UsdHairError
from .validation import STITCH_DOC_PREFIX
from .kernels import render as rk
from .stage import guides_of, layer_stack, open_stage

EXTENSIONS = {".png", ".exr", ".jpg", ".jpeg"}
DEBUG_CLUMP_ID = "primvars:hair:debug:clumpId"
DEBUG_BLEND = "primvars:hair:debug:clumpBlend"
DEBUG_COLLISION = "primvars:hair:debug:collisionWeight"
COLOR_BY = ("none", "clump", "blend", "collision")
MAX_SIDE = 4096  # --size: each side at most this (the rasterizer holds supersample² samples a pixel)
SHEET_WIDTH = 2048  # --contact-sheet: tiles are shrunk (by whole factors) to fit this width

# What `--compare CONTROL` blocks on the "off" side: (guides attributes, render attributes,
# render relationships set to no targets). Binding and connectivity are always kept.
CONTROLS = {
    "clumps": ((tokens.CLUMP_ID, tokens.CLUMP_CURVES, tokens.CLUMP_VALUE, tokens.CLUMP_FALLOFF,
                tokens.MAP_CLUMP_VALUE), (), ()),
    "weights": ((tokens.WEIGHTS,), (tokens.CLUMP_BLEND, tokens.MAP_CLUMP_BLEND), ()),
    "breaking": ((), (tokens.BREAK_MIN, tokens.BREAK_MAX, tokens.MAP_BREAK_DISTANCE), ()),
    "collision": ((), (), (tokens.COLLIDERS,)),
}
COMPARE = tuple(CONTROLS) + ("all",)


def parse_size(text):
    """'WxH' -> (W, H) positive ints, each at most MAX_SIDE; UsdHairError otherwise."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsdHairError(f"--size '{text}': not WIDTHxHEIGHT (e.g. 512x512)") from None
    if w <= 0 or h <= 0:
        raise UsdHairError(f"--size '{text}': width and height must be positive")
    if w > MAX_SIDE or h > MAX_SIDE:
        raise UsdHairError(f"--size '{text}': at most {MAX_SIDE}x{MAX_SIDE} (the preview renders "
                           "supersampled in memory); render a smaller image")
    return w, h


def check_image_path(path, flag="-o"):
    ext = Path(path).suffix.lower()
    if ext not in EXTENSIONS:
        raise UsdHairError(f"{flag} {path}: unknown image format '{ext or '(none)'}'; use .png, .exr or .jpg")
    folder = Path(path).absolute().parent
    if Path(path).is_dir():
        raise UsdHairError(f"{flag} {path}: is a directory; name an image file")
    if not folder.is_dir():
        raise UsdHairError(f"{flag} {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise UsdHairError(f"{flag} {path}: folder {folder} is not writable")


def frame_path(pattern, frame):
    """'frame.####.png', 12 -> 'frame.0012.png' (the run of #s in the file name is the zero-padded
    width; a # in a folder name is kept)."""
    pattern = Path(pattern)
    return str(pattern.with_name(re.sub(r"#+", lambda m: f"{int(frame):0{len(m.group())}d}", pattern.name, count=1)))


def _same_file(a, b):
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


def composed(stage_path, output_layer=None):
    """The shot with output_layer (if any) sublayered on top, in an anonymous root layer."""
    shot = open_stage(stage_path)
    if output_layer is None:
        return shot
    if Path(output_layer).is_dir():
        raise UsdHairError(f"--output-layer {output_layer}: is a directory; pass the layer usdhair resolve wrote")
    if not Path(output_layer).is_file():
        raise UsdHairError(f"--output-layer {output_layer}: does not exist (run usdhair resolve first)")
    layer_stack(output_layer)  # a USD layer whose sublayers are there (else one line naming it)
    for layer in shot.GetUsedLayers():
        if layer.realPath and _same_file(layer.realPath, output_layer):
            raise UsdHairError(f"--output-layer {output_layer}: is a layer of the shot {stage_path} itself; pass "
                               "the layer usdhair resolve wrote (e.g. hair.usdc)")
    root = _root_over(shot)
    root.subLayerPaths = [str(Path(output_layer).absolute()), _identifier(shot)]
    return _open(root, shot)


def _identifier(shot):
    root = shot.GetRootLayer()
    return str(Path(root.realPath).absolute()) if root.realPath else root.identifier


def _root_over(shot):
    """An anonymous root layer with the shot's time metadata (nothing sublayered yet)."""
    root = Sdf.Layer.CreateAnonymous("preview.usda")
    shot_root = shot.GetRootLayer()
    root.timeCodesPerSecond = shot.GetTimeCodesPerSecond()
    root.framesPerSecond = shot.GetFramesPerSecond()
    if shot_root.HasStartTimeCode():
        root.startTimeCode = shot_root.startTimeCode
    if shot_root.HasEndTimeCode():
        root.endTimeCode = shot_root.endTimeCode
    return root


def _open(root, shot):
    stage = Usd.Stage.Open(root)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(shot))
    return stage


def controls_off(stage_path, control="all"):
    """The shot with one control blocked (CONTROLS[control], or all of them; or a tuple of
    controls), in memory: an anonymous root layer over the shot holding the blocks."""
    wanted = (control,) if isinstance(control, str) else tuple(control)
    for c in wanted:
        if c not in COMPARE:
            raise UsdHairError(f"--compare {c}: use one of {', '.join(COMPARE)}")
    names = list(CONTROLS.values()) if "all" in wanted else [CONTROLS[c] for c in wanted]
    guide_attrs = [n for c in names for n in c[0]]
    render_attrs = [n for c in names for n in c[1]]
    render_rels = [n for c in names for n in c[2]]
    shot = open_stage(stage_path)
    root = _root_over(shot)
    root.subLayerPaths = [_identifier(shot)]
    stage = _open(root, shot)
    stage.SetEditTarget(root)
    for prim in stage.Traverse():
        is_guides, is_render = prim.HasAPI(tokens.GUIDES_API), prim.HasAPI(tokens.INTERPOLATION_API)
        for name in (guide_attrs if is_guides else []) + (render_attrs if is_render else []):
            attr = prim.GetAttribute(name)
            if attr and attr.HasAuthoredValue():
                attr.Block()
        for name in render_rels if is_render else []:
            rel = prim.GetRelationship(name)
            if rel and rel.HasAuthoredTargets():
                rel.SetTargets([])  # an explicit empty list: no colliders
    return stage


def _render_prims(stage):
    return [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves) and p.HasAPI(tokens.INTERPOLATION_API)]


class Source:
    """Where one picture's hair comes from: a stage whose render points are read (the shot with an
    output layer on top, or the shot's own points), or computed here for each frame by the
    resolver's PrimResolver (compute=True; debug=True also keeps the debug values)."""

    def __init__(self, stage, output_layer=None, compute=False, debug=False):
        self.stage, self.output_layer = stage, output_layer
        self.prims = _render_prims(stage)
        self.resolvers, self._last = None, None
        if compute:
            from .resolver import PrimResolver

            if not self.prims:
                raise UsdHairError(f"{stage.GetRootLayer().identifier}: no BasisCurves prim has "
                                   f"{tokens.INTERPOLATION_API}; nothing to compute")
            self.resolvers = [PrimResolver(p) for p in self.prims]
            if debug:
                for r in self.resolvers:
                    r.enable_debug()

    def check_frames(self, frames):
        """Refuse frames the data cannot give (before anything is rendered)."""
        if self.resolvers is not None:
            for r in self.resolvers:
                r.frame_range(self.stage, (min(frames), max(frames)))
            return
        if self.output_layer is not None:
            layer = Sdf.Layer.FindOrOpen(str(Path(self.output_layer).absolute()))
            stitched = layer.documentation.startswith(STITCH_DOC_PREFIX)
            if stitched:  # a clip set: its samples come through the clips, its range is the layer's
                lo, hi = layer.startTimeCode, layer.endTimeCode
                outside = [f for f in frames if not lo <= f <= hi]
                if outside:
                    raise UsdHairError(f"--output-layer {self.output_layer}: frame {outside[0]:g} is outside the "
                                       f"frames {lo:g}-{hi:g} its clip set holds; resolve that frame first")
                gone = [c for c in paths.clip_files(layer) if not Path(c).is_file()]
                if gone:
                    raise UsdHairError(f"--output-layer {self.output_layer}: its chunk {gone[0]} is missing; resolve "
                                       "and stitch those frames again")
                layer = layer_stack(self.output_layer)[1]  # the topology: every attribute of the clips
            held = [p for p in self.prims if layer.GetAttributeAtPath(p.GetPath().AppendProperty("points"))]
            if not held:
                raise UsdHairError(f"--output-layer {self.output_layer}: holds points for none of the shot's render "
                                   f"prims ({', '.join(str(p.GetPath()) for p in self.prims[:3]) or 'none'}); "
                                   "pass the output usdhair resolve wrote for this shot")
            for p in [] if stitched else held:
                attr = layer.GetAttributeAtPath(p.GetPath().AppendProperty("points"))
                times = set(layer.ListTimeSamplesForPath(attr.path))
                if not times:
                    raise UsdHairError(f"--output-layer {self.output_layer}: {p.GetPath()}.points has no time samples")
                missing = [f for f in frames if f not in times]
                if missing:
                    raise UsdHairError(f"--output-layer {self.output_layer}: {p.GetPath()}.points has no time sample "
                                       f"at frame {missing[0]:g} (it holds frames {min(times):g}-{max(times):g}); "
                                       "resolve that frame first")
            return
        lo, hi = self.stage.GetStartTimeCode(), self.stage.GetEndTimeCode()
        for frame in frames:
            if self.stage.HasAuthoredTimeCodeRange() and not lo <= frame <= hi:
                raise UsdHairError(f"frame {frame:g} is outside the stage's time codes {lo:g}-{hi:g}")

    def computed(self, frame):
        """{prim path: (points (N, 3) in the prim's space, {"clump", "blend", "collision"} (N,) each)};
        the last frame's result is kept (asking again for it computes nothing)."""
        if self.resolvers is None:
            return {}
        if self._last is not None and self._last[0] == frame:
            return self._last[1]
        out = {}
        for r in self.resolvers:
            points = r.points(frame)
            dbg = {}
            if r.debug is not None:
                weight = r.collision_weight if r.collision_weight is not None else np.zeros(len(points))
                dbg = {"clump": r.debug["clump_id"], "blend": r.debug["blend"], "collision": weight}
            out[str(r.path)] = (points, dbg)
        self._last = (frame, out)
        return out


def _world(points, prim, xcache):
    m = np.asarray(xcache.GetLocalToWorldTransform(prim), dtype=np.float64)
    return np.asarray(points, dtype=np.float64).reshape(-1, 3) @ m[:3, :3] + m[3, :3], m


def _debug_colors(prim, frame, color_by, n, computed):
    if computed is not None:
        value = computed[1].get(color_by)
    else:
        name = {"clump": DEBUG_CLUMP_ID, "blend": DEBUG_BLEND, "collision": DEBUG_COLLISION}[color_by]
        attr = prim.GetAttribute(name)
        value = attr.Get(frame) if attr else None
        if value is None and color_by == "collision" and prim.GetAttribute(DEBUG_BLEND).Get(frame) is not None:
            value = np.zeros(n)  # resolved with --debug-primvars, but no collider touched this prim
        if value is None:
            raise UsdHairError(f"{prim.GetPath()}.{name}: not authored for frame {frame:g} (--color-by "
                               f"{color_by} needs it); resolve with --debug-primvars and pass that output as "
                               "--output-layer")
    value = np.asarray(value)
    if len(value) != n:
        raise UsdHairError(f"{prim.GetPath()}: {len(value)} --color-by {color_by} values for {n} points at frame "
                           f"{frame:g}; resolve again with --debug-primvars")
    if color_by == "clump":
        return rk.hue_colors(value)
    return rk.blend_colors(value) if color_by == "blend" else rk.collision_colors(value)


def _display_color(prim, frame, n):
    """(n, 3) the prim's constant displayColor (one value), or None (the renderer's default)."""
    value = UsdGeom.Gprim(prim).GetDisplayColorAttr().Get(frame)
    if value is None or len(value) != 1:
        return None
    return np.broadcast_to(np.asarray(value, dtype=np.float64).reshape(1, 3), (n, 3))


def gather(stage, frame, color_by="none", computed=None, guides=False):
    """-> (hair list, mesh list, (lo, hi) hair bounds, guides (points, counts) or None) for
    kernels.render at `frame`. computed: {prim path: (points, debug)} from Source.computed,
    used instead of the stage's points for those prims."""
    xcache = UsdGeom.XformCache(frame)
    hair, meshes, guide_list = [], [], []
    computed = computed or {}
    for prim in _render_prims(stage):
        if UsdGeom.Imageable(prim).ComputeVisibility(frame) == UsdGeom.Tokens.invisible:
            continue
        curves = UsdGeom.BasisCurves(prim)
        counts = np.asarray(curves.GetCurveVertexCountsAttr().Get(frame) or [], dtype=np.int64)
        mine = computed.get(str(prim.GetPath()))
        local = mine[0] if mine is not None else curves.GetPointsAttr().Get(frame)
        if local is None:
            raise UsdHairError(f"{prim.GetPath()}.points: no points at frame {frame:g}")
        pts, m = _world(local, prim, xcache)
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
        colors = _display_color(prim, frame, len(pts))
        colors = colors if color_by == "none" else _debug_colors(prim, frame, color_by, len(pts), mine)
        hair.append((pts, counts, widths, colors))
        if guides:
            g = guides_of(prim)
            gc = np.asarray(UsdGeom.BasisCurves(g).GetCurveVertexCountsAttr().Get(frame) or [], dtype=np.int64)
            gp, _ = _world(UsdGeom.PointBased(g).GetPointsAttr().Get(frame) or [], g, xcache)
            if len(gp) == gc.sum() and str(g.GetPath()) not in {p for p, _, _ in guide_list}:
                guide_list.append((str(g.GetPath()), gp, gc))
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
        pts, _ = _world(mesh.GetPointsAttr().Get(frame) or [], prim, xcache)
        # Fan-triangulate every face: (first, j, j + 1) for j in 1 .. count - 2.
        starts = np.concatenate([[0], np.cumsum(fvc)[:-1]])
        n_tri = np.maximum(fvc - 2, 0)
        face = np.repeat(np.arange(len(fvc)), n_tri)
        j = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
        tri = np.stack([fvi[starts[face]], fvi[starts[face] + j], fvi[starts[face] + j + 1]], axis=1)
        if len(tri) and tri.min() >= 0 and tri.max() < len(pts):
            color = _display_color(prim, frame, 1)
            meshes.append((pts, tri, None if color is None else color[0]))
    if hair:
        allp = np.concatenate([h[0] for h in hair])
    elif meshes:
        allp = np.concatenate([m[0] for m in meshes])
    else:
        raise UsdHairError("nothing to render: no render hairs (HairInterpolationAPI) and no meshes on the stage")
    overlay = None
    if guide_list:
        overlay = (np.concatenate([g[1] for g in guide_list]), np.concatenate([g[2] for g in guide_list]))
    return hair, meshes, (allp.min(axis=0), allp.max(axis=0)), overlay


def camera_for(stage, camera_path, frame, size, bounds):
    width, height = size
    if camera_path is None:
        return rk.Camera.framing(*bounds, aspect=width / height, up_axis=UsdGeom.GetStageUpAxis(stage))
    prim = stage.GetPrimAtPath(camera_path) if Sdf.Path.IsValidPathString(camera_path) else None
    if not prim or not prim.IsA(UsdGeom.Camera):
        raise UsdHairError(f"--camera {camera_path}: no UsdGeom.Camera prim at that path")
    gf = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(frame))
    if gf.projection != gf.Perspective:
        raise UsdHairError(f"--camera {camera_path}: only perspective cameras are supported")
    for name, value in (("focalLength", gf.focalLength), ("horizontalAperture", gf.horizontalAperture),
                        ("verticalAperture", gf.verticalAperture)):
        if not value > 0 or not np.isfinite(value):
            raise UsdHairError(f"--camera {camera_path}: {name} is {value:g} at frame {frame:g}; a perspective "
                               "camera needs a positive one")
    tan_x = 0.5 * gf.horizontalAperture / gf.focalLength
    # Fit the aperture into the image like a renderer does (fill horizontally, keep pixels square).
    tan_y = tan_x * height / width
    cam = rk.Camera.from_matrix(np.asarray(gf.transform), tan_x, tan_y)
    cam.near = float(gf.clippingRange.min)
    return cam


class Picture:
    """Renders frames of one Source with a fixed camera (the first frame's framing, unless given)."""

    def __init__(self, source, size, camera=None, color_by="none", supersample=2, show_guides=False):
        if color_by not in COLOR_BY:
            raise UsdHairError(f"--color-by {color_by}: use one of {', '.join(COLOR_BY)}")
        self.source, self.size, self.camera_path = source, size, camera
        self.color_by, self.supersample, self.show_guides = color_by, supersample, show_guides
        self.bounds = None
        if camera is not None:
            camera_for(source.stage, camera, source.stage.GetStartTimeCode(), size, None)  # checked up front

    def render(self, frame, bounds=None):
        hair, meshes, own, guides = gather(self.source.stage, frame, self.color_by, self.source.computed(frame),
                                           self.show_guides)
        if self.bounds is None:
            self.bounds = own if bounds is None else bounds
        cam = camera_for(self.source.stage, self.camera_path, frame, self.size, self.bounds)
        return rk.render(cam, self.size[0], self.size[1], hair, meshes, supersample=self.supersample,
                         guides=guides)


def pictures(stage_path, size, output_layer=None, camera=None, color_by="none", compare=None, supersample=2,
             show_guides=False):
    """The Picture(s) for a preview: [on] or, with compare=CONTROL, [off, on]."""
    debug = color_by != "none"
    if compare is None:
        stage = composed(stage_path, output_layer)
        return [Picture(Source(stage, output_layer), size, camera, color_by, supersample, show_guides)]
    off = Source(controls_off(stage_path, compare), compute=True, debug=debug)
    on = (Source(composed(stage_path, output_layer), output_layer) if output_layer is not None
          else Source(open_stage(stage_path), compute=True, debug=debug))
    return [Picture(s, size, camera, color_by, supersample, show_guides) for s in (off, on)]


def compose(images, size):
    """One image, or the off/on pair side by side with a dark gap."""
    if len(images) == 1:
        return images[0]
    gap = np.broadcast_to(np.float32(0.05), (size[1], max(2, size[0] // 128), 3))
    return np.concatenate([images[0], gap, images[1]], axis=1)


def render_frame(pics, frame):
    """Render `frame` with every Picture; the first framing is shared by all (the "on" side's)."""
    on = pics[-1].render(frame)
    rest = [p.render(frame, bounds=pics[-1].bounds) for p in pics[:-1]]
    return compose(rest + [on], pics[-1].size)


def preview(stage_path, image, frame, output_layer=None, camera=None, size=(512, 512), color_by="none",
            compare=None, supersample=2, show_guides=False):
    """Render `frame` to `image` (.png/.exr/.jpg). compare: a control of CONTROLS (or "all"): that
    control off (left) vs on (right), each `size`, side by side; "on" is output_layer, or the frame
    computed in memory when not given. Returns the (H, W, 3) image written."""
    return sequence(stage_path, image, [float(frame)], output_layer, camera, size, color_by, compare, supersample,
                    show_guides)[-1]


def sequence(stage_path, pattern, frames, output_layer=None, camera=None, size=(512, 512), color_by="none",
             compare=None, supersample=2, show_guides=False, contact_sheet=None, progress=False, columns=None):
    """Render `frames` to frame_path(pattern, frame) each (pattern without #s: one frame only), and
    optionally tile them into contact_sheet. Returns [the last image written] (and the sheet last)."""
    from .resolver import Progress

    frames = [float(f) for f in frames]
    check_image_path(pattern)
    if len(frames) > 1 and "#" not in Path(pattern).name:
        raise UsdHairError(f"-o {pattern}: several frames need a frame number in the name, e.g. frame.####.png")
    if contact_sheet is not None:
        check_image_path(contact_sheet, "--contact-sheet")
    targets = [frame_path(pattern, f) for f in frames]
    if contact_sheet is not None and any(_same_file(p, contact_sheet) for p in targets):
        raise UsdHairError(f"--contact-sheet {contact_sheet}: is also a frame's image (-o {pattern}); name another file")
    for p in targets:
        if Path(p).is_dir():
            raise UsdHairError(f"-o {p}: is a directory; name an image file")
    for p in [output_layer, stage_path]:
        if p is not None and any(_same_file(p, q) for q in targets + [contact_sheet] if q is not None):
            raise UsdHairError(f"-o {pattern}: would overwrite the input {p}")
    pics = pictures(stage_path, size, output_layer, camera, color_by, compare, supersample, show_guides)
    for p in pics:
        p.source.check_frames(frames)
    sheet = Sheet(len(frames), pics, size, columns) if contact_sheet is not None else None
    last = None
    with Progress(len(frames), "rendering", progress and len(frames) > 1) as bar:
        for i, (frame, path) in enumerate(zip(frames, targets)):
            last = render_frame(pics, frame)
            write_image(path, last)
            if sheet is not None:
                sheet.add(i, last)
            bar.update(i + 1)
    if sheet is not None:
        write_image(contact_sheet, sheet.pixels)
        return [last, sheet.pixels]
    return [last]


class Sheet:
    """A contact sheet: frames shrunk by a whole factor to fit SHEET_WIDTH, in rows of `columns`."""

    def __init__(self, n, pics, size, columns=None):
        w = size[0] * len(pics) + (max(2, size[0] // 128) if len(pics) > 1 else 0)
        h = size[1]
        self.columns = columns or int(np.ceil(np.sqrt(n * h / w)))
        self.columns = max(1, min(self.columns, n))
        self.k = max(1, int(np.ceil(self.columns * w / SHEET_WIDTH)))
        self.tw, self.th = w // self.k, h // self.k
        rows = int(np.ceil(n / self.columns))
        gap = 4
        self.gap = gap
        self.pixels = np.full((rows * (self.th + gap) + gap, self.columns * (self.tw + gap) + gap, 3), 0.05,
                              dtype=np.float32)

    def add(self, i, image):
        k = self.k
        tile = image[:self.th * k, :self.tw * k].reshape(self.th, k, self.tw, k, 3).mean(axis=(1, 3))
        r, c = divmod(i, self.columns)
        y, x = self.gap + r * (self.th + self.gap), self.gap + c * (self.tw + self.gap)
        self.pixels[y:y + self.th, x:x + self.tw] = tile


def write_image(path, pixels):
    """pixels (H, W, 3) float32 in [0, 1] -> path through OpenImageIO (8-bit for PNG/JPEG, half for EXR),
    written to a temporary name beside it and renamed into place (never a half-written image).
    The shading is display-referred (no colour management): the values are written as they are."""
    import OpenImageIO as oiio

    h, w, _ = pixels.shape
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".exr":
        spec = oiio.ImageSpec(w, h, 3, oiio.HALF)
        data = np.ascontiguousarray(pixels, dtype=np.float32)
    else:
        spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
        data = np.ascontiguousarray(np.clip(pixels * 255.0 + 0.5, 0, 255).astype(np.uint8))
    temp = paths.temp_beside(path)
    out = oiio.ImageOutput.create(str(temp))
    if out is None:
        paths.discard(temp)
        raise UsdHairError(f"{path}: OpenImageIO cannot write this format ({oiio.geterror()})")
    try:
        ok = out.open(str(temp), spec) and out.write_image(data)
        problem = out.geterror()
        ok = out.close() and ok
        problem = (problem or out.geterror() or oiio.geterror()).strip()
        ok = ok and not problem  # OpenImageIO's write_image returns True past a failed write()
        # Never trust a write that said nothing: the file must read back whole.
        if ok and not _reads_back(temp, w, h):
            ok, problem = False, problem or "the file written does not read back whole"
        if not ok:
            full = paths.full_in_text(problem) or _full_disk(temp)
            if full is not None:
                raise UsdHairError(f"{full[0]}: writing {path} failed; {full[1]} and run again "
                                   "(the previous image is untouched)")
            raise UsdHairError(f"{path}: writing the image failed ({problem.strip().splitlines()[0] if problem else 'no reason given'}); "
                               "the previous image is untouched")
        with paths.usd_errors(path, "renaming the finished image onto", "image"):
            os.replace(temp, path)
        paths.release(temp)
    finally:
        paths.discard(temp)


def _reads_back(file, width, height):
    """Whether `file` opens as an image of width x height whose pixels all read."""
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(file))
    if image is None:
        oiio.geterror()
        return False
    try:
        spec = image.spec()
        pixels = image.read_image()
        image.geterror()
        return (spec.width, spec.height) == (width, height) and pixels is not None
    finally:
        image.close()


def _full_disk(file):
    """paths' (what, advice) when the file system of `file` has no room left (or the file reached
    the process's file size limit), else None."""
    import resource

    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    try:
        if limit != resource.RLIM_INFINITY and os.path.getsize(file) >= limit - 8192:
            return paths.FULL_SIZE_LIMIT
        stat = os.statvfs(Path(file).parent)
    except OSError:
        return None
    return paths.FULL_DISK if stat.f_bavail * stat.f_frsize < (1 << 20) else None
