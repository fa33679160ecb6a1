"""The compiled frame engine and kernels: small hand-computed cases and properties."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import Groom, wave
from usdhair.kernels import binding, engine, interpolation, spread, weights
from usdhair.kernels.interpolation import Lookup, Transfer


def identity_table(origins):
    """(12, R) table: the given origins (R, 3), frames = identity (tangent x, normal y, binormal z)."""
    R = len(origins)
    t = np.zeros((12, R), np.float32)
    t[0:3] = np.asarray(origins, np.float32).T
    t[3], t[7], t[11] = 1.0, 1.0, 1.0
    return t


def test_transfer_by_hand():
    # Two table rows; a CV reads row 0 for slot 0, row 1 for slots 1 and 2; offset (1, 2, 3) in every frame.
    table = identity_table([[0, 0, 0], [10, 0, 0]])
    table[3:6, 1] = [0, 1, 0]  # row 1: tangent along y, normal along -x, binormal z
    table[6:9, 1] = [-1, 0, 0]
    lookup = Lookup(np.array([[0], [1], [1]], np.int32), None)
    offsets = np.zeros((3, 3, 1), np.float32)
    offsets[:, :, 0] = [1, 2, 3]
    w = np.array([[0.5], [0.25], [0.25]], np.float32)
    got = interpolation.transfer(table, lookup, offsets, w)
    # slot 0: (1, 2, 3); slots 1, 2: (10, 0, 0) + 1 * y + 2 * (-x) + 3 * z = (8, 1, 3)
    np.testing.assert_allclose(got, [[0.5 * 1 + 0.5 * 8, 0.5 * 2 + 0.5 * 1, 3.0]], atol=1e-6)


def test_transfer_between_grid_samples_lerps_the_table():
    table = identity_table([[0, 0, 0], [4, 0, 0]])
    lookup = Lookup(np.zeros((3, 2), np.int32), np.array([0.25, 1.0], np.float32))
    offsets = np.zeros((3, 3, 2), np.float32)
    got = interpolation.transfer(table, lookup, offsets, np.full((3, 2), 1 / 3, np.float32))
    np.testing.assert_allclose(got, [[1, 0, 0], [4, 0, 0]], atol=1e-6)


def test_transfer_on_a_subset_equals_the_full_transfer_there():
    g = Groom(guide_cvs=9, hair_cvs=7)
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    table = t.table(wave(g.guides).reshape(-1, 3))
    w = np.random.default_rng(2).dirichlet([1, 1, 1], len(g.rest)).T.astype(np.float32)
    full = interpolation.transfer(table, t.lookup, t.offsets, w)
    cvs = np.flatnonzero(np.arange(len(g.rest)) % 3 == 1)
    frac = None if t.lookup.frac is None else t.lookup.frac[cvs]
    sub = interpolation.transfer(table, Lookup(np.ascontiguousarray(t.lookup.rows[:, cvs]), frac),
                                 np.ascontiguousarray(t.offsets[:, :, cvs]), np.ascontiguousarray(w[:, cvs]))
    np.testing.assert_array_equal(sub, full[cvs])


def test_rest_offsets_invert_interpolated_frames():
    # Between grid samples the frame is a lerp of two frames (not orthonormal): offsets must invert it.
    g = Groom(guide_cvs=6, hair_counts=np.random.default_rng(1).integers(3, 17, 40), hairs=40)
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    assert t.lookup.frac is not None
    w = np.random.default_rng(3).dirichlet([1, 1, 1], len(g.rest)).T.astype(np.float32)
    np.testing.assert_allclose(t.points(g.guide_rest, w), g.rest, atol=2e-5)


def test_break_amount_by_hand():
    s = np.array([0.0, 1.0, 1.5, 2.0, 2.5, 3.0, 9.0], np.float32)
    got = weights.break_amount(s, 1.0, 3.0)
    x = np.array([0, 0, 0.25, 0.5, 0.75, 1, 1])
    np.testing.assert_allclose(got, x ** 3 * (x * (6 * x - 15) + 10), atol=1e-7)
    assert got[3] == 0.5 and got.dtype == np.float32
    per_cv = weights.break_amount(s, np.full(7, 1.0, np.float32), np.full(7, 3.0, np.float32))
    np.testing.assert_array_equal(per_cv, got)


def test_combine_by_hand():
    bary = np.array([[0.5], [0.3], [0.2]], np.float32)
    onehot = weights.onehot(np.array([0]))
    w = weights.combine(bary, onehot, np.array([[True], [False], [True]]))
    np.testing.assert_allclose(w[:, 0], [0.5 / 0.7, 0, 0.2 / 0.7], rtol=1e-6)
    w = weights.combine(bary, onehot, multipliers=np.array([[2.0], [0.0], [1.0]], np.float32),
                        blend=np.array([0.5], np.float32))
    np.testing.assert_allclose(w[:, 0], [0.5 * (1.0 / 1.2) + 0.5, 0, 0.5 * (0.2 / 1.2)], rtol=1e-6)
    dead = weights.combine(bary, onehot, np.array([[False], [True], [True]]), np.array([[1.0], [0.0], [0.0]], np.float32))
    np.testing.assert_array_equal(dead[:, 0], [1, 0, 0])  # all masked out: the dominant guide alone


def test_triangle_spread_is_the_longest_side():
    # Three guides, two grid samples: a 3-4-5 triangle, then all at one point.
    origins = np.zeros((3, 3, 2), np.float32)
    origins[:, 1, 0] = [3, 0, 0]
    origins[:, 2, 0] = [0, 4, 0]
    got = spread.triangle_spread(origins, np.array([[0, 1, 2]]))
    np.testing.assert_allclose(got, [[5.0, 0.0]])


def test_nearest_triangle_inside_and_clamped_outside():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    tri, bary = binding.nearest_triangle(np.array([[0.2, 0.3, 0.5], [2.0, 0.5, 0.0], [0.9, 0.8, -1.0]]), vertices,
                                         tris)
    np.testing.assert_array_equal(tri, [0, 1, 1])
    np.testing.assert_allclose(bary[0], [0.5, 0.2, 0.3], atol=1e-12)  # projection inside, plane distance 0.5
    np.testing.assert_allclose(bary[1], [0.5, 0.5, 0.0], atol=1e-12)  # outside: clamped onto edge 1-3
    np.testing.assert_allclose(bary[2], [0.2, 0.7, 0.1], atol=1e-12)  # (1,0)*0.2 + (1,1)*0.7 + (0,1)*0.1
    assert (bary >= 0).all() and np.allclose(bary.sum(axis=1), 1.0)


def make_engine(g, **kw):
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    tri, _ = binding.triangle_of(g.hair_guides, g.triangles)
    bary = weights.per_cv(g.bary, g.counts)
    dominant = np.repeat(weights.dominant_slot(g.bary), g.counts)
    return engine.Engine(t, bary, dominant, g.triangles, np.repeat(tri, g.counts), **kw)


# curl 0: every hair has the same parameters, so the engine runs on the grid (hair by hair, vectorized);
# curled hairs read the table between grid samples (CV by CV).
CURLS = pytest.mark.parametrize("curl", [0.0, 0.15], ids=["on-grid", "between-samples"])


@CURLS
def test_engine_reproduces_rest_with_every_control_on(curl):
    g = Groom(guide_cvs=9, hair_cvs=7, curl=curl)
    N, T, K = len(g.rest), len(g.triangles), 9
    rng = np.random.default_rng(4)
    t0 = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    grid = weights.manual_grid(g.triangles, t0.guide_u, g.guide_counts, t0.grid)
    e = make_engine(g, mask=rng.random((3, N)) > 0.3, blend=rng.random(N).astype(np.float32), manual_grid=grid)
    assert e.on_grid == (curl == 0.0)
    manual = rng.uniform(0.0, 2.0, (T * K, 3)).astype(np.float32)
    pts = e.evaluate(g.guide_rest, manual, (0.1, 0.6), keep_weights=True)
    np.testing.assert_allclose(pts, g.rest, atol=2e-5)
    assert (e.weights >= 0).all() and np.allclose(e.weights.sum(axis=0), 1.0, atol=1e-5)
    np.testing.assert_array_equal(e.extent, np.stack([pts.min(axis=0), pts.max(axis=0)]))


@CURLS
def test_engine_break_fully_on_is_the_dominant_guide(curl):
    g = Groom(guide_cvs=8, hair_cvs=8, curl=curl)
    e = make_engine(g)
    moved = wave(g.guides).reshape(-1, 3)
    on = e.evaluate(moved, None, (0.0, 1e-6), keep_weights=True)  # every spread is above max
    np.testing.assert_array_equal(e.weights, e.onehot)
    np.testing.assert_array_equal(on, interpolation.transfer(e.table, e.transfer.lookup, e.transfer.offsets, e.onehot))
    off = e.evaluate(moved, None, (1e6, 2e6), keep_weights=True)  # every spread below min
    np.testing.assert_array_equal(e.weights, e.base)
    # per-CV distances where max <= min are off at that CV
    lo, hi = np.zeros(len(g.rest), np.float32), np.full(len(g.rest), 1e-6, np.float32)
    hi[::2] = 0.0
    e.evaluate(moved, None, (lo, hi), keep_weights=True)
    np.testing.assert_array_equal(e.weights[:, ::2], e.base[:, ::2])
    np.testing.assert_array_equal(e.weights[:, 1::2], e.onehot[:, 1::2])
    assert not np.array_equal(on, off)


@CURLS
def test_engine_constant_weights_are_folded_once(curl):
    g = Groom(curl=curl)
    blend = np.full(len(g.rest), 0.25, np.float32)
    e = make_engine(g, blend=blend)
    e.set_constant()
    np.testing.assert_allclose(e.constant, e.base + 0.25 * (e.onehot - e.base), atol=1e-7)
    out = np.empty((len(g.rest), 3), np.float32)
    assert e.evaluate(wave(g.guides).reshape(-1, 3), out=out) is out
    assert e.weights is e.constant


@pytest.mark.parametrize("keep", [False, True])
def test_engine_on_grid_is_the_per_cv_transfer_bit_for_bit(keep):
    # The hair-by-hair pass does carry_cv's arithmetic in its order: the same bits as transfer() (the
    # CV-by-CV kernel) with the same weights, with the controls on (weights computed per CV) and off.
    g = Groom(guide_cvs=8, hair_cvs=8, hairs=700, curl=0.0)  # > HAIRS hairs: several blocks, the last partial
    N = len(g.rest)
    rng = np.random.default_rng(5)
    moved = wave(g.guides).reshape(-1, 3)
    for kw, distances in (({}, None), ({"blend": rng.random(N).astype(np.float32)}, (0.2, 0.9))):
        e = make_engine(g, mask=rng.random((3, N)) > 0.2, **kw)
        assert e.on_grid
        pts = e.evaluate(moved, None, distances, keep_weights=keep)
        w = e.weights if keep else e.weights_at(e.table, None, distances)
        np.testing.assert_array_equal(pts, interpolation.transfer(e.table, e.transfer.lookup, e.transfer.offsets, w))
        np.testing.assert_array_equal(e.extent, np.stack([pts.min(axis=0), pts.max(axis=0)]))


@pytest.mark.parametrize("blend", [False, True], ids=["break-only", "break-and-blend"])
def test_engine_on_grid_weights_are_the_pipeline_by_hand(blend):
    # On the grid, the weights with break distances (with and without clumpBlend) are the pipeline's steps
    # run one by one: spread per (triangle, grid sample) -> amount at each CV -> either(blend, amount) ->
    # base blended toward the dominant guide; bit for bit (the same float32 arithmetic, in its order).
    g = Groom(guide_cvs=8, hair_cvs=8, hairs=700, curl=0.0)
    N, K = len(g.rest), 8
    rng = np.random.default_rng(8)
    b = rng.random(N).astype(np.float32) if blend else None
    e = make_engine(g, mask=rng.random((3, N)) > 0.2, blend=b)
    assert e.on_grid
    moved = wave(g.guides).reshape(-1, 3)
    s = np.empty(len(g.triangles) * K, np.float32)
    spread.triangle_spread(e.transfer.table(moved)[0:3].reshape(3, -1, K), g.triangles, s)
    lo, hi = (float(x) for x in np.percentile(s, [25.0, 75.0]))  # some spreads below, between, above
    pts = e.evaluate(moved, None, (lo, hi), keep_weights=True)
    tri = np.repeat(binding.triangle_of(g.hair_guides, g.triangles)[0], g.counts)
    cells = weights.grid_cells(tri, np.tile(np.arange(K), len(g.counts)), K)
    amount = weights.at_cvs(weights.break_amount(s, lo, hi), cells)
    if blend:
        amount = weights.either(b, amount)
    expected = weights.combine(e.base, e.dominant, blend=amount)
    assert ((amount > 0.0) & (amount < 1.0)).any()  # some CVs between the distances
    np.testing.assert_array_equal(e.weights, expected)
    np.testing.assert_array_equal(pts, interpolation.transfer(e.table, e.transfer.lookup, e.transfer.offsets, expected))


@CURLS
def test_engine_takes_folded_weights_per_hair(curl):
    # Folded weights given per hair (3, H) are the same weights as given per CV: same points, weights, base.
    g = Groom(guide_cvs=8, hair_cvs=8, hairs=600, curl=curl)
    t = Transfer(g.guide_rest, g.guide_counts, g.rest, g.counts, g.triangles, g.hair_guides)
    tri = np.repeat(binding.triangle_of(g.hair_guides, g.triangles)[0], g.counts)
    dominant = np.repeat(weights.dominant_slot(g.bary), g.counts)
    blend = np.random.default_rng(6).random(len(g.rest)).astype(np.float32)
    moved = wave(g.guides).reshape(-1, 3)
    for kw in ({}, {"blend": blend}):
        per_hair = engine.Engine(t, np.ascontiguousarray(g.bary.T, np.float32), dominant, g.triangles, tri,
                                 folded=True, **kw)
        per_cv = engine.Engine(t, weights.per_cv(g.bary, g.counts), dominant, g.triangles, tri, folded=True, **kw)
        np.testing.assert_array_equal(per_hair.base, per_cv.base)
        for distances in (None, (0.2, 0.9)):
            a = per_hair.evaluate(moved, None, distances, keep_weights=True)
            b = per_cv.evaluate(moved, None, distances, keep_weights=True)
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(per_hair.weights, per_cv.weights)
            np.testing.assert_array_equal(per_hair.extent, per_cv.extent)
        per_hair.set_constant()
        per_cv.set_constant()
        np.testing.assert_array_equal(per_hair.evaluate(moved), per_cv.evaluate(moved))
        np.testing.assert_array_equal(per_hair.constant, per_cv.constant)


def test_engine_on_grid_by_hand():
    # Three straight guides along z (3 CVs each) in one triangle, two hairs inside it: moved rigidly by
    # (5, 0, 0), both hairs move by it, whatever their weights, and the extent is theirs.
    guides = np.array([[[0, 0, z] for z in (0, 1, 2)], [[1, 0, z] for z in (0, 1, 2)], [[0, 1, z] for z in (0, 1, 2)]],
                      np.float64)
    hairs = np.array([[[0.2, 0.2, z] for z in (0, 1, 2)], [[0.4, 0.3, z] for z in (0, 1, 2)]], np.float32)
    triangles = np.array([[0, 1, 2]])
    hair_guides = np.array([[0, 1, 2], [0, 1, 2]])
    t = Transfer(guides.reshape(-1, 3), [3, 3, 3], hairs.reshape(-1, 3), [3, 3], triangles, hair_guides)
    bary = weights.per_cv(np.array([[0.6, 0.2, 0.2], [0.3, 0.4, 0.3]], np.float32), [3, 3])
    e = engine.Engine(t, bary, np.repeat([0, 1], 3), triangles, np.zeros(6, int))
    assert e.on_grid
    pts = e.evaluate(guides.reshape(-1, 3) + [5.0, 0.0, 0.0])
    np.testing.assert_allclose(pts, hairs.reshape(-1, 3) + [5.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(e.extent, [[5.2, 0.2, 0.0], [5.4, 0.3, 2.0]], atol=1e-6)


CACHE_PROBE = r'''
import json, numpy as np
from conftest import Groom, wave
from test_engine import make_engine
from usdhair.kernels import binding, engine, interpolation, spread, weights
for curl in (0.0, 0.15):  # on the grid and between grid samples: both passes
    g = Groom(curl=curl)
    e = make_engine(g, blend=np.full(len(g.rest), 0.5, np.float32))
    e.evaluate(wave(g.guides).reshape(-1, 3), None, (0.1, 0.5), keep_weights=True)
kernels = {"engine._frame": engine._frame, "engine._frame_grid": engine._frame_grid, "interpolation._rest_offsets": interpolation._rest_offsets,
           "interpolation._lerp": interpolation._lerp, "binding._nearest": binding._nearest,
           "weights._combine": weights._combine, "spread._triangle_spread": spread._triangle_spread}
print("STATS" + json.dumps({k: [len(f.stats.cache_hits), len(f.stats.cache_misses)] for k, f in kernels.items()}))
'''


def test_a_second_process_loads_the_compiled_kernels_from_the_cache():
    # The first probe compiles whatever is not cached yet (a fresh install) and saves it; the second
    # must load every kernel from the cache and compile none.
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    runs = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", CACHE_PROBE], env=env, capture_output=True, text=True,
                              timeout=900)
        line = [ln for ln in done.stdout.splitlines() if ln.startswith("STATS")]
        assert line, done.stderr[-3000:]
        runs.append(json.loads(line[0][len("STATS"):]))
    assert all(hits > 0 and misses == 0 for hits, misses in runs[1].values()), runs[1]
