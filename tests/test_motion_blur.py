"""Motion blur (DESIGN.md "Motion blur"): subframe samples over a shutter and velocities, the same
from a single layer, from stitched chunks and from a chunked resolve; check's findings; refusals."""

import json
from fractions import Fraction

import numpy as np
import pytest

from conftest import Groom, Snapshot, assert_refused, edit, run_cli, wave, write_stage
from pxr import Sdf, Usd, UsdGeom, Vt
import usdhair
from usdhair import cli, validation
from usdhair.motion import Motion
from usdhair.resolver import PrimResolver

HAIR = "/World/Groom/Hair"
TCPS = 30.0
SIM = range(0, 10)  # the guides' samples: a frame of handles around the resolved frames 1-8


def sway(f):
    return 0.4 * np.sin(0.9 * f)


def shot_of(path, groom, frames, tcps=TCPS):
    write_stage(path, groom, frames=frames)

    def meta(stage):
        stage.SetTimeCodesPerSecond(tcps)
        stage.SetFramesPerSecond(tcps)
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(8)
    edit(path, meta)
    return path


def swaying_shot(path, collider=False):
    """Guides swaying (a smooth non-rigid bend, not linear in time), animated break distances and, with
    collider, a box moving into the hair: every input the resolver reads per time is animated."""
    g = Groom(hairs=16)
    shot_of(path, g, {f: wave(g.guides, amount=sway(f), seed=1).reshape(-1, 3) for f in SIM})

    def animate(stage):
        hair = stage.GetPrimAtPath(HAIR)
        lo = hair.CreateAttribute(usdhair.tokens.BREAK_MIN, Sdf.ValueTypeNames.Float)
        hi = hair.CreateAttribute(usdhair.tokens.BREAK_MAX, Sdf.ValueTypeNames.Float)
        for f in SIM:
            lo.Set(0.3 + 0.05 * f, f)
            hi.Set(0.8 + 0.1 * f, f)
        if not collider:
            return
        box = UsdGeom.Mesh.Define(stage, "/World/Body/Box")
        box.CreateFaceVertexCountsAttr([4] * 6)
        box.CreateFaceVertexIndicesAttr([0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3])
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
        for f in SIM:
            box.GetPointsAttr().Set([tuple(c) for c in corners * [1.5, 1.5, 0.6] + [1.0 + 0.1 * f, 1.0, 1.8]], f)
        hair.CreateRelationship(usdhair.tokens.COLLIDERS).SetTargets(["/World/Body"])
    edit(path, animate)
    return path


@pytest.fixture(scope="module")
def swaying(tmp_path_factory):
    """(shot, its single layer with --shutter=-0.25,0.25 --velocities over frames 1-8)."""
    folder = tmp_path_factory.mktemp("sway")
    path = swaying_shot(folder / "shot.usda")
    usdhair.resolve(path, folder / "single.usdc", shutter=(-0.25, 0.25), velocities=True)
    return path, folder / "single.usdc"


def samples(path, name="points", prim=HAIR):
    """{time: (P, 3) float32} of one attribute of an output layer."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    attr = Sdf.Path(prim).AppendProperty(name)
    return {t: np.asarray(layer.QueryTimeSample(attr, t)) for t in layer.ListTimeSamplesForPath(attr)}


# ---- sample times --------------------------------------------------------------------------------

def test_sample_times_are_the_frame_and_n_evenly_spaced_over_the_shutter():
    assert Motion.of((-0.25, 0.25)).times([1, 2]) == [0.75, 1, 1.25, 1.75, 2, 2.25]
    assert Motion.of((0.0, 0.5), 3).times([4]) == [4, 4.25, 4.5]
    third = Fraction(1, 3)
    assert Motion.of((-0.5, 0.5), 4).times([1]) == [0.5, 1 - third / 2, 1, 1 + third / 2, 1.5]
    assert Motion.of((-0.5, 0.5)).times([1, 2]) == [0.5, 1, 1.5, 2, 2.5]  # 1.5 is frame 1's and frame 2's: once
    # the velocities' step: the smallest gap between written times, across frames too
    assert [Motion.of(s, n, True).step for s, n in ((None, None), ((-0.25, 0.25), 2), ((0.0, 0.5), 2),
                                                    ((-0.5, 0.0), 3), ((-0.4, 0.4), 2))] == pytest.approx(
        [1, 0.25, 0.5, 0.25, 0.2], abs=1e-15)


def test_resolve_writes_points_extent_and_velocities_at_every_sample_time(tmp_path):
    g = Groom(hairs=8)
    shot = shot_of(tmp_path / "shot.usda", g, {f: wave(g.guides, amount=sway(f)).reshape(-1, 3) for f in SIM})
    out = tmp_path / "hair.usdc"
    report = usdhair.resolve(shot, out, frames=(2, 4), shutter=(-0.3, 0.2), motion_samples=3, velocities=True)
    times = [1.7, 1.95, 2, 2.2, 2.7, 2.95, 3, 3.2, 3.7, 3.95, 4, 4.2]
    assert report.frames == [2, 3, 4] and report.samples == len(times)
    for name in ("points", "extent", "velocities"):
        assert list(samples(out, name)) == pytest.approx(times, abs=1e-12), name
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert (layer.startTimeCode, layer.endTimeCode) == (2, 4)  # the frame range, as without a shutter
    data = dict(layer.customLayerData["usdhair"])
    assert (list(data["shutter"]), data["motionSamples"], data["velocities"]) == ([-0.3, 0.2], 3, True)
    plain = tmp_path / "plain.usdc"
    usdhair.resolve(shot, plain, frames=(2, 4))
    plain_data = dict(Sdf.Layer.OpenAsAnonymous(str(plain)).customLayerData.get("usdhair", {}))
    assert list(samples(plain)) == [2, 3, 4] and not {"shutter", "motionSamples", "velocities"} & set(plain_data)
    assert all(np.array_equal(samples(out)[f], samples(plain)[f]) for f in (2, 3, 4))  # the frames are unchanged


def test_a_subframe_sample_equals_the_resolver_at_that_time_code(tmp_path):
    shot = swaying_shot(tmp_path / "shot.usda", collider=True)
    report = usdhair.resolve(shot, tmp_path / "hair.usdc", frames=(3, 4), shutter=(-0.3, 0.25), motion_samples=3)
    written = samples(report.output)
    stage = Usd.Stage.Open(str(shot))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))  # a fresh resolver, asked at each time alone
    for t in (2.7, 3.25, 3.975, 4.25):
        assert np.array_equal(written[t], r.points(t)), t
    assert {c["frame"] for c in report.collisions} == set(written) and max(c["before"] for c in report.collisions) > 0
    # and it is computed there, not interpolated between the frames
    lerp = 0.75 * written[3].astype(np.float64) + 0.25 * written[4]
    assert np.abs(written[3.25] - lerp).max() > 1e-3


# ---- velocities ----------------------------------------------------------------------------------

@pytest.mark.parametrize("shutter", [None, (-0.25, 0.25), (0.0, 0.5)])
def test_velocities_of_a_rigid_translation_are_its_speed_per_second(tmp_path, shutter):
    g = Groom(hairs=10)
    v = np.array([0.3, -0.1, 0.05])  # stage units per frame
    shot = shot_of(tmp_path / "shot.usda", g, {f: g.guide_rest + f * v for f in SIM})
    out = tmp_path / "hair.usdc"
    usdhair.resolve(shot, out, frames=(1, 8), shutter=shutter, velocities=True)
    velocities = samples(out, "velocities")
    assert len(velocities) == len(samples(out)) >= 8
    for t, vel in velocities.items():
        assert np.allclose(vel, v * TCPS, rtol=0, atol=1e-3), t


def test_velocities_of_a_sway_are_the_central_difference_of_the_resolved_points(swaying):
    shot, single = swaying
    velocities, written = samples(single, "velocities"), samples(single)
    assert sorted(velocities) == sorted(written)
    stage = Usd.Stage.Open(str(shot))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    h = 0.25  # the documented step for --shutter=-0.25,0.25
    moving = 0
    for t in (0.75, 1.0, 5.25, 8.25):  # both sides of the range's ends need points beyond it
        expected = (r.points(t + h).astype(np.float64) - r.points(t - h)) / (2 * h) * TCPS
        assert np.allclose(velocities[t], expected, rtol=1e-5, atol=1e-3), t
        moving += np.abs(expected).max() > 1.0
    assert moving == 4


def test_velocities_reuse_the_computed_points(tmp_path, monkeypatch):
    g = Groom(hairs=6)
    shot = shot_of(tmp_path / "shot.usda", g, {f: wave(g.guides, amount=sway(f)).reshape(-1, 3) for f in SIM})
    calls = []
    points = PrimResolver.points
    monkeypatch.setattr(PrimResolver, "points", lambda self, t, out=None: calls.append(t) or points(self, t, out))
    usdhair.resolve(shot, tmp_path / "blur.usdc", frames=(1, 8), shutter=(-0.25, 0.25))
    blur = len(calls)
    calls.clear()
    usdhair.resolve(shot, tmp_path / "vel.usdc", frames=(1, 8), shutter=(-0.25, 0.25), velocities=True)
    assert blur == 24 and len(calls) == len(set(calls)) == 24 + 9  # f-0.5 is f-1+0.5: 9 more, not 24 more


# ---- chunks --------------------------------------------------------------------------------------

def assert_same_as_single(output, single, shot):
    """Composed over the shot: points, extent and velocities bit for bit at every written time and between."""
    stages = [validation.open_for_check(p, shot) for p in (output, single)]
    a, b = (stage.GetPrimAtPath(HAIR) for stage in stages)
    times = sorted(samples(single))
    between = [(x + y) / 2 for x, y in zip(times, times[1:])]
    for t in times + between:
        for name in ("points", "extent", "velocities"):
            x, y = a.GetAttribute(name).Get(t), b.GetAttribute(name).Get(t)
            assert x is not None and np.array_equal(np.asarray(x), np.asarray(y)), (name, t)


def test_stitched_chunks_equal_the_single_layer_at_their_edges(tmp_path, swaying, capsys):
    shot, single = swaying
    chunks = []
    for a, b in ((1, 3), (4, 4), (5, 8)):
        chunks.append(tmp_path / f"c{a}.usdc")
        usdhair.resolve(shot, chunks[-1], frames=(a, b), shutter=(-0.25, 0.25), velocities=True)
    out = tmp_path / "hair.usda"
    assert cli.main(["stitch", str(out), *map(str, chunks), "--quiet"]) == 0
    assert_same_as_single(out, single, shot)
    assert cli.main(["check", str(out), "--shot", str(shot), "--strict", "--usdhair-only"]) == 0
    capsys.readouterr()


def test_chunked_resolve_on_two_workers_equals_the_single_layer(tmp_path, swaying, capsys):
    shot, single = swaying
    out = tmp_path / "hair.usda"
    assert cli.main(["resolve", str(shot), "-o", str(out), "--chunk-size", "3", "--workers", "2",
                     "--shutter=-0.25,0.25", "--velocities", "--quiet"]) == 0
    assert_same_as_single(out, single, shot)


def test_plan_carries_the_motion_options(tmp_path, swaying, capsys):
    shot, _ = swaying
    assert cli.main(["plan", str(shot), "-o", str(tmp_path / "hair.usda"), "--chunk-size", "4", "--format", "json",
                     "--shutter=-0.3,0.2", "--motion-samples", "3", "--velocities"]) == 0
    planned = json.loads(capsys.readouterr().out)
    for c in planned["chunks"]:
        argv = c["argv"][c["argv"].index("resolve") + 1:]
        assert cli._motion(cli._parser().parse_args(["resolve", *argv])) == {
            "shutter": (-0.3, 0.2), "motion_samples": 3, "velocities": True}


OTHERS = {"another shutter": {"shutter": (-0.2, 0.25), "velocities": True},
          "no velocities": {"shutter": (-0.25, 0.25)},
          "other samples": {"shutter": (-0.25, 0.25), "motion_samples": 3, "velocities": True},
          "no motion blur": {}}


@pytest.fixture(scope="module")
def mixed_chunks(tmp_path_factory, swaying):
    """Frames 1-4 with --shutter=-0.25,0.25 --velocities, and frames 5-8 with each of OTHERS."""
    shot, _ = swaying
    folder = tmp_path_factory.mktemp("mixed")
    first = folder / "c1.usdc"
    usdhair.resolve(shot, first, frames=(1, 4), shutter=(-0.25, 0.25), velocities=True)
    seconds = {}
    for name, kw in OTHERS.items():
        seconds[name] = folder / f"c5 {name}.usdc"
        usdhair.resolve(shot, seconds[name], frames=(5, 8), **kw)
    return first, seconds


@pytest.mark.parametrize("other", list(OTHERS))
def test_stitch_refuses_chunks_with_other_motion_settings(tmp_path, mixed_chunks, other):
    first, seconds = mixed_chunks
    out = tmp_path / "hair.usda"
    out.write_bytes(b"previous")
    snap = Snapshot(tmp_path, first.parent)
    assert_refused(run_cli("stitch", out, first, seconds[other]), snap, seconds[other], first, "--shutter")


# ---- check ---------------------------------------------------------------------------------------

def findings(output, shot):
    return validation.check(validation.open_for_check(output, shot), stock=False)


def test_check_validates_velocities(tmp_path, swaying):
    shot, single = swaying
    assert [f for f in findings(single, shot) if f.severity != "info"] == []
    for case in ("count", "nan", "missing"):
        bad = tmp_path / f"{case}.usda"
        layer = Sdf.Layer.OpenAsAnonymous(str(single))
        path = Sdf.Path(HAIR).AppendProperty("velocities")
        if case == "missing":
            layer.EraseTimeSample(path, 4.25)
        else:
            value = np.asarray(layer.QueryTimeSample(path, 4.25)).copy()
            value = value[:-1] if case == "count" else np.where(np.arange(len(value))[:, None] == 3, np.nan, value)
            layer.SetTimeSample(path, 4.25, Vt.Vec3fArray.FromNumpy(value.astype(np.float32)))
        layer.Export(str(bad))
        errors = [f.message for f in findings(bad, shot) if f.severity == "error"]
        assert len(errors) == 1 and "velocities" in errors[0] and "4.25" in errors[0], (case, errors)


def test_check_reports_a_camera_shutter_wider_than_the_samples(tmp_path, swaying):
    shot, single = swaying
    plain = tmp_path / "plain.usdc"
    usdhair.resolve(shot, plain)
    camera_shot = tmp_path / "camera.usda"
    layer = Sdf.Layer.CreateNew(str(camera_shot))
    layer.subLayerPaths.append(str(shot))
    layer.timeCodesPerSecond = layer.framesPerSecond = TCPS
    layer.Save()

    def camera(opens, closes):
        def author(stage):
            cam = UsdGeom.Camera.Define(stage, "/World/Cam")
            cam.CreateShutterOpenAttr(opens)
            cam.CreateShutterCloseAttr(closes)
        edit(camera_shot, author)

    def about_camera(output):
        return [(f.severity, f.message) for f in findings(output, camera_shot) if "/World/Cam" in f.message]

    camera(-0.25, 0.25)
    assert about_camera(single) == []
    [(severity, message)] = about_camera(plain)
    assert severity == "warning" and "--shutter=-0.25,0.25" in message
    camera(-0.5, 0.25)
    [(severity, message)] = about_camera(single)
    assert severity == "info" and "velocities" in message and "--shutter=-0.5,0.25" in message


# ---- refusals ------------------------------------------------------------------------------------

@pytest.mark.parametrize("args, needle", [
    (["--shutter=0.25,-0.25"], "opens after it closes"),
    (["--shutter=-1,0.25"], "less than a frame"),
    (["--shutter=-0.25,1.5"], "less than a frame"),
    (["--shutter=0.1,0.3"], "the frame itself"),
    (["--shutter=-0.25,0.25", "--motion-samples", "1"], "--motion-samples 1"),
    (["--motion-samples", "3"], "needs --shutter"),
    (["--shutter=a,0.25"], "not two numbers"),
    (["--shutter=nan,0.25"], "not two numbers"),
    (["--shutter=-0.25"], "not two numbers"),
    (["--shutter=-0.25,0.25", "--motion-samples", "two"], "not a whole number"),
])
def test_bad_motion_settings_are_refused_before_anything_is_written(tmp_path, args, needle):
    g = Groom(hairs=4)
    shot = shot_of(tmp_path / "shot.usda", g, {f: g.guide_rest for f in SIM})
    (tmp_path / "hair.usdc").write_bytes(b"previous output")
    snap = Snapshot(tmp_path)
    done = run_cli("resolve", shot, "-o", tmp_path / "hair.usdc", *args)
    assert_refused(done, snap, needle)


@pytest.mark.parametrize("command", ["plan", "resolve"])
def test_plan_and_chunked_resolve_refuse_them_too(tmp_path, command):
    g = Groom(hairs=4)
    shot = shot_of(tmp_path / "shot.usda", g, {f: g.guide_rest for f in SIM})
    snap = Snapshot(tmp_path)
    assert_refused(run_cli(command, shot, "-o", tmp_path / "hair.usda", "--chunk-size", "2", "--shutter=0.2,0.1"),
                   snap, "opens after it closes")


def test_a_shutter_longer_than_a_frame_is_refused_in_chunks_only(tmp_path):
    g = Groom(hairs=4)
    shot = shot_of(tmp_path / "shot.usda", g, {f: wave(g.guides, amount=sway(f)).reshape(-1, 3) for f in SIM})
    snap = Snapshot(tmp_path)
    assert_refused(run_cli("resolve", shot, "-o", tmp_path / "hair.usda", "--chunk-size", "2", "--shutter=-0.6,0.6"),
                   snap, "more than one")
    report = usdhair.resolve(shot, tmp_path / "one.usdc", frames=(1, 2), shutter=(-0.6, 0.6))
    assert list(samples(report.output)) == pytest.approx([0.4, 1, 1.4, 1.6, 2, 2.6])
