"""Failure behaviour through the CLI, as a subprocess (docs/failures.md): every path a run
writes is checked before any work, bad or broken files are one line naming the file, and
no exit (error, SIGINT, SIGTERM, SIGHUP, disk full) leaves a temporary file or touches a
file the user owns."""

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import Groom, Snapshot, assert_refused, edit, read_output, run_cli, write_stage
from pxr import Sdf

PREVIOUS = b"previous output: must survive a failed run byte for byte\n"


@pytest.fixture
def shot(tmp_path):
    """tmp_path/shot/shot.usda (3 frames) and tmp_path/out/hair.usdc holding PREVIOUS."""
    (tmp_path / "shot").mkdir()
    (tmp_path / "out").mkdir()
    g = Groom(hairs=20)
    path = write_stage(tmp_path / "shot" / "shot.usda", g, frames={1: g.guide_rest, 2: g.guide_rest, 3: g.guide_rest})
    (tmp_path / "out" / "hair.usdc").write_bytes(PREVIOUS)
    return path


def static_guides(stage):
    """Guides without time samples and no time code range: any --frames range is valid."""
    attr = stage.GetPrimAtPath("/World/Sim/Guides").GetAttribute("points")
    rest = attr.Get()
    attr.Clear()
    attr.Set(rest)
    stage.GetRootLayer().ClearStartTimeCode()
    stage.GetRootLayer().ClearEndTimeCode()


def temps(folder):
    return [p.name for p in Path(folder).rglob(".*tmp*")]


# --------------------------------------------------------------------------- paths a run writes

def refused_resolve(tmp_path, shot, *args, mentions=()):
    snap = Snapshot(tmp_path)
    done = run_cli("resolve", shot, *args)
    assert_refused(done, snap, *mentions)
    assert "resolving" not in done.stderr  # refused before any frame
    return done


def test_stats_onto_the_shot_is_refused(tmp_path, shot):
    refused_resolve(tmp_path, shot, "-o", tmp_path / "out" / "hair.usdc", "--stats", shot,
                    mentions=[shot, "--stats", "input stage"])


def test_stats_onto_a_sublayer_of_the_shot_is_refused(tmp_path, shot):
    geo = Sdf.Layer.CreateNew(str(tmp_path / "shot" / "geo.usda"))
    geo.Save()
    root = Sdf.Layer.FindOrOpen(str(shot))
    root.subLayerPaths.append("geo.usda")
    root.Save()
    refused_resolve(tmp_path, shot, "-o", tmp_path / "out" / "hair.usdc", "--stats", tmp_path / "shot" / "geo.usda",
                    mentions=["geo.usda", "input stage"])


def test_stats_onto_the_output_is_refused(tmp_path, shot):
    out = tmp_path / "out" / "hair.usdc"
    refused_resolve(tmp_path, shot, "-o", out, "--stats", out, mentions=[out, "also the output layer"])


@pytest.mark.parametrize("where", ["a folder", "missing folder", "folder is a file"])
def test_stats_path_is_checked_before_any_frame(tmp_path, shot, where):
    (tmp_path / "afile").write_text("x")
    stats = {"a folder": tmp_path / "out", "missing folder": tmp_path / "nope" / "s.json",
             "folder is a file": tmp_path / "afile" / "s.json"}[where]
    refused_resolve(tmp_path, shot, "-o", tmp_path / "out" / "hair.usdc", "--stats", stats, mentions=[stats])


def test_stats_in_an_unwritable_folder_is_refused(tmp_path, shot, monkeypatch, capsys):
    # Root (as here and on CI) writes into any folder, so the folder is made unwritable to the
    # permission check itself; the run is in-process for that reason.
    from usdhair import cli

    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == locked else real_access(p, mode, **kw))
    snap = Snapshot(tmp_path)
    assert cli.main(["resolve", str(shot), "-o", str(tmp_path / "out" / "hair.usdc"), "--stats",
                     str(locked / "s.json"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("usdhair: error:") and "not writable" in err[0], err
    snap.assert_unchanged()


def test_layered_root_equal_to_the_output_is_refused(tmp_path, shot):
    out = tmp_path / "out" / "shot_hair.usda"
    out.write_bytes(PREVIOUS)
    refused_resolve(tmp_path, shot, "-o", out, "--layer-onto", shot, mentions=[out, "--layer-onto root"])


def test_output_equal_to_the_layer_onto_shot_is_refused(tmp_path, shot):
    other = tmp_path / "out" / "other.usda"
    Sdf.Layer.CreateNew(str(other)).Save()
    refused_resolve(tmp_path, shot, "-o", other, "--layer-onto", other, mentions=[other, "input stage"])


def test_output_through_a_symlink_to_the_shot_is_refused(tmp_path, shot):
    link = tmp_path / "out" / "link.usda"
    link.symlink_to(shot)
    refused_resolve(tmp_path, shot, "-o", link, mentions=[link, "input stage"])


@pytest.mark.parametrize("command", ["resolve", "connect", "bind"])  # clump plans its output as connect does
def test_output_that_is_a_folder_is_refused_up_front(tmp_path, shot, command):
    snap = Snapshot(tmp_path)
    assert_refused(run_cli(command, shot, "-o", tmp_path / "out"), snap, tmp_path / "out", "folder")


def test_layered_root_that_is_a_folder_is_refused_up_front(tmp_path, shot):
    (tmp_path / "out" / "shot_hair.usda").mkdir()
    refused_resolve(tmp_path, shot, "-o", tmp_path / "out" / "hair.usdc", "--layer-onto", shot,
                    mentions=["shot_hair.usda", "--layer-onto root", "folder"])


def test_usdz_output_is_refused_up_front(tmp_path, shot):
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", shot, "-o", tmp_path / "out" / "hair.usdz"), snap, "hair.usdz", ".usdc")


def test_connect_over_its_input_is_refused(tmp_path, shot):
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("connect", shot, "-o", shot), snap, shot, "input stage")


# --------------------------------------------------------------------------- --prim named twice

@pytest.mark.parametrize("command", ["resolve", "bind"])
def test_prim_named_twice_is_written_once(tmp_path, shot, command):
    out = tmp_path / "out" / f"{command}.usda"
    done = run_cli(command, shot, "-o", out, "--prim", "/World/Groom/Hair", "--prim", "/World/Groom/Hair", "--quiet")
    assert done.returncode == 0, done.stderr
    assert done.stderr == "" and temps(tmp_path) == []
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert [str(p.path) for p in layer.GetPrimAtPath("/World/Groom").nameChildren] == ["/World/Groom/Hair"]
    if command == "resolve":
        assert sorted(read_output(out)) == [1, 2, 3]


def test_an_error_while_the_output_layer_is_set_up_removes_its_temporary_file(tmp_path, shot):
    """The class of defect behind `--prim X --prim X`: an exception inside OutputLayer.__enter__."""
    from usdhair.output import OutputLayer
    from usdhair.stage import open_stage

    out = tmp_path / "out" / "hair.usdc"
    with pytest.raises(Exception):
        with OutputLayer(out, open_stage(shot), [1, 2], ["/World/Groom/Hair.points"]):  # not a prim path
            pass
    assert temps(tmp_path) == [] and out.read_bytes() == PREVIOUS


# --------------------------------------------------------------------------- --frames

@pytest.mark.parametrize("frames", ["nan-5", "1-inf", "3-", "1-2-3"])
def test_bad_frame_ranges_are_refused(tmp_path, shot, frames):
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", shot, "-o", tmp_path / "out" / "hair.usdc", f"--frames={frames}"), snap,
                   "--frames", frames)


def test_frames_outside_the_guides_samples_are_refused(tmp_path, shot):
    refused_resolve(tmp_path, shot, "-o", tmp_path / "out" / "hair.usdc", "--frames", "2-9",
                    mentions=["outside the data"])


def test_negative_frames_are_accepted_with_equals(tmp_path, shot):
    edit(shot, static_guides)
    out = tmp_path / "out" / "hair.usdc"
    done = run_cli("resolve", shot, "-o", out, "--frames=-5-2", "--quiet")
    assert done.returncode == 0, done.stderr
    assert sorted(read_output(out)) == list(range(-5, 3))
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert (layer.startTimeCode, layer.endTimeCode) == (-5, 2)


def test_help_says_what_a_range_may_be():
    text = "".join(run_cli("resolve", "--help").stdout.split())  # argparse may wrap lines at hyphens
    assert "--frames=-5-10" in text and "timesamples" in text


# --------------------------------------------------------------------------- broken inputs

def truncated(folder):
    good = Sdf.Layer.CreateNew(str(folder / "good.usdc"))
    Sdf.CreatePrimInLayer(good, "/World")
    good.Save()
    data = (folder / "good.usdc").read_bytes()
    (folder / "good.usdc").unlink()
    (folder / "broken.usdc").write_bytes(data[: len(data) // 2])
    return folder / "broken.usdc", "truncated or corrupt"


def not_usd(folder):
    (folder / "broken.usda").write_text('{"not": "usd"}\n')
    return folder / "broken.usda", "not a USD file"


def bad_syntax(folder):
    (folder / "broken.usda").write_text('#usda 1.0\ndef Xform "World" {\n    float x = \n')
    return folder / "broken.usda", "corrupt usda"


def missing(folder):
    return folder / "nope.usda", "no such file"


def a_folder(folder):
    (folder / "dir.usda").mkdir()
    return folder / "dir.usda", "folder"


def missing_sublayer(folder):
    (folder / "broken.usda").write_text('#usda 1.0\n(\n    subLayers = [@shot.usda@, @gone.usda@]\n)\n')
    return folder / "broken.usda", "@gone.usda@ does not exist"


def sublayer_cycle(folder):
    (folder / "broken.usda").write_text('#usda 1.0\n(\n    subLayers = [@shot.usda@, @loop.usda@]\n)\n')
    (folder / "loop.usda").write_text('#usda 1.0\n(\n    subLayers = [@broken.usda@]\n)\n')
    return folder / "broken.usda", "cycle"


BROKEN = {f.__name__: f for f in (truncated, not_usd, bad_syntax, missing, a_folder, missing_sublayer, sublayer_cycle)}


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_broken_stage_is_one_line_naming_the_file(tmp_path, shot, case):
    stage, what = BROKEN[case](tmp_path / "shot")
    snap = Snapshot(tmp_path)
    done = run_cli("resolve", stage, "-o", tmp_path / "out" / "hair.usdc")
    assert_refused(done, snap, stage.name, what)
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr  # no USD warning text either


def test_a_broken_sublayer_of_the_layer_onto_shot_is_refused(tmp_path, shot):
    broken, _ = missing_sublayer(tmp_path / "shot")
    refused_resolve(tmp_path, shot, "-o", tmp_path / "out" / "hair.usdc", "--layer-onto", broken,
                    mentions=["gone.usda"])


# --------------------------------------------------------------------------- killed, interrupted, disk full

def long_shot(shot):
    """The shot with static guides: `--frames 1-10000000` runs until stopped."""
    edit(shot, static_guides)
    return shot


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGHUP, 129, "SIGHUP"),
                                             (signal.SIGINT, 130, "interrupted")])
def test_a_signal_mid_run_removes_the_temporary_file(tmp_path, shot, sig, code, word):
    long_shot(shot)
    out = tmp_path / "out" / "hair.usdc"
    snap = Snapshot(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "usdhair", "resolve", str(shot), "-o", str(out),
                             "--frames", "1-10000000", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not temps(tmp_path / "out") and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert temps(tmp_path / "out"), "the temporary file never appeared"
        time.sleep(0.5)  # well inside the frame loop
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("usdhair:") and word in last and "untouched" in last, err
    assert err.count("usdhair:") == 1
    snap.assert_unchanged()


def limit_file_size(limit):
    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
    return apply


def test_a_full_file_system_during_save_is_one_line(tmp_path):
    """Layer.Save failing to write (here a file size limit: EFBIG, as ENOSPC would) is one line."""
    (tmp_path / "out").mkdir()
    g = Groom(hairs=3000, hair_cvs=8)  # ~290 kB of points a frame
    shot = write_stage(tmp_path / "shot.usda", g, frames={1: g.guide_rest, 2: g.guide_rest, 3: g.guide_rest})
    out = tmp_path / "out" / "hair.usdc"
    out.write_bytes(PREVIOUS)
    snap = Snapshot(tmp_path)
    done = subprocess.run([sys.executable, "-m", "usdhair", "resolve", str(shot), "-o", str(out), "--quiet"],
                          capture_output=True, text=True, preexec_fn=limit_file_size(200_000))
    assert_refused(done, snap, "file size limit", out, "previous output is untouched")


def test_disk_full_message():
    """ENOSPC from Sdf (its text, as measured on a full tmpfs) is named as a full disk."""
    from pxr import Tf

    from usdhair import paths
    from usdhair.errors import UsdHairError

    with pytest.raises(UsdHairError, match=r"^disk full: saving the output layer /x/hair.usdc failed; free space .*"
                                           r"\(the previous output is untouched\)$"):
        with paths.usd_errors("/x/hair.usdc", "saving the output layer", "output"):
            Tf.RaiseRuntimeError("Failed writing usdc data: Error occurred writing file: No space left on device")
    with pytest.raises(UsdHairError, match="^disk full: writing /x/s.json failed"):
        with paths.usd_errors("/x/s.json", "writing"):
            raise OSError(28, os.strerror(28))


# --------------------------------------------------------------------------- output growth

def test_the_output_carries_no_dead_bytes_from_intermediate_saves(tmp_path, shot, monkeypatch):
    """Saving after every frame grew the file with the square of the frames (60 MB for 2,000
    frames whose content is 55 kB). Forced to save often, the file still is its content."""
    from usdhair import resolve
    from usdhair.output import OutputLayer

    edit(shot, static_guides)
    monkeypatch.setattr(OutputLayer, "SAVE_BYTES", 1)  # every frame is "enough" (the ratio rule still holds)
    out = tmp_path / "out" / "hair.usdc"
    resolve(shot, out, frames=(1, 600))
    Sdf.Layer.OpenAsAnonymous(str(out)).Export(str(tmp_path / "content.usdc"))
    content = (tmp_path / "content.usdc").stat().st_size
    assert out.stat().st_size <= 1.03 * content, (out.stat().st_size, content)
    assert sorted(read_output(out)) == list(range(1, 601)) and temps(tmp_path) == []


# --------------------------------------------------------------------------- the bundled sample

def test_the_sample_is_reused_when_built_by_this_version(tmp_path, monkeypatch):
    from functools import partial

    from usdhair import sample

    monkeypatch.setattr(sample, "build", partial(sample.build, hairs=200, guides=60))  # small: built 3 times
    folder = tmp_path / "usdhair_sample"
    lines = []
    shot = sample.reuse_or_build(folder, lines.append)
    assert lines == [f"building the bundled sample in {folder}"]
    stamp = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    assert sample.reuse_or_build(folder, lines.append) == shot
    assert "reusing the bundled sample" in lines[-1]
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == stamp  # nothing rewritten
    (folder / sample.STAMP).write_text(json.dumps({"usdhair": "0.0.0", "builder": "older"}))
    sample.reuse_or_build(folder, lines.append)
    assert lines[-1].endswith("(the one there was built by another usdhair)")
    (folder / "shot_geo.usdc").unlink()
    sample.reuse_or_build(folder, lines.append)
    assert lines[-1].endswith("(the one there is incomplete)") and (folder / "shot_geo.usdc").is_file()


# --------------------------------------------------------------------------- the planner's API (farm uses it)

def test_plan_outputs_checks_files_and_folders(tmp_path, shot):
    from usdhair import paths
    from usdhair.errors import UsdHairError
    from usdhair.stage import open_stage

    stage = open_stage(shot)
    chunks, out = tmp_path / "out" / "chunks", tmp_path / "out" / "stitched.usda"
    planned = paths.plan_outputs([stage], {"stitched layer": out, "chunk folder": chunks, "log": tmp_path / "l.txt",
                                           "unused": None}, files=("log",), folders=("chunk folder",))
    assert planned == {"stitched layer": out, "chunk folder": chunks, "log": tmp_path / "l.txt"}
    assert not chunks.exists()  # planning writes nothing
    bad = {"a chunk folder that is a file": ({"chunk folder": shot}, "is a file"),
           "a folder in a missing folder": ({"chunk folder": tmp_path / "nope" / "chunks"}, "does not exist"),
           "two roles, one path": ({"a": out, "b": tmp_path / "out" / ".." / "out" / "stitched.usda"}, "also the a"),
           "a plain file over the shot": ({"log": shot}, "input stage"),
           "a layer without a USD extension": ({"a": tmp_path / "x.json"}, ".usdc")}
    for why, (outputs, needle) in bad.items():
        with pytest.raises(UsdHairError, match=needle):
            paths.plan_outputs([stage], outputs, files=("log",), folders=("chunk folder",))
