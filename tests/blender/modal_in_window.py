"""The Reconstruct button's own path, which needs a window (modal operators do not run under
`blender -b`): run by tests/python/test_blender_window.py in Blender 3.4 on a virtual screen.

    xvfb-run blender --factory-startup --python tests/blender/modal_in_window.py -- TRACK REPORT.json

Invokes bpy.ops.grammar.reconstruct as a click does, watches its progress, cancels it (the
panel's Cancel button), checks that the scene is as it was, then invokes it again, lets it finish
and undoes it. Everything it saw goes to REPORT.json; the caller judges it.
"""
# The 120 s limit is far above a reconstruction of the short test track (seconds); progress 30 is
# where the rollout starts on the bar.
import json
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
from blender_env import install_addon  # noqa: E402

track, report_path = sys.argv[sys.argv.index("--") + 1:][:2]
report = {"steps": []}
state = {}


def context():
    window = bpy.context.window_manager.windows[0]
    area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
    region = next(r for r in area.regions if r.type == "WINDOW")
    return bpy.context.temp_override(window=window, screen=window.screen, area=area, region=region)


def names():
    return sorted(o.name for o in bpy.data.objects)


def finish(error=None):
    if error:
        report["error"] = error
    with open(report_path, "w") as f:
        json.dump(report, f, indent=1)
    bpy.ops.wm.quit_blender()


def step(name, **values):
    report["steps"].append(dict(name=name, t=round(time.time() - state["t0"], 2), **values))


def start():
    try:
        addon = install_addon()
        state["ops"] = addon.ops
        state["t0"] = time.time()
        bpy.context.scene.grammar.input_path = os.path.abspath(track)
        bpy.context.scene.grammar.quality = "DRAFT"
        state["before"] = names()
        with context():
            bpy.ops.ed.undo_push(message="before")
            result = bpy.ops.grammar.reconstruct("INVOKE_DEFAULT")
        step("invoked", result=sorted(result), running=state["ops"].job_running())
        state["phase"] = "first"
        bpy.app.timers.register(watch, first_interval=0.2)
    except Exception as e:  # noqa: BLE001 - everything goes to the report
        finish(f"start: {e!r}")
    return None


def watch():
    try:
        s = bpy.context.scene.grammar
        ops = state["ops"]
        elapsed = time.time() - state["t0"]
        if elapsed > 120:
            finish("timed out")
            return None
        if state["phase"] == "first":
            if s.progress > 30 and ops.job_running():  # into the rollout: cancel from the panel
                step("progress", progress=s.progress, status=s.status)
                with context():
                    bpy.ops.grammar.cancel()
                state["phase"] = "cancelling"
            return 0.1
        if state["phase"] == "cancelling":
            if ops.job_running():
                return 0.1
            step("cancelled", objects_unchanged=names() == state["before"], progress=s.progress)
            with context():
                result = bpy.ops.grammar.reconstruct("INVOKE_DEFAULT")
            step("invoked again", result=sorted(result))
            state["phase"] = "second"
            return 0.2
        if state["phase"] == "second":
            if ops.job_running() or "track_armature" not in names():
                return 0.2
            step("finished", objects=names(), frames=[bpy.context.scene.frame_start, bpy.context.scene.frame_end])
            with context():
                bpy.ops.ed.undo()
            step("undone", objects_unchanged=names() == state["before"])
            finish()
            return None
    except Exception as e:  # noqa: BLE001
        finish(f"watch: {e!r}")
    return None


bpy.app.timers.register(start, first_interval=1.0)
