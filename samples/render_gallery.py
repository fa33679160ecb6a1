"""Render the gallery's Cycles pictures and loops (docs/gallery.md) into docs/images/.

    python samples/render_gallery.py [--quick] [--work DIR] [--only NAMES] [--samples N]

An optional step (usdhair does not depend on it): it needs Blender's `bpy` module in a Python of
its own (USDHAIR_BPY_PYTHON, default /work/bpyvenv/bin/python, as tests/test_blender.py) and
Pillow in this one (`pip install pillow`). Each picture is rendered from the USD output: the shot
is resolved with `usdhair resolve --layer-onto` (the control off on the left: the shot under a
layer that blocks it, written beside it) and the layered root is imported by Blender's own USD
importer and rendered by Cycles (samples/cycles_job.py: Principled Hair BSDF, OpenImageDenoise).

Pictures: the character from three-quarter front; Figure 1 (a) clumps off vs on and (b) breaking
off vs on (clumps off on both sides, so the left is the plain interpolated sheet) from behind,
each with a coverage pass that measures negative space; (b)'s "on" frame again with motion blur
(resolved with --shutter, blurred by Cycles); (c) collision off vs on on the shoulders sample, as
the close cross-section. Every panel is rendered by one Blender process in the background (Cycles
on THREADS threads, niceness 10) while this one draws the loops (the quick `usdhair preview`
renderer, control off | on: (b) over the whip, (c) over the shrug, as animated WebP and the frame
sequence) and runs samples/make_pictures.py (the preview figures). Writes docs/images/cycles.json
and docs/images/loops/loops.json, and rewrites the figures block of docs/gallery.md from them.
--quick: 256 px panels, a 12,000-hair character, into docs/images/quick/ (for trying it out; not
checked in).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

IMAGES = Path(__file__).resolve().parent.parent / "docs" / "images"
JOB = Path(__file__).resolve().parent / "cycles_job.py"
BPY = os.environ.get("USDHAIR_BPY_PYTHON", "/work/bpyvenv/bin/python")
HAIR = "/Shot/Char/Body/Head/Hair"
# Negative space in the coverage pass: a pixel is hair when the coverage averaged over a BOX x BOX
# window about it is at least COVERED (at 8 samples a pixel one pixel's coverage is noise: the
# window averages 392 samples); a gap is a run of at least MIN_GAP pixels that are not hair.
# RAW is the same count on single pixels (no window, a quarter covered, 2-pixel gaps).
BOX, COVERED, MIN_GAP = 7, 0.5, 4
RAW = (1, 0.25, 2)
# name: (sample, blocked on the left, blocked on both sides, camera, frame)
PAIRS = {
    "clumps": ("character", ("clumps",), (), "BackMid", 1),
    "breaking": ("character", ("clumps", "breaking"), ("clumps",), "BackMid", 13),
    "section": ("shoulders", ("collision",), (), "SectionClose", 24),
}
PORTRAIT = ("character", "Front", 1)
# One frame of the whip with motion blur: the (b) "on" panel again (same shot, camera, frame),
# resolved with samples across the shutter (at f-0.25, f and f+0.25: --motion-samples 2), which
# Blender's USD importer reads through the hair's Mesh Sequence Cache modifier.
SHUTTER, MOTION_SAMPLES = (-0.25, 0.25), 2
THREADS = 1  # Cycles' threads (the gallery is rendered on a shared machine)
# 8 samples a pixel, denoised, 2 bounces: a 1024 px panel of 50,000 hairs in minutes on one thread.
SAMPLES, BOUNCES, DENOISE = 8, 2, True
LOOPS = {  # name: (sample, blocked on the left, on both, camera, frames)
    "breaking": ("character", ("clumps", "breaking"), ("clumps",), "/Shot/Cams/Back", range(2, 33, 2)),
    "collision": ("shoulders", ("collision",), (), "/Shot/Cams/Section", range(1, 49, 2)),
}


def variant(shot, blocked, folder):
    """The shot with `blocked` controls off, as a layer file beside the work (none blocked: the shot)."""
    if not blocked:
        return Path(shot)
    from usdhair import preview

    path = Path(folder) / f"{'_'.join(blocked)}_off.usda"
    if not path.exists():
        preview.controls_off(str(shot), blocked).GetRootLayer().Export(str(path))
    return path


def resolved(shot, frame, folder, shutter=None):
    """Resolve `frame` of `shot` with --layer-onto (and with shutter: --shutter=OPEN,CLOSE
    --motion-samples MOTION_SAMPLES); returns the layered root (what Blender imports)."""
    import usdhair
    from usdhair.resolver import layered_root_path

    out = Path(folder) / f"{Path(shot).stem}_f{frame}{'_blur' if shutter else ''}" / "hair.usdc"
    root = layered_root_path(out, shot)
    if not root.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        usdhair.resolve(str(shot), str(out), frames=(frame, frame), layer_onto=str(shot), shutter=shutter,
                        motion_samples=MOTION_SAMPLES if shutter else None)
        print(f"resolved {Path(shot).name} frame {frame}{' across the shutter' if shutter else ''}: "
              f"{time.perf_counter() - t:.1f} s", flush=True)
    return root


def sharpness(png, mask_png):
    """Mean |horizontal luminance step| (0-1 a pixel) over the hair pixels of a coverage pass: a
    blurred strand's edges spread over more pixels, so motion blur lowers it."""
    from PIL import Image

    lum = np.asarray(Image.open(png).convert("L"), dtype=np.float64) / 255.0
    cover = np.asarray(Image.open(mask_png)).astype(np.float64)
    hair = cover >= 0.5 * cover.max()
    step = np.abs(np.diff(lum, axis=1))
    return float(step[hair[:, 1:]].mean())


def hair_centre(root, frame):
    """Blender's world position (metres, Z up) of the centre of the hair's bounds at `frame`."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(root))
    lo, hi = [], []
    cache = UsdGeom.BBoxCache(frame, [UsdGeom.Tokens.default_])
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves) and UsdGeom.Imageable(prim).ComputePurpose() == UsdGeom.Tokens.default_:
            box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
            lo.append(np.array(box.GetMin()))
            hi.append(np.array(box.GetMax()))
    c = (np.min(lo, axis=0) + np.max(hi, axis=0)) / 2 * UsdGeom.GetStageMetersPerUnit(stage)
    return [float(c[0]), float(-c[2]), float(c[1])]  # Y up -> Blender's Z up


def blender(jobs, folder):
    """Start the jobs in one Blender process (at niceness 10, Cycles on THREADS threads), in the
    background; returns a function that waits for it and returns its RESULT dicts."""
    path = Path(folder) / "jobs.json"
    path.write_text(json.dumps(jobs, indent=1))
    log = Path(folder) / "blender.log"
    nice = ["nice", "-n", str(10 - os.nice(0))] if os.nice(0) < 10 else []  # at niceness 10, not more
    with open(log, "w") as out:
        proc = subprocess.Popen(nice + [BPY, str(JOB), str(path)], stdout=out, stderr=subprocess.STDOUT, text=True)

    def wait():
        code = proc.wait()
        text = log.read_text()
        results = [json.loads(ln[len("RESULT "):]) for ln in text.splitlines() if ln.startswith("RESULT ")]
        if code != 0 or len(results) != len(jobs):
            sys.exit(f"Blender failed ({BPY}):\n{text[-4000:]}")
        return results

    return wait


def gaps(mask_png, box=BOX, covered=COVERED, min_gap=MIN_GAP):
    """Negative space in a coverage pass: along every row of the lower half of the hair (rows
    between the middle and the bottom of the rows that hold hair), the runs of at least min_gap
    pixels that are not hair between the row's first and last hair pixel. -> (runs, rows, hair px)."""
    from PIL import Image
    from scipy import ndimage

    cover = np.asarray(Image.open(mask_png)).astype(np.float64)
    cover /= 65535.0 if cover.max() > 255 else 255.0
    if cover.ndim == 3:
        cover = cover[..., 0]
    hair = (ndimage.uniform_filter(cover, box) if box > 1 else cover) >= covered
    rows = np.flatnonzero(hair.any(axis=1))
    if not len(rows):
        return 0, 0, 0
    lower = range((rows[0] + rows[-1]) // 2, rows[-1] + 1)
    runs = 0
    for r in lower:
        x = np.flatnonzero(hair[r])
        if len(x) < 2:
            continue
        step = np.diff(x) - 1  # background pixels between consecutive hair pixels
        runs += int((step >= min_gap).sum())
    return runs, len(lower), int(hair[lower.start:].sum())


def side_by_side(left, right, out, quality=86):
    from PIL import Image

    a, b = Image.open(left).convert("RGB"), Image.open(right).convert("RGB")
    gap = max(4, a.width // 128)
    img = Image.new("RGB", (a.width + gap + b.width, a.height), (12, 12, 14))
    img.paste(a, (0, 0))
    img.paste(b, (a.width + gap, 0))
    img.save(out, quality=quality)


def loop(name, shot, blocked, both, camera, frames, size, out_dir):
    """Preview frames of `shot`, control off | on, as a frame sequence (out_dir/loops/NAME/) and an
    animated WebP (out_dir/loop_NAME.webp, played forward and back); returns its facts."""
    from PIL import Image

    from usdhair import preview

    left = preview.Source(preview.controls_off(str(shot), blocked), compute=True)
    right = preview.Source(preview.controls_off(str(shot), both) if both else preview.open_stage(str(shot)),
                           compute=True)
    pics = [preview.Picture(s, (size, size), camera) for s in (left, right)]
    seq = out_dir / "loops" / name
    seq.mkdir(parents=True, exist_ok=True)
    for old in seq.glob("*.jpg"):
        old.unlink()
    images = []
    t = time.perf_counter()
    for f in frames:
        pixels = preview.render_frame(pics, float(f))
        img = Image.fromarray(np.clip(pixels * 255 + 0.5, 0, 255).astype(np.uint8))
        img.save(seq / f"{name}.{f:04d}.jpg", quality=80)
        images.append(img)
    seconds = time.perf_counter() - t
    out = out_dir / f"loop_{name}.webp"
    images[0].save(out, save_all=True, append_images=images[1:] + images[::-1][1:-1], duration=83, loop=0,
                   quality=70, method=4)
    print(f"loop {name}: {len(images)} frames, {seconds:.1f} s", flush=True)
    return {"frames": [frames[0], frames[-1], frames.step], "size": size, "seconds": round(seconds, 1),
            "camera": camera, "bytes": out.stat().st_size}


DOC = IMAGES.parent / "gallery.md"
BEGIN, END = "<!-- figures: written by samples/render_gallery.py -->", "<!-- end of figures -->"


def figures_markdown(facts, loops, pictures):
    """docs/gallery.md's figures (negative space, motion blur, timings) from this run's JSON."""
    r = facts["renders"]
    rows = [f"| {facts['size']} px, lower half of the hair | rows off / on | gaps, control off | gaps, control on "
            "| on / off |",
            "|---|---|---|---|---|"]
    for name, label in (("clumps", "(a) clumps"), ("breaking", "(b) breaking")):
        off, on = r[f"{name}_off"], r[f"{name}_on"]
        rows.append(f"| {label}, camera `{off['camera']}`, frame {off['frame']} | {off['rows']} / {on['rows']} | "
                    f"{off['gaps']:,} | {on['gaps']:,} | "
                    + (f"**{r[f'{name}_ratio']}** |" if off["gaps"] else "**none off** |"))
    raw = (f"Counted on single pixels instead (no window, a quarter covered is hair, gaps of 2 pixels), the "
           f"sampling noise inside the sheet counts as gaps too: (a) {r['clumps_off']['gaps_raw']:,} off, "
           f"{r['clumps_on']['gaps_raw']:,} on ({r['clumps_ratio_raw']} times); (b) "
           f"{r['breaking_off']['gaps_raw']:,} off, {r['breaking_on']['gaps_raw']:,} on "
           f"({r['breaking_ratio_raw']} times).")
    blur = r.get("motion_blur_sharpness")
    blur_text = (f"Motion blur, measured: the mean step in brightness from one pixel to the next along the rows, "
                 f"over the hair, is {blur['off']:.4f} without blur and {blur['on']:.4f} with it "
                 f"({blur['ratio']} times: the strands' edges are spread along their motion)." if blur else "")
    what = {"portrait": "character, three-quarter front", "clumps_off": "(a) clumps off", "clumps_on": "(a) clumps on",
            "breaking_off": "(b) breaking off", "breaking_on": "(b) breaking on",
            "breaking_blur": "(b) breaking on, motion blur", "section_off": "(c) cross-section off",
            "section_on": "(c) cross-section on"}
    hairs = {"section_off": 20_000, "section_on": 20_000}
    times = [f"Cycles on {facts['threads']} thread{'s' if facts['threads'] > 1 else ''} at niceness 10, "
             f"{facts['size']} x {facts['size']} a panel, {facts['samples']} samples a pixel"
             f"{', denoised by OpenImageDenoise' if facts['denoise'] else ', not denoised'}, hair as flat ribbons "
             f"facing the camera, {facts['bounces']} bounces; the coverage passes at 8 samples, no bounces. "
             "Wall times of the run that made the pictures above, on a 2-core machine shared with other work:", "",
             "| picture | hairs | import (s) | render (s) | coverage pass (s) |", "|---|---|---|---|---|"]
    for name, label in what.items():
        if name in r:
            e = r[name]
            times.append(f"| {label} | {hairs.get(name, facts['hairs']):,} | {e['import_seconds']} | "
                         f"{e['render_seconds']} | {e.get('mask_seconds', '-')} |")
    times += ["", f"Building the two samples took {facts['build_seconds']} s, resolving the {facts['resolved_frames']} "
              f"frames for Blender (`usdhair.resolve` with `layer_onto`) {facts['resolve_seconds']} s, and the Blender "
              f"process (every panel, one import each) {facts['blender_seconds']} s. The loops (`usdhair "
              f"preview`, both sides computed in one process, {loops['breaking']['size']} px a side): "
              + ", ".join(f"{n} {len(range(l['frames'][0], l['frames'][1] + 1, l['frames'][2]))} frames in "
                          f"{l['seconds']} s" for n, l in loops.items())
              + f". The preview figures (`samples/make_pictures.py`) {pictures['total_seconds']} s. "
              f"The whole run: {facts['total_seconds']} s."]
    return "\n".join([BEGIN, "", "### Negative space", "", *rows, "", raw, "", "### Motion blur", "", blur_text, "",
                      "### How long each render took", "", *times, "", END])


def write_figures():
    """Rewrite docs/gallery.md's figures block from docs/images/*.json (a full-size run's)."""
    facts = json.loads((IMAGES / "cycles.json").read_text())
    loops = json.loads((IMAGES / "loops" / "loops.json").read_text())
    pictures = json.loads((IMAGES / "gallery.json").read_text())
    text = DOC.read_text()
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    DOC.write_text(head + figures_markdown(facts, loops, pictures) + tail)
    print(f"wrote the figures into {DOC}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="256 px panels, 12,000 hairs, fewer samples")
    parser.add_argument("--work", help="keep the built samples and resolved layers here (default: a temp folder)")
    parser.add_argument("--only", default="portrait,pairs,loops,figures",
                        help="any of portrait,pairs,loops,figures (figures: samples/make_pictures.py, the "
                             "preview figures and their measurements; not with --quick)")
    parser.add_argument("--samples", type=int, default=SAMPLES, help=f"Cycles samples a pixel (default {SAMPLES})")
    args = parser.parse_args(argv)
    import make_pictures  # beside this script
    from usdhair import character, sample

    size = 256 if args.quick else 1024
    samples = args.samples
    hairs = 12_000 if args.quick else character.HAIRS
    only = set(args.only.split(","))
    began = time.perf_counter()
    out_dir = IMAGES / "quick" if args.quick else IMAGES
    out_dir.mkdir(parents=True, exist_ok=True)
    facts_path = out_dir / "cycles.json"
    # A run of every picture starts its figures afresh; a partial run (--only) updates them.
    full = {"portrait", "pairs"} <= only
    facts = json.loads(facts_path.read_text()) if facts_path.exists() and not full else {}
    facts.update({"size": size, "samples": samples, "bounces": BOUNCES, "denoise": DENOISE, "threads": THREADS,
                  "hairs": hairs,
                  "box": BOX, "covered": COVERED, "min_gap": MIN_GAP, "raw": RAW,
                  "shutter": list(SHUTTER), "motion_samples": MOTION_SAMPLES})
    facts.setdefault("renders", {})
    with tempfile.TemporaryDirectory(prefix="usdhair_gallery_") as tmp:
        work = Path(args.work or tmp)
        work.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        shots = {}
        for name, build in (("character", lambda f: character.build(f, hairs=hairs)),
                            ("shoulders", sample.build_shoulders)):
            shot = work / name / "shot.usda"
            if not shot.exists():
                build(work / name)
                if name == "shoulders":
                    make_pictures.add_cameras(shot)  # its close-up and cross-section cameras
            shots[name] = shot
        facts["build_seconds"] = round(time.perf_counter() - t, 1)
        frames_dir = work / "frames"
        frames_dir.mkdir(exist_ok=True)
        jobs, names = [], []

        def job(name, root, camera, frame, mask, blur=False):
            jobs.append({"usd": str(root), "camera": camera, "frame": frame, "size": size, "samples": samples,
                         "denoise": DENOISE, "bounces": BOUNCES, "threads": THREADS, "motion_blur": blur,
                         "shutter": SHUTTER[1] - SHUTTER[0],
                         "target": hair_centre(root, frame), "beauty": str(frames_dir / f"{name}.png"),
                         "mask": str(frames_dir / f"{name}_mask.png") if mask else None,
                         "cutaway": camera.startswith("Section")})
            names.append(name)

        t = time.perf_counter()
        if "pairs" in only:
            for name, (s, blocked, both, cam, f) in PAIRS.items():
                for side, b in (("off", blocked), ("on", both)):
                    shot = variant(shots[s], b, work / s)
                    job(f"{name}_{side}", resolved(shot, f, work / s), cam, f, name in ("clumps", "breaking"))
            # The motion-blurred frame: (b)'s "on" panel resolved across the shutter.
            s, blocked, both, cam, f = PAIRS["breaking"]
            job("breaking_blur", resolved(variant(shots[s], both, work / s), f, work / s, SHUTTER), cam, f, False,
                blur=True)
        if "portrait" in only:
            s, cam, f = PORTRAIT
            job("portrait", resolved(shots[s], f, work / s), cam, f, False)
        facts["resolve_seconds"] = round(time.perf_counter() - t, 1)
        facts["resolved_frames"] = len({j["usd"] for j in jobs})
        # Blender renders in the background (one process, every panel) while this one draws the loops
        # and the preview figures.
        t = time.perf_counter()
        waiting = blender(jobs, work) if jobs else None
        if "loops" in only:
            loops = {}
            for name, (s, blocked, both, cam, frames) in LOOPS.items():
                loops[name] = loop(name, shots[s], blocked, both, cam, frames, 256 if args.quick else 320, out_dir)
            (out_dir / "loops" / "loops.json").write_text(json.dumps(loops, indent=1) + "\n")
        if "figures" in only and not args.quick:
            make_pictures.main([])
        if waiting:
            results = waiting()
            facts["blender_seconds"] = round(time.perf_counter() - t, 1)
            for name, j, r in zip(names, jobs, results):
                entry = {"camera": j["camera"], "frame": j["frame"], "render_seconds": r["render_seconds"],
                         "motion_blur": j["motion_blur"],
                         "import_seconds": r["import_seconds"], "curves": r["curves"],
                         "constant_width_fix": r["width_fix"]}
                if j["mask"]:
                    runs, rows, px = gaps(j["mask"])
                    entry.update(mask_seconds=r["mask_seconds"], gaps=runs, rows=rows, hair_pixels=px,
                                 gaps_raw=gaps(j["mask"], *RAW)[0])
                facts["renders"][name] = entry
                print(f"{name}: {entry}", flush=True)
            from PIL import Image

            if "portrait" in names:
                Image.open(frames_dir / "portrait.png").convert("RGB").save(out_dir / "cycles_portrait.jpg",
                                                                            quality=88)
            for name in PAIRS:
                if f"{name}_on" in names:
                    side_by_side(frames_dir / f"{name}_off.png", frames_dir / f"{name}_on.png",
                                 out_dir / f"cycles_{name}.jpg")
                    if name in ("clumps", "breaking"):
                        off, on = facts["renders"][f"{name}_off"]["gaps"], facts["renders"][f"{name}_on"]["gaps"]
                        facts["renders"][f"{name}_ratio"] = round(on / max(off, 1), 2)
                        raw = [facts["renders"][f"{name}_{k}"]["gaps_raw"] for k in ("off", "on")]
                        facts["renders"][f"{name}_ratio_raw"] = round(raw[1] / max(raw[0], 1), 2)
                        side_by_side(frames_dir / f"{name}_off_mask.png", frames_dir / f"{name}_on_mask.png",
                                     out_dir / f"cycles_{name}_mask.jpg", quality=70)
            if "breaking_blur" in names:
                # Blur off (the (b) "on" panel) | on, and how much it softens the hair's edges.
                side_by_side(frames_dir / "breaking_on.png", frames_dir / "breaking_blur.png",
                             out_dir / "cycles_motion_blur.jpg")
                cover = frames_dir / "breaking_on_mask.png"
                off, on = (sharpness(frames_dir / f"{n}.png", cover) for n in ("breaking_on", "breaking_blur"))
                facts["renders"]["motion_blur_sharpness"] = {"off": round(off, 4), "on": round(on, 4),
                                                             "ratio": round(on / off, 2)}
    if jobs:
        facts["total_seconds"] = round(time.perf_counter() - began, 1)
        facts_path.write_text(json.dumps(facts, indent=1) + "\n")
        print(f"wrote {facts_path}")
    if full and {"loops", "figures"} <= only and not args.quick:
        write_figures()
    print(f"{time.perf_counter() - began:.1f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
