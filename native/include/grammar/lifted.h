// A track lifted to 3D by the lifter (lifter.h), and what the 2D fit reads from it: the body's
// size, each frame's pose (the initialiser's start) and the up direction. Free of the networks
// (no nn.h), so the initialiser and the ground estimate can take it.
#pragma once

#include <Eigen/Core>

#include "grammar/motion.h"
#include "grammar/skeleton.h"

namespace grammar {

// A lifted track, T frames, in the camera's frame (OpenCV axes).
struct LiftedTrack {
  RowMatrix joints;       // T x 66: root-relative joints, m (each row's first three are 0)
  Eigen::VectorXd depth;  // T: the root's depth, m
  RowMatrix up;           // T x 3: unit up direction (gravity reversed)
  RowMatrix contacts;     // T x 9: probabilities, kContactJoints order
  int frames() const { return static_cast<int>(joints.rows()); }
  // Throws InvalidArgument naming the field whose shape does not hold T frames, or whose values are
  // not finite.
  void validate(int T) const;
};

// How much larger `offsets`' skeleton is than the lifted body: the median over frames and limb
// bones of the ratio of their lengths (1 when no bone is usable).
double lifted_scale(const LiftedTrack& lifted, const Offsets& offsets);

// Frame t's pose on `offsets` whose bones point as the lifted ones do, in the camera's frame: down
// the tree from the pelvis, each joint's rotation turns its children's rest bones onto the lifted
// directions (the shortest turn for one child, Kabsch for several, none for a leaf). So a lifted
// track of the same skeleton, at any scale, comes back exactly (times the scale); on other
// proportions, the bones' directions do. A bone's twist is not seen in joints: it stays the rest
// pose's.
JointRotations lifted_rotations(const LiftedTrack& lifted, int t, const Offsets& offsets);

// The lifted pose's scale in its robust terms (the initialiser's and the rollout's): pixels per
// metre at a depth (m), the mean focal length over the depth, held at 0.5 m at least.
inline double lifted_pixels_per_metre(const Mat3& K, double depth) {
  return 0.5 * (K(0, 0) + K(1, 1)) / (depth > 0.5 ? depth : 0.5);
}

// The up direction over the track: the mean of the frames' up vectors, then again without those
// more than 3 median deviations (at least 2 degrees) off it.
Vec3 lifted_up(const LiftedTrack& lifted);

}  // namespace grammar
