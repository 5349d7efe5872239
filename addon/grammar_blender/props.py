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
FORMAT_ITEMS = [
    ("JOINTS3D", "3D joints", "A 3D joint track (.npz, .csv) or a result of `grammar fit`"),
    ("OPENPOSE", "OpenPose BODY_25", "2D keypoints: a folder of OpenPose's per-frame JSON files"),
    ("OPENPOSE25B", "OpenPose BODY_25B", "2D keypoints: a folder of OpenPose's per-frame JSON files"),
    ("OPENPOSE18", "OpenPose COCO-18", "2D keypoints: a folder of OpenPose's per-frame JSON files"),
    ("COCO17", "COCO-17", "2D keypoints: one JSON file as MMPose, ViTPose or Detectron2 write it"),
    ("MEDIAPIPE", "MediaPipe Pose", "2D keypoints: MediaPipe's 33 landmarks (JSON, or caliscope's CSV)"),
    ("VIDEO", "Video", "A video file from a static camera: the person is detected offline (MediaPipe Pose), "
                       "then fitted; the video shows behind the camera"),
]
QUALITY_ITEMS = [
    ("DRAFT", "Draft", "Faster than Standard, less accurate"),
    ("STANDARD", "Standard", "The settings of the published results"),
    ("HIGH", "High", "More optimiser iterations than Standard for 2D keypoints and video; "
                     "for 3D joints the track and its mirror image fitted and averaged, about 2.5x the time"),
]


def _input_changed(self, context):
    from . import api
    self.input_info = ""
    if not self.input_path:
        return
    try:
        if self.input_format == "JOINTS3D":
            track, _, _ = api.read_track(self.input_path)
            kind, frames, fps = ("result" if track.is_result else "3D joints"), track.num_frames, track.fps
        elif self.input_format == "VIDEO":  # also tells whether the detector is there
            v = api.read_video(self.input_path)
            kind, frames, fps = f"video {v['width']} x {v['height']}", v["frames"], v["fps"]
        else:
            kp = api.read_keypoints(self.input_path, self.input_format.lower(), **api.camera_arguments(self))
            kind, frames, fps = f"2D keypoints ({kp.layout})", kp.num_frames, kp.fps
    except (ValueError, OSError) as e:
        self.input_info = f"Error: {e}"
        return
    self.input_info = f"{kind}, {frames} frames at {fps:g} fps"
    self.input_frames = frames


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


class GRAMMAR_PG_bone_pair(bpy.types.PropertyGroup):
    """One entry of the retarget's bone map: an SMPL-22 joint and the target's bone for it."""
    joint: StringProperty(name="Joint", description="The GraMMaR (SMPL-22) joint")
    bone: StringProperty(name="Bone", description="The target's bone that takes this joint's motion (empty: none)")


class GRAMMAR_PG_settings(bpy.types.PropertyGroup):
    input_path: StringProperty(name="Track", subtype="FILE_PATH", update=_input_changed,
                               description="3D joint track (.npz, .csv), a result of `grammar fit`, 2D keypoints "
                                           "or a video, as Format says")
    input_format: EnumProperty(name="Format", items=FORMAT_ITEMS, default="JOINTS3D", update=_input_changed,
                               description="What the track holds: 3D joints, or a detector's 2D keypoints "
                                           "(then the ground and the camera are found too)")
    image_width: IntProperty(name="Width", default=0, min=0, description="Video width in pixels (0: unknown)")
    image_height: IntProperty(name="Height", default=0, min=0, description="Video height in pixels (0: unknown)")
    focal_length: FloatProperty(name="Focal Length (px)", default=0.0, min=0.0,
                                description="The camera's focal length in pixels (0: the image's larger side)")
    person_height: FloatProperty(name="Person Height", default=0.0, min=0.0, max=2.6, subtype="DISTANCE",
                                 description="The person's height, which sets the scale (0: an average body)")
    person: IntProperty(name="Person", default=0, min=0,
                        description="Whom to follow in a video: 0 the largest, K the K-th from the left")
    video_path: StringProperty(name="Video", subtype="FILE_PATH",
                               description="The video (or an image) to show behind the camera (optional)")
    body_model_path: StringProperty(name="Body Model", subtype="FILE_PATH",
                                    description="Optional: your own licensed SMPL, SMPL+H or SMPL-X model file (.npz) "
                                                "for the body mesh; never shipped or downloaded (empty: a low-poly body)")
    input_info: StringProperty(name="Track info", default="")
    input_frames: IntProperty(name="Track frames", default=0, min=0)
    prior: EnumProperty(name="Prior", items=PRIOR_ITEMS, default="GRAMMAR")
    ground: EnumProperty(name="Ground", items=GROUND_ITEMS, default="KNOWN")
    quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="STANDARD")
    use_frame_range: BoolProperty(name="Frame Range", default=False,
                                  description="Reconstruct only some of the track's frames")
    frame_start: IntProperty(name="Start", default=1, min=1, description="First track frame (1 is the first)")
    frame_end: IntProperty(name="End", default=1, min=1, description="Last track frame")
    retarget_source: bpy.props.PointerProperty(name="Source", type=bpy.types.Object, poll=_is_armature,
                                               description="The GraMMaR result's armature whose motion is carried over")
    retarget_target: bpy.props.PointerProperty(name="Target", type=bpy.types.Object, poll=_is_armature,
                                               description="Your character's armature, which takes the motion")
    bone_map: bpy.props.CollectionProperty(type=GRAMMAR_PG_bone_pair)
    bone_map_index: IntProperty(name="Bone map entry", default=0, min=0)
    foot_lock: BoolProperty(name="Lock Feet", default=True,
                            description="Keep planted feet still on the target (IK from the fit's contact curves)")
    progress: FloatProperty(name="Progress", subtype="PERCENTAGE", min=0, max=100, default=0)
    status: StringProperty(name="Status", default="")


classes = (GRAMMAR_PG_bone_pair, GRAMMAR_PG_settings)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.grammar = bpy.props.PointerProperty(type=GRAMMAR_PG_settings)


def unregister():
    del bpy.types.Scene.grammar
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
