// SMPL-22 motion clips as the rest of the library sees them, and the clean-up that turns
// retargeted capture into training data: trimming added T-pose frames, resampling with an
// anti-alias filter, finding the floor, and contact labels.
//
//   MotionClip clip = retarget_bvh(read_bvh("01_01.bvh"));   // see retarget.h
//   clip = resample(clip, 30.0);
//   double floor_z = estimate_floor(clip);
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "grammar/skeleton.h"

namespace grammar {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Contact labels, T x 9 (kContactJoints order).
using ContactLabels = Eigen::Matrix<double, Eigen::Dynamic, kNumContactJoints, Eigen::RowMajor>;

// A motion on the SMPL-22 skeleton: per frame the pelvis position, 22 axis-angle rotations
// (root orientation first, then the 21 local joint rotations) and the 22 joint positions.
// joints is FK of (trans, rotations, offsets) unless a writer says otherwise.
struct MotionClip {
  double fps = 30.0;
  Offsets offsets = Offsets::Zero();
  RowMatrix trans;       // T x 3
  RowMatrix rotations;   // T x 66 (axis-angle rows of JointRotations, flattened)
  RowMatrix joints;      // T x 66 (JointPositions, flattened)

  int num_frames() const { return static_cast<int>(trans.rows()); }
  JointRotations rotation(int t) const;
  JointPositions joint_positions(int t) const;
};

// Recomputes joints from trans, rotations and offsets (in parallel over frames).
void update_joints(MotionClip& clip);

// Index of the first frame after added T-pose frames at the start of a capture (0 if none):
// frames whose root-relative joints (T x 66) differ from the next frame's by a mean jump that no
// real motion makes in one frame. Only the first few frames are examined.
int first_motion_frame(const RowMatrix& joints, double max_jump_m = 0.08);

// Frames that capture glitches (marker swaps, the snap out of an added T-pose) enter: 1 where
// some joint moves, relative to the pelvis, faster than max_speed (m/s) from the frame before.
// Real motion stays well below 20 m/s (fast punches and kicks reach about 10 to 14 m/s).
Eigen::VectorXi glitch_frames(const RowMatrix& joints, double fps, double max_speed = 20.0);

// Frames [begin, end) of a clip.
MotionClip slice(const MotionClip& clip, int begin, int end);

struct ResampleOptions {
  // Gaussian low-pass before resampling when the rate goes down: sigma = factor * (in/out) input
  // frames. 0.5 puts the filter's half-power point near the new Nyquist frequency.
  double sigma_factor = 0.5;
};

// Resamples to a new frame rate: positions filtered then linearly interpolated, rotations
// filtered as sign-aligned quaternions then interpolated by normalised lerp; joints by FK.
// The result covers [0, duration] of the input at the new rate.
MotionClip resample(const MotionClip& clip, double fps, const ResampleOptions& options = {});
// Gaussian smoothing of each column along time (sigma in frames; under 0.3 returns x), the
// kernel renormalised at the ends.
RowMatrix gaussian_filter(const RowMatrix& x, double sigma);

// The same filtering and resampling for any per-frame signal (T x D rows, linear channels).
RowMatrix resample_signal(const RowMatrix& signal, double fps_in, double fps_out,
                          const ResampleOptions& options = {});

struct FloorOptions {
  double static_speed = 0.15;  // m/s: a toe slower than this is resting (HuMoR: 5 mm per frame at 30 Hz)
  double cluster_gap = 0.02;   // m: sorted heights further apart than this start a new cluster
  double min_share = 0.05;     // a cluster needs this share of the static toe frames
  double toe_clearance = 0.02; // m: height of the toe joint above the floor when resting
};

// Height of the floor: the lowest well-populated cluster of resting toe heights, less the toe
// joint's clearance. Falls back to the lowest toe height when no toe ever rests.
double estimate_floor(const MotionClip& clip, const FloorOptions& options = {});

// Moves the clip vertically so the floor is at z = 0.
void shift_vertically(MotionClip& clip, double dz);

struct ContactOptions {
  double max_speed = 0.15;      // m/s (HuMoR: 5 mm per frame at 30 Hz)
  double toe_height = 0.06;     // m, toe joints: HuMoR's 4 cm plus the joint's clearance
  double other_height = 0.08;  // m, ankles, knees and wrists
  double pelvis_height = 0.20;  // m, pelvis: sitting or lying on the floor (the joint sits ~10 cm inside the body)
};

// Contact labels (T x 9, 0 or 1, kContactJoints order) for a clip whose floor is z = 0,
// computed at the clip's own rate.
ContactLabels contact_labels(const MotionClip& clip, const ContactOptions& options = {});
// The same rule on joints alone (T x 66 at fps), which need not lie on a skeleton (noisy tracks).
ContactLabels contact_labels(const RowMatrix& joints, double fps, const ContactOptions& options = {});

// Joint velocities by central differences (one-sided at the ends), T x 66, m/s.
RowMatrix joint_velocities(const MotionClip& clip);
RowMatrix joint_velocities(const RowMatrix& joints, double fps);

// Gaussian smoothing over time (sigma in frames): trans linearly, rotations as sign-aligned
// quaternions; joints by FK.
MotionClip smooth_motion(const MotionClip& clip, double sigma);

}  // namespace grammar
