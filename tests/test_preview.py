"""usdhair preview: renders the composed stage to an image through OpenImageIO."""

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import Groom, edit, wave, write_stage
from pxr import Gf, UsdGeom
from usdhair import cli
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
