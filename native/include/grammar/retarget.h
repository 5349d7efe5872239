// Retargeting BVH motion capture onto the SMPL-22 skeleton, for the rigs in the project's data:
// Bandai Namco (22 joints), CMU "DAZ-friendly", CMU "3dsMax-friendly" and CMU MotionBuilder.
//
// How: every SMPL joint is a point of the source rig (a joint, or a point along one of its bones);
// the source's joint frames give each SMPL joint's rotation up to a constant per-joint alignment,
// which is found per clip by averaging, over frames, the rotation between the source frame and a
// frame built from the joint positions (bone direction plus the knee or elbow hinge, or the hips
// and shoulders), so that equal poses give equal local rotations whatever the rig. Bone offsets are
// the mean of the bones in those frames; a last swing makes every single-child bone point exactly
// at its child. Result: metres, z up, body facing +y when the root rotation is the identity.
//
//   MotionClip clip = retarget_bvh(read_bvh("01_01.bvh"));
#pragma once

#include <string>

#include "grammar/bvh.h"
#include "grammar/motion.h"

namespace grammar {

enum class Rig { kBandaiNamco, kCmuDaz, kCmu3dsMax, kCmuMotionBuilder };

const char* rig_name(Rig rig);

// The rig of a file, from its joint names. Throws FileError naming the joints it looked for when
// the rig is not one it knows.
Rig detect_rig(const BvhMotion& motion);

struct RetargetOptions {
  // Metres per file unit; 0 picks the unit that makes the body a plausible human (CMU 0.05644,
  // cm, inches or m), which copes with the CMU files that were rescaled to metres.
  double unit = 0.0;
  // Frame rate to assume instead of the header's (0: the header's).
  double fps = 0.0;
  bool trim_tpose = true;  // drop added T-pose frames at the start
};

struct RetargetResult {
  MotionClip clip;             // at the file's frame rate, floor not yet moved
  RowMatrix source_joints;     // T x 66: the source rig's points each SMPL joint was mapped to
  Rig rig = Rig::kBandaiNamco;
  double unit = 0.0;           // metres per file unit used
  int trimmed_frames = 0;      // added T-pose frames dropped at the start
};

RetargetResult retarget_bvh(const BvhMotion& motion, const RetargetOptions& options = {});

}  // namespace grammar
