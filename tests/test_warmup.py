"""A read-only install (a studio's shared install) resolves, and its second process compiles nothing;
`usdhair warmup` reaches every kernel."""

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np

import usdhair
from conftest import Groom, read_output, write_stage
from usdhair import warmup
from usdhair.kernels import interpolation

PROBE = r'''
import sys
# An editable install's finder maps usdhair to the checkout ahead of PYTHONPATH: leave it out.
sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]
import usdhair
assert usdhair.__file__.startswith(sys.argv[1]), usdhair.__file__  # the read-only copy, not the checkout
from usdhair import resolver
resolver.resolve(sys.argv[2], sys.argv[3], frames=(1, 2))
'''


def read_only_install(tmp_path):
    """A copy of the package in tmp_path/site, every file and folder unwritable -> the site folder.

    Root ignores permission bits, so there a file also stands where numba would make each __pycache__
    folder: numba cannot write beside the sources either way, as on a read-only share."""
    site = tmp_path / "site"
    shutil.copytree(Path(usdhair.__file__).parent, site / "usdhair", ignore=shutil.ignore_patterns("__pycache__"))
    if os.geteuid() == 0:
        for folder in (site / "usdhair", site / "usdhair" / "kernels"):
            (folder / "__pycache__").write_text("not a folder: nothing may be written here\n")
    for path in [site, *site.rglob("*")]:
        path.chmod(path.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    return site


def writable_again(site):
    for path in [site, *site.rglob("*")]:
        path.chmod(path.stat().st_mode | stat.S_IWUSR)


def run_probe(site, stage, out, **env):
    """PROBE in a fresh process on the read-only copy, with env's variables (None: unset) -> its stdout."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(Path(__file__).parent)]),
           "NUMBA_DEBUG_CACHE": "1", **env}
    env = {k: v for k, v in env.items() if v is not None}
    done = subprocess.run([sys.executable, "-c", PROBE, str(site), str(stage), str(out)], env=env, capture_output=True,
                          text=True, timeout=1800, cwd=site)  # not the checkout: python -c puts the cwd first
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_a_read_only_install_resolves_and_its_second_run_compiles_nothing(tmp_path):
    g = Groom(hairs=20)
    stage = write_stage(tmp_path / "shot.usda", g, frames={1: g.guide_rest, 2: g.guide_rest})
    site = read_only_install(tmp_path)
    try:
        cache = tmp_path / "cache"
        first = run_probe(site, stage, tmp_path / "a.usdc", NUMBA_CACHE_DIR=str(cache))
        second = run_probe(site, stage, tmp_path / "b.usdc", NUMBA_CACHE_DIR=str(cache))
        assert "data saved" in first  # a fresh cache: the first run compiles and saves into NUMBA_CACHE_DIR
        assert "data loaded" in second and "data saved" not in second, second  # the second compiles nothing
        assert list(cache.rglob("*.nbi"))
        np.testing.assert_array_equal(read_output(tmp_path / "a.usdc")[1], read_output(tmp_path / "b.usdc")[1])
        np.testing.assert_allclose(read_output(tmp_path / "b.usdc")[1], g.rest, atol=2e-5)
        # Without NUMBA_CACHE_DIR numba falls back to the per-user cache (XDG_CACHE_HOME): warm from the second run.
        user = tmp_path / "user-cache"
        run_probe(site, stage, tmp_path / "c.usdc", NUMBA_CACHE_DIR=None, XDG_CACHE_HOME=str(user))
        second = run_probe(site, stage, tmp_path / "d.usdc", NUMBA_CACHE_DIR=None, XDG_CACHE_HOME=str(user))
        assert "data loaded" in second and "data saved" not in second, second
        assert list((user / "numba").rglob("*.nbi"))
        assert not [p for p in site.rglob("*") if p.suffix in (".nbi", ".nbc")]  # nothing beside the sources
    finally:
        writable_again(site)


def test_warmup_finds_every_kernel_and_straightens_onto_the_grid(tmp_path):
    found = warmup.kernels()
    assert {"engine._frame", "engine._frame_grid", "interpolation._rest_offsets", "curves._arc_length",
            "binding._nearest", "frames._carried_table"} <= set(found)
    assert all(name.split(".")[0] in {p.stem for p in Path(interpolation.__file__).parent.glob("*.py")}
               for name in found)
    # The straight copy of the head-turn sample puts every render hair on the guides' grid.
    from pxr import Usd, UsdGeom

    from usdhair import sample
    from usdhair.kernels import curves

    shot = sample.build(tmp_path / "grid", **warmup.SAMPLE)

    def hairs():
        stage = Usd.Stage.Open(str(shot))
        h = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Shot/Char/Head/Hair"))
        counts = np.asarray(h.GetCurveVertexCountsAttr().Get())
        return curves.arc_length_params(np.asarray(h.GetPointsAttr().Get()), counts), counts

    assert interpolation.parameter_grid(*hairs())[2] is not None  # curly: off the grid
    warmup._straighten(Path(shot).with_name("shot_geo.usdc"))
    assert interpolation.parameter_grid(*hairs())[2] is None
