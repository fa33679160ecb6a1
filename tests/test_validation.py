"""usdhair's UsdValidation validators: each fires on a small bad stage and is silent on a good one."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdValidation, Vt

from conftest import Groom, edit, write_stage
from usdhair import cli, tokens, validation

GUIDES, HAIR = "/World/Sim/Guides", "/World/Groom/Hair"


def ours(path):
    stage = validation.open_for_check(path)
    return [f for f in validation.check(stage, stock=False)]


def names(findings):
    return {f.validator.split(".")[0] for f in findings}


@pytest.fixture
def good(tmp_path):
    return write_stage(tmp_path / "shot.usda", Groom())


def test_registered_with_keyword_and_idempotent():
    assert validation.register() == validation.register()
    registry = UsdValidation.ValidationRegistry()
    by_keyword = {m.name for m in registry.GetValidatorMetadataForKeyword(validation.KEYWORD)}
    assert set(validation.NAMES) <= by_keyword
    assert "usdhair:GuidesRelationship" in by_keyword


def test_studio_context_by_keyword_runs_them(tmp_path):
    validation.register()
    path = write_stage(tmp_path / "s.usda", Groom(), apply_guides_api=False)
    stage = validation.open_for_check(path)
    errors = UsdValidation.ValidationContext([validation.KEYWORD], True).Validate(stage)
    assert any(e.GetValidator().GetMetadata().name == "usdhair:GuidesRelationship" for e in errors)


def test_good_stage_is_silent(good):
    assert ours(good) == []


def test_guides_relationship(tmp_path):
    f = ours(write_stage(tmp_path / "s.usda", Groom(), apply_guides_api=False))
    assert names(f) == {"usdhair:GuidesRelationship"}
    assert f[0].path == HAIR and tokens.GUIDES_API in f[0].message
    f = ours(write_stage(tmp_path / "t.usda", Groom(), guides_target="/World/Nope"))
    assert "usdhair:GuidesRelationship" in names(f)


def test_primvar_lengths(tmp_path):
    g = Groom()
    f = ours(write_stage(tmp_path / "s.usda", g, clump_id=[0] * (len(g.guide_counts) - 1)))
    assert names(f) == {"usdhair:PrimvarLengths"} and tokens.CLUMP_ID in f[0].message
    f = ours(write_stage(tmp_path / "b.usda", g, clump_blend=[0.5, 0.5], blend_interp="constant"))
    assert names(f) == {"usdhair:PrimvarLengths"} and tokens.CLUMP_BLEND in f[0].message

    def bad_binding(stage):
        UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(HAIR)).CreatePrimvar(
            tokens.BINDING_GUIDES.removeprefix("primvars:"), Sdf.ValueTypeNames.Int3Array, "uniform").Set(
            Vt.Vec3iArray(3))
    path = write_stage(tmp_path / "c.usda", g)
    edit(path, bad_binding)
    assert names(ours(path)) == {"usdhair:PrimvarLengths"}


def test_clump_curves(tmp_path):
    g = Groom()
    path = write_stage(tmp_path / "s.usda", g)
    edit(path, lambda s: s.GetPrimAtPath(GUIDES).CreateAttribute(tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray)
         .Set(Vt.IntArray([0, 999])))
    f = ours(path)
    assert names(f) == {"usdhair:ClumpCurves"} and "999" in f[0].message
    # id shared by no other guide: every guide its own id
    path = write_stage(tmp_path / "t.usda", g, clump_id=list(range(len(g.guide_counts))))
    edit(path, lambda s: s.GetPrimAtPath(GUIDES).CreateAttribute(tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray)
         .Set(Vt.IntArray([3])))
    assert names(ours(path)) == {"usdhair:ClumpCurves"}


def test_break_distances(tmp_path):
    path = write_stage(tmp_path / "s.usda", Groom())

    def bad(stage):
        prim = stage.GetPrimAtPath(HAIR)
        prim.CreateAttribute(tokens.BREAK_MIN, Sdf.ValueTypeNames.Float).Set(0.5)
        prim.CreateAttribute(tokens.BREAK_MAX, Sdf.ValueTypeNames.Float).Set(0.6)
        prim.GetAttribute(tokens.BREAK_MAX).Set(0.1, 2)  # animated: bad at frame 2 only
    edit(path, bad)
    f = ours(path)
    assert names(f) == {"usdhair:BreakDistances"} and "greater" in f[0].message


def test_weights_and_connectivity(tmp_path):
    g = Groom()
    path = write_stage(tmp_path / "s.usda", g)

    def author(stage, tris, weights):
        mesh = UsdGeom.Mesh.Define(stage, "/World/Sim/Connectivity")
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(tris)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in np.ravel(tris)]))
        guides = stage.GetPrimAtPath(GUIDES)
        guides.CreateRelationship(tokens.CONNECTIVITY).SetTargets([mesh.GetPath()])
        if weights is not None:
            guides.CreateAttribute(tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array).Set(
                Vt.Vec3fArray.FromNumpy(np.ones((weights, 3), np.float32)))

    K = int(g.guide_counts[0])
    edit(path, lambda s: author(s, g.triangles, len(g.triangles) * K))
    assert ours(path) == []
    path = write_stage(tmp_path / "w.usda", g)
    edit(path, lambda s: author(s, g.triangles, len(g.triangles) * K - 1))
    f = ours(path)
    assert names(f) == {"usdhair:Weights"} and "triangles x guide CVs" in f[0].message
    path = write_stage(tmp_path / "c.usda", g)
    edit(path, lambda s: author(s, np.full((2, 3), 500), None))
    assert names(ours(path)) == {"usdhair:Connectivity"}


def test_colliders(tmp_path):
    path = write_stage(tmp_path / "s.usda", Groom())

    def bad(stage):
        UsdGeom.Xform.Define(stage, "/World/Empty")
        stage.GetPrimAtPath(HAIR).CreateRelationship(tokens.COLLIDERS).SetTargets(["/World/Empty"])
    edit(path, bad)
    f = ours(path)
    assert names(f) == {"usdhair:Colliders"} and "no Mesh" in f[0].message


@pytest.mark.parametrize("indices, needle", [([0, 1, 2, -1, 2, 3], "entry 3 is -1"),
                                              ([0, 1, 2, 0, 2, 4], "entry 5 is 4, but this collider"),
                                              ([0, 1, 2, 0, 2], "5 entries but faceVertexCounts sums to 6")],
                         ids=["negative", "out of range", "short"])
def test_colliders_topology(tmp_path, indices, needle):
    path = write_stage(tmp_path / "s.usda", Groom())

    def bad(stage):
        mesh = UsdGeom.Mesh.Define(stage, "/World/Body")
        mesh.CreatePointsAttr([(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)])
        mesh.CreateFaceVertexCountsAttr([3, 3])
        mesh.CreateFaceVertexIndicesAttr(indices)
        stage.GetPrimAtPath(HAIR).CreateRelationship(tokens.COLLIDERS).SetTargets(["/World/Body"])
    edit(path, bad)
    f = ours(path)
    assert names(f) == {"usdhair:Colliders"}
    assert f[0].message.startswith("/World/Body.faceVertexIndices: ") and needle in f[0].message


def _sampled_counts(prim_path, changed):
    def fn(stage):
        attr = stage.GetPrimAtPath(prim_path).GetAttribute("curveVertexCounts")
        counts = list(attr.Get())
        attr.Set(Vt.IntArray(counts), 1)
        attr.Set(Vt.IntArray([counts[0] + 1, *counts[1:]] if changed else counts), 2)
    return fn


@pytest.mark.parametrize("prim", [HAIR, GUIDES])
def test_curve_vertex_counts_over_time(tmp_path, prim):
    path = write_stage(tmp_path / "s.usda", Groom())
    edit(path, _sampled_counts(prim, changed=False))
    assert ours(path) == []  # time-sampled but constant: fine
    path = write_stage(tmp_path / "t.usda", Groom())
    edit(path, _sampled_counts(prim, changed=True))
    f = ours(path)
    assert [x.validator for x in f] == ["usdhair:CurveVertexCounts"]  # reported once, by its validator
    assert f[0].path == f"{prim}.curveVertexCounts" and "curve 0 has" in f[0].message and "frame 2" in f[0].message
    # outside the stage's range (frames 1-2) a change is not the resolver's concern
    path = write_stage(tmp_path / "u.usda", Groom())
    edit(path, _sampled_counts(prim, changed=False))
    edit(path, lambda s: s.GetPrimAtPath(prim).GetAttribute("curveVertexCounts").Set(Vt.IntArray([9]), 5))
    assert ours(path) == []


def test_curve_vertex_counts_unauthored(tmp_path):
    path = write_stage(tmp_path / "s.usda", Groom())
    edit(path, lambda s: s.GetPrimAtPath(HAIR).GetAttribute("curveVertexCounts").Clear())
    f = ours(path)
    assert "usdhair:CurveVertexCounts" in names(f) and "usdhair:PrimvarLengths" not in names(f)


def test_instance_proxy(tmp_path):
    path = write_stage(tmp_path / "s.usda", Groom())

    def instanced(stage):
        prim = stage.DefinePrim("/Copy")
        prim.GetReferences().AddInternalReference("/World")
        prim.SetInstanceable(True)
    edit(path, instanced)
    f = [x for x in ours(path) if x.validator == "usdhair:InstanceProxy"]
    assert [x.path for x in f] == ["/Copy/Groom/Hair"] and "make /Copy non-instanceable" in f[0].message


def test_sublayers(tmp_path):
    good = write_stage(tmp_path / "shot.usda", Groom())
    root = Sdf.Layer.CreateNew(str(tmp_path / "root.usda"))
    root.subLayerPaths.append("./middle.usda")
    root.Save()
    middle = Sdf.Layer.CreateNew(str(tmp_path / "middle.usda"))
    middle.subLayerPaths.append("./gone.usda")  # missing one level down
    middle.subLayerPaths.append("./root.usda")  # a cycle is walked once
    middle.subLayerPaths.append(good.name)
    middle.Save()
    (tmp_path / "junk.usda").write_text("not a layer")
    middle.subLayerPaths.append("./junk.usda")
    middle.Save()
    from usdhair import stage as io
    assert [p for _, p in io.missing_sublayers(Sdf.Layer.FindOrOpen(str(tmp_path / "root.usda")))] == \
        ["./gone.usda", "./junk.usda"]
    f = [x for x in ours(tmp_path / "root.usda") if x.validator == "usdhair:Sublayers"]
    assert len(f) == 2 and all(x.message.startswith(str(tmp_path / "middle.usda")) for x in f)
    assert "@./gone.usda@ is missing" in f[0].message and "@./junk.usda@" in f[1].message
    assert [x for x in ours(good) if x.validator == "usdhair:Sublayers"] == []


def test_finite_points(tmp_path):
    g = Groom()
    bad = g.guide_rest.copy()
    bad[4, 1] = np.nan
    f = ours(write_stage(tmp_path / "s.usda", g, frames={1: g.guide_rest, 2: bad}))
    assert names(f) == {"usdhair:FinitePoints"} and f[0].path == f"{GUIDES}.points" and "frame 2" in f[0].message


def _resolved(tmp_path):
    shot = write_stage(tmp_path / "shot.usda", Groom())
    out = tmp_path / "hair.usdc"
    assert cli.main(["resolve", str(shot), "-o", str(out), "--layer-onto", str(shot), "--quiet"]) == 0
    return shot, out, tmp_path / "shot_hair.usda"


def test_resolved_output(tmp_path):
    shot, out, layered = _resolved(tmp_path)
    assert ours(layered) == []
    assert validation.check(validation.open_for_check(out, shot), stock=False) == []
    layer = Sdf.Layer.FindOrOpen(str(out))
    layer.timeCodesPerSecond = 30
    layer.EraseTimeSample(Sdf.Path(HAIR).AppendProperty("extent"), 2)
    layer.Save()
    f = validation.check(validation.open_for_check(out, shot), stock=False)
    assert names(f) == {"usdhair:ResolvedOutput"}
    text = " ".join(x.message for x in f)
    assert "timeCodesPerSecond 30" in text and "no extent at frame(s) 2" in text


def test_cli_exit_codes_strict_json(tmp_path, capsys):
    good = write_stage(tmp_path / "good.usda", Groom())
    bad = write_stage(tmp_path / "bad.usda", Groom(), apply_guides_api=False)
    assert cli.main(["check", str(good), "--usdhair-only"]) == 0
    assert cli.main(["check", str(good), str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"{bad}: error: {HAIR}.hair:guides: targets /World/Sim/Guides" in out  # the path once
    assert "[usdhair:GuidesRelationship]" in out  # the validator once, not "...Relationship.GuidesRelationship"
    assert cli.main(["check", str(bad), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["errors"] >= 1 and any(f["path"] == HAIR for f in doc["findings"])
    # a warning: output frames reaching outside the shot
    shot, out_layer, layered = _resolved(tmp_path / "r")
    layer = Sdf.Layer.FindOrOpen(str(out_layer))
    layer.endTimeCode = 99
    layer.Save()
    capsys.readouterr()
    assert cli.main(["check", str(out_layer), "--shot", str(shot), "--usdhair-only"]) == 1  # missing frames: error
    assert cli.main(["check", str(tmp_path / "missing.usda")]) == 1


def test_cli_strict_on_warning(tmp_path, capsys, monkeypatch):
    good = write_stage(tmp_path / "good.usda", Groom())
    warn = validation.Finding("warning", "x", "/", "w", str(good))
    monkeypatch.setattr(validation, "check", lambda *a, **k: [warn])
    assert cli.main(["check", str(good)]) == 0
    assert cli.main(["check", str(good), "--strict"]) == 1


def test_subprocess(tmp_path):
    bad = write_stage(tmp_path / "bad.usda", Groom(), guides_target="/World/Nope")
    run = subprocess.run([sys.executable, "-m", "usdhair", "check", str(bad)], capture_output=True, text=True)
    assert run.returncode == 1, run.stderr
    assert "usdhair:GuidesRelationship" in run.stdout and "Traceback" not in run.stderr


def test_a_studio_validation_run_finds_and_lazily_loads_the_validators(tmp_path):
    """Only PXR_PLUGINPATH_NAME, no import of usdhair: the plugInfo.json declares the validators,
    UsdValidation finds them by keyword and imports usdhair to run them."""
    bad = tmp_path / "bad.usda"
    stage = Usd.Stage.CreateNew(str(bad))
    hair = UsdGeom.BasisCurves.Define(stage, "/Hair")
    hair.CreateCurveVertexCountsAttr([2])
    hair.CreatePointsAttr([(0, 0, 0), (0, 0, 1)])
    hair.GetPrim().ApplyAPI(tokens.INTERPOLATION_API)  # no hair:guides
    stage.GetRootLayer().Save()
    script = (
        "import sys\n"
        "from pxr import Usd, UsdValidation\n"
        "ctx = UsdValidation.ValidationContext(['usdhair'], True)\n"
        "errors = ctx.Validate(Usd.Stage.Open(sys.argv[1]))\n"
        "print('LOADED' if 'usdhair' in sys.modules else 'NOT LOADED')\n"
        "print(sorted({e.GetValidator().GetMetadata().name for e in errors}))\n")
    from usdhair import plugin
    env = dict(os.environ, PXR_PLUGINPATH_NAME=str(plugin.PLUGIN_DIR))
    run = subprocess.run([sys.executable, "-c", script, str(bad)], capture_output=True, text=True, env=env)
    assert run.returncode == 0, run.stderr
    assert "LOADED" in run.stdout and "usdhair:GuidesRelationship" in run.stdout, run.stdout + run.stderr
