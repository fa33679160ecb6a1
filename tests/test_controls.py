"""Dynamic interpolation controls: clump curves, manual weights, break distances, and their composition."""

import numpy as np
import pytest

from conftest import Groom, edit, read_output, write_stage
from pxr import Sdf, Usd, UsdGeom, Vt
import usdhair
from usdhair import tokens
from usdhair.kernels import weights
from usdhair.kernels.interpolation import Transfer
from usdhair.resolver import PrimResolver

HAIR = "/World/Groom/Hair"
GUIDES = "/World/Sim/Guides"


def set_attr(stage, path, name, type_, value, time=None, interpolation=None):
    prim = stage.GetPrimAtPath(path)
    if name.startswith("primvars:"):
        pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar(name.removeprefix("primvars:"), type_, interpolation or "constant")
        attr = pv.GetAttr()
    else:
        attr = prim.CreateAttribute(name, type_)
    attr.Set(value) if time is None else attr.Set(value, time)


def clumped_shot(tmp_path, g, value, falloff, frames=None, curves=(7,), ids=None, name="shot.usda"):
    path = write_stage(tmp_path / name, g, frames=frames,
                       clump_id=ids if ids is not None else np.zeros(len(g.guides), int))

    def author(stage):
        set_attr(stage, GUIDES, tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray, Vt.IntArray(list(curves)))
        set_attr(stage, GUIDES, tokens.CLUMP_VALUE, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([value]))
        set_attr(stage, GUIDES, tokens.CLUMP_FALLOFF, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([falloff]))
    edit(path, author)
    return path


def resolver(path):
    stage = Usd.Stage.Open(str(path))
    return stage, PrimResolver(stage.GetPrimAtPath(HAIR))


# --- art-directed clumping ----------------------------------------------------------------

def test_value_one_falloff_zero_puts_each_guide_onto_its_clump_curve(tmp_path):
    g = Groom()
    ids = (g.guide_roots[:, 0] > 1.5).astype(int)  # two clumps, clump curves 5 (id 0) and 12 (id 1)
    path = clumped_shot(tmp_path, g, 1.0, 0.0, curves=(5, 12), ids=ids)
    _, r = resolver(path)
    pts = r.guide_points(1).reshape(len(g.guides), -1, 3)
    for curve, clump in ((5, 0), (12, 1)):
        np.testing.assert_allclose(pts[ids == clump], np.broadcast_to(g.guides[curve], pts[ids == clump].shape),
                                   atol=1e-6)


def test_value_zero_changes_nothing(tmp_path):
    g = Groom()
    frames = {1: g.guide_rest, 2: (g.guides + [0.3, 0.0, 0.0] * np.linspace(0, 1, 10)[None, :, None]).reshape(-1, 3)}
    usdhair.resolve(clumped_shot(tmp_path, g, 0.0, 1.0, frames=frames), tmp_path / "a.usdc")
    usdhair.resolve(write_stage(tmp_path / "plain.usda", g, frames=frames,
                                clump_id=np.zeros(len(g.guides), int)), tmp_path / "b.usdc")
    a, b = read_output(tmp_path / "a.usdc"), read_output(tmp_path / "b.usdc")
    for f in (1, 2):
        np.testing.assert_array_equal(a[f], b[f])


def test_tip_spread_shrinks_monotonically_with_clump_value(tmp_path):
    g = Groom(hairs=80)
    spreads = []
    for i, value in enumerate((0.0, 0.25, 0.5, 0.75, 1.0)):
        path = clumped_shot(tmp_path, g, value, 1.0, name=f"shot{i}.usda")
        usdhair.resolve(path, tmp_path / f"out{i}.usdc")
        tips = read_output(tmp_path / f"out{i}.usdc")[1].reshape(len(g.counts), -1, 3)[:, -1]
        spreads.append(np.linalg.norm(tips - tips.mean(axis=0), axis=1).mean())
    assert all(a > b for a, b in zip(spreads, spreads[1:])), spreads
    # Roots stay put with a positive falloff, and clumps show even at rest (the pull is not baked into rest).
    out = read_output(tmp_path / "out4.usdc")[1].reshape(len(g.counts), -1, 3)
    np.testing.assert_allclose(out[:, 0], g.rest.reshape(len(g.counts), -1, 3)[:, 0], atol=1e-4)
    assert spreads[-1] < 0.5 * spreads[0]


def test_pull_follows_the_clump_curve_every_frame(tmp_path):
    g = Groom()
    moved = g.guides.copy()
    moved[7, 1:] += [0.0, 2.0, 0.0]  # only the clump curve moves
    path = clumped_shot(tmp_path, g, 1.0, 0.0, frames={1: g.guide_rest, 2: moved.reshape(-1, 3)})
    _, r = resolver(path)
    for f, curve in ((1, g.guides[7]), (2, moved[7])):
        np.testing.assert_allclose(r.guide_points(f).reshape(len(g.guides), -1, 3), np.broadcast_to(curve, g.guides.shape),
                                   atol=1e-6)


@pytest.mark.parametrize("curves, ids, needle", [
    ((99,), None, "index 99 is not a guide"),
    ((3,), np.r_[np.zeros(19, int), 1], "which no other guide shares"),
    ((3, 3), None, "twice"),
])
def test_bad_clump_curves_are_clear_errors(tmp_path, curves, ids, needle):
    g = Groom()
    if ids is not None:  # guide 3 alone in clump 1
        ids = np.zeros(len(g.guides), int)
        ids[3] = 1
    path = clumped_shot(tmp_path, g, 1.0, 1.0, curves=curves, ids=ids)
    with pytest.raises(usdhair.UsdHairError, match=needle) as err:
        usdhair.resolve(path, tmp_path / "out.usdc")
    assert f"{GUIDES}.{tokens.CLUMP_CURVES}" in str(err.value)


# --- manual weights --------------------------------------------------------------------------

def connected_shot(tmp_path, g, frames=None, name="shot.usda"):
    """A shot with the computed connectivity authored, so manual weights can address its triangles."""
    path = write_stage(tmp_path / name, g, frames=frames)

    def author(stage):
        mesh = UsdGeom.Mesh.Define(stage, GUIDES + "/Connectivity")
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(g.triangles)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in g.triangles.ravel()]))
        stage.GetPrimAtPath(GUIDES).CreateRelationship(tokens.CONNECTIVITY).SetTargets([mesh.GetPath()])
    edit(path, author)
    return path


def test_manual_weight_100_makes_a_triangles_hairs_follow_that_guide(tmp_path):
    g = Groom(hairs=120)
    K = g.guides.shape[1]
    moved = (g.guides + 0.8 * np.linspace(0, 1, K)[None, :, None] ** 2 *
             np.random.default_rng(1).normal(size=(len(g.guides), 1, 3))).reshape(-1, 3)
    tri_of_hair = np.array([np.flatnonzero((np.sort(g.triangles, 1) == np.sort(h)).all(1))[0] for h in g.hair_guides])
    target = np.bincount(tri_of_hair).argmax()  # the triangle with the most hairs
    w = np.ones((len(g.triangles), K, 3), np.float32)
    w[target] = (1.0, 0.0, 0.0)
    path = connected_shot(tmp_path, g, frames={1: g.guide_rest, 2: moved})
    edit(path, lambda s: set_attr(s, GUIDES, tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array,
                                  Vt.Vec3fArray.FromNumpy(w.reshape(-1, 3))))
    usdhair.resolve(path, tmp_path / "out.usdc")
    out = read_output(tmp_path / "out.usdc")[2]
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.triangles[tri_of_hair])
    alone = np.zeros((3, len(g.rest)), np.float32)
    alone[0] = 1.0  # slot 0 is the triangle's first vertex
    in_target = np.repeat(tri_of_hair == target, g.counts)
    assert in_target.sum() >= 3 * K
    np.testing.assert_allclose(out[in_target], t.points(moved, alone)[in_target], atol=1e-5)
    # Elsewhere the all-ones weights change nothing.
    bary = weights.per_cv(g.bary, g.counts)
    np.testing.assert_allclose(out[~in_target], t.points(moved, bary)[~in_target], atol=1e-5)


def test_manual_weights_may_be_time_sampled(tmp_path):
    g = Groom(hairs=40)
    K = g.guides.shape[1]
    path = connected_shot(tmp_path, g)
    ones = np.ones((len(g.triangles) * K, 3), np.float32)
    first = ones.copy()
    first[:, 1:] = 0.0

    def author(stage):
        for f, w in ((1, ones), (2, first)):
            set_attr(stage, GUIDES, tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array, Vt.Vec3fArray.FromNumpy(w), time=f)
    moved = (g.guides + [0.5, 0.2, 0.0] * np.linspace(0, 1, K)[None, :, None] ** 2).reshape(-1, 3)
    edit(path, lambda s: (author(s), s.GetPrimAtPath(GUIDES).GetAttribute("points").Set(
        Vt.Vec3fArray.FromNumpy(moved.astype(np.float32)), 2)))
    _, r = resolver(path)
    w1 = r.frame_weights(1, r.transfer.table(r.guide_points(1)))
    w2 = r.frame_weights(2, r.transfer.table(r.guide_points(2)))
    np.testing.assert_allclose(w1, r.bary, atol=1e-6)
    expected = np.where(r.bary[0] > 0, 0.0, 1.0)  # slot 0 alone, or the dominant guide where slot 0 has no weight
    np.testing.assert_allclose(w2[0], np.where(r.bary[0] > 0, 1.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(w2.sum(axis=0), 1.0, atol=1e-6)
    assert expected.sum() == 0 or (w2[:, expected == 1].max(axis=0) == 1.0).all()


@pytest.mark.parametrize("case", ["wrong length", "no connectivity", "negative"])
def test_bad_manual_weights_are_clear_errors(tmp_path, case):
    g = Groom(hairs=10)
    K = g.guides.shape[1]
    n = len(g.triangles) * K - (1 if case == "wrong length" else 0)
    w = np.ones((n, 3), np.float32)
    if case == "negative":
        w[4, 1] = -1.0
    path = write_stage(tmp_path / "shot.usda", g) if case == "no connectivity" else connected_shot(tmp_path, g)
    edit(path, lambda s: set_attr(s, GUIDES, tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array, Vt.Vec3fArray.FromNumpy(w)))
    with pytest.raises(usdhair.UsdHairError, match=f"{GUIDES}.{tokens.WEIGHTS}"):
        usdhair.resolve(path, tmp_path / "out.usdc")


# --- distance-based dynamic clumping -------------------------------------------------------------

def spread_guides(g, a):
    """Guides spreading apart toward their tips: xy scaled about the patch centre by (1 + a u)."""
    K = g.guides.shape[1]
    u = np.linspace(0.0, 1.0, K)[None, :, None]
    centre = g.guide_roots.mean(axis=0) * [1, 1, 0]
    out = g.guides.copy()
    out[..., :2] = ((g.guides - centre) * (1.0 + a * u) + centre)[..., :2]
    return out


def break_shot(tmp_path, g, frames, lo, hi, name="shot.usda"):
    path = write_stage(tmp_path / name, g, frames={f: p.reshape(-1, 3) for f, p in frames.items()})

    def author(stage):
        set_attr(stage, HAIR, tokens.BREAK_MIN, Sdf.ValueTypeNames.Float, lo)
        set_attr(stage, HAIR, tokens.BREAK_MAX, Sdf.ValueTypeNames.Float, hi)
    edit(path, author)
    return path


def blend_of(out, x_bary, x_dom):
    """Per CV, where out lies between the interpolated and the fully clumped result (0..1)."""
    d = x_dom - x_bary
    return (((out - x_bary) * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-30)), np.linalg.norm(d, axis=1)


def test_break_distances_clump_spread_guides_and_heal(tmp_path):
    g = Groom(guide_cvs=16, hair_cvs=16, hairs=150, curl=0.0)
    g.guides[..., 0] = g.guide_roots[:, None, 0]  # straight guides
    K = 16
    apart = spread_guides(g, 3.0)
    path = break_shot(tmp_path, g, {1: g.guides, 2: apart, 3: g.guides}, lo=2.0, hi=3.0)
    usdhair.resolve(path, tmp_path / "out.usdc")
    out = read_output(tmp_path / "out.usdc")
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    dom = np.repeat(weights.dominant_slot(g.bary), g.counts)
    bary = weights.per_cv(g.bary, g.counts)
    x_bary = t.points(apart.reshape(-1, 3), bary)
    x_dom = t.points(apart.reshape(-1, 3), weights.combine(bary, weights.onehot(dom), blend=np.ones(len(g.rest), np.float32)))
    # The spread at each render CV, from the triangle's roots: guides scale by (1 + 3u) about the centre.
    roots = g.guide_roots[g.hair_guides]
    s0 = np.max([np.linalg.norm(roots[:, i] - roots[:, j], axis=1) for i, j in ((0, 1), (1, 2), (0, 2))], axis=0)
    u = np.tile(np.linspace(0, 1, K), len(g.counts))
    spread = np.repeat(s0, K) * (1.0 + 3.0 * u)
    beta, gap = blend_of(out[2], x_bary, x_dom)
    np.testing.assert_allclose(out[2][spread > 3.0], x_dom[spread > 3.0], atol=1e-4)
    np.testing.assert_allclose(out[2][spread < 2.0], x_bary[spread < 2.0], atol=1e-4)
    between = (spread > 2.05) & (spread < 2.95) & (gap > 1e-2)
    assert between.sum() > 100
    assert ((beta[between] > 0.0) & (beta[between] < 1.0)).all()
    # On the segment from interpolated to clumped, and monotonic in distance along every hair.
    np.testing.assert_allclose(out[2][between], (x_bary + beta[:, None] * (x_dom - x_bary))[between], atol=1e-4)
    b = np.where(gap > 1e-2, beta, np.nan).reshape(-1, K)
    steps = np.diff(b, axis=1)
    assert (steps[np.isfinite(steps)] > -1e-3).all()
    # Per CV: a hair is interpolated at its root and clumped at its tip.
    hairs = out[2].reshape(-1, K, 3)
    assert (spread.reshape(-1, K)[:, 0] < 2.0).all()
    assert ((spread.reshape(-1, K)[:, -1] > 3.0)).mean() > 0.5 and hairs.shape[0] == len(g.counts)
    # Frame 3: the guides came back together, so interpolation is back on: the rest pose.
    np.testing.assert_allclose(out[3], g.rest, atol=1e-4)


@pytest.mark.parametrize("lo, hi, needle", [(2.0, 1.0, tokens.BREAK_MIN), (-1.0, 1.0, tokens.BREAK_MIN),
                                            (0.0, -0.5, tokens.BREAK_MAX)])
def test_bad_break_distances_are_clear_errors(tmp_path, lo, hi, needle):
    g = Groom(hairs=10)
    path = break_shot(tmp_path, g, {1: g.guides, 2: g.guides}, lo, hi)
    with pytest.raises(usdhair.UsdHairError, match=f"{HAIR}.{needle}"):
        usdhair.resolve(path, tmp_path / "out.usdc")
    assert not (tmp_path / "out.usdc").exists()


# --- composition ------------------------------------------------------------------------------

def test_every_combination_keeps_weights_a_partition_of_unity():
    rng = np.random.default_rng(7)
    N = 4000
    bary = rng.dirichlet([1, 1, 1], N).T.astype(np.float32)
    bary[:, :200] = np.eye(3, dtype=np.float32)[:, rng.integers(0, 3, 200)]
    dom = np.argmax(bary, axis=0).astype(np.int8)
    mask = weights.same_clump(rng.integers(0, 2, (3, N)), dom)
    mult = rng.random((3, N)).astype(np.float32) * (rng.random((3, N)) > 0.3)
    mult[:, :50] = 0.0  # an all-zero product falls back to the dominant guide
    blend = rng.random(N).astype(np.float32)
    for m in (None, mask):
        for mu in (None, mult):
            for bl in (None, blend):
                w = weights.combine(bary, weights.onehot(dom), m, mu, bl)
                assert (w >= 0).all()
                np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-5)
    w = weights.combine(bary, weights.onehot(dom), mask, mult)
    np.testing.assert_array_equal(w[:, :50], np.eye(3, dtype=np.float32)[:, dom[:50]])


@pytest.mark.parametrize("frames", [40, 80])
def test_no_control_introduces_pops(tmp_path, frames):
    """Guides spreading and closing smoothly across both break thresholds, with every control on.

    The render CVs' jerk (largest frame-to-frame change of the second difference) stays within
    POP_FACTOR of the guides' own, at two frame rates: a kink or a jump would make the ratio
    grow with the frame rate (max(clumpBlend, break) instead of either() measured 3.7 at 40
    frames and 12.8 at 80).
    """
    g = Groom(nx=6, ny=5, guide_cvs=12, hair_cvs=12, hairs=200, curl=0.1)
    motion = {f: spread_guides(g, 2.0 * np.sin(np.pi * (f - 1) / frames) ** 2) for f in range(1, frames + 2)}
    ids = (g.guide_roots[:, 0] > 2.5).astype(int)
    path = clumped_shot(tmp_path, g, 0.6, 1.0, frames={f: p.reshape(-1, 3) for f, p in motion.items()},
                        curves=(7, 22), ids=ids)

    def author(stage):
        set_attr(stage, HAIR, tokens.BREAK_MIN, Sdf.ValueTypeNames.Float, 1.5)
        set_attr(stage, HAIR, tokens.BREAK_MAX, Sdf.ValueTypeNames.Float, 2.5)
        set_attr(stage, HAIR, tokens.CLUMP_BLEND, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([0.2]))
    edit(path, author)
    usdhair.resolve(path, tmp_path / "out.usdc")
    out = read_output(tmp_path / "out.usdc")
    x = np.stack([out[f] for f in sorted(out)])
    guides = np.stack([motion[f].reshape(-1, 3) for f in sorted(motion)])

    def jerk(p):
        acc = p[2:] - 2 * p[1:-1] + p[:-2]
        return np.linalg.norm(np.diff(acc, axis=0), axis=2).max()
    assert jerk(x) / jerk(guides) < POP_FACTOR


POP_FACTOR = 2.5  # measured 1.13 at 40 frames, 1.75 at 80 (2026-12-12)
