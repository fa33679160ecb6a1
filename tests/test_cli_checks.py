"""Issue 8 part B through the CLI as a subprocess: instance proxies, time-sampled curveVertexCounts,
collider topology, progress and error lines, lazy imports, --version, interrupts during imports,
and the project's own outputs (connect, bind, the documented root layer) passing `usdhair check`."""

import importlib.metadata
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import Groom, Snapshot, assert_refused, edit, run_cli, write_stage
from pxr import Sdf, Usd, UsdGeom, Vt
from usdhair import sample, tokens

HAIR, GUIDES = "/World/Groom/Hair", "/World/Sim/Guides"
PREVIOUS = b"previous output: must survive a failed run byte for byte\n"
REPO = Path(__file__).resolve().parent.parent


def shot(folder, frames=3, **kw):
    """folder/in/shot.usda (frames 1..frames) and folder/out/ holding a previous output; -> (shot, out dir, out)."""
    g = Groom(hairs=20)
    (folder / "in").mkdir()
    (folder / "out").mkdir()
    path = write_stage(folder / "in" / "shot.usda", g, frames={f: g.guide_rest for f in range(1, frames + 1)}, **kw)
    out = folder / "out" / "hair.usdc"
    out.write_bytes(PREVIOUS)
    return path, folder / "out", out


def with_metadata(stage):
    """What a clean shot root authors (the stock validators ask for it)."""
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.GetRootLayer().defaultPrim = "World"


def instanced(stage):
    """/Inst: an instanceable copy of /World, so /Inst/Groom/Hair is an instance proxy."""
    prim = stage.DefinePrim("/Inst")
    prim.GetReferences().AddInternalReference("/World")
    prim.SetInstanceable(True)


# --- render prims inside instances ---------------------------------------------------------------------

@pytest.mark.parametrize("how", ["default traversal", "--prim"])
def test_resolve_refuses_a_render_prim_inside_an_instance(tmp_path, how):
    path, out_dir, out = shot(tmp_path)
    edit(path, instanced)
    snap = Snapshot(tmp_path)
    extra = ["--prim", "/Inst/Groom/Hair"] if how == "--prim" else []
    done = run_cli("resolve", path, "-o", out, *extra)
    assert_refused(done, snap, "/Inst/Groom/Hair", "instance /Inst", "non-instanceable", "prototype")


def test_bind_refuses_a_render_prim_inside_an_instance_and_connect_guides_inside_one(tmp_path):
    path, out_dir, _ = shot(tmp_path)
    edit(path, instanced)
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("bind", path, "-o", out_dir / "bind.usda"), snap, "/Inst/Groom/Hair", "non-instanceable")
    # the default traversal of connect now looks inside instances too, instead of skipping them
    assert_refused(run_cli("connect", path, "-o", out_dir / "conn.usda"), snap, "/Inst/Sim/Guides", "non-instanceable")
    # the prims outside the instance are still fine when named
    done = run_cli("resolve", path, "-o", out_dir / "ok.usdc", "--prim", HAIR, "--quiet")
    assert done.returncode == 0, done.stderr


def test_check_reports_a_render_prim_inside_an_instance(tmp_path):
    path, _, _ = shot(tmp_path)
    edit(path, instanced)
    done = run_cli("check", path, "--usdhair-only")
    assert done.returncode == 1 and "Traceback" not in done.stderr
    lines = [line for line in done.stdout.splitlines() if "[usdhair:InstanceProxy]" in line]
    assert len(lines) == 1 and "/Inst/Groom/Hair: inside the instance /Inst" in lines[0], done.stdout


# --- time-sampled curveVertexCounts --------------------------------------------------------------------

def sampled_counts(prim_path, change_at=None, frames=(1, 2, 3)):
    """Time samples on prim's curveVertexCounts: equal to its counts, or changed from frame `change_at` on."""
    def fn(stage):
        attr = stage.GetPrimAtPath(prim_path).GetAttribute("curveVertexCounts")
        counts = list(attr.Get())
        for f in frames:
            value = list(counts)
            if change_at is not None and f >= change_at:
                value[1] -= 1  # one CV fewer on curve 1: the points no longer fit it
            attr.Set(Vt.IntArray(value), f)
    return fn


@pytest.mark.parametrize("prim", [HAIR, GUIDES], ids=["render hairs", "guides"])
def test_resolve_refuses_curve_vertex_counts_that_change_over_the_range(tmp_path, prim):
    path, _, out = shot(tmp_path)
    edit(path, sampled_counts(prim, change_at=3))
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", path, "-o", out), snap, f"{prim}.curveVertexCounts", "frame 3",
                   "time-sampled and changing")
    done = run_cli("check", path, "--usdhair-only")
    assert done.returncode == 1
    lines = [line for line in done.stdout.splitlines() if "[usdhair:CurveVertexCounts]" in line]
    assert len(lines) == 1 and f"{prim}.curveVertexCounts: time-sampled and changing" in lines[0], done.stdout
    # before the change, the range is fine
    done = run_cli("resolve", path, "-o", out, "--frames", "1-2", "--quiet")
    assert done.returncode == 0, done.stderr


def test_curve_vertex_counts_sampled_but_constant_resolve_and_check_clean(tmp_path):
    path, _, out = shot(tmp_path)
    edit(path, sampled_counts(HAIR))
    edit(path, sampled_counts(GUIDES))
    assert run_cli("check", path, "--usdhair-only").returncode == 0
    done = run_cli("resolve", path, "-o", out, "--quiet")
    assert done.returncode == 0, done.stderr


# --- collider topology ---------------------------------------------------------------------------------

COLLIDER_TOPOLOGY = {
    "negative index": ([0, 1, 2, -1, 2, 3], "entry 3 is -1"),
    "index out of range": ([0, 1, 2, 0, 2, 9], "entry 5 is 9, but this collider of /World/Groom/Hair has 4 points"),
    "fewer indices than the counts say": ([0, 1, 2, 0, 2], "5 entries but faceVertexCounts sums to 6"),
}


def collider(indices):
    def fn(stage):
        mesh = UsdGeom.Mesh.Define(stage, "/World/Body")
        mesh.CreatePointsAttr([(-1, -1, 1.5), (5, -1, 1.5), (5, 4, 1.5), (-1, 4, 1.5)])
        mesh.CreateFaceVertexCountsAttr([3, 3])
        mesh.CreateFaceVertexIndicesAttr(indices)
        stage.GetPrimAtPath(HAIR).CreateRelationship(tokens.COLLIDERS).SetTargets(["/World/Body"])
    return fn


@pytest.mark.parametrize("case", list(COLLIDER_TOPOLOGY), ids=list(COLLIDER_TOPOLOGY))
def test_collider_face_vertex_indices_are_refused_with_their_own_message(tmp_path, case):
    indices, needle = COLLIDER_TOPOLOGY[case]
    path, _, out = shot(tmp_path)
    edit(path, collider(indices))
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", path, "-o", out), snap, "/World/Body.faceVertexIndices", needle)


def test_good_collider_resolves(tmp_path):
    path, _, out = shot(tmp_path)
    edit(path, collider([0, 1, 2, 0, 2, 3]))
    done = run_cli("resolve", path, "-o", out, "--quiet")
    assert done.returncode == 0, done.stderr


# --- progress and error lines --------------------------------------------------------------------------

def test_progress_off_a_terminal_is_plain_lines_and_an_error_starts_its_own_line(tmp_path):
    path, out_dir, out = shot(tmp_path, frames=12)
    done = run_cli("resolve", path, "-o", out_dir / "new.usdc")
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr
    progress = [line for line in done.stderr.splitlines() if line.startswith("resolving 1 prim(s): ")]
    assert progress and progress[-1].startswith("resolving 1 prim(s): 12/12 frames")
    assert len(progress) <= 11  # about one line a tenth of the frames, not one a frame

    def nan_at_frame_11(stage):
        attr = stage.GetPrimAtPath(GUIDES).GetAttribute("points")
        pts = np.asarray(attr.Get(11)).copy()
        pts[2] = np.nan
        attr.Set(Vt.Vec3fArray.FromNumpy(pts), 11)
    edit(path, nan_at_frame_11)
    snap = Snapshot(tmp_path)
    done = run_cli("resolve", path, "-o", out)  # progress on: the error still ends stderr on its own line
    assert_refused(done, snap, f"{GUIDES}.points", "frame 11")
    assert any(line.startswith("resolving 1 prim(s): ") for line in done.stderr.splitlines())


def test_progress_bar_on_a_terminal_ends_its_line_on_an_error():
    from usdhair.resolver import Progress

    class Terminal:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

        def isatty(self):
            return True

    term = Terminal()
    with pytest.raises(RuntimeError):
        with Progress(10, "resolving", stream=term) as bar:
            bar.update(3)
            raise RuntimeError("a frame failed")
    assert "3/10" in term.text and term.text.endswith("\n")
    quiet = Terminal()
    with Progress(10, "resolving", enabled=False, stream=quiet) as bar:
        bar.update(10)
    assert quiet.text == ""


# --- fast commands, lazy imports, --version, interrupts ------------------------------------------------

HEAVY = ("pxr", "numpy", "scipy", "numba", "embreex", "OpenImageIO", "tqdm", "usdhair.resolver", "usdhair.validation")


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["plugin-path"], ["resolve", "--help"]])
def test_help_version_and_plugin_path_import_nothing_heavy(argv):
    script = ("import sys\n"
              "from usdhair import cli\n"
              "try:\n"
              f"    code = cli.main({argv!r})\n"
              "except SystemExit as exc:\n"
              "    code = exc.code\n"
              f"heavy = sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} or m in {HEAVY!r})\n"
              "print('HEAVY', heavy, code, file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert "HEAVY [] 0" in done.stderr, done.stderr


def test_version():
    done = run_cli("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"usdhair {importlib.metadata.version('usdhair')}"


def test_import_usdhair_then_pxr_finds_the_schema_and_the_validators(tmp_path):
    bad = write_stage(tmp_path / "bad.usda", Groom(hairs=5), apply_guides_api=False)
    script = ("import sys\n"
              "import usdhair\n"
              "assert 'pxr' not in sys.modules, 'import usdhair loaded USD'\n"
              "from pxr import Usd, UsdValidation\n"
              "assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('HairGuidesAPI') is not None\n"
              "errors = UsdValidation.ValidationContext(['usdhair'], True).Validate(Usd.Stage.Open(sys.argv[1]))\n"
              "print(sorted({e.GetValidator().GetMetadata().name for e in errors if e.GetValidator()}))\n")
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    done = subprocess.run([sys.executable, "-c", script, str(bad)], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert "usdhair:GuidesRelationship" in done.stdout
    # pxr first, then usdhair: registered with the already loaded registry
    script = ("from pxr import Usd\nimport usdhair\n"
              "assert Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('HairInterpolationAPI') is not None\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr


SITECUSTOMIZE = '''
import os, sys, time
class _Interrupted:
    """On the first import of {module}: say so in a file, then wait to be interrupted."""
    def find_spec(self, name, path=None, target=None):
        if name == "{module}":
            sys.meta_path.remove(self)
            open({marker!r}, "w").close()
            {action}
        return None
sys.meta_path.insert(0, _Interrupted())
'''


@pytest.mark.parametrize("module", ["pxr", "scipy"])
def test_sigint_during_the_imports_is_one_line_and_exit_130(tmp_path, module):
    path, out_dir, out = shot(tmp_path)
    hook = tmp_path / "hook"
    hook.mkdir()
    marker = tmp_path / "importing"
    (hook / "sitecustomize.py").write_text(SITECUSTOMIZE.format(module=module, marker=str(marker),
                                                                action="time.sleep(600)"))  # never ends by itself: only the signal stops it
    snap = Snapshot(tmp_path / "in", out_dir)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(hook), *filter(None, [os.environ.get("PYTHONPATH")])]))
    proc = subprocess.Popen([sys.executable, "-m", "usdhair", "resolve", str(path), "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while not marker.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert marker.exists(), proc.communicate()
    proc.send_signal(signal.SIGINT)  # a real Ctrl-C, while the import is under way
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert stderr.startswith("usdhair: interrupted")
    snap.assert_unchanged()


# --- check's own lines ---------------------------------------------------------------------------------

def test_check_names_an_unreadable_stage_once(tmp_path):
    missing = tmp_path / "missing.usda"
    done = run_cli("check", missing)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    [line] = [line for line in done.stdout.splitlines() if str(missing) in line]
    assert line.startswith(f"{missing}: error: ") and not line.startswith(f"{missing}: error: {missing}"), line


def test_check_reports_a_missing_sublayer_in_one_line(tmp_path):
    path, _, _ = shot(tmp_path)
    root = tmp_path / "in" / "root.usda"
    layer = Sdf.Layer.CreateNew(str(root))
    layer.subLayerPaths.append("gone.usda")
    layer.subLayerPaths.append("shot.usda")
    layer.Save()
    for argv in ([root, "--usdhair-only"], [root]):
        done = run_cli("check", *argv)
        assert done.returncode == 1 and "Traceback" not in done.stderr
        lines = [line for line in done.stdout.splitlines() if "[usdhair:Sublayers]" in line]
        assert len(lines) == 1, done.stdout
        assert lines[0] == (f"{root}: error: sublayer @gone.usda@ is missing or does not open; fix the path or "
                            "remove it from subLayers [usdhair:Sublayers]")


# --- the project's own outputs pass its check ----------------------------------------------------------

def root_over(folder, layer, shot_path, name="top.usda"):
    """A root layer sublayering `layer` over the shot, with the shot's metadata (as a TD writes it)."""
    shot_stage = Usd.Stage.Open(str(shot_path))
    top = Sdf.Layer.CreateNew(str(folder / name))
    top.subLayerPaths.append(os.path.relpath(layer, folder))
    top.subLayerPaths.append(os.path.relpath(shot_path, folder))
    top.defaultPrim = shot_stage.GetRootLayer().defaultPrim
    top.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(shot_stage))
    top.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(shot_stage))
    top.Save()
    return folder / name


@pytest.mark.parametrize("command", ["connect", "bind"])
def test_connect_and_bind_layers_over_the_shot_pass_check(tmp_path, command):
    path, out_dir, _ = shot(tmp_path)
    edit(path, with_metadata)
    clean = run_cli("check", path)
    assert clean.returncode == 0, clean.stdout  # the shot alone is clean, stock validators included
    layer = out_dir / f"{command}.usda"
    done = run_cli(command, path, "-o", layer, "--quiet")
    assert done.returncode == 0, done.stderr
    top = root_over(out_dir, layer, path)
    done = run_cli("check", top)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 error(s), 0 warning(s)" in done.stderr
    # the mesh is a sibling of the guides, targeted by hair:connectivity
    stage = Usd.Stage.Open(str(top))
    targets = stage.GetPrimAtPath(GUIDES).GetRelationship(tokens.CONNECTIVITY).GetTargets()
    assert [str(t) for t in targets] == [f"{GUIDES}_connectivity"]
    assert stage.GetPrimAtPath(targets[0]).IsA(UsdGeom.Mesh)


def test_connectivity_mesh_shows_the_roots_where_the_guides_are(tmp_path):
    """The mesh is the guides' sibling: with a transform on the guides themselves, its points
    are the roots in the parent's space, so it still sits on the guide roots in the world."""
    path, out_dir, _ = shot(tmp_path, guides_target=None)
    edit(path, lambda s: UsdGeom.Xformable(s.GetPrimAtPath(GUIDES)).AddTranslateOp().Set((3.0, -2.0, 0.5)))
    assert run_cli("connect", path, "-o", out_dir / "conn.usda", "--quiet").returncode == 0
    stage = Usd.Stage.Open(str(root_over(out_dir, out_dir / "conn.usda", path)))
    guides = UsdGeom.BasisCurves(stage.GetPrimAtPath(GUIDES))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"{GUIDES}_connectivity"))
    cache = UsdGeom.XformCache()
    to_world = [np.array(cache.GetLocalToWorldTransform(p.GetPrim())) for p in (guides, mesh)]
    counts = np.asarray(guides.GetCurveVertexCountsAttr().Get())
    roots = np.asarray(guides.GetPointsAttr().Get())[np.concatenate([[0], np.cumsum(counts)[:-1]])]
    world = [np.c_[pts, np.ones(len(pts))] @ m for pts, m in ((roots, to_world[0]),
                                                              (np.asarray(mesh.GetPointsAttr().Get()), to_world[1]))]
    np.testing.assert_allclose(world[1], world[0], atol=1e-5)


def test_the_documented_root_layer_passes_check(tmp_path):
    """docs/howto/layering.md's root layer, written beside the bundled sample and its resolved hair, checks clean."""
    text = (REPO / "docs" / "howto" / "layering.md").read_text()
    snippet = re.search(r"```usda\n(.*?)```", text, re.S).group(1)
    folder = tmp_path / "sample"
    shot_path = sample.build(folder, hairs=1500, guides=120)
    done = run_cli("resolve", shot_path, "-o", folder / "hair.usdc", "--frames", "1-2", "--quiet")
    assert done.returncode == 0, done.stderr
    (folder / "shot_hair.usda").write_text(snippet)
    done = run_cli("check", folder / "shot_hair.usda")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "0 error(s), 0 warning(s)" in done.stderr
    layer = Sdf.Layer.FindOrOpen(str(folder / "shot_hair.usda"))
    for key in ("defaultPrim", "metersPerUnit", "upAxis", "timeCodesPerSecond", "framesPerSecond"):
        assert layer.pseudoRoot.HasInfo(key), key
