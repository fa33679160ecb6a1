"""Failure behaviour of preview and check through the CLI as a subprocess (tests/test_failures.py's
style): a full disk never replaces a good image, and every bad input is one line."""

import resource
import signal
import subprocess
import sys

import pytest

from conftest import Snapshot, assert_refused, edit, run_cli
from pxr import Sdf, UsdGeom
import usdhair
from usdhair import farm
from test_farm import shot30


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A 7-frame shot, its single output hair.usdc and a stitched set stitched.usda of frames 1-7."""
    folder = tmp_path_factory.mktemp("made")
    shot = shot30(folder / "shot.usda")
    usdhair.resolve(shot, folder / "hair.usdc")
    chunks = []
    for a, b in ((1, 3), (4, 7)):
        chunks.append(folder / f"c{a}-{b}.usdc")
        usdhair.resolve(shot, chunks[-1], frames=(a, b))
    farm.stitch(folder / "stitched.usda", chunks)
    return folder, shot


def limited(limit):
    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG), as on a full disk
    return apply


def preview(*args, **kw):
    return subprocess.run([sys.executable, "-m", "usdhair", "preview", *map(str, args)], capture_output=True,
                          text=True, **kw)


def test_a_full_disk_never_replaces_a_good_image(tmp_path, made):
    folder, shot = made
    image = tmp_path / "frame.png"
    done = preview(shot, "--output-layer", folder / "hair.usdc", "--frame", "3", "-o", image, "--size", "96x96")
    assert done.returncode == 0, done.stderr
    snap = Snapshot(tmp_path)
    done = preview(shot, "--output-layer", folder / "hair.usdc", "--frame", "5", "-o", image, "--size", "96x96",
                   preexec_fn=limited(image.stat().st_size // 2))
    assert_refused(done, snap, "file size limit", image.name, "previous image is untouched")
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_full_disk_never_replaces_a_good_contact_sheet(tmp_path, made):
    folder, shot = made
    args = [shot, "--output-layer", folder / "hair.usdc", "--frames", "1-4", "-o", tmp_path / "f.####.png",
            "--size", "64x64", "--contact-sheet", tmp_path / "sheet.png", "--quiet"]
    assert preview(*args).returncode == 0
    frame, sheet = max(p.stat().st_size for p in tmp_path.glob("f.*.png")), (tmp_path / "sheet.png").stat().st_size
    assert sheet > frame + 4096  # room for a limit between them: the frames fit, the sheet does not
    for p in tmp_path.glob("f.*.png"):
        p.unlink()  # rewritten identically by the next run
    previous = (tmp_path / "sheet.png").read_bytes()
    done = preview(*args, preexec_fn=limited((frame + sheet) // 2))
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and "sheet.png" in done.stderr, done.stderr
    assert (tmp_path / "sheet.png").read_bytes() == previous
    assert not list(tmp_path.glob(".*tmp*"))


def test_a_hash_in_a_folder_name_is_kept(tmp_path, made):
    folder, shot = made
    (tmp_path / "take#2").mkdir()
    done = preview(shot, "--output-layer", folder / "hair.usdc", "--frames", "2-3", "-o",
                   tmp_path / "take#2" / "frame.####.png", "--size", "32x32", "--quiet")
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "take#2").iterdir()) == ["frame.0002.png", "frame.0003.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take#2"]


def other_prims(folder):
    layer = Sdf.Layer.CreateNew(str(folder / "other.usda"))
    Sdf.CreatePrimInLayer(layer, "/Elsewhere/Hair")
    layer.Save()
    return folder / "other.usda", "none of the shot's render prims"


def a_json_file(folder):
    (folder / "out.json").write_text("{}\n")
    return folder / "out.json", "out.json"


@pytest.mark.parametrize("make", [other_prims, a_json_file])
def test_an_output_layer_that_is_not_this_shots_is_one_line(tmp_path, made, make):
    _, shot = made
    layer, needle = make(tmp_path)
    snap = Snapshot(tmp_path)
    assert_refused(preview(shot, "--output-layer", layer, "--frame", "2", "-o", tmp_path / "x.png"), snap, needle)


def test_frames_outside_a_stitched_set_are_refused(tmp_path, made):
    folder, shot = made

    def longer(stage):
        stage.SetEndTimeCode(9)
    edit(shot, longer)
    try:
        snap = Snapshot(tmp_path)
        assert_refused(preview(shot, "--output-layer", folder / "stitched.usda", "--frames", "6-9", "-o",
                               tmp_path / "f.####.png"), snap, "frame 8", "1-7")
    finally:
        edit(shot, lambda stage: stage.SetEndTimeCode(7))


@pytest.mark.parametrize("name, value", [("focalLength", 0), ("horizontalAperture", 0)])
def test_a_degenerate_camera_is_one_line(tmp_path, made, name, value):
    _, source = made
    shot = tmp_path / "shot.usda"
    shot.write_text(source.read_text())

    def camera(stage):
        cam = UsdGeom.Camera.Define(stage, "/World/Cam")
        cam.CreateFocalLengthAttr(35.0)
        cam.CreateHorizontalApertureAttr(20.0)
        stage.GetPrimAtPath("/World/Cam").GetAttribute(name).Set(float(value))
    edit(shot, camera)
    snap = Snapshot(tmp_path)
    done = preview(shot, "--frame", "2", "--camera", "/World/Cam", "-o", tmp_path / "x.png", "--size", "32x32")
    assert_refused(done, snap, f"{name} is 0")
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr  # no numpy warning either


def truncated(folder, made):
    data = (made[0] / "hair.usdc").read_bytes()
    (folder / "cut.usdc").write_bytes(data[: len(data) // 3])
    return folder / "cut.usdc", "truncated or corrupt"


def json_file(folder, made):
    (folder / "j.json").write_text("{}\n")
    return folder / "j.json", "not a USD file extension"


def a_folder(folder, made):
    (folder / "dir.usda").mkdir()
    return folder / "dir.usda", "is a folder"


@pytest.mark.parametrize("make", [truncated, json_file, a_folder])
def test_check_with_shot_of_a_bad_file_is_a_finding_not_a_traceback(tmp_path, made, make):
    path, needle = make(tmp_path, made)
    snap = Snapshot(tmp_path)
    done = run_cli("check", path, "--shot", made[1])
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert needle in done.stdout and len(done.stdout.strip().splitlines()) == 1, done.stdout
    snap.assert_unchanged()


@pytest.mark.parametrize("args, needle", [(["--prim", ""], "--prim '': an empty prim path"),
                                          (["--chunk-size", "2.5"], "--chunk-size '2.5'")])
def test_resolve_flags_are_one_line(tmp_path, made, args, needle):
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", made[1], "-o", tmp_path / "h.usda", *args), snap, needle)


def test_zero_hairs_say_so(tmp_path, made):
    shot = tmp_path / "shot.usda"
    shot.write_text(made[1].read_text())
    edit(shot, lambda stage: UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/Groom/Hair"))
         .GetCurveVertexCountsAttr().Set([]))
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", shot, "-o", tmp_path / "h.usdc"), snap, "zero hairs")


def test_clump_count_in_the_stated_range_is_accepted(tmp_path, made):
    _, shot = made
    snap = Snapshot(tmp_path)
    done = run_cli("clump", shot, "-o", tmp_path / "c.usda", "--count", "100000")
    assert_refused(done, snap, "out of range")
    stated = int(done.stderr.split(" take 1 to ")[1].split()[0])
    assert run_cli("clump", shot, "-o", tmp_path / "c.usda", "--count", stated, "--quiet").returncode == 0
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("clump", shot, "-o", tmp_path / "d.usda", "--count", stated + 1), snap, f"1 to {stated}")
