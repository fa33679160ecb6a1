"""The `usdhair` command line: thin front end over the library."""

import argparse
import sys
from pathlib import Path

from . import plugin
from .errors import UsdHairError


def _frames(text):
    try:
        start, _, end = text.partition("-")
        return (float(start), float(end or start))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not START-END (e.g. 1-24)") from None


def _parser():
    parser = argparse.ArgumentParser(prog="usdhair", description="Dynamic hair interpolation for USD.")
    sub = parser.add_subparsers(dest="command", required=True)

    res = sub.add_parser("resolve", help="interpolate render hairs over a frame range into an output layer")
    res.add_argument("stage", nargs="?", help="shot stage (default: build and resolve the bundled sample)")
    res.add_argument("-o", "--output", help="output layer (.usdc); default hair.usdc beside the stage")
    res.add_argument("--frames", type=_frames, help="inclusive START-END (default: the stage's time codes)")
    res.add_argument("--prim", action="append", default=[], metavar="PATH",
                     help="render prim to resolve (repeatable; default: every prim with HairInterpolationAPI)")
    res.add_argument("--quiet", action="store_true", help="no progress bar or summary")

    sub.add_parser("plugin-path", help="print the folder to put on PXR_PLUGINPATH_NAME for usdview and DCCs")
    return parser


def _resolve(args):
    from .resolver import resolve

    stage = args.stage
    if stage is None:
        from . import sample

        folder = Path.cwd() / "usdhair_sample"
        if not args.quiet:
            print(f"no STAGE given: building the bundled sample in {folder}", file=sys.stderr)
        stage = sample.build(folder)
    output = Path(args.output) if args.output else Path(stage).with_name("hair.usdc")
    report = resolve(stage, output, frames=args.frames, prims=args.prim, progress=not args.quiet)
    if not args.quiet:
        per_frame = report.seconds / len(report.frames)
        print(f"wrote {report.output}: {len(report.prims)} prim(s), {report.points_per_frame:,} points x "
              f"{len(report.frames)} frames ({report.frames[0]}-{report.frames[-1]}), {per_frame:.2f} s/frame")
        if args.stage is None:
            print(f"view it layered onto the shot:\n  PXR_PLUGINPATH_NAME={plugin.PLUGIN_DIR} "
                  f"usdview {Path(stage).with_name('shot_hair.usda')}")
    return 0


def main(argv=None):
    """Run the CLI; returns the exit code (errors print one line, no traceback)."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "plugin-path":
            print(plugin.PLUGIN_DIR)
            return 0
        return _resolve(args)
    except UsdHairError as exc:
        print(f"usdhair: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("usdhair: interrupted; the previous output is untouched", file=sys.stderr)
        return 130
