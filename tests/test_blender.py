"""A USD client nobody here wrote reads a resolved output: Blender's Python module (bpy).

Skipped unless bpy can be imported, by this interpreter or by the one named in
USDHAIR_BPY_PYTHON (bpy bundles its own USD, so a separate virtualenv is the usual setup):

    python3.11 -m venv /tmp/bpy && /tmp/bpy/bin/pip install bpy
    USDHAIR_BPY_PYTHON=/tmp/bpy/bin/python python -m pytest tests/test_blender.py
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import Groom, read_output, wave, write_stage
import usdhair

IMPORT = r'''
import json, sys
import bpy
path, frames = sys.argv[-2], json.loads(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=path)
objs = [o for o in bpy.context.scene.objects if o.type in ("CURVES", "CURVE") and o.name.startswith("Hair")]
out = {"types": [o.type for o in bpy.context.scene.objects], "frames": {}}
for f in frames:
    bpy.context.scene.frame_set(f)
    deps = bpy.context.evaluated_depsgraph_get()
    ev = objs[0].evaluated_get(deps)
    if ev.type == "CURVES":
        pts = [tuple(p.position) for p in ev.data.points]
    else:
        pts = [tuple(p.co[:3]) for s in ev.data.splines for p in s.points]
    out["frames"][str(f)] = pts  # object space: Blender puts up-axis and unit conversion on the object
print("RESULT" + json.dumps(out))
'''


def bpy_python():
    candidates = [os.environ.get("USDHAIR_BPY_PYTHON"), sys.executable]
    for python in filter(None, candidates):
        found = subprocess.run([python, "-c", "import bpy"], capture_output=True)
        if found.returncode == 0:
            return python
    return None


def test_blender_reads_the_animated_curves(tmp_path):
    python = bpy_python()
    if python is None:
        pytest.skip("Blender's bpy module is not installed here; set USDHAIR_BPY_PYTHON to a Python that has it")
    g = Groom(hairs=12)
    moved = wave(g.guides, amount=0.8).reshape(-1, 3)
    shot = write_stage(tmp_path / "shot.usda", g, frames={1: g.guide_rest, 2: moved})
    usdhair.resolve(shot, tmp_path / "hair.usdc", layer_onto=shot)
    expected = read_output(tmp_path / "hair.usdc")
    done = subprocess.run([python, "-c", IMPORT, str(tmp_path / "shot_hair.usda"), json.dumps([1, 2])],
                          capture_output=True, text=True, timeout=600)
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT")]
    assert line, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads(line[0][len("RESULT"):])
    for f in (1, 2):
        got = np.asarray(result["frames"][str(f)])
        assert got.shape == expected[f].shape
        np.testing.assert_allclose(got, expected[f], atol=1e-4)
    assert not np.allclose(np.asarray(result["frames"]["1"]), np.asarray(result["frames"]["2"]))
