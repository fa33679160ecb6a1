"""Render the gallery (docs/gallery.md) and the pictures of docs/preview.md into docs/images/.

    python samples/make_pictures.py [--hairs N] [--size PX]

Builds the samples into a temp folder and renders with usdhair's preview: Figure 1 (c) of the
talk, collision off vs on on the shoulders sample (close-up and cross-sections), and measures the
pops of each control ((a) clumps and (b) breaking on the character sample, (c) collision) over
frames 1-48. The Cycles pictures and the loops are samples/render_gallery.py's. Every figure
quoted in docs/gallery.md comes from this run: it writes docs/images/gallery.json, and
docs/gallery.md's figures are copied from it. --hairs / --size make a quicker, smaller run
(for trying it out; the checked-in gallery uses the defaults).
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from usdhair import character, cli, preview, sample
from usdhair.kernels import temporal

IMAGES = Path(__file__).resolve().parent.parent / "docs" / "images"
SIZE = "480x360"
HAIR = "/Shot/Char/Body/Head/Hair"
SHOULDERS_HAIR = "/Shot/Char/Head/Hair"
CHANGED = 0.05  # a pixel has changed when a channel moves by more than 5% of full scale
SHOTS = {  # Figure 1 (c) in preview: control, camera, frame (None: chosen by the run), colour. (a) and
    # (b) are rendered by Cycles and shown as loops: samples/render_gallery.py.
    "collision": ("collision", "/Shot/Cams/Shoulder", None, "collision"),
}
POPS = ("clumps", "breaking", "collision")  # pops are measured for each of these controls
POP_STRIDE = 10                   # pops are counted on every 10th render hair (memory)


def run(*argv):
    began = time.perf_counter()
    if cli.main([str(a) for a in argv]) != 0:
        sys.exit(f"failed: usdhair {' '.join(map(str, argv))}")
    print(f"usdhair {argv[0]} ... {time.perf_counter() - began:.1f} s")


def add_cameras(shot):
    """The shoulders sample's close-up and cross-section cameras, authored in its (temp) shot.usda."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    UsdGeom.Scope.Define(stage, "/Shot/Cams")
    character._camera(stage, "/Shot/Cams/Shoulder", (30.0, 8.0, 42.0), (9.0, -19.0, 0.0), focal=45.0)
    eye = (60.0, -20.0, 0.0)
    character._camera(stage, "/Shot/Cams/Section", eye, (0.0, -22.0, 0.0), focal=50.0, near=eye[0] - 9.0)
    character._camera(stage, "/Shot/Cams/SectionClose", eye, (0.0, -17.0, 0.0), focal=150.0, near=eye[0] - 9.0)
    stage.GetRootLayer().Save()


def changed_in_roi(off, on):
    """(fraction of the region of interest changed, ROI pixels): the ROI is every pixel that is not
    background in either image."""
    bg = preview.rk.BACKGROUND.astype(np.float32)
    roi = (np.abs(off - bg).max(axis=2) > 0.02) | (np.abs(on - bg).max(axis=2) > 0.02)
    diff = np.abs(off - on).max(axis=2) > CHANGED
    return float(diff[roi].mean()) if roi.any() else 0.0, int(roi.sum())


def clumped(dbg):
    """Fraction of render CVs whose effective clump blend is at least 0.5."""
    return float((dbg["blend"] >= 0.5).mean())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hairs", type=int, default=character.HAIRS)
    parser.add_argument("--size", type=int, default=320, help="each picture of a pair is PX x PX")
    args = parser.parse_args(argv)
    began = time.perf_counter()
    IMAGES.mkdir(parents=True, exist_ok=True)
    facts = {"hairs": args.hairs, "size": args.size}
    with tempfile.TemporaryDirectory(prefix="usdhair_pictures_") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        shot = str(character.build(tmp / "character", hairs=args.hairs))
        facts["build_seconds"] = round(time.perf_counter() - t, 1)
        size = (args.size, args.size)
        on = preview.Source(preview.open_stage(shot), compute=True, debug=True)
        off = {c: preview.Source(preview.controls_off(shot, c), compute=True, debug=True) for c in ("clumps", "breaking")}
        # (c) on the shoulders sample: its drape puts guides either side of the shoulder line (the
        # character's drape gives too few cut-in CVs to see), with close-up and section cameras.
        shoulders = sample.build_shoulders(tmp / "shoulders")
        add_cameras(shoulders)
        s_on = preview.Source(preview.open_stage(shoulders), compute=True, debug=True)
        s_off = preview.Source(preview.controls_off(shoulders, "collision"), compute=True, debug=True)
        stats = {}
        for f in range(14, 35, 2):
            s_on.computed(float(f))
            c = s_on.resolvers[0].collisions
            stats[f] = (c["before"], c["after"])
        best = max(stats, key=lambda f: stats[f][0] - stats[f][1])
        facts["collision_frames"] = {str(f): {"before": b, "after": a} for f, (b, a) in stats.items()}
        sides = {"clumps": (off["clumps"], on), "breaking": (off["breaking"], on), "collision": (s_off, s_on)}

        for name, (control, camera, frame, color) in SHOTS.items():
            frame = float(best if frame is None else frame)
            views = [(camera, f"fig1_{name}.png")]
            if name == "collision":
                views += [("/Shot/Cams/Section", "fig1_collision_section.png"),
                          ("/Shot/Cams/SectionClose", "fig1_collision_section_close.png")]
            for cam, image in views:
                rendered = {}
                for color_by in (["none", color] if color != "none" else ["none"]):
                    pics = [preview.Picture(s, size, cam, color_by) for s in sides[name]]
                    t = time.perf_counter()
                    pixels = preview.render_frame(pics, frame)
                    seconds = time.perf_counter() - t
                    out = IMAGES / (image if color_by == "none" else image.replace(".png", f"_{color_by}.png"))
                    preview.write_image(out, pixels)
                    w = size[0]
                    rendered[color_by] = pixels
                    frac, roi = changed_in_roi(pixels[:, :w], pixels[:, -w:])
                    facts.setdefault(name, {})[out.name] = {"frame": frame, "camera": cam, "changed_in_roi": round(frac, 4),
                                                            "roi_pixels": roi, "render_seconds": round(seconds, 1)}
                    print(f"{out.name}: frame {frame:g}, {frac:.1%} of {roi:,} ROI pixels changed, {seconds:.1f} s")
                if "collision" in rendered:
                    # ROI of the collision pair: where the fix acts (red in the collision colouring), grown.
                    from scipy import ndimage

                    right = rendered["collision"][:, -w:]
                    red = (right[..., 0] - right[..., 1]) > 0.15
                    roi = ndimage.binary_dilation(red, iterations=max(2, w // 40))
                    plain = rendered["none"]
                    diff = np.abs(plain[:, :w] - plain[:, -w:]).max(axis=2) > CHANGED
                    frac = float(diff[roi].mean()) if roi.any() else 0.0
                    key = Path(image).name
                    facts[name][key]["changed_in_fix_roi"] = round(frac, 4)
                    facts[name][key]["fix_roi_pixels"] = int(roi.sum())
                    print(f"{key}: {frac:.1%} of the {int(roi.sum()):,} pixels around the fix changed")
            hair = HAIR if name != "collision" else SHOULDERS_HAIR
            d_off, d_on = (s.computed(frame)[hair][1] for s in sides[name])
            facts[name]["clumped_on"], facts[name]["clumped_off"] = clumped(d_on), clumped(d_off)
            if name == "collision":
                c = s_on.resolvers[0].collisions
                facts[name]["inside_before"], facts[name]["inside_after"] = c["before"], c["after"]
                facts[name]["moved_cvs"] = int((d_on["collision"] > 0).sum())
                facts[name]["cvs"] = int(len(d_on["collision"]))

        # Pops over every frame 1-48 on a subset of hairs, for each control on against the same
        # control off.
        counts = on.resolvers[0].counts
        pick = np.flatnonzero(np.repeat(np.arange(len(counts)) % POP_STRIDE == 0, counts))
        seqs = {"on": [], "clumps": [], "breaking": [], "s_on": [], "collision": []}
        guides, s_guides = [], []
        from pxr import UsdGeom

        gattr = UsdGeom.PointBased(on.stage.GetPrimAtPath("/Shot/Sim/Guides")).GetPointsAttr()
        sattr = UsdGeom.PointBased(s_on.stage.GetPrimAtPath("/Shot/Sim/Guides")).GetPointsAttr()
        s_counts = s_on.resolvers[0].counts
        s_pick = np.flatnonzero(np.repeat(np.arange(len(s_counts)) % POP_STRIDE == 0, s_counts))
        t = time.perf_counter()
        for f in range(character.FRAMES[0], character.FRAMES[1] + 1):
            seqs["on"].append(on.computed(float(f))[HAIR][0][pick])
            for c in ("clumps", "breaking"):
                seqs[c].append(off[c].computed(float(f))[HAIR][0][pick])
            seqs["s_on"].append(s_on.computed(float(f))[SHOULDERS_HAIR][0][s_pick])
            seqs["collision"].append(s_off.computed(float(f))[SHOULDERS_HAIR][0][s_pick])
            guides.append(np.asarray(gattr.Get(f)))
            s_guides.append(np.asarray(sattr.Get(f)))
        facts["sequence_seconds"] = round(time.perf_counter() - t, 1)
        facts["pops"] = {}
        for c in POPS:
            mine, g = ("s_on", s_guides) if c == "collision" else ("on", guides)
            r = temporal.pop_report(np.asarray(seqs[mine]), np.asarray(g), np.asarray(seqs[c]))
            facts["pops"][c] = {k: r[k] for k in ("pops", "pop_cvs", "pop_frames", "ratio")}
            print(f"pops with {c} on (vs off): {r['pops']} on {r['pop_cvs']} CVs, frames {r['pop_frames']}")
        facts["pop_sample_cvs"] = int(len(pick))

        # docs/preview.md's pictures: the older samples, plain and by clump id.
        head = sample.build(tmp / "head_turn")
        out = tmp / "head_turn" / "hair.usdc"
        run("resolve", head, "-o", out, "--frames", "30-30", "--debug-primvars", "--quiet")
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30.png", "--size", SIZE,
            "--quiet")
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30_clump.png",
            "--size", SIZE, "--color-by", "clump", "--quiet")
        run("preview", head, "--output-layer", out, "--frame", 30, "-o", IMAGES / "head_turn_30_blend.png",
            "--size", SIZE, "--color-by", "blend", "--quiet")
        run("preview", head, "--frame", 30, "-o", IMAGES / "head_turn_30_compare.png", "--size", "360x320",
            "--color-by", "clump", "--compare", "--quiet")
        run("preview", shoulders, "--frame", 24, "-o", IMAGES / "shoulders_24_compare.png", "--size", "360x320",
            "--compare", "collision", "--quiet")
        for stale in ("shoulders_24.png", "fig1_clumps.png", "fig1_breaking.png", "fig1_breaking_sequence.png"):
            (IMAGES / stale).unlink(missing_ok=True)
    facts["total_seconds"] = round(time.perf_counter() - began, 1)
    (IMAGES / "gallery.json").write_text(json.dumps(facts, indent=1) + "\n")
    print(f"wrote {IMAGES}/gallery.json; {facts['total_seconds']} s in all")


if __name__ == "__main__":
    main()
