// The pose prior: a Gaussian mixture over the 21 local body rotations (63 axis-angle numbers),
// learned from the training split by `python -m grammar.pose_prior` and stored as a
// "grammar-pose-prior" weight file. The initialiser and the fitter's initial-state term use it.
//
// Each component k has a cost c_k(x) = log_norm_k + 0.5 |L_k^T (x - mu_k)|^2 (its negative log
// density); the prior's cost is the smallest of them (SMPLify's approximation of the mixture), so
// it is a sum of squares plus a constant for whichever component is nearest.
//
//   PosePrior prior = PosePrior::from_weight_file(read_weight_file(path), path);
//   double cost = prior.cost(body_axis_angle, &gradient);
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "grammar/skeleton.h"
#include "grammar/weights.h"

namespace grammar {

constexpr const char* kPosePriorFileKind = "grammar-pose-prior";

class PosePrior {
 public:
  // Checks the kind, the dimension (63) and every tensor's shape; throws FileError naming source.
  static PosePrior from_weight_file(const WeightFile& file, const std::string& source);
  // A single standard normal component (for tests and for running without a prior file).
  static PosePrior standard_normal(int dim = 63);

  int dim() const { return dim_; }
  int components() const { return static_cast<int>(means_.size()); }

  // The component with the smallest cost at x.
  int nearest(const Eigen::VectorXd& x) const;
  // Component k's whitened residual r = L_k^T (x - mu_k), so c_k = log_norm_k + 0.5 |r|^2, and
  // its Jacobian L_k^T.
  Eigen::VectorXd residual(int k, const Eigen::VectorXd& x) const;
  const Eigen::MatrixXd& residual_jacobian(int k) const { return whitening_[k]; }
  const Eigen::VectorXd& mean(int k) const { return means_[k]; }
  double log_norm(int k) const { return log_norm_[k]; }
  double min_log_norm() const { return min_log_norm_; }

  // min_k c_k(x), and its gradient with respect to x when gradient is given.
  double cost(const Eigen::VectorXd& x, Eigen::VectorXd* gradient = nullptr) const;

  // The rest pose the rotations are relative to: unit bone directions (row 0 zero) and mean bone
  // lengths of the training data (the file's "bone_directions" and "bone_lengths"; the template
  // skeleton's when the file has none).
  const Offsets& bone_directions() const { return directions_; }
  const Eigen::Matrix<double, kNumJoints, 1>& mean_bone_lengths() const { return lengths_; }

 private:
  int dim_ = 0;
  std::vector<Eigen::VectorXd> means_;
  std::vector<Eigen::MatrixXd> whitening_;  // L_k^T, upper triangular
  std::vector<double> log_norm_;
  double min_log_norm_ = 0.0;
  Offsets directions_ = Offsets::Zero();
  Eigen::Matrix<double, kNumJoints, 1> lengths_ = Eigen::Matrix<double, kNumJoints, 1>::Zero();
  void set_rest_pose(const Offsets& offsets);
};

// The training data's mean skeleton (the prior's rest directions and mean bone lengths). It
// stands 1.48 m tall by skeleton_height: the motion model knows bodies of about this size best.
Offsets mean_skeleton(const PosePrior& prior);

}  // namespace grammar
