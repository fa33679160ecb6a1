"""Scale-out over frames: stitched chunks (value clips) and chunked resolve on Dask equal the single layer."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from conftest import Groom, Snapshot, edit, wave, write_stage
from pxr import Sdf, UsdGeom, Vt
import usdhair
from usdhair import cli, farm, validation

FRAMES = range(1, 8)  # 7 frames: chunks of 3 are 1-3, 4-6, 7-7
PREVIOUS = b"previous output: must survive a refused stitch byte for byte\n"


def shot30(path):
    """A small animated shot at 30 fps (tcps and fps), with the metadata stock validators want."""
    g = Groom(hairs=24)
    frames = {f: wave(g.guides, amount=0.15 * f, seed=f).reshape(-1, 3) for f in FRAMES}
    write_stage(path, g, frames=frames, clump_id=(g.guide_roots[:, 0] > 2).astype(int))

    def meta(stage):
        stage.SetTimeCodesPerSecond(30)
        stage.SetFramesPerSecond(30)
        stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    edit(path, meta)
    return path


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """(shot path, single-layer output path) shared by the module's tests (read only)."""
    folder = tmp_path_factory.mktemp("shot")
    path = shot30(folder / "shot.usda")
    usdhair.resolve(path, folder / "single.usdc")
    return path, folder / "single.usdc"


def composed(output, shot_path):
    """`output` sublayered over the shot (as usdhair check --shot composes it)."""
    stage = validation.open_for_check(output, shot_path)
    assert stage.GetTimeCodesPerSecond() == 30
    return stage


def assert_same(output, single, shot_path):
    """Points and extent equal bit for bit at every frame, at chunk boundaries and between frames."""
    stage_a, stage_b = composed(output, shot_path), composed(single, shot_path)
    a, b = stage_a.GetPrimAtPath("/World/Groom/Hair"), stage_b.GetPrimAtPath("/World/Groom/Hair")
    for t in [*FRAMES, 3.5, 4.25, 6.5, 6.99]:
        for name in ("points", "extent"):
            x, y = a.GetAttribute(name).Get(t), b.GetAttribute(name).Get(t)
            assert x is not None, (name, t)
            assert np.array_equal(np.asarray(x), np.asarray(y)), (name, t)
    assert not np.array_equal(np.asarray(a.GetAttribute("points").Get(1)), np.asarray(a.GetAttribute("points").Get(7)))


def chunks_of(shot_path, folder, ranges=((1, 3), (4, 6), (7, 7)), ext=".usdc"):
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for a, b in ranges:
        p = folder / f"c{a}-{b}{ext}"
        usdhair.resolve(shot_path, p, frames=(a, b))
        paths.append(p)
    return paths


def clips_of(output, prim="/World/Groom/Hair"):
    layer = Sdf.Layer.OpenAsAnonymous(str(output))
    return dict(layer.GetPrimAtPath(prim).GetInfo("clips")["default"])


# ---- stitch -------------------------------------------------------------------------------------

def test_stitch_of_separately_resolved_chunks_equals_the_single_layer(tmp_path, shot, capsys):
    shot_path, single = shot
    pub = tmp_path / "pub"
    pub.mkdir()
    inside = chunks_of(shot_path, pub / "chunks", ((4, 6), (1, 3)))
    outside = chunks_of(shot_path, tmp_path / "elsewhere", ((7, 7),))
    out = pub / "hair.usda"
    assert cli.main(["stitch", str(out), *map(str, [*inside, *outside]), "--frames", "1-7"]) == 0
    assert "3 chunk(s), frames 1-7" in capsys.readouterr().out
    assert_same(out, single, shot_path)
    clips = clips_of(out)
    assert [p.path for p in clips["assetPaths"]] == ["./chunks/c1-3.usdc", "./chunks/c4-6.usdc",
                                                    "../elsewhere/c7-7.usdc"]  # relative, in frame order
    assert clips["manifestAssetPath"].path == "./hair.manifest.usda"
    assert sorted(p.name for p in pub.iterdir()) == ["chunks", "hair.manifest.usda", "hair.topology.usda", "hair.usda"]
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert (layer.timeCodesPerSecond, layer.framesPerSecond, layer.startTimeCode, layer.endTimeCode) == (30, 30, 1, 7)
    # usdhair check accepts it layered onto the shot, and the stitched layered root reads like any output
    assert cli.main(["check", str(out), "--shot", str(shot_path), "--strict"]) == 0
    capsys.readouterr()


def test_check_finds_a_chunk_gone_after_publish(tmp_path, shot, capsys):
    shot_path, _ = shot
    chunks = chunks_of(shot_path, tmp_path / "chunks")
    out = tmp_path / "hair.usda"
    assert cli.main(["stitch", str(out), *map(str, chunks), "--quiet"]) == 0
    chunks[1].unlink()  # USD only warns and composes no points there: check must say so
    assert cli.main(["check", str(out), "--shot", str(shot_path), "--usdhair-only"]) == 1
    assert "/World/Groom/Hair.points: no time sample at frame(s) 5" in capsys.readouterr().out


def rename_prim(path):
    path.write_text(path.read_text().replace('over "Hair"', 'over "Fur"'))


def retime(path):
    path.write_text(path.read_text().replace("timeCodesPerSecond = 30", "timeCodesPerSecond = 24"))


REFUSALS = {
    "gap": (((1, 3), (5, 7)), None, [], "frames 4-4: no chunk covers them"),
    "overlap": (((1, 4), (4, 7)), None, [], "overlap"),
    "missing chunk": (((1, 3), (4, 7)), lambda p: p[1].unlink(), [], "chunk missing"),
    "unreadable chunk": (((1, 3), (4, 7)), lambda p: p[1].write_bytes(b"#usda 1.0\n(\n garbage"), [], "unreadable"),
    "truncated chunk": (((1, 3), (4, 7)), lambda p: p[1].write_bytes(p[1].read_bytes()[:200]), [], "c4-7.usda"),
    "different prims": (((1, 3), (4, 7)), lambda p: rename_prim(p[1]), [], "holds prims /World/Groom/Fur"),
    "different time metadata": (((1, 3), (4, 7)), lambda p: retime(p[1]), [], "timeCodesPerSecond/framesPerSecond"),
    "--frames wider": (((1, 3), (4, 7)), None, ["--frames", "1-8"], "the chunks cover 1-7"),
    "--frames narrower": (((1, 3), (4, 7)), None, ["--frames", "2-7"], "the chunks cover 1-7"),
    "the output is a chunk": (((1, 3), (4, 7)), None, ["OUT=CHUNK"], "is also a chunk"),
}


@pytest.mark.parametrize("case", list(REFUSALS), ids=list(REFUSALS))
def test_stitch_refuses_and_leaves_the_previous_output_untouched(tmp_path, shot, capsys, case):
    ranges, spoil, extra, needle = REFUSALS[case]
    shot_path, _ = shot
    chunks = chunks_of(shot_path, tmp_path / "chunks", ranges, ext=".usda")
    if spoil:
        spoil(chunks)
    out = tmp_path / "hair.usda"
    previous = {p: PREVIOUS + p.name.encode() for p in (out, *farm.sidecars(out))}
    for p, data in previous.items():
        p.write_bytes(data)
    if extra == ["OUT=CHUNK"]:
        out, extra = chunks[0], []
    snapshot = Snapshot(tmp_path)  # the previous OUT, its topology and manifest, the chunks
    code = cli.main(["stitch", str(out), *map(str, chunks), *extra])
    err = capsys.readouterr().err
    assert code == 1
    assert needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    snapshot.assert_unchanged()


KILLED_WRITER = textwrap.dedent("""
    import sys, time
    import usdhair
    from usdhair.output import AtomicLayer
    with AtomicLayer(sys.argv[1]) as out:
        out.save()
        print(out.temp, flush=True)
        time.sleep(600)
""")


def writer(path):
    """A process writing `path` through AtomicLayer, stopped mid-write: (process, its temp file)."""
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    temp = Path(proc.stdout.readline().strip())
    assert temp.exists() and temp.parent == path.parent
    return proc, temp


def test_a_killed_writers_temp_file_is_swept_a_live_ones_kept(tmp_path, shot, capsys):
    shot_path, single = shot
    chunks = chunks_of(shot_path, tmp_path / "chunks")
    out = tmp_path / "hair.usda"
    killed, stale = writer(chunks[1])  # a re-run of chunk 4-6 killed mid-write
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    killed.stdout.close()
    live, busy = writer(out)  # another stitch still writing: not ours to remove
    try:
        assert cli.main(["stitch", str(out), *map(str, chunks)]) == 0
        assert f"removed {stale}" in capsys.readouterr().out
        assert not stale.exists() and busy.exists()
    finally:
        live.kill()
        live.wait()
        live.stdout.close()
    assert_same(out, single, shot_path)


# ---- chunked resolve on Dask --------------------------------------------------------------------

def test_chunked_resolve_on_two_local_workers_equals_the_single_layer(tmp_path, shot, capsys):
    shot_path, single = shot
    out = tmp_path / "hair.usda"
    stats = tmp_path / "stats.json"
    assert cli.main(["resolve", str(shot_path), "-o", str(out), "--chunk-size", "3", "--workers", "2",
                     "--stats", str(stats)]) == 0
    captured = capsys.readouterr()
    assert "3 chunk(s)" in captured.out and "3/7 frames" in captured.err  # progress per finished chunk
    assert_same(out, single, shot_path)
    version = tmp_path / "hair.chunks" / "v001"
    assert sorted(p.name for p in version.iterdir()) == ["hair.0001-0003.usdc", "hair.0004-0006.usdc",
                                                        "hair.0007-0007.usdc"]
    assert [p.path for p in clips_of(out)["assetPaths"]][0] == "./hair.chunks/v001/hair.0001-0003.usdc"
    assert json.loads(stats.read_text())["frames"] == list(FRAMES)
    assert cli.main(["check", str(out), "--shot", str(shot_path), "--strict"]) == 0


@pytest.fixture(scope="module")
def scheduler():
    """A running local cluster's scheduler address (as a farm's would be)."""
    cluster = farm.local_cluster(2)
    yield cluster.scheduler_address
    cluster.close()


def fail_once(exception):
    """On a worker: make its next resolve raise `exception` (then behave)."""
    from usdhair import resolver
    real = getattr(resolver, "_real_resolve", resolver.resolve)
    resolver._real_resolve = real
    state = {"armed": True}

    def flaky(*a, **k):
        if state["armed"] and exception is not None:
            state["armed"] = exception == "always"
            raise RuntimeError("injected worker failure")
        return real(*a, **k)
    resolver.resolve = flaky


def test_reruns_publish_new_versions_and_a_failed_chunk_is_retried(tmp_path, shot, scheduler, capsys):
    import cloudpickle
    from distributed import Client

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    shot_path, single = shot
    out = tmp_path / "hair.usda"
    run = ["resolve", str(shot_path), "-o", str(out), "--chunk-size", "4", "--scheduler", scheduler, "--quiet"]
    assert cli.main(run) == 0
    first = {p: p.read_bytes() for p in (tmp_path / "hair.chunks" / "v001").iterdir()}
    with Client(scheduler) as client:
        # spawned workers without dask's malloc trim threshold (it doubles the setup's CPU)
        assert set(client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
        client.run(fail_once, "once")  # every worker's first chunk fails: retried, the run succeeds
        assert cli.main(run) == 0
        assert all(p.read_bytes() == data for p, data in first.items())  # v001 never rewritten
        assert [p.path for p in clips_of(out)["assetPaths"]][0].startswith("./hair.chunks/v002/")
        assert_same(out, single, shot_path)
        assert cli.main(run) == 0  # a third run keeps the two newest versions
        assert sorted(p.name for p in (tmp_path / "hair.chunks").iterdir()) == ["v002", "v003"]
        published = {p: p.read_bytes() for p in tmp_path.glob("hair*.usda")}
        client.run(fail_once, "always")  # a chunk that fails past its retry: one line, nothing published
        assert cli.main(run) == 1
        err = capsys.readouterr().err
        assert "failed after 1 retry" in err and "injected worker failure" in err and "Traceback" not in err
        assert all(p.read_bytes() == data for p, data in published.items())
        assert sorted(p.name for p in (tmp_path / "hair.chunks").iterdir()) == ["v002", "v003"]
        client.run(fail_once, None)
    assert_same(out, single, shot_path)


def die_on_first_save():
    """On a worker: SIGKILL this worker process the first time a chunk saves (mid-write)."""
    import signal as signals

    from usdhair import output

    def save(self):
        output.AtomicLayer.save(self)
        os.kill(os.getpid(), signals.SIGKILL)
    output.OutputLayer.save = save


def test_a_killed_worker_is_replaced_and_its_temp_file_swept(tmp_path, shot, scheduler):
    import cloudpickle
    from distributed import Client

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    shot_path, single = shot
    with Client(scheduler) as client:
        client.run(die_on_first_save)  # every worker dies in its first chunk; the nannies start new ones
    report = farm.resolve_chunked(shot_path, tmp_path / "hair.usda", 4, scheduler=scheduler)
    assert report.swept and all(p.parent == report.folder and p.name.startswith(".hair.") for p in report.swept)
    assert sorted(p.name for p in report.folder.iterdir()) == ["hair.0001-0004.usdc", "hair.0005-0007.usdc"]
    assert_same(tmp_path / "hair.usda", single, shot_path)


def test_workers_reuse_their_setup_until_the_shot_changes(tmp_path, scheduler):
    shot_path = shot30(tmp_path / "shot.usda")
    usdhair.resolve(shot_path, tmp_path / "single.usdc")
    report = farm.resolve_chunked(shot_path, tmp_path / "hair.usda", 2, scheduler=scheduler)  # 4 chunks, 2 workers
    assert sum(c["reused"] for c in report.chunks) >= 2 and all(c["setup"] == 0 for c in report.chunks if c["reused"])
    assert_same(tmp_path / "hair.usda", tmp_path / "single.usdc", shot_path)

    def swing(stage):  # the sim was redone: the guides move otherwise
        attr = stage.GetPrimAtPath("/World/Sim/Guides").GetAttribute("points")
        for f in FRAMES:
            attr.Set(Vt.Vec3fArray.FromNumpy((np.asarray(attr.Get(f)) * [1.0, 1.0, 0.9]).astype(np.float32)), f)
    edit(shot_path, swing)
    usdhair.resolve(shot_path, tmp_path / "single2.usdc")
    report = farm.resolve_chunked(shot_path, tmp_path / "hair2.usda", 2, scheduler=scheduler)
    assert not report.chunks[0]["reused"] or not report.chunks[1]["reused"]  # each worker set up anew
    assert_same(tmp_path / "hair2.usda", tmp_path / "single2.usdc", shot_path)  # never the old shot's result


def test_without_distributed_the_message_names_the_extra(tmp_path, shot, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    out = tmp_path / "hair.usda"
    assert cli.main(["resolve", str(shot[0]), "-o", str(out), "--chunk-size", "3", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "pip install 'usdhair[farm]'" in err and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


# ---- plan ---------------------------------------------------------------------------------------

def test_plan_commands_run_in_order_reproduce_the_single_layer(tmp_path, shot, capsys):
    shot_path, single = shot
    out = tmp_path / "hair.usda"
    assert cli.main(["plan", str(shot_path), "-o", str(out), "--chunk-size", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and all(f"--frames={r}" in line for r, line in zip(["1-4", "5-7"], lines))
    assert " stitch " in lines[-1] and str(out) in lines[-1] and str(shot_path) in lines[0]
    for line in lines:  # as a farm would: a shell per task, elsewhere
        done = subprocess.run(line, shell=True, cwd="/", capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
    assert_same(out, single, shot_path)
    assert cli.main(["plan", str(shot_path), "-o", str(out), "--chunk-size", "5", "--format", "json"]) == 0
    planned = json.loads(capsys.readouterr().out)
    assert [c["frames"] for c in planned["chunks"]] == [[1, 5], [6, 7]]
    assert planned["folder"] == str(tmp_path / "hair.chunks" / "v002")  # a re-plan never reuses chunk files
    assert planned["stitch"]["argv"][-1] == "--frames=1-7"


def test_plan_and_chunked_resolve_refuse_bad_paths_before_any_work(tmp_path, shot, capsys):
    shot_path, _ = shot
    (tmp_path / "dir.usda").mkdir()
    for out, needle in ((tmp_path / "dir.usda", "is a directory"), (tmp_path / "no" / "hair.usda", "does not exist"),
                        (shot_path, "is a layer of the input stage")):
        assert cli.main(["plan", str(shot_path), "-o", str(out), "--chunk-size", "3"]) == 1
        assert needle in capsys.readouterr().err
    assert cli.main(["plan", str(shot_path), "-o", str(tmp_path / "h.usda"), "--chunk-size", "0"]) == 1
    assert "--chunk-size 0" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.usda"]
