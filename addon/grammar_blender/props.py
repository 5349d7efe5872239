"""The add-on's settings: one PropertyGroup on the scene (`scene.grammar`)."""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

PRIOR_ITEMS = [
    ("GRAMMAR", "GraMMaR", "The ground-aware motion prior (joint-to-ground distances and their rates)"),
    ("HUMOR", "HuMoR baseline", "The same fit with the motion prior alone, no ground interaction"),
    ("NONE", "None", "The per-frame initialiser only: fastest, least clean"),
]
GROUND_ITEMS = [
    ("KNOWN", "Known: z = 0", "The track's ground is the plane z = 0"),
    ("ESTIMATE", "Estimate", "Find a level floor under the track (the height its toes keep)"),
]
QUALITY_ITEMS = [
    ("DRAFT", "Draft", "About 3x faster than Standard, a little less accurate"),
    ("STANDARD", "Standard", "The settings of the published results"),
    ("HIGH", "High", "Twice as many optimiser iterations"),
]


def _input_changed(self, context):
    from . import api
    self.input_info = ""
    if not self.input_path:
        return
    try:
        track, _, _ = api.read_track(self.input_path)
    except ValueError as e:
        self.input_info = f"Error: {e}"
        return
    kind = "result" if track.is_result else "3D joints"
    self.input_info = f"{kind}, {track.num_frames} frames at {track.fps:g} fps"
    self.input_frames = track.num_frames


class GRAMMAR_PG_settings(bpy.types.PropertyGroup):
    input_path: StringProperty(name="Track", subtype="FILE_PATH", update=_input_changed,
                               description="3D joint track (.npz, .csv) or a result of `grammar fit`")
    input_info: StringProperty(name="Track info", default="")
    input_frames: IntProperty(name="Track frames", default=0, min=0)
    prior: EnumProperty(name="Prior", items=PRIOR_ITEMS, default="GRAMMAR")
    ground: EnumProperty(name="Ground", items=GROUND_ITEMS, default="KNOWN")
    quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="STANDARD")
    use_frame_range: BoolProperty(name="Frame Range", default=False,
                                  description="Reconstruct only some of the track's frames")
    frame_start: IntProperty(name="Start", default=1, min=1, description="First track frame (1 is the first)")
    frame_end: IntProperty(name="End", default=1, min=1, description="Last track frame")
    progress: FloatProperty(name="Progress", subtype="PERCENTAGE", min=0, max=100, default=0)
    status: StringProperty(name="Status", default="")


classes = (GRAMMAR_PG_settings,)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.grammar = bpy.props.PointerProperty(type=GRAMMAR_PG_settings)


def unregister():
    del bpy.types.Scene.grammar
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
