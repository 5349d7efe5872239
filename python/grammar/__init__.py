"""GraMMaR for Blender: ground-aware 3D human motion from keypoint tracks.

The numeric core is native (``grammar._native``); this package re-exports it with numpy arrays in
and out. Conventions: metres, z up, ground n.p + d = 0, SMPL-22 joints in ``JOINT_NAMES`` order,
rotations as axis-angle (root orientation first, then the 21 local joint rotations).

    >>> import grammar
    >>> motion = grammar.read_bvh("/usr/share/assimp/models/BVH/01_01.bvh")
    >>> result = grammar.retarget_bvh(motion)          # onto SMPL-22, metres, z up
    >>> clip = grammar.resample(result.clip, 30.0)
    >>> clip.joints.shape                              # (T, 22, 3)
    >>> model = grammar.MotionModel.load("models/grammar.grmw")  # the trained motion prior
    >>> mean, log_var = model.prior_motion(x_prev)              # B x 339 states in, B x 48 out
"""
from . import _cpu

try:
    from ._arch import MARCH as _MARCH  # written by the build: the -march it compiled for
except ImportError:  # a checkout without a build: nothing to check against
    _MARCH = None
_cpu.check(_MARCH)

from ._native import (  # noqa: E402, F401
    CONTACT_JOINTS,
    INTERACTION_STATE_SIZE,
    JOINT_NAMES,
    MOTION_STATE_SIZE,
    PARENTS,
    PosePrior,
    RESIDUAL_SIZE,
    WEIGHT_FILE_VERSION,
    BvhMotion,
    FileFormatError,
    MotionClip,
    MotionModel,
    RetargetResult,
    Trainer,
    TransitionSet,
    default_intrinsics,
    mean_skeleton,
    skeleton_height,
    apply_residuals,
    axis_angle_to_quaternion,
    bvh_forward_kinematics,
    contact_labels,
    detect_rig,
    estimate_floor,
    clean_contacts,
    fit_initial,
    exp_so3,
    forward_kinematics,
    forward_kinematics_backward,
    glitch_frames,
    interaction_states,
    joint_velocities,
    log_so3,
    matrix_to_rot6d,
    motion_states,
    parse_bvh,
    quaternion_to_axis_angle,
    read_bvh,
    read_weight_file,
    recanonicalize,
    residual_targets,
    resample,
    resample_signal,
    retarget_bvh,
    rot6d_to_matrix,
    set_num_threads,
    shift_vertically,
    slice,
    template_offsets,
    transition_states,
    write_weight_file,
)
from .mocap import CaptureClip, convert_bvh  # noqa: F401
from .api import (QUALITY, FitResult, estimate_ground, fit_joints3d, fit_keypoints2d, fit_video,  # noqa: F401
                  intrinsics_matrix, load_prior, models_dir, shipped_lifters)
from .io.errors import KeypointFormatError, TrackFormatError  # noqa: F401
from .io.tracks import Track, read_track  # noqa: F401
from .io.keypoints import Keypoints2D, read_keypoints  # noqa: F401
from .detector import DetectionCancelled, DetectorUnavailable, detect, video_frame, video_info  # noqa: F401

__version__ = "0.1.0"
from . import batch  # noqa: E402,F401  (grammar.batch.fit: many takes on Dask)
CONTACT_JOINT_NAMES = tuple(JOINT_NAMES[j] for j in CONTACT_JOINTS)
