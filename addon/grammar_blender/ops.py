"""Operators: thin wrappers over api.py that turn errors into Blender reports.

GRAMMAR_OT_reconstruct runs the fit on a worker thread when invoked from the UI (progress in the
status bar and the panel, Esc cancels and leaves the scene as it was) and synchronously when
called from a script or under `blender -b`. Either way the result is one undo step.
"""
from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

import grammar

from . import api, props
from .job import FitJob

_job: FitJob | None = None  # the reconstruction under way; one at a time


def job_running() -> bool:
    return _job is not None and not _job.done


def report_added(operator, collection, detail: str = "") -> None:
    """The INFO line on a new collection with what became of the prior ("prior kept on K of N
    windows"), and a WARNING with the counts and the reasons when some window fell back."""
    summary, fell_back = api.prior_report(collection)
    operator.report({"INFO"}, f"GraMMaR: added {collection.name}{detail}" + (f"; {summary}" if summary else ""))
    if fell_back:
        operator.report({"WARNING"}, f"GraMMaR: {summary}")


def _redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


class GRAMMAR_OT_reconstruct(bpy.types.Operator):
    """Fit clean, ground-aware motion to the track and add it to the scene"""
    bl_idname = "grammar.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"UNDO"}

    filepath: StringProperty(name="Track", subtype="FILE_PATH",
                             description="Track to reconstruct (default: the panel's)")
    prior: EnumProperty(name="Prior", items=props.PRIOR_ITEMS, default="GRAMMAR")
    ground: EnumProperty(name="Ground", items=props.GROUND_ITEMS, default="KNOWN")
    quality: EnumProperty(name="Quality", items=props.QUALITY_ITEMS, default="STANDARD")
    frame_start: IntProperty(name="Start", default=1, min=1, description="First track frame")
    frame_end: IntProperty(name="End", default=0, min=0, description="Last track frame (0: the last)")
    input_format: EnumProperty(name="Format", items=props.FORMAT_ITEMS, default="JOINTS3D")
    name: StringProperty(name="Name", description="Name of the new collection (default: the file's)")
    replace_in: StringProperty(name="Re-fit In", description="A GraMMaR collection whose frames Start to End are "
                                                             "fitted again and replaced, blended at both ends")

    @classmethod
    def poll(cls, context):
        if job_running():
            if hasattr(cls, "poll_message_set"):  # Blender 3.0 and later
                cls.poll_message_set("a reconstruction is already running")
            return False
        return context.scene is not None

    def resolved(self, context) -> dict:
        """The operator's properties, those not set taken from the panel's settings."""
        s = context.scene.grammar
        given = self.properties.is_property_set
        start, end = self.frame_start, self.frame_end
        if not (given("frame_start") or given("frame_end")) and s.use_frame_range:
            start, end = s.frame_start, s.frame_end
        size = api.camera_arguments(s)["image_size"]
        return dict(filepath=self.filepath if given("filepath") else s.input_path,
                    prior=(self.prior if given("prior") else s.prior).lower(),
                    ground=(self.ground if given("ground") else s.ground).lower(),
                    quality=(self.quality if given("quality") else s.quality).lower(),
                    format=(self.input_format if given("input_format") else s.input_format).lower(),
                    image_size=size, focal_length=s.focal_length, height=s.person_height, video=s.video_path,
                    person=s.person, body_model=s.body_model_path,
                    frame_start=start, frame_end=end, name=self.name)

    def prepare_refit(self, context):
        o = self.resolved(context)
        return api.prepare_refit(self.replace_in, self.frame_start, self.frame_end, prior=o["prior"],
                                 quality=o["quality"])

    def execute(self, context):
        try:
            if self.replace_in:
                fit = self.prepare_refit(context)
                collection = api.finish_refit(fit, fit.run())
                self.report({"INFO"}, f"GraMMaR: frames {self.frame_start}-{self.frame_end} of {collection.name} "
                                      "fitted again")
                return {"FINISHED"}
            collection = api.reconstruct(**self.resolved(context), context=context)
        except (ValueError, RuntimeError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        report_added(self, collection)
        return {"FINISHED"}

    def invoke(self, context, event):
        global _job
        if bpy.app.background or context.window is None:
            return self.execute(context)
        o = self.resolved(context)
        try:
            fit = self.prepare_refit(context) if self.replace_in else api.prepare(
                o["filepath"], prior=o["prior"], ground=o["ground"], quality=o["quality"],
                frame_start=o["frame_start"], frame_end=o["frame_end"], format=o["format"],
                image_size=o["image_size"], focal_length=o["focal_length"], height=o["height"], person=o["person"])
            if fit.function is None:  # a result file: nothing to fit
                return self.execute(context)
            if o["body_model"]:  # a bad model file is an error now, not after the fit
                from grammar import body_model
                body_model.read_body_model(bpy.path.abspath(o["body_model"]))
            _job = FitJob(fit).start()
        except (ValueError, RuntimeError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        start = fit.frame_start
        self._fit = fit
        self._source = (o["filepath"], o["format"])
        self._body_model = o["body_model"]
        self._video = fit.video or o["video"]
        self._name = o["name"] or api.default_name(o["filepath"])
        self._start = start
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        context.scene.grammar.status = "starting"
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if (event.type == "ESC" and event.value == "PRESS") or _job.cancelled:
            return self.cancel_job(context)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        fraction, text = _job.poll()
        s = context.scene.grammar
        s.progress, s.status = 100 * fraction, text
        context.window_manager.progress_update(100 * fraction)
        context.workspace.status_text_set(f"GraMMaR: {text} ({100 * fraction:.0f}%), Esc to cancel")
        _redraw(context)
        if not _job.done:
            return {"PASS_THROUGH"}
        self.stop(context)
        if _job.error is not None:
            self.report({"ERROR"}, f"GraMMaR: {_job.error}")
            return {"CANCELLED"}
        try:
            if self._fit.replace is not None:
                collection = api.finish_refit(self._fit, _job.result)
                self.report({"INFO"}, f"GraMMaR: frames {self._fit.replace[1]}-{self._fit.replace[2]} of "
                                      f"{collection.name} fitted again")
                return {"FINISHED"}
            collection = api.write(_job.result, self._name, self._start, context, video=self._video,
                                   source=self._source, body_model=self._body_model)
        except (ValueError, RuntimeError) as e:
            self.report({"ERROR"}, f"GraMMaR: could not write the result: {e}")
            return {"CANCELLED"}
        t = _job.result.timings.get("total", 0.0)
        report_added(self, collection, f" ({_job.result.num_frames} frames in {t:.1f} s)")
        return {"FINISHED"}

    def cancel_job(self, context):
        _job.cancel()
        self.stop(context)
        self.report({"WARNING"}, "GraMMaR: reconstruction cancelled; the scene is unchanged")
        return {"CANCELLED"}

    def stop(self, context) -> None:
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        s = context.scene.grammar
        s.progress, s.status = 0.0, ""
        _redraw(context)

    def cancel(self, context):  # Blender ends the modal (file loaded, window closed)
        if _job is not None:
            _job.cancel()
        self.stop(context)


class GRAMMAR_OT_cancel(bpy.types.Operator):
    """Stop the reconstruction under way; the scene stays as it was"""
    bl_idname = "grammar.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return job_running()

    def execute(self, context):
        _job.cancel()
        return {"FINISHED"}


class GRAMMAR_OT_import_track(bpy.types.Operator, ImportHelper):
    """Import a 3D joint track (.npz, .csv) to reconstruct, a GraMMaR result (.npz) as an animated skeleton, or 2D keypoints or a video in the panel's format"""
    bl_idname = "grammar.import_track"
    bl_label = "Import GraMMaR Track"
    bl_options = {"UNDO"}

    filename_ext = ".npz"
    filter_glob: StringProperty(
        default="*.npz;*.csv;*.json;" + ";".join(f"*{e}" for e in grammar.detector.VIDEO_EXTENSIONS),
        options={"HIDDEN"})

    def take_video(self, s):
        """A video for the panel (Format: Video): checked, the detector with it."""
        try:
            info = api.read_video(self.filepath)
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        s.input_path = self.filepath
        s.frame_start, s.frame_end = 1, max(1, info["frames"])
        self.report({"INFO"}, f"GraMMaR: a video of {info['frames']} frames; press Reconstruct")
        return {"FINISHED"}

    def execute(self, context):
        s = context.scene.grammar
        if s.input_format == "VIDEO":
            return self.take_video(s)
        if s.input_format != "JOINTS3D":  # 2D keypoints: the panel takes the file (OpenPose: its folder)
            import os
            path = os.path.dirname(self.filepath) if s.input_format.startswith("OPENPOSE") else self.filepath
            try:
                kp = api.read_keypoints(path, s.input_format.lower(), **api.camera_arguments(s))
            except (ValueError, OSError) as e:
                self.report({"ERROR"}, str(e))
                return {"CANCELLED"}
            s.input_path = path
            s.frame_start, s.frame_end = 1, kp.num_frames
            self.report({"INFO"}, f"GraMMaR: {kp.num_frames} frames of 2D keypoints; press Reconstruct")
            return {"FINISHED"}
        try:
            track, _, _ = api.read_track(self.filepath)
            s.input_path = self.filepath
            s.frame_start, s.frame_end = 1, track.num_frames
            if track.is_result:
                collection = api.import_result(self.filepath, context=context, body_model=s.body_model_path)
                report_added(self, collection)
            else:
                collection = api.write_track(track, context=context)
                self.report({"INFO"}, f"GraMMaR: {track.num_frames} frames at {track.fps:g} fps; "
                                      "press Reconstruct in the GraMMaR tab")
        except (ValueError, RuntimeError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        return {"FINISHED"}


class GRAMMAR_OT_import_results(bpy.types.Operator):
    """Import every result in a folder (grammar batch fit's output), one collection per take"""
    bl_idname = "grammar.import_results"
    bl_label = "Import GraMMaR Results"
    bl_options = {"UNDO"}

    directory: StringProperty(name="Folder", subtype="DIR_PATH", description="A folder of result files (.npz)")
    filter_folder: bpy.props.BoolProperty(default=True, options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        try:
            added, skipped = api.import_results(self.directory, context=context)
        except (ValueError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for name, error in skipped:
            self.report({"WARNING"}, f"GraMMaR: {name} skipped: {error}")
        if not added:
            self.report({"ERROR"}, f"GraMMaR: no result files in {self.directory}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"GraMMaR: added {len(added)} takes ({', '.join(c.name for c in added)})")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(GRAMMAR_OT_import_track.bl_idname, text="GraMMaR Track (.npz, .csv)")
    self.layout.operator(GRAMMAR_OT_import_results.bl_idname, text="GraMMaR Results (folder)")


classes = (GRAMMAR_OT_reconstruct, GRAMMAR_OT_cancel, GRAMMAR_OT_import_track, GRAMMAR_OT_import_results)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
