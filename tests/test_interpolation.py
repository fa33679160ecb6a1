"""DESIGN.md's interpolation semantics, on synthetic grooms through the Transfer kernel."""

import numpy as np
import pytest

from conftest import Groom, random_rigid, wave
from usdhair.kernels import weights
from usdhair.kernels.interpolation import Transfer


def transfer_of(g):
    return Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)


def bary_weights(g):
    return weights.per_cv(g.bary, g.counts)


GROOMS = {
    "same cvs": dict(guide_cvs=8, hair_cvs=8),
    "guides finer": dict(guide_cvs=32, hair_cvs=12),
    "guides coarser": dict(guide_cvs=6, hair_cvs=24),
    "varying hair cvs": dict(guide_cvs=10, hair_counts=np.random.default_rng(5).integers(3, 20, 60)),
}


@pytest.fixture(params=list(GROOMS), ids=list(GROOMS))
def any_groom(request):
    return Groom(**GROOMS[request.param])


def test_rest_is_reproduced_for_any_weights(any_groom):
    g = any_groom
    t = transfer_of(g)
    rng = np.random.default_rng(0)
    random_w = rng.dirichlet([1, 1, 1], len(g.rest)).T.astype(np.float32)
    for w in (bary_weights(g), random_w):
        np.testing.assert_allclose(t.points(g.guide_rest, w), g.rest, atol=2e-5)


def test_rigid_motion_of_the_groom_moves_the_output_rigidly(any_groom):
    g = any_groom
    t = transfer_of(g)
    w = bary_weights(g)
    deformed = wave(g.guides).reshape(-1, 3)
    R, shift = random_rigid()
    before = t.points(deformed, w)
    after = t.points(deformed @ R.T + shift, w)
    np.testing.assert_allclose(after, before @ R.T + shift, atol=2e-4)
    # And the rigidly moved rest pose gives the rigidly moved groom.
    np.testing.assert_allclose(t.points(g.guide_rest @ R.T + shift, w), g.rest @ R.T + shift, atol=2e-4)


def test_rotation_about_the_guides_own_axis_is_seen():
    # Straight guides along z: a tangent-only root frame cannot see a twist about z.
    g = Groom(guide_cvs=8, hair_cvs=8, curl=0.3)
    g.guides[..., 0] = g.guide_roots[:, None, 0]
    t = transfer_of(g)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    out = t.points(g.guide_rest @ R.T, bary_weights(g))
    np.testing.assert_allclose(out, g.rest @ R.T, atol=2e-5)


def test_weights_100_follow_that_guide_alone(groom):
    g = groom
    t = transfer_of(g)
    onehot = np.zeros((3, len(g.rest)), np.float32)
    onehot[0] = 1.0
    moved = wave(g.guides, amount=1.0)
    base = t.points(moved.reshape(-1, 3), onehot)
    others = moved.copy()
    rng = np.random.default_rng(2)
    own = np.unique(g.hair_guides[:, 0])
    not_own = np.setdiff1d(np.arange(len(g.guides)), own)
    others[not_own, 1:] += rng.normal(scale=0.5, size=others[not_own, 1:].shape)  # roots stay
    np.testing.assert_allclose(t.points(others.reshape(-1, 3), onehot), base, atol=1e-5)
    # A hair lying on its guide is that guide, frame by frame.
    g2 = Groom(guide_cvs=8, hair_cvs=8, hairs=1)
    g2.hair_roots[:] = g2.guide_roots[7]
    g2.rest = g2.guides[7].copy()
    g2.hair_guides, g2.bary = np.array([[7, 8, 12]], np.int32), np.array([[1, 0, 0]], np.float32)
    t2 = transfer_of(g2)
    moved2 = wave(g2.guides, amount=1.0)
    np.testing.assert_allclose(t2.points(moved2.reshape(-1, 3), bary_weights(g2)), moved2[7], atol=1e-5)



def test_one_guides_carry_of_some_cvs_is_transfer_with_that_guide_alone(any_groom):
    # The collision pass asks, per rank, for the CVs of a few hairs carried by one of their guides: carry_rows
    # must be transfer() with weight 1 on that slot, on and off the guides' parameter grid.
    from usdhair.kernels import curves, interpolation

    g = any_groom
    t = transfer_of(g)
    rng = np.random.default_rng(3)
    table = t.table(wave(g.guides, 0.7).reshape(-1, 3))
    slots = np.stack([rng.permutation(3) for _ in g.counts])
    cv = np.sort(rng.choice(len(g.rest), len(g.rest) // 3, replace=False))
    starts = curves.offsets(g.counts)
    hair = np.searchsorted(starts, cv, side="right") - 1
    for rank in range(3):
        onehot = np.zeros((3, len(cv)), np.float32)
        onehot[slots[hair, rank], np.arange(len(cv))] = 1.0
        lookup = interpolation.Lookup(np.ascontiguousarray(t.lookup.rows[:, cv]),
                                      None if t.lookup.frac is None else t.lookup.frac[cv])
        want = interpolation.transfer(table, lookup, np.ascontiguousarray(t.offsets[:, :, cv]), onehot)
        got = interpolation.carry_rows(table, t.lookup, t.offsets, starts, slots, rank, cv)
        np.testing.assert_array_equal(got, want)
        # CVs asked in any order (not hair by hair) find their own hair's guide.
        order = rng.permutation(len(cv))
        got = interpolation.carry_rows(table, t.lookup, t.offsets, starts, slots, rank, cv[order])
        np.testing.assert_array_equal(got, want[order])
