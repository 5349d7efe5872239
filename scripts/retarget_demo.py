"""The retarget picture for the README: a GraMMaR result beside a Rigify character it drives,
from the side, on the ground (Blender's Workbench, no GPU).

    blender -b --factory-startup --python scripts/retarget_demo.py -- OUT.png [SCENE.blend]

Fits the shipped CMU walk with 4 cm of noise (draft), generates Rigify's basic human rig, gives it
a low-poly body (a tube per deform bone), retargets the result onto it with the feet locked,
moves the character 1.3 m ahead along the walk so that the two stand apart in the side view, and
renders the middle frame. Prints the retarget report; SCENE.blend keeps the scene.
"""
import os
import sys

import addon_utils
import bpy
import numpy as np
from mathutils import Vector

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from blender_env import ROOT, install_addon  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
out, blend = os.path.abspath(args[0]), (os.path.abspath(args[1]) if len(args) > 1 else "")
AHEAD = 1.3  # m, the character's offset along the walk


def fitted_walk(addon):
    import grammar
    clean = grammar.convert_bvh(str(ROOT / "examples" / "cmu_01_01_walk.bvh")).clip.joints
    noisy = clean + np.random.default_rng(0).normal(0.0, 0.04, clean.shape)
    result = grammar.fit_joints3d(noisy, 30.0, quality="draft")
    return addon.api.write(result, "walk", 1).objects["walk_armature"]


def rigify_character():
    bpy.ops.object.armature_basic_human_metarig_add()
    meta = bpy.context.object
    bpy.ops.object.mode_set(mode="OBJECT")
    before = set(bpy.data.objects)
    bpy.ops.pose.rigify_generate()
    rig = next(o for o in set(bpy.data.objects) - before if o.type == "ARMATURE")
    bpy.data.objects.remove(meta)
    return rig


def tube_body(rig) -> bpy.types.Object:
    """A low-poly body: a tube per deform bone, each bound rigidly to its bone."""
    verts, faces, groups = [], [], []
    for b in rig.data.bones:
        if not b.use_deform or not b.name.startswith("DEF-") or "breast" in b.name or "pelvis" in b.name:
            continue
        head, tail = np.array(b.head_local), np.array(b.tail_local)
        r = 0.11 if "spine" in b.name and not b.name.endswith((".004", ".005", ".006")) else 0.045
        if b.name == "DEF-spine.006":  # the head
            r = 0.1
        axis = (tail - head) / max(1e-9, np.linalg.norm(tail - head))
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(axis, u)
        base = len(verts)
        for centre, radius in ((head, r), (tail, 0.85 * r)):
            for k in range(8):
                a = 2 * np.pi * k / 8
                verts.append(tuple(centre + radius * (np.cos(a) * u + np.sin(a) * v)))
        faces += [(base + k, base + (k + 1) % 8, base + 8 + (k + 1) % 8, base + 8 + k) for k in range(8)]
        faces += [tuple(base + k for k in reversed(range(8))), tuple(base + 8 + k for k in range(8))]
        groups.append((b.name, base, len(verts)))
    mesh = bpy.data.meshes.new("character_body")
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new("character_body", mesh)
    bpy.context.scene.collection.objects.link(obj)
    for name, begin, end in groups:
        obj.vertex_groups.new(name=name).add(list(range(begin, end)), 1.0, "REPLACE")
    obj.parent = rig
    obj.modifiers.new("Armature", "ARMATURE").object = rig
    material = bpy.data.materials.new("character_body")
    material.diffuse_color = (0.35, 0.55, 0.85, 1.0)
    mesh.materials.append(material)
    return obj


def render(source, rig):
    scene = bpy.context.scene
    frame = (scene.frame_start + scene.frame_end) // 2
    scene.frame_set(frame)
    pelvis = source.matrix_world @ source.pose.bones["pelvis"].head
    bpy.ops.mesh.primitive_plane_add(size=12.0, location=(pelvis.x, pelvis.y, 0.0))
    floor = bpy.context.object
    floor.data.materials.append(bpy.data.materials.new("floor"))
    floor.data.materials[0].diffuse_color = (0.45, 0.5, 0.55, 1.0)
    for o in bpy.data.objects:  # the result's own ground square is under the floor
        if o.name.endswith("_ground"):
            o.hide_render = True
    cam = bpy.data.objects.new("side", bpy.data.cameras.new("side"))
    scene.collection.objects.link(cam)
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = 4.2
    centre = Vector((pelvis.x, pelvis.y - AHEAD / 2, 0.95))
    cam.location = centre + Vector((7.0, 0.0, 0.25))
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    scene.world = scene.world or bpy.data.worlds.new("sky")
    scene.world.color = (0.32, 0.34, 0.38)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "MATERIAL"
    scene.display.shading.show_shadows = True
    scene.render.resolution_x, scene.render.resolution_y = 1200, 640
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)


def main():
    addon = install_addon()
    addon_utils.enable("rigify", default_set=True)
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    source = fitted_walk(addon)
    rig = rigify_character()
    tube_body(rig)
    addon.retarget(source, rig)
    print("retarget report:", addon.retarget_report(rig))
    rig.location.y -= AHEAD
    render(source, rig)
    print(f"wrote {out}")
    if blend:
        bpy.ops.wm.save_as_mainfile(filepath=blend)


main()
