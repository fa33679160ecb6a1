"""Failure behaviour of the farm surfaces (stitch, plan, chunked resolve, --scheduler) through the
CLI as a subprocess, in the style of tests/test_failures.py: exit status, one line, no traceback,
and every byte under the folders unchanged; published clip sets are never broken."""

import json
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from conftest import Snapshot, assert_refused, edit, run_cli
from pxr import Sdf, Usd
import usdhair
from usdhair import farm
from test_farm import shot30


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A 7-frame shot, a second shot of the same prims with other guides, and chunks of both."""
    folder = tmp_path_factory.mktemp("made")
    shot = shot30(folder / "shot.usda")
    other = folder / "other.usda"
    other.write_text(shot.read_text())

    def swing(stage):
        from pxr import Vt
        import numpy as np
        attr = stage.GetPrimAtPath("/World/Sim/Guides").GetAttribute("points")
        rest = stage.GetPrimAtPath("/World/Groom/Hair").GetAttribute("points")
        rest.Set(Vt.Vec3fArray.FromNumpy((np.asarray(rest.Get()) * 1.01).astype(np.float32)))
        for f in range(1, 8):
            attr.Set(Vt.Vec3fArray.FromNumpy((np.asarray(attr.Get(f)) * 1.01).astype(np.float32)), f)
    edit(other, swing)
    chunks = {}
    for name, path in (("shot", shot), ("other", other)):
        for a, b in ((1, 3), (4, 7)):
            chunks[name, a] = folder / f"{name}.{a}-{b}.usdc"
            usdhair.resolve(path, chunks[name, a], frames=(a, b))
    return folder, shot, other, chunks


def one_line(done, *mentions, code=1):
    err = done.stderr.strip().splitlines()
    assert done.returncode == code, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr and len(err) == 1, done.stderr
    assert err[0].startswith("usdhair:"), done.stderr
    for m in mentions:
        assert str(m) in err[0], (m, err[0])
    return err[0]


def fresh(tmp_path, made):
    """The shot copied into tmp_path/work (its own chunks folders): -> shot path."""
    work = tmp_path / "work"
    work.mkdir()
    shot = work / "shot.usda"
    shot.write_text(made[1].read_text())
    return shot


def composes_points(published, shot, frames=range(1, 8)):
    """The published set over the shot gives resolved points (not the groom's rest) at every frame."""
    root = Sdf.Layer.CreateAnonymous("r.usda")
    root.subLayerPaths[:] = [str(published), str(shot)]
    stage, alone = Usd.Stage.Open(root), Usd.Stage.Open(str(shot))
    points = stage.GetPrimAtPath("/World/Groom/Hair").GetAttribute("points")
    rest = alone.GetPrimAtPath("/World/Groom/Hair").GetAttribute("points").Get()
    return all(points.Get(f) is not None and points.Get(f) != rest for f in frames)


# --------------------------------------------------------------------------- version folders

def test_a_set_published_as_usda_survives_chunked_runs_to_usdc(tmp_path, made):
    """hair.usda and hair.usdc share hair.chunks/: pruning keeps what either points to."""
    shot = fresh(tmp_path, made)
    work = shot.parent
    assert run_cli("resolve", shot, "-o", work / "hair.usda", "--chunk-size", "4", "--quiet").returncode == 0
    for _ in range(3):
        done = run_cli("resolve", shot, "-o", work / "hair.usdc", "--chunk-size", "4", "--quiet")
        assert done.returncode == 0, done.stderr
    assert composes_points(work / "hair.usda", shot) and composes_points(work / "hair.usdc", shot)
    assert sorted(p.name for p in (work / "hair.chunks").iterdir()) == ["v001", "v003", "v004"]


def test_dead_runs_are_swept_and_plan_reservations_kept(tmp_path, made):
    shot = fresh(tmp_path, made)
    work, out = shot.parent, shot.parent / "hair.usda"
    assert run_cli("resolve", shot, "-o", out, "--chunk-size", "4", "--quiet").returncode == 0  # v001, published
    assert run_cli("plan", shot, "-o", out, "--chunk-size", "4").returncode == 0  # v002, reserved
    dead = work / "hair.chunks" / "v003"  # a chunked run killed with SIGKILL: its mark, a temp file
    dead.mkdir()
    gone = subprocess.Popen(["true"])
    gone.wait()
    (dead / farm.VERSION_MARK).write_text(json.dumps({"state": "running", "pid": gone.pid,
                                                      "host": socket.gethostname()}))
    (dead / f".hair.0001-0004.{gone.pid}.tmp.usdc").write_bytes(b"partial")
    for _ in range(2):
        assert run_cli("resolve", shot, "-o", out, "--chunk-size", "4", "--quiet").returncode == 0
    # v005 published, v004 what it replaced (open sessions), v002 reserved; v001 finished, v003 dead
    assert sorted(p.name for p in (work / "hair.chunks").iterdir()) == ["v002", "v004", "v005"]
    assert composes_points(out, shot)


def test_a_published_chunk_and_its_sidecars_are_not_outputs(tmp_path, made):
    shot = fresh(tmp_path, made)
    work, out = shot.parent, shot.parent / "hair.usda"
    assert run_cli("resolve", shot, "-o", out, "--chunk-size", "4", "--quiet").returncode == 0
    chunk = sorted((work / "hair.chunks" / "v001").glob("*.usdc"))[0]
    root = work / "root.usda"
    root.write_text("#usda 1.0\n(\n    subLayers = [@hair.usda@, @shot.usda@]\n)\n")
    snap = Snapshot(work)
    for target, needle in ((chunk, "value clip"), (work / "hair.manifest.usda", "value clip")):
        assert_refused(run_cli("resolve", root, "-o", target, "--frames", "1-2"), snap, target, needle)
    # a chunk of the published set is not rewritten by hand either (its set points into it)
    assert_refused(run_cli("resolve", shot, "-o", chunk, "--frames", "1-4"), snap, chunk, "published clip set")
    assert_refused(run_cli("resolve", shot, "-o", work / "h2.usda", "--chunk-size", "4", "--stats",
                           work / "h2.topology.usda"), snap, "also the clip topology")
    assert composes_points(out, shot)


# --------------------------------------------------------------------------- stitch

def test_stitch_refuses_chunks_of_another_shot(tmp_path, made):
    folder, _, _, chunks = made
    out = tmp_path / "hair.usda"
    snap = Snapshot(tmp_path, folder)
    assert_refused(run_cli("stitch", out, chunks["shot", 1], chunks["other", 4]), snap, "stitch chunks of one resolve")


def test_a_stitch_that_fails_at_its_last_save_publishes_nothing(tmp_path, made):
    """The clip set is the largest of the three files: a file size limit between them makes its save
    fail after the topology and manifest were written; none of the previous three is replaced."""
    folder, _, _, chunks = made
    out = tmp_path / "hair.usda"
    for p in (out, *farm.sidecars(out)):
        p.write_bytes(b"previous " + p.name.encode())
    snap = Snapshot(tmp_path, folder)

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (700, 700))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    many = [tmp_path / f"c{f}.usdc" for f in range(1, 8)]  # 7 one-frame chunks: a long asset list
    for f, p in enumerate(many, 1):
        usdhair.resolve(made[1], p, frames=(f, f))
    snap = Snapshot(tmp_path, folder)
    done = subprocess.run([sys.executable, "-m", "usdhair", "stitch", str(out), *map(str, many)],
                          capture_output=True, text=True, preexec_fn=limit)
    assert_refused(done, snap, "file size limit", "untouched")


@pytest.mark.parametrize("case", ["dot", "folder chunk"])
def test_stitch_paths_are_one_line(tmp_path, made, case):
    folder, _, _, chunks = made
    snap = Snapshot(tmp_path, folder)
    args = {"dot": [".", chunks["shot", 1]], "folder chunk": [tmp_path / "o.usda", folder]}[case]
    needle = {"dot": "is a directory", "folder chunk": "is a folder"}[case]
    assert_refused(run_cli("stitch", *args, cwd=tmp_path), snap, needle)


# --------------------------------------------------------------------------- plan and paths

@pytest.mark.parametrize("output", [".", "/", "x" * 245 + ".usda", ""])
def test_bad_outputs_of_plan_and_chunked_resolve_are_one_line(tmp_path, made, output):
    shot = fresh(tmp_path, made)
    snap = Snapshot(tmp_path)
    for command in (["plan", shot, "-o", output, "--chunk-size", "3"],
                    ["resolve", shot, "-o", output, "--chunk-size", "3"], ["resolve", shot, "-o", output]):
        if output == "" and command[0] == "resolve":
            continue  # -o '' is resolve's default output
        assert_refused(run_cli(*command, cwd=shot.parent), snap)


def test_every_line_plan_prints_for_negative_frames_runs(tmp_path, made):
    from test_failures import static_guides

    shot = fresh(tmp_path, made)
    edit(shot, static_guides)
    done = run_cli("plan", shot, "-o", shot.parent / "hair.usda", "--chunk-size", "2", "--frames=-6--3")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert "--frames=-6--5" in lines[0] and lines[-1].endswith("--frames=-6--3")
    for line in lines:
        ran = subprocess.run(line, shell=True, capture_output=True, text=True)
        assert ran.returncode == 0, (line, ran.stderr)
    layer = Sdf.Layer.OpenAsAnonymous(str(shot.parent / "hair.usda"))
    assert (layer.startTimeCode, layer.endTimeCode) == (-6, -3)


def test_render_prims_under_two_roots_are_refused_before_any_frame(tmp_path, made):
    shot = fresh(tmp_path, made)

    def second_root(stage):
        Sdf.CopySpec(stage.GetRootLayer(), "/World", stage.GetRootLayer(), "/Other")
    edit(shot, second_root)
    snap = Snapshot(tmp_path)
    for command in (["plan", shot, "-o", shot.parent / "h.usda", "--chunk-size", "3"],
                    ["resolve", shot, "-o", shot.parent / "h.usda", "--chunk-size", "3"]):
        done = run_cli(*command)
        assert_refused(done, snap, "share no root prim")
        assert "resolving" not in done.stderr


@pytest.mark.parametrize("flag, value", [("--chunk-size", "2.5"), ("--workers", "x")])
def test_bad_numbers_are_one_line(tmp_path, made, flag, value):
    shot = fresh(tmp_path, made)
    snap = Snapshot(tmp_path)
    args = ["--chunk-size", "3", flag, value] if flag != "--chunk-size" else [flag, value]
    assert_refused(run_cli("resolve", shot, "-o", shot.parent / "h.usda", *args), snap, flag, value)


def test_workers_are_capped_at_the_chunk_count(tmp_path, made, monkeypatch):
    started = []
    real = farm.local_cluster
    monkeypatch.setattr(farm, "local_cluster", lambda n: started.append(n) or real(n))
    shot = fresh(tmp_path, made)
    farm.resolve_chunked(shot, shot.parent / "h.usda", 4, workers=30)
    assert started == [2]


# --------------------------------------------------------------------------- --scheduler

@pytest.mark.parametrize("address", ["garbage", "foo://bar:1", "", "tcp://host:99999"])
def test_bad_scheduler_addresses_are_one_line(tmp_path, made, address):
    shot = fresh(tmp_path, made)
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", shot, "-o", shot.parent / "h.usda", "--chunk-size", "3", "--scheduler", address),
                   snap, "not a scheduler address")


def mute_server():
    """A TCP port that accepts connections and never says a word (as a dashboard's HTTP port would)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    held = []
    threading.Thread(target=lambda: [held.append(server.accept()) for _ in range(8)], daemon=True).start()
    return server


FAST = {**os.environ, "USDHAIR_FARM_TIMEOUT": "2"}


def test_a_port_that_does_not_speak_dask_fails_in_bounded_time(tmp_path, made):
    shot = fresh(tmp_path, made)
    server = mute_server()
    snap = Snapshot(tmp_path)
    began = time.monotonic()
    done = run_cli("resolve", shot, "-o", shot.parent / "h.usda", "--chunk-size", "3", "--scheduler",
                   f"tcp://127.0.0.1:{server.getsockname()[1]}", env=FAST, timeout=120)
    assert time.monotonic() - began < 60
    assert_refused(done, snap, "no Dask scheduler answered within 2 s")
    server.close()


SCHEDULER_ONLY = """
import logging, sys, time, distributed
c = distributed.LocalCluster(n_workers=0, dashboard_address=None, silence_logs=logging.CRITICAL)
print(c.scheduler_address, flush=True)
sys.stdin.read()
"""


def test_a_scheduler_without_workers_fails_in_bounded_time(tmp_path, made):
    shot = fresh(tmp_path, made)
    proc = subprocess.Popen([sys.executable, "-c", SCHEDULER_ONLY], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        address = proc.stdout.readline().strip()
        snap = Snapshot(tmp_path)
        done = run_cli("resolve", shot, "-o", shot.parent / "h.usda", "--chunk-size", "3", "--scheduler", address,
                       env=FAST, timeout=120)
        assert_refused(done, snap, "has no worker (waited 2 s)")
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)


# --------------------------------------------------------------------------- failures in chunks

def test_a_bad_chunk_is_one_line_not_retried_and_leaves_no_folder(tmp_path, made):
    import numpy as np
    from pxr import Vt

    shot = fresh(tmp_path, made)

    def nan(stage):
        attr = stage.GetPrimAtPath("/World/Sim/Guides").GetAttribute("points")
        p = np.asarray(attr.Get(5)).copy()
        p[3] = np.nan
        attr.Set(Vt.Vec3fArray.FromNumpy(p), 5)
    edit(shot, nan)
    snap = Snapshot(tmp_path)
    done = run_cli("resolve", shot, "-o", shot.parent / "hair.usda", "--chunk-size", "4", "--workers", "2", "--quiet")
    assert_refused(done, snap, "chunk 5-7: /World/Sim/Guides.points: point 3 is not finite")
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr  # no worker logs, no retry
    assert not (shot.parent / "hair.chunks").exists()  # not even an empty folder


def test_ctrl_c_of_a_chunked_run_is_one_line_and_leaves_no_folder(tmp_path, made):
    from test_failures import static_guides

    shot = fresh(tmp_path, made)
    edit(shot, static_guides)
    snap = Snapshot(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "usdhair", "resolve", str(shot), "-o", str(shot.parent / "l.usda"),
                             "--chunk-size", "200", "--frames", "1-100000", "--quiet"],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(shot.parent.glob("l.chunks/v001/.*tmp*")):
            time.sleep(0.2)  # until the workers write chunks
        assert list(shot.parent.glob("l.chunks/v001/.*tmp*")), "no chunk was ever being written"
        os.killpg(proc.pid, signal.SIGINT)  # as the terminal's Ctrl-C: the whole process group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    time.sleep(1)  # the workers' own exit
    snap.assert_unchanged()
    assert not (shot.parent / "l.chunks").exists()  # not even an empty folder


def test_a_successful_chunked_run_prints_only_its_summary(tmp_path, made):
    shot = fresh(tmp_path, made)
    busy = socket.socket()  # the dashboard's port in use: no warning about it either
    try:
        busy.bind(("127.0.0.1", 8787))
        busy.listen(1)
    except OSError:
        pass  # in use already: the same situation
    done = run_cli("resolve", shot, "-o", shot.parent / "hair.usda", "--chunk-size", "4", "--quiet")
    busy.close()
    assert done.returncode == 0 and done.stderr == "" and done.stdout == "", done.stderr


def test_an_os_error_anywhere_is_one_line(tmp_path, made, monkeypatch, capsys):
    """The CLI's one place: an OSError no file operation named (here the version folder's disk is
    full) is one `usdhair: error:` line, not a traceback."""
    import errno

    from usdhair import cli

    def full(output, state="running"):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(farm.chunk_folder_of(output)))
    monkeypatch.setattr(farm, "new_version", full)
    shot = fresh(tmp_path, made)
    snap = Snapshot(tmp_path)
    assert cli.main(["plan", str(shot), "-o", str(shot.parent / "hair.usda"), "--chunk-size", "3"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"usdhair: error: disk full: {shot.parent / 'hair.chunks'}: free space and run again"], err
    snap.assert_unchanged()
