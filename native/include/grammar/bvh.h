// BVH motion capture files: a reader for real files (any channel order, 3 or 6 channels on any
// joint, End Sites) and forward kinematics of the rig it describes.
//
// Conventions, as Blender, MotionBuilder and the CMU and Bandai Namco files use them: angles in
// degrees; a joint's local rotation is the product of its rotation channels in the order listed
// ("Zrotation Xrotation Yrotation" gives Rz * Rx * Ry); a position channel replaces that axis of
// the joint's OFFSET; p_j = p_parent + G_parent * t_j and G_j = G_parent * R_j. Units and up axis
// are the file's own.
//
//   BvhMotion m = read_bvh("01_01.bvh");
//   BvhPoses poses = bvh_forward_kinematics(m);
//   poses.position(frame, m.find("LeftFoot"))
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "grammar/rotation.h"

namespace grammar {

enum class BvhChannel { kXposition, kYposition, kZposition, kXrotation, kYrotation, kZrotation };

// The channel's name as BVH files spell it: "Xposition", ..., "Zrotation".
const char* bvh_channel_name(BvhChannel channel);

struct BvhJoint {
  std::string name;               // End Sites are named "<parent>_end"
  int parent = -1;                // index into BvhMotion::joints; parents precede children
  Vec3 offset = Vec3::Zero();
  std::vector<BvhChannel> channels;
  int first_channel = 0;          // column of channels[0] in BvhMotion::frames
  bool end_site = false;
};

struct BvhMotion {
  std::string source;             // file name, for messages
  std::vector<BvhJoint> joints;
  double frame_time = 0.0;        // seconds
  Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> frames;  // F x channels

  int num_frames() const { return static_cast<int>(frames.rows()); }
  int num_channels() const { return static_cast<int>(frames.cols()); }
  // Index of the joint with this name, or -1.
  int find(const std::string& name) const;
};

// Parses BVH text. `source` names it in errors. Throws FileError (file, line, what was wrong)
// for any malformed input: truncated motion, a channel count that does not match its names,
// unknown channel names, numbers that do not parse, NaN or infinite values, bad frame time.
// A frame may wrap over several lines, but each frame ends at the end of a line: a line with
// values of two frames (extra or missing values, which would shift every later frame's channels)
// is an error naming the line, the frame, and the values expected and found. Lines after the
// number of frames that "Frames:" declares are ignored, as other readers do (assimp's
// Boxing_Toes.bvh has one more).
BvhMotion parse_bvh(const std::string& text, const std::string& source);
// Reads and parses a file; FileError also when it cannot be opened.
BvhMotion read_bvh(const std::string& path);

// World positions and rotations of every joint (End Sites included) in every frame.
struct BvhPoses {
  int num_frames = 0;
  int num_joints = 0;
  std::vector<Vec3> positions;    // index frame * num_joints + joint
  std::vector<Mat3> rotations;    // global rotation of each joint's frame

  const Vec3& position(int frame, int joint) const { return positions[frame * num_joints + joint]; }
  const Mat3& rotation(int frame, int joint) const { return rotations[frame * num_joints + joint]; }
};

// Forward kinematics of every frame (in parallel over frames).
BvhPoses bvh_forward_kinematics(const BvhMotion& motion);

// The local rotation of one joint in one frame from its rotation channels.
Mat3 bvh_local_rotation(const BvhMotion& motion, int frame, int joint);

}  // namespace grammar
