"""A screenshot of the add-on in Blender's window, for docs/: the GraMMaR tab beside a result.

    bash scripts/panel_screenshot.sh RESULT.npz OUT.png      (Xvfb, xdotool and Blender 3.4)

It imports RESULT (a `grammar fit` result) with the add-on, opens the 3D View's sidebar, frames the
person at the middle frame and after $GRAMMAR_SCREENSHOT_DELAY seconds saves the window to OUT.png
and quits. With $GRAMMAR_SCREENSHOT_RETARGET set, it also adds Rigify's basic human metarig,
proposes its bone map and retargets the result onto it, so the Retarget panel shows the bone-map
list and the report. Blender 3.4 has no Python switch for the sidebar's tab, nor for the splash screen:
panel_screenshot.sh clicks them away with xdotool meanwhile.
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from blender_env import install_addon  # noqa: E402

result, out = sys.argv[sys.argv.index("--") + 1:][:2]
DELAY = float(os.environ.get("GRAMMAR_SCREENSHOT_DELAY", "8"))


def setup():
    install_addon()
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    bpy.ops.grammar.import_track(filepath=os.path.abspath(result))
    if os.environ.get("GRAMMAR_SCREENSHOT_RETARGET"):
        retarget_onto_metarig()
    scene = bpy.context.scene
    scene.frame_set((scene.frame_start + scene.frame_end) // 2)
    window = bpy.context.window_manager.windows[0]
    for area in window.screen.areas:
        if area.type == "VIEW_3D":
            space = area.spaces.active
            space.show_region_ui = True
            space.shading.type = "SOLID"
            space.shading.color_type = "MATERIAL"
            space.overlay.show_floor = False
            region = next(r for r in area.regions if r.type == "WINDOW")
            from mathutils import Euler
            space.region_3d.view_rotation = Euler((1.25, 0.0, 0.75)).to_quaternion()
            with bpy.context.temp_override(window=window, screen=window.screen, area=area, region=region):
                bpy.ops.view3d.view_selected()
            space.region_3d.view_distance *= 1.6
    bpy.app.timers.register(shoot, first_interval=DELAY)
    return None


def retarget_onto_metarig():
    import addon_utils
    addon_utils.enable("rigify", default_set=True)
    source = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    bpy.ops.object.armature_basic_human_metarig_add()
    rig = bpy.context.object
    bpy.ops.object.mode_set(mode="OBJECT")
    rig.location.x += 1.0
    s = bpy.context.scene.grammar
    s.retarget_source, s.retarget_target = source, rig
    bpy.ops.grammar.propose_bone_map()
    s.bone_map_index = 7
    bpy.ops.grammar.retarget()
    for o in bpy.context.view_layer.objects:
        o.select_set(o in (source, rig))


def shoot():
    window = bpy.context.window_manager.windows[0]
    with bpy.context.temp_override(window=window, screen=window.screen, area=window.screen.areas[0]):
        bpy.ops.screen.screenshot(filepath=os.path.abspath(out))
    print(f"wrote {out}")
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(setup, first_interval=1.0)
