"""The peer of bench.py --peer: Blender's Interpolate Curves geometry node on the same counts.

Run by bench.py in an interpreter that has `bpy` (Blender as a Python module, e.g. bpy 5.0.1 in
its own virtualenv; USDHAIR_BPY_PYTHON names it):

    python peer_blender.py ARRAYS.npz FRAMES_JSON

ARRAYS.npz holds `guides` (F, G, K, 3) float32, the guide curves at F frames (frame 0 is rest),
and `roots` (H, 3) float32, the render hair roots. A Curves object carries the guides and a
geometry-nodes modifier: Interpolate Curves (guides = the object's own curves, points = a point
cloud of the roots (a vertex-only mesh through Mesh to Points), guide up / point up = +y, no group ids, max neighbors 3, as usdhair's
three guides per hair) -> H curves of K points. Each timed frame writes that frame's guide positions
into the Curves data (the simulated input changes) and evaluates the depsgraph: the node runs
in full (compute only: no USD read or write). Prints one line RESULT{json}: per-frame seconds,
the output's point count, Blender's version and thread count.
"""

import json
import sys
import time

import bpy
import numpy as np


def build(guides_rest, roots):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    G, K, _ = guides_rest.shape
    curves = bpy.data.hair_curves.new("Guides")
    curves.add_curves([K] * G)
    curves.position_data.foreach_set("vector", guides_rest.reshape(-1).astype(np.float32))
    obj = bpy.data.objects.new("Guides", curves)
    bpy.context.scene.collection.objects.link(obj)

    mesh = bpy.data.meshes.new("Roots")  # vertices only; Mesh to Points makes them a point cloud
    mesh.vertices.add(len(roots))
    mesh.vertices.foreach_set("co", roots.reshape(-1).astype(np.float32))
    cloud_obj = bpy.data.objects.new("Roots", mesh)
    bpy.context.scene.collection.objects.link(cloud_obj)

    tree = bpy.data.node_groups.new("Interpolate", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = tree.nodes, tree.links
    inp, out = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    info = nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = cloud_obj
    to_points = nodes.new("GeometryNodeMeshToPoints")
    links.new(info.outputs["Geometry"], to_points.inputs["Mesh"])
    interp = nodes.new("GeometryNodeInterpolateCurves")
    for name in ("Guide Up", "Point Up"):
        interp.inputs[name].default_value = (0.0, 1.0, 0.0)
    interp.inputs["Max Neighbors"].default_value = 3
    links.new(inp.outputs[0], interp.inputs["Guide Curves"])
    links.new(to_points.outputs["Points"], interp.inputs["Points"])
    links.new(interp.outputs["Curves"], out.inputs[0])
    mod = obj.modifiers.new("Interpolate", "NODES")
    mod.node_group = tree
    return obj, curves


def main():
    arrays, frames = sys.argv[-2], json.loads(sys.argv[-1])
    data = np.load(arrays)
    guides, roots = data["guides"], data["roots"]
    obj, curves = build(guides[0], roots)

    def evaluate(f):
        curves.position_data.foreach_set("vector", guides[f].reshape(-1))
        curves.update_tag()
        deps = bpy.context.evaluated_depsgraph_get()
        deps.update()
        return obj.evaluated_get(deps)

    def positions(ev):
        p = np.empty(len(ev.data.points) * 3, dtype=np.float32)
        ev.data.attributes["position"].data.foreach_get("vector", p)
        return p.reshape(-1, 3)

    rest = positions(evaluate(0))  # warm-up (and the output's size)
    count = len(rest)
    seconds = []
    for f in frames:
        t = time.perf_counter()
        ev = evaluate(f)
        seconds.append(time.perf_counter() - t)
    moved = float(np.abs(positions(ev) - rest).mean())  # the node really re-ran on the moved guides
    print("RESULT" + json.dumps({"seconds": seconds, "points": count, "curves": int(len(roots)), "mean_moved": moved,
                                 "blender": bpy.app.version_string,
                                 "threads": bpy.context.scene.render.threads}))


if __name__ == "__main__":
    main()
