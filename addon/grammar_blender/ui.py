"""The GraMMaR tab in the 3D View's sidebar."""
from __future__ import annotations

import bpy

from . import ops


class GRAMMAR_PT_reconstruct(bpy.types.Panel):
    bl_label = "GraMMaR"
    bl_idname = "GRAMMAR_PT_reconstruct"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "GraMMaR"

    def draw(self, context):
        layout = self.layout
        s = context.scene.grammar
        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(s, "input_path", text="")
        row.operator(ops.GRAMMAR_OT_import_track.bl_idname, text="", icon="IMPORT")
        if s.input_info:
            col.label(text=s.input_info, icon="ERROR" if s.input_info.startswith("Error") else "INFO")

        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "input_format")
        if s.input_format == "JOINTS3D":
            layout.prop(s, "ground")
        elif s.input_format == "VIDEO":  # the video knows its size; it shows behind the camera
            layout.prop(s, "person")
            layout.prop(s, "focal_length")
            layout.prop(s, "person_height")
        else:  # 2D keypoints: the ground is found; the camera needs the video's size
            sub = layout.column(align=True)
            sub.prop(s, "image_width")
            sub.prop(s, "image_height")
            layout.prop(s, "focal_length")
            layout.prop(s, "person_height")
            layout.prop(s, "video_path")
        layout.prop(s, "prior")
        layout.prop(s, "quality")
        layout.prop(s, "body_model_path")
        layout.prop(s, "use_frame_range")
        if s.use_frame_range:
            sub = layout.column(align=True)
            sub.prop(s, "frame_start")
            sub.prop(s, "frame_end")

        if ops.job_running():
            col = layout.column()
            col.use_property_split = False
            row = col.row()
            row.enabled = False
            row.prop(s, "progress", text=s.status or "working", slider=True)
            col.operator(ops.GRAMMAR_OT_cancel.bl_idname, icon="CANCEL")
        else:
            layout.operator(ops.GRAMMAR_OT_reconstruct.bl_idname, icon="ARMATURE_DATA")
            self.draw_refit(context, layout)

    def draw_refit(self, context, layout):
        """Re-fit the timeline's preview range of the active result with the settings above."""
        obj = context.view_layer.objects.active
        collection = obj.users_collection[0] if obj is not None and obj.users_collection else None
        if collection is None or "grammar_input" not in collection or obj.type != "ARMATURE":
            return
        scene = context.scene
        if not scene.use_preview_range:
            layout.label(text="Re-fit frames: set a preview range (Ctrl P in the timeline)", icon="INFO")
            return
        start, end = scene.frame_preview_start, scene.frame_preview_end
        op = layout.operator(ops.GRAMMAR_OT_reconstruct.bl_idname, text=f"Re-fit Frames {start}-{end}",
                             icon="FILE_REFRESH")
        op.replace_in, op.frame_start, op.frame_end = collection.name, start, end


classes = (GRAMMAR_PT_reconstruct,)


def register():
    for c in classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
