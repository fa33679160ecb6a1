"""Render the pictures of docs/preview.md into docs/images/ (small PNGs, checked in).

    python samples/make_pictures.py

Builds the samples into a temp folder, resolves the frames it needs there (with
--debug-primvars) and runs `usdhair preview` on them.
"""

import sys
import tempfile
import time
from pathlib import Path

from usdhair import cli, sample

IMAGES = Path(__file__).resolve().parent.parent / "docs" / "images"
SIZE = "480x360"


def run(*argv):
    began = time.perf_counter()
    if cli.main([str(a) for a in argv]) != 0:
        sys.exit(f"failed: usdhair {' '.join(map(str, argv))}")
    print(f"usdhair {argv[0]} ... {time.perf_counter() - began:.1f} s")


def main():
    IMAGES.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="usdhair_pictures_") as tmp:
        tmp = Path(tmp)
        head = sample.build(tmp / "head_turn")
        out = tmp / "head_turn" / "hair.usdc"
        run("resolve", head, "-o", out, "--frames", "30-30", "--debug-primvars", "--quiet")
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30.png", "--size", SIZE)
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30_clump.png",
            "--size", SIZE, "--color-by", "clump")
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30_blend.png",
            "--size", SIZE, "--color-by", "blend")
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30_compare.png",
            "--size", "360x320", "--color-by", "clump", "--compare")
        shoulders = sample.build_shoulders(tmp / "shoulders")
        out = tmp / "shoulders" / "hair.usdc"
        run("resolve", shoulders, "-o", out, "--frames", "24-24", "--quiet")
        run("preview", shoulders, "--output-layer", out, "--frame", 24, "-o", IMAGES / "shoulders_24.png",
            "--size", SIZE)
        run("preview", shoulders, "--output-layer", out, "--frame", 24, "-o", IMAGES / "shoulders_24_compare.png",
            "--size", "360x320", "--compare")


if __name__ == "__main__":
    main()
