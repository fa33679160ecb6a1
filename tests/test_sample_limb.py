"""The skinned-limb sample: fur on an arm bending 100 degrees at the elbow, hair:scalp = the skin."""

import numpy as np
import pytest

from pxr import Sdf, Usd
from usdhair import cli, limb
from usdhair.resolver import PrimResolver

FUR = "/Shot/Char/Arm/Fur"
BENT = 24  # the elbow at (nearly) its full bend


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    return limb.build_limb(tmp_path_factory.mktemp("limb"), hairs=2000)


def test_the_skin_is_animated_and_bends_100_degrees(shot):
    stage = Usd.Stage.Open(str(shot))
    skin = stage.GetPrimAtPath("/Shot/Char/Arm/Skin").GetAttribute("points")
    assert skin.GetNumTimeSamples() == 48
    assert limb.bend(24.5) == pytest.approx(100.0)
    r = PrimResolver(stage.GetPrimAtPath(FUR))
    assert r.skin is not None


def test_the_fur_stays_on_the_bending_skin(shot, tmp_path):
    """Resolved through the CLI: the roots stay on the skin (<= 0.01 cm; the guides' carry alone left
    them up to 1.2 cm off), and the hairs leave it along the rest hair deformed by the skin (first
    segments within 10 degrees of F d at the 99th percentile, DESIGN.md's contract, 3 here; 12.4 when
    turned by the skin's rotation alone) and within 10 degrees of the skin's frame."""
    out = tmp_path / "fur.usdc"
    assert cli.main(["resolve", str(shot), "-o", str(out), "--frames", f"{BENT}-{BENT}", "--quiet"]) == 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    points = np.asarray(layer.QueryTimeSample(Sdf.Path(FUR).AppendProperty("points"), BENT))
    d = limb.drift(Usd.Stage.Open(str(shot)), points, BENT)
    assert d["root_max"] <= 0.01, d
    assert d["shell_angle_p99"] <= 10.0, d
    assert d["angle_p99"] <= 10.0, d
