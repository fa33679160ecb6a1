"""The command line, in-process and as a subprocess, and every bad input it must refuse cleanly."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import Groom, edit, read_output, write_stage
from pxr import Vt
from usdhair import cli, plugin, tokens

PREVIOUS = b"previous output: must survive a failed run byte for byte\n"


def shot(tmp_path, **kw):
    g = Groom(hairs=20)
    frames = kw.pop("frames", {1: g.guide_rest, 2: g.guide_rest, 3: g.guide_rest})
    return write_stage(tmp_path / "shot.usda", g, frames=frames, **kw), g


def nan_at(frame):
    def fn(stage):
        attr = stage.GetPrimAtPath("/World/Sim/Guides").GetAttribute("points")
        pts = np.asarray(attr.Get(frame)).copy()
        pts[5] = np.nan
        attr.Set(Vt.Vec3fArray.FromNumpy(pts), frame)
    return fn


def inf_rest(stage):
    attr = stage.GetPrimAtPath("/World/Groom/Hair").GetAttribute("points")
    pts = np.asarray(attr.Get()).copy()
    pts[3, 1] = np.inf
    attr.Set(Vt.Vec3fArray.FromNumpy(pts))


def wrong_counts(stage):
    attr = stage.GetPrimAtPath("/World/Groom/Hair").GetAttribute("curveVertexCounts")
    counts = list(attr.Get())
    counts[0] += 1
    attr.Set(counts)


def wrong_clump_length(stage):
    stage.GetPrimAtPath("/World/Sim/Guides").GetAttribute(tokens.CLUMP_ID).Set(Vt.IntArray([0, 1, 0]))


BAD = {
    "missing guides rel": (dict(guides_target=None), None, [], "/World/Groom/Hair.hair:guides"),
    "dangling guides rel": (dict(guides_target="/World/Nope"), None, [], "/World/Nope"),
    "guides without api": (dict(apply_guides_api=False), None, [], "HairGuidesAPI"),
    "counts do not match points": ({}, wrong_counts, [], "/World/Groom/Hair.points"),
    "nan guide points": ({}, nan_at(2), [], "/World/Sim/Guides.points"),
    "nan on the last frame (mid-stream)": ({}, nan_at(3), [], "frame 3"),
    "inf render points": ({}, inf_rest, [], "/World/Groom/Hair.points"),
    "clumpId wrong length": (dict(clump_id=np.zeros(20, int)), wrong_clump_length, [], "primvars:hair:clumpId"),
    "frames outside the data": ({}, None, ["--frames", "0-9"], "outside the data"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_is_a_clear_error_and_leaves_no_file(tmp_path, capsys, case):
    kw, change, extra, needle = BAD[case]
    stage, _ = shot(tmp_path, **kw)
    if change:
        edit(stage, change)
    out = tmp_path / "hair.usdc"
    out.write_bytes(PREVIOUS)
    before = sorted(os.listdir(tmp_path))
    code = cli.main(["resolve", str(stage), "-o", str(out), "--quiet", *extra])
    err = capsys.readouterr().err
    assert code != 0
    assert needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == before
    assert out.read_bytes() == PREVIOUS


@pytest.mark.parametrize("where", ["missing folder", "folder is a file", "not a usd extension"])
def test_unwritable_output_is_a_clear_error(tmp_path, capsys, where):
    stage, _ = shot(tmp_path)
    (tmp_path / "afile").write_text("x")
    out = {"missing folder": tmp_path / "nope" / "hair.usdc", "folder is a file": tmp_path / "afile" / "hair.usdc",
           "not a usd extension": tmp_path / "hair.png"}[where]
    before = sorted(os.listdir(tmp_path))
    assert cli.main(["resolve", str(stage), "-o", str(out), "--quiet"]) != 0
    err = capsys.readouterr().err
    assert str(out) in err and "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) == before


def test_resolve_in_process_replaces_previous_output(tmp_path, capsys):
    stage, g = shot(tmp_path)
    out = tmp_path / "hair.usdc"
    out.write_bytes(PREVIOUS)
    assert cli.main(["resolve", str(stage), "-o", str(out), "--frames", "2-3"]) == 0
    captured = capsys.readouterr()
    assert "wrote" in captured.out and "frames" in captured.err  # summary on stdout, progress bar on stderr
    frames = read_output(out)
    assert sorted(frames) == [2, 3]
    np.testing.assert_allclose(frames[2], g.rest, atol=2e-5)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_prim_selection(tmp_path, capsys):
    stage, _ = shot(tmp_path)
    assert cli.main(["resolve", str(stage), "-o", str(tmp_path / "a.usdc"), "--prim", "/World/Groom/Hair", "--quiet"]) == 0
    assert cli.main(["resolve", str(stage), "-o", str(tmp_path / "b.usdc"), "--prim", "/World/Sim/Guides", "--quiet"]) != 0
    assert "/World/Sim/Guides" in capsys.readouterr().err


def run(*args, **kw):
    return subprocess.run([sys.executable, "-m", "usdhair", *args], capture_output=True, text=True, **kw)


def test_resolve_as_a_subprocess(tmp_path):
    stage, g = shot(tmp_path)
    ok = run("resolve", str(stage), "-o", str(tmp_path / "hair.usdc"), "--quiet")
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout == "" and ok.stderr == ""
    np.testing.assert_allclose(read_output(tmp_path / "hair.usdc")[1], g.rest, atol=2e-5)
    bad = run("resolve", str(tmp_path / "missing.usda"), "-o", str(tmp_path / "x.usdc"))
    assert bad.returncode != 0 and "missing.usda" in bad.stderr and "Traceback" not in bad.stderr


def test_plugin_path_serves_usd_clients(tmp_path):
    script = Path(sys.executable).with_name("usdhair")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "usdhair"]
    out = subprocess.run([*cmd, "plugin-path"], capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out) == plugin.PLUGIN_DIR and (Path(out) / "plugInfo.json").exists()
    assert cli.main(["plugin-path"]) == 0


def test_no_stage_resolves_the_bundled_sample(tmp_path):
    done = run("resolve", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "usdhair_sample" / "hair.usdc").exists()
    assert "usdview" in done.stdout and "shot_hair.usda" in done.stdout
    assert "OpenUSD build" in done.stdout and "usdhair preview" in done.stdout  # where usdview comes from
    assert "building the bundled sample" in done.stderr
    shot = tmp_path / "usdhair_sample" / "shot.usda"
    built = shot.stat().st_mtime_ns
    again = run("resolve", "--frames", "1-2", cwd=tmp_path)  # a second run reuses the sample, and says so
    assert again.returncode == 0, again.stderr
    assert "reusing the bundled sample" in again.stderr and shot.stat().st_mtime_ns == built


def test_resolve_refuses_to_write_over_its_input(tmp_path, capsys):
    stage, _ = shot(tmp_path)
    before = stage.read_bytes()
    assert cli.main(["resolve", str(stage), "-o", str(stage), "--quiet"]) != 0
    assert "is a layer of the input stage" in capsys.readouterr().err
    assert stage.read_bytes() == before


def shot_with_metadata(tmp_path):
    """The small shot with the stage metadata a checked shot needs (defaultPrim, upAxis, metersPerUnit)."""
    from pxr import Usd, UsdGeom
    stage_path, g = shot(tmp_path)
    stage = Usd.Stage.Open(str(stage_path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.GetRootLayer().defaultPrim = "World"
    stage.GetRootLayer().Save()
    return stage_path, g


def test_layer_onto_writes_a_root_that_shows_the_hair_over_the_shot(tmp_path, capsys):
    from pxr import Sdf, Usd, UsdGeom
    stage_path, g = shot_with_metadata(tmp_path)
    stage = Usd.Stage.Open(str(stage_path))
    before = stage_path.read_bytes()
    (tmp_path / "out").mkdir()
    out = tmp_path / "out" / "hair.usdc"
    assert cli.main(["resolve", str(stage_path), "-o", str(out), "--layer-onto", str(stage_path)]) == 0
    root = tmp_path / "out" / "shot_hair.usda"
    assert str(root) in capsys.readouterr().out
    assert stage_path.read_bytes() == before
    layer = Sdf.Layer.OpenAsAnonymous(str(root))
    assert list(layer.subLayerPaths) == ["hair.usdc", "../shot.usda"]
    top = Usd.Stage.Open(str(root))
    assert (top.GetTimeCodesPerSecond(), top.GetFramesPerSecond()) == (stage.GetTimeCodesPerSecond(), stage.GetFramesPerSecond())
    assert (top.GetStartTimeCode(), top.GetEndTimeCode()) == (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    assert top.GetDefaultPrim().GetPath() == "/World"
    assert UsdGeom.GetStageUpAxis(top) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(top) == 0.01
    points = top.GetPrimAtPath("/World/Groom/Hair").GetAttribute("points")
    assert points.GetPropertyStack(2)[0].layer.realPath == str(out)  # the hair layer is the strongest opinion
    np.testing.assert_allclose(np.asarray(points.Get(2)), read_output(out)[2])


def test_resolve_reports_the_compiling_apart_from_the_frames(tmp_path, capsys, monkeypatch):
    """The summary gives setup and s/frame without numba's compiling, and the compiling apart when there was some."""
    import numba

    from usdhair import resolver
    monkeypatch.setattr(cli, "COMPILED_NOTE", 0.0)  # any compiling at all is said: the test times nothing
    stage, _ = shot(tmp_path)
    out = tmp_path / "hair.usdc"
    assert cli.main(["resolve", str(stage), "-o", str(out), "--quiet"]) == 0  # compiles what this process lacks
    assert cli.main(["resolve", str(stage), "-o", str(out)]) == 0  # every kernel compiled already
    lines = capsys.readouterr().out.splitlines()
    timing = [line.strip() for line in lines if line.strip().startswith("time:")]
    assert len(timing) == 1 and "s/frame" in timing[0] and "setup" in timing[0]
    assert "compiling" not in timing[0] and not any("s/frame" in line for line in lines if "wrote" in line)

    def cold(*a, **k):  # a kernel no cache holds, compiled during the setup, as after a fresh install
        numba.njit(lambda x: x + 1.0)(1.0)
        return original(*a, **k)
    original = resolver.PrimResolver
    monkeypatch.setattr(resolver, "PrimResolver", cold)
    assert cli.main(["resolve", str(stage), "-o", str(out)]) == 0
    timing = [line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("time:")]
    assert len(timing) == 1 and "compiling the kernels took" in timing[0] and "once after an install" in timing[0]


def test_compile_timer_counts_compiling_only():
    import numba

    from usdhair.resolver import CompileTimer
    f = numba.njit(lambda x: 2.0 * x)
    with CompileTimer() as timer:
        f(1.0)
        compiled = timer.seconds
        f(2.0)  # compiled already: costs no compiling
    assert compiled > 0 and timer.seconds == compiled
    with CompileTimer() as timer:
        f(3.0)
    assert timer.seconds == 0.0


def test_check_of_an_output_alone_checks_it_over_the_shot_it_names(tmp_path):
    stage, _ = shot_with_metadata(tmp_path)
    out = tmp_path / "hair.usdc"
    assert cli.main(["resolve", str(stage), "-o", str(out), "--quiet"]) == 0
    done = run("check", str(out))
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout == "" and f"checking it over the shot it names, {stage}" in done.stderr
    stage.rename(tmp_path / "moved.usda")  # the shot it names is gone: say how to check it
    done = run("check", str(out))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stdout.splitlines() == [f"{out}: error: a usdhair output layer, not a stage: check it over its shot "
                                        "with --shot SHOT.usda (or check the root layer resolve --layer-onto wrote)"]
    assert run("check", str(out), "--shot", str(tmp_path / "moved.usda")).returncode == 0


def test_warmup_compiles_what_a_later_resolve_needs(tmp_path):
    # After `usdhair warmup`, a resolve of another shot (in a new process, the same cache) compiles nothing.
    warm = run("warmup", cwd=tmp_path)
    assert warm.returncode == 0, warm.stderr[-3000:]
    assert "kernel(s)" in warm.stdout and "cache:" in warm.stdout
    stage, g = shot(tmp_path)
    done = run("resolve", str(stage), "-o", str(tmp_path / "hair.usdc"), "--quiet",
               env=dict(os.environ, NUMBA_DEBUG_CACHE="1"))
    assert done.returncode == 0, done.stderr[-3000:]
    assert "data loaded" in done.stdout and "data saved" not in done.stdout, done.stdout
