"""The character sample (usdhair/character.py): a head that reads as one, hair that falls onto the
shoulders, and guide motion that is smooth and spreads the guides past the break distances."""

import numpy as np
import pytest

from pxr import Usd, UsdGeom
from usdhair import character as ch
from usdhair import tokens
from usdhair.kernels import connectivity, temporal


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    folder = tmp_path_factory.mktemp("character")
    shot = ch.build(folder, hairs=1500)
    return shot, Usd.Stage.Open(str(shot))


def _guides(stage):
    g = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Shot/Sim/Guides"))
    k = ch.GUIDE_CVS
    return np.stack([np.asarray(g.GetPointsAttr().Get(f)).reshape(-1, k, 3)
                     for f in range(ch.FRAMES[0], ch.FRAMES[1] + 1)])


def test_defaults_are_the_issue_s_scale():
    assert ch.HAIRS >= 50_000 and ch.HAIR_CVS >= 24


def test_prims_counts_and_cameras(built):
    _, stage = built
    for path in ("/Shot/Char/Body/Head/Face", "/Shot/Char/Body/Head/EarL", "/Shot/Char/Body/Head/EarR",
                 "/Shot/Char/Body/Head/Scalp", "/Shot/Char/Body/Neck", "/Shot/Char/Body/Shoulders"):
        assert stage.GetPrimAtPath(path).IsA(UsdGeom.Mesh), path
    for cam in ("Front", "Back", "BackLow", "BackMid", "Shoulder", "Section"):
        assert stage.GetPrimAtPath(f"/Shot/Cams/{cam}").IsA(UsdGeom.Camera)
    hair = stage.GetPrimAtPath("/Shot/Char/Body/Head/Hair")
    counts = UsdGeom.BasisCurves(hair).GetCurveVertexCountsAttr().Get()
    assert len(counts) == 1500 and set(counts) == {ch.HAIR_CVS}
    assert hair.HasAPI(tokens.INTERPOLATION_API)
    assert [str(t) for t in hair.GetRelationship(tokens.COLLIDERS).GetTargets()] == ["/Shot/Char/Body/Shoulders"]
    guides = stage.GetPrimAtPath("/Shot/Sim/Guides")
    curves = guides.GetAttribute(tokens.CLUMP_CURVES).Get()
    ids = np.asarray(guides.GetAttribute(tokens.CLUMP_ID).Get())
    assert len(curves) >= 30 and len(np.unique(ids)) == len(curves)


def test_head_reads_as_a_head():
    """Nose out in front, eye sockets in, a narrower jaw than skull, a hairline and a parting."""
    front = ch.head_surface(np.array([[0.0, -0.12, 1.0]]) / np.hypot(0.12, 1.0))
    eye_dir = ch.normalize(np.array([[0.33, 0.08, 0.94]]))
    eye = ch.head_surface(eye_dir)
    assert np.linalg.norm(front) > ch.HEAD_RADII[2] + 1.0
    assert np.linalg.norm(eye) < np.linalg.norm(eye_dir * ch.HEAD_RADII) - 0.5  # a socket below the skull
    skull = ch.head_surface(np.array([[1.0, 0.2, 0.0]]) / np.hypot(1.0, 0.2))
    jaw = ch.head_surface(np.array([[1.0, -0.8, 0.0]]) / np.hypot(1.0, 0.8))
    assert abs(jaw[0, 0]) < 0.75 * abs(skull[0, 0])
    d = ch.root_dirs(4000)
    assert (d[:, 1] > -0.6).all() and not ch.hairline(np.array([[0.0, 0.0, 1.0]]))[0]  # no hair on the face
    tips_x = ch.walk(d, 30.0, 8)[:, 3, 0]  # a few CVs out: combed away from the parting
    p = ch.head_surface(d)
    top = d[:, 1] > 0.6
    assert (tips_x[top & (p[:, 0] > ch.PART_X + 0.5)] > p[top & (p[:, 0] > ch.PART_X + 0.5), 0]).mean() > 0.9
    assert (tips_x[top & (p[:, 0] < ch.PART_X - 0.5)] < p[top & (p[:, 0] < ch.PART_X - 0.5), 0]).mean() > 0.9


def test_guides_clear_of_the_body_and_smooth(built):
    _, stage = built
    seq = _guides(stage)
    flat = seq.reshape(len(seq), -1, 3)
    for i, f in enumerate(range(ch.FRAMES[0], ch.FRAMES[1] + 1)):
        assert (ch.shoulder_distance(flat[i], float(ch.shoulder_lift(f))) > 0.3).all()
    assert temporal.pop_report(flat, flat)["pops"] == 0
    # C2 in time: sampled finer, second differences shrink as h^2 and third ones as h^3 (a kink in
    # the motion would give h, a jump in acceleration h^2).
    rest = seq[0][::6]
    groups = np.arange(len(rest)) % len(ch.OMEGA)

    def diffs(h, n):
        frames = np.arange(6.0, 46.0 + 1e-9, h)
        p = ch.guides_at(rest, groups, frames).reshape(len(frames), -1, 3)
        return np.linalg.norm(np.diff(p, n=n, axis=0), axis=2).max()

    assert diffs(0.25, 2) / diffs(0.125, 2) > 3.5
    assert diffs(0.25, 3) / diffs(0.125, 3) > 6.0
    # The head angle itself: out and back.
    f = np.linspace(ch.FRAMES[0], ch.FRAMES[1], 2000)
    a = ch.head_angle(f)
    assert abs(a[0]) < 0.5 and abs(a[-1]) < 0.5 and a.max() > 0.95 * ch.WHIP


def test_whip_spreads_guides_past_the_break_distances(built):
    """During the whip many connectivity triangles' guides part by more than the max break distance;
    at rest and once the hair has settled few do."""
    _, stage = built
    seq = _guides(stage)
    d = ch.root_dirs(ch.GUIDES)
    tri = connectivity.triangulate_roots(seq[0, :, 0], ch.scalp_uv(d))

    def parted(p):
        a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
        s = np.maximum.reduce([np.linalg.norm(a - b, axis=2), np.linalg.norm(b - c, axis=2),
                               np.linalg.norm(a - c, axis=2)])
        return (s > ch.BREAK_DISTANCE[1]).mean()

    # At rest the few long triangles (across the parting, along the hairline) are past the max
    # already: there breaking keeps the two sides apart.
    rest, whip, settled = parted(seq[0]), max(parted(seq[i]) for i in range(10, 20)), parted(seq[-1])
    assert whip > 0.3 and rest < 0.1 and settled < 0.1 and whip > 4 * rest


def _angle(a, b):
    return float(np.degrees(np.arccos(np.clip((a * b).sum(), -1.0, 1.0))))


def test_a_parting_on_top_and_no_gap_down_the_back():
    """The comb steps across x = PART_X on top of the head (the parting) but not at the back, where
    the hair on either side of that line falls the same way (a step there opens a gap down the back)."""
    def pair(x, y, z):
        d = np.array([[x - 0.03, y, z], [x + 0.03, y, z]])
        return ch.comb(d / np.linalg.norm(d, axis=1, keepdims=True))

    top = np.array([[0.2, 0.9, 0.3], [0.35, 0.9, 0.3]])
    top /= np.linalg.norm(top, axis=1, keepdims=True)
    assert (ch.head_surface(top)[:, 0] - ch.PART_X).prod() < 0  # either side of the parting
    c = ch.comb(top)
    assert _angle(c[0], c[1]) > 60.0
    x = ch.PART_X / ch.HEAD_RADII[0]
    for y, z in ((0.0, -1.0), (-0.4, -0.9), (0.4, -0.9)):
        c = pair(x, y, z)
        assert _angle(c[0], c[1]) < 8.0, (y, z)


def test_hair_drapes_over_the_shoulders_not_out_along_them():
    """Hair that reaches the shoulders slides off them forward or backward: almost no hair runs out
    sideways along their top, beyond the head's sides (the strands that stuck out at the ears)."""
    d = ch.root_dirs(6000)
    hair = ch.walk(d, ch.HAIR_LENGTH * (0.8 + 0.2 * ch._smooth_step(-d[:, 2] / 0.4)), 24)
    low = hair[..., 1] < ch.SHOULDERS[1] + ch.SHOULDERS[0] + 1.0
    assert (low & (np.abs(hair[..., 0]) > 11.0)).any(axis=1).mean() < 0.002
    assert np.abs(hair[..., 0]).max() < 16.0


def test_strands_are_thin_and_taper(built):
    """Widths per CV (a constant width is misread by Blender 5.0's USD importer): thin, thinner at
    the tip than at the root, varying from strand to strand."""
    _, stage = built
    hair = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Shot/Char/Body/Head/Hair"))
    w = np.asarray(hair.GetWidthsAttr().Get()).reshape(-1, ch.HAIR_CVS)
    assert hair.GetWidthsInterpolation() == UsdGeom.Tokens.vertex and len(w) == 1500
    assert w.max() < 0.02 and (w[:, -1] < 0.7 * w[:, 0]).all()
    assert w[:, 0].std() > 0.05 * w[:, 0].mean()


def test_the_face_is_clear_of_hair():
    """The front hairline is combed back over the head: no hair runs down in front of the face (below
    the brow, within the face's width), over the cheek on the three-quarter camera's side, or out
    at the ears (the veil and the strands sticking out of the earlier groom)."""
    d = ch.root_dirs(6000)
    hair = ch.walk(d, ch.HAIR_LENGTH * (0.8 + 0.2 * ch._smooth_step(-d[:, 2] / 0.4)), 24)
    x, y, z = hair[..., 0], hair[..., 1], hair[..., 2]
    face = ((z > 4.0) & (y < 2.0) & (y > -14.0) & (np.abs(x) < 6.5)).any(axis=1)
    cheek = ((x > 4.0) & (z > 0.0) & (y < 1.0) & (y > -12.0)).any(axis=1)
    ears = ((np.abs(x) > 8.8) & (y > -6.0) & (y < 3.0) & (z > -3.0) & (z < 2.0)).any(axis=1)
    assert face.mean() < 0.002 and cheek.mean() < 0.01 and ears.mean() < 0.002


def test_the_hanging_hair_parts_along_the_strips():
    """Guides of one scalp strip share a follow-through spring, so in the whip the hanging hair parts
    where strips meet: triangles whose guides span two strips part past the max break distance far
    more often than triangles inside one strip, and both close again once the hair has settled."""
    d = ch.root_dirs(ch.GUIDES)
    rest = ch.walk(d, ch.HAIR_LENGTH * (0.8 + 0.2 * ch._smooth_step(-d[:, 2] / 0.4)), ch.GUIDE_CVS)
    groups = ch.spring_groups(d)
    tri = connectivity.triangulate_roots(rest[:, 0], ch.scalp_uv(d))
    across = groups[tri].min(axis=1) != groups[tri].max(axis=1)
    lower = (rest[tri[:, 0]][:, :, 1] < ch.SHOULDERS[1] + ch.SHOULDERS[0]) & (rest[tri[:, 0]][:, :, 2] < -8.0)

    def parted(p):
        a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
        s = np.maximum.reduce([np.linalg.norm(a - b, axis=2), np.linalg.norm(b - c, axis=2),
                               np.linalg.norm(a - c, axis=2)])
        return s > ch.BREAK_DISTANCE[1]

    whip, settled = (parted(p) for p in ch.guides_at(rest, groups, [14.0, 48.0]))
    assert across.any() and (~across).any()
    assert whip[across[:, None] & lower].mean() > 0.4 > 0.1 > whip[~across[:, None] & lower].mean()
    assert settled[lower].mean() < 0.05


def test_the_clump_pull_does_not_pop_in_the_shrug(tmp_path):
    """Clumps on against clumps off, every render CV of a lighter build over the shrug (frames
    30-46, the shoulders rising into the hair and back): no pop. The pops came from the groom:
    render hairs lying further out than their guides fell in front of the ear onto the shoulders'
    end, 8 cm from their guides, where the shrug put their tips on the shoulders' axis and the
    small change the pull makes flipped the collision's way out (27 pops on 10 CVs here before)."""
    from usdhair import preview

    shot = str(ch.build(tmp_path, hairs=3000))
    hair = "/Shot/Char/Body/Head/Hair"
    on = preview.Source(preview.open_stage(shot), compute=True)
    off = preview.Source(preview.controls_off(shot, "clumps"), compute=True)
    guides = UsdGeom.PointBased(on.stage.GetPrimAtPath("/Shot/Sim/Guides")).GetPointsAttr()
    frames = range(30, 47)
    seq = np.array([on.computed(float(f))[hair][0] for f in frames])
    ref = np.array([off.computed(float(f))[hair][0] for f in frames])
    assert not np.allclose(seq, ref)  # the clumps pull
    report = temporal.pop_report(seq, np.array([guides.Get(f) for f in frames]), ref)
    assert report["pops"] == 0, report


def test_no_clump_pulls_a_guide_across_the_head(built):
    """At the front, either side of the middle, the hair of one clump runs back over both sides of
    the head: the pull fades on guide CVs far from their clump curve, so no clump drags a guide
    (and the render hairs around it) across the crown (the wisp arching out of the sheet)."""
    _, stage = built
    guides = stage.GetPrimAtPath("/Shot/Sim/Guides")
    rest = _guides(stage)[0]
    ids = np.asarray(guides.GetAttribute(tokens.CLUMP_ID).Get())
    curves = np.asarray(guides.GetAttribute(tokens.CLUMP_CURVES).Get())
    value = np.asarray(guides.GetAttribute(tokens.CLUMP_VALUE).Get()).reshape(rest.shape[:2])
    u = np.linspace(0.0, 1.0, rest.shape[1])
    apart = np.linalg.norm(rest - rest[curves[ids]], axis=2)
    assert apart.max() > 12.0  # such clumps exist
    moved = value * u ** ch.CLUMP_FALLOFF * apart
    assert moved.max() < 4.0 and (moved > 1.0).any()
