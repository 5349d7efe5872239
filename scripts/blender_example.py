"""The main job's Blender part, run headless by scripts/run_example.sh:

    blender -b --factory-startup --python-exit-code 1 --python scripts/blender_example.py -- TRACK OUT_DIR \
        [format=openpose width=1920 height=1080 focal=1400 | format=video]

Installs the built add-on, reconstructs TRACK with the Reconstruct operator (as the button does,
synchronously here), then writes OUT_DIR/<name>.blend and OUT_DIR/<name>_preview.png (front, or
for 2D keypoints or a video the camera's view, over the video's frame where there is one, and
side views on the ground), and says how long it all took. The key=value settings are the panel's
for 2D keypoint tracks; format=video takes a video file, the person detected first."""
import os
import sys
import time

started = time.perf_counter()

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from blender_env import install_addon  # noqa: E402

args = sys.argv[sys.argv.index("--") + 1:]
track, out = args[:2]
settings = dict(a.split("=", 1) for a in args[2:])
addon = install_addon()
bpy.ops.wm.read_homefile(use_empty=True)  # an empty scene; the add-on stays enabled
s = bpy.context.scene.grammar
s.input_format = settings.get("format", "joints3d").upper()
s.image_width, s.image_height = int(settings.get("width", 0)), int(settings.get("height", 0))
s.focal_length = float(settings.get("focal", 0))
name = os.path.splitext(os.path.basename(track.rstrip("/")))[0]
if bpy.ops.grammar.reconstruct(filepath=os.path.abspath(track), name=name) != {"FINISHED"}:
    sys.exit(f"blender_example: reconstructing {track} failed")
collection = bpy.data.collections[name]
os.makedirs(out, exist_ok=True)
preview = addon.render_preview(collection, os.path.join(out, f"{name}_preview.png"))
blend = os.path.abspath(os.path.join(out, f"{name}.blend"))
bpy.ops.wm.save_as_mainfile(filepath=blend)
print(f"wrote {blend} and {preview}: {time.perf_counter() - started:.1f} s in Blender {bpy.app.version_string}")
