"""The `usdhair` command line: thin front end over the library."""

import argparse
import json
import math
import re
import sys
from pathlib import Path

# Only light imports here: `usdhair --help`, `--version` and `plugin-path` must answer at once. Every
# command imports what it needs (pxr, numpy, scipy, the resolver) inside main()'s try, so an
# interrupt during those imports is the one-line message too. (paths imports no pxr.)
from . import __version__, paths, plugin
from .errors import UsdHairError


_NUMBER = r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*"
_RANGE = re.compile(f"^{_NUMBER}(?:-{_NUMBER})?$")
FRAMES_HELP = ("inclusive frame range START-END (e.g. 1-48), or one frame N; write a negative start with '=': "
               "--frames=-5-10; fractional ends round inward; the range must lie within the guides' time samples "
               "(default: the stage's start-end time codes)")


def _frames(text):
    """'START-END' or 'N' -> (start, end) floats; ValueError on anything else (nan, inf, '3-')."""
    found = _RANGE.match(text)
    if not found:
        raise ValueError(text)
    start = float(found[1])
    return (start, float(found[2]) if found[2] is not None else start)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        if "--shutter" in message and "expected one argument" in message:  # --shutter -0.25,0.25
            message += "; write it with '=' (--shutter=-0.25,0.25): after a space a value starting with '-' is an option"
        super().error(message)


def _shutter(text):
    """'OPEN,CLOSE' -> (open, close) floats; ValueError on anything else (nan, inf, one number)."""
    parts = text.split(",")
    if len(parts) != 2 or not all(re.match(f"^{_NUMBER}$", p) for p in parts):
        raise ValueError(text)
    return float(parts[0]), float(parts[1])


def _parser():
    parser = _Parser(prog="usdhair", description="Dynamic hair interpolation for USD.")
    parser.add_argument("--version", action="version", version=f"usdhair {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    res = sub.add_parser("resolve", help="interpolate render hairs over a frame range into an output layer")
    res.add_argument("stage", nargs="?", help="shot stage (default: build and resolve the bundled sample)")
    res.add_argument("-o", "--output", help="output layer (.usdc); default hair.usdc beside the stage")
    # Parsed in _resolve, not by argparse, so that a bad range is a one-line error.
    res.add_argument("--frames", metavar="START-END", help=FRAMES_HELP)
    res.add_argument("--prim", action="append", default=[], metavar="PATH",
                     help="render prim to resolve (repeatable; default: every prim with HairInterpolationAPI)")
    res.add_argument("--stats", metavar="FILE.json",
                     help="write per-frame collision counts (before, after, unresolved) as JSON")
    res.add_argument("--debug-primvars", action="store_true",
                     help="also write per-CV debug primvars for usdview: hair:debug:clumpId, hair:debug:clumpBlend, "
                          "an indexed displayColor (a hue per clump, darker where clumped) and, with colliders, "
                          "hair:debug:collisionWeight")
    res.add_argument("--layer-onto", metavar="SHOT.usda",
                     help="also write SHOT_hair.usda beside the output: the output sublayered over the shot, "
                          "with its time metadata, defaultPrim, upAxis and metersPerUnit (open it in usdview)")
    _motion_options(res)
    res.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    res.add_argument("--chunk-size", metavar="N",
                     help="resolve in chunks of N frames as Dask tasks, written under OUT.chunks/ and published "
                          "as one value-clip set at OUT (see docs/howto/farm.md)")
    farm = res.add_mutually_exclusive_group()
    farm.add_argument("--workers", metavar="K",
                      help="with --chunk-size: a local cluster of K worker processes (default 2)")
    farm.add_argument("--scheduler", metavar="ADDRESS",
                      help="with --chunk-size: a running Dask scheduler (e.g. tcp://host:8786) instead")

    sti = sub.add_parser("stitch", help="publish chunk layers of usdhair resolve --frames as one USD value-clip set "
                                        "(OUT, OUT.topology.usda, OUT.manifest.usda)")
    sti.add_argument("output", metavar="OUT.usda", help="the clip set to write; layer it over the shot")
    sti.add_argument("chunks", nargs="+", metavar="CHUNK", help="chunk layers, in any order")
    sti.add_argument("--frames", metavar="START-END", help="refuse unless the chunks cover exactly START-END")
    sti.add_argument("--quiet", action="store_true", help="no summary")

    pla = sub.add_parser("plan", help="print the farm's command lines: one resolve per frame chunk, then the stitch")
    pla.add_argument("stage", help="shot stage")
    pla.add_argument("-o", "--output", required=True, metavar="OUT.usda", help="the clip set the stitch will write")
    pla.add_argument("--chunk-size", required=True, metavar="N", help="frames per chunk")
    pla.add_argument("--frames", metavar="START-END", help=FRAMES_HELP)
    pla.add_argument("--prim", action="append", default=[], metavar="PATH", help="render prim (repeatable)")
    _motion_options(pla)
    pla.add_argument("--format", choices=["shell", "json"], default="shell",
                     help="shell: one command per line, in order; json: the chunks and the stitch as argv lists")

    con = sub.add_parser("connect", help="write the guides' connectivity mesh and hair:connectivity into a layer "
                                         "of its own (the stage is never modified)")
    con.add_argument("stage", help="shot stage")
    con.add_argument("-o", "--output", required=True, help="layer to write (.usda, .usdc); layer it over the shot")
    con.add_argument("--prim", action="append", default=[], metavar="GUIDES_PATH",
                     help="guides prim (repeatable; default: every BasisCurves with HairGuidesAPI)")
    con.add_argument("--quiet", action="store_true", help="no summary")

    bnd = sub.add_parser("bind", help="persist each render prim's binding (and the guides' connectivity; with an "
                                      "animated hair:scalp, the roots' and guides' skin binding) into a layer of "
                                      "its own, so farm workers never recompute it")
    bnd.add_argument("stage", help="shot stage")
    bnd.add_argument("-o", "--output", required=True, help="layer to write (.usda, .usdc); layer it over the shot")
    bnd.add_argument("--prim", action="append", default=[], metavar="PATH",
                     help="render prim (repeatable; default: every BasisCurves with HairInterpolationAPI)")
    bnd.add_argument("--export-unreal", action="store_true",
                     help="also write groom_closest_guides / groom_guide_weights, the primvars Unreal's groom "
                          "importer reads")
    bnd.add_argument("--quiet", action="store_true", help="no summary")

    clu = sub.add_parser("clump", help="pick clump curves and assign clump ids over the scalp into a layer of its "
                                       "own (the stage is never modified)")
    clu.add_argument("stage", help="shot stage")
    clu.add_argument("-o", "--output", required=True, help="layer to write (.usda, .usdc); layer it over the shot")
    # Flag values are parsed in _clump, not by argparse, so that every bad value is a one-line error.
    clu.add_argument("--count", metavar="N", help="pick N clump curves spread over the roots (or --curves)")
    clu.add_argument("--curves", metavar="I,J,K", help="these guide indices are the clump curves (or --count)")
    clu.add_argument("--value", metavar="V", help="also author primvars:hair:clumpValue = V (0 to 1)")
    clu.add_argument("--falloff", metavar="F", help="also author primvars:hair:clumpFalloff = F (>= 0)")
    clu.add_argument("--prim", action="append", default=[], metavar="GUIDES_PATH",
                     help="guides prim (repeatable; default: every BasisCurves with HairGuidesAPI)")
    clu.add_argument("--quiet", action="store_true", help="no summary")

    war = sub.add_parser("warmup", help="compile every kernel into numba's cache (NUMBA_CACHE_DIR when set), so no "
                                         "later process compiles: once per installed image or shared cache")
    war.add_argument("--quiet", action="store_true", help="no progress or summary")

    pre = sub.add_parser("preview", help="render frames of the shot (with an output layer on top) to images")
    pre.add_argument("stage", help="shot stage")
    pre.add_argument("--output-layer", metavar="OUT.usdc", help="resolve output to sublayer over the shot (in memory)")
    when = pre.add_mutually_exclusive_group(required=True)
    when.add_argument("--frame", metavar="N", help="frame to render")
    when.add_argument("--frames", metavar="A-B",
                      help="inclusive range of frames to render, one image each: -o needs #### (frame.####.png)")
    pre.add_argument("-o", "--output", required=True, metavar="IMAGE",
                     help="image to write (.png, .exr, .jpg); a run of # is the zero-padded frame number")
    pre.add_argument("--camera", metavar="PATH", help="a UsdGeom.Camera prim (default: frame the groom)")
    pre.add_argument("--size", default="512x512", metavar="WxH", help="image size (default 512x512, at most 4096x4096)")
    pre.add_argument("--color-by", default="none", choices=["none", "clump", "blend", "collision"],
                     help="colour hairs by clump id, effective clump blend or collision blend (from --debug-primvars "
                          "output, or computed with --compare)")
    pre.add_argument("--compare", nargs="?", const="all", choices=["clumps", "breaking", "weights", "collision", "all"],
                     help="that control off (left) vs on (right), side by side; the off side (and the on side "
                          "without --output-layer) is computed in memory. Bare --compare: all controls")
    pre.add_argument("--show-guides", action="store_true", help="draw the guide curves over the picture")
    pre.add_argument("--contact-sheet", metavar="SHEET.png", help="also tile the frames into this image")
    pre.add_argument("--quiet", action="store_true", help="no progress bar or summary")

    chk = sub.add_parser("check", help="validate stages with the usdhair UsdValidation validators (keyword "
                                       "'usdhair') and the stock USD ones; one line per finding")
    chk.add_argument("stages", nargs="+", metavar="STAGE",
                     help="shot stages, layered roots from resolve --layer-onto, or resolve outputs (checked over "
                          "the shot they name)")
    chk.add_argument("--shot", metavar="SHOT.usda",
                     help="each STAGE is a resolve output: check it sublayered over this shot (time metadata, "
                          "points and extent on every frame); default: the shot a resolve output names")
    chk.add_argument("--strict", action="store_true", help="exit non-zero on warnings too")
    chk.add_argument("--json", action="store_true", help="print the findings as one JSON document")
    chk.add_argument("--usdhair-only", action="store_true", help="skip the stock USD validators")
    sub.add_parser("plugin-path", help="print the folder to put on PXR_PLUGINPATH_NAME for usdview and DCCs")
    return parser


def _finite(text):
    """float(text), refusing nan and inf (ValueError)."""
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def _motion_options(parser):
    # Parsed in motion.Motion, not by argparse, so that every bad value is a one-line error.
    parser.add_argument("--shutter", metavar="OPEN,CLOSE",
                        help="motion blur: for every frame f also write samples from f+OPEN to f+CLOSE (frames, "
                             "-1 < OPEN <= 0 <= CLOSE < 1); write it with '=' (--shutter=-0.25,0.25): a value "
                             "starting with '-' after a space is read as an option (see docs/howto/motion-blur.md)")
    parser.add_argument("--motion-samples", metavar="N",
                        help="with --shutter: N samples evenly spaced from f+OPEN to f+CLOSE (default 2)")
    parser.add_argument("--velocities", action="store_true",
                        help="also write velocities (stage units per second) at every written sample")


def _motion(args):
    """(shutter, motion_samples, velocities) of resolve/plan's options, checked (motion.Motion.of)."""
    from .motion import SHUTTER_FORM, Motion

    settings = Motion.of(_parsed("--shutter", args.shutter, _shutter, f"two numbers OPEN,CLOSE; write {SHUTTER_FORM}"),
                         _parsed("--motion-samples", args.motion_samples, int, "a whole number (e.g. --motion-samples 3)"),
                         args.velocities)
    return {"shutter": settings.shutter, "motion_samples": settings.samples, "velocities": settings.velocities}


def _parsed(flag, text, parse, what):
    """text of `flag` parsed by `parse`, None when not given; bad text is a UsdHairError."""
    if text is None:
        return None
    try:
        return parse(text)
    except ValueError:
        raise UsdHairError(f"{flag} '{text}': not {what}") from None


def _wrote(output, n_prims):
    print(f"wrote {Path(output).absolute()}: overs on {n_prims} guides prim(s); layer it over the shot "
          "(a sublayer stronger than the shot's) to use it")


def _connect(args):
    from .authoring import connect

    done = connect(args.stage, args.output, prims=args.prim)
    if not args.quiet:
        for path, n in done:
            print(f"{path}: {n} connectivity triangles")
        _wrote(args.output, len(done))
    return 0


def _bind(args):
    from .authoring import bind

    done = bind(args.stage, args.output, prims=args.prim, unreal=args.export_unreal)
    if not args.quiet:
        for path, n in done:
            print(f"{path}: {n:,} hairs bound")
        print(f"wrote {Path(args.output).absolute()}: overs on {len(done)} render prim(s) (and their guides' "
              "connectivity where it was not authored, their skin binding where hair:scalp is animated); layer it "
              "over the shot to use it")
    return 0


def _clump(args):
    from .authoring import clump

    done = clump(args.stage, args.output,
                 count=_parsed("--count", args.count, int, "a whole number"),
                 curves=_parsed("--curves", args.curves, lambda t: [int(i) for i in t.split(",")],
                                "comma-separated guide indices (e.g. 0,12,40)"),
                 value=_parsed("--value", args.value, float, "a number"),
                 falloff=_parsed("--falloff", args.falloff, float, "a number"),
                 prims=args.prim)
    if not args.quiet:
        for c in done:
            print(f"{c.guides}: {len(c.ids)} guides in {len(c.curves)} clump(s) of "
                  f"{c.sizes.min()}-{c.sizes.max()} guides")
        _wrote(args.output, len(done))
    return 0


def _stitch(args):
    from .farm import stitch

    report = stitch(args.output, args.chunks, frames=_parsed("--frames", args.frames, _frames, "a frame range START-END"))
    if not args.quiet:
        for p in report.swept:
            print(f"removed {p}: left by a killed writer")
        print(f"wrote {report.output} (+ {report.topology.name}, {report.manifest.name}): {len(report.chunks)} "
              f"chunk(s), frames {report.frames[0]}-{report.frames[1]}, clip set on {report.clip_prim}; "
              "layer it over the shot")
    return 0


def _plan(args):
    from .farm import plan, shell_lines

    planned = plan(args.stage, args.output, _parsed("--chunk-size", args.chunk_size, int, "a whole number of frames"),
                   prims=args.prim,
                   frames=_parsed("--frames", args.frames, _frames, "a frame range START-END (e.g. 1-48)"),
                   **_motion(args))
    print(json.dumps(planned, indent=1) if args.format == "json" else "\n".join(shell_lines(planned)))
    return 0


COMPILED_NOTE = 0.05  # seconds of compiling below which resolve does not mention it


def _timing(report):
    """Where a single-layer resolve's time went: the setup, the frames and, apart, numba's compiling
    (once after an install; it would otherwise read as a slow frame)."""
    line = f"time: setup {report.setup:.1f} s, then {report.per_frame:.2f} s/frame"
    if report.compiling > COMPILED_NOTE:
        line += (f"; compiling the kernels took {report.compiling:.1f} s more (once after an install: later runs "
                 "load them from the cache)")
    return line


def _resolve(args):
    from .resolver import resolve

    frames = _parsed("--frames", args.frames, _frames, "a frame range START-END (e.g. 1-48, or --frames=-5-10)")
    motion = _motion(args)
    stage = args.stage
    if stage is None:
        from . import sample

        stage = sample.reuse_or_build(Path.cwd() / "usdhair_sample",
                                      None if args.quiet else lambda line: print(f"no STAGE given: {line}", file=sys.stderr))
    output = Path(args.output) if args.output else Path(stage).with_name("hair.usdc")
    if args.chunk_size is None and (args.workers is not None or args.scheduler is not None):
        raise UsdHairError(f"{'--workers' if args.workers is not None else '--scheduler'} needs --chunk-size N "
                           "(without it resolve writes one layer in this process)")
    if args.chunk_size is not None:
        from .farm import resolve_chunked

        report = resolve_chunked(stage, output, _parsed("--chunk-size", args.chunk_size, int, "a whole number of frames"),
                                 frames=frames, prims=args.prim,
                                 workers=_parsed("--workers", args.workers, int, "a whole number of processes"),
                                 scheduler=args.scheduler, progress=not args.quiet,
                                 debug_primvars=args.debug_primvars, layer_onto=args.layer_onto, stats=args.stats,
                                 **motion)
    else:
        report = resolve(stage, output, frames=frames, prims=args.prim, progress=not args.quiet,
                         debug_primvars=args.debug_primvars, layer_onto=args.layer_onto, stats=args.stats, **motion)
    for line in report.warnings:  # even with --quiet, as the collision warnings
        print(f"usdhair: warning: {line}", file=sys.stderr)
    unresolved = [c for c in report.collisions if c["after"]]
    for c in unresolved:  # a warning even with --quiet: the result still penetrates there
        why = (f"{c['unresolved']} of them roots inside the collider, which never move"
               if c["unresolved"] else "hair:collision:maxIterations ran out")
        print(f"usdhair: warning: {c['prim']} frame {c['frame']}: {c['after']} render CVs still collide ({why}); "
              "kept the best result", file=sys.stderr)
    if not args.quiet:
        if report.collisions:
            before = sum(c["before"] for c in report.collisions)
            after = sum(c["after"] for c in report.collisions)
            print(f"collisions: {before:,} colliding render CVs before resolution, {after:,} after, summed over "
                  f"{len(report.frames)} frames ({len(unresolved)} frame(s) with unresolved CVs)")
        subframes = (f" in {report.samples} samples" if report.samples != len(report.frames) else "")
        print(f"wrote {report.output}: {len(report.prims)} prim(s), {report.points_per_frame:,} points x "
              f"{len(report.frames)} frames ({report.frames[0]}-{report.frames[-1]}){subframes}")
        if args.chunk_size is None:
            print(f"  {_timing(report)}")
        else:
            setup = sorted(c["setup"] for c in report.chunks)[len(report.chunks) // 2]
            print(f"  {report.seconds:.1f} s in all, as a value-clip set of {len(report.chunks)} chunk(s) in "
                  f"{report.folder} (median setup {setup:.1f} s per chunk)"
                  + (f"; removed {len(report.swept)} temp file(s) of killed workers" if report.swept else ""))
        if report.layered is not None:
            print(f"wrote {report.layered}: the hair layered onto {args.layer_onto}")
        shown = report.layered or (Path(stage).with_name("shot_hair.usda") if args.stage is None else None)
        if shown is not None:
            print(f"view it in usdview (part of an OpenUSD build or of a DCC; usd-core has none):\n"
                  f"  PXR_PLUGINPATH_NAME={plugin.PLUGIN_DIR} usdview {shown}\n"
                  f"or render a frame with this package alone:\n"
                  f"  usdhair preview {stage} --output-layer {report.output} "
                  f"--frame {report.frames[len(report.frames) // 2]} -o frame.png")
    return 0


def _preview(args):
    import time

    from .preview import parse_size, sequence

    began = time.perf_counter()
    if args.frames is not None:
        start, end = _parsed("--frames", args.frames, _frames, "a frame range A-B (e.g. 1-48, or --frames=-5-10)")
        frames = list(range(math.ceil(start), math.floor(end) + 1)) if end >= start else []
        if not frames:
            raise UsdHairError(f"--frames {start:g}-{end:g}: no whole frame in that range")
    else:
        frames = [_parsed("--frame", args.frame, _finite, "a number")]
    images = sequence(args.stage, args.output, frames, output_layer=args.output_layer, camera=args.camera,
                      size=parse_size(args.size), color_by=args.color_by, compare=args.compare,
                      show_guides=args.show_guides, contact_sheet=args.contact_sheet, progress=not args.quiet)
    if not args.quiet:
        h, w = images[0].shape[:2]
        took = time.perf_counter() - began
        what = Path(args.output).absolute() if len(frames) == 1 else f"{len(frames)} frames {Path(args.output).absolute()}"
        print(f"wrote {what}: {w}x{h}, {took:.1f} s")
        if args.contact_sheet:
            print(f"wrote {Path(args.contact_sheet).absolute()}: {images[-1].shape[1]}x{images[-1].shape[0]}")
    return 0


def _warmup(args):
    import time

    from .warmup import warm

    began = time.perf_counter()
    report = warm(None if args.quiet else lambda line: print(f"warmup: {line}", file=sys.stderr))
    if not args.quiet:
        print(f"compiled {len(report['compiled'])} kernel(s), {len(report['loaded'])} were cached already, "
              f"{time.perf_counter() - began:.1f} s; cache: {', '.join(report['cache']) or 'none'}")
    return 0


def _check(args):
    from . import validation

    findings, failed = [], []
    for path in args.stages:
        shot = args.shot
        if shot is None and (named := validation.output_shot(path)) is not None:
            if not named:  # the layer of overs alone has no stage metadata to check: say what to do instead
                failed.append({"stage": path, "message": "a usdhair output layer, not a stage: check it over its "
                               "shot with --shot SHOT.usda (or check the root layer resolve --layer-onto wrote)"})
                continue
            print(f"usdhair check: {path} is a usdhair resolve output: checking it over the shot it names, {named} "
                  "(--shot SHOT.usda picks another)", file=sys.stderr)
            shot = named
        try:
            stage = validation.open_for_check(path, shot)
        except UsdHairError as exc:
            failed.append({"stage": path, "message": str(exc)})
            continue
        findings += validation.check(stage, label=path, stock=not args.usdhair_only)
    errors = sum(f.severity == "error" for f in findings) + len(failed)
    warnings = sum(f.severity == "warning" for f in findings)
    if args.json:
        print(json.dumps({"findings": [f.as_dict() for f in findings], "unreadable": failed,
                          "errors": errors, "warnings": warnings}, indent=1))
    else:
        for f in failed:  # the message names the stage first: say it once
            print(f"{f['stage']}: error: {f['message'].removeprefix(f['stage'] + ': ')}")
        for f in findings:
            print(f.line())
        print(f"usdhair check: {len(args.stages)} stage(s), {errors} error(s), {warnings} warning(s)", file=sys.stderr)
    return 1 if errors or (args.strict and warnings) else 0


def main(argv=None):
    """Run the CLI; returns the exit code (errors print one line, no traceback)."""
    args = _parser().parse_args(argv)
    restore = paths.raise_on_termination()  # SIGTERM/SIGHUP unwind like SIGINT: temporary files are removed
    try:
        if args.command == "check":
            return _check(args)
        if args.command == "plugin-path":
            print(plugin.PLUGIN_DIR)
            return 0
        if args.command == "connect":
            return _connect(args)
        if args.command == "bind":
            return _bind(args)
        if args.command == "clump":
            return _clump(args)
        if args.command == "preview":
            return _preview(args)
        if args.command == "stitch":
            return _stitch(args)
        if args.command == "plan":
            return _plan(args)
        if args.command == "warmup":
            return _warmup(args)
        return _resolve(args)
    except UsdHairError as exc:
        print(f"usdhair: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # an OS or USD error outside the file operations that name their file
        said = paths.one_line(exc)
        if said is None:
            raise
        print(f"usdhair: error: {said}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("usdhair: interrupted; the previous output is untouched", file=sys.stderr)
        return 130
    except paths.Terminated as exc:
        print(f"usdhair: stopped by {exc.name}; the previous output is untouched", file=sys.stderr)
        return 128 + exc.signum
    finally:
        restore()
