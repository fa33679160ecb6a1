"""Build the sample shots (generated on demand, not checked in).

    python samples/build_sample.py [FOLDER] [--only head_turn,shoulders,character,limb] [--hairs N]

FOLDER (default: samples/) gets head_turn/ (the quick start's head turn), shoulders/ (long hair on
shrugging shoulders, for collision resolution) and character/ (a head with a face, neck and
shoulders, long parted hair and a head whip: the gallery's shots, docs/gallery.md; 50,000 render
hairs, about 20 s to build; --hairs N builds a lighter one, as CI does) and limb/ (fur on an arm
bending 100 degrees at the elbow, its skin an animated hair:scalp: docs/howto/skin.md). Then, for example:

    usdhair resolve samples/head_turn/shot.usda -o samples/head_turn/hair.usdc
    usdhair resolve samples/character/shot.usda -o samples/character/hair.usdc --frames 1-24
    usdhair preview samples/character/shot.usda --output-layer samples/character/hair.usdc --frame 16 \\
        --camera /Shot/Cams/Front -o frame.png
"""

import argparse
import sys
from pathlib import Path

SHOTS = ("head_turn", "shoulders", "character", "limb")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="build_sample.py", description=__doc__.split("\n\n")[0],
                                     epilog="Prints the path of each shot.usda written.")
    parser.add_argument("folder", nargs="?", default=str(Path(__file__).resolve().parent),
                        help="where to build (default: the samples/ folder)")
    parser.add_argument("--only", default=",".join(SHOTS), metavar="NAMES",
                        help=f"comma-separated shots to build (default: all of {', '.join(SHOTS)})")
    parser.add_argument("--hairs", type=int, default=None, metavar="N",
                        help="render hairs of the character (default 50,000; fewer builds faster)")
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(",") if n]
    unknown = sorted(set(names) - set(SHOTS))
    if unknown:
        parser.error(f"--only: unknown shot(s) {', '.join(unknown)}; use {', '.join(SHOTS)}")
    if args.hairs is not None and args.hairs < 100:
        parser.error("--hairs: at least 100")

    from usdhair import character, limb, sample

    root = Path(args.folder)
    build = {"head_turn": sample.build, "shoulders": sample.build_shoulders,
             "character": (lambda f: character.build(f, hairs=args.hairs)) if args.hairs else character.build,
             "limb": limb.build_limb}
    for name in names:
        print(build[name](root / name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
