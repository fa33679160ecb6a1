"""DESIGN.md "Temporal stability": guide frames that survive folds, and no control that pops.

Synthetic grooms whose right answer is known: smooth (C-infinity) guide motion must give smooth
render motion, measured with kernels/temporal.py's pop_report.
"""

import numpy as np
import pytest

from conftest import Groom, edit, random_rigid, write_stage
from pxr import Sdf, Usd, UsdGeom, Vt
from usdhair import tokens
from usdhair.kernels import pull, temporal, weights
from usdhair.kernels.interpolation import Transfer
from usdhair.resolver import PrimResolver

HAIR = "/World/Groom/Hair"
GUIDES = "/World/Sim/Guides"
CVS = 11  # odd: CV 5 is the top of a hairpin


# --- folds ------------------------------------------------------------------------------------

def hairpin(roots, width=0.15, height=2.0, turn=0.0, tilt=0.0):
    """(n, CVS, 3) strands going up `height` and straight back down at CV 5, the way down `width`
    beside the way up toward the horizontal direction at angle `turn`: a fold at one CV (as the
    crown guides of the head-turn sample have), whose plane turns with `turn`."""
    u = np.linspace(0.0, 1.0, CVS)
    up = np.minimum(u, 1.0 - u) * 2.0 * height
    side = width * np.maximum(u - 0.5, 0.0) * 2.0
    d = np.array([np.cos(turn), np.sin(turn), 0.0])
    pts = roots[:, None, :] + up[None, :, None] * [0.0, 0.0, 1.0] + side[None, :, None] * d
    pts[..., 0] += tilt * up[None, :]
    return pts


def shaped_groom(shape):
    """A 4 x 4 grid of guides and 60 hairs in the rest shape `shape(roots) -> (n, CVS, 3)`, the hairs
    jittered sideways."""
    g = Groom(nx=4, ny=4, guide_cvs=CVS, hair_cvs=CVS, hairs=60, curl=0.0)
    g.guides = shape(g.guide_roots)
    jitter = np.random.default_rng(0).normal(scale=0.05, size=(len(g.hair_roots), 1, 3)) * [1.0, 1.0, 0.0]
    g.rest = (shape(g.hair_roots) + jitter).reshape(-1, 3)
    return g


def swinging_folds(g, frames):
    """The folds' planes swing by 2.5 rad and the strands tilt, and back: sin^2 over `frames` frames."""
    s = np.sin(np.pi * np.arange(frames) / (frames - 1)) ** 2
    return [hairpin(g.guide_roots, turn=2.5 * a, tilt=0.3 * a) for a in s]


CLUMP = 5  # the clump curve of the pull test: its way down passes behind the other guides'


def pulled(g, transfer, seq):
    """Every guide pulled toward guide CLUMP (value 0.6, falloff 1), whose way down lies 0.6 behind its
    way up, the other way from theirs: the pull folds them through themselves (cos -> -1)."""
    target = np.repeat(np.where(np.arange(len(g.guides)) == CLUMP, -1, CLUMP), CVS)
    cvs, i0, t = pull.targets(target, transfer.guide_u, g.guide_counts)
    amount = pull.amounts(0.6, 1.0, transfer.guide_u[cvs])
    out = []
    for p in seq:
        p = p.copy()
        p[CLUMP] = hairpin(g.guide_roots[CLUMP:CLUMP + 1], width=-0.6)[0]
        out.append(pull.pull(p.reshape(-1, 3), cvs, i0, t, amount))
    return out


def min_cos(seq, cvs=CVS):
    s = np.asarray(seq).reshape(len(seq), -1, cvs, 3)
    d = np.diff(s, axis=2)
    d /= np.linalg.norm(d, axis=3, keepdims=True)
    return float((d[:, :, 1:] * d[:, :, :-1]).sum(axis=3).min())


def turn_rates(transfer, seq):
    """(largest rotation of any guide frame between consecutive frames, largest turn of any guide
    segment's direction between consecutive frames), in radians."""
    axes = np.array([transfer.table(p, np.float64)[3:] for p in seq]).reshape(len(seq), 3, 3, -1)
    trace = np.einsum("faxc,faxc->fc", axes[1:], axes[:-1])
    frame = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)).max()
    s = np.asarray(seq).reshape(len(seq), -1, CVS, 3)
    d = np.diff(s, axis=2)
    d /= np.linalg.norm(d, axis=3, keepdims=True)
    return frame, np.arccos(np.clip((d[1:] * d[:-1]).sum(axis=3), -1.0, 1.0)).max()


@pytest.mark.parametrize("pull_on", [False, True], ids=["folded guides", "folded by a pull"])
def test_folds_neither_spin_the_frames_nor_pop_the_hairs(pull_on):
    """Guides folded back on themselves at one CV, the fold's plane swinging (the head-turn sample's
    crown guides), or folded through themselves by a pull whose clump curve passes behind them: the
    hairs that follow those guides alone move as smoothly as the guides, at 24 and at 96 frames a
    second. (The frames transported along the current curve alone spun up to 10x faster than any
    guide segment turned and gave ratios of 15-19 and hundreds of pops here.)"""
    g = shaped_groom(hairpin)
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    clumped = weights.onehot(np.repeat(weights.dominant_slot(g.bary), g.counts))
    ratios = []
    for frames in (24, 96):
        seq = swinging_folds(g, frames)
        seq = pulled(g, t, seq) if pull_on else [p.reshape(-1, 3) for p in seq]
        if pull_on:
            assert min_cos(seq) < -0.999  # the pull does fold them
        frame_turn, segment_turn = turn_rates(t, seq)
        assert frame_turn < 1.5 * segment_turn, (frame_turn, segment_turn)
        report = temporal.pop_report(np.array([t.points(p, clumped) for p in seq]), np.array(seq))
        assert report["pops"] == 0, report
        ratios.append(report["ratio"])
    assert ratios[1] < 1.25 * ratios[0], ratios


KINK = 4  # the squashed segment of `kinked`: from CV 4 to CV 5


def kinked(roots, squash=0.0, tilt=0.0, turn=0.0):
    """(n, CVS, 3) strands going up +z, then across +x, joined at CV 4 by a segment along the diagonal
    (a 90-degree bend, as the character sample's guides bend over its shoulders). That segment is
    shortened by `squash` (a fraction of its length) and tilted off the diagonal by `tilt` toward the
    direction at angle `turn` around it; the strand above it moves with it, unturned."""
    a = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    e1, e2 = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2.0), np.array([0.0, 1.0, 0.0])
    b = np.cos(tilt) * a + np.sin(tilt) * (np.cos(turn) * e1 + np.sin(turn) * e2)
    k = np.arange(CVS)
    pts = np.zeros((len(roots), CVS, 3))
    pts[:, :KINK + 1, 2] = 0.5 * k[:KINK + 1]
    pts[:, KINK + 1:] = (pts[:, KINK] + 0.5 * (1.0 - squash) * b)[:, None]
    pts[:, KINK + 1:, 0] += 0.5 * (k[KINK + 1:] - KINK - 1)
    return pts + roots[:, None, :]


def test_a_squashed_segment_swinging_about_does_not_twist_the_frames_above_it():
    """The character sample's clump pops: its guides, pushed against the shrugging shoulders (and
    pulled toward their clump curves), squash a segment to a few percent of its rest length, and its
    direction swings by tens of degrees a frame while the guide hardly moves. Carried by minimal
    rotations through that direction, the frames above it twisted about the guide by the area of the
    spherical triangle (direction below, the short segment's, direction above), and the hairs that
    follow the guide swung around it (ratios of 17 and hundreds of pops here). A segment much
    shorter than at rest now turns the frames only by as much as its length can say: no pops at 24
    or at 96 frames a second."""
    g = shaped_groom(kinked)
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    clumped = weights.onehot(np.repeat(weights.dominant_slot(g.bary), g.counts))
    for frames in (24, 96):
        s = np.sin(np.pi * np.arange(frames) / (frames - 1)) ** 2  # squashed to 1% and back
        seq = [kinked(g.guide_roots, squash=0.99 * x, tilt=1.2 * x ** 8, turn=4.0 * np.pi * i / (frames - 1))
               .reshape(-1, 3) for i, x in enumerate(s)]
        report = temporal.pop_report(np.array([t.points(p, clumped) for p in seq]), np.array(seq))
        assert report["pops"] == 0, report
        assert report["ratio"] < 3.0, report


def test_squashed_guides_keep_the_rest_pose_and_move_rigidly_with_the_groom():
    """The squashed-segment reading is relative to rest and built from lengths and the carried
    prediction: the rest pose is reproduced exactly, and squashed guides moved rigidly move the
    hairs by the same rigid motion."""
    g = shaped_groom(kinked)
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    w = np.ascontiguousarray(weights.per_cv(g.bary, g.counts), dtype=np.float32)
    np.testing.assert_allclose(t.points(g.guide_rest, w), g.rest, atol=1e-5)
    squashed = kinked(g.guide_roots, squash=0.97, tilt=0.9, turn=1.0).reshape(-1, 3)
    R, shift = random_rigid()
    np.testing.assert_allclose(t.points(squashed @ R.T + shift, w), t.points(squashed, w) @ R.T + shift, atol=1e-4)


# --- every control on smooth motion -------------------------------------------------------------

def smooth_motion(g, frames):
    """{frame: (Pg, 3)}: one second of C-infinity motion at `frames` frames a second: the guides
    spread apart toward their tips (across the break thresholds below) and sway, and come back."""
    K = g.guides.shape[1]
    u = np.linspace(0.0, 1.0, K)[None, :, None]
    centre = g.guide_roots.mean(axis=0) * [1, 1, 0]
    out = {}
    for f in range(frames + 1):
        s = np.sin(np.pi * f / frames) ** 2
        p = g.guides.copy()
        p[..., :2] = ((g.guides - centre) * (1.0 + 2.0 * s * u) + centre)[..., :2]
        p[..., 1] += 0.8 * np.sin(np.pi * f / frames) ** 3 * u[..., 0] ** 2
        out[f + 1] = p.reshape(-1, 3)
    return out


def set_attr(stage, path, name, type_, value, time=None):
    prim = stage.GetPrimAtPath(path)
    if name.startswith("primvars:"):
        attr = UsdGeom.PrimvarsAPI(prim).CreatePrimvar(name.removeprefix("primvars:"), type_, "constant").GetAttr()
    else:
        attr = prim.CreateAttribute(name, type_)
    attr.Set(value) if time is None else attr.Set(value, time)


def author_pull(stage, g, frames):
    set_attr(stage, GUIDES, tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray, Vt.IntArray([7, 22]))
    set_attr(stage, GUIDES, tokens.CLUMP_VALUE, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([0.6]))
    set_attr(stage, GUIDES, tokens.CLUMP_FALLOFF, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([1.0]))


def author_breaking(stage, g, frames):
    set_attr(stage, HAIR, tokens.BREAK_MIN, Sdf.ValueTypeNames.Float, 1.5)
    set_attr(stage, HAIR, tokens.BREAK_MAX, Sdf.ValueTypeNames.Float, 2.5)


def author_manual(stage, g, frames):
    """The computed connectivity and manual weights that vary smoothly in time, per triangle and CV."""
    mesh = UsdGeom.Mesh.Define(stage, GUIDES + "/Connectivity")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(g.triangles)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in g.triangles.ravel()]))
    stage.GetPrimAtPath(GUIDES).CreateRelationship(tokens.CONNECTIVITY).SetTargets([mesh.GetPath()])
    phase = np.random.default_rng(3).uniform(0, 2 * np.pi, (len(g.triangles) * g.guides.shape[1], 3))
    for f in range(1, frames + 2):
        w = 1.0 + 0.6 * np.sin(2 * np.pi * (f - 1) / frames + phase)
        set_attr(stage, GUIDES, tokens.WEIGHTS, Sdf.ValueTypeNames.Float3Array,
                 Vt.Vec3fArray.FromNumpy(w.astype(np.float32)), time=f)


# control -> (author it, what preview --compare blocks to switch it off)
CONTROLS = {
    "clump pull": (author_pull, [(GUIDES, tokens.CLUMP_CURVES)]),
    "breaking": (author_breaking, [(HAIR, tokens.BREAK_MIN), (HAIR, tokens.BREAK_MAX)]),
    "manual weights": (author_manual, [(GUIDES, tokens.WEIGHTS)]),
}


def resolved(path, frames, block=()):
    """(frames + 1, N, 3) render points of every frame, with the (prim, property) pairs in `block`
    blocked in the session layer (the control off)."""
    stage = Usd.Stage.Open(str(path))
    stage.SetEditTarget(stage.GetSessionLayer())
    for prim, name in block:
        stage.GetPrimAtPath(prim).GetAttribute(name).Block()
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    return np.array([r.points(f) for f in range(1, frames + 2)])


@pytest.mark.parametrize("control", list(CONTROLS))
def test_no_control_pops_on_smooth_motion_at_24_and_96_fps(tmp_path, control):
    """Each control against the same shot with it off: 0 pop points at 24 and at 96 frames a second,
    and a largest-acceleration ratio that does not grow with the frame rate (a kink would grow it 4x,
    a jump 16x)."""
    author, block = CONTROLS[control]
    g = Groom(nx=6, ny=5, guide_cvs=12, hair_cvs=12, hairs=100, curl=0.1)
    ratios = []
    for frames in (24, 96):
        motion = smooth_motion(g, frames)
        path = write_stage(tmp_path / f"shot_{frames}.usda", g, frames=motion,
                           clump_id=(g.guide_roots[:, 0] > 2.5).astype(int))
        edit(path, lambda stage: author(stage, g, frames))
        on, off = resolved(path, frames), resolved(path, frames, block)
        assert np.abs(on - off).max() > 0.05  # the control does something
        report = temporal.pop_report(on, np.stack([motion[f] for f in sorted(motion)]), reference_seq=off)
        assert report["pops"] == 0, report
        ratios.append(report["ratio"])
    assert ratios[1] < 1.25 * ratios[0], ratios


def test_a_segment_turned_exactly_back_on_its_rest_direction_still_gets_a_frame():
    """No minimal rotation exists there; the table stays finite and orthonormal (a half turn)."""
    from usdhair.kernels import frames

    rest = np.zeros((1, 4, 3))
    rest[0, :, 2] = np.arange(4.0)  # straight up
    now = rest.copy()
    now[0, 3] = now[0, 2] - [0.0, 0.0, 1.0]  # the last segment points straight back down
    root = np.eye(3)[None][:, :, [2, 0, 1]]  # tangent +z
    table = frames.guide_table(now, root, frames.RestFrames(rest, root))
    axes = table[3:].T.reshape(-1, 3, 3)
    assert np.isfinite(table).all()
    np.testing.assert_allclose(np.einsum("nia,nja->nij", axes, axes), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(axes[3, 0], [0.0, 0.0, -1.0], atol=1e-12)


# --- a clump pull that folds its guides back on themselves -----------------------------------------

def lying(roots, cvs, angle):
    """(n, cvs, 3) strands 3 long rising from `roots` and lying over, within the first 40 % of their length,
    toward the horizontal direction at `angle` (n,) (hair lying on a scalp)."""
    u = np.linspace(0.0, 1.0, cvs)
    x = np.clip(u / 0.4, 0.0, 1.0)
    phi = 0.5 * np.pi * x * x * (3.0 - 2.0 * x)
    d = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=-1)
    tangent = np.cos(phi)[None, :, None] * [0.0, 0.0, 1.0] + np.sin(phi)[None, :, None] * d[:, None, :]
    seg = 3.0 / (cvs - 1) * 0.5 * (tangent[:, 1:] + tangent[:, :-1])
    return roots[:, None, :] + np.concatenate([np.zeros((len(roots), 1, 3)), np.cumsum(seg, axis=1)], axis=1)


def folding_clumps(frames, hairs=120):
    """A 6 x 6 groom in 9 clumps of 2 x 2 guides lying toward +x; over `frames` frames (sin^2, there and
    back) the members turn 15 degrees and each clump curve sweeps 155-185 degrees round behind them.
    -> (groom, clump id per guide, clump curves, {frame: guide points})."""
    g = Groom(nx=6, ny=6, guide_cvs=12, hair_cvs=12, hairs=hairs, curl=0.0)
    clump = (g.guide_roots[:, 0] // 2).astype(int) * 3 + (g.guide_roots[:, 1] // 2).astype(int)
    curves = np.array([int(np.flatnonzero(clump == k)[0]) for k in range(9)])
    g.guides = lying(g.guide_roots, 12, np.zeros(len(g.guides)))
    jitter = np.random.default_rng(0).normal(scale=0.05, size=(hairs, 1, 3)) * [1.0, 1.0, 0.0]
    g.rest = (lying(g.hair_roots, 12, np.zeros(hairs)) + jitter).reshape(-1, 3)
    sweep = np.radians(155.0 + 30.0 * np.arange(9) / 8)
    motion = {}
    for f in range(frames + 1):
        s = np.sin(np.pi * f / frames) ** 2
        angle = np.full(len(g.guides), np.radians(15.0) * s)
        angle[curves] = sweep * s
        motion[f + 1] = lying(g.guide_roots, 12, angle).reshape(-1, 3)
    return g, clump, curves, motion


def test_a_clump_pull_that_folds_its_guides_back_does_not_pop_the_hairs(tmp_path):
    """Clump curves swinging round behind their members (value 0.6, falloff 2) fold the pulled guides'
    tips back: segments turn up to ~180 degrees against the next, and 154-177 degrees between two
    frames, while the guides themselves turn 15 degrees. The frames' rotations come from the unpulled
    guides and only the origins from the pulled ones: 0 pop points at 24 and at 96 frames a second
    (the frames carried along the pulled guides gave hundreds, ratios 11 and 286), and the clumps stay
    where the pull puts them."""
    ratios = []
    for frames in (24, 96):
        g, clump, curves, motion = folding_clumps(frames)
        path = write_stage(tmp_path / f"fold_{frames}.usda", g, frames=motion, clump_id=clump)

        def author(stage):
            set_attr(stage, GUIDES, tokens.CLUMP_CURVES, Sdf.ValueTypeNames.IntArray,
                     Vt.IntArray([int(c) for c in curves]))
            set_attr(stage, GUIDES, tokens.CLUMP_VALUE, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([0.6]))
            set_attr(stage, GUIDES, tokens.CLUMP_FALLOFF, Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([2.0]))

        edit(path, author)
        on, off = resolved(path, frames), resolved(path, frames, [(GUIDES, tokens.CLUMP_CURVES)])
        stage = Usd.Stage.Open(str(path))
        r = PrimResolver(stage.GetPrimAtPath(HAIR))
        assert min_cos([r.guide_points(f) for f in range(1, frames + 2)], 12) < -0.9  # the pull does fold them
        # the hairs' tips stay pulled: they follow the pulled guides' tips, not the unpulled ones
        K = 12
        dom = np.take_along_axis(g.hair_guides, np.argmax(g.bary, axis=1)[:, None], axis=1)[:, 0]
        for f in (1, frames // 2 + 1):
            tips = on[f - 1].reshape(-1, K, 3)[:, -1]
            pulled_tips = r.guide_points(f).reshape(-1, K, 3)[dom, -1]
            raw_tips = motion[f].reshape(-1, K, 3)[dom, -1]
            assert np.median(np.linalg.norm(tips - pulled_tips, axis=1)) < 0.5 * np.median(
                np.linalg.norm(tips - raw_tips, axis=1))
        report = temporal.pop_report(on, np.stack([motion[f] for f in sorted(motion)]), reference_seq=off)
        assert report["pops"] == 0, report
        ratios.append(report["ratio"])
    assert ratios[1] < 1.25 * ratios[0], ratios
