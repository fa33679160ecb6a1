"""Blender side of samples/render_gallery.py: run by a Python that has Blender's bpy module.

    python cycles_job.py JOBS.json

JOBS.json is a list of jobs, each {"usd": the layered root (shot + resolve output), "camera": the
camera prim's name, "frame", "size", "samples", "target": where the lights aim (Blender's world
space), "beauty": PNG path (or null: the coverage pass only), "mask": PNG path or null, "cutaway":
true for a cross-section camera, and optionally "threads" (default 1), "samples", "bounces"
(default 4), "denoise" (default true), "motion_blur" and "shutter" (frames, centred on the frame)}.
For each job: a fresh scene, the stage imported by Blender's own USD importer (hair as a Curves
object, cameras, meshes), the hair shaded with the Principled Hair BSDF (melanin, with per-strand
random colour and roughness), skin and cloth on the meshes, three lights placed about the camera,
rendered with Cycles (denoised with OpenImageDenoise); then, when asked, a coverage pass of the
same camera: hair emitting white, everything else a holdout, no bounces, so a pixel's value is the
fraction of it covered by hair. Prints one "RESULT {json}" line per job with the seconds each
render took.
"""

import json
import sys
import time

import bpy
from mathutils import Vector

SKIN = (0.80, 0.56, 0.45)
CLOTH = (0.16, 0.19, 0.26)


def _material(name):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    return mat, nodes, mat.node_tree.links, out


def hair_material():
    mat, nodes, links, out = _material("hair")
    bsdf = nodes.new("ShaderNodeBsdfHairPrincipled")
    bsdf.parametrization = "MELANIN"
    bsdf.inputs["Melanin"].default_value = 0.55
    bsdf.inputs["Melanin Redness"].default_value = 0.65
    bsdf.inputs["Roughness"].default_value = 0.28
    bsdf.inputs["Radial Roughness"].default_value = 0.35
    bsdf.inputs["Coat"].default_value = 0.0
    bsdf.inputs["Random Color"].default_value = 0.35      # melanin varied per strand (Hair Info random)
    bsdf.inputs["Random Roughness"].default_value = 0.25
    links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def surface_material(name, color, roughness, subsurface=0.0):
    mat, nodes, links, out = _material(name)
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if subsurface:
        bsdf.inputs["Subsurface Weight"].default_value = subsurface
        bsdf.inputs["Subsurface Radius"].default_value = (1.0, 0.35, 0.2)
        bsdf.inputs["Subsurface Scale"].default_value = 0.004
    links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def cutaway_material():
    mat, nodes, links, out = _material("cutaway")
    bsdf = nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = (*CLOTH, 1.0)
    inside = nodes.new("ShaderNodeEmission")
    inside.inputs["Color"].default_value = (0.3, 0.3, 0.33, 1.0)
    inside.inputs["Strength"].default_value = 0.25
    mix = nodes.new("ShaderNodeMixShader")
    links.new(nodes.new("ShaderNodeNewGeometry").outputs["Backfacing"], mix.inputs["Fac"])
    links.new(bsdf.outputs[0], mix.inputs[1])
    links.new(inside.outputs[0], mix.inputs[2])
    links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


def emission_material(name, strength):
    mat, nodes, links, out = _material(name)
    if strength > 0:
        em = nodes.new("ShaderNodeEmission")
        em.inputs["Strength"].default_value = strength
        links.new(em.outputs[0], out.inputs["Surface"])
    else:
        links.new(nodes.new("ShaderNodeHoldout").outputs[0], out.inputs["Surface"])
    return mat


def assign(obj, mat):
    obj.data.materials.clear()
    obj.data.materials.append(mat)


def add_light(name, kind, location, target, energy, size, color=(1.0, 1.0, 1.0)):
    data = bpy.data.lights.new(name, kind)
    data.energy = energy
    data.color = color
    if kind == "AREA":
        data.size = size
    else:
        data.angle = size
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    return obj


def lights_about(camera, target):
    """A warm key above and to the side of the camera, a cool fill on the other side, and a strong
    rim light behind the subject (the hair's highlights), all aimed at `target`."""
    eye = camera.matrix_world.translation
    view = (Vector(target) - eye)
    dist = view.length
    fwd = view.normalized()
    up = Vector((0.0, 0.0, 1.0))
    side = fwd.cross(up).normalized()
    key = Vector(target) - fwd * dist * 0.9 + side * dist * 0.55 + up * dist * 0.6
    fill = Vector(target) - fwd * dist * 0.8 - side * dist * 0.7 + up * dist * 0.1
    rim = Vector(target) + fwd * dist * 0.8 - side * dist * 0.3 + up * dist * 0.7
    scale = dist * dist
    add_light("key", "AREA", key, target, 28.0 * scale, 0.5 * dist, (1.0, 0.95, 0.88))
    add_light("fill", "AREA", fill, target, 6.0 * scale, 0.8 * dist, (0.85, 0.9, 1.0))
    add_light("rim", "AREA", rim, target, 40.0 * scale, 0.3 * dist, (1.0, 0.97, 0.92))


def setup(job):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.wm.usd_import(filepath=job["usd"], import_cameras=True, import_lights=False, import_materials=False,
                          import_guide=False, set_frame_range=True)
    scene.frame_set(int(job["frame"]))
    cams = {o.name: o for o in scene.objects if o.type == "CAMERA"}
    if job["camera"] not in cams:
        raise SystemExit(f"no camera {job['camera']} in {job['usd']} (has {sorted(cams)})")
    scene.camera = cams[job["camera"]]
    bpy.context.view_layer.update()
    hair = [o for o in scene.objects if o.type == "CURVES"]
    fixed = [o.name for o in hair if _constant_width_fix(o)]
    meshes = [o for o in scene.objects if o.type == "MESH"]
    # The subject: the hair's bounding box centre, as Blender evaluated it at this frame.
    target = Vector(job["target"])
    return scene, hair, meshes, target, fixed


def _constant_width_fix(obj):
    """Blender 5.0.1's USD importer reads a constant `widths` (one value for the whole prim) into the
    first point's radius only and leaves the others uninitialized (any value, often 1e30 and more:
    hairs as wide as the frame). When the radii are not all finite and plausible, give every point
    the first one (the constant). Returns whether it did."""
    import numpy as np

    radius = obj.data.attributes.get("radius")
    if radius is None or not len(radius.data):
        return False
    r = np.empty(len(radius.data), np.float32)
    radius.data.foreach_get("value", r)
    if np.isfinite(r).all() and (r >= 0).all() and r.max() <= 100.0 * max(r[0], 1e-12):
        return False
    radius.data.foreach_set("value", np.full(len(r), r[0], np.float32))
    obj.data.update_tag()
    return True


def render_settings(scene, job, samples, bounces):
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.device = "CPU"
    cy.samples = samples
    cy.use_adaptive_sampling = True
    cy.adaptive_threshold = 0.03
    cy.max_bounces = bounces
    cy.diffuse_bounces = min(bounces, 2)
    cy.glossy_bounces = min(bounces, 2)
    cy.transmission_bounces = bounces
    cy.transparent_max_bounces = 8
    cy.caustics_reflective = cy.caustics_refractive = False
    cy.use_denoising = False
    scene.cycles_curves.shape = "RIBBONS"   # flat ribbons facing the camera: cheaper than 3D tubes
    scene.render.threads_mode = "FIXED"
    scene.render.threads = job.get("threads", 1)
    scene.render.resolution_x = scene.render.resolution_y = job["size"]
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.use_persistent_data = False


def beauty(scene, hair, meshes, target, job):
    render_settings(scene, job, job["samples"], job.get("bounces", 4))
    scene.cycles.use_denoising = job.get("denoise", True)
    scene.cycles.denoiser = "OPENIMAGEDENOISE"
    scene.view_settings.view_transform = "AgX"
    scene.view_settings.look = "AgX - Base Contrast"
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.035, 0.04, 0.05, 1.0)
    scene.world = world
    skin = surface_material("skin", SKIN, 0.45, subsurface=0.0)
    scalp = surface_material("scalp", (0.42, 0.28, 0.2), 0.6)
    cloth = surface_material("cloth", CLOTH, 0.8)
    for o in meshes:
        assign(o, cloth if o.name == "Shoulders" else scalp if o.name == "Scalp" else skin)
        if job.get("cutaway") and o.name == "Shoulders":
            # A cross-section (the camera's near plane cuts the body): the body casts no shadow, so
            # the hair inside it is lit, and its inside shows as a flat grey cut.
            o.visible_shadow = False
            assign(o, cutaway_material())
    mat = hair_material()
    for o in hair:
        assign(o, mat)
    lights_about(scene.camera, target)
    # Motion blur (job "motion_blur"): Cycles evaluates the scene across the shutter, centred on the
    # frame; the hair's Mesh Sequence Cache modifier (the importer's, for an animated prim) reads
    # the resolve output's subframe samples there (USD interpolates between them).
    scene.render.use_motion_blur = bool(job.get("motion_blur"))
    scene.render.motion_blur_shutter = job.get("shutter", 0.5)
    scene.render.motion_blur_position = "CENTER"
    scene.render.filepath = job["beauty"]
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t


def mask(scene, hair, meshes, job):
    """The coverage pass: hair emits 1, every mesh is a holdout, the world is black."""
    render_settings(scene, job, max(8, job["samples"] // 2), 0)
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    for light in [o for o in scene.objects if o.type == "LIGHT"]:
        bpy.data.objects.remove(light)
    white, hole = emission_material("coverage", 1.0), emission_material("holdout", 0.0)
    for o in meshes:
        assign(o, hole)
    for o in hair:
        assign(o, white)
    scene.render.image_settings.color_depth = "16"
    scene.render.image_settings.color_mode = "BW"
    scene.render.filepath = job["mask"]
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - t


def main():
    jobs = json.loads(open(sys.argv[-1]).read())
    for job in jobs:
        t = time.perf_counter()
        scene, hair, meshes, target, fixed = setup(job)
        result = {"beauty": job["beauty"], "import_seconds": round(time.perf_counter() - t, 2), "width_fix": fixed,
                  "curves": sum(len(o.data.curves) for o in hair)}
        if job.get("beauty"):
            result["render_seconds"] = round(beauty(scene, hair, meshes, target, job), 1)
        else:  # the coverage pass alone (its world and settings made here)
            scene.world = bpy.data.worlds.new("world")
            scene.world.use_nodes = True
        if job.get("mask"):
            result["mask_seconds"] = round(mask(scene, hair, meshes, job), 1)
        print("RESULT " + json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
