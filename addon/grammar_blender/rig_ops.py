"""Operators and the panel for carrying a result onto the animator's own rig: propose, edit,
save and load the bone map, retarget, and export FBX or BVH. Thin wrappers over rig.py that
turn errors into reports; they work from the UI and from scripts and `blender -b` alike:

    bpy.ops.grammar.retarget(source="walk_armature", target="rig")
    bpy.ops.grammar.export_motion(object="rig", filepath="/tmp/walk.fbx")
"""
from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from grammar import rig_retarget as rr

from . import rig as rt
from .scene import JOINT_NAMES

FEET_ERROR_WARNING = 3.0  # per cent of leg length: above it the report warns


def panel_map(settings) -> dict:
    """The panel's bone map as {joint: bone}, entries without a bone left out."""
    return {item.joint: item.bone for item in settings.bone_map if item.bone}


def fill_panel_map(settings, bone_map: dict) -> None:
    settings.bone_map.clear()
    for joint in JOINT_NAMES:
        item = settings.bone_map.add()
        item.joint, item.bone = joint, bone_map.get(joint, "")


class GRAMMAR_OT_propose_bone_map(bpy.types.Operator):
    """Propose a bone map for the target armature from its bone names (Rigify, Mixamo, Unreal, CMU/BVH, .L/.R or _l/_r) or, failing that, its hierarchy's shape"""
    bl_idname = "grammar.propose_bone_map"
    bl_label = "Propose Bone Map"
    bl_options = {"UNDO"}

    def execute(self, context):
        s = context.scene.grammar
        try:
            bone_map, how = rt.proposed_map(s.retarget_target)
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        fill_panel_map(s, bone_map)
        missing = [j for j in rr.REQUIRED_JOINTS if j not in bone_map]
        self.report({"WARNING" if missing or how == "shape" else "INFO"},
                    f"GraMMaR: {len(bone_map)} of 22 joints mapped ({how})"
                    + (f"; map {', '.join(missing)} by hand" if missing else "")
                    + ("; found from the hierarchy alone, check it" if how == "shape" else ""))
        return {"FINISHED"}


class GRAMMAR_OT_save_bone_map(bpy.types.Operator, ExportHelper):
    """Save the panel's bone map as a JSON preset"""
    bl_idname = "grammar.save_bone_map"
    bl_label = "Save Bone Map"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        s = context.scene.grammar
        target = s.retarget_target
        try:
            rr.save_bone_map(self.filepath, panel_map(s), rig=target.name if target else "")
        except OSError as e:
            self.report({"ERROR"}, f"GraMMaR: could not write {self.filepath}: {e}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"GraMMaR: bone map saved to {self.filepath}")
        return {"FINISHED"}


class GRAMMAR_OT_load_bone_map(bpy.types.Operator, ImportHelper):
    """Load a bone-map preset (JSON) into the panel"""
    bl_idname = "grammar.load_bone_map"
    bl_label = "Load Bone Map"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        s = context.scene.grammar
        try:
            bone_map = rr.load_bone_map(self.filepath)
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, f"GraMMaR: {e}")
            return {"CANCELLED"}
        fill_panel_map(s, bone_map)
        target = s.retarget_target
        absent = [b for b in bone_map.values() if target is not None and b not in target.data.bones]
        if absent:
            self.report({"WARNING"}, f"GraMMaR: the target has no bones {', '.join(absent)}")
        else:
            self.report({"INFO"}, f"GraMMaR: {len(bone_map)} joints loaded")
        return {"FINISHED"}


class GRAMMAR_OT_retarget(bpy.types.Operator):
    """Carry the GraMMaR result's motion onto your armature (a new action), with planted feet locked"""
    bl_idname = "grammar.retarget"
    bl_label = "Retarget"
    bl_options = {"UNDO"}

    source: StringProperty(name="Source", description="The GraMMaR armature (default: the panel's)")
    target: StringProperty(name="Target", description="The armature to drive (default: the panel's)")
    foot_lock: BoolProperty(name="Lock Feet", default=True)

    def execute(self, context):
        s = context.scene.grammar
        given = self.properties.is_property_set
        source = self.source if given("source") else s.retarget_source
        target = self.target if given("target") else s.retarget_target
        foot_lock = self.foot_lock if given("foot_lock") else s.foot_lock
        try:
            target_obj = rt.check_armature(target, "target")
            bone_map = panel_map(s) if s.retarget_target == target_obj and panel_map(s) else None
            action = rt.retarget(source, target_obj, bone_map=bone_map, foot_lock=foot_lock)
        except (ValueError, RuntimeError) as e:
            self.report({"ERROR"}, f"GraMMaR: {e}")
            return {"CANCELLED"}
        report = rt.retarget_report(target_obj)
        table = ", ".join(f"{label} {value}" for label, value in rt.report_lines(report))
        self.report({"INFO"}, f"GraMMaR: {target_obj.name} takes {action.name}; {table}")
        if report.get("feet") is not None and report["feet"] > FEET_ERROR_WARNING:
            self.report({"WARNING"}, f"GraMMaR: the feet are {report['feet']:.1f}% of a leg from the source's; "
                                     "check the bone map")
        if target_obj.get("grammar_bone_map_found_by") == "shape":
            self.report({"WARNING"}, "GraMMaR: the bone map was found from the hierarchy alone; check it")
        return {"FINISHED"}


class GRAMMAR_OT_export_motion(bpy.types.Operator, ExportHelper):
    """Export an armature and its motion through Blender's FBX or BVH exporter, with settings that import cleanly into Unreal, Unity and Maya"""
    bl_idname = "grammar.export_motion"
    bl_label = "Export Motion"
    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx;*.bvh", options={"HIDDEN"})
    object: StringProperty(name="Object", description="The armature to export (default: the active object)")
    file_format: EnumProperty(name="Format", items=[("FBX", "FBX", "Autodesk FBX: Unreal, Unity, Maya"),
                                                   ("BVH", "BVH", "Biovision hierarchy: the skeleton's motion")],
                              default="FBX")

    def invoke(self, context, event):
        self.filename_ext = "." + self.file_format.lower()
        return super().invoke(context, event)

    def execute(self, context):
        if not self.filepath.lower().endswith((".fbx", ".bvh")):
            self.filepath += "." + self.file_format.lower()
        name = self.object or (context.view_layer.objects.active.name if context.view_layer.objects.active else "")
        try:
            path = rt.export_motion(name or None, self.filepath)
        except (ValueError, RuntimeError, OSError) as e:
            self.report({"ERROR"}, f"GraMMaR: {e}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"GraMMaR: wrote {path}")
        return {"FINISHED"}


class GRAMMAR_UL_bone_map(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0, flt_flag=0):
        target = context.scene.grammar.retarget_target
        row = layout.row(align=True)
        split = row.split(factor=0.42)
        split.label(text=item.joint, icon="BONE_DATA")
        if target is not None and target.type == "ARMATURE":
            split.prop_search(item, "bone", target.data, "bones", text="")
        else:
            split.prop(item, "bone", text="")


class GRAMMAR_PT_retarget(bpy.types.Panel):
    bl_label = "Retarget to Your Rig"
    bl_idname = "GRAMMAR_PT_retarget"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "GraMMaR"
    bl_parent_id = "GRAMMAR_PT_reconstruct"

    def draw(self, context):
        layout = self.layout
        s = context.scene.grammar
        layout.prop(s, "retarget_source")
        layout.prop(s, "retarget_target")
        row = layout.row(align=True)
        row.operator(GRAMMAR_OT_propose_bone_map.bl_idname, icon="AUTO")
        row.operator(GRAMMAR_OT_load_bone_map.bl_idname, text="", icon="FILEBROWSER")
        row.operator(GRAMMAR_OT_save_bone_map.bl_idname, text="", icon="FILE_TICK")
        layout.template_list("GRAMMAR_UL_bone_map", "", s, "bone_map", s, "bone_map_index", rows=6)
        layout.prop(s, "foot_lock")
        layout.operator(GRAMMAR_OT_retarget.bl_idname, icon="ARMATURE_DATA")
        target = s.retarget_target
        report = rt.retarget_report(target) if target is not None and target.type == "ARMATURE" else {}
        if report:
            box = layout.box()
            box.label(text=f"Retarget report ({report['frames']} frames)")
            for label, value in rt.report_lines(report):
                row = box.row()
                row.label(text=label)
                row.label(text=value)
        row = layout.row(align=True)
        for file_format in ("FBX", "BVH"):
            op = row.operator(GRAMMAR_OT_export_motion.bl_idname, text=f"Export {file_format}", icon="EXPORT")
            op.file_format = file_format
            if target is not None:
                op.object = target.name


classes = (GRAMMAR_OT_propose_bone_map, GRAMMAR_OT_save_bone_map, GRAMMAR_OT_load_bone_map, GRAMMAR_OT_retarget,
           GRAMMAR_OT_export_motion, GRAMMAR_UL_bone_map, GRAMMAR_PT_retarget)


def register():
    for c in classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
