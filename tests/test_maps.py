"""Painted control maps (hair:map:*): written here through OpenImageIO, sampled at the roots' scalp UVs."""

import numpy as np
import OpenImageIO as oiio
import pytest

import usdhair  # noqa: F401  registers the schema first
from pxr import Sdf, Usd, UsdGeom, Vt
from usdhair import maps, tokens
from usdhair.errors import UsdHairError
from usdhair.kernels import weights
from usdhair.resolver import PrimResolver

from conftest import Groom, edit, write_stage

HAIR, GUIDES, SCALP = "/World/Groom/Hair", "/World/Sim/Guides", "/World/Groom/Scalp"
# The scalp quad: st is affine in (x, y) over [-0.5, 4.5] x [-0.5, 3.5] (the groom patch is [0, 4] x [0, 3]).
X0, X1, Y0, Y1 = -0.5, 4.5, -0.5, 3.5


def st_of(xy):
    return np.column_stack([(xy[:, 0] - X0) / (X1 - X0), (xy[:, 1] - Y0) / (Y1 - Y0)])


def write_map(path, pixels):
    """pixels (rows top-down, columns) in [0, 1] -> an image file (format from the extension)."""
    pixels = np.asarray(pixels, dtype=np.float32)
    h, w = pixels.shape
    fmt = "float" if str(path).endswith(".exr") else "uint8"
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, 1, fmt))
    buf.set_pixels(oiio.ROI(0, w, 0, h), pixels[..., None])
    path.parent.mkdir(parents=True, exist_ok=True)
    assert buf.write(str(path)), buf.geterror()
    return path


def halves(value_left=0.0, value_right=1.0, n=8):
    img = np.full((n, n), value_left, dtype=np.float32)
    img[:, n // 2:] = value_right
    return img


def add_scalp(stage, st=True):
    mesh = UsdGeom.Mesh.Define(stage, SCALP)
    mesh.CreatePointsAttr([(X0, Y0, 0), (X1, Y0, 0), (X1, Y1, 0), (X0, Y1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    if st:
        UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
            Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    stage.GetPrimAtPath(HAIR).CreateRelationship(tokens.SCALP).SetTargets([SCALP])


def shot(tmp_path, g, frames=None, authored=None, st=True, **kw):
    """A stage with the scalp; authored: {(prim path, property): value} with Sdf types guessed."""
    path = write_stage(tmp_path / "shot.usda", g, frames=frames, **kw)

    def author(stage):
        add_scalp(stage, st)
        for (prim, name), value in (authored or {}).items():
            p = stage.GetPrimAtPath(prim)
            if name.startswith("hair:map:"):
                p.CreateAttribute(name, Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(value))
            elif name.startswith("primvars:"):
                t = Sdf.ValueTypeNames.IntArray if isinstance(value[0], int) else Sdf.ValueTypeNames.FloatArray
                UsdGeom.PrimvarsAPI(p).CreatePrimvar(name.removeprefix("primvars:"), t, "constant").Set(value)
            elif isinstance(value, float):
                p.CreateAttribute(name, Sdf.ValueTypeNames.Float).Set(value)
            else:
                p.CreateAttribute(name, Sdf.ValueTypeNames.IntArray).Set(Vt.IntArray(list(value)))
    edit(path, author)
    return path


_open = []  # keeps the stages alive for the resolvers' prims


def resolver(path):
    stage = Usd.Stage.Open(str(path))
    _open.append(stage)
    return PrimResolver(stage.GetPrimAtPath(HAIR))


def weights_at(r, frame):
    return r.frame_weights(frame, r.transfer.table(r.guide_points(frame)))


def hair_st(g):
    return np.repeat(st_of(g.hair_roots), g.counts, axis=0)


@pytest.mark.parametrize("ext", ["png", "exr", "tif"])
def test_clump_blend_map_clumps_the_white_half_only(tmp_path, ext):
    g = Groom(hairs=120)
    write_map(tmp_path / f"blend.{ext}", halves())
    r = resolver(shot(tmp_path, g, authored={(HAIR, tokens.MAP_CLUMP_BLEND): f"blend.{ext}"}))
    s = hair_st(g)[:, 0]
    white, black = s > 0.6, s < 0.4
    assert white.sum() > 100 and black.sum() > 100
    # clumpBlend unauthored: the map is the blend.
    np.testing.assert_allclose(r.blend[white], 1.0, atol=1e-6)
    np.testing.assert_allclose(r.blend[black], 0.0, atol=1e-6)
    w = weights_at(r, 1)
    np.testing.assert_allclose(w[:, white], r.onehot[:, white], atol=1e-6)  # fully clumped
    np.testing.assert_allclose(w[:, black], r.bary[:, black], atol=1e-6)  # interpolated


def test_clump_blend_map_multiplies_an_authored_blend(tmp_path):
    g = Groom(hairs=80)
    write_map(tmp_path / "blend.png", halves(0.0, 1.0))
    r = resolver(shot(tmp_path, g, clump_blend=0.5, authored={(HAIR, tokens.MAP_CLUMP_BLEND): "blend.png"}))
    s = hair_st(g)[:, 0]
    np.testing.assert_allclose(r.blend[s > 0.6], 0.5, atol=1e-6)
    np.testing.assert_allclose(r.blend[s < 0.4], 0.0, atol=1e-6)


def test_map_t_is_up_like_usd_st(tmp_path):
    """Image rows go top-down; USD's t goes up: the map's top half lands on the hairs with high t."""
    g = Groom(hairs=120)
    img = np.zeros((8, 8), np.float32)
    img[:4] = 1.0  # top rows
    img[:4, 0] = 0.75  # and asymmetric in s too: top-left column
    write_map(tmp_path / "blend.exr", img)
    r = resolver(shot(tmp_path, g, authored={(HAIR, tokens.MAP_CLUMP_BLEND): "blend.exr"}))
    t = hair_st(g)[:, 1]
    assert (t > 0.6).sum() > 100 and (t < 0.4).sum() > 100
    assert (r.blend[t > 0.6] > 0.74).all() and (r.blend[t < 0.4] == 0).all()
    # The sampler itself, at pixel centres and corners.
    np.testing.assert_allclose(maps.sample(img, [[1 / 16, 15 / 16], [15 / 16, 15 / 16], [0.5, 1 / 16], [0, 1]]),
                               [0.75, 1.0, 0.0, 0.75])


def spread_guides(g, a):
    u = np.linspace(0.0, 1.0, g.guides.shape[1])[None, :, None]
    centre = g.guide_roots.mean(axis=0) * [1, 1, 0]
    out = g.guides.copy()
    out[..., :2] = ((g.guides - centre) * (1.0 + a * u) + centre)[..., :2]
    return out


def test_break_distance_map_moves_where_breaking_starts(tmp_path):
    g = Groom(guide_cvs=16, hair_cvs=16, hairs=150, curl=0.0)
    g.guides[..., 0] = g.guide_roots[:, None, 0]
    frames = {1: g.guide_rest, 2: spread_guides(g, 3.0).reshape(-1, 3)}
    base = {(HAIR, tokens.BREAK_MIN): 2.0, (HAIR, tokens.BREAK_MAX): 3.0}
    plain = resolver(shot(tmp_path / "plain", g, frames=frames, authored=base))
    # Left half x1 (unchanged), right half x100 (distances far beyond any spread: never breaks).
    write_map(tmp_path / "mapped" / "break.exr", halves(1.0, 100.0))
    mapped = resolver(shot(tmp_path / "mapped", g, frames=frames,
                           authored={**base, (HAIR, tokens.MAP_BREAK_DISTANCE): "break.exr"}))
    lo, hi = mapped.breaks.at(2)
    assert lo.shape == hi.shape == (len(g.rest),)
    s = hair_st(g)[:, 0]
    left, right = s < 0.4, s > 0.6
    np.testing.assert_allclose(lo[left], 2.0)
    np.testing.assert_allclose(hi[right], 300.0)
    w_plain, w_mapped = weights_at(plain, 2), weights_at(mapped, 2)
    broken = np.abs(w_plain - plain.bary).max(axis=0) > 0.1
    assert (broken & right).sum() > 50 and (broken & left).sum() > 50
    np.testing.assert_allclose(w_mapped[:, right], mapped.bary[:, right], atol=1e-6)  # no breaking there
    # Where the map is 1 the per-CV path agrees with the per-triangle table (up to interpolating the spread
    # rather than the amount between grid samples).
    np.testing.assert_allclose(w_mapped[:, left], w_plain[:, left], atol=0.05)
    assert np.abs(w_mapped[:, left] - mapped.bary[:, left]).max() > 0.5
    # A map value 0 turns breaking off at that hair.
    write_map(tmp_path / "mapped" / "break.exr", halves(0.0, 1.0))
    zero = resolver(tmp_path / "mapped" / "shot.usda")
    w_zero = weights_at(zero, 2)
    np.testing.assert_allclose(w_zero[:, left], zero.bary[:, left], atol=1e-6)
    assert np.isfinite(w_zero).all()


def test_clump_value_map_pulls_guides_on_the_white_half(tmp_path):
    g = Groom()
    write_map(tmp_path / "value.png", halves())
    ids = [0] * len(g.guide_roots)
    path = shot(tmp_path, g, clump_id=ids, authored={(GUIDES, tokens.CLUMP_CURVES): [7],
                                                      (GUIDES, tokens.CLUMP_VALUE): [1.0],
                                                      (GUIDES, tokens.MAP_CLUMP_VALUE): "value.png"})
    r = resolver(path)
    cvs, _, _, amount = r.pull
    guide_of_cv = np.repeat(np.arange(len(g.guide_counts)), g.guide_counts)[cvs]
    s = st_of(g.guide_roots)[guide_of_cv, 0]
    u = r.transfer.guide_u[cvs]
    assert (s < 0.4).any() and (s > 0.6).any()
    np.testing.assert_allclose(amount[s < 0.4], 0.0, atol=1e-6)
    np.testing.assert_allclose(amount[s > 0.6], u[s > 0.6], atol=1e-6)  # value 1 x map 1, falloff 1
    # Unauthored clumpValue with a map: the map is the value (same pull).
    def drop(stage):
        stage.GetPrimAtPath(GUIDES).RemoveProperty(tokens.CLUMP_VALUE)
    edit(path, drop)
    np.testing.assert_allclose(resolver(path).pull[3], amount, atol=1e-6)


def test_map_in_a_sublayer_resolves_relative_to_that_layer(tmp_path):
    g = Groom(hairs=80)
    inner = shot(tmp_path / "sub", g)
    write_map(tmp_path / "sub" / "textures" / "blend.png", halves())
    root = Usd.Stage.CreateNew(str(tmp_path / "root.usda"))
    root.GetRootLayer().subLayerPaths.append("sub/shot.usda")
    over = root.OverridePrim(HAIR)
    over.CreateAttribute(tokens.MAP_CLUMP_BLEND, Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./textures/blend.png"))
    root.GetRootLayer().Save()
    # Authored in root.usda, ./textures/blend.png is missing next to it...
    with pytest.raises(UsdHairError, match="not found"):
        resolver(tmp_path / "root.usda")
    # ...but found relative to sub/shot.usda when that layer authors it.
    over.GetAttribute(tokens.MAP_CLUMP_BLEND).Clear()
    root.GetRootLayer().Save()

    def author(stage):
        stage.GetPrimAtPath(HAIR).CreateAttribute(tokens.MAP_CLUMP_BLEND, Sdf.ValueTypeNames.Asset).Set(
            Sdf.AssetPath("./textures/blend.png"))
    edit(inner, author)
    r = resolver(tmp_path / "root.usda")
    s = hair_st(g)[:, 0]
    np.testing.assert_allclose(r.blend[s > 0.6], 1.0, atol=1e-6)


@pytest.mark.parametrize("prim, prop", [(HAIR, tokens.MAP_CLUMP_BLEND), (HAIR, tokens.MAP_BREAK_DISTANCE),
                                        (GUIDES, tokens.MAP_CLUMP_VALUE)])
def test_missing_map_file_names_the_property(tmp_path, prim, prop):
    g = Groom(hairs=20)
    path = shot(tmp_path, g, authored={(prim, prop): "maps/nothere.exr"})
    with pytest.raises(UsdHairError) as err:
        resolver(path)
    assert f"{prim}.{prop}" in str(err.value) and "maps/nothere.exr" in str(err.value)


def test_unreadable_map_names_the_property(tmp_path):
    g = Groom(hairs=20)
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(UsdHairError, match=f"{HAIR}.{tokens.MAP_CLUMP_BLEND}"):
        resolver(shot(tmp_path, g, authored={(HAIR, tokens.MAP_CLUMP_BLEND): "bad.png"}))


def test_scalp_without_uvs_names_the_property(tmp_path):
    g = Groom(hairs=20)
    write_map(tmp_path / "blend.png", halves())
    with pytest.raises(UsdHairError) as err:
        resolver(shot(tmp_path, g, st=False, authored={(HAIR, tokens.MAP_CLUMP_BLEND): "blend.png"}))
    assert f"{HAIR}.{tokens.MAP_CLUMP_BLEND}" in str(err.value) and "primvars:st" in str(err.value)

    def unscalp(stage):
        stage.GetPrimAtPath(HAIR).GetRelationship(tokens.SCALP).ClearTargets(True)
    edit(tmp_path / "shot.usda", unscalp)
    with pytest.raises(UsdHairError, match=f"{HAIR}.{tokens.MAP_CLUMP_BLEND}: a painted map needs a scalp"):
        resolver(tmp_path / "shot.usda")


def test_clump_blend_map_values_outside_0_1_are_errors(tmp_path):
    g = Groom(hairs=20)
    write_map(tmp_path / "blend.exr", halves(0.0, 2.0))
    with pytest.raises(UsdHairError, match=r"values must be \[0, 1\]"):
        resolver(shot(tmp_path, g, authored={(HAIR, tokens.MAP_CLUMP_BLEND): "blend.exr"}))


def test_without_maps_nothing_reads_the_scalp(tmp_path):
    """A scalp without st stays fine as long as no map is authored."""
    g = Groom(hairs=20)
    r = resolver(shot(tmp_path, g, st=False))
    assert r.blend is None and r.breaks.scale is None
    assert weights.combine(r.bary, r.onehot).shape == r.bary.shape
