"""usdhair preview: renders the composed stage to an image through OpenImageIO."""

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import Groom, edit, wave, write_stage
from pxr import Gf, Sdf, UsdGeom
from usdhair import cli, preview, tokens
from usdhair.kernels import render as rk


def _shot(tmp_path):
    g = Groom(hairs=80)
    frames = {1: g.guide_rest, 2: wave(g.guides).reshape(-1, 3), 3: wave(g.guides, 1.0).reshape(-1, 3)}
    return write_stage(tmp_path / "shot.usda", g, frames=frames, clump_id=[i % 3 for i in range(len(g.guides))])


def _read(path):
    img = oiio.ImageInput.open(str(path))
    assert img is not None, oiio.geterror()
    spec = img.spec()
    pixels = img.read_image("uint8")
    img.close()
    return spec, np.asarray(pixels)


def _background():
    return np.round(rk.BACKGROUND * 255).astype(int)


@pytest.fixture
def resolved(tmp_path):
    stage = _shot(tmp_path)
    out = tmp_path / "hair.usdc"
    assert cli.main(["resolve", str(stage), "-o", str(out), "--quiet", "--debug-primvars"]) == 0
    return stage, out


def test_writes_png_of_size_with_hair(resolved, tmp_path):
    stage, out = resolved
    png = tmp_path / "f.png"
    assert cli.main(["preview", str(stage), "--output-layer", str(out), "--frame", "2", "-o", str(png),
                     "--size", "64x48", "--quiet"]) == 0
    spec, px = _read(png)
    assert (spec.width, spec.height, spec.nchannels) == (64, 48, 3)
    differs = np.abs(px.astype(int) - _background()).sum(axis=2) > 6
    assert 0.02 < differs.mean() < 0.9  # hair covers part of the frame, the rest is background
    assert not differs[0, 0] and not differs[-1, -1]


def test_color_by_clump_and_blend(resolved, tmp_path):
    stage, out = resolved
    for mode in ("clump", "blend"):
        png = tmp_path / f"{mode}.png"
        assert cli.main(["preview", str(stage), "--output-layer", str(out), "--frame", "3", "-o", str(png),
                         "--size", "40x40", "--color-by", mode, "--quiet"]) == 0


def test_color_by_without_debug_primvars_is_clear_error(tmp_path, capsys):
    stage = _shot(tmp_path)
    out = tmp_path / "hair.usdc"
    assert cli.main(["resolve", str(stage), "-o", str(out), "--quiet"]) == 0
    assert cli.main(["preview", str(stage), "--output-layer", str(out), "--frame", "2", "-o",
                     str(tmp_path / "x.png"), "--color-by", "clump"]) == 1
    assert "--debug-primvars" in capsys.readouterr().err


def test_camera_is_honored(resolved, tmp_path):
    stage, out = resolved

    def add_camera(s):
        cam = UsdGeom.Camera.Define(s, "/World/Cam")
        cam.AddTranslateOp().Set(Gf.Vec3d(2.0, 1.5, 12.0))
        cam.CreateFocalLengthAttr(35.0)

    edit(stage, add_camera)
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    base = ["preview", str(stage), "--output-layer", str(out), "--frame", "2", "--size", "48x48", "--quiet"]
    assert cli.main(base + ["-o", str(a)]) == 0
    assert cli.main(base + ["-o", str(b), "--camera", "/World/Cam"]) == 0
    assert not np.array_equal(_read(a)[1], _read(b)[1])
    assert cli.main(base + ["-o", str(b), "--camera", "/World/Nope"]) == 1


def test_bad_extension_and_missing_frame(resolved, tmp_path, capsys):
    stage, out = resolved
    base = ["preview", str(stage), "--output-layer", str(out), "--size", "16x16"]
    assert cli.main(base + ["--frame", "2", "-o", str(tmp_path / "f.bmpx")]) == 1
    assert "unknown image format" in capsys.readouterr().err
    assert cli.main(base + ["--frame", "7", "-o", str(tmp_path / "f.png")]) == 1
    err = capsys.readouterr().err
    assert "frame 7" in err and "1-3" in err
    assert cli.main(base + ["--frame", "2", "--size", "big", "-o", str(tmp_path / "f.png")]) == 1


def test_exr_and_compare(resolved, tmp_path):
    stage, out = resolved
    exr = tmp_path / "f.exr"
    assert cli.main(["preview", str(stage), "--frame", "2", "-o", str(exr), "--size", "24x16", "--quiet"]) == 0
    spec = oiio.ImageInput.open(str(exr)).spec()
    assert (spec.width, spec.height) == (24, 16)
    png = tmp_path / "cmp.png"
    assert cli.main(["preview", str(stage), "--output-layer", str(out), "--frame", "3", "-o", str(png),
                     "--size", "32x32", "--compare", "--quiet"]) == 0
    spec, px = _read(png)
    assert spec.height == 32 and spec.width > 64


# --------------------------------------------------------------------------- compare per control

def _halves(png):
    _, px = _read(png)
    w = (px.shape[1] - 2) // 2  # 32-wide images: a 2-pixel gap
    return px[:, :w].astype(int), px[:, -w:].astype(int)


def _break_shot(tmp_path):
    """Clumps authored, and break distances that the wave exceeds (so breaking changes the picture)."""
    stage = _shot(tmp_path)

    def add_breaks(s):
        p = s.GetPrimAtPath("/World/Groom/Hair")
        p.CreateAttribute(tokens.BREAK_MIN, Sdf.ValueTypeNames.Float).Set(0.0)
        p.CreateAttribute(tokens.BREAK_MAX, Sdf.ValueTypeNames.Float).Set(0.05)

    edit(stage, add_breaks)
    return stage


def _compare(stage, control, png):
    assert cli.main(["preview", str(stage), "--frame", "3", "--size", "48x40", "--quiet", "--compare", control,
                     "-o", str(png)]) == 0
    return _halves(png)


def _changed(a, b):
    return (np.abs(a - b).sum(axis=2) > 12).mean()


def test_compare_blocks_only_the_named_control(tmp_path):
    clumped = _shot(tmp_path)  # clump ids only
    (tmp_path / "b").mkdir()
    breaking = _break_shot(tmp_path / "b")  # clump ids and break distances the wave exceeds
    out = {c: _compare(clumped, c, tmp_path / f"{c}.png") for c in ("collision", "weights", "breaking", "clumps")}
    # No colliders, no manual weights or blend, no break distances: blocking them changes nothing.
    for control in ("collision", "weights", "breaking"):
        assert np.array_equal(*out[control])
    assert _changed(*out["clumps"]) > 0.005
    off, on = _compare(breaking, "breaking", tmp_path / "b.png")
    assert _changed(off, on) > 0.005
    assert np.array_equal(off, out["clumps"][1])  # breaking off: the clumps-only picture
    bare = tmp_path / "bare.png"  # a bare --compare blocks everything
    assert cli.main(["preview", str(breaking), "--frame", "3", "--size", "48x40", "--quiet", "--compare",
                     "-o", str(bare)]) == 0
    assert np.array_equal(_halves(bare)[0], out["clumps"][0])


def test_controls_off_stage_blocks_in_memory(tmp_path):
    stage = _break_shot(tmp_path)
    before = stage.read_bytes()
    off = preview.controls_off(str(stage), "breaking")
    hair, guides = off.GetPrimAtPath("/World/Groom/Hair"), off.GetPrimAtPath("/World/Sim/Guides")
    assert hair.GetAttribute(tokens.BREAK_MIN).Get() is None and hair.GetAttribute(tokens.BREAK_MAX).Get() is None
    assert guides.GetAttribute(tokens.CLUMP_ID).Get() is not None  # clumps stay on
    off = preview.controls_off(str(stage), "clumps")
    assert off.GetPrimAtPath("/World/Sim/Guides").GetAttribute(tokens.CLUMP_ID).Get() is None
    assert off.GetPrimAtPath("/World/Groom/Hair").GetAttribute(tokens.BREAK_MAX).Get() == pytest.approx(0.05)
    assert off.GetRootLayer().anonymous and stage.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shot.usda"]


def test_color_by_collision_shows_the_blend(tmp_path):
    from test_collision import shot as collision_shot

    stage, _ = collision_shot(tmp_path)
    png = tmp_path / "c.png"
    assert cli.main(["preview", str(stage), "--frame", "2", "--size", "96x96", "--quiet", "--compare", "collision",
                     "--color-by", "collision", "-o", str(png)]) == 0
    _, px = _read(png)
    red = (px[..., 0].astype(int) - px[..., 1] > 40)
    half = (px.shape[1] - 2) // 2
    assert not red[:, :half].any()          # collision off: nothing moved
    assert red[:, -half:].mean() > 0.001    # on: the CVs moved out of the sphere are red
    out = tmp_path / "hair.usdc"
    assert cli.main(["resolve", str(stage), "-o", str(out), "--quiet", "--debug-primvars"]) == 0
    png2 = tmp_path / "c2.png"
    assert cli.main(["preview", str(stage), "--output-layer", str(out), "--frame", "2", "--size", "96x96", "--quiet",
                     "--color-by", "collision", "-o", str(png2)]) == 0
    _, px2 = _read(png2)
    assert np.array_equal(px2, px[:, -half:])  # the same picture from the --debug-primvars output


# --------------------------------------------------------------------------- lighting

def _sheets(n_sheets, spacing=0.05, width=0.01, z0=0.0):
    """n_sheets layers of parallel straight hairs along x, `spacing` apart in y, stacked along z."""
    ys = np.arange(-1.0, 1.0, spacing)
    pts = []
    for k in range(n_sheets):
        for y in ys:
            pts.append([[-1.0, y, z0 + 0.1 * k], [0.0, y, z0 + 0.1 * k], [1.0, y, z0 + 0.1 * k]])
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    counts = np.full(len(pts) // 3, 3)
    return pts, counts, np.full(len(pts), width)


@pytest.mark.parametrize("n", [1, 3])
def test_transmittance_through_ribbons(n):
    """Behind n sheets of ribbons each covering w/d of the light's view, the light is
    exp(-n * -ln(1 - opacity) * w / d) (each ribbon stops `opacity` of what it covers), for
    ribbons denser than the map's texels."""
    pts, counts, widths = _sheets(n, spacing=0.004, width=0.001)
    seg = rk.segments(counts)
    seg_len = np.linalg.norm(pts[seg + 1] - pts[seg], axis=1)
    light = np.array([0.0, 0.0, -1.0])  # toward the light: -z; the sheets at z >= 0 are between it and z = 1
    probe = np.array([[x, y, 1.0] for x in np.linspace(-0.5, 0.5, 5) for y in np.linspace(-0.5, 0.5, 5)])
    lo, hi = np.array([-1.0, -1.0, -0.2]), np.array([1.0, 1.0, 1.2])
    maps = rk.LightMaps(light, (pts, seg, np.full(len(seg), 0.001), seg_len), (np.zeros((0, 3)), np.zeros((0, 3))),
                        lo, hi)
    t = maps.transmittance(probe + [0.0013, 0.0021, 0.0])
    expected = np.exp(n * np.log1p(-rk.RIBBON_OPACITY) * 0.001 / 0.004)
    assert np.allclose(t, expected, rtol=0.05)
    # In front of the sheets (toward the light) nothing is in the way.
    assert np.allclose(maps.transmittance(probe * [1, 1, -0.15]), 1.0, atol=0.02)


def _plane(z=2.0, size=1.5):
    v = np.array([[-size, -size, z], [size, -size, z], [size, size, z], [-size, size, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_hair_shadows_the_mesh_behind_it():
    pts, counts, widths = _sheets(2, spacing=0.01, width=0.01)
    pts = pts * [0.3, 0.3, 1.0]  # a 0.6 x 0.6 patch at z = 0, 0.1
    cam = rk.Camera(np.array([0.0, 0.0, -6.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                    np.array([0.0, 0.0, -1.0]), 0.4, 0.4)
    light = rk.normalize(np.array([-1.0, 0.0, -1.0]))  # the patch's shadow falls on the plane around x = 2
    hair = [(pts, counts, widths, None)]
    lit = rk.render(cam, 64, 64, hair, [_plane(size=3.0)], light=light, rim=False, shadows=False)
    shaded = rk.render(cam, 64, 64, hair, [_plane(size=3.0)], light=light, rim=False, shadows=True)
    x, y, _ = cam.project(np.array([[1.85, -0.15, 2.0], [2.15, 0.15, 2.0]]), 64, 64)
    shadow = (slice(int(min(y)), int(max(y)) + 1), slice(int(min(x)), int(max(x)) + 1))
    assert shaded[shadow].mean() < 0.6 * lit[shadow].mean()
    x, y, _ = cam.project(np.array([[-1.85, -0.15, 2.0], [-2.15, 0.15, 2.0]]), 64, 64)
    elsewhere = (slice(int(min(y)), int(max(y)) + 1), slice(int(min(x)), int(max(x)) + 1))
    assert np.allclose(shaded[elsewhere], lit[elsewhere], atol=2e-3)  # no shadow where no hair is in the way
    # Without hair the plane is unshadowed: shadows come from the ribbons, not from the map.
    assert np.allclose(rk.render(cam, 64, 64, [], [_plane(size=3.0)], light=light, rim=False, shadows=True),
                       rk.render(cam, 64, 64, [], [_plane(size=3.0)], light=light, rim=False, shadows=False),
                       atol=1e-6)


def test_rim_light_brightens_the_silhouette():
    pts, counts, widths = _sheets(1, spacing=0.04, width=0.01)
    cam = rk.Camera(np.array([0.0, 0.0, -6.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                    np.array([0.0, 0.0, -1.0]), 0.3, 0.3)
    hair = [(pts, counts, widths, None)]
    with_rim = rk.render(cam, 48, 48, hair, rim=True)
    without = rk.render(cam, 48, 48, hair, rim=False)
    covered = np.abs(without - rk.BACKGROUND).sum(axis=2) > 0.05
    assert covered.mean() > 0.2
    assert (with_rim - without)[covered].mean() > 0.01 and (with_rim >= without - 1e-6).all()


def test_near_clipping_plane_cuts_geometry():
    cam = rk.Camera(np.array([0.0, 0.0, -6.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]),
                    np.array([0.0, 0.0, -1.0]), 0.4, 0.4)
    full = rk.render(cam, 32, 32, [], [_plane(z=2.0)])
    cam.near = 9.0  # beyond the plane (at depth 8)
    assert np.allclose(rk.render(cam, 32, 32, [], [_plane(z=2.0)]), rk.BACKGROUND, atol=1 / 255)
    assert not np.allclose(full, rk.BACKGROUND, atol=1 / 255)


def test_show_guides_overlay(resolved, tmp_path):
    stage, out = resolved
    base = ["preview", str(stage), "--output-layer", str(out), "--frame", "2", "--size", "64x64", "--quiet"]
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert cli.main(base + ["-o", str(a)]) == 0
    assert cli.main(base + ["-o", str(b), "--show-guides"]) == 0
    guide = np.round(rk.GUIDE_COLOR * 255).astype(int)

    def near_guide(px):
        return (np.abs(px.astype(int) - guide).sum(axis=2) < 120).mean()

    assert near_guide(_read(a)[1]) < 0.001 and near_guide(_read(b)[1]) > 0.01


# --------------------------------------------------------------------------- sequences

def test_sequence_and_contact_sheet(resolved, tmp_path):
    stage, out = resolved
    folder = tmp_path / "frames"
    folder.mkdir()
    assert cli.main(["preview", str(stage), "--output-layer", str(out), "--frames", "1-3", "-o",
                     str(folder / "f.####.png"), "--size", "40x30", "--contact-sheet", str(folder / "sheet.png"),
                     "--quiet"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["f.0001.png", "f.0002.png", "f.0003.png", "sheet.png"]
    frames = [_read(folder / f"f.000{i}.png")[1] for i in (1, 2, 3)]
    assert not np.array_equal(frames[0], frames[2])  # the hair moves
    spec, sheet = _read(folder / "sheet.png")
    # Tiles of 40x30 with 4-pixel gaps, in ceil(sqrt(3 * 30 / 40)) = 2 columns and 2 rows.
    assert (spec.width, spec.height) == (2 * 44 + 4, 2 * 34 + 4)
    assert np.abs(sheet[4:34, 4:44].astype(int) - frames[0].astype(int)).max() <= 1


# --------------------------------------------------------------------------- errors (through the CLI, in a process)

def _run(args, cwd):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "usdhair", "preview", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def _one_line_error(proc, *needles):
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("usdhair: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _listing(folder):
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*"))


@pytest.fixture
def shot_dir(tmp_path):
    """tmp/x/shot.usda (+ hair.usdc resolved with debug primvars) and an empty tmp/work folder."""
    (tmp_path / "x").mkdir()
    (tmp_path / "work").mkdir()
    stage = _shot(tmp_path / "x")
    assert cli.main(["resolve", str(stage), "-o", str(tmp_path / "x" / "hair.usdc"), "--quiet", "--debug-primvars"]) == 0
    return tmp_path


@pytest.mark.parametrize("case", ["huge size", "output layer is the shot", "output layer is a shot sublayer",
                                  "frames without ####", "output is a directory", "sheet is a frame"])
def test_bad_preview_arguments_are_refused_up_front(shot_dir, case):
    work = shot_dir / "work"
    (work / "adir.png").mkdir()
    args = {
        "huge size": ["../x/shot.usda", "--frame", "2", "-o", "f.png", "--size", "16384x16384"],
        "output layer is the shot": ["../x/shot.usda", "--output-layer", "../x/shot.usda", "--frame", "2", "-o", "f.png"],
        "output layer is a shot sublayer": ["../x/shot.usda", "--output-layer", "./../x/shot.usda", "--frame", "2",
                                            "-o", "f.png", "--compare", "clumps"],
        "frames without ####": ["../x/shot.usda", "--frames", "1-3", "-o", "f.png"],
        "output is a directory": ["../x/shot.usda", "--frame", "2", "-o", "adir.png"],
        "sheet is a frame": ["../x/shot.usda", "--frames", "1-2", "-o", "f.####.png", "--contact-sheet", "f.0001.png"],
    }[case]
    before = _listing(shot_dir)
    inputs = {p: p.read_bytes() for p in (shot_dir / "x").iterdir()}
    line = _one_line_error(_run(args, work))
    needle = {"huge size": "4096", "output layer is the shot": "is a layer of the shot",
              "output layer is a shot sublayer": "is a layer of the shot", "frames without ####": "####",
              "output is a directory": "is a directory", "sheet is a frame": "--contact-sheet"}[case]
    assert needle in line
    assert _listing(shot_dir) == before
    assert {p: p.read_bytes() for p in (shot_dir / "x").iterdir()} == inputs


def test_compare_with_relative_stage_paths(shot_dir):
    work = shot_dir / "work"
    proc = _run(["../x/shot.usda", "--frame", "2", "-o", "cmp.png", "--size", "32x24", "--compare", "--quiet"], work)
    assert proc.returncode == 0, proc.stderr
    assert _listing(work) == ["cmp.png"]
    # From the parent folder with ./x: an error names the user's data, never a temporary file.
    proc = _run(["./x/shot.usda", "--frame", "9", "-o", "work/cmp2.png", "--size", "32x24", "--compare", "clumps"],
                shot_dir)
    line = _one_line_error(proc, "frame")
    assert "tmp" not in line.replace(str(shot_dir), "") and "usdhair_preview" not in line
    assert _listing(work) == ["cmp.png"]
    proc = _run(["./x/shot.usda", "--frame", "3", "-o", "work/cmp3.png", "--size", "32x24", "--compare", "breaking",
                 "--output-layer", "./x/hair.usdc", "--quiet"], shot_dir)
    assert proc.returncode == 0, proc.stderr
