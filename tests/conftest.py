"""Small synthetic grooms whose right answer is known, as arrays and as USD stages."""

from pathlib import Path

import numpy as np
import pytest

import usdhair  # noqa: F401  registers the schema before pxr builds its registry
from pxr import Gf, Sdf, Usd, UsdGeom, Vt
from usdhair import tokens
from usdhair.kernels import binding, connectivity


def grid_roots(nx=5, ny=4, spacing=1.0):
    """(nx*ny, 3) roots on a z=0 grid."""
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def strands(roots, cvs, length=3.0, bend=0.3, curl=0.0, seed=0):
    """(n, cvs, 3) strands growing up +z from roots, bending toward +x, optionally curly."""
    s = np.linspace(0.0, 1.0, cvs)[None, :]
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, (len(roots), 1))
    pts = np.repeat(roots[:, None, :], cvs, axis=1).astype(np.float64)
    pts[..., 2] += length * s
    pts[..., 0] += bend * length * s ** 2
    if curl:
        pts[..., 0] += curl * s * np.cos(8 * s + phase)
        pts[..., 1] += curl * s * np.sin(8 * s + phase)
    return pts


def wave(guides, amount=0.6, seed=1):
    """A smooth non-rigid deformation of (G, K, 3) guides that keeps the roots in place."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, guides.shape[1])[None, :, None]
    dirs = rng.normal(size=(len(guides), 1, 3))
    return guides + amount * s ** 2 * (np.array([1.0, 0.5, -0.2]) + 0.3 * dirs)


def random_rigid(seed=3):
    """(R (3, 3) rotation about a general axis, t (3,)) for column vectors."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = 1.1
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    return R, rng.normal(size=3) * 5.0


class Groom:
    """A flat patch groom: guides on a grid, render hairs with roots inside it."""

    def __init__(self, nx=5, ny=4, guide_cvs=10, hair_cvs=8, hairs=60, curl=0.15, seed=0, hair_counts=None):
        rng = np.random.default_rng(seed)
        self.guide_roots = grid_roots(nx, ny)
        self.guides = strands(self.guide_roots, guide_cvs)
        self.guide_counts = np.full(len(self.guides), guide_cvs)
        self.hair_roots = np.column_stack([rng.uniform(0.1, nx - 1.1, hairs), rng.uniform(0.1, ny - 1.1, hairs),
                                           np.zeros(hairs)])
        if hair_counts is None:
            self.counts = np.full(hairs, hair_cvs)
            self.rest = strands(self.hair_roots, hair_cvs, curl=curl, seed=seed).reshape(-1, 3)
        else:
            self.counts = np.asarray(hair_counts)
            self.rest = np.concatenate([strands(self.hair_roots[i:i + 1], c, curl=curl, seed=i)[0]
                                        for i, c in enumerate(self.counts)])
        self.triangles = connectivity.triangulate_roots(self.guide_roots)
        self.hair_guides, self.bary = binding.bind(self.hair_roots, self.guide_roots, self.triangles)

    @property
    def guide_rest(self):
        return self.guides.reshape(-1, 3)


@pytest.fixture
def groom():
    return Groom()


def write_stage(path, groom, frames=None, clump_id=None, clump_interp="uniform", clump_blend=None,
                blend_interp="constant", apply_guides_api=True, guides_target="/World/Sim/Guides",
                guides_xform=None, render_xform=None):
    """Author a shot: /World/Sim/Guides (animated over `frames`: {frame: (Pg, 3)}) and /World/Groom/Hair.

    guides_xform / render_xform: {frame: Gf.Matrix4d} transforms on /World/Sim and /World/Groom.
    """
    path = Path(path)
    stage = Usd.Stage.CreateNew(str(path))
    frames = frames or {1: groom.guide_rest, 2: groom.guide_rest}
    stage.SetStartTimeCode(min(frames))
    stage.SetEndTimeCode(max(frames))
    stage.SetTimeCodesPerSecond(24)
    stage.SetFramesPerSecond(24)
    sim = UsdGeom.Xform.Define(stage, "/World/Sim")
    grp = UsdGeom.Xform.Define(stage, "/World/Groom")
    for xf, anim in ((sim, guides_xform), (grp, render_xform)):
        if anim:
            op = xf.AddTransformOp()
            for f, m in anim.items():
                op.Set(m, f)
    g = UsdGeom.BasisCurves.Define(stage, "/World/Sim/Guides")
    g.CreateTypeAttr("linear")
    g.CreateCurveVertexCountsAttr(Vt.IntArray([int(c) for c in groom.guide_counts]))
    g.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(groom.guide_rest.astype(np.float32)))
    for f, pts in frames.items():
        g.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.asarray(pts, dtype=np.float32)), f)
    if apply_guides_api:
        g.GetPrim().ApplyAPI(tokens.GUIDES_API)
    if clump_id is not None:
        UsdGeom.PrimvarsAPI(g).CreatePrimvar(tokens.CLUMP_ID.removeprefix("primvars:"), Sdf.ValueTypeNames.IntArray,
                                             clump_interp).Set(Vt.IntArray([int(i) for i in clump_id]))
    h = UsdGeom.BasisCurves.Define(stage, "/World/Groom/Hair")
    h.CreateTypeAttr("linear")
    h.CreateCurveVertexCountsAttr(Vt.IntArray([int(c) for c in groom.counts]))
    h.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(groom.rest.astype(np.float32)))
    h.CreateWidthsAttr(Vt.FloatArray([0.01]))
    h.GetPrim().ApplyAPI(tokens.INTERPOLATION_API)
    if guides_target:
        h.GetPrim().CreateRelationship(tokens.GUIDES).SetTargets([guides_target])
    if clump_blend is not None:
        UsdGeom.PrimvarsAPI(h).CreatePrimvar(tokens.CLUMP_BLEND.removeprefix("primvars:"),
                                             Sdf.ValueTypeNames.FloatArray, blend_interp).Set(
            Vt.FloatArray([float(b) for b in np.atleast_1d(clump_blend)]))
    stage.GetRootLayer().Save()
    return path


def read_output(path, prim="/World/Groom/Hair"):
    """{frame: (P, 3) float64} from an output layer."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path))  # never a cached copy
    attr = Sdf.Path(prim).AppendProperty("points")
    return {int(t): np.asarray(layer.QueryTimeSample(attr, t), dtype=np.float64) for t in layer.ListTimeSamplesForPath(attr)}


def matrix(R, t):
    """Row-vector Gf.Matrix4d for the column-vector rotation R and translation t."""
    m = np.eye(4)
    m[:3, :3] = R.T
    m[3, :3] = t
    return Gf.Matrix4d(m.tolist())


def edit(path, fn):
    """Open the stage at path, run fn(stage), save its root layer."""
    stage = Usd.Stage.Open(str(path))
    fn(stage)
    stage.GetRootLayer().Save()


def run_cli(*args, **kw):
    """`python -m usdhair ARGS` in a subprocess -> CompletedProcess with text stdout/stderr."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "usdhair", *map(str, args)], capture_output=True, text=True, **kw)


class Snapshot:
    """The bytes of every file under some folders, to show that a refused run changed nothing."""

    def __init__(self, *folders):
        self.folders = [Path(f) for f in folders]
        self.files = self._read()

    def _read(self):
        return {p: p.read_bytes() for f in self.folders for p in sorted(f.rglob("*")) if p.is_file()}

    def assert_unchanged(self):
        now = self._read()
        assert sorted(set(now) - set(self.files)) == [], "files added"
        assert sorted(set(self.files) - set(now)) == [], "files removed"
        assert [p for p in now if now[p] != self.files[p]] == [], "files changed"


def assert_refused(done, snapshot, *mentions):
    """done: a CompletedProcess of the CLI that must have refused its input cleanly: exit 1, no
    traceback, its last stderr line the one `usdhair: error:` line (naming each of `mentions`),
    and every file under the snapshot's folders byte-for-byte as before."""
    err = done.stderr.strip().splitlines()
    assert done.returncode == 1, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr
    errors = [line for line in err if line.startswith("usdhair: error:")]
    assert len(errors) == 1 and err[-1] == errors[0], done.stderr
    for m in mentions:
        assert str(m) in errors[0], (m, errors[0])
    snapshot.assert_unchanged()
