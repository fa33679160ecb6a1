"""The shoulders sample: guides clear of a closed body mesh, interpolated hairs cutting into it, resolved."""

import json
from collections import Counter

import numpy as np
import pytest

from pxr import Usd, UsdGeom
from usdhair import cli, sample, tokens
from usdhair.kernels import collision
from usdhair.kernels.geometry import fan_triangulate
from usdhair.resolver import PrimResolver

HAIR = "/Shot/Char/Head/Hair"
BODY = "/Shot/Char/Body/Shoulders"
PEAK = (22, 26)  # frames around the top of the shrug


@pytest.fixture(scope="module")
def shoulders(tmp_path_factory):
    folder = tmp_path_factory.mktemp("shoulders")
    shot = sample.build_shoulders(folder)
    stats = folder / "stats.json"
    assert cli.main(["resolve", str(shot), "-o", str(folder / "hair.usdc"), "--frames", f"{PEAK[0]}-{PEAK[1]}",
                     "--quiet", "--stats", str(stats)]) == 0
    return folder, shot, json.loads(stats.read_text())


def test_the_body_is_a_closed_outward_mesh_targeted_by_the_hair(shoulders):
    _, shot, _ = shoulders
    stage = Usd.Stage.Open(str(shot))
    mesh = UsdGeom.Mesh.Get(stage, BODY)
    assert mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.rightHanded
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    tris = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())[fan_triangulate(counts)]
    assert 2000 <= len(tris) <= 10000
    # Closed and consistently wound: every directed edge once, and its reverse once.
    edges = Counter(map(tuple, np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])))
    assert set(edges.values()) == {1}
    assert all((b, a) in edges for a, b in edges)
    # Outward (counter-clockwise seen from outside): positive signed volume, about the capsule's.
    p = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64)[tris]
    volume = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6
    r, half = sample.BODY_RADIUS, sample.BODY_HALF
    assert volume == pytest.approx(np.pi * r * r * 2 * half + 4 / 3 * np.pi * r ** 3, rel=0.01)
    hair = stage.GetPrimAtPath(HAIR)
    assert hair.GetRelationship(tokens.COLLIDERS).GetTargets() == ["/Shot/Char/Body"]
    assert len(hair.GetAttribute("curveVertexCounts").Get()) >= 20000
    assert sum(p.stat().st_size for p in shot.parent.glob("shot*")) < 10e6


def test_guides_and_groom_are_clear_of_the_body(shoulders):
    _, shot, _ = shoulders
    stage = Usd.Stage.Open(str(shot))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    for frame in range(sample.FRAMES[0], sample.FRAMES[1] + 1, 3):
        col = r.colliders.at(frame)
        guides = r.guide_points(frame).astype(np.float32)
        assert not collision.colliding(guides, r.guide_counts, col, 0.0).any(), frame
    rest = np.asarray(stage.GetPrimAtPath(HAIR).GetAttribute("points").Get())
    assert not collision.colliding(rest, r.counts, r.colliders.at(1), 0.0).any()
    # At the start (shoulders down, guides at rest) interpolation has nothing to fix.
    r.points(1)
    assert r.collisions["before"] == 0


def test_interpolated_hairs_collide_and_the_resolve_clears_them(shoulders):
    folder, shot, stats = shoulders
    frames = stats["collisions"]
    assert [c["frame"] for c in frames] == list(range(PEAK[0], PEAK[1] + 1))
    assert all(c["prim"] == HAIR for c in frames)
    assert all(c["before"] > 500 for c in frames)  # measured ~2,200-2,300 at the top of the shrug
    assert all(c["after"] == 0 and c["unresolved"] == 0 for c in frames)
    # The written points really are clear of the mesh.
    stage = Usd.Stage.Open(str(folder / "shot_hair.usda"))
    r = PrimResolver(stage.GetPrimAtPath(HAIR))
    points = np.asarray(stage.GetPrimAtPath(HAIR).GetAttribute("points").Get(24), dtype=np.float32)
    assert not collision.colliding(points, r.counts, r.colliders.at(24), 0.0).any()
